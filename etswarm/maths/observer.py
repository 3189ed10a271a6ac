"""Distributed observer (thesis §2.2.4 and §2.2.8, (2.28), (2.57)), for a batch of agents.

    ^i x̂' = k_o ( Σ_{j ∈ N_i} (^j x̂_held - ^i x̂) + Π_i (x - ^i x̂) ) + ^i û

with the consensus term summed as differences (docs/how-it-is-computed.md; listing 3.2), the
held values being the last broadcasts of each in-neighbour that reached i,
and ``Π_i x`` agent i's own measured position only.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from etswarm.maths.controller import input_component, task_means


@njit(cache=True, error_model="numpy", inline="always")
def rate(ko, c, u):
    """``^i x̂'`` (2.57) of one component from ``c = Σ_j (^j x̂_held - ^i x̂) [+ (x_i - ^i x̂_i)]`` and ``u``."""
    return ko * c + u


@njit(cache=True, error_model="numpy", inline="always")
def euler(xh, dt, r):
    """Forward Euler of one estimate component (docs/how-it-is-computed.md sub-step 4)."""
    return xh + dt * r


@njit(cache=True, error_model="numpy", inline="always")
def bracket(xhat, m, i, j, d, x_own, held, e0, e1):
    """Component (j, d) of the bracket of (2.57) for agent m (robot i): ``Σ_{l ∈ N_i} (^l x̂_j,held - ^i x̂_j)
    + [j = i] (x_i - ^i x̂_i)``. It is also agent i's residual of robot j, ``^i r_j`` (:mod:`etswarm.maths.detection`)."""
    xh = xhat[m, j, d]
    c = 0.0
    for e in range(e0, e1):
        c += held[e, j, d] - xh
    if j == i:
        c += x_own[m, d] - xh
    return c


@njit(cache=True, error_model="numpy", inline="always")
def brackets(xhat, m, i, x_own, held, e0, e1, src, out):
    """Every component of agent m's (robot i's) bracket of (2.57), :func:`bracket` for all (j, d) at once, into
    ``out`` (N n,) flat in (j, d) order: the same additions in the same order, link by link over contiguous
    rows (what keeps a large team's step fast). ``src`` (E,) int64 or None: link e's held value is row
    ``src[e]`` of ``held`` (the batch engine on a perfect network passes each sender's last broadcast and its
    links' senders: every link of a sender holds that same value, so it is read instead of copied)."""
    dims = xhat.shape[2]
    size = out.shape[0]
    xm = xhat[m].reshape(size)
    for q in range(size):
        out[q] = 0.0
    for e in range(e0, e1):
        if src is None:
            h = held[e].reshape(size)
        else:
            h = held[src[e]].reshape(size)
        for q in range(size):
            out[q] += h[q] - xm[q]
    if 0 <= i < xhat.shape[1]:  # (numba checks no bounds; ``ids`` are the engine's own, checked here again)
        for d in range(dims):
            q = i * dims + d
            out[q] += x_own[m, d] - xm[q]


@njit(cache=True, error_model="numpy", inline="always")
def rate_component(xhat, m, i, j, d, x_own, held, e0, e1, u, ko):
    """Component (j, d) of ``^i x̂'`` (2.57) for agent m (robot i), given ``u = u_j(t, ^i x̂)_d``."""
    return rate(ko, bracket(xhat, m, i, j, d, x_own, held, e0, e1), u)


@njit(cache=True, error_model="numpy")
def residuals(xhat, ids, x_own, held, in_ptr, skip, r, norms):
    """Each agent's residual of every robot, the bracket of (2.57) block by block (:func:`bracket`): ``r``
    (M, N, n) [m] and its norms ``norms`` (M, N) [m]; an agent with ``skip[m]`` (gone) gets NaN norms."""
    n_agents, n_robots, dims = xhat.shape
    acc = np.empty(n_robots * dims)
    for m in range(n_agents):
        if skip[m]:
            for j in range(n_robots):
                norms[m, j] = np.nan
            continue
        brackets(xhat, m, ids[m], x_own, held, in_ptr[m], in_ptr[m + 1], None, acc)
        for j in range(n_robots):
            s = 0.0
            for d in range(dims):
                c = acc[j * dims + d]
                r[m, j, d] = c
                s += c * c
            norms[m, j] = np.sqrt(s)


@njit(cache=True, error_model="numpy", inline="always")
def observer_rate(xhat, ids, x_own, held, in_ptr, uhat, ko, out):
    """Observer derivative (2.57) of each agent.

    Parameters
    ----------
    xhat : (M, N, n) agents' estimates [m].
    ids : (M,) int64, 0-based robot of each agent (``Π_i`` picks robot ``ids[m]``).
    x_own : (M, n) each agent's measured own position [m].
    held : (E, N, n) values held on the agents' in-links [m]; agent m's links are
        rows ``in_ptr[m]:in_ptr[m+1]`` ordered by sender.
    in_ptr : (M+1,) int64.
    uhat : (M, N, n) estimated inputs ``^i û`` (2.31) [m/s].
    ko : observer gain k_o > 0 [1/s].
    out : (M, N, n) written with ``^i x̂'`` [m/s].
    """
    n_agents, n_robots, dims = xhat.shape
    for m in range(n_agents):
        for j in range(n_robots):
            for d in range(dims):
                out[m, j, d] = rate_component(xhat, m, ids[m], j, d, x_own, held, in_ptr[m], in_ptr[m + 1],
                                              uhat[m, j, d], ko)


@njit(cache=True, error_model="numpy")
def advance(xhat, ids, x_own, held, in_ptr, s1d, s1d_dot, offsets, k1, k2, s1, s2, ko, dt, u_out, src=None):
    """Sub-steps 3-4 of docs/how-it-is-computed.md for each agent, fused: (2.43), (2.57), then forward Euler of the estimate.

    ``xhat`` is advanced in place; ``u_out[m]`` receives agent m's applied
    input ``u_i(t, ^i x̂)`` [m/s]. The same numbers as :func:`estimated_inputs`
    followed by :func:`observer_rate` and ``xhat += dt * rate``, in one pass.
    The brackets come from :func:`brackets` (``src``: its held rows).
    """
    n_agents, n_robots, dims = xhat.shape
    acc = np.empty(n_robots * dims)
    mean_x = np.empty(dims)
    mean_f = np.empty(dims)
    for m in range(n_agents):
        advance_agent(m, xhat, ids, x_own, held, in_ptr, s1d, s1d_dot, offsets, k1, k2, s1, s2, ko, dt, u_out, src,
                      acc, mean_x, mean_f)


@njit(error_model="numpy", parallel=True)  # (not cached itself: see the docstring)
def advance_threads(xhat, ids, x_own, held, in_ptr, s1d, s1d_dot, offsets, k1, k2, s1, s2, ko, dt, u_out,
                    src=None):
    """:func:`advance` with the agents shared among numba's threads (``prange``): each agent's arithmetic is the
    same, in the same order, so the numbers are the same bits. Agent m writes only ``xhat[m]`` and ``u_out[m]``
    and reads only its own estimate and the held values, never another agent's estimate: no race. For a big
    team, whose step outweighs the threads' start (the batch engine chooses).

    Not cached itself, only inside its caller's cache: a kernel compiled against this function loaded from
    numba's cache crashed when it was loaded from the cache in turn (numba 0.68; tested in tests/test_teams.py)."""
    n_agents, n_robots, dims = xhat.shape
    for m in prange(n_agents):
        advance_agent(m, xhat, ids, x_own, held, in_ptr, s1d, s1d_dot, offsets, k1, k2, s1, s2, ko, dt, u_out, src,
                      np.empty(n_robots * dims), np.empty(dims), np.empty(dims))


@njit(cache=True, error_model="numpy", inline="always")
def advance_agent(m, xhat, ids, x_own, held, in_ptr, s1d, s1d_dot, offsets, k1, k2, s1, s2, ko, dt, u_out, src, acc,
                  mean_x, mean_f):
    """Agent m's share of :func:`advance` (its bracket, means, inputs and Euler step), with its scratch arrays
    ``acc`` (N n,) and ``mean_x``/``mean_f`` (n,)."""
    n_robots, dims = xhat.shape[1], xhat.shape[2]
    i = ids[m]
    xm = xhat[m].reshape(n_robots * dims)
    brackets(xhat, m, i, x_own, held, in_ptr[m], in_ptr[m + 1], src, acc)
    for d in range(dims):  # (each dimension's means read that dimension only, none of it updated yet)
        mean_x[d], mean_f[d] = task_means(xhat, m, offsets, d)
    for j in range(n_robots):
        for d in range(dims):
            q = j * dims + d
            u = input_component(s1, s2, k1, k2, s1d[d], s1d_dot[d], mean_x[d], mean_f[d], offsets[j, d], xm[q])
            if j == i:
                u_out[m, d] = u
            xm[q] = euler(xm[q], dt, rate(ko, acc[q], u))
