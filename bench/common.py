"""Shared helpers for the benchmarks (not part of the library)."""

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "config" / "thesis.toml"


def ring_team_overrides(n_robots: int, seed: int = 0) -> list[str]:
    """``--set`` overrides turning the thesis scenario into an N-robot ring on a circle formation."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 2, size=(n_robots, 2)).round(3).tolist()
    ang = 2 * np.pi * np.arange(n_robots) / n_robots
    offsets = np.c_[1.5 * np.cos(ang), 1.5 * np.sin(ang)].round(6).tolist()
    return [f"robots.initial_positions={pos}", f"tasks.formation_shape.offsets={offsets}"]


def free_base(start: int, count: int) -> int:
    """The first base port from ``start`` (steps of 100) whose ``count`` loopback ports are free now."""
    from etswarm.app import launch

    b = start
    while not all(launch.port_free(b + i) for i in range(count)):
        b += 100
    return b
