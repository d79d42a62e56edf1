"""docs/results.md: the paper's learning experiments (Tables II/III, Fig 4, 6, 7, 8, 9) on the datasets
of one or more robot profiles, side by side, with the noise floor, the friction band and a discussion.

    python -m lab.trainer report --profiles ideal,ur5 --data data --out docs/results.md --select cv
    python -m lab.trainer report --data data/ur5 --out /tmp/results.md            (one profile)

With ``profiles`` the datasets of profile P are read from ``<data>/P/<preset>`` and every figure is
written once per profile (``figures/<name>_<P>.png``); without, from ``<data>/<preset>`` (figures
``figures/<name>.png``). The computation is the trainer's (lab/trainer/core.py): ``compute_profile``
runs every experiment on one profile's datasets and keeps the numbers in a ``ProfileRun``; the
``_md_*`` functions turn the runs of all profiles into the markdown tables, one row per profile.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from shared import dataset as ds
from lab.trainer import core

PAPER_PRESETS = ("fixed_0kg", "fixed_1kg", "fixed_3kg", "fixed_5kg", "random_0_5kg", "random_5_10kg")
FIXED_PRESETS = {0.0: "fixed_0kg", 1.0: "fixed_1kg", 3.0: "fixed_3kg", 5.0: "fixed_5kg"}
# Beyond the paper: the fixed payloads at uniformly drawn postures (collector presets uniform_*).
UNIFORM_PRESETS = {0.0: "uniform_0kg", 1.0: "uniform_1kg", 3.0: "uniform_3kg", 5.0: "uniform_5kg"}
PRESETS = PAPER_PRESETS + tuple(UNIFORM_PRESETS.values())
TRAIN_SOURCES = {"grid": FIXED_PRESETS, "uniform": UNIFORM_PRESETS}
JOINT_NAMES = ("joint 1", "joint 2", "joint 3", "joint 4", "joint 5", "joint 6")
UNSETTLED_POLICIES = ("auto", "drop", "keep")
FIGURES = ("fig4_cv_fixed_0kg", "fig6_cv_parameterised", "fig7_cv_model_space", "fig8_payload_prediction",
           "fig9_parameterised_torque")


@dataclass(frozen=True)
class ReportConfig:
    """What the report computes; defaults are the paper's protocol.

    unsettled: what happens to rows whose settle criterion was not met (timed out after
    settle_timeout_s). "drop"; "keep"; "auto": keep them on a profile with joint friction (there the
    PID hunts in the stick-slip band and the row's torque is an equilibrium-band sample like any
    settled one; the datasets table shows both groups' |tau - tau_static|), drop them on a
    frictionless one (there an unsettled row is no equilibrium).
    band_postures, band_repeats: the friction band (lab.friction_band.band, 0 kg) per profile;
    band_postures = 0 leaves it out. Synthetic datasets get none (no simulator made them) unless the
    caller passes its own band function.
    generalist_hidden_sizes: the Fig 7 grid of the Method II generalist (lambda: cv.lambdas)."""

    table_ii_repeats: int = 10
    table_ii_train_samples: int = 5000
    cv_sample_sizes: tuple[int, ...] = (1000, 7500)
    curve: core.CurveConfig = core.CurveConfig()
    select: str = "table3"          # "table3" (paper's Table III) or "cv" (our CV choice) for Table II
    cv: core.CVConfig = core.CVConfig()
    # Training postures of the parameterised learners and the payload predictor (Fig 6-9): "uniform"
    # (uniform_* sets, our default) or "grid" (the paper's fixed_* sets).
    parameterised_train: str = "uniform"
    unsettled: str = "auto"
    band_postures: int = 256
    band_repeats: int = 8
    generalist_hidden_sizes: tuple[int, ...] = core.GENERALIST_HIDDEN_GRID

    def __post_init__(self):
        if self.select not in ("table3", "cv"):
            raise ValueError(f"select must be 'table3' or 'cv', got {self.select!r}")
        if self.parameterised_train not in TRAIN_SOURCES:
            raise ValueError(f"parameterised_train must be one of {list(TRAIN_SOURCES)}, got "
                             f"{self.parameterised_train!r}")
        if self.table_ii_repeats < 1 or self.table_ii_train_samples < 2:
            raise ValueError("table_ii_repeats >= 1 and table_ii_train_samples >= 2 required")
        if self.unsettled not in UNSETTLED_POLICIES:
            raise ValueError(f"unsettled must be one of {UNSETTLED_POLICIES}, got {self.unsettled!r}")
        if self.band_postures < 0 or (self.band_postures and self.band_repeats < 3):
            raise ValueError("band_postures >= 0 and band_repeats >= 3 required")


# ----------------------------------------------------------------------------------------------------
# Datasets
# ----------------------------------------------------------------------------------------------------
def has_friction(manifest: dict) -> bool:
    """Whether the robot that recorded a dataset has joint friction (Coulomb or stiction > 0)."""
    prof = (manifest.get("robot") or {}).get("profile") or {}
    return any(v > 0 for k in ("coulomb_nm", "stiction_nm") for v in prof.get(k, ()))


def profile_name(manifest: dict) -> str:
    """The robot profile named in a dataset's manifest ("" when it names none)."""
    return ((manifest.get("robot") or {}).get("profile") or {}).get("name", "")


def keep_unsettled(policy: str, manifest: dict) -> bool:
    if policy not in UNSETTLED_POLICIES:
        raise ValueError(f"unsettled must be one of {UNSETTLED_POLICIES}, got {policy!r}")
    return policy == "keep" or (policy == "auto" and has_friction(manifest))


def _rms(x, axis=0):
    x = np.asarray(x, float)
    return np.sqrt(np.mean(x ** 2, axis=axis)) if x.size else np.full(x.shape[1:], np.nan)


def load_split(path, keep_unsettled: bool = False):
    """Train/test/all arrays (q, tau, payload, tau_static) of the rows used: the settled ones, and the
    unsettled ones too with keep_unsettled. Also the counts (rows, unsettled, used) and, per joint,
    the RMS of tau - tau_static over the settled and over the unsettled rows (the evidence for the
    unsettled policy)."""
    data = ds.read_dataset(path)
    settled = np.asarray(data["settled"], bool)
    dev = ds.get_tau(data) - ds.get_tau_static(data)
    out = {"n_rows": int(len(settled)), "n_unsettled": int((~settled).sum()),
           "dev_rms_settled": _rms(dev[settled]), "dev_rms_unsettled": _rms(dev[~settled]),
           "content_hash": ds.content_hash(data)}
    data = data if keep_unsettled else ds.select(data, settled)
    out["n_used"] = int(len(data["posture_id"]))
    for split in ds.SPLITS:
        d = ds.select(data, data["split"] == split)
        out[split] = (ds.get_q(d), ds.get_tau(d), np.asarray(d["payload_kg"], float), ds.get_tau_static(d))
    out["all"] = (ds.get_q(data), ds.get_tau(data), np.asarray(data["payload_kg"], float), ds.get_tau_static(data))
    return out


def sag_bias(tau, tau_static) -> np.ndarray:
    """Per joint mean of (tau - tau_static) * sign(tau_static) [Nm]: < 0 when the recorded torque is
    smaller in magnitude than the static one (friction carries part of the gravity load: the arm
    rests on the sag side of the band), > 0 when larger (the arm arrived against gravity)."""
    return np.mean((np.asarray(tau) - tau_static) * np.sign(tau_static), axis=0)


# ----------------------------------------------------------------------------------------------------
# One profile's experiments
# ----------------------------------------------------------------------------------------------------
@dataclass
class ProfileRun:
    """Everything one profile's experiments computed: inputs, intermediate results, the JSON record."""
    label: str
    cfg: ReportConfig
    sets: dict
    manifests: dict
    fig_dir: Path
    fig_suffix: str
    progress: Callable
    keep_unsettled: bool = False
    synthetic: bool = False
    floors: dict = field(default_factory=dict)
    bias: dict = field(default_factory=dict)
    band: dict | None = None
    cv_fixed: dict = field(default_factory=dict)
    t2: dict = field(default_factory=dict)
    t2p: dict = field(default_factory=dict)
    fig6: dict = field(default_factory=dict)
    fig7: dict = field(default_factory=dict)
    curves: core.CurveResult | None = None
    payload_rmse: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    wall_s: float = 0.0

    def fig(self, name: str) -> str:
        return f"{name}{self.fig_suffix}.png"

    def savefig(self, fig, name):
        import matplotlib.pyplot as plt
        fig.tight_layout()
        fig.savefig(self.fig_dir / self.fig(name), dpi=120)
        plt.close(fig)


def _heatmap(ax, cv: core.CVResult, values, title):
    import matplotlib.colors as mcolors
    im = ax.imshow(values, aspect="auto", origin="lower", cmap="viridis",
                   norm=mcolors.LogNorm(vmin=np.nanmin(values), vmax=np.nanmax(values)))
    ax.set_xticks(range(len(cv.lambdas)), [f"{l:.0e}" for l in cv.lambdas], rotation=60, fontsize=7)
    ax.set_yticks(range(len(cv.hidden_sizes)), [str(r) for r in cv.hidden_sizes], fontsize=7)
    ax.set_xlabel("lambda")
    ax.set_ylabel("hidden units R")
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(j, i, f"{values[i, j]:.2g}", ha="center", va="center", fontsize=5, color="w")
    ax.set_title(title, fontsize=9)
    return im


def compute_profile(label: str, root, cfg: ReportConfig, fig_dir, fig_suffix: str = "", progress=print,
                    band_fn: Callable | None = None) -> ProfileRun:
    """Every experiment of the report on the ten datasets under root (one robot profile).

    band_fn(profile, postures, repeats) -> dict | None: the friction band of the profile named label
    (default lab.friction_band.band, called when cfg.band_postures > 0 and the data come from the
    simulator; a band_fn given is called whenever cfg.band_postures > 0)."""
    import matplotlib
    matplotlib.use("Agg")
    t0 = time.monotonic()
    root, fig_dir = Path(root), Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    manifests = {n: ds.read_manifest(root / n) for n in PRESETS}
    keep = keep_unsettled(cfg.unsettled, manifests[PRESETS[0]])
    progress(f"[{label}] reading datasets (unsettled rows {'kept' if keep else 'dropped'})")
    sets = {n: load_split(root / n, keep) for n in PRESETS}
    synthetic = any(m.get("config", {}).get("synthetic") for m in manifests.values())
    run = ProfileRun(label, cfg, sets, manifests, fig_dir, fig_suffix, progress, keep, synthetic)
    _noise_floor(run)
    if cfg.band_postures and (band_fn is not None or not synthetic):
        if band_fn is None:
            from lab.friction_band import band as band_fn
        progress(f"[{label}] friction band ({cfg.band_postures} postures x {cfg.band_repeats} approaches)")
        run.band = band_fn(label, cfg.band_postures, cfg.band_repeats)
    _cv_fixed(run)
    _table_ii(run)
    train = _cv_parameterised(run)
    _curves(run, train)
    run.wall_s = time.monotonic() - t0
    run.results.update({
        "profile": label, "synthetic": synthetic, "unsettled_kept": keep, "wall_s": run.wall_s,
        "hashes": {n: s["content_hash"] for n, s in sets.items()},
        "rows": {n: {"rows": s["n_rows"], "unsettled": s["n_unsettled"], "used": s["n_used"]} for n, s in sets.items()},
        "unsettled_dropped": {n: 0 if keep else s["n_unsettled"] for n, s in sets.items()},
        "noise_floor": {n: v.tolist() for n, v in run.floors.items()},
        "sag_bias_nm": {n: v.tolist() for n, v in run.bias.items()},
        "friction_band": run.band})
    return run


def _noise_floor(run: ProfileRun) -> None:
    for n in PRESETS:
        q, tau, p, ts = run.sets[n]["test"]
        run.floors[n] = core.noise_floor(tau, ts)
        run.bias[n] = sag_bias(*(run.sets[n]["all"][i] for i in (1, 3)))


def _cv_fixed(run: ProfileRun) -> None:
    """CV for fixed payloads (Fig 4 and Table III), on the grid sets and on the uniform sets."""
    import matplotlib.pyplot as plt
    cfg, sets = run.cfg, run.sets
    run.progress(f"[{run.label}] CV fixed payloads (Fig 4, Table III)")
    n_max = max(cfg.cv_sample_sizes)
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            q, tau, _, _ = sets[name]["train"]
            for n in cfg.cv_sample_sizes:
                if n != n_max and (p != 0.0 or src != "grid"):
                    continue
                idx = core.subsample(len(q), n, 11)
                run.cv_fixed[(src, p, n)] = core.cv_fast(q[idx], tau[idx], cfg.cv)
    fig, axes = plt.subplots(1, len(cfg.cv_sample_sizes), figsize=(6 * len(cfg.cv_sample_sizes), 4.5))
    for ax, n in zip(np.atleast_1d(axes), cfg.cv_sample_sizes):
        cv = run.cv_fixed[("grid", 0.0, n)]
        _heatmap(ax, cv, cv.euclid, f"{run.label}, 0 kg, N = {cv.n_samples}: mean Euclidean error j2-5 [Nm]")
    run.savefig(fig, "fig4_cv_fixed_0kg")
    run.results["table_iii"] = {src: {str(p): run.cv_fixed[(src, p, n_max)].best for p in FIXED_PRESETS}
                                for src in TRAIN_SOURCES}


def _repeats(run: ProfileRun, name: str, r: int, lam: float) -> core.RepeatResult:
    q, tau, _, _ = run.sets[name]["train"]
    qt, taut, _, _ = run.sets[name]["test"]
    return core.table_ii_repeats(q, tau, qt, taut, core.ELMConfig(r, lam), run.cfg.table_ii_train_samples,
                                 run.cfg.table_ii_repeats)


def _table_ii(run: ProfileRun) -> None:
    """Table II (the paper's protocol on the grid sets; the same on the uniform sets)."""
    cfg = run.cfg
    n_max = max(cfg.cv_sample_sizes)
    run.progress(f"[{run.label}] Table II repeats")
    run.results["torque_goal_rows"], run.results["table_ii"] = [], {}
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            r, lam = core.PAPER_TABLE_III[p] if cfg.select == "table3" else run.cv_fixed[(src, p, n_max)].best
            run.t2[(src, p)] = t = _repeats(run, name, r, lam)
            run.results["table_ii"].setdefault(src, {})[str(p)] = {
                "mean": t.mean.tolist(), "var": t.var.tolist(), "R_lambda": [r, lam]}
            for j in core.JOINTS_2_5:
                run.results["torque_goal_rows"].append({
                    "source": src, "payload": p, "joint": j + 1, "ours": float(t.mean[j]),
                    "paper": core.PAPER_TABLE_II_MSE[p][j], "paper_tenth": core.PAPER_TABLE_II_MSE[p][j] / 10,
                    "floor": float(run.floors[name][j])})
            if cfg.select == "cv":   # the paper's Table III settings on our data, for comparison
                run.t2p[(src, p)] = _repeats(run, name, *core.PAPER_TABLE_III[p])
    if run.t2p:
        run.results["table_ii_paper_settings"] = {src: {str(p): run.t2p[(src, p)].mean.tolist() for p in FIXED_PRESETS}
                                                  for src in TRAIN_SOURCES}
    goals = {}
    for r in run.results["torque_goal_rows"]:
        goals.setdefault(r["source"], []).append(r["ours"] <= r["paper_tenth"] and r["ours"] <= 2 * r["floor"])
    run.results["torque_goals_met"] = {src: f"{sum(g)}/{len(g)}" for src, g in goals.items()}


def _cv_parameterised(run: ProfileRun) -> dict:
    """Fig 6 / Fig 7 CVs of the parameterised learners; returns their training rows per payload."""
    import matplotlib.pyplot as plt
    cfg, sets = run.cfg, run.sets
    run.progress(f"[{run.label}] CV parameterised learners (Fig 6, Fig 7)")
    train = {p: sets[n]["train"][:2] for p, n in TRAIN_SOURCES[cfg.parameterised_train].items()}
    run.results["parameterised_train"] = cfg.parameterised_train
    for n in cfg.cv_sample_sizes:
        qs, ts, ps = [], [], []
        for p, (q, tau) in train.items():
            idx = core.subsample(len(q), n, 23)
            qs.append(q[idx]), ts.append(tau[idx]), ps.append(np.full(len(idx), p))
        q_c, tau_c, p_c = np.concatenate(qs), np.concatenate(ts), np.concatenate(ps)
        x_ext = np.concatenate([q_c, p_c[:, None]], axis=1)
        run.fig6[("torque", n)] = core.cv_fast(x_ext, tau_c, cfg.cv)
        pcfg = core.CVConfig(cfg.cv.hidden_sizes, cfg.cv.lambdas, cfg.cv.n_folds, cfg.cv.seed,
                             cfg.cv.weight_scale, cfg.cv.bias_scale, score_outputs=(0,))
        run.fig6[("payload", n)] = core.cv_fast(np.concatenate([q_c, tau_c], axis=1), p_c, pcfg)
        run.fig7[n] = core.cv_model_space(q_c, p_c, tau_c, cfg.curve.specialist, cfg.generalist_hidden_sizes,
                                          cfg.cv.lambdas)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for i, n in enumerate(cfg.cv_sample_sizes[:2]):
        _heatmap(axes[i, 0], run.fig6[("torque", n)], run.fig6[("torque", n)].score,
                 f"{run.label}: Method I torque, N = {n}/payload: val MSE j2-5 [Nm^2]")
        _heatmap(axes[i, 1], run.fig6[("payload", n)], run.fig6[("payload", n)].score,
                 f"{run.label}: payload predictor, N = {n}/payload: val MSE [kg^2]")
    run.savefig(fig, "fig6_cv_parameterised")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, n in zip(axes, cfg.cv_sample_sizes[:2]):
        _heatmap(ax, run.fig7[n], run.fig7[n].score, f"{run.label}: Method II generalist, N = {n}/payload: val MSE j2-5")
    run.savefig(fig, "fig7_cv_model_space")
    run.results["fig6_fig7"] = {f"{k[0]}_{k[1]}": v.best for k, v in run.fig6.items()} | {
        f"model_space_{n}": v.best for n, v in run.fig7.items()}
    return train


_COLORS = {"method_I": "green", "method_II": "red", "linear_readout": "blue", "ls_identification": "purple",
           "nominal": "gray", "payload_elm": "green", "affine_inversion": "blue"}


def _curves(run: ProfileRun, train: dict) -> None:
    """Fig 8 / Fig 9: training-set-size curves of the parameterised learners and payload predictors."""
    import matplotlib.pyplot as plt
    cfg, sets, floors = run.cfg, run.sets, run.floors
    run.progress(f"[{run.label}] training-set-size curves (Fig 8, Fig 9)")
    evals = [core.EvalSet(name, *sets[name]["all"][:3]) for name in ("random_0_5kg", "random_5_10kg")]
    run.curves = curves = core.training_curves(train, evals, cfg.curve)
    run.results["curves"] = curves.to_json()
    sizes = np.array(curves.sizes)
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharex=True)
    for row, e in enumerate(evals):
        for col, j in enumerate(core.JOINTS_2_5):
            ax = axes[row, col]
            for m in core.TORQUE_METHODS:
                v = curves.torque_mse[m][e.name][:, :, j]
                mu, sd = v.mean(axis=1), v.std(axis=1)
                ax.plot(sizes, mu, "-o", ms=3, color=_COLORS[m], label=m)
                ax.fill_between(sizes, np.maximum(mu - sd, mu * 1e-3), mu + sd, color=_COLORS[m], alpha=0.15)
            ax.axhline(floors[e.name][j], color="k", ls=":", lw=1, label="noise floor")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{run.label}, {e.name}: joint {j + 1}", fontsize=9)
            if row == 1:
                ax.set_xlabel("training samples per payload")
            if col == 0:
                ax.set_ylabel("test MSE [Nm^2]")
    axes[0, 0].legend(fontsize=6)
    run.savefig(fig, "fig9_parameterised_torque")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for e, ls in zip(evals, ("-", "--")):
        for m in core.PAYLOAD_METHODS:
            v = curves.payload_mse[m][e.name]
            axes[0].errorbar(sizes, v.mean(axis=1), v.std(axis=1), ls=ls, marker="o", ms=3, color=_COLORS[m],
                             label=f"{m}, {e.name}")
    axes[0].set_xscale("log")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("training samples per payload")
    axes[0].set_ylabel("payload MSE [kg^2]")
    axes[0].set_title(run.label)
    axes[0].legend(fontsize=7)
    for e, c in zip(evals, ("green", "red")):
        t, p_elm, p_inv = curves.payload_scatter[e.name]
        axes[1].scatter(t, p_elm, s=1, color=c, alpha=0.3, label=f"payload_elm, {e.name}")
        axes[1].scatter(t, p_inv, s=1, color="blue" if c == "green" else "purple", alpha=0.3,
                        label=f"affine_inversion, {e.name}")
    axes[1].plot([0, 10], [0, 10], "k:", lw=1)
    axes[1].set_xlabel("true payload [kg]")
    axes[1].set_ylabel("predicted payload [kg] (largest N, last trial)")
    axes[1].set_title(run.label)
    axes[1].legend(fontsize=7)
    run.savefig(fig, "fig8_payload_prediction")
    last = len(sizes) - 1
    run.payload_rmse = {m: {e.name: float(np.mean(np.sqrt(curves.payload_mse[m][e.name][last]))) for e in evals}
                        for m in core.PAYLOAD_METHODS}
    run.results["payload_rmse_kg_by_method"] = run.payload_rmse
    run.results["payload_rmse_kg"] = run.payload_rmse["payload_elm"]
    run.results["payload_goals_met"] = {m: [run.payload_rmse[m]["random_0_5kg"] <= 0.1,
                                            run.payload_rmse[m]["random_5_10kg"] <= 0.5]
                                        for m in ("payload_elm", "affine_inversion")}


# ----------------------------------------------------------------------------------------------------
# Markdown: every table has one row (or column group) per profile
# ----------------------------------------------------------------------------------------------------
def _fmt(v, digits=4):
    return "nan" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def _score_at(cv: core.CVResult, r, lam) -> float:
    if r in cv.hidden_sizes and any(abs(l - lam) <= 1e-12 * lam for l in cv.lambdas):
        j = [i for i, l in enumerate(cv.lambdas) if abs(l - lam) <= 1e-12 * lam][0]
        return float(cv.score[cv.hidden_sizes.index(r), j])
    return float("nan")


def _images(runs: dict, name: str, fig_link: str) -> str:
    return " ".join(f"![{name} {lab}]({fig_link}/{r.fig(name)})" for lab, r in runs.items())


def _md_datasets(runs: dict) -> list[str]:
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
                       f"{_fmt(s['dev_rms_settled'][1], 3)} / {_fmt(s['dev_rms_unsettled'][1], 3)} | "
                       f"`{s['content_hash'][:12]}` |")
    return out


def _md_noise_floor(runs: dict) -> list[str]:
    out = ["", "## Noise floor", "",
           "### |tau - tau_static| of the recorded rows", "",
           "Per-joint mean of (tau - tau_static)^2 on the test split [Nm^2] (tau_static: the exact static torque of "
           "the simulator's arm at the recorded posture): the MSE of a perfect static model against the recorded "
           "torque, in the units of Table II.", "",
           "| dataset | profile | " + " | ".join(JOINT_NAMES) + " |", "|---|---|" + "---|" * 6]
    for n in PRESETS:
        for lab, r in runs.items():
            out.append(f"| {n} | {lab} | " + " | ".join(_fmt(v, 3) for v in r.floors[n]) + " |")
    out += ["", "Gravity-side bias: per-joint mean of (tau - tau_static) x sign(tau_static) over the rows used [Nm] "
            "(negative: the recorded torque is smaller in magnitude than the static torque, positive: larger; the "
            "uniform sets):", "",
            "| dataset | profile | " + " | ".join(JOINT_NAMES) + " |", "|---|---|" + "---|" * 6]
    for n in UNIFORM_PRESETS.values():
        for lab, r in runs.items():
            out.append(f"| {n} | {lab} | " + " | ".join(_fmt(v, 3) for v in r.bias[n]) + " |")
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
                out.append(f"| {lab} | {name} | " + " | ".join(_fmt(v, 3) for v in b[key]) + " |")
            out.append(f"| {lab} | band std^2 [Nm^2] | " + " | ".join(_fmt(v * v, 3) for v in b["band_std_rms_nm"]) + " |")
        out += ["", "Settled fraction of the band's samples: " + ", ".join(
            f"{lab} {b['settled_fraction']:.1%} ({b['wall_s']:.0f} s)" for lab, b in banded.items()) + "."]
    return out


def _md_table_iii(runs: dict) -> list[str]:
    cfg = next(iter(runs.values())).cfg
    n_max = max(cfg.cv_sample_sizes)
    out = ["", "## Table III: ELM parameters (5-fold CV)", "",
           f"Best (R, lambda) by mean validation MSE of joints 2-5 at N = {n_max}; grid R in "
           f"{list(cfg.cv.hidden_sizes)}, lambda in {cfg.cv.lambdas[0]:.0e}..{cfg.cv.lambdas[-1]:.0e}. Grid postures: "
           "the paper's fixed_* sets; uniform postures: the uniform_* sets.", "",
           "| | profile | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|",
           "| hidden / lambda | paper | " + " | ".join("{} / {:.0e}".format(*core.PAPER_TABLE_III[p])
                                                  for p in FIXED_PRESETS) + " |"]
    for src in TRAIN_SOURCES:
        for lab, r in runs.items():
            cv = {p: r.cv_fixed[(src, p, n_max)] for p in FIXED_PRESETS}
            out += [f"| {src}: best hidden / lambda | {lab} | " + " | ".join(
                        "{} / {:.0e}".format(*cv[p].best) for p in FIXED_PRESETS) + " |",
                    f"| {src}: CV MSE j2-5 at best | {lab} | " + " | ".join(
                        _fmt(np.nanmin(cv[p].score), 3) for p in FIXED_PRESETS) + " |",
                    f"| {src}: CV MSE j2-5 at paper's choice | {lab} | " + " | ".join(
                        _fmt(_score_at(cv[p], *core.PAPER_TABLE_III[p]), 3) for p in FIXED_PRESETS) + " |"]
    return out


def _md_fig4(runs: dict, fig_link: str) -> list[str]:
    return ["", "## Fig 4: CV of the fixed-payload ELM, 0 kg, grid postures", "",
            _images(runs, "fig4_cv_fixed_0kg", fig_link), "",
            "Mean Euclidean validation error over joints 2-5 [Nm], one figure per profile ("
            + ", ".join(runs) + ")."]


def _md_table_ii(runs: dict) -> list[str]:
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
                f"{core.PAPER_TABLE_II_MSE[p][j]:.4g} ({core.PAPER_TABLE_II_VAR[p][j]:.4g})" for p in FIXED_PRESETS) + " |")
            for lab, r in runs.items():
                out.append(f"| {j + 1} | {lab} | " + " | ".join(
                    f"{_fmt(r.t2[(src, p)].mean[j], 3)} ({_fmt(r.t2[(src, p)].var[j], 2)})" for p in FIXED_PRESETS) + " |")
        band_cols = [lab for lab, r in runs.items() if r.band]
        out += ["", f"Joints 2-5, {src} postures, against the paper and the noise floors: ours / paper; ours / floor "
                "(floor: MSE of tau - tau_static on the same test split); ours / band std^2 (the friction band's "
                "unpredictable part, 0 kg):", "",
                "| payload | joint | " + " | ".join(
                    f"{lab}: ours | {lab}: / paper | {lab}: / floor" + (f" | {lab}: / band^2" if lab in band_cols else "")
                    for lab in runs) + " |",
                "|---|---|" + "".join("---|---|---|" + ("---|" if lab in band_cols else "") for lab in runs)]
        for p, name in TRAIN_SOURCES[src].items():
            for j in core.JOINTS_2_5:
                cells = []
                for lab, r in runs.items():
                    ours, floor = r.t2[(src, p)].mean[j], r.floors[name][j]
                    cells += [_fmt(ours, 3), _fmt(ours / core.PAPER_TABLE_II_MSE[p][j], 3),
                              _fmt(ours / floor if floor > 0 else float("nan"), 3)]
                    if lab in band_cols:
                        b2 = r.band["band_std_rms_nm"][j] ** 2
                        cells.append(_fmt(ours / b2 if b2 > 0 else float("nan"), 3))
                out.append(f"| {p:g} kg | {j + 1} | " + " | ".join(cells) + " |")
    if first.t2p:
        out += ["", "Same protocol with the paper's Table III settings (0/1 kg: R = 500, 3/5 kg: R = 750, "
                "lambda = 1e-5), joints 2-5 [Nm^2]:", "",
                "| postures | joint | profile | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|---|"]
        for src in TRAIN_SOURCES:
            for j in core.JOINTS_2_5:
                for lab, r in runs.items():
                    out.append(f"| {src} | {j + 1} | {lab} | " + " | ".join(
                        _fmt(r.t2p[(src, p)].mean[j], 3) for p in FIXED_PRESETS) + " |")
    return out


def _md_fig6_fig7(runs: dict, fig_link: str) -> list[str]:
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
                out.append(f"| {label} | {n} | {lab} | {cv.best[0]} | {cv.best[1]:.0e} | {_fmt(np.nanmin(cv.score), 3)} "
                           f"| {paper[0]} / {paper[1]:.0e} | {_fmt(_score_at(cv, *paper), 3)} |")
    out += ["", _images(runs, "fig6_cv_parameterised", fig_link), "", _images(runs, "fig7_cv_model_space", fig_link)]
    return out


def _md_fig8(runs: dict, fig_link: str) -> list[str]:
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
    for m in core.PAYLOAD_METHODS:
        for lab, r in runs.items():
            out.append(f"| {m} | {lab} | " + " | ".join(_fmt(r.payload_rmse[m][s], 3)
                                                        for s in ("random_0_5kg", "random_5_10kg")) + " |")
    out += ["", _images(runs, "fig8_payload_prediction", fig_link)]
    return out


def _md_fig9(runs: dict, fig_link: str) -> list[str]:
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
        for m in core.TORQUE_METHODS:
            for lab, r in runs.items():
                v = r.curves.torque_mse[m][s][:, :, list(core.JOINTS_2_5)].mean(axis=2).mean(axis=1)
                out.append(f"| {m} | {s} | {lab} | " + " | ".join(_fmt(x, 3) for x in v) + " |")
        for lab, r in runs.items():
            out.append(f"| floor | {s} | {lab} | " + " | ".join(
                [_fmt(float(np.mean(r.floors[s][list(core.JOINTS_2_5)])), 3)] * len(sizes)) + " |")
    out += ["", _images(runs, "fig9_parameterised_torque", fig_link)]
    return out


def _paper_ratio(r: ProfileRun, src="grid") -> dict:
    """Ratios ours / paper of Table II, joints 2-5: median, min, max over the 16 cells."""
    v = np.array([x["ours"] / x["paper"] for x in r.results["torque_goal_rows"] if x["source"] == src])
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def _times(r: float) -> str:
    """A ratio ours / paper in words: "12x below" / "3.4x above"."""
    return f"{1 / r:.3g}x below" if r < 1 else f"{r:.3g}x above"


def _joints(v, digits=3, js=range(6)) -> str:
    return " / ".join(_fmt(v[j], digits) for j in js)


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
    for lab, r in runs.items():
        g, u = _paper_ratio(r, "grid"), _paper_ratio(r, "uniform")
        fl = r.floors["uniform_0kg"]
        out.append(
            f"* **{lab}: Table II against the paper.** Ours / paper over the 16 (payload, joint) cells of joints 2-5: "
            f"median {g['median']:.3g} ({_times(g['median'])} the paper; range {g['min']:.3g}..{g['max']:.3g}) on grid "
            f"postures, {u['median']:.3g} ({_times(u['median'])}; {u['min']:.3g}..{u['max']:.3g}) on uniform postures. "
            f"Noise floor of uniform_0kg, joints 2/3: {fl[1]:.3g} / {fl[2]:.3g} Nm^2 (RMS {np.sqrt(fl[1]):.3g} / "
            f"{np.sqrt(fl[2]):.3g} Nm); the paper's Table II at 0 kg: {core.PAPER_TABLE_II_MSE[0.0][1]} / "
            f"{core.PAPER_TABLE_II_MSE[0.0][2]} Nm^2.")
    frict = {lab: r for lab, r in runs.items() if has_friction(r.manifests[PRESETS[0]])}
    for lab, r in runs.items():
        if lab in frict:
            continue
        fl = r.floors["uniform_0kg"]
        t2 = r.t2[("uniform", 0.0)].mean
        out.append(
            f"* **{lab}: no friction, exact torques.** Its targets differ from the exact static torque only by the "
            f"settle tolerance: the floor is {np.sqrt(fl[1]) * 1e3:.2g} mNm RMS on joint 2 "
            f"(uniform_0kg), so Table II on {lab} ({t2[1]:.3g} Nm^2 on joint 2, uniform, 0 kg: "
            f"{t2[1] / fl[1]:.3g}x the floor) measures the ELM's own approximation error, not noise; it keeps falling "
            "with larger R and smaller lambda (the CV choice sits at the edge of the grid).")
    for lab, r in frict.items():
        b, prof = r.band, (r.manifests[PRESETS[0]].get("robot") or {}).get("profile") or {}
        bias, fl = r.bias["uniform_0kg"], r.floors["uniform_0kg"]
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
        out.append(text)
        below = [j + 1 for j in range(1, 5) if t2u[j] < fl[j]]
        out.append(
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
        if prof:
            gain = np.abs(prof.get("torque_gain_error", [0] * 6))
            tmax = max(abs(r.sets["uniform_0kg"]["all"][1][:, 1]).max(), 1e-9)
            out.append(
                f"* **Sensing on {lab}.** Torque noise std {_joints(prof.get('torque_noise_std_nm', [np.nan] * 6), 2, range(3))} "
                f"Nm on joints 1-3 through a {prof.get('torque_filter_hz', 0):g} Hz filter, quantum "
                f"{prof.get('torque_quantum_nm', [np.nan])[0]:g} Nm, offsets up to "
                f"{max(abs(v) for v in prof.get('torque_offset_nm', [0])):.2g} Nm, gain error up to {gain.max():.2%} "
                f"({gain[1] * tmax:.2g} Nm on joint 2 at its largest torque of uniform_0kg, {tmax:.3g} Nm). Offsets and "
                "gain are systematic and learnable; the noise averages over the settle window and shows as the "
                "noise-only width above, small against the band on the gravity-loaded joints.")
        cells = [x for x in r.results["torque_goal_rows"] if 0.5 <= x["ours"] / x["paper"] <= 2]
        t2j = {j: [r.t2[("grid", p)].mean[j] for p in FIXED_PRESETS] for j in (0, 5)}
        out.append(
            f"* **Where {lab} comes close to the paper.** The paper's Gazebo UR5 had joint friction too: its Table II "
            "MSEs of joints 2-4 (0.03-0.7 Nm^2) and its Table IV thresholds (joint 1: 4.5-6 Nm, joint 2: 2.7-6 Nm) "
            f"are of the order of a friction band. {len(cells)} of the 32 cells of joints 2-5 (grid and uniform) "
            f"are within a factor 2 of the paper. The joints without gravity torque: joint 1 on the grid "
            f"{_joints(t2j[0], 3, range(4))} Nm^2 (0/1/3/5 kg; paper {_joints(core.PAPER_TABLE_II_MSE[0.0], 3, [0])}.."
            f"{_joints(core.PAPER_TABLE_II_MSE[5.0], 3, [0])}), joint 6 {_joints(t2j[5], 3, range(4))} Nm^2 (paper "
            f"0.73-0.92).")
    out.append(_unsettled_bullet(runs))
    for lab, r in runs.items():
        v, c = r.payload_rmse, r.curves
        last = len(c.sizes) - 1
        tm = {m: {s: float(c.torque_mse[m][s][last][:, list(core.JOINTS_2_5)].mean()) for s in ("random_0_5kg", "random_5_10kg")}
              for m in ("method_I", "method_II", "linear_readout", "nominal")}
        out.append(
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
    out.append(
        "* **Grid vs uniform postures.** Every fixed_* and random_* set holds a 5^6 grid of commanded postures (5 "
        "values per joint, drawn per set: the random sets use other values than the fixed ones). The paper's Table II "
        "protocol splits one grid in halves, so its test postures lie on the training grid's values; an ELM trained "
        "on a grid is accurate at those values and poor between them. On uniform postures the same protocol tests "
        "between training postures, as a hand-guided arm needs.")
    out.append(
        "* **Grids of the CV.** The paper's figures give no axes in its text; the CV grids here (R 50..2000, lambda "
        "1e-9..1e-1) are ours, so the Fig 4/6/7 equivalents compare with the paper in the selected settings and the "
        "error levels only.")
    return out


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


# ----------------------------------------------------------------------------------------------------
# The whole report
# ----------------------------------------------------------------------------------------------------
def generate(data_root, out_md, cfg: ReportConfig = ReportConfig(), progress=print, title_note: str = "",
             profiles: Sequence[str] | None = None, payload_json=None, command: str = "",
             band_fn: Callable | None = None) -> dict:
    """Read the ten datasets (of each profile: data_root/<profile>/<preset>; without profiles:
    data_root/<preset>), run every experiment, write out_md, its figures and
    figures/learning_results.json. payload_json: a bench_payload JSON to render as the payload
    estimation section (lab.payload_report; the benchmark's output, when kept beside it as the same
    name with .log, explains a profile missing there). Returns the results record: without profiles, that of the
    one profile; with, {"profiles": {profile: record}}."""
    t0 = time.monotonic()
    root, out_md = Path(data_root), Path(out_md)
    fig_dir = out_md.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    if profiles:
        roots = {p: root / p for p in profiles}
        suffix = {p: f"_{p}" for p in profiles}
    else:
        label = profile_name(ds.read_manifest(root / PRESETS[0])) or root.name
        roots, suffix = {label: root}, {label: ""}
    payload = json.loads(Path(payload_json).read_text()) if payload_json else None    # fails before the work
    runs = {lab: compute_profile(lab, r, cfg, fig_dir, suffix[lab], progress, band_fn) for lab, r in roots.items()}
    lines = render(runs, cfg, command or _command(data_root, out_md, cfg, profiles, payload_json), title_note,
                   payload, fig_dir, time.monotonic() - t0,
                   payload_log=Path(payload_json).with_suffix(".log") if payload_json else None)
    out_md.write_text("\n".join(lines))
    record = {lab: r.results for lab, r in runs.items()}
    (fig_dir / "learning_results.json").write_text(json.dumps(record if profiles else next(iter(record.values())),
                                                              indent=1, default=float))
    return {"profiles": record} if profiles else next(iter(record.values()))


def _command(data_root, out_md, cfg: ReportConfig, profiles, payload_json) -> str:
    parts = ["python -m lab.trainer report"]
    if profiles:
        parts.append(f"--profiles {','.join(profiles)}")
    parts += [f"--data {data_root}", f"--out {out_md}"]
    if cfg.select != "table3":
        parts.append(f"--select {cfg.select}")
    if cfg.table_ii_repeats != 10:
        parts.append(f"--repeats {cfg.table_ii_repeats}")
    if cfg.curve.n_trials != 10:
        parts.append(f"--trials {cfg.curve.n_trials}")
    if tuple(cfg.curve.train_sizes_per_payload) != core.TRAIN_SIZES:
        parts.append("--sizes " + ",".join(map(str, cfg.curve.train_sizes_per_payload)))
    if cfg.unsettled != "auto":
        parts.append(f"--unsettled {cfg.unsettled}")
    if payload_json:
        parts.append(f"--payload-json {payload_json}")
    return " ".join(parts)


def _last_error(log: Path) -> str:
    """The last line of a log that names an exception ("...Error: ..."), or ""."""
    if not log.exists():
        return ""
    lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if "Error: " in ln]
    return lines[-1] if lines else ""


def render(runs: dict, cfg: ReportConfig, command: str, title_note: str = "", payload: dict | None = None,
           fig_dir: Path | None = None, wall_s: float = 0.0, fig_link: str = "figures",
           payload_log: Path | None = None) -> list[str]:
    """The markdown lines of the report of the given profile runs. payload: bench_payload's JSON; a
    profile missing there is named, with the last error of payload_log (the benchmark's output)."""
    labels = list(runs)
    out = [f"# Learning results: {' and '.join(f'`{l}`' for l in labels)} robot profile{'s' if len(labels) > 1 else ''}", ""]
    if any(r.synthetic for r in runs.values()):
        out += ["> **SYNTHETIC DATA.** At least one dataset was generated by `lab.fixtures.make_synthetic_dataset` "
                "(nominal static torque + Gaussian noise). These numbers test the pipeline; they are not results of "
                "the simulated UR5.", ""]
    if title_note:
        out += [title_note, ""]
    load = os.getloadavg()[0]
    out += ["The paper's learning experiments (Sec. V: Tables II and III, Fig 4 and 6-9) on datasets recorded from "
            "the simulator, one robot profile per column group or row: `ideal` is a rigid-body arm with exact "
            "torques; `ur5` adds the published joint friction with stiction, current-based torque sensing (gain "
            "error, offset, noise, quantisation, 20 Hz filter), the encoder and 4 ms latency, with its retuned PID "
            "(shared/ur5/profiles.py). Datasets: `deploy/datasets.sh --profile P` into data/P/. docs/learning.md "
            "describes the learners; docs/handling_results.md and docs/benchmarks.md the other results.", "",
            f"Regenerate: `{command}`.", "",
            f"Settings: Table II {cfg.table_ii_repeats} repeats of N = {cfg.table_ii_train_samples}; CV at N in "
            f"{list(cfg.cv_sample_sizes)}; Fig 8/9 sizes {list(cfg.curve.train_sizes_per_payload)} per payload, "
            f"{cfg.curve.n_trials} trials; Table II uses the {'CV' if cfg.select == 'cv' else 'paper Table III'} "
            f"settings; unsettled rows: `{cfg.unsettled}` (" + ", ".join(
                f"{l}: {'kept' if r.keep_unsettled else 'dropped'}" for l, r in runs.items()) + "). Computed on "
            f"{os.cpu_count()} CPU cores shared with other work (load average {load:.1f} at the end); wall time "
            + ", ".join(f"{l} {r.wall_s:.0f} s" for l, r in runs.items()) + "."]
    out += _md_datasets(runs)
    out += _md_noise_floor(runs)
    out += _md_table_iii(runs)
    out += _md_fig4(runs, fig_link)
    out += _md_table_ii(runs)
    out += _md_fig6_fig7(runs, fig_link)
    out += _md_fig8(runs, fig_link)
    out += _md_fig9(runs, fig_link)
    out += ["", *payload_section(payload, labels, fig_dir, fig_link, payload_log)]
    out += discussion(runs)
    out += ["", f"_Generated in {wall_s:.0f} s._", ""]
    return out


PAYLOAD_BEGIN, PAYLOAD_END = "<!-- payload-estimation -->", "<!-- /payload-estimation -->"


def payload_section(payload: dict | None, labels, fig_dir: Path | None = None, fig_link: str = "figures",
                    payload_log: Path | None = None) -> list[str]:
    """The payload-estimation section between its markers (splice_payload replaces it in place)."""
    out = [PAYLOAD_BEGIN]
    if payload:
        from lab.payload_report import render as render_payload
        out += [render_payload(payload, fig_dir or Path("figures"), fig_link).rstrip("\n")]
        missing = [lab for lab in labels if lab not in payload]
        if missing:
            out += ["", "No payload-estimation result for " + ", ".join(f"`{m}`" for m in missing)
                    + ": the benchmark stopped on " + ("this profile" if len(missing) == 1 else "these profiles")
                    + (f" (the last error of its log, {payload_log.name}: `{_last_error(payload_log)}`)"
                       if payload_log and _last_error(payload_log) else "") + "."]
    else:
        out += ["## Payload estimation", "", "Not in this report: `python -m benchmarks.bench_payload --json "
                "docs/figures/bench_payload.json` measures it and `python -m lab.payload_report --json "
                "docs/figures/bench_payload.json --results docs/results.md` writes it here."]
    return out + [PAYLOAD_END]


def splice_payload(results_md, payload_json, fig_link: str = "figures") -> None:
    """Replace the payload-estimation section of a written report with bench_payload's JSON, leaving
    the rest (whose recomputation takes the full report's time) as it is."""
    path, pj = Path(results_md), Path(payload_json)
    text = path.read_text()
    if PAYLOAD_BEGIN not in text or PAYLOAD_END not in text:
        raise ValueError(f"{path} has no payload-estimation markers: regenerate it with lab.trainer report")
    payload = json.loads(pj.read_text())
    head, rest = text.split(PAYLOAD_BEGIN, 1)
    _, tail = rest.split(PAYLOAD_END, 1)
    section = payload_section(payload, list(payload), path.parent / fig_link, fig_link, pj.with_suffix(".log"))
    path.write_text(head + "\n".join(section) + tail)


def make_synthetic_presets(root, noise_std_nm=0.01, seed=0, values_per_joint=5) -> None:
    """SYNTHETIC stand-ins for the ten presets, posture kinds as the collector's: grids of
    values_per_joint^6 postures (one grid for the fixed payloads, others for the random payloads) and
    as many uniform postures per uniform_* set."""
    from lab.fixtures import make_synthetic_dataset
    from shared.workspace import grid_postures, uniform_postures
    root = Path(root)
    grid = grid_postures(values_per_joint, seed=seed)
    for i, (p, name) in enumerate(FIXED_PRESETS.items()):
        make_synthetic_dataset(root / name, grid, p, noise_std_nm, seed=seed + 1 + i)
    for i, (p, name) in enumerate(UNIFORM_PRESETS.items()):
        make_synthetic_dataset(root / name, uniform_postures(len(grid), seed=seed + 10 + i), p,
                               noise_std_nm, seed=seed + 20 + i)
    rng = np.random.default_rng(seed + 100)
    for k, (name, lo, hi) in enumerate((("random_0_5kg", 0.0, 5.0), ("random_5_10kg", 5.0, 10.0))):
        q = grid_postures(values_per_joint, seed=seed + 200 + k)
        make_synthetic_dataset(root / name, q, rng.uniform(lo, hi, len(q)), noise_std_nm,
                               seed=seed + 300 + k)
