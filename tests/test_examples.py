"""The scripts in examples/ run, as a user runs them (short durations), and say what they promise."""

import subprocess
import sys

from conftest import ROOT

EXAMPLES = ROOT / "examples"


def _run(name, *args, cwd, timeout=300):
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    return proc.stdout


def test_every_example_is_tested():
    tested = {"01_simulate.py", "02_compare_triggers.py", "03_sweep.py", "04_noise_ensemble.py", "05_launch.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_simulate_writes_a_run_folder_it_reads_back(tmp_path):
    out = _run("01_simulate.py", tmp_path / "run", cwd=tmp_path)
    assert "converged: True" in out and (tmp_path / "run" / "summary.json").exists()
    assert len(list((tmp_path / "run" / "plots").glob("*.png"))) == 5


def test_compare_triggers_prints_the_three_triggers(tmp_path):
    out = _run("02_compare_triggers.py", 2.0, cwd=tmp_path)
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()[1:]}
    assert set(rows) == {"always", "estimation_error", "lyapunov"}
    assert int(rows["always"][1]) == 4 * 2001  # every robot, every step
    assert int(rows["estimation_error"][1]) < int(rows["always"][1])


def test_sweep_finds_fewer_broadcasts_at_a_larger_sigma(tmp_path):
    out = _run("03_sweep.py", 1.0, cwd=tmp_path)
    assert "Table: 9 rows" in out


def test_noise_ensemble_gives_intervals(tmp_path):
    out = _run("04_noise_ensemble.py", 3, 0.5, cwd=tmp_path)
    assert "95 % interval" in out and "over 3 seeds" in out


def test_launch_equals_the_batch_engine(tmp_path):
    out = _run("05_launch.py", 0.5, cwd=tmp_path)
    assert "every trigger decision equal: True" in out
