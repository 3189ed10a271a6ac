"""The per-agent math (observer, controller, trigger) on batches, against explicit formulas."""

import math

import numpy as np
import pytest

from etswarm.maths import tasks, trigger
from etswarm.maths.controller import estimated_inputs
from etswarm.maths.observer import observer_rate


def _explicit_inputs(xh, s1d, s1dd, f, k1, k2, s1, s2):
    n_robots, dims = f.shape
    j1, j2 = tasks.j1(n_robots, dims), tasks.j2(n_robots, dims)
    j1p, j2p = tasks.j1_pinv(n_robots, dims), tasks.j2_pinv(n_robots, dims)
    v = xh.reshape(-1)
    s2d = j2 @ f.reshape(-1)
    u = s1 * (j1p @ (s1dd + k1 * (s1d - j1 @ v))) + s2 * (j2p @ (k2 * (s2d - j2 @ v)))
    return u.reshape(n_robots, dims)


@pytest.mark.parametrize("s1,s2", [(1, 1), (1, 0), (0, 1)])
def test_estimated_inputs_equal_2_43_with_explicit_pseudo_inverses(s1, s2):
    rng = np.random.default_rng(0)
    m_agents, n_robots, dims = 3, 5, 3
    xh = rng.normal(size=(m_agents, n_robots, dims))
    f = rng.normal(size=(n_robots, dims))
    s1d, s1dd = rng.normal(size=dims), rng.normal(size=dims)
    out = np.zeros_like(xh)
    estimated_inputs(xh, s1d, s1dd, f, 0.7, 1.3, float(s1), float(s2), out)
    for m in range(m_agents):
        np.testing.assert_allclose(out[m], _explicit_inputs(xh[m], s1d, s1dd, f, 0.7, 1.3, s1, s2), atol=1e-12)


def test_observer_rate_by_hand():
    # N = 3, n = 1, agent 2 (0-based 1) hears robots 1 and 3
    xhat = np.array([[[1.0], [2.0], [3.0]]])
    held = np.array([[[0.0], [0.0], [0.0]], [[1.0], [1.0], [1.0]]])  # from robot 1, from robot 3
    uhat = np.array([[[0.1], [0.2], [0.3]]])
    x_own = np.array([[5.0]])
    out = np.zeros_like(xhat)
    observer_rate(xhat, np.array([1]), x_own, held, np.array([0, 2]), uhat, 2.0, out)
    # c_j = (0 - xh_j) + (1 - xh_j); own term on robot 2: 5 - 2 = 3
    expected = [2 * ((0 - 1) + (1 - 1)) + 0.1, 2 * ((0 - 2) + (1 - 2) + 3) + 0.2, 2 * ((0 - 3) + (1 - 3)) + 0.3]
    np.testing.assert_allclose(out[0, :, 0], expected)


def _eval(kind, k, t, xhat, last, x_own, params, ids=None):
    m = xhat.shape[0]
    fired = np.zeros(m, dtype=np.bool_)
    dn, thr = np.zeros(m), np.zeros(m)
    ids = np.arange(m) if ids is None else ids
    trigger.evaluate(trigger.builtin(kind), 1, k, t, xhat, last, ids, x_own, params, np.zeros((m, 0)), fired, dn,
                     thr, None)
    return fired, dn, thr


def _params(**kw):
    p = np.zeros(trigger.N_PARAMS)
    p[trigger.P_SIGMA], p[trigger.P_DELTA_BAR], p[trigger.P_EPSILON] = 0.5, 1.0, 0.3
    p[trigger.P_LAMBDA_M], p[trigger.P_PERIOD], p[trigger.P_MU] = -0.8, 10, 0.01
    p[trigger.P_OMEGA0], p[trigger.P_OMEGA_RATE], p[trigger.P_N_ROBOTS] = 1e-4, 0.5, 2
    for k, v in kw.items():
        p[getattr(trigger, "P_" + k.upper())] = v
    return p


def test_always_fires_every_step_even_without_change():
    z = np.zeros((2, 2, 2))
    fired, dn, _ = _eval("always", 7, 0.007, z, z, np.zeros((2, 2)), _params())
    assert fired.all() and (dn == 0).all()


def test_periodic_fires_on_multiples_of_the_period():
    z = np.zeros((1, 2, 2))
    got = [bool(_eval("periodic", k, 0.0, z, z, np.zeros((1, 2)), _params(period=4))[0][0]) for k in range(9)]
    assert got == [True, False, False, False, True, False, False, False, True]


def test_estimation_error_threshold_2_69():
    params = _params()
    t = 2.0
    thr = 0.5 * 1.0 / 2**2 * math.exp((-0.8 + 0.3) * t)
    last = np.zeros((2, 2, 2))
    xhat = np.zeros((2, 2, 2))
    xhat[0, 0, 0] = thr * 1.0000001  # just above
    xhat[1, 1, 1] = thr * 0.9999999  # just below
    fired, dn, got_thr = _eval("estimation_error", 2000, t, xhat, last, np.zeros((2, 2)), params)
    assert fired.tolist() == [True, False]
    np.testing.assert_allclose(got_thr, thr)
    np.testing.assert_allclose(dn, [thr * 1.0000001, thr * 0.9999999])


def test_event_triggers_never_fire_with_zero_delta():
    z = np.zeros((1, 2, 2))
    # the threshold underflows to 0 at a huge t: still no broadcast with δ = 0
    for kind in ("estimation_error", "lyapunov"):
        fired, _, thr = _eval(kind, 10**9, 1e6, z, z, np.zeros((1, 2)), _params())
        assert thr[0] == 0.0 and not fired[0]


def test_lyapunov_uses_the_own_position_error_only():
    params = _params(mu=0.25, omega0=1e-12)
    last = np.zeros((1, 2, 2))
    xhat = np.zeros((1, 2, 2))
    xhat[0, 1, :] = [0.3, 0.4]  # δ = 0.5, on robot 2's components
    x_own = np.array([[1.0, 0.0]])  # own error of robot 1: 1.0 -> μ e² = 0.25 = δ²: fires (>=)
    fired, dn, thr = _eval("lyapunov", 5, 0.005, xhat, last, x_own, params)
    assert fired[0] and dn[0] == pytest.approx(0.5) and thr[0] == pytest.approx(0.5)
    x_own = np.array([[1.01, 0.0]])  # slightly larger own error: no longer fires
    assert not _eval("lyapunov", 5, 0.005, xhat, last, x_own, params)[0][0]
    # ω dominates when μ e² is small: ω0 e^{-λω t}
    params = _params(mu=0.0, omega0=0.3, omega_rate=0.5)
    fired, _, thr = _eval("lyapunov", 5, 1.0, xhat, last, np.zeros((1, 2)), params)
    assert thr[0] == pytest.approx(math.sqrt(0.3 * math.exp(-0.5))) and fired[0] == (0.25 >= 0.3 * math.exp(-0.5))
