"""Event-triggering conditions (thesis §2.2.8-§2.2.9, docs/how-it-is-computed.md): one interface for every trigger, built in or not.

| kind               | agent i broadcasts at t_k when                                  |
|--------------------|-----------------------------------------------------------------|
| always             | every step                                                      |
| periodic           | k = 0, period, 2 period, ...                                    |
| estimation_error   | ||δ_i|| >= σ δ̄ / N² e^{(λ_M + ε) t_k}                  (2.69)   |
| lyapunov           | ||δ_i||² >= max(μ ||x_i - ^i x̂_i||², ω0 e^{-λ_ω t_k})  (2.86)   |

with ``δ_i = ^i x̂_last_broadcast - ^i x̂(t_k)``. The two event conditions
never fire with ``δ_i = 0``.

**The interface.** A trigger is a numba-compiled function of :data:`SIGNATURE`::

    fire, level = trigger(k, t, xhat, last, x_own, i, params, state)

given the step ``k`` and its time ``t`` [s], the agent's estimate ``xhat``
(N, n) [m] and its last broadcast ``last`` (N, n) [m], its measured own
position ``x_own`` (n,) [m], its own robot ``i`` (0-based), the trigger's
parameters ``params`` (P,) and a small state of its own ``state`` (S,), which
it may overwrite with its next state. It returns whether the agent
broadcasts, and the threshold it compared with, in the units of ``‖δ‖`` [m]
(for the records, and the static level ``g = level − ‖δ‖`` of the dynamic
variant; 0 where there is none). The engines call it through a function
pointer (:class:`Compiled`), so a kernel is compiled once for every trigger
and a trigger once for every kernel. The built-in kinds below are such
functions; a user's is a :class:`Plugin` (made with :func:`plugin`), named
in a scenario as ``trigger.kind = "module:name"``
(:mod:`etswarm.scenario.plugins` finds it, :mod:`etswarm.engine.triggers`
hands it to the engines).

**Two variants of every trigger**, in :func:`evaluate`:

- *periodic event-triggered* (Heemels, Donkers and Teel, IEEE TAC 2013): the
  condition is checked only at the steps that are multiples of
  ``check_every`` = h (``trigger.check_every``); between checks nothing fires;
- *dynamic* (Girard, IEEE TAC 2015): with the static condition written as
  ``g = level − ‖δ_i‖ ≥ 0``, the agent keeps ``η_i`` with ``η̇ = −β η + g`` and
  fires when ``η_i + θ g < 0``. Discretized exactly for ``g`` held between two
  checks (zero-order hold over ``T = h dt``): ``η⁺ = e^{−βT} η + (1 − e^{−βT})/β g⁺``
  (``η + T g⁺`` for β = 0), ``g⁺`` the level after the check's decision (a
  broadcast resets δ, so ``g⁺ = level`` then). With ``θ ≥ (e^{βT} − 1)/β``,
  ``η`` never goes below 0, so it fires only where the static trigger would;
  θ → ∞ gives back the static one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, types

from etswarm.maths import pointers
from etswarm.maths.sums import sq_dist

ALWAYS, PERIODIC, ESTIMATION_ERROR, LYAPUNOV = 0, 1, 2, 3
KIND_CODES = {"always": ALWAYS, "periodic": PERIODIC, "estimation_error": ESTIMATION_ERROR, "lyapunov": LYAPUNOV}

# Layout of the built-in kinds' parameter vector (and of the sweeps' kernel, :mod:`etswarm.engine.points`).
P_SIGMA, P_DELTA_BAR, P_EPSILON, P_LAMBDA_M, P_PERIOD, P_MU, P_OMEGA0, P_OMEGA_RATE, P_N_ROBOTS = range(9)
N_PARAMS = 9

#: The type of every trigger: ``(k, t, xhat, last, x_own, i, params, state) -> (fire, level)``.
SIGNATURE = types.Tuple((types.boolean, types.float64))(
    types.int64, types.float64, types.float64[:, ::1], types.float64[:, ::1], types.float64[::1], types.int64,
    types.float64[::1], types.float64[::1])


def parameters(trigger, *, lambda_m: float, mu: float | None, n_robots: int = 0) -> np.ndarray:
    """Pack a validated trigger table plus design quantities into the built-in kinds' vector."""
    p = np.zeros(N_PARAMS)
    p[P_SIGMA] = trigger.sigma
    p[P_DELTA_BAR] = trigger.delta_bar
    p[P_EPSILON] = trigger.epsilon
    p[P_LAMBDA_M] = lambda_m
    p[P_PERIOD] = trigger.period
    p[P_MU] = 0.0 if mu is None else mu
    p[P_OMEGA0] = trigger.omega0
    p[P_OMEGA_RATE] = trigger.omega_rate
    p[P_N_ROBOTS] = n_robots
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
def delta_sq(xhat, last):
    """``‖δ‖² = ‖last − xhat‖²`` of one agent [m²], both (N, n) C-contiguous, summed in lanes
    (:func:`etswarm.maths.sums.sq_dist`)."""
    return sq_dist(last, xhat)


@njit(cache=True, error_model="numpy", inline="always")
def own_error_sq(xhat, x_own, i):
    """``‖x_i − ^i x̂_i‖²``: the agent's error on its own position, which it can measure (2.84) [m²]."""
    e2 = 0.0
    for d in range(x_own.shape[0]):
        e = x_own[d] - xhat[i, d]
        e2 += e * e
    return e2


# ----------------------------------------------------------------------------- the built-in kinds


@njit(cache=True, error_model="numpy")
def always(k, t, xhat, last, x_own, i, params, state):
    """Every step: the continuous-communication baseline."""
    return True, 0.0


@njit(cache=True, error_model="numpy")
def periodic(k, t, xhat, last, x_own, i, params, state):
    """At k = 0, period, 2 period, ... (time-triggered baseline)."""
    return decide(PERIODIC, k, 0.0, 0.0, 0.0, params[P_PERIOD], 0.0)


@njit(cache=True, error_model="numpy")
def estimation_error(k, t, xhat, last, x_own, i, params, state):
    """``‖δ_i‖ ≥ σ δ̄ / N² e^{(λ_M + ε) t_k}`` (2.69)."""
    thr_t = time_threshold(ESTIMATION_ERROR, params[P_SIGMA], params[P_DELTA_BAR], params[P_LAMBDA_M],
                           params[P_EPSILON], 0.0, 0.0, t, params[P_N_ROBOTS])
    return decide(ESTIMATION_ERROR, k, delta_sq(xhat, last), 0.0, thr_t, 1.0, 0.0)


@njit(cache=True, error_model="numpy")
def lyapunov(k, t, xhat, last, x_own, i, params, state):
    """``‖δ_i‖² ≥ max(μ ‖x_i − ^i x̂_i‖², ω0 e^{−λ_ω t_k})`` (2.86), (2.87)."""
    thr_t = time_threshold(LYAPUNOV, 0.0, 0.0, 0.0, 0.0, params[P_OMEGA0], params[P_OMEGA_RATE], t, 1.0)
    return decide(LYAPUNOV, k, delta_sq(xhat, last), own_error_sq(xhat, x_own, i), thr_t, 1.0, params[P_MU])


BUILTIN = {"always": always, "periodic": periodic, "estimation_error": estimation_error, "lyapunov": lyapunov}


class Compiled(pointers.FunctionPointer):
    """A trigger compiled for :data:`SIGNATURE`, handed to a kernel as a function pointer: the kernel's
    compiled code does not depend on which trigger it calls (one cached kernel for them all)."""

    SIGNATURE = SIGNATURE
    RETURNS = "(fire: bool, level: float)"


def builtin(kind: str) -> Compiled:
    """The built-in trigger ``kind`` as a :class:`Compiled` function pointer."""
    return Compiled(BUILTIN[kind], kind)


#: Parameters a plug-in may declare that the engine fills from the run (they are not scenario keys):
#: λ_M (2.64) [1/s], μ of (2.85) (0 if not computed), N, and the step dt [s].
DESIGN_PARAMS = ("lambda_m", "mu", "n_robots", "dt")


@dataclass(frozen=True)
class Plugin:
    """A user's trigger: a function of :data:`SIGNATURE` (numba-compiled, or plain Python that is compiled
    with ``numba.njit``), the names and defaults of its parameters (``params[0..P-1]`` in this order; the
    names of :data:`DESIGN_PARAMS` are filled from the run) and the length of its per-agent state (zeros at
    the start, and for a fresh agent of a crash fault). Made with :func:`plugin`."""

    function: object
    params: dict = field(default_factory=dict)
    state: int = 0
    name: str = ""

    def pack(self, given: dict, design: dict) -> np.ndarray:
        """The parameter vector: each declared name from ``given`` (the scenario's table), else its default;
        the design names from ``design``."""
        return np.array([design[p] if p in DESIGN_PARAMS else given.get(p, d) for p, d in self.params.items()],
                        dtype=np.float64)


def plugin(params: dict | None = None, state: int = 0):
    """Decorate a trigger function as a :class:`Plugin`: ``@plugin(params={"level": 0.05}, state=1)``."""

    def wrap(fn) -> Plugin:
        return Plugin(function=fn, params=dict(params or {}), state=int(state),
                      name=getattr(fn, "__name__", "trigger"))

    return wrap


def dynamic_coefficients(beta: float, theta: float, eta0: float, period_s: float) -> np.ndarray:
    """``(a, b, θ, η0)`` of the dynamic variant's exact step over ``period_s`` [s] = h dt:
    ``η⁺ = a η + b g⁺`` with ``a = e^{−β T}``, ``b = (1 − a)/β`` (``T`` for β = 0)."""
    a = math.exp(-beta * period_s)
    b = (1.0 - a) / beta if beta > 0 else period_s
    return np.array([a, b, theta, eta0])


def dynamic_theta_floor(beta: float, period_s: float) -> float:
    """The θ at and above which ``η`` never goes below 0: ``(e^{βT} − 1)/β`` (``T`` for β = 0)."""
    return math.expm1(beta * period_s) / beta if beta > 0 else period_s


@njit(cache=True, error_model="numpy")
def evaluate(trig, check_every, k, t, xhat, last, ids, x_own, params, state, fired, delta_norm, threshold, dyn):
    """Evaluate each agent's trigger at step k, time t [s].

    Parameters
    ----------
    trig : the trigger (:class:`Compiled`); check_every : its condition is checked only at steps that are
        multiples of this (1: every step; the periodic event-triggered variant otherwise).
    xhat, last : (M, N, n) current estimates and last broadcasts [m].
    ids : (M,) 0-based robots; x_own : (M, n) measured own positions [m].
    params : (P,) the trigger's parameters; state : (M, S) each agent's trigger state, updated.
    fired : (M,) bool, written. delta_norm : (M,) ``||δ_i||`` [m], written.
    threshold : (M,) written, the trigger's level in the units of ``||δ_i||`` [m].
    dyn : None (static), or the dynamic variant's ``(coefficients (4,), η (M,))``
        (:func:`dynamic_coefficients`), η updated.
    """
    checked = check_every <= 1 or k % check_every == 0
    for m in range(xhat.shape[0]):
        delta_norm[m] = math.sqrt(delta_sq(xhat[m], last[m]))
        if checked:
            fire, level = trig(k, t, xhat[m], last[m], x_own[m], ids[m], params, state[m])
            if dyn is not None:
                coef, eta = dyn
                g = level - delta_norm[m]
                fire = delta_norm[m] > 0.0 and eta[m] + coef[2] * g < 0.0
                g_after = level if fire else g  # a broadcast resets δ: what is held until the next check
                eta[m] = coef[0] * eta[m] + coef[1] * g_after
            fired[m], threshold[m] = fire, level
        else:
            fired[m], threshold[m] = False, 0.0
