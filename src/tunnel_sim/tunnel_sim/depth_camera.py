"""Simulated depth cameras (the paper's Intel RealSense D435 and L515, Section 6.1).

A :class:`DepthCamera` renders an organized point cloud, the way the RealSense driver publishes
one: ``(H, W, 3)`` float32 in the camera's optical frame (``<name>_optical``: z forward along
the optical axis, x right, y down, REP-103), NaN where a pixel has no return.

- Pixels are pinhole rays; the focal lengths follow from the horizontal and vertical fields of
  view (fx = (W/2) / tan(hfov/2), fy = (H/2) / tan(vfov/2)).
- A mesh world is ray cast exactly (Open3D RaycastingScene, ``WallSurface.scene``).
- A world that is only a point cloud (the mine map) is rendered by splats: every world point
  becomes a small square surfel in its tangent plane, half-size = the distance to its
  ``splat_k``-th nearest neighbour (sparse parts of a SLAM map get larger splats, so walls
  stay solid), and the surfels are ray cast like a mesh: the nearest splat along each pixel
  ray wins (the z-buffer) and its depth is exact on the splat's plane (:func:`surfel_scene`).
- Returns are kept for depths in [min_range, max_range] (depth = z in the optical frame, as the
  RealSense reports it); the range along the ray gets Gaussian noise of standard deviation
  ``noise_sigma * range**noise_power`` (stereo: power 2; lidar: power 0), and a fraction
  ``dropout`` of the pixels is lost in clustered holes (textureless or dark patches).
- The noise is spatially correlated over ``noise_corr_px`` pixels (a smooth random field, plus
  an independent part of ``noise_white`` of its variance): a stereo camera matches windows of
  pixels, so its depth error makes surfaces look wavy rather than speckled. (Independent noise
  per pixel would thicken every wall into a shell of noisy points whose voxel count grows with
  the point density, which biases voxel-grid centroids toward the nearer, denser walls.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tunnel_common.errors import InputError


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and error model of a depth camera."""

    name: str
    width: int  # pixels
    height: int  # pixels
    hfov_deg: float  # horizontal field of view
    vfov_deg: float  # vertical field of view
    max_range: float  # m, on the depth (optical z)
    noise_sigma: float  # m, range noise standard deviation at 1 m
    rate_hz: float  # frame rate
    min_range: float = 0.2  # m, on the depth
    noise_power: float = 2.0  # sigma(range) = noise_sigma * range ** noise_power
    dropout: float = 0.0  # fraction of pixels lost in clustered holes
    noise_corr_px: float = 0.0  # correlation length of the depth noise, pixels (0: independent per pixel)
    noise_white: float = 1.0  # share of the noise variance that is independent per pixel

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise InputError(f"camera {self.name}: image size {self.width}x{self.height} must be positive")
        for what, fov in (("hfov_deg", self.hfov_deg), ("vfov_deg", self.vfov_deg)):
            if not 0.0 < fov < 180.0:
                raise InputError(f"camera {self.name}: {what} = {fov} must be in (0, 180)")
        if not 0.0 <= self.min_range < self.max_range:
            raise InputError(f"camera {self.name}: need 0 <= min_range < max_range")
        if self.noise_sigma < 0 or not 0.0 <= self.dropout < 1.0 or self.rate_hz <= 0:
            raise InputError(f"camera {self.name}: noise_sigma >= 0, 0 <= dropout < 1 and rate_hz > 0 required")
        if self.noise_corr_px < 0 or not 0.0 <= self.noise_white <= 1.0:
            raise InputError(f"camera {self.name}: noise_corr_px >= 0 and 0 <= noise_white <= 1 required")

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return (self.height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    def with_(self, **changes: Any) -> CameraModel:
        """A copy with some fields changed (e.g. ``D435.with_(max_range=5.0)``)."""
        return replace(self, **changes)


#: Intel RealSense D435 depth stream (paper Section 6.1: 87 x 58 deg, ~10 m; noisier beyond 3 m).
D435 = CameraModel("D435", 640, 480, 87.0, 58.0, max_range=10.0, noise_sigma=0.005, rate_hz=30.0,
                   min_range=0.2, noise_power=2.0, dropout=0.03, noise_corr_px=8.0, noise_white=0.1)
#: Intel RealSense L515 lidar camera (70 x 55 deg, 5-14 mm accuracy up to 9 m).
L515 = CameraModel("L515", 1024, 768, 70.0, 55.0, max_range=9.0, noise_sigma=0.007, rate_hz=30.0,
                   min_range=0.25, noise_power=0.0, dropout=0.01, noise_corr_px=3.0, noise_white=0.3)

CAMERA_MODELS: dict[str, CameraModel] = {"D435": D435, "L515": L515}


def camera_model(name: str) -> CameraModel:
    """A preset by name (case-insensitive): D435 or L515."""
    model = CAMERA_MODELS.get(name.upper())
    if model is None:
        raise InputError(f"unknown camera model '{name}' (known: {', '.join(CAMERA_MODELS)})")
    return model


def optical_rays(model: CameraModel) -> np.ndarray:
    """(H, W, 3) float32 unit ray directions of every pixel in the optical frame."""
    u = (np.arange(model.width, dtype=np.float64) - model.cx) / model.fx
    v = (np.arange(model.height, dtype=np.float64) - model.cy) / model.fy
    d = np.empty((model.height, model.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    return d.astype(np.float32)


def optical_pose(R_world_base: np.ndarray, t_world_base: np.ndarray, R_base_optical: np.ndarray,
                 t_base_optical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the camera's optical frame in the world from the body pose (base_link in map)
    and the static camera transform (``<name>_optical`` in base_link, e.g.
    ``tunnel_perception.rig.CameraMount.R_base_optical`` / ``.t_base_optical``):
    ``R_wo = R_wb R_bo``, ``t_wo = R_wb t_bo + t_wb``."""
    R_wb = np.asarray(R_world_base, dtype=float)
    R_wo = R_wb @ np.asarray(R_base_optical, dtype=float)
    t_wo = R_wb @ np.asarray(t_base_optical, dtype=float) + np.asarray(t_world_base, dtype=float)
    return R_wo, t_wo


class DepthCamera:
    """Renders organized clouds of a world seen by one camera model.

    ``world_or_surface`` is a :class:`tunnel_sim.worlds.World`, a
    :class:`tunnel_sim.scoring.WallSurface` (its mesh scene is reused), an (N, 3) array of
    wall points, or an Open3D RaycastingScene (e.g. ``other_camera.scene``, so that the cameras
    of one rig share the splats of a cloud world). Meshes are ray cast; point clouds are
    splatted (module docstring). ``threads``: ray-casting threads (0: all cores)."""

    def __init__(self, model: CameraModel, world_or_surface: Any, splat_k: int = 4,
                 max_splat_radius: float = 0.35, threads: int = 1):
        self.model = model
        # one thread by default: Embree's pool on every core costs ~1.6x the CPU of one thread on
        # two cores and takes both of them in bursts, starving the flight stack beside the camera
        self.threads = int(threads)
        self.rays = optical_rays(model)
        scene, points = _scene_or_points(world_or_surface)
        self._scene = scene if points is None else surfel_scene(points, splat_k, max_splat_radius)

    @property
    def scene(self):
        """The Open3D RaycastingScene this camera renders (mesh or splats)."""
        return self._scene

    def render(self, R_world_optical: np.ndarray, t_world_optical: np.ndarray,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """(H, W, 3) float32 organized cloud in the optical frame; NaN for no return.

        ``rng`` draws the depth noise and the dropout holes; None renders an ideal frame
        (no noise, no holes; pixels beyond the range limits are still NaN)."""
        R = np.asarray(R_world_optical, dtype=float)
        t = np.asarray(t_world_optical, dtype=float).reshape(3)
        rng_ = self._raycast(R, t)
        m = self.model
        depth = rng_ * self.rays[..., 2]
        ok = np.isfinite(rng_) & (depth >= m.min_range) & (depth <= m.max_range)
        if rng is not None:
            if m.noise_sigma > 0:
                sigma = m.noise_sigma * np.power(np.where(ok, rng_, 1.0), m.noise_power)
                unit_noise = _noise_field(m.height, m.width, m.noise_corr_px, m.noise_white, rng)
                rng_ = rng_ + unit_noise * sigma.astype(np.float32)
            if m.dropout > 0:
                ok &= ~_dropout_mask(m.height, m.width, m.dropout, rng)
        out = self.rays * rng_[..., None]
        out[~ok] = np.nan
        return out.astype(np.float32, copy=False)

    def _raycast(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        import open3d as o3d

        dirs = self.rays.reshape(-1, 3) @ R.T.astype(np.float32)
        rays = np.empty((dirs.shape[0], 6), dtype=np.float32)
        rays[:, :3] = t
        rays[:, 3:] = dirs
        t_hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.threads)["t_hit"].numpy()
        return t_hit.reshape(self.model.height, self.model.width).astype(np.float32)


def _scene_or_points(obj: Any) -> tuple[Any, np.ndarray | None]:
    """(RaycastingScene, None) for mesh worlds, (None, points) for cloud worlds."""
    import open3d as o3d

    from tunnel_sim.scoring import WallSurface
    from tunnel_sim.worlds import World

    if isinstance(obj, o3d.t.geometry.RaycastingScene):
        return obj, None
    if isinstance(obj, WallSurface):
        return (obj.scene, None) if obj.scene is not None else (None, np.asarray(obj.world.points, dtype=float))
    if isinstance(obj, World):
        return (WallSurface(obj).scene, None) if obj.has_mesh else (None, np.asarray(obj.points, dtype=float))
    pts = np.asarray(obj, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise InputError(f"a depth camera needs a World, a WallSurface or an N x 3 point array, got {pts.shape}")
    return None, pts


def _smooth_field(h: int, w: int, cell: float, rng: np.random.Generator) -> np.ndarray:
    """(h, w) random field: independent values on a grid of ``cell`` pixels, bilinearly
    interpolated."""
    gh, gw = int(h / cell) + 2, int(w / cell) + 2
    field = rng.standard_normal((gh, gw))
    y = np.arange(h) / cell
    x = np.arange(w) / cell
    y0, x0 = y.astype(int), x.astype(int)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    return (field[y0][:, x0] * (1 - fy) * (1 - fx) + field[y0 + 1][:, x0] * fy * (1 - fx)
            + field[y0][:, x0 + 1] * (1 - fy) * fx + field[y0 + 1][:, x0 + 1] * fy * fx)


def _noise_field(h: int, w: int, corr_px: float, white: float, rng: np.random.Generator) -> np.ndarray:
    """(h, w) float32 zero-mean noise of unit standard deviation: a smooth field correlated over
    ``corr_px`` pixels carrying 1 - ``white`` of the variance, plus independent noise."""
    noise = np.sqrt(white) * rng.standard_normal((h, w))
    if corr_px > 0 and white < 1.0:
        smooth = _smooth_field(h, w, corr_px, rng)
        noise += np.sqrt(1.0 - white) * smooth / max(float(smooth.std()), 1e-12)
    return noise.astype(np.float32)


def _dropout_mask(h: int, w: int, fraction: float, rng: np.random.Generator, blob: int = 12) -> np.ndarray:
    """Clustered holes: a smooth random field (cells of ``blob`` pixels) thresholded so that
    about ``fraction`` of the pixels are lost."""
    f = _smooth_field(h, w, blob, rng)
    return f < np.quantile(f, fraction)


def surfel_scene(points: np.ndarray, splat_k: int = 4, max_radius: float = 0.35, normal_k: int = 16):
    """Open3D RaycastingScene of oriented square splats (surfels), one per world point.

    Each splat lies in the point's tangent plane (normal by PCA of its ``normal_k`` nearest
    neighbours) with half-size = the distance to its ``splat_k``-th nearest neighbour (capped
    at ``max_radius``), so neighbouring splats overlap and a wall is solid even where the map is
    sparse. Ray casting the splats is the z-buffer: the nearest splat along each pixel ray wins
    and the depth is exact on its plane. (Screen-aligned splats are far simpler but put the
    depth up to r / tan(incidence) too near: ~0.4 m for tunnel walls seen at grazing angles.)
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    pts = np.ascontiguousarray(points, dtype=np.float64)
    n = pts.shape[0]
    if n < 3:
        raise InputError(f"a point-cloud world needs at least 3 points to render, got {n}")
    tree = cKDTree(pts)
    k = min(max(splat_k, normal_k) + 1, n)
    d, idx = tree.query(pts, k=k)
    radius = np.minimum(d[:, min(splat_k, k - 1)], max_radius)
    nb = pts[idx[:, : min(normal_k + 1, k)]]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues: column 0 is the normal
    normal = vecs[:, :, 0]
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(normal, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normal, t1)
    a, b = (t1 * radius[:, None]), (t2 * radius[:, None])
    corners = np.stack([pts - a - b, pts + a - b, pts + a + b, pts - a + b], axis=1).reshape(-1, 3)
    base = 4 * np.arange(n)[:, None]
    tris = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])]).astype(np.int32)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(corners.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(tris)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene
