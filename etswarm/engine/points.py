"""Many runs of one structure in one compiled call: the sweeps' kernel (docs/how-it-is-computed.md on a batch of points).

:func:`run_points` steps P scenario points that share N, n, K, the graph, the
trigger kind and the tasks, on a perfect network, with only the aggregates
kept. Its step is the batch engine's (:mod:`etswarm.engine.batch`), written with the
state laid out points-last; the formulas are the shared ones, so each point's
figures equal ``etswarm simulate``'s bit for bit (the tests check every row).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from etswarm.maths import trigger as triggers
from etswarm.maths.controller import input_component
from etswarm.maths.metrics import AGG_MAX_CENTROID, AGG_MAX_FORMATION, AGG_SUM_WORST
from etswarm.maths.observer import euler, rate
from etswarm.maths.sums import LANES, combine, sq_dist_points


@njit(cache=True, error_model="numpy", inline="always")
def keep_max_sq(acc, max_sq, final, out):
    """Running maximum of a squared error per point (``max_sq``); at the last step its root goes to ``out``."""
    for p in range(acc.shape[0]):
        if acc[p] > max_sq[p]:
            max_sq[p] = acc[p]
    if final:
        for p in range(acc.shape[0]):
            out[p] = math.sqrt(acc[p])


@njit(cache=True, error_model="numpy")
def run_points(n_steps, dt, kind, params, gains, s1, s2, path_idx, s1d_u, s1d_dot_u, offsets, x0, xhat0,
                ids, in_ptr, link_src, out_ptr, out_links, out_counts, out_agg, out_final_est, out_final_c,
                out_final_f):
    """Run P points of one structure (same N, n, K, graph, trigger kind and tasks, a perfect network)
    together, with no per-step history: sweeps (docs/how-it-is-computed.md without a network model).

    Why a second loop beside the batch engine's: the engine keeps one run's
    state as ``(M, N, n)`` and its inner loops run over robots and dimensions
    (2-4 long), so stepping many points through it one at a time is bound by
    loop overhead. Here the point is the innermost, contiguous axis, so every
    operation is one loop over all P points that the compiler vectorises.

    The batch dimension is the leading axis of ``params`` (P, 8), ``gains``
    (P, 3: k_o, k1, k2), ``offsets``/``x0`` (P, N, n), ``xhat0`` (P, N, N, n);
    ``path_idx`` picks each point's desired-centroid samples in ``s1d_u``.

    This is :func:`_step_range`'s step (trigger, broadcast, record, compute,
    integrate) with the state laid out points-last, ``(..., P)``, so that each
    operation runs over all points in one contiguous loop the compiler
    vectorises. The formulas are the shared ones (``triggers.time_threshold``
    and ``decide``, ``controller.input_component``, ``observer.rate`` and
    ``euler``, the recorder's sums), taken in the same order per point (the long
    sums in the lanes of :mod:`etswarm.maths.sums`), so a point's numbers equal
    ``etswarm simulate``'s bit for bit (tested).
    """
    n_points = params.shape[0]
    n_robots, dims = x0.shape[1], x0.shape[2]
    n_links = link_src.shape[0]
    n_agg = out_agg.shape[1]
    x = np.empty((n_robots, dims, n_points))
    off = np.empty((n_robots, dims, n_points))
    xhat = np.empty((n_robots, n_robots, dims, n_points))
    last = np.empty((n_robots, n_robots, dims, n_points))
    held = np.empty((n_links, n_robots, dims, n_points))
    for p in range(n_points):
        for i in range(n_robots):
            for d in range(dims):
                x[i, d, p] = x0[p, i, d]
                off[i, d, p] = offsets[p, i, d]
                for j in range(n_robots):
                    xhat[i, j, d, p] = xhat0[p, i, j, d]
                    last[i, j, d, p] = xhat0[p, i, j, d]
        for e in range(n_links):
            for j in range(n_robots):
                for d in range(dims):
                    held[e, j, d, p] = xhat0[p, link_src[e], j, d]
    pr = params.T.copy()  # (8, P)
    ko, k1, k2 = gains[:, 0].copy(), gains[:, 1].copy(), gains[:, 2].copy()
    sd = np.empty((dims, n_points))  # this step's desired centroid and its rate, per point
    sd_dot = np.empty((dims, n_points))
    thr_t = np.empty(n_points)
    ssq = np.empty(n_points)
    e2 = np.zeros(n_points)
    fired = np.empty((n_robots, n_points), dtype=np.bool_)
    counts = np.zeros((n_robots, n_points), dtype=np.int64)
    agg_sq = np.zeros((n_agg, n_points))
    sum_worst = np.zeros(n_points)
    worst = np.empty(n_points)
    est_sq = np.empty((n_robots, n_points))  # ||x - ^i x̂||² of this step
    scratch = np.empty(n_points)
    mean_x = np.empty(n_points)
    lanes = np.empty((LANES, n_points))  # the lanes of a sum over the team (etswarm.maths.sums), per point
    lanes_f = np.empty((LANES, n_points))
    mean_f = np.empty(n_points)
    cx = np.empty(n_points)
    u = np.empty((n_robots, dims, n_points))
    for k in range(n_steps + 1):
        t = k * dt
        for d in range(dims):
            for p in range(n_points):
                sd[d, p] = s1d_u[path_idx[p], k, d]
                sd_dot[d, p] = s1d_dot_u[path_idx[p], k, d]
        # 1. trigger (triggers.evaluate), and the broadcasts of those that fire
        for p in range(n_points):
            thr_t[p] = triggers.time_threshold(kind, pr[triggers.P_SIGMA, p], pr[triggers.P_DELTA_BAR, p],
                                               pr[triggers.P_LAMBDA_M, p], pr[triggers.P_EPSILON, p],
                                               pr[triggers.P_OMEGA0, p], pr[triggers.P_OMEGA_RATE, p], t, n_robots)
        for m in range(ids.shape[0]):
            i = ids[m]
            sq_dist_points(last[m], xhat[m], lanes, ssq)  # triggers.delta_sq
            if kind == triggers.LYAPUNOV:
                e2[:] = 0.0
                for d in range(dims):
                    for p in range(n_points):
                        e = x[i, d, p] - xhat[m, i, d, p]
                        e2[p] += e * e
            for p in range(n_points):
                f, _ = triggers.decide(kind, k, ssq[p], e2[p], thr_t[p], pr[triggers.P_PERIOD, p], pr[triggers.P_MU, p])
                fired[m, p] = f
                counts[m, p] += f
            for j in range(n_robots):
                for d in range(dims):
                    for p in range(n_points):
                        if fired[m, p]:
                            last[m, j, d, p] = xhat[m, j, d, p]
            for q in range(out_ptr[m], out_ptr[m + 1]):
                e = out_links[q]
                for j in range(n_robots):
                    for d in range(dims):
                        for p in range(n_points):
                            if fired[m, p]:
                                held[e, j, d, p] = xhat[m, j, d, p]
        # the recorder's aggregates (metrics.aggregate_step): squared maxima, one root per step
        final = k == n_steps
        worst[:] = 0.0
        for i in range(n_robots):
            acc = est_sq[i]
            sq_dist_points(x, xhat[i], lanes, acc)  # metrics.estimation_error_sq
            for p in range(n_points):
                if acc[p] > worst[p]:
                    worst[p] = acc[p]
            keep_max_sq(acc, agg_sq[i], final, out_final_est[:, i])
        for p in range(n_points):
            sum_worst[p] += math.sqrt(worst[p])
        acc = scratch
        acc[:] = 0.0  # centroid (2.14)
        for d in range(dims):
            cx[:] = 0.0
            for i in range(n_robots):
                for p in range(n_points):
                    cx[p] += x[i, d, p]
            for p in range(n_points):
                diff = sd[d, p] - cx[p] / n_robots
                acc[p] += diff * diff
        keep_max_sq(acc, agg_sq[n_robots + AGG_MAX_CENTROID], final, out_final_c)
        acc[:] = 0.0  # formation (2.16)
        for i in range(n_robots - 1):
            for d in range(dims):
                for p in range(n_points):
                    diff = (off[i + 1, d, p] - off[i, d, p]) - (x[i + 1, d, p] - x[i, d, p])
                    acc[p] += diff * diff
        keep_max_sq(acc, agg_sq[n_robots + AGG_MAX_FORMATION], final, out_final_f)
        if final:
            break
        # 3.-4. compute (2.43), (2.57) and integrate the estimates (observer.advance), then the plant
        for m in range(ids.shape[0]):
            i = ids[m]
            e0, e1 = in_ptr[m], in_ptr[m + 1]
            for d in range(dims):
                lanes[:] = 0.0  # controller.task_means: robot j in lane j % 4
                lanes_f[:] = 0.0
                for j in range(n_robots):
                    lx, lf = lanes[j % LANES], lanes_f[j % LANES]
                    for p in range(n_points):
                        lx[p] += xhat[m, j, d, p]
                        lf[p] += off[j, d, p] - xhat[m, j, d, p]
                for p in range(n_points):
                    mean_x[p] = combine(lanes[0, p], lanes[1, p], lanes[2, p], lanes[3, p]) / n_robots
                    mean_f[p] = combine(lanes_f[0, p], lanes_f[1, p], lanes_f[2, p], lanes_f[3, p]) / n_robots
                for j in range(n_robots):
                    for p in range(n_points):
                        xh = xhat[m, j, d, p]
                        uj = input_component(s1, s2, k1[p], k2[p], sd[d, p], sd_dot[d, p], mean_x[p],
                                             mean_f[p], off[j, d, p], xh)
                        c = 0.0
                        for e in range(e0, e1):
                            c += held[e, j, d, p] - xh
                        if j == i:
                            c += x[i, d, p] - xh
                            u[m, d, p] = uj
                        xhat[m, j, d, p] = euler(xh, dt, rate(ko[p], c, uj))
        for i in range(n_robots):
            for d in range(dims):
                for p in range(n_points):
                    x[i, d, p] += dt * u[i, d, p]
    for p in range(n_points):
        for i in range(n_robots):
            out_counts[p, i] = counts[i, p]
            out_agg[p, i] = math.sqrt(agg_sq[i, p])
        out_agg[p, n_robots + AGG_MAX_CENTROID] = math.sqrt(agg_sq[n_robots + AGG_MAX_CENTROID, p])
        out_agg[p, n_robots + AGG_MAX_FORMATION] = math.sqrt(agg_sq[n_robots + AGG_MAX_FORMATION, p])
        out_agg[p, n_robots + AGG_SUM_WORST] = sum_worst[p]

