"""Experiments a paper can stand on: seeded noise in both engines, ensembles over seeds, provenance, run folders
that never mix runs, every message accounted for, realtime runs that say whether they held."""

import hashlib
import json
import shutil
import socket
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest

from etswarm.engine import batch, ensemble, realtime
from etswarm.maths import noise, stats
from etswarm.outputs import runfolder
from etswarm.engine.summary import figures
from etswarm import scenario
from etswarm.engine.local import LocalAgent
from etswarm.network import accounting

from conftest import ROOT, THESIS, short_thesis

ETSWARM = shutil.which("etswarm") or f"{sys.executable} -m etswarm.app.cli"
NOISY = {"noise.position_std": 0.02, "noise.input_std": 0.05}


def _cli(*args, timeout=180):
    return subprocess.run(ETSWARM.split() + [str(a) for a in args], capture_output=True, text=True, timeout=timeout)


def _sets(d):
    return [a for k, v in d.items() for a in ("--set", f"{k}={v}")]


# ----------------------------------------------------------------------------- noise and randomness


def test_each_robot_and_purpose_draws_from_its_own_stream():
    a = noise.robot_series(7, noise.MEASUREMENT, 0.1, 2, 100, 2)
    # the same stream whatever the team's size or the run's length: a prefix of a longer run's draws
    assert np.array_equal(noise.series(7, noise.MEASUREMENT, 0.1, 6, 100, 2)[:, 1], a)
    assert np.array_equal(noise.robot_series(7, noise.MEASUREMENT, 0.1, 2, 300, 2)[:101], a)
    # another robot, purpose or seed: other numbers
    for other in (noise.robot_series(7, noise.MEASUREMENT, 0.1, 3, 100, 2),
                  noise.robot_series(7, noise.ACTUATION, 0.1, 2, 100, 2),
                  noise.robot_series(8, noise.MEASUREMENT, 0.1, 2, 100, 2)):
        assert not np.allclose(other, a)
    assert a.std() == pytest.approx(0.1, rel=0.2)


def test_noise_changes_the_run_and_the_seed_changes_the_noise():
    quiet = batch.simulate(short_thesis(2.0))
    noisy = batch.simulate(short_thesis(2.0, set=NOISY))
    again = batch.simulate(short_thesis(2.0, set=NOISY))
    other = batch.simulate(short_thesis(2.0, set={**NOISY, "seed": 1}))
    assert not np.array_equal(quiet.x, noisy.x)
    np.testing.assert_array_equal(noisy.x, again.x)  # seeded: the same numbers every time
    assert not np.array_equal(noisy.x, other.x)
    # actuator noise moves a robot by sum(w) dt: the positions differ by about sqrt(k) sigma_u dt
    drift = np.abs(noisy.x[-1] - quiet.x[-1]).max()
    assert 0 < drift < 1.0


def test_actuator_noise_is_exactly_what_the_stream_says():
    """With the controller's input known (u = 0: no task, estimates true and still), x(k) = x0 + dt sum(w)."""
    scn = short_thesis(0.5, set={"noise.input_std": 0.1, "tasks.centroid": "false", "tasks.formation": "false",
                                 "robots.initial_estimates": '"true"'})
    res = batch.simulate(scn)
    w = noise.series(scn.seed, noise.ACTUATION, 0.1, scn.n_robots, scn.steps, scn.dims)
    expected = scn.x0 + scn.dt * np.concatenate([np.zeros((1, scn.n_robots, scn.dims)), np.cumsum(w[:-1], axis=0)])
    np.testing.assert_allclose(res.x, expected, atol=1e-12)


def test_random_initial_conditions_are_drawn_from_the_seed(tmp_path):
    cfg = tmp_path / "random.toml"
    cfg.write_text(f'include = "{THESIS}"\nname = "random-start"\n[robots]\n'
                   'initial_positions = { random = "uniform", count = 6, low = [-2.0, -1.0], high = [2.0, 1.0] }\n'
                   'initial_estimates = { random = "normal", mean = "true", std = 0.3 }\n'
                   '[tasks.formation_shape]\noffsets = [[1, 0], [0.5, 0.8], [-0.5, 0.8], [-1, 0], [-0.5, -0.8], '
                   '[0.5, -0.8]]\n')
    a, b, c = (scenario.load(cfg, overrides=[f"seed={s}"]) for s in (3, 3, 4))
    assert a.n_robots == 6 and np.array_equal(a.x0, b.x0) and not np.allclose(a.x0, c.x0)
    assert (a.x0 >= [-2, -1]).all() and (a.x0 <= [2, 1]).all()
    np.testing.assert_array_equal(a.x0, noise.rng(3, noise.INITIAL_POSITIONS, 0).uniform([-2, -1], [2, 1], (6, 2)))
    # agent i's initial estimate of the team: around the true positions, from its own stream
    for i in range(6):
        np.testing.assert_allclose(
            a.xhat0[i] - a.x0, noise.rng(3, noise.INITIAL_ESTIMATES, i + 1).normal(0.0, 0.3, (6, 2)), atol=1e-15)
    assert batch.simulate(a).complete


@pytest.mark.parametrize("spec,needle", [
    ('{ random = "uniform", low = 0, high = 1 }', "count"),
    ('{ random = "uniform", count = 3, low = [0, 0, 0], high = 1 }', "one per dimension"),
    ('{ random = "uniform", count = 3, low = 2, high = 1 }', "low must not exceed high"),
    ('{ random = "gauss", count = 3 }', "random"),
])
def test_bad_random_specs_are_one_line(tmp_path, spec, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'include = "{THESIS}"\n[robots]\ninitial_positions = {spec}\n')
    proc = _cli("simulate", cfg, "--no-plots", "--no-rerun", "--quiet", "--out", tmp_path / "r")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr


# ----------------------------------------------------------------------------- ensembles


def test_the_ensemble_mean_is_the_mean_of_separately_run_seeds(tmp_path):
    out = tmp_path / "ens"
    proc = _cli("simulate", THESIS, "--seeds", 4, "--seed-start", 10, "--jobs", 2, *_sets(NOISY),
                "--set", "duration=2.0", "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1].startswith(f"ensemble folder: {out} | 4 seeds")
    summary, ts = runfolder.load(out)
    assert summary["ensemble"] is True and summary["seeds"] == [10, 11, 12, 13]
    singles = []
    for s in summary["seeds"]:
        one = _cli("simulate", THESIS, *_sets(NOISY), "--set", "duration=2.0", "--set", f"seed={s}",
                   "--out", tmp_path / f"s{s}", "--quiet", "--no-plots", "--no-rerun")
        assert one.returncode == 0, one.stderr
        singles.append(runfolder.load(tmp_path / f"s{s}"))
    import csv

    with open(out / "ensemble.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["seed"]) for r in rows] == summary["seeds"]
    for r, (s, t) in zip(rows, singles):
        assert int(r["broadcasts"]) == s["broadcasts_total"]
        assert float(r["final_estimation_error"]) == max(s["final"]["estimation_error"])
        assert float(r["integral_estimation_error"]) == s["integral_estimation_error"]
        np.testing.assert_array_equal(ts["centroid_error"][summary["seeds"].index(int(r["seed"]))], t["centroid_error"])
    finals = [max(s["final"]["estimation_error"]) for s, _ in singles]
    fig = summary["figures"]["final_estimation_error"]
    assert fig["n"] == 4 and fig["mean"] == pytest.approx(np.mean(finals), rel=1e-12)
    assert fig["std"] == pytest.approx(np.std(finals, ddof=1), rel=1e-12)
    half = 3.182446305284263 * np.std(finals, ddof=1) / 2  # t(0.975, 3) sqrt(4) = 2
    assert fig["ci95"] == pytest.approx([np.mean(finals) - half, np.mean(finals) + half], rel=1e-9)
    assert summary["converged_seeds"] == sum(s["converged"] for s, _ in singles)
    # the band plot is drawn from the written series, and shows data
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "plots" / "ensemble_errors.png")
    assert img.shape[0] > 400 and img[..., :3].std() > 0.05
    # compare takes the ensemble and prints its interval; CSV and JSON hold the same numbers
    cmp = _cli("compare", out, tmp_path / "s10", "--no-plots", "--csv", tmp_path / "c.csv", "--json",
               tmp_path / "c.json")
    assert cmp.returncode == 0, cmp.stderr
    line = cmp.stdout.splitlines()[2]
    assert line.startswith("thesis (4 seeds)") and f"{fig['mean']:.3g} [{fig['ci95'][0]:.3g}, {fig['ci95'][1]:.3g}]" in line
    with open(tmp_path / "c.csv") as fh:
        ens_row, one_row = csv.DictReader(fh)
    assert float(ens_row["final_est"]) == fig["mean"] and float(ens_row["final_est_ci95_hi"]) == fig["ci95"][1]
    assert one_row["final_est_ci95_lo"] == "" and float(one_row["final_est"]) == finals[0]
    js = json.loads((tmp_path / "c.json").read_text())
    assert js[0]["final_est"]["ci95"] == fig["ci95"] and js[1]["seeds"] == 1


def test_stats_against_hand_computed_values():
    iv = stats.interval([1.0, 2.0, 3.0, None, float("nan")])
    assert iv["n"] == 3 and iv["mean"] == 2.0 and iv["std"] == 1.0
    assert iv["ci95"] == pytest.approx([2 - 4.302652729911275 / 3 ** 0.5, 2 + 4.302652729911275 / 3 ** 0.5])
    assert stats.interval([5.0]) == {"n": 1, "mean": 5.0, "std": None, "ci95": None}
    b = stats.bands(np.array([[1.0, 2.0], [3.0, 6.0]]))
    assert b["mean"].tolist() == [2.0, 4.0] and b["min"].tolist() == [1.0, 2.0] and b["max"].tolist() == [3.0, 6.0]


def test_an_ensemble_of_a_scenario_with_nothing_random_says_so(tmp_path):
    proc = _cli("simulate", THESIS, "--seeds", 2, "--set", "duration=0.5", "--out", tmp_path / "e", "--quiet",
                "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "draws nothing random" in proc.stderr
    ens = ensemble.run(THESIS, [0, 1], overrides=["duration=0.5", "noise.position_std=0.01"])
    assert not ensemble.same_everywhere(ens)


def test_bad_seed_options_are_one_line(tmp_path):
    for args, needle in ((["--seeds", "0"], "--seeds must be >= 1"), (["--seeds", "2", "--seed-start", "-1"], ">= 0"),
                         (["--seeds", "2", "--set", "seed=3"], "both set the seed")):
        proc = _cli("simulate", THESIS, *args, "--out", tmp_path / "x", "--quiet")
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr


# ----------------------------------------------------------------------------- provenance, run folders


def test_provenance_is_recorded_and_true(tmp_path):
    out = tmp_path / "run"
    args = ["simulate", str(THESIS), "--set", "duration=0.3", "--out", str(out), "--quiet", "--no-plots",
            "--no-rerun"]
    proc = _cli(*args)
    assert proc.returncode == 0, proc.stderr
    summary, _ = runfolder.load(out)
    p = summary["provenance"]
    assert p["etswarm"] == metadata.version("etswarm")
    assert p["command"] == "etswarm " + " ".join(args)
    config = (out / "config.toml").read_text().split("\n", 1)[1]  # (its first line says where it came from)
    assert p["config_sha256"] == hashlib.sha256(config.encode()).hexdigest()
    assert p["host"] == socket.gethostname()
    assert p["python"] == ".".join(map(str, sys.version_info[:3]))
    assert p["packages"]["numpy"] == np.__version__ and p["packages"]["eclipse-zenoh"] == metadata.version("eclipse-zenoh")
    assert p["packages"]["rerun-sdk"] == metadata.version("rerun-sdk")
    import datetime

    made = datetime.datetime.fromisoformat(p["date"])
    assert abs((datetime.datetime.now(datetime.timezone.utc) - made).total_seconds()) < 600
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:  # a checkout (CI's clone is one)
        assert p["git_commit"] == head.stdout.strip() and isinstance(p["git_dirty"], bool)
    else:
        assert p["git_commit"] is None


def test_a_reused_out_folder_is_refused_and_left_as_it_was(tmp_path):
    out = tmp_path / "run"
    assert _cli("simulate", THESIS, "--set", "duration=0.3", "--out", out, "--quiet", "--no-rerun").returncode == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    for cmd in (["simulate", THESIS, "--set", "duration=0.2"], ["simulate", THESIS, "--seeds", "2"],
                ["launch", THESIS, "--set", "duration=0.2"]):
        proc = _cli(*cmd, "--out", out, "--quiet", "--no-rerun")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "holds an earlier result" in proc.stderr
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before


def test_an_interrupted_run_divides_by_the_steps_it_did():
    scn = short_thesis(2.0)
    eng = batch.BatchEngine(scn)
    eng.advance(400)
    res = eng.result(complete=False)
    f = figures(res)
    assert res.steps_done == 400
    assert f["broadcast_ratio"] == pytest.approx(res.fired[:400].sum() / (4 * 400))
    assert f["broadcast_ratio"] > 1.5 * res.fired[:400].sum() / (4 * (scn.steps + 1))


# ----------------------------------------------------------------------------- every message accounted for


def _assert_identity(net):
    for name, row in [*net["links"].items(), ("totals", net["totals"])]:
        assert row["sent"] == sum(row[c] for c in ("delivered", "lost", "cut", "stale", "dropped",
                                                   "in_flight_at_end")), name


@pytest.mark.parametrize("name", ["delay", "loss", "burst", "cut", "partition", "crash"])
def test_every_message_is_accounted_for_in_the_batch_engine(name):
    res = batch.simulate(scenario.load(ROOT / "config" / f"faults-{name}.toml"))
    _assert_identity(res.network)
    assert res.network["totals"]["sent"] == res.fired.sum()  # a ring: every broadcast on one link
    if name == "delay":  # 50 steps of delay: the last broadcasts are still on their way at the end
        assert 0 < res.network["totals"]["in_flight_at_end"] <= 4 * 51


def test_a_receiver_that_falls_behind_counts_what_it_never_used():
    """A realtime receiver may get more messages on a link than it holds slots for before its next tick: the
    oldest is stale, never lost from the books."""
    scn = short_thesis(0.1, set={"network.delay_steps": 2})
    from etswarm.maths.analysis import design

    a = LocalAgent(scn, 1, design(scn))
    x = np.zeros((scn.n_robots, scn.dims))
    for k in range(12):  # robot 1's broadcasts stamped 0..11 arrive before robot 2 delivers anything
        a.receive(0, k, k, x + k)
    a.deliver(11)
    row = a.link_report()["1->2"]
    assert row["sent"] == 12 and row["delivered"] == 1 and row["stale"] >= 8
    assert accounting.unaccounted(row) == 0
    assert a.held_stamp[0] == 9  # the newest usable at 11 (stamped 9, delay 2); 10 and 11 still in flight
    assert row["in_flight_at_end"] == 2


def test_the_accounting_of_a_distributed_run_is_reconciled_with_the_senders():
    acc = {"links": {"1->2": {"sent": 8, "delivered": 7, "lost": 0, "cut": 0, "stale": 0, "dropped": 0,
                              "in_flight_at_end": 1}}, "totals": {}}
    out = accounting.reconcile(acc, lambda j, i: 11)  # 3 broadcasts never reached the receiver's process
    assert out["links"]["1->2"]["sent"] == 11 and out["links"]["1->2"]["in_flight_at_end"] == 4
    assert out["totals"]["sent"] == 11 and accounting.unaccounted(out["totals"]) == 0


# ----------------------------------------------------------------------------- realtime verdict


def test_the_realtime_verdict():
    base = {"n_robots": 4, "steps_done": 6001, "deadline_misses": {"count": 30, "steps": 6001}, "late_inputs": 400}
    held, line = realtime.verdict(base)
    assert held and line.startswith("realtime: held: 0.50 % of deadlines missed (30 of 6001 steps), 1.67 % of "
                                    "inputs late (400 of 24000)")
    held, line = realtime.verdict({**base, "deadline_misses": {"count": 660, "steps": 6001}})
    assert not held and "did not keep up: 11.00 % of deadlines missed" in line and "larger dt" in line
    assert not realtime.verdict({**base, "late_inputs": 3600})[0]  # 15 % late


def test_the_clock_thread_gets_a_realtime_priority_and_gives_it_back():
    import os
    import threading

    from etswarm.runtime import scheduling

    got = {}

    def clock():
        got["fifo"] = scheduling.realtime_clock_thread()
        got["policy"] = os.sched_getscheduler(0)
        got["pin"] = scheduling.pin_thread()
        got["cpus"] = os.sched_getaffinity(0)
        scheduling.ordinary_thread()
        got["after"] = (os.sched_getscheduler(0), os.sched_getaffinity(0))

    t = threading.Thread(target=clock)
    t.start()
    t.join()
    if os.geteuid() == 0:  # (this machine and CI run as root: the OS grants it)
        assert got["fifo"] == "SCHED_FIFO priority 10" and got["policy"] == os.SCHED_FIFO
    else:
        assert got["fifo"].startswith("no realtime priority")
    if len(os.sched_getaffinity(0)) > 1:
        assert len(got["cpus"]) == 1 and got["pin"].startswith("pinned to CPU")
    assert got["after"] == (os.SCHED_OTHER, os.sched_getaffinity(0))
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread was never touched
