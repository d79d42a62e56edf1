"""The sampler's ports of a lockstep simulator, wired to its episodes (services/sim/sampling.py).

Ports (shared/ports.py SIM, the lockstep ones; all declared in ``SamplerPorts.__init__``, the token
in ``announce``):

* queryable ``job``: a collector's job, JSON {"token": int in 1..2^52, "settle_rule":
  {...}, "samples_key": hex | absent} -> acknowledgement JSON {token, arms, capacity,
  control_period_s, robot_hash, attachment}, or an error reply;
* subscriber ``assign``: ASSIGN, postures to sample under the job's token;
* publisher ``samples``: SAMPLES, the finished postures with their exact static torque
  (with the job's samples_key: its HMAC as the attachment, shared.codec);
* liveliness subscriber ``collector``: the collector gone drops every assigned posture;
* liveliness token ``sampler_alive``: this stack takes jobs.

Callbacks only enqueue on the service's command queue; the handlers below run on its loop's thread,
at a tick boundary.
"""
from __future__ import annotations

import json

import numpy as np
import zenoh

from services.sim.core import SimConfig, Simulator
from services.sim.sampling import Assignment, Episodes, start_due
from shared import codec, ports
from shared.codec import CodecError, Kind
from shared.limits import payload_problem, rows_in_joint_limits
from shared.ports import SIM
from shared.sampling import SettleRule

SAMPLES_WAIT_TICKS = 25     # a finished sample waits at most this long to go out with others (50 ms at 500 Hz)


def parse_job(raw: bytes | None) -> tuple[int, SettleRule, bytes | None]:
    """(token, settle rule, samples key) of a job's JSON; ValueError (or TypeError) when malformed."""
    job = json.loads(raw) if raw is not None else None
    if not isinstance(job, dict):
        raise ValueError("the job is not a JSON object")
    token = job.get("token")
    if not isinstance(token, int) or isinstance(token, bool) or not 0 < token < 2 ** 52:
        raise ValueError(f"token must be an integer in 1..2^52, got {token!r}")
    rule = SettleRule.from_json(job.get("settle_rule", {}))
    key = job.get("samples_key")
    if key is not None and not (isinstance(key, str) and len(key) == 2 * codec.SAMPLES_KEY_BYTES
                                and all(c in "0123456789abcdef" for c in key)):
        raise ValueError(f"samples_key must be {2 * codec.SAMPLES_KEY_BYTES} lowercase hex digits")
    return token, rule, None if key is None else bytes.fromhex(key)


class SamplerPorts:
    """The sampling side of one lockstep simulator: its ports, its episodes and the job in hand.

    ``declare`` keeps an entity for the service to undeclare at close; ``commands`` is the service's
    queue of (port, item); ``counters`` and ``rejections`` are the service's."""

    def __init__(self, session: zenoh.Session, declare, commands, sim: Simulator, cfg: SimConfig, robot_hash: str,
                 counters: dict, rejections, log):
        self.session, self.declare, self.sim, self.cfg, self.robot_hash = session, declare, sim, cfg, robot_hash
        self.counters, self.rejections, self.log = counters, rejections, log
        self.episodes = Episodes(cfg.arms, cfg.control_period_s, cfg.sampling_queue_depth,
                                 friction=cfg.robot.has_friction)
        sid = cfg.sampler_id
        declare(ports.queryable(session, SIM["job"].at(sid), lambda q: commands.put(("job", q))))
        declare(ports.subscriber(session, SIM["assign"].at(sid), lambda s: commands.put(("assign", s.payload.to_bytes()))))
        self.pub_samples = declare(ports.publisher(session, SIM["samples"].at(sid)))
        declare(ports.watch(session, SIM["collector"].at(),
                            lambda s: commands.put(("collector", s.kind == zenoh.SampleKind.PUT))))
        self.samples_seq = 0
        self.samples_key: bytes | None = None   # the job's key: SAMPLES carry its HMAC (shared.codec)
        self._finished: list = []                # episodes' Finished not yet published (publish_due)
        self._finished_since = 0                 # the tick the oldest of them finished
        self._batch_rows = max(1, cfg.arms // 8)

    def announce(self) -> None:
        self.declare(ports.token(self.session, SIM["sampler_alive"].at(self.cfg.sampler_id)))

    @property
    def busy(self) -> np.ndarray:
        """Per arm: in a sampling episode (commands must not change that arm's sample)."""
        return self.episodes.busy

    @property
    def out_of_work(self) -> bool:
        return self.episodes.out_of_work

    # --- the loop's thread: commands at a tick boundary --------------------------------------------
    def answer_job(self, query: zenoh.Query, tick: int) -> None:
        """A collector's job -> acknowledgement JSON (see the module docstring)."""
        ports.answer(query, SIM["job"], lambda: self._take_job(query, tick), self.rejections, "job",
                     errors=(ValueError, TypeError))

    def _take_job(self, query: zenoh.Query, tick: int) -> dict:
        token, rule, self.samples_key = parse_job(query.payload.to_bytes() if query.payload is not None else None)
        if self.episodes.set_job(token, rule):
            self.drop_finished()
            self.counters["jobs"] += 1
            self.log.info("sampling job %d at tick %d: %s", token, tick, rule)
        return {"token": token, "arms": self.sim.arms, "capacity": self.episodes.capacity,
                "control_period_s": self.cfg.control_period_s, "robot_hash": self.robot_hash,
                "attachment": self.cfg.scenario}

    def take_assignments(self, raw: bytes) -> None:
        msg = codec.decode(raw, Kind.ASSIGN)
        meta = msg["meta"]
        pid, token, appr = meta[:, codec.META_POSTURE_ID], meta[:, codec.META_TOKEN], meta[:, codec.META_APPROACH]
        if not (np.all(pid == np.round(pid)) and np.all(pid >= 0) and np.all(pid < 2 ** 52)):
            raise CodecError("posture ids must be integers in 0..2^52")
        if not (np.all(appr == np.round(appr)) and np.all(appr >= -1) and np.all(appr <= 63)):
            raise CodecError("approach masks must be integers in -1..63")
        if not rows_in_joint_limits(msg["q"]).all() or np.isnan(msg["q"]).any():
            raise CodecError("assigned posture outside the joint limits")
        if (problem := payload_problem(msg["payload"])) is not None:
            raise CodecError(problem)
        taken = 0
        for i in range(msg.arms):
            taken += self.episodes.add(Assignment(int(pid[i]), msg["q"][i].copy(), msg["payload"][i].copy(),
                                                  int(token[i]), int(appr[i])))
        self.counters["assigned"] += taken
        if taken < msg.arms:
            raise CodecError(f"{msg.arms - taken} of {msg.arms} assignments not taken (another job's token, "
                             f"or more than the stack's capacity {self.episodes.capacity})")

    def collector_changed(self, alive: bool, tick: int) -> None:
        """The collector's liveliness: gone, every assigned posture is dropped and the job with it."""
        if not alive:
            n = self.episodes.abort()
            self.drop_finished()
            self.episodes.token = 0
            self.samples_key = None
            self.counters["aborted"] += n
            self.log.info("the collector is gone at tick %d: %d assigned postures dropped", tick, n)

    # --- the loop's thread: ticks ------------------------------------------------------------------
    def start_due(self) -> None:
        """At a tick boundary, before its state is published: start the assignments due on idle arms."""
        start_due(self.sim, self.episodes)

    def observe(self, q_meas: np.ndarray, qd: np.ndarray, tau_meas: np.ndarray, tick: int) -> None:
        """After the boundary's state (encoders' q_meas, qd, measured tau_meas) is published (the PID
        is computing): observe it; the samples that end with it go out with others (publish_due)."""
        fin = self.episodes.observe(q_meas, qd, tau_meas, self.sim.applied_tau)
        if len(fin):
            if not self._finished:
                self._finished_since = tick
            self._finished.append(fin)
        self.publish_due(tick)

    def publish_due(self, tick: int) -> None:
        """Publish the finished samples as one SAMPLES message once there are an eighth of the arms'
        worth, or the oldest has waited SAMPLES_WAIT_TICKS, or nothing is left to sample: fewer,
        larger messages (each costs both ends a fixed time) at a bounded delay."""
        if not self._finished or (sum(len(f) for f in self._finished) < self._batch_rows
                                  and not self.episodes.out_of_work and tick - self._finished_since < SAMPLES_WAIT_TICKS):
            return
        parts, self._finished = self._finished, []
        join = lambda name: np.concatenate([getattr(f, name) for f in parts])   # noqa: E731
        q, tau, payload, band = join("q"), join("tau"), join("payload"), join("band")
        static = self.sim.static_torque(q, payload)
        meta = np.zeros((len(q), 6))
        meta[:, codec.META_POSTURE_ID], meta[:, codec.META_TOKEN] = join("posture_id"), join("token")
        meta[:, codec.META_SETTLE_TICKS], meta[:, codec.META_SETTLED] = join("ticks"), join("settled")
        meta[:, codec.META_APPROACH] = join("approach")
        self.samples_seq += 1
        raw = codec.encode(Kind.SAMPLES, self.samples_seq, self.sim.sim_time_s, q, tau, static, payload, meta, band)
        key = self.samples_key
        self.pub_samples.put(raw, attachment=None if key is None else codec.samples_mac(key, raw))
        self.counters["samples"] += len(q)

    def drop_finished(self) -> None:
        """Finished samples not yet published are of a job that ended: dropped."""
        self._finished = []
