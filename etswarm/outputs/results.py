"""What a run, a sweep and an ensemble give back in Python: named arrays, the summary, a folder, figures.

:class:`Run` is one run (the batch engine's, or a launched one read back from
its folder); :class:`Table` is rows of figures (a sweep's points, an
ensemble's seeds). Both print as a short summary, so a notebook cell shows
what came out.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np

from etswarm.errors import RunFolderError

#: Arrays a run has as attributes, with their shapes and units (robots and steps 0-based, K+1 samples).
ARRAYS = {
    "t": "(K+1,) sample times [s]",
    "x": "(K+1, N, n) true positions [m]",
    "estimation_error": "(K+1, N) ‖x − ⁱx̂‖ per agent [m]",
    "centroid_error": "(K+1,) ‖σ1d − J1 x‖ [m]",
    "formation_error": "(K+1,) ‖σ2d − J2 x‖ [m]",
    "fired": "(K+1, N) bool: robot i broadcast at step k",
    "last_update": "(K+1, N) time of robot i's latest broadcast [s]",
    "delta_norm": "(K+1, N) ‖δ_i‖ when the trigger was evaluated [m]",
    "threshold": "(K+1, N) the trigger's threshold, in the units of ‖δ‖ [m]",
    "desired_centroid": "(K+1, n) σ1d(t_k) [m]",
    "offsets": "(N, n) the formation's vertex offsets [m]",
    "xhat": "(R, N, N, n) every agent's estimate of every robot, every xhat_every steps [m]",
    "xhat_every": "() the period of xhat [steps]",
    "missed_messages": "(K+1,) messages lost, cut or dropped so far (with a link model)",
    "residual": "(K+1, N, N) ‖ⁱr_j‖: agent i's residual of robot j [m] (with [detection])",
    "alarm": "(K+1, N) the robot each agent isolates, 1..N, 0 for none (with [detection])",
    "channel_busy": "(K+1,) the fraction of [t_k, t_k+1) a shared medium carried a frame (channel.kind = shared)",
    "channel_frames": "(K+1,) frames that started on the shared medium in [t_k, t_k+1)",
    "channel_collided": "(K+1,) of those, frames lost to a collision at one receiver or more",
}


class Run:
    """One run: its arrays as attributes (:data:`ARRAYS`: ``run.t``, ``run.x``, ``run.estimation_error`` ...),
    its ``summary`` (``summary.json``'s figures), the ``scenario`` it ran and the ``path`` of its folder (None
    until :meth:`save`)."""

    def __init__(self, summary: dict, arrays: dict, *, scenario=None, result=None, path=None):
        self.summary = summary
        self.arrays = arrays
        self.scenario = scenario
        self.path = None if path is None else Path(path)
        self._result = result  # the engine's RunResult (a batch run), from which save() writes a folder

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(f"a run has no {name!r}" + (f" (its arrays: {', '.join(arrays)})" if arrays else ""))

    def __dir__(self):
        return sorted(set(super().__dir__()) | set(self.arrays))

    @property
    def complete(self) -> bool:
        """Whether the run did every step (not interrupted, not diverged)."""
        return bool(self.summary.get("complete"))

    @property
    def converged(self) -> bool:
        """Whether every controlled error ended below the scenario's tolerance."""
        return bool(self.summary.get("converged"))

    @property
    def broadcasts(self) -> int:
        """Broadcasts of the whole team."""
        return int(self.summary.get("broadcasts_total", 0))

    def __repr__(self):
        s = self.summary
        final = (s.get("final") or {}).get("estimation_error")
        return (f"Run({s.get('name')}: trigger {s.get('trigger')}, tasks {s.get('tasks')}, {s.get('mode')}; "
                f"{s.get('steps_done')} of {s.get('steps', 0) + 1} steps, {self.broadcasts} broadcasts, final "
                f"estimation error {max(final) if final else float('nan'):.3g} m"
                f"{', converged' if self.converged else ''}{'' if self.complete else ', INCOMPLETE'}"
                f"{f', in {self.path}' if self.path else ''})")

    def figure_names(self) -> list[str]:
        """The names of this run's figures (``paths``, ``estimation_errors`` ...)."""
        from etswarm.outputs import plots

        return [name.removesuffix(".png") for name in plots.figures(self.arrays)]

    def figure(self, name: str):
        """One of the run's figures (:meth:`figure_names`) as a matplotlib Figure, drawn now (a notebook shows it)."""
        from etswarm.outputs import plots

        figs = plots.figures(self.arrays)
        fn = figs.get(f"{name.removesuffix('.png')}.png")
        if fn is None:
            raise KeyError(f"no figure {name!r}: this run's are {', '.join(self.figure_names())}")
        return fn(self.arrays, self.summary, None)

    def save(self, folder=None, *, plots: bool = True, formats=("png",), on_data=None) -> Path:
        """Write the run folder (``config.toml``, ``summary.json``, ``timeseries.npz``, ``events.csv``, ``plots/``)
        to ``folder`` (a new folder, or one without a result in it; default: a fresh one under ``runs/``), and
        return it. ``on_data(folder)`` is called once the data is written, before the figures are drawn."""
        from etswarm.outputs import runfolder

        if folder is None:
            s = self.summary
            folder = runfolder.new_run_dir("runs", f"{s.get('name')}-{s.get('trigger')}-{s.get('tasks')}")
        out = runfolder.fresh_out(folder)
        if self._result is not None:
            self.summary = runfolder.write(self._result, out, plots=plots and self._result.steps_done > 1,
                                           formats=formats, on_data=on_data)
        elif self.path is not None:  # a run read back from its folder: copied as it is
            if out.resolve() == self.path.resolve():
                return out
            shutil.copytree(self.path, out, dirs_exist_ok=True)
            if on_data is not None:
                on_data(out)
        else:
            raise RunFolderError("this run has neither its engine's records nor a folder to copy")
        self.path = out
        return out


def open_run(folder) -> Run:
    """A run folder read back as a :class:`Run` (its arrays, its summary; its scenario from ``config.toml``)."""
    from etswarm import scenario as scenarios
    from etswarm.outputs import runfolder

    summary, ts = runfolder.load(folder)
    scn = None
    cfg = Path(folder) / "config.toml"
    if cfg.is_file() and not summary.get("ensemble"):
        try:
            scn = scenarios.load(cfg)
        except Exception:  # an older or hand-edited config: the arrays are still the run's
            scn = None
    return Run(summary, ts, scenario=scn, path=folder)


class Table:
    """Rows of figures: a sweep's points or an ensemble's seeds. ``table["broadcasts"]`` is a column (an
    array), ``table[3]`` a row (a dict), ``len(table)`` the rows; :meth:`to_csv` and :meth:`to_pandas` write it
    out. ``summary`` holds what belongs to the whole table (an ensemble's intervals, a sweep's best point)."""

    def __init__(self, rows: list[dict], *, columns: list[str] | None = None, summary: dict | None = None):
        self.rows = list(rows)
        seen: dict = {}
        for r in self.rows:
            for c in r:
                seen.setdefault(c, None)
        self.columns = list(columns) if columns is not None else list(seen)
        self.summary = summary or {}

    def __len__(self):
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __getitem__(self, key):
        if isinstance(key, str):
            if key not in self.columns:
                raise KeyError(f"no column {key!r}: the columns are {', '.join(self.columns)}")
            vals = [r.get(key) for r in self.rows]
            try:
                return np.array([np.nan if v is None else v for v in vals], dtype=float)
            except (TypeError, ValueError):
                return np.array(vals, dtype=object)
        return self.rows[key]

    def to_csv(self, path) -> Path:
        """The table as CSV (booleans as true/false, missing values empty)."""
        path = Path(path)
        with open(path, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow([("true" if v else "false") if isinstance(v, bool | np.bool_) else ("" if v is None else v)
                            for v in (r.get(c) for c in self.columns)])
        return path

    def to_pandas(self):
        """The table as a pandas DataFrame (pandas is not a dependency of etswarm: install it for this)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Table.to_pandas needs pandas (pip install pandas)") from None
        return pd.DataFrame(self.rows, columns=self.columns)

    def __repr__(self):
        shown = self.columns[:8]
        lines = [f"Table: {len(self.rows)} rows x {len(self.columns)} columns"]
        lines.append("  " + " | ".join(shown) + (" | ..." if len(self.columns) > len(shown) else ""))
        for r in self.rows[:10]:
            lines.append("  " + " | ".join(_short(r.get(c)) for c in shown))
        if len(self.rows) > 10:
            lines.append(f"  ... {len(self.rows) - 10} more")
        return "\n".join(lines)


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)
