"""Replay: re-publish a recording's STATE (and TORQUE) messages onto the Zenoh keys, in order.

The recorder logs q, qd, tau_meas and status of every arm per tick with sim_time and seq, so the
STATE messages are rebuilt exactly (float64, same seq and sim time); tau_cmd rows give the TORQUE
messages. Messages go out in recorded order (by sim time; a STATE before the TORQUE that answers it),
as fast as possible or paced at --rate-factor x real time. Run the interaction service (or a new
model) against the replayed keys, with no simulator or PID running under that sampler id.

    python -m services.recorder.replay run.rrd --sampler-id s0 [--as-sampler-id r0] [--rate-factor 1]
"""
import argparse
import logging
import re
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from shared import codec, keys
from shared.codec import Kind
from shared.rerun_log import SEQ_TIMELINE, TIMELINE
from shared.runtime import install_shutdown, setup_logging
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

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


def replay(session: zenoh.Session, path: str, sid: str, out_sid: str, rate_factor: float, with_torque: bool,
           stop, log: logging.Logger) -> dict:
    scan = _scan(path, sid)
    state = load_trace(path, sid, Kind.STATE, scan)
    torque = load_trace(path, sid, Kind.TORQUE, scan) if with_torque else None
    log.info("replaying %s: %d states, %d torques of sampler %s as %s, %s", path, len(state),
             0 if torque is None else len(torque), sid, out_sid,
             "as fast as possible" if rate_factor <= 0 else f"at {rate_factor} x real time")
    opts = dict(congestion_control=zenoh.CongestionControl.BLOCK)
    pubs = {0: session.declare_publisher(keys.sim_state(out_sid), **opts),
            1: session.declare_publisher(keys.pid_torque(out_sid), **opts)}
    token = session.liveliness().declare_token(keys.alive(out_sid, "replay"))
    counts = {0: 0, 1: 0}
    traces = {0: state, 1: torque}
    t_wall0 = time.monotonic()
    t_sim0 = float(state.t[0]) if len(state) else 0.0
    try:
        for t, kind, i in schedule(state, torque):
            if stop.is_set():
                break
            if rate_factor > 0:
                wait = (t - t_sim0) / rate_factor - (time.monotonic() - t_wall0)
                if wait > 0:
                    time.sleep(wait)
            pubs[kind].put(traces[kind].encode(i))
            counts[kind] += 1
    finally:
        token.undeclare()
        for p in pubs.values():
            p.undeclare()
    out = dict(states=counts[0], torques=counts[1], wall_s=time.monotonic() - t_wall0)
    log.info("replay done: %s", out)
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="ahl-replay", description=__doc__.splitlines()[0])
    parser.add_argument("recording", help=".rrd file written by the recorder")
    parser.add_argument("--sampler-id", default="s0", help="recorded sampler to replay")
    parser.add_argument("--as-sampler-id", default=None, help="publish under this sampler id (default: the same)")
    parser.add_argument("--rate-factor", type=float, default=0.0,
                        help="pace at this multiple of real (simulator) time; 0 = as fast as possible")
    parser.add_argument("--no-torque", action="store_true", help="publish STATE only, not the recorded TORQUE")
    parser.add_argument("--wait-subscriber-s", type=float, default=0.0,
                        help="wait up to this long for a subscriber of the state key before publishing")
    add_zenoh_args(parser)
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    keys.check_id(args.sampler_id)
    out_sid = keys.check_id(args.as_sampler_id or args.sampler_id)
    log = setup_logging("replay", args.log_level)
    stop = install_shutdown()
    with zenoh.open(zenoh_config_from_args(args)) as session:
        if args.wait_subscriber_s > 0:
            wait_matching(session, keys.sim_state(out_sid), args.wait_subscriber_s, log)
        replay(session, args.recording, args.sampler_id, out_sid, args.rate_factor, not args.no_torque, stop, log)


def wait_matching(session: zenoh.Session, key: str, timeout_s: float, log: logging.Logger) -> bool:
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if pub.matching_status.matching:
                return True
            time.sleep(0.02)
        log.warning("no subscriber of %s within %.1f s: publishing anyway", key, timeout_s)
        return False
    finally:
        pub.undeclare()


if __name__ == "__main__":
    main()
