"""The perception stage without ROS: camera clouds, pose and mission state in, G1/G2 estimates out.

One :class:`PerceptionCore` is what perception_node, ``tunnelnav replay`` and the closed-loop
simulator run; they only feed it and publish what it returns. Time is the caller's: the node's
clock, the bag's, the simulation's (``now``, seconds); stamps are integer nanoseconds.

- **Camera slots.** The newest cloud of each camera is kept (no queue, no backlog). A cloud whose
  ``frame_id`` is the camera's frame is transformed with the camera's mount; one in the body frame
  (``base_frame``) is used as it is (no rotation: it is already in base_link); any other frame is
  refused with a message that names the parameters to set (:class:`FrameError`).
- **Rate budget.** A token bucket refilled at ``rate_hz`` holds at most :data:`BURST` estimates:
  a new cloud is processed on arrival when a token is there (no wait for a timer tick), else when
  the next token comes (:meth:`PerceptionCore.poll` says when), unless a newer one took its place.
  ``rate_hz`` is the most estimates per second on average; a camera at ``rate_hz`` whose clouds
  arrive unevenly still has every cloud processed.
- **Merge.** The clouds of all cameras whose stamps are within ``max_age`` of the newest are merged
  (each in base_link with its mount).
- **Local map** (:mod:`tunnel_perception.local_map`, ``map_horizon`` > 0). Each cloud is registered
  with the vehicle pose at its own stamp (``/vehicle/pose``, interpolated from a short history)
  into a rolling voxel map in ``map``; the estimator runs on the map's voxels around the vehicle
  (W_s), so one forward camera gives whole cross-sections (walls seen from farther back). A cloud
  without a pose at its stamp is never registered; when the newest cloud has none the cycle runs
  on that cloud alone (the paper's one-frame method) and the status says so. A pose that jumps
  farther than motion explains (a relocalisation) clears the map with a warning. ``map_horizon`` 0:
  always the one-frame method.
- **Heading F.** The vehicle velocity (``/vehicle/velocity``, in map) rotated into base_link with
  the attitude of the newest pose; unknown (F = body x) when either is older than
  ``velocity_timeout``.
- **Sections sized to the tunnel** (:mod:`tunnel_perception.sizing`, with the local map): the
  sections move out to the nearest whole cross-section and the range follows the tunnel radius
  (``section_sizing``: auto, or fixed as given).
- **Junctions and open spaces** (:mod:`tunnel_perception.junctions`): with the vehicle pose at the
  cloud's stamp (``/vehicle/pose``, a short history) the route policy keeps the axis line in map,
  detects junctions, flies straight on (mode M3) or turns into the branch the route names, and
  ends the mission in an open space. Without a pose at the stamp there is no junction handling
  that cycle (the sections are taken as they are).
- **Step 9.** The counter runs only while the mission state is one of ``count_states`` (default
  AUTONOMOUS and FAILSAFE_HOLD): on the ground, taking off or landing the sections ahead are not a
  tunnel seen in flight. Without any mission state (replay, benches) it always runs. Termination
  (step 9, or an open space) is reported once and stays.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_to_matrix, unit
from tunnel_common.params import Param, ParamSet, require
from tunnel_common.poses import Pose, PoseHistory
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.junctions import JUNCTION_PARAMS, RoutePolicy, RouteState
from tunnel_perception.local_map import LOCAL_MAP_PARAMS, LocalMap, pose_jump
from tunnel_perception.pipeline import PERCEPTION_PARAMS, AxisEstimator, AxisResult, heading_from
from tunnel_perception.rig import CameraMount
from tunnel_perception.robust import neighbourhood_reach, step2_section_distances
from tunnel_perception.sections import extract_sections
from tunnel_perception.sizing import SIZING_PARAMS, SectionSizer

#: Estimates that may run back to back (the token bucket's size): a camera at rate_hz jitters
#: around its period, and a cloud that comes early must not be skipped for it.
BURST = 2.0
#: The local map's default radius: a depth camera's reach (the D435's ~10 m). A wall at h from the
#: optical axis enters a camera of vertical field 2 phi at h / sin(phi) from it: 8.3 m for a D435
#: flying 4 m above the floor of a 5 m drift. A smaller map drops that floor before the vehicle
#: reaches it, and the sections there never hold it.
MAP_RADIUS = 10.0

CORE_PARAMS = ParamSet("perception core", (
    Param("rate_hz", 10.0, "most estimates per second (paper: 2-10 Hz); a cloud is processed on arrival when "
          "the last estimate is not too recent", "Hz", greater_than=0.0, at_most=100.0),
    Param("max_age", 0.3, "clouds older than this relative to the newest one are not merged", "s",
          greater_than=0.0),
    Param("stale_after", 1.0, "no new cloud for this long makes the status WARN", "s", greater_than=0.0),
    Param("velocity_timeout", 0.5, "vehicle velocity/pose older than this is unknown: F = body x", "s",
          greater_than=0.0),
    Param("base_frame", "base_link", "the body frame: of the estimates, and a cloud in it needs no transform"),
    Param("count_states", ["AUTONOMOUS", "FAILSAFE_HOLD"],
          "mission states (/control/mission_state) in which step 9's counter runs; elsewhere (on the ground, "
          "taking off, landing) it is held at 0. Without a mission it always runs"),
    Param("pose_history", 2.0, "seconds of vehicle poses kept to place each cloud at its stamp", "s",
          greater_than=0.0),
    Param("pose_max_extrapolation", 0.15, "a cloud newer than the latest pose by more than this has no pose", "s",
          at_least=0.0),
    Param("map_max_speed", 5.0, "a pose that moved faster than this since the last frame is a relocalisation: the "
          "local map is cleared", "m/s", greater_than=0.0),
    Param("map_max_rate", 3.0, "likewise for the attitude", "rad/s", greater_than=0.0),
), relations=(
    lambda p: require(p["map_horizon"] == 0 or p["voxel_size"] > 0,
                      "the local map (map_horizon > 0) needs voxel_size > 0 (or set map_horizon 0: one frame)"),
)).merged(PERCEPTION_PARAMS, LOCAL_MAP_PARAMS.with_defaults(map_radius=MAP_RADIUS, map_horizon=15.0), SIZING_PARAMS,
          JUNCTION_PARAMS, name="perception")


class FrameError(InputError):
    """A cloud in a frame the camera cannot be placed from; the message names what to set."""


@dataclass
class _Slot:
    mount: CameraMount
    points: np.ndarray | None = None  # the newest cloud (a decoded view)
    stamp_ns: int = 0
    frame_id: str = ""
    received: float = -np.inf  # caller's clock
    processed: bool = True


@dataclass(frozen=True)
class PerceptionOutput:
    """One estimate: the result (base_link), the stamp of the newest merged cloud, whether step 9's
    counter ran, whether the counter is at k in this cycle (``terminated``: it falls again after a
    valid estimate), and whether this cycle is the first ever to reach it (``terminated_now``:
    perception_node's latched /perception/terminated)."""

    result: AxisResult
    stamp_ns: int
    counting: bool
    terminated: bool
    terminated_now: bool
    route: RouteState | None = None  # the junction policy's state (None: no pose at the stamp)
    reason: str = ""  # why it terminated
    cycle_s: float = 0.0  # the whole cycle: map insert and query, sizing, junctions, steps 2-9 (result.latency_s)


@dataclass(frozen=True)
class Poll:
    """What :meth:`PerceptionCore.poll` did: an estimate (or None), and when to poll again
    (seconds from now; None: only when a new cloud arrives)."""

    output: PerceptionOutput | None = None
    retry_in: float | None = None


@dataclass
class PerceptionCounts:
    processed: int = 0
    malformed: int = 0
    wrong_frame: int = 0
    not_merged: int = 0
    invalid: int = 0
    unregistered: int = 0  # clouds not put in the local map: no pose at their stamp
    one_frame: int = 0  # cycles on the newest clouds alone for want of a pose (with the map on)
    map_clears: int = 0
    per_camera: dict[str, int] = field(default_factory=dict)


def axis_direction(g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """The unit G1 -> G2 direction: what /perception/axis carries besides G1 (its x axis)."""
    return unit(np.asarray(g2, dtype=float) - np.asarray(g1, dtype=float))


def body_frame_view(points: np.ndarray) -> CloudView:
    """A cloud already in base_link: no rotation, no translation."""
    return CloudView(points, np.eye(3), np.zeros(3))


class PerceptionCore:
    """The perception stage (module docstring). ``warn(key, text)`` reports problems (the caller
    throttles); ``params`` are validated against :data:`CORE_PARAMS`."""

    def __init__(self, params: Mapping[str, Any], mounts: Sequence[CameraMount],
                 warn: Callable[[str, str], None] | None = None):
        self.p = CORE_PARAMS.validate(dict(params), allow_unknown=True)
        if not mounts:
            raise InputError("perception needs at least one camera")
        self.mounts = tuple(mounts)
        self.estimator = AxisEstimator({k: self.p[k] for k in (*PERCEPTION_PARAMS.names, "section_sizing")})
        p = self.p
        self.sizer = SectionSizer(p, step2_section_distances(p["d1"], p["d2"], p["n_sections"], p["distances"]),
                                  p["max_range"])
        self.route = RoutePolicy(p)
        self.poses = PoseHistory(p["pose_history"], p["pose_max_extrapolation"])
        self.map = LocalMap.from_params(p) if p["map_horizon"] > 0 else None
        self._map_pose: tuple[float, np.ndarray, np.ndarray] | None = None  # the last registered frame's
        self.travelled = 0.0  # metres between the poses of successive cycles
        self._last_position: np.ndarray | None = None
        self.slots = {m.name: _Slot(m) for m in self.mounts}
        self.counts = PerceptionCounts(per_camera={m.name: 0 for m in self.mounts})
        self.last: AxisResult | None = None
        self.terminated = False
        self.mission: str | None = None
        self._warn = warn or (lambda key, text: None)
        self._velocity: tuple[float, np.ndarray] | None = None  # (now, v_map)
        self._attitude: tuple[float, np.ndarray] | None = None  # (now, R_map_base)
        self._tokens = BURST
        self._refilled: float | None = None

    # --- inputs -------------------------------------------------------------------------------

    def on_cloud(self, camera: str, points: np.ndarray, stamp_ns: int, frame_id: str, now: float) -> None:
        """The newest cloud of ``camera`` (a decoded (H, W, 3) or (N, 3) view in ``frame_id``)."""
        slot = self.slots[camera]
        slot.points, slot.stamp_ns, slot.frame_id = points, int(stamp_ns), frame_id
        slot.received, slot.processed = now, False
        self.counts.per_camera[camera] += 1

    def set_mount(self, mount: CameraMount) -> None:
        """Replace a camera's mount (by name): a camera placed once its clouds' frame is known."""
        self.slots[mount.name].mount = mount
        self.mounts = tuple(mount if m.name == mount.name else m for m in self.mounts)

    def on_malformed(self, camera: str, reason: str) -> None:
        """A message on a camera topic that is not a usable cloud: counted, reported, dropped (the
        camera's last good cloud stays)."""
        self.counts.malformed += 1
        self._warn("malformed", f"camera {camera}: dropping a malformed PointCloud2: {reason}")

    def on_velocity(self, v_map: Sequence[float], now: float) -> None:
        self._velocity = (now, np.asarray(v_map, dtype=float).reshape(3))

    def on_attitude(self, quat_xyzw: Sequence[float], now: float) -> None:
        """The vehicle attitude (base_link in map); a zero quaternion is refused with a warning."""
        try:
            self._attitude = (now, quat_to_matrix(quat_xyzw))
        except ValueError:
            self._warn("pose", "ignoring /vehicle/pose with a zero quaternion")

    def on_pose(self, stamp: float, position: Sequence[float], quat_xyzw: Sequence[float], now: float) -> None:
        """/vehicle/pose (map, stamped): the attitude for the heading and the history that places
        each cloud at its stamp. A non-finite pose or a non-unit quaternion is refused with a warning."""
        pos, q = np.asarray(position, dtype=float), np.asarray(quat_xyzw, dtype=float)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1) < 1e-2):
            self._warn("pose", "ignoring a /vehicle/pose that is not finite or not a unit quaternion")
            return
        self.on_attitude(q, now)
        self.poses.add(Pose(float(stamp), pos, q))

    def on_mission(self, state: str) -> None:
        self.mission = state

    def set_route(self, routes: Sequence[str]) -> None:
        """The routes of the next junctions (straight, left, right); ValueError for another word."""
        self.route.set_route(routes)

    # --- derived state ------------------------------------------------------------------------

    def velocity_base(self, now: float) -> np.ndarray | None:
        """The vehicle velocity in base_link, or None when unknown or stale."""
        if self._velocity is None or self._attitude is None:
            return None
        (tv, v_map), (ta, R_map_base) = self._velocity, self._attitude
        timeout = self.p["velocity_timeout"]
        if now - tv > timeout or now - ta > timeout:
            return None
        return R_map_base.T @ v_map

    @property
    def counting(self) -> bool:
        return self.mission is None or self.mission in self.p["count_states"]

    def view_of(self, mount: CameraMount, points: np.ndarray, frame_id: str) -> CloudView:
        """The cloud placed in base_link by its ``frame_id``: the camera's own frame with its mount,
        the body frame as it is; FrameError otherwise."""
        if frame_id == mount.frame:
            return CloudView(points, mount.R_base_optical, mount.t_base_optical)
        base = self.p["base_frame"]
        if frame_id == base:
            return body_frame_view(points)
        n = mount.name
        raise FrameError(f"camera {n}: clouds in frame '{frame_id}' are neither in its frame '{mount.frame}' "
                         f"({n}.frame) nor in the body frame '{base}': set {n}.frame to '{frame_id}' and its pose "
                         f"in {base} with {n}.translation and {n}.rotation (or {n}.optical_rotation)")

    # --- processing ---------------------------------------------------------------------------

    def poll(self, now: float) -> Poll:
        """An estimate now if a cloud waits and the rate budget has a token; else when to poll again."""
        if all(s.processed for s in self.slots.values()):
            return Poll()
        rate = self.p["rate_hz"]
        if self._refilled is not None:
            self._tokens = min(BURST, self._tokens + max(0.0, now - self._refilled) * rate)
        self._refilled = now
        if self._tokens >= 1.0 - 1e-9:  # (a timer may fire a hair early)
            self._tokens = max(0.0, self._tokens - 1.0)
            return Poll(output=self.process(now))
        return Poll(retry_in=(1.0 - self._tokens) / rate)

    def _views(self) -> tuple[list[tuple[CloudView, int, bool]], int]:
        """The newest clouds within max_age of the newest one, placed in base_link, with their stamps
        and whether each is new since the last cycle; and the newest stamp among them."""
        fresh = [s for s in self.slots.values() if s.points is not None]
        if not fresh:
            return [], 0
        newest = max(s.stamp_ns for s in fresh)
        views, stamp = [], 0
        for slot in fresh:
            if (newest - slot.stamp_ns) * 1e-9 > self.p["max_age"]:
                if not slot.processed:
                    self.counts.not_merged += 1
                continue
            try:
                view = self.view_of(slot.mount, slot.points, slot.frame_id)
            except FrameError as exc:
                if not slot.processed:
                    self.counts.wrong_frame += 1
                    self._warn("frame", str(exc))
                slot.points = None  # never merged again
                continue
            views.append((view, slot.stamp_ns, not slot.processed))
            stamp = max(stamp, slot.stamp_ns)
        return views, stamp

    def process(self, now: float) -> PerceptionOutput | None:
        """One estimate on the newest clouds, if any camera has a new one (no rate budget: see poll)."""
        t0 = time.perf_counter()
        out = self._process(now)
        return None if out is None else replace(out, cycle_s=time.perf_counter() - t0)

    def _process(self, now: float) -> PerceptionOutput | None:
        if all(s.processed for s in self.slots.values()):
            return None
        views, stamp = self._views()
        for s in self.slots.values():
            s.processed = True
        if not views:
            return None
        counting = self.counting
        pose = self.poses.at(stamp * 1e-9)
        mapped = self.map is not None and self._register(views) and pose is not None
        if self.map is not None and not mapped:
            self.counts.one_frame += 1
            self._warn("map", "no vehicle pose at the cloud's stamp: this cycle runs on the newest clouds alone "
                       "(the local map is not updated)")
        heading, select, junctions = None, None, False
        if mapped and counting and self.sizer.settled:  # junctions need whole cross-sections: the map's
            R, t = quat_to_matrix(pose.orientation), pose.position
            if self._last_position is not None:
                self.travelled += float(np.linalg.norm(t - self._last_position))
            self._last_position = t.copy()
            heading = self.route.begin(R, t, self.travelled, self.sizer.radius)
            junctions = True
        velocity = self.velocity_base(now)
        if mapped:
            R, t = quat_to_matrix(pose.orientation), pose.position
            F = self.estimator.heading(velocity) if heading is None else heading_from(heading, 0.0)
            reach = self._reach()
            W = self.map.cloud(R, t, self.sizer.query_range, heading=F, band=(-reach, self.sizer.query_range))
            geometry = self.sizer.geometry(W, F, self.p["epsilon"], self.p["min_section_points"],
                                           limit=self.p["map_radius"] - reach)
            if junctions:  # junctions are looked for at the configured near distances, out past the gate
                min_points, seen = self.p["min_section_points"], self.sizer.query_range
                select = lambda sec, g: self.route.select(sec, g, min_points, seen)  # noqa: E731
                probe_range = max(geometry.max_range, self.route.probe_range(float(self.sizer.base[-1]),
                                                                             self.p["epsilon"]))
                self.route.observe(extract_sections(W, np.zeros(3), F, self.sizer.base, self.p["epsilon"],
                                                    min(probe_range, self.sizer.query_range)))
            result = self.estimator.estimate_cloud(W, velocity, heading=heading, geometry=geometry, select=select)
        else:
            result = self.estimator.estimate_views([v for v, _, _ in views], velocity, heading=heading,
                                                   geometry=self.sizer.fixed(), select=select)
        route_state = self.route.state if junctions else None
        if junctions:
            if result.corridor_closed:
                self.route.corridor_closed()
            self.route.accept(result.g1, result.g2)
        in_junction = route_state is not None and route_state.mode != "tunnel"
        self.sizer.update(result.section_points, result.section_labels, self.p["min_section_points"],
                          now, hold=in_junction or not counting, heading=result.heading)
        if not counting:  # step 9 counts only in flight along the tunnel (count_states)
            self.estimator.reset()
        self.counts.processed += 1
        self.counts.invalid += int(not result.valid)
        self.last = result
        reason = ""
        if counting and result.terminated:
            reason = f"fewer than 2 valid points for {self.p['k']} cycles (step 9)"
        elif counting and self.route.ended:
            reason = self.route.ended
        terminated = bool(reason)
        terminated_now = terminated and not self.terminated
        self.terminated = self.terminated or terminated_now
        return PerceptionOutput(result, stamp, counting, terminated, terminated_now, route_state, reason)

    def _register(self, views: Sequence[tuple[CloudView, int, bool]]) -> bool:
        """Put each new cloud into the local map with the pose at its stamp; False when the newest
        has none (the map is then not used this cycle)."""
        newest = max(st for _, st, _ in views)
        placed = False
        for view, st, new in sorted(views, key=lambda x: x[1]):
            pose = self.poses.at(st * 1e-9)
            if pose is None:
                self.counts.unregistered += int(new)
                continue
            placed = placed or st == newest
            if not new:
                continue
            R, t = quat_to_matrix(pose.orientation), pose.position
            if self._map_pose is not None:
                t0, R0, p0 = self._map_pose
                jump = pose_jump((R0, p0), (R, t), st * 1e-9 - t0, self.p["map_max_speed"], self.p["map_max_rate"])
                if jump is not None:
                    self.map.clear()
                    self.counts.map_clears += 1
                    self._warn("jump", f"the local map is cleared: {jump} (a relocalisation?)")
            self.map.insert([view], R, t, st * 1e-9)
            self._map_pose = (st * 1e-9, R, t)
        return placed

    def _reach(self) -> float:
        """How far around a point steps 5-8 read W_s: the clearance and normal neighbourhoods, the
        path's samples (the map is cropped to the band from -reach ahead)."""
        p = self.p
        return p["d_safe"] + neighbourhood_reach(p["voxel_size"]) + p["push_margin"]

    # --- status -------------------------------------------------------------------------------

    def newest_cloud_at(self) -> float:
        return max((s.received for s in self.slots.values()), default=-np.inf)

    def status(self, now: float) -> tuple[str, str, dict[str, Any]]:
        """(level, message, values) for the status topic."""
        r, c = self.last, self.counts
        values: dict[str, Any] = {
            "algorithm": self.p["algorithm"],
            "valid_count": r.n_valid if r else 0,
            "counter": r.counter if r else 0,
            "mode": r.mode if r else "waiting",
            "terminated": self.terminated,
            "points": r.n_points if r else 0,
            "dropped": c.malformed + c.wrong_frame,
            "processed": c.processed, "malformed": c.malformed, "wrong_frame": c.wrong_frame,
            "not_merged": c.not_merged, "invalid": c.invalid,
            "velocity_known": self.velocity_base(now) is not None,
            "tunnel_radius": self.sizer.radius if self.sizer.radius is not None else float("nan"),
            "map_voxels": len(self.map) if self.map is not None else 0,
            "map_memory_mb": self.map.memory_bytes / 2**20 if self.map is not None else 0.0,
            "unregistered": c.unregistered, "one_frame": c.one_frame, "map_clears": c.map_clears,
            "junction": self.route.state.describe(),
        }
        if self.terminated:
            return "WARN", "terminated (step 9)", values
        if now - self.newest_cloud_at() > self.p["stale_after"]:
            return "WARN", f"no cloud for more than {self.p['stale_after']:g} s", values
        if r is not None and not r.valid:
            return "WARN", f"no valid G1/G2 (counter {r.counter}/{self.p['k']})", values
        return "OK", "tracking" if r else "waiting for clouds", values
