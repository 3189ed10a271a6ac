"""The records of one run (docs/how-it-is-computed.md, §8): what every engine keeps of every step, and the run's result.

One :class:`Recorder` per run holds the per-step history and the running
aggregates. The batch engine's compiled loop writes into its arrays
(:meth:`Recorder.kernel_args`); the plant server of a distributed run hands it
chunks of ticks (:meth:`Recorder.record`), which go through the same compiled
recorder (:func:`etswarm.maths.metrics.record_steps`). Either way
:meth:`Recorder.result` turns them into the :class:`RunResult` that run
folders, sweeps and the viewer read.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from etswarm import resources
from etswarm.maths.metrics import new_aggregates, record_steps

logger = logging.getLogger(__name__)

#: Estimates are kept every this many seconds of simulated time (about 100 Hz) unless told otherwise.
XHAT_EVERY_S = 0.01


@dataclass
class RobotRecord:
    """What a run of robots that are not points records of them (docs/guide/robots.md)."""

    model: str
    heading: int | None  # which state entry is the heading (None: the model has none)
    saturated_steps: np.ndarray  # (N,) steps at which each robot's input saturated
    state: np.ndarray | None  # (K+1, N, S) each robot's own state (with history)
    saturated: np.ndarray | None  # (K+1, N) bool: the step from k saturated (with history)

    def headings(self) -> np.ndarray | None:
        """(K+1, N) [rad], or None."""
        return None if self.heading is None or self.state is None else self.state[:, :, self.heading]


@dataclass
class RunResult:
    """Everything a run records; arrays are 0-based over robots and steps 0..K."""

    scenario: object
    design: object  # etswarm.maths.analysis.Design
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
    aggregates: np.ndarray  # etswarm.maths.metrics layout: per-robot max estimation error, max tracking errors, Σ worst
    counts: np.ndarray  # (N,) broadcasts per robot
    wall_time_s: float
    complete: bool = True
    extra: dict = field(default_factory=dict)
    network: dict | None = None  # summary.json's "network": per-link accounting and the faults (None: perfect)
    missed: np.ndarray | None = None  # (K+1,) cumulative messages lost, cut or dropped
    residual: np.ndarray | None = None  # (K+1, N, N) ‖ⁱr_k‖ of agent i, robot k [m] (NaN: agent gone); with detection
    alarm: np.ndarray | None = None  # (K+1, N) the robot each agent isolates (1..N, 0 none); with detection
    robot: RobotRecord | None = None  # robots that are not points: their model's state and saturation
    channel: dict | None = None  # a shared medium's series (K+1,): busy fraction, frames started, frames collided

    @property
    def broadcasts(self) -> np.ndarray:
        return self.counts


class Recorder:
    """The per-step records and running aggregates of one run of ``scn``.

    ``keep_history=False`` (sweeps) keeps one row, the last step, and the
    aggregates; ``record_every`` is the period of the kept estimates [steps]
    (default about 100 Hz of simulated time; 0 keeps none).
    """

    def __init__(self, scn, dsg, *, record_every: int | None = None, keep_history: bool = True):
        self.scn, self.design = scn, dsg
        n_robots, dims, n_steps = scn.n_robots, scn.dims, scn.steps
        self.t = scn.times()
        self.s1d, self.s1d_dot = (np.ascontiguousarray(a) for a in scn.desired_centroid(self.t))
        self.keep_history = keep_history
        rows = n_steps + 1 if keep_history else 1
        self.counts = np.zeros(n_robots, dtype=np.int64)
        self.last_time = np.zeros(n_robots)
        self.agg = new_aggregates(n_robots)
        self.agg_sq = np.zeros_like(self.agg)  # squared maxima, without history (see metrics.aggregate_step)
        self.x_hist = np.zeros((rows, n_robots, dims))
        self.est_err = np.zeros((rows, n_robots))
        self.cen_err = np.zeros(rows)
        self.form_err = np.zeros(rows)
        self.fired_hist = np.zeros((rows, n_robots), dtype=np.bool_)
        self.last_hist = np.zeros((rows, n_robots))
        self.dn_hist = np.zeros((rows, n_robots))
        self.thr_hist = np.zeros((rows, n_robots))
        self.missed_hist = np.zeros(rows, dtype=np.int64)
        given = scn.model.record_every
        if record_every is None:
            record_every = given or max(1, int(round(XHAT_EVERY_S / scn.dt)))
        if keep_history and record_every:  # (the scenario checked its own record_every against the budget)
            record_every, why = resources.estimates_every(n_robots=n_robots, dims=dims, steps=n_steps,
                                                          every=record_every, given=given == record_every)
            if why:
                logger.warning("%s", why)
        self.rec_every = record_every if keep_history else 0
        n_rec = n_steps // self.rec_every + 1 if self.rec_every else 0
        self.xhat_rec = np.zeros((n_rec, n_robots, n_robots, dims))
        # fault detection (etswarm.maths.detection): residual norms with the history, alarms always (a sweep's figures)
        self.detect = scn.detection is not None
        self.res_hist = np.full((rows if self.detect else 1, n_robots, n_robots), np.nan)
        self.alarm_hist = np.zeros((n_steps + 1 if self.detect else 1, n_robots), dtype=np.int64)
        self.steps_done = 0

    def kernel_records(self) -> tuple:
        """The records the batch engine's loop keeps in every run, in its argument order."""
        return self.counts, self.last_time, self.est_err, self.cen_err, self.form_err, self.agg

    def kernel_history(self) -> tuple | None:
        """The per-step history the batch engine's loop writes, in its argument order; None without history."""
        if not self.keep_history:
            return None
        return (self.x_hist, self.fired_hist, self.last_hist, self.dn_hist, self.thr_hist, self.rec_every,
                self.xhat_rec, self.missed_hist)

    def recorded_to(self, k_end: int) -> None:
        """Steps ``0 .. k_end-1`` are recorded (the batch engine's loop wrote them)."""
        self.steps_done = k_end

    def record(self, count: int, xs, xhats, fireds, dnorms, thrs) -> None:
        """Record the next ``count`` steps from rows ``0 .. count-1`` of the arrays given: true positions
        ``xs`` (C, N, n) [m], estimates ``xhats`` (C, N, N, n) [m], trigger flags ``fireds`` (C, N), ``‖δ‖``
        and thresholds (C, N) [m]."""
        k0 = self.steps_done
        record_steps(k0, count, self.scn.dt, xs, xhats, fireds, dnorms, thrs, self.last_time, self.s1d,
                     self.scn.offsets, self.x_hist, self.est_err, self.cen_err, self.form_err, self.fired_hist,
                     self.last_hist, self.dn_hist, self.thr_hist, self.rec_every, self.xhat_rec, self.agg)
        self.steps_done = k0 + count

    def warm_up(self) -> None:
        """Load (on a fresh install: compile) the recorder's kernel now, on scratch arrays: a plant that compiled
        it at its first tick would stall the run while the agents wait."""
        n, dims = self.scn.n_robots, self.scn.dims
        one = lambda a: np.zeros((1, *a.shape[1:]), dtype=a.dtype)  # noqa: E731
        record_steps(0, 1, self.scn.dt, np.zeros((1, n, dims)), np.zeros((1, n, n, dims)),
                     np.zeros((1, n), dtype=np.bool_), np.zeros((1, n)), np.zeros((1, n)), self.last_time.copy(),
                     self.s1d, self.scn.offsets, one(self.x_hist), one(self.est_err), one(self.cen_err),
                     one(self.form_err), one(self.fired_hist), one(self.last_hist), one(self.dn_hist),
                     one(self.thr_hist), self.rec_every, np.zeros((1, n, n, dims)), self.agg.copy())

    def set_counts(self, counts) -> None:
        """Broadcasts per robot so far (a distributed run: as the agents report them)."""
        self.counts[:] = counts

    def set_missed(self, k: int, total: int) -> None:
        """Messages that did not get through up to step k (lost, cut or dropped), for the plots."""
        self.missed_hist[k] = total

    def set_detection(self, k: int, robot: int, norms, alarm: int) -> None:
        """0-based agent ``robot``'s residual norms ``norms`` (N,) [m] and alarm at step k, as it reported them
        (a distributed run; rows never reported stay NaN and 0, like an agent that is gone)."""
        self.res_hist[k, robot] = norms
        self.alarm_hist[k, robot] = alarm

    def mark_fired(self, k: int, robot: int) -> None:
        """0-based ``robot`` broadcast at step ``k``, which is recorded already (a realtime report that came
        after the last step)."""
        self.fired_hist[k, robot] = True

    def step_errors(self, k: int):
        """``(centroid, formation, per-agent estimation)`` errors recorded at step k [m]."""
        return self.cen_err[k], self.form_err[k], self.est_err[k]

    def result(self, *, complete: bool, wall_time_s: float, network: dict | None = None,
               missed: bool = False) -> RunResult:
        """The run so far as a :class:`RunResult`; ``missed``: include the lost-message series."""
        n = self.steps_done
        n_rec = (n - 1) // self.rec_every + 1 if n and self.rec_every else 0
        return RunResult(
            scenario=self.scn, design=self.design, t=self.t[:n], x=self.x_hist[:n],
            estimation_error=self.est_err[:n], centroid_error=self.cen_err[:n], formation_error=self.form_err[:n],
            fired=self.fired_hist[:n], last_update=self.last_hist[:n], delta_norm=self.dn_hist[:n],
            threshold=self.thr_hist[:n], xhat_rec=self.xhat_rec[:n_rec], rec_every=self.rec_every,
            steps_done=n, wall_time_s=wall_time_s, complete=complete and n == self.scn.steps + 1,
            aggregates=self.agg.copy(), counts=self.counts.copy(), network=network,
            missed=self.missed_hist[:n].copy() if missed and self.keep_history else None,
            residual=self.res_hist[:n].copy() if self.detect and self.keep_history else None,
            alarm=self.alarm_hist[:n].copy() if self.detect else None,
        )


def diverged(scn, k: int) -> dict:
    """``summary.json``'s ``diverged``: where the run left the scenario's bound (docs/reference/rejections.md)."""
    return {"step": int(k), "t": k * scn.dt, "bound_m": scn.divergence_bound_m,
            "message": f"the run diverged at step {k} (t = {k * scn.dt:g} s): a robot's position left "
                       f"±{scn.divergence_bound_m:g} m (is dt = {scn.dt:g} s too large for forward Euler?)"}
