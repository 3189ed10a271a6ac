"""Per-step metrics of a run (SPEC §3, §8), shared by the batch engine and the plant server."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def record_step(k, t, x, xhat, fired, dnorm, thr, last_time, s1d, offsets,
                x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec):
    """Record step k (after sub-step 1, before sub-step 4).

    ``est_err[k, i] = ||x - ^i x̂||``, ``cen_err[k] = ||σ1d - J1 x||`` (2.14),
    ``form_err[k] = ||σ2d - J2 x||`` with ``σ2d = J2 f`` (2.16); a robot that
    fired at step k gets ``last_time = t``. ``xhat`` is ``(N, N, n)``, agent by agent.
    """
    n_robots, dims = x.shape
    for i in range(n_robots):
        if fired[i]:
            last_time[i] = t
        for d in range(dims):
            x_hist[k, i, d] = x[i, d]
        s_err = 0.0
        for j in range(n_robots):
            for d in range(dims):
                diff = x[j, d] - xhat[i, j, d]
                s_err += diff * diff
        est_err[k, i] = math.sqrt(s_err)
        fired_hist[k, i] = fired[i]
        last_hist[k, i] = last_time[i]
        dn_hist[k, i] = dnorm[i]
        thr_hist[k, i] = thr[i]
    c2 = 0.0
    for d in range(dims):
        cx = 0.0
        for i in range(n_robots):
            cx += x[i, d]
        diff = s1d[k, d] - cx / n_robots
        c2 += diff * diff
    cen_err[k] = math.sqrt(c2)
    f2 = 0.0
    for i in range(n_robots - 1):
        for d in range(dims):
            diff = (offsets[i + 1, d] - offsets[i, d]) - (x[i + 1, d] - x[i, d])
            f2 += diff * diff
    form_err[k] = math.sqrt(f2)
    if rec_every > 0 and k % rec_every == 0:
        r = k // rec_every
        for i in range(n_robots):
            for j in range(n_robots):
                for d in range(dims):
                    xhat_rec[r, i, j, d] = xhat[i, j, d]
