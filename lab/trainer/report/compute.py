"""One robot profile's experiments for the report: every number the markdown and the figures show,
kept in a ``ProfileRun`` (the figures are drawn by lab.trainer.report.figures as the numbers come)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from lab.trainer.config import JOINTS_2_5, CVConfig, ELMConfig
from lab.trainer.curves import PAYLOAD_METHODS, CurveResult, EvalSet, training_curves
from lab.trainer.cv import cv_fast
from lab.trainer.fit import RepeatResult, noise_floor, subsample, table_ii_repeats
from lab.trainer.model_space import cv_model_space
from lab.trainer.report import figures
from lab.trainer.report.config import EVAL_SETS, FIXED_PRESETS, PRESETS, TRAIN_SOURCES, ReportConfig
from lab.trainer.report.datasets import keep_unsettled, load_split, sag_bias
from lab.trainer.report.paper import PAPER_TABLE_II_MSE, PAPER_TABLE_III
from shared import dataset as ds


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
    curves: CurveResult | None = None
    payload_rmse: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    wall_s: float = 0.0

    def fig(self, name: str) -> str:
        """The file name of the figure name of this profile (in fig_dir)."""
        return f"{name}{self.fig_suffix}.png"


def compute_profile(label: str, root, cfg: ReportConfig, fig_dir, fig_suffix: str = "", progress=print,
                    band_fn: Callable | None = None) -> ProfileRun:
    """Every experiment of the report on the ten datasets under root (one robot profile).

    band_fn(profile, postures, repeats) -> dict | None: the friction band of the profile named label
    (default lab.friction_band.band, called when cfg.band_postures > 0 and the data come from the
    simulator; a band_fn given is called whenever cfg.band_postures > 0)."""
    figures.use_agg()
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
    figures.fig4(run)
    _table_ii(run)
    train = _cv_parameterised(run)
    figures.fig6_fig7(run)
    _curves(run, train)
    figures.fig8_fig9(run)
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
        run.floors[n] = noise_floor(tau, ts)
        run.bias[n] = sag_bias(*(run.sets[n]["all"][i] for i in (1, 3)))


def _cv_fixed(run: ProfileRun) -> None:
    """CV for fixed payloads (Fig 4 and Table III), on the grid sets and on the uniform sets."""
    cfg, sets = run.cfg, run.sets
    run.progress(f"[{run.label}] CV fixed payloads (Fig 4, Table III)")
    n_max = max(cfg.cv_sample_sizes)
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            q, tau, _, _ = sets[name]["train"]
            for n in cfg.cv_sample_sizes:
                if n != n_max and (p != 0.0 or src != "grid"):
                    continue
                idx = subsample(len(q), n, 11)
                run.cv_fixed[(src, p, n)] = cv_fast(q[idx], tau[idx], cfg.cv)
    run.results["table_iii"] = {src: {str(p): run.cv_fixed[(src, p, n_max)].best for p in FIXED_PRESETS}
                                for src in TRAIN_SOURCES}


def _repeats(run: ProfileRun, name: str, r: int, lam: float) -> RepeatResult:
    q, tau, _, _ = run.sets[name]["train"]
    qt, taut, _, _ = run.sets[name]["test"]
    return table_ii_repeats(q, tau, qt, taut, ELMConfig(r, lam), run.cfg.table_ii_train_samples,
                                 run.cfg.table_ii_repeats)


def _table_ii(run: ProfileRun) -> None:
    """Table II (the paper's protocol on the grid sets; the same on the uniform sets)."""
    cfg = run.cfg
    n_max = max(cfg.cv_sample_sizes)
    run.progress(f"[{run.label}] Table II repeats")
    run.results["torque_goal_rows"], run.results["table_ii"] = [], {}
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            r, lam = PAPER_TABLE_III[p] if cfg.select == "table3" else run.cv_fixed[(src, p, n_max)].best
            run.t2[(src, p)] = t = _repeats(run, name, r, lam)
            run.results["table_ii"].setdefault(src, {})[str(p)] = {
                "mean": t.mean.tolist(), "var": t.var.tolist(), "R_lambda": [r, lam]}
            for j in JOINTS_2_5:
                run.results["torque_goal_rows"].append({
                    "source": src, "payload": p, "joint": j + 1, "ours": float(t.mean[j]),
                    "paper": PAPER_TABLE_II_MSE[p][j], "paper_tenth": PAPER_TABLE_II_MSE[p][j] / 10,
                    "floor": float(run.floors[name][j])})
            if cfg.select == "cv":   # the paper's Table III settings on our data, for comparison
                run.t2p[(src, p)] = _repeats(run, name, *PAPER_TABLE_III[p])
    if run.t2p:
        run.results["table_ii_paper_settings"] = {src: {str(p): run.t2p[(src, p)].mean.tolist() for p in FIXED_PRESETS}
                                                  for src in TRAIN_SOURCES}
    goals = {}
    for r in run.results["torque_goal_rows"]:
        goals.setdefault(r["source"], []).append(r["ours"] <= r["paper_tenth"] and r["ours"] <= 2 * r["floor"])
    run.results["torque_goals_met"] = {src: f"{sum(g)}/{len(g)}" for src, g in goals.items()}


def _cv_parameterised(run: ProfileRun) -> dict:
    """Fig 6 / Fig 7 CVs of the parameterised learners; returns their training rows per payload."""
    cfg, sets = run.cfg, run.sets
    run.progress(f"[{run.label}] CV parameterised learners (Fig 6, Fig 7)")
    train = {p: sets[n]["train"][:2] for p, n in TRAIN_SOURCES[cfg.parameterised_train].items()}
    run.results["parameterised_train"] = cfg.parameterised_train
    for n in cfg.cv_sample_sizes:
        qs, ts, ps = [], [], []
        for p, (q, tau) in train.items():
            idx = subsample(len(q), n, 23)
            qs.append(q[idx]), ts.append(tau[idx]), ps.append(np.full(len(idx), p))
        q_c, tau_c, p_c = np.concatenate(qs), np.concatenate(ts), np.concatenate(ps)
        x_ext = np.concatenate([q_c, p_c[:, None]], axis=1)
        run.fig6[("torque", n)] = cv_fast(x_ext, tau_c, cfg.cv)
        pcfg = CVConfig(cfg.cv.hidden_sizes, cfg.cv.lambdas, cfg.cv.n_folds, cfg.cv.seed,
                        cfg.cv.weight_scale, cfg.cv.bias_scale, score_outputs=(0,))
        run.fig6[("payload", n)] = cv_fast(np.concatenate([q_c, tau_c], axis=1), p_c, pcfg)
        run.fig7[n] = cv_model_space(q_c, p_c, tau_c, cfg.curve.specialist, cfg.generalist_hidden_sizes,
                                     cfg.cv.lambdas)
    run.results["fig6_fig7"] = {f"{k[0]}_{k[1]}": v.best for k, v in run.fig6.items()} | {
        f"model_space_{n}": v.best for n, v in run.fig7.items()}
    return train


def _curves(run: ProfileRun, train: dict) -> None:
    """Fig 8 / Fig 9: training-set-size curves of the parameterised learners and payload predictors."""
    run.progress(f"[{run.label}] training-set-size curves (Fig 8, Fig 9)")
    evals = [EvalSet(name, *run.sets[name]["all"][:3]) for name in EVAL_SETS]
    run.curves = curves = training_curves(train, evals, run.cfg.curve)
    run.results["curves"] = curves.to_json()
    last = len(curves.sizes) - 1
    run.payload_rmse = {m: {e.name: float(np.mean(np.sqrt(curves.payload_mse[m][e.name][last]))) for e in evals}
                        for m in PAYLOAD_METHODS}
    run.results["payload_rmse_kg_by_method"] = run.payload_rmse
    run.results["payload_rmse_kg"] = run.payload_rmse["payload_elm"]
    run.results["payload_goals_met"] = {m: [run.payload_rmse[m]["random_0_5kg"] <= 0.1,
                                            run.payload_rmse[m]["random_5_10kg"] <= 0.5]
                                        for m in ("payload_elm", "affine_inversion")}
