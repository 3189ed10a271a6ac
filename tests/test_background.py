"""The figures and the recording that `etswarm simulate` writes in the background after the data (etswarm.app.background)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import e2e
from etswarm.app import background
from test_rerun import Recording

FIGURES = {"estimation_errors.png", "tracking_errors.png", "time_update.png", "paths.png", "broadcasts.png"}


def _simulate(out, *extra, env=None):
    env = {k: v for k, v in os.environ.items() if k != "ETSWARM_WAIT"} if env is None else env
    return subprocess.run(e2e.ETSWARM.split() + ["simulate", str(e2e.THESIS), "--set", "duration=0.5", "--quiet",
                                                 "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=180, env=env)


def _not_blank(png):
    px = np.asarray(Image.open(png).convert("L"), dtype=float)
    return px.std() > 5.0


def test_the_default_writes_the_data_first_then_the_figures_and_recording_in_the_background(tmp_path):
    out = tmp_path / "r"
    proc = _simulate(out)
    assert proc.returncode == 0, proc.stderr
    assert "in the background" in proc.stderr and "--wait" in proc.stderr
    # the data is complete when the command returns
    summary = json.loads((out / "summary.json").read_text())
    assert summary["broadcasts_total"] > 0 and (out / "timeseries.npz").exists()
    assert background.wait(out, timeout_s=120), "the background outputs were never finished"
    assert {p.name for p in (out / "plots").glob("*.png")} >= FIGURES
    assert all(_not_blank(p) for p in (out / "plots").glob("*.png"))
    rec = Recording(out / "recording.rrd")
    assert rec.rows["world/robots/1/true"] > 10 or "world/robots/1/true" in rec.static
    assert sum(rec.rows[f"log/broadcasts/{i}"] for i in range(1, 5)) == summary["broadcasts_total"]
    assert not (out / background.LOG).exists()  # (kept only when something failed)


def test_wait_writes_everything_before_returning(tmp_path):
    for k, how in enumerate(({"extra": ["--wait"]}, {"env": {**os.environ, "ETSWARM_WAIT": "1"}})):
        out = tmp_path / f"r{k}"
        proc = _simulate(out, *how.get("extra", []), "--save", str(out / "w.rrd"), env=how.get("env"))
        assert proc.returncode == 0, proc.stderr
        assert "background" not in proc.stderr
        assert not background.pending(out)
        assert {p.name for p in (out / "plots").glob("*.png")} >= FIGURES and (out / "w.rrd").stat().st_size > 0


@pytest.mark.parametrize("skip,figures,recording", [("--no-plots", False, True), ("--no-rerun", True, False)])
def test_the_background_writes_only_what_was_asked(tmp_path, skip, figures, recording):
    out = tmp_path / "r"
    proc = _simulate(out, skip)
    assert proc.returncode == 0, proc.stderr
    assert background.wait(out, timeout_s=120)
    assert (out / "plots").exists() == figures and (out / "recording.rrd").exists() == recording


def test_nothing_left_to_write_means_no_background_process(tmp_path):
    out = tmp_path / "r"
    proc = _simulate(out, "--no-plots", "--no-rerun")
    assert proc.returncode == 0, proc.stderr
    assert "background" not in proc.stderr and not background.pending(out) and not (out / "plots").exists()


def test_a_failure_in_the_background_is_said_in_the_log_and_the_marker_goes(tmp_path):
    out = tmp_path / "r"
    assert _simulate(out, "--no-plots", "--no-rerun").returncode == 0
    (out / "timeseries.npz").write_bytes(b"not a zip")  # the data the figures are drawn from is unreadable
    (out / background.PENDING).write_text("{}")
    with open(out / background.LOG, "wb") as log:
        rc = subprocess.run([sys.executable, "-m", "etswarm.app.background", str(out), "--plots"], stdout=log,
                            stderr=log, timeout=120).returncode
    assert rc == 1 and not background.pending(out)
    lines = (out / background.LOG).read_text().splitlines()
    assert lines and all(line.startswith("etswarm: the figures were not drawn") for line in lines), lines
    assert "Traceback" not in (out / background.LOG).read_text()


def _launch(out, *extra, env=None):
    env = {k: v for k, v in os.environ.items() if k != "ETSWARM_WAIT"} if env is None else env
    return subprocess.run(e2e.ETSWARM.split() + ["launch", str(e2e.THESIS), "--set", "duration=0.3", "--quiet",
                                                 "--no-rerun", "--insecure", "--port", str(e2e.free_port(8)),
                                                 "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=180, env=env)


def test_a_launch_draws_its_figures_in_the_background_and_with_wait_before_returning(tmp_path):
    """Real plant and agent processes over Zenoh; the figures are drawn from the written folder."""
    out = tmp_path / "later"
    proc = _launch(out)
    assert proc.returncode == 0, proc.stderr
    assert "in the background" in proc.stderr and "--wait" in proc.stderr
    assert json.loads((out / "summary.json").read_text())["steps_done"] == 301  # the data is there at once
    assert background.wait(out, timeout_s=120), "the background figures were never finished"
    assert {p.name for p in (out / "plots").glob("*.png")} >= FIGURES
    assert all(_not_blank(p) for p in (out / "plots").glob("*.png"))
    now = tmp_path / "now"
    proc = _launch(now, "--wait")
    assert proc.returncode == 0, proc.stderr
    assert "background" not in proc.stderr and not background.pending(now)
    assert {p.name for p in (now / "plots").glob("*.png")} >= FIGURES


def test_when_no_process_can_start_the_outputs_are_written_here_and_said(tmp_path, monkeypatch):
    out = tmp_path / "r"
    assert _simulate(out, "--no-plots", "--no-rerun").returncode == 0
    monkeypatch.setattr(background, "start", lambda *a, **k: None)  # (no process can be started)
    said = []
    background.later(out, say=said.append, plots=True, formats=["png"])
    assert said == ["etswarm: could not start a background process: writing the figures (plots/) now"]
    assert {p.name for p in (out / "plots").glob("*.png")} >= FIGURES and not background.pending(out)
    assert background.arguments(out, plots=False, record="x.rrd", every=5, view_agent="2") == [
        str(out), "--record", "x.rrd", "--rerun-every", "5", "--view-agent", "2"]  # (the view agent too)


def _sweep(out, *extra, env=None):
    env = {k: v for k, v in os.environ.items() if k != "ETSWARM_WAIT"} if env is None else env
    return subprocess.run(e2e.ETSWARM.split() + ["sweep", str(e2e.THESIS), "--param", "trigger.sigma=0.3:0.9:3",
                                                 "--set", "duration=1.0", "--jobs", "1", "--quiet", "--out", str(out),
                                                 *extra], capture_output=True, text=True, timeout=180, env=env)


def test_a_sweep_draws_its_pareto_figure_in_the_background_and_with_wait_before_returning(tmp_path):
    out = tmp_path / "later"
    proc = _sweep(out)
    assert proc.returncode == 0, proc.stderr
    assert "pareto.png is being drawn in the background" in proc.stderr and "--wait" in proc.stderr
    assert (out / "sweep.csv").read_text().count("\n") == 4  # the table is there at once: a header and 3 rows
    assert background.pending(out) or (out / "pareto.png").exists()  # (a fast helper may be done already)
    assert background.wait(out, timeout_s=120), "pareto.png was never finished"
    assert _not_blank(out / "pareto.png") and not (out / background.LOG).exists()
    now = tmp_path / "now"
    proc = _sweep(now, "--wait")
    assert proc.returncode == 0, proc.stderr
    assert "background" not in proc.stderr and not background.pending(now) and _not_blank(now / "pareto.png")


def test_a_detached_pareto_figure_that_fails_is_said_in_the_log_and_the_marker_goes(tmp_path):
    """The plot helper given a job nobody waits for, whose figure cannot be written (its folder is gone)."""
    marker, log = tmp_path / background.PENDING, tmp_path / background.LOG
    marker.write_text("{}")
    row = {"x": 1.0, "broadcast_ratio": 0.5, "integral_estimation_error": 2.0, "converged": True}
    job = {"pareto": {"path": str(tmp_path / "gone" / "pareto.png"), "rows": [row], "keys": ["x"],
                      "error_key": "integral_estimation_error", "title": "t", "front": [True]},
           "pending": str(marker), "log": str(log)}
    proc = subprocess.run([sys.executable, "-m", "etswarm.outputs.plothelper", str(tmp_path)],
                          input=json.dumps(job) + "\n", capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and not marker.exists()
    text = log.read_text()
    assert text.startswith("etswarm: pareto.png was not drawn: FileNotFoundError") and "Traceback" not in text
