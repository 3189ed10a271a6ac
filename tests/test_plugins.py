"""Triggers as plug-ins (docs/guide/plugins.md): one interface for built-in and user triggers, the dynamic and
periodic event-triggered variants, the tutorial run as written, and one-line errors for a plug-in that cannot
be used."""

import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import e2e
import etswarm
from etswarm.engine import batch
from etswarm.maths import trigger as triggers

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide" / "plugins.md"

# estimation_error (2.69) written again as a user would, from the thesis's formula and not from its code
RESTATED = (ROOT / "examples" / "plugins" / "restated.py").read_text()


@pytest.fixture
def run_id(request):
    rid = f"p{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def _module(folder: Path, name: str, text: str) -> Path:
    path = folder / f"{name}.py"
    path.write_text(textwrap.dedent(text))
    return path


def _same_run(a, b):
    for name in ("x", "fired", "delta_norm", "threshold", "estimation_error"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_a_restated_builtin_gives_the_same_run_bit_for_bit(tmp_path):
    _module(tmp_path, "restated", RESTATED)
    scn = tmp_path / "s.toml"
    scn.write_text('include = "thesis"\nduration = 4.0\n[trigger]\nkind = "restated:again"\n')
    mine = batch.simulate(etswarm.load(str(scn)))
    theirs = batch.simulate(etswarm.load("thesis", duration=4.0))
    assert theirs.fired.sum() > 100  # (a trigger that fires: the comparison says something)
    _same_run(mine, theirs)


def test_a_restated_builtin_in_a_launch_equals_the_builtin_in_the_batch_engine(tmp_path, run_id):
    """Every agent process compiles and calls the plug-in: lockstep equals the batch engine's built-in."""
    _module(tmp_path, "restated", RESTATED)
    scn = tmp_path / "s.toml"
    scn.write_text('include = "thesis"\nduration = 1.5\n[trigger]\nkind = "restated:again"\n')
    port = e2e.free_port()
    proc = subprocess.run([*e2e.ETSWARM.split(), "launch", str(scn), "--out", str(tmp_path / "run"), "--run", run_id,
                           "--port", str(port), "--quiet", "--no-plots", "--no-rerun"],
                          capture_output=True, text=True, timeout=180, start_new_session=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary, ts = e2e.load_run(tmp_path / "run")
    ref = batch.simulate(etswarm.load("thesis", duration=1.5))
    assert summary["trigger"] == "restated:again" and summary["complete"]
    assert np.array_equal(ts["fired"], ref.fired) and np.array_equal(ts["x"], ref.x)


def test_dynamic_with_theta_to_infinity_is_the_static_trigger():
    static = batch.simulate(etswarm.load("thesis", duration=3.0))
    dynamic = batch.simulate(etswarm.load("thesis", duration=3.0, **{"trigger.dynamic": {"theta": 1e300}}))
    _same_run(static, dynamic)


def test_the_dynamic_trigger_is_girards_recursion_and_saves_broadcasts():
    """An independent plain recursion over the run's own records (‖δ‖ before each decision, the level)
    gives the same decisions; with θ above the floor every broadcast is one the static trigger would make."""
    beta, theta, dt = 1.0, 0.1, 0.001
    run = batch.simulate(etswarm.load("thesis", duration=4.0,
                                      **{"trigger.dynamic": {"beta": beta, "theta": theta, "eta0": 0.0}}))
    static = batch.simulate(etswarm.load("thesis", duration=4.0))
    assert 0 < run.fired.sum() < 0.8 * static.fired.sum()
    a = math.exp(-beta * dt)
    b = (1 - a) / beta
    eta = np.zeros(run.fired.shape[1])
    for k in range(run.fired.shape[0]):
        dn, level = run.delta_norm[k], run.threshold[k]
        g = level - dn
        fire = (dn > 0) & (eta + theta * g < 0)
        assert np.array_equal(fire, run.fired[k]), k
        eta = a * eta + b * np.where(fire, level, g)
        assert (eta >= 0).all()
    assert (run.delta_norm[run.fired] >= run.threshold[run.fired]).all()  # where the static one would fire


def test_a_condition_checked_every_h_steps(tmp_path):
    every_step = batch.simulate(etswarm.load("thesis", duration=3.0, **{"trigger.check_every": 1}))
    _same_run(every_step, batch.simulate(etswarm.load("thesis", duration=3.0)))
    petc = batch.simulate(etswarm.load("thesis-petc", duration=3.0))
    steps, _ = np.nonzero(petc.fired)
    assert len(steps) > 10 and (steps % 10 == 0).all()


def test_the_tutorial_runs_as_written(tmp_path):
    """docs/guide/plugins.md: its files written out, its commands run in that folder."""
    text = GUIDE.read_text()
    for title, body in re.findall(r'```\w+ title="([^"]+)"\n(.*?)```', text, re.S):
        (tmp_path / title).write_text(body)
    assert (tmp_path / "my_trigger.py").is_file() and (tmp_path / "gap.toml").is_file()
    code = (tmp_path / "my_trigger.py").read_text()
    assert len(code.strip().splitlines()) <= 30
    commands = re.search(r"```bash\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert [c.split()[1] for c in commands] == ["simulate", "sweep", "launch"]
    for cmd in commands:
        argv = cmd.split()
        if argv[1] == "launch":
            argv += ["--port", str(e2e.free_port()), "--quiet"]
        proc = subprocess.run([*e2e.ETSWARM.split(), *argv[1:]], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path, start_new_session=True)
        assert proc.returncode == 0, (cmd, proc.stderr[-2000:])
    summary, ts = e2e.load_run(tmp_path / "runs" / "gap")
    gaps = np.diff(np.flatnonzero(ts["fired"][1:, 0])) * summary["dt"]
    assert len(gaps) > 5 and gaps.min() >= 0.05 - 1e-9  # the minimum time between broadcasts holds
    rows = (tmp_path / "runs" / "gap-sweep" / "sweep.csv").read_text().strip().splitlines()
    assert len(rows) == 4
    live_summary, live = e2e.load_run(tmp_path / "runs" / "gap-live")
    n = live["fired"].shape[0]
    assert live_summary["complete"] and np.array_equal(live["fired"], ts["fired"][:n])  # lockstep = batch


BROKEN = {
    "import": ("broken_import", "raise RuntimeError('no robots today')\n", "importing"),
    "signature": ("broken_sig", "def f(k, t, xhat):\n    return True, 0.0\n", "takes (k, t, xhat)"),
    "compile": ("broken_compile", "def f(k, t, xhat, last, x_own, i, params, state):\n"
                                  "    return {'a': object()}, 0.0\n", "does not compile"),
    "return": ("broken_return", "def f(k, t, xhat, last, x_own, i, params, state):\n    return 1.0\n",
               "returns float64"),
}


@pytest.mark.parametrize("what", sorted(BROKEN))
def test_a_plugin_that_cannot_be_used_is_one_line_in_the_cli(tmp_path, what):
    module, code, words = BROKEN[what]
    (tmp_path / f"{module}.py").write_text(code)
    kind = f"{module}:f"
    for cmd in (["simulate", "thesis", "--trigger", kind, "--out", "r", "--no-rerun"],
                ["launch", "thesis", "--trigger", kind, "--out", "l", "--no-rerun"]):
        proc = subprocess.run([*e2e.ETSWARM.split(), *cmd], capture_output=True, text=True, timeout=120,
                              cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and kind in lines[0] and words in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
        assert not (tmp_path / cmd[4]).exists()  # no half-written run folder


def test_an_agent_with_a_broken_plugin_refuses_to_start(tmp_path):
    module, code, words = BROKEN["return"]
    (tmp_path / f"{module}.py").write_text(code)
    proc = subprocess.run([sys.executable, "-m", "agent", "thesis", "--id", "1", "--run", "t1",
                           "--trigger", f"{module}:f", "--insecure"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and words in proc.stderr and "agent 1" in proc.stderr


def test_unknown_and_wrong_plugin_keys_are_named(tmp_path):
    _module(tmp_path, "restated", RESTATED)
    scn = tmp_path / "s.toml"
    scn.write_text('include = "thesis"\n[trigger]\nkind = "restated:again"\nlevle = 0.1\n')
    with pytest.raises(etswarm.ScenarioError, match="trigger.levle"):
        etswarm.load(str(scn))
    with pytest.raises(etswarm.ScenarioError, match="no module 'nowhere'"):
        etswarm.load("thesis", trigger="nowhere:f")
    with pytest.raises(etswarm.ScenarioError, match="dynamic needs a trigger with a level"):
        etswarm.load("thesis", trigger="periodic", **{"trigger.dynamic": {"theta": 1.0}})


def test_the_builtins_are_the_same_interface():
    for kind, fn in triggers.BUILTIN.items():
        c = triggers.builtin(kind)
        assert c.signature() == triggers.SIGNATURE and c.address
    xhat = np.zeros((4, 2))
    last = xhat.copy()
    last[1, 0] = 0.3
    p = np.zeros(triggers.N_PARAMS)
    p[[triggers.P_SIGMA, triggers.P_DELTA_BAR, triggers.P_N_ROBOTS]] = 0.5, 1.0, 4
    fire, level = triggers.estimation_error(0, 0.0, xhat, last, np.zeros(2), 0, p, np.zeros(0))
    assert fire and level == pytest.approx(0.5 / 16)  # σ δ̄ / N² at t = 0 (2.69)
