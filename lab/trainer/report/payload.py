"""The payload estimation results (benchmarks.bench_payload's JSON) as markdown and a figure.

    from lab.trainer.report.payload import render
    text = render(json.loads(Path("runs/bench_payload.json").read_text()), Path("docs/figures"))

``render`` returns a markdown section (a table per profile and method, the goals, what was measured
on which machine load) and writes ``payload_estimation.png`` (matplotlib, Agg) into fig_dir: the
per-payload mass and CoG errors of every method and profile against the goals. The report puts it
between its payload-estimation markers (lab.trainer.report.splice).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


METHOD_NAMES = {"inertial_affine": "learned (inertial_affine)", "inertial_identification": "LS identification",
                "nominal": "nominal analytic", "input_extension_inertial": "Method I with CoG (torque only)"}
FIGURE = "payload_estimation.png"


def _f(v, scale=1.0, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}g}"


def plot(results: dict, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    profiles = list(results)
    methods = [m for m in METHOD_NAMES if any("mass_err_kg" in r["methods"].get(m, {}) for r in results.values())]
    for ax, key, scale, unit, goal_key in ((axes[0], "mass_err_kg", 1.0, "kg", "mass_err_kg"),
                                           (axes[1], "cog_err_m", 1e3, "mm", "cog_err_m")):
        for pi, prof in enumerate(profiles):
            for mi, m in enumerate(methods):
                rows = results[prof]["methods"].get(m, {}).get("per_payload", [])
                v = np.abs([r[key] for r in rows]) * scale
                x = pi * (len(methods) + 1) + mi + np.random.default_rng(mi).uniform(-0.2, 0.2, len(v))
                ax.scatter(x, np.maximum(v, 1e-9 * scale), s=12, label=METHOD_NAMES[m] if pi == 0 else None,
                           color=f"C{mi}")
            goal = results[prof].get("goals", {}).get(goal_key)
            if goal is not None:
                x0 = pi * (len(methods) + 1) - 0.5
                ax.hlines(goal * scale, x0, x0 + len(methods), colors="k", linestyles="--")
        ax.set_xticks([pi * (len(methods) + 1) + (len(methods) - 1) / 2 for pi in range(len(profiles))])
        ax.set_xticklabels(profiles)
        ax.set_yscale("log")
        ax.set_ylabel(f"|error| [{unit}]")
        ax.set_title(f"{'mass' if key == 'mass_err_kg' else 'CoG'} error per payload (dashed: goal)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render(results: dict, fig_dir: Path, fig_link: str = "figures") -> str:
    """Markdown of the benchmark results (and the figure, written to fig_dir / FIGURE)."""
    plot(results, Path(fig_dir) / FIGURE)
    out = ["## Payload estimation: mass and CoG from joint torques at rest", "",
           ("`python -m benchmarks.bench_payload` (lab.payload_estimate on fresh lockstep stacks): random payloads, "
            "mass uniform in 1-5 kg, CoG uniform in |c| <= 0.15 m; the postures are the learned model's D-optimal "
            "choice inside Table I, and every method is evaluated on the same rest measurements. Errors are RMS over "
            "the payloads; the torque error ratio is the model's torque error on fresh postures with the estimated "
            "payload over that with the true one (none for a model that is exact on the profile); mass z is the RMS "
            "of error / stated std (about 1 when the uncertainty is right). Two-sided rests: each posture arrived at "
            "from below and from above on every joint, their torques averaged (lab.payload_estimate); teleported: "
            "entered as the collector enters its postures, the PID's integrator starting at zero, so that the arm "
            "first sags and arrives against gravity. Learned models see their training data's protocol in the "
            "teleported rests."), ""]
    for prof, r in results.items():
        goals = r.get("goals", {})
        model = r.get("model") or {}
        source = "SYNTHETIC training data: the nominal static torque" if model.get("synthetic") else \
            "trained on data collected from the simulator of this profile"
        out += [f"### Profile `{r.get('profile', prof)}`" + (f", attachment `{r['scenario']}`" if r.get("scenario") else ""), "",
                (f"{r['payloads']} payloads, {r['postures']} postures, model R = {model.get('R')}, lambda = "
                 f"{model.get('lambda')} ({source}, {r.get('train_count')} postures per condition); wall "
                 f"{r.get('wall_s', 0):.0f} s, load {_f((r.get('load_avg') or [np.nan])[0], 1, 2)}. Command: `"
                 + (r.get("command") or (f"python -m benchmarks.bench_payload --json docs/figures/bench_payload.json "
                                         f"--profiles {r.get('profile', prof)} --payloads {r['payloads']} "
                                         f"--train-count {r.get('train_count')}"
                                         + (f" --scenario {r['scenario']} --append" if r.get("scenario") else "")))
                 + "`."),
                "", ("| method | mass RMS [kg] | max [kg] | CoG RMS [mm] | max [mm] | torque err est / true [Nm] "
                     "| ratio | mass z |"),
                "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        protocols = [("methods", "two-sided rests" if r.get("methods_teleported") else "")]
        if r.get("methods_teleported"):
            protocols.append(("methods_teleported", "teleported rests"))
        for key, label in protocols:
            for m, v in r[key].items():
                name = METHOD_NAMES.get(m, m) + (f", {label}" if label else "")
                if "mass_err_kg" not in v:      # a torque model only
                    if key == "methods":
                        out.append(f"| {name.split(', ')[0]} | - | - | - | - | - / {_f(v['torque_err_true_nm'])} | - | - |")
                    continue
                out.append(f"| {name} | {_f(v['mass_err_kg'])} | {_f(v['mass_err_max_kg'])} | "
                           f"{_f(v['cog_err_m'], 1e3)} | {_f(v['cog_err_max_m'], 1e3)} | {_f(v['torque_err_est_nm'])} / "
                           f"{_f(v['torque_err_true_nm'])} | {_f(v['torque_err_ratio'])} | {_f(v['mass_z'], 1, 2)} |")
        if r.get("rests_hunting"):
            out += ["", f"{r['rests_hunting']} of the {2 * r['rests']} two-sided arrivals did not come to rest within "
                        "settle_max_s (the PID hunting in the friction band) and were averaged as they were."]
        if goals:
            ratio = r["torque_err_ratio"]
            ok = {"mass": r["mass_err_kg"] <= goals.get("mass_err_kg", np.inf),
                  "CoG": r["cog_err_m"] <= goals.get("cog_err_m", np.inf),
                  "postures": r["postures"] <= goals.get("postures", np.inf),
                  "torque ratio": ratio is not None and ratio <= goals.get("torque_err_ratio", np.inf)}
            met = ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in ok.items())
            out += ["", (f"Goals (learned model): mass <= {goals.get('mass_err_kg')} kg, CoG <= "
                         f"{_f(goals.get('cog_err_m'), 1e3)} mm, <= {goals.get('postures')} postures, torque ratio <= "
                         f"{goals.get('torque_err_ratio')}: {met}.")]
        out.append("")
    out += [f"![payload estimation errors]({fig_link}/{FIGURE})", ""]
    return "\n".join(out)
