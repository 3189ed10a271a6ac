"""The plant's parts without Zenoh: its clocks, intake, outbox and supervisor behind a fake port of a few lines.

The agents here are :class:`etswarm.engine.local.LocalAgent` s in this process, reading the plant's messages with the
runtime's layouts and answering with its reports, so a lockstep run through the real plant objects must equal
the batch engine bit for bit.
"""

import collections
import time

import numpy as np
import pytest

from etswarm.engine import batch, realtime
from etswarm.maths import graph as graphs
from etswarm.wire import layout, schema as wire
from etswarm.maths.analysis import design
from etswarm.engine.local import LocalAgent
from sim_server import plant as plant_mod

from conftest import THESIS, short_thesis


class FakePort:
    """The plant's port: what it sends, in order, and whether each agent's state key has a subscriber."""

    def __init__(self):
        self.sent = collections.deque()  # (0-based agent, payload)
        self.control = []
        self.reachable = True

    def put_state(self, i, payload):
        self.sent.append((i, payload))

    def put_control(self, payload):
        self.control.append(payload)

    def reaches(self, i):
        return self.reachable


def make_plant(scn, *extra, mode="lockstep"):
    args = plant_mod.parse_args([str(THESIS), "--run", "unit", "--quiet", "--mode", mode, *extra])
    port = FakePort()
    return plant_mod.Plant(plant_mod.Options.of(args), scn, design(scn), port=port), port


class Agents:
    """N in-process agents answering the plant's messages as agent processes do (lockstep)."""

    def __init__(self, scn, plant):
        self.scn, self.plant = scn, plant
        dsg = design(scn)
        self.local = [LocalAgent(scn, i, dsg) for i in range(scn.n_robots)]
        self.out = [graphs.out_neighbours(scn.adjacency, i) for i in range(scn.n_robots)]
        self.report = {k: layout.input_layout(k, scn.n_robots, scn.dims) for k in ("init", "input")}
        self.seq = [0] * scn.n_robots
        self.gone = set()

    def answer(self, i, payload):
        scn, a = self.scn, self.local[i]
        lay = self.plant.outbox.lay_state[i]
        values = lay.match(payload)
        if values is not None:
            kind, k, x, final = "state", values[1], np.frombuffer(values[3]), False
        else:
            msg = wire.decode(payload)
            kind, k, x, final = msg.kind, msg.step, msg.arrays.get("x"), msg.meta.get("final", False)
        if kind == "init":
            self._reply(i, "init", k, np.zeros(scn.dims), a.trigger(k, x), k)
        elif kind == "state" and not final:
            u, fired = a.tick(k, x)
            self._reply(i, "input", k, u, fired, k + 1)
        elif kind == "state":  # its agent dies before step k+1 (a crash fault): no trigger for k+1
            a.deliver(k)
            u = a.step(k, x)
            a.dnorm[0] = a.thr[0] = 0.0
            self._reply(i, "input", k, u, False, None)
            self.gone.add(i)
        elif kind == "stop":
            a.deliver(k)

    def _reply(self, i, kind, k, u, fired, stamp):
        a = self.local[i]
        payload = self.report[kind].encode(i + 1, k, self.seq[i], u, a.xhat[0], a.broadcasts, fired, a.missed(),
                                           a.dnorm[0], a.thr[0])
        self.seq[i] += 1
        self.plant.on_input(i + 1, payload)
        if fired:
            for o in self.out[i]:
                if int(o) not in self.gone:
                    self.local[o].receive(i, stamp, a.broadcasts - 1, a.xhat[0].copy())


def run_in_process(scn, plant, port):
    """Start the plant and answer every message it sends until its last step is recorded."""
    agents = Agents(scn, plant)
    for r in range(1, scn.n_robots + 1):
        with plant.run.lock:
            plant.sup.on_alive(r, True)
    plant.start()
    while port.sent:
        i, payload = port.sent.popleft()
        if i not in agents.gone:
            agents.answer(i, payload)
    return agents


@pytest.mark.parametrize("kind,noisy", [("estimation_error", False), ("always", False), ("lyapunov", False),
                                        ("estimation_error", True), ("lyapunov", True)])
def test_the_lockstep_clock_equals_the_batch_engine(kind, noisy):
    """(With noise: the agents measure and the plant actuates with the batch engine's draws, docs/how-it-is-computed.md.)"""
    scn = short_thesis(0.3, trigger=kind, set={"noise.position_std": 0.02, "noise.input_std": 0.05} if noisy else {})
    plant, port = make_plant(scn)
    run_in_process(scn, plant, port)
    assert plant.run.phase == "bye"  # every tick done, the stop sent
    res, extra, _ = plant.close(complete=True, wall_s=1.0)
    ref = batch.simulate(scn)
    assert res.complete and res.steps_done == scn.steps + 1
    np.testing.assert_array_equal(res.x, ref.x)
    np.testing.assert_array_equal(res.fired, ref.fired)
    np.testing.assert_array_equal(res.estimation_error, ref.estimation_error)
    assert res.counts.tolist() == ref.counts.tolist()
    assert extra["messages"]["state_published"] == scn.n_robots * (scn.steps + 2)  # init, K ticks, stop
    assert extra["messages"]["input_published"] == scn.n_robots * (scn.steps + 1)


@pytest.mark.parametrize("policy", ["hold", "last"])
def test_a_crashed_robot_follows_its_policy_as_in_the_batch_engine(policy):
    scn = short_thesis(0.4, set={"faults": f'[{{kind = "crash", robot = 3, at = 0.1, policy = "{policy}"}}]'})
    plant, port = make_plant(scn)
    agents = run_in_process(scn, plant, port)
    assert agents.gone == {2}
    res, _, _ = plant.close(complete=True, wall_s=1.0)
    ref = batch.simulate(scn)
    np.testing.assert_array_equal(res.x, ref.x)
    np.testing.assert_array_equal(res.fired, ref.fired)
    k0 = int(round(0.1 / scn.dt))
    moved = np.abs(np.diff(res.x[k0:, 2], axis=0)).max()
    assert (moved == 0.0) == (policy == "hold")  # held still, or kept going with its last input


def test_a_tick_waits_for_every_report_and_refuses_stale_ones():
    scn = short_thesis(0.05)
    plant, port = make_plant(scn)
    for r in range(1, 5):
        with plant.run.lock:
            plant.sup.on_alive(r, True)
    plant.start()
    assert [i for i, _ in port.sent] == [0, 1, 2, 3]  # init to each agent
    port.sent.clear()
    rep = layout.input_layout("init", 4, 2)
    zeros = np.zeros(2), np.zeros((4, 2))
    for r in (1, 2, 3):
        plant.on_input(r, rep.encode(r, 0, 0, *zeros, 0, False, 0, 0.0, 0.0))
    assert not port.sent and plant.run.phase == "init"
    plant.on_input(4, rep.encode(4, 7, 0, *zeros, 0, False, 0, 0.0, 0.0))  # not this step: stale
    assert plant.intake.rejected == {"stale": 1} and not port.sent
    plant.on_input(4, rep.encode(3, 0, 0, *zeros, 0, False, 0, 0.0, 0.0))  # robot 3's report on robot 4's key
    assert plant.intake.rejected["sender_mismatch"] == 1 and not port.sent
    plant.on_input(4, rep.encode(4, 0, 0, *zeros, 2, True, 0, 0.0, 0.0))  # two broadcasts in one step: no
    assert plant.intake.rejected["out_of_range"] == 1 and not port.sent
    plant.on_input(4, rep.encode(4, 0, 0, *zeros, 1, True, 0, 0.0, 0.0))
    assert plant.run.phase == "input" and len(port.sent) == 4  # all in: tick 0 goes out
    state = plant.outbox.lay_state[1].match(port.sent[1][1])
    assert state[1] == 0 and list(state[4:]) == [0]  # robot 2 hears robot 1, which has broadcast 0 times
    state = plant.outbox.lay_state[0].match(port.sent[0][1])
    assert list(state[4:]) == [1]  # robot 1 hears robot 4: 1 broadcast so far


def _supervised(scn, **kw):
    plant, port = make_plant(scn, *kw.pop("args", ()))
    for r in range(1, scn.n_robots + 1):
        with plant.run.lock:
            plant.sup.on_alive(r, True)
    plant.start()
    return plant, port


def test_an_agent_that_dies_ends_the_run_naming_it():
    plant, _ = _supervised(short_thesis(0.05))
    with plant.run.lock:
        plant.sup.on_alive(2, False)
    assert plant.run.phase == "failed" and plant.run.missing == [2]
    assert "agent 2 died" in plant.run.error


def test_a_scheduled_crash_is_no_failure_and_its_successor_is_asked_for():
    scn = short_thesis(0.3, set={"faults": '[{kind = "crash", robot = 3, at = 0.0, restart = 0.2}]'})
    plant, _ = _supervised(scn, args=("--agent-commands", '{"3": ["true"]}'))
    with plant.run.lock:
        plant.sup.on_alive(3, False)
    assert plant.run.phase == "init" and plant.run.error is None
    assert plant.sup.crash_seen == {3: 0} and plant.sup.spawn_queue == [3] and plant.run.wake.is_set()


def test_a_silent_agent_is_named_after_the_timeout():
    plant, _ = _supervised(short_thesis(0.05), args=("--agent-timeout", "0.5"))
    rep = layout.input_layout("init", 4, 2)
    for r in (1, 2, 4):
        plant.on_input(r, rep.encode(r, 0, 0, np.zeros(2), np.zeros((4, 2)), 0, False, 0, 0.0, 0.0))
    with plant.run.lock:
        plant.sup.check_lockstep(time.monotonic(), plant.reports.got, plant.intake.finals)
    assert plant.run.error is None  # not yet
    with plant.run.lock:
        plant.sup.check_lockstep(time.monotonic() + 1.0, plant.reports.got, plant.intake.finals)
    assert plant.run.missing == [3] and "agent 3 stopped answering at step 0" in plant.run.error


def test_a_failure_names_the_culprit_with_its_evidence():
    """What an agent told the plant while the run went on (its rejections, the broadcast it waits for) is in
    the error that names it."""
    plant, _ = _supervised(short_thesis(0.05), args=("--agent-timeout", "0.5"))
    status = wire.encode("status", 3, 0, 0, rejected={"2": {"gap": 55}, "plant": {"stale": 2}},
                         waiting_for={"robot": 2, "broadcast": 7, "heard": 6, "step": 0, "for_s": 1.5})
    plant.on_input(3, status)
    forged = wire.encode("status", 3, 0, 0, rejected={"2": {"not a reason": 1}})
    plant.on_input(3, forged)  # checked like any message: rejected, the first status stays
    assert plant.intake.rejected == {"malformed": 1}
    with plant.run.lock:
        plant.sup.check_lockstep(time.monotonic() + 1.0, plant.reports.got, plant.intake.finals)
    err = plant.run.error
    assert "agents [1, 2, 3, 4] stopped answering at step 0" in err
    assert "agent 3: it had rejected 57 messages (gap 55 from robot 2, stale 2 from the plant)" in err
    assert "waiting for robot 2's broadcast #7 at step 0 (it had heard 6 of them)" in err
    assert "the plant rejected 1 messages on its input key" in err


class FakeTime:
    """A clock that moves only when slept on (it starts at the real monotonic time, as the plant's
    supervision reads that)."""

    def __init__(self):
        self.now = time.monotonic()

    def clock(self):
        return self.now

    def sleep(self, s):
        self.now += s


def test_the_realtime_clock_applies_the_newest_input_and_counts_late_ones():
    scn = short_thesis(0.01)  # 10 steps
    plant, port = make_plant(scn, mode="realtime")
    ft = FakeTime()
    plant.clock.clock = realtime.DeadlineClock(scn.dt, clock=ft.clock, sleep=ft.sleep)
    for r in range(1, 5):
        with plant.run.lock:
            plant.sup.on_alive(r, True)
    plant.start()
    init = layout.input_layout("init", 4, 2)
    for r in range(1, 5):
        plant.on_input(r, init.encode(r, 0, 0, np.zeros(2), np.zeros((4, 2)), 0, False, 0, 0.0, 0.0))
    # robot 1 reports an input of (1, 0) m/s for step 0 at once; then nobody reports again
    plant.clock.ready.wait(1)
    u = np.array([1.0, 0.0])
    orig_wait = plant.clock.clock.wait

    def wait(k):  # robot 2's report of step 0 arrives once the plant is at step 3: late
        if k == 1:
            plant.on_input(1, layout.input_layout("input", 4, 2).encode(1, 0, 1, u, np.zeros((4, 2)), 0, False, 0,
                                                                         0.0, 0.0))
        if k == 3:
            plant.on_input(2, layout.input_layout("input", 4, 2).encode(2, 0, 1, np.zeros(2), np.zeros((4, 2)), 0,
                                                                         False, 0, 0.0, 0.0))
        return orig_wait(k)

    plant.clock.clock.wait = wait
    plant.clock.run_loop()
    assert plant.run.phase == "bye"
    np.testing.assert_allclose(plant.run.x[0], scn.x0[0] + 10 * scn.dt * u)  # applied at every step from step 1
    np.testing.assert_array_equal(plant.run.x[1:], scn.x0[1:])
    assert plant.clock.late.tolist() == [0, 1, 0, 0]
