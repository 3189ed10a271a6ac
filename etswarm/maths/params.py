"""Layouts of the parameter vectors the kernels take, shared with the scenario's resolution (no numba here)."""

#: The detection parameter vector (:attr:`etswarm.scenario.faultspec.Detection.params`, :mod:`etswarm.maths.detection`).
P_INITIAL, P_DECAY, P_FLOOR, P_PERSISTENCE, P_ACCOMMODATE, P_RATE = range(6)
N_DETECTION = 6
