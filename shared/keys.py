"""Every Zenoh key expression of the system is built here, and nowhere else.

Namespace: ``ahl/<sampler_id>/<service>/<port>`` for one sampler stack (a simulator with K arms and
its controllers); ``ahl/model/...`` for the model server. docs/protocol.md lists every key with its
publisher, subscribers, encoding, shape, units, rate and trigger.
"""
import re

ROOT = "ahl"
_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_id(sampler_id: str) -> str:
    """A sampler id is one key chunk: letters, digits, '_' and '-' (no '/', '*', '$')."""
    if not isinstance(sampler_id, str) or not _ID_RE.match(sampler_id):
        raise ValueError(f"sampler id must match {_ID_RE.pattern}, got {sampler_id!r}")
    return sampler_id


class _AnySampler:
    """Stands for every sampler id in a key builder (see any_sampler)."""


_ANY = _AnySampler()


def _k(sampler_id, *chunks: str) -> str:
    return "/".join((ROOT, "*" if sampler_id is _ANY else check_id(sampler_id)) + chunks)


def any_sampler(builder) -> str:
    """The key expression of one per-sampler key for every sampler id: any_sampler(sim_state) is
    "ahl/*/sim/state". For subscriptions and access-control rules; never for a put."""
    return builder(_ANY)


# --- simulator ---------------------------------------------------------------------------------
def sim_state(sampler_id: str) -> str:
    """STATE messages, one per control tick: q, qd, applied torque, status of all K arms."""
    return _k(sampler_id, "sim", "state")


def sim_teleport(sampler_id: str) -> str:
    """TELEPORT messages: set arms' postures (qvel = 0); a NaN row leaves that arm alone."""
    return _k(sampler_id, "sim", "teleport")


def sim_payload(sampler_id: str) -> str:
    """PAYLOAD messages: payload mass and CoG per arm; a NaN row leaves that arm alone."""
    return _k(sampler_id, "sim", "payload")


def sim_wrench(sampler_id: str) -> str:
    """WRENCH messages: external force/torque at each arm's flange (the 'virtual human')."""
    return _k(sampler_id, "sim", "wrench")


def sim_static_torque(sampler_id: str) -> str:
    """Queryable: exact static torque of the given postures and payloads under the sim's model."""
    return _k(sampler_id, "sim", "static_torque")


def sim_stats(sampler_id: str) -> str:
    """JSON counters of the simulator, published once a second."""
    return _k(sampler_id, "sim", "stats")


def sim_robot(sampler_id: str) -> str:
    """Queryable: JSON robot description of the simulated arms (shared.ur5.description)."""
    return _k(sampler_id, "sim", "robot")


# --- PID controller ----------------------------------------------------------------------------
def pid_torque(sampler_id: str) -> str:
    """TORQUE messages: the PID's torque command answering one STATE (same seq)."""
    return _k(sampler_id, "pid", "torque")


def pid_target(sampler_id: str) -> str:
    """TARGET messages: target posture per arm; a NaN row means hold the current posture."""
    return _k(sampler_id, "pid", "target")


def pid_stats(sampler_id: str) -> str:
    """JSON counters of the PID controller, published once a second."""
    return _k(sampler_id, "pid", "stats")


# --- sampling (the sampler component of a lockstep simulator) -------------------------------------
def sampler_job(sampler_id: str) -> str:
    """Queryable of a lockstep simulator: JSON job (token, settle rule) in, JSON acknowledgement out."""
    return _k(sampler_id, "sampler", "job")


def sampler_assign(sampler_id: str) -> str:
    """ASSIGN messages: postures for the stack to sample, started at its next tick boundaries."""
    return _k(sampler_id, "sampler", "assign")


def sampler_samples(sampler_id: str) -> str:
    """SAMPLES messages: finished samples, published on the tick they finish."""
    return _k(sampler_id, "sampler", "samples")


def sampler_alive(sampler_id: str) -> str:
    """Liveliness token of a simulator that samples (lockstep mode)."""
    return alive(sampler_id, "sampler")


# --- collector ---------------------------------------------------------------------------------
def collector_alive() -> str:
    """Liveliness token of the collector."""
    return f"{ROOT}/collector/alive"


def collector_progress() -> str:
    """JSON progress of the collector (done, total, samples/s, per-sampler counts), once a period."""
    return f"{ROOT}/collector/progress"


# --- liveliness ---------------------------------------------------------------------------------
def alive(sampler_id: str, service: str) -> str:
    """Liveliness token of one service of one sampler stack."""
    return _k(sampler_id, "alive", check_id(service))


def sim_alive(sampler_id: str) -> str:
    """Liveliness token of a simulator."""
    return alive(sampler_id, "sim")


def pid_alive(sampler_id: str) -> str:
    """Liveliness token of a PID controller."""
    return alive(sampler_id, "pid")


def push_alive(sampler_id: str) -> str:
    """Liveliness token of the virtual human, held during a push."""
    return alive(sampler_id, "push")


def recorder_alive(sampler_id: str) -> str:
    """Liveliness token the recorder holds for each sampler it records."""
    return alive(sampler_id, "recorder")


def replay_alive(sampler_id: str) -> str:
    """Liveliness token of a replay publishing as that sampler id."""
    return alive(sampler_id, "replay")


def rtde_alive(sampler_id: str) -> str:
    """Liveliness token of the RTDE endpoint of a sampler stack."""
    return alive(sampler_id, "rtde")


def rtde_stats(sampler_id: str) -> str:
    """JSON stats of the RTDE endpoint of a sampler stack (connections, packages, refusals)."""
    return _k(sampler_id, "rtde", "stats")


def alive_all(service: str = "*") -> str:
    """Liveliness selector matching that service (every service: "*") of every sampler stack."""
    return _k(_ANY, "alive", "*" if service == "*" else check_id(service))


def everything() -> str:
    """Every key of the system (for observers and access-control rules)."""
    return f"{ROOT}/**"


def sampler_of(key: str) -> str:
    """The sampler id chunk of any key built here."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not an {ROOT} key: {key!r}")
    return parts[1]


# --- adaptive handling: model server, interaction service, virtual human -------------------------
def model_predict() -> str:
    """Queryable of the model server: PREDICT_REQUEST -> PREDICT_REPLY (selector ``?model=NAME``)."""
    return f"{ROOT}/model/predict"


def model_meta() -> str:
    """JSON metadata of every artifact the model server holds (published on change and once a
    period; also a queryable on the same key for late joiners)."""
    return f"{ROOT}/model/meta"


def model_weights() -> str:
    """Queryable: the artifact's weights (.npz bytes) and metadata (JSON attachment), ``?model=NAME``."""
    return f"{ROOT}/model/weights"


def model_stats() -> str:
    """JSON counters of the model server, once a period."""
    return f"{ROOT}/model/stats"


def model_alive(server_id: str | None = None) -> str:
    """Liveliness token of the model server whose Zenoh id is server_id (None: of any server). The
    token names its server, so a client can tell which one is gone."""
    return f"{ROOT}/model/alive/{server_id}" if server_id else f"{ROOT}/model/alive/*"


def model_identity() -> str:
    """Queryable of the model server: ?nonce=HEX -> its proof of holding the server key (JSON)."""
    return f"{ROOT}/model/identity"


def model_server_of(token_key: str) -> str:
    """The server id that a model_alive token names."""
    return str(token_key).rsplit("/", 1)[-1]


def interaction_status(sampler_id: str) -> str:
    """INTERACTION messages: predicted torque, error, threshold, active flags, target, info per arm."""
    return _k(sampler_id, "interaction", "status")


def interaction_stats(sampler_id: str) -> str:
    """JSON counters and state of the interaction service, once a period."""
    return _k(sampler_id, "interaction", "stats")


def interaction_payload(sampler_id: str) -> str:
    """JSON payload estimate (mass, CoG, their std, postures, confident, in use) per arm of the
    interaction service in payload mode estimated; published on change and once a period, and a
    queryable on the same key for late joiners."""
    return _k(sampler_id, "interaction", "payload")


def interaction_identify(sampler_id: str) -> str:
    """Queryable, payload mode estimated: JSON request to identify the payload by two-sided rests
    (docs/handling.md, "Payload identification"); the reply says whether it started."""
    return _k(sampler_id, "interaction", "identify")


def interaction_guiding(sampler_id: str) -> str:
    """Queryable: JSON {"guiding": true|false} switches hand guiding on or off (a program that moves
    the arm itself, e.g. through the RTDE endpoint, switches it off); the reply says what is in force."""
    return _k(sampler_id, "interaction", "guiding")


def interaction_alive(sampler_id: str) -> str:
    """Liveliness token of the interaction service of one sampler stack."""
    return alive(sampler_id, "interaction")


# --- observability and the hub ----------------------------------------------------------------------
def recorder_stats() -> str:
    """JSON counters of the recorder, once a period."""
    return f"{ROOT}/recorder/stats"


def router_alive() -> str:
    """Liveliness token of the hub (the Zenoh router process)."""
    return alive("hub", "router")


# --- benchmarks: the raw Zenoh floor the services are measured against (not part of the protocol) ---
def bench_echo() -> str:
    """Queryable of the benchmarks' echo process (answers every query with its payload)."""
    return f"{ROOT}/bench/echo"


def bench_echo_alive() -> str:
    return f"{ROOT}/bench/echo/alive"


def bench_ping() -> str:
    return f"{ROOT}/bench/ping"


def bench_pong() -> str:
    return f"{ROOT}/bench/pong"
