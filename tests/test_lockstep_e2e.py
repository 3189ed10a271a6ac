"""End to end: the plant and one agent per robot as real processes over real Zenoh (docs/guide/launch.md).

Lockstep mode must equal the batch engine: same positions and errors to 1e-9,
the same trigger decision at every step, and message counts that an
independent Zenoh subscriber confirms.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm.runtime import stopping
from etswarm.engine.summary import summarize
from etswarm import scenario

import e2e


@pytest.fixture
def run_id(request):
    rid = f"t{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _batch(duration, *sets, trigger=None, tasks=None):
    scn = scenario.load(e2e.THESIS, overrides=[f"duration={duration}", *sets], trigger=trigger, tasks=tasks)
    return batch.simulate(scn)


def _assert_equal_to_batch(ts, res):
    np.testing.assert_array_equal(ts["fired"], res.fired)
    np.testing.assert_allclose(ts["x"], res.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["estimation_error"], res.estimation_error, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["centroid_error"], res.centroid_error, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["formation_error"], res.formation_error, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["last_update"], res.last_update, atol=1e-12, rtol=0)


def _check_counts(obs, summary, n_robots, steps):
    msgs = summary["messages"]
    assert msgs["estimate_published"] == sum(summary["broadcasts"])
    for i in range(1, n_robots + 1):
        assert obs.count("agent", i, "estimate", "estimate") == summary["broadcasts"][i - 1]
    assert obs.count("agent", None, "estimate", "estimate") == msgs["estimate_published"]
    assert obs.count("plant", None, "state") == msgs["state_published"]  # init, K ticks, stop
    assert obs.count("plant", None, "state", "init") + obs.count("plant", None, "state", "state") == n_robots * (steps + 1)
    assert obs.count("agent", None, "input", "init") + obs.count("agent", None, "input", "input") \
        == msgs["input_published"] == n_robots * (steps + 1)


@pytest.mark.parametrize("trigger,tasks", [("estimation_error", "both"), ("always", "both"), ("periodic", "both"),
                                           ("lyapunov", "both"), ("estimation_error", "centroid"),
                                           ("lyapunov", "formation")])
def test_lockstep_equals_the_batch_engine(tmp_path, run_id, trigger, tasks):
    duration = 1.0
    obs = e2e.Observer(e2e.free_port(1))
    try:
        proc = e2e.run_launch(tmp_path / "run", run_id, "--trigger", trigger, "--tasks", tasks,
                              "--set", f"duration={duration}", "--connect", obs.endpoint)
        time.sleep(0.3)  # the last reports may still be in flight to the observer
        assert proc.returncode == 0, proc.stderr
        summary, ts = e2e.load_run(tmp_path / "run")
        assert summary["mode"] == "lockstep" and summary["complete"] is True
        res = _batch(duration, trigger=trigger, tasks=tasks)
        _assert_equal_to_batch(ts, res)
        assert summary["broadcasts"] == res.broadcasts.tolist()
        _check_counts(obs, summary, 4, 1000)
        # no loss in lockstep: every link delivered every broadcast of its sender (ring: j -> j+1)
        for j in range(1, 5):
            assert summary["messages"]["estimate_delivered"][f"{j}->{j % 4 + 1}"] == summary["broadcasts"][j - 1]
        assert summary["ticks_per_s"] > 0 and set(summary["startup_s"]) == {"plant", "1", "2", "3", "4"}
        assert summary["rejected"] == {}
    finally:
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_fan_out_graph_starts_exactly_and_equals_batch(tmp_path, run_id):
    """Every agent sends to three others: start-up must confirm each receiver, not just one."""
    sets = ["graph.kind=complete", "duration=0.8"]
    obs = e2e.Observer(e2e.free_port(1))
    try:
        proc = e2e.run_launch(tmp_path / "run", run_id, *[a for s in sets for a in ("--set", s)],
                              "--trigger", "always", "--connect", obs.endpoint)
        time.sleep(0.3)
        assert proc.returncode == 0, proc.stderr
        summary, ts = e2e.load_run(tmp_path / "run")
        res = _batch(0.8, "graph.kind=complete", trigger="always")
        _assert_equal_to_batch(ts, res)
        delivered = summary["messages"]["estimate_delivered"]
        assert len(delivered) == 12 and all(v == 801 for v in delivered.values())
        _check_counts(obs, summary, 4, 800)
    finally:
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_rogue_messages_are_rejected_counted_and_the_run_goes_on(tmp_path, run_id):
    """Garbage on a neighbour's key: dropped, counted in summary.json, and the run still equals batch."""
    import msgpack

    from etswarm.wire import keys, layout, transport, schema as wire

    obs = e2e.Observer(e2e.free_port(1))
    proc = None
    try:
        proc = e2e.start_observed_launch(tmp_path / "run", run_id, obs, 3.0, min_ticks=400)
        key = keys.estimate(run_id, 4)  # robot 1 listens to robot 4
        pub = transport.reliable_publisher(obs.session, key)
        bad_nan = np.zeros((4, 2))
        bad_nan[0, 0] = np.nan
        rogue = [b"not msgpack at all", msgpack.packb({"v": 7, "kind": "estimate", "from": 4, "step": 1, "seq": 10**6}),
                 wire.encode("estimate", 4, 1, 10**6, {"xhat": bad_nan}),
                 wire.encode("estimate", 4, 1, 10**6, {"xhat": np.zeros((3, 2))}),
                 wire.encode("estimate", 3, 1, 10**6, {"xhat": np.zeros((4, 2))}),
                 wire.encode("estimate", 4, 1, 0, {"xhat": np.zeros((4, 2))}),
                 layout.estimate_layout(4, 2).encode(3, 1, 10**6, np.zeros((4, 2)))]  # fixed width, wrong sender
        for payload in rogue:
            pub.put(payload)
        # and on the plant's input key of robot 1: fixed-width reports of another robot and of a step long
        # past, and a general-width one whose count is not a number
        pub_in = transport.reliable_publisher(obs.session, keys.input_(run_id, 1))
        report = layout.input_layout("input", 4, 2)
        for payload in [report.encode(2, 5, 5, np.zeros(2), np.zeros((4, 2)), 0, False, 0, 0.0, 0.0),
                        report.encode(1, 10**6, 5, np.zeros(2), np.zeros((4, 2)), 0, False, 0, 0.0, 0.0),
                        wire.encode("input", 1, 10**6, 5, {"u": np.zeros(2), "xhat": np.zeros((4, 2))}, count="x")]:
            pub_in.put(payload)
        out, err = proc.communicate(timeout=90)
        assert proc.returncode == 0, err
        summary, ts = e2e.load_run(tmp_path / "run")
        rej = summary["rejected_by_reason"]
        # each counted on the robot whose key carried it: 7 on robot 4's estimate key (robot 1 read them), 3 on
        # robot 1's input key (the plant)
        assert {who: sum(r.values()) for who, r in summary["rejected"].items()} == {"1": 3, "4": 7}
        assert summary["rejected_by_receiver"]["plant"] == {"1": summary["rejected"]["1"]}
        assert rej.get("malformed") == 2 and rej.get("version") == 1 and rej.get("nonfinite") == 1
        assert rej.get("shape") == 1 and rej.get("sender_mismatch") == 3
        assert rej.get("stale", 0) + rej.get("duplicate", 0) == 1 and rej.get("out_of_range") == 1  # (step 10**6)
        _assert_equal_to_batch(ts, _batch(3.0))
    finally:
        if proc is not None:
            e2e.terminate(proc, signal.SIGKILL)
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_a_killed_agent_ends_the_run_with_a_readable_incomplete_folder(tmp_path, run_id):
    obs = e2e.Observer(e2e.free_port(1))
    proc = None
    try:
        proc = e2e.start_observed_launch(tmp_path / "run", run_id, obs, 60.0, min_ticks=800)
        victim = [p for p in e2e.project_processes(run_id) if "agent" in p.cmdline() and "2" in p.cmdline()[
            p.cmdline().index("--id") + 1:p.cmdline().index("--id") + 2]]
        assert len(victim) == 1
        t_kill = time.monotonic()
        victim[0].kill()
        out, err = proc.communicate(timeout=60)
        ended_after = time.monotonic() - t_kill
        assert proc.returncode not in (0, None)
        assert ended_after < 15, f"the run took {ended_after:.1f} s to notice"
        summary, ts = e2e.load_run(tmp_path / "run")
        assert summary["complete"] is False
        assert summary["missing_agents"] == [2] and "agent 2" in summary["error"]
        n = summary["steps_done"]
        assert 200 < n < 60001 and ts["x"].shape == (n, 4, 2)
        # what was recorded is still the batch engine's run
        res = _batch(60.0)
        np.testing.assert_allclose(ts["x"], res.x[:n], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(ts["fired"], res.fired[:n])
    finally:
        if proc is not None:
            e2e.terminate(proc, signal.SIGKILL)
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_agents_exit_when_the_plant_dies(tmp_path, run_id):
    """Processes started by hand (no launcher to clean up): kill -9 the plant while the run goes, the agents
    leave by themselves."""
    port = e2e.free_port()
    obs = e2e.Observer(port + 10)  # (the plant links to it: its ticks show the run is going)
    env = dict(os.environ)
    common = [str(e2e.THESIS), "--run", run_id, "--set", "duration=60.0", "--insecure"]
    plant = subprocess.Popen([sys.executable, "-m", "sim_server", *common, "--listen", f"tcp/127.0.0.1:{port}",
                              "--connect", obs.endpoint, "--out", str(tmp_path / "run"), "--quiet", "--no-plots"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)
    agents = [subprocess.Popen([sys.executable, "-m", "agent", *common, "--id", str(i), "--listen",
                                f"tcp/127.0.0.1:{port + i}", "--connect", f"tcp/127.0.0.1:{port}"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)
              for i in range(1, 5)]
    try:
        deadline = time.monotonic() + 120  # (start-up on a loaded machine: imports and kernels, five processes)
        while obs.count(kind="state") < 200 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert obs.count(kind="state") >= 200, "the run never started"
        assert plant.poll() is None and all(a.poll() is None for a in agents)
        plant.kill()
        for a in agents:  # (long before the 60 s run could end: 200 s of ticks at the least)
            a.wait(timeout=60)
        assert all(a.returncode == 3 for a in agents)  # EXIT_PLANT_GONE
    finally:
        obs.close()
        for p in [plant, *agents]:
            if p.poll() is None:
                p.kill()
        errs = [p.communicate()[1].decode() for p in [plant, *agents]][1:]
    for err in errs:  # each saw the plant go
        assert re.search(r"plant vanished|no message from the plant", err), err
    e2e.assert_no_process_left(run_id)


def test_two_launches_at_once_on_the_default_port(tmp_path):
    procs = []
    rids = [f"twin{os.getpid()}a", f"twin{os.getpid()}b"]
    try:
        for k, rid in enumerate(rids):
            cmd = e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--out", str(tmp_path / rid), "--run", rid,
                                         "--quiet", "--no-plots", "--set", "duration=1.5"]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                          start_new_session=True))
            time.sleep(1.5)
        outs = [p.communicate(timeout=120) for p in procs]
        for p, (out, err) in zip(procs, outs):
            assert p.returncode == 0, err
        assert "is taken" in outs[1][1]
        res = _batch(1.5)
        for rid in rids:
            summary, ts = e2e.load_run(tmp_path / rid)
            assert summary["complete"] and summary["run_id"] == rid
            _assert_equal_to_batch(ts, res)
    finally:
        for p in procs:
            e2e.terminate(p, signal.SIGKILL)
        for rid in rids:
            e2e.kill_tagged(rid)


def test_launch_swarm_script_runs_and_stops_on_sigterm(tmp_path, run_id):
    script = str(e2e.ROOT / "scripts" / "launch_swarm.sh")
    port = e2e.free_port()
    proc = subprocess.run([script, str(e2e.THESIS), "--set", "duration=1.0", "--out", str(tmp_path / "ok"),
                           "--run", run_id, "--port", str(port), "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "ok")
    assert summary["complete"] and summary["steps_done"] == 1001
    _assert_equal_to_batch(ts, _batch(1.0))
    e2e.assert_no_process_left(run_id)

    rid2 = run_id + "x"
    obs = e2e.Observer(e2e.free_port(1))
    proc = subprocess.Popen([script, str(e2e.THESIS), "--set", "duration=60.0", "--out", str(tmp_path / "stopped"),
                             "--run", rid2, "--port", str(e2e.free_port()), "--quiet", "--no-plots",
                             "--connect", obs.endpoint, "--insecure"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        e2e.wait_for_states(obs, proc, 300)  # ticking: there is something to keep
        os.kill(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=60)
        assert proc.returncode == 130
        summary, ts = e2e.load_run(tmp_path / "stopped")
        assert summary["complete"] is False and summary["steps_done"] > 1
        assert ts["x"].shape[0] == summary["steps_done"]
    finally:
        e2e.terminate(proc, signal.SIGKILL)
        e2e.kill_tagged(rid2)
        obs.close()
    e2e.assert_no_process_left(rid2)


@pytest.mark.parametrize("who", ["sim_server", "agent"])
def test_a_process_stopped_while_it_starts_exits_without_a_traceback(tmp_path, run_id, who):
    """SIGINT (Ctrl-C) or SIGTERM (the launcher) at any moment of a process's start-up: the interpreter's own,
    importing, loading the scenario and kernels, or waiting for the others. Exit 130 or 143, two lines at most,
    no traceback."""
    cmd = [sys.executable, "-m", who, str(e2e.THESIS), "--run", run_id, "--listen",
           f"tcp/127.0.0.1:{e2e.free_port()}", "--no-rerun", "--insecure"]
    # each moment once, the two signals taking turns (each start costs a second or two of the suite)
    for n, delay in enumerate((0.02, 0.15, 0.3, 0.45, 0.6, 0.8, 1.0, 1.3, 1.7)):
        for sig in ((signal.SIGINT, signal.SIGTERM)[n % 2],):
            # (a fresh run folder each time: a folder with a result in it is refused)
            own = ["--out", str(tmp_path / f"run-{delay}-{sig}"), "--quiet", "--no-plots"] if who == "sim_server" \
                else ["--id", "1"]
            with stopping.held_stops():  # as the launcher and the plant start them
                proc = subprocess.Popen(cmd + own, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        cwd=e2e.ROOT)
            try:
                time.sleep(delay)
                proc.send_signal(sig)
                out, err = proc.communicate(timeout=20)  # a lost stop request would wait for peers much longer
            finally:
                e2e.terminate(proc, signal.SIGKILL)
            # (held until its handler is in, a stop is never taken the default way, however loaded the machine)
            assert proc.returncode in (130, 143), (delay, sig, err)
            assert "Traceback" not in err + out, (delay, sig, err)
            assert len([ln for ln in err.splitlines() if ln.strip()]) <= 2, (delay, sig, err)


def test_a_standby_agent_leaves_on_sigterm_or_at_the_end_of_its_input(run_id):
    """The fresh agent of a crash fault waits asleep on stdin: SIGTERM still stops it (143), and the end of its
    input (the plant ended without needing it) sends it away."""
    cmd = [sys.executable, "-m", "agent", str(e2e.THESIS), "--run", run_id, "--id", "2", "--standby", "--no-rerun",
           "--insecure",
           "--listen", f"tcp/127.0.0.1:{e2e.free_port()}"]
    for how in ("sigterm", "eof"):
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True, cwd=e2e.ROOT)
        try:
            time.sleep(2.5)  # ready and asleep by now
            assert proc.poll() is None
            if how == "sigterm":
                proc.send_signal(signal.SIGTERM)  # (communicate then closes its stdin: the stop must win)
            _, err = proc.communicate(timeout=10)  # closes stdin: the end of its input
        finally:
            e2e.terminate(proc, signal.SIGKILL)
        assert proc.returncode == (143 if how == "sigterm" else 3), err
        assert "Traceback" not in err


def test_launch_config_errors_are_one_line_before_any_process_starts(tmp_path):
    proc = subprocess.run(e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--set", "trigger.sigma=2",
                                                 "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "trigger.sigma" in lines[0]
    assert not (tmp_path / "run").exists()


def test_an_agent_that_cannot_start_ends_the_run_quickly(tmp_path, run_id):
    """Agent 3 cannot open its Zenoh session (a bad endpoint): the launch stops instead of waiting for it."""
    from etswarm.app import launch

    plan = launch.make_plan(e2e.THESIS, overrides=["duration=5.0"], out=str(tmp_path / "run"), run_id=run_id,
                            port=e2e.free_port(), plant_args=["--quiet", "--no-plots"])
    group_cmd = plan.group_cmd

    def broken(robots, **kw):
        cmd = group_cmd(robots, **kw)
        if robots == [3]:
            cmd[cmd.index("--listen") + 1] = "tcp/999.999.999.999:1"
        return cmd

    plan.group_cmd = broken
    t0 = time.monotonic()
    status = launch.run(plan)
    took = time.monotonic() - t0
    assert status != 0
    assert took < 40, f"the launch took {took:.1f} s to give up"
    summary, ts = e2e.load_run(tmp_path / "run")  # the plant still wrote its (empty, incomplete) folder
    assert summary["complete"] is False
    e2e.assert_no_process_left(run_id)


@pytest.mark.parametrize("sets", [
    ["network.loss=0.3", "network.delay_steps=5", "network.jitter_steps=3",
     'faults=[{kind = "cut", from = 1, to = 2, start = 0.3, end = 0.6}, '
     '{kind = "partition", groups = [[1, 2], [3, 4]], start = 0.8, end = 1.1}]'],
    ["network.burst={enter_bad = 0.05, leave_bad = 0.2, loss_in_bad = 0.8}",
     "network.links=[{from = 4, to = 1, delay_steps = 12}]"],
    ['faults=[{kind = "crash", robot = 3, at = 0.4, restart = 0.9}]'],
    ['faults=[{kind = "crash", robot = 2, at = 0.6, policy = "last"}]'],
    # noise on, random initial estimates, and a delay that leaves messages in flight at the end
    ["noise.position_std=0.02", "noise.input_std=0.05", "network.delay_steps=40",
     'robots.initial_estimates={random = "normal", mean = "true", std = 0.5}'],
])
def test_lockstep_with_network_faults_equals_the_batch_engine(tmp_path, run_id, sets):
    """docs/guide/faults.md in both engines: same trajectories, decisions and message accounting with every fault kind."""
    args = [a for s in ["duration=1.5", *sets] for a in ("--set", s)]
    proc = e2e.run_launch(tmp_path / "run", run_id, *args, "--trigger", "always")
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True
    res = _batch(1.5, *sets, trigger="always")
    _assert_equal_to_batch(ts, res)
    assert summary["network"]["links"] == res.network["links"]
    assert summary["network"]["totals"] == res.network["totals"]
    for name, row in [*summary["network"]["links"].items(), ("totals", summary["network"]["totals"])]:
        assert row["sent"] == sum(row[c] for c in ("delivered", "lost", "cut", "stale", "dropped",
                                                   "in_flight_at_end")), name
    for f in summary["network"]["faults"]:
        if f["kind"] == "crash":
            assert f["crash_detected_step"] is not None and f["crash_detected_step"] >= f["start_step"]
            if f["end_step"] <= 1500:
                assert f["rejoined_step"] == f["end_step"] and f["rejoin_wall_s"] < 30
    e2e.assert_no_process_left(run_id)


@pytest.mark.parametrize("trigger", ["lyapunov"])  # (the trigger that reads the predicted own position)
def test_fault_detection_and_accommodation_in_agents_equal_the_batch_engine(tmp_path, run_id, trigger):
    """Actuator faults applied by the plant, residuals, alarms and the accommodation computed in every agent
    process: the same numbers as the batch engine, with noise and an agent that crashes and restarts (its
    detector starts afresh). Lyapunov's trigger reads the own position the agent predicts: it must see the
    faulty actuator as the plant applies it."""
    sets = ["duration=7.0", "noise.position_std=0.01", "noise.input_std=0.02",
            "detection={accommodate = true}",
            'faults=[{kind = "actuator", robot = 3, start = 5.0, bias = [0.3, -0.2]}, '
            '{kind = "actuator", robot = 1, start = 1.0, end = 1.5, gain = 0.5}, '
            '{kind = "crash", robot = 2, at = 2.0, restart = 3.0}]']
    proc = e2e.run_launch(tmp_path / "run", run_id, *[a for s in sets for a in ("--set", s)], "--trigger", trigger)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    res = _batch(7.0, *sets[1:], trigger=trigger)
    _assert_equal_to_batch(ts, res)
    np.testing.assert_array_equal(ts["alarm"], res.alarm)
    np.testing.assert_allclose(ts["residual"], res.residual, atol=1e-12, rtol=0)  # NaN where agent 2 is gone
    assert np.isnan(ts["residual"][2500, 1]).all() and not np.isnan(ts["residual"][3500, 1]).any()
    assert (ts["alarm"][-1] != 0).any()  # (the detector did isolate)
    batch_summary = summarize(res)
    assert summary["detection"] == json.loads(json.dumps(batch_summary["detection"]))
    e2e.assert_no_process_left(run_id)


def test_an_agent_that_dies_while_it_starts_ends_the_start_up_at_once(tmp_path, run_id):
    """An agent whose process ends while it starts (here killed: its in-neighbour 4 never came, so it was still
    waiting) is noticed by its start-up token going: the plant ends the start-up with that agent named, long
    before its start-up timeout, and leaves a readable run folder."""
    from etswarm.wire import keys, transport

    base = e2e.free_port()
    plant_ep = f"tcp/127.0.0.1:{base}"
    out = tmp_path / "run"
    plant = subprocess.Popen([sys.executable, "-m", "sim_server", str(e2e.THESIS), "--run", run_id, "--listen",
                              plant_ep, "--out", str(out), "--insecure", "--quiet", "--no-plots", "--no-rerun",
                              "--startup-timeout", "300"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             cwd=e2e.ROOT, start_new_session=True)
    agents = {i: subprocess.Popen([sys.executable, "-m", "agent", str(e2e.THESIS), "--id", str(i), "--run", run_id,
                                   "--listen", f"tcp/127.0.0.1:{base + i}", "--connect", plant_ep, "--insecure"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=e2e.ROOT,
                                  start_new_session=True)
              for i in (1, 2, 3)}
    session = transport.open_session(str(e2e.SESSION), listen=[f"tcp/127.0.0.1:{base + 9}"], connect=[plant_ep])
    seen = []
    sub = session.liveliness().declare_subscriber(keys.starting(run_id, 1), lambda s: seen.append(str(s.kind)),
                                                  history=True)
    try:
        deadline = time.monotonic() + 90
        while not seen:
            assert time.monotonic() < deadline and plant.poll() is None, "agent 1 never declared its start-up token"
            time.sleep(0.05)
        e2e.terminate(agents[1], signal.SIGKILL)
        _, err = plant.communicate(timeout=60)  # (the start-up timeout would be 300 s)
    finally:
        sub.undeclare()
        session.close()
        for p in [plant, *agents.values()]:
            e2e.terminate(p, signal.SIGKILL)
            p.communicate(timeout=10)
    assert plant.returncode != 0, err
    assert "agent 1 ended before the run began" in err, err
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and "agent 1 ended" in summary.get("error", ""), summary
    e2e.assert_no_process_left(run_id)
