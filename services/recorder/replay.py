"""Replay: re-publish a recording's STATE (and TORQUE) messages onto the Zenoh keys, in order.

The recorder logs q, qd, tau_meas and status of every arm per tick with sim_time and seq, so the
STATE messages are rebuilt exactly (float64, same seq and sim time); tau_cmd rows give the TORQUE
messages. Messages go out in recorded order (by sim time; a STATE before the TORQUE that answers it),
as fast as possible or paced at --rate-factor x real time. Run the interaction service (or a new
model) against the replayed keys, with no simulator or PID running under that sampler id.

    python -m services.recorder.replay --recording run.rrd --sampler-id s0 [--as-sampler-id r0] [--rate-factor 1]
"""
import logging
import re
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from services.recorder.entities import SEQ_TIMELINE, TIMELINE
from shared import codec, keys, ports
from shared.codec import Kind
from shared.config import require
from shared.ports import REPLAY
from shared.service import Service, parse, serve


@dataclass(frozen=True)
class ReplayConfig:
    SECTION = "replay"
    recording: str = field(default="", metadata={"help": ".rrd file written by the recorder"})
    sampler_id: str = field(default="s0", metadata={"help": "recorded sampler to replay"})
    as_sampler_id: str = field(default="", metadata={"help": "publish under this sampler id ('' = the same)"})
    rate_factor: float = field(default=0.0, metadata={"help": "pace at this multiple of real (simulator) time; 0 = as fast as possible"})
    with_torque: bool = field(default=True, metadata={"help": "also publish the recorded TORQUE messages"})
    wait_subscriber_s: float = field(default=0.0, metadata={"help": "wait up to this long for a subscriber of the state key"})

    def __post_init__(self):
        require(bool(self.recording), "recording: give the .rrd file (--recording FILE)")
        keys.check_id(self.sampler_id)
        if self.as_sampler_id:
            keys.check_id(self.as_sampler_id)
        require(self.rate_factor >= 0 and self.wait_subscriber_s >= 0, "rate_factor and wait_subscriber_s must be >= 0")

    @property
    def out_sampler_id(self) -> str:
        return self.as_sampler_id or self.sampler_id

STATE_LEAVES = ("q", "qd", "tau_meas", "status")
TORQUE_LEAVES = ("tau_cmd",)


@dataclass
class Trace:
    """Rows of one message kind of one sampler: times (N,), seqs (N,), fields name -> (N, K, 6)."""
    kind: Kind
    t: np.ndarray
    seq: np.ndarray
    fields: dict

    def __len__(self) -> int:
        return len(self.t)

    def encode(self, i: int) -> bytes:
        return codec.encode(self.kind, int(self.seq[i]), float(self.t[i]), *(f[i] for f in self.fields.values()))


def _scan(path: str, sid: str) -> dict:
    """One pass over the recording: entity path -> [(t [s], seq, values (n, W))] of sampler sid."""
    from rerun.chunk import RrdReader

    prefix = f"/{sid}/arm"
    out = {}
    for chunk in RrdReader(str(path)).stream().filter(is_static=False):
        ep = str(chunk.entity_path)
        if not ep.startswith(prefix):
            continue
        b = chunk.to_record_batch()
        names = b.schema.names
        if b.num_rows == 0 or "Scalars:scalars" not in names or SEQ_TIMELINE not in names:
            continue
        t = b.column(TIMELINE).cast("int64").to_numpy() * 1e-9
        seq = b.column(SEQ_TIMELINE).to_numpy()
        vals = b.column("Scalars:scalars").values.to_numpy(zero_copy_only=False).reshape(b.num_rows, -1)
        out.setdefault(ep, []).append((t, seq, vals))
    return out


def _entity_rows(scan: dict, path: str):
    """(t [s], seq, values (N, W)) of one entity, sorted by (t, seq), ties in logging order."""
    parts = scan.get(path)
    if not parts:
        return None
    t, s, v = (np.concatenate([p[i] for p in parts]) for i in range(3))
    order = np.lexsort((s, t))
    return t[order], s[order], v[order]


def _arms(scan: dict, sid: str) -> int:
    pat = re.compile(rf"^/{re.escape(sid)}/arm(\d+)/q$")
    found = {int(m.group(1)) for ep in scan if (m := pat.match(ep))}
    if not found:
        raise ValueError(f"the recording holds no arm of sampler {sid!r}")
    if found != set(range(len(found))):
        raise ValueError(f"sampler {sid!r}: arms {sorted(found)} are not 0..K-1")
    return len(found)


def load_trace(path: str, sid: str, kind: Kind, scan: dict | None = None) -> Trace | None:
    scan = _scan(path, sid) if scan is None else scan
    leaves = STATE_LEAVES if kind == Kind.STATE else TORQUE_LEAVES
    arms = _arms(scan, sid)
    t = seq = None
    fields = {}
    for leaf in leaves:
        per_arm = []
        for k in range(arms):
            got = _entity_rows(scan, f"/{sid}/arm{k}/{leaf}")
            if got is None:
                if kind == Kind.STATE:
                    raise ValueError(f"the recording lacks /{sid}/arm{k}/{leaf}: STATE cannot be rebuilt")
                return None
            if t is None:
                t, seq = got[0], got[1]
            elif len(got[0]) != len(t) or not (np.array_equal(got[0], t) and np.array_equal(got[1], seq)):
                raise ValueError(f"/{sid}/arm{k}/{leaf}: its rows do not line up with the other fields")
            per_arm.append(got[2])
        fields[leaf] = np.stack(per_arm, axis=1)   # (N, K, 6)
    return Trace(kind, t, seq, fields)


def schedule(state: Trace, torque: Trace | None):
    """The merged publishing order: (sim time, kind, index), a STATE before the TORQUE at one time."""
    items = [(float(state.t[i]), 0, i) for i in range(len(state))]
    if torque is not None:
        items += [(float(torque.t[i]), 1, i) for i in range(len(torque))]
    items.sort()
    return items


class ReplayService(Service):
    """Publishes one recording's messages onto the keys of out_sampler_id, then ends."""
    name = "replay"

    def __init__(self, session: zenoh.Session, cfg: ReplayConfig, log: logging.Logger):
        sid = cfg.out_sampler_id
        super().__init__(session, cfg, log, REPLAY["alive"].at(sid), None)
        scan = _scan(cfg.recording, cfg.sampler_id)
        self.state = load_trace(cfg.recording, cfg.sampler_id, Kind.STATE, scan)
        self.torque = load_trace(cfg.recording, cfg.sampler_id, Kind.TORQUE, scan) if cfg.with_torque else None
        self.pubs = {0: self.declare(ports.publisher(session, REPLAY["state"].at(sid))),
                     1: self.declare(ports.publisher(session, REPLAY["torque"].at(sid)))}
        self.counters.update(states=0, torques=0)

    def run(self, stop) -> None:
        cfg, log = self.cfg, self.log
        log.info("replaying %s: %d states, %d torques of sampler %s as %s, %s", cfg.recording, len(self.state),
                 0 if self.torque is None else len(self.torque), cfg.sampler_id, cfg.out_sampler_id,
                 "as fast as possible" if cfg.rate_factor <= 0 else f"at {cfg.rate_factor} x real time")
        if cfg.wait_subscriber_s > 0:
            wait_matching(self.pubs[0], cfg.wait_subscriber_s, log)
        traces = {0: self.state, 1: self.torque}
        names = {0: "states", 1: "torques"}
        t_wall0 = time.monotonic()
        t_sim0 = float(self.state.t[0]) if len(self.state) else 0.0
        for t, kind, i in schedule(self.state, self.torque):
            if stop.is_set():
                break
            if cfg.rate_factor > 0:
                wait = (t - t_sim0) / cfg.rate_factor - (time.monotonic() - t_wall0)
                if wait > 0:
                    time.sleep(wait)
            self.pubs[kind].put(traces[kind].encode(i))
            self.counters[names[kind]] += 1


def wait_matching(pub, timeout_s: float, log: logging.Logger) -> bool:
    """Wait up to timeout_s for a subscriber of pub's key."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pub.matching_status.matching:
            return True
        time.sleep(0.02)
    log.warning("no subscriber of %s within %.1f s: publishing anyway", pub.key_expr, timeout_s)
    return False


def run(conf: zenoh.Config, cfg: ReplayConfig, stop, log: logging.Logger) -> dict:
    return serve(conf, cfg, log, "replay", lambda session: ReplayService(session, cfg, log), stop)


def main(argv=None) -> None:
    _, cfg, conf, log, stop = parse("ahl-replay", __doc__.splitlines()[0], ReplayConfig, argv, logger=lambda a: "replay")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
