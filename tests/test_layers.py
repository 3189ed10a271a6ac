"""The layers hold: import-linter's contracts (pyproject.toml) pass, a planted violation breaks them, and no
module uses another module's underscored names."""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGES = ("etswarm", "agent", "sim_server", "viz")
LINT = shutil.which("lint-imports")


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(cwd)}  # the tree under test first, before the installed one
    return subprocess.run([LINT, "--no-cache"], cwd=cwd, capture_output=True, text=True, timeout=300, env=env)


def test_the_import_contracts_hold():
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def _copy(tmp_path: Path) -> Path:
    tree = tmp_path / "tree"
    tree.mkdir()
    shutil.copy(ROOT / "pyproject.toml", tree)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tree


@pytest.mark.parametrize("module,line,contract", [
    ("etswarm/maths/observer.py", "import zenoh", "import no I/O"),  # a math module speaks Zenoh
    ("etswarm/engine/batch.py", "from etswarm.outputs import runfolder", "import no I/O"),  # an engine writes files
    ("etswarm/scenario/__init__.py", "from viz import rerun_log", "never imports processes or viewer"),
    ("agent/robot.py", "from etswarm.app import cli", "never import the command line"),
    ("sim_server/steps.py", "from agent import robot", "never import each other"),
    ("etswarm/maths/controller.py", "from etswarm.engine import batch", "library's layers"),  # a layer reaching up
    ("etswarm/network/links.py", "from etswarm import scenario", "library's layers"),  # the link model reads configs
    ("etswarm/outputs/plots.py", "from etswarm.app import cli", "library's layers"),  # a figure runs a command
])
def test_a_planted_violation_breaks_its_contract(tmp_path, module, line, contract):
    tree = _copy(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n\ndef _planted():\n    {line}\n")  # inside a function: still seen
    out = _lint(tree)
    assert out.returncode != 0, out.stdout
    broken = [ln for ln in out.stdout.splitlines() if ln.endswith("BROKEN")]
    assert any(contract in ln for ln in broken), out.stdout


def private_uses(path: Path, source: str | None = None) -> list[str]:
    """``from m import _x`` and ``m._x`` where m is another project module: what this module may not use."""
    tree = ast.parse(source if source is not None else path.read_text())
    parts = path.with_suffix("").parts
    top = max(i for i, p in enumerate(parts) if p in PACKAGES)  # (innermost: the checkout may be named etswarm)
    own = ".".join(parts[top:-1] if path.name == "__init__.py" else parts[top:])
    project_alias = {}  # local name -> project module it names
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
            for a in node.names:
                target = f"{node.module}.{a.name}"
                if a.name.startswith("_") and not a.name.startswith("__") and node.module != own:
                    found.append(f"from {node.module} import {a.name}")
                project_alias[a.asname or a.name] = target
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    project_alias[a.asname or a.name.split(".")[0]] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in project_alias
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            found.append(f"{node.value.id}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    bad = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            uses = private_uses(path)
            if uses:
                bad[str(path.relative_to(ROOT))] = uses
    assert bad == {}


def test_the_private_name_check_sees_both_forms(tmp_path):
    src = "from etswarm.engine.batch import _step_range\nfrom etswarm import sweep\nsweep._structure(1)\nx._ok = 1\n"
    assert private_uses(tmp_path / "etswarm" / "cli.py", src) == ["from etswarm.engine.batch import _step_range",
                                                                  "sweep._structure"]


def test_importing_the_library_loads_no_transport_or_viewer():
    """At run time too (STYLE.md): the engines and the command line load neither Zenoh, msgpack nor rerun."""
    code = ("import sys\n"
            "import etswarm.scenario, etswarm.maths.analysis, etswarm.engine.batch, etswarm.outputs.runfolder, etswarm.app.cli, etswarm.engine.sweep\n"
            "print(','.join(sorted(m for m in ('zenoh', 'msgpack', 'rerun') if m in sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""


def test_every_error_the_package_defines_is_an_etswarm_error_of_one_tree():
    """One exception tree (etswarm/errors.py): every exception class of the project derives from EtswarmError
    and is defined there."""
    import importlib
    import inspect
    import pkgutil

    import etswarm
    from etswarm.errors import EtswarmError

    found = {}
    for info in pkgutil.walk_packages(etswarm.__path__, "etswarm."):
        if info.name.endswith("__main__"):
            continue
        mod = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__.split(".")[0] in PACKAGES:
                found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    for pkg in ("agent", "sim_server", "viz"):
        for path in (ROOT / pkg).glob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and any(getattr(b, "id", getattr(b, "attr", "")).endswith(
                        ("Error", "Exception", "Aborted")) for b in node.bases):
                    found[f"{pkg}.{path.stem}.{node.name}"] = None
    assert found and all(cls is not None and issubclass(cls, EtswarmError) and cls.__module__ == "etswarm.errors"
                         for cls in found.values()), sorted(found)
