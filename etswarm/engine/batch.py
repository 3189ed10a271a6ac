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
calls with a batch of one (:mod:`etswarm.maths.observer`, :mod:`etswarm.maths.controller`,
:mod:`etswarm.maths.trigger`); messages go through :mod:`etswarm.network.links`, records
into an :class:`etswarm.engine.record.Recorder`.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from numba import njit

from etswarm.maths import actuator, detection
from etswarm.scenario import faultspec
from etswarm.maths import graph as graphs
from etswarm.maths import noise
from etswarm.network import accounting, links as netlinks
from etswarm.maths import trigger as triggers
from etswarm.maths.analysis import Design, design
from etswarm.maths.metrics import aggregate_step, finish_aggregates, record_step
from etswarm.maths.observer import advance, residuals
from etswarm.engine.record import Recorder, RunResult, diverged

logger = logging.getLogger(__name__)

#: Target wall time of one chunk of steps between progress updates [s].
CHUNK_WALL_S = 0.2

__all__ = ["BatchEngine", "RunResult", "simulate"]


@njit(cache=True, error_model="numpy")
def _step_range(k_begin, k_end, n_steps, dt, kind, params, ko, k1, k2, s1, s2,
                s1d, s1d_dot, offsets, ids, in_ptr, link_src, out_ptr, out_links, xhat0, bound,
                noise_on, meas, act, x_meas,
                x, xhat, last, held, held_stamp, u_app, fired, dnorm, thr,
                counts, last_time, x_hist, est_err, cen_err, form_err, fired_hist, last_hist, dn_hist, thr_hist,
                rec_every, xhat_rec, keep_history, agg, agg_sq, missed_hist,
                net_on, delay, jitter, loss, burst, has_burst, ge_bad, blocked, down, restart, hold_last, uni,
                link_dst, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max, u_last,
                act_robot, act_start, act_end, act_gain, act_bias,
                det_on, det_params, det_r, det_norms, det_above, det_below, det_flagged, det_alarm, det_latched,
                det_bhat, res_hist, alarm_hist):
    """Run steps ``k_begin .. k_end-1`` of SPEC §3 on the state arrays, in place.

    Arguments: the scenario and graph, the noise (:func:`etswarm.maths.noise.arrays`:
    with ``noise_on`` each agent works from its measured own position and each
    robot applies its input with actuator noise), the engine's state, the
    recorder's arrays (:meth:`etswarm.engine.record.Recorder.kernel_args`), then the
    link state (:class:`etswarm.network.links.LinkState`), the actuator faults
    (:meth:`etswarm.scenario.faultspec.Faults.arrays`), then the detectors (:mod:`etswarm.maths.detection`: with
    ``det_on`` each agent's residuals, alarm and accommodation after sub-step 2, recorded into
    ``res_hist`` (rows like the error records) and ``alarm_hist`` (K+1 rows)). With ``net_on`` every broadcast goes
    through the link model and the fault schedule (SPEC §7); without, the
    network is perfect. Without history (sweeps) the metrics are only
    aggregated (:func:`aggregate_step`, the same numbers) and row 0 of the
    error records holds the last step of the range.

    Returns the step it stopped before: ``k_end``, or with history, the first
    step whose positions are not finite or beyond ``bound`` [m] (the run
    diverged; the steps before it are recorded).
    """
    lean = not keep_history and rec_every == 0
    n_agents, n_robots, dims = xhat.shape
    frozen = np.empty_like(xhat)  # the estimates of crashed agents, which do not move
    gone = np.zeros(n_agents, dtype=np.bool_)
    for k in range(k_begin, k_end):
        t = k * dt
        xm = x  # what each agent measures of its own position
        if noise_on:
            noise.measure(x, meas[k], x_meas)
            xm = x_meas
        if net_on:
            for i in range(n_agents):
                if down[i, k] and (k == 0 or not down[i, k - 1]):  # a crash: what was in flight to i is gone
                    netlinks.drop_in_flight(in_ptr[i], in_ptr[i + 1], pend_stamp, counters)
                if restart[i, k]:  # a fresh process: initial estimate, initial held values, fresh link state
                    xhat[i] = xhat0[i]
                    last[i] = xhat0[i]
                    netlinks.reset_links(in_ptr[i], in_ptr[i + 1], link_src, xhat0, held, held_stamp, ge_bad)
                    if det_on:
                        detection.reset(i, det_above, det_below, det_flagged, det_alarm, det_latched, det_bhat)
        # 1. trigger
        triggers.evaluate(kind, k, t, xhat, last, ids, xm, n_robots, params, fired, dnorm, thr)
        if net_on:
            netlinks.silence(down[:, k], fired, dnorm, thr)
        for i in range(n_agents):
            if fired[i]:
                b = counts[i]
                counts[i] += 1
                for j in range(n_robots):
                    for d in range(dims):
                        last[i, j, d] = xhat[i, j, d]
                for q in range(out_ptr[i], out_ptr[i + 1]):
                    netlinks.send(out_links[q], k, b, xhat[i], net_on, delay, jitter, loss, burst, has_burst, ge_bad,
                                 blocked, uni, link_dst, down, restart, held, held_stamp, pend_val, pend_stamp,
                                 pend_usable, counters, delay_sum, delay_max)
        # 2. delivery
        if net_on:
            netlinks.deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
        # fault detection of step k, from what each agent holds now (etswarm.maths.detection)
        h = k if keep_history else 0
        if net_on and (det_on or noise_on):  # the agents that are gone at this step (they detect nothing, and
            for i in range(n_agents):         # their robots move by the crash policy alone)
                gone[i] = down[i, k]
        if det_on:
            residuals(xhat, ids, xm, held, in_ptr, gone, det_r, det_norms)
            detection.detect(t, det_norms, gone, det_params, det_above, det_below, det_flagged, det_alarm)
            res_hist[h] = det_norms
            alarm_hist[k] = det_alarm
        # metrics of step k
        if net_on:  # messages that did not get through so far (lost, cut, or to a crashed agent)
            missed_hist[h] = netlinks.missed(counters)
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
        advance(xhat, ids, xm, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u_app)
        if det_on:
            detection.accommodate(dt, ko, ids, det_r, det_alarm, gone, det_params, det_latched, det_bhat, u_app)
        if net_on:  # a crashed agent computes nothing; its robot follows the crash policy
            for i in range(n_agents):
                if down[i, k]:
                    xhat[i] = frozen[i]
            netlinks.apply_crash_policy(u_app, down[:, k], hold_last, u_last)
        for i in range(n_agents):
            for d in range(dims):
                u_last[i, d] = u_app[i, d]
        if noise_on:
            noise.actuate(u_app, act[k], gone)
        actuator.apply(k, ids, u_app, act_robot, act_start, act_end, act_gain, act_bias)
        diverged = False
        for i in range(n_agents):
            for d in range(dims):
                x[i, d] += dt * u_app[i, d]
                if not abs(x[i, d]) <= bound:  # (NaN too)
                    diverged = True
        if diverged and not lean:
            return k + 1
    return k_end


class BatchEngine:
    """The state of one batch run, stepped in chunks (so a run can report progress and be interrupted)."""

    def __init__(self, scn, *, dsg: Design | None = None, record_every: int | None = None, keep_history: bool = True):
        self.scn = scn
        self.design = dsg if dsg is not None else design(scn)
        self.n_steps = scn.steps
        self.rec = Recorder(scn, self.design, record_every=record_every, keep_history=keep_history)
        self.topo = graphs.topology(scn.adjacency)
        self.links = self.topo.links
        self.net = netlinks.link_state(scn.network, scn.steps, scn.n_robots, scn.dims, self.links)
        self.kind = triggers.KIND_CODES[scn.trigger.kind]
        self.params = triggers.parameters(scn.trigger, lambda_m=self.design.lambda_M, mu=self.design.mu)
        self.ids = np.arange(scn.n_robots, dtype=np.int64)
        self.noise = noise.arrays(scn)  # (on, measurement, actuation)
        self.actuator = (scn.actuator or faultspec.none(scn.dims)).arrays()
        self.det = scn.detection
        self.det_state = detection.State(scn.n_robots, scn.n_robots, scn.dims)
        self.det_params = self.det.params if self.det is not None else np.zeros(6)
        self.x_meas = np.zeros((scn.n_robots, scn.dims))
        # state
        self.x = scn.x0.copy()
        self.xhat = scn.xhat0.copy()
        self.last = scn.xhat0.copy()
        self.held = np.ascontiguousarray(scn.xhat0[self.topo.link_src])
        self.held_stamp = np.full(len(self.links), -1, dtype=np.int64)
        self.u_app = np.zeros((scn.n_robots, scn.dims))
        self.fired = np.zeros(scn.n_robots, dtype=np.bool_)
        self.dnorm = np.zeros(scn.n_robots)
        self.thr = np.zeros(scn.n_robots)
        self.k = 0
        self.wall_time_s = 0.0
        self.diverged_at: int | None = None  # the first step whose state left the scenario's bound

    @property
    def done(self) -> bool:
        return self.k > self.n_steps or self.diverged_at is not None

    def network_summary(self) -> dict:
        """``summary.json``'s ``network``: per-link accounting, totals and the faults (what happened when)."""
        out = accounting.link_accounting(self.links, self.net.counters, self.net.delay_sum, self.net.delay_max,
                                         netlinks.in_flight(self.net.pend_stamp))
        out["faults"] = accounting.fault_timeline(self.scn)
        return out

    def advance(self, n: int) -> int:
        """Run up to n more steps; returns the number run."""
        k_end = min(self.k + n, self.n_steps + 1)
        t0 = time.perf_counter()
        scn, topo, rec = self.scn, self.topo, self.rec
        k_stop = _step_range(self.k, k_end, self.n_steps, scn.dt, self.kind, self.params, scn.ko, scn.k1, scn.k2,
                    float(scn.s1), float(scn.s2), rec.s1d, rec.s1d_dot, scn.offsets, self.ids, topo.in_ptr,
                    topo.link_src, topo.out_ptr, topo.out_links, scn.xhat0, scn.divergence_bound_m,
                    *self.noise, self.x_meas,
                    self.x, self.xhat, self.last, self.held, self.held_stamp, self.u_app, self.fired, self.dnorm,
                    self.thr, *rec.kernel_args(), *self.net, *self.actuator, self.det is not None, self.det_params,
                    *self.det_state.arrays(), rec.res_hist, rec.alarm_hist)
        self.wall_time_s += time.perf_counter() - t0
        ran = k_stop - self.k
        self.k = k_stop
        rec.recorded_to(k_stop)
        if k_stop < k_end:
            self.diverged_at = k_stop
            logger.info("the run diverged at step %d (t = %g s): stopped", k_stop, k_stop * scn.dt)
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
            logger.info("interrupted at step %d of %d", self.k, self.n_steps)
        return self.result(complete=complete)

    def result(self, *, complete: bool = True) -> RunResult:
        res = self.rec.result(complete=complete and self.diverged_at is None, wall_time_s=self.wall_time_s,
                              network=self.network_summary(), missed=self.net.on)
        if self.diverged_at is not None:
            res.extra["diverged"] = diverged(self.scn, self.diverged_at)
        return res


def simulate(scn, *, progress=None, dsg: Design | None = None) -> RunResult:
    """Run a scenario in the batch engine (SPEC §3) and return its records."""
    return BatchEngine(scn, dsg=dsg).run(progress=progress)
