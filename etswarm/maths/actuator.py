"""Actuator faults: what a robot's actuators do to the input its agent commands, applied by the plant.

A ``[[faults]] kind = "actuator"`` on robot i from ``start`` to ``end`` [s]
(no end: to the end of the run) changes the input the robot applies at every
step k in ``[start, end)``, after the actuator noise:

============  ==============================================================
``bias``      ``u_applied = u + b`` [m/s]: a constant additive fault
``gain``      ``u_applied = g u``: loss of effectiveness (0 <= g)
``stuck``     ``u_applied = 0``: the robot stops moving
============  ==============================================================

The agent does not know: its observer, controller and detector see only what
it measures. Both engines and the plant apply :func:`apply` from the same
table, so their positions agree to the bit. (A lockstep agent predicts the
position the plant will integrate to evaluate its next trigger at once; that
prediction, which stands in for the next measurement, is the only place an
agent process calls :func:`apply`.)
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy", inline="always")
def apply(k, ids, u, robot, start, end, gain, bias):
    """The inputs the robots ``ids`` (M,) apply at step k: ``u`` (M, n) [m/s], in place, each fault acting on
    its robot from ``start`` to ``end`` (``gain u + bias``; stuck: gain 0, bias 0)."""
    for f in range(robot.shape[0]):
        if start[f] <= k < end[f]:
            for m in range(ids.shape[0]):
                if ids[m] == robot[f]:
                    for d in range(u.shape[1]):
                        u[m, d] = gain[f] * u[m, d] + bias[f, d]
