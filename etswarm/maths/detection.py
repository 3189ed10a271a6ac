"""Decentralized fault detection and isolation from each agent's team estimate, and the accommodation of a bias.

Every agent i already holds what it needs (thesis §1, §1.3: the team estimate
"can be exploited to achieve other goals (e.g., fault detection)"; after
Arrichiello, Marino and Pierri, IEEE TCST 23(4), 2015). Its **residual** of
robot k at step t_k is the bracket of the observer (2.57) restricted to robot
k's block, with the values agent i holds (:func:`etswarm.maths.observer.bracket`):

    ⁱr_k = Σ_{j ∈ N_i} (ʲx̂_k,held − ⁱx̂_k) + [k = i] (x_i − ⁱx̂_i)     ∈ R^n

(``held``: the last broadcast of in-neighbour j that reached i; ``x_i`` the
measured own position). Without a fault it decays with the estimation error;
a constant actuator fault f on robot k makes the k-block of every agent's
residual settle near a value proportional to f (every estimate of robot k has
to move at u_k + f while (2.57) gives it only u_k, so k_o ⁱr_k ≈ f), while
the other blocks return to zero.

**Detection and isolation** (:func:`detect`): the threshold on ‖ⁱr_k‖ is
``floor + (initial − floor) e^{−decay t}`` [m] (constant: ``initial = floor``).
Block k of agent i is *flagged* once it has been above the threshold for
``persistence`` consecutive steps, and unflagged once it has been below for as
many. Agent i's alarm is the flagged robot whose norm is the largest multiple
of the threshold (several flagged blocks: the strongest is isolated), 0 when
none is flagged.

**Accommodation** (:func:`accommodate`, ``accommodate = true``): once agent i
has isolated *itself*, it integrates its bias estimate
``b̂_i ← b̂_i + dt γ k_o ⁱr_i`` (γ the accommodation rate [1/s]) and applies
``u_i − b̂_i``; with a bias b the residual is ≈ (b − b̂_i)/k_o, so b̂_i → b at
rate γ and the robot moves as commanded again.

The same functions run in the batch engine (M agents at once) and in each
agent process (M = 1); the plant only records what agents report.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from etswarm.maths.params import P_ACCOMMODATE, P_DECAY, P_FLOOR, P_INITIAL, P_PERSISTENCE, P_RATE


@njit(cache=True, error_model="numpy", inline="always")
def threshold(t, params):
    """The threshold on ‖ⁱr_k‖ at time t [s]: ``floor + (initial − floor) e^{−decay t}`` [m]."""
    return params[P_FLOOR] + (params[P_INITIAL] - params[P_FLOOR]) * math.exp(-params[P_DECAY] * t)


@njit(cache=True, error_model="numpy")
def detect(t, norms, skip, params, above, below, flagged, alarm):
    """One step of every agent's detector at time t [s].

    Parameters
    ----------
    norms : (M, N) ‖ⁱr_k‖ of this step [m] (:func:`etswarm.maths.observer.residuals`).
    skip : (M,) bool, agents that are gone (their alarm is 0, their state kept).
    params : :attr:`Detection.params`.
    above, below : (M, N) int64, consecutive steps above and below the threshold so far, updated.
    flagged : (M, N) bool, updated.
    alarm : (M,) int64, written: the isolated robot (1..N), 0 for none.
    """
    thr = threshold(t, params)
    persist = int(params[P_PERSISTENCE])
    n_agents, n_robots = norms.shape
    for m in range(n_agents):
        alarm[m] = 0
        if skip[m]:
            continue
        best = 0.0
        for j in range(n_robots):
            if norms[m, j] > thr:
                above[m, j] += 1
                below[m, j] = 0
            else:
                below[m, j] += 1
                above[m, j] = 0
            if above[m, j] >= persist:
                flagged[m, j] = True
            elif below[m, j] >= persist:
                flagged[m, j] = False
            if flagged[m, j] and norms[m, j] / thr > best:
                best = norms[m, j] / thr
                alarm[m] = j + 1


@njit(cache=True, error_model="numpy")
def accommodate(dt, ko, ids, r, alarm, skip, params, latched, bhat, u):
    """With accommodation on: an agent that isolates its own robot starts (and keeps) integrating its bias
    estimate ``bhat`` (M, n) [m/s] from its own residual block ``r[m, ids[m]]``, then its applied input ``u``
    (M, n) [m/s] is reduced by it, in place. ``latched`` (M,) bool: whether it has isolated itself."""
    if params[P_ACCOMMODATE] == 0.0:
        return
    gain = dt * params[P_RATE] * ko
    for m in range(ids.shape[0]):
        if skip[m]:
            continue
        i = ids[m]
        if alarm[m] == i + 1:
            latched[m] = True
        if latched[m]:
            for d in range(u.shape[1]):
                bhat[m, d] += gain * r[m, i, d]
                u[m, d] -= bhat[m, d]


class State:
    """The detector's state of M agents: counters, flags, alarms, the accommodation's bias estimates."""

    def __init__(self, n_agents: int, n_robots: int, dims: int):
        self.r = np.zeros((n_agents, n_robots, dims))
        self.norms = np.full((n_agents, n_robots), np.nan)
        self.above = np.zeros((n_agents, n_robots), dtype=np.int64)
        self.below = np.zeros((n_agents, n_robots), dtype=np.int64)
        self.flagged = np.zeros((n_agents, n_robots), dtype=np.bool_)
        self.alarm = np.zeros(n_agents, dtype=np.int64)
        self.latched = np.zeros(n_agents, dtype=np.bool_)
        self.bhat = np.zeros((n_agents, dims))

    def arrays(self) -> tuple:
        """The kernels' state arguments, in the engines' order."""
        return self.r, self.norms, self.above, self.below, self.flagged, self.alarm, self.latched, self.bhat


@njit(cache=True, error_model="numpy")
def reset(m, above, below, flagged, alarm, latched, bhat):
    """Agent m starts afresh (a new process after a crash)."""
    for j in range(above.shape[1]):  # (written out: numba's array assignment compiles slowly)
        above[m, j] = 0
        below[m, j] = 0
        flagged[m, j] = False
    alarm[m] = 0
    latched[m] = False
    for d in range(bhat.shape[1]):
        bhat[m, d] = 0.0


# ----------------------------------------------------------------------------- what a run's record says


def summary(alarm: np.ndarray, dt: float, faults, n_steps: int) -> dict:
    """``summary.json``'s ``detection`` from the alarm record ``alarm`` (K+1, N) (0 = none) and the run's
    actuator faults (:class:`etswarm.scenario.faultspec.Faults`).

    Per agent: the first alarm (step, time, the robot isolated then), the alarm at the end, and its false
    alarms: alarms raised (none -> some robot) before the first actuator fault starts, or isolating a robot
    with no fault acting. Per fault: each agent's detection delay, from the fault's start to the first step
    its alarm names the faulty robot [s] (None: never, within the run).
    """
    alarm = np.asarray(alarm)
    rows = alarm.shape[0]
    n = alarm.shape[1] if alarm.ndim == 2 else 0
    faulty = np.zeros((rows, n + 1), dtype=bool)  # [k, robot]: a fault acts on that robot (1-based) at step k
    for f in range(len(faults.robot)):
        faulty[faults.start[f]:min(faults.end[f], rows), faults.robot[f] + 1] = True
    first = faults.first_start()
    agents = {}
    total_false = 0
    for m in range(n):
        a = alarm[:, m]
        raised = np.flatnonzero((a != 0) & np.concatenate([[True], a[:-1] == 0]))
        false = [int(k) for k in raised if first is None or k < first or not faulty[k, a[k]]]
        hits = np.flatnonzero(a)
        k0 = int(hits[0]) if hits.size else None
        agents[str(m + 1)] = {"first_alarm_step": k0, "first_alarm_t": None if k0 is None else k0 * dt,
                              "isolated": None if k0 is None else int(a[k0]), "final_alarm": int(a[-1]) if rows else 0,
                              "false_alarms": len(false),
                              "false_alarm_steps": false[:20]}
        total_false += len(false)
    per_fault, delays = [], []
    for f in range(len(faults.robot)):
        k0, robot = int(faults.start[f]), int(faults.robot[f]) + 1
        d = {}
        for m in range(n):
            hit = np.flatnonzero(alarm[k0:, m] == robot) if k0 < rows else np.zeros(0, int)
            d[str(m + 1)] = float(hit[0] * dt) if hit.size else None
        per_fault.append({**(faults.described[f] if f < len(faults.described) else {"robot": robot}),
                          "delay_s": d, "detected_by": sum(v is not None for v in d.values())})
        delays.append(d)
    out = {"agents": agents, "faults": per_fault, "false_alarms": total_false}
    if delays:  # the first fault's slowest agent: when the whole team knows
        vals = list(delays[0].values())
        out["detection_delay_s"] = None if any(v is None for v in vals) else max(vals)
    else:
        out["detection_delay_s"] = None
    return out
