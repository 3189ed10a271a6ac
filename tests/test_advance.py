"""The fused step (observer.advance) equals its parts: (2.43), then (2.57), then forward Euler."""

import numpy as np

from etswarm.maths.controller import estimated_inputs
from etswarm.maths.observer import advance, observer_rate


def test_advance_equals_inputs_then_rate_then_euler():
    rng = np.random.default_rng(5)
    m_agents, n_robots, dims, dt = 5, 5, 3, 0.01
    xhat = rng.normal(size=(m_agents, n_robots, dims))
    ids = np.array([0, 1, 2, 3, 4])
    x_own = rng.normal(size=(m_agents, dims))
    held = rng.normal(size=(7, n_robots, dims))
    in_ptr = np.array([0, 1, 3, 4, 6, 7])
    offsets = rng.normal(size=(n_robots, dims))
    s1d, s1dd = rng.normal(size=dims), rng.normal(size=dims)
    uhat, rate = np.zeros_like(xhat), np.zeros_like(xhat)
    estimated_inputs(xhat, s1d, s1dd, offsets, 0.9, 1.7, 1.0, 1.0, uhat)
    observer_rate(xhat, ids, x_own, held, in_ptr, uhat, 2.5, rate)
    expected = xhat + dt * rate
    got = xhat.copy()
    u = np.zeros((m_agents, dims))
    advance(got, ids, x_own, held, in_ptr, s1d, s1dd, offsets, 0.9, 1.7, 1.0, 1.0, 2.5, dt, u)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(u, uhat[np.arange(m_agents), ids])
