"""The shared medium inside a batch run (etswarm.network.medium): the accounting adds up, the default is
unchanged, the medium agrees with the link model where they must be the same, and a saturated medium in a run
gives the closed forms of etswarm.network.channel."""

import json
import subprocess

import numpy as np
import pytest

import e2e
import etswarm
from etswarm.network import channel as ch
from etswarm.network import medium

SHARED = {"channel.kind": "shared"}


def _run(mac, bitrate, trigger="estimation_error", **kw):
    return etswarm.simulate("thesis", trigger=trigger, **SHARED, **{"channel.mac": mac, "channel.bitrate_bps": bitrate},
                            **kw)


def _identity(acc):
    for name, row in [*acc["links"].items(), ("totals", acc["totals"])]:
        assert medium.unaccounted(row) == 0, (name, row)
        assert row["sent"] == sum(row[o] for o in medium.OUTCOMES)


@pytest.mark.parametrize("mac", ["slotted_aloha", "csma", "tdma"])
@pytest.mark.parametrize("bitrate", [0.5e6, 4e6, 24e6])
def test_every_frame_is_counted_once_on_every_link(mac, bitrate):
    run = _run(mac, bitrate, duration=3.0)
    acc = run.summary["network"]
    _identity(acc)
    # every broadcast is a frame on the sender's one out-link of the ring
    assert acc["totals"]["sent"] == run.summary["broadcasts_total"]
    ch_ = run.summary["channel"]
    assert sum(ch_["frames_sent"]) == int(run.channel_frames.sum())  # (the summary and the series agree)
    T, dt = ch_["frame_airtime_s"], 1e-3
    busy_s = run.channel_busy.sum() * dt
    # frames that start together share their airtime, and the last may run past the end: at most the frames' airtime
    assert busy_s <= sum(ch_["airtime_s"]) + 1e-9
    if mac == "tdma":  # one robot a slot: no collisions, and the busy time is every frame's airtime
        assert acc["totals"]["collided"] == 0
        assert busy_s == pytest.approx(sum(ch_["airtime_s"]), abs=T + 1e-9)


def test_the_default_is_the_link_model_unchanged():
    a = etswarm.simulate("thesis", duration=2.0)
    b = etswarm.simulate("thesis", duration=2.0, **{"channel.kind": "links", "channel.mac": "tdma"})
    assert np.array_equal(a.x, b.x) and np.array_equal(a.fired, b.fired)
    assert "channel" not in a.summary and not hasattr(a, "channel_busy")


def test_a_fast_tdma_medium_is_the_link_model_with_one_step_of_delay():
    """Every frame fits in its robot's slot within the step, none is lost: each broadcast stamped k is held
    from step k + 1, as the link model does with delay_steps = 1 (an independent implementation)."""
    a = _run("tdma", 24e6)
    b = etswarm.simulate("thesis", **{"network.delay_steps": 1})
    assert a.summary["network"]["totals"]["delivered"] == a.summary["broadcasts_total"]
    assert np.array_equal(a.x, b.x) and np.array_equal(a.fired, b.fired)
    assert np.array_equal(a.estimation_error, b.estimation_error)


def test_a_slow_medium_supersedes_and_the_team_still_converges_slower():
    fast, slow = _run("csma", 24e6), _run("csma", 0.5e6)
    assert slow.summary["network"]["totals"]["superseded"] > 10 * max(1, fast.summary["network"]["totals"]["superseded"])
    assert slow.estimation_error[-1].max() > fast.estimation_error[-1].max()
    assert slow.summary["channel"]["busy_fraction"] > 0.9 > fast.summary["channel"]["busy_fraction"]


def test_the_same_run_is_the_same_every_time():
    a, b = _run("slotted_aloha", 2e6, duration=2.0), _run("slotted_aloha", 2e6, duration=2.0)
    assert np.array_equal(a.x, b.x) and a.summary["network"] == b.summary["network"]
    c = _run("slotted_aloha", 2e6, duration=2.0, seed=7)
    assert c.summary["network"] != a.summary["network"]


def _saturated_throughput(run):
    """The fraction of the run's time the medium carried a frame that got through (each frame has one receiver
    on the ring, and every robot is in every robot's range)."""
    T = run.summary["channel"]["frame_airtime_s"]
    good = int(run.channel_frames.sum() - run.channel_collided.sum())
    return good * T / run.t[-1]


@pytest.mark.parametrize("p", [0.1, 0.25, 0.4])
def test_a_saturated_aloha_medium_in_a_run_is_finite_population_theory(p):
    # the always trigger at 0.25 Mbit/s: a frame (6 ms) is longer than a step, so every robot always has one
    run = _run("slotted_aloha", 0.25e6, trigger="always", duration=60.0, **{"channel.p": p})
    assert _saturated_throughput(run) == pytest.approx(ch.aloha_throughput(4, p), rel=0.03)
    started = run.channel_frames.sum()
    assert run.channel_collided.sum() / started == pytest.approx(ch.aloha_collision(4, p), rel=0.05)


@pytest.mark.parametrize("cw", [8, 16, 32])
def test_a_saturated_csma_medium_in_a_run_is_bianchis_model(cw):
    run = _run("csma", 0.25e6, trigger="always", duration=60.0, **{"channel.cw": cw})
    T = run.summary["channel"]["frame_airtime_s"]
    s, coll = ch.bianchi(4, cw, T, 20e-6, 50e-6)
    assert _saturated_throughput(run) == pytest.approx(s, rel=0.05)
    assert run.channel_collided.sum() / run.channel_frames.sum() == pytest.approx(coll, rel=0.1)


def test_range_out_of_reach_links_are_counted_and_a_wide_range_changes_nothing():
    wide = _run("csma", 4e6, duration=2.0, **{"channel.range_m": 1e6})
    none = _run("csma", 4e6, duration=2.0)
    assert np.array_equal(wide.x, none.x) and wide.summary["network"] == none.summary["network"]
    near = _run("csma", 4e6, duration=2.0, **{"channel.range_m": 0.8})
    acc = near.summary["network"]
    _identity(acc)
    # robots start 0.5-1.3 m apart: some frames do not reach their receiver, and the others still do
    assert acc["totals"]["out_of_range"] > 0 and acc["totals"]["delivered"] > 0


def test_a_shared_run_writes_its_channel_series_and_summary(tmp_path):
    proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", "--set", 'channel.kind="shared"', "--set",
                           "duration=1.0", "--out", "r", "--quiet", "--no-rerun"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    ts = np.load(tmp_path / "r" / "timeseries.npz")
    assert ts["channel_busy"].shape == ts["t"].shape and (ts["channel_busy"] >= 0).all()
    assert (ts["channel_busy"] <= 1 + 1e-9).all() and ts["channel_frames"].sum() > 0
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["channel"]["mac"] == "csma" and 0 < summary["channel"]["busy_fraction"] < 1
    _identity(summary["network"])
    assert (tmp_path / "r" / "plots" / "channel.png").exists()


def test_an_impossible_shared_run_is_one_line(tmp_path):
    for sets, words in ((['channel.kind="shared"', 'channel.mac="tdma"', "channel.tdma_slot_s=1e-6"],
                         "shorter than a frame's airtime"),
                        (['channel.kind="shared"', "network.loss=0.1"], "give no [network]")):
        args = [a for s in sets for a in ("--set", s)]
        proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", *args, "--out", "r", "--quiet"],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "r").exists()


def test_a_sweep_takes_channel_keys_and_gives_each_points_run():
    sets = ['channel.kind="shared"', "duration=1.0"]
    table = etswarm.sweep("thesis", {"channel.bitrate_bps": [0.5e6, 8e6]}, overrides=sets)
    for row in table.rows:
        one = etswarm.simulate("thesis", overrides=sets + [f"channel.bitrate_bps={row['channel.bitrate_bps']}"])
        assert row["broadcasts"] == one.summary["broadcasts_total"]
        assert row["final_estimation_error"] == pytest.approx(float(one.estimation_error[-1].max()), rel=1e-12)
    slow, fast = table.rows
    assert slow["final_estimation_error"] > fast["final_estimation_error"]
