"""The in-process engine: every agent of the team in one array program (SPEC §3).

At every step k, in this order:

1. trigger - each agent evaluates its condition on ``δ_i = ^i x̂_last - ^i x̂(k)``
   and, if it fires, broadcasts ``^i x̂(k)`` stamped k;
2. delivery - a broadcast stamped s on link j -> i with delay d becomes i's
   held value of j at step s + d (d = 0: this same step);
3. compute - observer derivative (2.57) and inputs (2.43) from ``^i x̂(k)``,
   ``x_i(k)`` and the held values;
4. integrate - forward Euler of estimates and positions.

At k = K only 1 and 2 run. Metrics of step k are recorded after 1 and before 4.
The observer, controller and trigger are the same functions an agent process
calls with a batch of one (:mod:`etswarm.observer`, :mod:`etswarm.controller`,
:mod:`etswarm.trigger`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from etswarm import graph as graphs
from etswarm import trigger as triggers
from etswarm.analysis import Design, design
from etswarm.controller import input_component
from etswarm.metrics import (AGG_MAX_CENTROID, AGG_MAX_FORMATION, AGG_SUM_WORST, aggregate_step, finish_aggregates,
                             new_aggregates, record_step)
from etswarm.observer import advance, euler, rate

logger = logging.getLogger(__name__)

#: Target wall time of one chunk of steps between progress updates [s].
CHUNK_WALL_S = 0.2


@njit(cache=True, error_model="numpy", inline="always")
def _send(e, k, b, value, net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked, uni, link_dst, down,
          restart, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max):
    """One broadcast (index b of its sender) stamped k onto link e, through the network model (SPEC §7)."""
    n_robots, dims = value.shape
    if not net_on:  # a perfect network: usable by the receiver in this same step
        counters[e, 0] += 1
        counters[e, 1] += 1
        held_stamp[e] = k
        for j in range(n_robots):
            for d in range(dims):
                held[e, j, d] = value[j, d]
        return
    counters[e, 0] += 1
    if blocked[e, k]:
        counters[e, 3] += 1
        return
    if down[link_dst[e], k] or restart[link_dst[e], k]:
        # nobody is listening: the receiver's agent is gone, or its fresh process has not joined yet
        counters[e, 5] += 1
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
        counters[e, 2] += 1
        return
    jit = int(uni[e, b, 1] * (jitter[e] + 1))
    if jit > jitter[e]:
        jit = jitter[e]
    usable = k + delay[e] + jit
    for q in range(pend_stamp.shape[1]):
        if pend_stamp[e, q] < 0:
            pend_stamp[e, q] = k
            pend_usable[e, q] = usable
            for j in range(n_robots):
                for d in range(dims):
                    pend_val[e, q, j, d] = value[j, d]
            return


@njit(cache=True, error_model="numpy", inline="always")
def _deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max):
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
                        counters[e, 4] += 1
                        pend_stamp[e, best] = -1
                    best = q
                else:
                    counters[e, 4] += 1
                    pend_stamp[e, q] = -1
        if best >= 0:
            s = pend_stamp[e, best]
            if s > held_stamp[e]:
                held_stamp[e] = s
                for j in range(n_robots):
                    for d in range(dims):
                        held[e, j, d] = pend_val[e, best, j, d]
                counters[e, 1] += 1
                delay_sum[e] += k - s
                if k - s > delay_max[e]:
                    delay_max[e] = k - s
            else:
                counters[e, 4] += 1
            pend_stamp[e, best] = -1


@njit(cache=True, error_model="numpy")
def _step_range(k_begin, k_end, n_steps, dt, kind, params, ko, k1, k2, s1, s2,
                s1d, s1d_dot, offsets, ids, in_ptr, link_src, out_ptr, out_links,
                x, xhat, last, held, held_stamp, counts, last_time, u_app, fired, dnorm, thr,
                x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist,
                rec_every, xhat_rec, keep_history, agg,
                net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked, down, restart, hold_last, uni,
                link_dst, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max, u_last, xhat0,
                missed_hist, agg_sq):
    """Run steps ``k_begin .. k_end-1`` of SPEC §3 on the state arrays, in place.

    With ``net_on`` every broadcast goes through the link model and the fault
    schedule of :mod:`etswarm.network` (SPEC §7); without, the network is perfect.
    Without history (sweeps) the metrics are only aggregated (:func:`aggregate_step`,
    the same numbers) and row 0 of the error records holds the last step of the range.
    """
    lean = not keep_history and rec_every == 0
    n_agents, n_robots, dims = xhat.shape
    frozen = np.empty_like(xhat)  # the estimates of crashed agents, which do not move
    for k in range(k_begin, k_end):
        t = k * dt
        if net_on:
            for i in range(n_agents):
                if down[i, k] and (k == 0 or not down[i, k - 1]):  # a crash: what was in flight to i is gone
                    for e in range(in_ptr[i], in_ptr[i + 1]):
                        for q in range(pend_stamp.shape[1]):
                            if pend_stamp[e, q] >= 0:
                                pend_stamp[e, q] = -1
                                counters[e, 5] += 1
                if restart[i, k]:  # a fresh process: initial estimate, initial held values, fresh link state
                    xhat[i] = xhat0[i]
                    last[i] = xhat0[i]
                    for e in range(in_ptr[i], in_ptr[i + 1]):
                        held[e] = xhat0[link_src[e]]
                        held_stamp[e] = -1
                        ge_bad[e] = False
        # 1. trigger
        triggers.evaluate(kind, k, t, xhat, last, ids, x, n_robots, params, fired, dnorm, thr)
        for i in range(n_agents):
            if net_on and down[i, k]:
                fired[i] = False
                dnorm[i] = 0.0
                thr[i] = 0.0
            if fired[i]:
                b = counts[i]
                counts[i] += 1
                for j in range(n_robots):
                    for d in range(dims):
                        last[i, j, d] = xhat[i, j, d]
                for q in range(out_ptr[i], out_ptr[i + 1]):
                    _send(out_links[q], k, b, xhat[i], net_on, delay, jitter, loss, burst, has_burst, ge_bad,
                          blocked, uni, link_dst, down, restart, held, held_stamp, pend_val, pend_stamp,
                          pend_usable, counters, delay_sum, delay_max)
        # 2. delivery
        if net_on:
            _deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
        # metrics of step k
        h = k if keep_history else 0
        if net_on:  # messages that did not get through so far (lost, cut, or to a crashed agent)
            missed = 0
            for e in range(counters.shape[0]):
                missed += counters[e, 2] + counters[e, 3] + counters[e, 5]
            missed_hist[h] = missed
        if lean:
            aggregate_step(k, t, x, xhat, fired, last_time, s1d, offsets, agg_sq, agg)
            if k == k_end - 1 or k == n_steps:
                finish_aggregates(k, x, xhat, s1d, offsets, agg_sq, agg, est_err, cen_err, form_err)
        else:
            record_step(k, h, t, x, xhat, fired, dnorm, thr, last_time, s1d, offsets, x_hist, est_err, cen_err,
                        form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec, agg)
        if k == n_steps:
            break
        # 3.-4. compute (2.43), (2.57) and integrate the estimates, then the plant
        if net_on:
            for i in range(n_agents):
                if down[i, k]:
                    frozen[i] = xhat[i]
        advance(xhat, ids, x, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u_app)
        for i in range(n_agents):
            if net_on and down[i, k]:  # a crashed agent computes nothing; its robot holds still or keeps its input
                xhat[i] = frozen[i]
                for d in range(dims):
                    u_app[i, d] = u_last[i, d] if hold_last[i] else 0.0
            for d in range(dims):
                u_last[i, d] = u_app[i, d]
                x[i, d] += dt * u_app[i, d]


NET_FIELDS = ("net_on", "delay", "jitter", "loss", "burst", "has_burst", "ge_bad", "blocked", "down", "restart",
              "hold_last", "uni", "link_dst", "pend_val", "pend_stamp", "pend_usable", "counters", "delay_sum",
              "delay_max", "u_last")


def network_state(net, n_steps: int, n_robots: int, dims: int, links: np.ndarray) -> tuple:
    """The kernel's network arguments (in :data:`NET_FIELDS` order) for a :class:`etswarm.network.Network`.

    A perfect network gets minimal arrays and ``net_on = False`` (the kernel's fast path).
    """
    n_links = len(links)
    on = net is not None and net.active
    slots = net.max_delay + 2 if on else 1
    if on:
        arrays = (net.delay.astype(np.int64), net.jitter.astype(np.int64), net.loss.astype(float),
                  net.burst.astype(float), net.has_burst.astype(np.bool_), np.zeros(n_links, dtype=np.bool_),
                  np.ascontiguousarray(net.blocked), np.ascontiguousarray(net.down),
                  np.ascontiguousarray(net.restart), net.hold_last.astype(np.bool_), net.uniforms(n_steps + 1))
    else:
        arrays = (np.zeros(n_links, dtype=np.int64), np.zeros(n_links, dtype=np.int64), np.zeros(n_links),
                  np.zeros((n_links, 3)), np.zeros(n_links, dtype=np.bool_), np.zeros(n_links, dtype=np.bool_),
                  np.zeros((n_links, 1), dtype=np.bool_), np.zeros((n_robots, 1), dtype=np.bool_),
                  np.zeros((n_robots, 1), dtype=np.bool_), np.zeros(n_robots, dtype=np.bool_),
                  np.zeros((n_links, 0, 3)))
    return (on, *arrays, np.ascontiguousarray(links[:, 1]).astype(np.int64),
            np.zeros((n_links, slots, n_robots, dims)), np.full((n_links, slots), -1, dtype=np.int64),
            np.zeros((n_links, slots), dtype=np.int64), np.zeros((n_links, 6), dtype=np.int64),
            np.zeros(n_links), np.zeros(n_links, dtype=np.int64), np.zeros((n_robots, dims)))


@dataclass
class RunResult:
    """Everything a run records; arrays are 0-based over robots and steps 0..K."""

    scenario: object
    design: Design
    t: np.ndarray  # (K+1,) [s]
    x: np.ndarray  # (K+1, N, n) [m]
    estimation_error: np.ndarray  # (K+1, N) [m]
    centroid_error: np.ndarray  # (K+1,) [m]
    formation_error: np.ndarray  # (K+1,) [m]
    fired: np.ndarray  # (K+1, N) bool
    last_update: np.ndarray  # (K+1, N) [s]
    delta_norm: np.ndarray  # (K+1, N) [m]
    threshold: np.ndarray  # (K+1, N) [m]
    xhat_rec: np.ndarray  # (R, N, N, n) estimates every rec_every steps [m]
    rec_every: int
    steps_done: int  # samples recorded: K+1 when complete
    aggregates: np.ndarray  # etswarm.metrics layout: per-robot max estimation error, max tracking errors, Σ worst
    counts: np.ndarray  # (N,) broadcasts per robot
    wall_time_s: float
    complete: bool = True
    extra: dict = field(default_factory=dict)
    network: dict | None = None  # summary.json's "network": per-link accounting and the faults (None: perfect)
    missed: np.ndarray | None = None  # (K+1,) cumulative messages lost, cut or dropped

    @property
    def broadcasts(self) -> np.ndarray:
        return self.counts


class BatchEngine:
    """The state of one batch run, stepped in chunks (so a run can report progress and be interrupted)."""

    def __init__(self, scn, *, dsg: Design | None = None, record_every: int | None = None, keep_history: bool = True):
        self.scn = scn
        self.design = dsg if dsg is not None else design(scn)
        n_robots, dims, n_steps = scn.n_robots, scn.dims, scn.steps
        self.n_steps = n_steps
        t = scn.times()
        self.t = t
        self.s1d, self.s1d_dot = (np.ascontiguousarray(a) for a in scn.desired_centroid(t))
        lk = graphs.links(scn.adjacency)
        self.links = lk
        n_links = len(lk)
        self.link_src = np.ascontiguousarray(lk[:, 0])
        self.in_ptr = np.searchsorted(lk[:, 1], np.arange(n_robots + 1)).astype(np.int64)
        order = np.argsort(lk[:, 0], kind="stable")
        self.out_links = order.astype(np.int64)
        self.out_ptr = np.searchsorted(lk[order, 0], np.arange(n_robots + 1)).astype(np.int64)
        self.net = network_state(scn.network, n_steps, n_robots, dims, lk)
        net = dict(zip(NET_FIELDS, self.net))
        self.link_counters, self.delay_sum, self.delay_max = net["counters"], net["delay_sum"], net["delay_max"]
        self.kind = triggers.KIND_CODES[scn.trigger.kind]
        self.params = triggers.parameters(scn.trigger, lambda_m=self.design.lambda_M, mu=self.design.mu)
        self.ids = np.arange(n_robots, dtype=np.int64)
        # state
        self.x = scn.x0.copy()
        self.xhat = scn.xhat0.copy()
        self.last = scn.xhat0.copy()
        self.held = np.ascontiguousarray(scn.xhat0[self.link_src])
        self.held_stamp = np.full(n_links, -1, dtype=np.int64)
        self.counts = np.zeros(n_robots, dtype=np.int64)
        self.last_time = np.zeros(n_robots)
        self.u_app = np.zeros((n_robots, dims))
        self.fired = np.zeros(n_robots, dtype=np.bool_)
        self.dnorm = np.zeros(n_robots)
        self.thr = np.zeros(n_robots)
        # records: every step, or (keep_history=False, for sweeps) only the latest
        self.keep_history = keep_history
        shape_k = n_steps + 1 if keep_history else 1
        self.agg = new_aggregates(n_robots)
        self.agg_sq = np.zeros_like(self.agg)  # squared maxima, without history (see metrics.aggregate_step)
        self.x_hist = np.zeros((shape_k, n_robots, dims))
        self.est_err = np.zeros((shape_k, n_robots))
        self.cen_err = np.zeros(shape_k)
        self.form_err = np.zeros(shape_k)
        self.fired_hist = np.zeros((shape_k, n_robots), dtype=np.bool_)
        self.last_hist = np.zeros((shape_k, n_robots))
        self.dn_hist = np.zeros((shape_k, n_robots))
        self.thr_hist = np.zeros((shape_k, n_robots))
        self.missed_hist = np.zeros(shape_k, dtype=np.int64)
        if record_every is None:
            record_every = max(1, int(round(0.01 / scn.dt)))  # about 100 Hz of simulated time
        if not keep_history:
            record_every = 0
        self.rec_every = record_every
        self.xhat_rec = np.zeros((n_steps // record_every + 1 if record_every else 0, n_robots, n_robots, dims))
        self.k = 0
        self.wall_time_s = 0.0

    @property
    def done(self) -> bool:
        return self.k > self.n_steps

    def network_summary(self) -> dict:
        """``summary.json``'s ``network``: per-link accounting, totals and the faults (what happened when)."""
        out = link_accounting(self.links, self.link_counters, self.delay_sum, self.delay_max)
        out["faults"] = fault_timeline(self.scn)
        return out

    def advance(self, n: int) -> int:
        """Run up to n more steps; returns the number run."""
        k_end = min(self.k + n, self.n_steps + 1)
        t0 = time.perf_counter()
        scn = self.scn
        _step_range(self.k, k_end, self.n_steps, scn.dt, self.kind, self.params, scn.ko, scn.k1, scn.k2,
                    float(scn.s1), float(scn.s2), self.s1d, self.s1d_dot, scn.offsets, self.ids, self.in_ptr,
                    self.link_src, self.out_ptr, self.out_links,
                    self.x, self.xhat, self.last, self.held, self.held_stamp,
                    self.counts, self.last_time, self.u_app, self.fired, self.dnorm, self.thr,
                    self.x_hist, self.est_err, self.cen_err, self.form_err, self.fired_hist, self.last_hist,
                    self.dn_hist, self.thr_hist, self.rec_every, self.xhat_rec, self.keep_history, self.agg,
                    *self.net, scn.xhat0, self.missed_hist, self.agg_sq)
        self.wall_time_s += time.perf_counter() - t0
        ran = k_end - self.k
        self.k = k_end
        return ran

    def run(self, progress=None) -> RunResult:
        """Run to the end. ``progress(k_done, n_total)`` is called between chunks.

        A ``KeyboardInterrupt`` between chunks ends the run early; the result
        is then marked incomplete and holds the steps done so far.
        """
        chunk = 256
        complete = True
        try:
            while not self.done:
                t0 = time.perf_counter()
                self.advance(chunk)
                spent = time.perf_counter() - t0
                if spent < CHUNK_WALL_S / 2:
                    chunk = min(chunk * 2, 1 << 20)
                elif spent > CHUNK_WALL_S * 2 and chunk > 16:
                    chunk //= 2
                if progress is not None:
                    progress(self.k, self.n_steps + 1)
        except KeyboardInterrupt:
            complete = False
            logger.warning("interrupted at step %d of %d", self.k, self.n_steps)
        return self.result(complete=complete)

    def result(self, *, complete: bool = True) -> RunResult:
        n = self.k
        n_rec = (n - 1) // self.rec_every + 1 if n and self.rec_every else 0
        return RunResult(
            scenario=self.scn, design=self.design, t=self.t[:n], x=self.x_hist[:n],
            estimation_error=self.est_err[:n], centroid_error=self.cen_err[:n], formation_error=self.form_err[:n],
            fired=self.fired_hist[:n], last_update=self.last_hist[:n], delta_norm=self.dn_hist[:n],
            threshold=self.thr_hist[:n], xhat_rec=self.xhat_rec[:n_rec], rec_every=self.rec_every,
            steps_done=n, wall_time_s=self.wall_time_s, complete=complete and n == self.n_steps + 1,
            aggregates=self.agg.copy(), counts=self.counts.copy(),
            network=self.network_summary(),
            missed=self.missed_hist[:n].copy() if self.scn.network is not None and self.scn.network.active
            and self.keep_history else None,
        )


def link_accounting(links, counters, delay_sum, delay_max) -> dict:
    """Per-link message accounting (robots 1..N, ``"j->i"``) with totals."""
    from etswarm.network import COUNTER_NAMES

    per_link = {}
    for e, (j, i) in enumerate(links):
        row = {name: int(counters[e, c]) for c, name in enumerate(COUNTER_NAMES)}
        row["mean_delay_steps"] = float(delay_sum[e] / row["delivered"]) if row["delivered"] else None
        row["max_delay_steps"] = int(delay_max[e]) if row["delivered"] else None
        per_link[f"{int(j) + 1}->{int(i) + 1}"] = row
    totals = {name: int(counters[:, c].sum()) for c, name in enumerate(COUNTER_NAMES)}
    return {"links": per_link, "totals": totals}


def fault_timeline(scn) -> list[dict]:
    """The scheduled faults as ``summary.json`` lists them (steps and seconds)."""
    faults = []
    for kind, what, k0, k1 in (scn.network.faults if scn.network is not None else ()):
        f = {"kind": kind, "what": what, "start_step": k0, "start_s": k0 * scn.dt,
             "end_step": min(k1, scn.steps + 1), "end_s": min(k1, scn.steps + 1) * scn.dt}
        if kind == "crash":
            f["crash_detected_step"] = k0
            f["rejoined_step"] = k1 if k1 <= scn.steps else None
        faults.append(f)
    return faults


def merge_accounting(reports: list, links) -> dict:
    """``link_accounting``'s layout from per-link rows reported by the receivers (lockstep), in link order.

    Several reports of one link (an agent before its crash and its fresh successor, the plant's count of
    what was sent to nobody) are added up; the mean delay is weighted by the deliveries.
    """
    from etswarm.network import COUNTER_NAMES

    merged: dict = {}
    for report in reports:
        for name, row in report.items():
            m = merged.setdefault(name, {c: 0 for c in COUNTER_NAMES} | {"_delay": 0.0, "max_delay_steps": None})
            for c in COUNTER_NAMES:
                m[c] += int(row.get(c, 0))
            if row.get("delivered"):
                m["_delay"] += (row.get("mean_delay_steps") or 0.0) * row["delivered"]
                md = row.get("max_delay_steps")
                if md is not None:
                    m["max_delay_steps"] = md if m["max_delay_steps"] is None else max(m["max_delay_steps"], md)
    rows = {}
    for j, i in links:
        name = f"{int(j) + 1}->{int(i) + 1}"
        if name in merged:
            m = merged[name]
            delay = m.pop("_delay")
            m["mean_delay_steps"] = delay / m["delivered"] if m["delivered"] else None
            m["max_delay_steps"] = m["max_delay_steps"] if m["delivered"] else None
            rows[name] = {c: m[c] for c in (*COUNTER_NAMES, "mean_delay_steps", "max_delay_steps")}
    totals = {name: int(sum(r[name] for r in rows.values())) for name in COUNTER_NAMES}
    return {"links": rows, "totals": totals}


def sent_to_nobody(scn, fired: np.ndarray, links) -> dict:
    """Per in-link rows for broadcasts sent while the receiver's agent was gone (crash faults): what the
    receivers cannot count themselves. Same rule as the kernel: cut first, otherwise dropped."""
    net = scn.network
    out = {}
    for e, (j, i) in enumerate(links):
        gone = net.down[i] | net.restart[i]
        if not gone.any():
            continue
        n = min(fired.shape[0], gone.size)
        sent = fired[:n, j] & gone[:n]
        cut = int((sent & net.blocked[e, :n]).sum())
        out[f"{int(j) + 1}->{int(i) + 1}"] = {"sent": int(sent.sum()), "cut": cut, "dropped": int(sent.sum()) - cut,
                                              "delivered": 0}
    return out


def simulate(scn, *, progress=None, dsg: Design | None = None) -> RunResult:
    """Run a scenario in the batch engine (SPEC §3) and return its records."""
    return BatchEngine(scn, dsg=dsg).run(progress=progress)


@njit(cache=True, error_model="numpy", inline="always")
def _keep_max_sq(acc, max_sq, final, out):
    """Running maximum of a squared error per point (``max_sq``); at the last step its root goes to ``out``."""
    for p in range(acc.shape[0]):
        if acc[p] > max_sq[p]:
            max_sq[p] = acc[p]
    if final:
        for p in range(acc.shape[0]):
            out[p] = math.sqrt(acc[p])


@njit(cache=True, error_model="numpy")
def _run_points(n_steps, dt, kind, params, gains, s1, s2, path_idx, s1d_u, s1d_dot_u, offsets, x0, xhat0,
                ids, in_ptr, link_src, out_ptr, out_links, out_counts, out_agg, out_final_est, out_final_c,
                out_final_f):
    """Run P points of one structure (same N, n, K, graph, trigger kind and tasks, a perfect network)
    together, with no per-step history: sweeps (SPEC §3 without a network model).

    The batch dimension is the leading axis of ``params`` (P, 8), ``gains``
    (P, 3: k_o, k1, k2), ``offsets``/``x0`` (P, N, n), ``xhat0`` (P, N, N, n);
    ``path_idx`` picks each point's desired-centroid samples in ``s1d_u``.

    This is :func:`_step_range`'s step (trigger, broadcast, record, compute,
    integrate) with the state laid out points-last, ``(..., P)``, so that each
    operation runs over all points in one contiguous loop the compiler
    vectorises. The formulas are the shared ones (``triggers.time_threshold``
    and ``decide``, ``controller.input_component``, ``observer.rate`` and
    ``euler``, the recorder's sums), taken in the same order per point, so a
    point's numbers equal ``etswarm simulate``'s bit for bit (tested).
    """
    n_points = params.shape[0]
    n_robots, dims = x0.shape[1], x0.shape[2]
    n_links = link_src.shape[0]
    n_agg = out_agg.shape[1]
    x = np.empty((n_robots, dims, n_points))
    off = np.empty((n_robots, dims, n_points))
    xhat = np.empty((n_robots, n_robots, dims, n_points))
    last = np.empty((n_robots, n_robots, dims, n_points))
    held = np.empty((n_links, n_robots, dims, n_points))
    for p in range(n_points):
        for i in range(n_robots):
            for d in range(dims):
                x[i, d, p] = x0[p, i, d]
                off[i, d, p] = offsets[p, i, d]
                for j in range(n_robots):
                    xhat[i, j, d, p] = xhat0[p, i, j, d]
                    last[i, j, d, p] = xhat0[p, i, j, d]
        for e in range(n_links):
            for j in range(n_robots):
                for d in range(dims):
                    held[e, j, d, p] = xhat0[p, link_src[e], j, d]
    pr = params.T.copy()  # (8, P)
    ko, k1, k2 = gains[:, 0].copy(), gains[:, 1].copy(), gains[:, 2].copy()
    sd = np.empty((dims, n_points))  # this step's desired centroid and its rate, per point
    sd_dot = np.empty((dims, n_points))
    thr_t = np.empty(n_points)
    ssq = np.empty(n_points)
    e2 = np.zeros(n_points)
    fired = np.empty((n_robots, n_points), dtype=np.bool_)
    counts = np.zeros((n_robots, n_points), dtype=np.int64)
    agg_sq = np.zeros((n_agg, n_points))
    sum_worst = np.zeros(n_points)
    worst = np.empty(n_points)
    est_sq = np.empty((n_robots, n_points))  # ||x - ^i x̂||² of this step
    scratch = np.empty(n_points)
    mean_x = np.empty(n_points)
    mean_f = np.empty(n_points)
    cx = np.empty(n_points)
    u = np.empty((n_robots, dims, n_points))
    for k in range(n_steps + 1):
        t = k * dt
        for d in range(dims):
            for p in range(n_points):
                sd[d, p] = s1d_u[path_idx[p], k, d]
                sd_dot[d, p] = s1d_dot_u[path_idx[p], k, d]
        # 1. trigger (triggers.evaluate), and the broadcasts of those that fire
        for p in range(n_points):
            thr_t[p] = triggers.time_threshold(kind, pr[triggers.P_SIGMA, p], pr[triggers.P_DELTA_BAR, p],
                                               pr[triggers.P_LAMBDA_M, p], pr[triggers.P_EPSILON, p],
                                               pr[triggers.P_OMEGA0, p], pr[triggers.P_OMEGA_RATE, p], t, n_robots)
        for m in range(ids.shape[0]):
            i = ids[m]
            ssq[:] = 0.0
            for j in range(n_robots):
                for d in range(dims):
                    for p in range(n_points):
                        diff = last[m, j, d, p] - xhat[m, j, d, p]
                        ssq[p] += diff * diff
            if kind == triggers.LYAPUNOV:
                e2[:] = 0.0
                for d in range(dims):
                    for p in range(n_points):
                        e = x[i, d, p] - xhat[m, i, d, p]
                        e2[p] += e * e
            for p in range(n_points):
                f, _ = triggers.decide(kind, k, ssq[p], e2[p], thr_t[p], pr[triggers.P_PERIOD, p], pr[triggers.P_MU, p])
                fired[m, p] = f
                counts[m, p] += f
            for j in range(n_robots):
                for d in range(dims):
                    for p in range(n_points):
                        if fired[m, p]:
                            last[m, j, d, p] = xhat[m, j, d, p]
            for q in range(out_ptr[m], out_ptr[m + 1]):
                e = out_links[q]
                for j in range(n_robots):
                    for d in range(dims):
                        for p in range(n_points):
                            if fired[m, p]:
                                held[e, j, d, p] = xhat[m, j, d, p]
        # the recorder's aggregates (metrics.aggregate_step): squared maxima, one root per step
        final = k == n_steps
        worst[:] = 0.0
        for i in range(n_robots):
            acc = est_sq[i]
            acc[:] = 0.0
            for j in range(n_robots):
                for d in range(dims):
                    for p in range(n_points):
                        diff = x[j, d, p] - xhat[i, j, d, p]
                        acc[p] += diff * diff
            for p in range(n_points):
                if acc[p] > worst[p]:
                    worst[p] = acc[p]
            _keep_max_sq(acc, agg_sq[i], final, out_final_est[:, i])
        for p in range(n_points):
            sum_worst[p] += math.sqrt(worst[p])
        acc = scratch
        acc[:] = 0.0  # centroid (2.14)
        for d in range(dims):
            cx[:] = 0.0
            for i in range(n_robots):
                for p in range(n_points):
                    cx[p] += x[i, d, p]
            for p in range(n_points):
                diff = sd[d, p] - cx[p] / n_robots
                acc[p] += diff * diff
        _keep_max_sq(acc, agg_sq[n_robots + AGG_MAX_CENTROID], final, out_final_c)
        acc[:] = 0.0  # formation (2.16)
        for i in range(n_robots - 1):
            for d in range(dims):
                for p in range(n_points):
                    diff = (off[i + 1, d, p] - off[i, d, p]) - (x[i + 1, d, p] - x[i, d, p])
                    acc[p] += diff * diff
        _keep_max_sq(acc, agg_sq[n_robots + AGG_MAX_FORMATION], final, out_final_f)
        if final:
            break
        # 3.-4. compute (2.43), (2.57) and integrate the estimates (observer.advance), then the plant
        for m in range(ids.shape[0]):
            i = ids[m]
            e0, e1 = in_ptr[m], in_ptr[m + 1]
            for d in range(dims):
                mean_x[:] = 0.0
                mean_f[:] = 0.0
                for j in range(n_robots):
                    for p in range(n_points):
                        mean_x[p] += xhat[m, j, d, p]
                        mean_f[p] += off[j, d, p] - xhat[m, j, d, p]
                for p in range(n_points):
                    mean_x[p] = mean_x[p] / n_robots
                    mean_f[p] = mean_f[p] / n_robots
                for j in range(n_robots):
                    for p in range(n_points):
                        xh = xhat[m, j, d, p]
                        uj = input_component(s1, s2, k1[p], k2[p], sd[d, p], sd_dot[d, p], mean_x[p],
                                             mean_f[p], off[j, d, p], xh)
                        c = 0.0
                        for e in range(e0, e1):
                            c += held[e, j, d, p] - xh
                        if j == i:
                            c += x[i, d, p] - xh
                            u[m, d, p] = uj
                        xhat[m, j, d, p] = euler(xh, dt, rate(ko[p], c, uj))
        for i in range(n_robots):
            for d in range(dims):
                for p in range(n_points):
                    x[i, d, p] += dt * u[i, d, p]
    for p in range(n_points):
        for i in range(n_robots):
            out_counts[p, i] = counts[i, p]
            out_agg[p, i] = math.sqrt(agg_sq[i, p])
        out_agg[p, n_robots + AGG_MAX_CENTROID] = math.sqrt(agg_sq[n_robots + AGG_MAX_CENTROID, p])
        out_agg[p, n_robots + AGG_MAX_FORMATION] = math.sqrt(agg_sq[n_robots + AGG_MAX_FORMATION, p])
        out_agg[p, n_robots + AGG_SUM_WORST] = sum_worst[p]

