"""Robots that are not points (docs/guide/robots.md): the unicycle and the double integrator against closed
forms and the single integrator, lockstep equal to batch for each model, saturation counted, headings in the
figures and the recording, and the tutorial's own model run as written."""

import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import e2e
import etswarm
from etswarm.engine import batch
from etswarm.maths import robots as models
from test_rerun import Recording

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide" / "robots.md"


@pytest.fixture
def run_id(request):
    rid = f"r{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _launch(tmp_path, run_id, cfg, *sets, cwd=None):
    out = tmp_path / "live"
    args = [a for s in sets for a in ("--set", s)]
    proc = subprocess.run([*e2e.ETSWARM.split(), "launch", str(cfg), "--out", str(out), "--run", run_id, "--port",
                           str(e2e.free_port()), "--quiet", "--no-plots", "--no-rerun", *args],
                          capture_output=True, text=True, timeout=240, start_new_session=True, cwd=cwd or tmp_path)
    assert proc.returncode == 0, proc.stderr
    return e2e.load_run(out)


def test_the_unicycle_step_is_the_exact_arc():
    """One step against the closed form of a unicycle driven with constant (v, ω): a circle of radius v/ω."""
    ell, v, w, dt = 0.2, 0.7, 1.3, 0.05
    th = 0.4
    z = np.array([1.0, -2.0, th])
    # the input whose (v, ω) is the one wanted: u = R(θ) (v, ℓ ω)
    u = np.array([math.cos(th) * v - math.sin(th) * ell * w, math.sin(th) * v + math.cos(th) * ell * w])
    y = np.zeros(2)
    sat = models.unicycle(z, u, dt, np.array([ell, 10.0, 10.0]), y)
    r = v / w
    cx, cy = 1.0 - r * math.sin(th), -2.0 + r * math.cos(th)  # the circle's centre
    th1 = th + w * dt
    assert not sat
    assert z == pytest.approx([cx + r * math.sin(th1), cy - r * math.cos(th1), th1], abs=1e-12)
    assert y == pytest.approx([z[0] + ell * math.cos(th1), z[1] + ell * math.sin(th1)], abs=1e-12)


def test_the_unicycle_saturates_and_says_so():
    z = np.array([0.0, 0.0, 0.0])
    y = np.zeros(2)
    assert models.unicycle(z, np.array([5.0, 0.0]), 0.01, np.array([0.1, 1.0, 4.0]), y)  # v clipped to 1 m/s
    assert z[0] == pytest.approx(0.01) and z[2] == 0.0
    z = np.array([0.0, 0.0, 0.0])
    assert models.unicycle(z, np.array([0.0, 1.0]), 0.01, np.array([0.1, 1.0, 4.0]), y)  # ω = 10 clipped to 4
    assert z[2] == pytest.approx(0.04)


def test_the_double_integrator_holds_its_acceleration():
    z = np.array([0.0, 1.0, 0.5, 0.0])  # y = (0, 1), v = (0.5, 0)
    y = np.zeros(2)
    u = np.array([1.5, 0.0])
    sat = models.double_integrator(z, u, 0.1, np.array([2.0, 100.0]), y)
    a = 2.0 * (1.5 - 0.5)
    assert not sat
    assert z == pytest.approx([0.05 + 0.005 * a, 1.0, 0.5 + 0.1 * a, 0.0])
    z = np.array([0.0, 0.0, 0.0, 0.0])
    assert models.double_integrator(z, np.array([3.0, 4.0]), 0.1, np.array([10.0, 5.0]), y)  # ‖a‖ = 50 -> 5
    assert np.hypot(z[2], z[3]) == pytest.approx(0.5) and z[2] / z[3] == pytest.approx(0.75)


def test_an_unsaturated_unicycle_tracks_like_the_single_integrator():
    """Nothing saturates on thesis-unicycle: the controlled points follow the thesis's robots to the
    integration error, which is first order in dt (halving dt halves it)."""
    gaps = []
    for dt in (0.002, 0.004):
        point = batch.simulate(etswarm.load("thesis", dt=dt))
        uni = batch.simulate(etswarm.load("thesis-unicycle", dt=dt))
        assert uni.robot.saturated_steps.sum() == 0
        gaps.append(np.abs(uni.x - point.x).max())
    assert gaps[0] < 3e-3
    assert 1.6 < gaps[1] / gaps[0] < 2.4
    assert uni.estimation_error[-1].max() < 1e-3  # the thesis's convergence, on the controlled point


def test_saturation_is_counted_and_recorded(tmp_path):
    run = etswarm.simulate("thesis-unicycle", duration=3.0, **{"robots.v_max": 0.5})
    run.save(tmp_path / "r")
    summary, ts = e2e.load_run(tmp_path / "r")
    rob = summary["robots"]
    assert rob["model"] == "unicycle" and rob["params"]["v_max"] == 0.5
    assert rob["saturated_steps"] == ts["saturated"].sum(axis=0).tolist() and sum(rob["saturated_steps"]) > 100
    steps = ts["robot_state"]
    assert steps.shape == (3001, 4, 3) and np.array_equal(ts["heading"], steps[:, :, 2])
    speed = np.linalg.norm(np.diff(steps[:, :, :2], axis=0), axis=2) / 0.001  # the axle's speed
    assert speed.max() <= 0.5 + 1e-9


@pytest.mark.parametrize("model", ["unicycle", "double_integrator"])
def test_lockstep_equals_batch_for_each_model(tmp_path, run_id, model):
    sets = [f'robots.model="{model}"', "duration=1.5"] + (["robots.v_max=1.0"] if model == "unicycle" else [])
    summary, live = _launch(tmp_path, run_id, e2e.THESIS, *sets)
    ref = batch.simulate(etswarm.load("thesis", overrides=sets))
    assert summary["robots"]["saturated_steps"] == ref.robot.saturated_steps.tolist()
    if model == "unicycle":
        assert sum(summary["robots"]["saturated_steps"]) > 0  # (the comparison covers the clipped steps)
    for name, want in (("x", ref.x), ("fired", ref.fired), ("robot_state", ref.robot.state),
                       ("saturated", ref.robot.saturated)):
        assert np.array_equal(live[name], want), name


def test_headings_are_drawn_and_recorded(tmp_path):
    from PIL import Image

    for name, out in (("thesis-unicycle", "r"), ("thesis", "p")):
        subprocess.run([*e2e.ETSWARM.split(), "simulate", name, "--set", "duration=2", "--out", str(tmp_path / out),
                        "--quiet"], check=True, capture_output=True, timeout=120)
    rec = Recording(tmp_path / "r" / "recording.rrd")
    assert rec.rows["world/robots/headings"] > 10 and rec.instances["world/robots/headings"] >= 4 * 10
    png = tmp_path / "r" / "plots" / "paths.png"
    px = np.asarray(Image.open(png).convert("L"))
    assert px.min() < 100 and px.std() > 5  # not blank
    assert "world/robots/headings" not in Recording(tmp_path / "p" / "recording.rrd").rows  # (points: none)
    assert not np.array_equal(px, np.asarray(Image.open(tmp_path / "p" / "plots" / "paths.png").convert("L")))


def test_the_robot_tutorial_runs_as_written(tmp_path):
    text = GUIDE.read_text()
    for title, body in re.findall(r'```\w+ title="([^"]+)"\n(.*?)```', text, re.S):
        (tmp_path / title).write_text(body)
    assert len((tmp_path / "my_robot.py").read_text().strip().splitlines()) <= 30
    commands = re.search(r"```bash\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert [c.split()[1] for c in commands] == ["simulate", "launch"]
    for cmd in commands:
        argv = cmd.split()[1:]
        if argv[0] == "launch":
            argv += ["--port", str(e2e.free_port()), "--quiet"]
        proc = subprocess.run([*e2e.ETSWARM.split(), *argv], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path, start_new_session=True)
        assert proc.returncode == 0, (cmd, proc.stderr[-2000:])
    summary, ts = e2e.load_run(tmp_path / "runs" / "lagging")
    assert summary["robots"]["model"] == "my_robot:lagging" and summary["robots"]["params"] == {"tau": 0.05}
    v = ts["robot_state"][:, :, 2:]
    assert np.linalg.norm(v, axis=2).max() <= 3.0 + 1e-9  # the speed limit
    assert np.abs(np.diff(ts["x"], axis=0) / summary["dt"] - v[1:]).max() < 1e-8  # y⁺ = y + dt v⁺
    live_summary, live = e2e.load_run(tmp_path / "runs" / "lagging-live")
    n = live["x"].shape[0]
    assert np.array_equal(live["x"], ts["x"][:n]) and np.array_equal(live["robot_state"], ts["robot_state"][:n])


BROKEN = {
    "signature": ("import etswarm\n@etswarm.robot()\ndef f(z, u):\n    return False\n", "takes (z, u)"),
    "return": ("import etswarm\n@etswarm.robot()\ndef f(z, u, dt, params, y):\n    return 1.0\n",
               "returns float64"),
    "not a model": ("def f(z, u, dt, params, y):\n    return False\n", "is not a robot model"),
}


@pytest.mark.parametrize("what", sorted(BROKEN))
def test_a_robot_model_that_cannot_be_used_is_one_line(tmp_path, what):
    code, words = BROKEN[what]
    (tmp_path / "bad_robot.py").write_text(code)
    proc = subprocess.run([*e2e.ETSWARM.split(), "simulate", "thesis", "--set", 'robots.model="bad_robot:f"',
                           "--out", "r", "--no-rerun"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad_robot:f" in lines[0] and words in lines[0], proc.stderr
    assert not (tmp_path / "r").exists()


def test_a_unicycle_needs_two_dimensions_and_one_heading_per_robot():
    with pytest.raises(etswarm.ScenarioError, match="2 dimensions"):
        etswarm.load("thesis-3d", robots={"model": "unicycle"})
    with pytest.raises(etswarm.ScenarioError, match="3 headings for 4 robots"):
        etswarm.load("thesis-unicycle", robots={"headings": [0.0, 1.0, 2.0]})
    with pytest.raises(etswarm.ScenarioError, match="robots.params is for a plug-in"):
        etswarm.load("thesis-unicycle", robots={"params": {"x": 1.0}})
