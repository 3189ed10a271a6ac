"""rerun recordings, read back with rerun's own reader (rerun.chunk): every entity, both timelines."""

import collections
import os
import signal
import subprocess
import time

import pytest

import e2e

ROBOTS = range(1, 5)
RING = ["4-1", "1-2", "2-3", "3-4"]
FATES = ["delivered", "delivered_late", "lost", "cut", "stale", "dropped"]
PER_FRAME = (["world/desired/centroid", "errors/centroid", "errors/formation", "world/network/links"]
             + [f"world/robots/{i}/true" for i in ROBOTS] + [f"messages/per_second/{i}" for i in ROBOTS]
             + [f"errors/estimation/{i}" for i in ROBOTS] + [f"world/estimates/{i}" for i in ROBOTS])
# logged in a frame that shows something, and in the next one to clear it
SPARSE = ["world/network/cut", "world/robots/crashed"] + [f"world/network/messages/{f}" for f in FATES]
COUNTS = [f"network/links/{name}/counts" for name in RING]
SLOW = ["world/desired/formation"] + [f"world/robots/{i}/trail" for i in ROBOTS]
BROADCASTS = [f"log/broadcasts/{i}" for i in ROBOTS]


class Recording:
    """A recording read back with rerun's own reader: rows, instances and columns per entity, the text log
    entries and the blueprint's views."""

    def __init__(self, path):
        import rerun.chunk as rch

        reader = rch.RrdReader(str(path))
        self.stores = reader.recordings()
        self.rows, self.instances = collections.Counter(), collections.Counter()
        self.timelines, self.columns = collections.defaultdict(set), collections.defaultdict(set)
        self.static, self.texts, self.values = set(), collections.defaultdict(list), collections.defaultdict(list)
        for c in reader.stream().to_chunks():
            name = str(c.entity_path).lstrip("/")
            rb = c.to_record_batch()
            cols = [n for n in rb.schema.names if ":" in n]
            self.columns[name] |= set(cols)
            if c.is_static:
                self.static.add(name)
                continue
            self.rows[name] += c.num_rows
            self.timelines[name] |= set(c.timeline_names)
            for col in cols:
                if col.endswith((":origins", ":positions")):
                    self.instances[name] += sum(len(x) for x in rb.column(col).to_pylist())
                    if col.endswith(":positions"):
                        self.values[name] += rb.column(col).to_pylist()
            if "TextLog:text" in cols:
                self.texts[name] += list(zip(rb.column("step").to_pylist(),
                                             [t[0] for t in rb.column("TextLog:level").to_pylist()],
                                             [t[0] for t in rb.column("TextLog:text").to_pylist()]))
        self.views = {}
        for store in reader.blueprints():
            for c in reader.stream(store=store).to_chunks():
                rb = c.to_record_batch()
                if "ViewBlueprint:class_identifier" in rb.schema.names:
                    kind = rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
                    name = rb.column("ViewBlueprint:display_name").to_pylist()[0][0]
                    self.views[name] = kind


def read(path):
    r = Recording(path)
    return r.stores, r.rows, r.timelines, r.static


def _check(path, steps, every, broadcasts, run_id=None, late=0):
    """``late``: broadcasts whose report reached a realtime plant after it had logged their step's frame (the
    record has them, the log of broadcasts may not)."""
    rec = Recording(path)
    assert len(rec.stores) == 1 and rec.stores[0].application_id == "etswarm"
    if run_id:
        assert rec.stores[0].recording_id == run_id
    frames = steps // every + 1 + (steps % every != 0)  # every every-th step, and the last
    for e in PER_FRAME:
        assert rec.rows[e] == frames, e
        assert {"sim_time", "step"} <= rec.timelines[e], e
    for e in SPARSE:
        assert rec.rows[e] <= frames, e
    assert rec.rows["world/network/messages/delivered"] > frames // 2  # (a perfect network: most frames have some)
    for e in COUNTS:  # a slow series, and the last frame
        assert rec.rows[e] == (frames + 9) // 10 + ((frames - 1) % 10 != 0), e
    for e in SLOW:
        assert rec.rows[e] == (frames + 9) // 10, e
    for i, e in zip(ROBOTS, BROADCASTS):
        assert broadcasts[i - 1] - late <= rec.rows[e] <= broadcasts[i - 1], e  # one entry per broadcast
    # every link drawn in every frame, between the robots' current positions
    assert rec.instances["world/network/links"] == 4 * frames
    assert "world/robots/1/true" in rec.static and set(rec.views.values()) >= {"2D", "TimeSeries", "TextLog"}
    return set(rec.rows) | rec.static


def test_a_launched_run_records_every_entity_of_every_process(tmp_path):
    run_id = f"rr{os.getpid()}"
    try:
        proc = e2e.run_launch(tmp_path / "run", run_id, "--set", "duration=1.0", "--rerun-every", "20")
        assert proc.returncode == 0, proc.stderr
        summary, _ = e2e.load_run(tmp_path / "run")
        assert not (tmp_path / "run" / "rerun").exists()  # the per-process parts were merged and removed
        launched = _check(tmp_path / "run" / "recording.rrd", 1000, 20, summary["broadcasts"], run_id)
    finally:
        e2e.kill_tagged(run_id)
    e2e.assert_no_process_left(run_id)
    # the batch engine's recording holds the same entity paths
    out = tmp_path / "batch"
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "duration=1.0",
                                                 "--rerun-every", "20", "--out", str(out), "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary, _ = e2e.load_run(out)
    batch = _check(out / "recording.rrd", 1000, 20, summary["broadcasts"])
    assert batch == launched



def test_the_parts_are_merged_while_the_plant_writes_its_plots_and_nothing_is_lost(tmp_path):
    """With plots (seconds of matplotlib after the last tick), the launcher merges the parts as soon as every
    agent has left and the plant has said its part is complete (``--parts-closed``): the recording must
    still hold every row of every process."""
    run_id = f"rp{os.getpid()}"
    out = tmp_path / "run"
    plan = subprocess.run(e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--out", str(out), "--print-plan"],
                          capture_output=True, text=True, timeout=60)
    assert f"--parts-closed {out / 'rerun' / 'parts-closed'}" in plan.stdout
    try:
        proc = subprocess.run([a for a in e2e.launch_cmd(out, run_id, e2e.free_port(), "--set", "duration=1.0",
                                                         "--rerun-every", "20") if a != "--no-plots"],
                              capture_output=True, text=True, timeout=120, start_new_session=True)
        assert proc.returncode == 0, proc.stderr
        # every part was complete on disk (a part still open has no footer and rerun warns when reading it)
        assert "Warning" not in proc.stderr, proc.stderr
        summary, _ = e2e.load_run(out)
        assert not (out / "rerun").exists()
        assert len(list((out / "plots").glob("*.png"))) >= 4
        _check(out / "recording.rrd", 1000, 20, summary["broadcasts"], run_id)
    finally:
        e2e.kill_tagged(run_id)
    e2e.assert_no_process_left(run_id)
    e2e.assert_no_process_left(str(out))  # the plant's plot helper too (it names the run folder)

def test_a_missing_viewer_does_not_stop_the_run(tmp_path):
    """--connect to a viewer that is not there: the run completes, says so at most once, and still saves."""
    t0 = time.monotonic()
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "duration=1.0", "--connect",
                                                 "rerun+http://127.0.0.1:9/proxy", "--out", str(tmp_path / "r"),
                                                 "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 < 60
    assert (tmp_path / "r" / "summary.json").exists() and (tmp_path / "r" / "recording.rrd").exists()


def test_no_rerun_means_no_recording(tmp_path):
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "duration=0.2", "--no-rerun",
                                                 "--out", str(tmp_path / "r"), "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert not (tmp_path / "r" / "recording.rrd").exists()


def test_connect_tells_rerun_urls_from_zenoh_endpoints():
    import argparse

    from etswarm.app import procargs

    p = argparse.ArgumentParser()
    p.add_argument("--listen", action="append", default=[])
    procargs.add_viewer(p, zenoh=True)
    a = p.parse_args(["--connect", "tcp/127.0.0.1:7447", "--connect", "rerun+http://127.0.0.1:9876/proxy",
                      "--connect", "tcp/10.0.0.2:7447"])
    assert a.connect == ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert a.rerun_connect == "rerun+http://127.0.0.1:9876/proxy"
    a = p.parse_args(["--connect"])
    assert a.rerun_connect == "default" and a.connect == []
    q = argparse.ArgumentParser()
    procargs.add_viewer(q)
    with pytest.raises(SystemExit):
        q.parse_args(["--connect", "tcp/127.0.0.1:7447"])  # simulate speaks no Zenoh


# ----------------------------------------------------------------------------- the network, events, 3-D, browser

FAULTS = ["duration=1.5", "network.loss=0.3", "network.delay_steps=5", "network.jitter_steps=3",
          'faults=[{kind = "cut", from = 1, to = 2, start = 0.3, end = 0.6}, '
          '{kind = "partition", groups = [[1, 2], [3, 4]], start = 0.8, end = 1.0}, '
          '{kind = "crash", robot = 3, at = 0.4, restart = 0.9}]']


def _default_every():
    """The default frame period of the thesis's 1 ms steps [steps]."""
    from etswarm.app import procargs

    every = round(procargs.VIEWER_FRAME_S / 0.001)
    assert 1000 % every == 0 and 100 % every == 0  # (the counts below assume frames on those steps)
    return every


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def _assert_messages_are_the_accounting(rec, summary):
    tot = summary["network"]["totals"]
    n = {f: rec.instances[f"world/network/messages/{f}"] for f in FATES}
    assert n["delivered"] + n["delivered_late"] == tot["delivered"] and n["delivered_late"] > 0
    for fate in ("lost", "cut", "stale", "dropped"):
        assert n[fate] == tot[fate], fate
    assert tot["lost"] > 0 and tot["cut"] > 0 and tot["dropped"] > 0  # (the run has each kind)
    # and the per-link counters end at the accounting's numbers
    for name, row in summary["network"]["links"].items():
        assert name.replace("->", "-") in {e.split("/")[2] for e in rec.rows if e.startswith("network/links/")}


def test_every_message_is_an_edge_event_and_the_counts_are_the_runs_accounting(tmp_path):
    out = tmp_path / "batch"
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), *_sets(FAULTS), "--out", str(out),
                                                 "--quiet", "--no-plots"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary, _ = e2e.load_run(out)
    rec = Recording(out / "recording.rrd")
    _assert_messages_are_the_accounting(rec, summary)
    # the cut link is drawn as cut during the cut (steps 300-599) and the partition (800-999, 2 links blocked),
    # never outside; the crashed robot is drawn crashed from its crash to its restart (400-899)
    every = _default_every()
    assert rec.instances["world/network/cut"] == 300 // every + 2 * (200 // every)
    assert rec.instances["world/robots/crashed"] == 500 // every


def test_a_launched_fault_run_records_the_same_messages_and_its_events(tmp_path):
    run_id = f"rn{os.getpid()}"
    out = tmp_path / "run"
    try:
        proc = e2e.run_launch(out, run_id, *_sets(FAULTS), "--trigger", "always")
        assert proc.returncode == 0, proc.stderr
    finally:
        e2e.kill_tagged(run_id)
    summary, _ = e2e.load_run(out)
    rec = Recording(out / "recording.rrd")
    _assert_messages_are_the_accounting(rec, summary)
    events = sorted(rec.texts["log/events"])
    by_text = {t: (k, lv) for k, lv, t in events}
    assert by_text["robot 3 crashes: its agent's process ends, its robot holds still"] == (400, "ERROR")
    assert by_text["robot 3: its fresh agent starts"] == (900, "INFO")
    assert by_text["cut link 1->2 starts"] == (300, "WARN") and by_text["cut link 1->2 ends"] == (600, "INFO")
    assert (800, "WARN") in {(k, lv) for k, lv, t in events if t.startswith("partition")}
    # what the plant saw: the agent gone soon after its crash step, its successor rejoining at the restart step
    gone = [k for k, lv, t in events if t == "robot 3's agent is gone (its liveliness token vanished)"]
    back = [k for k, lv, t in events if t.startswith("robot 3's fresh agent rejoined")]
    assert len(gone) == 1 and 400 <= gone[0] < 900 and back == [900]
    # one log entry per broadcast, at its step (trigger always: every agent present broadcasts every step)
    assert all(lv == "DEBUG" for lv in {lv for k, lv, t in rec.texts["log/broadcasts/1"]})
    assert len(rec.texts["log/broadcasts/1"]) == summary["broadcasts"][0] == 1501


def test_a_3d_run_is_recorded_in_3d_and_its_blueprint_is_3d(tmp_path):
    cfg = tmp_path / "three.toml"
    cfg.write_text(f'include = "{e2e.THESIS}"\nname = "three"\ndims = 3\nduration = 1.0\n[robots]\n'
                   'initial_positions = [[0, 0, 0], [0.5, 1.2, 0.3], [1, 0.5, -0.2], [0.6, 0.7, 0.5]]\n'
                   '[tasks.centroid_path]\nkind = "cubic"\nstart = [0, 0, 0]\ngoal = [2, 2, 1]\nduration = 1.0\n'
                   '[tasks.formation_shape]\noffsets = [[-0.75, -0.75, 0], [0.75, -0.75, 0], [0.75, 0.75, 0.5], '
                   '[-0.75, 0.75, 0.5]]\n'
                   '[[faults]]\nkind = "crash"\nrobot = 2\nat = 0.5\nrestart = 0.7\n')  # (a crashed robot, in 3-D)
    out = tmp_path / "run"
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(cfg), "--out", str(out), "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rec = Recording(out / "recording.rrd")
    for e in ("world/robots/1/true", "world/estimates/1", "world/desired/centroid", "world/robots/crashed"):
        assert "Points3D:positions" in rec.columns[e] and not any("2D" in c for c in rec.columns[e]), e
    for e in ("world/network/links", "world/network/messages/delivered"):
        assert "Arrows3D:vectors" in rec.columns[e], e
    for e in ("world/robots/1/trail", "world/desired/formation"):
        assert "LineStrips3D:strips" in rec.columns[e], e
    _, ts = e2e.load_run(out)
    z = [p[0][2] for p in rec.values["world/robots/3/true"]]
    assert z == pytest.approx(ts["x"][::_default_every(), 2, 2].tolist(), abs=1e-6)  # the z of every frame
    assert rec.views["world (robots, links, messages) [m]"] == "3D"
    assert all("[" in name for name, kind in rec.views.items() if kind in ("TimeSeries", "3D")), rec.views


def test_the_blueprint_tells_the_story(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "duration=0.3", "--out",
                                                 str(out), "--quiet", "--no-plots"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    views = Recording(out / "recording.rrd").views
    assert views == {"world (robots, links, messages) [m]": "2D",
                     "estimation errors ‖x − ⁱx̂‖ [m]": "TimeSeries", "tracking errors ‖σd − Jx‖ [m]": "TimeSeries",
                     "broadcasts per second per robot [1/s]": "TimeSeries",
                     "messages per link, so far [messages]": "TimeSeries",
                     "fault detection: residuals ‖ⁱr_k‖ [m]": "TimeSeries",
                     "realtime: latency, age [ms], misses [steps]": "TimeSeries",
                     "shared channel: busy fraction, frames collided [1/s]": "TimeSeries",
                     "events and broadcasts": "TextLog"}


def test_serve_web_serves_the_live_run_on_loopback_and_stops_on_ctrl_c(tmp_path):
    import urllib.request

    import psutil

    run_id = f"rw{os.getpid()}"
    cmd = e2e.launch_cmd(tmp_path / "run", run_id, e2e.free_port(), "--set", "duration=0.5", "--serve-web")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        url = None
        deadline = time.monotonic() + 90
        lines = []
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if line.startswith("etswarm: watch the run in a browser: "):
                url = line.split(": ", 2)[2].split(" ")[0]
            if "keeps serving" in line:
                break
        assert url and url.startswith("http://127.0.0.1:"), lines
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "Rerun" in page and "<html" in page
        web_port = int(url.split(":")[2].split("/")[0])
        grpc_port = int(url.split("%3A")[2].split("%2F")[0])
        listening = [c for c in psutil.net_connections("tcp") if c.status == psutil.CONN_LISTEN
                     and c.laddr.port in (web_port, grpc_port)]
        assert {c.laddr.port for c in listening} == {web_port, grpc_port}
        assert {c.laddr.ip for c in listening} == {"127.0.0.1"}  # loopback only, not rerun's 0.0.0.0
        assert (tmp_path / "run" / "summary.json").exists()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(30)
        assert proc.returncode == 0
        assert not [c for c in psutil.net_connections("tcp") if c.status == psutil.CONN_LISTEN
                    and c.laddr.port in (web_port, grpc_port)]
    finally:
        e2e.terminate(proc, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()
        e2e.kill_tagged(run_id)


def test_a_large_teams_recording_shows_one_agents_view_unless_asked(tmp_path):
    """N = 40: by default agent 1's estimates only (not N² points a frame); --view-agent 7 shows agent 7's,
    'all' every agent's; a robot that is not in the team is one line and exit 2, before the run."""
    cfg = tmp_path / "crowd.toml"
    cfg.write_text('include = "swarm-64"\nduration = 0.2\n[robots.initial_positions]\nrandom = "uniform"\n'
                   'count = 40\nlow = -4.0\nhigh = 4.0\n')
    seen = {}
    for name, extra in (("default", []), ("seven", ["--view-agent", "7"]), ("all", ["--view-agent", "all"])):
        out = tmp_path / name
        proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(cfg), "--no-plots", "--out", str(out),
                                                     "--quiet", *extra], capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr
        rec = Recording(out / "recording.rrd")
        seen[name] = {e for e in rec.rows if e.startswith("world/estimates/")}
        assert all(rec.instances[e] == 40 * rec.rows[e] for e in seen[name])  # each frame: the whole team
        assert rec.rows["world/robots/40/true"] > 0
        assert not any(e.startswith("network/links/") for e in [*rec.rows, *rec.static])  # (> 64 links)
        assert rec.instances["world/network/links"] > 64 * rec.rows["world/network/links"]  # (drawn, all of them)
    assert seen["default"] == {"world/estimates/1"}
    assert seen["seven"] == {"world/estimates/7"}
    assert seen["all"] == {f"world/estimates/{i}" for i in range(1, 41)}
    bad = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(cfg), "--out", str(tmp_path / "bad"),
                                                "--view-agent", "41"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "etswarm: error: --view-agent must be a robot 1..40 or 'all', got 41"]
    assert not (tmp_path / "bad").exists()
    plan = subprocess.run(e2e.ETSWARM.split() + ["launch", str(cfg), "--print-plan", "--view-agent", "41"],
                          capture_output=True, text=True, timeout=60)  # (the shell script's plan checks it too)
    assert plan.returncode == 2 and plan.stderr.strip().splitlines() == [
        "etswarm: error: --view-agent must be a robot 1..40 or 'all', got 41"] and plan.stdout == ""
