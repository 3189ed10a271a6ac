"""Hostile input against real launches (docs/reference/rejections.md): forged messages, a stalled observer, colliding launches, a
killed plant, Ctrl-C at any moment. Real processes, real Zenoh sessions on loopback."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm.wire import keys, layout, transport, schema as wire
from etswarm import scenario

import e2e


@pytest.fixture
def run_id(request):
    rid = f"h{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _batch(duration, *sets):
    return batch.simulate(scenario.load(e2e.THESIS, overrides=[f"duration={duration}", *sets]))


def _equal(ts, res):
    np.testing.assert_array_equal(ts["fired"], res.fired)
    np.testing.assert_allclose(ts["x"], res.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["estimation_error"], res.estimation_error, atol=1e-9, rtol=0)


class Watcher(e2e.Observer):
    """An observer that also remembers the newest step and robot 4's newest broadcast it saw."""

    def __init__(self, port):
        super().__init__(port)
        self.step, self.seq4 = 0, -1

    def _on(self, sample):
        super()._on(sample)
        key = str(sample.key_expr)
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        if key.endswith("/plant/1/state") and msg.kind == "state":
            self.step = max(self.step, msg.step)
        if key.endswith("/agent/4/estimate") and msg.kind == "estimate":
            self.seq4 = max(self.seq4, msg.seq)


def test_the_worst_messages_into_a_real_launch_change_nothing_and_are_counted(tmp_path, run_id):
    obs = Watcher(e2e.free_port(1))
    proc = None
    try:
        proc = e2e.start_observed_launch(tmp_path / "run", run_id, obs, 3.0, min_ticks=400)
        est = transport.reliable_publisher(obs.session, keys.estimate(run_id, 4))  # robot 1 listens to robot 4
        state = transport.reliable_publisher(obs.session, keys.state(run_id, 2))
        inp = transport.reliable_publisher(obs.session, keys.input_(run_id, 3))
        lay = layout.estimate_layout(4, 2)
        z = np.zeros((4, 2))
        nan = z.copy()
        nan[1, 1] = np.nan
        k, s = obs.step, obs.seq4
        assert s >= 0 and k - s > 40  # (it saw robot 4's broadcasts: one a step at most)
        forged = {  # reason -> what is sent on robot 4's estimate key
            "out_of_range": [lay.encode(4, k, 10**9, z),  # a huge seq
                             lay.encode(4, 10**12, s + 1, z),  # a huge stamp
                             lay.encode(4, -5, s + 1, z)],  # a negative stamp
            # a seq that skips ahead (the ones between never come), far enough that robot 1 cannot have heard it
            "gap": [lay.encode(4, k, s + max(10, (k - s) // 2), z)],
            "nonfinite": [wire.encode("estimate", 4, k, s + 1, {"xhat": nan})],
            "sender_mismatch": [lay.encode(2, k, s + 1, z)],  # robot 2's on robot 4's key
            "shape": [wire.encode("estimate", 4, k, s + 1, {"xhat": np.zeros((3, 2))})],
        }
        for payloads in forged.values():
            for p in payloads:
                est.put(p)
        state.put(wire.encode("state", 0, 10**12, 10**12, {"x": np.zeros(2)}))  # a tick of a step far away
        inp.put(layout.input_layout("input", 4, 2).encode(3, 10**12, 0, np.zeros(2), z, 0, False, 0, 0.0, 0.0))
        out, err = proc.communicate(timeout=90)
        assert proc.returncode == 0, err
        summary, ts = e2e.load_run(tmp_path / "run")
        assert summary["complete"] is True
        _equal(ts, _batch(3.0))
        rej = summary["rejected_by_reason"]
        assert set(summary["rejected"]) == {"plant", "3", "4"}  # whose keys carried them
        for reason, payloads in forged.items():  # agent 1's counts, in summary.json through its reports
            n = len(payloads) + (2 if reason == "out_of_range" else 0)  # + the state and the report
            assert rej.get(reason) == n, (reason, rej)
    finally:
        if proc is not None:
            e2e.terminate(proc, signal.SIGKILL)
        obs.close()
    e2e.assert_no_process_left(run_id)


OBSERVER = r"""
import sys, time, zenoh
s = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
seen = [0]
def on(sample):
    seen[0] += 1
sub = s.declare_subscriber("etswarm/**", on)
while seen[0] < 200:
    time.sleep(0.01)
print("seen", seen[0], flush=True)
while True:
    time.sleep(1)
"""


def test_an_observer_that_stops_reading_never_slows_the_run(tmp_path, run_id):
    """An observer (the run's observer credential) subscribes to everything, then is stopped (SIGSTOP) for
    longer than the agent timeout: the run goes on at its pace and equals simulate."""
    launch = e2e.SecureLaunch(tmp_path, run_id, 6.0, "--agent-timeout", "2")
    observer = subprocess.Popen([sys.executable, "-c", OBSERVER, str(launch.observer_file)], stdout=subprocess.PIPE,
                                text=True, cwd=e2e.ROOT, start_new_session=True)
    try:
        line = [None]
        t = threading.Thread(target=lambda: line.__setitem__(0, observer.stdout.readline()), daemon=True)
        t.start()
        t.join(60)
        assert (line[0] or "").startswith("seen"), "the observer saw nothing of the run"
        os.kill(observer.pid, signal.SIGSTOP)  # it reads nothing from here on
        t_stop = time.monotonic()
        assert launch.wait() == 0, "".join(launch.err)
        stopped_for = time.monotonic() - t_stop
        summary, ts = e2e.load_run(launch.out)
        assert summary["complete"] is True
        _equal(ts, _batch(6.0))
        assert stopped_for > 2.0  # longer than the agent timeout: a blocked run would have failed by then
    finally:
        os.kill(observer.pid, signal.SIGCONT)
        observer.kill()
        observer.communicate()
        launch.kill()
    e2e.assert_no_process_left(run_id)


def test_launches_started_at_the_same_moment_all_complete(tmp_path):
    rids = [f"same{os.getpid()}{c}" for c in "abcd"]
    procs = []
    try:
        for rid in rids:
            cmd = e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--out", str(tmp_path / rid), "--run", rid,
                                         "--quiet", "--no-plots", "--no-rerun", "--set", "duration=1.0"]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                          start_new_session=True))
        outs = [p.communicate(timeout=180) for p in procs]
        for p, (out, err) in zip(procs, outs):
            assert p.returncode == 0, err
        res = _batch(1.0)
        ports = set()
        for rid in rids:
            summary, ts = e2e.load_run(tmp_path / rid)
            assert summary["complete"] and summary["run_id"] == rid
            _equal(ts, res)
        for out, err in outs:
            ports.add(re.search(r"plant on tls/127\.0\.0\.1:(\d+)", err).group(1))
        assert len(ports) == 4  # four blocks
    finally:
        for p in procs:
            e2e.terminate(p, signal.SIGKILL)
        for rid in rids:
            e2e.kill_tagged(rid)


def test_a_port_taken_by_another_program_is_named_and_a_launch_moves_on(tmp_path, run_id, monkeypatch, capsys):
    from etswarm.app import cli, launch

    base = e2e.free_port()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}  # cli.main sets its own
    try:
        code, err = _launch_beside_a_port_thief(cli, launch, base, tmp_path, run_id, monkeypatch, capsys)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    assert code == 0, err
    assert f"port {base + 2} (agent 2's) was taken by another program" in err
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True
    _equal(ts, _batch(0.5))
    e2e.assert_no_process_left(run_id)


def _launch_beside_a_port_thief(cli, launch, base, tmp_path, run_id, monkeypatch, capsys):
    import socket

    with socket.socket() as s:  # another program holds agent 2's port
        s.bind(("127.0.0.1", base + 2))
        s.listen()
        code = cli.main(["launch", str(e2e.THESIS), "--port", str(base), "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert code == 2 and f"port {base + 2} (agent 2's) is taken" in err
        # the launcher's check misses it (the program took it just after): agent 2 finds it taken, the run moves
        from etswarm.app.launch import ports

        real = ports.port_free
        monkeypatch.setattr(ports, "port_free", lambda p, host="127.0.0.1": True if p == base + 2 else real(p, host))
        monkeypatch.setattr(cli.procargs, "DEFAULT_PORT", base)
        code = cli.main(["launch", str(e2e.THESIS), "--out", str(tmp_path / "run"), "--run", run_id, "--quiet",
                         "--no-plots", "--no-rerun", "--set", "duration=0.5"])
        return code, capsys.readouterr().err


def test_a_killed_plant_is_said_in_one_line_and_leaves_a_summary(tmp_path, run_id):
    obs = e2e.Observer(e2e.free_port(1))
    proc = None
    try:
        proc = e2e.start_observed_launch(tmp_path / "run", run_id, obs, 60.0, min_ticks=300)
        plant = [p for p in e2e.project_processes(run_id) if "sim_server" in p.cmdline()]
        assert len(plant) == 1
        plant[0].kill()
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 1
        lines = [ln for ln in err.splitlines() if ln.startswith("etswarm:") and not _announced(ln)]
        assert len(lines) == 1 and "plant died (killed by SIGKILL)" in lines[0], err
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["complete"] is False and summary["error"] == "plant died (killed by SIGKILL)"
        assert (tmp_path / "run" / "config.toml").exists()
    finally:
        if proc is not None:
            e2e.terminate(proc, signal.SIGKILL)
        obs.close()
    e2e.assert_no_process_left(run_id)


def test_ctrl_c_at_any_moment_of_a_launch_is_one_line_and_130(tmp_path, run_id):
    for n, delay in enumerate((0.2, 0.5, 1.0, 2.0, 4.0)):  # (before 0.1 s Python itself is still starting)
        rid = f"{run_id}-{n}"
        cmd = e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--out", str(tmp_path / rid), "--run", rid,
                                     "--quiet", "--no-plots", "--no-rerun", "--set", "duration=30"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(delay)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
        finally:
            e2e.terminate(proc, signal.SIGKILL)
        assert proc.returncode == 130, (delay, err)
        assert "Traceback" not in err, (delay, err)
        lines = [ln for ln in err.splitlines() if ln.strip() and not _announced(ln)]
        assert len(lines) == 1 and "interrupted" in lines[0], (delay, err)
        e2e.assert_no_process_left(rid)


def _announced(line: str) -> bool:
    """The launch's own two lines at the start: where the plant listens, where observers connect."""
    return line.startswith(("etswarm: run ", "etswarm: observers:", "etswarm: --insecure:"))
