"""Per-step metrics of a run (docs/how-it-is-computed.md, §8), shared by the batch engine, the sweeps and the plant server."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from etswarm.maths.sums import sq_dist

# layout of the running aggregates after the N per-robot maxima of ||x - ^i x̂||
AGG_MAX_CENTROID, AGG_MAX_FORMATION, AGG_SUM_WORST = 0, 1, 2
N_AGG = 3


def new_aggregates(n_robots: int) -> np.ndarray:
    """``(N + N_AGG,)``: per-robot max estimation error, then max centroid/formation error and Σ_k max_i error."""
    return np.zeros(n_robots + N_AGG)


@njit(cache=True, error_model="numpy", inline="always")
def estimation_error_sq(x, xhat, i):
    """``||x - ^i x̂||²`` of agent i [m²], x (N, n) and xhat (M, N, n) C-contiguous, summed in lanes
    (:func:`etswarm.maths.sums.sq_dist`)."""
    return sq_dist(x, xhat[i])


@njit(cache=True, error_model="numpy", inline="always")
def centroid_error_sq(x, s1d, k):
    """``||σ1d(t_k) - J1 x||²`` (2.14) [m²]."""
    n_robots, dims = x.shape
    c2 = 0.0
    for d in range(dims):
        cx = 0.0
        for i in range(n_robots):
            cx += x[i, d]
        diff = s1d[k, d] - cx / n_robots
        c2 += diff * diff
    return c2


@njit(cache=True, error_model="numpy", inline="always")
def formation_error_sq(x, offsets):
    """``||σ2d - J2 x||²`` with ``σ2d = J2 f`` (2.16) [m²]."""
    n_robots, dims = x.shape
    f2 = 0.0
    for i in range(n_robots - 1):
        for d in range(dims):
            diff = (offsets[i + 1, d] - offsets[i, d]) - (x[i + 1, d] - x[i, d])
            f2 += diff * diff
    return f2


@njit(cache=True, error_model="numpy")
def record_step(k, h, t, x, xhat, fired, dnorm, thr, last_time, s1d, offsets,
                x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec, agg):
    """Record step k (after sub-step 1, before sub-step 4) into history row ``h``, and update ``agg``.

    ``est_err[h, i] = ||x - ^i x̂||``, ``cen_err[h] = ||σ1d - J1 x||`` (2.14),
    ``form_err[h] = ||σ2d - J2 x||`` with ``σ2d = J2 f`` (2.16); a robot that
    fired at step k gets ``last_time = t``. ``xhat`` is ``(N, N, n)``, agent by
    agent. ``h = k`` keeps every step; a sweep passes ``h = 0`` (only the last
    step is kept) and reads the aggregates.
    """
    n_robots, dims = x.shape
    worst = 0.0
    for i in range(n_robots):
        if fired[i]:
            last_time[i] = t
        for d in range(dims):
            x_hist[h, i, d] = x[i, d]
        e = math.sqrt(estimation_error_sq(x, xhat, i))
        est_err[h, i] = e
        if e > agg[i]:
            agg[i] = e
        if e > worst:
            worst = e
        fired_hist[h, i] = fired[i]
        last_hist[h, i] = last_time[i]
        dn_hist[h, i] = dnorm[i]
        thr_hist[h, i] = thr[i]
    agg[n_robots + AGG_SUM_WORST] += worst
    c = math.sqrt(centroid_error_sq(x, s1d, k))
    cen_err[h] = c
    if c > agg[n_robots + AGG_MAX_CENTROID]:
        agg[n_robots + AGG_MAX_CENTROID] = c
    f = math.sqrt(formation_error_sq(x, offsets))
    form_err[h] = f
    if f > agg[n_robots + AGG_MAX_FORMATION]:
        agg[n_robots + AGG_MAX_FORMATION] = f
    if rec_every > 0 and k % rec_every == 0:
        r = k // rec_every
        for i in range(n_robots):
            for j in range(n_robots):
                for d in range(dims):
                    xhat_rec[r, i, j, d] = xhat[i, j, d]


@njit(cache=True, error_model="numpy")
def record_steps(k0, count, dt, xs, xhats, fireds, dnorms, thrs, last_time, s1d, offsets,
                 x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec, agg):
    """:func:`record_step` for steps ``k0 .. k0 + count - 1``, whose inputs are rows ``0 .. count - 1`` of
    ``xs``, ``xhats``, ``fireds``, ``dnorms`` and ``thrs``: the plant server records a chunk of ticks per call,
    because each call of a compiled function checks its many arguments."""
    for r in range(count):
        k = k0 + r
        record_step(k, k, k * dt, xs[r], xhats[r], fireds[r], dnorms[r], thrs[r], last_time, s1d, offsets,
                    x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec,
                    agg)


@njit(cache=True, error_model="numpy")
def aggregate_step(k, t, x, xhat, fired, last_time, s1d, offsets, agg_sq, agg):
    """The aggregates of :func:`record_step` without its history rows, for sweeps (one square root per step).

    Maxima are kept squared in ``agg_sq`` (same layout as ``agg``) and
    ``agg`` gets their roots; since the square root is monotonic and
    correctly rounded, ``sqrt(max s) == max sqrt(s)`` and the numbers equal
    :func:`record_step`'s bit for bit, Σ_k max_i error included.
    """
    n_robots = x.shape[0]
    worst = 0.0
    for i in range(n_robots):
        if fired[i]:
            last_time[i] = t
        s_err = estimation_error_sq(x, xhat, i)
        if s_err > agg_sq[i]:
            agg_sq[i] = s_err
        if s_err > worst:
            worst = s_err
    agg[n_robots + AGG_SUM_WORST] += math.sqrt(worst)
    c2 = centroid_error_sq(x, s1d, k)
    if c2 > agg_sq[n_robots + AGG_MAX_CENTROID]:
        agg_sq[n_robots + AGG_MAX_CENTROID] = c2
    f2 = formation_error_sq(x, offsets)
    if f2 > agg_sq[n_robots + AGG_MAX_FORMATION]:
        agg_sq[n_robots + AGG_MAX_FORMATION] = f2


@njit(cache=True, error_model="numpy")
def finish_aggregates(k, x, xhat, s1d, offsets, agg_sq, agg, est_err, cen_err, form_err):
    """After :func:`aggregate_step` runs: the maxima as roots, and step k's errors in row 0."""
    n_robots = x.shape[0]
    for i in range(n_robots):
        agg[i] = math.sqrt(agg_sq[i])
        est_err[0, i] = math.sqrt(estimation_error_sq(x, xhat, i))
    agg[n_robots + AGG_MAX_CENTROID] = math.sqrt(agg_sq[n_robots + AGG_MAX_CENTROID])
    agg[n_robots + AGG_MAX_FORMATION] = math.sqrt(agg_sq[n_robots + AGG_MAX_FORMATION])
    cen_err[0] = math.sqrt(centroid_error_sq(x, s1d, k))
    form_err[0] = math.sqrt(formation_error_sq(x, offsets))
