"""sim_node: the simulated world for a closed-loop flight over real DDS and real MAVLink.

It runs the simulated flight controller (:class:`tunnel_sim.sim_fcu.SimFcu`, PX4 over MAVLink on
UDP 127.0.0.1, which the mavlink_bridge_node connects to exactly as to a Pixhawk) and renders the
depth cameras of the rig from the vehicle's TRUE pose into the world, publishing what a RealSense
driver would. The nodes under test see nothing else of the simulation.

Publishes
  /camera/<name>/points  sensor_msgs/PointCloud2 (frame <name>_optical), SENSOR_QOS, at camera_rate
  /sim/true_pose         geometry_msgs/PoseStamped (map): ground truth, for plots and checks
  /sim/clearance         std_msgs/Float64: distance from the vehicle to the true wall (m)
  <vision_topic>         nav_msgs/Odometry (map -> base_link; vision_type odometry, as a T265 driver's
                         odom/sample) or geometry_msgs/PoseStamped (map; vision_type pose), SENSOR_QOS,
                         at vision_rate: a simulated visual odometry (the paper's T265): the true pose
                         plus a random-walk drift and white noise, the true velocity plus white noise;
                         the bridge sends it to the FCU as ODOMETRY
  /sim_node/status       diagnostic_msgs/DiagnosticStatus
Subscribes
  /control/mission_state std_msgs/String: the mode column of trajectory.csv

With ``output_dir`` set it writes, as ``tunnelnav sim`` does: trajectory.csv (streamed, the true
state at log_rate, mode = the mission state), world.ply at start, and on shutdown summary.json
and the plots of Fig. 15-20 (velocity_distance.png, thrust_attitude.png with the commands seen on
/control/setpoint, phases.png, position.png).

``fcu = external`` (no simulated FCU: PX4 SITL, ArduPilot SITL or a real autopilot on the bench
flies) renders from the autopilot's own /vehicle/pose instead. The tunnel is placed at the first
pose: its start (on its floor) at the vehicle's position, its start heading along the vehicle's
yaw. Everything logged (trajectory.csv, summary, plots) is in the tunnel's frame.
With ``truth_topic`` set to the bridge's ``truth_topic`` (a SITL's own ground truth as a
nav_msgs/Odometry, not its estimate; ``tunnelnav demo --fcu URL --vision``) the cameras are rendered
from the truth, and ``vision_topic`` may be set: the simulated visual odometry is then derived from
that truth and published in map (the truth's frame), for the bridge to send to the autopilot.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, String

from tunnel_common.geometry import (
    matrix_to_quat,
    quat_from_yaw,
    quat_multiply,
    quat_to_matrix,
    rpy_from_quat,
    yaw_from_quat,
)
from tunnel_common.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    LatencyStats,
    StatusPublisher,
    declare_parameters,
    progress_logger,
    run_node,
    stamp_to_seconds,
)
from tunnel_common.odometry import fill_odometry, odometry_state
from tunnel_common.params import Param, ParamSet
from tunnel_control.mission import NEAR_FLOOR
from tunnel_mavlink_bridge.vision import VISION_TYPES
from tunnel_perception.pointcloud2 import encode
from tunnel_perception.rig import CAMERAS_PARAM, camera_param_set, mounts_from_parameters
from tunnel_sim import plots
from tunnel_sim.depth_camera import DepthCamera, camera_model, optical_pose
from tunnel_sim.fcu_process import FcuProcess
from tunnel_sim.kinematic_sim import FlightLog
from tunnel_sim.outputs import TrajectoryWriter, write_json
from tunnel_sim.run import describe_world, score_flight
from tunnel_sim.scoring import WallSurface, contact_height_position
from tunnel_sim.sim_fcu import SIM_FCU_PARAMS, SimFcuConfig
from tunnel_sim.worlds import load_world, save_world_ply

FLOOR_LOOKUP_HEIGHT = 0.1  # m: the floor is looked for from this far above a (noisy) reported pose
GROUND_PERIOD = 0.1  # s: the built-in flight controller's ground follows the world's floor this often


@dataclass
class GraphFlightLog(FlightLog):
    """The true-state log, with the positions where the clearance is judged and the commands the
    nodes sent (for the Fig. 15-20 plots)."""

    clearance_pos: list[np.ndarray] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)  # newest /control/setpoint thrust (NaN: none)
    att_sp: list[np.ndarray] = field(default_factory=list)  # its roll, pitch, yaw
    att: list[np.ndarray] = field(default_factory=list)  # the true roll, pitch, yaw

    _EXTRA = ("clearance_pos", "thrust", "att_sp", "att")

    def arrays(self) -> dict[str, np.ndarray]:
        a = super().arrays()
        for name in self._EXTRA:
            a[name] = np.asarray(getattr(self, name), dtype=float)
        return a

    def truncate(self, n: int) -> None:
        super().truncate(n)
        for name in self._EXTRA:
            del getattr(self, name)[n:]


BASE_PARAMS = ParamSet("sim_node", (
    Param("world", "lab2", "world to fly: a-g, lab1-lab3, a procedural world (t_junction, duct, ...) or a "
          ".ply/.pcd/.npy file"),
    Param("world_density", 60.0, "wall points per m^2 for scoring a mesh world", "1/m^2", greater_than=0.0),
    Param("world_config_dirs", [], "folders also searched for a world file's sidecar <stem>.json (start, heading, "
          "axis; tunnelnav demo passes config/worlds)", strings=True),
    CAMERAS_PARAM,
    Param("camera_rate", 15.0, "frame rate of every simulated camera", "Hz", greater_than=0.0, at_most=60.0),
    Param("camera_scale", 0.5, "image size relative to the camera model (0.5: D435 at 320 x 240)",
          greater_than=0.0, at_most=1.0),
    Param("camera_noise", True, "depth noise and dropout holes as the camera model says"),
    Param("fcu", "builtin", "builtin: run the simulated PX4 here; external: render from /vehicle/pose",
          choices=("builtin", "external")),
    Param("pose_topic", "/vehicle/pose", "fcu=external: the vehicle's pose (PoseStamped) to render from: the "
          "autopilot's estimate"),
    Param("truth_topic", "", "fcu=external: render from this nav_msgs/Odometry instead (the bridge's truth_topic: "
          "a SITL's ground truth); '' = pose_topic"),
    Param("output_dir", "", "write trajectory.csv, world.ply, summary.json and plots here ('' = none)"),
    Param("log_rate", 20.0, "rate of the true-state log and /sim/true_pose", "Hz", greater_than=0.0, at_most=200.0),
    Param("vehicle_radius", 0.2, "closer to the true wall than this counts as a collision", "m", greater_than=0.0),
    Param("d_safe", 0.45, "safety distance drawn in the plots", "m", greater_than=0.0),
    Param("seed", 0, "random seed of the camera noise", at_least=0),
    Param("vision_topic", "", "publish a simulated visual odometry (a T265's, in map) here; '' = none"),
    Param("vision_type", "odometry", "vision_topic's type: 'odometry' = nav_msgs/Odometry (pose and velocity), "
          "'pose' = geometry_msgs/PoseStamped", choices=VISION_TYPES),
    Param("vision_rate", 30.0, "visual odometry rate", "Hz", greater_than=0.0, at_most=200.0),
    Param("vision_noise", 0.005, "white noise of the visual odometry position", "m", at_least=0.0),
    Param("vision_drift", 0.002, "random-walk drift of the visual odometry position", "m/sqrt(s)", at_least=0.0),
    Param("vision_velocity_noise", 0.02, "white noise of the visual odometry velocity", "m/s", at_least=0.0),
), relations=(
    lambda p: None if not p["vision_topic"] or p["fcu"] == "builtin" or p["truth_topic"] else
    "parameter 'vision_topic' needs fcu=builtin or a truth_topic (the autopilot's own estimate is no truth to derive "
    "a visual odometry from)",
))
FCU_PARAMS = ParamSet("sim_node fcu", tuple(
    Param(**{**p.__dict__, "name": "fcu." + p.name}) for p in SIM_FCU_PARAMS if p.name not in ("start", "start_yaw")))


def sim_node_params(cameras: list[str]) -> ParamSet:
    return BASE_PARAMS.merged(FCU_PARAMS, *(camera_param_set(n) for n in cameras), name="sim_node")


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_node")
        cams = self.declare_parameter(CAMERAS_PARAM.name, list(CAMERAS_PARAM.default)).value
        self.p = declare_parameters(self, sim_node_params(list(cams)))
        self.progress = progress_logger(self)  # the orchestrator shows these lines
        self.progress.info(f"loading world {self.p['world']}...")
        t0 = time.perf_counter()
        self.world = load_world(self.p["world"], {"world_density": self.p["world_density"]},
                                config_dirs=tuple(Path(d) for d in self.p["world_config_dirs"]))
        self.surface = WallSurface(self.world)
        self.progress.info(f"world {describe_world(self.world)}: loaded in {time.perf_counter() - t0:.1f} s")
        self.rng = np.random.default_rng(self.p["seed"]) if self.p["camera_noise"] else None
        self.cameras = []
        for mount in mounts_from_parameters(self.p, list(cams)):
            model = camera_model(mount.model)
            s = self.p["camera_scale"]
            model = model.with_(width=max(8, int(round(model.width * s))), height=max(6, int(round(model.height * s))))
            pub = self.create_publisher(PointCloud2, mount.topic, SENSOR_QOS)
            self.cameras.append((mount, DepthCamera(model, self.surface), pub))
        self.true_pub = self.create_publisher(PoseStamped, "/sim/true_pose", COMMAND_QOS)
        self.clear_pub = self.create_publisher(Float64, "/sim/clearance", COMMAND_QOS)
        self.mission = "PREFLIGHT"
        self.create_subscription(String, "/control/mission_state", self._on_mission, LATCHED_QOS)
        self.setpoint: tuple[float, np.ndarray] | None = None  # (thrust, roll-pitch-yaw), newest command
        self.create_subscription(PoseStamped, "/control/setpoint", self._on_setpoint, COMMAND_QOS)
        # The SITL truth and the simulated T265 made from it: a second node on its own executor thread.
        # Queued behind the 70-120 ms renders in this one (PX4 SITL, lab1), a 30 Hz T265 came out at
        # 13-28 Hz and 50-75 ms late, which the autopilot's EKF fused as current.
        self.vio_node = Node("sim_node_vio") if self.p["truth_topic"] or self.p["vision_topic"] else None
        self._vio_executor: SingleThreadedExecutor | None = None
        self.fcu: FcuProcess | None = None  # its own process: rendering must not stall it
        self.placement: tuple[np.ndarray, np.ndarray] | None = None  # external: map = R world + t
        self.external_pose: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, p, q) in the world
        self.external_velocity = np.zeros(3)
        if self.p["fcu"] == "builtin":
            self.fcu = FcuProcess(self._fcu_config()).start()
            self.get_logger().info(f"simulated PX4 on udp 127.0.0.1:{self.fcu.port} "
                                   f"(sending to {self.p['fcu.remote_port']}), world {self.world.name}")
        elif self.p["truth_topic"]:
            self.vio_node.create_subscription(Odometry, self.p["truth_topic"], self._on_truth, SENSOR_QOS)
        else:
            self.create_subscription(PoseStamped, self.p["pose_topic"], self._on_vehicle_pose, SENSOR_QOS)
            self.create_subscription(TwistStamped, "/vehicle/velocity", self._on_vehicle_velocity, SENSOR_QOS)
        self.render_latency = LatencyStats()
        self.closest_sensed = math.nan
        self.frames = 0
        self.log = GraphFlightLog()
        self.min_clearance = math.inf
        self._next_ground = 0.0
        self.floor_z: float | None = None  # the last floor found under the vehicle (past an open end: kept)
        self.t0 = time.monotonic()
        self.writer = None
        self.out = Path(self.p["output_dir"]) if self.p["output_dir"] else None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            save_world_ply(self.world, self.out / "world.ply")
            self.writer = TrajectoryWriter(self.out / "trajectory.csv")
        self.vision_drift = np.zeros(3)
        self.vision_rng = np.random.default_rng(self.p["seed"] + 1)
        if self.p["vision_topic"]:
            if self.p["vision_type"] == "odometry":
                self.vision_pub = self.vio_node.create_publisher(Odometry, self.p["vision_topic"], SENSOR_QOS)
            else:
                self.vision_pub = self.vio_node.create_publisher(PoseStamped, self.p["vision_topic"], SENSOR_QOS)
            self.vio_node.create_timer(1.0 / self.p["vision_rate"], self._publish_vision)
        self.create_timer(1.0 / self.p["camera_rate"], self._render)
        self.create_timer(1.0 / self.p["log_rate"], self._log_state)
        self.status = StatusPublisher(self, self._status)
        if self.vio_node is not None:
            self._vio_executor = SingleThreadedExecutor(context=self.context)
            self._vio_executor.add_node(self.vio_node)
            threading.Thread(target=self._spin_vio, name="sim-vio", daemon=True).start()

    def _spin_vio(self) -> None:
        try:
            self._vio_executor.spin()
        except ExternalShutdownException:
            pass
        except Exception:
            if self.context.ok():  # a take() racing the shutdown is an orderly stop (run_node)
                raise

    # --- vehicle state ------------------------------------------------------------------
    def _fcu_config(self) -> SimFcuConfig:
        values = {k[4:]: v for k, v in self.p.items() if k.startswith("fcu.")}
        floor = self.surface.floor_below(self.world.start)
        floor = float(self.world.start[2]) if floor is None else floor
        values["start"] = [float(self.world.start[0]), float(self.world.start[1]), floor]
        values["start_yaw"] = math.atan2(self.world.heading[1], self.world.heading[0])
        return SimFcuConfig.from_params(values)

    def _on_vehicle_pose(self, msg: PoseStamped) -> None:
        pos = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
        q = msg.pose.orientation
        quat = np.array([q.x, q.y, q.z, q.w])
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 0.5):
            return
        self._place(stamp_to_seconds(msg.header.stamp), pos, quat)

    def _on_truth(self, msg: Odometry) -> None:
        try:
            pos, quat, vel = odometry_state(msg)
        except ValueError:
            return
        self._place(stamp_to_seconds(msg.header.stamp), pos, quat)
        if np.all(np.isfinite(vel)):
            self.external_velocity = self.placement[0].T @ vel

    def _place(self, stamp: float, pos: np.ndarray, quat: np.ndarray) -> None:
        """The vehicle's pose in map -> in the world (placed at the first pose)."""
        if self.placement is None:
            self.placement = self._place_world(pos, quat)
            self.get_logger().info(f"world {self.world.name} placed at the first vehicle pose {pos.round(2).tolist()}")
        R, t = self.placement
        q_world = quat_multiply(matrix_to_quat(R.T), quat)
        self.external_pose = (stamp, R.T @ (pos - t), q_world)

    def _on_vehicle_velocity(self, msg: TwistStamped) -> None:
        v = np.array([msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z])
        if self.placement is not None and np.all(np.isfinite(v)):
            self.external_velocity = self.placement[0].T @ v

    def _place_world(self, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with map = R world + t: the world's start (on its floor) at pos, its start heading
        along the vehicle's yaw."""
        floor = self.surface.floor_below(self.world.start)
        start = np.array([self.world.start[0], self.world.start[1], self.world.start[2] if floor is None else floor])
        turn = yaw_from_quat(quat) - math.atan2(self.world.heading[1], self.world.heading[0])
        R = quat_to_matrix(quat_from_yaw(turn))
        return R, pos - R @ start

    def _true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(position, velocity, attitude xyzw) in the world frame, or None before it is known."""
        if self.fcu is not None:
            snap = self.fcu.snapshot()
            return snap.position, snap.velocity, snap.attitude_xyzw
        if self.external_pose is None:
            return None
        _, pos, quat = self.external_pose
        return pos, self.external_velocity, quat

    def _on_mission(self, msg: String) -> None:
        self.mission = msg.data

    def _on_setpoint(self, msg: PoseStamped) -> None:
        q = msg.pose.orientation
        with contextlib.suppress(ValueError):
            self.setpoint = (float(msg.pose.position.x), np.array(rpy_from_quat([q.x, q.y, q.z, q.w])))

    # --- cameras ------------------------------------------------------------------------
    def _render(self) -> None:
        state = self._true_state()
        if state is None:
            return
        pos, _, quat = state
        stamp = self.get_clock().now().to_msg()
        R_wb = quat_to_matrix(quat)
        closest = math.inf
        for mount, camera, pub in self.cameras:
            t0 = time.perf_counter()
            R_wo, t_wo = optical_pose(R_wb, pos, mount.R_base_optical, mount.t_base_optical)
            cloud = camera.render(R_wo, t_wo, self.rng)
            pub.publish(encode(cloud, mount.frame, stamp))
            pts = cloud.reshape(-1, 3)
            pts = pts[np.isfinite(pts[:, 0])]
            if pts.shape[0]:  # distance from the vehicle to the closest point it senses (Fig. 15, 17, 19)
                body = pts @ np.asarray(mount.R_base_optical, dtype=np.float32).T + np.asarray(mount.t_base_optical,
                                                                                               dtype=np.float32)
                closest = min(closest, float(np.sqrt(np.min(np.einsum("ij,ij->i", body, body)))))
            self.render_latency.add(time.perf_counter() - t0)
            self.frames += 1
        self.closest_sensed = closest if math.isfinite(closest) else math.nan

    def _map_pose(self, position: Any, quat_xyzw: Any) -> PoseStamped:
        """A PoseStamped in map, stamped now."""
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "map"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, position)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = map(float, quat_xyzw)
        return msg

    def _publish_vision(self) -> None:
        """A visual odometry: truth + random-walk drift + white noise (a T265 on the vehicle)."""
        state = self._true_state()
        if state is None:
            return
        pos, vel, quat = state
        dt = 1.0 / self.p["vision_rate"]
        self.vision_drift += self.vision_rng.normal(0.0, self.p["vision_drift"] * math.sqrt(dt), 3)
        measured = np.asarray(pos, dtype=float) + self.vision_drift + self.vision_rng.normal(
            0.0, self.p["vision_noise"], 3)
        velocity = np.asarray(vel, dtype=float) + self.vision_rng.normal(0.0, self.p["vision_velocity_noise"], 3)
        if self.placement is not None:  # external: back into map, the frame of the autopilot's truth
            R, t = self.placement
            measured, quat, velocity = R @ measured + t, quat_multiply(matrix_to_quat(R), quat), R @ velocity
        pose = self._map_pose(measured, quat)
        if self.p["vision_type"] == "pose":
            self.vision_pub.publish(pose)
            return
        msg = Odometry()
        msg.header, msg.child_frame_id = pose.header, "base_link"
        self.vision_pub.publish(fill_odometry(msg, measured, quat, velocity))

    # --- ground truth -------------------------------------------------------------------
    def _log_state(self) -> None:
        if self.fcu is not None and not self.fcu.alive():
            self.get_logger().error("the simulated flight controller's process died: stopping")
            raise SystemExit(1)
        state = self._true_state()
        if state is None:
            return
        pos, vel, quat = state
        t = time.monotonic() - self.t0
        if self.fcu is not None and t >= self._next_ground:
            self._next_ground = t + GROUND_PERIOD
            found = self.surface.floor_below(np.asarray(pos, dtype=float) + np.array([0.0, 0.0, FLOOR_LOOKUP_HEIGHT]))
            if found is not None:  # a descending tunnel: its floor, not the take-off point's level
                self.fcu.set_ground(found)
        clearance, judged = self._clearance(np.asarray(pos, dtype=float))
        self.true_pub.publish(self._map_pose(pos, quat))
        self.clear_pub.publish(Float64(data=clearance))
        self.log.t.append(t)
        self.log.pos.append(np.asarray(pos, dtype=float).copy())
        self.log.vel.append(np.asarray(vel, dtype=float).copy())
        self.log.mode.append(self.mission)
        self.log.h.append(math.nan)
        self.log.perceived.append(self.closest_sensed)
        self.log.g1.append(None)
        self.log.g2.append(None)
        self.log.clearance_pos.append(judged)
        thrust, att_sp = self.setpoint if self.setpoint is not None else (math.nan, np.full(3, np.nan))
        self.log.thrust.append(thrust)
        self.log.att_sp.append(att_sp)
        self.log.att.append(np.array(rpy_from_quat(quat)))
        if self.mission not in NEAR_FLOOR:  # the flight's figure, as summary.json's min_wall_distance_m
            self.min_clearance = min(self.min_clearance, clearance)
        if self.writer is not None:
            self.writer.write(t, pos, vel, self.mission)

    def _clearance(self, pos: np.ndarray) -> tuple[float, np.ndarray]:
        """(distance to the true wall, where it was judged): at the contact height while on or
        near the floor by intent (the floor beyond a tunnel's open end is the last one seen)."""
        judged = pos.copy()
        if self.mission in NEAR_FLOOR:
            found = self.surface.floor_below(pos + np.array([0.0, 0.0, FLOOR_LOOKUP_HEIGHT]))
            self.floor_z = found if found is not None else self.floor_z
            if self.floor_z is not None:
                judged = contact_height_position(pos, self.floor_z, self.p["vehicle_radius"])
        return float(self.surface.distance(judged[None])[0]), judged

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        level = "OK" if self.frames else "WARN"
        values: dict[str, Any] = {"world": self.world.name, "frames": self.frames,
                                  "render_p50_ms": self.render_latency.percentile(50),
                                  "render_p99_ms": self.render_latency.percentile(99),
                                  "min_clearance_m": self.min_clearance, "mission": self.mission}
        if self.fcu is not None:
            snap = self.fcu.snapshot()
            values.update(armed=snap.armed, mode=snap.mode, landed=snap.landed, thrust=snap.thrust)
        return level, f"world {self.world.name}, {len(self.cameras)} camera(s)", values

    def close(self) -> None:
        """Stop the T265 thread and the FCU, then write summary.json and the plots (called on shutdown)."""
        if self._vio_executor is not None:
            self._vio_executor.shutdown(timeout_sec=1.0)
            self.vio_node.destroy_node()
            self._vio_executor = None
        if self.fcu is not None:
            self.fcu.stop()
            self.fcu = None
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            if self.out is not None and self.log.t:
                self.progress.info(f"writing summary.json and the plots to {self.out}...")
                t0 = time.perf_counter()
                self._write_summary()
                self.progress.info(f"outputs written in {time.perf_counter() - t0:.1f} s")

    def _write_summary(self) -> None:
        if self.out is None or not self.log.t:
            return
        params = {"vehicle_radius": self.p["vehicle_radius"], "d_safe": self.p["d_safe"]}
        duration = self.log.t[-1]
        self.log.stop_reason = f"mission state {self.mission} at shutdown"
        self.log.wall_clock_s = duration
        summary, arrays = score_flight(self.world, self.log, params, self.surface, "quadrotor (real time, DDS + "
                                       "MAVLink)", 0.0, duration)
        summary.update(camera_frames=self.frames, render_p50_ms=self.render_latency.percentile(50),
                       final_mission_state=self.mission)
        sent = np.isfinite(arrays["thrust"])
        summary.update(thrust_max=float(np.max(arrays["thrust"][sent])) if np.any(sent) else None)
        write_json(self.out / "summary.json", summary)
        title = f"{self.world.name}: ROS 2 graph flight"
        true_d = arrays["true_distance"]
        plots.plot_position(self.out / "position.png", arrays["t"], arrays["pos"], title)
        plots.plot_velocity_distance(self.out / "velocity_distance.png", arrays["t"], arrays["vel"], true_d,
                                     arrays["perceived"], arrays["mode"], self.p["d_safe"],
                                     self.p["vehicle_radius"], title)
        plots.plot_thrust_attitude(self.out / "thrust_attitude.png", arrays["t"], arrays["thrust"],
                                   arrays["att_sp"], arrays["att"], arrays["mode"], None, title)
        plots.plot_phase_path(self.out / "phases.png", self.world.points, arrays["pos"],
                              np.full(arrays["pos"].shape, np.nan), arrays["mode"], title, self.world.axis)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SimNode, args))


if __name__ == "__main__":
    main()
