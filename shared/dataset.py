"""Equilibrium datasets on disk: a manifest plus parquet shards.

Layout of a dataset directory::

    <dataset>/manifest.json        schema_version, config (dict), seed, code_version, counts, ...
    <dataset>/shards/*.parquet     one or more shards, each a table with the columns below

Columns (``COLUMNS``; one row per posture):
    posture_id            int64    unique id of the posture within the dataset
    q1..q6                float64  measured joint angles at equilibrium [rad]
    tau1..tau6            float64  controller torque at equilibrium [Nm] (the training target)
    payload_kg            float64  payload mass at the flange [kg]
    cog_x_m, cog_y_m, cog_z_m  float64  payload centre of gravity in the flange frame [m]
    sampler               string   id of the sampler stack (simulator + PID process) that recorded the row,
                                   e.g. "s0" (docs/data.md; the posture generator is the manifest's
                                   config["generator"]); lab.fixtures' synthetic datasets write "synthetic"
    settle_s              float64  simulated time waited before recording [s]
    settled               bool     whether the settle criterion was met
    approach              int64    how the arm entered the posture: -1 at rest; else a 6-bit mask,
                                   bit j set = joint j arrived moving +, clear = moving - (with joint
                                   friction it decides where in the friction band the arm stopped)
    split                 string   "train" or "test" (see assign_split)
    tau_static1..6        float64  exact simulator static torque at q [Nm]: for analysis (noise floor)
                                   only, NEVER a training input
    band1..band6          float64  two-sided rows: half the difference of the torques at rest arriving
                                   from either side [Nm] (the friction band's half-width there); NaN
                                   for one-sided rows

Writing (the collector's API)::

    writer = ShardWriter(dataset_dir, sampler="s0")
    writer.write({"posture_id": ids, "q1": ..., ...})       # one call = one shard, atomically visible
    write_manifest(dataset_dir, config={...}, seed=0, code_version="...")   # counts filled in from shards

``ShardWriter.write`` validates the batch (all columns, equal lengths, dtypes), writes a temp file in
``shards/`` and ``os.replace``s it to ``shard-<sampler>-<uuid8>-<n>.parquet``: readers never see a
partial shard; names are unique per writer. ``split`` may be omitted from the batch when the writer was
given ``split_seed``: it is then filled in by ``assign_split``; ``approach`` may be omitted (-1: at rest),
and so may ``band1..6`` (NaN). Shards of schema version 1 (no ``approach`` column) read with approach
-1; shards before version 3 (no band columns) read with band NaN.

Reading::

    data = read_dataset(dir)            # dict column -> np.ndarray, all shards, sorted by posture_id
    q, tau = get_q(data), get_tau(data) # (N, 6) each;  get_tau_static(data) for analysis
    train = select(data, data["split"] == "train")
    manifest_hash(dir)                  # sha256 over the manifest's content and the shards' bytes
    content_hash(data)                  # sha256 of the rows, whatever their order and shards

The manifest's ``robot`` entry is the robot description (shared.ur5.description) of the simulator(s)
that recorded the rows.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_VERSION = 3
READABLE_SCHEMA_VERSIONS = (1, 2, 3)    # 1: before the approach column; 2: before the band columns
N_JOINTS = 6
Q_COLUMNS = tuple(f"q{i}" for i in range(1, N_JOINTS + 1))
TAU_COLUMNS = tuple(f"tau{i}" for i in range(1, N_JOINTS + 1))
TAU_STATIC_COLUMNS = tuple(f"tau_static{i}" for i in range(1, N_JOINTS + 1))
COG_COLUMNS = ("cog_x_m", "cog_y_m", "cog_z_m")
BAND_COLUMNS = tuple(f"band{i}" for i in range(1, N_JOINTS + 1))
SPLITS = ("train", "test")

# column -> numpy dtype kind used for validation and the arrow type
_SCHEMA = (
    [("posture_id", pa.int64())]
    + [(c, pa.float64()) for c in Q_COLUMNS]
    + [(c, pa.float64()) for c in TAU_COLUMNS]
    + [("payload_kg", pa.float64())]
    + [(c, pa.float64()) for c in COG_COLUMNS]
    + [("sampler", pa.string()), ("settle_s", pa.float64()), ("settled", pa.bool_()), ("split", pa.string()),
       ("approach", pa.int64())]
    + [(c, pa.float64()) for c in TAU_STATIC_COLUMNS]
    + [(c, pa.float64()) for c in BAND_COLUMNS]
)
COLUMNS = tuple(name for name, _ in _SCHEMA)
ARROW_SCHEMA = pa.schema(_SCHEMA)
MANIFEST_NAME = "manifest.json"
SHARD_DIR = "shards"


def assign_split(posture_ids, seed: int) -> np.ndarray:
    """Deterministic ~50/50 "train"/"test" labels, a pure function of (posture_id, seed).

    A hash (splitmix64) of id and seed decides each row, so a resumed or sharded run labels every
    posture the same way regardless of order or batch boundaries.
    """
    ids = np.asarray(posture_ids, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        z = ids + np.uint64(0x9E3779B97F4A7C15) * (np.uint64(seed & 0xFFFFFFFFFFFFFFFF) + np.uint64(1))
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return np.where((z >> np.uint64(63)) == 0, "train", "test").astype(object)


def _validate_batch(batch: dict) -> int:
    missing = [c for c in COLUMNS if c not in batch]
    if missing:
        raise ValueError(f"batch lacks columns {missing}")
    extra = [c for c in batch if c not in COLUMNS]
    if extra:
        raise ValueError(f"batch has unknown columns {extra}")
    lengths = {c: len(np.asarray(batch[c]).reshape(-1)) for c in COLUMNS}
    n = lengths["posture_id"]
    bad = {c: k for c, k in lengths.items() if k != n}
    if bad:
        raise ValueError(f"columns differ in length from posture_id ({n}): {bad}")
    split = np.asarray(batch["split"]).astype(str)
    if not np.all(np.isin(split, SPLITS)):
        raise ValueError(f"split must be one of {SPLITS}")
    return n


class ShardWriter:
    """Writes batches as parquet shards of one dataset, atomically (temp file + os.replace).

    ``sampler``: id of the sampler stack that recorded the rows (the ``sampler`` column's default)."""

    def __init__(self, dataset_dir, sampler: str, split_seed: int | None = None):
        if not sampler or not all(ch.isalnum() or ch in "_-" for ch in sampler):
            raise ValueError(f"sampler must be a non-empty [A-Za-z0-9_-] name, got {sampler!r}")
        self.dataset_dir = Path(dataset_dir)
        self.shard_dir = self.dataset_dir / SHARD_DIR
        self.shard_dir.mkdir(parents=True, exist_ok=True)
        self.sampler = sampler
        self.split_seed = split_seed
        self.writer_id = uuid.uuid4().hex[:8]
        self.n_written = 0
        self.paths: list[Path] = []

    def write(self, batch: dict) -> Path | None:
        """Write one shard from column arrays; returns its path (None for an empty batch)."""
        batch = dict(batch)
        if "sampler" not in batch and "posture_id" in batch:
            batch["sampler"] = np.full(len(np.asarray(batch["posture_id"])), self.sampler, dtype=object)
        if "split" not in batch and self.split_seed is not None and "posture_id" in batch:
            batch["split"] = assign_split(batch["posture_id"], self.split_seed)
        if "approach" not in batch and "posture_id" in batch:
            batch["approach"] = np.full(len(np.asarray(batch["posture_id"])), -1, dtype=np.int64)
        for c in BAND_COLUMNS:
            if c not in batch and "posture_id" in batch:
                batch[c] = np.full(len(np.asarray(batch["posture_id"])), np.nan)
        n = _validate_batch(batch)
        if n == 0:
            return None
        arrays = []
        for name, typ in _SCHEMA:
            col = np.asarray(batch[name]).reshape(-1)
            if typ == pa.string():
                col = col.astype(str).astype(object)
            arrays.append(pa.array(col, type=typ))
        table = pa.Table.from_arrays(arrays, schema=ARROW_SCHEMA)
        name = f"shard-{self.sampler}-{self.writer_id}-{self.n_written:05d}.parquet"
        final = self.shard_dir / name
        tmp = self.shard_dir / f".{name}.tmp"
        pq.write_table(table, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, final)
        self.n_written += 1
        self.paths.append(final)
        return final


def shard_paths(dataset_dir) -> list[Path]:
    """Completed shards (temp files excluded), sorted by name."""
    d = Path(dataset_dir) / SHARD_DIR
    if not d.is_dir():
        return []
    return sorted(p for p in d.glob("*.parquet") if not p.name.startswith("."))


def read_dataset(dataset_dir, columns=None) -> dict[str, np.ndarray]:
    """All shards as column arrays, sorted by posture_id (strings as object arrays)."""
    paths = shard_paths(dataset_dir)
    if not paths:
        raise FileNotFoundError(f"{dataset_dir}: no shards in {SHARD_DIR}/")
    cols = list(COLUMNS if columns is None else columns)
    if "posture_id" not in cols:
        cols = ["posture_id"] + cols
    return columns_by_posture([_read_shard(p, cols) for p in paths], cols)


def columns_by_posture(tables: list, cols: list[str]) -> dict:
    """Shard tables (each holding cols, posture_id among them) -> {column: array}, rows in posture order."""
    table = pa.concat_tables(tables)
    out = {}
    for c in cols:
        arr = table.column(c).to_numpy()
        out[c] = arr.astype(object) if arr.dtype.kind in "OUS" else arr
    order = np.argsort(out["posture_id"], kind="stable")
    return {c: v[order] for c, v in out.items()}


def _read_shard(path: Path, cols: list[str]) -> pa.Table:
    """One shard's columns; an older shard reads its missing columns with approach = -1 (schema 1)
    and band NaN (schemas 1, 2)."""
    names = set(pq.read_schema(path).names)
    missing = [c for c in cols if c not in names and (c == "approach" or c in BAND_COLUMNS)]
    if not missing:
        return pq.read_table(path, columns=cols)
    table = pq.read_table(path, columns=[c for c in cols if c not in missing])
    for c in missing:
        fill = np.full(table.num_rows, -1, dtype=np.int64) if c == "approach" else np.full(table.num_rows, np.nan)
        table = table.append_column(c, pa.array(fill))
    return table.select(cols)


def select(data: dict, mask) -> dict[str, np.ndarray]:
    """Rows of data where mask (bool or index array)."""
    return {c: v[mask] for c, v in data.items()}


def get_band(data) -> np.ndarray:
    """(N, 6) friction band half-widths [Nm] (NaN where a row is one-sided)."""
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in BAND_COLUMNS], axis=1)


def get_q(data) -> np.ndarray:
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in Q_COLUMNS], axis=1)


def get_tau(data) -> np.ndarray:
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in TAU_COLUMNS], axis=1)


def get_tau_static(data) -> np.ndarray:
    """Exact simulator static torque (analysis only: never a training input)."""
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in TAU_STATIC_COLUMNS], axis=1)


def get_cog(data) -> np.ndarray:
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in COG_COLUMNS], axis=1)


def code_version() -> str:
    """git describe of the working tree this runs from, or "unknown"."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def write_manifest(dataset_dir, config: dict, seed: int, code_version_str: str | None = None,
                   extra: dict | None = None) -> dict:
    """Write manifest.json atomically; counts (rows, per split, shards, settled) come from the shards."""
    d = Path(dataset_dir)
    d.mkdir(parents=True, exist_ok=True)
    counts = {"rows": 0, "shards": 0, "train": 0, "test": 0, "settled": 0}
    paths = shard_paths(d)
    if paths:
        data = read_dataset(d, columns=["split", "settled"])
        counts = {"rows": int(len(data["posture_id"])), "shards": len(paths),
                  "train": int(np.sum(data["split"] == "train")), "test": int(np.sum(data["split"] == "test")),
                  "settled": int(np.sum(data["settled"]))}
    manifest = {"schema_version": SCHEMA_VERSION, "config": config, "seed": int(seed),
                "code_version": code_version_str if code_version_str is not None else code_version(),
                "counts": counts, "columns": list(COLUMNS)}
    manifest.update(extra or {})
    tmp = d / f".{MANIFEST_NAME}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, d / MANIFEST_NAME)
    return manifest


def read_manifest(dataset_dir) -> dict:
    m = json.loads((Path(dataset_dir) / MANIFEST_NAME).read_text())
    if m.get("schema_version") not in READABLE_SCHEMA_VERSIONS:
        raise ValueError(f"{dataset_dir}: schema_version {m.get('schema_version')} is not one of {READABLE_SCHEMA_VERSIONS}")
    return m


def content_hash(data: dict) -> str:
    """sha256 of a dataset's rows, independent of row order, shard boundaries and which sampler
    recorded a row (the ``sampler`` column is left out): the identity of what was measured."""
    order = np.argsort(np.asarray(data["posture_id"]), kind="stable")
    h = hashlib.sha256()
    for c in COLUMNS:
        if c == "sampler" or c not in data:
            continue
        col = np.asarray(data[c])[order]
        if c in BAND_COLUMNS and np.isnan(col).all():
            continue      # not measured (one-sided, or written before the band columns): as before them
        h.update(c.encode() + b"\0")
        if col.dtype.kind in "OUS":
            h.update("\0".join(map(str, col.tolist())).encode())
        elif col.dtype.kind == "b":
            h.update(col.astype(np.uint8).tobytes())
        else:
            h.update(np.ascontiguousarray(col, dtype="<f8" if col.dtype.kind == "f" else "<i8").tobytes())
    return h.hexdigest()


def manifest_hash(dataset_dir) -> str:
    """sha256 over the canonical manifest JSON and every shard's name and bytes (identifies a dataset)."""
    d = Path(dataset_dir)
    h = hashlib.sha256()
    h.update(json.dumps(json.loads((d / MANIFEST_NAME).read_text()), sort_keys=True).encode())
    for p in shard_paths(d):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()
