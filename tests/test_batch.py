"""The batch engine: docs/how-it-is-computed.md step by step, against a hand-worked case and an independent implementation."""

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm import scenario
from etswarm.maths.analysis import design

import reference
from conftest import short_thesis


def _tiny(kind="always", period=2):
    """N = 2 on a ring, n = 1, dt = 0.1 s, 2 steps; constant desired centroid at 0."""
    return scenario.load(data={
        "dims": 1, "dt": 0.1, "duration": 0.2,
        "robots": {"initial_positions": [[0.0], [1.0]]},
        "graph": {"kind": "ring"},
        "tasks": {"centroid_path": {"start": [0.0], "goal": [0.0], "duration": 1.0},
                  "formation_shape": {"offsets": [[-0.5], [0.5]]}},
        "gains": {"observer": 1.0, "centroid": 1.0, "formation": 1.0},
        "trigger": {"kind": kind, "period": period},
    })


def test_two_steps_worked_by_hand_always():
    res = batch.simulate(_tiny("always"))
    # step 0: both broadcast zeros; û = f for both; agent 2 also sees its own error 1
    #   x̂1(1) = [-0.05, 0.05], x̂2(1) = [-0.05, 0.15], x(1) = [-0.05, 1.05]
    # step 1: held values are the step-1 broadcasts (delay 0: usable in the same step)
    #   u1 = -0.45, u2 = -0.05 + 0.4 = 0.35 -> x(2) = [-0.095, 1.085]
    #   x̂1(2) = [-0.095, 0.105], x̂2(2) = [-0.095, 0.265]
    np.testing.assert_allclose(res.x[:, :, 0], [[0.0, 1.0], [-0.05, 1.05], [-0.095, 1.085]], atol=1e-15)
    np.testing.assert_allclose(res.estimation_error[2], [0.98, 0.82], atol=1e-14)
    np.testing.assert_allclose(res.estimation_error[1], [1.0, np.hypot(0.0, 0.9)], atol=1e-14)
    assert res.fired.all() and res.broadcasts.tolist() == [3, 3]  # K + 1 broadcasts each
    np.testing.assert_allclose(res.last_update[:, 0], [0.0, 0.1, 0.2])
    np.testing.assert_allclose(res.centroid_error, [0.5, 0.5, 0.495], atol=1e-14)
    np.testing.assert_allclose(res.formation_error, [0.0, 0.1, 0.18], atol=1e-14)


def test_two_steps_worked_by_hand_without_a_broadcast_at_step_one():
    res = batch.simulate(_tiny("periodic", period=2))
    # step 1: nobody broadcasts, both still hold the step-0 zeros. The inputs
    # depend on the agents' own estimates only, so x(2) is as with `always`:
    np.testing.assert_allclose(res.x[2, :, 0], [-0.095, 1.085], atol=1e-15)
    # but the observers now pull towards the stale zeros:
    #   agent 1: rate = [0.05, -0.05] + û [-0.45, 0.45] -> x̂1(2) = [-0.09, 0.09]
    #   agent 2: rate = [0.05, -0.15 + 0.9] + û [-0.45, 0.35] -> x̂2(2) = [-0.09, 0.26]
    np.testing.assert_allclose(res.estimation_error[2], [np.hypot(-0.005, 0.995), np.hypot(-0.005, 0.825)], atol=1e-14)
    assert res.fired[:, 0].tolist() == [True, False, True]
    np.testing.assert_allclose(res.last_update[:, 1], [0.0, 0.0, 0.2])


@pytest.mark.parametrize("kind", ["always", "periodic", "estimation_error", "lyapunov"])
@pytest.mark.parametrize("tasks", ["both", "centroid", "formation"])
def test_batch_equals_an_independent_implementation(kind, tasks):
    scn = short_thesis(duration=1.0, trigger=kind, tasks=tasks)
    dsg = design(scn)
    res = batch.simulate(scn, dsg=dsg)
    ref = reference.run(scn, dsg.lambda_M, dsg.mu)
    np.testing.assert_array_equal(res.fired, ref["fired"])
    np.testing.assert_allclose(res.x, ref["x"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.estimation_error, ref["estimation_error"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.centroid_error, ref["centroid_error"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.formation_error, ref["formation_error"], atol=1e-9, rtol=0)
    if kind in ("estimation_error", "lyapunov"):
        assert 0 < res.broadcasts.sum() < res.fired.size  # the trigger really saves messages


def test_three_dimensions_and_a_general_graph_equal_the_reference():
    scn = short_thesis(duration=0.5, set={
        "dims": 3, "graph.kind": "edges", "graph.edges": "[[1, 2], [2, 3], [3, 1], [1, 3], [4, 1], [2, 4]]",
        "robots.initial_positions": "[[0, 0, 0], [0.5, 1.2, 0.3], [1, 0.5, -0.2], [0.6, 0.7, 0.1]]",
        "tasks.centroid_path.start": "[0, 0, 0]", "tasks.centroid_path.goal": "[10, 8, 2]",
        "tasks.formation_shape.offsets": "[[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 1]]",
    })
    dsg = design(scn)
    res = batch.simulate(scn, dsg=dsg)
    ref = reference.run(scn, dsg.lambda_M, dsg.mu)
    np.testing.assert_array_equal(res.fired, ref["fired"])
    np.testing.assert_allclose(res.x, ref["x"], atol=1e-9, rtol=0)


def test_always_converges_with_both_tasks():
    scn = scenario.load(short_thesis.__globals__["THESIS"], trigger="always")
    res = batch.simulate(scn)
    assert res.complete and res.steps_done == scn.steps + 1 == 12001
    assert res.estimation_error[-1].max() < 1e-3
    assert res.centroid_error[-1] < 1e-3
    assert res.formation_error[-1] < 1e-3
    assert res.broadcasts.tolist() == [12001] * 4


def test_stepping_in_chunks_gives_the_same_run():
    scn = short_thesis(duration=0.3)
    whole = batch.simulate(scn)
    eng = batch.BatchEngine(scn)
    while not eng.done:
        eng.advance(7)
    parts = eng.result()
    np.testing.assert_array_equal(whole.x, parts.x)
    np.testing.assert_array_equal(whole.fired, parts.fired)


def test_interrupted_run_is_marked_incomplete():
    scn = short_thesis(duration=0.3)
    eng = batch.BatchEngine(scn)

    def stop(done, total):
        raise KeyboardInterrupt

    res = eng.run(progress=stop)
    assert not res.complete
    assert 0 < res.steps_done < scn.steps + 1
    assert res.x.shape[0] == res.steps_done


@pytest.mark.parametrize("kind", ["estimation_error", "lyapunov"])
@pytest.mark.parametrize("chunk", [None, 97])
def test_aggregates_without_history_equal_the_recorded_run_bit_for_bit(kind, chunk):
    """Sweeps keep no history: their lean aggregation (squared maxima, one root per step) must give the
    recorder's numbers exactly, also when the run is stepped in pieces."""
    scn = short_thesis(duration=1.0, trigger=kind)
    full = batch.BatchEngine(scn, keep_history=True).run()
    eng = batch.BatchEngine(scn, keep_history=False)
    if chunk is None:
        lean = eng.run()
    else:
        while not eng.done:
            eng.advance(chunk)
        lean = eng.result()
    np.testing.assert_array_equal(lean.aggregates, full.aggregates)
    np.testing.assert_array_equal(lean.counts, full.counts)
    np.testing.assert_array_equal(lean.estimation_error[-1], full.estimation_error[-1])
    assert lean.centroid_error[-1] == full.centroid_error[-1]
    assert lean.formation_error[-1] == full.formation_error[-1]
    # and the aggregates are the recorded series' own maxima and sum
    n = scn.n_robots
    np.testing.assert_array_equal(lean.aggregates[:n], full.estimation_error.max(axis=0))
    assert lean.aggregates[n] == full.centroid_error.max() and lean.aggregates[n + 1] == full.formation_error.max()
