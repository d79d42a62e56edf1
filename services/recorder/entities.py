"""What the recorder writes where: Rerun entity paths, timelines and series names (no Rerun import,
so the pure core can use them).

Entity tree (one subtree per sampler stack ``<sid>``)::

    /<sid>/arm<k>/q            Scalars x6  measured joint position [rad]      (STATE.q, every tick)
    /<sid>/arm<k>/qd           Scalars x6  joint velocity [rad/s]             (STATE.qd)
    /<sid>/arm<k>/tau_meas     Scalars x6  measured (applied) torque [Nm]     (STATE.tau)
    /<sid>/arm<k>/status       Scalars x6  epoch, payload kg, CoG xyz m, |F| N (STATE.status)
    /<sid>/arm<k>/tau_cmd      Scalars x6  PID torque command [Nm]            (TORQUE, every tick)
    /<sid>/arm<k>/target       Scalars x6  PID target posture [rad]           (TARGET, when sent)
    /<sid>/arm<k>/wrench       Scalars x6  external force [N] / torque [Nm]   (WRENCH, when sent)
    /<sid>/arm<k>/payload_cmd  Scalars x4  commanded payload kg, CoG xyz      (PAYLOAD, when sent)
    /<sid>/world/<body>        Transform3D body pose in the world             (decimated, pose_rate_hz)
    /<sid>/world/<body>/g<j>   Capsules3D / Cylinders3D / Ellipsoids3D        (static, once)
    /<sid>/world/wrench        Arrows3D, one per arm, at the flange           (decimated)
    /<sid>/arm<k>/tau_pred, error, threshold, threshold_lo (= -threshold), update_active,
                   interaction_target, interaction_info   Scalars x6  INTERACTION (every tick)
    /<sid>/arm<k>/payload_estimate/mass_kg, mass_std_kg, cog_{x,y,z}_m, cog_std_{x,y,z}_m, postures,
                   confident, in_use, in_use_mass_kg   Scalars x1  the interaction service's estimate
                                                      (keys.interaction_payload, when published)
    /<sid>/events              TextLog: teleports, targets, payloads, faults, joins and losses
    /<sid>/stats/<service>/<n> Scalars x1  numeric fields of the services' stats JSON (1 Hz)
    /events                    TextLog: sampler joins and losses of the whole system

Timelines: ``sim_time`` (simulator time, a duration) on everything, plus ``seq`` (the message
sequence number) on per-tick signals, so that a recording can be replayed exactly.
"""

APP_ID = "adaptive-handling"
TIMELINE = "sim_time"
SEQ_TIMELINE = "seq"
JOINTS = tuple(f"j{i}" for i in range(1, 7))
JOINT_COLORS = ((230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 190, 190))
STATUS_NAMES = ("teleport_epoch", "payload_kg", "cog_x_m", "cog_y_m", "cog_z_m", "wrench_force_n")
WRENCH_NAMES = ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")
PAYLOAD_NAMES = ("mass_kg", "cog_x_m", "cog_y_m", "cog_z_m")
GLOBAL_EVENTS = "/events"


# --- entity paths ---------------------------------------------------------------------------------
def arm_path(sid: str, arm: int) -> str:
    return f"/{sid}/arm{arm}"


def signal_path(sid: str, arm: int, leaf: str) -> str:
    return f"/{sid}/arm{arm}/{leaf}"


def world_path(sid: str) -> str:
    return f"/{sid}/world"


def body_path(sid: str, body: str) -> str:
    return f"/{sid}/world/{body}"


def wrench_arrow_path(sid: str) -> str:
    return f"/{sid}/world/wrench"


def events_path(sid: str) -> str:
    return f"/{sid}/events"


def stats_path(sid: str, service: str, name: str) -> str:
    return f"/{sid}/stats/{service}/{name}"


# Per signal leaf: series names and, per joint-grid row, which plot it belongs to.
SERIES_NAMES = {"status": STATUS_NAMES, "wrench": WRENCH_NAMES, "payload_cmd": PAYLOAD_NAMES}
# Joint-grid rows: (row title, leaves plotted, one series per joint). Interaction signals
# (tau_pred, error, threshold and its mirror threshold_lo, update_active) from keys.interaction_status.
POSITION_LEAVES = ("q", "target")
TORQUE_LEAVES = ("tau_meas", "tau_cmd", "tau_pred")
ERROR_LEAVES = ("error", "threshold", "threshold_lo", "update_active")
