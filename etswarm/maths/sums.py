"""Long sums over a team in a fixed order of four lanes: the kernels' reductions (docs/how-it-is-computed.md).

A plain ``s += v`` over N n terms is one chain of dependent additions, each waiting for the last (the
compiler may not reorder floating-point sums), which made a few sums over a team a large part of a big
team's step. Here term q goes to lane ``q mod 4`` in increasing q, and the lanes are added as ``(s0 + s1) +
(s2 + s3)`` (:func:`combine`): four independent chains, and one order on every machine, which the sweeps'
kernel (:mod:`etswarm.engine.points`, points-last) follows term by term to give the same bits.
"""

from __future__ import annotations

from numba import njit

#: Number of lanes; term q of a sum goes to lane ``q % LANES``.
LANES = 4


@njit(cache=True, error_model="numpy", inline="always")
def combine(s0, s1, s2, s3):
    """The sum of the four lanes, in the one order every kernel uses."""
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, error_model="numpy")
def sq_dist(a, b):
    """``Σ_q (a_q − b_q)²`` of two C-contiguous arrays of one shape (a robot's (N, n) rows), term q of their
    flat (row-major) order in lane ``q % 4``. Called, not inlined: compiled once (inlined in each kernel that
    uses it, it cost each about 0.3 s more to compile, for the same speed)."""
    n = a.size
    fa = a.reshape(n)
    fb = b.reshape(n)
    n4 = n - n % 4
    s0 = s1 = s2 = s3 = 0.0
    for q in range(0, n4, 4):
        d0 = fa[q] - fb[q]
        d1 = fa[q + 1] - fb[q + 1]
        d2 = fa[q + 2] - fb[q + 2]
        d3 = fa[q + 3] - fb[q + 3]
        s0 += d0 * d0
        s1 += d1 * d1
        s2 += d2 * d2
        s3 += d3 * d3
    r = n - n4
    if r > 0:
        d0 = fa[n4] - fb[n4]
        s0 += d0 * d0
    if r > 1:
        d1 = fa[n4 + 1] - fb[n4 + 1]
        s1 += d1 * d1
    if r > 2:
        d2 = fa[n4 + 2] - fb[n4 + 2]
        s2 += d2 * d2
    return combine(s0, s1, s2, s3)


@njit(cache=True, error_model="numpy")
def sq_dist_points(a, b, lanes, out):
    """:func:`sq_dist` of P points at once, laid out points-last (the sweeps' kernel): ``a``, ``b`` (N, n, P),
    ``out`` (P,) written, each point's terms in :func:`sq_dist`'s order and lanes; ``lanes`` (4, P) scratch."""
    n_rows, n_cols, n_points = a.shape
    lanes[:] = 0.0
    for j in range(n_rows):
        for d in range(n_cols):
            lane = lanes[(j * n_cols + d) % LANES]
            for p in range(n_points):
                diff = a[j, d, p] - b[j, d, p]
                lane[p] += diff * diff
    for p in range(n_points):
        out[p] = combine(lanes[0, p], lanes[1, p], lanes[2, p], lanes[3, p])
