"""Real hosts on one machine (etswarm.app.hosts): runs across network namespaces joined by a bridge, real faults.

Every test here makes real namespaces, veth pairs and a bridge (root or CAP_NET_ADMIN; a machine that cannot
is skipped with its reason) and leaves none behind, even when it fails or kills its launcher.
"""

import os
import signal
import subprocess
import time

import numpy as np
import pytest

import e2e
from etswarm.engine import batch
from etswarm.app import hosts
from etswarm import scenario

REALTIME = e2e.ROOT / "config" / "thesis-realtime.toml"
FAN_OUT = 'graph={kind = "edges", edges = [[1, 2], [1, 3], [1, 4], [2, 1], [3, 2], [4, 3]]}'


def _namespaces_work() -> str | None:
    """None if this machine can make a namespace, else why not."""
    if not hosts.can_admin_network():
        return "needs root or CAP_NET_ADMIN to make network namespaces"
    probe = subprocess.run(["ip", "netns", "add", "etsw-probe-tests"], capture_output=True, text=True)
    subprocess.run(["ip", "netns", "delete", "etsw-probe-tests"], capture_output=True)
    return None if probe.returncode == 0 else f"ip netns add failed: {probe.stderr.strip()}"


WHY = _namespaces_work()
needs_netns = pytest.mark.skipif(WHY is not None, reason=f"this machine cannot make network namespaces: {WHY}")


@pytest.fixture
def run_id(request):
    rid = f"h{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


@pytest.fixture(autouse=True)
def nothing_left_behind():
    yield
    if WHY is None:
        left = hosts.leftovers()
        hosts.cleanup()  # (even when the test failed)
        assert not left, f"left behind: {left}"


def _launch(out, run_id, config, *extra, timeout=180):
    cmd = e2e.ETSWARM.split() + ["launch", str(config), "--out", str(out), "--run", run_id, "--port",
                                 str(e2e.free_port()), "--quiet", "--no-plots", "--no-rerun", *map(str, extra)]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, start_new_session=True)
    finally:
        e2e.kill_tagged(run_id)


def _equal_to_simulate(out, config, *sets):
    summary, ts = e2e.load_run(out)
    res = batch.simulate(scenario.load(config, overrides=list(sets)))
    np.testing.assert_array_equal(ts["fired"], res.fired)
    np.testing.assert_allclose(ts["x"], res.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ts["estimation_error"], res.estimation_error, atol=1e-9, rtol=0)
    return summary


@needs_netns
@pytest.mark.parametrize("k, sets", [(2, []), (4, [FAN_OUT])])
def test_lockstep_across_hosts_equals_simulate(tmp_path, run_id, k, sets):
    sets = ["duration=1.5", *sets]
    proc = _launch(tmp_path / "run", run_id, e2e.THESIS, "--hosts", k, *[a for s in sets for a in ("--set", s)])
    assert proc.returncode == 0, proc.stderr
    summary = _equal_to_simulate(tmp_path / "run", e2e.THESIS, *sets)
    lay = summary["hosts"]["layout"]
    assert len(lay["hosts"]) == k + 1 and lay["plant"]["host"] == "p"  # (the plant on a host of its own)
    assert sorted(r for h in lay["hosts"].values() for r in h["robots"]) == [1, 2, 3, 4]
    assert len({h["address"] for h in lay["hosts"].values()}) == k + 1
    # every host's link really carried the run: the kernel's counters, beside the model's message count
    for name, c in summary["hosts"]["links"].items():
        assert c["tx_packets"] > 100 and c["rx_bytes"] > 10_000, name
    assert summary["hosts"]["model_messages"]["sent"] > 0
    assert f"on {k} hosts" in proc.stderr
    e2e.assert_no_process_left(run_id)


@needs_netns
def test_a_real_outage_in_lockstep_pauses_the_run_and_it_resumes_equal_to_simulate(tmp_path, run_id):
    cfg = tmp_path / "down.toml"
    cfg.write_text(f'include = "{e2e.THESIS}"\nname = "down"\nduration = 2.0\n'
                   '[[faults]]\nkind = "host_down"\nhost = 1\nstart = 1.0\nend = 2.0\n')  # 1 s of wall time
    proc = _launch(tmp_path / "run", run_id, cfg, "--hosts", 2)
    assert proc.returncode == 0, proc.stderr
    summary = _equal_to_simulate(tmp_path / "run", cfg)  # nothing lost: the same numbers
    (f,) = summary["hosts"]["faults"]
    assert f["kind"] == "host_down" and f["errors"] == [] and f["wall_s"] >= 1.0
    # simulated time stood (almost) still while host 1 was down: at ~1000 steps a second it would be 1000 on
    assert f["applied_step"] >= 1000 and f["healed_step"] - f["applied_step"] < 200, f
    e2e.assert_no_process_left(run_id)


@needs_netns
def test_a_real_outage_shorter_than_the_lease_does_not_end_a_realtime_run(tmp_path, run_id):
    cfg = tmp_path / "down.toml"
    cfg.write_text(f'include = "{REALTIME}"\nname = "down-rt"\nduration = 4.0\n'
                   '[[faults]]\nkind = "host_down"\nhost = 2\nstart = 1.5\nend = 3.0\n')
    proc = _launch(tmp_path / "run", run_id, cfg, "--hosts", 2, "--mode", "realtime")
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True and summary.get("error") is None
    (f,) = summary["hosts"]["faults"]
    assert 1.5 <= f["wall_s"] < 2.5 and f["errors"] == []
    # what was sent into host 2 (robots 2 and 4) while it was down either waited (TCP, the sender's queue) and
    # came late when the link was back, or was dropped by the sender's transport under congestion and never
    # came: then the run's accounting has it on its way at the end. Either way nothing is counted lost or cut,
    # on each link whose sender broadcast well inside the outage (an event trigger may not have)
    per, links = summary["latency_ms"]["per_link"], summary["network"]["links"]
    inside = slice(f["applied_step"] + 50, f["healed_step"] - 50)
    held = [link for link, sender in (("1->2", 1), ("3->4", 3)) if ts["fired"][inside, sender - 1].any()]
    assert held, "no broadcast into host 2 while it was down"
    for link in held:
        assert per[link]["max"] > 500 or links[link]["in_flight_at_end"] > 0, (link, per[link], links[link])
        assert links[link]["lost"] == 0 and links[link]["cut"] == 0
    # (what left host 2 while it was down waited in its sender's queue or in TCP, as Zenoh's buffering has it:
    # its latency, stamped at the send, is either; the run goes on and loses nothing either way)
    assert all(per[link]["max"] > 0 for link in ("4->1", "2->3"))
    e2e.assert_no_process_left(run_id)


@needs_netns
def test_a_real_partition_delivers_late_where_the_models_cuts(tmp_path, run_id):
    """The same 1.5 s partition between two hosts, the kernel's and the model's: the model cuts what crosses
    it, TCP holds it and delivers it late (stale, behind newer broadcasts) and loses nothing."""
    runs = {}
    for kind, groups in (("host_partition", "[[1], [2]]"), ("partition", "[[1, 2], [3, 4]]")):
        cfg = tmp_path / f"{kind}.toml"
        cfg.write_text(f'include = "{REALTIME}"\nname = "{kind}"\nduration = 4.0\n[deployment]\n'
                       f'hosts = [[1, 2], [3, 4]]\n[[faults]]\nkind = "{kind}"\ngroups = {groups}\nstart = 1.5\n'
                       'end = 3.0\n')
        proc = _launch(tmp_path / kind, f"{run_id}-{kind[0]}", cfg, "--mode", "realtime")
        assert proc.returncode == 0, proc.stderr
        runs[kind], _ = e2e.load_run(tmp_path / kind)
    real, model = runs["host_partition"], runs["partition"]
    assert real["complete"] and model["complete"]
    assert real["network"]["totals"]["cut"] == 0 and real["network"]["totals"]["lost"] == 0
    assert model["network"]["totals"]["cut"] > 100
    # the links across the partition: what TCP held came late after the heal, or (its retransmission backing
    # off past the run's end) is still on its way at the end; never cut or lost, unlike the model's
    per, links = real["latency_ms"]["per_link"], real["network"]["links"]
    for link in ("4->1", "2->3"):
        assert per[link]["max"] > 500 or links[link]["in_flight_at_end"] > 50, (link, per[link], links[link])
        assert links[link]["cut"] == 0 and links[link]["lost"] == 0
        assert model["network"]["links"][link]["cut"] > 50
    (f,) = real["hosts"]["faults"]
    assert f["kind"] == "host_partition" and f["errors"] == [] and f["liveliness_lost"] == []  # (under the lease)
    e2e.assert_no_process_left(run_id)


@needs_netns
def test_a_killed_launcher_leaves_namespaces_that_cleanup_removes(tmp_path, run_id):
    cmd = e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--out", str(tmp_path / "run"), "--run", run_id,
                                 "--port", str(e2e.free_port()), "--quiet", "--no-plots", "--no-rerun", "--hosts", "2",
                                 "--set", "duration=60"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len([n for n in hosts.leftovers() if n.startswith("etsw-")]) < 3:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.poll() else ""
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)  # the launcher only: it cannot clean up
        proc.wait(10)
        assert hosts.leftovers()  # (what it left)
    finally:
        e2e.kill_tagged(run_id)
        proc.stdout.close()
        proc.stderr.close()
    out = subprocess.run(e2e.ETSWARM.split() + ["cleanup"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "removed" in out.stdout, out.stderr
    assert hosts.leftovers() == []
    e2e.assert_no_process_left(run_id)


def test_without_root_hosts_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from etswarm.app import cli

    monkeypatch.setattr(hosts, "can_admin_network", lambda: False)
    status = cli.main(["launch", str(e2e.THESIS), "--hosts", "2", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "root or CAP_NET_ADMIN" in err[0]
    assert not (tmp_path / "run").exists()


def test_host_faults_need_hosts_and_are_said_when_wrong(tmp_path, capsys):
    from etswarm.app import cli

    cfg = tmp_path / "f.toml"
    cfg.write_text(f'include = "{e2e.THESIS}"\n[[faults]]\nkind = "host_down"\nhost = 1\nstart = 1.0\nend = 2.0\n')
    assert cli.main(["launch", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "give --hosts" in capsys.readouterr().err
    cfg.write_text(f'include = "{e2e.THESIS}"\n[[faults]]\nkind = "host_down"\nstart = 1.0\nend = 2.0\n')
    with pytest.raises(Exception, match="host_down needs host"):
        scenario.load(cfg)


def test_hosts_are_laid_out_as_asked():
    assert hosts.plan_hosts(4, 2) == ({"1": [1, 3], "2": [2, 4], "p": []}, "p")
    assert hosts.plan_hosts(4, [[1, 2], [3, 4]], "host1") == ({"1": [1, 2], "2": [3, 4]}, "1")
    for bad in (5, [[1, 2], [2, 3, 4]], [[1, 2], [3]]):
        with pytest.raises(Exception, match="hosts"):
            hosts.plan_hosts(4, bad)


def test_the_plan_for_real_machines_names_every_host(tmp_path):
    proc = subprocess.run(e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--plan", "--hosts", "2"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "etswarm credentials" in text and "--host $PLANT_HOST --host $HOST_1 --host $HOST_2" in text
    assert text.count("python -m agent") == 4 and text.count("python -m sim_server") == 1
    assert "--listen tls/$PLANT_HOST:7447" in text and "--connect tls/$PLANT_HOST:7447" in text
    assert "--listen tls/$HOST_2:7449" in text  # robot 2 on host 2, port 7447 + 2
    assert "chrony" in text and "firewall" in text
    assert not hosts.leftovers() or WHY is not None  # (a plan makes nothing)
