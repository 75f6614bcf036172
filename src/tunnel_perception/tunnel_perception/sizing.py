"""Sections sized to the tunnel: the nearest cross-sections that are whole, and the range they need.

The paper flies 1.5-2.3 m lab tunnels with sections at D = 1.25 ... 1.75 m and a 5 m range. In a
5 m drift a forward camera (the D435's 58 deg vertical field) sees the roof and the floor of a
cross-section only from more than 1.8 tunnel radii away: sections at 1.25 m hold the floor and a
band of the walls, their gravity centres lie far below the axis, and the vehicle dives. A user
would retune ``d1``/``d2``/``max_range`` for every tunnel. Here the sections move out to where the
cross-section is whole, whatever the tunnel's size and the camera's field of view:

- candidate distances from ``d1`` outwards every ``sizing_step`` metres, up to ``sizing_reach``
  tunnel radii (and the range): the first whose section surrounds the vehicle's heading line
  (no empty angle around it wider than ``sizing_max_gap``) is D_1, and D_N lies at the configured
  spacing from it. The spacing is compressed when the last would lie beyond what W_s holds (the
  local map's radius), or to the last whole section before an incomplete one: a branch's mouth.
  The sections never jump past a mouth (beyond it a crossing's floor and roof, stretching to
  both sides, look like a whole section, and its gravity centre lies in the crossing). The local
  map fills the near sections with walls seen from farther back, so in flight D_1 comes back to
  ``d1``; at the start, or from one frame, it lies where the camera sees the whole ring;
- D_1 moves out at once (an incomplete section is never used) and back in by at most
  ``sizing_step`` a cycle (no jumps of the goal);
- the tunnel radius rho (the median distance of a whole section's points from its centre,
  smoothed over ``sizing_time_constant``; sections with a gap over :data:`RADIUS_MAX_GAP` do not
  count) sizes the reach of
  the ladder, the junction gate (:mod:`tunnel_perception.junctions`) and the range:
  max(``max_range``, the distance to the corners of the farthest section) up to
  ``sizing_range_max``;
- no whole section anywhere (a tunnel's open end, an open space): the configured distances, and
  step 9 or the junction policy decides.

``section_sizing = fixed`` keeps ``d1``, ``d2`` (or ``distances``) and ``max_range`` as given: the
paper's exact method.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.params import Param, ParamSet
from tunnel_perception.junctions import largest_gap
from tunnel_perception.robust import angular_centroids
from tunnel_perception.sections import Sections, extract_sections

SIZING_MODES = ("auto", "fixed")

SIZING_PARAMS = ParamSet(
    "section sizing",
    (
        Param("section_sizing", "auto", "'auto': the sections move out to the nearest whole cross-section and the "
              "range follows the tunnel radius; 'fixed': d1, d2 (or distances) and max_range as given (the paper's "
              "method)", choices=SIZING_MODES),
        Param("sizing_max_gap", 60.0, "auto: a section is whole when no angle around the heading line wider than "
              "this is empty of its points", "deg", greater_than=0.0, less_than=180.0),
        Param("sizing_step", 0.25, "auto: candidate section distances every this much from d1", "m", greater_than=0.0),
        Param("sizing_reach", 3.0, "auto: candidate distances up to this many tunnel radii", greater_than=0.0),
        Param("sizing_range_max", 10.0, "auto: the range never beyond this (the camera's reach)", "m",
              greater_than=0.0),
        Param("sizing_time_constant", 1.0, "the tunnel radius estimate is smoothed over this time", "s",
              greater_than=0.0),
    ),
)


#: The radius is measured on rings seen nearly all round (deg): a ring with a wider gap (a shadow,
#: a bend's oblique cut) may still place the sections, but its centre and its median radius are
#: biased, and the radius sizes the junction gate.
RADIUS_MAX_GAP = 30.0


def section_radius(points: np.ndarray, labels: np.ndarray, min_points: int, heading: np.ndarray | None = None,
                   max_gap: float = 2 * math.pi) -> float | None:
    """The tunnel radius the sections show (their points and section labels, base_link, the vehicle
    at the origin): the median over the whole sections (no empty angle around the heading line wider
    than ``max_gap``, radians) of the median distance of a section's points from its centre (the
    mean of its angular sectors' means); None when no section qualifies."""
    F = np.array([1.0, 0.0, 0.0]) if heading is None else np.asarray(heading, dtype=float)
    radii = []
    for i in np.unique(labels):
        pts = points[labels == i]
        if len(pts) < min_points or largest_gap(pts, np.zeros(3), F) > max_gap + 1e-9:
            continue
        sec = Sections(np.zeros(1), np.zeros((1, 3)), np.zeros(len(pts), dtype=np.int32), pts,
                       np.array([len(pts)]), pts.mean(axis=0, keepdims=True))
        centre = angular_centroids(sec, np.zeros(3), F)[0]
        rel = pts - centre
        rel -= np.outer(rel @ F, F)
        radii.append(float(np.median(np.linalg.norm(rel, axis=1))))
    return float(np.median(radii)) if radii else None


@dataclass(frozen=True)
class SectionGeometry:
    """What one cycle slices with: the section distances, the range, and the radius they come from."""

    distances: np.ndarray
    max_range: float
    radius: float | None  # None: no measurement yet


class SectionSizer:
    """The D_i and range of each cycle, and the tunnel radius (module docstring)."""

    def __init__(self, params: Mapping[str, Any], base_distances: np.ndarray, base_range: float):
        self.p = SIZING_PARAMS.validate(dict(params), allow_unknown=True)
        self.base = np.asarray(base_distances, dtype=float)
        self.base_range = float(base_range)
        self.radius: float | None = None
        self.samples = 0  # cycles folded into the radius
        self.d1 = float(self.base[0])  # the nearest section's distance in use
        self._t: float | None = None

    @property
    def auto(self) -> bool:
        return self.p["section_sizing"] == "auto"

    @property
    def settled(self) -> bool:
        """Enough cycles measured for the radius to size gates by (junctions)."""
        return self.radius is not None and self.samples >= 3

    @property
    def query_range(self) -> float:
        """How far around the vehicle a cycle reads W_s (the candidates and the sections)."""
        return max(self.base_range, self.p["sizing_range_max"]) if self.auto else self.base_range

    def fixed(self) -> SectionGeometry:
        return SectionGeometry(self.base, self.base_range, self.radius)

    def geometry(self, W: np.ndarray, F: np.ndarray, epsilon: float, min_points: int,
                 limit: float | None = None) -> SectionGeometry:
        """The D_i and range for this cycle's W_s (base_link, the vehicle at the origin, heading F);
        ``limit``: no section beyond this distance (what W_s holds: the local map's radius)."""
        if not self.auto:
            return self.fixed()
        p, base = self.p, self.base
        rho = self.radius if self.radius is not None else max(base[-1] - base[0], 1.0)
        far = min(p["sizing_range_max"], limit if limit is not None else math.inf) - epsilon
        far = max(base[0], min(p["sizing_reach"] * rho, far))
        span = float(base[-1] - base[0])
        ladder = np.arange(base[0], far + 1e-9, p["sizing_step"])
        target, last_whole = float(base[0]), None
        if ladder.size:
            sec = extract_sections(W, np.zeros(3), F, ladder, epsilon, p["sizing_range_max"])
            line = np.zeros(3)
            gap = math.radians(p["sizing_max_gap"])
            known: dict[int, bool] = {}

            def whole(i: int) -> bool:  # looked at only when needed: in flight D_1 is the first rung
                if i not in known:
                    known[i] = bool(sec.counts[i] >= min_points and largest_gap(sec.section(i), line, F) <= gap + 1e-9)
                return known[i]

            first = next((i for i in range(ladder.size) if whole(i)), None)
            if first is not None:
                # D_1 at the nearest whole section, D_N at its spacing (compressed to stay within reach),
                # or at the last whole one before an incomplete one: a branch's mouth, which the
                # sections must not jump past (beyond it lie the junction's own sections)
                target = float(ladder[first])
                ahead = np.flatnonzero((ladder > target + 1e-9) & (ladder <= min(target + span, far) + 1e-9))
                gap_at = next((int(j) for j in ahead if not whole(int(j))), None)
                if gap_at is not None and gap_at - 1 > first:
                    last_whole = float(ladder[gap_at - 1])
        # out at once (never an incomplete section), back in one step a cycle (no jumps of the goal)
        self.d1 = target if target >= self.d1 else max(target, self.d1 - p["sizing_step"])
        top = far if last_whole is None else max(min(far, last_whole), self.d1)
        scale = 1.0 if span <= 0 else min(1.0, max(top - self.d1, 0.0) / span)
        distances = self.d1 + (base - base[0]) * scale
        if span > 0 and distances[-1] - distances[0] < 1e-6:  # no room at all: the configured ones
            distances = base.copy()
        reach = math.hypot(distances[-1] + epsilon, 2.0 * rho)
        max_range = min(max(self.base_range, reach), max(p["sizing_range_max"], self.base_range))
        return SectionGeometry(distances, max_range, self.radius)

    def update(self, points: np.ndarray, labels: np.ndarray, min_points: int, t: float, hold: bool = False,
               heading: np.ndarray | None = None) -> None:
        """Fold this cycle's whole sections (their points and labels, around ``heading``) into rho
        (unless ``hold``: a junction or an open space in view). The radius is measured with fixed
        sizing too (junctions use it)."""
        if hold:
            self._t = t
            return
        gap = math.radians(min(RADIUS_MAX_GAP, self.p["sizing_max_gap"]))
        r = section_radius(points, labels, min_points, heading, gap)
        if r is None:
            return
        self.samples += 1
        if self.radius is None or self._t is None:
            self.radius = r
        else:
            a = 1.0 - math.exp(-max(t - self._t, 0.0) / self.p["sizing_time_constant"])
            self.radius += a * (r - self.radius)
        self._t = t
