"""Formation shapes for teams of any size: each robot's offset from the centroid (the targets of (2.16)).

Every shape is centred (its offsets sum to zero), robots 1..N in order along
it, so consecutive robots (the rows of ``J2``, (2.17)) are neighbours on it.
"""

from __future__ import annotations

import numpy as np

from etswarm.maths import graph

SHAPES = ("circle", "grid", "sphere", "random")


def _centred(p: np.ndarray) -> np.ndarray:
    return p - p.mean(axis=0)


def circle(n_robots: int, dims: int, radius: float) -> np.ndarray:
    """Robots evenly on a circle of ``radius`` [m] (in the x-y plane in 3-D), robot 1 on the +x axis."""
    phi = 2.0 * np.pi * np.arange(n_robots) / n_robots
    out = np.zeros((n_robots, dims))
    out[:, 0], out[:, 1] = radius * np.cos(phi), radius * np.sin(phi)
    return _centred(out)


def grid(n_robots: int, dims: int, spacing: float) -> np.ndarray:
    """Robots on a near-square (2-D) or near-cubic (3-D) grid of ``spacing`` [m], row by row
    (:func:`etswarm.maths.graph.lattice_points`, the lattice graph's cells)."""
    return _centred(graph.lattice_points(n_robots, dims) * spacing)


def sphere(n_robots: int, radius: float) -> np.ndarray:
    """Robots nearly evenly on a sphere of ``radius`` [m] (3-D): the Fibonacci lattice, robot 1 near the top."""
    i = np.arange(n_robots) + 0.5
    z = 1.0 - 2.0 * i / n_robots
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return _centred(radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1))


def random(n_robots: int, dims: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Robots drawn uniformly in the cube ``[-scale, scale]^n`` [m], then centred."""
    return _centred(rng.uniform(-scale, scale, size=(n_robots, dims)))


def offsets(shape: str, n_robots: int, dims: int, scale: float, rng_of=None) -> np.ndarray:
    """The ``(N, n)`` offsets of ``shape`` (one of :data:`SHAPES`) of size ``scale`` [m] (a circle's or a
    sphere's radius, a grid's spacing, a random cube's half side); ``rng_of()``: the generator of a random
    shape. ValueError for a shape the dimension cannot hold."""
    if shape == "circle":
        if dims < 2:
            raise ValueError("a circle needs dims = 2 or 3")
        return circle(n_robots, dims, scale)
    if shape == "grid":
        return grid(n_robots, dims, scale)
    if shape == "sphere":
        if dims != 3:
            raise ValueError("a sphere needs dims = 3 (in 2-D: shape = \"circle\")")
        return sphere(n_robots, scale)
    if shape == "random":
        return random(n_robots, dims, scale, rng_of())
    raise ValueError(f"unknown formation shape {shape!r} (one of {', '.join(SHAPES)})")
