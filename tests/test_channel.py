"""The shared medium on its own (docs/guide/channel.md): simulated slotted ALOHA, CSMA and TDMA against their
closed forms (finite-population ALOHA, Bianchi's model with one backoff stage, TDMA's occupancy), and
``etswarm channel``'s files."""

import csv
import subprocess

import numpy as np
import pytest

import e2e
from etswarm.network import channel as ch

FRAME = 700  # bytes


@pytest.mark.parametrize("n", [5, 10, 20])
@pytest.mark.parametrize("p", [0.02, 0.05, 0.1, 0.2])
def test_slotted_aloha_is_finite_population_theory(n, p):
    med = ch.Medium("slotted_aloha", 1e6, FRAME)
    m = ch.simulate(med, n, p, frames=400_000, seed=n)
    s, coll = ch.aloha_throughput(n, p), ch.aloha_collision(n, p)
    assert m.throughput == pytest.approx(s, rel=0.03)
    assert m.collision_probability == pytest.approx(coll, rel=0.03, abs=0.005)
    # a backlogged station's frame waits a geometric number of slots: mean 1 / (p (1 - p)^(N-1)) for those
    # that get through (a collided one is not retried), here the slots up to its own success
    assert len(m.delays_s) == m.received and m.received == pytest.approx(s * 400_000, rel=0.03)


@pytest.mark.parametrize("n", [5, 10, 20])
@pytest.mark.parametrize("cw", [16, 32, 64])
def test_saturated_broadcast_csma_is_bianchis_model(n, cw):
    med = ch.Medium("csma", 1e6, FRAME, cw=cw, slot_s=20e-6, difs_s=50e-6)
    m = ch.simulate(med, n, None, frames=100_000, seed=n + cw)
    s, coll = ch.bianchi(n, cw, med.airtime_s, 20e-6, 50e-6)
    assert m.throughput == pytest.approx(s, rel=0.05)
    assert m.collision_probability == pytest.approx(coll, rel=0.05)


def test_bianchis_closed_form_by_hand():
    """τ = 2/(cw+1) = 0.2 for cw = 9; N = 2: P_tr = 0.36, P_s = 2·0.2·0.8/0.36, S = 0.32 T / (0.64 σ + 0.36 (T + D))."""
    s, coll = ch.bianchi(2, 9, 1.0, 0.1, 0.5)
    assert s == pytest.approx(0.32 / (0.64 * 0.1 + 0.36 * 1.5))
    assert coll == pytest.approx(0.2)


@pytest.mark.parametrize("n,load", [(5, None), (5, 0.05), (20, 0.01), (20, 0.05)])
def test_tdma_has_no_collisions_and_its_occupancy(n, load):
    med = ch.Medium("tdma", 1e6, FRAME, tdma_slot_s=2 * 8 * FRAME / 1e6)  # slots twice a frame's airtime
    m = ch.simulate(med, n, load, frames=200_000, seed=3)
    assert m.collision_probability == 0.0
    assert m.throughput == pytest.approx(ch.tdma_throughput(n, load, med.airtime_s, med.tdma_slot), rel=0.03)
    if load is None:  # saturated: each frame waits one round, its own slot's airtime included
        later = m.delays_s[n:]  # (the first round's frames all arrived at the start)
        assert later == pytest.approx(np.full(len(later), (n - 1) * med.tdma_slot + med.airtime_s))


def test_csma_under_a_light_load_supersedes_and_waits_little():
    med = ch.Medium("csma", 1e6, FRAME, cw=32)
    light, heavy = (ch.simulate(med, 10, p, frames=50_000, seed=1) for p in (0.0005, 0.05))
    assert light.collision_probability < heavy.collision_probability
    assert light.superseded < heavy.superseded and heavy.superseded > 0
    assert light.delays_s.mean() < heavy.delays_s.mean()


def _channel(tmp_path, *args):
    return subprocess.run([*e2e.ETSWARM.split(), "channel", "thesis", *args], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)


def test_etswarm_channel_writes_the_table_and_the_figure_against_theory(tmp_path):
    from PIL import Image

    proc = _channel(tmp_path, "--set", 'channel.mac="slotted_aloha"', "--stations", "10",
                    "--load", "0.02,0.05,0.1,0.2", "--out", "ch")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((tmp_path / "ch" / "channel.csv").read_text().splitlines()))
    assert list(rows[0])[:6] == ["load", "throughput", "collision_probability", "mean_delay_s", "p99_delay_s",
                                 "frame_airtime_s"]
    assert [float(r["load"]) for r in rows] == [0.02, 0.05, 0.1, 0.2]
    for r in rows:
        assert float(r["throughput"]) == pytest.approx(ch.aloha_throughput(10, float(r["load"])), rel=0.05)
        assert float(r["p99_delay_s"]) >= float(r["mean_delay_s"]) > 0
    # the frame is the estimate message of 4 robots in 2-D on the wire plus the overhead
    from etswarm.wire import layout

    frame = layout.estimate_layout(4, 2).size + 34
    assert float(rows[0]["frame_airtime_s"]) == pytest.approx(8 * frame / 1e6)
    px = np.asarray(Image.open(tmp_path / "ch" / "channel.png").convert("L"))
    assert px.std() > 5 and px.min() < 100


def test_etswarm_channel_saturated_csma(tmp_path):
    proc = _channel(tmp_path, "--stations", "20", "--saturated", "--out", "ch")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((tmp_path / "ch" / "channel.csv").read_text().splitlines()))
    assert [int(r["stations"]) for r in rows][-1] == 20 and len(rows) == 8 and rows[0]["stations"] == "2"
    for r in rows:
        assert r["load"] == "saturated"
        s, _ = ch.bianchi(int(r["stations"]), 32, float(r["frame_airtime_s"]), 20e-6, 50e-6)
        assert float(r["theory_throughput"]) == pytest.approx(s)
        assert float(r["throughput"]) == pytest.approx(s, rel=0.05)


@pytest.mark.parametrize("args,words", [
    (["--stations", "5"], "give --saturated or --load"),
    (["--stations", "5", "--load", "0.1,abc"], "--load"),
    (["--stations", "5", "--load", "1.5"], "each a probability"),
    (["--stations", "5", "--saturated", "--set", 'channel.mac="tdma"', "--set", "channel.tdma_slot_s=1e-6"],
     "shorter than a frame's airtime"),
    (["--stations", "5", "--saturated", "--set", "channel.bitrate_bps=0"], "channel.bitrate_bps"),
    (["--stations", "100000", "--saturated", "--frames", "1000000"], "station-slots"),
    (["--stations", "5", "--saturated", "--frames", "10"], "--frames 10"),
])
def test_an_impossible_channel_is_one_line(tmp_path, args, words):
    proc = _channel(tmp_path, *args, "--out", "ch")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not (tmp_path / "ch").exists()
