"""Fault detection and isolation (etswarm.maths.detection) and actuator faults (etswarm.maths.actuator), in the batch engine.

The residual is checked against an independent NumPy evaluation of its definition, the detector against
the scenarios it is meant for (every trigger kind, the thesis ring and a graph with fan-out), with noise,
and with accommodation.
"""

import json
import subprocess

import numpy as np
import pytest

import e2e
from etswarm.engine import batch
from etswarm.maths import detection, graph as graphs, noise
from etswarm import scenario
from etswarm.errors import ScenarioError

BIAS = 'faults=[{kind = "actuator", robot = 3, start = 6.0, bias = [0.3, -0.2]}]'
FAN_OUT = "graph={kind = \"edges\", edges = [[1, 2], [1, 3], [1, 4], [2, 1], [3, 2], [4, 3]]}"
KINDS = ["always", "periodic", "estimation_error", "lyapunov"]
DETECT_WITHIN_S = 3.0  # every agent isolates robot 3 this soon after a (0.3, -0.2) m/s bias starts


def _load(*sets, trigger=None, config=e2e.THESIS):
    return scenario.load(config, trigger=trigger, overrides=list(sets))


def _residual_numpy(xhat, x_meas, held, adjacency):
    """ⁱr_k = Σ_{j ∈ N_i} (ʲx̂_k,held − ⁱx̂_k) + [k = i] (x_i − ⁱx̂_i), every agent i and robot k: (N, N) norms."""
    n = xhat.shape[0]
    links = graphs.links(adjacency)
    out = np.zeros((n, n))
    for i in range(n):
        rows = [e for e, (j, r) in enumerate(links) if r == i]
        r = sum((held[e] - xhat[i] for e in rows), np.zeros_like(xhat[i]))
        r[i] += x_meas[i] - xhat[i, i]
        out[i] = np.linalg.norm(r, axis=1)
    return out


@pytest.mark.parametrize("sets", [
    [],
    # delays, loss and measurement noise: held values that lag and differ per link, a measured own position
    ["network.delay_steps=3", "network.loss=0.3", "noise.position_std=0.01", FAN_OUT],
])
def test_the_residual_is_its_definition(sets):
    scn = _load("duration=0.5", "detection={}", 'faults=[{kind = "actuator", robot = 3, start = 0.3, bias = [0.3, -0.2]}]',
                *sets)
    eng = batch.BatchEngine(scn)
    _, meas, _ = noise.arrays(scn)  # (what the engine adds to each measured own position)
    worst = 0.0
    while not eng.done:
        k = eng.k
        xhat, x = eng.xhat.copy(), eng.x.copy()
        eng.advance(1)  # held is now what step k delivered (nothing changes it before step k+1)
        want = _residual_numpy(xhat, x + (meas[k] if len(meas) > 1 else 0.0), eng.held, scn.adjacency)
        worst = max(worst, float(np.abs(eng.rec.res_hist[k] - want).max()))
    assert worst < 1e-12
    assert np.isfinite(eng.rec.res_hist).all() and eng.rec.res_hist.max() > 0.1  # (not all zeros)


@pytest.mark.parametrize("graph", ["ring", "fan-out"])
@pytest.mark.parametrize("kind", KINDS)
def test_every_agent_isolates_the_faulty_robot_and_no_alarm_comes_before(kind, graph):
    sets = ["detection={}", BIAS] + ([FAN_OUT] if graph == "fan-out" else [])
    scn = _load(*sets, trigger=kind)
    res = batch.simulate(scn)
    start = 6000
    assert not res.alarm[:start].any(), np.argwhere(res.alarm[:start])[:5]
    d = detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps)
    assert d["false_alarms"] == 0
    delays = d["faults"][0]["delay_s"]
    assert all(v is not None and 0 < v < DETECT_WITHIN_S for v in delays.values()), delays
    assert (res.alarm[-1] == 3).all()  # and they stay on robot 3
    # the other robots' blocks return to near zero (periodic: the lag of held values), far under the threshold's
    # floor; robot 3's settles above it, on a level that scales with the bias
    final = res.residual[-1]
    assert np.delete(final, 2, axis=1).max() < 5e-3 and final[:, 2].min() > 0.025


def test_no_fault_no_alarm_with_noise_and_the_rate_of_false_alarms_is_reported():
    """Measurement noise of 2 cm, the default threshold: no false alarm in 5 seeds; with a floor too low for
    that noise and a short persistence the detector does raise false alarms, and summary.json counts them."""
    total = 0
    for seed in range(5):
        scn = _load("detection={}", "noise.position_std=0.02", f"seed={seed}")
        res = batch.simulate(scn)
        total += detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps)["false_alarms"]
    assert total == 0
    scn = _load("detection={threshold = {initial = 1.5, decay = 1.0, floor = 0.01}, persistence = 5}",
                "noise.position_std=0.02")
    res = batch.simulate(scn)
    assert detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps)["false_alarms"] > 0


def test_a_stuck_robot_is_isolated_and_stands_still():
    scn = _load(config=e2e.ROOT / "config" / "fdi-stuck.toml")
    res = batch.simulate(scn)
    assert np.all(res.x[6000:, 1] == res.x[6000, 1])  # robot 2 does not move from its fault on
    assert not np.all(res.x[6000:, 0] == res.x[6000, 0])
    d = detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps)
    assert d["false_alarms"] == 0 and all(v is not None for v in d["faults"][0]["delay_s"].values())
    assert (res.alarm[-1] == 2).all()


def test_gain_and_bias_change_the_applied_input_as_stated():
    base = batch.simulate(_load("duration=1.0"))
    gain = batch.simulate(_load("duration=1.0", 'faults=[{kind = "actuator", robot = 1, start = 0.5, end = 0.8, '
                                                 'gain = 0.4}]'))
    k0 = 500
    assert np.array_equal(gain.x[:k0 + 1], base.x[:k0 + 1])  # nothing before the fault
    # in the fault's first step robot 1 moves 0.4 times what it would have
    step_base, step_gain = base.x[k0 + 1, 0] - base.x[k0, 0], gain.x[k0 + 1, 0] - gain.x[k0, 0]
    assert step_gain == pytest.approx(0.4 * step_base, rel=1e-12)
    bias = batch.simulate(_load("duration=1.0", 'faults=[{kind = "actuator", robot = 2, start = 0.5, bias = [1, 0]}]'))
    assert bias.x[k0 + 1, 1] - bias.x[k0, 1] == pytest.approx(base.x[k0 + 1, 1] - base.x[k0, 1] + [1e-3, 0], rel=1e-9)


def test_accommodation_brings_the_team_back_on_its_task():
    acc = _load(config=e2e.ROOT / "config" / "fdi-accommodate.toml")
    plain = _load(config=e2e.ROOT / "config" / "fdi-bias.toml")
    with_acc, without = batch.simulate(acc), batch.simulate(plain)
    tol = acc.tolerance
    assert with_acc.centroid_error[-1] < tol and with_acc.formation_error[-1] < tol
    assert without.centroid_error[-1] > 10 * tol and without.formation_error[-1] > 10 * tol
    # robot 3's own agent isolated itself (what starts its accommodation), before the fault was long on
    d = detection.summary(with_acc.alarm, acc.dt, acc.actuator, acc.steps)
    assert d["faults"][0]["delay_s"]["3"] < 0.5


@pytest.mark.parametrize("fault, words", [
    ('{kind = "actuator", robot = 3, start = 1.0}', "exactly one of bias"),
    ('{kind = "actuator", robot = 3, start = 1.0, gain = 0.5, stuck = true}', "exactly one of bias"),
    ('{kind = "actuator", robot = 3, start = 1.0, bias = [0.1, 0.2, 0.3]}', "3 components"),
    ('{kind = "actuator", robot = 9, start = 1.0, stuck = true}', "numbered 1..4"),
    ('{kind = "actuator", robot = 3, start = 99.0, stuck = true}', "after the run ends"),
    ('{kind = "actuator", robot = 3, start = 2.0, end = 1.0, stuck = true}', "end must come after start"),
    ('{kind = "actuator", robot = 3, stuck = true}', "needs robot and start"),
])
def test_a_wrong_actuator_fault_is_said_in_one_line(fault, words):
    with pytest.raises(ScenarioError, match=words):
        _load(f"faults=[{fault}]")


def test_a_wrong_detection_table_is_said_in_one_line(tmp_path):
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "detection={persistence = 0}",
                                                 "--out", str(tmp_path / "r"), "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "persistence" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_the_run_folder_holds_the_detection(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.ROOT / "config" / "fdi-bias.toml"), "--out",
                                                 str(out), "--quiet", "--no-rerun"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    ts = np.load(out / "timeseries.npz")
    assert ts["residual"].shape == (12001, 4, 4) and ts["alarm"].shape == (12001, 4)
    summary = json.loads((out / "summary.json").read_text())
    det = summary["detection"]
    assert det["settings"]["threshold"] == {"initial_m": 1.5, "decay_per_s": 1.0, "floor_m": 0.025}
    for i in "1234":
        a = det["agents"][i]
        first = int(np.flatnonzero(ts["alarm"][:, int(i) - 1])[0])
        assert a["first_alarm_step"] == first and a["isolated"] == 3 and a["false_alarms"] == 0
        hit = int(np.flatnonzero(ts["alarm"][6000:, int(i) - 1] == 3)[0])
        assert det["faults"][0]["delay_s"][i] == pytest.approx(hit * 1e-3)
    assert summary["actuator_faults"] == [{"robot": 3, "what": "bias [0.3, -0.2] m/s", "start_step": 6000,
                                           "end_step": 12001}]
    from PIL import Image

    img = np.asarray(Image.open(out / "plots" / "residuals.png").convert("L"), dtype=float)
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 10  # drawn, not blank


def test_a_sweep_over_the_threshold_floor_trades_false_alarms_for_detection_delay(tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.run(e2e.ETSWARM.split() + [
        "sweep", str(e2e.ROOT / "config" / "fdi-bias.toml"), "--set", "noise.position_std=0.02", "--set",
        "detection.persistence=5", "--param", "detection.threshold.floor=0.01,0.03,0.05", "--objective",
        "detection_delay_s", "--budget", "false_alarms=0", "--out", str(out), "--quiet", "--jobs", "1"],
        capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    import csv

    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    fa = [int(r["false_alarms"]) for r in rows]
    delay = [float(r["detection_delay_s"]) for r in rows]
    assert fa[0] > 0 and fa[-1] == 0 and delay[0] < delay[1] < delay[2]
    # the best point: the quickest detection without a false alarm
    best = next(i for i, r in enumerate(rows) if int(r["false_alarms"]) == 0)
    assert f"detection.threshold.floor = {rows[best]['detection.threshold.floor']}" in proc.stdout


def test_the_plant_checks_every_detection_field_of_a_report():
    """A report's residual and alarm are for the record only, but a wrong one is rejected and counted, never
    stored: an alarm that names no robot, a negative or non-finite residual, the wrong shape."""
    from etswarm.wire import layout, schema as wire
    from sim_server.intake import Intake

    scn = _load("detection={}")
    intake = Intake(scn, np.zeros(4, dtype=np.int64))
    lay = layout.input_layout("input", 4, 2, True)
    u, z = np.zeros(2), np.zeros((4, 2))

    def report(residual, alarm):
        return lay.encode(2, 5, 0, u, z, np.asarray(residual, dtype=float), 0, False, 0, 0.0, 0.0, alarm)

    kind, values = intake.read(2, report([0.1, 0.2, 0.0, 0.3], 3))
    assert kind == "input" and values[layout.REPORT_BASE + 1] == 3
    assert np.frombuffer(values[layout.REPORT_BASE]).tolist() == [0.1, 0.2, 0.0, 0.3]
    for residual, alarm, reason in (([0.1, 0.2, 0.0, 0.3], 5, "out_of_range"), ([0.1, 0.2, 0.0, 0.3], -1, "out_of_range"),
                                    ([0.1, -0.2, 0.0, 0.3], 0, "out_of_range"),
                                    ([0.1, np.nan, 0.0, 0.3], 0, "nonfinite")):
        before = intake.rejected[reason]
        assert intake.read(2, report(residual, alarm)) == (None, None)
        assert intake.rejected[reason] == before + 1, reason
    # a report without the detection fields, from an agent that does not detect, is not one of this run
    plain = layout.input_layout("input", 4, 2).encode(2, 5, 0, u, z, 0, False, 0, 0.0, 0.0)
    assert intake.read(2, plain) == (None, None)
    # and a final report's residual and alarm are checked field by field
    bye = wire.encode("bye", 2, scn.steps, 1, residual=[0.1, 0.2, "x", 0.3], alarm=1)
    assert intake.read(2, bye) == (None, None) and intake.rejected["malformed"] >= 1


def test_a_gain_of_zero_is_a_gain_not_a_missing_one():
    scn = _load('faults=[{kind = "actuator", robot = 1, start = 1.0, gain = 0.0}]')
    assert scn.actuator.gain.tolist() == [0.0] and scn.actuator.described[0]["what"] == "gain 0"
