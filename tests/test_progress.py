"""The progress bar of long runs (etswarm.app.progress): fed every step, it shows the step it counts."""

import io

import pytest

from etswarm.app import progress


@pytest.fixture
def clock(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: now[0])
    return now


def _bar(out, dt):
    bar = progress.Progress(dt=dt, unit="ticks", delay_s=0, stream=out)
    bar.bar.mininterval = 0  # (tqdm's own redraw limit, on the real clock: every taken call is drawn)
    return bar


def test_the_line_shows_the_simulated_time_of_the_tick_it_counts(clock):
    """A slow team (8 ticks a second): the line drawn at tick 300 says t = 3.00 s, not the tick before's."""
    out = io.StringIO()
    bar = _bar(out, dt=0.01)
    for k in range(1, 301):
        clock[0] += 0.125
        bar(k, 1001)
    last = out.getvalue().split("\r")[-1]
    assert "300/1001" in last and "t = 3.00 s" in last, last


def test_calls_closer_than_a_tenth_of_a_second_are_skipped_but_the_last_is_taken(clock):
    out = io.StringIO()
    bar = _bar(out, dt=0.001)
    taken = 0
    for k in range(1, 1001):  # 1 ms a call: one second
        clock[0] += 0.001
        before = bar.bar.n
        bar(k, 2000)
        taken += bar.bar.n != before
    assert 9 <= taken <= 11
    clock[0] += 0.001
    bar(2000, 2000)  # the end, however soon
    assert bar.bar.n == 2000 and "t = 2.00 s" in out.getvalue().split("\r")[-1]
