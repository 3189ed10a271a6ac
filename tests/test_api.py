"""The Python API (etswarm/__init__.py): what it takes, what it gives back, and that the command line gives the
same numbers."""

import json
import subprocess
import sys

import numpy as np
import pytest

import etswarm
from conftest import ROOT, THESIS


def test_importing_etswarm_is_quick_and_loads_no_engine():
    code = "import sys, etswarm; print(sorted(m for m in ('numba', 'zenoh', 'matplotlib', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert set(etswarm.__all__) >= {"load", "simulate", "open_run", "analyze", "sweep", "ensemble", "launch"}


def test_load_takes_a_file_a_bundled_name_a_dict_and_keywords():
    from_file = etswarm.load(THESIS)
    by_name = etswarm.load("thesis")
    assert np.array_equal(from_file.x0, by_name.x0) and by_name.steps == 12000
    changed = etswarm.load("thesis", duration=2.0, trigger="lyapunov", tasks="centroid", gains={"observer": 5.0},
                           trigger__omega0=2e-4, **{"trigger.mu": 0.01})
    assert changed.steps == 2000 and changed.trigger.kind == "lyapunov" and (changed.s1, changed.s2) == (1, 0)
    assert changed.ko == 5.0 and changed.k1 == by_name.k1  # a table is merged, not replaced
    assert changed.trigger.omega0 == 2e-4 and changed.trigger.mu == 0.01
    data = {**etswarm.load("thesis").to_dict(), "duration": 1.0}
    assert etswarm.load(data).steps == 1000
    assert etswarm.load(changed, duration=1.0).trigger.kind == "lyapunov"  # a scenario, changed again


@pytest.mark.parametrize("bad, words", [("thesys", "did you mean thesis"), ("no/such.toml", "not found"),
                                        ({"duration": "3"}, "duration")])
def test_load_says_what_is_wrong_in_one_line(bad, words):
    with pytest.raises(etswarm.ScenarioError, match=words) as err:
        etswarm.load(bad) if not isinstance(bad, dict) else etswarm.load("thesis", **bad)
    assert "\n" not in str(err.value)


def test_simulate_gives_named_arrays_a_summary_a_folder_and_figures(tmp_path):
    run = etswarm.simulate("thesis", duration=1.0)
    n, k1 = 4, 1001
    assert run.t.shape == (k1,) and run.x.shape == (k1, n, 2) and run.estimation_error.shape == (k1, n)
    assert run.fired.dtype == bool and run.summary["broadcasts_total"] == int(run.fired.sum()) == run.broadcasts
    assert run.complete and "thesis" in repr(run)
    with pytest.raises(AttributeError, match="its arrays"):
        run.no_such_array
    fig = run.figure("paths")
    assert type(fig).__name__ == "Figure" and fig.axes
    with pytest.raises(KeyError, match="paths"):
        run.figure("nope")
    folder = run.save(tmp_path / "run")
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["broadcasts_total"] == run.broadcasts and (folder / "plots" / "paths.png").exists()
    back = etswarm.open_run(folder)
    assert np.array_equal(back.x, run.x) and back.scenario.steps == 1000 and back.path == folder
    with pytest.raises(etswarm.EtswarmError, match="earlier result"):
        run.save(folder)  # runs never mix


def test_the_command_line_gives_the_apis_numbers(tmp_path):
    etswarm_cli = [sys.executable, "-m", "etswarm"]
    proc = subprocess.run(etswarm_cli + ["simulate", "thesis", "--set", "duration=1.0", "--out", str(tmp_path / "cli"),
                                         "--no-plots", "--no-rerun", "--quiet"], capture_output=True, text=True,
                          cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cli = etswarm.open_run(tmp_path / "cli")
    api = etswarm.simulate("thesis", duration=1.0)
    assert np.array_equal(cli.x, api.x) and np.array_equal(cli.fired, api.fired)
    assert cli.summary["integral_estimation_error"] == api.summary["integral_estimation_error"]


def test_sweep_and_ensemble_return_tables(tmp_path):
    scn = etswarm.load("thesis", duration=0.5)
    table = etswarm.sweep(scn, {"trigger.sigma": [0.2, 0.8]}, out=tmp_path / "sweep")
    assert len(table) == 2 and table.columns[0] == "trigger.sigma"
    assert table["trigger.sigma"].tolist() == [0.2, 0.8] and table["broadcasts"][0] > table["broadcasts"][1]
    assert (tmp_path / "sweep" / "sweep.csv").exists() and (tmp_path / "sweep" / "pareto.png").exists()
    table.to_csv(tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text().splitlines()[0].startswith("trigger.sigma,")
    seeds = etswarm.ensemble(etswarm.load("thesis", duration=0.3, network__loss=0.3), 3)
    assert [r["seed"] for r in seeds] == [0, 1, 2]
    assert seeds.summary["figures"]["broadcasts"]["n"] == 3 and not seeds.summary["same_everywhere"]


def test_analyze_gives_lambda_m():
    assert etswarm.analyze("thesis")["lambda_M"] == pytest.approx(-0.8176, abs=1e-3)


def test_examples_lists_and_copies_the_bundled_scenarios(tmp_path):
    names = etswarm.examples()
    assert "thesis" in names and "faults-cut" in names
    written = etswarm.examples(tmp_path, ["faults-cut"])
    assert sorted(p.name for p in written) == ["faults-cut.toml", "thesis.toml"]  # with the file it includes
    assert etswarm.load(tmp_path / "faults-cut.toml").network.active
    with pytest.raises(etswarm.EtswarmError, match="exists"):
        etswarm.examples(tmp_path, ["thesis"])  # never overwritten
    proc = subprocess.run([sys.executable, "-m", "etswarm", "examples"], capture_output=True, text=True, check=True)
    assert proc.stdout.splitlines()[0].split()[0] in names and len(proc.stdout.splitlines()) == len(names)
    assert (ROOT / "config" / "thesis.toml").resolve() == (ROOT / "etswarm" / "config" / "thesis.toml").resolve()
