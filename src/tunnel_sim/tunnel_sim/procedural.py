"""Seeded procedural tunnel worlds: pipes, drifts, junctions, clutter and chambers.

``generate(family, seed, **overrides) -> World`` draws every parameter of ``FAMILIES[family]``
from its documented range with ``numpy.random.default_rng(seed)`` (always all of them, in the
table's order, so an override never shifts the others), replaces the overridden ones (checked
against the same ranges) and builds the world. The same seed gives the identical world; the
drawn values, with the sizes they give in metres, are ``World.geometry`` (for a results table).

Sizes are in units of the tunnel's width ``w`` (pipes: of the radius or diameter), so one family
covers mine drifts (w = 4-6 m) and lab tunnels (w = 1.5-2 m) alike. Drifts have a flat floor at
z = 0 where they start; the swept axis is at mid-height of the first section; a route is the
centre line of the sections (mid-height), from the start. Families:

- ``pipe``: circular pipe: a straight lead-in (30 % of the length), a horizontal bend, a straight
  part (35 %), a change of slope (climb or descent), a last part (35 %); the radius narrows
  between 60 and 80 % of the length. Both ends open.
- ``drift``: the same layout with a rectangular or arched section (width and height narrow
  together, the floor stays flat).
- ``junction``: a straight drift (open ends) with cross-cuts leaving at ``junction_at``: a
  T (one side, ``cross_angle`` to the main heading), an X (a straight cross-cut through the
  drift, both sides) or a Y (one side, ``y_angle``, forward). Cross-cuts are dead ends (a face at
  ``branch_length`` from the main axis), as narrow or narrower, and as high or lower (same height
  ratio), floors level with the main floor. Routes: ``straight``, and ``left`` / ``right`` (the main
  drift to the junction, a fillet of half the main width, the cross-cut to its face).
- ``clutter``: a straight drift with ``items`` among a duct (a cylinder along the drift under the
  roof, ``duct_gap`` below it), a machine (a box on the floor at one wall, ``machine_gap`` from it)
  and a block on the floor; their solids are ``World.clutter`` ('duct': Cylinder, 'machine' and
  'block': Box, the part above the nominal floor).
- ``chamber``: a straight drift (entrance open) that ends in a closed chamber (a box room, floor
  level with the drift's, the drift entering its near wall ``chamber_offset`` off its centre line);
  ``World.open_spaces['chamber']``. Route: the drift's centre line to the middle of the room.

Every family has ``roughness`` (the walls move by up to roughness x w, smooth value noise with
correlation length ``roughness_length`` x w; clutter is not roughened). The wall mesh is the zero
set of the free space's distance field (:mod:`tunnel_sim.sdf_mesh`) at ``voxel`` (default
min(half width, half height) / 20, within 2.5-12 cm), sampled at ``density`` points per m^2 like
the other worlds. The start is on the route ~2 m in (at most half the lead-in), heading along
it. ``World.params`` are the Table I defaults of the scenario the size resembles: the lab
experiments' (Section 6.1) below 3 m, Table I (f)'s otherwise, with r = min(r, 0.75 x half the
smaller section size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import unit
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.sdf_mesh import FreeSpace, Roughness, Section, Tube, free_space_mesh
from tunnel_sim.world import DEFAULT_DENSITY, Box, Cylinder, Junction, World


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float
    doc: str

    def check(self, name: str, value: Any) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{name} needs a number in [{self.lo:g}, {self.hi:g}], got {value!r}") from None
        if not self.lo <= v <= self.hi:
            raise InputError(f"{name} = {v:g} is outside its range [{self.lo:g}, {self.hi:g}] ({self.doc})")
        return v

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class Choice:
    options: tuple[str, ...]
    doc: str

    def check(self, name: str, value: Any) -> str:
        if value not in self.options:
            raise InputError(f"{name} = {value!r} is not one of {', '.join(self.options)} ({self.doc})")
        return str(value)

    def draw(self, rng: np.random.Generator) -> str:
        return self.options[int(rng.integers(len(self.options)))]


_SECTION = {
    "profile": Choice(("rect", "arch"), "cross-section: rectangle, or vertical sides under a half-circle roof"),
    "width": Range(1.5, 6.0, "drift width w, m"),
    "height_ratio": Range(0.75, 1.3, "floor-to-roof height / w"),
}
_ROUGH = {
    "roughness": Range(0.0, 0.03, "largest wall displacement / w"),
    "roughness_length": Range(0.25, 0.5, "correlation length of the roughness / w"),
}
_BEND = {
    "bend_angle": Range(0.0, 90.0, "horizontal bend after the lead-in, deg"),
    "bend_side": Choice(("left", "right"), "side the bend turns to"),
    "bend_style": Choice(("smooth", "sharp"), "smooth: circular fillets; sharp: mitred corners"),
    "slope": Range(-15.0, 15.0, "slope of the last part (climb > 0, descent < 0), deg"),
    "narrowing": Range(0.6, 1.0, "section size at the end / at the start"),
}

#: family -> parameter -> documented range (drawn in this order)
FAMILIES: dict[str, dict[str, Range | Choice]] = {
    "pipe": {
        "radius": Range(0.6, 3.0, "pipe radius, m"),
        "length": Range(6.0, 15.0, "axis length / diameter"),
        **_BEND,
        "slope": Range(-20.0, 20.0, "slope of the last part (climb > 0, descent < 0), deg"),
        "bend_radius": Range(1.5, 4.0, "centre-line radius of a smooth bend / radius"),
        "roughness": Range(0.0, 0.05, "largest wall displacement / radius"),
        "roughness_length": Range(0.25, 0.5, "correlation length of the roughness / diameter"),
    },
    "drift": {
        **_SECTION,
        "length": Range(8.0, 15.0, "axis length / w"),
        **_BEND,
        "bend_radius": Range(1.0, 3.0, "centre-line radius of a smooth bend / w"),
        **_ROUGH,
    },
    "junction": {
        **_SECTION,
        "kind": Choice(("T", "X", "Y"), "T: one cross-cut; X: a cross-cut through the drift; Y: an angled branch"),
        "side": Choice(("left", "right"), "side of the T's or Y's branch"),
        "cross_angle": Range(75.0, 105.0, "T and X: angle between the main heading and the left branch, deg"),
        "y_angle": Range(30.0, 60.0, "Y: angle between the main heading and the branch, deg"),
        "branch_width": Range(0.6, 1.0, "cross-cut width / w"),
        "main_length": Range(8.0, 14.0, "main drift length / w"),
        "junction_at": Range(0.4, 0.6, "junction position / main length"),
        "branch_length": Range(3.0, 6.0, "cross-cut length from the main axis to its face / w"),
        **_ROUGH,
    },
    "clutter": {
        **_SECTION,
        "length": Range(8.0, 12.0, "drift length / w"),
        "items": Choice(("duct", "machine", "block", "duct+machine", "duct+block", "machine+block",
                         "duct+machine+block"), "the clutter present"),
        "duct_diameter": Range(0.08, 0.13, "duct diameter / w"),
        "duct_offset": Range(-0.4, 0.4, "duct's lateral position / (half width - duct radius), left > 0"),
        "duct_gap": Range(0.04, 0.08, "gap between the duct and the roof / drift height"),
        "machine_side": Choice(("left", "right"), "wall the machine is parked at"),
        "machine_length": Range(0.28, 0.4, "machine length along the drift / w"),
        "machine_depth": Range(0.18, 0.25, "machine depth across the drift / w"),
        "machine_height": Range(0.25, 0.35, "machine height / drift height"),
        "machine_gap": Range(0.0, 0.05, "gap between the machine and the wall / w"),
        "machine_at": Range(0.3, 0.45, "machine's near end / drift length"),
        "block_size": Range(0.08, 0.14, "edge of the cubic block on the floor / w"),
        "block_offset": Range(-0.5, 0.5, "block's lateral position / (half width - half edge), left > 0"),
        "block_at": Range(0.55, 0.8, "block centre / drift length"),
        **_ROUGH,
    },
    "chamber": {
        **_SECTION,
        "drift_length": Range(4.0, 9.0, "drift length up to the chamber wall / w"),
        "chamber_length": Range(3.0, 7.0, "chamber length along the drift / w"),
        "chamber_width": Range(3.0, 7.0, "chamber width / w"),
        "chamber_height": Range(1.6, 2.6, "chamber height / drift height"),
        "chamber_offset": Range(-0.3, 0.3, "drift's lateral position in the chamber wall / half chamber width"),
        **_ROUGH,
    },
}

START_S = 2.0  # m along the route
LAB_SIZE = 3.0  # m: smaller sections get the lab experiments' defaults
_LAB_PARAMS = dict(v_avg=0.4, d1=1.25, d2=1.75, n_sections=3, epsilon=0.1, d_safe=0.45, max_range=5.0,
                   v=0.4, r=0.45, beta0=math.pi / 5, d_sensing=5.0)
_MINE_PARAMS = dict(v=1.0, d1=1.0, d2=3.0, r=1.5, beta0=math.pi / 5, d_sensing=10.0)


def sample_geometry(family: str, seed: int, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The family's parameters drawn with ``seed``, overrides applied (module docstring)."""
    table = FAMILIES.get(family)
    if table is None:
        raise InputError(f"unknown world family '{family}' (known: {', '.join(FAMILIES)})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    g: dict[str, Any] = {name: spec.draw(rng) for name, spec in table.items()}
    for name, value in (overrides or {}).items():
        if name not in table:
            raise InputError(f"family '{family}' has no parameter '{name}' (known: {', '.join(table)})")
        g[name] = table[name].check(name, value)
    return g


# --- layouts: geometry -> free space, routes and features ---------------------------------

@dataclass
class Layout:
    space: FreeSpace
    routes: dict[str, np.ndarray]  # centre lines from the start
    description: str
    size: float  # smaller section dimension, m (Table I defaults, voxel)
    floor_below_start: float  # height of the start above the floor
    junctions: tuple[Junction, ...] = ()
    open_spaces: dict[str, Box] | None = None
    clutter: dict[str, Box | Cylinder] | None = None
    metres: dict[str, float] | None = None  # sizes in metres, for the results table


def _section(g: dict[str, Any], scale: float = 1.0) -> Section:
    w = g["width"] * scale
    h = g["height_ratio"] * w
    return Section(g["profile"], w / 2, h, h / 2)


def _roughness(g: dict[str, Any], unit_length: float, corr_unit: float, seed: int) -> Roughness:
    return Roughness(g["roughness"] * unit_length, g["roughness_length"] * corr_unit, seed)


def _fillet_radius(radius: float, turn: float, room: float) -> float:
    """A fillet radius that fits on the shorter adjacent segment (its cut <= 45 % of ``room``)."""
    if turn < 1e-6 or radius <= 0:
        return 0.0
    return min(radius, 0.45 * room / math.tan(turn / 2))


def _bent_axis(g: dict[str, Any], length: float, bend_radius: float, z0: float
               ) -> tuple[np.ndarray, float, dict[str, float]]:
    """(axis, start arc length, fillet radii): the lead-in / bend / straight / slope / last part
    layout of pipes and drifts; the start lies on the lead-in, before the bend's fillet."""
    l1, l2, l3 = 0.3 * length, 0.35 * length, 0.35 * length
    start_s = min(START_S, l1 / 2)
    sign = 1.0 if g["bend_side"] == "left" else -1.0
    turn, slope = math.radians(g["bend_angle"]), math.radians(g["slope"])
    heading = np.array([math.cos(sign * turn), math.sin(sign * turn), 0.0])
    p0 = np.array([0.0, 0.0, z0])
    p1 = p0 + np.array([l1, 0.0, 0.0])
    p2 = p1 + l2 * heading
    p3 = p2 + l3 * (math.cos(slope) * heading + np.array([0.0, 0.0, math.sin(slope)]))
    smooth = g["bend_style"] == "smooth"
    r1 = _fillet_radius(bend_radius, turn, min(l1 - start_s, l2)) if smooth else 0.0
    r2 = _fillet_radius(bend_radius, abs(slope), min(l2, l3)) if smooth else 0.0
    axis = tm.rounded_polyline([p0, p1, p2, p3], [r1, r2], spacing=0.25)
    return axis, start_s, dict(bend_fillet_m=r1, slope_fillet_m=r2)


def _narrowing(s: np.ndarray, length: float, factor: float) -> np.ndarray:
    u = np.clip((s - 0.6 * length) / (0.2 * length), 0.0, 1.0)
    return 1.0 - (1.0 - factor) * u * u * (3 - 2 * u)


def _centre_line(axis: np.ndarray, sections: list[Section], up: str) -> np.ndarray:
    """Mid-height points of the sections (the axis moved up by each section's centre offset)."""
    t = np.diff(axis, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ups = tm.segment_ups(t, up)
    ups = np.vstack([ups, ups[-1:]])
    return axis + ups * np.array([s.centre_above_axis for s in sections])[:, None]


def _from(line: np.ndarray, s0: float) -> np.ndarray:
    """The polyline from arc length s0 on."""
    s = tm.arc_lengths(line)
    i = int(np.searchsorted(s, s0, side="right"))
    f = (s0 - s[i - 1]) / (s[i] - s[i - 1])
    first = line[i - 1] + f * (line[i] - line[i - 1])
    rest = line[i:]
    if np.linalg.norm(rest[0] - first) < 1e-9:
        rest = rest[1:]
    return np.vstack([first, rest])


def _pipe(g: dict[str, Any], seed: int) -> Layout:
    r = g["radius"]
    length = g["length"] * 2 * r
    axis, start_s, fillets = _bent_axis(g, length, g["bend_radius"] * r, r)
    scale = _narrowing(tm.arc_lengths(axis), length, g["narrowing"])
    sections = [Section.circle(r * f) for f in scale]
    space = FreeSpace((Tube(axis, tuple(sections), up="transport"),), roughness=_roughness(g, r, 2 * r, seed))
    desc = (f"pipe of radius {r:.2f} m, {length:.0f} m, bend {g['bend_angle']:.0f} deg {g['bend_side']} "
            f"({g['bend_style']}), slope {g['slope']:+.0f} deg, narrowing to {g['narrowing']:.2f}")
    return Layout(space, {"main": _from(axis, start_s)}, desc, 2 * r, r,
                  metres=dict(radius_m=r, length_m=length, roughness_m=g["roughness"] * r, **fillets))


def _drift(g: dict[str, Any], seed: int) -> Layout:
    sec0 = _section(g)
    w = g["width"]
    length = g["length"] * w
    axis, start_s, fillets = _bent_axis(g, length, g["bend_radius"] * w, sec0.floor_below)
    scale = _narrowing(tm.arc_lengths(axis), length, g["narrowing"])
    sections = [Section(sec0.kind, sec0.half_width * f, sec0.height * f, sec0.floor_below) for f in scale]
    space = FreeSpace((Tube(axis, tuple(sections), up="gravity"),), roughness=_roughness(g, w, w, seed))
    centre = _centre_line(axis, sections, "gravity")
    desc = (f"{g['profile']} drift {w:.2f} m x {sec0.height:.2f} m, {length:.0f} m, bend {g['bend_angle']:.0f} deg "
            f"{g['bend_side']} ({g['bend_style']}), slope {g['slope']:+.0f} deg, narrowing to {g['narrowing']:.2f}")
    return Layout(space, {"main": _from(centre, start_s)}, desc, min(w, sec0.height), sec0.floor_below,
                  metres=dict(width_m=w, height_m=sec0.height, length_m=length, roughness_m=g["roughness"] * w,
                              **fillets))


def _junction(g: dict[str, Any], seed: int) -> Layout:
    main = _section(g)
    w = g["width"]
    length = g["main_length"] * w
    xj = g["junction_at"] * length
    branch = _section(g, g["branch_width"])
    z_main, z_branch = main.floor_below, branch.floor_below  # floors level at z = 0
    axis = tm.densify([(0.0, 0.0, z_main), (length, 0.0, z_main)], length)
    tubes = [Tube(axis, main, up="gravity")]
    if g["kind"] == "X":
        a = math.radians(g["cross_angle"])
        dirs = {"left": np.array([math.cos(a), math.sin(a), 0.0]), "right": -np.array([math.cos(a), math.sin(a), 0.0])}
    else:
        a = math.radians(g["cross_angle"] if g["kind"] == "T" else g["y_angle"])
        sign = 1.0 if g["side"] == "left" else -1.0
        dirs = {g["side"]: np.array([math.cos(a), sign * math.sin(a), 0.0])}
    b_len = g["branch_length"] * w
    start = np.array([START_S, 0.0, main.height / 2])
    junction_pt = np.array([xj, 0.0, main.height / 2])
    routes = {"straight": np.array([start, [length, 0.0, main.height / 2]])}
    for name, d in dirs.items():
        root = np.array([xj, 0.0, z_branch])
        tubes.append(Tube(np.array([root, root + b_len * d]), branch, up="gravity", open_start=False,
                          open_end=False))
        face = np.array([xj, 0.0, branch.height / 2]) + b_len * d
        turn = math.acos(float(np.clip(d[0], -1.0, 1.0)))
        radius = _fillet_radius(main.half_width, turn, min(xj - START_S, b_len))
        routes[name] = tm.rounded_polyline([start, junction_pt, face], [radius], spacing=0.25)
    space = FreeSpace(tuple(tubes), roughness=_roughness(g, w, w, seed))
    kind = {"T": "T junction", "X": "X junction", "Y": "Y branch"}[g["kind"]]
    sides = " and ".join(f"{n} at {math.degrees(math.atan2(abs(d[1]), d[0])):.0f} deg" for n, d in dirs.items())
    desc = (f"{kind}: {g['profile']} drift {w:.2f} m x {main.height:.2f} m, {length:.0f} m; dead-end cross-cut "
            f"{2 * branch.half_width:.2f} m wide, {b_len:.0f} m long, {sides}, {xj:.0f} m in")
    junction = Junction(s=xj - START_S, position=junction_pt, branches={n: d.copy() for n, d in dirs.items()},
                        kind=g["kind"])
    return Layout(space, routes, desc, min(2 * branch.half_width, branch.height), main.floor_below,
                  junctions=(junction,),
                  metres=dict(width_m=w, height_m=main.height, length_m=length, junction_x_m=xj,
                              branch_width_m=2 * branch.half_width, branch_height_m=branch.height,
                              branch_length_m=b_len, roughness_m=g["roughness"] * w))


def _clutter(g: dict[str, Any], seed: int, voxel: float) -> Layout:
    sec = _section(g)
    w, h, hw = g["width"], sec.height, sec.half_width
    length = g["length"] * w
    axis = tm.densify([(0.0, 0.0, sec.floor_below), (length, 0.0, sec.floor_below)], length)
    rough = _roughness(g, w, w, seed)
    sink = rough.amplitude + 2 * voxel  # solids reach below the (rough) floor and into the wall
    items = g["items"].split("+")
    solids: list[Box | Cylinder] = []
    clutter: dict[str, Box | Cylinder] = {}
    metres: dict[str, float] = dict(width_m=w, height_m=h, length_m=length, roughness_m=rough.amplitude)
    if "duct" in items:
        rd = g["duct_diameter"] * w / 2
        u = g["duct_offset"] * (hw - rd)
        roof = min(sec.roof_above_floor(u - rd), sec.roof_above_floor(u + rd), sec.roof_above_floor(u))
        zc = roof - g["duct_gap"] * h - rd
        ext = 3 * voxel + 2 * rough.amplitude + rd  # past the open ends, trimmed with the drift
        solids.append(Cylinder(np.array([-ext, u, zc]), np.array([length + ext, u, zc]), rd))
        clutter["duct"] = Cylinder(np.array([0.0, u, zc]), np.array([length, u, zc]), rd)
        metres.update(duct_radius_m=rd, duct_height_m=zc, duct_y_m=u)
    if "machine" in items:
        sign = 1.0 if g["machine_side"] == "left" else -1.0
        ml, md, mh = g["machine_length"] * w, g["machine_depth"] * w, g["machine_height"] * h
        gap = g["machine_gap"] * w
        x0 = g["machine_at"] * length
        y_in = sign * (hw - gap - md)  # the face toward the drift's centre
        y_out = sign * (hw - gap) if gap > voxel else sign * (hw + sink)  # no gap: into the wall
        box = Box(np.array([x0 + ml / 2, (y_in + sign * (hw - gap)) / 2, mh / 2]), np.array([ml, md, mh]))
        solid = Box(np.array([x0 + ml / 2, (y_in + y_out) / 2, (mh - sink) / 2]),
                    np.array([ml, abs(y_out - y_in), mh + sink]))
        solids.append(solid)
        clutter["machine"] = box
        metres.update(machine_length_m=ml, machine_depth_m=md, machine_height_m=mh, machine_gap_m=gap)
    if "block" in items:
        b = g["block_size"] * w
        y = g["block_offset"] * (hw - b / 2)
        xc = g["block_at"] * length
        clutter["block"] = Box(np.array([xc, y, b / 2]), np.array([b, b, b]))
        solids.append(Box(np.array([xc, y, (b - sink) / 2]), np.array([b, b, b + sink])))
        metres.update(block_size_m=b, block_x_m=xc, block_y_m=y)
    space = FreeSpace((Tube(axis, sec, up="gravity"),), solids=tuple(solids), roughness=rough)
    route = np.array([[START_S, 0.0, h / 2], [length, 0.0, h / 2]])
    desc = f"{g['profile']} drift {w:.2f} m x {h:.2f} m, {length:.0f} m, with " + ", ".join(
        {"duct": "a duct under the roof", "machine": f"a machine at the {g['machine_side']} wall",
         "block": "a block on the floor"}[i] for i in items)
    return Layout(space, {"main": route}, desc, min(w, h), sec.floor_below, clutter=clutter, metres=metres)


def _chamber(g: dict[str, Any], seed: int) -> Layout:
    sec = _section(g)
    w, h = g["width"], sec.height
    ld = g["drift_length"] * w
    cl, cw = g["chamber_length"] * w, g["chamber_width"] * w
    ch = g["chamber_height"] * h
    yc = -g["chamber_offset"] * cw / 2  # the drift (y = 0) enters off the chamber's centre line
    into = min(1.0, cl / 4)  # the drift reaches into the room (a closed end inside free space)
    axis = np.array([[0.0, 0.0, sec.floor_below], [ld + into, 0.0, sec.floor_below]])
    room = Box(np.array([ld + cl / 2, yc, ch / 2]), np.array([cl, cw, ch]))
    space = FreeSpace((Tube(axis, sec, up="gravity", open_end=False),), rooms=(room,),
                      roughness=_roughness(g, w, w, seed))
    route = np.array([[START_S, 0.0, h / 2], [ld, 0.0, h / 2], [ld + cl / 2, 0.0, h / 2]])
    desc = (f"{g['profile']} drift {w:.2f} m x {h:.2f} m, {ld:.0f} m, into a closed chamber "
            f"{cl:.0f} m x {cw:.0f} m x {ch:.1f} m")
    return Layout(space, {"main": route}, desc, min(w, h), sec.floor_below, open_spaces={"chamber": room},
                  metres=dict(width_m=w, height_m=h, drift_length_m=ld, chamber_length_m=cl, chamber_width_m=cw,
                              chamber_height_m=ch, roughness_m=g["roughness"] * w))


def default_voxel(g: dict[str, Any], family: str) -> float:
    """min(half width, half height) / 20, within 2.5-12 cm (clutter and cross-cuts included)."""
    if family == "pipe":
        half = g["radius"] * (g["narrowing"])
    else:
        w = g["width"] * (g["narrowing"] if family == "drift" else 1.0)
        if family == "junction":
            w *= g["branch_width"]
        half = min(w, w * g["height_ratio"]) / 2
    return float(np.clip(half / 20, 0.025, 0.12))


def _params(size: float) -> dict[str, Any]:
    p = dict(_LAB_PARAMS if size < LAB_SIZE else _MINE_PARAMS)
    p["r"] = min(p["r"], 0.75 * size / 2)
    return p


def generate(family: str, seed: int, *, density: float = DEFAULT_DENSITY, voxel: float | None = None,
             name: str | None = None, **overrides: Any) -> World:
    """A world of ``family`` drawn with ``seed`` (module docstring); ``voxel`` (m) sets the
    mesh resolution (default: :func:`default_voxel`)."""
    g = sample_geometry(family, seed, overrides)
    h = default_voxel(g, family) if voxel is None else float(voxel)
    if not 0.005 <= h <= 0.5:
        raise InputError(f"voxel = {h:g} m is outside [0.005, 0.5]")
    noise_seed = int(np.random.default_rng([int(seed), 1]).integers(2**31))
    builders = {"pipe": _pipe, "drift": _drift, "junction": _junction, "chamber": _chamber}
    layout = _clutter(g, noise_seed, h) if family == "clutter" else builders[family](g, noise_seed)
    vertices, triangles, h = free_space_mesh(layout.space, h)
    points = tm.sample_surface(vertices, triangles, density, seed=int(seed))
    routes = layout.routes
    default = "straight" if "straight" in routes else "main"
    axis = routes[default]
    start = axis[0].copy()
    heading = unit(axis[1] - axis[0])
    params = dict(_params(layout.size), takeoff_altitude=round(layout.floor_below_start, 3))
    geometry = dict(family=family, seed=int(seed), **g, **(layout.metres or {}), voxel_m=h,
                    triangles=int(triangles.shape[0]))
    return World(name=name or f"{family}-{seed}", description=layout.description, points=points, start=start,
                 heading=heading, params=params, vertices=vertices, triangles=triangles, axis=axis, closed=False,
                 source="builtin" if name else f"procedural:{family}:{seed}", routes=routes,
                 junctions=layout.junctions, open_spaces=layout.open_spaces or {}, clutter=layout.clutter or {},
                 geometry=geometry)


# --- named worlds ---------------------------------------------------------------------------

@dataclass(frozen=True)
class NamedWorld:
    family: str
    seed: int
    overrides: dict[str, Any]


_MINE = dict(width=4.5, height_ratio=0.9, roughness=0.01)  # 4.5 m x 4.05 m, walls within 4.5 cm
_LAB = dict(width=1.8, height_ratio=1.2, profile="rect", roughness=0.01)  # 1.8 m x 2.16 m

#: ``./tunnelnav sim --world NAME``: fixed seeds and sizes (docs/worlds.md)
NAMED_WORLDS: dict[str, NamedWorld] = {
    "t_junction": NamedWorld("junction", 1, dict(_MINE, profile="arch", kind="T", side="left", cross_angle=90.0,
                                                 branch_width=1.0, main_length=9.0, junction_at=0.5,
                                                 branch_length=3.5)),
    "x_junction": NamedWorld("junction", 2, dict(_MINE, profile="arch", kind="X", cross_angle=90.0,
                                                 branch_width=0.9, main_length=9.0, junction_at=0.5,
                                                 branch_length=3.5)),
    "y_junction": NamedWorld("junction", 3, dict(_MINE, profile="arch", kind="Y", side="right", y_angle=45.0,
                                                 branch_width=0.9, main_length=9.0, junction_at=0.4,
                                                 branch_length=4.5)),
    "duct": NamedWorld("clutter", 4, dict(_MINE, profile="arch", items="duct", length=9.0, duct_diameter=0.11,
                                          duct_offset=0.3, duct_gap=0.05)),
    "machine": NamedWorld("clutter", 5, dict(_MINE, profile="rect", items="machine", length=9.0,
                                             machine_side="right", machine_length=0.333, machine_depth=0.222,
                                             machine_height=0.3, machine_gap=0.02, machine_at=0.4)),
    "floor_block": NamedWorld("clutter", 6, dict(_MINE, profile="rect", items="block", length=9.0,
                                                 block_size=0.111, block_offset=0.0, block_at=0.6)),
    "chamber": NamedWorld("chamber", 7, dict(_MINE, profile="arch", drift_length=5.5, chamber_length=4.444,
                                             chamber_width=4.444, chamber_height=2.469, chamber_offset=0.0)),
    "lab_t_junction": NamedWorld("junction", 8, dict(_LAB, kind="T", side="left", cross_angle=90.0,
                                                     branch_width=1.0, main_length=10.0, junction_at=0.5,
                                                     branch_length=4.0)),
    "lab_duct": NamedWorld("clutter", 9, dict(_LAB, items="duct", length=9.0, duct_diameter=0.12,
                                              duct_offset=0.3, duct_gap=0.05)),
    "lab_floor_block": NamedWorld("clutter", 10, dict(_LAB, items="block", length=9.0, block_size=0.14,
                                                      block_offset=0.0, block_at=0.6)),
}


def named_world(name: str, density: float = DEFAULT_DENSITY) -> World:
    """One of NAMED_WORLDS."""
    spec = NAMED_WORLDS.get(name)
    if spec is None:
        raise InputError(f"unknown procedural world '{name}' (known: {', '.join(NAMED_WORLDS)})")
    return generate(spec.family, spec.seed, density=density, name=name, **spec.overrides)
