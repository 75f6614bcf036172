"""Junctions and open spaces: mode M3 for perception (the paper's Section 3 suggests a third mode).

At a cross-cut the section planes also cut the branch's walls far to the side, and their points
pull the gravity centres into the branch; in an open space (a chamber larger than the tunnel) the
sections are no tunnel's at all. The kinematic law (:class:`tunnel_navigation.law.AxisFollower`)
and the real stack (:class:`RoutePolicy`, run by :class:`tunnel_perception.core.PerceptionCore`)
share the primitives here:

- the *reference line* runs through the last G1 along the axis direction averaged over the last
  ``junction_memory`` metres; a G1 pulled more than :data:`PULL` radii off it at once (a mouth
  coming into view) does not move it, unless it stays off for ``junction_memory`` metres;
- a cycle in which more than ``junction_fraction`` of a section's points lie farther than the
  gate from the reference line is a junction (:func:`is_junction`; the real stack measures from
  each section's own tunnel line, recentred on its points near the reference line, and on the
  nearest section, so that a bend is no junction: :func:`is_recentred_junction`); the gate is in
  the least tunnel radius measured over the last :data:`GATE_MEMORY` radii of travel, since a
  branch's mouth widens the measured radius (and a gate in it) before the branch's walls pass it;
- straight on (M3): the sections are restricted to the corridor within the gate of the reference
  line (:func:`gated_centroids`); a section whose corridor points do not surround the line (less
  than ``open_coverage`` of the directions around it: an X junction's missing side walls, a
  chamber) is replaced by the line's own point in that plane (:func:`line_plane_intersection`),
  unless that lies beyond the range W_s was read to (a line nearly parallel to the plane);
- a straight corridor whose path meets a wall (step 8 finds none clear: a mitred bend's far wall
  looked like a branch) makes the junction a *bend* (:meth:`RoutePolicy.corridor_closed`): the
  sections' own centroids are followed;
- M3 ends once the sections have been narrow over ``junction_exit`` (tunnel radii of travel);
- a junction longer than ``junction_max_length`` radii, or corridors without a surrounding wall
  over ``open_length`` radii, is an open space: the mission ends (as step 9 does).

:class:`RoutePolicy` adds the route: ``straight`` (the default at every junction), ``left`` or
``right`` for the next junctions, in order. A turn waits until the vehicle is abreast of the
branch's centre (its wide points' mean position along the reference line, less ``turn_lead``
radii) and the sections have swept past its mouth, then slices along the branch direction (the
sections' heading F is the horizontal direction from the reference line to the branch's wide
points) until the vehicle flies along it; the branch is then the tunnel.

Sizes are in tunnel radii (rho, :mod:`tunnel_perception.sizing`), so a lab tunnel and a mine
drift need no retuning.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_common.geometry import angle_between, axes_across, cross, unit
from tunnel_common.params import Param, ParamSet
from tunnel_perception import kernels
from tunnel_perception.robust import angular_centroids
from tunnel_perception.sections import Sections

ROUTES = ("straight", "left", "right")
#: The gate's radius is the least measured over the last this many (gate) radii of travel: a mouth
#: opens over the branch's width / sin(its angle), 4 radii for a branch as wide as the tunnel at 30 deg.
GATE_MEMORY = 4.0
#: The radii of GATE_MEMORY are kept one per this much travel (m): bounded while hovering.
RADIUS_BUCKET = 0.1
#: A G1 farther than this many radii off the reference line's point in its plane is pulled.
PULL = 0.25
#: The probe sections reach this many junction gates to the side of the vehicle.
PROBE_REACH = 1.5
UP = np.array([0.0, 0.0, 1.0])

JUNCTION_PARAMS = ParamSet(
    "junctions",
    (
        Param("junctions", True, "detect junctions and open spaces and follow the route through them (mode M3); "
              "false: the paper's algorithm, which may follow a branch"),
        Param("route", [], "what to do at the next junctions, in order: straight, left or right (empty: straight on at "
              "every junction); /perception/route replaces it in flight", strings=True),
        Param("junction_gate", 2.2, "section points farther than this many tunnel radii (the least measured over "
              "the last 4 radii of travel) from the axis line mark a junction", greater_than=1.0),
        Param("junction_fraction", 0.1, "share of a section's points beyond the gate that makes a junction",
              greater_than=0.0, less_than=1.0),
        Param("junction_memory", 3.0, "the reference direction is the axis direction averaged over this distance "
              "travelled", "m", greater_than=0.0),
        Param("junction_exit", 1.0, "M3 ends after the sections have been narrow over this many tunnel radii of "
              "travel", at_least=0.0),
        Param("junction_max_length", 8.0, "a junction longer than this many tunnel radii of travel is an open space: "
              "the mission ends", greater_than=0.0),
        Param("open_coverage", 0.4, "in a junction, corridor points around less than this share of the directions "
              "around the axis line are no tunnel wall (an open side, a chamber)", greater_than=0.0, less_than=1.0),
        Param("open_length", 2.0, "corridors without a surrounding wall over this many tunnel radii of travel: an "
              "open space, the mission ends", greater_than=0.0),
        Param("turn_lead", 0.3, "a turn starts this many tunnel radii before the vehicle is abreast of the branch's "
              "centre", at_least=0.0),
    ),
)


# --- primitives (shared with the kinematic law) -----------------------------------------------

def off_line_sq(points: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Squared distance of each point from the line (point, unit direction)."""
    rel = np.asarray(points, dtype=float) - point
    return np.einsum("ij,ij->i", rel, rel) - (rel @ direction) ** 2


def is_junction(sec: Sections, point: np.ndarray, direction: np.ndarray, gate: float, fraction: float) -> bool:
    """True when more than ``fraction`` of a section's points lie farther than ``gate`` from the
    reference line (point, unit direction): a branch's walls seen far to the side."""
    wide = off_line_sq(sec.points, point, direction) > gate * gate
    n_wide = np.bincount(sec.labels[wide], minlength=sec.counts.size)
    return bool(np.any(n_wide > fraction * sec.counts))


def wide_points(sec: Sections, point: np.ndarray, direction: np.ndarray, gate: float) -> np.ndarray:
    """Which section points lie farther than ``gate`` from their section's centre, in the section's
    plane: the centre of that section's points within the gate of the reference line (point,
    direction; all its points when none is). Measured so, a bend (the ring shifted, cut obliquely,
    the reference direction lagging) shows no wide points where a branch (points far beyond the
    ring) does."""
    wide = np.zeros(len(sec.points), dtype=bool)
    near = off_line_sq(sec.points, point, direction) <= gate * gate
    normal = sec.origins[-1] - sec.origins[0] if sec.counts.size > 1 else direction
    normal = unit(normal) if np.linalg.norm(normal) > 1e-9 else direction
    end = 0
    for n in sec.counts.tolist():  # the points are grouped by section, in section order
        start, end = end, end + n
        if n == 0:
            continue
        pts, inside = sec.points[start:end], near[start:end]
        centre = (pts[inside] if inside.any() else pts).mean(axis=0)
        wide[start:end] = off_line_sq(pts, centre, normal) > gate * gate
    return wide


def junction_sections(sec: Sections, wide: np.ndarray, fraction: float) -> np.ndarray:
    """Per section, whether more than ``fraction`` of its points are ``wide`` (:func:`wide_points`)."""
    n_wide = np.bincount(sec.labels[wide], minlength=sec.counts.size)
    return n_wide > fraction * sec.counts


def is_recentred_junction(sec: Sections, point: np.ndarray, direction: np.ndarray, gate: float,
                          fraction: float, nearest_only: bool = True) -> bool:
    """:func:`is_junction` against each section's own tunnel line (:func:`wide_points`), on the
    nearest section only by default: a far plane cuts a bend so obliquely that its ring stretches
    past the gate, the nearest one meets a branch all the same (a little later)."""
    over = junction_sections(sec, wide_points(sec, point, direction, gate), fraction)
    return bool(over[0] if nearest_only else np.any(over))


def gated_centroids(sec: Sections, point: np.ndarray, direction: np.ndarray, gate: float,
                    min_points: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Centroids of the first and last sections using only the points within ``gate`` of the
    reference line (None when either has fewer than ``min_points`` such points, or gate is 0)."""
    if gate <= 0:
        return None, None
    keep = off_line_sq(sec.points, point, direction) <= gate * gate
    out = []
    for i in (0, sec.counts.size - 1):
        sel = keep & (sec.labels == i)
        if np.count_nonzero(sel) < min_points:
            return None, None
        out.append(sec.points[sel].mean(axis=0))
    return out[0], out[1]


def line_plane_intersection(point: np.ndarray, direction: np.ndarray, origin: np.ndarray,
                            normal: np.ndarray) -> np.ndarray:
    """Where the line (point, direction) crosses the plane through origin with the given normal;
    the line's point nearest the origin when they are parallel."""
    denom = float(np.dot(direction, normal))
    if abs(denom) < 1e-9:
        return point + np.dot(origin - point, direction) * direction
    return point + (float(np.dot(origin - point, normal)) / denom) * direction


def angles_around(points: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Angle (radians, -pi..pi) of each point around the line (point, direction), from an axis
    across the line and level (or across it and x when the line is near vertical)."""
    rel = np.asarray(points, dtype=float) - point
    e1, e2 = axes_across(direction)
    return np.arctan2(rel @ e2, rel @ e1)


def angular_coverage(points: np.ndarray, point: np.ndarray, direction: np.ndarray, bins: int = 12,
                     share: float = 0.25) -> float:
    """Share of ``bins`` equal sectors around the line (point, direction) that hold a fair share of
    the points (at least ``share`` of an even spread's, so a few stray points fill no sector): ~1
    for the walls of a tunnel seen all round, ~1/4 for a floor alone."""
    if len(points) == 0:
        return 0.0
    a = angles_around(points, point, direction)
    counts = np.bincount(np.floor((a + math.pi) / (2 * math.pi) * bins).astype(int) % bins, minlength=bins)
    return float(np.count_nonzero(counts >= max(1.0, share * len(points) / bins))) / bins


def largest_gap(points: np.ndarray, point: np.ndarray, direction: np.ndarray, bins: int = 72) -> float:
    """The widest empty angle (radians) around the line (point, direction) among the points, in
    steps of 2 pi / bins: 0 for a tunnel's walls seen all round, ~pi/2 where a branch leaves or
    the roof was never seen, 2 pi without points (compiled: :func:`kernels.largest_empty_run`)."""
    if len(points) == 0:
        return 2 * math.pi
    e1, e2 = axes_across(direction)
    run = kernels.largest_empty_run(np.ascontiguousarray(points, dtype=np.float64),
                                    np.asarray(point, dtype=np.float64).reshape(3), e1, e2, bins)
    return run * 2 * math.pi / bins


# --- the route policy of the real stack -------------------------------------------------------

@dataclass(frozen=True)
class RouteState:
    """What the policy is doing (for the junction topic and the status)."""

    mode: str  # "tunnel", "junction" (M3 straight), "bend" (its corridor closed), "approach" (M3, a turn
    # pending), "turn", "open"
    route: str  # what is done at the current (or the next) junction
    junctions: int  # junctions met so far
    openings: tuple[str, ...] = ()  # sides of the current junction with a branch: "left", "right"
    branch: np.ndarray | None = None  # map: the branch direction taken by a turn

    def describe(self) -> str:
        text = f"{self.mode}: {self.route}"
        if self.openings:
            text += f" (openings {', '.join(self.openings)})"
        return text + f", junctions {self.junctions}"


@dataclass
class _Junction:
    route: str
    start_s: float  # travel at entry
    narrow_since: float | None = None  # travel when the sections became narrow again
    open_since: float | None = None  # travel when the corridors lost their surrounding wall
    sums: dict[str, np.ndarray] = field(default_factory=dict)  # side -> sum of its wide points so far (map)
    counts: dict[str, int] = field(default_factory=dict)
    near: set[str] = field(default_factory=set)  # sides with wide points in this cycle's nearest section
    queued: bool = False  # the route came from the queue (a bend gives it back)
    closed: bool = False  # the straight corridor met a wall: a bend, the tunnel's own sections are followed

    @property
    def openings(self) -> dict[str, np.ndarray]:
        """Side -> the mean of every wide point seen on it in this junction (map): the sections
        sweep across the branch's mouth, so this is its centre along the axis."""
        return {k: self.sums[k] / self.counts[k] for k in self.sums}


def _angular_centre(points: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The corridor points' centre as step 4 takes it (:func:`tunnel_perception.robust.angular_centroids`)."""
    one = Sections(np.zeros(1), np.zeros((1, 3)), np.zeros(len(points), dtype=np.int32), points,
                   np.array([len(points)]), points.mean(axis=0, keepdims=True))
    return angular_centroids(one, np.zeros(3), F)[0]


def _to_body(R: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return R.T @ (np.asarray(p, dtype=float) - t)


class RoutePolicy:
    """Junction detection, M3 straight on, turns into branches, open spaces (module docstring).

    Each cycle: :meth:`begin` with the cycle's pose (map <- base_link) and the travel so far
    (the heading it returns overrides F during a turn); :meth:`observe` on probe sections at the
    configured near distances detects and tracks junctions; :meth:`select` on the estimate's
    sections and centroids (base_link) returns the ones to estimate from; :meth:`accept` with the
    cycle's G1, G2 (base_link) keeps the reference line. ``ended``: an open space ends the mission."""

    def __init__(self, params: Mapping[str, Any]):
        self.p = JUNCTION_PARAMS.validate(dict(params), allow_unknown=True)
        self.queue: list[str] = [self._route(r) for r in self.p["route"]]
        self.reference: tuple[np.ndarray, np.ndarray] | None = None  # map: point, unit direction
        self.junction: _Junction | None = None
        self.turn: tuple[np.ndarray, np.ndarray] | None = None  # map: start point, branch direction
        self.count = 0
        self.ended: str | None = None
        self._pose: tuple[np.ndarray, np.ndarray] = (np.eye(3), np.zeros(3))
        self._s = 0.0
        self._ref_s = 0.0  # travel at the reference line's last update
        self._wide_ahead = False  # this cycle's farther sections show a branch
        self._radius = 1.0
        self._radii: list[tuple[float, float]] = []  # (travel, radius) over the last GATE_MEMORY radii

    @staticmethod
    def _route(text: str) -> str:
        r = str(text).strip().lower()
        if r not in ROUTES:
            raise ValueError(f"route '{text}' must be one of {', '.join(ROUTES)}")
        return r

    def set_route(self, routes: Sequence[str]) -> None:
        """Replace the routes of the next junctions (the current one keeps its choice)."""
        self.queue = [self._route(r) for r in routes]

    @property
    def state(self) -> RouteState:
        j = self.junction
        if self.ended:
            mode = "open"
        elif self.turn is not None:
            mode = "turn"
        elif j is not None:
            mode = "approach" if j.route != "straight" else "bend" if j.closed else "junction"
        else:
            mode = "tunnel"
        route = j.route if j is not None else (self.queue[0] if self.queue else "straight")
        branch = self.turn[1] if self.turn is not None else None
        return RouteState(mode, route, self.count, tuple(sorted(j.openings)) if j else (), branch)

    # --- per cycle ---------------------------------------------------------------------------

    def begin(self, R: np.ndarray, t: np.ndarray, travelled: float, radius: float | None) -> np.ndarray | None:
        """Start a cycle at the pose (R, t) after ``travelled`` metres; the heading F (base_link)
        to slice with during a turn, else None (the vehicle's own heading)."""
        self._pose = (np.asarray(R, dtype=float), np.asarray(t, dtype=float))
        self._s = float(travelled)
        if radius is not None:
            # a mouth in the sections widens the measured radius before its walls pass the gate
            radii = [(s, r) for s, r in self._radii if self._s - s <= GATE_MEMORY * self._radius]
            if radii and self._s - radii[-1][0] < RADIUS_BUCKET:  # one entry a bucket: bounded while hovering
                radii[-1] = (radii[-1][0], min(radii[-1][1], float(radius)))
            else:
                radii.append((self._s, float(radius)))
            self._radii = radii
            self._radius = min(r for _, r in radii)
        if self.turn is None:
            return None
        return R.T @ self.turn[1]

    def probe_range(self, farthest: float, epsilon: float) -> float:
        """How far from the vehicle the probe sections (at distances up to ``farthest``) must reach:
        :data:`PROBE_REACH` gates to the side, so that a branch's walls beyond the gate are in them
        (the estimate's range, 2 radii to the side, ends barely past the gate)."""
        return math.hypot(farthest + epsilon, PROBE_REACH * self.p["junction_gate"] * self._radius)

    def _lines(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The reference line in base_link (the branch's during a turn) and the gate."""
        R, t = self._pose
        point, direction = self._reference_body()
        if self.turn is not None:
            start, b = self.turn
            point, direction = _to_body(R, t, start), R.T @ b
        return point, direction, self.p["junction_gate"] * self._radius

    def observe(self, probe: Sections) -> None:
        """Junction detection and tracking on this cycle's *probe* sections (base_link): the
        configured near distances, whatever the estimate's sections are (far ones cut a bend so
        obliquely that its ring stretches past any gate; near ones meet a branch all the same)."""
        if not self.p["junctions"] or self.reference is None or self.ended:
            return
        point, direction, gate = self._lines()
        wide = wide_points(probe, point, direction, gate)
        over = junction_sections(probe, wide, self.p["junction_fraction"])  # :func:`is_recentred_junction`
        # a branch already in the farther probe sections: the reference line must not follow their pull
        self._wide_ahead = bool(np.any(over))
        self._track(bool(over[0]), probe, point, direction, wide)

    def select(self, sec: Sections, g: np.ndarray, min_points: int, reach: float = math.inf) -> np.ndarray:
        """The centroids to estimate from (N, 3; NaN: none) given this cycle's sections and their
        centroids g, both in base_link: in a junction (straight on) the corridor's (mode M3).
        ``reach``: the range W_s was read to; no point is placed beyond it (nothing seen there)."""
        if not self.p["junctions"] or self.reference is None or self.ended:
            return g
        if self.junction is None or self.turn is not None or self.junction.closed:
            return g
        point, direction, gate = self._lines()
        return self._corridor(sec, point, direction, gate, min_points, reach)

    def accept(self, g1: np.ndarray | None, g2: np.ndarray | None) -> None:
        """This cycle's G1, G2 (base_link; None when invalid): the reference line follows them in the
        tunnel (not in a junction, where they come from the line itself)."""
        if g1 is None or g2 is None:
            return
        R, t = self._pose
        g1m, dm = R @ g1 + t, unit(R @ (np.asarray(g2) - np.asarray(g1)))
        if self.turn is not None:
            b = self.turn[1]
            if angle_between(dm, b) < math.radians(25.0) and self.junction is None:
                self.turn = None  # flying along the branch: it is the tunnel now
                self.reference = (g1m, dm)
            return
        closed = self.junction is not None and self.junction.closed
        if not closed and (self.junction is not None or self._wide_ahead):
            return
        if self.reference is None:
            self.reference = (g1m, dm)
            self._ref_s = self._s
            return
        point, direction = self.reference
        off = (g1m - point) - float((g1m - point) @ direction) * direction
        pulled = not closed and float(np.linalg.norm(off)) > PULL * self._radius
        if pulled and self._s - self._ref_s < self.p["junction_memory"]:
            return  # pulled sideways at once (a mouth coming into view); a sharp bend's next leg stays off
        a = min(1.0, max(self._s - self._ref_s, 0.0) / self.p["junction_memory"])
        self._ref_s = self._s
        if angle_between(dm, direction) < math.pi / 2:
            self.reference = (g1m, unit((1 - a) * direction + a * dm))

    def corridor_closed(self) -> None:
        """This cycle's straight corridor met a wall (step 8 found no clear path along it, and the
        estimate came from the sections' own centroids): there is no way on straight, so the
        "junction" is a sharp bend (its corner's far wall is what looked wide). Its sections are
        followed, the reference line follows them, and a straight-on route from the queue is given
        back for the next junction. A pending turn keeps its route."""
        j = self.junction
        if j is None or j.closed or self.turn is not None:
            return
        j.closed = True
        j.open_since = None  # its corridors are no longer looked at
        if j.route == "straight":
            self.count -= 1
            if j.queued:
                self.queue.insert(0, "straight")

    def seed(self, R: np.ndarray, t: np.ndarray, forward_body: np.ndarray) -> None:
        """Before the first estimate: the reference line through the vehicle along ``forward_body``."""
        if self.reference is None:
            self.reference = (np.asarray(t, dtype=float).copy(), unit(np.asarray(R) @ forward_body))
            self._ref_s = self._s

    # --- internals ---------------------------------------------------------------------------

    def _reference_body(self) -> tuple[np.ndarray, np.ndarray]:
        R, t = self._pose
        point, direction = self.reference
        return _to_body(R, t, point), R.T @ direction

    def _track(self, wide: bool, sec: Sections, point: np.ndarray, direction: np.ndarray,
               wide_mask: np.ndarray) -> None:
        p, rho, s = self.p, self._radius, self._s
        j = self.junction
        if wide and j is None:
            self.count += 1
            queued = bool(self.queue)
            route = self.queue.pop(0) if queued else "straight"
            j = self.junction = _Junction(route, s, queued=queued)
        if j is None:
            return
        j.near = set()
        if wide:
            j.narrow_since = None
            self._openings(sec, point, direction, wide_mask)
        elif j.narrow_since is None:
            j.narrow_since = s
        if j.narrow_since is not None and s - j.narrow_since >= p["junction_exit"] * rho:
            self.junction = None  # narrow again: the tunnel goes on
            return
        if s - j.start_s > p["junction_max_length"] * rho:
            self.ended = f"a junction longer than {p['junction_max_length']:g} tunnel radii: an open space"
        elif j.open_since is not None and s - j.open_since > p["open_length"] * rho:
            self.ended = "no tunnel wall around the axis: an open space larger than the tunnel"
        if j.route != "straight" and self.turn is None:
            self._maybe_turn(j, rho)

    def _openings(self, sec: Sections, point: np.ndarray, direction: np.ndarray, wide: np.ndarray) -> None:
        """The sides of the reference line with wide points (:func:`wide_points`): their running sum
        (map), and whether the nearest section still shows them."""
        R, t = self._pose
        j = self.junction
        if not np.any(wide):
            return
        wide = wide & (sec.labels == 0)  # the nearest section sweeps across the branch's mouth
        if not np.any(wide):
            return
        pts, labels = sec.points[wide], sec.labels[wide]
        left = unit(cross(R.T @ UP, direction))
        side = (pts - point) @ left
        for name, sel in (("left", side > 0), ("right", side < 0)):
            n = int(np.count_nonzero(sel))
            if n >= max(3, int(0.02 * len(sec.points))):
                j.sums[name] = j.sums.get(name, np.zeros(3)) + R @ pts[sel].sum(axis=0) + n * t
                j.counts[name] = j.counts.get(name, 0) + n
                if np.any(labels[sel] == 0):
                    j.near.add(name)

    def _maybe_turn(self, j: _Junction, rho: float) -> None:
        """Turn once the sections have swept past the branch's mouth (the nearest one no longer cuts
        it: its centre is known) and the vehicle is abreast of that centre (less the lead)."""
        centre = j.openings.get(j.route)
        if centre is None or j.route in j.near:
            return
        t = self._pose[1]
        ref_point, ref_dir = self.reference
        along_branch = float(np.dot(centre - ref_point, ref_dir))
        along_vehicle = float(np.dot(t - ref_point, ref_dir))
        if along_vehicle < along_branch - self.p["turn_lead"] * rho:
            return
        foot = ref_point + along_branch * ref_dir
        b = centre - foot
        b = unit(b - np.dot(b, UP) * UP)  # horizontal: a branch leaves sideways
        self.turn = (foot, b)
        self.junction = None  # the branch is followed from here (a new junction may follow)

    def _corridor(self, sec: Sections, point: np.ndarray, direction: np.ndarray, gate: float,
                  min_points: int, reach: float) -> np.ndarray:
        """M3 straight on: per section the centroid of its corridor points when they surround the line,
        else the line's point in the section's plane -- none when that lies beyond ``reach`` of the
        vehicle (a line nearly parallel to the plane meets it far off, where W_s holds no point that
        could show it unsafe: step 5 would pass it, and a goal kilometres away was flown at)."""
        j = self.junction
        keep = off_line_sq(sec.points, point, direction) <= gate * gate
        out = np.full((sec.counts.size, 3), np.nan)
        open_sections = 0
        F = unit(sec.origins[-1] - sec.origins[0]) if sec.counts.size > 1 else direction
        for i in range(sec.counts.size):
            sel = keep & (sec.labels == i)
            pts = sec.points[sel]
            on_line = line_plane_intersection(point, direction, sec.origins[i], F)
            if float(np.linalg.norm(on_line)) > reach:
                on_line = np.full(3, np.nan)
            if len(pts) >= min_points and angular_coverage(pts, point, direction) >= self.p["open_coverage"]:
                centre = _angular_centre(pts, F)
                # a corridor centre pulled off the line (a branch's floor in the corridor) is not used
                out[i] = centre if np.linalg.norm(centre - on_line) <= 0.25 * self._radius else on_line
            else:
                open_sections += 1
                out[i] = on_line
        if open_sections == sec.counts.size:
            j.open_since = self._s if j.open_since is None else j.open_since
        else:
            j.open_since = None
        return out
