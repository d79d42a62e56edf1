"""Fuzz every key a service subscribes to or answers with malformed messages; check that every
service stays up, acts on none and counts each one as rejected.

    python -m benchmarks.fuzz_services --count 10000        # the long run: ~10k per key
    AHL_FUZZ_COUNT=10000 python -m pytest tests/integration/test_fuzz.py  # the same through the tests

Keys: simulator torque, teleport, payload, wrench and the static-torque queryable; PID state and
target; collector state (of a sampler it has joined). Messages are generated, not searched for:
a seeded generator cycles through the categories below, each built from a valid message of the
key's kind, so the count of each category is known and the oracle is exact (rejection counter ==
messages sent). Why not hypothesis or atheris at the service level: the services are separate
processes and the oracle is a counter read over Zenoh, so per-example shrinking (hypothesis) or
coverage feedback (atheris, which also needs the target in-process and is not installed) would
cost a round trip per example for nothing; the codec itself, where those tools shine, is
property-tested in-process with hypothesis (tests/unit/test_codec_fuzz.py).
"""
import threading
import time

import numpy as np
import zenoh

from shared import codec, keys
from shared.codec import HEADER, HEADER_SIZE, MAX_ARMS, Kind

CATEGORIES = ("random", "truncated", "extended", "magic", "version", "kind", "arms", "nan", "inf",
              "bad_time", "huge", "oversized")
# Kinds whose decoded values a service bounds: a finite but absurd value is malformed there.
HUGE_REJECTED = {Kind.TARGET: "beyond the joint limits", Kind.PAYLOAD: "negative mass",
                 Kind.STATIC_REQUEST: "negative mass"}


def _valid(kind: Kind, arms: int, rng) -> bytearray:
    names, width = codec.FIELDS[kind]
    fields = [rng.uniform(-1, 1, (arms, width)) for _ in names]
    if kind in (Kind.PAYLOAD, Kind.STATIC_REQUEST):
        fields[-1][:, 0] = np.abs(fields[-1][:, 0])  # a mass is >= 0
    return bytearray(codec.encode(kind, int(rng.integers(0, 2 ** 32)), float(rng.uniform(0, 100)), *fields))


def categories_for(kind: Kind, any_k: bool) -> tuple[str, ...]:
    """The categories that make a message malformed for a receiver of this kind."""
    out = [c for c in CATEGORIES if c != "huge" or kind in HUGE_REJECTED]
    return tuple(out)


def malformed(kind: Kind, arms: int, rng, category: str, any_k: bool = False) -> bytes:
    """One malformed message of the given category for a receiver expecting kind with arms arms.

    any_k: the receiver accepts any K (static-torque requests, a collector's first state), so only
    K outside 1..MAX_ARMS is wrong."""
    names, width = codec.FIELDS[kind]
    good = _valid(kind, arms, rng)
    if category == "random":
        return rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
    if category == "truncated":
        return bytes(good[: int(rng.integers(0, len(good)))])
    if category == "extended":
        return bytes(good) + rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
    if category == "magic":
        good[0:2] = rng.choice([b"HA", b"\x00\x00", b"ah", b"AI"])
        return bytes(good)
    if category == "version":
        good[2] = int(rng.choice([0, *range(2, 256)]))
        return bytes(good)
    if category == "kind":
        other = Kind(int(rng.choice([k for k in Kind if k != kind])))
        if rng.random() < 0.5:  # a well-formed message of another kind
            return bytes(_valid(other, arms, rng))
        good[3] = int(rng.choice([0, int(other), *range(9, 256)]))
        return bytes(good)
    if category == "arms":
        choices = [0, MAX_ARMS + 1, 65535] + ([] if any_k else [arms + 1, max(arms - 1, 0)])
        k = int(rng.choice(choices))
        if 1 <= k <= MAX_ARMS:  # well-formed, wrong K
            return bytes(_valid(kind, k, rng))
        HEADER.pack_into(good, 0, codec.MAGIC, codec.SCHEMA_VERSION, int(kind), 1, 0.0, k, 0)
        return bytes(good)
    body = np.frombuffer(good, dtype="<f8", offset=HEADER_SIZE).reshape(len(names), arms, width)
    if category == "nan":  # one NaN in a finite row: NaN where none may be, or a partly NaN row
        body[int(rng.integers(len(names))), int(rng.integers(arms)), int(rng.integers(width))] = np.nan
        return bytes(good)
    if category == "inf":
        body[int(rng.integers(len(names))), int(rng.integers(arms)), int(rng.integers(width))] = rng.choice([np.inf, -np.inf])
        return bytes(good)
    if category == "bad_time":
        HEADER.pack_into(good, 0, codec.MAGIC, codec.SCHEMA_VERSION, int(kind), 1,
                         float(rng.choice([np.nan, np.inf, -np.inf])), arms, 0)
        return bytes(good)
    if category == "huge":
        a = int(rng.integers(arms))
        if kind == Kind.TARGET:
            body[0, a, int(rng.integers(width))] = rng.choice([1.0, -1.0]) * 10 ** rng.uniform(1, 308)
        else:  # PAYLOAD / STATIC_REQUEST: negative mass
            body[-1, a, 0] = -(10 ** rng.uniform(-3, 308))
        return bytes(good)
    if category == "oversized":
        size = 1 << 20 if rng.random() < 0.01 else int(rng.integers(4096, 65536))
        return bytes(good) + bytes(size)
    raise ValueError(category)


def stream(kind: Kind, arms: int, n: int, seed: int, any_k: bool = False):
    """n malformed messages cycling through the applicable categories; yields (category, bytes)."""
    rng = np.random.default_rng(seed)
    cats = categories_for(kind, any_k)
    for i in range(n):
        c = cats[i % len(cats)]
        raw = malformed(kind, arms, rng, c, any_k)
        try:
            codec.decode(raw, kind, None if any_k else arms)
            if c != "huge":  # huge values decode; the service bounds them
                raise AssertionError(f"generator bug: a {c} message decodes")
        except codec.CodecError:
            pass
        yield c, raw


# --- the service-level runs (used by tests/test_fuzz.py and main) ----------------------------------
SIM_PORTS = {"torque": (keys.pid_torque, Kind.TORQUE), "teleport": (keys.sim_teleport, Kind.TELEPORT),
             "payload": (keys.sim_payload, Kind.PAYLOAD), "wrench": (keys.sim_wrench, Kind.WRENCH)}
PID_PORTS = {"state": (keys.sim_state, Kind.STATE), "target": (keys.pid_target, Kind.TARGET)}


def blast(session, key: str, kind: Kind, arms: int, n: int, seed: int) -> None:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    for _, raw in stream(kind, arms, n, seed):
        pub.put(raw)
    pub.undeclare()


def query_garbage(session, key: str, n: int, seed: int, window: int = 64, timeout_s: float = 20.0) -> int:
    """n malformed static-torque queries (plus, first, one without payload), at most `window` in
    flight; returns how many got an error reply."""
    errors, done = [0], threading.Semaphore(0)
    slots = threading.Semaphore(window)

    def on_reply(reply):
        errors[0] += reply.ok is None

    def on_done():
        slots.release()
        done.release()

    msgs = [raw for _, raw in stream(Kind.STATIC_REQUEST, 1, n - 1, seed, any_k=True)]
    for i in range(n):
        slots.acquire()
        handler = zenoh.handlers.Callback(on_reply, on_done)
        if i == 0:
            session.get(key, handler, timeout=timeout_s)
        else:
            session.get(key, handler, payload=msgs[i - 1], timeout=timeout_s)
    for _ in range(n):
        done.acquire()
    return errors[0]


def fuzz_collector(session, progress_watch, sid: str, n: int, seed: int, batch: int = 200, timeout_s: float = 30.0) -> int:
    """Malformed SAMPLES messages (one sample each: malformed, or well-formed but not of the
    collector's job) to a collector that has joined fake sampler sid; in batches, each waited for
    until counted. Returns how many the collector rejected."""
    pub = session.declare_publisher(keys.sampler_samples(sid), congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise TimeoutError("the collector never subscribed to the fake sampler's samples")
        time.sleep(0.01)
    base = (progress_watch.latest or {}).get("rejected_total", 0)
    sent = 0
    it = stream(Kind.SAMPLES, 1, n, seed, any_k=True)
    while sent < n:
        for _, raw in (next(it) for _ in range(min(batch, n - sent))):
            pub.put(raw)
            sent += 1
        progress_watch.wait(lambda p: p["rejected_total"] >= base + sent, timeout_s=timeout_s)
    pub.undeclare()
    return progress_watch.latest["rejected_total"] - base
