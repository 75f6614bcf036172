"""Offline replay: perception and navigation in-process on a recorded bag, into a new bag.

``tunnelnav replay BAG`` reads every message of a ROS 2 bag (:class:`tunnel_bringup.bag_io.BagSource`:
mcap or sqlite3, a bag folder or one file, damaged bags up to the damage) in bag-time order and
runs the very cores the live nodes run, on bag time, with the same parameters:

- perception_node's :class:`tunnel_perception.core.PerceptionCore` (camera slots, the ``rate_hz``
  token bucket, merge by ``max_age``, frames, heading F from ``/vehicle/velocity`` and the attitude
  of ``/vehicle/pose``, step 9). Clouds are read from their CDR in place like the node does
  (:func:`tunnel_perception.pointcloud2.cloud_from_cdr`); the outputs are built by
  :mod:`tunnel_perception.messages`.
- navigation_node's :class:`tunnel_navigation.core.NavigationCore`: each axis estimate placed in
  map with the pose at the cloud's stamp, law (6) gives the goal and the velocity.

Camera transforms and parameters come from the bag's ``tunnelnav_params.yaml`` (the run's
parameter file the recorder copied); ``--rig`` overrides the cameras. Without either, every
PointCloud2 topic is a camera, placed by the ``frame_id`` of its first cloud: a cloud in
``base_link`` is in the body frame already (no transform); one in an ``*_optical`` frame is a
camera at base_link looking forward (x forward: the optical rotation, with a warning to pass
``--rig``); any other frame stops the replay (exit 2) with the parameters that would place it.
``--param NAME=VALUE`` overrides a parameter of either node (d1 and d2 of both), validated by
the nodes' ParamSets.

The output bag holds every input topic (the recorded copies of the topics replay produces are
kept as ``/recorded/<topic>``) plus /perception/axis, /perception/debug/points,
/perception/debug/sections, /perception/terminated, /navigation/goal, /navigation/velocity and
/navigation/terminated, written at the bag time at which the core produced them and stamped as
the live nodes stamp them (the cloud's stamp). It is closed properly even when the input is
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
from tunnel_common.errors import InputError, ParameterError
from tunnel_common.params import ParamSet
from tunnel_navigation.core import NavigationCore
from tunnel_perception.core import PerceptionCore, PerceptionOutput, axis_direction
from tunnel_perception.pipeline import AxisResult
from tunnel_perception.pointcloud2 import CloudFormatError, cloud_from_cdr, decode_view
from tunnel_perception.rig import CameraMount, Rig, camera_param_set, make_mount, mounts_from_parameters, rig_parameters

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
BOOL_TYPE = "std_msgs/msg/Bool"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
POSE_TOPIC = "/vehicle/pose"
VELOCITY_TOPIC = "/vehicle/velocity"

#: The QoS of the live nodes (tunnel_common.node_support) as a bag records it.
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
    """The ParamSets of perception_node and navigation_node, taken from the node modules themselves
    (this imports rclpy's Python modules but never initialises rclpy: no ROS graph is involved)."""
    from tunnel_navigation.navigation_node import NODE_PARAMS as NAVIGATION_NODE_PARAMS
    from tunnel_perception.node import NODE_PARAMS as PERCEPTION_NODE_PARAMS

    return PERCEPTION_NODE_PARAMS, NAVIGATION_NODE_PARAMS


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
    adopt_frames: bool = False  # no camera transforms given: each camera placed by its first cloud's frame_id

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
        mounts, source, adopt = rig.cameras, f"rig {rig.name}", False
        if cameras_in_file:
            warn(f"--rig {rig.name} overrides the cameras of the bag's {PARAMS_FILE}")
    elif cameras_in_file or cam_over:
        cam_values: dict[str, Any] = {}
        for n in cam_names:
            cset = camera_param_set(n)
            cam_values.update(cset.validate({k: v for k, v in {**p_raw, **cam_over}.items() if k in cset.names}))
        mounts, source, adopt = mounts_from_parameters(cam_values, cam_names), f"the bag's {PARAMS_FILE}", False
    else:
        mounts = tuple(make_mount(_camera_name(t, i), topic=t) for i, t in enumerate(cloud_topics))
        source, adopt = "each camera's frame_id (base_link: as it is; *_optical: at base_link looking forward)", True
    return ReplaySettings(p_values, n_values, tuple(mounts), source, adopt)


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


def _ros_time_ns(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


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
    """perception_node's and navigation_node's cores driven by bag messages (module docstring)."""

    def __init__(self, settings: ReplaySettings, warn: Warn = _stderr):
        self.s = settings
        self._warn = warn
        self._warned: set[str] = set()
        self.perception = PerceptionCore(settings.perception, settings.mounts,
                                         warn=lambda key, text: self.warn_once(key, text))
        self.navigation = NavigationCore(settings.navigation)
        self.cameras = {m.topic: m for m in settings.mounts}
        self._placed: set[str] = set()  # cameras whose frame_id was seen (adopt_frames)
        self.pending_ns: int | None = None  # when the core's next token comes for a waiting cloud
        self.t_first: int | None = None
        self.stats = ReplayStats()
        self.store = typestore()

    @property
    def last(self) -> AxisResult | None:
        return self.perception.last

    def warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._warn(text)

    # input ----------------------------------------------------------------------------------

    def feed(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> list[Output]:
        """One recorded message; returns what the nodes published up to its time."""
        out: list[Output] = []
        if self.t_first is None:
            self.t_first = t_ns
            out += self._latched(t_ns, False)
        while self.pending_ns is not None and self.pending_ns <= t_ns:
            out += self._poll(self.pending_ns)
        now = t_ns * 1e-9
        mount = self.cameras.get(topic)
        if mount is not None and msgtype == CLOUD_TYPE:
            self.stats.clouds += 1
            if self._on_cloud(mount, raw, now):
                out += self._poll(t_ns)
        elif topic == POSE_TOPIC and msgtype == POSE_TYPE:
            self._on_pose(now, raw)
        elif topic == VELOCITY_TOPIC and msgtype == TWIST_TYPE:
            msg = self._deserialize(raw, msgtype, topic)
            if msg is not None:
                lin = msg.twist.linear
                self.perception.on_velocity((lin.x, lin.y, lin.z), now)
        return out

    def finish(self) -> list[Output]:
        """The cloud still waiting for a token at the end of the bag, processed when it comes."""
        return self._poll(self.pending_ns) if self.pending_ns is not None else []

    def _deserialize(self, raw: bytes, msgtype: str, topic: str) -> Any:
        try:
            return self.store.deserialize_cdr(raw, msgtype)
        except Exception as exc:  # rosbags raises many types on a damaged record
            self.stats.corrupt += 1
            self.warn_once(f"corrupt{topic}", f"dropping a {topic} message that does not deserialise "
                           f"({type(exc).__name__}: {str(exc)[:80]}); further ones are counted")
            return None

    def _on_cloud(self, mount: CameraMount, raw: bytes, now: float) -> bool:
        try:
            msg = cloud_from_cdr(_aligned(raw))
            points = decode_view(msg)
        except CloudFormatError as exc:
            self.stats.corrupt += 1
            self.perception.on_malformed(mount.name, str(exc))
            return False
        if self.s.adopt_frames and mount.name not in self._placed:
            self._adopt(mount, msg.frame_id)
        self._placed.add(mount.name)
        self.perception.on_cloud(mount.name, points, msg.sec * 1_000_000_000 + msg.nanosec, msg.frame_id, now)
        return True

    def _adopt(self, mount: CameraMount, frame_id: str) -> None:
        """No camera transforms were given: place the camera by its first cloud's frame_id."""
        base = self.s.perception["base_frame"]
        if frame_id == base:
            self.warn_once(f"adopt{mount.name}", f"camera {mount.name} ({mount.topic}): clouds in {base}, used as "
                           "they are (no transform)")
            return
        if frame_id.endswith("_optical"):
            placed = make_mount(mount.name, mount.model, mount.topic, frame_id)
            self.perception.set_mount(placed)
            self.cameras[mount.topic] = placed
            self.warn_once(f"adopt{mount.name}", f"no {PARAMS_FILE} in the bag and no --rig: camera {mount.name} "
                           f"({mount.topic}, frame {frame_id}) is placed at {base} looking forward; pass --rig "
                           "for its real transform")
            return
        raise InputError(f"{mount.topic}: clouds in frame '{frame_id}', which is neither {base} nor an *_optical "
                         f"camera frame, and the bag has no {PARAMS_FILE}: pass --rig RIG, or -p "
                         f"{mount.name}.frame={frame_id} with -p {mount.name}.translation=[x,y,z] and -p "
                         f"{mount.name}.optical_rotation=[x,y,z,w] (its pose in {base})")

    def _on_pose(self, now: float, raw: bytes) -> None:
        msg = self._deserialize(raw, POSE_TYPE, POSE_TOPIC)
        if msg is None:
            return
        p, q = msg.pose.position, msg.pose.orientation
        if not self.navigation.on_pose(_seconds(msg.header.stamp), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)):
            self.stats.corrupt += 1
            self.warn_once("badpose", "dropping a malformed /vehicle/pose (non-finite or not a unit quaternion)")
            return
        self.perception.on_pose(_seconds(msg.header.stamp), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), now)
        self.stats.poses += 1

    # the cores' outputs ---------------------------------------------------------------------

    def _poll(self, t_ns: int) -> list[Output]:
        poll = self.perception.poll(t_ns * 1e-9)
        self.pending_ns = None if poll.retry_in is None else t_ns + max(1, int(round(poll.retry_in * 1e9)))
        return self._outputs(poll.output, t_ns) if poll.output is not None else []

    def _outputs(self, po: PerceptionOutput, t_ns: int) -> list[Output]:
        from tunnel_perception.messages import axis_pose, candidate_markers, sections_cloud

        result = po.result
        st = self.stats
        st.frames += 1
        st.perception_s += result.latency_s
        st.modes[result.mode] = st.modes.get(result.mode, 0) + 1
        frame = self.s.perception["base_frame"]
        ros_stamp = _ros_time_ns(po.stamp_ns)
        out: list[Output] = []
        if result.valid:
            st.valid += 1
            axis = axis_pose(result, ros_stamp, frame)
            out.append(Output("/perception/axis", POSE_TYPE, t_ns, serialize(axis)))
            out += self._navigate(po, t_ns, ros_stamp)
        if po.terminated_now:
            st.terminated_at = (t_ns - (self.t_first or t_ns)) * 1e-9
            self.navigation.on_terminated(True)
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

    def _navigate(self, po: PerceptionOutput, t_ns: int, ros_stamp: Any) -> list[Output]:
        """navigation_node on the axis estimate: the goal and law (6) velocity in map at the cloud's time."""
        from tunnel_navigation.navigation_node import goal_messages

        r = po.result
        before = self.navigation.counts.dropped_no_pose
        cmd = self.navigation.on_axis(po.stamp_ns * 1e-9, r.g1, axis_direction(r.g1, r.g2))
        if cmd is None:
            if self.navigation.counts.dropped_no_pose > before:
                self.stats.dropped_no_pose += 1
            else:
                self.stats.corrupt += 1
            return []
        goal, vel = goal_messages(cmd, ros_stamp)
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
