"""End to end, realtime mode (docs/guide/launch.md): the plant on the wall clock, agents acting on what has arrived.

Real plant and agent processes over real Zenoh on loopback. The realtime run is
not bit-exact; it is compared with the batch engine at the same step with a
tolerance (see :func:`test_a_realtime_run_tracks_the_batch_run_and_reports_its_timing`).
"""

import os
import signal
import subprocess
import time

import matplotlib.image as mpimg
import numpy as np
import pytest

from etswarm.engine import batch, realtime
from etswarm import scenario

import e2e
from test_rerun import _check as check_recording

REALTIME = e2e.ROOT / "config" / "thesis-realtime.toml"


@pytest.fixture
def run_id(request):
    rid = f"t{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _launch(config, out, run_id, *extra, plots=False, rerun=False, timeout=180):
    extra = [str(a) for a in extra]
    if any(a.startswith("tcp/") for a in extra):  # an Observer joins the run's traffic: a plain TCP peer
        extra.append("--insecure")
    cmd = e2e.ETSWARM.split() + ["launch", str(config), "--mode", "realtime", "--out", str(out), "--run", run_id,
                                 "--port", str(e2e.free_port()), "--quiet", *extra]
    if not plots:
        cmd.append("--no-plots")
    if not rerun:
        cmd.append("--no-rerun")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, start_new_session=True)


def test_a_realtime_run_tracks_the_batch_run_and_reports_its_timing(tmp_path, run_id):
    """3 s of the thesis scenario at the realtime step (2 ms).

    Tolerance: in the realtime mode a broadcast that arrives after the
    receiver's next state is used one step (2 ms) later than §3 says, and an
    input that misses its step moves the robot one step late. Both perturb
    the trajectory by O(dt) per occurrence; measured on this machine the
    errors stay within 3 % of the batch run's peak error. The test allows
    15 % of the peak (a loaded CI machine has more late messages) and checks
    that the run still ends where the batch run ends. A run whose own clock
    missed more than 2 % of its deadlines (a shared VM that stalled the
    processes for tens of ms: seen at 6 %, a 16 % deviation) is held to a bound
    that grows with the steps it missed, 5 × their fraction of the peak more,
    and its end to twice the batch run's error.
    """
    duration = 3.0
    obs = e2e.Observer(e2e.free_port(1))
    try:
        proc = _launch(REALTIME, tmp_path / "run", run_id, "--set", f"duration={duration}",
                       "--connect", obs.endpoint, plots=True)
        time.sleep(0.3)
        assert proc.returncode == 0, proc.stderr
        summary, ts = e2e.load_run(tmp_path / "run")
        assert summary["mode"] == "realtime" and summary["complete"] is True and summary["dt"] == 0.002
        res = batch.simulate(scenario.load(REALTIME, overrides=[f"duration={duration}"]))
        assert ts["x"].shape == res.x.shape
        missed = summary["deadline_misses"]["fraction"]
        held = missed <= 0.02
        for name, ref in (("estimation_error", res.estimation_error), ("centroid_error", res.centroid_error),
                          ("formation_error", res.formation_error)):
            peak = np.abs(ref).max()
            tol = 0.15 if held else 0.15 + 5 * missed
            assert np.abs(ts[name] - ref).max() < tol * peak, (name, missed)
            assert np.max(ts[name][-1]) == pytest.approx(np.max(ref[-1]), rel=0.25 if held else 1.0), (name, missed)
        assert np.abs(ts["x"] - res.x).max() < (0.1 if held else 0.1 + 5 * missed)  # m, on paths ~3 m long
        # the trigger fires about as often as in the batch run
        assert abs(sum(summary["broadcasts"]) - int(res.broadcasts.sum())) < 0.1 * res.broadcasts.sum()

        steps = res.scenario.steps
        run_ms = duration * 1e3
        lat = summary["latency_ms"]
        assert 0 < lat["median"] <= lat["p99"] <= lat["max"] < run_ms
        # the observer saw every broadcast; each receiver took one latency sample per estimate it received. (A
        # broadcast of the last step may still be in flight when its receiver stops: at most one per link.)
        total = sum(summary["broadcasts"])
        assert obs.count("agent", None, "estimate", "estimate") == total
        delivered = summary["messages"]["estimate_delivered"]
        assert lat["count"] == sum(delivered.values()) and total - 4 <= lat["count"] <= total
        assert set(lat["per_link"]) == {"4->1", "1->2", "2->3", "3->4"}
        for j in range(1, 5):
            name = f"{j}->{j % 4 + 1}"
            link = lat["per_link"][name]
            assert link["count"] == delivered[name] and summary["broadcasts"][j - 1] - 1 <= link["count"]
            assert 0 < link["median"] <= link["p99"] <= link["max"] <= lat["max"]
        assert ts["latency_ms"].size == lat["count"] and ts["latency_link"].shape == (lat["count"], 2)
        assert np.median(ts["latency_ms"]) == pytest.approx(lat["median"])
        age = summary["information_age_ms"]
        # the newest neighbour value is at least as old as its transport, and younger than the run
        assert lat["median"] <= age["median"] <= age["p99"] < run_ms
        dm = summary["deadline_misses"]
        assert dm["steps"] == steps + 1 and 0 <= dm["count"] <= dm["steps"] and dm["worst_late_ms"] >= 0
        assert 0 <= summary["late_inputs"] <= 4 * steps
        assert sum(summary["late_inputs_per_agent"].values()) == summary["late_inputs"]
        # the plant published every step's state to every agent: realtime never skips a step
        assert obs.count("plant", None, "state", "state") == 4 * steps
        img = mpimg.imread(tmp_path / "run" / "plots" / "latency.png")
        assert img[..., :3].std() > 0.02
        # the last line says whether the run held, with its figures; the OS granted what the summary says
        held, line = realtime.verdict(summary)
        last = (proc.stdout if held else proc.stderr).strip().splitlines()[-1]
        assert last.endswith(line)
        prio = summary["realtime_priority"]
        assert set(prio) == {"clock", "clock_cpu", "transport"}
        if os.geteuid() == 0:
            assert prio["clock"] == "SCHED_FIFO priority 10" and prio["transport"].startswith("SCHED_FIFO priority 5")
    finally:
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_a_realtime_run_that_cannot_keep_up_says_so(tmp_path, run_id):
    """A step far below what the machine holds (0.2 ms): the run completes and its last line warns in words."""
    proc = _launch(REALTIME, tmp_path / "run", run_id, "--set", "duration=0.4", "--set", "dt=0.0002")
    assert proc.returncode == 0, proc.stderr
    summary, _ = e2e.load_run(tmp_path / "run")
    held, line = realtime.verdict(summary)
    assert not held
    last = proc.stderr.strip().splitlines()[-1]
    assert last == f"etswarm: {line}" and "did not keep up" in last and "larger dt" in last
    e2e.assert_no_process_left(run_id)


def test_a_realtime_run_records_the_same_rerun_entities_as_lockstep(tmp_path, run_id):
    """Every entity, frame and event of a lockstep recording. (At a 5 ms step: rerun's own cost per log call
    would eat the 2 ms step's headroom on two cores, see the README.)"""
    proc = _launch(REALTIME, tmp_path / "run", run_id, "--set", "duration=1.5", "--set", "dt=0.005",
                   "--rerun-every", 10, rerun=True)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["mode"] == "realtime" and summary["steps"] == 300
    # one log entry per broadcast the plant recorded: on the wall clock an agent that falls behind can send
    # two broadcasts within one recorded step, which the record (a flag per robot and step) holds once (how
    # often depends on the machine's load: on a loaded 2-core machine up to a tenth of them)
    recorded = ts["fired"].sum(axis=0).tolist()
    assert all(0 <= b - r <= max(2, 0.2 * b) for b, r in zip(summary["broadcasts"], recorded)), \
        (summary["broadcasts"], recorded)
    check_recording(tmp_path / "run" / "recording.rrd", 300, 10, recorded, run_id, late=2)
    e2e.assert_no_process_left(run_id)


def test_realtime_with_loss_and_a_crash_that_restarts(tmp_path, run_id):
    """Loss, a delay, a cut, a partition and a crash with restart work in the realtime mode (docs/guide/faults.md)."""
    cfg = tmp_path / "faults.toml"
    cfg.write_text(f'include = "{REALTIME}"\nname = "rt-faults"\nduration = 5.0\n'
                   "[network]\nloss = 0.3\ndelay_ms = 20\n"
                   '[[faults]]\nkind = "cut"\nfrom = 1\nto = 2\nstart = 0.2\nend = 0.6\n'
                   '[[faults]]\nkind = "partition"\ngroups = [[1, 2], [3, 4]]\nstart = 3.0\nend = 4.0\n'
                   '[[faults]]\nkind = "crash"\nrobot = 3\nat = 1.0\nrestart = 1.5\npolicy = "hold"\n')
    proc = _launch(cfg, tmp_path / "run", run_id)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True and summary["mode"] == "realtime"
    net = summary["network"]
    tot = net["totals"]
    for name, row in [*net["links"].items(), ("totals", tot)]:  # every message accounted for
        assert row["sent"] == sum(row[c] for c in ("delivered", "lost", "cut", "stale", "dropped",
                                                   "in_flight_at_end")), name
    # sent is what the senders broadcast (a ring: each broadcast on one link), not only what arrived
    for j in range(1, 5):
        assert net["links"][f"{j}->{j % 4 + 1}"]["sent"] == summary["broadcasts"][j - 1]
    # the loss draw (p = 0.3) decides the messages a receiver took in: delivered, lost or superseded. (What it
    # never took in, because the run ended or a loaded machine held it in the transport, is in flight at the end.)
    drawn = tot["delivered"] + tot["lost"] + tot["stale"]
    assert drawn > 500
    assert 0.24 < tot["lost"] / drawn < 0.36
    # the cut (1 -> 2, 0.2-0.6 s) and the partition (2 -> 3 and 4 -> 1, 3-4 s) cut what their senders broadcast
    # inside them, and nothing else. (A loaded machine can stall a realtime agent through a whole interval: then
    # it broadcast nothing there, and nothing is cut.)
    dt = summary["dt"]
    fired = ts["fired"]

    def sent_inside(robot, t0, t1, edge=0):  # broadcasts of ``robot`` in [t0, t1), ``edge`` steps in or out
        return int(fired[round(t0 / dt) + edge:round(t1 / dt) - edge, robot - 1].sum())

    for link, robot, (t0, t1) in (("1->2", 1, (0.2, 0.6)), ("2->3", 2, (3.0, 4.0)), ("4->1", 4, (3.0, 4.0))):
        cut = net["links"][link]["cut"]
        assert cut > 0 or sent_inside(robot, t0, t1, edge=2) == 0, (link, net["links"][link])
        assert cut == 0 or sent_inside(robot, t0, t1, edge=-2) > 0, (link, net["links"][link])
    assert sent_inside(1, 0.2, 0.6) + sent_inside(2, 3.0, 4.0) + sent_inside(4, 3.0, 4.0) > 0
    assert net["links"]["3->4"]["cut"] == 0
    # a 20 ms delay (10 steps of 2 ms) on the wall clock: nothing is used sooner, so the information is older
    for name, link in net["links"].items():
        assert link["mean_delay_steps"] >= 10 and link["delivered"] > 0, name
    assert summary["information_age_ms"]["median"] >= 20.0
    crash = next(f for f in net["faults"] if f["kind"] == "crash")
    k_crash, k_back = round(1.0 / dt), round(1.5 / dt)
    assert k_crash <= crash["crash_detected_step"] < k_back
    # time does not stop in the realtime mode; the fresh agent was started ahead (asleep, imports and kernels
    # loaded before the run began) and is woken when the crash is seen, so it joins after its restart step and
    # before the end (how soon after is the machine's: seconds on an overloaded one, moments on a quiet one)
    assert crash["rejoined_step"] is not None and k_back <= crash["rejoined_step"] <= summary["steps"]
    # hold: robot 3 stands still from its crash until its fresh agent has joined
    x3 = ts["x"][:, 2]
    k_join = crash["rejoined_step"]
    np.testing.assert_array_equal(x3[k_crash + 1:k_join], np.broadcast_to(x3[k_crash + 1], x3[k_crash + 1:k_join].shape))
    assert np.abs(x3[-1] - x3[k_join]).max() > 0.01  # and moves again afterwards
    # it broadcasts again after it rejoined, never while it was down
    assert ts["fired"][k_join:, 2].any() and not ts["fired"][k_crash + 1:k_join, 2].any()
    e2e.assert_no_process_left(run_id)


def test_the_shell_launcher_runs_realtime_and_an_interrupted_run_leaves_its_folder(tmp_path, run_id):
    obs = e2e.Observer(e2e.free_port(1))
    script = str(e2e.ROOT / "scripts" / "launch_swarm.sh")
    proc = subprocess.Popen([script, str(REALTIME), "--mode", "realtime", "--set", "duration=60.0",
                             "--out", str(tmp_path / "stopped"), "--run", run_id, "--port", str(e2e.free_port()),
                             "--quiet", "--no-plots", "--no-rerun", "--connect", obs.endpoint, "--insecure"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        e2e.wait_for_states(obs, proc, 4 * 500)  # 1 s of the wall clock
        os.killpg(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=60)
        assert proc.returncode == 130
        summary, ts = e2e.load_run(tmp_path / "stopped")
        assert summary["mode"] == "realtime" and summary["complete"] is False
        assert 500 <= summary["steps_done"] < 30000 and ts["x"].shape[0] == summary["steps_done"]
        assert summary["deadline_misses"]["steps"] >= 500
    finally:
        e2e.terminate(proc, signal.SIGKILL)
        obs.close()
    e2e.assert_no_process_left(run_id)
