"""`ahl-data check DATASET` (or `python -m lab.datacheck DATASET`): verify a dataset and print its quality report.

Checks: every shard readable, posture ids unique and complete (0..total-1 per the manifest), no NaN,
postures inside Table I, a split for every row, and the exact static torque consistent with the
measurement: on every settled row, |tau - tau_static| <= the tolerance on every joint. Reports settle
flags, the settle-time distribution, the per-joint noise floor |tau - tau_static| (RMS and max) of
settled rows, and torque ranges. Exit code 0 when every dataset is OK, 1 otherwise.

tau_static tolerance (``--tau-static-tol-nm``, default 0.05 Nm): a settled row is an equilibrium, so
its torque equals the static torque up to the settle criterion. On the ideal robot the largest
deviation measured was 0.022 Nm (16,000 settled rows at 0 and 3 kg, models/default/data), so 0.05 Nm
leaves a margin of two. What the dataset's robot profile lets a measurement differ by is added per
joint: dry friction (the larger of coulomb_nm and stiction_nm, or frictionloss_nm), the torque offset,
the gain error times |tau_static|, one quantisation step and six standard deviations of the sensor
noise (of a synthetic dataset: of the noise it was made with). A row beyond that was not measured where its static torque says (e.g. a static-torque reply
that did not come from the simulator that measured the row).

Plausibility (rows that were not measured by the manifest's robot): tau_static must be the static
torque of the manifest's arm at the row's posture and payload (shared.ur5.dh, within
``MODEL_TOL_NM``; not checked where the manifest names an attachment, whose forces the simulator
adds); on a robot whose torque sensing has noise, no two rows of different postures may carry the
same torque vector (without noise, postures that differ only in joint 1 settle to one torque) and
tau - tau_static may not be the same on every row; and on a two-sided dataset
(each row the centre of its friction band) the mean of tau less what the sensing reports of the
static torque may not exceed ``CENTRE_BIAS_SHARE`` of the joint's friction (measured on ur5:
|mean| <= 0.004 Nm over 2000 rows): rows offset by a constant (a forged +5 Nm on J2) fail.

Unreadable shards (a truncated or corrupt parquet file) are reported by name, and the other checks
run on the readable ones. ``--repair`` moves them into ``<dataset>/quarantine/``: the same collector
command then resumes and collects their rows again.
"""
import argparse
import json
import shutil
import sys
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from lab import add_other_config_args, config_or_exit
from shared import dataset as ds
from shared.config import require
from shared.dataset import (
    BAND_COLUMNS,
    COLUMNS,
    content_hash,
    get_band,
    get_q,
    get_tau,
    get_tau_static,
    read_manifest,
    shard_paths,
)
from shared.ur5 import description, dh
from shared.workspace import in_workspace

# Measured postures sit within the settle tolerance of the commanded ones (inside Table I).
WORKSPACE_TOL_RAD = 2e-3
TAU_STATIC_TOL_NM = 0.05   # see the module docstring
QUARANTINE_DIR = "quarantine"
NOISE_SIGMAS = 6.0
MODEL_TOL_NM = 1e-4        # MuJoCo's static torque against the DH model: 1e-13 Nm measured
CENTRE_BIAS_SHARE = 0.1    # two-sided: |mean(tau - sensed static)| <= this x the joint's friction + tolerance
MIN_ROWS_FOR_STATISTICS = 20


@dataclass(frozen=True)
class CheckConfig:
    """`ahl-data check`."""
    datasets: tuple[str, ...] = field(default=(), metadata={"help": "dataset directories"})
    json: bool = field(default=False, metadata={"help": "print the reports as JSON"})
    tau_static_tol_nm: float = field(default=TAU_STATIC_TOL_NM, metadata={
        "help": "settled rows: largest |tau - tau_static| per joint [Nm] on the ideal robot, to which the robot "
                "profile's allowance is added (0.05: twice the 0.022 Nm measured)"})
    repair: bool = field(default=False, metadata={
        "help": f"move unreadable shards to <dataset>/{QUARANTINE_DIR}/ (the collector's resume re-collects "
                "their rows)"})

    def __post_init__(self):
        object.__setattr__(self, "datasets", tuple(self.datasets))    # nargs="+" gives a list
        require(self.tau_static_tol_nm >= 0, "--tau-static-tol-nm must be >= 0")


def _per_joint(v, signed: bool = False) -> np.ndarray:
    """A profile value as 6 per-joint floats, their magnitudes unless signed (a scalar is broadcast,
    anything else is 0)."""
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return np.zeros(6)
    if a.size == 1:
        a = np.full(6, a[0])
    return np.where(np.isfinite(a), a if signed else np.abs(a), 0.0) if a.size == 6 else np.zeros(6)


def _profile_fields(robot: dict | None):
    """get(field, signed=False) -> (6,) of a robot description's profile (nested or flat), or None
    without one."""
    prof = (robot or {}).get("profile") if isinstance(robot, dict) else None
    if not isinstance(prof, dict):
        return None
    nested = {**(prof.get("joints") or {}), **(prof.get("sensing") or {})} if isinstance(prof.get("joints"), dict) else {}
    return lambda k, signed=False: _per_joint(prof.get(k, nested.get(k, 0.0)), signed)


def profile_allowance(robot: dict | None, tau_static: np.ndarray) -> np.ndarray:
    """Per row and joint (N, 6) [Nm]: how far the dataset's robot profile lets a settled measurement
    lie from the static torque (see the module docstring). 0 for the ideal robot."""
    get = _profile_fields(robot)
    if get is None:
        return np.zeros_like(tau_static)
    friction = np.maximum.reduce([get("coulomb_nm"), get("stiction_nm"), get("frictionloss_nm")])
    fixed = friction + get("torque_offset_nm") + get("torque_quantum_nm") + NOISE_SIGMAS * get("torque_noise_std_nm")
    return fixed[None, :] + get("torque_gain_error")[None, :] * np.abs(tau_static)


def _friction(robot: dict | None) -> np.ndarray:
    get = _profile_fields(robot)
    if get is None:
        return np.zeros(6)
    return np.maximum.reduce([get("coulomb_nm"), get("stiction_nm"), get("frictionloss_nm")])


def _noise_std(robot: dict | None) -> np.ndarray:
    get = _profile_fields(robot)
    return np.zeros(6) if get is None else get("torque_noise_std_nm")


def model_static(robot: dict | None, q: np.ndarray, payload_kg: np.ndarray, cog_m: np.ndarray) -> np.ndarray | None:
    """(N, 6) the static torque of the manifest's arm at the rows' postures and payloads, or None
    when the manifest's arm is not the UR5 this project models (nothing to compare with)."""
    if not isinstance(robot, dict) or robot.get("arm_hash") != description.describe(None)["arm_hash"]:
        return None
    out = np.empty_like(q)
    cogs, which = np.unique(cog_m, axis=0, return_inverse=True)
    for i, cog in enumerate(cogs):
        rows = np.flatnonzero(which.reshape(-1) == i)
        out[rows] = dh.static_torque(q[rows], payload_kg[rows], cog)
    return out


def plausibility_problems(manifest: dict, data: dict, settled: np.ndarray, two_sided: bool) -> tuple[list[str], dict]:
    """What says the rows were not measured by the manifest's robot (see the module docstring), and
    the figures the report carries."""
    robot = manifest.get("robot")
    q, tau, static = get_q(data), get_tau(data), get_tau_static(data)
    problems, report = [], {}
    attachment = manifest.get("attachment")
    expected = None if attachment else model_static(
        robot, q, np.asarray(data["payload_kg"], float),
        np.stack([np.asarray(data[c], float) for c in ds.COG_COLUMNS], axis=1))
    if expected is None:
        report["tau_static_model"] = f"not checked (attachment {attachment!r})" if attachment else \
            "not checked (the manifest's arm is not the modelled UR5)"
    else:
        off = np.abs(static - expected).max(axis=1) > MODEL_TOL_NM
        report["tau_static_model_off_rows"] = int(off.sum())
        report["tau_static_model"] = "checked"
        if off.any():
            r = int(np.flatnonzero(off)[0])
            problems.append(f"{int(off.sum())} rows' tau_static is not the static torque of the manifest's robot at "
                            f"their posture and payload (e.g. posture {int(data['posture_id'][r])}: "
                            f"{np.round(static[r], 3).tolist()} against {np.round(expected[r], 3).tolist()} Nm)")
    # Without sensing noise two postures that differ only where gravity does not act (joint 1, and
    # joint 6 with the payload on its axis) settle to the very same torque: only a noisy robot's
    # identical torques say the rows were not measured.
    _, first, counts = np.unique(tau, axis=0, return_index=True, return_counts=True)
    repeated = counts > 1
    if repeated.any() and (_noise_std(robot) > 0).any():
        same_q = [np.unique(q[(tau == tau[i]).all(axis=1)], axis=0).shape[0] > 1 for i in first[repeated]]
        n_same = int(sum(c for c, s in zip(counts[repeated], same_q) if s))
        report["identical_torque_rows"] = n_same
        if n_same:
            problems.append(f"{n_same} rows of different postures carry the very same torque vector: not measured")
    err = (tau - static)[settled]
    noisy = _noise_std(robot) > 0
    if len(err) >= MIN_ROWS_FOR_STATISTICS and noisy.any():
        constant = noisy & (np.ptp(err, axis=0) < 1e-9)
        if constant.any():
            problems.append(f"tau - tau_static is the same on every settled row on joints "
                            f"{(np.flatnonzero(constant) + 1).tolist()}, on a robot whose torque sensing has noise: "
                            f"not measured")
    if two_sided and settled.sum() >= MIN_ROWS_FOR_STATISTICS:
        centre = (tau - sensed_static(robot, static))[settled].mean(axis=0)
        bound = TAU_STATIC_TOL_NM + CENTRE_BIAS_SHARE * _friction(robot)
        report["centre_bias_nm"] = centre.round(4).tolist()
        far = np.abs(centre) > bound
        if far.any():
            j = int(np.argmax(np.abs(centre) - bound))
            problems.append(f"the rows sit {centre[j]:+.3f} Nm off the centre of the friction band on joint {j + 1} "
                            f"on average (a two-sided dataset: at most {bound[j]:.3f} Nm): a constant offset, not "
                            f"a measurement")
    return problems, report


def sensed_static(robot: dict | None, tau_static: np.ndarray) -> np.ndarray:
    """(N, 6) [Nm]: what the dataset's robot's torque sensing reports of the static torque (gain
    error and offset; the static torque itself for the ideal robot): the centre of the friction band."""
    get = _profile_fields(robot)
    if get is None:
        return tau_static
    return (1.0 + get("torque_gain_error", True))[None, :] * tau_static + get("torque_offset_nm", True)[None, :]


def read_shards(path, columns=COLUMNS):
    """(data sorted by posture_id, [(shard, why)] of the unreadable ones) of a dataset's shards."""
    tables, bad = [], []
    for p in shard_paths(path):
        try:
            tables.append(ds._read_shard(p, list(columns)))   # as read_dataset reads it (old schemas too)
        except (OSError, pa.ArrowException, KeyError, ValueError) as e:
            bad.append((p, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"))
    if not tables:
        return None, bad
    return ds.columns_by_posture(tables, list(columns)), bad


def quarantine(path, shards) -> list[str]:
    """Move shards into <dataset>/quarantine/ (out of the collector's and readers' sight)."""
    qdir = Path(path) / QUARANTINE_DIR
    qdir.mkdir(exist_ok=True)
    moved = []
    for p in shards:
        dest = qdir / p.name
        n = 1
        while dest.exists():
            dest, n = qdir / f"{p.stem}.{n}{p.suffix}", n + 1
        shutil.move(str(p), str(dest))
        moved.append(str(dest))
    return moved


def check(path, tau_static_tol_nm: float = TAU_STATIC_TOL_NM, repair: bool = False) -> dict:
    manifest = read_manifest(path)
    data, bad_shards = read_shards(path)
    problems = [f"unreadable shard {p.name} (truncated or corrupt: {why}); `ahl-data check --repair` moves it "
                f"to {QUARANTINE_DIR}/ and the collector's resume collects its rows again" for p, why in bad_shards]
    moved = quarantine(path, [p for p, _ in bad_shards]) if repair and bad_shards else []
    if data is None:
        problems.append("no readable shard")
        return {"path": str(path), "rows": 0, "total": int(manifest.get("total", 0)), "ok": False,
                "problems": problems, "quarantined": moved, "unreadable_shards": [str(p) for p, _ in bad_shards]}
    # The planned count; a dataset written in one go (lab.fixtures) has only its manifest's row count.
    total = int(manifest.get("total") or manifest["config"].get("total") or (manifest.get("counts") or {}).get("rows")
                or len(data["posture_id"]))
    ids = data["posture_id"]
    problems += _id_problems(ids, total)
    two_sided = (manifest.get("config") or {}).get("sides", 1) == 2
    band = get_band(data)
    problems += _column_problems(data, band, two_sided)
    q, tau, static = get_q(data), get_tau(data), get_tau_static(data)
    # an unsettled row is where the arm was when the settle rule gave up (a heavy payload may sag it
    # out of Table I): only settled ones must lie in it
    outside = ~in_workspace(q, tol_rad=WORKSPACE_TOL_RAD)
    settled = data["settled"].astype(bool)
    if (outside & settled).any():
        problems.append(f"{int((outside & settled).sum())} settled postures outside Table I")
    if not np.isin(data["split"].astype(str), ["train", "test"]).all():
        problems.append("rows without a train/test split")
    digest = content_hash(data)
    if manifest.get("content_hash") and manifest["content_hash"] != digest:
        problems.append(f"the rows' content hash {digest[:12]} is not the manifest's {manifest['content_hash'][:12]}")
    err = (tau - static)[settled]
    off, off_problems = _tau_static_off(manifest, ids, tau, static, settled, tau_static_tol_nm)
    problems += off_problems
    implausible, plausibility = plausibility_problems(manifest, data, settled, two_sided)
    problems += implausible
    settle = data["settle_s"]
    robot = manifest.get("robot")
    return {
        "path": str(path), "rows": int(len(ids)), "total": total, "ok": not problems, "problems": problems,
        "content_hash": digest, "robot_hash": (robot or {}).get("hash"),
        "settled": int(settled.sum()), "unsettled": int((~settled).sum()),
        "unsettled_outside_table1": int((outside & ~settled).sum()),
        "split": {s: int((data["split"] == s).sum()) for s in ("train", "test")},
        "settle_s": {p: float(np.percentile(settle, p)) for p in (0, 50, 90, 99, 100)} if len(settle) else {},
        "noise_floor_rms_nm": np.sqrt((err ** 2).mean(axis=0)).round(6).tolist() if len(err) else None,
        "noise_floor_max_nm": np.abs(err).max(axis=0).round(6).tolist() if len(err) else None,
        "tau_static_tol_nm": tau_static_tol_nm, "tau_static_off_rows": int(off.any(axis=1).sum()),
        # where in the friction band the rows sit: mean of (tau - tau_static) sign(tau_static) per joint,
        # and the same against what the sensing reports of the static torque (the band's centre)
        "gravity_side_bias_nm": (((tau - static) * np.sign(static))[settled]).mean(axis=0).round(4).tolist()
        if settled.any() else None,
        "friction_side_bias_nm": (((tau - sensed_static(robot, static)) * np.sign(static))[settled])
        .mean(axis=0).round(4).tolist() if settled.any() else None,
        "band_half_width_median_nm": np.median(band, axis=0).round(4).tolist() if two_sided and len(band) else None,
        "tau_min_nm": tau.min(axis=0).round(3).tolist(), "tau_max_nm": tau.max(axis=0).round(3).tolist(),
        "payload_kg": [float(data["payload_kg"].min()), float(data["payload_kg"].max())],
        "unreadable_shards": [str(p) for p, _ in bad_shards], "quarantined": moved, **plausibility,
    }


def _id_problems(ids, total: int) -> list[str]:
    """Posture ids: unique and every one of 0..total-1."""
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
    return problems


def _column_problems(data: dict, band: np.ndarray, two_sided: bool) -> list[str]:
    """No NaN in the numeric columns (the band's only on a two-sided dataset); the band where it belongs."""
    problems = []
    numeric = [c for c in COLUMNS if data[c].dtype.kind == "f" and (two_sided or c not in BAND_COLUMNS)]
    nan_cols = [c for c in numeric if np.isnan(data[c]).any()]
    if nan_cols:
        problems.append(f"NaN in {nan_cols}")
    if two_sided and (band < 0).any():
        problems.append(f"{int((band < 0).any(axis=1).sum())} rows with a negative friction band")
    if not two_sided and np.isfinite(band).any():
        problems.append("a one-sided dataset with friction band values")
    return problems


def _tau_static_off(manifest: dict, ids, tau, static, settled, tau_static_tol_nm: float) -> tuple[np.ndarray, list[str]]:
    """(settled rows x joints whose |tau - tau_static| exceeds the tolerance, the problem they make)."""
    err = (tau - static)[settled]
    tol = tau_static_tol_nm + profile_allowance(manifest.get("robot"), static[settled])
    # A synthetic dataset (lab.fixtures) records its added noise in the config, not in a robot profile.
    tol = tol + NOISE_SIGMAS * _per_joint(manifest.get("config", {}).get("noise_std_nm", 0.0))
    with np.errstate(invalid="ignore"):
        off = ~(np.abs(err) <= tol)          # NaN counts as off
    if not off.any():
        return off, []
    rows = np.flatnonzero(off.any(axis=1))
    r, j = np.unravel_index(np.nanargmax(np.where(off, np.abs(err) - tol, -np.inf)), err.shape)
    return off, [f"{rows.size} settled rows have tau_static off their measured tau by more than the tolerance "
                 f"({tau_static_tol_nm:g} Nm + the robot profile's allowance), e.g. posture "
                 f"{int(ids[settled][r])} joint {j + 1}: tau {tau[settled][r, j]:.4f}, tau_static "
                 f"{static[settled][r, j]:.4f} Nm: these static torques were not computed where the rows "
                 f"were measured"]


def print_report(r: dict) -> None:
    print(f"dataset {r['path']}: {r['rows']} rows of {r['total']}  ->  {'OK' if r['ok'] else 'PROBLEMS'}")
    for p in r["problems"]:
        print(f"  problem: {p}")
    for m in r.get("quarantined", []):
        print(f"  repaired: moved an unreadable shard to {m}; run the same collector command to collect its rows again")
    if "content_hash" not in r:
        return
    print(f"  content hash {r['content_hash']}  (robot {str(r['robot_hash'])[:12]})")
    print(f"  settled {r['settled']}, unsettled {r['unsettled']}; split {r['split']}; payload {r['payload_kg']} kg")
    if r["settle_s"]:
        s = r["settle_s"]
        print(f"  settle time [s]: min {s[0]:.3f}  median {s[50]:.3f}  p90 {s[90]:.3f}  p99 {s[99]:.3f}  max {s[100]:.3f}")
    if r["noise_floor_rms_nm"] is not None:
        print("  joint            " + "".join(f"{j:>10}" for j in range(1, 7)))
        print("  |tau-static| RMS " + "".join(f"{v:10.5f}" for v in r["noise_floor_rms_nm"]))
        print("  |tau-static| max " + "".join(f"{v:10.5f}" for v in r["noise_floor_max_nm"]))
    if r.get("gravity_side_bias_nm") is not None:
        print("  gravity-side bias" + "".join(f"{v:10.5f}" for v in r["gravity_side_bias_nm"]))
        print("  friction-side    " + "".join(f"{v:10.5f}" for v in r["friction_side_bias_nm"]))
    if r.get("band_half_width_median_nm") is not None:
        print("  band half-width  " + "".join(f"{v:10.5f}" for v in r["band_half_width_median_nm"]))
    print("  tau min [Nm]     " + "".join(f"{v:10.2f}" for v in r["tau_min_nm"]))
    print("  tau max [Nm]     " + "".join(f"{v:10.2f}" for v in r["tau_max_nm"]))


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["check"]:  # `ahl-data check PATH`
        argv = argv[1:]
    p = argparse.ArgumentParser(prog="ahl-data check", description=__doc__.splitlines()[0],
                                epilog="Exit code 0 when every dataset is OK, 1 otherwise.")
    p.add_argument("datasets", nargs="+")
    p.add_argument("--json", action="store_true", default=CheckConfig.json, help=_help("json"))
    p.add_argument("--repair", action="store_true", default=CheckConfig.repair, help=_help("repair"))
    add_other_config_args(p, CheckConfig)
    cfg = config_or_exit(p, CheckConfig, p.parse_args(argv))
    reports = [check(d, cfg.tau_static_tol_nm, cfg.repair) for d in cfg.datasets]
    if cfg.json:
        print(json.dumps(reports, indent=2))
    else:
        for r in reports:
            print_report(r)
    sys.exit(0 if all(r["ok"] for r in reports) else 1)


def _help(name: str) -> str:
    return next(f.metadata["help"] for f in dataclasses.fields(CheckConfig) if f.name == name)


if __name__ == "__main__":
    main()
