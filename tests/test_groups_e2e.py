"""End to end: agent processes of several robots each (docs/guide/big-teams.md), real processes over real
Zenoh, against the batch engine."""

import os
import subprocess
import threading
import time

import numpy as np
import pytest

from etswarm import scenario
from etswarm.engine import batch

import e2e


@pytest.fixture
def run_id(request):
    rid = f"t{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _agent_processes(run_id) -> int:
    n = 0
    for p in e2e.project_processes(run_id):
        try:
            cmd = p.cmdline()
        except Exception:
            continue
        n += "agent" in cmd[1:3] and "-m" in cmd[1:3]
    return n


def _assert_equal_to_batch(ts, res):
    np.testing.assert_array_equal(ts["fired"], res.fired)
    np.testing.assert_array_equal(ts["x"], res.x)  # bit for bit
    np.testing.assert_array_equal(ts["estimation_error"], res.estimation_error)
    np.testing.assert_array_equal(ts["formation_error"], res.formation_error)


def test_64_robots_in_16_secure_processes_of_4_equal_the_batch_engine(tmp_path, run_id):
    """swarm-64: 4 agents a process ([deployment] agents_per_process), TLS with each robot's own identity, links
    along the graph only (peer_links = "graph"): the same run as the batch engine, bit for bit."""
    sets = ["duration=0.3"]
    cmd = e2e.ETSWARM.split() + ["launch", "swarm-64", "--out", str(tmp_path / "run"), "--run", run_id,
                                 "--port", str(e2e.free_port(70)), "--quiet", "--no-plots", "--no-rerun",
                                 *[a for s in sets for a in ("--set", s)]]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = []
    done = threading.Event()

    def count():  # how many agent processes run this run, while it runs
        while not done.is_set():
            seen.append(_agent_processes(run_id))
            time.sleep(0.5)

    t = threading.Thread(target=count, daemon=True)
    t.start()
    try:
        _, err = proc.communicate(timeout=240)
    finally:
        done.set()
        t.join()
    assert proc.returncode == 0, err
    assert max(seen) == 16  # (never 64: the groups are real)
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True and summary["n_robots"] == 64
    assert set(summary["startup_s"]) == {"plant", *map(str, range(1, 65))}  # every robot joined by itself
    assert summary["rejected"] == {}
    assert summary["identities"]  # a secure run: each robot authenticated as itself
    res = batch.simulate(scenario.load("swarm-64", overrides=sets))
    _assert_equal_to_batch(ts, res)
    assert summary["broadcasts"] == res.broadcasts.tolist()
    e2e.assert_no_process_left(run_id)


@pytest.mark.parametrize("fault,links", [
    # robot 4 shares its process; the fresh agent of 3 links to its neighbours 2 and 4 itself (graph links)
    ('{kind = "crash", robot = 3, at = 0.4, restart = 0.9}', "graph"),
    ('{kind = "crash", robot = 2, at = 0.6, policy = "last"}', "mesh"),  # robot 1 shares its process; 2 stays down
])
def test_a_crash_of_one_agent_of_a_group_leaves_the_others_running(tmp_path, run_id, fault, links):
    """Two robots a process: the crash fault ends one robot's session only; its process partner keeps reporting
    every step (the plant would end the run otherwise), and the run equals the batch engine."""
    sets = ["duration=1.5", f"faults=[{fault}]", f"deployment.peer_links='{links}'"]
    proc = e2e.run_launch(tmp_path / "run", run_id, *[a for s in sets for a in ("--set", s)], "--trigger", "always",
                          "--agents-per-process", "2")
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True
    res = batch.simulate(scenario.load(e2e.THESIS, overrides=sets, trigger="always"))
    _assert_equal_to_batch(ts, res)
    assert summary["network"]["links"] == res.network["links"]
    (f,) = summary["network"]["faults"]
    assert f["crash_detected_step"] is not None and f["crash_detected_step"] >= f["start_step"]
    if "restart" in fault:
        assert f["rejoined_step"] == f["end_step"]
    crashed = 3 if "robot = 3" in fault else 2
    partner = 4 if crashed == 3 else 1
    # the partner broadcast at every step of the run (trigger always), the crashed robot only while it was up
    assert summary["broadcasts"][partner - 1] == res.broadcasts[partner - 1] == 1501
    assert summary["broadcasts"][crashed - 1] < 1501
    e2e.assert_no_process_left(run_id)
