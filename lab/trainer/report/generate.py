"""The whole report: every profile's experiments, the markdown, the figures and the JSON record.

    python -m lab.trainer report --profiles ideal,ur5 --data data --out docs/results.md --select cv
    python -m lab.trainer report --data data/ur5 --out /tmp/results.md            (one profile)

With ``profiles`` the datasets of profile P are read from ``<data>/P/<preset>`` and every figure is
written once per profile (``figures/<name>_<P>.png``); without, from ``<data>/<preset>`` (figures
``figures/<name>.png``). ``compute_profile`` (lab.trainer.report.compute) runs every experiment on one
profile's datasets and keeps the numbers in a ``ProfileRun``; ``render`` (lab.trainer.report.markdown)
turns the runs of all profiles into the markdown, one table row per profile.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Sequence

from lab.trainer.report.compute import compute_profile
from lab.trainer.report.config import PRESETS, ReportConfig
from lab.trainer.report.datasets import profile_name
from lab.trainer.report.markdown import render
from shared import dataset as ds


def generate(data_root, out_md, cfg: ReportConfig = ReportConfig(), progress=print, title_note: str = "",
             profiles: Sequence[str] | None = None, payload_json=None, command: str = "",
             band_fn: Callable | None = None) -> dict:
    """Read the ten datasets (of each profile: data_root/<profile>/<preset>; without profiles:
    data_root/<preset>), run every experiment, write out_md, its figures and
    figures/learning_results.json. payload_json: a bench_payload JSON to render as the payload
    estimation section (lab.trainer.report.payload; the benchmark's output, when kept beside it as the same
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
    """The report command that gives cfg: the flags of the settings that differ from the defaults."""
    d = ReportConfig()
    parts = ["python -m lab.trainer report"]
    if profiles:
        parts.append(f"--profiles {','.join(profiles)}")
    parts += [f"--data {data_root}", f"--out {out_md}"]
    if cfg.select != d.select:
        parts.append(f"--select {cfg.select}")
    if cfg.table_ii_repeats != d.table_ii_repeats:
        parts.append(f"--repeats {cfg.table_ii_repeats}")
    if cfg.curve.n_trials != d.curve.n_trials:
        parts.append(f"--trials {cfg.curve.n_trials}")
    if tuple(cfg.curve.train_sizes_per_payload) != tuple(d.curve.train_sizes_per_payload):
        parts.append("--sizes " + ",".join(map(str, cfg.curve.train_sizes_per_payload)))
    if cfg.unsettled != d.unsettled:
        parts.append(f"--unsettled {cfg.unsettled}")
    if payload_json:
        parts.append(f"--payload-json {payload_json}")
    return " ".join(parts)
