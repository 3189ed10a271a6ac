"""The network model and fault schedule (docs/guide/faults.md) in the batch engine."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm.outputs import runfolder
from etswarm import scenario
from etswarm.maths.analysis import design
from etswarm.errors import ScenarioError

import reference
from conftest import ROOT, THESIS

ETSWARM = shutil.which("etswarm") or f"{sys.executable} -m etswarm.app.cli"


def _run(*sets, trigger=None):
    scn = scenario.load(THESIS, overrides=list(sets), trigger=trigger)
    return scn, batch.simulate(scn)


def _links(res):
    return res.network["links"]


@pytest.mark.parametrize("trigger", ["always", "estimation_error"])
@pytest.mark.parametrize("net", [
    ["network.delay_steps=20"],
    ["network.loss=0.3", "network.delay_steps=5", "network.jitter_steps=3"],
    ["network.loss=0.1", "network.links=[{from = 4, to = 1, delay_steps = 7, loss = 0.5}]",
     'faults=[{kind = "cut", from = 1, to = 2, start = 0.2, end = 0.4}, '
     '{kind = "partition", groups = [[1, 2], [3, 4]], start = 0.6, end = 0.8}]'],
])
def test_network_model_equals_an_independent_implementation(trigger, net):
    scn = scenario.load(THESIS, overrides=["duration=1.0", *net], trigger=trigger)
    dsg = design(scn)
    res = batch.simulate(scn, dsg=dsg)
    ref = reference.run(scn, dsg.lambda_M, dsg.mu, network=True)
    np.testing.assert_array_equal(res.fired, ref["fired"])
    np.testing.assert_allclose(res.x, ref["x"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.estimation_error, ref["estimation_error"], atol=1e-9, rtol=0)


def test_a_delay_of_d_steps_shifts_first_use_by_d():
    scn, res = _run("duration=1.0", "network.delay_steps=20", trigger="always")
    for name, link in _links(res).items():
        assert link["mean_delay_steps"] == 20 and link["max_delay_steps"] == 20
        assert link["delivered"] == link["sent"] - 20  # the last 20 broadcasts are still on their way
    # robot 1 hears robot 4 only. Against the same run with that link cut for good: broadcast 0 (equal to
    # the initial value robot 1 already holds) is used at step 20, broadcast 1 at step 21, and robot 1's
    # estimate moves apart from step 22 on - not one step earlier
    _, cut = _run("duration=1.0", "network.delay_steps=20",
                  'faults=[{kind = "cut", from = 4, to = 1, start = 0.0, end = 2.0}]', trigger="always")
    np.testing.assert_array_equal(res.estimation_error[:22], cut.estimation_error[:22])
    assert res.estimation_error[22, 0] != cut.estimation_error[22, 0]


def test_a_cut_link_delivers_nothing_inside_its_interval():
    _, res = _run("duration=2.0", 'faults=[{kind = "cut", from = 1, to = 2, start = 0.5, end = 1.25}]',
                  trigger="always")
    link = _links(res)["1->2"]
    assert link["cut"] == 750 and link["delivered"] == link["sent"] - 750 == 2001 - 750
    assert all(v["cut"] == 0 for k, v in _links(res).items() if k != "1->2")
    f = res.network["faults"][0]
    assert (f["kind"], f["start_step"], f["end_step"]) == ("cut", 500, 1250)


def test_a_partition_isolates_its_groups():
    _, res = _run("duration=2.0", 'faults=[{kind = "partition", groups = [[1, 2], [3, 4]], start = 1.0, end = 1.5}]',
                  trigger="always")
    links = _links(res)
    # on the ring 4->1, 1->2, 2->3, 3->4 the links 4->1 and 2->3 cross between the groups
    assert links["4->1"]["cut"] == links["2->3"]["cut"] == 500
    assert links["1->2"]["cut"] == links["3->4"]["cut"] == 0


def test_loss_of_30_percent_loses_about_30_percent_and_always_the_same_messages():
    _, a = _run("network.loss=0.3", trigger="always")
    _, b = _run("network.loss=0.3", trigger="always")
    tot = a.network["totals"]
    assert 0.29 < tot["lost"] / tot["sent"] < 0.31
    assert a.network == b.network
    np.testing.assert_array_equal(a.x, b.x)
    _, c = _run("network.loss=0.3", "seed=1", trigger="always")
    assert c.network["totals"]["lost"] != tot["lost"]  # another seed, other messages


def test_bursty_loss_comes_in_bursts():
    _, res = _run("network.burst={enter_bad = 0.01, leave_bad = 0.2, loss_in_bad = 0.8}", trigger="always")
    tot = res.network["totals"]
    # stationary share of the bad state: 0.01 / (0.01 + 0.2); loss there 0.8 -> about 3.8 %
    assert 0.02 < tot["lost"] / tot["sent"] < 0.06


@pytest.mark.parametrize("policy", ["hold", "last"])
def test_a_crashed_robot_stops_and_a_fresh_agent_rejoins(policy):
    scn, res = _run("duration=2.0", f'faults=[{{kind = "crash", robot = 3, at = 0.5, restart = 1.0, policy = "{policy}"}}]',
                    trigger="always")
    assert not res.fired[500:1000, 2].any() and res.fired[1000:, 2].all()
    x3 = res.x[500:1001, 2]
    if policy == "hold":
        np.testing.assert_array_equal(x3, np.broadcast_to(x3[0], x3.shape))  # holds still
    else:
        np.testing.assert_allclose(np.diff(x3, 2, axis=0), 0, atol=1e-12)  # keeps its last input
        assert np.abs(x3[-1] - x3[0]).max() > 1e-3
    # the fresh agent starts from the initial estimate (zeros): its error is |x| at the restart step
    np.testing.assert_allclose(res.estimation_error[1000, 2], np.linalg.norm(res.x[1000]), rtol=1e-12)
    links = _links(res)
    # robot 2's broadcasts reached nobody while 3 was down, nor the one stamped at the restart step
    # (sent before the fresh process joined)
    assert links["2->3"]["dropped"] == 501
    assert links["3->4"]["sent"] == 2001 - 500
    f = res.network["faults"][0]
    assert f["crash_detected_step"] == 500 and f["rejoined_step"] == 1000


@pytest.mark.parametrize("sets,needle", [
    (["network.links=[{from = 1, to = 3, loss = 0.5}]"], "no link 1 -> 3"),
    (["network.delay_steps=3", "network.delay_ms=5"], "not both"),
    (['faults=[{kind = "partition", groups = [[1, 2], [2, 3]], start = 1.0, end = 2.0}]'], "disjoint"),
    (['faults=[{kind = "crash", robot = 3, at = 4.0, restart = 2.0}]'], "restart"),
    (['faults=[{kind = "cut", from = 1, to = 2, start = 3.0, end = 2.0}]'], "start < end"),
    (["network.loss=1.5"], "network.loss"),
])
def test_network_config_errors(sets, needle):
    with pytest.raises(ScenarioError, match=needle):
        scenario.load(THESIS, overrides=sets)


def test_the_ready_experiments_load_and_include_the_thesis():
    for name in ("delay", "loss", "burst", "cut", "partition", "crash"):
        scn = scenario.load(ROOT / "config" / f"faults-{name}.toml")
        assert scn.n_robots == 4 and scn.network.active
    assert scenario.load(ROOT / "config" / "faults-delay.toml").network.delay.tolist() == [50] * 4


def test_compare_prints_a_table_and_draws_overlays(tmp_path):
    for name, sets in (("base", []), ("lossy", ["--set", "network.loss=0.5"])):
        proc = subprocess.run(ETSWARM.split() + ["simulate", str(THESIS), "--set", "duration=2.0", *sets,
                                                 "--out", str(tmp_path / name), "--quiet", "--no-rerun"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
    s = runfolder.load(tmp_path / "lossy")[0]
    assert s["network"]["totals"]["lost"] > 0 and "4->1" in s["network"]["links"]
    import matplotlib.image as mpimg

    img = mpimg.imread(tmp_path / "lossy" / "plots" / "messages_lost.png")
    assert img[..., :3].std() > 0.02
    proc = subprocess.run(ETSWARM.split() + ["compare", str(tmp_path / "base"), str(tmp_path / "lossy"),
                                             "--out", str(tmp_path / "cmp"), "--csv", str(tmp_path / "cmp.csv")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:3] == ["run", "mode", "trigger"]
    # both runs are of the config "thesis": told apart by their folders
    assert lines[2].startswith("thesis [base]") and lines[3].startswith("thesis [lossy]")
    import csv

    with open(tmp_path / "cmp.csv") as fh:
        base, lossy = csv.DictReader(fh)
    tot = s["network"]["totals"]
    assert int(lossy["lost"]) == tot["lost"] + tot["cut"] + tot["dropped"] and int(base["lost"]) == 0
    assert lossy["folder"] == str(tmp_path / "lossy") and float(lossy["final_est"]) == max(s["final"]["estimation_error"])
    for name in ("estimation_errors.png", "centroid_errors.png", "formation_errors.png"):
        assert mpimg.imread(tmp_path / "cmp" / name)[..., :3].std() > 0.02


@pytest.mark.parametrize("config", ["thesis", "faults-cut", "faults-crash", "faults-loss", "faults-burst",
                                    "faults-delay", "faults-partition"])
def test_the_viewers_replay_counts_what_the_engine_counted(config):
    """The network view (etswarm.network.replay) replays a run's broadcasts through the link model: its counts
    are the engine's accounting, link by link; a perfect network, replayed without the kernel, gives the
    kernel's own events."""
    from etswarm.network import links as netlinks, replay
    from etswarm.network.accounting import COUNTER_NAMES

    scn = scenario.load(ROOT / "config" / f"{config}.toml", overrides=["duration=8.0"])
    res = batch.simulate(scn)
    rep = replay.Replay(scn)
    events = np.concatenate([rep.advance(res.fired[k:k + 250]) for k in range(0, len(res.fired), 250)])
    for e, (j, i) in enumerate(rep.links):
        got = {c: int(rep.counters[e, n]) for n, c in enumerate(COUNTER_NAMES)}
        want = {c: _links(res)[f"{j + 1}->{i + 1}"][c] for c in COUNTER_NAMES}
        assert got == want, (e, got, want)
    if not rep.net_on:  # the kernel's path for a perfect network gives the same events, in the same order
        ls = netlinks.link_state(scn.network, scn.steps, scn.n_robots, scn.dims, rep.links)
        t, n, dims = rep.topo, scn.n_robots, scn.dims
        out = np.empty((len(res.fired) * len(rep.links) * 3, 4), dtype=np.int64)
        got = netlinks.replay_steps(0, np.ascontiguousarray(res.fired), np.zeros(n, dtype=np.int64), False, t.in_ptr,
                                    t.out_ptr, t.out_links, t.link_src, np.zeros((n, n, dims)), np.zeros((n, dims)),
                                    ls.delay, ls.jitter, ls.loss, ls.burst, ls.has_burst, ls.ge_bad, ls.blocked, ls.uni,
                                    ls.link_dst, ls.down, ls.restart, np.zeros((len(rep.links), n, dims)),
                                    np.full(len(rep.links), -1, dtype=np.int64), ls.pend_val, ls.pend_stamp,
                                    ls.pend_usable, ls.counters, ls.delay_sum, ls.delay_max,
                                    np.zeros(len(rep.links), dtype=np.int64), out)
        assert got == len(events) > 0
        np.testing.assert_array_equal(out[:got], events)
