"""The payload-estimation section of the report between its markers: rendered with the report, or
spliced into a written report from a bench_payload JSON (``python -m lab.trainer payload-section``)."""
from __future__ import annotations

import json
from pathlib import Path

from lab.trainer.report.payload import render as render_payload

PAYLOAD_BEGIN, PAYLOAD_END = "<!-- payload-estimation -->", "<!-- /payload-estimation -->"


def _last_error(log: Path) -> str:
    """The last line of a log that names an exception ("...Error: ..."), or ""."""
    if not log.exists():
        return ""
    lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if "Error: " in ln]
    return lines[-1] if lines else ""


def payload_section(payload: dict | None, labels, fig_dir: Path | None = None, fig_link: str = "figures",
                    payload_log: Path | None = None) -> list[str]:
    """The payload-estimation section between its markers (splice_payload replaces it in place)."""
    out = [PAYLOAD_BEGIN]
    if payload:
        out += [render_payload(payload, fig_dir or Path("figures"), fig_link).rstrip("\n")]
        missing = [lab for lab in labels if lab not in payload]
        if missing:
            out += ["", "No payload-estimation result for " + ", ".join(f"`{m}`" for m in missing)
                    + ": the benchmark stopped on " + ("this profile" if len(missing) == 1 else "these profiles")
                    + (f" (the last error of its log, {payload_log.name}: `{_last_error(payload_log)}`)"
                       if payload_log and _last_error(payload_log) else "") + "."]
    else:
        out += ["## Payload estimation", "", "Not in this report: `python -m benchmarks.bench_payload --json "
                "docs/figures/bench_payload.json` measures it and `python -m lab.trainer payload-section "
                "--json docs/figures/bench_payload.json --results docs/results.md` writes it here."]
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
