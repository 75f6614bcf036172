"""The route policy (mode M3) and the sizing on synthetic walls: a straight pipe, a T junction (branch
to the left), a chamber; the vehicle at the origin of map = base_link, flying +x."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_perception.junctions import (
    GATE_MEMORY,
    PROBE_REACH,
    RADIUS_BUCKET,
    RoutePolicy,
    angular_coverage,
    is_junction,
)
from tunnel_perception.sections import extract_sections
from tunnel_perception.sizing import SectionSizer, section_radius

D = np.array([1.25, 1.5, 1.75])
EYE = np.eye(3)


def pipe(x0: float, x1: float, radius: float = 1.0, n: int = 20000, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.uniform(x0, x1, n)
    a = rng.uniform(0, 2 * math.pi, n)
    return np.stack([x, radius * np.cos(a), radius * np.sin(a)], axis=1)


def t_junction(centre_x: float, radius: float = 1.0, seed: int = 3) -> np.ndarray:
    """A pipe along x whose left wall opens at centre_x into a square branch along +y (floor, roof,
    the two side walls of the branch out to y = 6)."""
    RNG = np.random.default_rng(seed + 1)
    main = pipe(-2.0, 8.0, radius, seed=seed)
    gap = (main[:, 1] > 0.3) & (np.abs(main[:, 0] - centre_x) < radius)
    main = main[~gap]
    n = 6000
    y = RNG.uniform(radius * 0.3, 6.0, n)
    side = RNG.uniform(-radius, radius, n)
    floor = np.stack([centre_x + side, y, np.full(n, -radius)], axis=1)
    roof = np.stack([centre_x + side, y, np.full(n, radius)], axis=1)
    walls = np.stack([centre_x + np.sign(side) * radius, y, RNG.uniform(-radius, radius, n)], axis=1)
    return np.vstack([main, floor, roof, walls])


X = np.array([1.0, 0.0, 0.0])


def sections(points: np.ndarray, c: np.ndarray, F: np.ndarray = X):
    sec = extract_sections(points - c, np.zeros(3), F, D, 0.1, 8.0)
    g = sec.centroids.copy()
    g[sec.counts < 5] = np.nan
    return sec, g


def policy(**params) -> RoutePolicy:
    p = RoutePolicy(params)
    p.begin(EYE, np.zeros(3), 0.0, 1.0)
    p.seed(EYE, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    return p


def fly(p: RoutePolicy, world: np.ndarray, xs, radius=lambda x: 1.0) -> list[tuple[float, str, np.ndarray]]:
    """Cycles with the vehicle at (x, 0, 0), poses = translations, the sizer's radius ``radius(x)``;
    (x, mode, selected centroids)."""
    out = []
    for x in xs:
        c = np.array([x, 0.0, 0.0])
        F = p.begin(EYE, c, x, radius(x))
        sec, g = sections(world, c, np.array([1.0, 0.0, 0.0]) if F is None else F)
        p.observe(sec)  # the probe: here the same near sections
        chosen = p.select(sec, g, 5)
        valid = chosen[np.isfinite(chosen[:, 0])]
        if len(valid) >= 2:
            p.accept(valid[0], valid[-1])
        out.append((x, p.state.mode, chosen))
    return out


def test_coverage_and_radius_of_a_pipe_and_of_a_floor():
    ring = pipe(1.4, 1.6)
    assert angular_coverage(ring, np.zeros(3), np.array([1.0, 0.0, 0.0])) == 1.0
    floor = ring[ring[:, 2] < -0.9]
    assert angular_coverage(floor, np.zeros(3), np.array([1.0, 0.0, 0.0])) <= 0.34
    sec, _ = sections(pipe(-2, 8, radius=2.5), np.zeros(3))
    assert section_radius(sec.points, sec.labels, 5) == pytest.approx(2.5, abs=0.05)


def test_a_straight_pipe_is_no_junction_and_its_centroids_are_kept():
    p = policy()
    world = pipe(-2.0, 10.0)
    assert all(mode == "tunnel" for _, mode, _ in fly(p, world, np.arange(0.0, 4.0, 0.2)))
    sec, g = sections(world, np.zeros(3))
    np.testing.assert_array_equal(p.select(sec, g, 5), g)
    assert p.state.junctions == 0 and p.ended is None


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_a_t_junction_is_passed_straight_on_by_default(seed):
    world = t_junction(centre_x=4.0, seed=seed)
    p = policy()
    runs = fly(p, world, np.arange(0.0, 7.0, 0.1))
    modes = [m for _, m, _ in runs]
    assert "junction" in modes and modes[-1] == "tunnel"  # met, then left behind
    assert p.state.junctions == 1 and p.ended is None
    for x, mode, chosen in runs:
        if mode == "junction":
            assert np.all(np.abs(chosen[:, 1]) < 0.3), (x, chosen)  # on the axis, not pulled into the branch
    sec, g = sections(world, np.array([2.5, 0.0, 0.0]))
    assert is_junction(sec, np.zeros(3), np.array([1.0, 0.0, 0.0]), 1.8, 0.05)
    assert np.nanmax(g[:, 1]) > 0.3  # the paper's centroids would be pulled into the branch


def test_a_mouth_that_widens_the_measured_radius_does_not_widen_the_gate():
    """A branch's mouth in the sections inflates the sizer's radius before the branch's walls pass
    the gate (a Y junction's mouth opens slowly). The gate is sized with the least radius of the
    last GATE_MEMORY radii of travel, so it does not move out with the mouth."""
    world = t_junction(centre_x=4.0)
    inflating = lambda x: 1.0 + 0.8 * min(max(x - 1.5, 0.0) / 1.5, 1.0)  # noqa: E731  1.0 -> 1.8 m
    p = policy()
    modes = [m for _, m, _ in fly(p, world, np.arange(0.0, 4.0, 0.1), inflating)]
    assert "junction" in modes
    assert p._lines()[2] == pytest.approx(2.2 * 1.0)  # the radius before the mouth, 2.2 gates
    wide = policy()  # the tunnel really is that wide for longer than the memory: the gate follows
    fly(wide, pipe(-2.0, 20.0, radius=1.8), np.arange(0.0, 14.0, 0.1), inflating)
    assert wide._lines()[2] == pytest.approx(2.2 * 1.8)
    for _ in range(1000):  # hovering: the memory stays bounded
        wide.begin(EYE, np.array([8.0, 0.0, 0.0]), 8.0, 1.8)
    assert len(wide._radii) <= GATE_MEMORY * 1.8 / RADIUS_BUCKET + 1


def test_the_reference_line_does_not_follow_a_g1_pulled_sideways_at_once():
    """A G1 pulled more than PULL radii off the reference line in one cycle (a mouth coming into
    view, before the junction is seen) does not move the line; a G1 that stays there for
    junction_memory metres of travel (the tunnel really goes on there) does."""
    p = policy()
    for x in np.arange(0.0, 2.0, 0.1):  # along the axis: the line follows
        p.begin(EYE, np.array([x, 0.0, 0.0]), x, 1.0)
        p.accept(np.array([1.25, 0.0, 0.0]), np.array([1.75, 0.0, 0.0]))
    assert p.reference[0][0] == pytest.approx(1.9 + 1.25)
    pulled = np.array([1.25, -0.6, 0.0])  # 0.6 radii off, at once
    for x in np.arange(2.0, 4.0, 0.1):
        p.begin(EYE, np.array([x, 0.0, 0.0]), x, 1.0)
        p.accept(pulled, pulled + np.array([0.5, 0.0, 0.0]))
    assert abs(p.reference[0][1]) < 1e-9  # held on the axis
    for x in np.arange(4.0, 5.5, 0.1):
        p.begin(EYE, np.array([x, 0.0, 0.0]), x, 1.0)
        p.accept(pulled, pulled + np.array([0.5, 0.0, 0.0]))
    assert p.reference[0][1] == pytest.approx(-0.6)  # followed after junction_memory (3 m) of travel


def test_told_left_it_turns_into_the_branch_once_abreast_of_it():
    world = t_junction(centre_x=4.0)
    p = policy(route=["left"])
    turned = None
    for x in np.arange(0.0, 4.6, 0.1):
        fly(p, world, [x])
        if p.state.mode == "turn":
            turned = x
            break
    assert turned is not None and 3.5 <= turned <= 4.3, turned  # abreast of the branch at x = 4
    branch = p.state.branch
    assert branch is not None and branch[1] > 0.95  # +y: the branch's direction
    # from the branch's mouth the sections are cut along the branch and their centroids lie in it
    c = np.array([turned, 0.0, 0.0])
    F = p.begin(EYE, c, turned, 1.0)
    np.testing.assert_allclose(F, [0.0, 1.0, 0.0], atol=0.1)
    _, g = sections(world, c, F)
    g = g + c  # sections() works relative to the vehicle
    assert np.all(np.abs(g[:, 0] - 4.0) < 0.4) and np.all(g[:, 1] > 1.0)
    for x in np.arange(turned, turned + 1.0, 0.1):  # flying along the branch: it is the tunnel now
        c = np.array([turned, x - turned, 0.0])
        p.begin(EYE, c, x, 1.0)
        _, g = sections(world, c, branch)
        p.accept(g[0], g[-1])
    assert p.state.mode == "tunnel" and p.reference[1][1] > 0.95


def test_an_open_space_ends_the_mission():
    """A pipe that opens into a 20 m chamber: floor only around the axis line."""
    n = 40000
    rng = np.random.default_rng(5)
    floor = np.stack([rng.uniform(3.0, 23.0, n), rng.uniform(-10.0, 10.0, n), np.full(n, -1.0)], axis=1)
    world = np.vstack([pipe(-2.0, 3.0), floor])
    p = policy()
    ended_at = next((x for x, _, _ in fly(p, world, np.arange(0.0, 12.0, 0.2)) if p.ended), None)
    assert p.ended and "open space" in p.ended and p.state.mode == "open"
    assert ended_at < 3.0 + (8.0 + 1.0) * 1.0  # within the junction's length limit


def test_no_line_point_is_placed_beyond_the_range_seen():
    """In a junction, a section without a surrounding corridor takes the reference line's point in
    its plane; a line nearly parallel to the planes meets them tens of metres off, where W_s has no
    point to show it unsafe. Beyond the range the sections were read to, no point is placed."""
    p = policy()
    world = t_junction(centre_x=4.0)
    x = next(x for x in np.arange(0.0, 7.0, 0.1) if fly(p, world, [x])[-1][1] == "junction")
    c = np.array([x, 0.0, 0.0])
    a = math.radians(88.0)  # the line swung almost across the sections' heading
    p.reference = (c.copy(), np.array([math.cos(a), math.sin(a), 0.0]))
    rng = np.random.default_rng(7)
    floor = np.stack([rng.uniform(x, x + 8.0, 20000), rng.uniform(-4.0, 4.0, 20000), np.full(20000, -1.0)], axis=1)
    sec, g = sections(floor, c)  # a floor alone: no corridor surrounds the line, every section is open
    unbounded = p.select(sec, g, 5)
    assert np.all(np.linalg.norm(unbounded, axis=1) > 20.0)  # far off, where nothing was seen
    bounded = p.select(sec, g, 5, reach=8.0)
    assert np.all(np.isnan(bounded))
    near = p.select(sec, g, 5, reach=100.0)  # within reach the line's points stay
    np.testing.assert_allclose(near, unbounded)


def test_routes_are_validated_and_replaced():
    p = policy()
    p.set_route(["Left", "straight"])
    assert p.queue == ["left", "straight"]
    with pytest.raises(ValueError, match="route 'back'"):
        p.set_route(["back"])


def test_the_sizer_moves_the_sections_out_to_the_nearest_whole_cross_section():
    """A 2.5 m pipe of which only what a forward camera sees from the origin is known (58 deg
    vertical field): the near rings hold a band of the walls; from ~3.9 m on the roof and the floor
    left unseen are narrower than sizing_max_gap (60 deg: D tan 29 deg >= 2.5 cos 30 deg)."""
    base = np.array([1.25, 1.5, 1.75])
    world = pipe(-2, 12, radius=2.5, n=60000)
    seen = world[(world[:, 0] > 0) & (np.abs(np.arctan2(world[:, 2], world[:, 0])) < math.radians(29))
                 & (np.abs(np.arctan2(world[:, 1], world[:, 0])) < math.radians(43.5))]
    auto = SectionSizer({"section_sizing": "auto"}, base, 5.0)
    auto.radius = 2.5
    geo = auto.geometry(seen, X, 0.1, 5)
    assert 3.5 <= geo.distances[0] <= 4.5, geo.distances  # 2.5 cos 30 deg / tan 29 deg = 3.9 m
    np.testing.assert_allclose(np.diff(geo.distances), np.diff(base))
    assert geo.max_range >= math.hypot(geo.distances[-1], 5.0) - 0.2
    # the whole pipe known (the local map after a while): back in, one step a cycle
    steps = [auto.geometry(world, X, 0.1, 5).distances[0] for _ in range(20)]
    assert steps[0] == pytest.approx(geo.distances[0] - 0.25) and steps[-1] == pytest.approx(1.25)
    fixed = SectionSizer({"section_sizing": "fixed"}, base, 5.0)
    np.testing.assert_array_equal(fixed.geometry(seen, X, 0.1, 5).distances, base)


def test_the_sections_never_jump_past_a_branch_mouth():
    """Whole rings up to a mouth 2.4 m ahead (the left half of the pipe open for 2 m, nothing in
    range beyond it) and whole again past it: the sections are compressed to the whole run before
    the mouth instead of moving out past it, into the junction."""
    base = np.array([1.0, 2.0, 3.0])
    world = pipe(-2, 12, radius=1.0, n=60000)
    world = world[~((world[:, 0] > 2.4) & (world[:, 0] < 4.5) & (world[:, 1] > 0.0))]
    sizer = SectionSizer({"section_sizing": "auto"}, base, 5.0)
    sizer.radius = 1.0
    geo = sizer.geometry(world, X, 0.1, 5)
    assert geo.distances[0] == pytest.approx(1.0) and 1.5 <= geo.distances[-1] <= 2.4, geo.distances
    np.testing.assert_allclose(np.diff(geo.distances), np.diff(geo.distances)[0])  # evenly spaced


def test_the_radius_is_measured_and_held_in_a_junction():
    base = np.array([1.25, 1.5, 1.75])
    sec, _ = sections(pipe(-2, 8, radius=2.5), np.zeros(3))
    sizer = SectionSizer({}, base, 5.0)
    for t in range(5):
        sizer.update(sec.points, sec.labels, 5, float(t))
    assert sizer.radius == pytest.approx(2.5, abs=0.05) and sizer.settled
    held = SectionSizer({}, base, 5.0)
    held.update(sec.points, sec.labels, 5, 0.0, hold=True)
    assert held.radius is None and not held.settled


def test_the_probe_sections_reach_past_the_gate():
    route = RoutePolicy({"junction_gate": 2.2})
    route.begin(np.eye(3), np.zeros(3), 0.0, 2.0)  # a 2 m tunnel radius: the gate is 4.4 m
    reach = route.probe_range(1.75, 0.1)
    assert reach == pytest.approx(math.hypot(1.85, PROBE_REACH * 4.4))
    assert reach > math.hypot(1.85, 4.4) + 1.0  # a branch wall a metre beyond the gate is in them


def test_a_junction_whose_straight_corridor_is_closed_is_a_bend():
    """The sections' own centroids are followed once the corridor met a wall (core: the estimate said
    corridor_closed): no corridor selection, the reference line follows them, and the queued route
    is given back for the next junction; a junction with a pending turn keeps its route."""
    world = t_junction(centre_x=4.0)
    p = policy(route=["straight", "left"])
    fly(p, world, np.arange(0.0, 3.6, 0.1))
    assert p.state.mode == "junction" and p.queue == ["left"] and p.state.junctions == 1
    p.corridor_closed()
    assert p.state.mode == "bend" and p.queue == ["straight", "left"] and p.state.junctions == 0
    sec, g = sections(world, np.array([3.6, 0.0, 0.0]))
    np.testing.assert_array_equal(p.select(sec, g, 5), g)
    before = p.reference[1].copy()
    p.begin(EYE, np.array([3.7, 0.0, 0.0]), 3.7, 1.0)
    p.accept(np.array([1.0, 0.5, 0.0]), np.array([1.5, 1.2, 0.0]))  # the sections lead to the left
    assert p.reference[1][1] > before[1] + 0.01  # the reference follows them
    turning = policy(route=["left"])
    fly(turning, world, np.arange(0.0, 3.0, 0.1))
    assert turning.state.mode == "approach"
    turning.corridor_closed()
    assert turning.state.mode == "approach" and turning.state.route == "left" and turning.state.junctions == 1
