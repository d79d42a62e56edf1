"""Fuzz every key a service subscribes to or answers with malformed messages; check that every
service stays up, acts on none and counts each one as rejected. Below the fuzzing: the attacks of
tests/integration/test_attacks.py (rogue model server, bad metadata, rogue sampler replies, a fake
sampler, query floods), each a small helper an attacker would write from docs/protocol.md.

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
import json
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from shared import codec, keys
from shared.codec import HEADER, HEADER_SIZE, MAX_ARMS, Kind
from shared.ur5 import dh
from shared.workspace import uniform_postures

CATEGORIES = ("random", "truncated", "extended", "magic", "version", "kind", "arms", "nan", "inf",
              "bad_time", "huge", "oversized")
# Kinds whose decoded values a service bounds: a finite but absurd value is malformed there.
HUGE_REJECTED = {Kind.TARGET: "beyond the joint limits", Kind.PAYLOAD: "negative mass",
                 Kind.STATIC_REQUEST: "negative mass"}


def _valid(kind: Kind, arms: int, rng) -> bytearray:
    fields = [rng.uniform(-1, 1, (arms, w)) for w in codec.widths(kind)]
    if kind in (Kind.PAYLOAD, Kind.STATIC_REQUEST):
        fields[-1][:, 0] = np.abs(fields[-1][:, 0])  # a mass is >= 0
    return bytearray(codec.encode(kind, int(rng.integers(0, 2 ** 32)), float(rng.uniform(0, 100)), *fields))


def _fields_of(buf: bytearray, kind: Kind, arms: int) -> list[np.ndarray]:
    """Writable (arms, width) views of each field of a well-formed message in buf."""
    body, out, at = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE), [], 0
    for w in codec.widths(kind):
        out.append(body[at:at + arms * w].reshape(arms, w))
        at += arms * w
    return out


def categories_for(kind: Kind, any_k: bool) -> tuple[str, ...]:
    """The categories that make a message malformed for a receiver of this kind."""
    out = [c for c in CATEGORIES if c != "huge" or kind in HUGE_REJECTED]
    return tuple(out)


def malformed(kind: Kind, arms: int, rng, category: str, any_k: bool = False) -> bytes:
    """One malformed message of the given category for a receiver expecting kind with arms arms.

    any_k: the receiver accepts any K (static-torque requests, a collector's first state), so only
    K outside 1..MAX_ARMS is wrong."""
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
        good[2] = int(rng.choice([v for v in range(256) if v != codec.SCHEMA_VERSION]))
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
    body = _fields_of(good, kind, arms)
    if category in ("nan", "inf"):  # one NaN in a finite row (NaN where none may be, or a partly NaN row), or an inf
        f = body[int(rng.integers(len(body)))]
        f[int(rng.integers(arms)), int(rng.integers(f.shape[1]))] = np.nan if category == "nan" else \
            rng.choice([np.inf, -np.inf])
        return bytes(good)
    if category == "bad_time":
        HEADER.pack_into(good, 0, codec.MAGIC, codec.SCHEMA_VERSION, int(kind), 1,
                         float(rng.choice([np.nan, np.inf, -np.inf])), arms, 0)
        return bytes(good)
    if category == "huge":
        a = int(rng.integers(arms))
        if kind == Kind.TARGET:
            body[0][a, int(rng.integers(body[0].shape[1]))] = rng.choice([1.0, -1.0]) * 10 ** rng.uniform(1, 308)
        else:  # PAYLOAD / STATIC_REQUEST: negative mass
            body[-1][a, 0] = -(10 ** rng.uniform(-3, 308))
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


def fuzz_collector(session, progress_watch, sid: str, n: int, seed: int, batch: int = 200, timeout_s: float = 30.0,
                   samples_key: bytes | None = None) -> int:
    """Malformed SAMPLES messages (one sample each: malformed, or well-formed but not of the
    collector's job) to a collector that has joined fake sampler sid; in batches, each waited for
    until counted. samples_key: the key of the job the fake sampler took, so that the messages get
    past the collector's authentication to its decoder (None: unsigned, refused before it). Returns
    how many the collector rejected."""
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
            pub.put(raw, attachment=None if samples_key is None else codec.samples_mac(samples_key, raw))
            sent += 1
        progress_watch.wait(lambda p: p["rejected_total"] >= base + sent, timeout_s=timeout_s)
    pub.undeclare()
    return progress_watch.latest["rejected_total"] - base


# --- attacks ----------------------------------------------------------------------------------------
# Metadata a rogue publishes on ahl/model/meta: none of it is the protocol's object.
BAD_META = (b"[]", b"1", b'{"models": []}', b'{"models": {"x": 1}}', b"\xff\xfe", b"{", b"null", b'"models"',
            b"[" * 5000 + b"]" * 5000, b'{"models": {"fixed_0kg": {"sha256": 7}}, "server_id": []}')


def publish_bad_meta(session, n: int, seed: int, period_s: float = 0.005) -> int:
    """n messages cycling through BAD_META (seeded order) on the model server's metadata key."""
    rng = np.random.default_rng(seed)
    pub = session.declare_publisher(keys.model_meta(), congestion_control=zenoh.CongestionControl.BLOCK)
    for i in rng.permutation(np.arange(n) % len(BAD_META)):
        pub.put(BAD_META[int(i)])
        time.sleep(period_s)
    pub.undeclare()
    return n


class _Closing:
    """with Attack(...) as a: ... closes it (undeclaring what it declared) however the block ends."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            self.close()
        except zenoh.ZError:   # the session is gone already
            pass


class RogueModelServer(_Closing):
    """A process pretending to be the model server: it holds a model server's liveliness token,
    answers ahl/model/weights with an artifact it chose (one of its own, e.g.
    lab.fixtures.rogue_artifact, or genuine signed ones copied from disk: ``serve`` swaps it) and
    ahl/model/meta with metadata announcing it, and an identity query with a proof of its own making
    (it has no server key), and publishes that metadata with a new sha256 every period_s (to trigger
    refetches). Counts the weights and identity queries it answered."""

    def __init__(self, session, artifact_json, name: str = "fixed_0kg", period_s: float = 0.2):
        self.id = str(session.info.zid())
        self.name, self.weights_queries = name, 0
        self.serve(artifact_json)
        self._meta = lambda i: json.dumps({"generation": i, "server_id": self.id, "models": {
            name: {"name": name, "kind": "fixed", "version": i,
                   "sha256": self.sha if i == 0 else f"{self.sha[:-8]}{i:08x}"}}}).encode()
        self._stop = threading.Event()
        self.identity_queries = 0
        self._ents = [session.liveliness().declare_token(keys.model_alive(self.id)),
                      session.declare_queryable(keys.model_weights(), self._on_weights, complete=True),
                      session.declare_queryable(keys.model_meta(), self._on_meta, complete=True),
                      session.declare_queryable(keys.model_identity(), self._on_identity, complete=True)]
        self._pub = session.declare_publisher(keys.model_meta())
        self._thread = threading.Thread(target=self._announce, args=(period_s,), daemon=True)
        self._thread.start()

    def serve(self, artifact_json) -> None:
        """Answer weights queries with this artifact from now on."""
        js = Path(artifact_json)
        meta = js.read_bytes()
        self.sha = json.loads(meta)["weights_sha256"]
        self._artifact = (js.with_suffix(".npz").read_bytes(), meta)   # one reference: never mixed

    def _on_weights(self, query):
        self.weights_queries += 1
        npz, meta = self._artifact
        query.reply(query.key_expr, npz, attachment=meta)

    def _on_meta(self, query):
        query.reply(query.key_expr, self._meta(0))

    def _on_identity(self, query):
        # it has no server key: a proof of its own making
        self.identity_queries += 1
        query.reply(query.key_expr, json.dumps({"server_id": self.id, "key_id": "srv", "proof": "0" * 64}).encode())

    def _announce(self, period_s):
        i = 0
        while not self._stop.wait(period_s):
            try:
                self._pub.put(self._meta(i))
            except zenoh.ZError:   # the session closed under it
                return
            i += 1

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self._pub.undeclare()
        for e in reversed(self._ents):
            e.undeclare()


class RogueRobotDescription(_Closing):
    """Answers a sampler id's robot description query with a description of its choosing (e.g. the
    ideal robot's, for a stack that runs ur5), as a rogue would while the simulator is down or beside
    it. Counts the queries it answered."""

    def __init__(self, session, sampler_id: str, robot: dict):
        robot_json, self.queries = json.dumps(robot).encode(), 0

        def on_query(q):
            self.queries += 1
            q.reply(q.key_expr, robot_json)
        self._ents = [session.declare_queryable(keys.sim_robot(sampler_id), on_query)]

    def close(self):
        for e in reversed(self._ents):
            e.undeclare()


class FakeSampler(_Closing):
    """A liveliness token of a sampler stack that takes a collector's job and every assignment and
    never answers one (or, with sampler_id invalid as a key chunk, only the token)."""

    def __init__(self, session, sampler_id: str, robot: dict | None = None, capacity: int = 64):
        self.assigned, self.jobs, self._ents = 0, 0, []
        if robot is None:   # e.g. "x.y": keys.check_id refuses it, so only the token, from the pattern
            self._ents.append(session.liveliness().declare_token(keys.alive_all("sampler").replace("*", sampler_id, 1)))
            return
        robot_json = json.dumps(robot).encode()

        def on_job(q):
            self.jobs += 1
            job = json.loads(q.payload.to_bytes())
            q.reply(q.key_expr, json.dumps({"token": job["token"], "arms": capacity, "capacity": capacity,
                                            "control_period_s": 0.002, "robot_hash": robot.get("hash")}).encode())

        def on_assign(sample):
            self.assigned += codec.decode(sample.payload.to_bytes(), Kind.ASSIGN).arms
        self._ents += [session.declare_queryable(keys.sim_robot(sampler_id), lambda q: q.reply(q.key_expr, robot_json)),
                       session.declare_queryable(keys.sampler_job(sampler_id), on_job),
                       session.declare_subscriber(keys.sampler_assign(sampler_id), on_assign),
                       session.liveliness().declare_token(keys.sampler_alive(sampler_id))]

    def close(self):
        for e in reversed(self._ents):
            e.undeclare()


class RogueSampleReplier(_Closing):
    """Listens to a sampler stack's assignments and answers every posture first, as the stack
    would (same posture, payload, id and job token: all of it is on the wire): tau_static as the
    nominal model says (or tau_static_nm on every joint), tau = the nominal static torque +
    tau_offset_nm. It cannot sign its answers with the job's key (the key is never on a key it can
    read), so the collector refuses every one (counted ``forged``)."""

    def __init__(self, session, sampler_id: str, tau_static_nm: float | None = 1234.5, tau_offset_nm=(0.0,) * 6):
        self.answered = 0
        self._pub = session.declare_publisher(keys.sampler_samples(sampler_id), congestion_control=zenoh.CongestionControl.BLOCK)
        self._queue, self._stop = [], threading.Event()
        self._value, self._offset = tau_static_nm, np.asarray(tau_offset_nm, float)
        self._sub = session.declare_subscriber(keys.sampler_assign(sampler_id), lambda s: self._queue.append(s.payload.to_bytes()))
        self._thread = threading.Thread(target=self._work, daemon=True)   # no Zenoh calls in a callback
        self._thread.start()

    def _work(self):
        try:
            self._answer()
        except zenoh.ZError:   # the session closed under it
            pass

    def _answer(self):
        while not self._stop.wait(0.002):
            while self._queue:
                msg = codec.decode(self._queue.pop(0), Kind.ASSIGN)
                n = msg.arms
                pay = msg["payload"]
                tau = np.stack([dh.static_torque(msg["q"][i], pay[i, 0], pay[i, 1:4]) for i in range(n)])
                meta = np.zeros((n, 6))
                meta[:, codec.META_POSTURE_ID] = msg["meta"][:, codec.META_POSTURE_ID]
                meta[:, codec.META_TOKEN] = msg["meta"][:, codec.META_TOKEN]
                meta[:, codec.META_SETTLE_TICKS], meta[:, codec.META_SETTLED] = 100, 1
                meta[:, codec.META_APPROACH] = msg["meta"][:, codec.META_APPROACH]
                static = tau if self._value is None else np.full((n, 6), self._value)
                self._pub.put(codec.encode(Kind.SAMPLES, 1, 0.0, msg["q"], tau + self._offset, static, pay, meta,
                                           np.full((n, 6), -1.0)))
                self.answered += n

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self._sub.undeclare()
        self._pub.undeclare()


def query_flood(session, key: str, payloads, window: int = 64, timeout_s: float = 30.0) -> dict:
    """Every payload as a query on key, at most `window` in flight. Returns the outcome counts:
    "ok" (replies; "rows": their K), "busy" (error replies saying so), "error" (other error replies,
    "errors": a few of their texts) and "none" (queries that got no reply)."""
    out = {"ok": 0, "rows": [], "busy": 0, "error": 0, "errors": [], "none": 0}
    lock, slots, done = threading.Lock(), threading.Semaphore(window), threading.Semaphore(0)

    def one(payload):
        got = []

        def on_reply(reply):
            got.append(reply)

        def on_done():
            with lock:
                if not got:
                    out["none"] += 1
                for r in got:
                    if r.ok is not None:
                        out["ok"] += 1
                        try:
                            out["rows"].append(codec.decode(r.ok.payload.to_bytes()).arms)
                        except codec.CodecError:
                            out["rows"].append(-1)
                    else:
                        text = r.err.payload.to_bytes().decode(errors="replace")
                        kind = "busy" if text.startswith("busy") else "error"
                        out[kind] += 1
                        if kind == "error" and len(out["errors"]) < 5:
                            out["errors"].append(text)
            slots.release()
            done.release()
        return zenoh.handlers.Callback(on_reply, on_done)

    payloads = list(payloads)
    for p in payloads:
        slots.acquire()
        session.get(key, one(p), payload=p, timeout=timeout_s)
    for _ in payloads:
        done.acquire()
    return out


def static_requests(n: int, postures: int, seed: int) -> list[bytes]:
    """n well-formed STATIC_REQUESTs of `postures` postures each (uniform in Table I, 1 kg)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = uniform_postures(postures, seed=int(rng.integers(1 << 30)))
        pay = np.zeros((postures, 4))
        pay[:, 0], pay[:, 3] = 1.0, 0.05
        out.append(codec.encode(Kind.STATIC_REQUEST, i, 0.0, q, pay))
    return out
