"""Wall meshes of free space given as a signed distance field (SDF) on a voxel grid.

Why an SDF: a sweep (:func:`tunnel_sim.tunnel_mesh.sweep`) makes one tube around one axis.
Junctions, chambers and clutter are unions and differences of volumes, which are a ``min`` /
``max`` of their distance fields, so the wall of the result has real openings where tunnels
meet, with no mesh surgery. Free space is the set ``f < 0`` of

    f = max( min(min_i tube_i, min_j room_j) + roughness noise,  max_k -solid_k )

sampled on a grid of ``voxel`` metres:

- tubes are cross-sections (circle, rectangle, arch) swept along axis polylines; a point
  between the bisector planes of a segment's ends (the mitre joints of ``sweep``: sharp corners
  are exact) gets the distance to that segment's prism, a point past the tube's first or last
  plane the distance to the capped prism;
- rooms are free boxes (chambers), solids (boxes, cylinders) are clutter;
- the roughness is smooth value noise added near the wall (not to the clutter).

Each primitive is evaluated only in its bounding box plus a band of a few voxels; elsewhere f
keeps the value ``+band`` (rock). The wall is the zero level set, extracted by **surface nets**:
one vertex per cell whose corners change sign (the mean of the zero crossings on its edges), one
quad per grid edge that changes sign, facing free space. The grid's border is rock, so the
surface is closed (every grid edge that changes sign has its four cells): ray parity
(``WallSurface.is_inside``) holds and distances are accurate to a few percent of a voxel on
smooth walls; sharp edges (a box's, a rectangle's corners) are rounded over about half a voxel.
(Marching cubes needs its case tables and gives about twice the triangles; surface nets need no
table and give well-shaped quads. Open3D has no extraction from a plain grid.) A flat wall gets
about 2 / voxel^2 triangles per m^2; a grid larger than ``MAX_VOXELS`` gets a coarser voxel.

Open tunnel ends: a tube marked open is extended past its end, and the triangles beyond the end
plane (within the tube's reach of the end point) are removed afterwards (:func:`trim_open_ends`),
so the tunnel ends in a hole, like the swept worlds.

All kernels are numba (``cache=True``: the first process on a machine compiles them, ~20 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.world import Box, Cylinder

KIND_CODES = {"circle": 0, "rect": 1, "arch": 2}


@dataclass(frozen=True)
class Section:
    """A cross-section in the section plane (u left, w up, the axis at the origin): ``kind``
    circle (radius ``half_width``), rect or arch (flat floor ``floor_below`` under the axis,
    vertical sides at +-half_width, roof ``height`` above the floor; the arch's roof is a half
    circle of radius half_width)."""

    kind: str
    half_width: float
    height: float
    floor_below: float

    @staticmethod
    def circle(radius: float) -> Section:
        return Section("circle", radius, 2 * radius, radius)

    @property
    def centre_above_axis(self) -> float:
        """Height of the section's mid-height point above the axis (0 for the usual mid-height axis)."""
        return self.height / 2 - self.floor_below

    def roof_above_floor(self, u: float) -> float:
        """Height of the roof above the floor at lateral offset u (|u| <= half_width)."""
        if self.kind == "circle":
            return self.half_width + math.sqrt(max(self.half_width**2 - u * u, 0.0))
        if self.kind == "rect":
            return self.height
        wall = self.height - self.half_width
        return wall + math.sqrt(max(self.half_width**2 - u * u, 0.0))


@dataclass(frozen=True)
class Tube:
    """Free space swept along ``axis`` (M, 3) with ``sections`` (one, or one per axis vertex,
    interpolated linearly along each segment); ``up`` as in tunnel_mesh.sweep; an open end is a
    hole in the wall, a closed one a flat face."""

    axis: np.ndarray
    sections: Section | tuple[Section, ...]
    up: str = "gravity"
    open_start: bool = True
    open_end: bool = True

    def section(self, i: int) -> Section:
        return self.sections if isinstance(self.sections, Section) else self.sections[i]


@dataclass(frozen=True)
class Roughness:
    """Smooth value noise added to the free-space field near the wall: the wall moves by at most
    ``amplitude`` metres (two octaves: correlation lengths ``length`` and length / 2.5)."""

    amplitude: float = 0.0
    length: float = 1.0
    seed: int = 0


@dataclass(frozen=True)
class FreeSpace:
    tubes: tuple[Tube, ...]
    rooms: tuple[Box, ...] = ()
    solids: tuple[Box | Cylinder, ...] = ()
    roughness: Roughness = Roughness()


@dataclass(frozen=True)
class Grid:
    origin: np.ndarray  # (3,) position of voxel corner (0, 0, 0)
    voxel: float
    shape: tuple[int, int, int]


@dataclass(frozen=True)
class OpenEnd:
    """A hole: triangles beyond ``point`` along ``outward`` and within ``reach`` of it are removed."""

    point: np.ndarray
    outward: np.ndarray
    reach: float


# --- the field --------------------------------------------------------------------------

def tube_segments(tube: Tube, extend: float) -> dict[str, np.ndarray]:
    """Per-segment arrays of a tube for :func:`_carve_tubes`: endpoints, frames, bisector cap
    normals, section kinds and (half_width, floor_below, height) at both ends. Open ends are
    extended by ``extend`` metres along the end tangents; collinear runs of equal sections merge."""
    axis = np.asarray(tube.axis, dtype=float)
    secs = [tube.section(i) for i in range(axis.shape[0])]
    keep = [0]
    for i in range(1, axis.shape[0] - 1):  # drop straight-through vertices of equal sections
        t_in, t_out = unit_rows(axis[i] - axis[keep[-1]]), unit_rows(axis[i + 1] - axis[i])
        if float(t_in @ t_out) < 1 - 1e-10 or not (secs[keep[-1]] == secs[i] == secs[i + 1]):
            keep.append(i)
    keep.append(axis.shape[0] - 1)
    axis = axis[keep].copy()
    secs = [secs[i] for i in keep]
    if len({s.kind for s in secs}) != 1:
        raise ValueError("a tube keeps one section kind")
    t = unit_rows(np.diff(axis, axis=0))
    if tube.open_start:
        axis[0] -= extend * t[0]
    if tube.open_end:
        axis[-1] += extend * t[-1]
    ups = tm.segment_ups(t, tube.up)
    left = np.cross(ups, t)
    n_vertex = np.vstack([t[:1], unit_rows(t[:-1] + t[1:]), t[-1:]])
    params = np.array([[s.half_width, s.floor_below, s.height] for s in secs])
    return dict(a=axis[:-1], b=axis[1:], t=t, left=left, up=ups, na=n_vertex[:-1], nb=n_vertex[1:],
                kind=np.full(t.shape[0], KIND_CODES[secs[0].kind], dtype=np.int64), p0=params[:-1], p1=params[1:])


def unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def tube_reach(tube: Tube) -> float:
    """Largest distance of the tube's wall from its axis."""
    r = 0.0
    for i in range(np.asarray(tube.axis).shape[0]):
        s = tube.section(i)
        r = max(r, math.hypot(s.half_width, max(s.floor_below, s.height - s.floor_below)))
    return r


#: Voxels of the densest grid built: larger worlds get a coarser voxel (about 50 MB of float32).
MAX_VOXELS = 12_000_000


def grid_voxel(space: FreeSpace, voxel: float, max_voxels: int = MAX_VOXELS) -> float:
    """``voxel``, or a coarser one whose grid holds at most ``max_voxels`` voxels."""
    for _ in range(20):  # the border grows with the voxel and the size rounds up: iterate
        _, shape, _ = _layout(space, voxel)
        n = float(np.prod(shape))
        if n <= max_voxels:
            return voxel
        voxel *= max((n / max_voxels) ** (1 / 3), 1.01)
    raise ValueError(f"no voxel gives a grid of at most {max_voxels} voxels")


def _band(space: FreeSpace, voxel: float, band_voxels: float = 3.0) -> float:
    return band_voxels * voxel + 2 * space.roughness.amplitude


def _layout(space: FreeSpace, voxel: float) -> tuple[np.ndarray, tuple[int, int, int], list[dict[str, np.ndarray]]]:
    """(grid origin, grid shape, tube segments) for ``voxel``."""
    band = _band(space, voxel)
    segs = [tube_segments(tube, 2 * voxel + band) for tube in space.tubes]
    lo, hi = _bounds(space, segs)
    origin = lo - band - 2 * voxel
    shape = tuple(int(n) for n in np.ceil((hi + band + 2 * voxel - origin) / voxel).astype(int) + 1)
    return origin, shape, segs


def free_space_field(space: FreeSpace, voxel: float) -> tuple[np.ndarray, Grid]:
    """(f, grid): the signed distance field of ``space`` (negative in free space) on a grid that
    holds all of it with a border of rock. |f| is exact within ``band`` (3 voxels + twice the
    roughness) of the free-space primitives and clamped to +band beyond."""
    rough = space.roughness
    band = _band(space, voxel)
    origin, shape, segs = _layout(space, voxel)
    f = np.full(shape, band, dtype=np.float32)
    for s in segs:
        _carve_tubes(f, origin, voxel, s["a"], s["b"], s["t"], s["left"], s["up"], s["na"], s["nb"], s["kind"],
                     s["p0"], s["p1"], band)
    for room in space.rooms:
        _box_field(f, origin, voxel, np.asarray(room.centre, float), room.rotation, np.asarray(room.size) / 2,
                   band, False)
    if rough.amplitude > 0:
        rng = np.random.default_rng(rough.seed)
        for length, weight in ((rough.length, 1.0 / 1.4), (rough.length / 2.5, 0.4 / 1.4)):
            n_lat = np.ceil(np.array(shape) * voxel / length).astype(int) + 2
            lattice = rng.uniform(-1.0, 1.0, tuple(n_lat))
            _add_value_noise(f, voxel / length, lattice, rough.amplitude * weight, band)
    for solid in space.solids:
        if isinstance(solid, Box):
            _box_field(f, origin, voxel, np.asarray(solid.centre, float), solid.rotation,
                       np.asarray(solid.size) / 2, band, True)
        else:
            _cylinder_field(f, origin, voxel, np.asarray(solid.p0, float), np.asarray(solid.p1, float),
                            float(solid.radius), band)
    return f, Grid(origin, voxel, shape)


def _bounds(space: FreeSpace, segs: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    pts = []
    for s in segs:  # the boxes of _carve_tubes, without the band
        hw = np.maximum(s["p0"][:, 0], s["p1"][:, 0])[:, None]
        vert = np.max(np.stack([s["p0"][:, 1], s["p1"][:, 1], s["p0"][:, 2] - s["p0"][:, 1],
                                s["p1"][:, 2] - s["p1"][:, 1]], axis=1), axis=1)[:, None]
        reach = np.hypot(hw, vert)
        side = hw * np.abs(s["left"]) + vert * np.abs(s["up"])
        for p, n, sign in ((s["a"], s["na"], -1.0), (s["b"], s["nb"], 1.0)):
            c = np.clip(np.abs(np.sum(s["t"] * n, axis=1, keepdims=True)), 1e-3, 1.0)
            tip = p + sign * reach * np.sqrt(1 - c * c) / c * s["t"]
            pts += [tip - side, tip + side]
    for room in space.rooms:
        ext = np.abs(room.rotation.T) @ (np.asarray(room.size) / 2)
        pts += [room.centre - ext, room.centre + ext]
    allp = np.vstack(pts)
    return allp.min(axis=0), allp.max(axis=0)


@numba.njit(cache=True, inline="always")
def _box2(u, w, hu, hw):
    """2D box distance, box centred at the origin with half sizes hu, hw."""
    qx, qy = abs(u) - hu, abs(w) - hw
    ox, oy = max(qx, 0.0), max(qy, 0.0)
    return math.sqrt(ox * ox + oy * oy) + min(max(qx, qy), 0.0)


@numba.njit(cache=True, inline="always")
def _section_distance(kind, u, w, hw, fb, height):
    """Signed distance in the section plane (negative inside) of a circle / rect / arch."""
    if kind == 0:
        return math.sqrt(u * u + w * w) - hw
    if kind == 1:
        return _box2(u, w - (height / 2 - fb), hw, height / 2)
    # (box up to the roof circle's centre, union the whole circle), cut by the floor: no cut
    # plane runs through the inside, where it would leave f ~ 0
    wall_top = height - fb - hw  # the roof circle's centre, above the axis
    lower = _box2(u, w - (wall_top - fb) / 2, hw, (wall_top + fb) / 2)
    roof = math.sqrt(u * u + (w - wall_top) ** 2) - hw
    return max(min(lower, roof), -fb - w)


@numba.njit(cache=True)
def _index_range(lo, hi, origin, h, n):
    i0 = max(0, int(math.floor((lo - origin) / h)))
    i1 = min(n - 1, int(math.ceil((hi - origin) / h)))
    return i0, i1


@numba.njit(cache=True)
def _carve_tubes(f, origin, h, a, b, t, left, up, na, nb, kind, p0, p1, band):
    """f = min(f, tube distance) over each segment's bounding box. A point between a segment's
    joint planes gets the distance to that segment's (infinite) prism; past the tube's first or
    last plane, the distance to the capped prism. (Clipping every segment by its joint planes,
    max(prism, caps), would leave f ~ 0 on the joint planes inside the tube.)"""
    nx, ny, nz = f.shape
    n_seg = a.shape[0]
    for s in range(n_seg):
        reach, hw_max, v_max = 0.0, 0.0, 0.0
        for p in (p0[s], p1[s]):
            reach = max(reach, math.sqrt(p[0] ** 2 + max(p[1], p[2] - p[1]) ** 2))
            hw_max = max(hw_max, p[0])
            v_max = max(v_max, p[1], p[2] - p[1])
        ca = max(abs(t[s, 0] * na[s, 0] + t[s, 1] * na[s, 1] + t[s, 2] * na[s, 2]), 1e-3)
        cb = max(abs(t[s, 0] * nb[s, 0] + t[s, 1] * nb[s, 1] + t[s, 2] * nb[s, 2]), 1e-3)
        over_a = reach * math.sqrt(1 - min(ca * ca, 1.0)) / ca
        over_b = reach * math.sqrt(1 - min(cb * cb, 1.0)) / cb
        length = 0.0
        for d in range(3):
            length += (b[s, d] - a[s, d]) ** 2
        length = math.sqrt(length)
        lo = np.empty(3)
        hi = np.empty(3)
        for d in range(3):
            ea, eb = a[s, d] - over_a * t[s, d], b[s, d] + over_b * t[s, d]
            side = hw_max * abs(left[s, d]) + v_max * abs(up[s, d]) + band
            lo[d] = min(ea, eb) - side
            hi[d] = max(ea, eb) + side
        i0, i1 = _index_range(lo[0], hi[0], origin[0], h, nx)
        j0, j1 = _index_range(lo[1], hi[1], origin[1], h, ny)
        k0, k1 = _index_range(lo[2], hi[2], origin[2], h, nz)
        for i in range(i0, i1 + 1):
            x = origin[0] + h * i
            for j in range(j0, j1 + 1):
                y = origin[1] + h * j
                for k in range(k0, k1 + 1):
                    z = origin[2] + h * k
                    rx, ry, rz = x - a[s, 0], y - a[s, 1], z - a[s, 2]
                    cap_a = -(rx * na[s, 0] + ry * na[s, 1] + rz * na[s, 2])
                    cap_b = (x - b[s, 0]) * nb[s, 0] + (y - b[s, 1]) * nb[s, 1] + (z - b[s, 2]) * nb[s, 2]
                    if (cap_a > 0 and s > 0) or (cap_b > 0 and s < n_seg - 1):
                        continue  # beyond a joint: the neighbouring segment's point
                    cap = -1e30
                    if s == 0:
                        cap = cap_a
                    if s == n_seg - 1:
                        cap = max(cap, cap_b)
                    if cap >= f[i, j, k]:
                        continue
                    along = rx * t[s, 0] + ry * t[s, 1] + rz * t[s, 2]
                    fr = min(max(along / length, 0.0), 1.0)
                    hw = p0[s, 0] + fr * (p1[s, 0] - p0[s, 0])
                    fb = p0[s, 1] + fr * (p1[s, 1] - p0[s, 1])
                    ht = p0[s, 2] + fr * (p1[s, 2] - p0[s, 2])
                    u = rx * left[s, 0] + ry * left[s, 1] + rz * left[s, 2]
                    w = rx * up[s, 0] + ry * up[s, 1] + rz * up[s, 2]
                    d = max(_section_distance(kind[s], u, w, hw, fb, ht), cap)
                    if d < f[i, j, k]:
                        f[i, j, k] = d


@numba.njit(cache=True)
def _box_field(f, origin, h, centre, rot, half, band, solid):
    """Free box (f = min(f, d)) or solid box (f = max(f, -d)) over its bounding box."""
    nx, ny, nz = f.shape
    ext = np.abs(rot.T) @ half + band
    i0, i1 = _index_range(centre[0] - ext[0], centre[0] + ext[0], origin[0], h, nx)
    j0, j1 = _index_range(centre[1] - ext[1], centre[1] + ext[1], origin[1], h, ny)
    k0, k1 = _index_range(centre[2] - ext[2], centre[2] + ext[2], origin[2], h, nz)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for k in range(k0, k1 + 1):
                rx = origin[0] + h * i - centre[0]
                ry = origin[1] + h * j - centre[1]
                rz = origin[2] + h * k - centre[2]
                out2 = 0.0
                inner = -1e30
                for d in range(3):
                    q = abs(rot[d, 0] * rx + rot[d, 1] * ry + rot[d, 2] * rz) - half[d]
                    out2 += max(q, 0.0) ** 2
                    inner = max(inner, q)
                dist = math.sqrt(out2) + min(inner, 0.0)
                if solid:
                    if -dist > f[i, j, k]:
                        f[i, j, k] = -dist
                elif dist < f[i, j, k]:
                    f[i, j, k] = dist


@numba.njit(cache=True)
def _cylinder_field(f, origin, h, p0, p1, radius, band):
    """Solid flat-ended cylinder: f = max(f, -d) over its bounding box."""
    nx, ny, nz = f.shape
    axis = p1 - p0
    length = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    t = axis / length
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        side = radius * math.sqrt(max(1 - t[d] ** 2, 0.0)) + band
        lo[d] = min(p0[d], p1[d]) - side
        hi[d] = max(p0[d], p1[d]) + side
    i0, i1 = _index_range(lo[0], hi[0], origin[0], h, nx)
    j0, j1 = _index_range(lo[1], hi[1], origin[1], h, ny)
    k0, k1 = _index_range(lo[2], hi[2], origin[2], h, nz)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for k in range(k0, k1 + 1):
                rx = origin[0] + h * i - p0[0]
                ry = origin[1] + h * j - p0[1]
                rz = origin[2] + h * k - p0[2]
                along = rx * t[0] + ry * t[1] + rz * t[2]
                px, py, pz = rx - along * t[0], ry - along * t[1], rz - along * t[2]
                qr = math.sqrt(px * px + py * py + pz * pz) - radius
                qa = abs(along - length / 2) - length / 2
                dist = math.sqrt(max(qr, 0.0) ** 2 + max(qa, 0.0) ** 2) + min(max(qr, qa), 0.0)
                if -dist > f[i, j, k]:
                    f[i, j, k] = -dist


@numba.njit(cache=True)
def _add_value_noise(f, scale, lattice, amplitude, band):
    """f += amplitude * (trilinear, smoothstep-weighted value noise) where |f| < band; voxel
    (i, j, k) sits at lattice coordinates (i, j, k) * scale."""
    nx, ny, nz = f.shape
    for i in range(nx):
        gx = i * scale
        ix = int(gx)
        fx = gx - ix
        wx = fx * fx * (3 - 2 * fx)
        for j in range(ny):
            gy = j * scale
            iy = int(gy)
            fy = gy - iy
            wy = fy * fy * (3 - 2 * fy)
            for k in range(nz):
                v = f[i, j, k]
                if v >= band or v <= -band:
                    continue
                gz = k * scale
                iz = int(gz)
                fz = gz - iz
                wz = fz * fz * (3 - 2 * fz)
                c00 = lattice[ix, iy, iz] * (1 - wx) + lattice[ix + 1, iy, iz] * wx
                c10 = lattice[ix, iy + 1, iz] * (1 - wx) + lattice[ix + 1, iy + 1, iz] * wx
                c01 = lattice[ix, iy, iz + 1] * (1 - wx) + lattice[ix + 1, iy, iz + 1] * wx
                c11 = lattice[ix, iy + 1, iz + 1] * (1 - wx) + lattice[ix + 1, iy + 1, iz + 1] * wx
                c0 = c00 * (1 - wy) + c10 * wy
                c1 = c01 * (1 - wy) + c11 * wy
                f[i, j, k] = v + amplitude * (c0 * (1 - wz) + c1 * wz)


# --- surface nets -----------------------------------------------------------------------

@numba.njit(cache=True)
def _slab_vertices(f, origin, h, i, vid, verts, count):
    """Vertices of the cells of slab i (cells (i, j, k)): one per cell whose corners change sign,
    at the mean of the zero crossings on its 12 edges; vid[j, k] = its index or -1."""
    _, ny, nz = f.shape
    for j in range(ny - 1):
        for k in range(nz - 1):
            neg = 0
            for c in range(8):
                if f[i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1)] < 0:
                    neg += 1
            if neg == 0 or neg == 8:
                vid[j, k] = -1
                continue
            sx, sy, sz, n = 0.0, 0.0, 0.0, 0
            for c in range(8):
                ax, ay, az = c & 1, (c >> 1) & 1, (c >> 2) & 1
                fa = f[i + ax, j + ay, k + az]
                for d in range(3):  # the edges from corner c toward +d
                    if (d == 0 and ax == 1) or (d == 1 and ay == 1) or (d == 2 and az == 1):
                        continue
                    bx, by, bz = ax + (d == 0), ay + (d == 1), az + (d == 2)
                    fb = f[i + bx, j + by, k + bz]
                    if (fa < 0) != (fb < 0):
                        r = fa / (fa - fb)
                        sx += ax + r * (bx - ax)
                        sy += ay + r * (by - ay)
                        sz += az + r * (bz - az)
                        n += 1
            verts[count, 0] = origin[0] + h * (i + sx / n)
            verts[count, 1] = origin[1] + h * (j + sy / n)
            verts[count, 2] = origin[2] + h * (k + sz / n)
            vid[j, k] = count
            count += 1
    return count


@numba.njit(cache=True)
def _emit(tris, m, q0, q1, q2, q3, inside_first):
    """Two triangles of the quad q0..q3 (counter-clockwise seen from +d), facing free space."""
    if inside_first:  # free space at the edge's lower end: the face looks toward -d
        tris[m, 0], tris[m, 1], tris[m, 2] = q0, q2, q1
        tris[m + 1, 0], tris[m + 1, 1], tris[m + 1, 2] = q0, q3, q2
    else:
        tris[m, 0], tris[m, 1], tris[m, 2] = q0, q1, q2
        tris[m + 1, 0], tris[m + 1, 1], tris[m + 1, 2] = q0, q2, q3
    return m + 2


@numba.njit(cache=True)
def _surface_nets(f, origin, h):
    """Surface nets, one x slab of cells at a time (two slabs of vertex indices in memory)."""
    nx, ny, nz = f.shape
    n_verts = 0
    n_edges = 0
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                neg = 0
                for c in range(8):
                    if f[i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1)] < 0:
                        neg += 1
                if 0 < neg < 8:
                    n_verts += 1
                if i >= 1 and 1 <= j < ny - 1 and 1 <= k < nz - 1:
                    a = f[i, j, k] < 0
                    n_edges += (a != (f[i + 1, j, k] < 0)) + (a != (f[i, j + 1, k] < 0)) + (a != (f[i, j, k + 1] < 0))
    verts = np.empty((n_verts, 3))
    tris = np.empty((2 * n_edges, 3), dtype=np.int32)
    prev = np.full((ny - 1, nz - 1), -1, dtype=np.int32)
    cur = np.full((ny - 1, nz - 1), -1, dtype=np.int32)
    count = 0
    m = 0
    for i in range(nx - 1):
        prev, cur = cur, prev
        count = _slab_vertices(f, origin, h, i, cur, verts, count)
        if i == 0:
            continue
        for j in range(1, ny - 1):
            for k in range(1, nz - 1):
                a = f[i, j, k] < 0
                if a != (f[i + 1, j, k] < 0):  # x edge: cells (i, j-1..j, k-1..k)
                    m = _emit(tris, m, cur[j - 1, k - 1], cur[j, k - 1], cur[j, k], cur[j - 1, k], a)
                if a != (f[i, j + 1, k] < 0):  # y edge: cells (i-1..i, j, k-1..k), ccw in (z, x)
                    m = _emit(tris, m, prev[j, k - 1], prev[j, k], cur[j, k], cur[j, k - 1], a)
                if a != (f[i, j, k + 1] < 0):  # z edge: cells (i-1..i, j-1..j, k), ccw in (x, y)
                    m = _emit(tris, m, prev[j - 1, k], cur[j - 1, k], cur[j, k], prev[j, k], a)
    return verts, tris


def surface_nets(f: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (T, 3) of the zero level set of f (module docstring)."""
    return _surface_nets(f, np.asarray(grid.origin, float), float(grid.voxel))


def trim_open_ends(vertices: np.ndarray, triangles: np.ndarray, ends: list[OpenEnd]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Remove the triangles past each open end, then the vertices no triangle uses."""
    keep = np.ones(triangles.shape[0], dtype=bool)
    centroids = vertices[triangles].mean(axis=1)
    for end in ends:
        rel = centroids - end.point
        along = rel @ end.outward
        side = np.linalg.norm(rel - along[:, None] * end.outward, axis=1)
        keep &= ~((along > 0) & (side < end.reach))
    tris = triangles[keep]
    used = np.zeros(vertices.shape[0], dtype=bool)
    used[tris.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[tris].astype(np.int32)


def open_ends(space: FreeSpace, voxel: float) -> list[OpenEnd]:
    out = []
    for tube in space.tubes:
        axis = np.asarray(tube.axis, float)
        reach = tube_reach(tube) + 2 * space.roughness.amplitude + 3 * voxel
        if tube.open_start:
            out.append(OpenEnd(axis[0], unit_rows(axis[0] - axis[1]), reach))
        if tube.open_end:
            out.append(OpenEnd(axis[-1], unit_rows(axis[-1] - axis[-2]), reach))
    return out


def free_space_mesh(space: FreeSpace, voxel: float, max_voxels: int = MAX_VOXELS
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """(vertices, triangles, voxel used): the wall mesh of ``space``, open where its tubes are
    open, at ``voxel`` resolution or coarser if the grid would exceed ``max_voxels``."""
    voxel = grid_voxel(space, voxel, max_voxels)
    f, grid = free_space_field(space, voxel)
    vertices, triangles = surface_nets(f, grid)
    del f
    vertices, triangles = trim_open_ends(vertices, triangles, open_ends(space, voxel))
    return vertices, triangles, voxel
