"""The navigation law (6) on the kinematic model (1)-(2) (paper Sections 2-4).

One cycle, at t = k delta:
  F = V_{k-1} / ||V_{k-1}||                                   (7)
  O_i = c + D_i F, i = 1, 2                                   (8)
  O_i = wall points within d_sensing and within epsilon of the plane through O_i, normal F (10)
  G1, G2 = centroids;  A = G2 - G1;  h = distance from c to the line G1G2
  V_k = v A/||A||   if h <  R - 2 eps0   (M1: fly along the axis estimate)
  V_k = B           if h >= R - 2 eps0   (M2: ||B|| = v, angle(B, A) = beta0)   (6)
with eps0 = v delta. B is turned from A *toward the line G1G2*, in the plane that contains the
line and c: it is the only choice for which h decreases (Assumption 3.4 and the proof of
Theorem 1 need h to shrink in M2).

Empty sections (an open tunnel end, the sensing range, a hole in the wall): when a section has
fewer than ``min_section_points`` points the law has no A. The vehicle then coasts on V_{k-1}
(mode COAST; the kinematic model cannot stop), a counter i is incremented, and the run
terminates when i reaches ``k_terminate`` -- the rule of step 9 of Section 5.4.2. One full
cycle with both sections resets i to 0.

Junctions (the paper's tunnels do not branch; its Section 3 suggests a third mode M3). At a
cross-cut the section planes also cut the branch's walls far to the side, and their points pull
the centroids into the branch. The *reference line* runs through the last G1 along the axis
direction averaged over the last ``junction_memory`` metres (at the start: through c along V0).
With ``branch_gate`` > 0, a cycle in which more than ``junction_fraction`` of a section's points
lie farther than ``branch_gate`` from the reference line is a junction, and mode M3 flies
straight on: law (6) on the centroids of the points within the gate while their axis stays
within ``junction_turn`` of the reference direction, else on the reference line itself. M3
ends once the sections have been narrow for ``junction_exit`` metres; a junction longer than
``junction_max_length`` (open space, not a tunnel) terminates the run. With 0 the law is the
paper's, and the vehicle may follow a branch. The junction primitives are the real stack's
(:mod:`tunnel_perception.junctions`).

An estimate A that makes an angle of ``max_turn`` (default pi/2) or more with the recent axis
direction (the direction averaged over ``junction_memory`` metres) violates Assumption 3.3 (A is
within beta of the axis tangent) and would turn the vehicle back (a section plane cutting a
tunnel lengthwise does this); such cycles are flown in mode M3 as well.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import angle_between, distance_to_line, unit
from tunnel_common.params import Param, ParamSet, require
from tunnel_perception.junctions import gated_centroids, is_junction, line_plane_intersection
from tunnel_perception.sections import Sections, extract_sections, heading_from_velocity

MODE_M1 = "M1"
MODE_M2 = "M2"
MODE_M3 = "M3"
MODE_COAST = "COAST"
MODE_END = "END"
MODES = (MODE_M1, MODE_M2, MODE_M3, MODE_COAST, MODE_END)

NAVIGATION_PARAMS = ParamSet(
    "navigation",
    (
        Param("v", 1.0, "constant speed v of the kinematic model (1)", "m/s", greater_than=0.0),
        Param("delta", 0.1, "sampling period delta of the control input (2)", "s", greater_than=0.0),
        Param("d1", 1.0, "distance D1 of the first section plane ahead of the vehicle (8)", "m", at_least=0.0),
        Param("d2", 3.0, "distance D2 of the second section plane ahead of the vehicle (8)", "m", greater_than=0.0),
        Param(
            "r",
            1.5,
            "radius R of the safe disc around the axis (Assumption 3.2); law (6) uses M2 when h >= R - 2 v delta",
            "m",
            greater_than=0.0,
        ),
        Param("beta0", math.pi / 4, "angle beta0 between B and A in mode M2 of law (6)", "rad",
              greater_than=0.0, less_than=math.pi / 2),
        Param("alpha", 1.2, "bound alpha on the angle between the initial heading and the axis "
              "(Assumption 3.1); needs beta0 < alpha < pi/2", "rad", greater_than=0.0, less_than=math.pi / 2),
        Param("epsilon", 0.1, "half-thickness epsilon of a section slab (10)", "m", greater_than=0.0),
        Param("d_sensing", 20.0, "sensing range: W_s = wall points within d_sensing of the vehicle", "m",
              greater_than=0.0),
        Param("d_safe", 0.45, "clearance the vehicle must keep from the wall (Definition 3)", "m", greater_than=0.0),
        Param("min_section_points", 3, "a section with fewer points counts as empty", at_least=1),
        Param("k_terminate", 10, "consecutive cycles with an empty section before terminating (step 9 of 5.4.2)",
              at_least=1),
        Param("max_turn", math.pi / 2, "an axis estimate A this far or farther from the recent axis direction "
              "(see junction_memory) is not used (mode M3 instead): the vehicle never turns back on a bad estimate",
              "rad", greater_than=0.0, at_most=math.pi),
        Param("branch_gate", 0.0, "junctions (mode M3, straight on): section points farther than this from the "
              "last axis line mark a junction (0 = off: the paper's law, which may follow a branch)", "m",
              at_least=0.0),
        Param("junction_fraction", 0.05, "share of a section's points beyond branch_gate that makes a junction",
              greater_than=0.0, less_than=1.0),
        Param("junction_memory", 3.0, "the reference line's direction is the axis direction averaged over this "
              "distance travelled", "m", greater_than=0.0),
        Param("junction_exit", 1.0, "mode M3 ends after the sections have been narrow over this distance", "m",
              at_least=0.0),
        Param("junction_turn", 0.35, "in mode M3, gated centroids whose axis turns more than this from the "
              "reference direction are not trusted (the reference line is flown instead)", "rad", greater_than=0.0,
              less_than=math.pi / 2),
        Param("junction_max_length", 20.0, "a junction longer than this (open space) terminates the run", "m",
              greater_than=0.0),
    ),
    relations=(
        lambda p: require(p["d2"] > p["d1"], f"parameter 'd2' = {p['d2']:g} must be greater than d1 = {p['d1']:g}"),
        lambda p: require(
            p["beta0"] < p["alpha"], f"parameter 'beta0' = {p['beta0']:g} must be less than alpha = {p['alpha']:g}"
        ),
        lambda p: require(
            p["r"] > 2 * p["v"] * p["delta"],
            f"parameter 'r' = {p['r']:g} must exceed 2 v delta = {2 * p['v'] * p['delta']:g} "
            "(law (6) would never use mode M1)",
        ),
        lambda p: require(
            p["d2"] <= p["d_sensing"],
            f"parameter 'd2' = {p['d2']:g} must not exceed d_sensing = {p['d_sensing']:g}",
        ),
    ),
)


@dataclass(frozen=True)
class LawDecision:
    """Law (6) for one pair of gravity centres."""

    V: np.ndarray
    mode: str
    h: float


def navigation_law(c: np.ndarray, g1: np.ndarray, g2: np.ndarray, v: float, r: float, beta0: float,
                   delta: float) -> LawDecision:
    """Eq. (6): M1 (along A) when h < R - 2 v delta, else M2 (B at beta0 from A, toward the line G1G2).
    Raises ValueError when G1 == G2 (no axis direction)."""
    A = unit(np.asarray(g2, dtype=float) - np.asarray(g1, dtype=float))
    h, foot = distance_to_line(c, g1, g2)
    if h < r - 2.0 * v * delta:
        return LawDecision(v * A, MODE_M1, h)
    # foot - c is orthogonal to A, so B is exactly beta0 away from A and has norm v.
    n = unit(foot - np.asarray(c, dtype=float))
    return LawDecision(v * (math.cos(beta0) * A + math.sin(beta0) * n), MODE_M2, h)


def kinematic_step(c: np.ndarray, V: np.ndarray, delta: float) -> np.ndarray:
    """Model (1)-(2): c((k+1) delta) = c(k delta) + V_k delta (V held over the period)."""
    return np.asarray(c, dtype=float) + np.asarray(V, dtype=float) * delta


@dataclass(frozen=True)
class FollowerStep:
    """The outcome of one cycle of :class:`AxisFollower`."""

    V: np.ndarray  # the input V_k to hold over [k delta, (k+1) delta)
    mode: str  # M1, M2, COAST or END
    heading: np.ndarray  # F of eq. (7) used for the sections
    g1: np.ndarray | None
    g2: np.ndarray | None
    h: float  # NaN when there was no axis estimate
    counter: int  # consecutive cycles with an empty section
    sections: Sections

    @property
    def terminated(self) -> bool:
        return self.mode == MODE_END


class AxisFollower:
    """Law (6) applied cycle after cycle, with the empty-section counter (module docstring)."""

    def __init__(self, params: Mapping[str, Any], V0: np.ndarray):
        self.p = NAVIGATION_PARAMS.validate(params, allow_unknown=True)
        self.V = self.p["v"] * unit(V0)
        self.counter = 0
        self.reference = (np.zeros(3), unit(V0))  # point and direction of the reference axis line
        self._reference_from_start = True
        self.junction_cycles = 0  # cycles since the junction began (0: not in a junction)
        self.narrow_cycles = 0  # consecutive narrow cycles inside a junction

    @property
    def heading(self) -> np.ndarray:
        return heading_from_velocity(self.V)

    @property
    def section_distances(self) -> list[float]:
        return [self.p["d1"], self.p["d2"]]

    def step(self, c: np.ndarray, wall_points: np.ndarray) -> FollowerStep:
        p = self.p
        F = self.heading
        if self._reference_from_start:
            self.reference = (np.asarray(c, dtype=float).copy(), unit(self.V))
            self._reference_from_start = False
        sec = extract_sections(wall_points, c, F, self.section_distances, p["epsilon"], p["d_sensing"])
        if np.any(sec.counts < p["min_section_points"]):
            self.counter += 1
            mode = MODE_END if self.counter >= p["k_terminate"] else MODE_COAST
            return FollowerStep(self.V.copy(), mode, F, None, None, math.nan, self.counter, sec)
        g1, g2 = sec.centroids
        wide = p["branch_gate"] > 0 and is_junction(sec, *self.reference, p["branch_gate"], p["junction_fraction"])
        usable = bool(np.linalg.norm(g2 - g1) > 1e-9) and angle_between(g2 - g1, self.reference[1]) < p["max_turn"]
        if wide or not usable:
            self.narrow_cycles = 0
        elif self.junction_cycles:
            self.narrow_cycles += 1
        self.counter = 0
        leaving = self.junction_cycles and self.narrow_cycles * p["v"] * p["delta"] < p["junction_exit"]
        if not usable or wide or leaving:
            return self._fly_reference(c, F, sec)
        self.junction_cycles = 0
        d = navigation_law(c, g1, g2, p["v"], p["r"], p["beta0"], p["delta"])
        self.V = d.V
        # the reference direction is the axis direction averaged over the last junction_memory metres
        a = min(1.0, p["v"] * p["delta"] / p["junction_memory"])
        self.reference = (g1, unit((1 - a) * self.reference[1] + a * unit(g2 - g1)))
        return FollowerStep(d.V, d.mode, F, g1, g2, d.h, 0, sec)

    def _fly_reference(self, c: np.ndarray, F: np.ndarray, sec: Sections) -> FollowerStep:
        """Mode M3, straight on through a junction or a stretch of unusable estimates: law (6) on
        the centroids of the section points within branch_gate of the reference line when their
        axis stays within junction_turn of the reference direction, else on the reference line
        itself (G1 where it crosses the first plane, G2 = G1 + (d2 - d1) along it)."""
        p = self.p
        self.junction_cycles += 1
        if self.junction_cycles * p["v"] * p["delta"] > p["junction_max_length"]:
            return FollowerStep(self.V.copy(), MODE_END, F, None, None, math.nan, 0, sec)
        point, direction = self.reference
        g1, g2 = gated_centroids(sec, point, direction, p["branch_gate"], p["min_section_points"])
        if g1 is None or angle_between(g2 - g1, direction) >= p["junction_turn"]:
            g1 = line_plane_intersection(point, direction, sec.origins[0], F)
            g2 = g1 + (p["d2"] - p["d1"]) * direction
        d = navigation_law(c, g1, g2, p["v"], p["r"], p["beta0"], p["delta"])
        self.V = d.V
        return FollowerStep(d.V, MODE_M3, F, g1, g2, d.h, 0, sec)


def heading_within_alpha(heading: np.ndarray, axis_tangent: np.ndarray, alpha: float) -> bool:
    """Assumption 3.1: the initial heading estimate is less than alpha away from the axis tangent."""
    return angle_between(heading, axis_tangent) < alpha
