"""`ahl-data check DATASET` (or `python -m lab.datacheck DATASET`): verify a dataset and print its quality report.

Checks: posture ids unique and complete (0..total-1 per the manifest), no NaN, postures inside
Table I, a split for every row; reports settle flags, the settle-time distribution, the per-joint
noise floor |tau - tau_static| (RMS and max) of settled rows, and torque ranges.
"""
import argparse
import json
import sys

import numpy as np

from shared.dataset import COLUMNS, content_hash, get_q, get_tau, get_tau_static, read_dataset, read_manifest
from shared.workspace import in_workspace

# Measured postures sit within the settle tolerance of the commanded ones (inside Table I).
WORKSPACE_TOL_RAD = 2e-3


def check(path) -> dict:
    manifest = read_manifest(path)
    data = read_dataset(path)
    total = int(manifest.get("total", manifest["config"].get("total", len(data["posture_id"]))))
    ids = data["posture_id"]
    problems = []
    unique, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        problems.append(f"{int((counts > 1).sum())} duplicate posture ids, e.g. {unique[counts > 1][:5].tolist()}")
    missing = np.setdiff1d(np.arange(total), unique)
    if missing.size:
        problems.append(f"{missing.size} of {total} posture ids missing, e.g. {missing[:5].tolist()}")
    extra = np.setdiff1d(unique, np.arange(total))
    if extra.size:
        problems.append(f"{extra.size} ids outside 0..{total - 1}")
    numeric = [c for c in COLUMNS if data[c].dtype.kind == "f"]
    nan_cols = [c for c in numeric if np.isnan(data[c]).any()]
    if nan_cols:
        problems.append(f"NaN in {nan_cols}")
    q, tau, static = get_q(data), get_tau(data), get_tau_static(data)
    outside = ~in_workspace(q, tol_rad=WORKSPACE_TOL_RAD)
    if outside.any():
        problems.append(f"{int(outside.sum())} postures outside Table I")
    if not np.isin(data["split"].astype(str), ["train", "test"]).all():
        problems.append("rows without a train/test split")
    digest = content_hash(data)
    if manifest.get("content_hash") and manifest["content_hash"] != digest:
        problems.append(f"the rows' content hash {digest[:12]} is not the manifest's {manifest['content_hash'][:12]}")
    settled = data["settled"].astype(bool)
    err = (tau - static)[settled]
    settle = data["settle_s"]
    report = {
        "path": str(path), "rows": int(len(ids)), "total": total, "ok": not problems, "problems": problems,
        "content_hash": digest, "robot_hash": (manifest.get("robot") or {}).get("hash"),
        "settled": int(settled.sum()), "unsettled": int((~settled).sum()),
        "split": {s: int((data["split"] == s).sum()) for s in ("train", "test")},
        "settle_s": {p: float(np.percentile(settle, p)) for p in (0, 50, 90, 99, 100)} if len(settle) else {},
        "noise_floor_rms_nm": np.sqrt((err ** 2).mean(axis=0)).round(6).tolist() if len(err) else None,
        "noise_floor_max_nm": np.abs(err).max(axis=0).round(6).tolist() if len(err) else None,
        "tau_min_nm": tau.min(axis=0).round(3).tolist(), "tau_max_nm": tau.max(axis=0).round(3).tolist(),
        "payload_kg": [float(data["payload_kg"].min()), float(data["payload_kg"].max())],
    }
    return report


def print_report(r: dict) -> None:
    print(f"dataset {r['path']}: {r['rows']} rows of {r['total']}  ->  {'OK' if r['ok'] else 'PROBLEMS'}")
    for p in r["problems"]:
        print(f"  problem: {p}")
    print(f"  content hash {r['content_hash']}  (robot {str(r['robot_hash'])[:12]})")
    print(f"  settled {r['settled']}, unsettled {r['unsettled']}; split {r['split']}; payload {r['payload_kg']} kg")
    if r["settle_s"]:
        s = r["settle_s"]
        print(f"  settle time [s]: min {s[0]:.3f}  median {s[50]:.3f}  p90 {s[90]:.3f}  p99 {s[99]:.3f}  max {s[100]:.3f}")
    if r["noise_floor_rms_nm"] is not None:
        print("  joint            " + "".join(f"{j:>10}" for j in range(1, 7)))
        print("  |tau-static| RMS " + "".join(f"{v:10.5f}" for v in r["noise_floor_rms_nm"]))
        print("  |tau-static| max " + "".join(f"{v:10.5f}" for v in r["noise_floor_max_nm"]))
    print("  tau min [Nm]     " + "".join(f"{v:10.2f}" for v in r["tau_min_nm"]))
    print("  tau max [Nm]     " + "".join(f"{v:10.2f}" for v in r["tau_max_nm"]))


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["check"]:  # `ahl-data check PATH`
        argv = argv[1:]
    p = argparse.ArgumentParser(prog="ahl-data check", description=__doc__.splitlines()[0])
    p.add_argument("datasets", nargs="+")
    p.add_argument("--json", action="store_true", help="print the reports as JSON")
    args = p.parse_args(argv)
    reports = [check(d) for d in args.datasets]
    if args.json:
        print(json.dumps(reports, indent=2))
    else:
        for r in reports:
            print_report(r)
    sys.exit(0 if all(r["ok"] for r in reports) else 1)


if __name__ == "__main__":
    main()
