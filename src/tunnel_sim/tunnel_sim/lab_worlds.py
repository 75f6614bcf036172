"""The paper's laboratory tunnels (Section 6.1) as built-in worlds ``lab1``, ``lab2``, ``lab3``.

"In all experiments, the sides of the tunnel were nonsmooth and curved, and the ceiling
structure was not even."

- ``lab1`` (experiment 1, Fig. 10): about 2.4 m wide, 2 m high, 5.2 m long, a gently curved axis.
- ``lab2`` (experiment 2, Fig. 11): 2.3 m wide and 3 m high at the entrance, narrowing to 1.5 m
  by 1.4 m toward the end, about 6 m long, curvy in the middle.
- ``lab3`` (experiment 3, Fig. 12): lab2 with the floor raised at the beginning by a 0.9 m high
  block across the tunnel.

Each wall is a cross-section swept along a horizontal plan curve with ``up='gravity'``
(:func:`tunnel_sim.tunnel_mesh.sweep`): the floor is flat at z = 0 (the vehicle takes off from it
and lands on it), the sides are panels with a kink at mid-height whose bulge varies smoothly
along the tunnel (nonsmooth, curved sides), the ceiling carries smooth bumps (uneven). Both ends
are open, like the lab structures. The profile keeps a fixed vertex count, so consecutive rings
connect vertex to vertex. The world's ``axis`` (for scoring progress) is the centre line of the
cross-sections; ``start`` is the point above the take-off spot at the take-off height, so the
quadrotor simulator starts on the floor below it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tunnel_common.geometry import rotate_toward, unit
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.world import DEFAULT_DENSITY, World

SWEEP_HEIGHT = 0.6  # the plan curve is swept at this height; the floor is SWEEP_HEIGHT below it (z = 0)
RING_SPACING = 0.05  # m between cross-sections


def smoothstep(x: np.ndarray | float, a: float, b: float) -> np.ndarray | float:
    """0 before a, 1 after b, C1-smooth in between."""
    u = np.clip((np.asarray(x, dtype=float) - a) / (b - a), 0.0, 1.0)
    return u * u * (3 - 2 * u)


@dataclass(frozen=True)
class Block:
    """A box on the floor across the tunnel, from x0 to x1 along the (straight) entrance, height h."""

    x0: float
    x1: float
    height: float
    half_width: float = 1.6  # reaches through the side walls


@dataclass(frozen=True)
class LabTunnel:
    name: str
    description: str
    length: float
    plan: Callable[[np.ndarray], np.ndarray]  # x -> lateral offset y of the axis
    width: Callable[[float], float]  # s -> nominal width (m)
    height: Callable[[float], float]  # s -> nominal floor-to-ceiling height (m)
    side_bulge: float  # amplitude of the side panels' kink (m)
    ceiling_bumps: float  # amplitude of the ceiling's unevenness (m)
    start_x: float
    start_height: float  # take-off altitude of the experiment (m above the floor)
    start_offset: float = 0.0  # lateral offset of the take-off spot (left +)
    start_yaw_error: float = 0.08  # rad between the initial heading and the axis
    block: Block | None = None
    bulge_scale: Callable[[float], float] = lambda s: 1.0  # s -> factor on side_bulge
    seed: int = 0
    params: dict[str, float | str] = field(default_factory=dict)


def _lab1_plan(x: np.ndarray) -> np.ndarray:
    return 0.3 * (1 - np.cos(math.pi * x / 5.2))  # a 0.6 m lateral drift: a gentle bend


def _lab2_plan(x: np.ndarray) -> np.ndarray:
    u = np.clip((x - 1.8) / 3.2, 0.0, 1.0)
    return -0.45 * u**3 * (10 - 15 * u + 6 * u * u)  # an S-bend (lane change) of 0.45 m between x = 1.8 and 5 m


def _lab2_bends(s: float) -> float:
    """The sides are curvier in the middle: the panels' bulge grows between s = 1.8 and 5 m."""
    u = min(max((s - 1.8) / 3.2, 0.0), 1.0)
    return 1.0 + 1.4 * math.sin(math.pi * u) ** 2


def _lab2_width(s: float) -> float:
    return 2.3 - 0.8 * float(smoothstep(s, 1.6, 5.2))


def _lab2_height(s: float) -> float:
    return 3.0 - 1.6 * float(smoothstep(s, 1.6, 5.2))


_COMMON = dict(v_avg=0.4, d1=1.25, d2=1.75, n_sections=3, epsilon=0.1, d_safe=0.45, max_range=5.0,
               v=0.4, r=0.45, beta0=math.pi / 5, d_sensing=5.0)

LAB_TUNNELS: dict[str, LabTunnel] = {
    "lab1": LabTunnel("lab1", "lab tunnel of experiment 1: 2.4 m x 2 m x 5.2 m, uneven sides and ceiling",
                      5.2, _lab1_plan, lambda s: 2.4, lambda s: 2.0, side_bulge=0.12, ceiling_bumps=0.08,
                      start_x=0.35, start_height=1.0, start_offset=0.15, seed=1,
                      params=dict(_COMMON, trajectory="minjerk")),
    "lab2": LabTunnel("lab2", "lab tunnel of experiments 2-3: 2.3 m x 3 m narrowing to 1.5 m x 1.4 m over 6 m, "
                      "curvy in the middle", 6.0, _lab2_plan, _lab2_width, _lab2_height, side_bulge=0.1,
                      ceiling_bumps=0.08, start_x=0.35, start_height=1.0, start_offset=0.1, seed=2,
                      bulge_scale=_lab2_bends, params=dict(_COMMON, trajectory="trapezoid")),
    "lab3": LabTunnel("lab3", "lab tunnel of experiment 3: lab2 with a 0.9 m block on the floor at the start",
                      6.0, _lab2_plan, _lab2_width, _lab2_height, side_bulge=0.1, ceiling_bumps=0.08,
                      start_x=0.25, start_height=1.4, start_offset=0.1, seed=2,
                      block=Block(0.95, 1.75, 0.9), bulge_scale=_lab2_bends,
                      params=dict(_COMMON, trajectory="trapezoid")),
}


def _bumps(seed: int, n: int = 4) -> Callable[[float], float]:
    """A smooth function of s in [-1, 1]: a sum of sines with random phases and wavelengths 0.8-3 m."""
    rng = np.random.default_rng(seed)
    k = 2 * math.pi / rng.uniform(0.8, 3.0, n)
    phase = rng.uniform(0, 2 * math.pi, n)
    amp = rng.uniform(0.5, 1.0, n)
    amp /= amp.sum()
    return lambda s: float(np.sum(amp * np.sin(k * s + phase)))


def _profile(lab: LabTunnel) -> Callable[[float], np.ndarray]:
    """s -> (K, 2) polygon (u left, w up) with a flat floor at w = -SWEEP_HEIGHT."""
    right, left, ceil = _bumps(lab.seed * 10 + 1), _bumps(lab.seed * 10 + 2), _bumps(lab.seed * 10 + 3)
    ceil_shape = _bumps(lab.seed * 10 + 4, 3)
    n_floor, n_side, n_ceiling = 10, 14, 18
    floor_w = -SWEEP_HEIGHT

    def side(sign: float, bulge_fn: Callable[[float], float], s: float, w_top: float) -> list[tuple[float, float]]:
        half = lab.width(s) / 2
        b = lab.side_bulge * lab.bulge_scale(s) * (0.35 + 0.65 * bulge_fn(s))  # mostly outward, sometimes inward
        ws = np.linspace(floor_w, w_top, n_side)
        frac = (ws - floor_w) / (w_top - floor_w)
        kink = 1 - np.abs(2 * frac - 1)  # a panel joint at mid-height: nonsmooth
        return [(sign * (half + b * k), w) for k, w in zip(kink, ws, strict=True)]

    def profile(s: float) -> np.ndarray:
        top = floor_w + lab.height(s)
        half = lab.width(s) / 2
        r = side(-1.0, right, s, top)  # right side (u < 0), floor to ceiling
        left_side = side(1.0, left, s, top)[::-1]  # left side, ceiling to floor
        us = np.linspace(r[-1][0], left_side[0][0], n_ceiling + 2)[1:-1]
        ceiling = [(u, top + lab.ceiling_bumps * (0.6 * ceil(s + 0.7 * u) + 0.4 * ceil_shape(3 * u / max(half, 0.1)))
                    * (1 - (u / (half + 0.3)) ** 2)) for u in us]
        floor = [(u, floor_w) for u in np.linspace(left_side[-1][0], r[0][0], n_floor + 2)[1:-1]]
        return np.array([*r, *ceiling, *left_side, *floor])

    return profile


def _block_mesh(block: Block, plan: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The box as 12 triangles (the entrance is straight, so it is axis-aligned in x)."""
    yc = float(plan(np.array([(block.x0 + block.x1) / 2]))[0])
    x0, x1, y0, y1, z0, z1 = block.x0, block.x1, yc - block.half_width, yc + block.half_width, 0.0, block.height
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int32)
    return v, f


def lab_world(name: str, density: float = DEFAULT_DENSITY, seed: int = 0) -> World:
    """One of the lab tunnels (module docstring)."""
    lab = LAB_TUNNELS[name]
    axis = tm.sample_curve(lambda x: np.stack([x, lab.plan(x), np.full_like(x, SWEEP_HEIGHT)], axis=1),
                           0.0, lab.length, RING_SPACING)
    profile = _profile(lab)
    vertices, triangles = tm.sweep(axis, profile, closed=False, up="gravity")
    if lab.block is not None:
        bv, bf = _block_mesh(lab.block, lab.plan)
        triangles = np.vstack([triangles, bf + vertices.shape[0]])
        vertices = np.vstack([vertices, bv])
    points = tm.sample_surface(vertices, triangles, density, seed=seed)
    s = tm.arc_lengths(axis)
    centre = axis.copy()  # the centre line of the cross-sections: half-way up
    centre[:, 2] = np.array([lab.height(float(si)) / 2 for si in s])
    i = int(np.searchsorted(axis[:, 0], lab.start_x))
    tangent = unit(axis[min(i + 1, axis.shape[0] - 1)] - axis[i])
    side = unit(np.cross([0.0, 0.0, 1.0], tangent))
    start = np.array([axis[i, 0], axis[i, 1], 0.0]) + lab.start_offset * side + [0.0, 0.0, lab.start_height]
    heading = rotate_toward(tangent, -side, lab.start_yaw_error)
    return World(name=lab.name, description=lab.description, points=points, start=start, heading=heading,
                 params=dict(lab.params, takeoff_altitude=lab.start_height), vertices=vertices,
                 triangles=triangles, axis=centre, closed=False, noise=0.0, source="builtin")
