"""Interaction service (hand guiding, paper Fig. 3): STATE in, TARGET out, over an equilibrium model.

Ports: shared/ports.py INTERACTION (docs/protocol.md, "Ports of each service"). The robot description
is asked at start, whenever the simulator's token or an arm's epoch changes, and every
ROBOT_RECHECK_S while a model is refused for the robot; a TARGET (seq = the STATE it answers) goes
out when a target moves and once when the service starts holding.

The model is evaluated locally every tick; where it comes from is a model source (sources.py): the
model server (weights fetched at start and when a new version is announced) or this process (the
nominal analytic model, or artifact files). A model is used only if it fits the payload mode and was
made for the simulator's robot (shared.ur5.description). The robot description is asked of every
session that answers for this sampler id: two different answers are a conflict and neither is taken
(a rogue answering beside the simulator is never believed over it), and an answer given before the
simulator's token changed is not kept after it. The service's mode (modes.py: guiding, or a hold
with its reason, in stats["mode"], ["holding"] and ["hold_reason"]) is decided each state from what
this module knows (modes.Facts); this module wires the ports to the pure parts and acts on the
mode's transitions (a hold republishes the target once).
"""
import json
import logging
import queue
import time
from pathlib import Path

import numpy as np
import zenoh

from services.interaction.core import InteractionConfig, InteractionCore, model_problem
from services.interaction.identify import IdentifySettings, parse_identify_request
from services.interaction.modes import NO_PREDICTION, Arrival, Facts, Mode, ModeMachine, StateTracker, Transition
from services.interaction.sources import BackgroundTask, LocalSource, ModelSet, ServerSource, verified_file
from shared import codec, models, ports
from shared.codec import STATUS_EPOCH, Kind, braked
from shared.models import ModelCallError, recorded_torque_error_nm
from shared.ports import INTERACTION
from shared.service import Periodic, Service, parse, serve
from shared.trust import TrustConfig, Verifier
from shared.ur5.description import compatibility

SERVICE = "interaction"
SETTLE_S = 0.6   # after start / teleport / recovery: the PID's integrator settles (ur5.md: max 0.39 s)
ROBOT_RECHECK_S = 5.0   # how often the robot description is asked again while a model is refused for it


def load_thresholds(path) -> np.ndarray:
    """Thresholds file written by `python -m lab.handling thresholds`: {"thresholds_nm": [6 values]}."""
    data = json.loads(Path(path).read_text())
    t = np.asarray(data["thresholds_nm"], dtype=float)
    if t.shape != (6,) or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError(f"{path}: thresholds_nm must be 6 finite values >= 0")
    return t


def load_band_margin(cfg: InteractionConfig) -> np.ndarray:
    """The margin over the friction band: the thresholds file's band_margin_nm (written by
    `python -m lab.handling thresholds --band-model`), else the configuration's."""
    m = np.asarray(cfg.band_margin_nm, dtype=float)
    if cfg.thresholds_file:
        data = json.loads(Path(cfg.thresholds_file).read_text())
        if "band_margin_nm" in data:
            m = np.asarray(data["band_margin_nm"], dtype=float)
            if m.shape != (6,) or not np.all(np.isfinite(m)) or np.any(m < 0):
                raise ValueError(f"{cfg.thresholds_file}: band_margin_nm must be 6 finite values >= 0")
    return m


def load_band_model(path: str, verifier) -> tuple[models.FrictionBandModel, str]:
    """The friction band model of the per-posture thresholds and how the verifier vouches for it;
    another kind, or a file the verifier does not vouch for, raises (the service does not start)."""
    trust = verified_file(path, verifier)
    band = models.load_artifact(path)
    if not isinstance(band, models.FrictionBandModel):
        raise ValueError(f"{path}: band_model must be a friction_band artifact, got kind {band.kind!r}")
    return band, trust


def make_source(session, cfg: InteractionConfig, log: logging.Logger, trust: TrustConfig | None = None):
    if cfg.model_source == "nominal":
        return LocalSource.nominal(cfg.declared_payload_kg, cfg.payload_cog_m)
    verifier = Verifier(trust or TrustConfig())
    if cfg.model_source == "file":
        return LocalSource.from_file(cfg.torque_model, cfg.payload_model if cfg.payload_mode == "inferred" else "",
                                     verifier=verifier)
    return ServerSource(session, cfg.torque_model, cfg.payload_model if cfg.payload_mode == "inferred" else "", log,
                        verifier=verifier)


class InteractionService(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: InteractionConfig, log: logging.Logger, source=None, trust=None):
        sid = cfg.sampler_id
        super().__init__(session, cfg, log, INTERACTION["alive"].at(sid), INTERACTION["stats"].at(sid), cfg.stats_period_s)
        self.thresholds = load_thresholds(cfg.thresholds_file) if cfg.thresholds_file else np.asarray(cfg.thresholds_nm)
        self.source = source or make_source(session, cfg, log, trust)
        self.band, self.band_trust = (load_band_model(cfg.band_model, Verifier(trust or TrustConfig()))
                                      if cfg.band_model else (None, None))
        self.band_margin = load_band_margin(cfg)
        self.core: InteractionCore | None = None
        self.models: ModelSet | None = None     # the set in use, checked; swapped by one reference
        self.model_version = 0                  # counts sets taken into use
        self.refused: str | None = None         # why the newest set offered was not taken
        self.sim_robot: dict | None = None
        self._robot_fetch = BackgroundTask(self._fetch_sim_robot, "sim-robot")
        self._robot_retry = Periodic(1.0)
        self._robot_recheck = Periodic(ROBOT_RECHECK_S)
        self._robot_wanted = True       # ask (again) as soon as no question is under way
        self._robot_generation = 0      # counts the simulator's token changes: older answers are void
        self._robot_answer = None       # (generation, descriptions) from the side thread, for the loop
        self._sim_token_changes = 0     # written by the liveliness callback only
        self._sim_token_seen = 0
        self.counters.update(states=0, ticks=0, target_updates=0, absorbed=0, model_loads=0, models_refused=0,
                             hold_events=0, teleport_resets=0, stale_events=0, sim_robot_changes=0,
                             sim_robot_conflicts=0, guiding_switches=0)
        self.modes = ModeMachine(SETTLE_S)
        self.tracker = StateTracker(cfg.state_timeout_s)
        self._tick_us = []
        self.states = self.inbox(INTERACTION["state"].at(sid))
        self.pub_target = self.declare(ports.publisher(session, INTERACTION["target"].at(sid)))
        self.pub_status = self.declare(ports.publisher(session, INTERACTION["status"].at(sid)))
        self.estimated = cfg.payload_mode == "estimated"
        self._payload_json = b"{}"
        self._payload_version = -1
        self._payload_due = Periodic(cfg.stats_period_s)
        self._identify_requests = queue.SimpleQueue()   # identify queries, answered by the loop
        self._identify_seen = None
        if self.estimated:
            self.pub_payload = self.declare(ports.publisher(session, INTERACTION["payload"].at(sid)))
            self.declare(ports.queryable(session, INTERACTION["payload_query"].at(sid), self._on_payload_query))
            self.declare(ports.queryable(session, INTERACTION["identify"].at(sid), self._identify_requests.put))
        self.declare(ports.watch(session, INTERACTION["sim_alive"].at(sid), self._on_sim_token))
        # Hand guiding on or off (a program that moves the arm switches it off): answered by the loop.
        self.released = False
        self._guiding_requests = queue.SimpleQueue()
        self.declare(ports.queryable(session, INTERACTION["guiding"].at(sid), self._guiding_requests.put))

    def _on_sim_token(self, sample) -> None:
        self._sim_token_changes += 1     # Zenoh's thread: count only; the loop asks again

    # --- models and the robot ----------------------------------------------------------------
    def _fetch_sim_robot(self) -> None:
        """Ask every session answering for this sampler id what robot it simulates (on a side
        thread: the loop never waits); the loop takes the answers (take_sim_robot)."""
        generation = self._robot_generation
        answers = {}
        for reply in ports.query(self.session, INTERACTION["sim_robot"].at(self.cfg.sampler_id),
                                 target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0):
            if reply.ok is None:
                continue
            try:
                robot = json.loads(reply.ok.payload.to_bytes())
            except (ValueError, RecursionError) as e:
                self.rejections.reject("sim_robot", e)
                continue
            if isinstance(robot, dict) and "arm_hash" in robot:
                answers[json.dumps(robot, sort_keys=True, default=str)] = robot
            else:
                self.rejections.reject("sim_robot", "not a robot description")
        self._robot_answer = (generation, list(answers.values()))

    def take_sim_robot(self) -> None:
        """The loop's side of the robot description: ask again after a token change, take answers."""
        if self._sim_token_changes != self._sim_token_seen:
            # A simulator came or went: what was said before is not known to be its answer.
            self._sim_token_seen = self._sim_token_changes
            self._robot_generation += 1
            self._use_sim_robot(None)
            self._robot_wanted = True
        got, self._robot_answer = self._robot_answer, None
        if got is not None and got[0] == self._robot_generation:
            answers = got[1]
            if len(answers) > 1:
                self.counters["sim_robot_conflicts"] += 1
                self.rejections.reject("sim_robot", f"{len(answers)} different robot descriptions answer for "
                                       f"{self.cfg.sampler_id} (a rogue beside the simulator?): none is taken")
                self._use_sim_robot(None)
            elif answers:
                self._use_sim_robot(answers[0])
        refused_for_robot = self.modes.mode is Mode.ROBOT_REFUSED
        if (self.sim_robot is None and self._robot_retry.due()) or (refused_for_robot and self._robot_recheck.due()):
            self._robot_wanted = True
        if self._robot_wanted and not self._robot_fetch.running:
            self._robot_wanted = False
            self._robot_fetch.start()

    def _use_sim_robot(self, robot: dict | None) -> None:
        if robot == self.sim_robot:
            return
        if robot is not None:
            self.counters["sim_robot_changes"] += 1
            if self.sim_robot is not None:
                self.log.warning("the simulator's robot description changed: %s -> %s",
                                 self.sim_robot.get("hash"), robot.get("hash"))
        self.sim_robot = robot
        if self.core is not None:
            self.core.forget_robot_profile()   # set again from the new description at the next tick

    def take_models(self, offered: ModelSet) -> bool:
        """Use the offered set if it fits this configuration; otherwise keep what we had (or hold)."""
        t = offered.torque
        problem = model_problem(self.cfg, t.kind, t.parameterised, t.payload_range_kg)
        if problem is None and not t.predicts_torque:
            problem = f"{t.kind!r} is no torque model"
        if problem is None:
            try:
                t.predict_torque(np.zeros((1, 6)), None if not t.parameterised or self.cfg.payload_mode == "fixed"
                                 else self.cfg.declared_payload_kg)
            except (ModelCallError, ValueError) as e:
                problem = f"the model cannot predict: {e}"
        if problem is not None:
            self.refused = f"model {offered.label} refused: {problem}"
            self.counters["models_refused"] += 1
            self.log.error("%s", self.refused)
            return False
        self.models, self.refused = offered, None
        self.model_version += 1
        self.counters["model_loads"] += 1
        if self.core is not None:
            self.core.use_model(t, offered.payload, recorded_torque_error_nm(t), t.payload_range_kg)
        self.log.info("model %s (%s) in use, version %d%s", offered.label, t.kind, self.model_version,
                      f", payload predictor {offered.payload.kind}" if offered.payload is not None else "")
        return True

    def _robot_problem(self) -> str | None:
        """Why the model in use (or the band model) was not made for the simulator's robot, or None
        (None too while the robot is not known)."""
        if self.sim_robot is None:
            return None
        t = self.models.torque
        problem = compatibility(t.robot, self.sim_robot, t.profile_matters)
        if problem is None and self.band is not None:
            band_problem = compatibility(self.band.robot, self.sim_robot, True)
            if band_problem is not None:
                return f"band model {self.cfg.band_model}: {band_problem}"
        return problem

    def _band_payload_kg(self):
        """The payload mass the band is evaluated at: the estimator's in use, the fixed model's own,
        or the declared / inferred one."""
        if self.estimated:
            return self.core.payload_rows()[:, 0]
        if self.cfg.payload_mode == "fixed":
            return float(getattr(self.models.torque, "payload_kg", 0.0))
        return self.core.payload_kg

    # --- the payload estimate ----------------------------------------------------------------
    def _on_payload_query(self, query: zenoh.Query) -> None:
        # the newest JSON, prepared by the loop: replied from Zenoh's thread, no work here
        ports.reply(query, INTERACTION["payload_query"], self._payload_json)
        query.drop()

    def take_guiding_requests(self) -> None:
        """The guiding switch's queries (on the loop's thread), in order; each is answered with what
        is in force after it. Switched on again, the service settles first: the arm may stand
        anywhere the program left it, and the target is taken from there."""
        self._answer_queued(self._guiding_requests, INTERACTION["guiding"], self._switch_guiding)

    def _answer_queued(self, requests: queue.SimpleQueue, port: ports.Port, handle) -> None:
        """Answer the queries a port's callback queued, in order: handle(raw) gives the JSON reply, a
        ValueError the error reply (counted)."""
        while True:
            try:
                query = requests.get_nowait()
            except queue.Empty:
                return
            raw = query.payload.to_bytes() if query.payload is not None else b""
            ports.answer(query, port, lambda: handle(raw), self.rejections, port.name)

    def _switch_guiding(self, raw: bytes) -> dict:
        try:
            request = json.loads(raw) if raw else {}
        except (ValueError, RecursionError) as e:
            raise ValueError(f"not JSON: {e}") from None
        if not isinstance(request, dict) or not isinstance(request.get("guiding"), bool) or len(request) != 1:
            raise ValueError('the request must be {"guiding": true} or {"guiding": false}')
        on = request["guiding"]
        if not on and self.core is not None and self.core.identifying:
            raise ValueError("a payload identification is running: guiding stays on until it ends")
        if on and self.released:
            self.modes.settle(time.monotonic())
        if self.released == on:
            self.counters["guiding_switches"] += 1
            self.log.info("hand guiding switched %s on request", "on" if on else "off")
        self.released = not on
        return {"guiding": on, "mode": self.modes.mode.value}

    def take_identify_requests(self) -> None:
        """The identify queries that came (on the loop's thread): each starts an identification, or
        is refused with an error reply saying why (counted)."""
        if self.core is not None and self.core.identify_result is not self._identify_seen:
            self._identify_seen = self.core.identify_result
            self.log.info("payload identification ended: %s", self._identify_seen)
        self._answer_queued(self._identify_requests, INTERACTION["identify"], self._start_identification)

    def _start_identification(self, raw: bytes) -> dict:
        """Validate an identify request (docs/handling.md, "Payload identification") and start it."""
        request = parse_identify_request(raw, self.core.arms if self.core is not None else 0)
        if self.modes.mode is not Mode.GUIDING:
            raise ValueError(f"not guiding now ({self.modes.mode.value}: {self.modes.reason})")
        settings = IdentifySettings(**request["settings"])
        arms = self.core.start_identification(settings, request["arms"])
        self.log.info("identifying the payload of arms %s at %d postures", np.flatnonzero(arms).tolist(),
                      settings.postures)
        return {"started": True, "arms": np.flatnonzero(arms).tolist(), "postures": settings.postures}

    def publish_payload_if_due(self, sim_time_s: float | None) -> None:
        """Estimated mode: the estimate per arm on change, and once per stats_period_s."""
        online = self.core.online if self.core is not None else None
        if online is None:
            return
        version = (online.version, self.core.identifying)   # an identification's start is news too
        changed = version != self._payload_version
        if not (changed or self._payload_due.due()):
            return
        self._payload_version = version
        self._payload_json = json.dumps({"sampler_id": self.cfg.sampler_id, "sim_time_s": sim_time_s,
                                         "model_version": self.model_version, "identifying": self.core.identifying,
                                         "identification": self.core.identify_result, "arms": online.report()},
                                        default=float).encode()
        self.pub_payload.put(self._payload_json)

    def payload_stats(self) -> dict:
        """Numeric top-level stats of arm 0's estimate (the recorder logs each over time)."""
        online = self.core.online if self.core is not None else None
        if online is None:
            return {}
        r = online.report()[0]
        cog, std = r["cog_m"] or [None] * 3, r["cog_std_m"] or [None] * 3
        return {"payload_est_mass_kg": r["mass_kg"], "payload_est_mass_std_kg": r["mass_std_kg"],
                "payload_est_cog_x_m": cog[0], "payload_est_cog_y_m": cog[1], "payload_est_cog_z_m": cog[2],
                "payload_est_cog_std_m": None if r["cog_std_m"] is None else max(std),
                "payload_est_postures": r["postures"], "payload_est_confident": float(r["confident"]),
                "payload_est_in_use": float(r["in_use"]), "payload_switches": r["switches"],
                "payload_in_use_mass_kg": r["in_use_mass_kg"]}

    # --- holding -----------------------------------------------------------------------------
    @property
    def holding(self) -> bool:
        return self.modes.holding

    @property
    def hold_reason(self) -> str:
        return self.modes.reason

    def _apply(self, t: Transition | None, msg=None) -> None:
        """What a mode change does (modes.py): a hold event is counted and logged, and the target
        in use published once so the PID holds it; guiding again is logged."""
        if t is None:
            return
        if t.hold_event:
            self.counters["hold_events"] += 1
            self.log.warning("HOLDING the posture: %s", t.reason)
            if self.core is not None and self.core.target is not None and msg is not None and t.after is not Mode.RELEASED:
                self.pub_target.put(codec.encode(Kind.TARGET, msg.seq, msg.sim_time_s, self.core.target))
        elif t.resumed:
            self.log.info("hand guiding active (was holding: %s)", t.previous_reason)

    def _facts(self, now: float, braked_now: bool) -> Facts:
        if self.models is None:
            return Facts(has_model=False, refused=self.refused)
        return Facts(has_model=True, source_problem=self.source.hold_reason(), robot_known=self.sim_robot is not None,
                     robot_problem=self._robot_problem(), released=self.released, braked=braked_now, identifying=self.core.identifying,
                     settling=self.modes.settling(now))

    # --- the tick ----------------------------------------------------------------------------
    def handle_state(self, msg: codec.Message) -> None:
        t0, now = time.perf_counter(), time.monotonic()
        self.counters["states"] += 1
        q, braked_now = msg["q"], bool(braked(msg["status"]).any())
        arrival = self._arrive(msg, now, braked_now)
        self._take_robot_profile()
        self._apply(self.modes.update(self._facts(now, braked_now)), msg)
        core = self.core
        if self.modes.mode is Mode.SETTLING:
            core.reset(q)
        if self.modes.mode in NO_PREDICTION:
            return
        try:
            tau_hat = self._predict_now(q)
        except ValueError as e:
            self._apply(self.modes.hold(Mode.PREDICT_FAILED, f"model cannot predict: {e}"), msg)
            return
        if self.holding:
            # Report, never move: error and thresholds still published for the recorder.
            err, active, target = tau_hat - msg["tau"], np.zeros_like(tau_hat), core.target
        else:
            err, active, target, tau_hat = self._guide(msg, tau_hat, arrival.dt_s)
        self.counters["ticks"] += 1
        if self.counters["ticks"] % self.cfg.status_every == 0:
            self._publish_status(msg, tau_hat, err, active, target)
        if len(self._tick_us) < 100000:
            self._tick_us.append((time.perf_counter() - t0) * 1e6)

    def _arrive(self, msg: codec.Message, now: float, braked_now: bool) -> Arrival:
        """The stream's news (modes.StateTracker): the core made at the first state; a teleport, a
        recovery after a stale stream or the brakes reset it (the PID latched the posture) and
        start a settle; a new simulator is asked again what it simulates."""
        q, epochs = msg["q"], msg["status"][:, STATUS_EPOCH]
        a = self.tracker.arrive(now, msg.sim_time_s, epochs)
        if a.first:
            self._make_core(msg.arms)
        if a.new_simulator:
            self._use_sim_robot(None)
            self._robot_wanted = True
        if a.teleported:
            self.counters["teleport_resets"] += 1
            self._robot_wanted = True      # checked again: a teleport may follow a simulator swap
        # zero motor torque under the brakes is no measurement: settle again after them
        if a.first or a.teleported or a.recovered or braked_now:
            self.core.reset(q)
            self.modes.settle(now)
        if a.first and not self.core.workspace_ok.all():
            self.log.warning("arms %s start outside the Table I workspace: they are held, not guided",
                             np.flatnonzero(~self.core.workspace_ok).tolist())
        return a

    def _make_core(self, arms: int) -> None:
        rng = self.models.torque.payload_range_kg if self.models is not None else None
        self.core = InteractionCore(self.cfg, arms, self.thresholds, rng)
        if self.models is not None:
            self.core.use_model(self.models.torque, self.models.payload, recorded_torque_error_nm(self.models.torque),
                                rng)

    def _take_robot_profile(self) -> None:
        if self.core.robot is not None or self.sim_robot is None:
            return
        try:
            self.core.set_robot_profile(self.sim_robot.get("profile"))
            if self.core.friction is not None:
                self.log.info("%s guiding on the %s profile", self.cfg.friction_mode, self.core.robot.name)
        except ValueError as e:
            self.rejections.reject("sim_robot", e)

    def _predict_now(self, q) -> np.ndarray:
        """tau_hat at this state (ValueError: the model cannot predict); the band's thresholds."""
        core = self.core
        tau_hat = core.predict(q)
        if self.band is not None:
            core.set_thresholds(self.band.predict_band(q, self._band_payload_kg()) + self.band_margin)
        return tau_hat

    def _guide(self, msg: codec.Message, tau_hat, dt_s: float):
        r = self.core.tick(msg["q"], msg["qd"], msg["tau"], tau_hat, dt_s)   # with the model in use
        if r.changed:
            self.pub_target.put(codec.encode(Kind.TARGET, msg.seq, msg.sim_time_s, r.target))
            self.counters["target_updates"] += 1
        self.counters["absorbed"] += int(r.absorbed.sum())
        return r.error, r.active.astype(float), r.target, r.tau_hat

    def _publish_status(self, msg: codec.Message, tau_hat, err, active, target) -> None:
        core = self.core
        info = np.zeros((msg.arms, 6))
        info[:, codec.INFO_PAYLOAD_KG] = core.payload_kg
        info[:, codec.INFO_HOLDING] = float(self.holding)
        info[:, codec.INFO_MODEL_VERSION] = self.model_version
        info[:, codec.INFO_PAYLOAD_ESTIMATE] = core.payload_estimate
        info[:, codec.INFO_IDLE_TICKS] = np.minimum(core.idle_ticks, 1e12)
        self.pub_status.put(codec.encode(Kind.INTERACTION, msg.seq, msg.sim_time_s, tau_hat, err, core.threshold,
                                         active, target, info))

    def stats(self) -> dict:
        lat = np.asarray(self._tick_us[-5000:]) if self._tick_us else None
        core, m = self.core, self.models
        return dict(**self.base_stats(), sampler_id=self.cfg.sampler_id, holding=self.holding,
                    hold_reason=self.hold_reason, mode=self.modes.mode.value, guiding=not self.released, model=self.cfg.torque_model, model_version=self.model_version,
                    model_kind=None if m is None else m.torque.kind, model_label=None if m is None else m.label,
                    model_refused=self.refused, payload_mode=self.cfg.payload_mode,
                    payload_range_kg=None if core is None else list(core.payload_range_kg),
                    payload_kg=None if core is None else core.payload_kg.tolist(),
                    payload_estimate_kg=None if core is None else core.payload_estimate.tolist(),
                    thresholds_nm=None if core is None else core.threshold[0].tolist(),
                    band_model=self.cfg.band_model or None, band_trust=self.band_trust,
                    band_margin_nm=self.band_margin.tolist() if self.band is not None else None,
                    target=None if core is None or core.target is None else core.target.tolist(),
                    sim_robot_hash=None if self.sim_robot is None else self.sim_robot.get("hash"),
                    friction_mode=self.cfg.friction_mode,
                    friction_aware=bool(core is not None and core.friction is not None),
                    identifying=bool(core is not None and core.identifying),
                    guided_arms=0 if core is None or core.friction is None else int(core.friction.guided.sum()),
                    tick_p50_us=None if lat is None else float(np.percentile(lat, 50)),
                    tick_p99_us=None if lat is None else float(np.percentile(lat, 99)),
                    **self.payload_stats(), **self.source.stats())

    def run(self, stop) -> None:
        self.take_sim_robot()
        self.source.start(self.cfg.model_timeout_s)
        while not stop.is_set():
            got = self.newest(self.states, lambda raw: codec.decode(raw, Kind.STATE, self.core.arms if self.core else None),
                              "state", self.cfg.state_timeout_s)
            if got.msg is not None:
                self.handle_state(got.msg)
            elif self.tracker.stale(time.monotonic()):
                # No *valid* state for state_timeout_s (malformed traffic does not count as fresh).
                t = self.modes.stale()
                if t is not None:
                    self.counters["stale_events"] += 1
                    self._apply(t)
            offered = self.source.poll()
            if offered is not None:
                self.take_models(offered)
            self.take_sim_robot()
            self.take_guiding_requests()
            if self.estimated:
                self.take_identify_requests()
            self.publish_stats_if_due()
            self.publish_payload_if_due(self.tracker.last_sim_time_s)

    def close(self) -> None:
        super().close()
        self.source.close()


def run(conf: zenoh.Config, cfg: InteractionConfig, stop, log: logging.Logger, trust=None) -> dict:
    return serve(conf, cfg, log, "interaction", lambda session: InteractionService(session, cfg, log, trust=trust), stop,
                 nice=cfg.nice)


def main(argv=None) -> None:
    args, cfg, conf, log, stop = parse("ahl-interaction", __doc__.splitlines()[0], InteractionConfig, argv,
                                    logger=lambda a: f"interaction[{a.sampler_id or 's0'}]", extra_configs=(TrustConfig,))
    run(conf, cfg, stop, log, args.configs[TrustConfig])


if __name__ == "__main__":
    main()
