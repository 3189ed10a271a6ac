"""The fate of every message on every link, replayed from who broadcast when: the viewer's network view.

The link model is deterministic given the run's seed and the broadcasts
(:mod:`etswarm.network.links`: a broadcast's draws are indexed by the
sender's broadcast count), so replaying it on a run's ``fired`` record with
the same kernels (:func:`~etswarm.network.links.send`,
:func:`~etswarm.network.links.deliver`, the crash handling of docs/guide/faults.md in the
batch engine's order) gives each message's fate on each link: the same
counts as the run's accounting in the batch and lockstep engines. (In the
realtime mode the plant's record holds at most one broadcast per robot and
step, and delivery follows the wall clock at the receivers: there the replay
is the model's view of what was broadcast.)
"""

from __future__ import annotations

import numpy as np

from etswarm.maths import graph as graphs
from etswarm.network.accounting import CUT, DELIVERED, DROPPED, LOST, N_COUNTERS, SENT, STALE

#: Columns of an event row: the link (index into ``graph.links``), the message's stamp (-1: not known, a stale
#: message), its fate (a counter column: DELIVERED, LOST, CUT, STALE, DROPPED) and the step it happened at.
LINK, STAMP, FATE, STEP = range(4)
FATES = {DELIVERED: "delivered", LOST: "lost", CUT: "cut", STALE: "stale", DROPPED: "dropped"}


class Replay:
    """The link model of a run replayed step by step from its broadcasts (:data:`FATES` of every message)."""

    def __init__(self, scn):
        self.scn = scn
        self.links = graphs.links(scn.adjacency)
        self.topo = graphs.topology(scn.adjacency)
        n, dims = scn.n_robots, scn.dims
        net = scn.network
        self.net_on = bool(net is not None and net.active)
        e = len(self.links)
        self.counts = np.zeros(n, dtype=np.int64)
        self.k = 0  # the next step to replay
        if not self.net_on:  # a perfect network: every broadcast is held at once on each out-link (no kernel)
            self._counters = np.zeros((e, N_COUNTERS), dtype=np.int64)
            return
        from etswarm.network import links as netlinks  # (numba: only a run with a link model needs it)

        self.state = netlinks.link_state(net, scn.steps, n, dims, self.links)
        self._counters = self.state.counters
        self.held = np.zeros((e, n, dims))
        self.held_stamp = np.full(e, -1, dtype=np.int64)
        self.value = np.zeros((n, dims))  # (the values do not matter here, only the fates)
        self.initial = np.zeros((n, n, dims))
        self.before = np.zeros(e, dtype=np.int64)

    @property
    def counters(self) -> np.ndarray:
        """(E, N_COUNTERS) the messages so far per link, the accounting's columns."""
        return self._counters

    def advance(self, fired) -> np.ndarray:
        """Replay the next ``len(fired)`` steps (rows of who broadcast); their events, (n, 4) int64 rows of
        :data:`LINK`, :data:`STAMP`, :data:`FATE`, :data:`STEP`."""
        fired = np.ascontiguousarray(fired, dtype=np.bool_)
        if fired.ndim != 2 or fired.shape[1] != self.scn.n_robots or self.k + len(fired) > self.scn.steps + 1:
            raise ValueError(f"fired rows {fired.shape} do not continue this run at step {self.k}")
        if not self.net_on:
            return self._perfect(fired)
        from etswarm.network import links as netlinks

        ls, topo = self.state, self.topo
        slots = ls.pend_stamp.shape[1]
        events = np.empty((max(1, len(fired) * len(self.links) * (2 + slots)), 4), dtype=np.int64)
        got = netlinks.replay_steps(self.k, fired, self.counts, self.net_on, topo.in_ptr, topo.out_ptr,
                                    topo.out_links, topo.link_src, self.initial, self.value, ls.delay, ls.jitter,
                                    ls.loss, ls.burst, ls.has_burst, ls.ge_bad, ls.blocked, ls.uni, ls.link_dst,
                                    ls.down, ls.restart, self.held, self.held_stamp, ls.pend_val, ls.pend_stamp,
                                    ls.pend_usable, ls.counters, ls.delay_sum, ls.delay_max, self.before, events)
        if got < 0:  # pragma: no cover - the buffer is sized for every event a step can have
            raise RuntimeError("replay event buffer too small")
        self.k += len(fired)
        return events[:got]

    def _perfect(self, fired) -> np.ndarray:
        """A perfect network's events: each broadcast delivered on every out-link in its own step, in the order
        the kernel gives them (step, then sender, then its out-links)."""
        t = self.topo
        rows, senders = np.nonzero(fired)  # (by step, then by sender: the kernel's order)
        cnt = np.diff(t.out_ptr)[senders]
        first = np.repeat(t.out_ptr[senders], cnt)
        within = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        steps = np.repeat(rows, cnt) + self.k
        events = np.column_stack([t.out_links[first + within], steps, np.full(len(steps), DELIVERED),
                                  steps]).astype(np.int64)
        np.add.at(self._counters[:, SENT], events[:, LINK], 1)
        np.add.at(self._counters[:, DELIVERED], events[:, LINK], 1)
        self.counts += fired.sum(axis=0)
        self.k += len(fired)
        return events

    def in_flight(self) -> np.ndarray:
        """(E,) messages in flight now."""
        if not self.net_on:
            return np.zeros(len(self.links), dtype=np.int64)
        return (self.state.pend_stamp >= 0).sum(axis=1)


__all__ = ["Replay", "FATES", "LINK", "STAMP", "FATE", "STEP", "N_COUNTERS"]
