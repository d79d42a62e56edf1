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


def _k(sampler_id: str, *chunks: str) -> str:
    return "/".join((ROOT, check_id(sampler_id)) + chunks)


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


def alive_all(service: str = "*") -> str:
    """Liveliness selector matching that service of every sampler stack."""
    return f"{ROOT}/*/alive/{service}"


def sampler_of(key: str) -> str:
    """The sampler id chunk of any key built here."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not an {ROOT} key: {key!r}")
    return parts[1]


# --- adaptive handling (issue 5): model server and interaction service -----------------------------
# Appended section; owned by the handling work (services/model_server, services/interaction,
# services/virtual_human). docs/protocol.md, section "Adaptive handling", lists them.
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


def model_alive() -> str:
    """Liveliness token of the model server."""
    return f"{ROOT}/model/alive"


def interaction_status(sampler_id: str) -> str:
    """INTERACTION messages: predicted torque, error, threshold, active flags, target, info per arm."""
    return _k(sampler_id, "interaction", "status")


def interaction_stats(sampler_id: str) -> str:
    """JSON counters and state of the interaction service, once a period."""
    return _k(sampler_id, "interaction", "stats")


def interaction_alive(sampler_id: str) -> str:
    """Liveliness token of the interaction service of one sampler stack."""
    return alive(sampler_id, "interaction")
