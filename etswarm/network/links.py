"""The per-link state and the compiled kernels of the link model (docs/guide/faults.md), and the crash policy.

:func:`send` puts one broadcast onto a link (cut, dropped, lost, or in flight
until usable); :func:`deliver` is sub-step 2 of docs/how-it-is-computed.md with a network model.
The batch engine runs them over every link, an agent process over its
in-links (applying the model on receipt), the realtime mode on the wall clock.
:func:`apply_crash_policy` is what a crashed robot does, in the batch engine
and in the plant alike.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from etswarm.network.accounting import CUT, DELIVERED, DROPPED, LOST, N_COUNTERS, SENT, STALE
from etswarm.network.schedule import Network


class LinkState(NamedTuple):
    """The link model's arrays, in the order the kernels take them (``*state``), for E links.

    A perfect network gets minimal arrays and ``on = False`` (the kernels' fast path).
    """

    on: bool  # a network model is active
    delay: np.ndarray  # (E,) int64 [steps]
    jitter: np.ndarray  # (E,) int64 [steps]
    loss: np.ndarray  # (E,) probability
    burst: np.ndarray  # (E, 3) enter_bad, leave_bad, loss_in_bad
    has_burst: np.ndarray  # (E,) bool
    ge_bad: np.ndarray  # (E,) bool, the Gilbert-Elliott state
    blocked: np.ndarray  # (E, K+1) bool: a broadcast stamped k on link e is cut
    down: np.ndarray  # (N, K+1) bool: the receiver's agent is gone at step k
    restart: np.ndarray  # (N, K+1) bool: the receiver's fresh agent starts at step k
    hold_last: np.ndarray  # (N,) bool: the crash policy "last"
    uni: np.ndarray  # (E, B, 3) the link's uniform draws per broadcast index (Network.uniforms)
    link_dst: np.ndarray  # (E,) int64: the receiver of each link (row of down/restart)
    pend_val: np.ndarray  # (E, S, N, n) messages in flight [m]
    pend_stamp: np.ndarray  # (E, S) int64: their stamps, -1 = free slot
    pend_usable: np.ndarray  # (E, S) int64: the step from which each is usable
    counters: np.ndarray  # (E, N_COUNTERS) int64
    delay_sum: np.ndarray  # (E,) steps summed over deliveries
    delay_max: np.ndarray  # (E,) int64
    u_last: np.ndarray  # (N, n) the input each robot applied last [m/s] (crash policy "last")

    def kernel_args(self) -> tuple | None:
        """What the batch engine's kernel takes of the link model (its ``net``), None for a perfect network."""
        if not self.on:
            return None
        return (self.delay, self.jitter, self.loss, self.burst, self.has_burst, self.ge_bad, self.blocked, self.down,
                self.restart, self.hold_last, self.uni, self.link_dst, self.pend_val, self.pend_stamp,
                self.pend_usable, self.delay_sum, self.delay_max)


def link_state(net: Network | None, n_steps: int, n_robots: int, dims: int, links: np.ndarray, *,
               rows: np.ndarray | None = None) -> LinkState:
    """Fresh link state for the ``links`` (E, 2) of a run of ``n_steps`` under ``net``.

    ``rows``: only these links (indices into ``links``), as an agent process holds its in-links. Its
    messages always take the in-flight path (one may arrive before it is usable), and the receiver counts
    as up at every step: a message sent to a crashed agent never reaches its process, so the plant counts
    it (:func:`sent_to_nobody`).
    """
    local = rows is not None
    on = net is not None and net.active
    rows = np.arange(len(links)) if rows is None else np.asarray(rows, dtype=np.int64)
    n_links, n_samples = len(rows), n_steps + 1
    if on:
        arrays = [net.delay[rows].astype(np.int64), net.jitter[rows].astype(np.int64), net.loss[rows].astype(float),
                  net.burst[rows].astype(float), net.has_burst[rows].astype(np.bool_),
                  np.zeros(n_links, dtype=np.bool_), np.ascontiguousarray(net.blocked[rows]),
                  np.ascontiguousarray(net.down), np.ascontiguousarray(net.restart),
                  net.hold_last.astype(np.bool_), np.ascontiguousarray(net.uniforms(n_samples)[rows]),
                  np.ascontiguousarray(links[rows, 1]).astype(np.int64)]
        slots = net.max_delay + 2
    elif local:  # a perfect network, on the in-flight path
        arrays = [np.zeros(n_links, dtype=np.int64), np.zeros(n_links, dtype=np.int64), np.zeros(n_links),
                  np.zeros((n_links, 3)), np.zeros(n_links, dtype=np.bool_), np.zeros(n_links, dtype=np.bool_),
                  np.zeros((n_links, n_samples), dtype=np.bool_), None, None, np.zeros(n_robots, dtype=np.bool_),
                  np.zeros((n_links, n_samples, 3)), None]
        slots = 2
    else:  # a perfect network: minimal arrays, the kernels' fast path
        arrays = [np.zeros(n_links, dtype=np.int64), np.zeros(n_links, dtype=np.int64), np.zeros(n_links),
                  np.zeros((n_links, 3)), np.zeros(n_links, dtype=np.bool_), np.zeros(n_links, dtype=np.bool_),
                  np.zeros((n_links, 1), dtype=np.bool_), np.zeros((n_robots, 1), dtype=np.bool_),
                  np.zeros((n_robots, 1), dtype=np.bool_), np.zeros(n_robots, dtype=np.bool_),
                  np.zeros((n_links, 0, 3)), np.ascontiguousarray(links[rows, 1]).astype(np.int64)]
        slots = 1
    if local:  # the receiver is up at every step (see above)
        up = np.zeros((1, n_samples), dtype=np.bool_)
        arrays[7], arrays[8], arrays[11] = up, up, np.zeros(n_links, dtype=np.int64)
    return LinkState(on or local, *arrays, np.zeros((n_links, slots, n_robots, dims)),
                     np.full((n_links, slots), -1, dtype=np.int64), np.zeros((n_links, slots), dtype=np.int64),
                     np.zeros((n_links, N_COUNTERS), dtype=np.int64), np.zeros(n_links),
                     np.zeros(n_links, dtype=np.int64), np.zeros((n_robots, dims)))


@njit(cache=True, error_model="numpy", inline="always")
def mark(e, k, held_stamp, counters) -> bool:
    """A broadcast stamped ``k`` on link ``e`` of a perfect network, counted sent and delivered at once; False
    (nothing counted) for an index that is not a link."""
    if not 0 <= e < counters.shape[0]:
        return False  # (numba does not check bounds: an index from a message is checked before use, and here again)
    counters[e, SENT] += 1
    counters[e, DELIVERED] += 1
    held_stamp[e] = k
    return True


@njit(cache=True, error_model="numpy", inline="always")
def hold(e, k, value, held, held_stamp, counters):
    """A broadcast stamped ``k`` on link ``e`` of a perfect network: sent, delivered and held by the receiver
    at once (usable in this same step). ``value`` (N, n) is the sender's estimate [m]."""
    if not mark(e, k, held_stamp, counters):
        return
    for j in range(value.shape[0]):
        for d in range(value.shape[1]):
            held[e, j, d] = value[j, d]


@njit(cache=True, error_model="numpy")
def send(e, k, b, value, net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked, uni, link_dst, down,
         restart, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max):
    """One broadcast (index ``b`` of its sender) stamped ``k`` onto link ``e``, through the link model.

    ``value`` (N, n) is the sender's estimate [m]. Without a network model
    (``net_on`` False) it is held by the receiver at once (usable in this same
    step); otherwise it is cut, dropped (the receiver's agent is gone), lost,
    or put in flight until ``k + delay + jitter``, where :func:`deliver` takes
    it. ``held``/``held_stamp`` are the receiver's held values; the other
    arguments are the fields of :class:`LinkState`.
    """
    n_robots, dims = value.shape
    if not 0 <= e < counters.shape[0]:
        return  # (numba does not check bounds: an index from a message is checked before use, and here again)
    if not net_on:
        hold(e, k, value, held, held_stamp, counters)
        return
    counters[e, SENT] += 1
    if not (0 <= k < blocked.shape[1] and 0 <= b < uni.shape[1]):
        counters[e, SENT] -= 1  # a stamp or index outside the run: not a message of this run
        return
    if blocked[e, k]:
        counters[e, CUT] += 1
        return
    if down[link_dst[e], k] or restart[link_dst[e], k]:
        # nobody is listening: the receiver's agent is gone, or its fresh process has not joined yet
        counters[e, DROPPED] += 1
        return
    p = loss[e]
    if has_burst[e]:  # Gilbert-Elliott: the state moves first, then the loss draw
        if ge_bad[e]:
            if uni[e, b, 2] < burst[e, 1]:
                ge_bad[e] = False
        elif uni[e, b, 2] < burst[e, 0]:
            ge_bad[e] = True
        if ge_bad[e]:
            p = burst[e, 2]
    if uni[e, b, 0] < p:
        counters[e, LOST] += 1
        return
    jit = int(uni[e, b, 1] * (jitter[e] + 1))
    if jit > jitter[e]:
        jit = jitter[e]
    usable = k + delay[e] + jit
    free, oldest = -1, -1
    for q in range(pend_stamp.shape[1]):
        if pend_stamp[e, q] < 0:
            free = q
            break
        if oldest < 0 or pend_stamp[e, q] < pend_stamp[e, oldest]:
            oldest = q
    if free < 0:
        # every slot holds a message: only a realtime receiver that fell behind gets here (the batch and
        # lockstep engines never hold more than delay + 1). The oldest stamp is the one a newer one supersedes.
        counters[e, STALE] += 1
        if pend_stamp[e, oldest] > k:
            return  # this message is the oldest: it is the stale one
        free = oldest
    pend_stamp[e, free] = k
    pend_usable[e, free] = usable
    for j in range(n_robots):
        for d in range(dims):
            pend_val[e, free, j, d] = value[j, d]


@njit(cache=True, error_model="numpy")
def deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max):
    """Sub-step 2 with a network model: of the messages usable at step k on a link, the newest stamp is held
    (if newer than what is held); the others are stale.

    "Usable at k" is ``usable <= k``: in the batch and lockstep engines a message is always pending by its
    usable step, so this is ``== k`` there; in the realtime mode one may arrive after it, and is used at once."""
    n_links, n_slots = pend_stamp.shape
    n_robots, dims = held.shape[1], held.shape[2]
    for e in range(n_links):
        best = -1
        for q in range(n_slots):
            if pend_stamp[e, q] >= 0 and pend_usable[e, q] <= k:
                if best < 0 or pend_stamp[e, q] > pend_stamp[e, best]:
                    if best >= 0:
                        counters[e, STALE] += 1
                        pend_stamp[e, best] = -1
                    best = q
                else:
                    counters[e, STALE] += 1
                    pend_stamp[e, q] = -1
        if best >= 0:
            s = pend_stamp[e, best]
            if s > held_stamp[e]:
                held_stamp[e] = s
                for j in range(n_robots):
                    for d in range(dims):
                        held[e, j, d] = pend_val[e, best, j, d]
                counters[e, DELIVERED] += 1
                delay_sum[e] += k - s
                if k - s > delay_max[e]:
                    delay_max[e] = k - s
            else:
                counters[e, STALE] += 1
            pend_stamp[e, best] = -1


def in_flight(pend_stamp) -> np.ndarray:
    """Messages still in flight per link (E,): sent, and neither delivered nor known lost yet."""
    return (np.asarray(pend_stamp) >= 0).sum(axis=1)


@njit(cache=True, error_model="numpy", inline="always")
def drop_in_flight(e0, e1, pend_stamp, counters):
    """Links ``e0 .. e1-1`` lose what is in flight on them (their receiver's agent died): counted dropped."""
    for e in range(e0, e1):
        for q in range(pend_stamp.shape[1]):
            if pend_stamp[e, q] >= 0:
                pend_stamp[e, q] = -1
                counters[e, DROPPED] += 1


@njit(cache=True, error_model="numpy", inline="always")
def reset_links(e0, e1, link_src, initial, held, held_stamp, ge_bad):
    """Links ``e0 .. e1-1`` of a fresh agent (a restart): it holds every sender's initial estimate
    (``initial[link_src[e]]``), has heard no stamp, and its Gilbert-Elliott states start good."""
    for e in range(e0, e1):
        for j in range(held.shape[1]):
            for d in range(held.shape[2]):
                held[e, j, d] = initial[link_src[e], j, d]
        held_stamp[e] = -1
        ge_bad[e] = False


@njit(cache=True, error_model="numpy", inline="always")
def missed(counters):
    """Messages that did not get through so far, over the links of ``counters``: lost, cut or dropped."""
    total = 0
    for e in range(counters.shape[0]):
        total += counters[e, LOST] + counters[e, CUT] + counters[e, DROPPED]
    return total


@njit(cache=True, error_model="numpy", inline="always")
def apply_crash_policy(u, gone, hold_last, u_last):
    """The crash policy (docs/guide/faults.md): the robot of each agent that is ``gone`` holds still (zero input), or with
    policy ``"last"`` (``hold_last``) keeps the input it applied last (``u_last``). ``u`` (N, n) is written."""
    for i in range(u.shape[0]):
        if gone[i]:
            for d in range(u.shape[1]):
                u[i, d] = u_last[i, d] if hold_last[i] else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def silence(gone, fired, delta_norm, threshold):
    """An agent that is gone broadcasts nothing: its trigger record of this step is cleared."""
    for i in range(fired.shape[0]):
        if gone[i]:
            fired[i] = False
            delta_norm[i] = 0.0
            threshold[i] = 0.0


@njit(cache=True, error_model="numpy")
def replay_steps(k0, fired, counts, net_on, in_ptr, out_ptr, out_links, link_src, initial, value, delay, jitter, loss,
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
                    drop_in_flight(in_ptr[i], in_ptr[i + 1], pend_stamp, counters)
                    for e in range(in_ptr[i], in_ptr[i + 1]):
                        for _ in range(counters[e, DROPPED] - before[e]):
                            if n == cap:
                                return -1
                            events[n, 0], events[n, 1], events[n, 2], events[n, 3] = e, -1, DROPPED, k
                            n += 1
                if restart[i, k]:
                    reset_links(in_ptr[i], in_ptr[i + 1], link_src, initial, held, held_stamp, ge_bad)
        for i in range(n_robots):
            if fired[r, i] and not (net_on and down[i, k]):
                b = counts[i]
                counts[i] += 1
                for q in range(out_ptr[i], out_ptr[i + 1]):
                    e = out_links[q]
                    c0, l0, d0, s0 = counters[e, CUT], counters[e, LOST], counters[e, DROPPED], counters[e, DELIVERED]
                    send(e, k, b, value, net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked,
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
            deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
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
