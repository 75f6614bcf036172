"""Procedural worlds: seeded and documented families, walls that score right, junctions a camera can
see into, clutter where it is said to be, routes from the start, and the named worlds."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from tunnel_common.errors import InputError
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.depth_camera import D435, DepthCamera
from tunnel_sim.procedural import FAMILIES, NAMED_WORLDS, Choice, generate, named_world, sample_geometry
from tunnel_sim.scoring import AxisTrack, WallSurface, axis_fraction, axis_offset_rms, first_inside, route_scores
from tunnel_sim.sdf_mesh import Section
from tunnel_sim.world import Box, Cylinder
from tunnel_sim.worlds import load_world

DENSITY = 5.0  # wall points per m^2: the tests use the mesh


def _cast(surface: WallSurface, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    import open3d as o3d

    o, d = np.atleast_2d(origins), np.atleast_2d(dirs)
    rays = np.hstack([np.broadcast_to(o, d.shape), d]).astype(np.float32)
    return surface.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)


@functools.cache
def _named(name: str):
    return named_world(name, density=DENSITY)


_SURFACES: dict[int, tuple] = {}


def _surface(w) -> WallSurface:
    """One WallSurface per world (its ray-casting scene takes a while to build)."""
    if id(w) not in _SURFACES:
        _SURFACES[id(w)] = (w, WallSurface(w))  # keeps w alive, so its id is not reused
    return _SURFACES[id(w)][1]


def _along(route: np.ndarray, step: float, stop_short: float = 0.0) -> np.ndarray:
    """Points every ``step`` metres along a polyline, ending ``stop_short`` before its end."""
    s = tm.arc_lengths(route)
    q = np.arange(0.0, s[-1] - stop_short, step)
    return np.stack([np.interp(q, s, route[:, j]) for j in range(3)], axis=1)


# one coarse world per family and seed, built once (the mesh tests only need a few voxels per half width)
COARSE = {"pipe": 0.12, "drift": 0.12, "junction": 0.12, "clutter": 0.08, "chamber": 0.15}
CASES = [(family, seed) for family in FAMILIES for seed in (0, 1, 2)]


@pytest.fixture(scope="module")
def worlds():
    cache = {}

    def get(family, seed):
        if (family, seed) not in cache:
            cache[family, seed] = generate(family, seed, density=DENSITY, voxel=COARSE[family])
        return cache[family, seed]

    return get


def test_the_same_seed_gives_the_same_world_and_another_seed_another():
    a = generate("junction", 4, density=DENSITY, voxel=0.15)
    b = generate("junction", 4, density=DENSITY, voxel=0.15)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.points, b.points) and a.geometry == b.geometry
    assert json.loads(json.dumps(a.geometry)) == a.geometry  # a row of a results table
    assert all(np.array_equal(a.routes[k], b.routes[k]) for k in a.routes)
    c = generate("junction", 5, density=DENSITY, voxel=0.15)
    assert c.geometry != a.geometry
    assert c.vertices.shape != a.vertices.shape or not np.allclose(c.vertices, a.vertices)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_drawn_parameters_lie_in_their_documented_ranges(family):
    table = FAMILIES[family]
    seen: dict[str, set] = {k: set() for k, v in table.items() if isinstance(v, Choice)}
    for seed in range(60):
        g = sample_geometry(family, seed)
        assert set(g) == set(table)
        for name, spec in table.items():
            if isinstance(spec, Choice):
                assert g[name] in spec.options
                seen[name].add(g[name])
            else:
                assert spec.lo <= g[name] <= spec.hi, (name, g[name])
    assert all(seen[k] == set(table[k].options) for k in seen)  # every choice comes up
    # an override replaces one value and leaves the others as drawn
    name = next(k for k, v in table.items() if not isinstance(v, Choice))
    mid = (table[name].lo + table[name].hi) / 2
    g0, g1 = sample_geometry(family, 7), sample_geometry(family, 7, {name: mid})
    assert g1[name] == mid and {k: v for k, v in g1.items() if k != name} == {k: v for k, v in g0.items() if k != name}


@pytest.mark.parametrize(("family", "overrides", "fragment"), [
    ("drift", {"width": 9.0}, "outside its range [1.5, 6]"),
    ("drift", {"colour": 1}, "has no parameter 'colour'"),
    ("junction", {"kind": "Z"}, "not one of T, X, Y"),
    ("cave", {}, "unknown world family 'cave'"),
])
def test_bad_family_parameters_are_refused_in_one_line(family, overrides, fragment):
    with pytest.raises(InputError) as exc:
        generate(family, 0, **overrides)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize(("family", "seed"), CASES)
def test_routes_run_inside_the_wall_from_the_start(worlds, family, seed):
    w = worlds(family, seed)
    surface = _surface(w)
    assert np.array_equal(w.axis, w.routes["straight" if "straight" in w.routes else "main"])
    assert np.allclose(w.heading, (w.axis[1] - w.axis[0]) / np.linalg.norm(w.axis[1] - w.axis[0]))
    for name, route in w.routes.items():
        assert np.array_equal(route[0], w.start), name
        assert np.all(np.linalg.norm(np.diff(route, axis=0), axis=1) > 0)
        pts = _along(route, 0.5, stop_short=1.5)  # open ends: parity is undecided right at the hole
        assert all(surface.is_inside(p) for p in pts), name
        # parity flips at the wall: 5 cm past the first hit of a ray, in rock (the ray's next hit
        # is over 10 cm on: not a grazed corner), a point is outside
        rng = np.random.default_rng(seed)
        dirs = rng.normal(size=(pts.shape[0], 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        hit = np.array([_cast(surface, p, d)[0] for p, d in zip(pts, dirs, strict=True)])
        ok = np.isfinite(hit)
        assert np.count_nonzero(ok) > 0.8 * pts.shape[0]
        wall = pts[ok] + hit[ok, None] * dirs[ok]
        rock = np.array([_cast(surface, q + 1e-3 * d, d)[0] > 0.1 for q, d in zip(wall, dirs[ok], strict=True)])
        assert np.count_nonzero(rock) > 0.9 * rock.size
        beyond = wall[rock] + 0.05 * dirs[ok][rock]
        assert not any(surface.is_inside(p) for p in beyond), name


@pytest.mark.parametrize(("family", "seed"), CASES)
def test_wall_distance_on_the_route_is_the_nominal_half_size(worlds, family, seed):
    w = worlds(family, seed)
    g = w.geometry
    surface = _surface(w)
    rough, voxel = g["roughness_m"], g["voxel_m"]
    tol = rough + 0.25 * voxel + 0.01
    route = w.axis
    # the stretch before anything happens: up to the bend's fillet / the junction / the clutter
    nominal = g["radius_m"] if family == "pipe" else min(g["width_m"], g["height_m"]) / 2
    if family in ("pipe", "drift"):
        first_event = 0.3 * g["length_m"] - g["bend_fillet_m"] * math.tan(math.radians(g["bend_angle"]) / 2)
    elif family == "junction":
        first_event = g["junction_x_m"] - g["branch_width_m"] / 2 - 1.0
    elif family == "chamber":
        first_event = g["drift_length_m"] - 1.0
    else:
        first_event = min(g["machine_at"] * g["length_m"] if "machine" in g["items"] else math.inf,
                          g["block_x_m"] - g["block_size_m"] / 2 if "block" in g["items"] else math.inf,
                          g["length_m"] - 1.0) - nominal
        if "duct" in g["items"]:  # the duct may be nearer than the wall
            centre_to_duct = math.hypot(g["duct_y_m"], g["duct_height_m"] - g["height_m"] / 2) - g["duct_radius_m"]
            nominal = min(nominal, centre_to_duct)
    pts = _along(route, 0.25)
    pts = pts[pts[:, 0] < first_event]
    assert pts.shape[0] > 0
    d = surface.distance(pts)
    np.testing.assert_allclose(d, nominal, atol=tol)


def test_a_camera_before_the_t_junction_sees_the_cross_cuts_face_through_the_opening():
    w = _named("t_junction")
    g = w.geometry
    junction = w.junctions[0]
    assert junction.kind == "T" and set(junction.branches) == {"left"} and "left" in w.routes
    left = junction.branches["left"]
    assert np.allclose(left, [0.0, 1.0, 0.0])  # 90 deg to the left of the +x drift
    cam = DepthCamera(D435.with_(max_range=40.0), _surface(w))
    forward, up = left, np.array([0.0, 0.0, 1.0])
    R = np.column_stack([np.cross(forward, up), -up, forward])  # optical x right, y down, z forward

    def centre_depth(x):
        cloud = cam.render(R, np.array([x, 0.0, w.start[2]]))
        h, wd = cloud.shape[:2]
        return float(np.nanmedian(cloud[h // 2 - 5: h // 2 + 5, wd // 2 - 5: wd // 2 + 5, 2]))

    before = junction.position[0] - 1.0  # 1 m before the junction, inside the opening (4.5 m wide)
    far_face = g["branch_length_m"]  # the cross-cut's dead end, seen from the main axis
    assert centre_depth(before) == pytest.approx(far_face, abs=0.15)
    half_width = g["width_m"] / 2
    assert centre_depth(junction.position[0] - 8.0) == pytest.approx(half_width, abs=0.15)  # the drift's wall
    # the cross-cut's own walls are in view: depths between the main wall and the face
    cloud = cam.render(R, np.array([before, 0.0, w.start[2]]))
    z = cloud[..., 2][np.isfinite(cloud[..., 2])]
    assert np.count_nonzero((z > half_width + 1.0) & (z < far_face - 1.0)) > 0.2 * z.size


def test_x_and_y_junctions_open_to_both_or_the_angled_side():
    x = _named("x_junction")
    assert set(x.routes) == {"straight", "left", "right"} and x.junctions[0].kind == "X"
    s = _surface(x)
    j = x.junctions[0]
    for name, d in j.branches.items():
        reach = _cast(s, j.position, d)[0]
        assert reach == pytest.approx(x.geometry["branch_length_m"], abs=0.1), name
        face = j.position + reach * d
        assert np.linalg.norm(x.routes[name][-1][:2] - face[:2]) < 0.1  # the route ends at the face
    # s is the arc length along the straight route from the start
    assert j.s == pytest.approx(np.linalg.norm(j.position - x.start))
    y = _named("y_junction")
    d = y.junctions[0].branches["right"]
    assert math.degrees(math.atan2(-d[1], d[0])) == pytest.approx(45.0)
    assert _cast(_surface(y), y.junctions[0].position, d)[0] == pytest.approx(y.geometry["branch_length_m"],
                                                                                  abs=0.1)


@pytest.mark.parametrize("name", ["duct", "lab_duct"])
def test_the_duct_is_a_cylinder_of_its_radius_under_the_roof(name):
    w = _named(name)
    duct = w.clutter["duct"]
    assert isinstance(duct, Cylinder)
    s = _surface(w)
    axis = np.linspace(duct.p0, duct.p1, 50)[5:-5]
    np.testing.assert_allclose(s.distance(axis), duct.radius, atol=0.3 * w.geometry["voxel_m"])
    top = axis[20] + np.array([0.0, 0.0, duct.radius])
    up = _cast(s, top, np.array([0.0, 0.0, 1.0]))[0]
    g = w.geometry
    section = Section(g["profile"], g["width_m"] / 2, g["height_m"], g["height_m"] / 2)
    assert top[2] + up == pytest.approx(section.roof_above_floor(duct.p0[1]), abs=g["roughness_m"] + 0.3 * g["voxel_m"])
    # the gap is measured where the roof is lowest over the duct
    lowest = min(section.roof_above_floor(duct.p0[1] + e) for e in (-duct.radius, 0.0, duct.radius))
    assert lowest - top[2] == pytest.approx(g["duct_gap"] * g["height_m"])
    assert 0.4 <= 2 * duct.radius <= 0.6 if name == "duct" else 2 * duct.radius < 0.3


def test_the_machine_stands_at_the_wall_and_the_block_on_the_floor():
    w = _named("machine")
    m = w.clutter["machine"]
    assert isinstance(m, Box) and np.allclose(m.size, [1.5, 1.0, 1.215], atol=0.01)
    s = _surface(w)
    side = math.copysign(1.0, m.centre[1])  # the right wall: y < 0
    assert side < 0
    x, z = m.centre[0], m.size[2] / 2
    to_machine = _cast(s, np.array([x, 0.0, z]), np.array([0.0, side, 0.0]))[0]
    face = abs(m.centre[1]) - m.size[1] / 2
    assert to_machine == pytest.approx(face, abs=0.06)
    beside = _cast(s, np.array([x - 3.0, 0.0, z]), np.array([0.0, side, 0.0]))[0]
    assert beside == pytest.approx(w.geometry["width_m"] / 2, abs=w.geometry["roughness_m"] + 0.05)
    over = _cast(s, np.array([x, m.centre[1], 3.0]), np.array([0.0, 0.0, -1.0]))[0]
    assert 3.0 - over == pytest.approx(m.size[2], abs=0.06)

    b = _named("floor_block")
    block = b.clutter["block"]
    assert np.allclose(block.size, 0.5, atol=0.01) and block.centre[2] == pytest.approx(0.25, abs=0.01)
    s = _surface(b)
    top = 3.0 - _cast(s, np.array([*block.centre[:2], 3.0]), np.array([0.0, 0.0, -1.0]))[0]
    assert top == pytest.approx(block.size[2], abs=0.06)
    front = _cast(s, block.centre - np.array([2.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))[0]
    assert front == pytest.approx(2.0 - block.size[0] / 2, abs=0.06)
    assert block.contains(block.centre[None])[0] and not block.contains((block.centre + np.array([0, 0, 0.3]))[None])[0]


def test_the_chamber_is_a_closed_open_space_at_the_drifts_end():
    w = _named("chamber")
    room = w.open_spaces["chamber"]
    assert np.allclose(room.size, [20.0, 20.0, 10.0], atol=0.01)
    assert room.contains(w.axis[-1:])[0] and not room.contains(w.start[None])[0]
    s = _surface(w)
    centre = room.centre
    assert s.is_inside(centre)
    assert float(s.distance(centre[None])[0]) == pytest.approx(5.0, abs=w.geometry["roughness_m"] + 0.05)
    # closed: every ray from the chamber's centre hits a wall
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.all(np.isfinite(_cast(s, centre, dirs)))
    # the drift's entrance is open: looking back out of it, nothing
    assert not np.isfinite(_cast(s, w.start, np.array([-1.0, 0.0, 0.0]))[0])


def test_named_worlds_load_by_name():
    w = load_world("lab_t_junction", {"world_density": DENSITY})
    assert np.array_equal(w.vertices, _named("lab_t_junction").vertices) and w.routes.keys() == {"straight", "left"}
    with pytest.raises(InputError, match="t_junction"):  # the error lists them
        load_world("t_junctoin")


@pytest.mark.parametrize("name", list(NAMED_WORLDS))
def test_named_worlds_start_on_their_axis_and_have_their_size(name):
    w = _named(name)
    assert w.name == name and w.source == "builtin" and w.has_mesh
    assert np.array_equal(w.start, w.axis[0])
    surface = _surface(w)
    assert surface.is_inside(w.start)
    clearance = float(surface.distance(w.start[None])[0])
    assert 0.75 < clearance < w.params["d_sensing"]
    assert w.params["takeoff_altitude"] == pytest.approx(w.start[2], abs=0.01)  # floor at z = 0
    assert w.geometry["triangles"] == w.triangles.shape[0] < 1_500_000
    expected = DENSITY * _area(w)  # stratified: ~Poisson count per small triangle
    assert w.points.shape[0] == pytest.approx(expected, abs=5 * math.sqrt(expected))
    (lab if name.startswith("lab_") else mine)(w)


def _area(w) -> float:
    a, b, c = (w.vertices[w.triangles[:, i]] for i in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def lab(w) -> None:
    assert 1.5 <= w.geometry["width_m"] <= 2.0 and w.params["v"] == 0.4


def mine(w) -> None:
    assert 4.0 <= w.geometry["width_m"] <= 5.0 and 3.5 <= w.geometry["height_m"] <= 4.5 and w.params["v"] == 1.0


def test_a_flight_is_scored_against_each_route():
    w = _named("t_junction")
    straight, left = w.routes["straight"], w.routes["left"]
    assert axis_offset_rms(straight, straight) == pytest.approx(0.0, abs=1e-9)
    assert axis_offset_rms(straight + np.array([0.0, 0.5, 0.0]), straight) == pytest.approx(0.5)
    assert axis_fraction(straight, straight) == pytest.approx(1.0)
    half = _along(straight, 0.1)[: int(0.5 * AxisTrack(straight).length / 0.1)]
    assert axis_fraction(half, straight) == pytest.approx(0.5, abs=0.01)
    # down the main drift past the junction: the left route is flown only to the junction
    j = w.junctions[0]
    gate = float(np.median(_surface(w).distance(left)))
    flown = axis_fraction(_along(straight, 0.2), left, max_offset=gate)
    assert flown == pytest.approx((j.s - w.geometry["width_m"] / 2) / AxisTrack(left).length, abs=0.08)
    scores = route_scores(w, _along(left, 0.2), _surface(w))
    assert set(scores) == {"straight", "left"}
    assert scores["left"]["axis_fraction"] > 0.97 and scores["left"]["axis_offset_rms_m"] < 0.05
    assert scores["straight"]["axis_fraction"] < j.s / scores["straight"]["length_m"] + 0.1


def test_entering_the_chamber_is_the_first_point_inside_it():
    w = _named("chamber")
    path = _along(w.axis, 0.5)
    i = first_inside(path, w.open_spaces["chamber"])
    assert i is not None and path[i, 0] >= w.open_spaces["chamber"].centre[0] - 10.0 > path[i - 1, 0]
    assert first_inside(path[:i], w.open_spaces["chamber"]) is None
