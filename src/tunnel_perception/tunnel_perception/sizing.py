"""Sections sized to the tunnel: the distances D_i and the range follow the measured cross-section.

The paper flies 1.5-2.3 m lab tunnels with sections at D = 1.25 ... 1.75 m and a 5 m range. The
same numbers in a 5 m mine drift put the sections so close that one forward camera sees only a
band of each cross-section, and so far inside the walls' reach that the centroids chase the
nearest wall; a user would retune ``d1``/``d2``/``max_range`` for every tunnel. Here they scale
with the tunnel's radius rho instead, measured on the sections themselves:

- each section O_i with a centroid g_i gives r_i = the median distance of its points from g_i
  (the radius of a circular section; between the half-height and half-width of a drift);
- rho is the median of the r_i, smoothed over ``sizing_time_constant`` seconds and held while a
  junction or an open space is in view (the sections there are not the tunnel's);
- D_1 = ``sizing_d1`` x rho and D_N = D_1 + ``sizing_span`` x rho, with rho limited so that D_1
  stays within [``sizing_d1_min``, ``sizing_d1_max``] (the D_i keep their relative spacing); with
  rho = 1 m that is the paper's 1.25 ... 1.75 m;
- the range covers the corners of the farthest section: max(``max_range``, sqrt(D_N^2 + (2 rho)^2))
  up to ``sizing_range_max`` (the camera's reach).

``section_sizing = fixed`` keeps ``d1``, ``d2`` (or ``distances``) and ``max_range`` as given: the
paper's exact method.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.params import Param, ParamSet, require

SIZING_MODES = ("auto", "fixed")

SIZING_PARAMS = ParamSet(
    "section sizing",
    (
        Param("section_sizing", "fixed", "'auto': D_i and the range follow the measured tunnel radius; 'fixed': d1, "
              "d2 (or distances) and max_range as given (the paper's method)", choices=SIZING_MODES),
        Param("sizing_d1", 1.25, "auto: D_1 = this x the tunnel radius (1 m radius: the paper's 1.25 m)",
              greater_than=0.0),
        Param("sizing_span", 0.5, "auto: D_N - D_1 = this x the tunnel radius", greater_than=0.0),
        Param("sizing_d1_min", 1.0, "auto: D_1 never below this", "m", greater_than=0.0),
        Param("sizing_d1_max", 4.0, "auto: D_1 never above this", "m", greater_than=0.0),
        Param("sizing_range_max", 10.0, "auto: the range never beyond this (the camera's reach)", "m",
              greater_than=0.0),
        Param("sizing_time_constant", 1.0, "auto: the radius estimate is smoothed over this time", "s",
              greater_than=0.0),
    ),
    relations=(
        lambda p: require(p["sizing_d1_max"] >= p["sizing_d1_min"],
                          f"sizing_d1_max ({p['sizing_d1_max']:g}) must be >= sizing_d1_min "
                          f"({p['sizing_d1_min']:g})"),
    ),
)


def section_radius(points: np.ndarray, labels: np.ndarray, min_points: int) -> float | None:
    """The tunnel radius the sections show (their points and section labels): the median over
    sections of the median distance of a section's points from its centroid; None when no section
    has ``min_points`` points."""
    radii = []
    for i in np.unique(labels):
        pts = points[labels == i]
        if len(pts) < min_points:
            continue
        radii.append(float(np.median(np.linalg.norm(pts - pts.mean(axis=0), axis=1))))
    return float(np.median(radii)) if radii else None


@dataclass(frozen=True)
class SectionGeometry:
    """What one cycle slices with: the section distances, the range, and the radius they come from."""

    distances: np.ndarray
    max_range: float
    radius: float | None  # None: fixed sizing, or no measurement yet


class SectionSizer:
    """rho from the sections of each cycle, and the D_i and range that follow (module docstring)."""

    def __init__(self, params: Mapping[str, Any], base_distances: np.ndarray, base_range: float):
        self.p = SIZING_PARAMS.validate(dict(params), allow_unknown=True)
        self.base = np.asarray(base_distances, dtype=float)
        self.base_range = float(base_range)
        self.radius: float | None = None
        self.samples = 0  # cycles folded into the radius
        self._t: float | None = None

    @property
    def auto(self) -> bool:
        return self.p["section_sizing"] == "auto"

    def reset(self) -> None:
        self.radius, self._t, self.samples = None, None, 0

    @property
    def settled(self) -> bool:
        """Enough cycles measured for the radius to size gates by (junctions)."""
        return self.radius is not None and self.samples >= 3

    def geometry(self) -> SectionGeometry:
        """The D_i and range for the next cycle."""
        if not self.auto or self.radius is None:
            return SectionGeometry(self.base, self.base_range, self.radius)
        p = self.p
        # the radius within the bounds D_1 allows: D_1, the span and the range scale together
        rho = min(max(self.radius, p["sizing_d1_min"] / p["sizing_d1"]), p["sizing_d1_max"] / p["sizing_d1"])
        shares = (self.base - self.base[0]) / max(self.base[-1] - self.base[0], 1e-9)  # spacing of the D_i
        distances = p["sizing_d1"] * rho + shares * p["sizing_span"] * rho
        reach = math.hypot(distances[-1], 2.0 * rho)
        max_range = min(max(self.base_range, reach), max(p["sizing_range_max"], self.base_range))
        return SectionGeometry(distances, max_range, rho)

    def update(self, points: np.ndarray, labels: np.ndarray, min_points: int, t: float, hold: bool = False) -> None:
        """Fold this cycle's sections (their points and labels) into rho (unless ``hold``: a junction
        or an open space in view). The radius is measured with fixed sizing too (junctions use it)."""
        if hold:
            self._t = t
            return
        r = section_radius(points, labels, min_points)
        if r is None:
            return
        self.samples += 1
        if self.radius is None or self._t is None:
            self.radius = r
        else:
            a = 1.0 - math.exp(-max(t - self._t, 0.0) / self.p["sizing_time_constant"])
            self.radius += a * (r - self.radius)
        self._t = t
