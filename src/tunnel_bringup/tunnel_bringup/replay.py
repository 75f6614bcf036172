"""Offline replay: perception and navigation in-process on a recorded bag, into a new bag.

``tunnelnav replay BAG`` reads every message of a ROS 2 bag (:class:`tunnel_bringup.bag_io.BagSource`:
mcap or sqlite3, a bag folder or one file, damaged bags up to the damage) in bag-time order and
does what perception_node and navigation_node would have done on the live graph, with the same
cores and the same parameters:

- perception_node (:mod:`tunnel_perception.node`): the newest cloud of every camera is kept (not
  read until used, then read from its CDR in place like the node does:
  :func:`tunnel_perception.pointcloud2.cloud_from_cdr`); a timer at ``rate_hz`` *in bag time*
  merges the newest clouds whose stamps are within ``max_age`` of the newest one (frame ids checked), and
  :class:`tunnel_perception.pipeline.AxisEstimator` runs on them with the heading F from
  ``/vehicle/velocity`` rotated by the attitude of ``/vehicle/pose`` (unknown when older than
  ``velocity_timeout``). Its outputs are built by :mod:`tunnel_perception.messages`.
- navigation_node (:mod:`tunnel_navigation.navigation_node`): each axis estimate is placed in
  map with the pose at the cloud's stamp (:class:`tunnel_navigation.axis_goal.PoseHistory`,
  :func:`axis_in_map`) and law (6) gives the goal and the velocity (:func:`navigation_command`).

Camera transforms and parameters come from the bag's ``tunnelnav_params.yaml`` (the run's
parameter file the recorder copied), ``--rig`` overrides the cameras, and without either every
PointCloud2 topic is a camera whose body frame is base_link (with a warning). ``--param
NAME=VALUE`` overrides a parameter of either node (d1 and d2 of both), validated by the nodes'
ParamSets.

The output bag holds every input topic (the recorded copies of the topics replay produces are
kept as ``/recorded/<topic>``) plus /perception/axis, /perception/debug/points,
/perception/debug/sections, /perception/terminated, /navigation/goal, /navigation/velocity and
/navigation/terminated, written at the bag time of the timer tick that produced them and stamped
as the live nodes stamp them (the cloud's stamp). It is closed properly even when the input is
damaged or the replay is interrupted.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_bringup.bag_io import (
    PARAMS_FILE,
    BackgroundWriter,
    BagError,
    BagSource,
    add_connection,
    make_qos,
    storage_plugin,
    topic_spec,
    typestore,
)
from tunnel_bringup.replay_splice import open_indexed, spliced_replay
from tunnel_navigation.axis_goal import Pose, PoseHistory, axis_in_map, navigation_command
from tunnel_navigation.errors import InputError, ParameterError
from tunnel_navigation.geometry import quat_to_matrix
from tunnel_navigation.params import ParamSet
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.pipeline import PERCEPTION_PARAMS, AxisEstimator, AxisResult
from tunnel_perception.pointcloud2 import CloudFormatError, cloud_from_cdr, decode_view
from tunnel_perception.rig import CameraMount, Rig, camera_param_set, make_mount, mounts_from_parameters, rig_parameters

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
BOOL_TYPE = "std_msgs/msg/Bool"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
POSE_TOPIC = "/vehicle/pose"
VELOCITY_TOPIC = "/vehicle/velocity"

#: The QoS of the live nodes (tunnel_navigation.node_support) as a bag records it.
SENSOR_QOS = make_qos(reliable=False, transient_local=False, depth=2)
COMMAND_QOS = make_qos(reliable=True, transient_local=False, depth=5)
LATCHED_QOS = make_qos(reliable=True, transient_local=True, depth=1)

#: What replay writes: topic -> (type, QoS as the live node offers it).
OUTPUT_TOPICS: dict[str, tuple[str, Any]] = {
    "/perception/axis": (POSE_TYPE, COMMAND_QOS),
    "/perception/debug/points": (MARKERS_TYPE, COMMAND_QOS),
    "/perception/debug/sections": (CLOUD_TYPE, SENSOR_QOS),
    "/perception/terminated": (BOOL_TYPE, LATCHED_QOS),
    "/navigation/goal": (POSE_TYPE, COMMAND_QOS),
    "/navigation/velocity": (TWIST_TYPE, COMMAND_QOS),
    "/navigation/terminated": (BOOL_TYPE, LATCHED_QOS),
}
#: Recorded copies of the topics replay produces are kept under this prefix.
RECORDED_PREFIX = "/recorded"

Warn = Callable[[str], None]


def _stderr(text: str) -> None:
    print(f"tunnelnav replay: {text}", file=sys.stderr, flush=True)


# --- parameters -----------------------------------------------------------------------------

def node_param_sets() -> tuple[ParamSet, ParamSet]:
    """The ParamSets of perception_node (node + estimator parameters) and navigation_node,
    taken from the node modules themselves (this imports rclpy's Python modules but never
    initialises rclpy: no ROS graph is involved)."""
    from tunnel_navigation.navigation_node import NODE_PARAMS as NAVIGATION_NODE_PARAMS
    from tunnel_perception.node import NODE_PARAMS as PERCEPTION_NODE_PARAMS

    return PERCEPTION_NODE_PARAMS.merged(PERCEPTION_PARAMS, name="perception_node"), NAVIGATION_NODE_PARAMS


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """ROS parameter files may nest dotted names (``front: {translation: [..]}``)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def read_params_file(path: Path) -> dict[str, dict[str, Any]]:
    """``{node_name: {param: value}}`` of a ROS 2 parameter YAML (``<node>: {ros__parameters:
    {...}}``; ``/**`` sections apply to every node, a namespace prefix is ignored)."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read the parameter file {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, Mapping):
        raise InputError(f"parameter file {path}: expected '<node>: {{ros__parameters: ...}}' sections")
    wildcard: dict[str, Any] = {}
    nodes: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters"), Mapping):
            continue
        name = str(key).strip("/").split("/")[-1]
        values = _flatten(section["ros__parameters"])
        if name == "**":
            wildcard.update(values)
        else:
            nodes.setdefault(name, {}).update(values)
    return {name: {**wildcard, **values} for name, values in nodes.items()} | ({"**": wildcard} if wildcard else {})


@dataclass
class ReplaySettings:
    """Validated parameters of both nodes and the cameras replay uses."""

    perception: dict[str, Any]
    navigation: dict[str, Any]
    mounts: tuple[CameraMount, ...]
    cameras_from: str  # where the camera transforms came from
    check_frames: bool = True  # identity fallback: accept any frame_id

    def parameter_file(self) -> dict[str, Any]:
        """The effective parameters as a ROS 2 parameter file (written beside the output)."""
        perception = {k: v for k, v in self.perception.items() if k != "cameras"}
        perception.update(rig_parameters(Rig("replay", "", self.mounts)))
        return {"perception_node": {"ros__parameters": perception},
                "navigation_node": {"ros__parameters": dict(self.navigation)}}


def _is_camera_param(name: str, cameras: list[str]) -> bool:
    cam, _, key = name.partition(".")
    return cam in cameras and f"{cam}.{key}" in camera_param_set(cam).names


def resolve_settings(file_params: Mapping[str, Mapping[str, Any]] | None, overrides: Mapping[str, Any],
                     rig: Rig | None, cloud_topics: list[str], warn: Warn = _stderr) -> ReplaySettings:
    """Node defaults < the bag's parameter file < ``overrides`` (``--param``); cameras from the
    file, ``rig`` overriding them, else every cloud topic as a camera at base_link. Raises
    ParameterError (unknown name, bad value)."""
    pset, nset = node_param_sets()
    file_params = file_params or {}
    wildcard = file_params.get("**", {})
    p_raw = dict(file_params.get("perception_node", wildcard))
    n_raw = dict(file_params.get("navigation_node", wildcard))
    cameras_in_file = "cameras" in p_raw or any("." in k for k in p_raw)
    p_over = {k: v for k, v in overrides.items() if k in pset.names}
    n_over = {k: v for k, v in overrides.items() if k in nset.names}
    p_values = pset.validate({**p_raw, **p_over}, allow_unknown=True)
    cam_names = list(p_values["cameras"])
    cam_over = {k: v for k, v in overrides.items() if _is_camera_param(k, cam_names)}
    unknown = sorted(set(overrides) - set(p_over) - set(n_over) - set(cam_over))
    if unknown:
        known = sorted(set(pset.names) | set(nset.names))
        raise ParameterError(f"unknown parameter '{unknown[0]}' (perception_node and navigation_node know: "
                             f"{', '.join(known)}, and <camera>.translation/.rotation/...)")
    n_values = nset.validate({**n_raw, **n_over}, allow_unknown=True)
    if rig is not None:
        mounts, source, check = rig.cameras, f"rig {rig.name}", True
        if cameras_in_file:
            warn(f"--rig {rig.name} overrides the cameras of the bag's {PARAMS_FILE}")
    elif cameras_in_file or cam_over:
        cam_values: dict[str, Any] = {}
        for n in cam_names:
            cset = camera_param_set(n)
            cam_values.update(cset.validate({k: v for k, v in {**p_raw, **cam_over}.items() if k in cset.names}))
        mounts, source, check = mounts_from_parameters(cam_values, cam_names), f"the bag's {PARAMS_FILE}", True
    else:
        mounts = tuple(make_mount(_camera_name(t, i), topic=t) for i, t in enumerate(cloud_topics))
        source, check = "identity (camera body frame = base_link)", False
        if mounts:
            warn(f"no {PARAMS_FILE} in the bag and no --rig: every PointCloud2 topic is a camera whose body frame "
                 "is base_link (identity transform); pass --rig for the real camera transforms")
    return ReplaySettings(p_values, n_values, tuple(mounts), source, check)


def _camera_name(topic: str, index: int) -> str:
    parts = topic.strip("/").split("/")
    if len(parts) == 3 and parts[0] == "camera" and parts[2] == "points" and parts[1].isidentifier():
        return parts[1]
    return f"camera{index}"


# --- rclpy message objects -> bag bytes ----------------------------------------------------

_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
          "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def ros_type_name(msg: Any) -> str:
    """'pkg/msg/Name' of a generated ROS message object."""
    cls = type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def to_rosbags(msg: Any, store: Any = None) -> Any:
    """The rosbags object equal to a generated ROS message (field by field, via the type store)."""
    from rosbags.typesys.base import Nodetype

    store = store or typestore()
    name = ros_type_name(msg)
    kwargs: dict[str, Any] = {}
    for fname, (node, detail) in store.fielddefs[name][1]:
        value = getattr(msg, fname)
        if node == Nodetype.NAME:
            kwargs[fname] = to_rosbags(value, store)
        elif node == Nodetype.BASE:
            kwargs[fname] = value
        else:
            (sub, subdetail), _ = detail
            if sub == Nodetype.NAME:
                kwargs[fname] = [to_rosbags(x, store) for x in value]
            elif subdetail[0] == "string":
                kwargs[fname] = list(value)
            else:
                kwargs[fname] = np.asarray(value, dtype=_NUMPY[subdetail[0]])
    return store.types[name](**kwargs)


def serialize(msg: Any) -> bytes:
    store = typestore()
    return bytes(store.serialize_cdr(to_rosbags(msg, store), ros_type_name(msg)))


def _aligned(raw: Any) -> Any:
    """``raw`` itself, or a copy when it is a view at an address that is not 8-byte aligned (a
    message in a memory-mapped bag): CDR aligns fields relative to the message start, so the
    points of a cloud would be misaligned and decoding them would need a slower copy."""
    if isinstance(raw, memoryview) and np.frombuffer(raw, dtype=np.uint8).ctypes.data % 8:
        return bytes(raw)
    return raw


def _ros_time(stamp: Any) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))


def _seconds(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


# --- the nodes, in bag time -------------------------------------------------------------------

@dataclass
class Output:
    topic: str
    msgtype: str
    t_ns: int
    data: bytes


@dataclass
class _Slot:
    """perception_node's newest cloud of one camera (``_Latest``), deserialised on first use."""

    mount: CameraMount
    raw: bytes | None = None
    msg: Any = None
    processed: bool = True


@dataclass
class ReplayStats:
    clouds: int = 0
    frames: int = 0
    valid: int = 0
    terminated_at: float | None = None  # bag seconds since the first message
    goals: int = 0
    dropped_no_pose: int = 0
    malformed: int = 0  # clouds dropped (CloudFormatError, wrong frame)
    corrupt: int = 0  # records that do not deserialise
    poses: int = 0
    perception_s: float = 0.0  # wall time in the estimator (AxisResult.latency_s, summed)
    modes: dict[str, int] = field(default_factory=dict)


class ReplayEngine:
    """perception_node + navigation_node driven by bag messages (module docstring)."""

    def __init__(self, settings: ReplaySettings, warn: Warn = _stderr):
        self.s = settings
        p, n = settings.perception, settings.navigation
        self.estimator = AxisEstimator({k: p[k] for k in PERCEPTION_PARAMS.names})
        self.poses = PoseHistory(n["pose_history"], n["max_extrapolation"])
        self.slots = {m.topic: _Slot(m) for m in settings.mounts}
        self.period_ns = int(round(1e9 / p["rate_hz"]))
        self.next_tick: int | None = None
        self.t_first: int | None = None
        self.velocity: tuple[int, np.ndarray] | None = None  # (bag ns, v_map)
        self.attitude: tuple[int, np.ndarray] | None = None  # (bag ns, R_map_base)
        self.stats = ReplayStats()
        self.terminated = False
        self.last: AxisResult | None = None
        self._warn = warn
        self._warned: set[str] = set()
        self.store = typestore()

    def warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._warn(text)

    # input ----------------------------------------------------------------------------------

    def feed(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> list[Output]:
        """One recorded message; returns what the nodes published up to its time."""
        out: list[Output] = []
        if self.next_tick is None:
            self.t_first = t_ns
            self.next_tick = t_ns + self.period_ns
            out += self._latched(t_ns, False)
        while self.next_tick <= t_ns:
            out += self._tick(self.next_tick)
            self.next_tick += self.period_ns
        slot = self.slots.get(topic)
        if slot is not None and msgtype == CLOUD_TYPE:
            slot.raw, slot.msg, slot.processed = raw, None, False
            self.stats.clouds += 1
        elif topic == POSE_TOPIC and msgtype == POSE_TYPE:
            self._on_pose(t_ns, raw)
        elif topic == VELOCITY_TOPIC and msgtype == TWIST_TYPE:
            msg = self._deserialize(raw, msgtype, topic)
            if msg is not None:
                lin = msg.twist.linear
                self.velocity = (t_ns, np.array([lin.x, lin.y, lin.z], dtype=float))
        return out

    def finish(self) -> list[Output]:
        """The timer's last tick after the end of the bag (processes a cloud still pending)."""
        if self.next_tick is None:
            return []
        return self._tick(self.next_tick)

    def _deserialize(self, raw: bytes, msgtype: str, topic: str) -> Any:
        try:
            return self.store.deserialize_cdr(raw, msgtype)
        except Exception as exc:  # rosbags raises many types on a damaged record
            self.stats.corrupt += 1
            self.warn_once(f"corrupt{topic}", f"dropping a {topic} message that does not deserialise "
                           f"({type(exc).__name__}: {str(exc)[:80]}); further ones are counted")
            return None

    def _on_pose(self, t_ns: int, raw: bytes) -> None:
        msg = self._deserialize(raw, POSE_TYPE, POSE_TOPIC)
        if msg is None:
            return
        p, q = msg.pose.position, msg.pose.orientation
        pos = np.array([p.x, p.y, p.z], dtype=float)
        quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
        # navigation_node._on_pose: finite, unit quaternion
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and abs(np.linalg.norm(quat) - 1) < 1e-2):
            self.stats.corrupt += 1
            self.warn_once("badpose", "dropping a malformed /vehicle/pose (non-finite or not a unit quaternion)")
            return
        self.poses.add(Pose(_seconds(msg.header.stamp), pos, quat))
        self.attitude = (t_ns, quat_to_matrix(quat))
        self.stats.poses += 1

    # perception_node ------------------------------------------------------------------------

    def velocity_base(self, now_ns: int) -> np.ndarray | None:
        """perception_node.velocity_base at bag time ``now_ns``."""
        if self.velocity is None or self.attitude is None:
            return None
        timeout = self.s.perception["velocity_timeout"]
        (tv, v_map), (ta, R_map_base) = self.velocity, self.attitude
        if (now_ns - tv) * 1e-9 > timeout or (now_ns - ta) * 1e-9 > timeout:
            return None
        return R_map_base.T @ v_map

    def _cloud(self, slot: _Slot) -> Any:
        """The slot's cloud read from its CDR in place (perception_node's reader), once."""
        if slot.msg is None and slot.raw is not None:
            try:
                slot.msg = cloud_from_cdr(_aligned(slot.raw))
            except CloudFormatError as exc:
                self.stats.corrupt += 1
                self.warn_once(f"corrupt{slot.mount.topic}", f"dropping a {slot.mount.topic} message that does not "
                               f"deserialise ({exc}); further ones are counted")
            slot.raw = None
        return slot.msg

    def _views(self) -> tuple[list[CloudView], Any]:
        """perception_node._views: the newest clouds within max_age of the newest one."""
        fresh = [(s.mount, s) for s in self.slots.values() if self._cloud(s) is not None]
        if not fresh:
            return [], None
        stamps = {m.name: _seconds(s.msg) for m, s in fresh}  # a CdrCloud holds its stamp's sec, nanosec
        newest = max(stamps.values())
        views, stamp, best = [], None, -math.inf
        for m, slot in fresh:
            msg = slot.msg
            if newest - stamps[m.name] > self.s.perception["max_age"]:
                continue
            if self.s.check_frames and msg.frame_id != m.frame:
                if not slot.processed:
                    self.stats.malformed += 1
                    self.warn_once("frame", f"camera {m.name}: dropping clouds in frame '{msg.frame_id}' "
                                   f"(expected '{m.frame}')")
                slot.processed = True
                continue
            try:
                pts = decode_view(msg)
            except CloudFormatError as exc:
                if not slot.processed:
                    self.stats.malformed += 1
                    self.warn_once("malformed", f"camera {m.name}: dropping a malformed PointCloud2: {exc}")
                slot.processed, slot.msg = True, None
                continue
            views.append(CloudView(pts, m.R_base_optical, m.t_base_optical))
            if stamps[m.name] > best:
                best, stamp = stamps[m.name], msg
        return views, stamp

    def _tick(self, t_ns: int) -> list[Output]:
        """perception_node.process at bag time ``t_ns`` (and navigation_node on its axis)."""
        if all(s.processed for s in self.slots.values()):
            return []
        views, stamp = self._views()
        for s in self.slots.values():
            s.processed = True
        if not views:
            return []
        from tunnel_perception.messages import axis_pose, candidate_markers, sections_cloud

        result = self.estimator.estimate_views(views, self.velocity_base(t_ns))
        self.last = result
        st = self.stats
        st.frames += 1
        st.perception_s += result.latency_s
        st.modes[result.mode] = st.modes.get(result.mode, 0) + 1
        frame = self.s.perception["base_frame"]
        ros_stamp = _ros_time(stamp)
        out: list[Output] = []
        if result.valid:
            st.valid += 1
            axis = axis_pose(result, ros_stamp, frame)
            out.append(Output("/perception/axis", POSE_TYPE, t_ns, serialize(axis)))
            out += self._navigate(axis, t_ns)
        if result.terminated and not self.terminated:
            self.terminated = True
            st.terminated_at = (t_ns - (self.t_first or t_ns)) * 1e-9
            out += self._latched(t_ns, True)
        if self.s.perception["debug"]:
            out.append(Output("/perception/debug/points", MARKERS_TYPE, t_ns,
                              serialize(candidate_markers(result, ros_stamp, frame))))
            out.append(Output("/perception/debug/sections", CLOUD_TYPE, t_ns,
                              serialize(sections_cloud(result, ros_stamp, frame))))
        return out

    def _latched(self, t_ns: int, value: bool) -> list[Output]:
        """/perception/terminated and the /navigation/terminated that navigation_node forwards."""
        from std_msgs.msg import Bool

        data = serialize(Bool(data=value))
        return [Output("/perception/terminated", BOOL_TYPE, t_ns, data),
                Output("/navigation/terminated", BOOL_TYPE, t_ns, data)]

    # navigation_node ------------------------------------------------------------------------

    def _navigate(self, axis: Any, t_ns: int) -> list[Output]:
        """navigation_node._on_axis: the goal and law (6) velocity in map at the cloud's time."""
        from geometry_msgs.msg import PoseStamped, TwistStamped

        n = self.s.navigation
        g1 = np.array([axis.pose.position.x, axis.pose.position.y, axis.pose.position.z], dtype=float)
        q = axis.pose.orientation
        quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
        pose = self.poses.at(_seconds(axis.header.stamp))
        if pose is None:
            self.stats.dropped_no_pose += 1
            return []
        g1_map, g2_map = axis_in_map(g1, quat_to_matrix(quat)[:, 0], pose, n["d2"] - n["d1"])
        try:
            cmd = navigation_command(g1_map, g2_map, pose.position, n["v"], n["r"], n["beta0"], n["delta"])
        except ValueError:
            self.stats.corrupt += 1
            return []
        goal = PoseStamped()
        goal.header.stamp = axis.header.stamp
        goal.header.frame_id = "map"
        goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = map(float, cmd.goal_position)
        (goal.pose.orientation.x, goal.pose.orientation.y, goal.pose.orientation.z,
         goal.pose.orientation.w) = map(float, cmd.goal_orientation)
        vel = TwistStamped()
        vel.header = goal.header
        vel.twist.linear.x, vel.twist.linear.y, vel.twist.linear.z = map(float, cmd.velocity)
        self.stats.goals += 1
        return [Output("/navigation/goal", POSE_TYPE, t_ns, serialize(goal)),
                Output("/navigation/velocity", TWIST_TYPE, t_ns, serialize(vel))]


# --- the command --------------------------------------------------------------------------

@dataclass
class ReplaySummary:
    bag: Path
    out: Path
    cameras: list[str]
    cameras_from: str
    stats: ReplayStats
    messages: int = 0  # input messages copied (outputs only: read)
    bag_s: float = 0.0
    wall_s: float = 0.0
    has_pose: bool = False
    error: str | None = None  # the input's damage, one line
    interrupted: bool = False  # Ctrl-C
    recording_interrupted: bool = False  # the recorder was killed (its open segment was lost)

    @property
    def partial(self) -> bool:
        return self.error is not None or self.interrupted

    @property
    def valid_share(self) -> float:
        return self.stats.valid / self.stats.frames if self.stats.frames else 0.0

    @property
    def speed(self) -> float:
        return self.bag_s / self.wall_s if self.wall_s > 0 else math.inf

    def line(self) -> str:
        s = self.stats
        head = "replay"
        if self.error is not None:
            head += " (PARTIAL: the input bag is damaged; the output holds its readable part)"
        elif self.interrupted:
            head += " (PARTIAL: interrupted)"
        term = (f"{1 if s.terminated_at is not None else 0} termination"
                + (f" at {s.terminated_at:.1f} s" if s.terminated_at is not None else "s"))
        goals = f"{s.goals} goals" if self.has_pose else f"no {POSE_TOPIC}: no goals"
        return (f"{head}: {s.frames} frames of {', '.join(self.cameras)}, {s.valid} valid "
                f"({100 * self.valid_share:.1f} %), {term}, {goals}; {self.bag_s:.1f} s of bag in "
                f"{self.wall_s:.1f} s ({self.speed:.1f}x real time) -> {self.out}")


def default_output(bag: Path) -> Path:
    """``BAG_replay`` next to the bag (a folder, or a file's name without its suffix)."""
    bag = Path(bag)
    stem = bag.name if bag.is_dir() else bag.stem
    return bag.parent / f"{stem.rstrip('/')}_replay"


def _prepare_output(out: Path, bag: Path, overwrite: bool) -> None:
    if out.resolve() == bag.resolve() or bag.resolve() in out.resolve().parents:
        raise InputError(f"output {out} would overwrite the input bag")
    if out.exists():
        is_bag = out.is_dir() and (out / "metadata.yaml").exists()
        if not overwrite:
            raise InputError(f"output {out} exists (pass --overwrite to replace it, or --out)")
        if not is_bag and not (out.is_dir() and not any(out.iterdir())):
            raise InputError(f"output {out} exists and is not a bag: not replacing it")
        shutil.rmtree(out)


def replay_bag(bag: str | Path, out: str | Path | None = None, params: Mapping[str, Any] | None = None,
               rig: Rig | None = None, overwrite: bool = False, storage: str = "mcap", progress: bool = True,
               copy_inputs: bool = True, warn: Warn = _stderr) -> ReplaySummary:
    """Replay ``bag`` into ``out`` (default :func:`default_output`); see the module docstring.
    ``copy_inputs`` False writes only the replay's topics. Raises InputError for bad parameters
    or an unusable bag before anything is written. A sound MCAP bag replayed into MCAP takes the
    fast path of :mod:`tunnel_bringup.replay_splice`; any other input goes through rosbags."""
    bag = Path(bag)
    out_path = Path(out) if out is not None else default_output(bag)
    plugin = storage_plugin(storage)
    with BagSource(bag) as source:
        clouds = source.topics_of_type(CLOUD_TYPE)
        file_params = read_params_file(source.params_file) if source.params_file else None
        candidates = [t for t in clouds if t not in OUTPUT_TOPICS and not t.startswith(RECORDED_PREFIX)]
        settings = resolve_settings(file_params, params or {}, rig, candidates, warn)
        cams = [m for m in settings.mounts if m.topic in source.topics]
        for m in settings.mounts:
            if m.topic not in source.topics:
                warn(f"camera {m.name}: its topic {m.topic} is not in the bag")
        if not cams:
            wanted = ", ".join(m.topic for m in settings.mounts)
            raise InputError(f"{bag}: no PointCloud2 topic of the cameras ({wanted}; the bag has "
                             f"{', '.join(clouds) or 'none'})")
        settings.mounts = tuple(cams)
        _prepare_output(out_path, bag, overwrite)
        summary = ReplaySummary(bag, out_path, [m.topic for m in cams], settings.cameras_from, ReplayStats(),
                                has_pose=POSE_TOPIC in source.topics, recording_interrupted=source.interrupted)
        if not summary.has_pose:
            warn(f"the bag has no {POSE_TOPIC}: perception only (no /navigation/goal, no heading from the velocity)")
        engine = ReplayEngine(settings, warn)
        summary.stats = engine.stats
        mcaps = open_indexed(source.storage_files) if storage == "mcap" and source.sound else None
        t0 = time.perf_counter()
        if mcaps is not None:
            try:
                _replay_spliced(mcaps, source, out_path, engine, summary, cams, progress, copy_inputs)
            finally:
                for m in mcaps:
                    m.close()
        else:
            _replay_with_rosbags(source, out_path, plugin, engine, summary, progress, copy_inputs, warn)
        summary.wall_s = time.perf_counter() - t0
        summary.error = summary.error or source.error
    _write_params(out_path, settings, bag, warn)
    return summary


def _span_s(first: int | None, last: int | None) -> float:
    """Seconds from the first to the last message time (0 without messages)."""
    return (last - first) * 1e-9 if first is not None and last is not None else 0.0


def _replay_with_rosbags(source: BagSource, out_path: Path, plugin: Any, engine: ReplayEngine,
                         summary: ReplaySummary, progress: bool, copy_inputs: bool, warn: Warn) -> None:
    """Every message through rosbags; the output written by rosbags' Writer in a thread."""
    from rosbags.rosbag2 import Writer

    def open_output() -> tuple[Any, tuple[dict[str, Any], dict[str, Any]]]:
        writer = Writer(out_path, version=9, storage_plugin=plugin)
        writer.open()
        try:
            return writer, _connections(writer, source, warn, copy_inputs)
        except BaseException:
            writer.close()
            raise

    first = last = None
    background = BackgroundWriter(open_output)
    copies, outputs = background.result
    bar = _progress(source.message_count, progress)
    try:
        for spec, t, raw in source.messages():
            first = t if first is None else first
            last = t
            conn = copies.get(spec.name)
            if conn is not None:
                background.write(conn, t, raw)
            for o in engine.feed(spec.name, spec.msgtype, t, raw):
                background.write(outputs[o.topic], o.t_ns, o.data)
            summary.messages += 1
            bar.update(1)
        for o in engine.finish():
            background.write(outputs[o.topic], o.t_ns, o.data)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        background.close()
    summary.bag_s = _span_s(first, last)


def _replay_spliced(mcaps: list[Any], source: BagSource, out_path: Path, engine: ReplayEngine,
                    summary: ReplaySummary, cams: list[CameraMount], progress: bool, copy_inputs: bool) -> None:
    """Only the messages the nodes read, the input copied chunk by chunk
    (:mod:`tunnel_bringup.replay_splice`)."""
    needed = {m.topic: CLOUD_TYPE for m in cams} | {POSE_TOPIC: POSE_TYPE, VELOCITY_TOPIC: TWIST_TYPE}
    total = sum(n for m in mcaps for cid, n in m.channel_counts.items()
                if cid in m.channels and m.channels[cid].topic in needed)
    bar = _progress(total, progress)
    try:
        copied, first, last, error, interrupted = spliced_replay(
            mcaps, out_path, needed, engine.feed, engine.finish, OUTPUT_TOPICS, RECORDED_PREFIX, source.topics,
            lambda: bar.update(1), copy_inputs)
    finally:
        bar.close()
    summary.messages = copied
    summary.error, summary.interrupted = error, interrupted
    summary.bag_s = _span_s(first, last)


def _connections(writer: Any, source: BagSource, warn: Warn, copy_inputs: bool = True
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Output connections of the copied input topics (by input name; renamed under /recorded
    when replay produces them) and of the replay topics."""
    copies: dict[str, Any] = {}
    outputs: dict[str, Any] = {}
    for spec in source.topics.values() if copy_inputs else ():
        name = RECORDED_PREFIX + spec.name if spec.name in OUTPUT_TOPICS else spec.name
        try:
            out_spec = topic_spec(name, spec.msgtype, spec.qos, spec.msgdef, spec.digest)
        except BagError as exc:
            warn(f"not copying {spec.name}: {exc}")
            continue
        copies[spec.name] = add_connection(writer, out_spec)
    for name, (msgtype, qos) in OUTPUT_TOPICS.items():
        outputs[name] = add_connection(writer, topic_spec(name, msgtype, (qos,)))
    return copies, outputs


def _progress(total: int | None, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", file=sys.stderr, disable=None if enabled else True, mininterval=0.5,
                desc="replay", leave=False)


def _write_params(out: Path, settings: ReplaySettings, bag: Path, warn: Warn) -> None:
    import yaml

    try:
        text = (f"# effective parameters of `tunnelnav replay {bag}` (cameras from {settings.cameras_from})\n"
                + yaml.safe_dump(settings.parameter_file(), sort_keys=False))
        (out / PARAMS_FILE).write_text(text)
    except OSError as exc:
        warn(f"cannot write {out / PARAMS_FILE}: {exc.strerror}")
