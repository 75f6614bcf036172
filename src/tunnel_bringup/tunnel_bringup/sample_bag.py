"""``python -m tunnel_bringup.sample_bag OUT``: a small, deterministic bag from the simulator.

A scripted flight (no controller in the loop) along the centre line of a tunnel world: from the
world's start pose the path blends into the centre line over ``blend`` metres, follows it with a
trapezoidal speed profile and stops ``end_margin`` before the tunnel's end, then hovers there
(the sections ahead run out of the open end, so perception's step 9 terminates). A
low-resolution D435-like camera of the rig (``tunnel_sim.depth_camera``, ray cast, with the
camera's noise and dropout from a seeded generator) renders every frame; the bag holds

- ``/camera/<name>/points`` sensor_msgs/PointCloud2 (``<name>_optical``, organized, NaN for no
  return; :func:`tunnel_perception.pointcloud2.encode`) at ``camera_rate``,
- ``/vehicle/pose`` geometry_msgs/PoseStamped and ``/vehicle/velocity`` geometry_msgs/TwistStamped
  (map; angular = body rates in base_link) at ``pose_rate``,

stamped with the simulation time from ``start_time`` and recorded a fixed transport delay later,
plus ``tunnelnav_params.yaml`` (perception_node's camera parameters from the rig and the world's
Table I / lab parameters, navigation_node's law parameters) as the recorder would copy it. The
MCAP chunks are zstd-compressed (``compress``), which keeps ``bags/samples`` under 10 MB.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_bringup.bag_io import BAG_VERSION, PARAMS_FILE, add_connection, storage_plugin, topic_spec
from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_from_yaw, quat_to_matrix, unit

#: The committed sample (tests use it): bags/samples/<SAMPLE_NAME>.
SAMPLE_NAME = "lab2_d435"


@dataclass(frozen=True)
class FlightSpec:
    """What :func:`generate` flies and records."""

    world: str = "lab2"
    rig: str = "rig1_d435"
    width: int = 128  # camera image (the D435's aspect ratio at a fifth of its resolution)
    height: int = 96
    camera_rate: float = 10.0  # Hz
    pose_rate: float = 50.0  # Hz
    speed: float = 0.8  # m/s cruise along the path
    accel: float = 0.8  # m/s^2
    blend: float = 1.5  # m over which the path joins the centre line
    end_margin: float = 1.0  # m: stop this far before the end of the tunnel axis
    hover_s: float = 1.2  # s hovering at the end
    max_s: float | None = None  # s of flight at most (the bench's long bags: None = the whole path)
    noise: bool = True
    seed: int = 0
    start_time: float = 1_700_000_000.0  # s, stamp of the first sample
    cloud_delay: float = 0.025  # s between a cloud's stamp and its recording
    pose_delay: float = 0.003
    compress: bool = True  # zstd MCAP chunks
    storage: str = "mcap"


@dataclass(frozen=True)
class Path3:
    """A path by arc length: position and unit tangent (map)."""

    s: np.ndarray
    points: np.ndarray

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        s = float(np.clip(s, self.s[0], self.s[-1]))
        i = int(np.clip(np.searchsorted(self.s, s) - 1, 0, self.s.size - 2))
        f = (s - self.s[i]) / max(self.s[i + 1] - self.s[i], 1e-12)
        p = (1 - f) * self.points[i] + f * self.points[i + 1]
        return p, unit(self.points[i + 1] - self.points[i])


def flight_path(world: Any, spec: FlightSpec) -> Path3:
    """The centre line from the point nearest the start to ``end_margin`` before its end, with
    the start's offset from it faded out over ``blend`` metres."""
    from tunnel_sim.tunnel_mesh import arc_lengths

    if world.axis is None or len(world.axis) < 2:
        raise InputError(f"world {world.name} has no axis to fly along")
    axis = np.asarray(world.axis, dtype=float)
    s_axis = arc_lengths(axis)
    i0 = int(np.argmin(np.linalg.norm(axis - world.start, axis=1)))
    s0, s1 = s_axis[i0], s_axis[-1] - spec.end_margin
    if s1 - s0 < 1.0:
        raise InputError(f"world {world.name}: the axis is too short for a sample flight")
    s = np.arange(s0, s1, 0.02)
    pts = np.stack([np.interp(s, s_axis, axis[:, k]) for k in range(3)], axis=1)
    offset = np.asarray(world.start, dtype=float) - pts[0]
    u = np.clip((s - s0) / spec.blend, 0.0, 1.0)
    fade = 1.0 - u * u * (3 - 2 * u)
    pts = pts + fade[:, None] * offset
    return Path3(arc_lengths(pts), pts)


def trapezoid(length: float, speed: float, accel: float) -> tuple[float, Any]:
    """Duration and s(t) of a rest-to-rest trapezoidal (or triangular) profile over ``length``."""
    t_acc = speed / accel
    if accel * t_acc * t_acc >= length:  # triangular
        t_acc = math.sqrt(length / accel)
        speed = accel * t_acc
    t_cruise = (length - accel * t_acc * t_acc) / speed
    total = 2 * t_acc + t_cruise

    def s_of(t: float) -> float:
        t = min(max(t, 0.0), total)
        if t < t_acc:
            return 0.5 * accel * t * t
        if t < t_acc + t_cruise:
            return 0.5 * accel * t_acc * t_acc + speed * (t - t_acc)
        r = total - t
        return length - 0.5 * accel * r * r

    return total, s_of


@dataclass
class _State:
    position: np.ndarray
    yaw: float


def _state(path: Path3, s_of: Any, t: float) -> _State:
    p, tangent = path.at(s_of(t))
    return _State(p, math.atan2(tangent[1], tangent[0]))


def _stamp(t: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def parameter_file(world: Any, rig: Any) -> dict[str, Any]:
    """tunnelnav_params.yaml: what the orchestrator would pass to perception_node and navigation_node."""
    from tunnel_navigation.navigation_node import NODE_PARAMS as NAV
    from tunnel_perception.pipeline import PERCEPTION_PARAMS
    from tunnel_perception.rig import rig_parameters

    perception = {k: world.params[k] for k in PERCEPTION_PARAMS.names if k in world.params}
    perception.update(rig_parameters(rig))
    navigation = {k: world.params[k] for k in NAV.names if k in world.params}
    return {"perception_node": {"ros__parameters": perception},
            "navigation_node": {"ros__parameters": navigation}}


def generate(out: str | Path, spec: FlightSpec = FlightSpec(), progress: bool = False) -> dict[str, Any]:
    """Fly ``spec`` and write the bag folder ``out`` (must not exist). Returns counts and sizes."""
    import yaml
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

    from tunnel_bringup.cli import repo_root
    from tunnel_bringup.replay import SENSOR_QOS, serialize
    from tunnel_perception.pointcloud2 import encode
    from tunnel_perception.rig import load_rig
    from tunnel_sim.depth_camera import DepthCamera, camera_model, optical_pose
    from tunnel_sim.worlds import load_world

    out = Path(out)
    if out.exists():
        raise InputError(f"{out} exists: choose a new folder for the bag")
    world = load_world(spec.world)
    rig = load_rig(spec.rig, search_dirs=(repo_root() / "config" / "rigs", Path("config") / "rigs"))
    cams = []
    scene: Any = world
    for mount in rig.cameras:
        model = camera_model(mount.model).with_(width=spec.width, height=spec.height, rate_hz=spec.camera_rate)
        cam = DepthCamera(model, scene)
        scene = cam.scene
        cams.append((mount, cam))
    path = flight_path(world, spec)
    t_move, s_of = trapezoid(float(path.s[-1]), spec.speed, spec.accel)
    duration = t_move + spec.hover_s if spec.max_s is None else min(spec.max_s, t_move + spec.hover_s)
    rng = np.random.default_rng(spec.seed)

    events: list[tuple[float, int, str]] = []  # (sim time, order, kind)
    n_cloud = int(math.floor(duration * spec.camera_rate)) + 1
    n_pose = int(math.floor(duration * spec.pose_rate)) + 1
    events += [(i / spec.camera_rate + spec.cloud_delay, 1, "cloud") for i in range(n_cloud)]
    events += [(i / spec.pose_rate + spec.pose_delay, 0, "pose") for i in range(n_pose)]
    events.sort()

    writer = Writer(out, version=BAG_VERSION, storage_plugin=storage_plugin(spec.storage))
    if spec.compress and spec.storage == "mcap":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    counts = {"clouds": 0, "poses": 0}
    try:
        cloud_conns = {m.name: add_connection(writer, topic_spec(m.topic, "sensor_msgs/msg/PointCloud2",
                                                                 (SENSOR_QOS,))) for m, _ in cams}
        pose_conn = add_connection(writer, topic_spec("/vehicle/pose", "geometry_msgs/msg/PoseStamped", (SENSOR_QOS,)))
        vel_conn = add_connection(writer, topic_spec("/vehicle/velocity", "geometry_msgs/msg/TwistStamped",
                                                     (SENSOR_QOS,)))
        for t_rec, _, kind in events:
            delay = spec.cloud_delay if kind == "cloud" else spec.pose_delay
            t = round(t_rec - delay, 9)
            st = _state(path, s_of, t)
            q = quat_from_yaw(st.yaw)
            stamp = _stamp(spec.start_time + t)
            t_ns = int(round((spec.start_time + t_rec) * 1e9))
            if kind == "cloud":
                R_wb = quat_to_matrix(q)
                for mount, cam in cams:
                    R_wo, t_wo = optical_pose(R_wb, st.position, mount.R_base_optical, mount.t_base_optical)
                    img = cam.render(R_wo, t_wo, rng if spec.noise else None)
                    msg = encode(img, mount.frame, stamp)
                    writer.write(cloud_conns[mount.name], t_ns, serialize(msg))
                counts["clouds"] += 1
                if progress and counts["clouds"] % 20 == 0:
                    print(f"sample_bag: {counts['clouds']}/{n_cloud} frames", file=sys.stderr, flush=True)
                continue
            dt = 1e-3
            ahead, behind = _state(path, s_of, t + dt), _state(path, s_of, t - dt)
            v = (ahead.position - behind.position) / (2 * dt)
            yaw_rate = math.remainder(ahead.yaw - behind.yaw, 2 * math.pi) / (2 * dt)
            pose = PoseStamped()
            pose.header.stamp, pose.header.frame_id = stamp, "map"
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, st.position)
            pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = (
                map(float, q))
            writer.write(pose_conn, t_ns, serialize(pose))
            twist = TwistStamped()
            twist.header = pose.header
            twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = map(float, v)
            twist.twist.angular.z = float(yaw_rate)
            writer.write(vel_conn, t_ns, serialize(twist))
            counts["poses"] += 1
    finally:
        writer.close()
    header = (f"# Parameters of the sample flight (tunnel_bringup.sample_bag): world {spec.world}, rig {rig.name}, "
              f"{spec.width}x{spec.height} at {spec.camera_rate:g} Hz\n")
    (out / PARAMS_FILE).write_text(header + yaml.safe_dump(parameter_file(world, rig), sort_keys=False))
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    return {**counts, "duration_s": duration, "bytes": size, "out": str(out)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tunnel_bringup.sample_bag", description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help=f"bag folder to create (the committed one: bags/samples/{SAMPLE_NAME})")
    p.add_argument("--world", default=FlightSpec.world)
    p.add_argument("--rig", default=FlightSpec.rig)
    p.add_argument("--size", nargs=2, type=int, default=(FlightSpec.width, FlightSpec.height), metavar=("W", "H"))
    p.add_argument("--rate", type=float, default=FlightSpec.camera_rate, help="camera rate, Hz")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    args = p.parse_args(argv)
    spec = FlightSpec(world=args.world, rig=args.rig, width=args.size[0], height=args.size[1],
                      camera_rate=args.rate, storage=args.storage)
    try:
        info = generate(args.out, spec, progress=True)
    except InputError as exc:
        print(f"sample_bag: {exc}", file=sys.stderr)
        return 2
    print(f"sample_bag: {info['clouds']} clouds, {info['poses']} poses, {info['duration_s']:.1f} s, "
          f"{info['bytes'] / 1e6:.2f} MB -> {info['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
