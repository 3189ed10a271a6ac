"""``pip install .`` (not editable) works anywhere: from another folder, the bundled scenarios run by name, a
launch starts its processes from the installed package alone, and nothing is looked up in the checkout."""

import os
import site
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT
from etswarm.app import background


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A new environment with etswarm installed from a wheel of this checkout. Its dependencies are this
    environment's (a path line, so the editable install here stays out of it), the wheel is built and installed
    for real."""
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
                   check=True, capture_output=True, timeout=600)
    (wheel,) = wheels.glob("etswarm-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    purelib = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  check=True, capture_output=True, text=True).stdout.strip())
    here = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (purelib / "deps.pth").write_text("\n".join(here) + "\n")  # paths only: no editable finder is run
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
                   check=True, capture_output=True, timeout=600)  # (pip >= 22.3 installs into another environment)
    return venv, purelib


def _etswarm(venv, *args, cwd, timeout=300, wait=True):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH" and (wait or k != "ETSWARM_WAIT")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run([str(venv / "bin" / "python"), "-m", "etswarm", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_the_installed_package_holds_everything_a_run_needs(installed, tmp_path):
    venv, purelib = installed
    code = ("import etswarm, agent, sim_server, viz, etswarm.scenario.bundled as b; "
            "print(etswarm.__file__); print(agent.__file__); print(b.SESSION.is_file(), len(b.names()))")
    out = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         check=True, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    lines = out.stdout.splitlines()
    assert all(Path(p).is_relative_to(purelib) for p in lines[:2]), lines  # not the checkout
    assert lines[2] == f"True {len(list((ROOT / 'config').glob('*.toml')))}"


def test_simulate_and_launch_a_bundled_scenario_from_another_folder(installed, tmp_path):
    venv, _ = installed
    sim = _etswarm(venv, "simulate", "thesis", "--set", "duration=0.3", "--quiet", "--out", "sim", cwd=tmp_path,
                   wait=False)  # (the default: the figures and the recording come from a background process)
    assert sim.returncode == 0, sim.stderr
    assert (tmp_path / "sim" / "summary.json").exists()
    assert background.wait(tmp_path / "sim", timeout_s=120)
    assert (tmp_path / "sim" / "plots" / "paths.png").exists() and (tmp_path / "sim" / "recording.rrd").exists()
    assert not (tmp_path / "sim" / background.LOG).exists()
    live = _etswarm(venv, "launch", "thesis", "--set", "duration=0.3", "--quiet", "--no-rerun", "--no-plots",
                    "--out", "live", cwd=tmp_path)
    assert live.returncode == 0, live.stderr
    assert "Traceback" not in live.stderr and (tmp_path / "live" / "summary.json").exists()


def test_a_missing_file_is_one_line_and_no_folder(installed, tmp_path):
    venv, _ = installed
    for cmd in (["simulate", "nothere.toml", "--out", "x"], ["launch", "nothere.toml", "--out", "x"],
                ["simulate", "thesys", "--out", "x"]):
        proc = _etswarm(venv, *cmd, cwd=tmp_path)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "not found" in proc.stderr and not (tmp_path / "x").exists() and not (tmp_path / "runs").exists()
