"""Whole-command wall times of ``etswarm simulate thesis``: the first run on an empty kernel cache, the warm
default (the command returns once the data is written; the figures and recording follow in the background),
the same with ``--wait``, and ``--no-plots --no-rerun`` against the plain NumPy script of the same run
(``bench/numpy_script.py``), interleaved.

Python's bytecode caches are written and used as after ``pip install`` (which compiles them): the bench drops
``PYTHONDONTWRITEBYTECODE`` from its children's environment, since a shell that sets it makes every run
compile etswarm's modules from source again (about 0.1-0.2 s a run on a 2-core machine).

Prints figures; asserts nothing.

    python bench/first_run.py [--repeat 5]
"""

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _time(cmd, env=None, cwd=None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _settle(folder: Path) -> None:
    """Wait for the background outputs of every run under ``folder`` (so they do not load the next timing)."""
    while any(folder.rglob(".pending")):
        time.sleep(0.05)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    etswarm = [sys.executable, "-m", "etswarm", "simulate", "thesis", "--quiet"]
    env = {k: v for k, v in os.environ.items() if k not in ("ETSWARM_WAIT", "PYTHONDONTWRITEBYTECODE")}
    if "PYTHONDONTWRITEBYTECODE" in os.environ:
        print("(PYTHONDONTWRITEBYTECODE is set here; the runs below write and use bytecode caches as an install does)")
    for package in ("etswarm", "agent", "sim_server", "viz"):  # as pip does at install
        spec = importlib.util.find_spec(package)
        if spec is not None and spec.submodule_search_locations:
            subprocess.run([sys.executable, "-m", "compileall", "-q", *spec.submodule_search_locations], env=env,
                           check=True, stdout=subprocess.DEVNULL)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cold = []
        for r in range(max(1, args.repeat // 2)):
            cache = tmp / f"cache{r}"
            cold.append(_time(etswarm, env={**env, "NUMBA_CACHE_DIR": str(cache)}, cwd=tmp))
            _settle(tmp)
        rows = {"default": [], "--wait": [], "--no-plots --no-rerun": [], "numpy script": []}
        _time(etswarm + ["--no-plots", "--no-rerun"], env=env, cwd=tmp)  # (warm-up: the shared kernel cache)
        for _ in range(args.repeat):
            rows["default"].append(_time(etswarm, env=env, cwd=tmp))
            _settle(tmp)
            rows["--wait"].append(_time(etswarm + ["--wait"], env=env, cwd=tmp))
            rows["--no-plots --no-rerun"].append(_time(etswarm + ["--no-plots", "--no-rerun"], env=env, cwd=tmp))
            rows["numpy script"].append(_time([sys.executable, str(HERE / "numpy_script.py"),
                                               str(tmp / "numpy.npz")], env=env, cwd=tmp))
    print(f"etswarm simulate thesis, whole command, wall [s] (median, min-max of {args.repeat}):")
    print(f"  first run, empty kernel cache  {statistics.median(cold):6.2f}  ({min(cold):.2f}-{max(cold):.2f}, "
          f"{len(cold)} runs)")
    for name, ts in rows.items():
        print(f"  {name:30s} {statistics.median(ts):6.2f}  ({min(ts):.2f}-{max(ts):.2f})")
    ratio = [a / b for a, b in zip(rows["--no-plots --no-rerun"], rows["numpy script"])]
    print(f"  --no-plots --no-rerun / numpy script: {statistics.median(ratio):.2f} (pair by pair, median)")


if __name__ == "__main__":
    main()
