"""A simulation world: the wall surface, its axis, the start pose and the scenario's parameters.

A :class:`World` is the wall surface (triangle mesh when known, and a point sample of it at
``density`` points per m^2), the tunnel axis for scoring progress, a start pose satisfying
Assumption 3.1, and the scenario's Table I parameters as defaults. Procedural worlds also name
their ``routes`` (route name -> axis polyline from the start; ``axis`` is the default route),
their ``junctions``, ``open_spaces`` (chambers larger than the tunnel), ``clutter`` (ducts,
machines, blocks) and the sampled ``geometry`` (for a results table). The builders are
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


@dataclass(frozen=True)
class Box:
    """An oriented box: ``centre``, full edge lengths ``size`` (along, across, up) and ``yaw``
    (rad, the 'along' edge's heading in the xy plane)."""

    centre: np.ndarray
    size: np.ndarray
    yaw: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        """Rows: the box's along, across and up axes in the world frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (N, 3) lies inside the box."""
        local = (np.atleast_2d(points) - self.centre) @ self.rotation.T
        return np.all(np.abs(local) <= np.asarray(self.size) / 2, axis=1)


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder of ``radius`` around the segment ``p0`` -> ``p1`` (flat ends)."""

    p0: np.ndarray
    p1: np.ndarray
    radius: float


@dataclass(frozen=True)
class Junction:
    """Where branches leave the main drift: ``s`` is the arc length along the default route
    (``World.axis``, from the start), ``position`` the point on it, ``branches`` route name ->
    unit (horizontal) direction in which that branch leaves, ``kind`` 'T', 'X' or 'Y'."""

    s: float
    position: np.ndarray
    branches: dict[str, np.ndarray]
    kind: str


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
    routes: dict[str, np.ndarray] = field(default_factory=dict)  # route name -> axis polyline from the start
    junctions: tuple[Junction, ...] = ()
    open_spaces: dict[str, Box] = field(default_factory=dict)  # e.g. "chamber": larger than the tunnel
    clutter: dict[str, Box | Cylinder] = field(default_factory=dict)  # e.g. "duct", "machine", "block"
    geometry: dict[str, Any] = field(default_factory=dict)  # sampled parameters of a procedural world

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None and self.triangles is not None

    @cached_property
    def axis_length(self) -> float:
        if self.axis is None:
            return math.nan
        return float(tm.arc_lengths(self.axis, self.closed)[-1])
