"""The report's discussion section, written from the numbers (so a regeneration keeps it consistent)."""
from __future__ import annotations

import numpy as np

from lab.trainer.config import JOINTS_2_5
from lab.trainer.report.compute import ProfileRun
from lab.trainer.report.config import FIXED_PRESETS, PRESETS
from lab.trainer.report.datasets import has_friction
from lab.trainer.report.paper import PAPER_TABLE_II_MSE
from lab.trainer.report.tables import fmt


def _paper_ratio(r: ProfileRun, src="grid") -> dict:
    """Ratios ours / paper of Table II, joints 2-5: median, min, max over the 16 cells."""
    v = np.array([x["ours"] / x["paper"] for x in r.results["torque_goal_rows"] if x["source"] == src])
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def _times(r: float) -> str:
    """A ratio ours / paper in words: "12x below" / "3.4x above"."""
    return f"{1 / r:.3g}x below" if r < 1 else f"{r:.3g}x above"


def _joints(v, digits=3, js=range(6)) -> str:
    return " / ".join(fmt(v[j], digits) for j in js)


def _two_sided(r) -> bool:
    """The profile's uniform_0kg dataset rests at each posture from both sides (docs/data.md)."""
    return ((r.manifests.get("uniform_0kg") or {}).get("config") or {}).get("sides", 1) == 2


def _two_sided_bias_text(r, bias) -> str:
    """Where two-sided rows sit: the bias less what the torque sensing's gain error and offset give of
    the static torque over the same rows (lab.datacheck.sensed_static): the distance to the band's centre."""
    from lab.datacheck import sensed_static
    static = r.sets["uniform_0kg"]["all"][3]
    sensing = ((sensed_static(r.manifests["uniform_0kg"].get("robot"), static) - static) * np.sign(static)).mean(axis=0)
    return (f". The rows are two-sided (each the centre of its friction band, docs/data.md): the torque sensing's gain "
            f"error and offset alone give {_joints(sensing, 3, range(1, 5))} Nm of it over the same rows, so the rows sit "
            f"{_joints(np.asarray(bias) - sensing, 3, range(1, 5))} Nm from the band's centre (joints 2-5)")


def discussion(runs: dict) -> list[str]:
    """The discussion section, from the numbers (so a regeneration keeps it consistent)."""
    out = ["", "## Discussion", ""]
    out += [_table_ii_bullet(lab, r) for lab, r in runs.items()]
    frict = {lab: r for lab, r in runs.items() if has_friction(r.manifests[PRESETS[0]])}
    out += [_frictionless_bullet(lab, r) for lab, r in runs.items() if lab not in frict]
    for lab, r in frict.items():
        prof = (r.manifests[PRESETS[0]].get("robot") or {}).get("profile") or {}
        out += [_band_bullet(lab, r, prof), _bias_bullet(lab, r)]
        if prof:
            out.append(_sensing_bullet(lab, r, prof))
        out.append(_close_to_paper_bullet(lab, r))
    out.append(_unsettled_bullet(runs))
    out += [_parameterised_bullet(lab, r) for lab, r in runs.items()]
    out += [_GRID_VS_UNIFORM, _CV_GRIDS]
    return out


def _table_ii_bullet(lab: str, r) -> str:
    """Table II against the paper, and the noise floor."""
    g, u = _paper_ratio(r, "grid"), _paper_ratio(r, "uniform")
    fl = r.floors["uniform_0kg"]
    return (
        f"* **{lab}: Table II against the paper.** Ours / paper over the 16 (payload, joint) cells of joints 2-5: "
        f"median {g['median']:.3g} ({_times(g['median'])} the paper; range {g['min']:.3g}..{g['max']:.3g}) on grid "
        f"postures, {u['median']:.3g} ({_times(u['median'])}; {u['min']:.3g}..{u['max']:.3g}) on uniform postures. "
        f"Noise floor of uniform_0kg, joints 2/3: {fl[1]:.3g} / {fl[2]:.3g} Nm^2 (RMS {np.sqrt(fl[1]):.3g} / "
        f"{np.sqrt(fl[2]):.3g} Nm); the paper's Table II at 0 kg: {PAPER_TABLE_II_MSE[0.0][1]} / "
        f"{PAPER_TABLE_II_MSE[0.0][2]} Nm^2.")


def _frictionless_bullet(lab: str, r) -> str:
    """A profile without friction: Table II measures the ELM's own approximation error."""
    fl = r.floors["uniform_0kg"]
    t2 = r.t2[("uniform", 0.0)].mean
    return (
        f"* **{lab}: no friction, exact torques.** Its targets differ from the exact static torque only by the "
        f"settle tolerance: the floor is {np.sqrt(fl[1]) * 1e3:.2g} mNm RMS on joint 2 "
        f"(uniform_0kg), so Table II on {lab} ({t2[1]:.3g} Nm^2 on joint 2, uniform, 0 kg: "
        f"{t2[1] / fl[1]:.3g}x the floor) measures the ELM's own approximation error, not noise; it keeps falling "
        "with larger R and smaller lambda (the CV choice sits at the edge of the grid).")


def _band_bullet(lab: str, r, prof: dict) -> str:
    """What changes on a profile with friction: the band (when measured), Table II and the floor."""
    b = r.band
    fl = r.floors["uniform_0kg"]
    t2u, t2g = r.t2[("uniform", 0.0)].mean, r.t2[("grid", 0.0)].mean
    text = (f"* **What changes on {lab}: the friction band.** The recorded torque is an equilibrium of PID, joint "
            f"friction (stiction {_joints(prof.get('stiction_nm', [np.nan] * 6), 2, range(3))} Nm on joints 1-3) "
            "and gravity: the arm stops wherever the friction carries the difference, so one posture has a spread "
            "of torques, decided by how the arm arrived.")
    if b:
        ratio = [bw / nw if nw > 0 else np.inf for bw, nw in zip(b["band_width_median_nm"], b["noise_width_median_nm"])]
        text += (f" Band width (median over {b['postures']} postures x {b['repeats']} approaches, 0 kg), joints "
                 f"1-6: {_joints(b['band_width_median_nm'])} Nm; the same with one approach repeated (sensor noise "
                 f"alone): {_joints(b['noise_width_median_nm'])} Nm, i.e. band / noise {_joints(ratio, 2)}. Its std "
                 f"(RMS over postures) squared, {_joints(np.square(b['band_std_rms_nm']), 3, range(1, 5))} Nm^2 on "
                 "joints 2-5, is the part of the MSE that no model of q alone can remove.")
    text += (f" Table II at 0 kg, joints 2-5: {_joints(t2u, 3, range(1, 5))} Nm^2 on uniform postures, "
             f"{_joints(t2g, 3, range(1, 5))} Nm^2 on the grid; the |tau - tau_static| floor of uniform_0kg: "
             f"{_joints(fl, 3, range(1, 5))} Nm^2.")
    return text


def _bias_bullet(lab: str, r) -> str:
    """The gravity-side bias of the recorded torque, and where two-sided rows sit."""
    b = r.band
    bias, fl = r.bias["uniform_0kg"], r.floors["uniform_0kg"]
    t2u = r.t2[("uniform", 0.0)].mean
    below = [j + 1 for j in range(1, 5) if t2u[j] < fl[j]]
    return (
        f"* **Gravity-side bias on {lab}.** Mean (tau - tau_static) x sign(tau_static) over uniform_0kg: "
        f"{_joints(bias, 3, range(1, 5))} Nm on joints 2-5"
        + (f"; the band centre lies {_joints(b['centre_minus_static_mean_nm'], 3, range(1, 3))} Nm (joints 2/3, "
           "mean) from the static torque" if b else "")
        + (_two_sided_bias_text(r, bias) if _two_sided(r) else
           ". Positive: on the gravity-loaded joints the motor holds more than the static torque. Each episode "
           "restarts the PID with its integrator at zero, so the arm first sags, then arrives against gravity and "
           "sticks at the gravity end of its band whatever its approach velocity (docs/data.md, gravity_slope)"
           if np.mean(bias[1:3]) > 0 else
           ". Negative: on the gravity-loaded joints the motor holds less than the static torque, friction "
           "carries the rest; the arm comes to rest on the sag side of its band")
        + ". The bias is a smooth function of q, so a learner absorbs it"
        + (f" (Table II on uniform postures is below the floor on joint{'s' if len(below) > 1 else ''} "
           f"{', '.join(map(str, below))}: the learner predicts the recorded torque better than the exact static "
           "torque does)" if below else "")
        + "; a model of the static torque (nominal, LS identification) carries it as error, and so does a payload "
        "inverted through such a model.")


def _sensing_bullet(lab: str, r, prof: dict) -> str:
    """The profile's torque sensing: noise, filter, quantum, offsets and gain error."""
    gain = np.abs(prof.get("torque_gain_error", [0] * 6))
    tmax = max(abs(r.sets["uniform_0kg"]["all"][1][:, 1]).max(), 1e-9)
    return (
        f"* **Sensing on {lab}.** Torque noise std {_joints(prof.get('torque_noise_std_nm', [np.nan] * 6), 2, range(3))} "
        f"Nm on joints 1-3 through a {prof.get('torque_filter_hz', 0):g} Hz filter, quantum "
        f"{prof.get('torque_quantum_nm', [np.nan])[0]:g} Nm, offsets up to "
        f"{max(abs(v) for v in prof.get('torque_offset_nm', [0])):.2g} Nm, gain error up to {gain.max():.2%} "
        f"({gain[1] * tmax:.2g} Nm on joint 2 at its largest torque of uniform_0kg, {tmax:.3g} Nm). Offsets and "
        "gain are systematic and learnable; the noise averages over the settle window and shows as the "
        "noise-only width above, small against the band on the gravity-loaded joints.")


def _close_to_paper_bullet(lab: str, r) -> str:
    """The cells within a factor 2 of the paper, and the joints without gravity torque."""
    cells = [x for x in r.results["torque_goal_rows"] if 0.5 <= x["ours"] / x["paper"] <= 2]
    t2j = {j: [r.t2[("grid", p)].mean[j] for p in FIXED_PRESETS] for j in (0, 5)}
    return (
        f"* **Where {lab} comes close to the paper.** The paper's Gazebo UR5 had joint friction too: its Table II "
        "MSEs of joints 2-4 (0.03-0.7 Nm^2) and its Table IV thresholds (joint 1: 4.5-6 Nm, joint 2: 2.7-6 Nm) "
        f"are of the order of a friction band. {len(cells)} of the 32 cells of joints 2-5 (grid and uniform) "
        f"are within a factor 2 of the paper. The joints without gravity torque: joint 1 on the grid "
        f"{_joints(t2j[0], 3, range(4))} Nm^2 (0/1/3/5 kg; paper {_joints(PAPER_TABLE_II_MSE[0.0], 3, [0])}.."
        f"{_joints(PAPER_TABLE_II_MSE[5.0], 3, [0])}), joint 6 {_joints(t2j[5], 3, range(4))} Nm^2 (paper "
        f"0.73-0.92).")


def _parameterised_bullet(lab: str, r) -> str:
    """Fig 8 and Fig 9 at the largest training size: payload RMSE and torque MSE per method."""
    v, c = r.payload_rmse, r.curves
    last = len(c.sizes) - 1
    tm = {m: {s: float(c.torque_mse[m][s][last][:, list(JOINTS_2_5)].mean()) for s in ("random_0_5kg", "random_5_10kg")}
          for m in ("method_I", "method_II", "linear_readout", "nominal")}
    return (
        f"* **{lab}: parameterised models (Fig 8, Fig 9), N = {c.sizes[-1]} per payload.** Payload RMSE on 0-5 / "
        f"5-10 kg: payload_elm {v['payload_elm']['random_0_5kg']:.3g} / {v['payload_elm']['random_5_10kg']:.3g} kg, "
        f"affine_inversion {v['affine_inversion']['random_0_5kg']:.3g} / {v['affine_inversion']['random_5_10kg']:.3g} kg, "
        f"ls_identification {v['ls_identification']['random_0_5kg']:.3g} / "
        f"{v['ls_identification']['random_5_10kg']:.3g} kg, nominal {v['nominal']['random_0_5kg']:.3g} / "
        f"{v['nominal']['random_5_10kg']:.3g} kg. Torque MSE of joints 2-5 on 0-5 / 5-10 kg: method_I "
        f"{tm['method_I']['random_0_5kg']:.3g} / {tm['method_I']['random_5_10kg']:.3g}, method_II "
        f"{tm['method_II']['random_0_5kg']:.3g} / {tm['method_II']['random_5_10kg']:.3g}, linear_readout "
        f"{tm['linear_readout']['random_0_5kg']:.3g} / {tm['linear_readout']['random_5_10kg']:.3g}, nominal "
        f"{tm['nominal']['random_0_5kg']:.3g} / {tm['nominal']['random_5_10kg']:.3g} Nm^2. The static torque is "
        "affine in the payload mass, so the affine forms (affine_inversion, linear_readout, Method II's model "
        "space) extrapolate to 5-10 kg and the logistic ELMs with the payload as an input (payload_elm, Method I) "
        "saturate.")


_GRID_VS_UNIFORM = (
    "* **Grid vs uniform postures.** Every fixed_* and random_* set holds a 5^6 grid of commanded postures (5 "
    "values per joint, drawn per set: the random sets use other values than the fixed ones). The paper's Table II "
    "protocol splits one grid in halves, so its test postures lie on the training grid's values; an ELM trained "
    "on a grid is accurate at those values and poor between them. On uniform postures the same protocol tests "
    "between training postures, as a hand-guided arm needs.")
_CV_GRIDS = (
    "* **Grids of the CV.** The paper's figures give no axes in its text; the CV grids here (R 50..2000, lambda "
    "1e-9..1e-1) are ours, so the Fig 4/6/7 equivalents compare with the paper in the selected settings and the "
    "error levels only.")


def _unsettled_bullet(runs: dict) -> str:
    parts = []
    for lab, r in runs.items():
        n_un = sum(s["n_unsettled"] for s in r.sets.values())
        n = sum(s["n_rows"] for s in r.sets.values())
        ratio = [s["dev_rms_unsettled"][1] / s["dev_rms_settled"][1] for s in r.sets.values()
                 if s["n_unsettled"] > 20 and s["dev_rms_settled"][1] > 0]
        rs = (f", RMS |tau - tau_static| of joint 2 unsettled / settled {min(ratio):.3g}..{max(ratio):.3g} over the "
              "datasets with > 20 unsettled rows") if ratio else ""
        parts.append(f"{lab}: {n_un} of {n} rows unsettled ({n_un / n:.1%}){rs}: "
                     f"{'kept' if r.keep_unsettled else 'dropped'}")
    return ("* **Unsettled rows.** " + "; ".join(parts) + ". With joint friction the PID hunts in the stick-slip "
            "band at some postures until the 3 s settle timeout; the torque it records is then a sample of the same "
            "equilibrium band as a settled row (the deviation ratio near 1, per dataset in the datasets table), so "
            "the rows are kept: dropping them would remove a posture-dependent subset (where the PID hunts) from "
            "training and test alike. Without friction an unsettled row is no equilibrium (its deviation is many "
            "times a settled row's) and is dropped. `--unsettled auto` decides by the profile; `drop` or `keep` "
            "force either.")
