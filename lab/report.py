"""docs/results.md from the ten datasets: Tables II/III, Fig 4, 6, 7, 8, 9 equivalents, the discussion.

The computation is the trainer's (lab/trainer/core.py); this module reads the datasets, runs the
experiments section by section and writes markdown + PNG (matplotlib, Agg backend).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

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


@dataclass(frozen=True)
class ReportConfig:
    """What the report computes; defaults are the paper's protocol."""

    table_ii_repeats: int = 10
    table_ii_train_samples: int = 5000
    cv_sample_sizes: tuple[int, ...] = (1000, 7500)
    curve: core.CurveConfig = core.CurveConfig()
    select: str = "table3"          # "table3" (paper's Table III) or "cv" (our CV choice) for Table II
    cv: core.CVConfig = core.CVConfig()
    # Training postures of the parameterised learners and the payload predictor (Fig 6-9): "uniform"
    # (uniform_* sets, our default) or "grid" (the paper's fixed_* sets).
    parameterised_train: str = "uniform"

    def __post_init__(self):
        if self.select not in ("table3", "cv"):
            raise ValueError(f"select must be 'table3' or 'cv', got {self.select!r}")
        if self.parameterised_train not in TRAIN_SOURCES:
            raise ValueError(f"parameterised_train must be one of {list(TRAIN_SOURCES)}, got "
                             f"{self.parameterised_train!r}")
        if self.table_ii_repeats < 1 or self.table_ii_train_samples < 2:
            raise ValueError("table_ii_repeats >= 1 and table_ii_train_samples >= 2 required")


def load_split(path):
    """Train/test/all arrays of the *settled* rows (q, tau, payload, tau_static); out["n_unsettled"]:
    rows dropped because the settle criterion was not met (not an equilibrium: e.g. torque saturation
    at heavy payloads), which no static model can predict."""
    data = ds.read_dataset(path)
    settled = np.asarray(data["settled"], bool)
    n_unsettled = int((~settled).sum())
    data = ds.select(data, settled)
    out = {"n_unsettled": n_unsettled}
    for split in ds.SPLITS:
        d = ds.select(data, data["split"] == split)
        out[split] = (ds.get_q(d), ds.get_tau(d), np.asarray(d["payload_kg"], float), ds.get_tau_static(d))
    out["all"] = (ds.get_q(data), ds.get_tau(data), np.asarray(data["payload_kg"], float), ds.get_tau_static(data))
    return out


def _fmt(v, digits=4):
    return "nan" if not np.isfinite(v) else f"{v:.{digits}g}"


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


@dataclass
class _Run:
    """What the sections of one report share: inputs, the markdown lines and the results record."""
    cfg: ReportConfig
    sets: dict
    fig_dir: Path
    progress: object
    lines: list
    results: dict
    floors: dict | None = None
    cv_fixed: dict | None = None

    def add(self, *lines):
        self.lines.extend(lines)

    def savefig(self, fig, name):
        import matplotlib.pyplot as plt
        fig.tight_layout()
        fig.savefig(self.fig_dir / name, dpi=120)
        plt.close(fig)


def generate(data_root, out_md, cfg: ReportConfig = ReportConfig(), progress=print,
             title_note: str = "") -> dict:
    """Read the ten datasets under data_root, run every experiment, write out_md, its figures and
    figures/learning_results.json; returns the results record."""
    import matplotlib
    matplotlib.use("Agg")
    t0 = time.monotonic()
    root, out_md = Path(data_root), Path(out_md)
    fig_dir = out_md.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    sets = {name: load_split(root / name) for name in PRESETS}
    hashes = {name: ds.manifest_hash(root / name) for name in PRESETS}
    synthetic = any(ds.read_manifest(root / n).get("config", {}).get("synthetic") for n in PRESETS)
    run = _Run(cfg, sets, fig_dir, progress, [], {"hashes": hashes, "synthetic": synthetic})
    _header(run, hashes, synthetic, title_note)
    _noise_floor(run)
    _cv_fixed(run)
    _table_ii(run)
    train = _cv_parameterised(run)
    _curves(run, train)
    run.add(*discussion(run.results, cfg))
    run.add("", f"_Generated in {time.monotonic() - t0:.0f} s._", "")
    out_md.write_text("\n".join(run.lines))
    (fig_dir / "learning_results.json").write_text(json.dumps(run.results, indent=1, default=float))
    return run.results


def _header(run: _Run, hashes: dict, synthetic: bool, title_note: str) -> None:
    cfg, sets = run.cfg, run.sets
    run.add("# Learning results", "")
    if synthetic:
        run.add("> **SYNTHETIC DATA.** At least one dataset was generated by "
                "`lab.fixtures.make_synthetic_dataset` (nominal static torque + Gaussian noise). "
                "These numbers test the pipeline; they are not results of the simulated UR5.", "")
    if title_note:
        run.add(title_note, "")
    sel_cmd = " --select cv" if cfg.select == "cv" else ""
    run.add("See also docs/handling_results.md and docs/benchmarks.md.", "",
            f"Regenerate: `python -m lab.trainer report --data data/ --out docs/results.md{sel_cmd}`.", "",
            "Datasets (manifest hash, first 12 hex):", "",
            "| dataset | settled rows used | unsettled rows dropped | train | test | hash |",
            "|---|---|---|---|---|---|")
    for n in PRESETS:
        run.add(f"| {n} | {len(sets[n]['all'][0])} | {sets[n]['n_unsettled']} | {len(sets[n]['train'][0])} | "
                f"{len(sets[n]['test'][0])} | `{hashes[n][:12]}` |")
    run.results["unsettled_dropped"] = {n: sets[n]["n_unsettled"] for n in PRESETS}


def _noise_floor(run: _Run) -> None:
    run.add("", "## Noise floor of our data", "",
            "Per-joint mean of (tau - tau_static)^2 on the test split [Nm^2]: the MSE a perfect model of "
            "the static torque would score against the recorded controller torque.", "",
            "| dataset | " + " | ".join(JOINT_NAMES) + " |", "|---|" + "---|" * 6)
    run.floors = {}
    for n in PRESETS:
        q, tau, p, ts = run.sets[n]["test"]
        run.floors[n] = core.noise_floor(tau, ts)
        run.add(f"| {n} | " + " | ".join(_fmt(v, 3) for v in run.floors[n]) + " |")
    run.results["noise_floor"] = {n: v.tolist() for n, v in run.floors.items()}


def _cv_fixed(run: _Run) -> None:
    """CV for fixed payloads (Fig 4 and Table III), on the grid sets and on the uniform sets."""
    import matplotlib.pyplot as plt
    cfg, sets = run.cfg, run.sets
    run.progress("CV fixed payloads (Fig 4, Table III)")
    n_max = max(cfg.cv_sample_sizes)
    cv_fixed = run.cv_fixed = {}
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            q, tau, _, _ = sets[name]["train"]
            for n in cfg.cv_sample_sizes:
                if n != n_max and (p != 0.0 or src != "grid"):
                    continue
                idx = core.subsample(len(q), n, 11)
                cv_fixed[(src, p, n)] = core.cv_fast(q[idx], tau[idx], cfg.cv)
    fig, axes = plt.subplots(1, len(cfg.cv_sample_sizes), figsize=(6 * len(cfg.cv_sample_sizes), 4.5))
    for ax, n in zip(np.atleast_1d(axes), cfg.cv_sample_sizes):
        cv = cv_fixed[("grid", 0.0, n)]
        _heatmap(ax, cv, cv.euclid, f"0 kg, N = {cv.n_samples}: mean Euclidean error j2-5 [Nm]")
    run.savefig(fig, "fig4_cv_fixed_0kg.png")
    run.add("", "## Table III: ELM parameters (5-fold CV, our grid)", "",
            f"Best (R, lambda) by mean validation MSE of joints 2-5 at N = {n_max}; grid R in "
            f"{list(cfg.cv.hidden_sizes)}, lambda in 1e-9..1e-1. Grid postures: the paper's fixed_* sets; "
            "uniform postures: our uniform_* sets.", "",
            "| | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|",
            "| paper: hidden / lambda | " + " | ".join("{} / {:.0e}".format(*core.PAPER_TABLE_III[p])
                                                     for p in FIXED_PRESETS) + " |")
    for src in TRAIN_SOURCES:
        run.add(f"| ours ({src} postures, CV): hidden / lambda | " + " | ".join(
                    "{} / {:.0e}".format(*cv_fixed[(src, p, n_max)].best) for p in FIXED_PRESETS) + " |",
                f"| ours ({src}): CV MSE j2-5 at our best | " + " | ".join(
                    _fmt(np.nanmin(cv_fixed[(src, p, n_max)].score), 3) for p in FIXED_PRESETS) + " |",
                f"| ours ({src}): CV MSE j2-5 at paper's choice | " + " | ".join(
                    _fmt(_score_at(cv_fixed[(src, p, n_max)], *core.PAPER_TABLE_III[p]), 3)
                    for p in FIXED_PRESETS) + " |")
    run.add("", "![Fig 4](figures/fig4_cv_fixed_0kg.png)", "",
            "Fig 4 equivalent: mean Euclidean validation error over joints 2-5, 0 kg, grid postures.")
    run.results["table_iii"] = {src: {str(p): cv_fixed[(src, p, n_max)].best for p in FIXED_PRESETS}
                                for src in TRAIN_SOURCES}


def _repeats(run: _Run, name: str, r: int, lam: float) -> core.RepeatResult:
    q, tau, _, _ = run.sets[name]["train"]
    qt, taut, _, _ = run.sets[name]["test"]
    return core.table_ii_repeats(q, tau, qt, taut, core.ELMConfig(r, lam), run.cfg.table_ii_train_samples,
                                 run.cfg.table_ii_repeats)


def _table_ii(run: _Run) -> None:
    """Table II (the paper's protocol on the grid sets; the same on the uniform sets) and its goals."""
    cfg, floors = run.cfg, run.floors
    n_max = max(cfg.cv_sample_sizes)
    run.progress("Table II repeats")
    settings = "paper Table III settings" if cfg.select == "table3" else "our CV settings"
    t2, goals = {}, {}
    run.results["torque_goal_rows"], run.results["table_ii"] = [], {}
    for src, names in TRAIN_SOURCES.items():
        for p, name in names.items():
            r, lam = core.PAPER_TABLE_III[p] if cfg.select == "table3" else run.cv_fixed[(src, p, n_max)].best
            t2[(src, p)] = _repeats(run, name, r, lam)
            run.results["table_ii"].setdefault(src, {})[str(p)] = {
                "mean": t2[(src, p)].mean.tolist(), "var": t2[(src, p)].var.tolist(), "R_lambda": [r, lam]}
        title = ("the paper's protocol: grid postures, fixed_* sets" if src == "grid"
                 else "the same protocol on uniform postures, uniform_* sets")
        run.add("", f"## Table II: test MSE per joint, N = {cfg.table_ii_train_samples}, "
                f"{cfg.table_ii_repeats} repeats ({settings}; {title})", "",
                "Mean of the per-joint test MSE over repeats [Nm^2] (variance over repeats in brackets); "
                "paper's value after the slash.", "",
                "| | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|")
        for j in range(6):
            run.add(f"| joint {j + 1} MSE (var) / paper | " + " | ".join(
                f"{_fmt(t2[(src, p)].mean[j], 3)} ({_fmt(t2[(src, p)].var[j], 2)}) / "
                f"{core.PAPER_TABLE_II_MSE[p][j]}" for p in FIXED_PRESETS) + " |")
        run.add("", f"Quality goals, joints 2-5, {src} postures (ours <= paper / 10, and ours <= 2 x noise "
                "floor of the same set):", "",
                "| payload | joint | ours | paper / 10 | 2 x floor | ours / floor | met |",
                "|---|---|---|---|---|---|---|")
        goals[src] = []
        for p, name in names.items():
            for j in core.JOINTS_2_5:
                ours, tenth, floor = t2[(src, p)].mean[j], core.PAPER_TABLE_II_MSE[p][j] / 10, floors[name][j]
                ok = bool(ours <= tenth and ours <= 2 * floor)
                goals[src].append(ok)
                run.add(f"| {p:g} kg | {j + 1} | {_fmt(ours, 3)} | {_fmt(tenth, 3)} | {_fmt(2 * floor, 3)} "
                        f"| {_fmt(ours / floor if floor > 0 else float('nan'), 3)} | {'yes' if ok else 'no'} |")
                run.results["torque_goal_rows"].append({"source": src, "payload": p, "joint": j + 1,
                                                        "ours": float(ours), "paper_tenth": tenth,
                                                        "floor": float(floor)})
    if cfg.select == "cv":   # the paper's Table III settings on our data, for comparison
        run.add("", "Same protocol with the paper's Table III settings (0/1 kg: R = 500, 3/5 kg: R = 750, "
                "lambda = 1e-5), joints 2-5 [Nm^2]:", "",
                "| postures | joint | 0 kg | 1 kg | 3 kg | 5 kg |", "|---|---|---|---|---|---|")
        t2p = {}
        for src, names in TRAIN_SOURCES.items():
            for p, name in names.items():
                t2p[(src, p)] = _repeats(run, name, *core.PAPER_TABLE_III[p])
            for j in core.JOINTS_2_5:
                run.add(f"| {src} | joint {j + 1} | " + " | ".join(
                    _fmt(t2p[(src, p)].mean[j], 3) for p in FIXED_PRESETS) + " |")
        run.results["table_ii_paper_settings"] = {src: {str(p): t2p[(src, p)].mean.tolist() for p in FIXED_PRESETS}
                                                  for src in TRAIN_SOURCES}
    run.results["torque_goals_met"] = {src: f"{sum(g)}/{len(g)}" for src, g in goals.items()}


def _cv_parameterised(run: _Run) -> dict:
    """Fig 6 / Fig 7 CVs of the parameterised learners; returns their training rows per payload."""
    import matplotlib.pyplot as plt
    cfg, sets = run.cfg, run.sets
    run.progress("CV parameterised learners (Fig 6, Fig 7)")
    train_names = TRAIN_SOURCES[cfg.parameterised_train]
    train = {p: sets[n]["train"][:2] for p, n in train_names.items()}
    run.results["parameterised_train"] = cfg.parameterised_train
    fig6, fig7 = {}, {}
    for n in cfg.cv_sample_sizes:
        qs, ts, ps = [], [], []
        for p, (q, tau) in train.items():
            idx = core.subsample(len(q), n, 23)
            qs.append(q[idx]), ts.append(tau[idx]), ps.append(np.full(len(idx), p))
        q_c, tau_c, p_c = np.concatenate(qs), np.concatenate(ts), np.concatenate(ps)
        x_ext = np.concatenate([q_c, p_c[:, None]], axis=1)
        fig6[("torque", n)] = core.cv_fast(x_ext, tau_c, cfg.cv)
        pcfg = core.CVConfig(cfg.cv.hidden_sizes, cfg.cv.lambdas, cfg.cv.n_folds, cfg.cv.seed,
                             cfg.cv.weight_scale, cfg.cv.bias_scale, score_outputs=(0,))
        fig6[("payload", n)] = core.cv_fast(np.concatenate([q_c, tau_c], axis=1), p_c, pcfg)
        fig7[n] = core.cv_model_space(q_c, p_c, tau_c, cfg.curve.specialist)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for i, n in enumerate(cfg.cv_sample_sizes[:2]):
        _heatmap(axes[i, 0], fig6[("torque", n)], fig6[("torque", n)].score,
                 f"Method I torque, N = {n}/payload: val MSE j2-5 [Nm^2]")
        _heatmap(axes[i, 1], fig6[("payload", n)], fig6[("payload", n)].score,
                 f"payload predictor, N = {n}/payload: val MSE [kg^2]")
    run.savefig(fig, "fig6_cv_parameterised.png")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, n in zip(axes, cfg.cv_sample_sizes[:2]):
        _heatmap(ax, fig7[n], fig7[n].score, f"Method II generalist, N = {n}/payload: val MSE j2-5")
    run.savefig(fig, "fig7_cv_model_space.png")
    run.add("", "## Fig 6 and Fig 7: CV of the parameterised learners", "",
            f"N is the number of samples per training payload (0, 1, 3, 5 kg; 4N in all), drawn from the "
            f"train splits of {', '.join(train_names.values())} ({cfg.parameterised_train} postures; the "
            "same sets train Fig 8 and Fig 9).", "",
            "| learner | N | best R | best lambda | val MSE at best | paper's choice | val MSE at paper's |",
            "|---|---|---|---|---|---|---|")
    for n in cfg.cv_sample_sizes:
        for key, paper in (("torque", (1500, 1e-5)), ("payload", (2000, 1e-4))):
            cv = fig6[(key, n)]
            run.add(f"| {'Method I torque' if key == 'torque' else 'payload predictor'} | {n} | "
                    f"{cv.best[0]} | {cv.best[1]:.0e} | {_fmt(np.nanmin(cv.score), 3)} | "
                    f"{paper[0]} / {paper[1]:.0e} | {_fmt(_score_at(cv, *paper), 3)} |")
        cv = fig7[n]
        run.add(f"| Method II generalist | {n} | {cv.best[0]} | {cv.best[1]:.0e} | "
                f"{_fmt(np.nanmin(cv.score), 3)} | 20 / 1e-09 | {_fmt(_score_at(cv, 20, 1e-9), 3)} |")
    run.add("", "![Fig 6](figures/fig6_cv_parameterised.png)", "", "![Fig 7](figures/fig7_cv_model_space.png)")
    return train


_COLORS = {"method_I": "green", "method_II": "red", "linear_readout": "blue", "ls_identification": "purple",
           "nominal": "gray", "payload_elm": "green", "affine_inversion": "blue"}


def _curves(run: _Run, train: dict) -> None:
    """Fig 8 / Fig 9: training-set-size curves of the parameterised learners and payload predictors."""
    import matplotlib.pyplot as plt
    cfg, sets, floors = run.cfg, run.sets, run.floors
    run.progress("training-set-size curves (Fig 8, Fig 9)")
    evals = [core.EvalSet(name, *sets[name]["all"][:3]) for name in ("random_0_5kg", "random_5_10kg")]
    curves = core.training_curves(train, evals, cfg.curve)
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
            ax.set_title(f"{e.name}: joint {j + 1}", fontsize=9)
            if row == 1:
                ax.set_xlabel("training samples per payload")
            if col == 0:
                ax.set_ylabel("test MSE [Nm^2]")
    axes[0, 0].legend(fontsize=6)
    run.savefig(fig, "fig9_parameterised_torque.png")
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
    axes[0].legend(fontsize=7)
    for e, c in zip(evals, ("green", "red")):
        t, p_elm, p_inv = curves.payload_scatter[e.name]
        axes[1].scatter(t, p_elm, s=1, color=c, alpha=0.3, label=f"payload_elm, {e.name}")
        axes[1].scatter(t, p_inv, s=1, color="blue" if c == "green" else "purple", alpha=0.3,
                        label=f"affine_inversion, {e.name}")
    axes[1].plot([0, 10], [0, 10], "k:", lw=1)
    axes[1].set_xlabel("true payload [kg]")
    axes[1].set_ylabel("predicted payload [kg] (largest N, last trial)")
    axes[1].legend(fontsize=7)
    run.savefig(fig, "fig8_payload_prediction.png")
    last = len(sizes) - 1
    run.add("", "## Fig 8: payload prediction", "",
            f"Payload RMSE [kg] at N = {sizes[-1]} per payload (mean over {curves.n_trials} trials); goals: "
            "<= 0.1 kg on 0-5 kg, <= 0.5 kg on 5-10 kg. payload_elm: the paper's predictor (q, tau) -> "
            f"payload (R = {cfg.curve.payload_predictor.n_hidden}, lambda = "
            f"{cfg.curve.payload_predictor.ridge_lambda:.0e}); affine_inversion (beyond the paper): the payload "
            "at which the learned affine model tau = a(q) + p b(q) of baseline (b) explains the measured "
            f"torque, closed form (R = {cfg.curve.affine_inversion.n_hidden}, lambda = "
            f"{cfg.curve.affine_inversion.ridge_lambda:.0e}); ls_identification: baseline (c); nominal: the "
            "nominal UR5 model inverted the same way.", "",
            "| method | random 0-5 kg | random 5-10 kg |", "|---|---|---|")
    rmse = {m: {e.name: float(np.mean(np.sqrt(curves.payload_mse[m][e.name][last]))) for e in evals}
            for m in core.PAYLOAD_METHODS}
    for m in core.PAYLOAD_METHODS:
        run.add(f"| {m} | " + " | ".join(_fmt(rmse[m][e.name], 3) for e in evals) + " |")
    run.results["payload_rmse_kg_by_method"] = rmse
    run.results["payload_rmse_kg"] = rmse["payload_elm"]
    run.results["payload_goals_met"] = {m: [rmse[m]["random_0_5kg"] <= 0.1, rmse[m]["random_5_10kg"] <= 0.5]
                                        for m in ("payload_elm", "affine_inversion")}
    run.add("", "![Fig 8](figures/fig8_payload_prediction.png)", "",
            "## Fig 9: parameterised torque prediction", "",
            f"Test MSE [Nm^2] of joints 2-5 (mean over joints) against training samples per payload, mean of "
            f"{curves.n_trials} trials. method_I: input extension (R = {cfg.curve.input_extension.n_hidden}); "
            f"method_II: model space (R = {cfg.curve.specialist.n_hidden}, generalist R = "
            f"{cfg.curve.generalist.n_hidden}); linear_readout: baseline (b); ls_identification: baseline (c); "
            "nominal: baseline (a).", "",
            "| method | set | " + " | ".join(f"N={n}" for n in sizes) + " |", "|---|---|" + "---|" * len(sizes))
    for e in evals:
        for m in core.TORQUE_METHODS:
            v = curves.torque_mse[m][e.name][:, :, list(core.JOINTS_2_5)].mean(axis=2).mean(axis=1)
            run.add(f"| {m} | {e.name} | " + " | ".join(_fmt(x, 3) for x in v) + " |")
    run.add("", "![Fig 9](figures/fig9_parameterised_torque.png)", "")


def discussion(results: dict, cfg: ReportConfig) -> list[str]:
    """The discussion section, from the numbers (so a regeneration keeps it consistent)."""
    fl = results["noise_floor"]
    out = ["", "## Discussion: where and why we differ from the paper", ""]
    for src in TRAIN_SOURCES:
        rows = [r for r in results["torque_goal_rows"] if r["source"] == src]
        n_tenth = sum(r["ours"] <= r["paper_tenth"] for r in rows)
        n_floor = sum(r["ours"] <= 2 * r["floor"] for r in rows)
        ratio = [r["ours"] / r["floor"] for r in rows if r["floor"] > 0]
        out.append(f"* **Torque, {src} postures (Table II).** {n_tenth}/{len(rows)} (payload, joint) cells of "
                   f"joints 2-5 are at or below one tenth of the paper's MSE; {n_floor}/{len(rows)} are within 2x "
                   f"of the noise floor (ratio MSE / floor {min(ratio):.3g}..{max(ratio):.3g}, median "
                   f"{np.median(ratio):.3g}).")
    out += [
        "* **Why so far below the paper.** Our targets come from a simulator: the controller torque at "
        "equilibrium differs from the exact static torque only by the settle tolerance, so our data are "
        "orders of magnitude less noisy than the paper's real UR5 (friction, sensor noise, unmodelled "
        "dynamics).",
        "* **Why not at the noise floor.** The floor is tiny (joints 2-3 at 0 kg, grid: "
        f"{fl['fixed_0kg'][1]:.2g}, {fl['fixed_0kg'][2]:.2g} Nm^2, an RMS of ~"
        f"{np.sqrt(fl['fixed_0kg'][1]) * 1e3:.1f} mNm on torques of tens of Nm), so what remains is the "
        f"ELM's approximation and estimation error with N = {cfg.table_ii_train_samples} samples, not noise: "
        "reaching 2x the floor needs a relative accuracy of ~1e-5 of the torque range. Larger R with smaller "
        "lambda keeps lowering the error (the CV's choice sits at the edge of our grid, R = 2000; "
        "docs/learning.md has measured points beyond it).",
        "* **Grid vs uniform postures.** Every fixed_* and random_* set holds a 5^6 grid of commanded postures "
        "(5 values per joint, drawn per set: the random sets use other values than the fixed ones). The "
        "paper's Table II protocol splits one grid in halves, so its test postures lie on the training "
        "grid's values; an ELM trained on a grid is accurate at those values and poor between them (a "
        "quarter of each joint's range apart). On uniform postures (uniform_* sets) the same protocol tests "
        "between training postures, as a hand-guided arm needs. The parameterised learners and the payload "
        f"predictors of Fig 6-9 are trained on {cfg.parameterised_train} postures "
        f"({', '.join(TRAIN_SOURCES[cfg.parameterised_train].values())}) and tested on the random_* grids, "
        "whose posture values none of them saw.",
    ]
    byp = results["payload_rmse_kg_by_method"]

    def goal(m):
        a, b = byp[m]["random_0_5kg"], byp[m]["random_5_10kg"]
        return (f"{a:.3g} kg on 0-5 kg (goal <= 0.1: {'met' if a <= 0.1 else 'not met'}) and {b:.3g} kg on "
                f"5-10 kg (goal <= 0.5: {'met' if b <= 0.5 else 'not met'})")
    out += [
        f"* **Payload prediction (Fig 8).** The paper's ELM payload predictor: {goal('payload_elm')}; 5-10 kg "
        "is extrapolation (training payloads are 0, 1, 3, 5 kg only), where a logistic ELM saturates. "
        f"Inverting the learned affine model of baseline (b) (`affine_inversion`, beyond the paper): "
        f"{goal('affine_inversion')}: the static torque is affine in the payload mass, so a model of that "
        "form extrapolates. LS identification (baseline c, the exact model class for static torques) "
        f"scores {byp['ls_identification']['random_0_5kg']:.3g} / {byp['ls_identification']['random_5_10kg']:.3g} kg.",
        "* **Unsettled rows.** Rows whose settle criterion was not met are dropped (per dataset: "
        + ", ".join(f"{k} {v}" for k, v in results.get("unsettled_dropped", {}).items() if v) + "); at "
        "heavy payloads these are postures where joint torques saturate (joint 2 at 150 Nm) and the "
        "arm is not in static equilibrium.",
        "* **Grids.** The paper's figures give no axes in its text; our CV grids (R 50..2000, lambda "
        "1e-9..1e-1) are ours, and so the Fig 4/6/7 equivalents are not numerically comparable point by "
        "point; only the selected settings and the error levels are.",
    ]
    return out


def _score_at(cv: core.CVResult, r, lam) -> float:
    if r in cv.hidden_sizes and any(abs(l - lam) <= 1e-12 * lam for l in cv.lambdas):
        j = [i for i, l in enumerate(cv.lambdas) if abs(l - lam) <= 1e-12 * lam][0]
        return float(cv.score[cv.hidden_sizes.index(r), j])
    return float("nan")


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
