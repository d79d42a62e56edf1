"""Robot profiles: how the simulated UR5's joints, sensors and controller timing behave.

``ideal``: the rigid-body arm with a geared rotor's inertia (armature 0.1 kg m^2), no friction, the
applied torque reported exactly, a 500 Hz tick. ``ur5``: the arm as a real UR5 behaves, per joint, from
the published figures collected in ../shared/ur5-realism.md (P = primary source read, S = third-party
transcription, N = nothing published, our assumption):

* viscous friction b = 4.75, 10.73, 3.82, 2.95, 1.14, 1.88 Nm s/rad: the UR5e joint-side values of
  Clochiatti et al., Robotica 42(7) 2024, as transcribed (S); consistent with the UR10e's size-3 J3
  (10.4, Mamedov et al. 2020, P);
* Coulomb friction tau_c = 5, 5, 5, 1.5, 1.5, 1.5 Nm: the UR10e's size-3 joint has 5.0 Nm (Mamedov, P)
  and the UR5's J1-J3 are size-3 joints; its size-1 wrists are smaller than the UR10e's size-2 wrists
  (2.0-2.7 Nm), so 1.5 Nm (assumption);
* stiction (break-away) tau_s = 1.2 tau_c, falling to Coulomb once the joint moves (a Stribeck
  velocity of 1e-4 rad/s: the classic static + Coulomb + viscous model) (N: no break-away data for UR
  joints was found; a 20 % break-away excess is a common figure for harmonic drives; with a slow
  Stribeck fall-off, 0.02 rad/s, a PID holding a posture hovers at the break-away edge and 60 % of
  postures never settle: the integrator follows the creeping joint);
* armature (reflected rotor + reducer inertia) 1.7 kg m^2 on J1-J3 (UR5e size-3 joint, Clochiatti as
  transcribed, S) and 0.1 kg m^2 on the wrists (UR10e identified 0.07-0.44 kg m^2 on its larger size-2
  wrists, Mamedov, P; MuJoCo Menagerie's 0.1);
* torque as a UR measures it: from motor current, per joint gain error (+-1.5 %, drawn once from the
  profile's seed), offset (+-0.1 Nm J1-J3, +-0.02 Nm wrists), white noise (0.5 Nm J1-J3, 0.1 Nm
  wrists per 2 ms sample: at the level of the CB3's internal force sensing, 3.6 N std at the TCP
  measured by a user, forum.universal-robots.com/t/229), current quantisation (0.01 / 0.002 Nm), then a
  first-order low-pass at 20 Hz (N: UR publishes none of these; chosen to sit at the F/T precision of
  about 3.5 N at the TCP after filtering);
* encoders: 2^20 counts per revolution (N; UR publishes no resolution);
* timing: the e-Series 500 Hz tick (P: client library, ROS driver configs), and a command latency of
  4 ms (an echo through the e-Series' RTDE sync() took 4-6 ms, Universal_Robots_Client_Library#86, P);
* the PID's tuning: a triple pole at 40 rad/s on the nominal inertias with this armature, and an
  integral deadband of 0.2 mrad (J1-J3) / 1 mrad (wrists): wider than the hop a joint makes when it
  breaks away (about 2 (tau_s - tau_c) / Kp), so the stick-slip hunting of an integrator on a joint
  with stiction ends (services/pid/core.py); and the entry hold (pid_entry_hold): an arm put at a
  posture restarts with the integrator holding the static torque there, so the approach, not
  gravity, decides where in its friction band the arm stops (docs/data.md).

``ur5_cb3``: the same arm on a CB3, a 125 Hz tick (P: client library PR #85, ROS driver #233), the
command acting one tick (8 ms) later, and the PID's pole at 20 rad/s.

The friction is an explicit per-joint stick-slip model computed by the simulator, not MuJoCo's
frictionloss constraint (services/sim/core.py says why). Every field can be overridden (SimConfig).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from shared.config import require
from shared.ur5.params import N_JOINTS

PROFILE_NAMES = ("ideal", "ur5", "ur5_cb3")
_JOINT_FIELDS = ("armature_kgm2", "viscous_nms_per_rad", "coulomb_nm", "stiction_nm", "torque_gain_error",
                 "torque_offset_nm", "torque_noise_std_nm", "torque_quantum_nm", "pid_nominal_inertia_kgm2",
                 "pid_integral_deadband_rad")


@dataclass(frozen=True)
class RobotProfile:
    """One robot profile, every per-joint quantity as 6 values."""
    name: str
    armature_kgm2: tuple = (0.1,) * 6
    viscous_nms_per_rad: tuple = (0.0,) * 6
    coulomb_nm: tuple = (0.0,) * 6
    stiction_nm: tuple = (0.0,) * 6
    stribeck_radps: float = 0.02
    torque_gain_error: tuple = (0.0,) * 6
    torque_offset_nm: tuple = (0.0,) * 6
    torque_noise_std_nm: tuple = (0.0,) * 6
    torque_quantum_nm: tuple = (0.0,) * 6
    torque_filter_hz: float = 0.0            # 0: no filter
    encoder_counts_per_rev: int = 0          # 0: exact positions
    physics_step_s: float = 0.002
    control_period_s: float = 0.002
    command_latency_s: float = 0.0
    # The PID's tuning for this arm: a triple pole at pid_omega_radps on these nominal inertias
    # (services/pid/core.py), and the integrator's deadband (0: none).
    pid_nominal_inertia_kgm2: tuple = (1.0, 2.5, 0.65, 0.11, 0.10, 0.10)
    pid_omega_radps: float = 40.0
    pid_integral_deadband_rad: tuple = (0.0,) * 6
    # An arm put at a posture (a teleport, a sampling episode) restarts its loop with the integrator
    # already holding the nominal static torque there (as if the controller had carried the arm in):
    # no sag first, so with friction the arm comes to rest on the side its approach decides, not
    # always against gravity. False: the integral restarts at zero (the paper's).
    pid_entry_hold: bool = False

    def __post_init__(self):
        require(self.name in PROFILE_NAMES or self.name.startswith("custom"),
                f"profile must be one of {PROFILE_NAMES}, got {self.name!r}")
        for f in _JOINT_FIELDS:
            v = tuple(float(x) for x in np.broadcast_to(np.asarray(getattr(self, f), float), (N_JOINTS,)))
            require(all(np.isfinite(v)), f"{f} must be finite, got {v}")
            object.__setattr__(self, f, v)
        for f in ("armature_kgm2", "viscous_nms_per_rad", "coulomb_nm", "stiction_nm", "torque_noise_std_nm",
                  "torque_quantum_nm"):
            require(min(getattr(self, f)) >= 0, f"{f} must be >= 0, got {getattr(self, f)}")
        require(min(self.pid_nominal_inertia_kgm2) > 0, "pid_nominal_inertia_kgm2 must be > 0")
        require(all(s >= c for s, c in zip(self.stiction_nm, self.coulomb_nm)),
                f"stiction_nm {self.stiction_nm} must be >= coulomb_nm {self.coulomb_nm} on every joint")
        require(max(abs(g) for g in self.torque_gain_error) < 0.5, "torque_gain_error must be within +-0.5")
        require(self.stribeck_radps > 0 and self.torque_filter_hz >= 0 and self.encoder_counts_per_rev >= 0,
                "stribeck_radps > 0, torque_filter_hz >= 0, encoder_counts_per_rev >= 0")
        require(self.physics_step_s > 0 and self.command_latency_s >= 0 and self.pid_omega_radps > 0
                and min(self.pid_integral_deadband_rad) >= 0, "physics_step_s > 0, latency >= 0, omega > 0, deadband >= 0")
        ratio = self.control_period_s / self.physics_step_s
        require(ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6,
                f"control_period_s ({self.control_period_s}) must be a whole multiple of physics_step_s "
                f"({self.physics_step_s})")
        lat = self.command_latency_s / self.control_period_s
        require(abs(lat - round(lat)) < 1e-6, f"command_latency_s ({self.command_latency_s}) must be a whole "
                                              f"number of control periods ({self.control_period_s})")

    @property
    def has_friction(self) -> bool:
        return max(self.coulomb_nm) > 0 or max(self.viscous_nms_per_rad) > 0

    @property
    def substeps(self) -> int:
        return int(round(self.control_period_s / self.physics_step_s))

    @property
    def latency_ticks(self) -> int:
        return int(round(self.command_latency_s / self.control_period_s))

    def pid_gains(self) -> tuple[tuple, tuple, tuple]:
        """(Kp, Ki, Kd): a triple pole at omega on the nominal inertias, Kp = 3 I w^2, Ki = I w^3, Kd = 3 I w."""
        i, w = np.asarray(self.pid_nominal_inertia_kgm2), self.pid_omega_radps
        return tuple(3 * i * w ** 2), tuple(i * w ** 3), tuple(3 * i * w)

    def rest_band_nm(self, static_nm) -> np.ndarray:
        """How far a measured torque at rest may lie from the exact static torque (..., 6) [Nm]: the
        break-away friction (the joint stops anywhere inside it), the gain error on the static
        torque, the offset, 6 sigma of the filtered noise and one quantum."""
        s = np.abs(np.asarray(static_nm, float))
        alpha = 1.0 - np.exp(-2 * np.pi * self.torque_filter_hz * self.control_period_s) if self.torque_filter_hz > 0 else 1.0
        noise = np.asarray(self.torque_noise_std_nm) * np.sqrt(alpha / (2 - alpha))
        return (np.asarray(self.stiction_nm) + np.abs(self.torque_gain_error) * s + np.abs(self.torque_offset_nm)
                + 6 * noise + np.asarray(self.torque_quantum_nm))

    @classmethod
    def from_json(cls, d: dict) -> "RobotProfile":
        """A profile from its to_json() (or a robot description's "profile" entry, which leaves out
        the pid_* fields: they take the defaults)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in names})

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    def with_overrides(self, **overrides) -> "RobotProfile":
        """This profile with the given fields replaced (None / empty leaves a field as it is); a profile
        with any field changed is named "custom-<name>" so that it never passes for the original."""
        given = {k: v for k, v in overrides.items() if v is not None and not (isinstance(v, tuple) and not v)}
        if not given:
            return self
        out = dataclasses.replace(self, **given)
        return out if out == self else dataclasses.replace(out, name=f"custom-{self.name}")


def _ur5_sensing(seed: int = 5):
    """The ur5 profile's fixed per-joint gain errors and offsets, drawn once (reproducible)."""
    rng = np.random.default_rng(seed)
    gain = rng.uniform(-0.015, 0.015, N_JOINTS)
    offset = rng.uniform(-1, 1, N_JOINTS) * np.array([0.1, 0.1, 0.1, 0.02, 0.02, 0.02])
    return tuple(np.round(gain, 4)), tuple(np.round(offset, 4))


_GAIN, _OFFSET = _ur5_sensing()

PROFILES = {
    "ideal": RobotProfile("ideal"),
    "ur5": RobotProfile(
        "ur5",
        armature_kgm2=(1.7, 1.7, 1.7, 0.1, 0.1, 0.1),
        viscous_nms_per_rad=(4.75, 10.73, 3.82, 2.95, 1.14, 1.88),
        coulomb_nm=(5.0, 5.0, 5.0, 1.5, 1.5, 1.5),
        stiction_nm=(6.0, 6.0, 6.0, 1.8, 1.8, 1.8),
        stribeck_radps=1e-4,
        torque_gain_error=_GAIN,
        torque_offset_nm=_OFFSET,
        torque_noise_std_nm=(0.5, 0.5, 0.5, 0.1, 0.1, 0.1),
        torque_quantum_nm=(0.01, 0.01, 0.01, 0.002, 0.002, 0.002),
        torque_filter_hz=20.0,
        encoder_counts_per_rev=2 ** 20,
        command_latency_s=0.004,
        pid_nominal_inertia_kgm2=(2.7, 4.2, 2.35, 0.11, 0.10, 0.10),
        pid_omega_radps=40.0,
        pid_integral_deadband_rad=(2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3),
        pid_entry_hold=True,
    ),
}
# The same arm on a CB3 controller: a 125 Hz tick, the command acting one tick later, and the PID
# retuned for it (a triple pole at 20 rad/s: 40 rad/s is unstable at an 8 ms step).
PROFILES["ur5_cb3"] = dataclasses.replace(PROFILES["ur5"], name="ur5_cb3", control_period_s=0.008,
                                          command_latency_s=0.008, pid_omega_radps=20.0)


def profile(name: str) -> RobotProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown robot profile {name!r}; known: {sorted(PROFILES)}") from None
