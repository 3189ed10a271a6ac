"""Resource guards: how much memory a run, a sweep or an analysis would take, refused up front above the budget.

The budget is a fraction of the machine's memory (:data:`DEFAULT_FRACTION`)
unless ``ETSWARM_MEMORY_BUDGET`` says otherwise (``8GiB``, ``500MB``, or
bytes); the command line's ``--memory-budget`` sets that variable for itself
and the processes it starts. The estimates are the sizes of the arrays the
engines allocate, so they are a floor: a refusal names what would be needed.
"""

from __future__ import annotations

import os
import re

from etswarm.errors import EtswarmError, ResourceError  # noqa: F401 (raised here)

ENV = "ETSWARM_MEMORY_BUDGET"
DEFAULT_FRACTION = 0.5  # of the machine's physical memory
LONG_RUN_S = 120.0  # a run expected to take longer than this is announced [s]
NS_PER_UNIT = 30.0  # batch engine cost per N² n of a step [ns]: the scale of the announcement, not a promise

_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "kib": 2**10, "m": 10**6, "mb": 10**6, "mib": 2**20,
          "g": 10**9, "gb": 10**9, "gib": 2**30, "t": 10**12, "tb": 10**12, "tib": 2**40}


def parse_bytes(text: str) -> int:
    """``"8GiB"``, ``"500 MB"``, ``"1e9"`` -> bytes; ValueError if it is none of these."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*", str(text))
    if not m or m.group(2).lower() not in _UNITS:
        raise ValueError(f"not a size: {text!r} (e.g. 8GiB, 500MB)")
    value = float(m.group(1)) * _UNITS[m.group(2).lower()]
    if not value > 0 or value != value or value == float("inf"):
        raise ValueError(f"not a size: {text!r}")
    return int(value)


def machine_bytes() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8 * 2**30


def budget_bytes() -> int:
    """The memory budget [bytes]: ``ETSWARM_MEMORY_BUDGET``, else a fraction of the machine's memory."""
    text = os.environ.get(ENV)
    if text:
        try:
            return parse_bytes(text)
        except ValueError as exc:
            raise EtswarmError(f"{ENV}: {exc}") from None
    return int(DEFAULT_FRACTION * machine_bytes())


def fmt(n: float) -> str:
    """A byte count for people: ``12.3 GiB``."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def check(what: str, need: float, *, hint: str = "") -> None:
    """Refuse (:class:`ResourceError`) when ``need`` bytes exceed the budget."""
    budget = budget_bytes()
    if need > budget:
        raise ResourceError(f"{what} would need about {fmt(need)} of memory, more than the budget of {fmt(budget)}"
                            f"{'; ' + hint if hint else ''} (set {ENV} or --memory-budget to change the budget)")


def run_bytes(*, n_robots: int, dims: int, steps: int, n_links: int, network: bool = False, max_delay: int = 0,
              record_every: int = 10) -> int:
    """The arrays of one batch run (history, kept estimates, link model) [bytes]."""
    n, k1 = n_robots, steps + 1
    per_step = n * (8 * dims + 8 * 5 + 1) + 8 * 4  # x, errors, last update, ‖δ‖, threshold, fired; tracking, missed
    history = per_step * k1 + 8 * 2 * dims * k1  # + the desired centroid and its rate
    kept = (steps // max(record_every, 1) + 1) * n * n * dims * 8
    state = 4 * n * n * dims * 8 + n_links * n * dims * 8
    net = 0
    if network:  # the draws (and their temporary), the cut and crash masks, messages in flight
        net = n_links * k1 * (3 * 8 + 2 * 8 + 1) + 2 * n * k1 + n_links * (max_delay + 2) * n * dims * 8
    return history + kept + state + net


#: The share of the budget the kept estimates, ``(K/every + 1) x N x N x n``, may take before they are kept sparser.
ESTIMATES_SHARE = 0.25
#: By default (no ``record_every`` in the scenario) they are also kept sparser past this size [bytes]: a large
#: team's 100 Hz series would take minutes to write and gigabytes of disk.
ESTIMATES_DEFAULT_MAX = 256 * 2**20


def estimates_bytes(*, n_robots: int, dims: int, steps: int, every: int) -> int:
    """The kept estimates of every agent, every ``every`` steps [bytes]."""
    return (steps // max(every, 1) + 1) * n_robots * n_robots * dims * 8


def estimates_every(*, n_robots: int, dims: int, steps: int, every: int, given: bool = False) -> tuple[int, str | None]:
    """The period [steps] at which a run keeps every agent's estimates, and a line saying why when it is not
    ``every``: a series past :data:`ESTIMATES_SHARE` of the budget is kept sparser (``given``: a scenario's
    ``record_every``, refused instead with the figure)."""
    share = ESTIMATES_SHARE * budget_bytes()
    frame = n_robots * n_robots * dims * 8  # one row of the series
    need = estimates_bytes(n_robots=n_robots, dims=dims, steps=steps, every=every)
    room = share if given or 2 * frame > ESTIMATES_DEFAULT_MAX else min(share, ESTIMATES_DEFAULT_MAX)
    if need <= room:
        return every, None
    if given or room < 2 * frame:
        fits = (f"; record_every = {-(-steps // (int(share // frame) - 1))} or more fits" if share >= 2 * frame
                else "")
        raise ResourceError(
            f"keeping every agent's estimates every {every} steps would need about {fmt(need)} of memory, more than "
            f"{ESTIMATES_SHARE:.0%} of the budget of {fmt(budget_bytes())}{fits} (set {ENV} or --memory-budget to "
            "change the budget)")
    sparse = max(every, -(-steps // (int(room // frame) - 1)))
    kept = estimates_bytes(n_robots=n_robots, dims=dims, steps=steps, every=sparse)
    limit = (f"{ESTIMATES_SHARE:.0%} of the memory budget ({fmt(budget_bytes())})" if room == share
             else f"the default's {fmt(ESTIMATES_DEFAULT_MAX)}")
    return sparse, (f"every agent's estimates are kept every {sparse} steps, not {every}: at {every} they would need "
                    f"{fmt(need)}, more than {limit}; kept: {fmt(kept)} (scenario key record_every)")


def expected_seconds(*, n_robots: int, dims: int, steps: int) -> float:
    """A rough batch-engine wall time of a run [s], to announce long ones."""
    return steps * n_robots * n_robots * dims * NS_PER_UNIT * 1e-9


#: Memory one sweep point holds while the sweep runs (its validated scenario, its row) [bytes], a floor.
SWEEP_POINT_BYTES = 40_000


def scenario_run_bytes(scn) -> int:
    """:func:`run_bytes` of a scenario."""
    return run_bytes(n_robots=scn.n_robots, dims=scn.dims, steps=scn.steps, n_links=int((scn.adjacency != 0).sum()),
                     network=scn.network.active, max_delay=scn.network.max_delay)


def ensemble_bytes(scn, seeds: int, jobs: int) -> int:
    """An ensemble: ``jobs`` runs at a time, and three error series kept per seed [bytes]."""
    return min(jobs, seeds) * scenario_run_bytes(scn) + seeds * 3 * 8 * (scn.steps + 1)


def announcement(scn, *, ticks_per_s: float | None = None) -> str | None:
    """A line for a run expected to take minutes (its size and roughly how long), else None. ``ticks_per_s``:
    the pace of a launched run (the batch engine's estimate otherwise)."""
    seconds = scn.steps / ticks_per_s if ticks_per_s else expected_seconds(n_robots=scn.n_robots, dims=scn.dims,
                                                                            steps=scn.steps)
    if seconds < LONG_RUN_S:
        return None
    need = scenario_run_bytes(scn)
    return (f"{scn.steps + 1} steps of {scn.n_robots} robots (dt = {scn.dt:g} s for {scn.duration:g} s): about "
            f"{seconds / 60:.0f} min and {fmt(need)} of records; progress below, Ctrl-C stops it and keeps what it did")
