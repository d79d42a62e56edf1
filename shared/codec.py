"""The versioned binary codec for joint-vector messages.

Layout (little-endian)::

    offset size  field
    0      2     magic b"AH"
    2      1     schema version (SCHEMA_VERSION)
    3      1     message kind (Kind)
    4      8     sequence number, uint64
    12     8     simulator time [s], float64
    20     2     number of arms K, uint16 (>= 1)
    22     2     reserved, 0
    24     ...   fields: for each field of the kind in turn, K x its width float64, row-major

Each kind fixes its fields and their widths (FIELDS: one width for every field, or one per field). The decoder rejects a wrong magic, version,
kind, K or length, infinities, and NaN except where a kind allows a whole NaN row ("leave this arm
alone" / "hold the current posture"). It raises CodecError with a message that says which.
"""
import enum
import hashlib
import hmac
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"AH"
# 2: SAMPLES.meta has ASSIGN.meta's first three columns (1: approach in column 4), and a payload row
# is 4 wide everywhere (1: 6 in STATIC_REQUEST, ASSIGN and SAMPLES, padded with zeros)
SCHEMA_VERSION = 2
HEADER = struct.Struct("<2sBBQdHH")
HEADER_SIZE = HEADER.size  # 24
MAX_ARMS = 4096


class Kind(enum.IntEnum):
    STATE = 1          # sim -> all: q, qd, tau (applied), status
    TORQUE = 2         # PID -> sim: torque command
    TARGET = 3         # interaction/collector -> PID: target posture (NaN row = hold)
    TELEPORT = 4       # collector -> sim: set posture, qvel = 0 (NaN row = leave)
    PAYLOAD = 5        # collector -> sim: mass [kg], CoG xyz [m] in flange frame (NaN row = leave)
    WRENCH = 6         # virtual human -> sim: force xyz [N], torque xyz [Nm], world frame, at flange
    STATIC_REQUEST = 7  # query to sim: postures + payloads
    STATIC_REPLY = 8    # reply: static torque
    # --- adaptive handling ---
    PREDICT_REQUEST = 9   # query to the model server: postures + parameter row
    PREDICT_REPLY = 10    # reply: predicted torque
    INTERACTION = 11      # interaction service -> recorder/tests: per-tick status of every arm
    # --- sampling ---
    ASSIGN = 12           # collector -> sampler stack: postures to sample (one row per posture)
    SAMPLES = 13          # sampler stack -> collector: finished samples (one row per posture)


# Per kind: (field names, width of one arm's row: one for all fields, or one per field). A payload
# row is (mass kg, CoG xyz m in the flange frame) wherever it appears. STATE.status is
# (teleport_epoch, payload_kg, cog_x_m, cog_y_m, cog_z_m, wrench_norm_n); the last is -1 while the
# simulator's brakes hold the arm (no torque command in real time): use braked() / wrench_norm().
FIELDS = {
    Kind.STATE: (("q", "qd", "tau", "status"), 6),
    Kind.TORQUE: (("tau",), 6),
    Kind.TARGET: (("q",), 6),
    Kind.TELEPORT: (("q",), 6),
    Kind.PAYLOAD: (("payload",), 4),
    Kind.WRENCH: (("wrench",), 6),
    Kind.STATIC_REQUEST: (("q", "payload"), (6, 4)),
    Kind.STATIC_REPLY: (("tau",), 6),
    # PREDICT_REQUEST.param row: payload mass [kg], payload given (1) or not (0), 0, 0, 0, 0.
    Kind.PREDICT_REQUEST: (("q", "param"), 6),
    Kind.PREDICT_REPLY: (("tau",), 6),
    # INTERACTION: tau_hat [Nm], error = tau_hat - tau_measured [Nm], threshold [Nm], active (0/1),
    # target [rad] after this tick, info (INFO_* below).
    Kind.INTERACTION: (("tau_hat", "error", "threshold", "active", "target", "info"), 6),
    # ASSIGN: the posture [rad], its payload, meta (posture id, job token, approach mask (-1: at rest;
    # bit j: joint j arrives moving +, else -), 0 x 3).
    Kind.ASSIGN: (("q", "payload", "meta"), (6, 4, 6)),
    # SAMPLES: q [rad] and tau [Nm] at equilibrium, the exact static torque of q [Nm], the payload as
    # assigned, meta (posture id, job token, approach mask, settle ticks, settled 0/1, 0), band (the
    # friction band's half-width of a two-sided rest [Nm]; -1: one-sided). K = samples.
    Kind.SAMPLES: (("q", "tau", "tau_static", "payload", "meta", "band"), (6, 6, 6, 4, 6, 6)),
}
NAN_ROWS_ALLOWED = frozenset({Kind.TARGET, Kind.TELEPORT, Kind.PAYLOAD})
STATUS_EPOCH, STATUS_PAYLOAD_KG, STATUS_COG, STATUS_WRENCH_N = 0, 1, slice(2, 5), 5
STATUS_PAYLOAD = slice(1, 5)      # the payload row: mass kg, CoG xyz m
# PREDICT_REQUEST.param columns; INTERACTION.info columns: payload used by the model [kg], holding
# (1: posture frozen, e.g. model server gone or state stale), model version (a counter), payload
# estimate of the last inference [kg] (NaN-free: -1 when none), ticks since the last target update, 0.
PARAM_PAYLOAD_KG, PARAM_HAS_PAYLOAD = 0, 1
INFO_PAYLOAD_KG, INFO_HOLDING, INFO_MODEL_VERSION, INFO_PAYLOAD_ESTIMATE, INFO_IDLE_TICKS = 0, 1, 2, 3, 4
# ASSIGN.meta and SAMPLES.meta columns: a sample's first three are its assignment's.
META_POSTURE_ID, META_TOKEN, META_APPROACH = 0, 1, 2
META_SETTLE_TICKS, META_SETTLED = 3, 4          # SAMPLES only

# SAMPLES are authenticated: the collector hands each sampler a random key in its job query (a
# query reaches only the queryables it asks, never a subscriber), and the sampler attaches
# HMAC-SHA256(key, message) to every SAMPLES message. Whoever only reads the assignments (the token
# is on the wire) cannot answer for the sampler.
SAMPLES_KEY_BYTES = 16


def samples_mac(key: bytes, raw: bytes) -> bytes:
    return hmac.new(key, raw, hashlib.sha256).digest()


def samples_mac_ok(key: bytes, raw: bytes, mac: bytes | None) -> bool:
    return mac is not None and hmac.compare_digest(samples_mac(key, raw), bytes(mac))


def braked(status: np.ndarray) -> np.ndarray:
    """Per arm of a STATE's status: the brakes hold the arm (its torque is not a measurement)."""
    return np.asarray(status)[..., STATUS_WRENCH_N] < 0


def wrench_norm(status: np.ndarray) -> np.ndarray:
    """Per arm of a STATE's status: |F| of the applied external wrench [N]."""
    return np.maximum(np.asarray(status)[..., STATUS_WRENCH_N], 0.0)


class CodecError(ValueError):
    """A message that must not be acted on."""


@dataclass(frozen=True)
class Message:
    kind: Kind
    seq: int
    sim_time_s: float
    arms: int
    fields: dict  # name -> (K, width) float64 array (read-only view into the buffer)

    def __getitem__(self, name):
        return self.fields[name]


# Per kind: the width of each field's row, in order, and their sum (computed once: every message
# is encoded or decoded with them).
_WIDTHS = {k: tuple(w) if isinstance(w, tuple) else (w,) * len(names) for k, (names, w) in FIELDS.items()}
_ROW = {k: sum(w) for k, w in _WIDTHS.items()}


def widths(kind: Kind) -> tuple[int, ...]:
    """The width of one arm's row of each field of kind, in order."""
    return _WIDTHS[kind]


def message_size(kind: Kind, arms: int) -> int:
    return HEADER_SIZE + _ROW[kind] * arms * 8


def encode(kind: Kind, seq: int, sim_time_s: float, *arrays) -> bytes:
    """Encode one message; arrays are the kind's fields in order, each (K, width) or (width,)."""
    kind = Kind(kind)
    names, ws = FIELDS[kind][0], _WIDTHS[kind]
    if len(arrays) != len(names):
        raise CodecError(f"{kind.name} takes {len(names)} fields {names}, got {len(arrays)}")
    arms = np.size(arrays[0]) // ws[0]
    if not 1 <= arms <= MAX_ARMS or any(np.size(a) != arms * w for a, w in zip(arrays, ws)):
        raise CodecError(f"{kind.name}: every field needs the same K in 1..{MAX_ARMS} rows of {ws}")
    buf = bytearray(message_size(kind, arms))
    HEADER.pack_into(buf, 0, MAGIC, SCHEMA_VERSION, int(kind), int(seq), float(sim_time_s), arms, 0)
    body = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE)
    at = 0
    for a, w in zip(arrays, ws):
        body[at:at + arms * w] = np.ravel(a)
        at += arms * w
    return bytes(buf)


def decode(buf, expected_kind: Kind | None = None, expected_arms: int | None = None) -> Message:
    """Decode and validate one message; raise CodecError on anything malformed."""
    buf = bytes(buf) if not isinstance(buf, (bytes, bytearray, memoryview)) else buf
    if len(buf) < HEADER_SIZE:
        raise CodecError(f"message of {len(buf)} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, version, kind_raw, seq, sim_time_s, arms, _reserved = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != SCHEMA_VERSION:
        raise CodecError(f"schema version {version}, this decoder reads {SCHEMA_VERSION}")
    try:
        kind = Kind(kind_raw)
    except ValueError:
        raise CodecError(f"unknown message kind {kind_raw}") from None
    if expected_kind is not None and kind != expected_kind:
        raise CodecError(f"kind {kind.name} where {Kind(expected_kind).name} was expected")
    if not 1 <= arms <= MAX_ARMS:
        raise CodecError(f"K = {arms} arms outside 1..{MAX_ARMS}")
    if expected_arms is not None and arms != expected_arms:
        raise CodecError(f"K = {arms} arms where {expected_arms} were expected")
    if not np.isfinite(sim_time_s):
        raise CodecError(f"simulator time {sim_time_s} is not finite")
    size = message_size(kind, arms)
    if len(buf) != size:
        raise CodecError(f"{kind.name} with K = {arms} is {size} bytes, got {len(buf)}")
    body = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE)
    fields, at = {}, 0
    for name, w in zip(FIELDS[kind][0], _WIDTHS[kind]):
        fields[name] = body[at:at + arms * w].reshape(arms, w)
        at += arms * w
    if not np.isfinite(body).all():
        if kind not in NAN_ROWS_ALLOWED:
            raise CodecError(f"{kind.name} holds NaN or inf")
        if np.isinf(body).any():
            raise CodecError(f"{kind.name} holds inf")
        for f in fields.values():
            finite = np.isfinite(f)
            if (~finite.any(axis=-1) != ~finite.all(axis=-1)).any():
                raise CodecError(f"{kind.name} holds a partly NaN row (a row is all NaN or all finite)")
    return Message(kind, seq, sim_time_s, arms, fields)
