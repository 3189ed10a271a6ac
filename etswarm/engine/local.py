"""One agent's share of docs/how-it-is-computed.md, for the agent process: pure computation, no I/O.

The same :mod:`etswarm.maths.observer`, :mod:`etswarm.maths.controller` and
:mod:`etswarm.maths.trigger` functions the batch engine runs, called with a batch of
one agent (M = 1). Robot numbers here are 0-based.
"""

from __future__ import annotations

import copy

import numpy as np
from numba import njit

from etswarm import scenario
from etswarm.maths import actuator, detection
from etswarm.maths import graph as graphs
from etswarm.maths import noise, robots
from etswarm.network import accounting, links as netlinks
from etswarm.maths import trigger as triggers
from etswarm.maths.analysis import Design
from etswarm.maths.observer import advance, residuals
from etswarm.engine import fastcall, robots as robot_setup, triggers as trigger_setup


@njit(cache=True, error_model="numpy")
def _detect(t, ids, xm, held, in_ptr, xhat, up, det):
    """The detector's step (:mod:`etswarm.maths.detection`) of the agents, after sub-step 2; ``det`` is
    (params, r, norms, above, below, flagged, alarm, latched, bhat)."""
    det_params, r, norms, above, below, flagged, alarm, latched, bhat = det
    residuals(xhat, ids, xm, held, in_ptr, up, r, norms)
    detection.detect(t, norms, up, det_params, above, below, flagged, alarm)


@njit(cache=True, error_model="numpy")
def _tick(k, deliver, dt, trig, check_every, tparams, tstate, dyn, gains, s1d, s1d_dot, offsets, ids, in_ptr, st,
          links, noise_k, det, act, robot):
    """Sub-step 2 (if ``deliver``), the detector, sub-steps 3-4 of step k, then sub-step 1 of step k+1, for
    the M agents of a process.

    ``st`` is (xhat, last, held, x_own, u, u_app, x_next, x_meas, fired, dnorm, thr, up); ``links`` the link
    model's in-flight state of the agents' in-links (held_stamp, pend_val, pend_stamp, pend_usable, counters,
    delay_sum, delay_max). As in the batch engine, a part the run lacks is None and compiled out: ``noise_k``
    (measurement and actuation noise, (K+1, M, n) each), ``det`` (the detectors, see :func:`_detect`), ``act``
    (the actuator faults of the agents' robots). ``x_own`` is the true position the plant sent; with noise
    the agents work from their measurements ``x_own + meas[k]``. ``x_next = x_own + dt (u + act[k])``, with
    the robots' actuator faults, is the plant's own Euler step (the same bits), so the trigger of k+1 sees
    the position each agent will measure (it stands in for that measurement; nothing else of the agent sees
    the faults). ``robot``: a model that is not a point (:class:`etswarm.engine.robots.OwnRobot`'s arguments),
    or None: then that step is the model's, from where the plant says the robot is.
    """
    ko, k1, k2, s1, s2 = gains
    xhat, last, held, x_own, u, u_app, x_next, x_meas, fired, dnorm, thr, up = st
    held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max = links
    if deliver:
        netlinks.deliver(k, held, held_stamp, pend_val, pend_stamp, pend_usable, counters, delay_sum, delay_max)
    n_agents, nr, dims = xhat.shape
    xm = x_own
    if noise_k is not None:
        noise.measure(x_own, noise_k[0][k], x_meas)
        xm = x_meas
    if det is not None:
        _detect(k * dt, ids, xm, held, in_ptr, xhat, up, det)
    advance(xhat, ids, xm, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u)
    if det is not None:
        detection.accommodate(dt, ko, ids, det[1], det[6], up, det[0], det[7], det[8], u)
    # the plant's step with the applied input (its noise and its actuator's faults), then the measurement there
    for m in range(n_agents):
        for d in range(dims):
            u_app[m, d] = u[m, d]
    if noise_k is not None:
        noise.actuate(u_app, noise_k[1][k], up)
    if act is not None:
        actuator.apply(k, ids, u_app, act[0], act[1], act[2], act[3], act[4])
    if robot is None:
        for m in range(n_agents):
            for d in range(dims):
                x_next[m, d] = x_own[m, d] + dt * u_app[m, d]
    else:
        r_step, r_params, r_z, r_y, r_sat = robot
        robots.follow(r_z, r_y, x_own)  # (lockstep: a no-op, the copy is where the plant's robot is)
        robots.advance(r_step, r_z, u_app, dt, r_params, r_y, r_sat)
        for m in range(n_agents):
            for d in range(dims):
                x_next[m, d] = r_y[m, d]
    if noise_k is not None:
        noise.measure(x_next, noise_k[0][k + 1], x_next)
    triggers.evaluate(trig, check_every, k + 1, (k + 1) * dt, xhat, last, ids, x_next, tparams, tstate, fired, dnorm,
                      thr, dyn)
    for m in range(n_agents):
        if fired[m]:
            for j in range(nr):
                for d in range(dims):
                    last[m, j, d] = xhat[m, j, d]


class LocalAgent:
    """Agent ``robot`` (0-based): its estimate of the team, its held neighbour values and its trigger.

    The agent knows only its in-neighbours (ascending, the order in which the
    consensus sum is taken) and the design quantities it was handed.
    """


    def __init__(self, scn, robot: int, dsg: Design):
        scenario.require_shared_alone(scn)
        self.scn = scn
        self.shared = scn.model.channel.kind == "shared"
        self.robot = robot
        dims = scn.dims
        self.in_neighbours = graphs.in_neighbours(scn.adjacency, robot)  # 0-based, ascending
        deg = len(self.in_neighbours)
        self.slot = {int(j): s for s, j in enumerate(self.in_neighbours)}
        self.s1d, self.s1d_dot = (np.ascontiguousarray(a) for a in scn.desired_centroid(scn.times()))
        ts = trigger_setup.setup(scn, dsg, 1)  # (the batch engine's, for one agent)
        self.trig, self.check_every, self.params, self.tstate, self.dyn = (ts.trig, ts.check_every, ts.params,
                                                                           ts.state, ts.dyn)
        self.ids = np.array([robot], dtype=np.int64)
        self.in_ptr = np.array([0, deg], dtype=np.int64)
        self.xhat = np.ascontiguousarray(scn.xhat0[robot:robot + 1]).copy()  # (1, N, n)
        self.last = self.xhat.copy()
        self.held = np.ascontiguousarray(scn.xhat0[self.in_neighbours]).copy()  # (deg, N, n)
        self.x_own = np.zeros((1, dims))
        self.x_meas = np.zeros((1, dims))
        self.noise_on = bool(scn.position_std or scn.input_std)
        k1 = scn.steps + 1
        self.meas = self.act = None  # (K+1, 1, n) each, with noise
        if self.noise_on:
            self.meas = np.ascontiguousarray((noise.robot_series(scn.seed, noise.MEASUREMENT, scn.position_std,
                                                                 robot + 1, scn.steps, dims)
                                              if scn.position_std else np.zeros((k1, dims)))[:, None, :])
            self.act = np.ascontiguousarray((noise.robot_series(scn.seed, noise.ACTUATION, scn.input_std, robot + 1,
                                                                scn.steps, dims)
                                             if scn.input_std else np.zeros((k1, dims)))[:, None, :])
        self.fired = np.zeros(1, dtype=np.bool_)
        self.dnorm = np.zeros(1)
        self.thr = np.zeros(1)
        self.u = np.zeros((1, dims))
        self.u_app = np.zeros((1, dims))
        self.x_next = np.zeros((1, dims))
        self.up = np.zeros(1, dtype=np.bool_)  # (an agent process's agents are never gone while it runs)
        self.broadcasts = 0
        self.det_on = scn.detection is not None
        self.det_params = scn.detection.params if self.det_on else np.zeros(6)
        self.det = detection.State(1, scn.n_robots, dims)
        mine = scn.actuator.robot == robot if scn.actuator is not None else np.zeros(0, dtype=bool)
        # only its own robot's faults: what the plant will do to its input
        self.act_faults = tuple(np.ascontiguousarray(a[mine]) for a in scn.actuator.arrays()) \
            if mine.any() else None
        rs = robot_setup.setup(scn)
        self.own_robot = robot_setup.OwnRobot(rs, robot, scn.x0) if rs is not None else None
        self._init_links(scn, robot)
        self.frames = {s: {} for s in range(deg)}  # shared channel: in-link slot -> {stamp: estimate (N, n)}
        # a sender's frames the medium may still deliver: its queue's, one on air, one received
        self.frames_kept = scn.model.channel.queue + 2
        self.promised = [-1] * deg  # realtime: per in-link slot, a frame the medium delivered that has not arrived
        self._bind()

    def _bind(self):
        """What _tick takes besides (k, deliver), and send besides the message: the arrays are updated in
        place, never rebound."""
        scn, ls = self.scn, self.links
        self._x_own_bytes = memoryview(self.x_own).cast("B")
        self._send_args = (ls.delay, ls.jitter, ls.loss, ls.burst, ls.has_burst, ls.ge_bad, ls.blocked, ls.uni,
                           ls.link_dst, ls.down, ls.restart, self.held, self.held_stamp, ls.pend_val, ls.pend_stamp,
                           ls.pend_usable, ls.counters, ls.delay_sum, ls.delay_max)
        self._deliver_args = (self.held, self.held_stamp, ls.pend_val, ls.pend_stamp, ls.pend_usable, ls.counters,
                              ls.delay_sum, ls.delay_max)
        self._tick_args = (scn.dt, self.trig, self.check_every, self.params, self.tstate, self.dyn,
                           (scn.ko, scn.k1, scn.k2, float(scn.s1), float(scn.s2)), self.s1d, self.s1d_dot,
                           scn.offsets, self.ids, self.in_ptr,
                           (self.xhat, self.last, self.held, self.x_own, self.u, self.u_app, self.x_next,
                            self.x_meas, self.fired, self.dnorm, self.thr, self.up),
                           self._deliver_args[1:],
                           (self.meas, self.act) if self.noise_on else None,
                           (self.det_params, *self.det.arrays()) if self.det_on else None,
                           self.act_faults,
                           self.own_robot.kernel_args() if self.own_robot is not None else None)
        self._tick_call = fastcall.resolve(_tick, (0, True, *self._tick_args))  # (its arguments' types are fixed)

    def _init_links(self, scn, robot):
        """The link model of this agent's in-links (docs/guide/faults.md), applied on receipt as the batch engine does."""
        lk = graphs.links(scn.adjacency)
        mine = np.flatnonzero(lk[:, 1] == robot)  # sender order, like self.in_neighbours
        self.net_active = scn.network is not None and scn.network.active
        self.links_in = lk[mine]
        self.links = netlinks.link_state(scn.network, scn.steps, scn.n_robots, scn.dims, lk, rows=mine)
        self.held_stamp = np.full(len(mine), -1, dtype=np.int64)

    def receive(self, sender: int, stamp: int, seq: int, value) -> None:
        """A broadcast of 0-based in-neighbour ``sender`` (its ``seq``-th, stamped ``stamp``) has arrived:
        loss, cut, delay and jitter of the link decide when, if ever, it becomes usable (docs/guide/faults.md)."""
        steps = self.scn.steps
        if sender not in self.slot or not 0 <= stamp <= steps or not 0 <= seq <= steps:
            raise ValueError(f"a broadcast of robot {sender + 1} stamped {stamp}, seq {seq}: not one of this run "
                             f"(in-neighbours {sorted(self.slot)}, {steps} steps)")
        if self.shared:  # the medium decides if and when: kept until the plant says
            s = self.slot[sender]
            kept = self.frames[s]
            kept[stamp] = np.array(value, dtype=float).reshape(self.scn.n_robots, self.scn.dims)
            if len(kept) > self.frames_kept:
                del kept[min(kept)]
            if stamp == self.promised[s]:  # (realtime) the medium delivered it already: held on arrival
                self.promised[s] = -1
                self._hold_frame(s, stamp)
            return
        net = self.scn.network
        if net is not None and (net.down[self.robot, stamp] or net.restart[self.robot, stamp]):
            return  # sent while this robot's agent is (scheduled to be) gone: the plant counts it as dropped
        netlinks.send(self.slot[sender], stamp, seq, np.ascontiguousarray(value), True, *self._send_args)

    def deliver(self, k: int) -> None:
        """Sub-step 2 at step k: the newest broadcast usable now on each in-link becomes the held value (on a
        shared channel :meth:`deliver_frames` does it)."""
        if not self.shared:
            netlinks.deliver(k, *self._deliver_args)

    def deliver_frames(self, stamps, *, late_ok: bool = False) -> list[int]:
        """Sub-step 2 on a shared channel: the frame stamped ``stamps[s]`` (-1: none) on each in-link slot s,
        as the medium delivers it, becomes the held value. Returns the 0-based senders whose frame the agent
        never got (nothing is held from them); with ``late_ok`` (realtime: the broadcast may still be on its
        way over the transport) such a frame is held when it arrives instead."""
        missing = []
        for s, stamp in enumerate(stamps):
            if stamp < 0:
                continue
            if stamp not in self.frames[s]:
                if late_ok:
                    self.promised[s] = max(self.promised[s], stamp)
                else:
                    missing.append(int(self.in_neighbours[s]))
                continue
            self._hold_frame(s, stamp)
        return missing

    def _hold_frame(self, s: int, stamp: int) -> None:
        kept = self.frames[s]
        if stamp > self.held_stamp[s]:
            self.held[s] = kept[stamp]
            self.held_stamp[s] = stamp
        for old in [t for t in kept if t <= stamp]:
            del kept[old]

    def missed(self) -> int:
        """Messages on this agent's in-links that did not get through so far: lost, cut or dropped."""
        if not self.net_active:
            return 0  # a perfect network loses nothing (and this runs every tick)
        return int(netlinks.missed(self.links.counters))

    def link_report(self, *, in_flight: str | None = None) -> dict:
        """Per in-link accounting, ``"j->i"`` (robots 1..N), as the batch engine's ``network.links``.

        ``in_flight="dropped"``: the agent is about to die, what it still holds in flight is lost with it.
        """
        ls = self.links
        if in_flight == "dropped":
            netlinks.drop_in_flight(0, len(self.links_in), ls.pend_stamp, ls.counters)
        return accounting.link_accounting(self.links_in, ls.counters, ls.delay_sum, ls.delay_max,
                                          netlinks.in_flight(ls.pend_stamp))["links"]

    def warm_up(self) -> None:
        """Load the compiled kernels now (numba loads each from its cache on first call, which takes a while)."""
        probe = LocalAgent.__new__(LocalAgent)
        probe.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        probe.links = netlinks.LinkState(*(v.copy() if isinstance(v, np.ndarray) else v for v in self.links))
        probe.dyn = None if self.dyn is None else tuple(a.copy() for a in self.dyn)  # (the trigger's state too)
        probe.det = copy.deepcopy(self.det)  # (the detector's state too: the probe's tick must not count)
        probe.own_robot = None if self.own_robot is None else self.own_robot.copy()
        probe.frames = {s: {} for s in self.frames}
        probe._bind()  # its own copies
        probe.trigger(0, self.scn.x0[self.robot])
        probe.tick(0, self.scn.x0[self.robot])
        if len(self.in_neighbours):  # the link model too: compiling it mid-run would stall a realtime agent
            probe.receive(int(self.in_neighbours[0]), 0, 0, probe.xhat[0])
            probe.deliver(0)

    def place_robot(self, z, x_own) -> None:
        """A fresh agent (a crash fault's restart): its robot's state ``z`` (S,) and point ``x_own`` (n,) [m] as
        the plant's init says (robots that are not points)."""
        if self.own_robot is not None:
            self.own_robot.place(z, x_own)

    def _set_own(self, x_own) -> None:
        """The measured own position [m]: an array, or its raw float64 bytes (as a state message carries it)."""
        if x_own.__class__ is bytes:
            self._x_own_bytes[:] = x_own
        else:
            self.x_own[0] = x_own

    def _measured(self, k: int) -> np.ndarray:
        """What the agent measures of its own position at step k [m] (1, n): the true one, plus noise if any."""
        if not self.noise_on:
            return self.x_own
        noise.measure(self.x_own, self.meas[k], self.x_meas)
        return self.x_meas

    def _check_step(self, k: int, last: int) -> None:
        if not 0 <= k <= last:  # (the kernels index the desired path by k: numba does not check bounds)
            raise ValueError(f"step {k} is outside the run (0..{last})")

    def trigger(self, k: int, x_own) -> bool:
        """Sub-step 1 at step k with measured own position ``x_own`` [m]; True if it broadcasts ``self.xhat[0]``."""
        self._check_step(k, self.scn.steps)
        self._set_own(x_own)
        triggers.evaluate(self.trig, self.check_every, k, k * self.scn.dt, self.xhat, self.last, self.ids,
                          self._measured(k), self.params, self.tstate, self.fired, self.dnorm, self.thr, self.dyn)
        if self.fired[0]:
            self.last[:] = self.xhat
            self.broadcasts += 1
        return bool(self.fired[0])

    def hold(self, sender: int, value) -> None:
        """Sub-step 2: ``value`` (N, n) from 0-based in-neighbour ``sender`` becomes usable."""
        self.held[self.slot[sender]] = value

    def step(self, k: int, x_own) -> np.ndarray:
        """The detector and sub-steps 3-4 at step k: returns the applied input ``u_i(k)`` [m/s] and advances the
        estimate."""
        scn = self.scn
        self._check_step(k, scn.steps - 1)
        self._set_own(x_own)
        self.detect(k)
        xm = self._measured(k)
        advance(self.xhat, self.ids, xm, self.held, self.in_ptr, self.s1d[k], self.s1d_dot[k], scn.offsets,
                scn.k1, scn.k2, float(scn.s1), float(scn.s2), scn.ko, scn.dt, self.u)
        if self.det_on:
            st = self.det
            detection.accommodate(scn.dt, scn.ko, self.ids, st.r, st.alarm, self.up, self.det_params, st.latched,
                                  st.bhat, self.u)
        return self.u[0].copy()

    def detect(self, k: int, x_own=None) -> None:
        """The detector's step k (after sub-step 2) at own position ``x_own`` as the plant sent it (default:
        the last one set), measured as the agent measures it; :attr:`residual` and :attr:`alarm` then hold its
        result. Nothing without ``[detection]``."""
        if not self.det_on:
            return
        self._check_step(k, self.scn.steps)
        if x_own is not None:
            self._set_own(x_own)
        st = self.det
        _detect(k * self.scn.dt, self.ids, self._measured(k), self.held, self.in_ptr, self.xhat, self.up,
                (self.det_params, *st.arrays()))

    @property
    def residual(self) -> np.ndarray:
        """(N,) this agent's residual norms ‖ⁱr_k‖ of the last detector step [m] (NaN before the first)."""
        return self.det.norms[0]

    @property
    def alarm(self) -> int:
        """The robot this agent isolates (1..N), 0 for none."""
        return int(self.det.alarm[0])

    def tick(self, k: int, x_own, deliver: bool = True) -> tuple[np.ndarray, bool]:
        """Sub-step 2 at step k (unless ``deliver`` is False: the caller ran :meth:`deliver`), sub-steps 3-4,
        then the trigger of step k+1 at the position the plant will integrate.

        Returns ``(u_i(k), fired at k+1)``; one compiled call per tick (a lockstep agent's whole tick).
        """
        self._check_step(k, self.scn.steps - 1)
        self._set_own(x_own)
        self._tick_call(int(k), bool(deliver), *self._tick_args)
        fired = bool(self.fired[0])
        if fired:
            self.broadcasts += 1
        return self.u[0], fired
