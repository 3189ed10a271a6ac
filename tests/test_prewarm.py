"""The observer step compiled by a helper process on an empty kernel cache (etswarm.app.prewarm, issue 23).

The helper compiles ``advance`` with arguments of its own making: the test is that the batch engine's step
kernels, compiled afterwards, find exactly those in numba's cache and do not compile the observer step again.
"""

import os
import subprocess
import sys

import pytest

from etswarm import scenario
from etswarm.engine import batch
from etswarm.app import prewarm

from conftest import THESIS

LOSSY = ["network.loss=0.2"]

PROBE = """
import sys
from etswarm.app import prewarm
print(prewarm.cached("last"), prewarm.cached("held"))
if sys.argv[1:] == ["start"]:  # as a run starts it
    from etswarm import scenario
    proc = prewarm.start(scenario.load({path!r}, overrides=["duration=0.01"]))
    print(proc is not None, proc.wait() if proc is not None else None)
"""

RUNS = """
import etswarm
from etswarm.app import prewarm
from etswarm.maths.observer import advance
started = []
real = prewarm.start
prewarm.start = lambda scn: started.append(real(scn))
etswarm.simulate({path!r}, duration=0.01)
etswarm.simulate({path!r}, duration=0.01, **{{"network.loss": 0.2}})
stats = advance.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()), sum(p is not None for p in started))
"""


def _python(code, env, *args):
    p = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout.split()


def test_the_engine_finds_the_helpers_observer_steps_in_the_cache(tmp_path):
    """On an empty cache: neither form is there; the helper (started as a run starts it) compiles one, its
    own command line the other; then two runs, a perfect network and a lossy one, load both from the cache
    (hits, no misses) and start no helper. Without a signature that matches the engine's, they miss."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    assert _python(PROBE.format(path=str(THESIS)), env, "start") == ["False", "False", "True", "0"]
    subprocess.run([sys.executable, "-m", "etswarm.app.prewarm", "held"], env=env, check=True, timeout=600)
    assert _python(PROBE.format(path=str(THESIS)), env) == ["True", "True"]
    assert _python(RUNS.format(path=str(THESIS)), env) == ["2", "0", "0"]  # hits, misses, helpers started


def test_the_form_of_the_observer_step_follows_the_run():
    """``last`` exactly when the kernel takes its perfect-network branch (no link model, detectors or shared
    medium); no helper for the threaded step of a big team, which is not cached on its own."""
    perfect = scenario.load(THESIS)
    assert prewarm.variant(perfect) == "last" and batch.reads_last(perfect)
    for sets in (LOSSY, ["network.delay_steps=2"]):
        assert prewarm.variant(scenario.load(THESIS, overrides=sets)) == "held"
    assert prewarm.variant(scenario.load("fdi-bias")) == "held"


def test_no_helper_for_a_threaded_run(monkeypatch):
    monkeypatch.setattr(batch, "threads_pay", lambda scn: True)
    assert prewarm.variant(scenario.load(THESIS)) is None
    assert prewarm.start(scenario.load(THESIS)) is None


def test_the_helper_refuses_an_unknown_form():
    with pytest.raises(ValueError, match="unknown observer step 'both'"):
        prewarm.compile_variant("both")
