"""Client of the model server: metadata, weights for local evaluation, and remote predictions.

    meta = fetch_meta(session)                       # {"generation", "models": {name: {...}}, ...}
    model, info = fetch_model(session, "fixed_0kg")  # a shared.models model, evaluated locally
    tau = predict(session, q, payload_kg=None, model="fixed_0kg")   # over the queryable (one round trip)

``MetaWatch`` keeps the newest metadata published by the server and tells whether the server's
liveliness token exists (``alive``), so a client can notice a new artifact version or a lost server.
Everything that comes from the network is checked before use: a reply that is not what the protocol
says raises ModelServerError (fetch, predict) or is dropped and counted (MetaWatch).
"""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import zenoh

from shared import codec, keys, models
from shared.codec import Kind


class ModelServerError(RuntimeError):
    """The server answered with an error reply, a malformed reply, or did not answer."""


def _get_one(session: zenoh.Session, selector: str, payload=None, timeout_s: float = 5.0):
    for reply in session.get(selector, payload=payload, timeout=timeout_s):
        if reply.ok is None:
            raise ModelServerError(f"{selector}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        return reply.ok
    raise ModelServerError(f"{selector}: no reply within {timeout_s} s (is the model server running?)")


def parse_meta(raw: bytes) -> dict:
    """The server's metadata JSON, checked: an object whose "models" is an object of objects."""
    try:
        meta = json.loads(bytes(raw))
    except (ValueError, UnicodeDecodeError) as e:
        raise ModelServerError(f"model metadata is not JSON: {e}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("models"), dict) or \
            not all(isinstance(v, dict) for v in meta["models"].values()):
        raise ModelServerError("model metadata is not an object with a 'models' object of objects")
    return meta


def fetch_meta(session: zenoh.Session, timeout_s: float = 5.0) -> dict:
    return parse_meta(_get_one(session, keys.model_meta(), timeout_s=timeout_s).payload.to_bytes())


def fetch_model(session: zenoh.Session, name: str = "", timeout_s: float = 5.0, device=None):
    """(model, metadata) of artifact `name` ('' = the server's default), to evaluate locally."""
    sample = _get_one(session, f"{keys.model_weights()}?model={name}" if name else keys.model_weights(),
                      timeout_s=timeout_s)
    if sample.attachment is None:
        raise ModelServerError("weights reply without metadata attachment")
    meta = sample.attachment.to_bytes()
    try:
        model = models.load_artifact_bytes(sample.payload.to_bytes(), meta, device=device)
    except ValueError as e:
        raise ModelServerError(f"artifact {name!r} from the server: {e}") from None
    return model, model.metadata


def encode_request(q, payload_kg=None, seq: int = 0) -> bytes:
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    param = np.zeros_like(q)
    if payload_kg is not None:
        param[:, codec.PARAM_PAYLOAD_KG] = np.broadcast_to(np.asarray(payload_kg, float).reshape(-1), (q.shape[0],))
        param[:, codec.PARAM_HAS_PAYLOAD] = 1.0
    return codec.encode(Kind.PREDICT_REQUEST, seq, 0.0, q, param)


def predict(session: zenoh.Session, q, payload_kg=None, model: str = "", timeout_s: float = 5.0) -> np.ndarray:
    """Predicted torque (N, 6) [Nm] from the server (one query)."""
    sel = f"{keys.model_predict()}?model={model}" if model else keys.model_predict()
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    raw = _get_one(session, sel, payload=encode_request(q, payload_kg), timeout_s=timeout_s).payload.to_bytes()
    try:
        return codec.decode(raw, Kind.PREDICT_REPLY, q.shape[0]).fields["tau"].copy()
    except codec.CodecError as e:
        raise ModelServerError(f"malformed predict reply: {e}") from None


class MetaWatch:
    """Newest valid metadata published by the server, and whether its liveliness token exists."""

    def __init__(self, session: zenoh.Session):
        self._lock = threading.Lock()
        self._meta = None
        self.alive = False
        self.changes = 0
        self.rejected = 0
        self._sub = session.declare_subscriber(keys.model_meta(), self._on_meta)
        self._live = session.liveliness().declare_subscriber(keys.model_alive(), self._on_alive, history=True)

    def _on_meta(self, sample) -> None:
        try:
            meta = parse_meta(sample.payload.to_bytes())
        except ModelServerError:
            self.rejected += 1
            return
        with self._lock:
            self._meta = meta
            self.changes += 1

    def _on_alive(self, sample) -> None:
        self.alive = sample.kind == zenoh.SampleKind.PUT

    @property
    def meta(self) -> dict | None:
        with self._lock:
            return self._meta

    def version_of(self, name: str):
        """(version, sha256) the server announces for artifact `name`, or None."""
        m = self.meta
        e = None if m is None else m["models"].get(name)
        return None if e is None else (e.get("version"), e.get("sha256"))

    def wait_alive(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.alive and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.alive

    def close(self) -> None:
        self._sub.undeclare()
        self._live.undeclare()
