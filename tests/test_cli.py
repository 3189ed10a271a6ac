"""The command line, as a user runs it: real subprocesses of the installed `etswarm` script."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import THESIS

ETSWARM = shutil.which("etswarm") or f"{sys.executable} -m etswarm.app.cli"


def run(*args, timeout=120):
    cmd = ETSWARM.split() + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _assert_one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize("sets,needles", [
    (["foo=1"], ["unknown key", "foo"]),
    (["trigger.sgima=0.3"], ["unknown key", "trigger.sgima"]),
    (["robots.initial_positions=[[0, 0], [1, 1], [2, 0]]"],
     ["robots.initial_positions gives 3 robots", "tasks.formation_shape.offsets gives 4"]),
    (["robots.initial_positions=[[0, 0, 1], [1, 1, 1], [2, 0, 1], [1, 1, 1]]"], ["robots.initial_positions", "[4, 2]"]),
    (["graph.kind=edges", "graph.edges=[[1, 2], [2, 3], [3, 4]]"], ["not strongly connected", "robot 2 to robot 1"]),
    (["graph.kind=adjacency", "graph.adjacency=[[0, 1], [1, 0]]"], ["graph.adjacency", "[4, 4]"]),
    (["trigger.sigma=1.5"], ["trigger.sigma", "(0, 1)"]),
    (["trigger.sigma=0"], ["trigger.sigma", "(0, 1)"]),
    (["trigger.epsilon=0.9"], ["lambda_M", "-0.817"]),
    (["dt=0"], ["dt", "> 0"]),
    (["dt=-0.001"], ["dt", "> 0"]),
    (["gains.observer=-1"], ["gains.observer"]),
    (["trigger.kind=bogus"], ["trigger.kind"]),
    (["dims"], ["KEY=VALUE"]),
])
def test_config_errors_give_one_line_and_exit_2(tmp_path, sets, needles):
    args = ["simulate", THESIS, "--out", tmp_path / "run", "--quiet"]
    for s in sets:
        args += ["--set", s]
    proc = run(*args)
    _assert_one_line_error(proc, *needles)
    assert not (tmp_path / "run" / "summary.json").exists()


def test_missing_and_malformed_files(tmp_path):
    _assert_one_line_error(run("simulate", tmp_path / "nope.toml"), "not found")
    bad = tmp_path / "bad.toml"
    bad.write_text("dt = [\n")
    _assert_one_line_error(run("simulate", bad), "not valid TOML")
    _assert_one_line_error(run("report", tmp_path), "not a run folder")
    _assert_one_line_error(run("simulate", THESIS, "--trigger", "sometimes"), "--trigger")


def test_include_adds_to_a_base_scenario(tmp_path):
    exp = tmp_path / "exp.toml"
    exp.write_text(f'include = "{THESIS}"\nduration = 0.5\n[trigger]\nkind = "always"\n')
    proc = run("simulate", exp, "--out", tmp_path / "r", "--quiet", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["steps"] == 500 and summary["trigger"] == "always" and summary["n_robots"] == 4


def test_simulate_writes_a_run_folder_and_report_redraws(tmp_path):
    out = tmp_path / "run"
    proc = run("simulate", THESIS, "--set", "duration=2.0", "--out", out)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert str(out) in last and "broadcasts" in last and "final errors" in last
    summary = json.loads((out / "summary.json").read_text())
    for key in ("steps", "dt", "n_robots", "trigger", "tasks", "lambda_M", "mu", "broadcasts", "broadcast_ratio",
                "final", "max_estimation_error", "inter_event_s", "wall_time_s"):
        assert key in summary
    assert summary["steps"] == 2000 and summary["n_robots"] == 4 and summary["mu"] is None
    assert summary["broadcast_ratio"] == pytest.approx(sum(summary["broadcasts"]) / (4 * 2001))
    assert set(summary["final"]) >= {"estimation_error", "centroid_error", "formation_error"}
    ts = np.load(out / "timeseries.npz")
    assert ts["t"].shape == (2001,) and ts["x"].shape == (2001, 4, 2)
    assert ts["estimation_error"].shape == (2001, 4) and ts["fired"].dtype == bool
    assert ts["last_update"].shape == (2001, 4) and ts["centroid_error"].shape == (2001,)
    assert ts["fired"].sum(axis=0).tolist() == summary["broadcasts"]
    events = (out / "events.csv").read_text().splitlines()
    assert events[0] == "step,t,robot,delta_norm,threshold"
    assert len(events) - 1 == sum(summary["broadcasts"])
    rows = [ln.split(",") for ln in events[1:]]
    assert {int(r[2]) for r in rows} == {1, 2, 3, 4}
    k, robot = int(rows[-1][0]), int(rows[-1][2])
    assert ts["fired"][k, robot - 1]
    assert float(rows[-1][3]) >= float(rows[-1][4])  # fired: ||δ|| reached the threshold
    assert "[trigger]" in (out / "config.toml").read_text()
    _check_plots(out / "plots")
    for png in (out / "plots").glob("*.png"):
        png.unlink()
    proc = run("report", out)
    assert proc.returncode == 0, proc.stderr
    _check_plots(out / "plots")


def _check_plots(folder):
    import matplotlib.image as mpimg

    names = {p.name for p in folder.glob("*.png")}
    assert names >= {"estimation_errors.png", "tracking_errors.png", "time_update.png", "paths.png", "broadcasts.png"}
    for p in folder.glob("*.png"):
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 200
        assert img[..., :3].std() > 0.02, f"{p.name} looks blank"


def test_analyze_text_and_json():
    proc = run("analyze", THESIS)
    assert proc.returncode == 0, proc.stderr
    assert "strongly connected: yes" in proc.stdout and "Hurwitz: yes" in proc.stdout
    assert "-0.817635" in proc.stdout
    proc = run("analyze", THESIS, "--json", "--tasks", "centroid", "--trigger", "lyapunov")
    rep = json.loads(proc.stdout)
    assert rep["strongly_connected"] is True and rep["hurwitz"] is True
    assert rep["lambda_M"] == pytest.approx(-0.542, abs=5e-4)
    assert rep["mu"] > 0 and rep["lambda_PM"] > 0
    # centroid only: -Kc* has eigenvalue 0 with multiplicity N²n - (N-1)n and -k1 with (N-1)n
    spec = {g["value"]: g["multiplicity"] for g in rep["spectrum_minus_Kc"]}
    assert spec == {-1.0: 6, 0.0: 26}


def test_analyze_reports_a_graph_that_is_not_strongly_connected():
    proc = run("analyze", THESIS, "--json", "--set", "graph.kind=edges", "--set", "graph.edges=[[1, 2], [2, 3], [3, 4]]")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["strongly_connected"] is False and rep["unreachable"] == [2, 1]


def test_headline_of_a_run_that_never_stepped():
    from etswarm.outputs.runfolder import headline

    line = headline("runs/x", {"complete": False, "broadcasts_total": 0, "broadcast_ratio": None,
                               "final": {"estimation_error": [], "centroid_error": None, "formation_error": None}})
    assert line == ("run folder: runs/x [INCOMPLETE] | broadcasts 0 (- of robot-steps) | final errors [m]: "
                    "estimation -, centroid -, formation -")


# ----------------------------------------------------------------------------- hostile and careless input (docs/reference/rejections.md)

RAGGED = "[[0, 0], [0.5], [1, 0.5], [0.6, 0.7]]"


@pytest.mark.parametrize("sets,needles", [
    ([f"robots.initial_positions={RAGGED}"], ["robots.initial_positions", "rectangular"]),
    ([f"robots.initial_estimates={RAGGED}"], ["robots.initial_estimates", "rectangular"]),
    (["graph.kind=adjacency", "graph.adjacency=[[0, 1], [1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]"],
     ["graph.adjacency", "rectangular"]),
    (["network.delay_ms=inf"], ["network.delay_ms", "finite"]),
    (['faults=[{kind = "cut", from = 1, to = 2, start = 1.0, end = inf}]'], ["faults", "finite"]),
    (['faults=[{kind = "cut", from = 1, to = 2, start = 1e300, end = 1e301}]'], ["faults", "after the run ends"]),
    (["network.delay_steps=1000000000000"], ["delay", "longer than the run"]),
    (["network.jitter_steps=1000000000000"], ["jitter_steps", "longer than the run"]),
    (["duration=1e9"], ["memory", "budget"]),
    (["seed=-1", "network.loss=0.1"], ["seed", "greater than or equal to 0"]),
    (["gains.observer=inf"], ["gains.observer", "finite"]),
    (["tolerance=inf"], ["tolerance", "finite"]),
    (["robots.initial_positions=[[1e308, 0], [0.5, 1.2], [1, 0.5], [0.6, 0.7]]"], ["robots.initial_positions", "1e+09"]),
    (["trigger=3"], ["trigger", "table"]),
    (['name="../../x"'], ["name", "plain name"]),
    (['name="a\\u0000b"'], ["name", "plain name"]),
    (["tasks.centroid_path.duration=inf"], ["tasks.centroid_path.duration", "finite"]),
    (["dt=1e-7"], ["memory", "dt = 1e-07"]),
])
def test_hostile_config_values_are_one_line_and_exit_2(tmp_path, sets, needles):
    args = ["simulate", THESIS, "--out", tmp_path / "run", "--quiet", "--trigger", "always"]
    for s in sets:
        args += ["--set", s]
    proc = run(*args)
    _assert_one_line_error(proc, *needles)
    assert not (tmp_path / "run").exists()  # nothing written


@pytest.mark.parametrize("argv,needles", [
    (["launch", THESIS, "--run", "a/b"], ["run id"]),
    (["launch", THESIS, "--port", "70000"], ["--port", "65535"]),
    (["launch", THESIS, "--port", "0"], ["--port", "1024"]),
    (["launch", THESIS, "--agent-timeout", "-1"], ["--agent-timeout"]),
    (["launch", THESIS, "--agents-per-process", "0"], ["--agents-per-process", "between 1 and"]),
    (["launch", THESIS, "--agents-per-process", "two"], ["--agents-per-process", "number of agents"]),
    (["launch", THESIS, "--set", "deployment.agents_per_process=0"], ["agents_per_process"]),
    (["launch", THESIS, "--set", "deployment.peer_links='star'"], ["peer_links"]),
    (["simulate", THESIS, "--memory-budget", "lots"], ["--memory-budget", "not a size"]),
])
def test_hostile_command_lines_are_one_line_and_exit_2(tmp_path, argv, needles):
    proc = run(*argv, "--out", tmp_path / "run")
    _assert_one_line_error(proc, *needles)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("who,argv,needles", [
    ("sim_server", ["--agent-commands", "{bad json"], ["--agent-commands", "JSON"]),
    ("sim_server", ["--agent-commands", '{"1": "python"}'], ["--agent-commands"]),
    ("sim_server", ["--agent-timeout", "-1"], ["--agent-timeout"]),
    ("sim_server", ["--run", "a/b"], ["run id"]),
    ("agent", ["--id", "1", "--timeout", "-1"], ["--timeout"]),
    ("agent", ["--id", "9", "--run", "r"], ["--id 9"]),
    ("agent", ["--id", "1", "--run", "r", "--set", "dt=0"], ["dt"]),
    ("agent", ["--id", "3-1", "--run", "r"], ["--id", "5-8"]),
    ("agent", ["--id", "1,1", "--run", "r"], ["--id", "each once"]),
    ("agent", ["--id", "1-2", "--run", "r", "--insecure", "--listen", "tcp/127.0.0.1:7448"],
     ["--listen", "once per robot of --id 1-2"]),
    ("agent", ["--id", "1-2", "--run", "r", "--credentials", "x"], ["--credentials", "once per robot"]),
    ("agent", ["--id", "1-2", "--run", "r", "--insecure", "--link", "3=tcp/127.0.0.1:7450"], ["--link 3="]),
    ("agent", ["--id", "1-4", "--run", "r", "--standby"], ["--standby", "one robot"]),
])
def test_the_processes_give_one_line_errors_too(tmp_path, who, argv, needles):
    proc = subprocess.run([sys.executable, "-m", who, str(THESIS), *argv], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    _assert_one_line_error(proc, *needles)


def test_a_diverging_run_stops_with_a_message_and_a_valid_folder(tmp_path):
    proc = run("simulate", THESIS, "--set", "dt=0.5", "--out", tmp_path / "run", "--quiet", "--no-rerun")
    assert proc.returncode == 1, proc.stderr
    assert "diverged at step" in proc.stderr and "Traceback" not in proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["complete"] is False and summary["diverged"]["step"] == summary["steps_done"] < summary["steps"]
    assert "[DIVERGED" in proc.stdout
    assert run("report", tmp_path / "run").returncode == 0  # the folder reads back


def test_the_memory_budget_can_be_raised_and_lowered(tmp_path):
    proc = run("simulate", THESIS, "--memory-budget", "1MiB", "--set", "duration=5", "--out", tmp_path / "a",
               "--quiet")
    _assert_one_line_error(proc, "budget of 1.0 MiB")
    proc = run("simulate", THESIS, "--memory-budget", "1GiB", "--set", "duration=0.5", "--out", tmp_path / "b",
               "--quiet", "--no-plots", "--no-rerun")
    assert proc.returncode == 0, proc.stderr


def test_a_reader_that_goes_away_is_no_traceback(tmp_path):
    for name in ("a", "b"):
        assert run("simulate", THESIS, "--set", "duration=0.2", "--out", tmp_path / name, "--quiet", "--no-plots",
                   "--no-rerun").returncode == 0
    cmd = " ".join(ETSWARM.split() + ["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out",
                                      str(tmp_path / "c")])
    proc = subprocess.run(f"{cmd} | head -1", shell=True, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert proc.stdout.startswith("run")


def test_analyze_answers_for_large_teams_and_says_what_it_leaves_out():
    import time

    ring_team_overrides = _bench_common().ring_team_overrides  # the same rings the benchmarks use

    t0 = time.monotonic()
    proc = run("analyze", THESIS, *[a for s in ring_team_overrides(60) for a in ("--set", s)], "--trigger", "lyapunov",
               "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert time.monotonic() - t0 < 60
    assert rep["method"] == "sparse" and rep["lambda_M"] < 0 and rep["hurwitz"] is True
    assert rep["mu_theory"] is None and "trigger.mu" in rep["not_computed"]["mu_theory"]
    # text mode prints as it goes, one line per quantity
    proc = run("analyze", THESIS, *[a for s in ring_team_overrides(60) for a in ("--set", s)], timeout=300)
    assert "lambda_M = " in proc.stdout and "not computed" in proc.stdout


def _bench_common():
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("bench_common", ROOT / "bench" / "common.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _wait_for_our_code(proc, timeout_s=60.0):
    """Until the interpreter of ``proc`` runs etswarm's code (numpy is loaded: the site module is done). A
    Ctrl-C while Python itself starts is Python's own fatal error, before any code of ours can answer it."""
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        try:
            with open(f"/proc/{proc.pid}/maps") as maps:
                if "_multiarray_umath" in maps.read():
                    return
        except OSError:
            return
        time.sleep(0.01)


def test_ctrl_c_at_any_moment_of_simulate_leaves_a_readable_folder_or_none(tmp_path):
    import signal
    import time

    for n, delay in enumerate((0.3, 1.0, 1.7, 2.4)):
        out = tmp_path / f"r{n}"
        proc = subprocess.Popen(ETSWARM.split() + ["simulate", str(THESIS), "--set", "dt=5e-5", "--set", "duration=40",
                                                   "--out", str(out), "--quiet", "--no-rerun"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_our_code(proc)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode in (0, 130), (delay, err)
        assert "Traceback" not in err, (delay, err)
        assert len([ln for ln in err.splitlines() if ln.strip()]) <= 1, (delay, err)
        if out.exists():  # the run folder, if begun, is whole: its summary reads back
            summary = json.loads((out / "summary.json").read_text())
            ts = np.load(out / "timeseries.npz")
            assert ts["t"].size == summary["steps_done"] and summary["complete"] == (proc.returncode == 0)
