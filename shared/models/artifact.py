"""The artifact format: ``<name>.npz`` (weights, plain arrays, no pickle) + ``<name>.json`` (metadata:
kind, version, the ELM description(s), the weights' sha256, and ``provenance``: the datasets with their
content hashes, payload range and CoGs, the robot description, the training settings), and what an
artifact's signature covers (``signed_bytes``; shared.trust signs and checks it).

``artifact_bytes`` / ``load_artifact_bytes`` work on bytes (what the model server sends);
``save_artifact`` / ``load_artifact`` on files (``path``: a stem, ``.json``/``.npz`` name, or a directory
holding ``model.npz`` + ``model.json``).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from shared.elm import check_precision
from shared.models.base import KINDS, Model

ARTIFACT_VERSION = 1


def provenance(datasets: list[dict], robot: dict | None, training: dict) -> dict:
    """The metadata's "provenance" entry: datasets (each {path, content_hash, rows, payload_range_kg,
    payload_cogs_m, ...}), their joint payload range and CoGs, the robot description, the settings."""
    lo = [d["payload_range_kg"][0] for d in datasets if d.get("payload_range_kg")]
    hi = [d["payload_range_kg"][1] for d in datasets if d.get("payload_range_kg")]
    cogs = sorted({tuple(c) for d in datasets for c in d.get("payload_cogs_m", [])})
    return {"datasets": datasets, "payload_range_kg": [min(lo), max(hi)] if lo else None,
            "payload_cogs_m": [list(c) for c in cogs], "robot": robot, "training": training}


def artifact_paths(path) -> tuple[Path, Path]:
    """(weights .npz, metadata .json) for a directory, a stem, or either file name."""
    p = Path(path)
    if p.is_dir() or (not p.suffix and str(path).endswith(os.sep)):
        return p / "model.npz", p / "model.json"
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def artifact_name(path) -> str:
    """The name an artifact is served under (the model server's directory scan): its file stem, or
    its directory's name for DIR/model.json."""
    json_path = artifact_paths(path)[1]
    return json_path.parent.name if json_path.name == "model.json" else json_path.stem


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


SIGNATURE_FIELD = "signature"   # the metadata entry shared.trust signs into (not itself signed)


def signed_bytes(npz: bytes, metadata: dict) -> bytes:
    """What an artifact's signature covers (shared.trust): a domain tag, the weights' sha256 and
    the canonical JSON (sorted keys, no spaces, ASCII) of every metadata entry but the signature."""
    rest = {k: v for k, v in metadata.items() if k != SIGNATURE_FIELD}
    canonical = json.dumps(rest, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_json_default)
    return b"ahl-artifact-v1\n" + hashlib.sha256(npz).hexdigest().encode() + b"\n" + canonical.encode()


def _metadata_json(meta: dict) -> bytes:
    return (json.dumps(meta, indent=2, sort_keys=True, default=_json_default) + "\n").encode()


def write_metadata(json_path, meta: dict) -> None:
    """Rewrite an artifact's metadata file atomically (e.g. to add its signature)."""
    _atomic_write_bytes(Path(json_path), _metadata_json(meta))


def artifact_bytes(model: Model, metadata: dict[str, Any] | None = None) -> tuple[bytes, bytes]:
    """(npz bytes, JSON bytes) of a model. ``metadata`` is merged over the model's own; ``kind``,
    ``version``, the description and the weights' sha256 are filled in. model.metadata is updated.
    A signature the model's metadata carried is dropped: it would not match the new artifact."""
    if KINDS.get(model.kind) is not type(model):
        raise ValueError(f"unknown model kind {model.kind!r}")
    buf = io.BytesIO()
    np.savez(buf, **model.arrays())
    data = buf.getvalue()
    meta = {k: v for k, v in model.metadata.items() if k != SIGNATURE_FIELD}
    meta.update(metadata or {})
    meta.update({"kind": model.kind, "version": ARTIFACT_VERSION,
                 "weights_sha256": hashlib.sha256(data).hexdigest(), "model": model.describe()})
    model.metadata = meta
    return data, _metadata_json(meta)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_artifact(path, model: Model, metadata: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write model weights (.npz) and metadata (.json) atomically; returns both paths."""
    npz_path, json_path = artifact_paths(path)
    data, meta = artifact_bytes(model, {**(metadata or {}), "weights_file": npz_path.name})
    _atomic_write_bytes(npz_path, data)
    _atomic_write_bytes(json_path, meta)
    return npz_path, json_path


def load_artifact_bytes(npz: bytes, meta_json: bytes | str | dict, device=None, verify: bool = True,
                        precision: str = "float64") -> Model:
    """A model from an artifact's bytes; checks the version and (verify) the weights' sha256."""
    check_precision(precision)
    meta = meta_json if isinstance(meta_json, dict) else json.loads(meta_json)
    if not isinstance(meta, dict):
        raise ValueError("artifact metadata is not a JSON object")
    if meta.get("version") != ARTIFACT_VERSION:
        raise ValueError(f"artifact version {meta.get('version')} != {ARTIFACT_VERSION}")
    if verify and hashlib.sha256(npz).hexdigest() != meta.get("weights_sha256"):
        raise ValueError("the weights do not match the sha256 in the metadata")
    cls = KINDS.get(meta.get("kind"))
    if cls is None:
        raise ValueError(f"unknown artifact kind {meta.get('kind')!r}; known: {sorted(KINDS)}")
    with np.load(io.BytesIO(npz), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    desc = meta.get("model", {})
    try:
        model = cls.from_stored(arrays, desc if isinstance(desc, dict) else {}, meta, device)
    except (KeyError, TypeError) as e:
        raise ValueError(f"a {cls.kind!r} artifact lacks {e}") from None
    return model.set_precision(precision)


def load_artifact(path, device=None, verify: bool = True, precision: str = "float64") -> Model:
    """Load a model written by save_artifact (see load_artifact_bytes)."""
    npz_path, json_path = artifact_paths(path)
    try:
        return load_artifact_bytes(npz_path.read_bytes(), json_path.read_bytes(), device, verify, precision)
    except ValueError as e:
        raise ValueError(f"{json_path}: {e}") from None
