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
