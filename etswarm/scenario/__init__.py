"""Scenario files: TOML -> validated, frozen :class:`Scenario` (docs/getting-started.md, §9).

One loader, one place for defaults. Robots are numbered 1..N in files; the
arrays of a :class:`Scenario` are 0-based.
"""

from __future__ import annotations

import functools

import logging
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from etswarm.scenario import bundled, faultspec, plugins
from etswarm.scenario.model import NAME, PLUGIN_KIND, TRIGGER_KINDS  # noqa: F401
from etswarm.maths import graph as graphs
from etswarm import resources
from etswarm.errors import ScenarioError
from etswarm.resources import ResourceError
from etswarm.maths.trajectory import PATHS

logger = logging.getLogger(__name__)

MAX_COORD_M = 1e9  # positions, offsets and path ends beyond this [m] are a mistake, not a scenario
DIVERGENCE_FACTOR = 1e3  # a run whose robots go this many times beyond the scenario's scale has diverged
TASK_CHOICES = {"both": (1, 1), "centroid": (1, 0), "formation": (0, 1)}
MODEL_FAULTS = ("cut", "partition", "crash")  # the link model's (etswarm.network)
HOST_FAULTS = ("host_down", "host_partition")  # the kernel's, between real hosts (etswarm.app.hosts)


from etswarm.scenario.model import (  # noqa: F401 (the models are this package's too)
    BurstModel, DeploymentLinks, DeploymentModel, DetectionModel, DynamicModel, FaultModel, FormationModel,
    GainsModel, GraphModel, LinkOverride, LinkParams, NetworkModel, NoiseModel, PathModel, RandomModel, RobotsModel,
    ScenarioModel, TasksModel, ThresholdModel, TriggerModel,
)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario: plain numbers and 0-based arrays.

    Attributes carry units: positions [m], times [s].
    """

    model: ScenarioModel
    name: str
    dims: int
    dt: float
    duration: float
    steps: int  # K; samples are k = 0..K
    seed: int
    tolerance: float
    x0: np.ndarray  # (N, n) [m]
    xhat0: np.ndarray  # (N, N, n) [m], agent i's initial estimate of every robot
    adjacency: np.ndarray  # (N, N), a_ij = 1: j sends to i
    s1: int
    s2: int
    offsets: np.ndarray  # (N, n) [m], formation vertices relative to the centroid
    path_kind: str
    path_start: np.ndarray
    path_goal: np.ndarray
    path_duration: float
    ko: float
    k1: float
    k2: float
    trigger: TriggerModel
    network: object = None  # etswarm.network.schedule.Network: the link model and the fault schedule
    actuator: object = None  # etswarm.scenario.faultspec.Faults: the actuator faults (none: an empty table)
    detection: object = None  # etswarm.scenario.faultspec.Detection, or None: no fault detection
    position_std: float = 0.0  # measurement noise on each robot's own position [m]
    input_std: float = 0.0  # actuator noise [m/s]
    source: str = ""
    trigger_dir: str = ""  # where a plug-in trigger's module.py may be (etswarm.scenario.plugins)
    extra: dict = field(default_factory=dict)

    @property
    def n_robots(self) -> int:
        return self.x0.shape[0]

    @property
    def divergence_bound_m(self) -> float:
        """Positions beyond this [m] mean the run diverged: :data:`DIVERGENCE_FACTOR` times the scenario's own
        scale (its positions, offsets and path ends, at least 1 m)."""
        scale = max(1.0, float(np.abs(self.x0).max()), float(np.abs(self.offsets).max()),
                    float(np.abs(self.path_start).max()), float(np.abs(self.path_goal).max()))
        return DIVERGENCE_FACTOR * scale

    @property
    def tasks_name(self) -> str:
        return {(1, 1): "both", (1, 0): "centroid", (0, 1): "formation", (0, 0): "none"}[(self.s1, self.s2)]

    def times(self) -> np.ndarray:
        """Sample times ``t_k = k dt``, k = 0..K [s]."""
        return np.arange(self.steps + 1) * self.dt

    def desired_centroid(self, t_s: np.ndarray):
        """``(σ1d, σ1d')`` at times ``t_s``: arrays ``(len(t), n)``."""
        return PATHS[self.path_kind](t_s, self.path_start, self.path_goal, self.path_duration)

    def to_dict(self) -> dict:
        """The resolved config as plain TOML-able data."""
        return self.model.model_dump(mode="json", exclude_none=True, by_alias=True)


# ----------------------------------------------------------------------------- loading


def parse_value(text: str) -> Any:
    """A ``--set`` value read as TOML (``0.2``, ``true``, ``[[1, 2]]``); else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(data: dict, assignment: str) -> None:
    """Apply one ``KEY=VALUE`` (dotted key, VALUE read as TOML) to the raw config dict in place."""
    if "=" not in assignment:
        raise ScenarioError(f"--set expects KEY=VALUE, got {assignment!r}")
    key, value = assignment.split("=", 1)
    _put(data, key.strip(), parse_value(value.strip()), what="--set")


def set_value(data: dict, key: str, value) -> None:
    """Set the dotted ``key`` of the raw config dict to the Python ``value``, in place; a dict value is merged
    into the table there (``set_value(raw, "gains", {"observer": 5})`` keeps the other gains)."""
    if isinstance(value, dict):
        for k, v in value.items():
            set_value(data, f"{key}.{k}", v)
        return
    if isinstance(value, tuple):
        value = list(value)
    if hasattr(value, "tolist"):  # a numpy array or scalar
        value = value.tolist()
    _put(data, key, value, what="setting")


def _put(data: dict, key: str, value, *, what: str) -> None:
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ScenarioError(f"{what}: bad key {key!r}")
    node = data
    for p in parts[:-1]:
        child = node.get(p)
        if child is None:
            child = node[p] = {}
        elif not isinstance(child, dict):
            raise ScenarioError(f"{what} {key}: {p!r} is not a table")
        node = child
    if len(parts) > 1 and parts[-1] in _WHOLE_TABLES.get(parts[-2], ()) and node.get(parts[-1]) != value:
        node.clear()  # (--set tasks.formation_shape.shape=circle on a file with offsets: the shape alone)
    node[parts[-1]] = value


def raw_of(source) -> tuple[dict, str]:
    """``(raw config dict, its name)`` of a scenario source: a file or bundled name, a dict, or a
    :class:`Scenario` (its resolved config)."""
    if isinstance(source, Scenario):
        return source.to_dict(), source.source
    if isinstance(source, dict):
        return copy_tree(source), "<data>"
    return read_toml(source), str(source)


def copy_tree(v):
    """A deep copy of parsed TOML (dicts, lists, scalars): faster than ``copy.deepcopy``, which a sweep's
    thousands of points would feel."""
    if isinstance(v, dict):
        return {k: copy_tree(x) for k, x in v.items()}
    if isinstance(v, list):
        return [copy_tree(x) for x in v]
    return v  # str, int, float, bool, datetime: immutable


#: Tables whose alternatives exclude each other: an including file's table that names one replaces the included
#: table instead of merging into it (a ``shape`` where thesis.toml gives ``offsets``; a graph of another kind).
_WHOLE_TABLES = {"formation_shape": ("shape", "offsets"), "graph": ("kind",)}


def _merge(base: dict, over: dict) -> dict:
    out = copy_tree(base)
    for k, v in over.items():
        names = _WHOLE_TABLES.get(k, ())
        if (isinstance(v, dict) and isinstance(out.get(k), dict)
                and any(n in v and v[n] != out[k].get(n) for n in names)):
            out[k] = copy_tree(v)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy_tree(v)
    return out


def read_toml(path: str | Path, _seen: tuple = ()) -> dict:
    """Read a scenario TOML (a file, or a bundled scenario's name: :mod:`etswarm.scenario.bundled`), resolving
    ``include = "other.toml"`` (relative to the file; a bundled scenario's name where there is no such file:
    ``include = "thesis"``)."""
    path = Path(path)
    if not path.is_file():
        if _seen:  # an include: a bundled name, else say which file wants it
            try:
                path = bundled.path(path.name)
            except ScenarioError:
                raise ScenarioError(f"{_seen[-1]}: include = {path.name!r}: file not found ({path}), and no "
                                    "bundled scenario of that name") from None
        else:
            path = bundled.resolve(path)  # (a bundled scenario's name, else one line)
    if path.resolve() in _seen:
        raise ScenarioError(f"{path}: include cycle")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    inc = data.pop("include", None)
    if inc is not None:
        if not isinstance(inc, str):
            raise ScenarioError(f"{path}: include must be a file name")
        base = read_toml(path.parent / inc, _seen + (path.resolve(),))
        data = _merge(base, data)
    return data


_EXPECTED = {"float_type": "a number", "float_parsing": "a number", "int_type": "an integer",
             "int_parsing": "an integer", "int_from_float": "an integer", "bool_type": "true or false",
             "bool_parsing": "true or false", "string_type": "a string", "list_type": "a list", "dict_type": "a table",
             "model_type": "a table", "model_attributes_type": "a table"}


def _location(err) -> list:
    """The user's key path of a pydantic error: its names and list indices, without pydantic's own tags."""
    return [p for p in err["loc"] if not (isinstance(p, str) and (
        p.startswith(("literal[", "function-")) or "[" in p or re.fullmatch(r"[A-Z]\w*Model", p)))]


def _model_at(path: list):
    """The pydantic model whose keys a table at ``path`` (names and indices) may hold, or None."""
    import typing

    model = ScenarioModel
    for part in path:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part) if model is not None else None
        if field is None:
            return None
        todo, found = [field.annotation], None
        while todo and found is None:
            t = todo.pop()
            if isinstance(t, type) and issubclass(t, BaseModel):
                found = t
            else:
                todo.extend(a for a in typing.get_args(t) if a is not type(None))
        model = found
    return model


def _numeric(v) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return isinstance(v, str)


def _format_validation(exc: ValidationError) -> str:
    """One line for a scenario's validation errors: an unknown key first (with the closest known one: a
    misspelt key also makes its right name missing), then the first other error, in words."""
    import difflib

    errors = exc.errors()
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    err = extra[0] if extra else errors[0]
    path = _location(err)
    loc = ".".join(str(p) for p in path)
    if err["type"] == "extra_forbidden":
        model = _model_at(path[:-1])
        known = [f.alias or name for name, f in model.model_fields.items()] if model is not None else []
        close = difflib.get_close_matches(str(path[-1]), known, n=1, cutoff=0.6)
        hint = f" (did you mean {'.'.join([*map(str, path[:-1]), close[0]])!r}?)" if close else (
            f" (the keys here: {', '.join(known)})" if known else "")
        return f"unknown key {loc!r}{hint}"
    if err["type"] == "missing":
        return f"missing key {loc!r}"
    got = err.get("input")
    if err["type"] in _EXPECTED and not isinstance(got, dict | list):
        quoted = " (a number in quotes is a string: write it without them)" if _numeric(got) and \
            _EXPECTED[err["type"]] in ("a number", "an integer") else ""
        return f"{loc}: expected {_EXPECTED[err['type']]}, got {got!r}{quoted}"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] not in ("value_error",) and not isinstance(got, dict | list):
        msg = f"{msg} (got {got!r})"
    return f"{loc}: {msg}"


def load(path: str | Path | None = None, *, data: dict | None = None, source: str | None = None, overrides=(),
         values: dict | None = None, trigger: str | None = None, tasks: str | None = None,
         check_graph: bool = True, base_dir: str | Path | None = None) -> Scenario:
    """Load and validate a scenario.

    Parameters
    ----------
    path : scenario TOML file, or a bundled scenario's name (:mod:`etswarm.scenario.bundled`); or ``data``, an
        already-read dict (``source`` names it in messages).
    overrides : ``KEY=VALUE`` strings (the command line's ``--set``, VALUE read as TOML), applied in order.
    values : ``{dotted key: value}`` Python values, applied after them (:func:`set_value`).
    trigger : shortcut for ``trigger.kind``.
    tasks : ``both | centroid | formation``, shortcut for ``tasks.centroid/formation``.
    check_graph : reject graphs that are not strongly connected (``analyze`` reports instead).
    base_dir : where a plug-in trigger's ``module.py`` may be (default: the scenario file's folder, else the
        current one).

    Raises
    ------
    ScenarioError with a one-line message naming the offending key.
    """
    source = source or (str(path) if path is not None else "<data>")
    raw = read_toml(path) if path is not None else copy_tree(data or {})
    for o in overrides:
        apply_override(raw, o)
    for key, value in (values or {}).items():
        set_value(raw, key, value)
    if base_dir is None:
        base_dir = _folder_of(path) if path is not None else Path.cwd()
    if trigger is not None:
        if trigger not in TRIGGER_KINDS and not PLUGIN_KIND.fullmatch(trigger):
            raise ScenarioError(f"--trigger must be one of {', '.join(TRIGGER_KINDS)} or a plug-in "
                                f"'module:function', got {trigger!r}")
        t = raw.setdefault("trigger", {})
        if not isinstance(t, dict):
            raise ScenarioError(f"trigger must be a table, got {t!r} (from --set trigger=...?)")
        t["kind"] = trigger
    if tasks is not None:
        if tasks not in TASK_CHOICES:
            raise ScenarioError(f"--tasks must be one of {', '.join(TASK_CHOICES)}, got {tasks!r}")
        c, f = TASK_CHOICES[tasks]
        t = raw.setdefault("tasks", {})
        if not isinstance(t, dict):
            raise ScenarioError(f"tasks must be a table, got {t!r} (from --set tasks=...?)")
        t["centroid"], t["formation"] = bool(c), bool(f)
    try:
        model = ScenarioModel.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{source}: {_format_validation(exc)}") from None
    return _resolve(model, source, check_graph, str(base_dir))


def _check_robots(r, n_robots: int, dims: int, base_dir) -> None:
    """The robot model fits the team: its dimensions, one heading per robot, a plug-in that imports."""
    if r.model == "single_integrator":
        return
    model = plugins.robot_model(r.model, str(base_dir))
    if model.dims is not None and dims not in model.dims:
        raise ScenarioError(f"robots.model = {r.model!r} works in {' or '.join(map(str, model.dims))} dimensions; "
                            f"the team's positions have {dims}")
    if r.headings is not None and len(r.headings) != n_robots:
        raise ScenarioError(f"robots.headings: {len(r.headings)} headings for {n_robots} robots")
    known = set(model.params)
    for name in r.params:
        if name not in known:
            raise ScenarioError(f"robots.params.{name}: {r.model!r} has no parameter {name!r}"
                                + (f" (its parameters: {', '.join(known)})" if known else " (it takes none)"))


def require_link_model(scn, *, hosts: bool = False) -> None:
    """A launch on this machine carries a shared medium (the plant arbitrates it); real hosts take the link
    model of ``[network]`` so far (their links are the kernel's)."""
    require_shared_alone(scn)
    if scn.model.channel.kind != "links" and hosts:
        raise ScenarioError(f"{scn.source}: channel.kind = \"shared\" runs in the batch engine and in a launch on "
                            "this machine; --hosts takes channel.kind = \"links\" so far")


def require_shared_alone(scn) -> None:
    """A shared medium replaces the link model: a scenario with both, or with crash faults, is refused."""
    if scn.model.channel.kind == "shared" and scn.network is not None and scn.network.active:
        raise ScenarioError(f"{scn.source}: channel.kind = \"shared\" carries the broadcasts itself: give no "
                            "[network] delay, loss, bursts or network faults with it")


def folder_of(source) -> str:
    """Where a plug-in named by the scenario ``source`` (what :func:`raw_of` takes) may sit beside it."""
    if isinstance(source, Scenario):
        return source.trigger_dir
    if isinstance(source, dict):
        return str(Path.cwd())
    return str(_folder_of(source))


def _folder_of(path) -> Path:
    """The folder of a scenario file, or of a bundled scenario."""
    p = Path(path)
    if p.is_file():
        return p.resolve().parent
    try:
        return bundled.resolve(p).parent
    except ScenarioError:
        return Path.cwd()


def _array(value, shape, what, *, bound: float = MAX_COORD_M) -> np.ndarray:
    """``value`` as a float array of ``shape`` whose values are finite and at most ``bound`` in size."""
    arr = rectangular(value, what)
    if arr.shape != shape:
        raise ScenarioError(f"{what}: expected shape {list(shape)}, got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{what}: values must be finite")
    if arr.size and np.abs(arr).max() > bound:
        raise ScenarioError(f"{what}: values must be at most {bound:g} m in size, got {np.abs(arr).max():g}")
    return arr


def _random(spec, seed, shape, what) -> np.ndarray:
    """Random initial conditions of ``what`` (``robots.initial_positions``: the team's, from one stream;
    ``robots.initial_estimates``: agent i's from its own) (:func:`etswarm.maths.noise.draw_initial`), their
    bounds checked."""
    from etswarm.maths import noise  # (numba with it: a scenario without random draws loads without it)

    for name in ("low", "high", "mean"):
        v = getattr(spec, name)
        if isinstance(v, list) and len(v) != shape[-1]:
            raise ScenarioError(f"{what}.{name}: expected {shape[-1]} values (one per dimension), got {len(v)}")
    if spec.random == "uniform" and np.any(np.asarray(spec.low, float) > np.asarray(spec.high, float)):
        raise ScenarioError(f"{what}: low must not exceed high")
    team = what.endswith("positions")
    return noise.draw_initial(spec, seed, noise.INITIAL_POSITIONS if team else noise.INITIAL_ESTIMATES, shape,
                              0 if team else shape[0])


def rectangular(value, what) -> np.ndarray:
    """``value`` (nested lists of numbers) as a float array; a ragged list or a non-number is a
    :class:`ScenarioError` naming ``what``."""
    try:
        return np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise ScenarioError(f"{what}: not a rectangular array of numbers (rows of different lengths?)") from None


def _network_active(m) -> bool:
    net = m.network
    return bool(m.faults or net.links or net.loss or net.burst or net.delay_steps or net.delay_ms or net.jitter_steps)


def _max_delay(m) -> int:
    """The longest delay + jitter any link of the model may have [steps], for the memory estimate."""
    def steps_of(p):
        d = p.delay_steps if p.delay_steps is not None else (p.delay_ms or 0.0) / 1000.0 / m.dt
        return min(float(d or 0), 2.0**62)

    base = steps_of(m.network) + m.network.jitter_steps
    per_link = [steps_of(o) + (o.jitter_steps if o.jitter_steps is not None else m.network.jitter_steps)
                for o in m.network.links]
    return int(min(max([base, *per_link]), 2.0**62))


@functools.lru_cache(maxsize=64)
def _network(net_json: str, faults_json: tuple, adjacency_bytes: bytes, n_robots: int, dt: float, steps: int,
             seed: int):
    """The resolved link model and fault schedule, once per distinct input: a sweep's points mostly share
    one (a Network is immutable: its arrays are only read)."""
    from etswarm.network import schedule

    adjacency = np.frombuffer(adjacency_bytes).reshape(n_robots, n_robots)
    return schedule.resolve(NetworkModel.model_validate_json(net_json),
                            [FaultModel.model_validate_json(f) for f in faults_json], adjacency=adjacency, dt=dt,
                            steps=steps, seed=seed)


@functools.lru_cache(maxsize=64)
def _unreachable(adjacency_bytes: bytes, n_robots: int, dtype: str):
    """:func:`etswarm.maths.graph.unreachable_pair`, once per graph (a sweep validates many points of one graph)."""
    a = np.frombuffer(adjacency_bytes, dtype=dtype).reshape(n_robots, n_robots)
    return graphs.unreachable_pair(a)


def _resolve(m: ScenarioModel, source: str, check_graph: bool = True, base_dir: str = "") -> Scenario:
    def fail(msg):
        raise ScenarioError(f"{source}: {msg}")

    steps = int(round(m.duration / m.dt)) if m.duration / m.dt < 2**62 else 2**62
    if steps < 1:
        fail(f"duration {m.duration} s is shorter than one step dt = {m.dt} s")
    pos = m.robots.initial_positions
    n_robots, n = (pos.count or 0, m.dims) if isinstance(pos, RandomModel) else (len(pos), m.dims)
    if n_robots < 2:
        fail("robots.initial_positions: random positions need count, the number of robots (at least 2)")
    try:  # before the first array of the team's size: N x N estimates, the graph
        resources.check(f"a team of N = {n_robots}", 4 * n_robots * n_robots * n * 8 + n_robots * n_robots * 8)
    except ResourceError as exc:
        fail(str(exc))
    try:
        if isinstance(pos, RandomModel):
            pos = _random(pos, m.seed, (n_robots, n), "robots.initial_positions")
        x0 = _array(pos, (n_robots, n), f"robots.initial_positions (N = {n_robots} robots, dims = {n})")
        est = m.robots.initial_estimates
        if isinstance(est, RandomModel):
            if est.count is not None:
                raise ScenarioError("robots.initial_estimates: count belongs to initial_positions")
            centre = x0 if est.mean == "true" else 0.0
            draw = est.model_copy(update={"mean": 0.0}) if est.mean == "true" else est
            xhat0 = _array(centre + _random(draw, m.seed, (n_robots, n_robots, n), "robots.initial_estimates"),
                           (n_robots, n_robots, n),
                           "robots.initial_estimates")
        elif est == "zeros":
            xhat0 = np.zeros((n_robots, n_robots, n))
        elif est == "true":
            xhat0 = np.broadcast_to(x0, (n_robots, n_robots, n)).copy()
        else:
            arr = rectangular(est, "robots.initial_estimates")
            if arr.ndim == 2:
                arr = np.broadcast_to(_array(arr, (n_robots, n), "robots.initial_estimates"), (n_robots, n_robots, n))
            xhat0 = _array(arr, (n_robots, n_robots, n), "robots.initial_estimates").copy()
        offsets = _formation(m.tasks.formation_shape, n_robots, n, m.seed, random_team=isinstance(pos, RandomModel))
        p = m.tasks.centroid_path
        start = _array(p.start, (n,), "tasks.centroid_path.start")
        goal = _array(p.goal, (n,), "tasks.centroid_path.goal")
    except ScenarioError as exc:
        fail(str(exc))

    g = m.graph
    graph_info = {}
    if g.kind in GENERATED_GRAPHS:
        a, graph_info = _generated_graph(g, x0, m.seed, fail)
    elif g.kind == "ring":
        a = graphs.ring(n_robots)
    elif g.kind == "complete":
        a = np.ones((n_robots, n_robots)) - np.eye(n_robots)
    elif g.kind == "adjacency":
        if g.adjacency is None:
            fail("graph.kind = 'adjacency' needs graph.adjacency")
        try:
            a = rectangular(g.adjacency, "graph.adjacency")
        except ScenarioError as exc:
            fail(str(exc))
        if a.shape != (n_robots, n_robots):
            fail(f"graph.adjacency: expected shape {[n_robots, n_robots]}, got {list(a.shape)}")
        if not np.all((a == 0) | (a == 1)):
            fail("graph.adjacency: entries must be 0 or 1")
        if np.any(np.diag(a) != 0):
            fail("graph.adjacency: the diagonal must be 0 (a_ii = 0)")
    else:
        if g.edges is None:
            fail("graph.kind = 'edges' needs graph.edges")
        for e in g.edges:
            if len(e) != 2 or not all(1 <= v <= n_robots for v in e):
                fail(f"graph.edges: {e} is not [sender, receiver] with robots 1..{n_robots}")
            if e[0] == e[1]:
                fail(f"graph.edges: self-loop {e}")
        a = graphs.from_edges(n_robots, g.edges)
    bad = _unreachable(a.tobytes(), a.shape[0], a.dtype.str)
    if check_graph and bad is not None:
        hint = " (graph.strongly_connected = true repairs it)" if g.kind in GENERATED_GRAPHS else ""
        fail(f"graph is not strongly connected: no path from robot {bad[0] + 1} to robot {bad[1] + 1}{hint}")

    try:
        resources.check(f"a run of {steps} steps of {n_robots} robots",
                        resources.run_bytes(n_robots=n_robots, dims=n, steps=steps, n_links=int((a != 0).sum()),
                                            network=_network_active(m), max_delay=min(_max_delay(m), steps),
                                            record_every=resources.estimates_every(
                                                n_robots=n_robots, dims=n, steps=steps,
                                                every=m.record_every or max(1, int(round(0.01 / m.dt))),
                                                given=m.record_every is not None)[0]),
                        hint=f"dt = {m.dt:g} s for {m.duration:g} s")
        net = _network(m.network.model_dump_json(),
                       tuple(f.model_dump_json() for f in m.faults if f.kind in MODEL_FAULTS), a.tobytes(),
                       n_robots, m.dt, steps, m.seed)
        act = faultspec.resolve_actuator([f for f in m.faults if f.kind == "actuator"], n_robots=n_robots, dims=n, dt=m.dt,
                                steps=steps)
        det = faultspec.resolve_detection(m.detection) if m.detection is not None else None
        if m.trigger.kind not in TRIGGER_KINDS:  # a plug-in: it imports, and the table gives what it takes
            plugins.check_values(m.trigger.kind, plugins.resolve(m.trigger.kind, base_dir),
                                 m.trigger.plugin_values())
        _check_robots(m.robots, n_robots, n, base_dir)
        for f in m.faults:
            if f.kind in HOST_FAULTS:
                faultspec.check_host_fault(f, duration=steps * m.dt)
    except (ScenarioError, ResourceError) as exc:
        fail(str(exc))

    return Scenario(
        model=m, name=m.name, dims=n, dt=m.dt, duration=m.duration, steps=steps, seed=m.seed,
        tolerance=m.tolerance, x0=x0, xhat0=xhat0, adjacency=a, s1=int(m.tasks.centroid),
        s2=int(m.tasks.formation), offsets=offsets, path_kind=p.kind, path_start=start, path_goal=goal,
        path_duration=p.duration, ko=m.gains.observer, k1=m.gains.centroid, k2=m.gains.formation,
        trigger=m.trigger, network=net, actuator=act, detection=det, source=source, trigger_dir=base_dir,
        position_std=m.noise.position_std, input_std=m.noise.input_std,
        extra={"graph": graph_info} if graph_info else {},
    )


#: The graph kinds drawn from a few keys (:mod:`etswarm.maths.graph`'s generators), for teams of any size.
GENERATED_GRAPHS = ("random_geometric", "knn", "lattice", "erdos_renyi")
GRAPH_DRAW = 5  # the purpose code of an erdos_renyi draw (etswarm.maths.noise's table)
FORMATION_DRAW = 6  # the purpose code of a random formation


def _generated_graph(g, x0, seed, fail):
    """A generated graph's adjacency and what summary.json says of it (kind, links, pairs a repair added)."""
    n_robots, dims = x0.shape
    points = x0
    if g.kind == "random_geometric":
        a = graphs.random_geometric(x0, g.radius)
    elif g.kind == "knn":
        if g.k >= n_robots:
            fail(f"graph.k = {g.k}: each robot has only {n_robots - 1} others")
        a = graphs.knn(x0, g.k, mutual=g.mutual)
    elif g.kind == "lattice":
        if dims not in (2, 3):
            fail("graph.kind = 'lattice' is a 2-D or 3-D grid: dims = 2 or 3")
        a, points = graphs.lattice(n_robots, dims), graphs.lattice_points(n_robots, dims)
    else:
        rng = np.random.default_rng([int(seed if g.seed is None else g.seed), 0, GRAPH_DRAW, 0])
        a, points = graphs.erdos_renyi(n_robots, g.p, rng, directed=g.directed), np.arange(n_robots)[:, None] * 1.0
    added = 0
    if g.strongly_connected:
        a, added = graphs.repair(a, points)
        if added:
            logger.info("graph %s: %d pairs of robots linked both ways to make it strongly connected", g.kind, added)
    return a, {"kind": g.kind, "links": int((a != 0).sum()), "repaired_pairs": added}


def _formation(f, n_robots: int, dims: int, seed: int, *, random_team: bool) -> np.ndarray:
    """``tasks.formation_shape``'s ``(N, n)`` offsets [m]: the list given (its length checked against the team's),
    or a shape (:mod:`etswarm.maths.shapes`)."""
    if f.shape is not None:
        from etswarm.maths import shapes

        try:
            off = shapes.offsets(f.shape, n_robots, dims, f.scale,
                                 lambda: np.random.default_rng([int(seed), 0, FORMATION_DRAW, 0]))
        except ValueError as exc:
            raise ScenarioError(f"tasks.formation_shape: {exc}") from None
        return _array(off, (n_robots, dims), f"tasks.formation_shape (a {f.shape} of scale {f.scale:g} m)")
    if not random_team and len(f.offsets) != n_robots:  # which key sets N: the positions
        raise ScenarioError(f"robots.initial_positions gives {n_robots} robots, but tasks.formation_shape.offsets "
                            f"gives {len(f.offsets)} vertices: one offset per robot")
    return _array(f.offsets, (n_robots, dims), f"tasks.formation_shape.offsets (N = {n_robots} robots, dims = {dims})")
