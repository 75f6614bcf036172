"""Law (6) and the property of Theorem 1: once inside the disc of radius R the vehicle never
leaves it, and it keeps progressing along the axis."""

import math

import numpy as np
import pytest

from tunnel_common.geometry import angle_between, rotate_toward, unit
from tunnel_navigation.law import (
    MODE_COAST,
    MODE_END,
    MODE_M1,
    MODE_M2,
    AxisFollower,
    kinematic_step,
    navigation_law,
)


def test_m1_flies_along_a():
    d = navigation_law(np.zeros(3), np.array([1.0, 0.1, 0]), np.array([3.0, 0.1, 0]), 2.0, 1.5, 0.6, 0.1)
    assert d.mode == MODE_M1
    assert np.allclose(d.V, [2.0, 0, 0]) and d.h == pytest.approx(0.1)


def test_m2_turns_beta0_toward_the_axis_line():
    c = np.array([0.0, -1.4, 0.2])
    g1, g2 = np.array([1.0, 0, 0]), np.array([3.0, 0, 0])
    d = navigation_law(c, g1, g2, 1.0, 1.5, math.pi / 4, 0.1)
    assert d.mode == MODE_M2 and d.h >= 1.5 - 0.2
    assert np.linalg.norm(d.V) == pytest.approx(1.0)
    assert angle_between(d.V, g2 - g1) == pytest.approx(math.pi / 4)
    # it points toward the line: the next position is closer to it
    nxt = c + 0.1 * d.V
    assert np.linalg.norm(nxt[1:]) < np.linalg.norm(c[1:])
    # and the turn is in the plane of the line and c (no sideways component)
    n = unit(-c * np.array([0, 1, 1]))
    assert np.dot(d.V, np.cross([1, 0, 0], n)) == pytest.approx(0.0, abs=1e-12)


def test_degenerate_axis_raises():
    with pytest.raises(ValueError):
        navigation_law(np.zeros(3), np.ones(3), np.ones(3), 1.0, 1.5, 0.5, 0.1)


def test_kinematic_step():
    assert np.allclose(kinematic_step(np.zeros(3), np.array([1.0, 2, 3]), 0.1), [0.1, 0.2, 0.3])


def cylinder_lattice(axis_dir, radius, length, spacing=0.05):
    """A perfect straight tunnel along axis_dir through the origin, points on an even lattice."""
    s = np.arange(-2.0, length, spacing)
    per_ring = int(round(2 * np.pi * radius / spacing / 2)) * 2
    a = np.linspace(0, 2 * np.pi, per_ring, endpoint=False)
    w = unit(axis_dir)
    u = unit(np.cross(w, [0.3, 0.5, 0.8]))
    v = np.cross(w, u)
    S, A = np.meshgrid(s, a, indexing="ij")
    return (S.ravel()[:, None] * w + radius * np.cos(A).ravel()[:, None] * u
            + radius * np.sin(A).ravel()[:, None] * v)


def torus_lattice(big, radius, spacing=0.05, sector=(0.0, 2 * np.pi)):
    phis = np.linspace(0, 2 * np.pi, int(round(2 * np.pi * radius / spacing)), endpoint=False)
    parts = []
    for phi in phis:
        ring_r = big + radius * np.cos(phi)
        th = np.arange(sector[0], sector[1], spacing / ring_r)
        parts.append(np.stack([ring_r * np.cos(th), ring_r * np.sin(th), np.full(th.size, radius * np.sin(phi))], 1))
    return np.concatenate(parts)


def fly(points, params, c0, V0, steps, axis_distance, axis_tangent, coordinate):
    f = AxisFollower(params, V0)
    c = c0.copy()
    rs, qs, modes = [], [], []
    for _ in range(steps):
        st = f.step(c, points)
        assert st.mode in (MODE_M1, MODE_M2), f"sections lost: {st.sections.counts}"
        modes.append(st.mode)
        c = kinematic_step(c, st.V, params["delta"])
        rs.append(axis_distance(c))
        qs.append(coordinate(c))
        assert angle_between(st.V, axis_tangent(c)) < math.pi / 2  # always progressing
    return np.array(rs), np.array(qs), modes


@pytest.mark.parametrize("seed", range(12))
def test_theorem_1_straight_tunnels(seed):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(1.8, 3.0)
    R = radius - rng.uniform(0.4, 0.6)  # Assumption 3.2 with d_safe ~0.5
    v = rng.uniform(0.5, 2.0)
    delta = 0.1
    beta0 = rng.uniform(0.3, 1.0)
    d1 = rng.uniform(0.5, 1.5)
    params = dict(v=v, delta=delta, r=R, beta0=beta0, alpha=1.3, d1=d1, d2=d1 + rng.uniform(1.0, 2.0),
                  epsilon=0.1, d_sensing=20.0)
    w = unit(rng.normal(size=3))
    pts = cylinder_lattice(w, radius, 18.0)
    eps0 = v * delta
    # a start with r(c0) <= R - eps0 and a heading less than alpha from the axis (Assumption 3.1)
    off = unit(np.cross(w, rng.normal(size=3))) * rng.uniform(0, R - eps0)
    heading = rotate_toward(w, unit(np.cross(w, rng.normal(size=3))), rng.uniform(0, 1.0))
    steps = int(12.0 / (v * delta))

    def r_of(c):
        return np.linalg.norm(c - (c @ w) * w)

    rs, qs, _ = fly(pts, params, off, heading, steps, r_of, lambda c: w, lambda c: c @ w)
    assert rs.max() < R, f"left the disc of radius R={R:.2f}: max r={rs.max():.3f}"
    assert np.all(np.diff(qs) > 0), "the curvilinear coordinate must increase (4)"


@pytest.mark.parametrize("seed", range(4))
def test_theorem_1_curved_tunnel(seed):
    """A torus-shaped tunnel (curvy axis of radius 40 m): inside the disc of radius R, advancing."""
    rng = np.random.default_rng(100 + seed)
    big, radius = 40.0, 2.5
    params = dict(v=2.0, delta=0.1, r=1.5, beta0=rng.uniform(0.5, 0.8), alpha=1.3, d1=1.0, d2=3.0,
                  epsilon=0.1, d_sensing=10.0)
    ang = rng.uniform(0, 2 * np.pi)
    pts = torus_lattice(big, radius, sector=(ang - 0.3, ang + 0.9))  # the part of the ring flown
    tangent = np.array([-np.sin(ang), np.cos(ang), 0.0])
    c0 = np.array([np.cos(ang), np.sin(ang), 0.0]) * (big + rng.uniform(-0.8, 0.8)) + [0, 0, rng.uniform(-0.5, 0.5)]
    heading = rotate_toward(tangent, rng.normal(size=3), rng.uniform(0, 0.8))

    def r_of(c):
        return math.hypot(math.hypot(c[0], c[1]) - big, c[2])

    def tangent_of(c):
        return np.array([-c[1], c[0], 0.0])

    rs, qs, _ = fly(pts, params, c0, heading, 100, r_of, tangent_of, lambda c: math.atan2(c[1], c[0]))
    assert rs.max() < params["r"]
    turned = np.unwrap(qs)
    assert np.all(np.diff(turned) > 0) and turned[-1] - turned[0] > 0.4


def test_empty_sections_coast_then_terminate():
    pts = cylinder_lattice(np.array([1.0, 0, 0]), 2.0, 10.0, spacing=0.05)
    f = AxisFollower(dict(v=1.0, k_terminate=3, d_sensing=20.0), np.array([1.0, 0, 0]))
    c = np.array([9.0, 0.0, 0.0])  # both planes ahead lie beyond the tunnel's end
    modes = []
    for _ in range(4):
        st = f.step(c, pts)
        modes.append(st.mode)
        assert np.allclose(st.V, [1.0, 0, 0])  # coasting keeps the last input
        if st.terminated:
            break
        c = kinematic_step(c, st.V, 0.1)
    assert modes == [MODE_COAST, MODE_COAST, MODE_END]
    # one good cycle resets the counter
    st = f.step(np.array([2.0, 0, 0]), pts)
    assert st.mode in (MODE_M1, MODE_M2) and st.counter == 0
