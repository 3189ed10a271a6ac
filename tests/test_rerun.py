"""rerun recordings, read back with rerun's own reader (rerun.chunk): every entity, both timelines."""

import collections
import os
import subprocess
import time

import pytest

import e2e

ROBOTS = range(1, 5)
PER_FRAME = (["world/desired/centroid", "errors/centroid", "errors/formation", "messages/per_second"]
             + [f"world/robots/{i}/true" for i in ROBOTS] + [f"world/estimates/{i}" for i in ROBOTS]
             + [f"errors/estimation/{i}" for i in ROBOTS])
SLOW = ["world/desired/formation"] + [f"world/robots/{i}/trail" for i in ROBOTS]
EVENTS = [f"events/{i}" for i in ROBOTS]
STATIC = ["world/graph"]


def read(path):
    import rerun.chunk as rch

    reader = rch.RrdReader(str(path))
    rec = reader.recordings()
    rows, timelines, static = collections.Counter(), collections.defaultdict(set), set()
    for c in reader.stream().to_chunks():
        name = str(c.entity_path).lstrip("/")
        if c.is_static:
            static.add(name)
        else:
            rows[name] += c.num_rows
            timelines[name] |= set(c.timeline_names)
    return rec, rows, timelines, static


def _check(path, steps, every, broadcasts, run_id=None):
    rec, rows, timelines, static = read(path)
    assert len(rec) == 1 and rec[0].application_id == "etswarm"
    if run_id:
        assert rec[0].recording_id == run_id
    frames = steps // every + 1
    for e in PER_FRAME:
        assert rows[e] == frames, e
        assert {"sim_time", "step"} <= timelines[e], e
    for e in SLOW:
        assert rows[e] == (frames + 9) // 10, e
    for i, e in zip(ROBOTS, EVENTS):
        assert rows[e] == broadcasts[i - 1], e  # one marker per broadcast
    for e in STATIC:
        assert e in static
    return set(rows) | static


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

    from etswarm import procargs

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
