"""Communication graphs (thesis §2.2.1).

Robots are numbered 1..N in config files and messages; every array here is
0-based. ``A[i, j] = 1`` means robot j sends to robot i (2.11), so row i of
``A`` lists i's in-neighbours ``N_i``.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

logger = logging.getLogger(__name__)


def ring(n_robots: int) -> np.ndarray:
    """Directed ring: robot i receives from robot i-1, robot 1 from robot N.

    Returns the ``(N, N)`` adjacency matrix (2.11), 0-based.
    """
    a = np.zeros((n_robots, n_robots))
    for i in range(n_robots):
        a[i, (i - 1) % n_robots] = 1.0
    return a


def from_edges(n_robots: int, edges) -> np.ndarray:
    """Adjacency (2.11) from ``[sender, receiver]`` pairs numbered 1..N."""
    a = np.zeros((n_robots, n_robots))
    for sender, receiver in edges:
        a[receiver - 1, sender - 1] = 1.0
    return a


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """``L = D - A`` with ``D`` the in-degree matrix (2.12)-(2.13)."""
    a = np.asarray(adjacency, dtype=float)
    return np.diag(a.sum(axis=1)) - a


def in_neighbours(adjacency: np.ndarray, i: int) -> np.ndarray:
    """0-based in-neighbours ``N_i = {j : a_ij = 1}`` of 0-based robot i, ascending."""
    return np.flatnonzero(np.asarray(adjacency)[i] != 0)


def out_neighbours(adjacency: np.ndarray, j: int) -> np.ndarray:
    """0-based robots that receive from 0-based robot j, ascending."""
    return np.flatnonzero(np.asarray(adjacency)[:, j] != 0)


def links(adjacency: np.ndarray) -> np.ndarray:
    """All links as an ``(E, 2)`` int array of 0-based ``(sender, receiver)``.

    Ordered by receiver, then sender: the order in which the observer sums the
    consensus term, so the batch engine and an agent process add the same
    numbers in the same order.
    """
    a = np.asarray(adjacency)
    out = [(j, i) for i in range(a.shape[0]) for j in in_neighbours(a, i)]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def _reached_from(flow: list, src: int) -> set:
    seen, stack = {src}, [src]
    while stack:
        for nxt in flow[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def unreachable_pair(adjacency: np.ndarray) -> tuple[int, int] | None:
    """A 0-based pair ``(src, dst)`` such that no message path leads from src to dst.

    ``None`` when the graph is strongly connected. Messages flow from j to i
    where ``a_ij = 1``. Strong connectivity is checked as "robot 0 reaches
    everyone and everyone reaches robot 0"; only a failing graph is searched
    further for a named pair.
    """
    a = np.asarray(adjacency) != 0
    n = a.shape[0]
    forward = [np.flatnonzero(a[:, j]).tolist() for j in range(n)]  # j -> receivers
    backward = [np.flatnonzero(a[i]).tolist() for i in range(n)]  # i <- senders
    if len(_reached_from(forward, 0)) == n and len(_reached_from(backward, 0)) == n:
        return None
    for src in range(n):
        reached = _reached_from(forward, src)
        if len(reached) < n:
            return src, min(set(range(n)) - reached)
    return None  # pragma: no cover - unreachable: one of the two searches above failed


def is_strongly_connected(adjacency: np.ndarray) -> bool:
    """Whether every robot's information reaches every other robot."""
    return unreachable_pair(adjacency) is None


class Topology(NamedTuple):
    """The graph as the kernels index it: links ordered as :func:`links`, CSR pointers both ways (0-based)."""

    links: np.ndarray  # (E, 2) int64 (sender, receiver), by receiver then sender
    link_src: np.ndarray  # (E,) int64 sender of each link
    link_dst: np.ndarray  # (E,) int64 receiver of each link
    in_ptr: np.ndarray  # (N+1,) int64: robot i's in-links are rows in_ptr[i]:in_ptr[i+1]
    out_links: np.ndarray  # (E,) int64 link indices ordered by sender
    out_ptr: np.ndarray  # (N+1,) int64: robot j's out-links are out_links[out_ptr[j]:out_ptr[j+1]]


def topology(adjacency: np.ndarray) -> Topology:
    """The :class:`Topology` of an adjacency matrix (2.11)."""
    lk = links(adjacency)
    n_robots = np.asarray(adjacency).shape[0]
    in_ptr = np.searchsorted(lk[:, 1], np.arange(n_robots + 1)).astype(np.int64)
    order = np.argsort(lk[:, 0], kind="stable").astype(np.int64)
    out_ptr = np.searchsorted(lk[order, 0], np.arange(n_robots + 1)).astype(np.int64)
    return Topology(lk, np.ascontiguousarray(lk[:, 0]), np.ascontiguousarray(lk[:, 1]), in_ptr, order, out_ptr)


# ---------------------------------------------------------------- generators for teams of any size
def _undirected(a: np.ndarray) -> np.ndarray:
    a = np.maximum(a, a.T)
    np.fill_diagonal(a, 0.0)
    return a


def _distances(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    return np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1))


def random_geometric(points: np.ndarray, radius: float) -> np.ndarray:
    """Robots closer than ``radius`` [m] hear each other, both ways: a disc radio's graph over ``points`` (N, n)."""
    d = _distances(points)
    a = (d <= radius).astype(float)
    np.fill_diagonal(a, 0.0)
    return a


def knn(points: np.ndarray, k: int, *, mutual: bool = True) -> np.ndarray:
    """Each robot hears its ``k`` nearest robots of ``points`` (N, n) (ties: the lower number); ``mutual``: each
    of those hears it as well (the union, both ways), else only the directed links ``nearest -> robot``."""
    d = _distances(points)
    np.fill_diagonal(d, np.inf)
    near = np.argsort(d, axis=1, kind="stable")[:, :k]
    a = np.zeros_like(d)
    np.put_along_axis(a, near, 1.0, axis=1)  # row i: robot i hears its nearest
    return _undirected(a) if mutual else a


def lattice_shape(n_robots: int, dims: int) -> tuple[int, ...]:
    """The smallest near-square (2-D) or near-cubic (3-D) grid that holds ``n_robots``, its first side longest."""
    side = int(np.ceil(n_robots ** (1.0 / dims) - 1e-9))
    shape = [side] * dims
    for d in range(dims - 1, 0, -1):  # shrink the last sides while the grid still holds everyone
        while shape[d] > 1 and int(np.prod(shape)) // shape[d] * (shape[d] - 1) >= n_robots:
            shape[d] -= 1
    return tuple(shape)


def lattice_points(n_robots: int, dims: int) -> np.ndarray:
    """The grid cells of robots 1..N, row-major in :func:`lattice_shape` (N, dims), unit spacing, the first N."""
    shape = lattice_shape(n_robots, dims)
    return np.array(np.unravel_index(np.arange(n_robots), shape)).T.astype(float)


def lattice(n_robots: int, dims: int) -> np.ndarray:
    """Robots on a 2-D or 3-D grid (:func:`lattice_points`) hear their 4 or 6 grid neighbours, both ways."""
    return random_geometric(lattice_points(n_robots, dims), 1.0)


def erdos_renyi(n_robots: int, p: float, rng: np.random.Generator, *, directed: bool = True) -> np.ndarray:
    """Each ordered pair ``j -> i`` is a link with probability ``p`` (``directed``), else each pair both ways."""
    a = (rng.random((n_robots, n_robots)) < p).astype(float)
    if not directed:
        a = np.triu(a, 1)
        a = a + a.T
    np.fill_diagonal(a, 0.0)
    return a


def components(adjacency: np.ndarray) -> np.ndarray:
    """Each robot's strongly connected component, labels 0.. (0-based robots)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    _, labels = connected_components(csr_matrix(np.asarray(adjacency) != 0), directed=True, connection="strong")
    return labels


def repair(adjacency: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, int]:
    """Make a graph strongly connected by adding links: while robot 1's strongly connected component is not
    everyone, link it both ways to the nearest robot of ``points`` (N, n) outside it (ties: the lower numbers).
    Both ways joins the two components into one, so at most N - 1 pairs are added.

    Returns the repaired adjacency and the number of pairs added."""
    a = np.array(adjacency, dtype=float)
    d = _distances(points)
    added = 0
    while True:
        labels = components(a)
        inside = labels == labels[0]
        if inside.all():
            return a, added
        sub = d[np.ix_(inside, ~inside)]
        u, v = np.unravel_index(int(np.argmin(sub)), sub.shape)
        i, j = np.flatnonzero(inside)[u], np.flatnonzero(~inside)[v]
        a[i, j] = a[j, i] = 1.0
        added += 1
