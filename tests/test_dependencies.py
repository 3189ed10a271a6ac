"""Every package the tests, benchmarks, examples and docs import is declared in pyproject.toml: a fresh
install (``pip install -e '.[dev]'``, what .ci/run does in a new environment) has it."""

import ast
import importlib.metadata as md
import re
import sys
import tomllib

from conftest import ROOT

FOLDERS = ("tests", "bench", "examples", "docs")
OWN = {"etswarm", "agent", "sim_server", "viz", "conftest"}


def _declared() -> set:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"]) + [r for group in project["optional-dependencies"].values() for r in group]
    return {re.split(r"[\[<>=!~ ;]", r, maxsplit=1)[0].strip().lower().replace("_", "-") for r in reqs}


def _imports(path):
    local = {q.stem for q in path.parent.glob("*.py")}
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else [])
        for n in names:
            top = n.split(".")[0]
            if top not in OWN and top not in local and top not in sys.stdlib_module_names:
                yield top


def test_every_import_of_tests_bench_examples_and_docs_is_declared():
    declared, dists = _declared(), md.packages_distributions()
    missing = set()
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            for top in _imports(path):
                names = {d.lower().replace("_", "-") for d in dists.get(top, [top])}
                if not names & declared:
                    missing.add(f"{top} ({path.relative_to(ROOT)})")
    assert not missing, f"imported but not declared in pyproject.toml: {sorted(missing)}"


def test_the_check_sees_an_undeclared_import(tmp_path):
    (tmp_path / "x.py").write_text("import numpy\nimport surely_not_a_package\nfrom etswarm import load\n")
    assert set(_imports(tmp_path / "x.py")) == {"numpy", "surely_not_a_package"}
