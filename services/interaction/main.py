"""Interaction service (hand guiding, paper Fig. 3): STATE in, TARGET out, over an equilibrium model.

Ports (docs/protocol.md, "Adaptive handling"):
  subscriber  ahl/<sid>/sim/state            STATE, every tick
  publisher   ahl/<sid>/pid/target           TARGET (seq = the STATE it answers), when a target moves
                                             and once when the service starts holding
  publisher   ahl/<sid>/interaction/status   INTERACTION every status_every ticks
  publisher   ahl/<sid>/interaction/stats    JSON once per stats_period_s
  liveliness  ahl/<sid>/alive/interaction
  uses        ahl/model/meta, ahl/model/weights, ahl/model/alive (the model server)

The model is evaluated locally (weights fetched from the model server at start and whenever its
version changes). Holding (target frozen, said in the log and in stats["holding"]/["hold_reason"]):
no model yet, model server gone (liveliness lost), stale state (no STATE for state_timeout_s), and
settle_s after start, a teleport or a stale-state recovery (the PID's integrator is still settling).
"""
import json
import logging
import queue
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from services.interaction.core import InteractionConfig, InteractionCore
from shared import codec, keys
from shared.codec import STATUS_EPOCH, Kind, braked
from shared.model_client import MetaWatch, ModelServerError, fetch_model
from shared.runtime import Periodic, Rejections, encode_stats, newest_valid
from shared.service import parse, serve

SERVICE = "interaction"
SETTLE_S = 0.6   # after start / teleport / recovery: the PID's integrator settles (ur5.md: max 0.39 s)
PARAMETERISED = ("input_extension", "model_space", "model_space_linear")


def load_thresholds(path) -> np.ndarray:
    """Thresholds file written by `python -m services.interaction thresholds`: {"thresholds_nm": [6]}."""
    data = json.loads(Path(path).read_text())
    t = np.asarray(data["thresholds_nm"], dtype=float)
    if t.shape != (6,) or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError(f"{path}: thresholds_nm must be 6 finite values >= 0")
    return t


class Models:
    """The torque model (and optional payload predictor) in use, swapped atomically on a new version."""

    def __init__(self):
        self.torque = None
        self.payload = None
        self.version = 0        # counts loads
        self.key = None         # (version, sha) of the server's torque model we hold


class InteractionService:
    def __init__(self, session: zenoh.Session, cfg: InteractionConfig, log: logging.Logger):
        sid = cfg.sampler_id
        self.session, self.cfg, self.log = session, cfg, log
        self.thresholds = load_thresholds(cfg.thresholds_file) if cfg.thresholds_file else np.asarray(cfg.thresholds_nm)
        self.core: InteractionCore | None = None
        self.models = Models()
        self.rejections = Rejections(log)
        self.counters = dict(states=0, ticks=0, target_updates=0, absorbed=0, model_loads=0, hold_events=0,
                             teleport_resets=0, stale_events=0)
        self.holding, self.hold_reason = True, "starting"
        self._settle_until = None
        self._braked = False
        self._last_state_wall = None
        self._last_sim_time = None
        self._epochs = None
        self._tick_us = []
        self.states = queue.SimpleQueue()
        self.pub_target = session.declare_publisher(keys.pid_target(sid), congestion_control=zenoh.CongestionControl.BLOCK,
                                                    priority=zenoh.Priority.REAL_TIME, express=True)
        self.pub_status = session.declare_publisher(keys.interaction_status(sid))
        self.pub_stats = session.declare_publisher(keys.interaction_stats(sid))
        self._sub = session.declare_subscriber(keys.sim_state(sid), lambda s: self.states.put(s.payload.to_bytes()))
        self.watch = MetaWatch(session)
        self._token = session.liveliness().declare_token(keys.interaction_alive(sid))
        self._started = time.monotonic()
        self._fetching = threading.Lock()

    # --- models ------------------------------------------------------------------------------
    def fetch_models(self) -> bool:
        """Fetch the configured artifacts from the server; True when the torque model is usable."""
        if not self._fetching.acquire(blocking=False):
            return False
        try:
            cfg = self.cfg
            torque, tmeta = fetch_model(self.session, cfg.torque_model)
            if cfg.payload_mode != "fixed" and torque.kind not in PARAMETERISED:
                raise ModelServerError(f"payload_mode {cfg.payload_mode} needs a parameterised model, "
                                       f"{cfg.torque_model!r} is {torque.kind!r}")
            payload = None
            if cfg.payload_mode == "inferred" and cfg.payload_model:
                payload, _ = fetch_model(self.session, cfg.payload_model)
            torque.predict_torque(np.zeros((1, 6)), None if torque.kind == "fixed" else cfg.declared_payload_kg)
            m = Models()
            m.torque, m.payload = torque, payload
            m.version = self.models.version + 1
            m.key = (tmeta.get("weights_sha256"),)
            self.models = m          # one reference swap: the tick loop sees old or new, never half
            self.counters["model_loads"] += 1
            self.log.info("model %s (%s) loaded, version %d%s", cfg.torque_model, torque.kind, m.version,
                          f", payload predictor {cfg.payload_model}" if payload is not None else "")
            return True
        except (ModelServerError, ValueError, OSError, KeyError) as e:
            self.log.warning("cannot load model %r: %s", self.cfg.torque_model, e)
            return False
        finally:
            self._fetching.release()

    def _refetch_async(self) -> None:
        threading.Thread(target=self.fetch_models, daemon=True, name="model-fetch").start()

    def _predict(self, q, payload_kg) -> np.ndarray:
        m = self.models.torque
        return m.predict_torque(q, None if m.kind == "fixed" else payload_kg)

    def _estimate_fn(self):
        pm = self.models.payload
        if pm is None:
            return None
        return lambda q, tau: float(pm.predict_payload(q[None], tau[None])[0])

    # --- holding -----------------------------------------------------------------------------
    def _set_hold(self, reason: str | None, msg=None) -> None:
        if reason is not None and not self.holding:
            self.holding, self.hold_reason = True, reason
            self.counters["hold_events"] += 1
            self.log.warning("HOLDING the posture: %s", reason)
            if self.core is not None and self.core.target is not None and msg is not None:
                self.pub_target.put(codec.encode(Kind.TARGET, msg.seq, msg.sim_time_s, self.core.target))
        elif reason is None and self.holding:
            self.log.info("hand guiding active (was holding: %s)", self.hold_reason)
            self.holding, self.hold_reason = False, ""
        elif reason is not None:
            self.hold_reason = reason

    def _hold_reason(self, now: float) -> str | None:
        if self.models.torque is None:
            return "no model (model server unreachable?)"
        if not self.watch.alive:
            return "model server gone"
        if self._braked:
            return "the simulator's brakes hold the arm"
        if self._settle_until is not None and now < self._settle_until:
            return "settling"
        return None

    # --- the tick ----------------------------------------------------------------------------
    def _newest_state(self, timeout_s: float):
        arms = self.core.arms if self.core else None
        msg, _ = newest_valid(self.states, lambda raw: codec.decode(raw, Kind.STATE, arms),
                              self.rejections, "state", timeout_s)
        return msg

    def handle_state(self, msg: codec.Message) -> None:
        t0 = time.perf_counter()
        now = time.monotonic()
        self.counters["states"] += 1
        q, qd, tau = msg["q"], msg["qd"], msg["tau"]
        epochs = msg["status"][:, STATUS_EPOCH]
        if self.core is None:
            self.core = InteractionCore(self.cfg, msg.arms, self.thresholds)
            self.core.reset(q)
            self._epochs = epochs.copy()
            self._settle_until = now + SETTLE_S
            if not self.core.workspace_ok.all():
                self.log.warning("arms %s start outside the Table I workspace: they are held, not guided",
                                 np.flatnonzero(~self.core.workspace_ok).tolist())
        if (epochs != self._epochs).any() or (self._last_wall_gap(now) > self.cfg.state_timeout_s):
            if (epochs != self._epochs).any():
                self.counters["teleport_resets"] += 1
            self.core.reset(q)          # the PID latched the new posture as its target too
            self._epochs = epochs.copy()
            self._settle_until = now + SETTLE_S
        self._braked = bool(braked(msg["status"]).any())
        if self._braked:
            # Zero motor torque under the brakes is no measurement; let the PID settle again after.
            self.core.reset(q)
            self._settle_until = now + SETTLE_S
        dt = 0.0 if self._last_sim_time is None else msg.sim_time_s - self._last_sim_time
        self._last_sim_time, self._last_state_wall = msg.sim_time_s, now
        self._set_hold(self._hold_reason(now), msg)
        m = self.models
        if self.holding and self.hold_reason == "settling":
            self.core.reset(q)
        if m.torque is None:
            return
        core = self.core
        try:
            tau_hat = self._predict(core.prediction_posture(q), core.payload_kg)
        except ValueError as e:
            self._set_hold(f"model cannot predict: {e}", msg)
            return
        if self.holding:
            # Report, never move: error and thresholds still published for the recorder.
            err = tau_hat - tau
            active = np.zeros_like(err)
            result_target = core.target
        else:
            inferred = self.cfg.payload_mode == "inferred"
            r = core.tick(q, qd, tau, tau_hat, dt, predict=self._predict if inferred else None,
                          estimate=self._estimate_fn() if inferred else None)
            if r.changed:
                self.pub_target.put(codec.encode(Kind.TARGET, msg.seq, msg.sim_time_s, r.target))
                self.counters["target_updates"] += 1
            if r.absorbed.any():
                self.counters["absorbed"] += int(r.absorbed.sum())
            err, active, result_target, tau_hat = r.error, r.active.astype(float), r.target, r.tau_hat
        self.counters["ticks"] += 1
        if self.counters["ticks"] % self.cfg.status_every == 0:
            info = np.zeros((msg.arms, 6))
            info[:, codec.INFO_PAYLOAD_KG] = core.payload_kg
            info[:, codec.INFO_HOLDING] = float(self.holding)
            info[:, codec.INFO_MODEL_VERSION] = m.version
            info[:, codec.INFO_PAYLOAD_ESTIMATE] = core.payload_estimate
            info[:, codec.INFO_IDLE_TICKS] = np.minimum(core.idle_ticks, 1e12)
            self.pub_status.put(codec.encode(Kind.INTERACTION, msg.seq, msg.sim_time_s, tau_hat, err,
                                             core.threshold, active, result_target, info))
        if len(self._tick_us) < 100000:
            self._tick_us.append((time.perf_counter() - t0) * 1e6)

    def _last_wall_gap(self, now: float) -> float:
        return 0.0 if self._last_state_wall is None else now - self._last_state_wall

    def stats(self) -> dict:
        lat = np.asarray(self._tick_us[-5000:]) if self._tick_us else None
        core = self.core
        return dict(service=SERVICE, sampler_id=self.cfg.sampler_id, holding=self.holding, hold_reason=self.hold_reason,
                    model=self.cfg.torque_model, model_version=self.models.version,
                    model_kind=None if self.models.torque is None else self.models.torque.kind,
                    payload_mode=self.cfg.payload_mode,
                    payload_kg=None if core is None else core.payload_kg.tolist(),
                    payload_estimate_kg=None if core is None else core.payload_estimate.tolist(),
                    thresholds_nm=None if core is None else core.threshold[0].tolist(),
                    target=None if core is None or core.target is None else core.target.tolist(),
                    server_alive=self.watch.alive, wall_s=time.monotonic() - self._started,
                    tick_p50_us=None if lat is None else float(np.percentile(lat, 50)),
                    tick_p99_us=None if lat is None else float(np.percentile(lat, 99)),
                    rejected=dict(self.rejections.counts), rejected_total=self.rejections.total, **self.counters)

    def run(self, stop) -> None:
        stats_due = Periodic(self.cfg.stats_period_s)
        retry = Periodic(1.0)
        self.watch.wait_alive(self.cfg.model_timeout_s)
        if self.watch.alive:
            self.fetch_models()
        seen_key = self.watch.version_of(self.cfg.torque_model)
        was_alive = self.watch.alive
        while not stop.is_set():
            msg = self._newest_state(self.cfg.state_timeout_s)
            if msg is None:
                if self.core is not None and not (self.holding and self.hold_reason == "stale state"):
                    self.counters["stale_events"] += 1
                    self.holding = False
                    self._set_hold("stale state")
            else:
                self.handle_state(msg)
            alive = self.watch.alive
            key = self.watch.version_of(self.cfg.torque_model)
            if alive and ((key is not None and key != seen_key) or not was_alive
                          or (self.models.torque is None and retry.due())):
                seen_key = key
                self._refetch_async()   # a new version (or the server is back): fetch without blocking ticks
            was_alive = alive
            if stats_due.due():
                self.pub_stats.put(encode_stats(self.stats()))

    def close(self) -> None:
        self._token.undeclare()
        self.pub_stats.put(encode_stats(self.stats()))
        self.watch.close()


def run(conf: zenoh.Config, cfg: InteractionConfig, stop, log: logging.Logger) -> dict:
    return serve(conf, cfg, log, "interaction", lambda session: InteractionService(session, cfg, log), stop,
                 nice=cfg.nice)


def main(argv=None) -> None:
    import sys
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "thresholds":
        from services.interaction.thresholds import main as thresholds_main
        return thresholds_main(argv[1:])
    _, cfg, conf, log, stop = parse("ahl-interaction", __doc__.splitlines()[0], InteractionConfig, argv,
                                    logger=lambda a: f"interaction[{a.sampler_id or 's0'}]",
                                    epilog="Subcommand: `thresholds` (Table IV procedure), see `thresholds --help`.")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
