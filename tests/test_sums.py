"""The lanes of the kernels' long sums (etswarm.maths.sums) against a plain Python sum of the same order."""

import numpy as np
import pytest
from numba import njit

from etswarm.maths import controller, metrics, sums
from etswarm.maths import trigger as triggers


def lanes_in_python(terms):
    """Term q into lane q % 4, lane by lane in increasing q, then (s0 + s1) + (s2 + s3): plain floats."""
    s = [0.0, 0.0, 0.0, 0.0]
    for q, v in enumerate(terms):
        s[q % 4] += float(v)
    return (s[0] + s[1]) + (s[2] + s[3])


@njit(cache=False)
def _means(xhat, m, offsets, d):
    return controller.task_means(xhat, m, offsets, d)


@pytest.mark.parametrize("n_rows", range(0, 8))
@pytest.mark.parametrize("n_cols", [1, 2, 3])
def test_sq_dist_is_the_four_lane_sum_of_every_size(n_rows, n_cols):
    rng = np.random.default_rng(n_rows * 10 + n_cols)
    a = rng.normal(size=(n_rows, n_cols)) * 10.0 ** rng.integers(-8, 8, (n_rows, n_cols))
    b = rng.normal(size=(n_rows, n_cols))
    got = sums.sq_dist(a, b)
    assert got == lanes_in_python(((a - b) ** 2).ravel())  # the flat, row-major order
    assert got == pytest.approx(float(np.sum((a - b) ** 2)), rel=1e-12)


def test_the_four_lanes_differ_from_one_chain():
    """A sum the lanes order differently: the one-chain order gives other bits, so the test above can tell."""
    a = np.array([1.0] + [2.0**-27] * 11)  # one chain adds 2^-54 to 1 eleven times and keeps 1; lanes do not
    b = np.zeros(12)
    chain = 0.0
    for v in a * a:
        chain += v
    assert sums.sq_dist(a, b) == lanes_in_python(a * a) != chain


@pytest.mark.parametrize("n_robots", [1, 4, 5, 7])
def test_task_means_and_the_trigger_and_metric_sums(n_robots):
    rng = np.random.default_rng(n_robots)
    xhat, last, offsets = rng.normal(size=(3, n_robots, 3)), rng.normal(size=(3, n_robots, 3)), rng.normal(size=(n_robots, 3))
    x = rng.normal(size=(n_robots, 3))
    for d in range(3):
        mx, mf = _means(xhat, 1, offsets, d)
        assert mx == lanes_in_python(xhat[1, :, d]) / n_robots
        assert mf == lanes_in_python(offsets[:, d] - xhat[1, :, d]) / n_robots
    assert triggers.delta_sq.py_func(xhat[2], last[2]) == pytest.approx(np.sum((last[2] - xhat[2]) ** 2), rel=1e-12)
    assert _delta_sq(xhat[2], last[2]) == lanes_in_python(((last[2] - xhat[2]) ** 2).ravel())
    assert _est_sq(x, xhat, 0) == lanes_in_python(((x - xhat[0]) ** 2).ravel())


@njit(cache=False)
def _delta_sq(xhat, last):
    return triggers.delta_sq(xhat, last)


@njit(cache=False)
def _est_sq(x, xhat, i):
    return metrics.estimation_error_sq(x, xhat, i)


@pytest.mark.parametrize("n_robots", [1, 4, 7])
def test_the_points_last_sum_is_sq_dist_point_by_point(n_robots):
    """The sweeps' form (points last) gives each point what sq_dist gives it alone, bit for bit."""
    rng = np.random.default_rng(n_robots)
    a, b = rng.normal(size=(2, n_robots, 3, 5)) * 10.0 ** rng.integers(-8, 8, (2, n_robots, 3, 5))
    out = np.full(5, np.nan)
    sums.sq_dist_points(a, b, np.empty((sums.LANES, 5)), out)
    assert out.tolist() == [sums.sq_dist(np.ascontiguousarray(a[..., p]), np.ascontiguousarray(b[..., p]))
                            for p in range(5)]
