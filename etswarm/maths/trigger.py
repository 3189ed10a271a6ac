"""Event-triggering conditions (thesis §2.2.8-§2.2.9, SPEC §4), for a batch of agents.

| kind               | agent i broadcasts at t_k when                                  |
|--------------------|-----------------------------------------------------------------|
| always             | every step                                                      |
| periodic           | k = 0, period, 2 period, ...                                    |
| estimation_error   | ||δ_i|| >= σ δ̄ / N² e^{(λ_M + ε) t_k}                  (2.69)   |
| lyapunov           | ||δ_i||² >= max(μ ||x_i - ^i x̂_i||², ω0 e^{-λ_ω t_k})  (2.86)   |

with ``δ_i = ^i x̂_last_broadcast - ^i x̂(t_k)``. The two event conditions
never fire with ``δ_i = 0``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ALWAYS, PERIODIC, ESTIMATION_ERROR, LYAPUNOV = 0, 1, 2, 3
KIND_CODES = {"always": ALWAYS, "periodic": PERIODIC, "estimation_error": ESTIMATION_ERROR, "lyapunov": LYAPUNOV}

# Layout of the parameter vector handed to :func:`evaluate`.
P_SIGMA, P_DELTA_BAR, P_EPSILON, P_LAMBDA_M, P_PERIOD, P_MU, P_OMEGA0, P_OMEGA_RATE = range(8)
N_PARAMS = 8


def parameters(trigger, *, lambda_m: float, mu: float | None) -> np.ndarray:
    """Pack a validated trigger table plus design quantities into the kernel's vector."""
    p = np.zeros(N_PARAMS)
    p[P_SIGMA] = trigger.sigma
    p[P_DELTA_BAR] = trigger.delta_bar
    p[P_EPSILON] = trigger.epsilon
    p[P_LAMBDA_M] = lambda_m
    p[P_PERIOD] = trigger.period
    p[P_MU] = 0.0 if mu is None else mu
    p[P_OMEGA0] = trigger.omega0
    p[P_OMEGA_RATE] = trigger.omega_rate
    return p


@njit(cache=True, error_model="numpy", inline="always")
def time_threshold(kind, sigma, delta_bar, lambda_m, epsilon, omega0, omega_rate, t, n_robots):
    """The time-dependent part of the threshold at t [s], the same for every agent:
    ``σ δ̄ / N² e^{(λ_M + ε) t}`` (2.69) or ``ω0 e^{-λ_ω t}`` (2.87); 0 for always/periodic."""
    if kind == ESTIMATION_ERROR:
        return sigma * delta_bar / (n_robots * n_robots) * math.exp((lambda_m + epsilon) * t)
    if kind == LYAPUNOV:
        return omega0 * math.exp(-omega_rate * t)
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def decide(kind, k, s, e2, thr_t, period, mu):
    """One agent's condition from ``s = ||δ_i||²``, ``e2 = ||x_i - ^i x̂_i||²`` and :func:`time_threshold`.

    Returns ``(fired, threshold)``, the threshold in the units of ``||δ_i||``.
    """
    if kind == ALWAYS:
        return True, 0.0
    if kind == PERIODIC:
        return k % int(period) == 0, 0.0
    if kind == ESTIMATION_ERROR:
        dn = math.sqrt(s)
        return dn > 0.0 and dn >= thr_t, thr_t
    rhs = max(mu * e2, thr_t)
    return s > 0.0 and s >= rhs, math.sqrt(rhs)


@njit(cache=True, error_model="numpy", inline="always")
def evaluate(kind, k, t, xhat, last, ids, x_own, n_robots, params, fired, delta_norm, threshold):
    """Evaluate each agent's condition at step k, time t [s].

    Parameters
    ----------
    kind : trigger code (``KIND_CODES``).
    xhat, last : (M, N, n) current estimates and last broadcasts [m].
    ids : (M,) 0-based robots; x_own : (M, n) measured own positions [m].
    n_robots : N. params : packed vector (:func:`parameters`).
    fired : (M,) bool, written. delta_norm : (M,) ``||δ_i||`` [m], written.
    threshold : (M,) written, in the units of ``||δ_i||`` [m] (for the Lyapunov
        condition the square root of its right-hand side); 0 for always/periodic.
    """
    n_agents, nr, dims = xhat.shape
    thr_t = time_threshold(kind, params[P_SIGMA], params[P_DELTA_BAR], params[P_LAMBDA_M], params[P_EPSILON],
                           params[P_OMEGA0], params[P_OMEGA_RATE], t, n_robots)
    for m in range(n_agents):
        s = 0.0
        for j in range(nr):
            for d in range(dims):
                diff = last[m, j, d] - xhat[m, j, d]
                s += diff * diff
        delta_norm[m] = math.sqrt(s)
        e2 = 0.0
        if kind == LYAPUNOV:
            i = ids[m]
            for d in range(dims):
                e = x_own[m, d] - xhat[m, i, d]
                e2 += e * e
        fired[m], threshold[m] = decide(kind, k, s, e2, thr_t, params[P_PERIOD], params[P_MU])
