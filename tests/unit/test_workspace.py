import numpy as np
import pytest

from shared.workspace import Q_BOUNDS_RAD, clamp_to_workspace, grid_postures, in_workspace, psi, q3_bounds, uniform_postures


def test_psi_at_hand_computed_points():
    # q2 = -pi/2: sin(pi/2) = 1, acos(1/2) = pi/3, Psi = -pi/2 - pi/3 = -5 pi / 6.
    assert psi(-np.pi / 2) == pytest.approx(-5 * np.pi / 6)
    # q2 = -pi/6: sin(pi/6) = 1/2, acos(1/4) = 1.318116..., Psi = -0.523599 - 1.318116 = -1.841715.
    assert psi(-np.pi / 6) == pytest.approx(-np.pi / 6 - np.arccos(0.25))
    assert psi(-np.pi / 6) == pytest.approx(-1.841715, abs=1e-6)
    # q3 lies in [-0.77 - Psi, 0.87 - Psi] (the printed pair taken as an interval).
    lo, hi = q3_bounds(-np.pi / 2)
    assert (lo, hi) == pytest.approx((-0.77 + 5 * np.pi / 6, 0.87 + 5 * np.pi / 6))


def test_grid_counts_bounds_and_reproducibility():
    g = grid_postures(3, seed=7)
    assert g.shape == (729, 6)
    assert in_workspace(g).all()
    np.testing.assert_array_equal(g, grid_postures(3, seed=7))
    assert not np.array_equal(g, grid_postures(3, seed=8))
    for j in (0, 1, 3, 4, 5):
        assert len(np.unique(g[:, j])) == 3
    # q3 has n values per q2 value, each inside that q2's interval: 3 x 3 distinct values.
    assert len(np.unique(g[:, 2])) == 9
    assert grid_postures(5).shape == (15625, 6)


def test_uniform_postures_inside_and_seeded():
    u = uniform_postures(5000, seed=1)
    assert in_workspace(u).all()
    np.testing.assert_array_equal(u, uniform_postures(5000, seed=1))
    # They fill the box: every joint reaches near both of its bounds.
    for j in (0, 1, 3, 4, 5):
        span = Q_BOUNDS_RAD[j, 1] - Q_BOUNDS_RAD[j, 0]
        assert u[:, j].min() < Q_BOUNDS_RAD[j, 0] + 0.01 * span and u[:, j].max() > Q_BOUNDS_RAD[j, 1] - 0.01 * span


def test_in_workspace_and_clamp():
    q = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0])  # q3 = 0 is below its interval at q2 = -1
    assert not in_workspace(q)
    c = clamp_to_workspace(q)
    assert in_workspace(c)
    assert c[2] == pytest.approx(q3_bounds(-1.0)[0])
    assert in_workspace(clamp_to_workspace(np.array([9.0, 0.5, 9.0, 9.0, -9.0, 9.0])))
