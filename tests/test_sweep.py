"""Sweeps: rows equal single runs, the Pareto front, best.toml, bad specs, process and Ray backends."""

import csv
import shutil
import subprocess
import sys

import pytest

from etswarm.engine import batch, sweep
from etswarm.outputs import runfolder
from etswarm.engine.summary import summarize
from etswarm import scenario
from etswarm.errors import ScenarioError

from conftest import THESIS

ETSWARM = shutil.which("etswarm") or f"{sys.executable} -m etswarm.app.cli"


def _summary_of(values: dict, *sets, trigger=None):
    scn = scenario.load(THESIS, overrides=[*sets, *[f"{k}={sweep.toml_value(v)}" for k, v in values.items()]],
                        trigger=trigger)
    return summarize(batch.simulate(scn))


def _assert_row_is_summary(row, s):
    assert row["broadcasts"] == s["broadcasts_total"]
    assert row["broadcast_ratio"] == s["broadcast_ratio"]
    assert row["final_estimation_error"] == max(s["final"]["estimation_error"])
    assert row["max_estimation_error"] == max(s["max_estimation_error"])
    assert row["final_centroid_error"] == s["final"]["centroid_error"]
    assert row["final_formation_error"] == s["final"]["formation_error"]
    assert row["integral_estimation_error"] == s["integral_estimation_error"]
    assert row["converged"] == s["converged"]


@pytest.mark.parametrize("trigger", ["estimation_error", "lyapunov"])
def test_rows_equal_individual_runs(trigger):
    params = [sweep.parse_param("trigger.sigma=0.2,0.7"), sweep.parse_param("gains.observer=2.0,4.0")]
    points = sweep.build_points(THESIS, params, trigger=trigger, overrides=["duration=1.5"])
    rows = sweep.run(points, jobs=1)
    assert [(r["trigger.sigma"], r["gains.observer"]) for r in rows] == [(0.2, 2.0), (0.2, 4.0), (0.7, 2.0), (0.7, 4.0)]
    for r in rows:
        _assert_row_is_summary(r, _summary_of({"trigger.sigma": r["trigger.sigma"],
                                               "gains.observer": r["gains.observer"]}, "duration=1.5", trigger=trigger))
    # the swept numbers matter: fewer broadcasts with a larger sigma
    assert rows[2]["broadcasts"] < rows[0]["broadcasts"]


@pytest.mark.parametrize("trigger,param,sets", [
    ("periodic", "trigger.period=3,7", ["tasks.formation=false"]),
    ("always", "gains.observer=1.0,5.0", ["tasks.centroid=false"]),
    # a graph with fan-out (every robot sends to three) and points with different centroid paths in one batch
    ("estimation_error", "tasks.centroid_path.duration=4.0,8.0", ["graph.kind=\"complete\""]),
    ("lyapunov", "gains.formation=0.5,3.0", ["trigger.mu=0.05", "robots.initial_estimates=\"true\""]),
    # 7 robots in 3-D: sums over the team whose length is not a multiple of the lanes (etswarm.maths.sums)
    ("estimation_error", "trigger.sigma=0.3,0.8", [
        "dims=3", 'robots.initial_positions={random="uniform", count=7, low=-2.0, high=2.0}',
        'tasks.formation_shape={shape="sphere", scale=2.0}', 'graph.kind="ring"',
        "tasks.centroid_path.start=[0, 0, 0]", "tasks.centroid_path.goal=[4, 3, 1]"]),
])
def test_rows_equal_individual_runs_for_every_kind_task_graph_and_path(trigger, param, sets):
    """The sweep kernel (points batched, laid out points-last) gives each point what simulate gives, exactly."""
    key, _ = sweep.parse_param(param)
    points = sweep.build_points(THESIS, [sweep.parse_param(param)], trigger=trigger, overrides=["duration=1.2", *sets])
    rows = sweep.run(points, jobs=1)
    assert len({r["broadcasts"] for r in rows} | {r["final_estimation_error"] for r in rows}) > 2  # points differ
    for r in rows:
        _assert_row_is_summary(r, _summary_of({key: r[key]}, "duration=1.2", *sets, trigger=trigger))


def test_processes_give_the_same_rows_as_one_process():
    params = [sweep.parse_param("trigger.delta_bar=log:0.1:10:6"), sweep.parse_param("trigger.epsilon=0.1,0.3")]
    points = sweep.build_points(THESIS, params, overrides=["duration=1.0"])
    assert sweep.run(points, jobs=2) == sweep.run(points, jobs=1)


def test_ranges():
    assert sweep.parse_param("trigger.sigma=0.1:0.9:5") == ("trigger.sigma", pytest.approx([0.1, 0.3, 0.5, 0.7, 0.9]))
    key, vals = sweep.parse_param("trigger.delta_bar=log:1e-3:1:4")
    assert key == "trigger.delta_bar" and vals == pytest.approx([1e-3, 1e-2, 1e-1, 1.0])
    assert sweep.parse_param("trigger.kind=always,lyapunov") == ("trigger.kind", ["always", "lyapunov"])


def test_pareto_front_on_a_hand_made_table():
    #            A    B    C    D    E    F (= B)
    ratio = [0.9, 0.5, 0.2, 0.6, 0.2, 0.5]
    error = [1.0, 2.0, 5.0, 3.0, 6.0, 2.0]
    # D is beaten by B (0.5 < 0.6, 2 < 3); E by C (same ratio, smaller error); B and F tie and both stay
    assert sweep.pareto_front(ratio, error).tolist() == [True, True, True, False, False, True]


def test_best_point_is_the_fewest_broadcasts_among_the_converged_within_the_budget():
    rows = [{"broadcasts": 10, "converged": False, "integral_estimation_error": 1.0, "final_estimation_error": 1.0},
            {"broadcasts": 30, "converged": True, "integral_estimation_error": 2.0, "final_estimation_error": 1e-4},
            {"broadcasts": 20, "converged": True, "integral_estimation_error": 3.0, "final_estimation_error": 1e-2}]
    assert sweep.best_point(rows) == 2
    assert sweep.best_point(rows, {"final_estimation_error": 1e-3}) == 1
    assert sweep.best_point(rows, {"final_estimation_error": 1e-5}) is None
    assert sweep.best_point([rows[0]]) is None
    # the default budget: within 1.5 x the smallest integral error among the converged (2.0 -> 3.0 kept)
    limits, words = sweep.budget_of(rows, {})
    assert limits == {"integral_estimation_error": 3.0} and "default" in words
    assert sweep.best_point(rows, limits) == 2
    rows[2]["integral_estimation_error"] = 3.5
    assert sweep.best_point(rows, sweep.budget_of(rows, {})[0]) == 1


def test_the_front_holds_converged_points_only():
    # the grid of the issue: large delta_bar points do not converge, and they have the fewest broadcasts
    params = [sweep.parse_param("trigger.sigma=0.5,0.9,0.99"), sweep.parse_param("trigger.delta_bar=10,100,1000")]
    rows = sweep.run(sweep.build_points(THESIS, params), jobs=1)
    conv = [r["converged"] for r in rows]
    assert 0 < sum(conv) < len(rows)
    mask = sweep.front_mask(rows, "integral_estimation_error")
    assert mask.any() and not any(m and not c for m, c in zip(mask, conv))
    # over all points the front would hold the unconverged ones (what the old pareto.png drew)
    everything = sweep.pareto_front([r["broadcast_ratio"] for r in rows],
                                    [r["integral_estimation_error"] for r in rows])
    assert any(m and not c for m, c in zip(everything, conv))
    # the front is the pareto front of the converged rows, exactly
    idx = [i for i, c in enumerate(conv) if c]
    sub = sweep.pareto_front([rows[i]["broadcast_ratio"] for i in idx], [rows[i]["integral_estimation_error"] for i in idx])
    assert [i for i in idx if sub[idx.index(i)]] == list(mask.nonzero()[0])


def test_the_boundary_of_the_swept_range():
    params = [("trigger.sigma", [0.5, 0.9, 0.99]), ("trigger.delta_bar", [10.0, 100.0])]
    rows = [{"trigger.sigma": 0.9, "trigger.delta_bar": 10.0}]
    assert sweep.on_boundary(rows, 0, params) == ["trigger.delta_bar = 10.0 is the smallest swept"]
    rows = [{"trigger.sigma": 0.99, "trigger.delta_bar": 100.0}]
    assert len(sweep.on_boundary(rows, 0, params)) == 2


@pytest.mark.parametrize("spec,needle", [
    ("trigger.sigma=0.1:0.9", "start:stop:count"),
    ("trigger.sigma=log:0.1:0.9", "log:start:stop:count"),
    ("trigger.sigma=a:b:3", "numbers"),
    ("trigger.delta_bar=log:-1:1:3", "> 0"),
    ("trigger.sigma=0.1:0.9:0", "count"),
    ("trigger.sigma", "KEY=SPEC"),
])
def test_bad_specs(spec, needle):
    with pytest.raises(ScenarioError, match=needle):
        sweep.parse_param(spec)


def _cli(*args):
    return subprocess.run(ETSWARM.split() + [str(a) for a in args], capture_output=True, text=True, timeout=180)


@pytest.mark.parametrize("param,needles", [
    ("trigger.sigma=0.1:0.9", ["start:stop:count"]),
    ("trigger.sgima=0.1,0.2", ["unknown key", "trigger.sgima"]),
    ("trigger.sigma=1.2,1.5", ["no point", "trigger.sigma = 1.2", "(0, 1)"]),
    ("trigger.epsilon=0.9,0.95", ["no point", "trigger.epsilon = 0.9", "lambda_M"]),
])
def test_bad_sweeps_give_one_line_and_exit_2(tmp_path, param, needles):
    proc = _cli("sweep", THESIS, "--param", param, "--out", tmp_path / "sw", "--quiet")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0]
    assert not (tmp_path / "sw" / "sweep.csv").exists()


@pytest.mark.parametrize("param,bad,needle", [
    ("trigger.sigma=0.5,1.2", "1.2", "(0, 1)"),
    ("trigger.epsilon=0.2,0.9", "0.9", "lambda_M"),
])
def test_an_invalid_point_is_a_row_with_its_reason(tmp_path, param, bad, needle):
    proc = _cli("sweep", THESIS, "--param", param, "--set", "duration=1.0", "--out", tmp_path / "sw", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "1 invalid" in proc.stdout
    with open(tmp_path / "sw" / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    key = param.split("=")[0]
    good, wrong = rows
    assert good["error"] == "" and int(good["broadcasts"]) > 0 and good["pareto"] in ("true", "false")
    assert wrong[key] == bad and needle in wrong["error"] and wrong["broadcasts"] == "" and wrong["pareto"] == "false"


def test_sweep_folder_from_the_cli(tmp_path):
    out = tmp_path / "sw"
    proc = _cli("sweep", THESIS, "--param", "trigger.sigma=0.3:0.9:3", "--param", "trigger.delta_bar=0.5,4",
                "--set", "duration=3.0", "--set", "tolerance=0.4", "--jobs", "2", "--out", out, "--format", "png,pdf")
    assert proc.returncode == 0, proc.stderr
    assert "sweep folder" in proc.stdout.strip().splitlines()[-1]
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    assert list(rows[0])[:2] == ["trigger.sigma", "trigger.delta_bar"]
    for col in ("broadcasts", "broadcast_ratio", "final_estimation_error", "max_estimation_error",
                "final_centroid_error", "final_formation_error", "integral_estimation_error", "converged"):
        assert col in rows[0]
    # a row equals `etswarm simulate` of that point, run separately
    r = rows[4]  # sigma 0.9, delta_bar 0.5
    sim = _cli("simulate", THESIS, "--set", "duration=3.0", "--set", "tolerance=0.4", "--set", f"trigger.sigma={r['trigger.sigma']}",
               "--set", f"trigger.delta_bar={r['trigger.delta_bar']}", "--out", tmp_path / "one", "--no-plots",
               "--quiet")
    assert sim.returncode == 0, sim.stderr
    s = runfolder.load(tmp_path / "one")[0]
    assert int(r["broadcasts"]) == s["broadcasts_total"]
    assert float(r["integral_estimation_error"]) == s["integral_estimation_error"]
    assert float(r["final_estimation_error"]) == max(s["final"]["estimation_error"])
    # best.toml: the fewest broadcasts among converged points within the default budget, and it runs
    converged = [x for x in rows if x["converged"] == "true"]
    assert converged
    limit = 1.5 * min(float(x["integral_estimation_error"]) for x in converged)
    fewest = min(int(x["broadcasts"]) for x in converged if float(x["integral_estimation_error"]) <= limit)
    best = scenario.load(out / "best.toml")
    assert int(batch.simulate(best).broadcasts.sum()) == fewest
    assert "default" in (out / "best.toml").read_text().splitlines()[0]
    front = [x for x in rows if x["pareto"] == "true"]
    assert front and all(x["converged"] == "true" for x in front)
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "pareto.png")
    assert img.shape[0] > 200 and img[..., :3].std() > 0.02
    assert (out / "pareto.pdf").read_bytes()[:5] == b"%PDF-"


def test_a_sweep_over_seeds(tmp_path):
    out = tmp_path / "sw"
    proc = _cli("sweep", THESIS, "--param", "trigger.sigma=0.5,0.9", "--seeds", "3", "--seed-start", "4",
                "--set", "duration=2.0", "--set", "noise.position_std=0.01", "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    with open(out / "sweep_seeds.csv") as fh:
        runs = list(csv.DictReader(fh))
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["seed"] for r in runs] == ["4", "5", "6"] * 2  # integers, not 4.0
    assert len(rows) == 2 and rows[0]["seeds"] == "3"
    for row in rows:
        mine = [r for r in runs if r["trigger.sigma"] == row["trigger.sigma"]]
        for fig in ("broadcasts", "final_estimation_error", "integral_estimation_error"):
            values = [float(r[fig]) for r in mine]
            assert float(row[fig]) == pytest.approx(sum(values) / 3, rel=1e-12)
        values = [float(r["final_estimation_error"]) for r in mine]
        assert len(set(values)) == 3  # the seeds differ (the noise is seeded)
        lo, hi = float(row["final_estimation_error_ci95_lo"]), float(row["final_estimation_error_ci95_hi"])
        assert lo < min(values) and max(values) < hi  # t(2) = 4.3: the 95 % interval of 3 holds all 3
        assert row["converged"] == ("true" if all(r["converged"] == "true" for r in mine) else "false")
    # one seed's row is that seed run alone
    one = _summary_of({"trigger.sigma": 0.9, "seed": 5}, "duration=2.0", "noise.position_std=0.01")
    assert int(runs[4]["broadcasts"]) == one["broadcasts_total"]


def test_a_swept_integer_key_is_written_as_an_integer():
    rows = sweep.run(sweep.build_points(THESIS, [sweep.parse_param("seed=0:2:3")],
                                        overrides=["duration=0.3", "noise.position_std=0.01"]), jobs=1)
    assert [r["seed"] for r in rows] == [0, 1, 2] and all(type(r["seed"]) is int for r in rows)
    assert len({r["final_estimation_error"] for r in rows}) == 3


def test_ray_backend_on_a_local_instance():
    import ray  # part of the dev extra, so this runs wherever the tests do
    params = [sweep.parse_param("trigger.sigma=0.2,0.6"), sweep.parse_param("trigger.delta_bar=1,3")]
    points = sweep.build_points(THESIS, params, overrides=["duration=0.5"])
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
        rows = sweep.run(points, backend="ray")
    finally:
        ray.shutdown()
    assert rows == sweep.run(points, jobs=1)
