import numpy as np
import pytest

from etswarm.maths import tasks, trajectory


@pytest.mark.parametrize("n_robots", [2, 3, 4, 7])
@pytest.mark.parametrize("dims", [1, 2, 3])
def test_j2_pinv_formula_is_the_pseudo_inverse(n_robots, dims):
    """(2.20)-(2.22) written out equal the Moore-Penrose pseudo-inverse of J2."""
    np.testing.assert_allclose(tasks.j2_pinv(n_robots, dims), np.linalg.pinv(tasks.j2(n_robots, dims)), atol=1e-12)


def test_j2_pinv_rows_by_hand_for_four_robots():
    # (2.20)-(2.22) for N = 4
    expected = np.array([[-3, -2, -1], [1, -2, -1], [1, 2, -1], [1, 2, 3]]) / 4
    np.testing.assert_allclose(tasks.d_pinv(4), expected)


@pytest.mark.parametrize("n_robots", [3, 5])
def test_task_orthogonality(n_robots):
    """(2.25)-(2.26)."""
    n = 2
    j1, j2 = tasks.j1(n_robots, n), tasks.j2(n_robots, n)
    np.testing.assert_allclose(j1 @ j2.T, 0, atol=1e-12)
    np.testing.assert_allclose(j1 @ tasks.j2_pinv(n_robots, n), 0, atol=1e-12)
    np.testing.assert_allclose(j2 @ tasks.j1_pinv(n_robots, n), 0, atol=1e-12)
    np.testing.assert_allclose(j1 @ tasks.j1_pinv(n_robots, n), np.eye(n), atol=1e-12)


def test_task_functions_match_jacobians():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 3))
    np.testing.assert_allclose(tasks.centroid(x), tasks.j1(5, 3) @ x.reshape(-1))
    np.testing.assert_allclose(tasks.formation(x).reshape(-1), tasks.j2(5, 3) @ x.reshape(-1))


def test_cubic_path():
    p0, pf, tf = np.array([0.0, 0.0]), np.array([10.0, 8.0]), 10.0
    t = np.array([0.0, 2.5, 5.0, 10.0, 11.0])
    pos, vel = trajectory.cubic(t, p0, pf, tf)
    np.testing.assert_allclose(pos[0], p0)
    np.testing.assert_allclose(pos[2], (p0 + pf) / 2)  # symmetric cubic
    np.testing.assert_allclose(pos[1], p0 + (pf - p0) * (3 * 0.25**2 - 2 * 0.25**3))
    np.testing.assert_allclose(pos[3], pf)
    np.testing.assert_allclose(pos[4], pf)  # holds after tf
    np.testing.assert_allclose(vel[0], 0)
    np.testing.assert_allclose(vel[3], 0)
    np.testing.assert_allclose(vel[4], 0)
    np.testing.assert_allclose(vel[2], 1.5 * (pf - p0) / tf)  # peak velocity of the cubic
    # velocity is the derivative of position
    tt = np.linspace(0.1, 9.9, 50)
    h = 1e-6
    fwd, _ = trajectory.cubic(tt + h, p0, pf, tf)
    bwd, _ = trajectory.cubic(tt - h, p0, pf, tf)
    _, v = trajectory.cubic(tt, p0, pf, tf)
    np.testing.assert_allclose(v, (fwd - bwd) / (2 * h), atol=1e-6)
