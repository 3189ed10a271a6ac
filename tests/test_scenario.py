import numpy as np
import pytest

from etswarm import scenario
from etswarm.errors import ScenarioError

from conftest import ROOT, THESIS


def test_the_thesis_scenario():
    scn = scenario.load(THESIS)
    assert (scn.n_robots, scn.dims, scn.steps, scn.dt) == (4, 2, 12000, 0.001)
    assert (scn.ko, scn.k1, scn.k2, scn.s1, scn.s2) == (3.0, 1.0, 1.0, 1, 1)
    np.testing.assert_array_equal(scn.adjacency, [[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
    assert scn.xhat0.shape == (4, 4, 2) and not scn.xhat0.any()
    np.testing.assert_allclose(np.linalg.norm(scn.offsets[2] - scn.offsets[0]), 1.5 * np.sqrt(2))


@pytest.mark.parametrize("text,value", [("0.2", 0.2), ("true", True), ("[[1, 2]]", [[1, 2]]), ("adjacency", "adjacency"),
                                        ('"quoted"', "quoted"),
                                        ('[{kind = "cut", from = 1, to = 2, start = 3.0, end = 5.0}]',
                                         [{"kind": "cut", "from": 1, "to": 2, "start": 3.0, "end": 5.0}])])
def test_set_values_are_read_as_toml(text, value):
    assert scenario.parse_value(text) == value


def test_overrides_and_shortcuts():
    scn = scenario.load(THESIS, overrides=["trigger.sigma=0.2", "gains.observer=5", "graph.kind=complete"],
                        trigger="lyapunov", tasks="formation")
    assert scn.trigger.sigma == 0.2 and scn.ko == 5 and scn.trigger.kind == "lyapunov"
    assert (scn.s1, scn.s2) == (0, 1) and scn.adjacency.sum() == 12


def test_adjacency_and_edges_give_the_ring():
    ring = scenario.load(THESIS).adjacency
    adj = scenario.load(THESIS, overrides=["graph.kind=adjacency",
                                           "graph.adjacency=[[0,0,0,1],[1,0,0,0],[0,1,0,0],[0,0,1,0]]"]).adjacency
    edges = scenario.load(THESIS, overrides=["graph.kind=edges", "graph.edges=[[4,1],[1,2],[2,3],[3,4]]"]).adjacency
    np.testing.assert_array_equal(adj, ring)
    np.testing.assert_array_equal(edges, ring)


def test_errors_name_the_key():
    with pytest.raises(ScenarioError, match=r"unknown key 'gains\.obsever'"):
        scenario.load(THESIS, overrides=["gains.obsever=1"])
    with pytest.raises(ScenarioError, match=r"trigger\.period"):
        scenario.load(THESIS, overrides=["trigger.period=0"])
    with pytest.raises(ScenarioError, match="edges"):
        scenario.load(THESIS, overrides=["graph.kind=edges", "graph.edges=[[1, 5]]"])
    with pytest.raises(ScenarioError, match="shorter than one step"):
        scenario.load(THESIS, overrides=["duration=0.0001"])


@pytest.mark.parametrize("sets, words", [
    (['duration="3"'], "duration: expected a number, got '3' (a number in quotes is a string"),
    (['tasks.centroid="yes"'], "tasks.centroid: expected true or false, got 'yes'"),
    (["trigger.period=5.5"], "trigger.period: expected an integer, got 5.5"),
    (["trigger.sigmaa=0.2"], "unknown key 'trigger.sigmaa' (did you mean 'trigger.sigma'?)"),
    (["graph.knd=ring"], "unknown key 'graph.knd' (did you mean 'graph.kind'?)"),
    (["robots.initial_positions=[[0,0],[1,1],[2,0]]"],
     "robots.initial_positions gives 3 robots, but tasks.formation_shape.offsets gives 4 vertices"),
])
def test_a_config_error_names_the_right_key_in_words(sets, words):
    with pytest.raises(ScenarioError) as err:
        scenario.load(THESIS, overrides=sets)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_misspelt_section_is_named_with_the_right_one(tmp_path):
    text = (ROOT / "config" / "thesis.toml").read_text().replace("[gains]", "[gain]")
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ScenarioError, match=r"unknown key 'gain' \(did you mean 'gains'\?\)"):
        scenario.load(tmp_path / "s.toml")


def test_a_missing_include_names_the_file_that_includes_it(tmp_path):
    (tmp_path / "a.toml").write_text('include = "gone.toml"\n')
    with pytest.raises(ScenarioError, match=r"a\.toml: include = 'gone\.toml': file not found"):
        scenario.load(tmp_path / "a.toml")


def test_a_bundled_scenario_is_found_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert scenario.load("thesis").n_robots == 4 and scenario.load("faults-cut.toml").network.active
    with pytest.raises(ScenarioError, match="did you mean thesis"):
        scenario.load("thesys")
