"""The shared medium inside a batch run (etswarm.network.medium): the accounting adds up, the default is
unchanged, the medium agrees with the link model where they must be the same, and a saturated medium in a run
gives the closed forms of etswarm.network.channel."""

import json
import math
import os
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


# ----------------------------------------------------------------------------- propagation

LOSS = {"channel.path_loss.exponent": 3.0, "channel.path_loss.reference_db": 40.0, "channel.tx_power_dbm": 0.0,
        "channel.noise_dbm": -60.0}


def test_bpsk_packet_error_is_the_textbook_curve():
    # BPSK over AWGN: BER = Q(sqrt(2 Eb/N0)); 9.6 dB gives about 1e-5, 0 dB 0.0786 (Proakis)
    assert medium.packet_error(10 ** 0.96, 1) == pytest.approx(1.0e-5, rel=0.05)
    assert medium.packet_error(1.0, 1) == pytest.approx(0.0786, rel=0.01)
    ber = 0.5 * math.erfc(math.sqrt(10 ** 0.8))
    assert medium.packet_error(10 ** 0.8, 1500) == pytest.approx(1 - (1 - ber) ** 1500, rel=1e-9)
    assert medium.packet_error(1e-12, 100) == pytest.approx(1 - 0.5 ** 100)


def test_path_loss_without_shadowing_or_interference_is_a_disc_of_its_range():
    """TDMA (one sender at a time): a frame is received where its SNR is above the threshold, inside the
    distance d where tx − PL(d) − noise = threshold, exactly the disc of that radius (bit errors out of the way:
    a 20 dB threshold leaves a BPSK frame ~1e-40 of error)."""
    thr = 20.0
    d_max = 10 ** ((0.0 - (-60.0) - thr - 40.0) / 30.0)  # 1.0 m
    sets = {"channel.sinr_threshold_db": thr, **LOSS}
    loss = _run("tdma", 4e6, duration=4.0, **sets)
    disc = _run("tdma", 4e6, duration=4.0, **{"channel.range_m": d_max})
    assert loss.summary["network"]["totals"]["out_of_range"] > 0
    assert np.array_equal(loss.x, disc.x) and loss.summary["network"] == disc.summary["network"]


def _flat(snr_db, **kw):
    """A path loss that does not depend on distance: every frame arrives at ``snr_db`` over the noise."""
    return {"channel.path_loss.exponent": 1e-9, "channel.path_loss.reference_db": 60.0 - snr_db,
            "channel.tx_power_dbm": 0.0, "channel.noise_dbm": -60.0, **kw}


def test_bit_errors_corrupt_the_fraction_bpsk_says():
    run = _run("tdma", 24e6, **_flat(8.0, **{"channel.sinr_threshold_db": 5.0}))
    acc = run.summary["network"]["totals"]
    _identity(run.summary["network"])
    bits = 8 * (run.summary["channel"]["frame_airtime_s"] * 24e6 / 8)
    per = 1 - (1 - 0.5 * math.erfc(math.sqrt(10 ** 0.8))) ** bits
    got = acc["corrupted"] / (acc["corrupted"] + acc["delivered"])
    n = acc["corrupted"] + acc["delivered"]
    assert got == pytest.approx(per, abs=4 * math.sqrt(per * (1 - per) / n))


def test_shadowing_loses_the_frames_a_normal_tail_says():
    # mean SNR 10 dB, threshold 12 dB, shadowing 4 dB: a frame is heard with probability Q(2 / 4)
    run = _run("tdma", 24e6, **_flat(10.0, **{"channel.sinr_threshold_db": 12.0, "channel.path_loss.shadowing_db": 4.0,
                                             "channel.modulation": "none"}))
    acc = run.summary["network"]["totals"]
    _identity(run.summary["network"])
    heard = acc["delivered"] / (acc["delivered"] + acc["out_of_range"])
    p = 0.5 * math.erfc(0.5 / math.sqrt(2))
    assert heard == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / (acc["delivered"] + acc["out_of_range"])))


def test_a_strong_frame_survives_a_weaker_one_in_its_slot():
    """The capture effect: on slotted ALOHA, a frame that starts with another one in its slot is lost on the
    disc model at every receiver in range of both, but with path loss it is still received where its SINR is
    above the threshold (its sender much nearer than the other)."""
    common = {"channel.modulation": "none", "channel.p": 0.5}
    loss = _run("slotted_aloha", 1e6, trigger="always", duration=6.0,
                **{**common, **LOSS, "channel.noise_dbm": -90.0, "channel.sinr_threshold_db": 3.0})
    disc = _run("slotted_aloha", 1e6, trigger="always", duration=6.0, **common)

    def lost(run):
        acc = run.summary["network"]["totals"]
        _identity(run.summary["network"])
        assert acc["out_of_range"] == 0  # (the noise floor is far below every frame)
        return acc["collided"] / (acc["collided"] + acc["delivered"])

    # the disc model loses a frame whenever another starts in its slot: 1 - (1 - p)^(N-1) = 0.875
    assert lost(disc) == pytest.approx(1 - 0.5 ** 3, abs=0.03)
    assert lost(loss) < lost(disc) - 0.05


def test_range_and_path_loss_together_is_one_line(tmp_path):
    proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", "--set", 'channel.kind="shared"', "--set",
                           "channel.range_m=2", "--set", "channel.path_loss.exponent=3", "--out", "r", "--quiet"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and "not both" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_range_that_leaves_links_out_of_reach_is_warned_per_link(tmp_path):
    proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", "--set", 'channel.kind="shared"', "--set",
                           "channel.range_m=1.2", "--set", "duration=0.2", "--out", "r", "--quiet", "--no-plots",
                           "--no-rerun"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if ln.startswith("etswarm: warning: link ")]
    # the formation's sides are 1.5 m: all four ring links are beyond 1.2 m once the team holds it
    assert sorted(ln.split(":")[2].strip() for ln in warned) == ["link 1 -> 2", "link 2 -> 3", "link 3 -> 4",
                                                                  "link 4 -> 1"]
    assert all("in formation" in ln for ln in warned)


def test_the_recording_of_a_shared_run_shows_the_channel_and_no_link_model_fates(tmp_path):
    from test_rerun import Recording

    proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", "--set", 'channel.kind="shared"', "--set",
                           "duration=1.0", "--out", "r", "--quiet", "--no-plots", "--wait"], capture_output=True,
                          text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rec = Recording(tmp_path / "r" / "recording.rrd")
    frames = rec.rows["errors/centroid"]
    assert rec.rows["channel/busy"] == frames and rec.rows["channel/collided_per_s"] == frames
    assert not [e for e in rec.rows if e.startswith("world/network/messages")]
    assert rec.rows["world/network/links"] == frames


# ----------------------------------------------------------------------------- a launched run: the plant arbitrates


@pytest.mark.parametrize("sets", [
    ['channel.mac="csma"', "channel.bitrate_bps=1e6"],
    ['channel.mac="slotted_aloha"', "channel.bitrate_bps=2e6", "channel.p=0.3"],
    ['channel.mac="tdma"', "channel.bitrate_bps=0.5e6", "channel.queue=3"],
    # path loss with shadowing and bit errors: every stream of the medium drawn
    ['channel.mac="csma"', "channel.bitrate_bps=4e6", "channel.path_loss.exponent=3.0",
     "channel.path_loss.reference_db=40", "channel.path_loss.shadowing_db=4", "channel.tx_power_dbm=0",
     "channel.noise_dbm=-55", "channel.sinr_threshold_db=6"],
])
def test_a_lockstep_launch_on_a_shared_channel_equals_the_batch_engine(tmp_path, sets):
    """The plant arbitrates the medium (it knows where the robots are and who fired); the estimates travel agent
    to agent over Zenoh and each agent holds a frame only when, and at the step, the plant says the medium
    delivered it: positions, decisions, the channel's series and every counter equal the batch engine's."""
    run_id = f"med{os.getpid()}{len(sets)}"
    sets = ['channel.kind="shared"', "duration=1.5", *sets]
    args = [a for s in sets for a in ("--set", s)]
    proc = e2e.run_launch(tmp_path / "run", run_id, *args)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    batch = etswarm.simulate("thesis", overrides=sets)
    assert np.array_equal(ts["x"], batch.x) and np.array_equal(ts["fired"], batch.fired)
    assert np.array_equal(ts["estimation_error"], batch.estimation_error)
    for k in ("channel_busy", "channel_frames", "channel_collided"):
        assert np.array_equal(ts[k], batch.arrays[k]), k
    assert summary["network"] == batch.summary["network"] and summary["channel"] == batch.summary["channel"]
    _identity(summary["network"])
    assert summary["network"]["totals"]["delivered"] > 0
    e2e.assert_no_process_left(run_id)


def test_a_launch_on_real_hosts_with_a_shared_channel_is_one_line(tmp_path):
    proc = subprocess.run([*e2e.ETSWARM.split(), "launch", "thesis", "--set", 'channel.kind="shared"', "--hosts", "2",
                           "--out", "r"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and "--hosts" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "r").exists()


def test_a_realtime_launch_runs_the_medium_on_the_wall_clock(tmp_path):
    """The plant steps the medium at each wall-clock step with the broadcasts reported since the last one;
    an agent holds a frame the medium delivered as soon as its broadcast is there (it may come after the
    tick). No equality with the batch engine (the wall clock decides), but every broadcast reaches the
    medium, every frame is counted once, and the team does about as well as in the batch engine."""
    run_id = f"medrt{os.getpid()}"
    sets = ['channel.kind="shared"', "duration=3.0", "dt=0.002"]
    proc = e2e.run_launch(tmp_path / "run", run_id, *[a for s in sets for a in ("--set", s)], "--mode", "realtime",
                          "--no-rerun")
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True
    acc = summary["network"]["totals"]
    _identity(summary["network"])
    # every broadcast reached the medium, but those its agents reported after the last step (behind the clock)
    late = summary["channel"]["broadcasts_after_the_last_step"]
    assert acc["sent"] + late == summary["broadcasts_total"] and acc["delivered"] > acc["sent"] // 2
    assert ts["channel_busy"].shape == ts["t"].shape and 0 < summary["channel"]["busy_fraction"] < 1
    batch = etswarm.simulate("thesis", overrides=sets)
    assert ts["estimation_error"][-1].max() < 2 * batch.estimation_error[-1].max() + 0.05
    e2e.assert_no_process_left(run_id)


def test_a_launched_shared_run_records_the_channel_live(tmp_path):
    from test_rerun import Recording

    run_id = f"medrr{os.getpid()}"
    sets = ['channel.kind="shared"', "duration=1.0"]
    proc = e2e.run_launch(tmp_path / "run", run_id, *[a for s in sets for a in ("--set", s)], "--save",
                          str(tmp_path / "run.rrd"))
    assert proc.returncode == 0, proc.stderr
    rec = Recording(tmp_path / "run.rrd")
    frames = rec.rows["errors/centroid"]
    assert frames > 10 and rec.rows["channel/busy"] == frames and rec.rows["channel/collided_per_s"] == frames
    assert not [e for e in rec.rows if e.startswith("world/network/messages")]


def test_a_longer_queue_sends_older_news():
    one = _run("csma", 0.5e6, trigger="always", duration=4.0)
    eight = _run("csma", 0.5e6, trigger="always", duration=4.0, **{"channel.queue": 8})
    for run in (one, eight):
        _identity(run.summary["network"])
    a, b = one.summary["network"]["totals"], eight.summary["network"]["totals"]
    # as many frames go on air (the medium is saturated either way), fewer are superseded...
    assert b["superseded"] < a["superseded"] and b["in_flight_at_end"] > a["in_flight_at_end"]
    # ...and what arrives is older: the estimates are worse
    assert eight.estimation_error[-1].max() > one.estimation_error[-1].max()
