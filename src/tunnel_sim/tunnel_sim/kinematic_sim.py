"""The paper's Section 4 simulation: law (6) on the kinematic model (1)-(2) in a point-cloud
world, sensing the wall points within d_sensing, optionally through Gaussian noise."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_common.params import Param, ParamSet
from tunnel_navigation.law import MODE_END, NAVIGATION_PARAMS, AxisFollower, kinematic_step
from tunnel_sim.scoring import WallSurface
from tunnel_sim.sensing import SENSING_MODES, LineOfSight, SlabIndex
from tunnel_sim.worlds import World

NOISE_SPAN = 4.0  # noise is drawn for points within epsilon + 4 sigma of a section plane

KINEMATIC_PARAMS = NAVIGATION_PARAMS.merged(ParamSet("kinematic sensing", (
    Param("sensing", "visible", "wall points the vehicle senses: 'visible' (line of sight within d_sensing) "
          "or 'range' (every point within d_sensing, the paper's literal W_s)", choices=SENSING_MODES),
)), name="kinematic")


@dataclass
class FlightLog:
    """Per-cycle record of a simulated flight (world frame)."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    vel: list[np.ndarray] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    h: list[float] = field(default_factory=list)
    perceived: list[float] = field(default_factory=list)  # distance to the nearest sensed point
    g1: list[np.ndarray] = field(default_factory=list)
    g2: list[np.ndarray] = field(default_factory=list)
    stop_reason: str = ""
    wall_clock_s: float = 0.0

    def arrays(self) -> dict[str, np.ndarray]:
        nan3 = np.full(3, np.nan)
        return {
            "t": np.asarray(self.t), "pos": np.asarray(self.pos).reshape(-1, 3),
            "vel": np.asarray(self.vel).reshape(-1, 3), "mode": np.asarray(self.mode),
            "h": np.asarray(self.h), "perceived": np.asarray(self.perceived),
            "g1": np.array([nan3 if g is None else g for g in self.g1]).reshape(-1, 3),
            "g2": np.array([nan3 if g is None else g for g in self.g2]).reshape(-1, 3),
        }

    def truncate(self, n: int) -> None:
        for name in ("t", "pos", "vel", "mode", "h", "perceived", "g1", "g2"):
            del getattr(self, name)[n:]


def fly_kinematic(world: World, params: dict[str, Any], duration: float, noise: float = 0.0,
                  seed: int = 0, surface: WallSurface | None = None,
                  on_sample: Callable[[float, np.ndarray, np.ndarray, str], None] | None = None) -> FlightLog:
    """Fly law (6) from the world's start for at most ``duration`` seconds.

    Stops when the law terminates (empty sections for k cycles: the tunnel's end) or when the
    duration is reached. Collisions are judged afterwards against the true surface
    (see :func:`tunnel_sim.run.score_flight`)."""
    rng = np.random.default_rng(seed)
    follower = AxisFollower(params, world.heading)
    p = follower.p
    surface = surface or WallSurface(world)
    pts = world.points
    index = SlabIndex(pts)
    sight = LineOfSight(surface) if params.get("sensing", "visible") == "visible" else None
    c = np.asarray(world.start, dtype=float).copy()
    margin = p["epsilon"] + (NOISE_SPAN * noise if noise > 0 else 0.0)
    log = FlightLog()
    n_steps = int(math.floor(duration / p["delta"] + 1e-9))
    t0 = time.perf_counter()
    log.stop_reason = f"duration {duration:g} s reached"
    for k in range(n_steps + 1):
        t = k * p["delta"]
        idx = index.candidates(c, follower.heading, follower.section_distances, margin, p["d_sensing"])
        sensed = np.take(pts, idx, axis=0)
        if sight is not None:
            sensed = sensed[sight.visible(c, sensed)]
        if noise > 0:
            sensed = sensed + rng.normal(0.0, noise, sensed.shape)
        step = follower.step(c, sensed)
        log.t.append(t)
        log.pos.append(c.copy())
        log.vel.append(step.V.copy() if step.mode != MODE_END else np.zeros(3))
        log.mode.append(step.mode)
        log.h.append(step.h)
        log.g1.append(step.g1)
        log.g2.append(step.g2)
        log.perceived.append(_perceived_distance(surface, c, noise, rng) if noise > 0 else np.nan)
        if on_sample is not None:
            on_sample(t, c, step.V, step.mode)
        if step.terminated:
            log.stop_reason = (f"terminated: a section was empty for {p['k_terminate']} cycles "
                               "(end of the tunnel or out of sensing range)")
            break
        c = kinematic_step(c, step.V, p["delta"])
    log.wall_clock_s = time.perf_counter() - t0
    return log


def _perceived_distance(surface: WallSurface, c: np.ndarray, noise: float, rng: np.random.Generator) -> float:
    """Distance from c to the nearest wall point the vehicle perceives through noise (Fig. 7's
    'noisy' curve), from the 24 nearest true points perturbed as the sensor would."""
    near = surface.nearest_points(c, 24)
    near = near + rng.normal(0.0, noise, near.shape)
    return float(np.min(np.linalg.norm(near - c, axis=1)))
