"""Distributed observer (thesis §2.2.4 and §2.2.8, (2.28), (2.57)), for a batch of agents.

    ^i x̂' = k_o ( Σ_{j ∈ N_i} (^j x̂_held - ^i x̂) + Π_i (x - ^i x̂) ) + ^i û

with the consensus term summed as differences (SPEC §2; listing 3.2), the
held values being the last broadcasts of each in-neighbour that reached i,
and ``Π_i x`` agent i's own measured position only.
"""

from __future__ import annotations

from numba import njit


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
        i = ids[m]
        e0 = in_ptr[m]
        e1 = in_ptr[m + 1]
        for j in range(n_robots):
            for d in range(dims):
                xh = xhat[m, j, d]
                c = 0.0
                for e in range(e0, e1):
                    c += held[e, j, d] - xh
                if j == i:
                    c += x_own[m, d] - xh
                out[m, j, d] = ko * c + uhat[m, j, d]
