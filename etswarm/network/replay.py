"""The fate of every message on every link, replayed from who broadcast when: the viewer's network view.

The link model is deterministic given the run's seed and the broadcasts
(:mod:`etswarm.network.links`: a broadcast's draws are indexed by the
sender's broadcast count), so replaying it on a run's ``fired`` record with
the same kernels (:func:`~etswarm.network.links.send`,
:func:`~etswarm.network.links.deliver`, the crash handling of SPEC §7 in the
batch engine's order) gives each message's fate on each link: the same
counts as the run's accounting in the batch and lockstep engines. (In the
realtime mode the plant's record holds at most one broadcast per robot and
step, and delivery follows the wall clock at the receivers: there the replay
is the model's view of what was broadcast.)
"""

from __future__ import annotations

import numpy as np
from numba import njit

from etswarm.maths import graph as graphs
from etswarm.network import links as netlinks
from etswarm.network.accounting import CUT, DELIVERED, DROPPED, LOST, N_COUNTERS, STALE

#: Columns of an event row: the link (index into ``graph.links``), the message's stamp (-1: not known, a stale
#: message), its fate (a counter column: DELIVERED, LOST, CUT, STALE, DROPPED) and the step it happened at.
LINK, STAMP, FATE, STEP = range(4)
FATES = {DELIVERED: "delivered", LOST: "lost", CUT: "cut", STALE: "stale", DROPPED: "dropped"}


@njit(cache=True, error_model="numpy")
def _replay(k0, fired, counts, net_on, in_ptr, out_ptr, out_links, link_src, initial, value, delay, jitter, loss,
            burst, has_burst, ge_bad, blocked, uni, link_dst, down, restart, held, held_stamp, pend_val, pend_stamp,
            pend_usable, counters, delay_sum, delay_max, before, events):
    """Steps ``k0 .. k0 + len(fired) - 1`` of the link model from the ``fired`` rows; writes event rows into
    ``events`` and returns how many (-1 if it is too small)."""
    n = 0
    n_robots = fired.shape[1]
    n_links = counters.shape[0]
    cap = events.shape[0]
    for r in range(fired.shape[0]):
        k = k0 + r
        if net_on:
            for i in range(n_robots):
                if down[i, k] and (k == 0 or not down[i, k - 1]):  # a crash: what was in flight to i is gone
                    for e in range(in_ptr[i], in_ptr[i + 1]):
                        before[e] = counters[e, DROPPED]
                    netlinks.drop_in_flight(in_ptr[i], in_ptr[i + 1], pend_stamp, counters)
                    for e in range(in_ptr[i], in_ptr[i + 1]):
                        for _ in range(counters[e, DROPPED] - before[e]):
                            if n == cap:
                                return -1
                            events[n, 0], events[n, 1], events[n, 2], events[n, 3] = e, -1, DROPPED, k
                            n += 1
                if restart[i, k]:
                    netlinks.reset_links(in_ptr[i], in_ptr[i + 1], link_src, initial, held, held_stamp, ge_bad)
        for i in range(n_robots):
            if fired[r, i] and not (net_on and down[i, k]):
                b = counts[i]
                counts[i] += 1
                for q in range(out_ptr[i], out_ptr[i + 1]):
                    e = out_links[q]
                    c0, l0, d0, s0 = counters[e, CUT], counters[e, LOST], counters[e, DROPPED], counters[e, DELIVERED]
                    netlinks.send(e, k, b, value, net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked,
                                  uni, link_dst, down, restart, held, held_stamp, pend_val, pend_stamp, pend_usable,
                                  counters, delay_sum, delay_max)
                    fate = -1
                    if counters[e, CUT] > c0:
                        fate = CUT
                    elif counters[e, LOST] > l0:
                        fate = LOST
                    elif counters[e, DROPPED] > d0:
                        fate = DROPPED
                    elif counters[e, DELIVERED] > s0:  # a perfect network: held at once
                        fate = DELIVERED
                    if fate >= 0:
                        if n == cap:
                            return -1
                        events[n, 0], events[n, 1], events[n, 2], events[n, 3] = e, k, fate, k
                        n += 1
        if net_on:
            for e in range(n_links):
                before[e] = counters[e, STALE]
            dl0 = counters[:, DELIVERED].copy()
            netlinks.deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
            for e in range(n_links):
                if counters[e, DELIVERED] > dl0[e]:
                    if n == cap:
                        return -1
                    events[n, 0], events[n, 1], events[n, 2], events[n, 3] = e, held_stamp[e], DELIVERED, k
                    n += 1
                for _ in range(counters[e, STALE] - before[e]):
                    if n == cap:
                        return -1
                    events[n, 0], events[n, 1], events[n, 2], events[n, 3] = e, -1, STALE, k
                    n += 1
    return n


class Replay:
    """The link model of a run replayed step by step from its broadcasts (:data:`FATES` of every message)."""

    def __init__(self, scn):
        self.scn = scn
        self.links = graphs.links(scn.adjacency)
        self.topo = graphs.topology(scn.adjacency)
        n, dims = scn.n_robots, scn.dims
        net = scn.network
        self.net_on = bool(net is not None and net.active)
        self.state = netlinks.link_state(net, scn.steps, n, dims, self.links)
        e = len(self.links)
        self.held = np.zeros((e, n, dims))
        self.held_stamp = np.full(e, -1, dtype=np.int64)
        self.counts = np.zeros(n, dtype=np.int64)
        self.value = np.zeros((n, dims))  # (the values do not matter here, only the fates)
        self.initial = np.zeros((n, n, dims))
        self.before = np.zeros(e, dtype=np.int64)
        self.k = 0  # the next step to replay

    @property
    def counters(self) -> np.ndarray:
        """(E, N_COUNTERS) the messages so far per link, the accounting's columns."""
        return self.state.counters

    def advance(self, fired) -> np.ndarray:
        """Replay the next ``len(fired)`` steps (rows of who broadcast); their events, (n, 4) int64 rows of
        :data:`LINK`, :data:`STAMP`, :data:`FATE`, :data:`STEP`."""
        fired = np.ascontiguousarray(fired, dtype=np.bool_)
        if fired.ndim != 2 or fired.shape[1] != self.scn.n_robots or self.k + len(fired) > self.scn.steps + 1:
            raise ValueError(f"fired rows {fired.shape} do not continue this run at step {self.k}")
        ls, topo = self.state, self.topo
        slots = ls.pend_stamp.shape[1]
        events = np.empty((max(1, len(fired) * len(self.links) * (2 + slots)), 4), dtype=np.int64)
        got = _replay(self.k, fired, self.counts, self.net_on, topo.in_ptr, topo.out_ptr, topo.out_links,
                      topo.link_src, self.initial, self.value, ls.delay, ls.jitter, ls.loss, ls.burst, ls.has_burst,
                      ls.ge_bad, ls.blocked, ls.uni, ls.link_dst, ls.down, ls.restart, self.held, self.held_stamp,
                      ls.pend_val, ls.pend_stamp, ls.pend_usable, ls.counters, ls.delay_sum, ls.delay_max,
                      self.before, events)
        if got < 0:  # pragma: no cover - the buffer is sized for every event a step can have
            raise RuntimeError("replay event buffer too small")
        self.k += len(fired)
        return events[:got]

    def in_flight(self) -> np.ndarray:
        """(E,) messages in flight now."""
        return netlinks.in_flight(self.state.pend_stamp)


__all__ = ["Replay", "FATES", "LINK", "STAMP", "FATE", "STEP", "N_COUNTERS"]
