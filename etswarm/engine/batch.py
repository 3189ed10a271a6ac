"""The in-process engine: every agent of the team in one array program (docs/how-it-is-computed.md).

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
import threading
import time

import numpy as np
from numba import njit

from etswarm import scenario
from etswarm.maths import actuator, detection
from etswarm.maths import graph as graphs
from etswarm.maths import noise, robots
from etswarm.network import accounting, links as netlinks, medium as shared
from etswarm.maths import trigger as triggers
from etswarm.maths.analysis import Design, design
from etswarm.maths.metrics import aggregate_step, finish_aggregates, record_step
from etswarm.maths.observer import advance, advance_threads, residuals
from etswarm.engine import robots as robot_setup, triggers as trigger_setup
from etswarm.engine.channel import SharedChannel
from etswarm.engine.record import Recorder, RobotRecord, RunResult, diverged

logger = logging.getLogger(__name__)

#: Target wall time of one chunk of steps between progress updates [s].
CHUNK_WALL_S = 0.2
#: A first chunk slower than this is compiling, not loading, its kernel [s] (loading takes about a second).
SLOW_START_S = 2.5

__all__ = ["BatchEngine", "RunResult", "simulate"]


@njit(cache=True, error_model="numpy")
def _step_range(k_begin, k_end, n_steps, dt, trig, check_every, tparams, tstate, tstate0, dyn, gains, s1d, s1d_dot,
                offsets, ids, topo, xhat0, bound, st, rec, hist, lean, net, noise_k, act, det, robot, robot_hist,
                med, threads):
    """Run steps ``k_begin .. k_end-1`` of docs/how-it-is-computed.md on the state arrays, in place.

    Every part a run may lack is an argument that is None then, so that its code is pruned before numba
    types it and a run compiles only what it uses:

    - ``trig``, ``check_every``, ``tparams``, ``tstate``, ``dyn``: the trigger (:func:`etswarm.maths.trigger.evaluate`;
      ``dyn`` None for a static one), ``tstate0`` the state a fresh agent starts from
      (:mod:`etswarm.engine.triggers`);
    - ``gains`` (k_o, k1, k2, s1, s2), the desired centroid ``s1d``/``s1d_dot`` (K+1, n), ``offsets``, ``ids``,
      ``topo`` (in_ptr, link_src, out_ptr, out_links), ``xhat0``, ``bound`` [m];
    - ``st``: the engine's state (x, xhat, last, held, held_stamp, u_app, fired, dnorm, thr, u_last, x_meas,
      frozen, gone, counters);
    - ``rec``: the records every run keeps (counts, last_time, est_err, cen_err, form_err, agg, agg_sq);
    - ``hist``: the per-step history (x_hist, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec,
      missed_hist), or None; ``lean``: None, or without history the squared maxima ``agg_sq``: then only the
      aggregates are kept, and row 0 of the error records holds the last step of the range (sweeps;
      :func:`aggregate_step`, the same numbers). (Two arguments: numba prunes a branch on an argument that
      is None, never on one that is not);
    - ``net``: the link model and the fault schedule (:meth:`etswarm.network.links.LinkState.kernel_args`), or
      None: a perfect network (docs/guide/faults.md);
    - ``noise_k``: (measurement, actuation) noise (:func:`etswarm.maths.noise.arrays`), or None: each agent
      works from its true own position and each robot applies its input exactly;
    - ``act``: the actuator faults (:meth:`etswarm.scenario.faultspec.Faults.arrays`), or None;
    - ``robot``: the robot model (:meth:`etswarm.engine.robots.Setup.kernel_args` and the saturated steps per
      robot (N,)), or None: the thesis's single integrators, ``x += dt u``; ``robot_hist``: with history, the
      model's state (K+1, N, S) and whether each step saturated (K+1, N), or None;
    - ``det``: the detectors (:mod:`etswarm.maths.detection`: params, r, norms, above, below, flagged, alarm,
      latched, bhat, then the records res_hist (rows like the error records) and alarm_hist (K+1 rows)), or
      None;
    - ``med``: a shared medium (:class:`etswarm.network.medium.MediumState`), which then carries every broadcast
      instead of the links (``net`` is None with it), or None;
    - ``threads``: None, or True to share the observer step's agents among numba's threads
      (:func:`etswarm.maths.observer.advance_threads`, the same bits; a big team's).

    Returns the step it stopped before: ``k_end``, or with history, the first step whose positions are not
    finite or beyond ``bound`` [m] (the run diverged; the steps before it are recorded).
    """
    ko, k1, k2, s1, s2 = gains
    in_ptr, link_src, out_ptr, out_links = topo
    x, xhat, last, held, held_stamp, u_app, fired, dnorm, thr, u_last, x_meas, frozen, gone, counters = st
    counts, last_time, est_err, cen_err, form_err, agg = rec
    if hist is not None:
        x_hist, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec, missed_hist = hist
    if net is not None:
        (delay, jitter, loss, burst, has_burst, ge_bad, blocked, down, restart, hold_last, uni, link_dst, pend_val,
         pend_stamp, pend_usable, delay_sum, delay_max) = net
    if noise_k is not None:
        meas, actn = noise_k
    if det is not None:
        det_params, det_r, det_norms, det_above, det_below, det_flagged, det_alarm, det_latched, det_bhat, \
            res_hist, alarm_hist = det
    if med is not None:
        (m_mac, m_fp, m_cw, m_keys, m_draws, m_out_ptr, m_out_links, m_dst, m_qhas, m_qval, m_qstamp, m_counter,
         m_aon, m_aend, m_aval, m_astamp, m_afate, m_rxhas, m_rxval, m_rxstamp, m_clock, m_counters, m_txf, m_busy,
         m_started, m_collided, m_tx, m_power) = med
    n_agents, n_robots, dims = xhat.shape
    for k in range(k_begin, k_end):
        t = k * dt
        xm = x  # what each agent measures of its own position
        if noise_k is not None:
            noise.measure(x, meas[k], x_meas)
            xm = x_meas
        if net is not None:
            for i in range(n_agents):
                if down[i, k] and (k == 0 or not down[i, k - 1]):  # a crash: what was in flight to i is gone
                    netlinks.drop_in_flight(in_ptr[i], in_ptr[i + 1], pend_stamp, counters)
                if restart[i, k]:  # a fresh process: initial estimate, initial held values, fresh link state
                    for q in range(tstate.shape[1]):  # (and its trigger's initial state)
                        tstate[i, q] = tstate0[i, q]
                    if dyn is not None:
                        dyn[1][i] = dyn[0][3]
                    copy_rows(xhat0, i, xhat, i)
                    copy_rows(xhat0, i, last, i)
                    netlinks.reset_links(in_ptr[i], in_ptr[i + 1], link_src, xhat0, held, held_stamp, ge_bad)
                    if det is not None:
                        detection.reset(i, det_above, det_below, det_flagged, det_alarm, det_latched, det_bhat)
        # 1. trigger
        triggers.evaluate(trig, check_every, k, t, xhat, last, ids, xm, tparams, tstate, fired, dnorm, thr, dyn)
        if net is not None:
            netlinks.silence(down[:, k], fired, dnorm, thr)
        for i in range(n_agents):
            if fired[i]:
                b = counts[i]
                counts[i] += 1
                copy_rows(xhat, i, last, i)
                if med is not None:
                    shared.enqueue(i, k, xhat[i], m_mac, m_cw, m_keys, m_draws, m_out_ptr, m_out_links, m_qhas,
                                   m_qval, m_qstamp, m_counter, m_counters)
                    continue
                for q in range(out_ptr[i], out_ptr[i + 1]):
                    if net is None:
                        if det is None:  # every link of i holds last[i]: the observer reads it there
                            netlinks.mark(out_links[q], k, held_stamp, counters)
                        else:
                            netlinks.hold(out_links[q], k, xhat[i], held, held_stamp, counters)
                    else:
                        netlinks.send(out_links[q], k, b, xhat[i], True, delay, jitter, loss, burst, has_burst,
                                      ge_bad, blocked, uni, link_dst, down, restart, held, held_stamp, pend_val,
                                      pend_stamp, pend_usable, counters, delay_sum, delay_max)
        # 2. delivery
        if med is not None:  # what the medium received by t_k, then the medium over [t_k, t_k+1)
            shared.deliver(k, held, held_stamp, m_rxhas, m_rxval, m_rxstamp, m_counters)
            if k < n_steps:
                shared.advance(k, x, m_mac, m_fp, m_cw, m_keys, m_draws, m_out_ptr, m_out_links, m_dst, m_qhas,
                               m_qval, m_qstamp, m_counter, m_aon, m_aend, m_aval, m_astamp, m_afate, m_rxhas,
                               m_rxval, m_rxstamp, m_clock, m_counters, m_txf, m_busy, m_started, m_collided, m_tx,
                               m_power)
        if net is not None:
            netlinks.deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
            for i in range(n_agents):  # the agents that are gone at this step (they detect nothing, and their
                gone[i] = down[i, k]    # robots move by the crash policy alone)
        # fault detection of step k, from what each agent holds now (etswarm.maths.detection)
        h = k if hist is not None else 0
        if det is not None:
            residuals(xhat, ids, xm, held, in_ptr, gone, det_r, det_norms)
            detection.detect(t, det_norms, gone, det_params, det_above, det_below, det_flagged, det_alarm)
            for i in range(n_agents):
                alarm_hist[k, i] = det_alarm[i]
                for j in range(n_robots):
                    res_hist[h, i, j] = det_norms[i, j]
        # metrics of step k
        if lean is not None:
            aggregate_step(k, t, x, xhat, fired, last_time, s1d, offsets, lean, agg)
            if k == k_end - 1 or k == n_steps:
                finish_aggregates(k, x, xhat, s1d, offsets, lean, agg, est_err, cen_err, form_err)
        if hist is not None:
            if net is not None:  # messages that did not get through so far (lost, cut, or to a crashed agent)
                missed_hist[h] = netlinks.missed(counters)
            record_step(k, h, t, x, xhat, fired, dnorm, thr, last_time, s1d, offsets, x_hist, est_err, cen_err,
                        form_err, fired_hist, last_hist, dn_hist, thr_hist, rec_every, xhat_rec, agg)
            if robot_hist is not None:
                z_hist = robot_hist[0]
                for i in range(n_agents):
                    for q in range(z_hist.shape[2]):
                        z_hist[k, i, q] = robot[2][i, q]
        if k == n_steps:
            break
        # 3.-4. compute (2.43), (2.57) and integrate the estimates, then the plant
        if net is not None:
            for i in range(n_agents):
                if down[i, k]:
                    copy_rows(xhat, i, frozen, i)
        if net is None and med is None and det is None:  # reads_last: each link holds its sender's last broadcast
            if threads is None:
                advance(xhat, ids, xm, last, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u_app,
                        link_src)
            else:
                advance_threads(xhat, ids, xm, last, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt,
                                u_app, link_src)
        elif threads is None:
            advance(xhat, ids, xm, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u_app)
        else:
            advance_threads(xhat, ids, xm, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u_app)
        if det is not None:
            detection.accommodate(dt, ko, ids, det_r, det_alarm, gone, det_params, det_latched, det_bhat, u_app)
        if net is not None:  # a crashed agent computes nothing; its robot follows the crash policy
            for i in range(n_agents):
                if down[i, k]:
                    copy_rows(frozen, i, xhat, i)
            netlinks.apply_crash_policy(u_app, down[:, k], hold_last, u_last)
            for i in range(n_agents):
                for d in range(dims):
                    u_last[i, d] = u_app[i, d]
        if noise_k is not None:
            noise.actuate(u_app, actn[k], gone)
        if act is not None:
            actuator.apply(k, ids, u_app, act[0], act[1], act[2], act[3], act[4])
        out_of_bound = False
        if robot is None:
            for i in range(n_agents):
                for d in range(dims):
                    x[i, d] += dt * u_app[i, d]
                    if not abs(x[i, d]) <= bound:  # (NaN too)
                        out_of_bound = True
        else:  # the robots' own model, driven at their controlled points (etswarm.maths.robots)
            r_step, r_params, r_z, r_y, r_sat, r_count = robot
            robots.advance(r_step, r_z, u_app, dt, r_params, r_y, r_sat)
            for i in range(n_agents):
                if r_sat[i]:
                    r_count[i] += 1
                if robot_hist is not None:
                    robot_hist[1][k, i] = r_sat[i]
                for d in range(dims):
                    x[i, d] = r_y[i, d]
                    if not abs(x[i, d]) <= bound:
                        out_of_bound = True
        if out_of_bound and hist is not None:
            return k + 1
    return k_end


@njit(cache=True, error_model="numpy", inline="always")
def copy_rows(src, i, dst, j):
    """``dst[j] = src[i]`` for (M, N, n) arrays, written out (numba's array assignment compiles slowly)."""
    for r in range(src.shape[1]):
        for d in range(src.shape[2]):
            dst[j, r, d] = src[i, r, d]


#: From this many robots on, a run of its own shares the observer step among the cores (below it, a step is too
#: short for the threads' start, and a small run should not wait for the threaded kernel's compile).
THREADS_MIN_ROBOTS = 128


def reads_last(scn) -> bool:
    """Whether the step kernel of ``scn`` reads each link's held value from its sender's last broadcast (a
    perfect network, no detectors, no shared medium: the kernel's ``net``, ``det`` and ``med`` all None), not
    from the link's own held value: the two forms of its observer step."""
    return (scn.network is None or not scn.network.active) and scn.detection is None \
        and scn.model.channel.kind != "shared"


def threads_pay(scn) -> bool:
    """Whether a run of ``scn`` on its own (not one of a sweep's or ensemble's workers) should use threads."""
    import numba

    return scn.n_robots >= THREADS_MIN_ROBOTS and numba.config.NUMBA_NUM_THREADS > 1


class BatchEngine:
    """The state of one batch run, stepped in chunks (so a run can report progress and be interrupted)."""

    def __init__(self, scn, *, dsg: Design | None = None, record_every: int | None = None, keep_history: bool = True,
                 frame_bytes: int | None = None, threads: bool = False):
        """``frame_bytes``: a broadcast's frame on a shared medium (the estimate message on the wire and the
        channel's overhead; :func:`etswarm.app.api.frame_bytes`), needed only with ``channel.kind = "shared"``.
        ``threads``: share the observer step among numba's threads (:func:`threads_pay` says when that is
        worth it; never in a pool of worker processes, which share the cores already)."""
        self.threads = True if threads else None
        scenario.require_shared_alone(scn)
        self.scn = scn
        self.design = dsg if dsg is not None else design(scn)
        self.n_steps = scn.steps
        self.rec = Recorder(scn, self.design, record_every=record_every, keep_history=keep_history)
        self.topo = graphs.topology(scn.adjacency)
        self.links = self.topo.links
        self.net = netlinks.link_state(scn.network, scn.steps, scn.n_robots, scn.dims, self.links)
        self.medium = None  # a shared channel (etswarm.engine.channel)
        if scn.model.channel.kind == "shared":
            if frame_bytes is None:
                raise scenario.ScenarioError(f"{scn.source}: a shared channel needs its frame's size: run it "
                                             "through etswarm.simulate (or give frame_bytes)")
            self.medium = SharedChannel(scn, frame_bytes, self.links)
        self.trigger = trigger_setup.setup(scn, self.design, scn.n_robots)
        self.robots = robot_setup.setup(scn)  # None: single integrators
        self.robot_args = self.robot_hist = None
        if self.robots is not None:
            self.saturated_steps = np.zeros(scn.n_robots, dtype=np.int64)
            self.robot_args = (*self.robots.kernel_args(), self.saturated_steps)
            if keep_history:
                self.robot_hist = (np.zeros((scn.steps + 1, *self.robots.z.shape)),
                                   np.zeros((scn.steps + 1, scn.n_robots), dtype=np.bool_))
        self.ids = np.arange(scn.n_robots, dtype=np.int64)
        on, meas, act = noise.arrays(scn)
        self.noise = (meas, act) if on else None
        self.actuator = scn.actuator.arrays() if scn.actuator is not None and scn.actuator.any else None
        self.det = scn.detection
        self.det_state = detection.State(scn.n_robots, scn.n_robots, scn.dims)
        # state
        n, dims = scn.n_robots, scn.dims
        self.x = scn.x0.copy()
        self.xhat = scn.xhat0.copy()
        self.last = scn.xhat0.copy()
        self.held = np.ascontiguousarray(scn.xhat0[self.topo.link_src])
        self.held_stamp = np.full(len(self.links), -1, dtype=np.int64)
        self.u_app = np.zeros((n, dims))
        self.fired = np.zeros(n, dtype=np.bool_)
        self.dnorm = np.zeros(n)
        self.thr = np.zeros(n)
        self.state = (self.x, self.xhat, self.last, self.held, self.held_stamp, self.u_app, self.fired, self.dnorm,
                      self.thr, self.net.u_last, np.zeros((n, dims)), np.empty_like(self.xhat),
                      np.zeros(n, dtype=np.bool_), self.net.counters)
        self.k = 0
        self.wall_time_s = 0.0
        self.diverged_at: int | None = None  # the first step whose state left the scenario's bound

    @property
    def done(self) -> bool:
        return self.k > self.n_steps or self.diverged_at is not None

    def network_summary(self) -> dict:
        """``summary.json``'s ``network``: per-link accounting, totals and the faults (what happened when)."""
        if self.medium is not None:
            return self.medium.accounting()
        out = accounting.link_accounting(self.links, self.net.counters, self.net.delay_sum, self.net.delay_max,
                                         netlinks.in_flight(self.net.pend_stamp))
        out["faults"] = accounting.fault_timeline(self.scn)
        return out

    def advance(self, n: int) -> int:
        """Run up to n more steps; returns the number run."""
        k_end = min(self.k + n, self.n_steps + 1)
        t0 = time.perf_counter()
        scn, topo, rec = self.scn, self.topo, self.rec
        det = None
        if self.det is not None:
            det = (self.det.params, *self.det_state.arrays(), rec.res_hist, rec.alarm_hist)
        k_stop = _step_range(self.k, k_end, self.n_steps, scn.dt, *self.trigger.kernel_args(),
                             (scn.ko, scn.k1, scn.k2, float(scn.s1), float(scn.s2)), rec.s1d,
                             rec.s1d_dot, scn.offsets, self.ids,
                             (topo.in_ptr, topo.link_src, topo.out_ptr, topo.out_links), scn.xhat0,
                             scn.divergence_bound_m, self.state, rec.kernel_records(), rec.kernel_history(),
                             None if rec.keep_history else rec.agg_sq,
                             self.net.kernel_args(), self.noise, self.actuator, det, self.robot_args,
                             self.robot_hist if rec.keep_history else None,
                             None if self.medium is None else self.medium.kernel_args(), self.threads)
        self.wall_time_s += time.perf_counter() - t0
        ran = k_stop - self.k
        self.k = k_stop
        rec.recorded_to(k_stop)
        if k_stop < k_end:
            self.diverged_at = k_stop
            logger.info("the run diverged at step %d (t = %g s): stopped", k_stop, k_stop * scn.dt)
        return ran

    def run(self, progress=None, *, on_slow_start=None) -> RunResult:
        """Run to the end. ``progress(k_done, n_total)`` is called between chunks.

        The first chunk loads the compiled kernel (numba's cache) or, on a fresh install, compiles it:
        ``on_slow_start()`` is called (from another thread) if that takes longer than :data:`SLOW_START_S`,
        and ``progress`` hears of the steps only once it is done (``progress.restart()`` is called first, if it
        has one), so no rate is shown that counts the compiling.

        A ``KeyboardInterrupt`` between chunks ends the run early; the result
        is then marked incomplete and holds the steps done so far.
        """
        chunk = 256
        complete = True
        timer = None
        if on_slow_start is not None and not self.done:
            timer = threading.Timer(SLOW_START_S, on_slow_start)
            timer.daemon = True
            timer.start()
        first = True
        try:
            while not self.done:
                t0 = time.perf_counter()
                self.advance(chunk)
                spent = time.perf_counter() - t0
                if first:
                    first = False
                    if timer is not None:
                        timer.cancel()
                    if hasattr(progress, "restart"):
                        progress.restart()
                elif spent < CHUNK_WALL_S / 2:
                    chunk = min(chunk * 2, 1 << 20)
                elif spent > CHUNK_WALL_S * 2 and chunk > 16:
                    chunk //= 2
                if progress is not None:
                    progress(self.k, self.n_steps + 1)
        except KeyboardInterrupt:
            complete = False
            logger.info("interrupted at step %d of %d", self.k, self.n_steps)
        finally:
            if timer is not None:
                timer.cancel()
        return self.result(complete=complete)

    def result(self, *, complete: bool = True) -> RunResult:
        res = self.rec.result(complete=complete and self.diverged_at is None, wall_time_s=self.wall_time_s,
                              network=self.network_summary(), missed=self.net.on)
        if self.diverged_at is not None:
            res.extra["diverged"] = diverged(self.scn, self.diverged_at)
        if self.medium is not None:
            res.extra["channel"] = self.medium.summary(self.k)
            res.channel = self.medium.series(res.steps_done)
        if self.robots is not None:
            n = res.steps_done
            res.robot = RobotRecord(self.robots.name, self.robots.heading, self.saturated_steps.copy(),
                                    self.robot_hist[0][:n] if self.robot_hist is not None else None,
                                    self.robot_hist[1][:n] if self.robot_hist is not None else None)
        return res


def simulate(scn, *, progress=None, dsg: Design | None = None, frame_bytes: int | None = None) -> RunResult:
    """Run a scenario in the batch engine (docs/how-it-is-computed.md) and return its records."""
    return BatchEngine(scn, dsg=dsg, frame_bytes=frame_bytes).run(progress=progress)
