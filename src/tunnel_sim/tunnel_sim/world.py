"""A simulation world: the wall surface, its axis, the start pose and the scenario's parameters.

A :class:`World` is the wall surface (triangle mesh when known, and a point sample of it at
``density`` points per m^2), the tunnel axis for scoring progress, a start pose satisfying
Assumption 3.1, and the scenario's Table I parameters as defaults. The builders are
:mod:`tunnel_sim.worlds` (Table I, files) and :mod:`tunnel_sim.lab_worlds` (the lab tunnels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from tunnel_sim import tunnel_mesh as tm

DEFAULT_DENSITY = 150.0  # wall points per square metre (mean spacing ~8 cm)


@dataclass
class World:
    name: str
    description: str
    points: np.ndarray  # (N, 3) wall points, world frame (map, ENU), metres
    start: np.ndarray
    heading: np.ndarray
    params: dict[str, Any] = field(default_factory=dict)  # scenario defaults (Table I)
    vertices: np.ndarray | None = None  # (V, 3) wall mesh, when the surface is known
    triangles: np.ndarray | None = None  # (T, 3)
    axis: np.ndarray | None = None  # (M, 3) tunnel axis polyline for scoring
    closed: bool = False  # torus-like (closed axis)
    noise: float = 0.0  # default Gaussian sensing noise sigma, metres
    distance_k: int = 1  # wall distance = distance to the k-th nearest wall point (clouds)
    source: str = "builtin"

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None and self.triangles is not None

    @cached_property
    def axis_length(self) -> float:
        if self.axis is None:
            return math.nan
        return float(tm.arc_lengths(self.axis, self.closed)[-1])
