"""The report's markdown tables and figure links: every table has one row (or column group) per
profile (runs: profile -> lab.trainer.report.compute.ProfileRun)."""
from __future__ import annotations

import numpy as np

from lab.trainer.config import JOINTS_2_5
from lab.trainer.curves import PAYLOAD_METHODS, TORQUE_METHODS
from lab.trainer.cv import CVResult
from lab.trainer.report.config import FIXED_PRESETS, JOINT_NAMES, PRESETS, TRAIN_SOURCES, UNIFORM_PRESETS
from lab.trainer.report.paper import PAPER_TABLE_II_MSE, PAPER_TABLE_II_VAR, PAPER_TABLE_III


def fmt(v, digits=4):
    return "nan" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def _score_at(cv: CVResult, r, lam) -> float:
    if r in cv.hidden_sizes and any(abs(l - lam) <= 1e-12 * lam for l in cv.lambdas):
        j = [i for i, l in enumerate(cv.lambdas) if abs(l - lam) <= 1e-12 * lam][0]
        return float(cv.score[cv.hidden_sizes.index(r), j])
    return float("nan")


def _images(runs: dict, name: str, fig_link: str) -> str:
    return " ".join(f"![{name} {lab}]({fig_link}/{r.fig(name)})" for lab, r in runs.items())


def md_datasets(runs: dict) -> list[str]:
    out = ["## Datasets", "",
           "15625 postures each (the fixed_* and random_* sets: a 5^6 grid of commanded Table I postures; "
           "uniform_*: uniformly drawn postures), split in halves by posture id. Unsettled: rows whose settle "
           "criterion was not met within 3 s. RMS |tau - tau_static| of joint 2 over the settled and over the "
           "unsettled rows is the evidence for the unsettled policy (section *Unsettled rows*). Content hash: "
           "`python -m lab.datacheck DIR` (first 12 hex).", "",
           "| dataset | profile | rows | settled | unsettled | rows used | train / test | RMS tau-static j2 settled / "
           "unsettled [Nm] | content hash |", "|---|---|---|---|---|---|---|---|---|"]
    for n in PRESETS:
        for lab, r in runs.items():
            s = r.sets[n]
            out.append(f"| {n} | {lab} | {s['n_rows']} | {s['n_rows'] - s['n_unsettled']} | {s['n_unsettled']} | "
                       f"{s['n_used']} | {len(s['train'][0])} / {len(s['test'][0])} | "
                       f"{fmt(s['dev_rms_settled'][1], 3)} / {fmt(s['dev_rms_unsettled'][1], 3)} | "
                       f"`{s['content_hash'][:12]}` |")
    return out


def md_noise_floor(runs: dict) -> list[str]:
    out = ["", "## Noise floor", "",
           "### |tau - tau_static| of the recorded rows", "",
           "Per-joint mean of (tau - tau_static)^2 on the test split [Nm^2] (tau_static: the exact static torque of "
           "the simulator's arm at the recorded posture): the MSE of a perfect static model against the recorded "
           "torque, in the units of Table II.", "",
           "| dataset | profile | " + " | ".join(JOINT_NAMES) + " |", "|---|---|" + "---|" * 6]
    for n in PRESETS:
        for lab, r in runs.items():
            out.append(f"| {n} | {lab} | " + " | ".join(fmt(v, 3) for v in r.floors[n]) + " |")
    out += ["", "Gravity-side bias: per-joint mean of (tau - tau_static) x sign(tau_static) over the rows used [Nm] "
            "(negative: the recorded torque is smaller in magnitude than the static torque, positive: larger; the "
            "uniform sets):", "",
            "| dataset | profile | " + " | ".join(JOINT_NAMES) + " |", "|---|---|" + "---|" * 6]
    for n in UNIFORM_PRESETS.values():
        for lab, r in runs.items():
            out.append(f"| {n} | {lab} | " + " | ".join(fmt(v, 3) for v in r.bias[n]) + " |")
    banded = {lab: r.band for lab, r in runs.items() if r.band}
    if banded:
        any_b = next(iter(banded.values()))
        out += ["", "### Friction band (lab.friction_band)", "",
                f"`lab.friction_band.band(profile, {any_b['postures']}, {any_b['repeats']})`: {any_b['postures']} "
                f"uniform Table I postures at {any_b['payload_kg']:g} kg, each sampled under the collector's protocol "
                f"(entered at {any_b['approach_speed_radps']} rad/s per joint) with {any_b['repeats']} approach "
                "direction masks; band width = max - min of the recorded torque over the approaches, per posture and "
                "joint; band std = RMS over postures of the std over approaches (its square is the part of the MSE no "
                "model of q can remove); noise-only width: the same with one approach repeated (sensor noise alone). "
                "[Nm]", "",
                "| profile | quantity | " + " | ".join(JOINT_NAMES) + " |", "|---|---|" + "---|" * 6]
        for lab, b in banded.items():
            for key, name in (("band_width_median_nm", "band width, median"), ("band_width_p90_nm", "band width, p90"),
                              ("band_std_rms_nm", "band std (RMS)"), ("noise_width_median_nm", "noise-only width, median"),
                              ("centre_minus_static_mean_nm", "band centre - static, mean")):
                out.append(f"| {lab} | {name} | " + " | ".join(fmt(v, 3) for v in b[key]) + " |")
            out.append(f"| {lab} | band std^2 [Nm^2] | " + " | ".join(fmt(v * v, 3) for v in b["band_std_rms_nm"]) + " |")
        out += ["", "Settled fraction of the band's samples: " + ", ".join(
            f"{lab} {b['settled_fraction']:.1%} ({b['wall_s']:.0f} s)" for lab, b in banded.items()) + "."]
    return out


def md_table_iii(runs: dict) -> list[str]:
    cfg = next(iter(runs.values())).cfg
    n_max = max(cfg.cv_sample_sizes)
    out = ["", "## Table III: ELM parameters (5-fold CV)", "",
           f"Best (R, lambda) by mean validation MSE of joints 2-5 at N = {n_max}; grid R in "
           f"{list(cfg.cv.hidden_sizes)}, lambda in {cfg.cv.lambdas[0]:.0e}..{cfg.cv.lambdas[-1]:.0e}. Grid postures: "
           "the paper's fixed_* sets; uniform postures: the uniform_* sets.", "",
           "| | profile | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|",
           "| hidden / lambda | paper | " + " | ".join("{} / {:.0e}".format(*PAPER_TABLE_III[p])
                                                  for p in FIXED_PRESETS) + " |"]
    for src in TRAIN_SOURCES:
        for lab, r in runs.items():
            cv = {p: r.cv_fixed[(src, p, n_max)] for p in FIXED_PRESETS}
            out += [f"| {src}: best hidden / lambda | {lab} | " + " | ".join(
                        "{} / {:.0e}".format(*cv[p].best) for p in FIXED_PRESETS) + " |",
                    f"| {src}: CV MSE j2-5 at best | {lab} | " + " | ".join(
                        fmt(np.nanmin(cv[p].score), 3) for p in FIXED_PRESETS) + " |",
                    f"| {src}: CV MSE j2-5 at paper's choice | {lab} | " + " | ".join(
                        fmt(_score_at(cv[p], *PAPER_TABLE_III[p]), 3) for p in FIXED_PRESETS) + " |"]
    return out


def md_fig4(runs: dict, fig_link: str) -> list[str]:
    return ["", "## Fig 4: CV of the fixed-payload ELM, 0 kg, grid postures", "",
            _images(runs, "fig4_cv_fixed_0kg", fig_link), "",
            "Mean Euclidean validation error over joints 2-5 [Nm], one figure per profile ("
            + ", ".join(runs) + ")."]


def md_table_ii(runs: dict) -> list[str]:
    first = next(iter(runs.values()))
    cfg = first.cfg
    settings = ("Settings: the paper's Table III (R, lambda)" if cfg.select == "table3"
                else "Settings: the CV choice of Table III above (per profile, posture source and payload)")
    out = []
    for src in TRAIN_SOURCES:
        title = ("the paper's protocol: grid postures, fixed_* sets" if src == "grid"
                 else "the same protocol on uniform postures, uniform_* sets")
        out += ["", f"## Table II: test MSE per joint, N = {cfg.table_ii_train_samples}, {cfg.table_ii_repeats} "
                f"repeats ({title})", "",
                f"{settings}. Mean of the per-joint test MSE over the repeats [Nm^2], variance over "
                "the repeats in brackets; the paper's MSE (variance) in the paper row.", "",
                "| joint | profile | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|"]
        for j in range(6):
            out.append(f"| {j + 1} | paper | " + " | ".join(
                f"{PAPER_TABLE_II_MSE[p][j]:.4g} ({PAPER_TABLE_II_VAR[p][j]:.4g})" for p in FIXED_PRESETS) + " |")
            for lab, r in runs.items():
                out.append(f"| {j + 1} | {lab} | " + " | ".join(
                    f"{fmt(r.t2[(src, p)].mean[j], 3)} ({fmt(r.t2[(src, p)].var[j], 2)})" for p in FIXED_PRESETS) + " |")
        band_cols = [lab for lab, r in runs.items() if r.band]
        out += ["", f"Joints 2-5, {src} postures, against the paper and the noise floors: ours / paper; ours / floor "
                "(floor: MSE of tau - tau_static on the same test split); ours / band std^2 (the friction band's "
                "unpredictable part, 0 kg):", "",
                "| payload | joint | " + " | ".join(
                    f"{lab}: ours | {lab}: / paper | {lab}: / floor" + (f" | {lab}: / band^2" if lab in band_cols else "")
                    for lab in runs) + " |",
                "|---|---|" + "".join("---|---|---|" + ("---|" if lab in band_cols else "") for lab in runs)]
        for p, name in TRAIN_SOURCES[src].items():
            for j in JOINTS_2_5:
                cells = []
                for lab, r in runs.items():
                    ours, floor = r.t2[(src, p)].mean[j], r.floors[name][j]
                    cells += [fmt(ours, 3), fmt(ours / PAPER_TABLE_II_MSE[p][j], 3),
                              fmt(ours / floor if floor > 0 else float("nan"), 3)]
                    if lab in band_cols:
                        b2 = r.band["band_std_rms_nm"][j] ** 2
                        cells.append(fmt(ours / b2 if b2 > 0 else float("nan"), 3))
                out.append(f"| {p:g} kg | {j + 1} | " + " | ".join(cells) + " |")
    if first.t2p:
        out += ["", "Same protocol with the paper's Table III settings (0/1 kg: R = 500, 3/5 kg: R = 750, "
                "lambda = 1e-5), joints 2-5 [Nm^2]:", "",
                "| postures | joint | profile | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|---|"]
        for src in TRAIN_SOURCES:
            for j in JOINTS_2_5:
                for lab, r in runs.items():
                    out.append(f"| {src} | {j + 1} | {lab} | " + " | ".join(
                        fmt(r.t2p[(src, p)].mean[j], 3) for p in FIXED_PRESETS) + " |")
    return out


def md_fig6_fig7(runs: dict, fig_link: str) -> list[str]:
    first = next(iter(runs.values()))
    cfg = first.cfg
    names = TRAIN_SOURCES[cfg.parameterised_train]
    out = ["", "## Fig 6 and Fig 7: CV of the parameterised learners", "",
           f"N is the number of samples per training payload (0, 1, 3, 5 kg; 4N in all), drawn from the train "
           f"splits of {', '.join(names.values())} ({cfg.parameterised_train} postures; the same sets train Fig 8 and "
           "Fig 9). Method I torque: (q, p) -> tau; payload predictor: (q, tau) -> p; Method II generalist: "
           f"p -> specialist readout (specialist R = {cfg.curve.specialist.n_hidden}).", "",
           "| learner | N | profile | best R | best lambda | val MSE at best | paper's choice | val MSE at paper's |",
           "|---|---|---|---|---|---|---|---|"]
    for n in cfg.cv_sample_sizes:
        for key, paper, label in (("torque", (1500, 1e-5), "Method I torque [Nm^2]"),
                                  ("payload", (2000, 1e-4), "payload predictor [kg^2]"),
                                  ("model_space", (20, 1e-9), "Method II generalist [Nm^2]")):
            for lab, r in runs.items():
                cv = r.fig7[n] if key == "model_space" else r.fig6[(key, n)]
                out.append(f"| {label} | {n} | {lab} | {cv.best[0]} | {cv.best[1]:.0e} | {fmt(np.nanmin(cv.score), 3)} "
                           f"| {paper[0]} / {paper[1]:.0e} | {fmt(_score_at(cv, *paper), 3)} |")
    out += ["", _images(runs, "fig6_cv_parameterised", fig_link), "", _images(runs, "fig7_cv_model_space", fig_link)]
    return out


def md_fig8(runs: dict, fig_link: str) -> list[str]:
    first = next(iter(runs.values()))
    cfg, sizes = first.cfg, first.curves.sizes
    out = ["", "## Fig 8: payload prediction", "",
           f"Payload RMSE [kg] at N = {sizes[-1]} per payload (mean over {first.curves.n_trials} trials), on every row "
           "used of random_0_5kg (interpolation) and random_5_10kg (extrapolation: the training payloads are 0, 1, 3, "
           f"5 kg). payload_elm: the paper's predictor (q, tau) -> payload (R = {cfg.curve.payload_predictor.n_hidden}, "
           f"lambda = {cfg.curve.payload_predictor.ridge_lambda:.0e}); affine_inversion (beyond the paper): the payload "
           "at which the learned affine model tau = a(q) + p b(q) explains the measured torque, closed form "
           f"(R = {cfg.curve.affine_inversion.n_hidden}, lambda = {cfg.curve.affine_inversion.ridge_lambda:.0e}); "
           "ls_identification: least squares on the gravity regressor; nominal: the nominal UR5 model inverted the "
           "same way. The paper gives Fig 8 as a plot only (no numbers in its text).", "",
           "| method | profile | random 0-5 kg | random 5-10 kg |", "|---|---|---|---|"]
    for m in PAYLOAD_METHODS:
        for lab, r in runs.items():
            out.append(f"| {m} | {lab} | " + " | ".join(fmt(r.payload_rmse[m][s], 3)
                                                        for s in ("random_0_5kg", "random_5_10kg")) + " |")
    out += ["", _images(runs, "fig8_payload_prediction", fig_link)]
    return out


def md_fig9(runs: dict, fig_link: str) -> list[str]:
    first = next(iter(runs.values()))
    cfg, sizes = first.cfg, first.curves.sizes
    out = ["", "## Fig 9: parameterised torque prediction", "",
           f"Test MSE [Nm^2] of joints 2-5 (mean over the joints) against training samples per payload, mean of "
           f"{first.curves.n_trials} trials, on every row used of the random sets. method_I: input extension "
           f"(R = {cfg.curve.input_extension.n_hidden}); method_II: model space (R = {cfg.curve.specialist.n_hidden}, "
           f"generalist R = {cfg.curve.generalist.n_hidden}); linear_readout: the affine readout W(p) = A + p B; "
           "ls_identification: least squares on the gravity regressor; nominal: the nominal UR5 static torque. "
           "Floor: the set's noise floor (mean over joints 2-5).", "",
           "| method | set | profile | " + " | ".join(f"N={n}" for n in sizes) + " |",
           "|---|---|---|" + "---|" * len(sizes)]
    for s in ("random_0_5kg", "random_5_10kg"):
        for m in TORQUE_METHODS:
            for lab, r in runs.items():
                v = r.curves.torque_mse[m][s][:, :, list(JOINTS_2_5)].mean(axis=2).mean(axis=1)
                out.append(f"| {m} | {s} | {lab} | " + " | ".join(fmt(x, 3) for x in v) + " |")
        for lab, r in runs.items():
            out.append(f"| floor | {s} | {lab} | " + " | ".join(
                [fmt(float(np.mean(r.floors[s][list(JOINTS_2_5)])), 3)] * len(sizes)) + " |")
    out += ["", _images(runs, "fig9_parameterised_torque", fig_link)]
    return out
