"""Decentralized controller (thesis §2.2.6, (2.40)-(2.43)), for a batch of agents.

Agent m's estimate of every robot is ``xhat[m]`` (shape ``(N, n)``); the
estimated input of robot j computed from it is (2.43)

    u_j(t, ^m x̂) = s1 (σ1d' + k1 (σ1d - J1 ^m x̂)) + s2 J2,j† (σ2d' + k2 (σ2d - J2 ^m x̂)).

The desired formation is constant, ``σ2d = J2 f`` with vertex offsets f, so
``σ2d' = 0`` and, because ``J2† J2 = (I_N - 1 1^T / N) ⊗ I_n``,

    J2,j† (σ2d - J2 ^m x̂) = (f_j - ^m x̂_j) - mean_l (f_l - ^m x̂_l),

which is what is computed: O(Nn) per agent and no matrix is built (the test
suite checks it against the explicit ``J2†`` of (2.20)-(2.22)).
"""

from __future__ import annotations

from numba import njit

from etswarm.maths.sums import combine


@njit(cache=True, error_model="numpy", inline="always")
def task_means(xhat, m, offsets, d):
    """``(J1 ^m x̂)_d`` and ``mean_l (f_l - ^m x̂_l)_d``: the two means (2.43) needs, for dimension d, each
    sum with robot j in lane ``j % 4`` (:mod:`etswarm.maths.sums`)."""
    n_robots = xhat.shape[1]
    n4 = n_robots - n_robots % 4
    x0 = x1 = x2 = x3 = 0.0
    f0 = f1 = f2 = f3 = 0.0
    for j in range(0, n4, 4):
        a0 = xhat[m, j, d]
        a1 = xhat[m, j + 1, d]
        a2 = xhat[m, j + 2, d]
        a3 = xhat[m, j + 3, d]
        x0 += a0
        x1 += a1
        x2 += a2
        x3 += a3
        f0 += offsets[j, d] - a0
        f1 += offsets[j + 1, d] - a1
        f2 += offsets[j + 2, d] - a2
        f3 += offsets[j + 3, d] - a3
    r = n_robots - n4
    if r > 0:
        x0 += xhat[m, n4, d]
        f0 += offsets[n4, d] - xhat[m, n4, d]
    if r > 1:
        x1 += xhat[m, n4 + 1, d]
        f1 += offsets[n4 + 1, d] - xhat[m, n4 + 1, d]
    if r > 2:
        x2 += xhat[m, n4 + 2, d]
        f2 += offsets[n4 + 2, d] - xhat[m, n4 + 2, d]
    return combine(x0, x1, x2, x3) / n_robots, combine(f0, f1, f2, f3) / n_robots


@njit(cache=True, error_model="numpy", inline="always")
def input_component(s1, s2, k1, k2, s1d_d, s1d_dot_d, mean_x, mean_f, f_jd, xhat_jd):
    """Component d of ``u_j(t, ^m x̂)`` (2.43), from the means of :func:`task_means`."""
    u_centroid = s1d_dot_d + k1 * (s1d_d - mean_x)
    u_formation = k2 * ((f_jd - xhat_jd) - mean_f)
    return s1 * u_centroid + s2 * u_formation


@njit(cache=True, error_model="numpy", inline="always")
def estimated_inputs(xhat, s1d, s1d_dot, offsets, k1, k2, s1, s2, out):
    """Estimated inputs of every robot, per agent (2.31), (2.43).

    Parameters
    ----------
    xhat : (M, N, n) float64, agents' estimates [m].
    s1d, s1d_dot : (n,) desired centroid [m] and its rate [m/s] at t_k.
    offsets : (N, n) formation vertices relative to the centroid [m].
    k1, k2 : centroid and formation gains [1/s]; s1, s2 : task switches (0/1) (2.36).
    out : (M, N, n) float64, written: ``out[m, j] = u_j(t, ^m x̂)`` [m/s].
    """
    n_agents, n_robots, dims = xhat.shape
    for m in range(n_agents):
        for d in range(dims):
            mean_x, mean_f = task_means(xhat, m, offsets, d)
            for j in range(n_robots):
                out[m, j, d] = input_component(s1, s2, k1, k2, s1d[d], s1d_dot[d], mean_x, mean_f,
                                               offsets[j, d], xhat[m, j, d])
