"""The realtime mode's pure parts: the deadline clock, late inputs, latency figures, late delivery."""

import numpy as np
import pytest

from etswarm.engine import realtime
from etswarm.maths.analysis import design
from etswarm.engine.local import LocalAgent

from conftest import short_thesis


class FakeTime:
    """A clock that only moves when slept on or when work is simulated."""

    def __init__(self):
        self.now = 100.0
        self.slept = []

    def clock(self):
        return self.now

    def sleep(self, s):
        assert s > 0, "the clock must never sleep a non-positive time"
        self.slept.append(s)
        self.now += s


def test_deadlines_accumulate_from_the_start_so_a_late_step_does_not_shift_the_next():
    ft = FakeTime()
    clk = realtime.DeadlineClock(0.01, clock=ft.clock, sleep=ft.sleep)
    t0 = clk.start()
    clk.done(0)
    wakes = []
    for k in range(1, 6):
        clk.wait(k)
        wakes.append(ft.now)
        ft.now += 0.025 if k == 2 else 0.001  # step 2's work overruns by 15 ms
        clk.done(k)
    # steps 1, 2 on time; step 3 is due at t0 + 0.03 but the plant is busy until t0 + 0.045; 4 and 5 on time again
    assert wakes[0] == pytest.approx(t0 + 0.01) and wakes[1] == pytest.approx(t0 + 0.02)
    assert wakes[2] == pytest.approx(t0 + 0.045)
    assert wakes[3] == pytest.approx(t0 + 0.046)  # step 4 is due at t0 + 0.04, step 3's work ended at 0.046
    assert wakes[4] == pytest.approx(t0 + 0.05)  # back on the original grid: no drift
    assert clk.misses == 2  # step 2 ended after step 3 was due; step 3 ended after step 4 was due
    assert clk.worst_late_s == pytest.approx(0.015)
    rep = clk.report()
    assert rep["count"] == 2 and rep["steps"] == 6 and rep["worst_late_ms"] == pytest.approx(15.0)


def test_a_step_that_ends_in_time_is_not_a_miss():
    ft = FakeTime()
    clk = realtime.DeadlineClock(0.002, clock=ft.clock, sleep=ft.sleep)
    clk.start()
    for k in range(1, 100):
        clk.wait(k)
        ft.now += 0.0019
        assert clk.done(k) is False
    assert clk.misses == 0 and len(ft.slept) == 99


def test_an_input_is_late_once_the_plant_has_moved_past_its_step():
    assert not realtime.is_late(7, 7)  # the plant still waits to integrate step 7
    assert realtime.is_late(6, 7)


def test_latency_report_overall_and_per_link():
    a = np.arange(1.0, 101.0)  # 1..100 ms
    b = np.array([0.5, 0.5])
    rep = realtime.latency_report({"2->1": a, "1->2": b})
    assert rep["median"] == pytest.approx(np.median(np.r_[a, b])) and rep["max"] == 100.0
    assert rep["count"] == 102
    assert list(rep["per_link"]) == ["2->1", "1->2"]  # ordered by receiver, then sender
    assert rep["per_link"]["2->1"]["median"] == 50.5 and rep["per_link"]["2->1"]["p99"] == pytest.approx(99.01)
    assert rep["per_link"]["1->2"] == {"median": 0.5, "p99": 0.5, "max": 0.5, "count": 2}
    assert realtime.stats([])["median"] is None


def test_a_broadcast_that_arrives_after_its_usable_step_is_used_at_the_next_step():
    """Realtime: the receiver may already be past a message's step when it arrives; it must not be lost."""
    scn = short_thesis(duration=0.1)
    agent = LocalAgent(scn, 1, design(scn))  # robot 2 hears robot 1
    value = np.full((scn.n_robots, scn.dims), 0.25)
    agent.deliver(5)
    agent.receive(0, 5, 0, value)  # stamped 5, arrives while robot 2 is at step 7
    agent.deliver(7)
    np.testing.assert_array_equal(agent.held[0], value)
    assert agent.held_stamp[0] == 5
    rep = agent.link_report()["1->2"]
    assert rep["delivered"] == 1 and rep["stale"] == 0
