"""mkdocs hook: the reference pages' tables, generated from the code at build time (they cannot drift from it).

A page holds a marker ``<!-- generated: NAME -->``; :data:`GENERATORS` says what replaces it.
"""

from __future__ import annotations

import re
import tomllib
import typing
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _md(text: str) -> str:
    """A docstring's reStructuredText markup as Markdown (``code`` and :role:`target` as code)."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`").replace("|", "/")


def _first(doc: str | None) -> str:
    """A docstring's first paragraph, on one line."""
    para = (doc or "").strip().split("\n\n")[0]
    return _md(" ".join(line.strip() for line in para.splitlines()))


def _type_name(t) -> str:
    origin = typing.get_origin(t)
    if origin is typing.Annotated:
        return _type_name(typing.get_args(t)[0])
    if origin in (typing.Union, __import__("types").UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(t) if a is not type(None))
    if origin is typing.Literal:
        return " \\| ".join(f'`"{a}"`' if isinstance(a, str) else f"`{a}`" for a in typing.get_args(t))
    if origin is list:
        (arg,) = typing.get_args(t) or (None,)
        return f"list of {_type_name(arg)}" if arg is not None else "list"
    if isinstance(t, type):
        from pydantic import BaseModel

        if issubclass(t, BaseModel):
            return "table"
        return {"float": "number", "int": "integer", "bool": "true/false", "str": "string"}.get(t.__name__, t.__name__)
    return str(t)


def _default(field) -> str:
    from pydantic import BaseModel

    if field.is_required():
        return "**required**"
    d = field.default
    if d is None:
        return "—"
    if isinstance(d, BaseModel) or d == []:
        return "(see below)" if isinstance(d, BaseModel) else "`[]`"
    return f'`"{d}"`' if isinstance(d, str) else f"`{str(d).lower() if isinstance(d, bool) else d}`"


def _models_in(t):
    from pydantic import BaseModel

    out, todo = [], [t]
    while todo:
        a = todo.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            out.append(a)
        else:
            todo.extend(typing.get_args(a))
    return out


def scenario_keys() -> str:
    """Every key of a scenario file, table by table, with its type, default and meaning."""
    from etswarm.scenario.model import ScenarioModel

    sections, seen = [], set()

    def table(model, prefix, title):
        rows = [f"### {title}\n", _first(model.__doc__) + "\n",
                "| key | type | default | meaning [unit] |", "|---|---|---|---|"]
        nested = []
        for name, field in model.model_fields.items():
            key = field.alias or name
            rows.append(f"| `{key}` | {_type_name(field.annotation)} | {_default(field)} | {_md(field.description or '')} |")
            for sub in _models_in(field.annotation):
                if sub not in seen:
                    seen.add(sub)
                    many = typing.get_origin(field.annotation) is list
                    path = f"{prefix}{key}" if prefix or key else key
                    nested.append((sub, path + ".", f"[[{path}]]" if many else f"[{path}]"))
        sections.append("\n".join(rows) + "\n")
        for sub, p, t in nested:
            table(sub, p, t)

    seen.add(ScenarioModel)
    table(ScenarioModel, "", "the top level")
    return "\n".join(sections)


def run_folder() -> str:
    from etswarm.outputs import results, runfolder

    files = ["| file | contents |", "|---|---|"] + [f"| `{n}` | {d} |" for n, d in runfolder.FILES.items()]
    arrays = ["| array | shape and unit |", "|---|---|"] + [f"| `{n}` | {d} |" for n, d in results.ARRAYS.items()]
    return "\n".join(files) + "\n\n### The arrays of `timeseries.npz`\n\n" + "\n".join(arrays) + "\n"


def rejections() -> str:
    from etswarm.wire import schema

    rows = ["| reason | what was wrong with the message |", "|---|---|"]
    rows += [f"| `{r}` | {schema.REASON_WORDS[r]} |" for r in schema.REASONS]
    return "\n".join(rows) + "\n"


def cli() -> str:
    from etswarm.app import cli as command_line

    parser = command_line.build_parser()
    out = []
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        out.append(f"### `etswarm {name}`\n\n```text\n{p.format_help().strip()}\n```\n")
    return "\n".join(out)


def layers() -> str:
    import importlib
    import pkgutil

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layered = next(c for c in contracts if c["type"] == "layers")["layers"]
    rows = ["| layer (top to bottom) | module | its one job |", "|---|---|---|"]
    for pkg_name in layered:
        pkg = importlib.import_module(pkg_name)
        rows.append(f"| **`{pkg_name}`** | | {_first(pkg.__doc__)} |")
        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
            mod = importlib.import_module(f"{pkg_name}.{info.name}")
            rows.append(f"| | `{info.name}` | {_first(mod.__doc__)} |")
    others = [c for c in contracts if c["type"] != "layers"]
    rules = "\n".join(f"- **{c['name']}**" for c in others)
    return "\n".join(rows) + "\n\nAnd these contracts besides the layers:\n\n" + rules + "\n"


GENERATORS = {"scenario-keys": scenario_keys, "run-folder": run_folder, "rejections": rejections, "cli": cli,
              "layers": layers}


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 (mkdocs' hook signature)
    def fill(m):
        return GENERATORS[m.group(1)]()

    return re.sub(r"<!-- generated: ([a-z-]+) -->", fill, markdown)
