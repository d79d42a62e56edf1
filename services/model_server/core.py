"""Model server logic, pure: a directory of artifacts, versions, and predictions from request bytes.

A model directory holds artifacts written by ``shared.models.save_artifact``: ``<name>.json`` +
``<name>.npz`` (or a sub-directory ``<name>/model.json``). The artifact's name is its file stem.
``ModelStore.scan()`` (called periodically by the service) loads new artifacts and reloads changed ones
(the weights' sha256 or the signature in the JSON changed); a broken artifact is reported and the
previous version kept. The server does not judge signatures (it holds no key: the consumer verifies,
shared.trust); its metadata says which key id signed each artifact.

Predictions are bounded (``answer_predict``): at most ``max_batch_postures`` postures per query,
every posture inside the joint limits (shared.ur5.params.JOINT_LIMIT_RAD), a payload in
0..shared.limits.MAX_PAYLOAD_KG, and nothing is answered beyond the actuator limits: a query whose
predicted torque is non-finite or above shared.ur5.params.TORQUE_LIMIT_NM on any joint gets an error
reply. Each refusal is a ``RequestError`` whose ``reason`` names the service's counter.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared import codec, models
from shared.codec import PARAM_HAS_PAYLOAD, PARAM_PAYLOAD_KG, CodecError, Kind
from shared.config import require
from shared.limits import MAX_PAYLOAD_KG, rows_in_joint_limits
from shared.trust import signature_of
from shared.ur5.params import TORQUE_LIMIT_NM

MAX_BATCH = codec.MAX_ARMS   # postures per query (the codec's K limit)


@dataclass(frozen=True)
class ModelServerConfig:
    SECTION = "model_server"
    model_dir: str = field(default="models/default", metadata={"help": "directory of model artifacts"})
    default_model: str = field(default="", metadata={"help": "artifact answering a query without ?model= ('' = first by name)"})
    scan_period_s: float = field(default=1.0, metadata={"help": "how often the directory is checked for new versions"})
    meta_period_s: float = field(default=1.0, metadata={"help": "period of the metadata publication"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    inline_max_postures: int = field(default=16, metadata={"help": "a predict query of at most this many postures, with none waiting, is answered on the receiving thread (0: never)"})
    predict_queue: int = field(default=16, metadata={"help": "predict queries waiting at most (more get a 'busy' error reply at once)"})
    max_batch_postures: int = field(default=1024, metadata={"help": "most postures answered per predict query"})
    server_key_file: str = field(default="", metadata={"help": "key file (KEY_ID HEX, mode 600) this server proves its identity with on ahl/model/identity ('' = none)"})

    def __post_init__(self):
        require(self.scan_period_s > 0 and self.meta_period_s > 0 and self.stats_period_s > 0, "periods must be > 0")
        require(1 <= self.predict_queue <= 1024, f"predict_queue must be in 1..1024, got {self.predict_queue}")
        require(0 <= self.inline_max_postures <= 64, f"inline_max_postures must be in 0..64, got {self.inline_max_postures}")
        require(1 <= self.max_batch_postures <= MAX_BATCH,
                f"max_batch_postures must be in 1..{MAX_BATCH}, got {self.max_batch_postures}")


class RequestError(ValueError):
    """A query the server answers with an error reply; ``reason`` is the counter it goes to."""

    def __init__(self, message: str, reason: str = "predict_refused"):
        super().__init__(message)
        self.reason = reason


@dataclass
class Entry:
    name: str
    json_path: Path
    npz_path: Path
    sha256: str
    version: int          # counts loads of this name (1 = first)
    model: object
    metadata: dict

    def describe(self) -> dict:
        m = self.metadata
        prov = self.model.provenance
        return {"name": self.name, "kind": m.get("kind"), "version": self.version, "sha256": self.sha256,
                "payload_kg": m.get("model", {}).get("payload_kg"), "metrics": m.get("metrics"),
                "inputs": m.get("inputs"), "outputs": m.get("outputs"),
                "payload_range_kg": self.model.payload_range_kg and list(self.model.payload_range_kg),
                "payload_cogs_m": prov.get("payload_cogs_m"), "training": prov.get("training"),
                "datasets": [{k: d.get(k) for k in ("path", "content_hash", "rows", "payload_range_kg")}
                             for d in prov.get("datasets", []) if isinstance(d, dict)],
                "robot": None if self.model.robot is None else {
                    k: self.model.robot.get(k) for k in ("hash", "arm_hash", "profile")},
                "signed_key_id": (signature_of(m) or {}).get("key_id")}


def _artifact_files(model_dir: Path) -> dict[str, Path]:
    out = {}
    for j in sorted(model_dir.glob("*.json")):
        if j.with_suffix(".npz").exists():
            out[j.stem] = j
    for j in sorted(model_dir.glob("*/model.json")):
        if j.with_name("model.npz").exists():
            out.setdefault(j.parent.name, j)
    return out


class ModelStore:
    def __init__(self, model_dir, log=None):
        self.model_dir = Path(model_dir)
        self.entries: dict[str, Entry] = {}
        self.generation = 0       # counts changes of the whole store (meta republished on change)
        self.log = log
        self.errors: dict[str, str] = {}

    def scan(self) -> list[str]:
        """Load new / changed artifacts; returns the names (re)loaded."""
        changed = []
        if not self.model_dir.is_dir():
            return changed
        for name, json_path in _artifact_files(self.model_dir).items():
            try:
                meta = json.loads(json_path.read_text())
                sha = meta.get("weights_sha256", "")
                signature = (signature_of(meta) or {}).get("value")
            except (OSError, ValueError, AttributeError) as e:
                self._error(name, f"unreadable metadata: {e}")
                continue
            old = self.entries.get(name)
            if old is not None and old.sha256 == sha and (signature_of(old.metadata) or {}).get("value") == signature:
                continue   # re-signing (a key rotation) is a change: the metadata handed out differs
            try:
                model = models.load_artifact(json_path)
            except (OSError, ValueError, KeyError) as e:   # a broken artifact: keep the old version, say so
                self._error(name, f"cannot load: {e}")
                continue
            npz_path = models.artifact_paths(json_path)[0]
            self.entries[name] = Entry(name, json_path, npz_path, sha, (old.version + 1) if old else 1,
                                       model, model.metadata)
            self.errors.pop(name, None)
            changed.append(name)
        if changed:
            self.generation += 1
        return changed

    def _error(self, name, msg):
        if self.errors.get(name) != msg and self.log is not None:
            self.log.warning("artifact %s: %s", name, msg)
        self.errors[name] = msg

    def get(self, name: str, default: str = "") -> Entry:
        if not name:
            name = default or (sorted(self.entries)[0] if self.entries else "")
        if name not in self.entries:
            raise RequestError(f"no model {name!r}; have {sorted(self.entries)}")
        return self.entries[name]

    def meta(self) -> dict:
        return {"generation": self.generation, "model_dir": str(self.model_dir),
                "models": {n: e.describe() for n, e in sorted(self.entries.items())},
                "errors": dict(self.errors)}

    def weights(self, name: str, default: str = "") -> tuple[bytes, bytes]:
        """(npz bytes, JSON metadata bytes) of one artifact, as stored on disk."""
        e = self.get(name, default)
        return e.npz_path.read_bytes(), e.json_path.read_bytes()


def predict_from_model(model, q, param) -> np.ndarray:
    """tau (N, 6) for q (N, 6) and param rows (N, 6): a payload is passed where PARAM_HAS_PAYLOAD.
    Refuses (RequestError) postures outside the joint limits, a payload outside 0..MAX_PAYLOAD_KG,
    and any answer beyond the actuator limits."""
    flag = param[:, PARAM_HAS_PAYLOAD]
    has = flag == 1.0
    if not (has | (flag == 0.0)).all():
        raise RequestError("the payload-given column must be 0 or 1")
    given = has.all()
    if not given and has.any():
        raise RequestError("either every row or no row of a request gives a payload")
    payload = param[:, PARAM_PAYLOAD_KG] if given else None
    if payload is not None and (np.any(payload < 0) or np.any(payload > MAX_PAYLOAD_KG)):
        raise RequestError(f"payload must be in 0..{MAX_PAYLOAD_KG:g} kg", "predict_outside_limits")
    inside = rows_in_joint_limits(q)
    if not inside.all():
        bad = np.flatnonzero(~inside)
        raise RequestError(f"postures {bad[:5].tolist()} outside the joint limits", "predict_outside_limits")
    try:
        tau = np.asarray(model.predict_torque(q, payload), dtype=float)
    except ValueError as e:
        raise RequestError(str(e)) from None
    if tau.shape != q.shape:
        raise RequestError(f"the model answered shape {tau.shape} for {q.shape[0]} postures")
    beyond = ~(np.abs(tau) <= TORQUE_LIMIT_NM).all(axis=1)      # NaN counts as beyond
    if beyond.any():
        raise RequestError(f"predicted torque of postures {np.flatnonzero(beyond)[:5].tolist()} is non-finite or "
                           f"beyond the actuator limits {TORQUE_LIMIT_NM.tolist()} Nm: no answer", "predict_torque_beyond_limits")
    return tau


def answer_predict(store: ModelStore, raw: bytes, name: str, default: str = "",
                   max_postures: int = MAX_BATCH) -> bytes:
    """PREDICT_REQUEST bytes -> PREDICT_REPLY bytes (same seq, one row per posture asked);
    RequestError/CodecError on bad input."""
    msg = codec.decode(raw, Kind.PREDICT_REQUEST)
    if msg.arms > max_postures:
        raise RequestError(f"{msg.arms} postures: at most {max_postures} per query", "predict_batch_too_large")
    entry = store.get(name, default)
    tau = predict_from_model(entry.model, msg["q"], msg["param"])
    return codec.encode(Kind.PREDICT_REPLY, msg.seq, msg.sim_time_s, tau)


__all__ = ["ModelServerConfig", "ModelStore", "RequestError", "CodecError", "answer_predict", "predict_from_model"]
