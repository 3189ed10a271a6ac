"""Teams of any size from a few keys: the graph generators, their repair, the formation shapes (issue 28).

Each generator is checked against its definition written out in plain loops here, not against itself.
"""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etswarm import scenario
from etswarm.errors import ScenarioError
from etswarm.maths import graph as graphs

from conftest import THESIS


def team(n, dims=2, graph=None, shape=None, seed=0, low=-5.0, high=5.0):
    data = scenario.read_toml(THESIS)
    data["dims"], data["seed"] = dims, seed
    data["robots"]["initial_positions"] = {"random": "uniform", "count": n, "low": low, "high": high}
    data["tasks"]["centroid_path"] = {"kind": "cubic", "start": [0.0] * dims, "goal": [1.0] * dims, "duration": 5.0}
    data["tasks"]["formation_shape"] = shape or {"shape": "grid", "scale": 1.0}
    data["graph"] = graph or {"kind": "ring"}
    return scenario.load(data=data)


def hears(a, i, j):  # robot j sends to robot i
    return a[i, j] == 1.0


def test_random_geometric_links_exactly_the_pairs_within_the_radius_both_ways():
    scn = team(60, dims=3, graph={"kind": "random_geometric", "radius": 3.0, "strongly_connected": False}, seed=3,
               low=-3.0, high=3.0)
    x, a = scn.x0, scn.adjacency
    for i, j in itertools.permutations(range(60), 2):
        d = math.dist(x[i], x[j])
        assert hears(a, i, j) == (d <= 3.0), (i, j, d)
    assert graphs.is_strongly_connected(a) and scn.extra["graph"]["repaired_pairs"] == 0


@pytest.mark.parametrize("mutual", [True, False])
def test_knn_gives_each_robot_its_k_nearest(mutual):
    scn = team(40, graph={"kind": "knn", "k": 3, "mutual": mutual, "strongly_connected": True}, seed=1)
    x, a = scn.x0, scn.adjacency
    near = {i: sorted((math.dist(x[i], x[j]), j) for j in range(40) if j != i)[:3] for i in range(40)}
    for i in range(40):
        for _, j in near[i]:
            assert hears(a, i, j)  # i hears its nearest
            if mutual:
                assert hears(a, j, i)
    assert graphs.is_strongly_connected(a)
    if mutual:  # nothing else than the nearest, both ways, and the pairs a repair says it added
        expected = {(i, j) for i in near for _, j in near[i]} | {(j, i) for i in near for _, j in near[i]}
        got = {tuple(p) for p in np.argwhere(a == 1.0)}
        assert expected <= got
        extra = got - expected
        assert all((j, i) in extra for i, j in extra)
        assert len(extra) == 2 * scn.extra["graph"]["repaired_pairs"]


@pytest.mark.parametrize("n,dims,sides", [(64, 2, (8, 8)), (12, 2, (4, 3)), (27, 3, (3, 3, 3)), (256, 3, (7, 7, 6))])
def test_a_lattice_is_a_grid_of_the_team_with_its_4_or_6_neighbours(n, dims, sides):
    assert graphs.lattice_shape(n, dims) == sides
    a = team(n, dims=dims, graph={"kind": "lattice"}).adjacency
    cells = list(itertools.islice(itertools.product(*map(range, sides)), n))
    for i, j in itertools.permutations(range(n), 2):
        grid_neighbours = sum(abs(p - q) for p, q in zip(cells[i], cells[j])) == 1
        assert hears(a, i, j) == grid_neighbours
    assert graphs.is_strongly_connected(a)
    if n == int(np.prod(sides)) and dims == 2:  # a full a x b grid: a(b-1) + b(a-1) pairs, both ways
        r, c = sides
        assert a.sum() == 2 * (r * (c - 1) + c * (r - 1))


def test_erdos_renyi_draws_each_link_with_p_from_its_seed():
    p, n = 0.1, 200
    a = team(n, graph={"kind": "erdos_renyi", "p": p, "seed": 7}).adjacency
    links = a.sum()
    mean, sd = p * n * (n - 1), math.sqrt(n * (n - 1) * p * (1 - p))
    assert abs(links - mean) < 5 * sd
    assert abs(a - a.T).sum() > 0  # directed: each direction on its own
    again = team(n, graph={"kind": "erdos_renyi", "p": p, "seed": 7}, seed=99).adjacency  # graph.seed, not the run's
    other = team(n, graph={"kind": "erdos_renyi", "p": p, "seed": 8}).adjacency
    np.testing.assert_array_equal(a, again)
    assert (a != other).any()
    sym = team(n, graph={"kind": "erdos_renyi", "p": p, "directed": False}).adjacency
    np.testing.assert_array_equal(sym, sym.T)


def test_the_run_seed_draws_a_graph_over_the_random_positions_the_same_every_time():
    g = {"kind": "random_geometric", "radius": 2.0, "strongly_connected": True}
    first, second, other = team(64, graph=g, seed=5), team(64, graph=g, seed=5), team(64, graph=g, seed=6)
    np.testing.assert_array_equal(first.adjacency, second.adjacency)
    assert (first.adjacency != other.adjacency).any()


@pytest.mark.parametrize("graph", [{"kind": "knn", "k": 1, "mutual": False}, {"kind": "erdos_renyi", "p": 0.01},
                                   {"kind": "random_geometric", "radius": 0.8}])
def test_a_graph_that_is_not_strongly_connected_is_refused_or_repaired(graph):
    with pytest.raises(ScenarioError, match="not strongly connected.*graph.strongly_connected = true repairs it"):
        team(50, graph=graph)
    fixed = team(50, graph={**graph, "strongly_connected": True})
    assert graphs.is_strongly_connected(fixed.adjacency)
    assert 0 < fixed.extra["graph"]["repaired_pairs"] <= 49


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 30), st.floats(0.0, 0.3), st.integers(0, 2**32))
def test_a_repair_keeps_every_link_and_adds_the_fewest_it_says(n, p, seed):
    rng = np.random.default_rng(seed)
    a = (rng.random((n, n)) < p).astype(float)
    np.fill_diagonal(a, 0)
    points = rng.normal(size=(n, 2))
    fixed, added = graphs.repair(a, points)
    assert graphs.is_strongly_connected(fixed)
    assert (fixed >= a).all() and np.diag(fixed).sum() == 0
    new = fixed - a
    assert all(fixed[j, i] == 1 for i, j in np.argwhere(new))  # both ways (one of them may have been there)
    assert int((new != 0).sum()) <= 2 * added
    assert added <= n - 1
    if graphs.is_strongly_connected(a):
        assert added == 0


@pytest.mark.parametrize("shape,dims", [("circle", 2), ("circle", 3), ("grid", 2), ("grid", 3), ("sphere", 3),
                                        ("random", 2)])
def test_formation_shapes_are_centred_and_of_their_scale(shape, dims):
    scale = 2.5
    off = team(50, dims=dims, shape={"shape": shape, "scale": scale}).offsets
    assert off.shape == (50, dims)
    np.testing.assert_allclose(off.sum(axis=0), 0.0, atol=1e-9)
    pairwise = [math.dist(p, q) for p, q in itertools.combinations(off, 2)]
    if shape in ("circle", "sphere"):
        radii = np.linalg.norm(off - off.mean(axis=0), axis=1)
        np.testing.assert_allclose(radii, scale, rtol=1e-9 if shape == "circle" else 0.05)
        if shape == "circle":  # evenly: consecutive robots one chord apart
            chords = np.linalg.norm(np.diff(off, axis=0), axis=1)
            np.testing.assert_allclose(chords, 2 * scale * math.sin(math.pi / 50))
            assert not off[:, 2:].any()
    elif shape == "grid":
        assert min(pairwise) == pytest.approx(scale)
    else:
        assert np.ptp(off, axis=0).max() <= 2 * scale
    assert min(pairwise) > 0  # no two robots on one vertex


def test_shapes_that_do_not_fit_the_space_or_both_keys_are_one_line_errors():
    with pytest.raises(ScenarioError, match="sphere needs dims = 3"):
        team(10, dims=2, shape={"shape": "sphere"})
    with pytest.raises(ScenarioError, match="offsets or a shape"):
        team(10, shape={"shape": "circle", "offsets": [[0.0, 0.0]] * 10})
    with pytest.raises(ScenarioError, match="needs graph.radius"):
        team(10, graph={"kind": "random_geometric"})
    with pytest.raises(ScenarioError, match="graph.k = 10"):
        team(10, graph={"kind": "knn", "k": 10})
    with pytest.raises(ScenarioError, match="graph.p is for graph.kind = 'erdos_renyi'"):
        team(10, graph={"kind": "ring", "p": 0.5})


def test_a_large_teams_estimates_are_kept_sparser_or_refused_before_the_run(tmp_path, monkeypatch, caplog):
    """The (K/every + 1) x N x N x n series past a quarter of the budget: kept sparser with one warning that
    gives the figure, or, when the scenario asks for its record_every, refused in one line before the run."""
    import subprocess

    import e2e
    import etswarm as api

    cfg = tmp_path / "big.toml"
    cfg.write_text('include = "swarm-64"\nduration = 0.5\n')
    monkeypatch.setenv("ETSWARM_MEMORY_BUDGET", "8MB")
    with caplog.at_level("WARNING"):
        run = api.simulate(str(cfg))
    every = run._result.rec_every
    need_at_10 = (500 // 10 + 1) * 64 * 64 * 2 * 8
    assert need_at_10 > 0.25 * 8e6 and every > 10  # the default (10 steps at 1 ms) did not fit
    assert (500 // every + 1) * 64 * 64 * 2 * 8 <= 0.25 * 8e6  # what is kept does
    assert run._result.xhat_rec.shape == (500 // every + 1, 64, 64, 2)
    (line,) = [r.getMessage() for r in caplog.records if "estimates are kept every" in r.getMessage()]
    assert f"every {every} steps, not 10" in line and "MiB" in line

    cfg.write_text('include = "swarm-64"\nduration = 0.5\nrecord_every = 10\n')
    proc = subprocess.run(e2e.ETSWARM.split() + ["simulate", str(cfg), "--no-plots", "--no-rerun",
                                                 "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    (err,) = proc.stderr.strip().splitlines()
    assert "every 10 steps would need about" in err and f"record_every = {every}" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name,n,dims,kind,shape", [("swarm-64", 64, 2, "knn", "circle"),
                                                     ("swarm-256", 256, 3, "random_geometric", "sphere")])
def test_the_bundled_big_teams_load_as_their_files_say(name, n, dims, kind, shape):
    scn = scenario.load(name)
    assert (scn.n_robots, scn.dims) == (n, dims)
    assert scn.extra["graph"]["kind"] == kind and graphs.is_strongly_connected(scn.adjacency)
    assert scn.model.tasks.formation_shape.shape == shape
    radii = np.linalg.norm(scn.offsets, axis=1)
    np.testing.assert_allclose(radii, 4.0, rtol=0.05)
    if kind == "random_geometric":  # within 2 m of each other's start, or a pair the repair added
        d = np.linalg.norm(scn.x0[:, None] - scn.x0[None], axis=-1)
        far = (scn.adjacency == 1) & (d > 2.0)
        assert far.sum() <= 2 * scn.extra["graph"]["repaired_pairs"]


def test_a_shape_or_a_graph_kind_set_over_a_file_replaces_what_the_file_gives():
    """--set tasks.formation_shape.shape on the thesis's offsets, graph.kind over a knn graph, an include that
    names a shape: the new alternative alone, not both (which would be refused)."""
    circle = scenario.load(THESIS, overrides=['tasks.formation_shape.shape="circle"', "tasks.formation_shape.scale=2.0"])
    np.testing.assert_allclose(np.linalg.norm(circle.offsets, axis=1), 2.0)
    ring = scenario.load("swarm-64", overrides=['graph.kind="ring"'])
    np.testing.assert_array_equal(ring.adjacency, graphs.ring(64))
    assert scenario.load("swarm-64").model.tasks.formation_shape.offsets is None  # (its include gives offsets)
    with pytest.raises(ScenarioError, match="values must be at most"):
        scenario.load("swarm-64", overrides=['tasks.formation_shape.shape="grid"', "tasks.formation_shape.scale=1e9"])


@pytest.mark.parametrize("network", [None, {"loss": 0.2, "delay_steps": 2}])
def test_the_threaded_observer_step_gives_the_same_bits(network):
    """A big team's batch run shares the observer step among threads (etswarm.maths.observer.advance_threads):
    the same run with and without, on a perfect network (the senders' last broadcasts) and a lossy, delayed
    one (the held values), bit for bit; and a big team's own run uses it."""
    from etswarm.engine import batch

    sets = ["duration=0.05", "robots.initial_positions={random = 'uniform', count = 24, low = -2.0, high = 2.0}"]
    if network:
        sets += [f"network.{k}={v}" for k, v in network.items()]
    scn = scenario.load("swarm-64", overrides=sets)
    plain = batch.BatchEngine(scn).run()
    threaded = batch.BatchEngine(scn, threads=True).run()
    for name in ("x", "fired", "estimation_error", "delta_norm"):
        assert np.array_equal(getattr(plain, name), getattr(threaded, name)), name
    assert plain.fired.sum() > 24
    assert not batch.threads_pay(scn)
    assert batch.threads_pay(scenario.load("swarm-256", overrides=["duration=0.01"])) == (
        __import__("numba").config.NUMBA_NUM_THREADS > 1)


def test_a_threaded_kernel_compiled_after_another_loads_from_the_cache_and_runs(tmp_path):
    """The threaded observer step is compiled into each kernel that calls it, never loaded from numba's cache
    on its own: a kernel linked against a cache-loaded copy crashed (segmentation fault) when it was loaded
    from the cache in turn. Three processes on an empty cache: one kernel, a second kernel, the second again."""
    import os
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from etswarm import scenario\n"
            "from etswarm.engine import batch\n"
            "sets = ['duration=0.02', \"robots.initial_positions={random = 'uniform', count = 12, low = -2.0, "
            "high = 2.0}\"] + sys.argv[1:]\n"
            "scn = scenario.load('swarm-64', overrides=sets)\n"
            "a, b = batch.BatchEngine(scn, threads=True).run(), batch.BatchEngine(scn).run()\n"
            "print(np.array_equal(a.x, b.x) and np.array_equal(a.fired, b.fired))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    for extra in ([], ["noise.position_std=0.01"], ["noise.position_std=0.01"]):
        p = subprocess.run([sys.executable, "-c", code, *extra], capture_output=True, text=True, env=env,
                           timeout=300)
        assert p.returncode == 0 and p.stdout.strip() == "True", (extra, p.returncode, p.stderr[-2000:])
