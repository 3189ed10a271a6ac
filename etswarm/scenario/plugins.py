"""Finding a plug-in trigger a scenario names (``trigger.kind = "module:function"``), with one-line errors that give the name.

The module is imported as Python imports it (a package on the path), or,
failing that, from a file ``module.py`` beside the scenario file (or in the
current folder), so a scenario and its trigger can sit in one folder. What the name points at is a
:class:`etswarm.maths.trigger.Plugin` (made with :func:`etswarm.trigger`), or a
plain function of the trigger signature (no parameters, no state). Checked
here, before any run: that it imports, that it is one of those, that its
function takes the eight arguments of the signature, and that the scenario's
table gives it only parameters it declares. Compiling it (and so its types)
is :mod:`etswarm.engine.triggers`'s.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
import sys
from functools import lru_cache
from pathlib import Path

from etswarm.errors import PluginError
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (imported when a plug-in is used: a built-in run's scenario loads without numba)
    from etswarm.maths import trigger as triggers

ARGUMENTS = ("k", "t", "xhat", "last", "x_own", "i", "params", "state")


def resolve(kind: str, base_dir: str | None = None) -> triggers.Plugin:
    """The plug-in named ``kind`` (``module:function``); ``base_dir``: the scenario's folder, where
    ``module.py`` may be. PluginError (one line, naming ``kind``) if it cannot be used."""
    return _resolve(kind, str(base_dir) if base_dir else "")


@lru_cache(maxsize=64)
def _resolve(kind: str, base_dir: str) -> triggers.Plugin:
    from etswarm.maths import trigger as triggers

    obj = find(kind, base_dir)
    plugin = obj if isinstance(obj, triggers.Plugin) else None
    fn = plugin.function if plugin is not None else obj
    check_arguments(kind, fn, ARGUMENTS, "(fire, level)")
    if plugin is None:
        plugin = triggers.Plugin(function=fn, params={}, state=0, name=kind.partition(":")[2])
    for name, default in plugin.params.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise PluginError(f"trigger {kind!r}: parameter name {name!r} is not a name")
        if name not in triggers.DESIGN_PARAMS and (default.__class__ not in (int, float)):
            raise PluginError(f"trigger {kind!r}: parameter {name!r} has default {default!r}; parameters are numbers")
    if not 0 <= plugin.state <= 1024:
        raise PluginError(f"trigger {kind!r}: a state of {plugin.state} values (0..1024)")
    return plugin


def robot_model(name: str, base_dir: str = ""):
    """The robot model ``name``: a built-in one (:data:`etswarm.maths.robots.BUILTIN`), or a plug-in
    ``module:name`` (a :class:`etswarm.maths.robots.Model` made with :func:`etswarm.robot`)."""
    from etswarm.maths import robots as models

    if name in models.BUILTIN:
        return models.BUILTIN[name]
    obj = find(name, base_dir, what="robot model")
    if not isinstance(obj, models.Model):
        raise PluginError(f"robot model {name!r}: {type(obj).__name__} is not a robot model (a step function "
                          "made one with @etswarm.robot(...))")
    check_arguments(name, obj.step, ("z", "u", "dt", "params", "y"), "saturated: bool", what="robot model")
    for pname, default in obj.params.items():
        if not isinstance(pname, str) or not pname.isidentifier() or default.__class__ not in (int, float):
            raise PluginError(f"robot model {name!r}: parameter {pname!r} = {default!r}; parameters are named "
                              "numbers")
    if obj.start is not None and not callable(obj.start):
        raise PluginError(f"robot model {name!r}: its start is not a function (y0, heading, params) -> z")
    return obj


def find(kind: str, base_dir: str = "", *, what: str = "trigger"):
    """What ``module:name`` points at (the module imported from the path, beside the scenario, or in the
    current folder); PluginError naming ``kind`` if it cannot be imported or has no such name."""
    module_name, _, attr = kind.partition(":")
    module = _import(kind, module_name, str(base_dir or ""), what)
    if not hasattr(module, attr):
        raise PluginError(f"{what} {kind!r}: module {module_name!r} has no {attr!r}")
    return getattr(module, attr)


def check_arguments(kind: str, fn, arguments: tuple, returns: str, *, what: str = "trigger") -> None:
    """``fn`` (a function or a numba dispatcher) takes exactly ``arguments``, by position."""
    py = getattr(fn, "py_func", fn)  # a numba dispatcher's Python function
    if not callable(py) or not inspect.isfunction(py):
        raise PluginError(f"{what} {kind!r}: {type(fn).__name__} is not a function (see docs/guide/plugins.md)")
    try:
        sig = inspect.signature(py)
    except (TypeError, ValueError):
        raise PluginError(f"{what} {kind!r}: its signature cannot be read") from None
    names = [p.name for p in sig.parameters.values()]
    if len(names) != len(arguments) or any(p.kind not in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                                           for p in sig.parameters.values()):
        raise PluginError(f"{what} {kind!r}: takes ({', '.join(names)}); a {what} takes "
                          f"({', '.join(arguments)}) and returns {returns}")


_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # numba's messages are coloured for a terminal
_RETURN_MISMATCH = re.compile(r"mismatch of return type: (.+?) vs ")


def compile_error(what: str, kind: str, exc: Exception, takes: str, returns: str) -> PluginError:
    """The one line for a plug-in that numba could not compile: a wrong return type said as such."""
    text = _ANSI.sub("", str(exc))
    wrong = _RETURN_MISMATCH.search(text)
    if wrong:
        return PluginError(f"{what} {kind!r} returns {wrong.group(1)}; a {what} returns {returns}")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), type(exc).__name__)
    return PluginError(f"{what} {kind!r} does not compile for {takes} -> {returns}: {first}")


def _import(kind: str, module_name: str, base_dir: str, what: str = "trigger"):
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name.split(".")[0] and exc.name != module_name:
            raise PluginError(f"{what} {kind!r}: importing {module_name!r} failed: {exc}") from None
        tried = [Path(d, *module_name.split(".")).with_suffix(".py") for d in dict.fromkeys([base_dir, "."]) if d]
        for beside in tried:
            if beside.is_file():
                return _from_file(kind, module_name, beside, what)
        raise PluginError(f"{what} {kind!r}: no module {module_name!r} on the path (nor a file "
                          f"{' or '.join(map(str, tried))})") from None
    except Exception as exc:  # the module's own code failed
        raise PluginError(f"{what} {kind!r}: importing {module_name!r} failed: "
                          f"{type(exc).__name__}: {exc}") from None


def _from_file(kind: str, module_name: str, path: Path, what: str = "trigger"):
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # (numba's cache and pickling find it by its name)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[module_name]
        raise PluginError(f"{what} {kind!r}: importing {path} failed: {type(exc).__name__}: {exc}") from None
    return module


def check_values(kind: str, plugin: triggers.Plugin, given: dict) -> None:
    """The scenario's table gives ``plugin`` only parameters it declares (and none the run fills)."""
    from etswarm.maths import trigger as triggers

    for name in given:
        if name in triggers.DESIGN_PARAMS:
            raise PluginError(f"trigger.{name}: the run fills it for {kind!r}; it is not a scenario key")
        if name not in plugin.params:
            known = [p for p in plugin.params if p not in triggers.DESIGN_PARAMS]
            raise PluginError(f"trigger.{name}: {kind!r} has no parameter {name!r}"
                              + (f" (its parameters: {', '.join(known)})" if known else " (it takes none)"))
