"""The report's figures (matplotlib, Agg) from a profile's numbers (lab.trainer.report.compute.ProfileRun):
Fig 4 (CV of the fixed-payload ELM), Fig 6 / 7 (CV of the parameterised learners), Fig 8 (payload
prediction) and Fig 9 (parameterised torque prediction), each written as fig_dir / run.fig(name)."""
from __future__ import annotations

import numpy as np

from lab.trainer.config import JOINTS_2_5
from lab.trainer.curves import PAYLOAD_METHODS, TORQUE_METHODS
from lab.trainer.cv import CVResult
from lab.trainer.report.config import EVAL_SETS

FIGURES = ("fig4_cv_fixed_0kg", "fig6_cv_parameterised", "fig7_cv_model_space", "fig8_payload_prediction",
           "fig9_parameterised_torque")
_COLORS = {"method_I": "green", "method_II": "red", "linear_readout": "blue", "ls_identification": "purple",
           "nominal": "gray", "payload_elm": "green", "affine_inversion": "blue"}


def use_agg() -> None:
    """Draw without a display."""
    import matplotlib
    matplotlib.use("Agg")


def _save(run, fig, name) -> None:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(run.fig_dir / run.fig(name), dpi=120)
    plt.close(fig)


def _heatmap(ax, cv: CVResult, values, title):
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


def fig4(run) -> None:
    """Fig 4: the CV of the fixed-payload ELM at 0 kg on the grid postures, per CV sample size."""
    import matplotlib.pyplot as plt
    cfg = run.cfg
    fig, axes = plt.subplots(1, len(cfg.cv_sample_sizes), figsize=(6 * len(cfg.cv_sample_sizes), 4.5))
    for ax, n in zip(np.atleast_1d(axes), cfg.cv_sample_sizes):
        cv = run.cv_fixed[("grid", 0.0, n)]
        _heatmap(ax, cv, cv.euclid, f"{run.label}, 0 kg, N = {cv.n_samples}: mean Euclidean error j2-5 [Nm]")
    _save(run, fig, "fig4_cv_fixed_0kg")


def fig6_fig7(run) -> None:
    """Fig 6 (Method I torque, payload predictor) and Fig 7 (Method II generalist) CV heatmaps."""
    import matplotlib.pyplot as plt
    cfg = run.cfg
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for i, n in enumerate(cfg.cv_sample_sizes[:2]):
        _heatmap(axes[i, 0], run.fig6[("torque", n)], run.fig6[("torque", n)].score,
                 f"{run.label}: Method I torque, N = {n}/payload: val MSE j2-5 [Nm^2]")
        _heatmap(axes[i, 1], run.fig6[("payload", n)], run.fig6[("payload", n)].score,
                 f"{run.label}: payload predictor, N = {n}/payload: val MSE [kg^2]")
    _save(run, fig, "fig6_cv_parameterised")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, n in zip(axes, cfg.cv_sample_sizes[:2]):
        _heatmap(ax, run.fig7[n], run.fig7[n].score, f"{run.label}: Method II generalist, N = {n}/payload: val MSE j2-5")
    _save(run, fig, "fig7_cv_model_space")


def fig8_fig9(run) -> None:
    """Fig 9 (torque MSE against training size per joint and set) and Fig 8 (payload MSE, scatter)."""
    _fig9(run)
    _fig8(run)


def _fig9(run) -> None:
    import matplotlib.pyplot as plt
    curves, floors = run.curves, run.floors
    sizes = np.array(curves.sizes)
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharex=True)
    for row, name in enumerate(EVAL_SETS):
        for col, j in enumerate(JOINTS_2_5):
            ax = axes[row, col]
            for m in TORQUE_METHODS:
                v = curves.torque_mse[m][name][:, :, j]
                mu, sd = v.mean(axis=1), v.std(axis=1)
                ax.plot(sizes, mu, "-o", ms=3, color=_COLORS[m], label=m)
                ax.fill_between(sizes, np.maximum(mu - sd, mu * 1e-3), mu + sd, color=_COLORS[m], alpha=0.15)
            ax.axhline(floors[name][j], color="k", ls=":", lw=1, label="noise floor")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{run.label}, {name}: joint {j + 1}", fontsize=9)
            if row == 1:
                ax.set_xlabel("training samples per payload")
            if col == 0:
                ax.set_ylabel("test MSE [Nm^2]")
    axes[0, 0].legend(fontsize=6)
    _save(run, fig, "fig9_parameterised_torque")


def _fig8(run) -> None:
    import matplotlib.pyplot as plt
    curves = run.curves
    sizes = np.array(curves.sizes)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, ls in zip(EVAL_SETS, ("-", "--")):
        for m in PAYLOAD_METHODS:
            v = curves.payload_mse[m][name]
            axes[0].errorbar(sizes, v.mean(axis=1), v.std(axis=1), ls=ls, marker="o", ms=3, color=_COLORS[m],
                             label=f"{m}, {name}")
    axes[0].set_xscale("log")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("training samples per payload")
    axes[0].set_ylabel("payload MSE [kg^2]")
    axes[0].set_title(run.label)
    axes[0].legend(fontsize=7)
    for name, c in zip(EVAL_SETS, ("green", "red")):
        t, p_elm, p_inv = curves.payload_scatter[name]
        axes[1].scatter(t, p_elm, s=1, color=c, alpha=0.3, label=f"payload_elm, {name}")
        axes[1].scatter(t, p_inv, s=1, color="blue" if c == "green" else "purple", alpha=0.3,
                        label=f"affine_inversion, {name}")
    axes[1].plot([0, 10], [0, 10], "k:", lw=1)
    axes[1].set_xlabel("true payload [kg]")
    axes[1].set_ylabel("predicted payload [kg] (largest N, last trial)")
    axes[1].set_title(run.label)
    axes[1].legend(fontsize=7)
    _save(run, fig, "fig8_payload_prediction")
