"""lab.handling.friction, the experiment's own measures: quantiles with arms that never started and
the force that keeps a guided arm moving (ur5 profile, the services' cores in lockstep)."""
import numpy as np

from lab.handling.friction import GuidedArms, keep_moving_forces, passive_floor, quantiles
from services.interaction.core import InteractionConfig
from shared.models import NominalModel
from shared.ur5.profiles import PROFILES

UR5 = PROFILES["ur5"]
Q = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])
ARMED = dict(thresholds_nm=(1.5, 1.5, 1.5, 0.15, 0.15, 0.15), gain_rad_per_nm_s=(0.004, 0.003, 0.006, 0.1, 0.1, 0.1),
             friction_mode="aware")


def test_quantiles_count_never_started_as_infinite():
    # 4 values + 1 nan (never started): sorted 1, 2, 3, 4, inf; nearest rank: p50 = 3, p90 = inf.
    assert quantiles([4.0, 1.0, np.nan, 3.0, 2.0], (10, 50, 90)) == [1.0, 3.0, np.inf]
    # without the nan the median would be 2.5: a ramp that ends early must not lower it
    assert quantiles([4.0, 1.0, 3.0, 2.0], (50,)) == [3.0]      # nearest rank (index round(1.5) = 2)


def test_a_guided_arm_keeps_moving_below_its_start_force():
    arms = GuidedArms("ur5", NominalModel(), Q, InteractionConfig(**ARMED), seed=2)
    r = keep_moving_forces(arms, (0, 0, -1), rate_n_per_s=20.0, max_n=80.0)
    start, keep = r["start_n"][0], r["keep_n"][0]
    floor = passive_floor(Q, (0, 0, -1), UR5.stiction_nm)[0]
    kinetic = passive_floor(Q, (0, 0, -1), UR5.coulomb_nm)[0]
    assert 0.3 * floor < start < 2.0 * floor, (start, floor)
    # Falling at 20 N/s from the start, the arm stops at a force between 0 and its start force; the
    # Coulomb friction (5/6 of the stiction) still has to be pushed: not below half the kinetic floor.
    assert 0.5 * kinetic < keep <= start, (keep, start, kinetic)
