"""Client of the model server: metadata, weights for local evaluation, and remote predictions.

    meta = fetch_meta(session)                       # {"generation", "models": {name: {...}}, ...}
    model, info = fetch_model(session, "fixed_0kg")  # a shared.models model, evaluated locally
    tau = predict(session, q, payload_kg=None, model="fixed_0kg")   # over the queryable (one round trip)

    fetched = fetch_verified(session, "fixed_0kg", verifier, server_id=None)   # shared.trust.Verifier
    fetched.model, fetched.metadata, fetched.replier, fetched.trust

``MetaWatch`` keeps the newest metadata published by the server and which servers' liveliness
tokens exist (each token names its server: ``keys.model_alive(server_id)``), so a client can notice
a new artifact version or that the server it uses is gone.
Everything that comes from the network is checked before use: a reply that is not what the protocol
says raises ModelServerError (fetch, predict) or is dropped and counted (MetaWatch). ``fetch_model``
only checks that the weights match the metadata's sha256 (for tools and tests); a consumer that acts
on a model uses ``fetch_verified``: every weights queryable is asked, and the first reply that comes
from the expected server (when one is named), passes the verifier (shared.trust: signed for the name
asked for), is no rollback (its signed release not below ``min_release``) and loads is taken; the
others are counted in ``Fetched.refused``. A predict reply is used only if it has one row per
posture asked and every torque lies within the UR5's actuator limits.
"""
from __future__ import annotations

import json
import threading
import time
import zipfile
from dataclasses import dataclass

import numpy as np
import zenoh

from shared import codec, keys, models, ports
from shared.codec import Kind
from shared.ports import INTERACTION
from shared.trust import release_of
from shared.ur5.params import TORQUE_LIMIT_NM


class ModelServerError(RuntimeError):
    """The server answered with an error reply, a malformed reply, or did not answer."""


def _get_one(session: zenoh.Session, port: ports.Port, payload=None, model: str = "", timeout_s: float = 5.0):
    """The first reply to a query of one of the model server's ports (``?model=`` when given)."""
    params = {"model": model} if model else None
    selector = ports.selector_of(port.at(), params)
    for reply in ports.query(session, port.at(), payload, params, timeout=timeout_s):
        if reply.ok is None:
            raise ModelServerError(f"{selector}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        return reply.ok
    raise ModelServerError(f"{selector}: no reply within {timeout_s} s (is the model server running?)")


def parse_meta(raw: bytes) -> dict:
    """The server's metadata JSON, checked: an object whose "models" is an object of objects, each
    announcing its "sha256" as a string and its "version" as an integer (where given), and whose
    "server_id", if any, is a string."""
    try:
        meta = json.loads(bytes(raw))
    except (ValueError, UnicodeDecodeError, RecursionError) as e:   # RecursionError: absurdly nested
        raise ModelServerError(f"model metadata is not JSON: {type(e).__name__}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("models"), dict) or \
            not all(isinstance(v, dict) for v in meta["models"].values()):
        raise ModelServerError("model metadata is not an object with a 'models' object of objects")
    for name, e in meta["models"].items():
        if not isinstance(e.get("sha256", ""), str) or not isinstance(e.get("version", 0), int) or \
                isinstance(e.get("version"), bool):
            raise ModelServerError(f"model metadata of {name!r}: sha256 must be a string, version an integer")
    if not isinstance(meta.get("server_id", ""), str):
        raise ModelServerError("model metadata: server_id must be a string")
    return meta


def fetch_meta(session: zenoh.Session, timeout_s: float = 5.0) -> dict:
    return parse_meta(_get_one(session, INTERACTION["meta"], timeout_s=timeout_s).payload.to_bytes())


# What loading bytes from the network may raise (a corrupt .npz is a zip error, not a ValueError).
LOAD_ERRORS = (ValueError, KeyError, TypeError, OSError, EOFError, zipfile.BadZipFile)


def fetch_model(session: zenoh.Session, name: str = "", timeout_s: float = 5.0, device=None):
    """(model, metadata) of artifact `name` ('' = the server's default), to evaluate locally.
    Not authenticated: a consumer that acts on the model uses fetch_verified."""
    sample = _get_one(session, INTERACTION["weights"], model=name, timeout_s=timeout_s)
    if sample.attachment is None:
        raise ModelServerError("weights reply without metadata attachment")
    meta = sample.attachment.to_bytes()
    try:
        model = models.load_artifact_bytes(sample.payload.to_bytes(), meta, device=device)
    except LOAD_ERRORS as e:
        raise ModelServerError(f"artifact {name!r} from the server: {e}") from None
    return model, model.metadata


@dataclass(frozen=True)
class Fetched:
    model: models.Model
    metadata: dict
    replier: str          # Zenoh id of the session that sent it
    trust: str            # how the verifier vouched for it (shared.trust.Verifier.verify)
    refused: tuple        # (replier, kind, why) of every reply refused before it: kind "error"
                          # (error or malformed reply), "foreign" (another server), "untrusted",
                          # "rename" (signed for another name), "rollback" (a release below min_release)


class NoAcceptableReply(ModelServerError):
    """No weights reply qualified; ``refused`` says why, per reply (as Fetched.refused)."""

    def __init__(self, message: str, refused: tuple):
        super().__init__(message)
        self.refused = refused


def replier_of(reply) -> str:
    rid = getattr(reply, "replier_id", None)
    return "" if rid is None else str(rid.zid)


def fetch_verified(session: zenoh.Session, name: str, verifier, server_id: str | None = None,
                   timeout_s: float = 5.0, device=None, min_release: int | None = None) -> Fetched:
    """Artifact `name` from the first weights reply that comes from server_id (None: any), passes
    verifier.verify(npz, metadata, name) (a shared.trust.Verifier), is signed with a release of at
    least min_release (None: any; an artifact without a release counts as 0) and loads. Every
    weights queryable is asked, so a rogue queryable that answers first cannot hide the real
    server's reply. Raises NoAcceptableReply, saying why each reply was refused, when none
    qualifies."""
    refused = []
    replies = ports.query(session, INTERACTION["weights"].at(), params={"model": name} if name else None,
                          target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
    for reply in replies:
        who = replier_of(reply)
        if reply.ok is None:
            refused.append((who, "error", "error reply: " + reply.err.payload.to_bytes().decode(errors="replace")[:200]))
            continue
        if server_id is not None and who != server_id:
            refused.append((who, "foreign", f"not the model server in use ({server_id})"))
            continue
        if reply.ok.attachment is None:
            refused.append((who, "error", "weights reply without metadata attachment"))
            continue
        npz = reply.ok.payload.to_bytes()
        try:
            meta = json.loads(reply.ok.attachment.to_bytes())
            trust = verifier.verify(npz, meta, name or None)
        except LOAD_ERRORS as e:   # UntrustedModel, metadata that is no JSON
            refused.append((who, getattr(e, "reason", "untrusted"), str(e) or type(e).__name__))
            continue
        release = release_of(meta) or 0
        if min_release is not None and release < min_release:
            refused.append((who, "rollback", f"release {release} is older than release {min_release} in use"))
            continue
        try:
            model = models.load_artifact_bytes(npz, meta, device=device)
        except LOAD_ERRORS as e:   # vouched for, but it does not load (e.g. an unknown kind)
            refused.append((who, "error", f"does not load: {e}"))
            continue
        return Fetched(model, model.metadata, who, trust, tuple(refused))
    detail = "; ".join(f"{w or '?'}: {y}" for w, _, y in refused) or f"no reply within {timeout_s} s"
    raise NoAcceptableReply(f"artifact {name!r}: no acceptable weights reply ({detail})", tuple(refused))


def encode_request(q, payload_kg=None, seq: int = 0) -> bytes:
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    param = np.zeros_like(q)
    if payload_kg is not None:
        param[:, codec.PARAM_PAYLOAD_KG] = np.broadcast_to(np.asarray(payload_kg, float).reshape(-1), (q.shape[0],))
        param[:, codec.PARAM_HAS_PAYLOAD] = 1.0
    return codec.encode(Kind.PREDICT_REQUEST, seq, 0.0, q, param)


def predict(session: zenoh.Session, q, payload_kg=None, model: str = "", timeout_s: float = 5.0) -> np.ndarray:
    """Predicted torque (N, 6) [Nm] from the server (one query)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    raw = _get_one(session, INTERACTION["predict"], payload=encode_request(q, payload_kg), model=model,
                   timeout_s=timeout_s).payload.to_bytes()
    return check_predict_reply(raw, q.shape[0])


def check_predict_reply(raw: bytes, postures: int) -> np.ndarray:
    """tau (N, 6) of a PREDICT_REPLY to a request of N postures; ModelServerError unless it has
    exactly N finite rows within the actuator limits (a reply beyond them is no prediction)."""
    try:
        tau = codec.decode(raw, Kind.PREDICT_REPLY, postures).fields["tau"].copy()
    except codec.CodecError as e:
        raise ModelServerError(f"malformed predict reply: {e}") from None
    if (np.abs(tau) > TORQUE_LIMIT_NM).any():
        raise ModelServerError("predict reply beyond the actuator torque limits")
    return tau


class MetaWatch:
    """Newest valid metadata published by the server, and which servers' liveliness tokens exist."""

    def __init__(self, session: zenoh.Session):
        self._lock = threading.Lock()
        self._meta = None
        self._alive_ids: set[str] = set()
        self.changes = 0
        self.rejected = 0
        self.foreign = 0
        # Set by the client once it uses one server: metadata naming another server_id is dropped.
        self.server_id: str | None = None
        self._sub = ports.subscriber(session, INTERACTION["model_meta"].at(), self._on_meta)
        self._live = ports.watch(session, INTERACTION["model_alive"].at(), self._on_alive)

    def _on_meta(self, sample) -> None:
        try:
            meta = parse_meta(sample.payload.to_bytes())
        except ModelServerError:
            self.rejected += 1
            return
        if self.server_id is not None and meta.get("server_id") != self.server_id:
            self.foreign += 1
            return
        with self._lock:
            self._meta = meta
            self.changes += 1

    def _on_alive(self, sample) -> None:
        sid = keys.model_server_of(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive_ids.add(sid)
            else:
                self._alive_ids.discard(sid)

    def servers_alive(self) -> frozenset[str]:
        """Ids of the model servers whose tokens exist (rogues included: a token proves nothing)."""
        with self._lock:
            return frozenset(self._alive_ids)

    def is_alive(self, server_id: str) -> bool:
        with self._lock:
            return server_id in self._alive_ids

    @property
    def alive(self) -> bool:
        """Some model server's token exists."""
        with self._lock:
            return bool(self._alive_ids)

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
