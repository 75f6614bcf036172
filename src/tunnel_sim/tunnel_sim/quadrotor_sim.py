"""``tunnelnav sim --model quadrotor``: the closed loop of Sections 5-6 in one process, without ROS.

  world --(depth cameras of a rig, rendered every 1/camera_rate s at the simulated pose)-->
  tunnel_perception.core.PerceptionCore (perception_node's core: rate budget, merge, frames,
  step 9's gating by the mission state; robust by default) --G1, G2 in base_link-->
  tunnel_navigation.core.NavigationCore (navigation_node's core: the estimate placed in map with
  the pose at its stamp, law (6)) --goal, velocity--> tunnel_control.ControlCore (mission,
  trajectory generator, sliding-mode controller at ``rate`` = 100 Hz) --attitude + thrust-->
  QuadrotorModel (11)-(14), integrated in sub-steps of ``integration_step``.

The mission is flown as on the vehicle: the vehicle rests on the floor below the world's start,
the preflight checks pass once clouds and pose flow, it arms, takes off to the start height,
navigates, terminates (perception's step-9 counter, or the mission timeout), applies the stopping
policy and lands. A small emulated flight controller answers arm / offboard / land / disarm like
PX4 (arming only on the ground, offboard only while setpoints stream, in-air disarm refused, a
setpoint stream that stops for ``offboard_loss_timeout`` triggers its own landing).

The pose the controller gets is the true one (the experiments' T265 visual odometry, optionally
with ``pose_noise``); G1 and G2 are computed at a camera frame's pose and delivered
``perception_latency`` later, stamped with the frame time. The floor under the vehicle is found
by a ray cast every control cycle, so the model lands on whatever is below (pipe bottoms too).

Scoring: as for the kinematic model, against the true wall, except while the vehicle is
intentionally near the floor (preflight, takeoff, landing): then its clearance is measured at
the contact height ``floor + vehicle_radius`` (the floor under the landing gear is not a collision;
a side wall within the vehicle radius still is).
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_to_matrix, rpy_from_quat, unit
from tunnel_common.params import Param, ParamSet
from tunnel_control.control_core import CONTROL_PARAMS, ControlCore
from tunnel_control.mission import NEAR_FLOOR, MissionState
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState
from tunnel_perception.cloud_ops import CloudView, merge_views
from tunnel_perception.core import CORE_PARAMS as PERCEPTION_CORE_PARAMS
from tunnel_perception.rig import CameraMount, Rig, load_rig, make_mount
from tunnel_sim.depth_camera import DepthCamera, camera_model, optical_pose
from tunnel_sim.kinematic_sim import FlightLog
from tunnel_sim.scoring import WallSurface, contact_height_position
from tunnel_sim.sim_stack import SimulatedStack
from tunnel_sim.worlds import World

SIM_ONLY_PARAMS = ParamSet(
    "quadrotor simulation",
    (
        Param("rig", "rig1_d435", "camera rig: a config/rigs/<name>.yaml name, a rig file, or wide5_d435 "
              "(five D435s, for the Table I worlds)"),
        Param("camera_rate", 10.0, "frames per second rendered for each camera (perception runs on each)", "Hz",
              greater_than=0.0, at_most=60.0),
        Param("camera_scale", 0.25, "render at this fraction of the camera's resolution (0.25: 160 x 120 for "
              "the D435, the lattice perception samples anyway)", greater_than=0.0, at_most=1.0),
        Param("camera_noise", True, "the camera model's depth noise and dropout holes"),
        Param("perception_latency", 0.05, "G1/G2 reach the controller this long after the frame", "s",
              at_least=0.0, at_most=1.0),
        Param("state_latency", 0.0, "the vehicle state (pose, velocity) reaches the controller this long after it "
              "was true (a real FCU's estimate and link)", "s", at_least=0.0, at_most=1.0),
        Param("pose_noise", 0.0, "Gaussian noise on the pose the controller receives (position, m)", "m",
              at_least=0.0),
        Param("r", 0.45, "R of law (6) in velocity mode (28) (its speed is v_avg, its period the frame period)",
              "m", greater_than=0.0),
        Param("beta0", math.pi / 5, "beta0 of law (6) in velocity mode (28)", "rad", greater_than=0.0,
              less_than=math.pi / 2),
        Param("vehicle_hover_thrust", 0.5, "the simulated vehicle's true hover thrust (the controller starts from "
              "hover_thrust and estimates it online, estimate_hover_thrust)", greater_than=0.05, less_than=1.0),
        Param("vehicle_drag", 0.0, "linear drag of the simulated vehicle", "1/s", at_least=0.0),
        Param("attitude_time_constant", 0.15, "inner attitude loop time constant (PX4 stand-in)", "s",
              greater_than=0.0),
        Param("integration_step", 0.002, "integration sub-step of the quadrotor model", "s", greater_than=0.0,
              at_most=0.01),
        Param("continue_algorithm", "robust", "perception after a hover-and-rotate (stop_policy=continue): keep "
              "'robust', or switch to the paper's suggestion 'simple'", choices=("robust", "simple")),
        Param("gear_height", 0.08, "height of base_link above the floor when landed", "m", at_least=0.0),
        Param("takeoff_to_start", True, "take off to the world's start height above the floor (else to "
              "takeoff_altitude)"),
        Param("offboard_loss_timeout", 0.5, "the emulated FCU lands when setpoints stop this long", "s",
              greater_than=0.0),
        Param("log_rate", 50.0, "rows per second of trajectory.csv and the plots", "Hz", greater_than=0.0,
              at_most=500.0),
    ),
)

#: ``--model quadrotor`` parameters: control (tunnel_control), perception (tunnel_perception) and the
#: simulation's own. Names follow the paper (v_avg, d1, d2, n_sections, epsilon, d_safe, ...).
QUADROTOR_SIM_PARAMS = CONTROL_PARAMS.merged(PERCEPTION_CORE_PARAMS, SIM_ONLY_PARAMS, name="quadrotor")


def rig_search_dirs() -> tuple[Path, ...]:
    root = Path(os.environ.get("TUNNELNAV_ROOT", "."))
    return (root / "config" / "rigs", Path("config") / "rigs")


def _wide_rig() -> Rig:
    """Five D435s (ahead, left, right, up, down; the side ones turned 70 deg): every wall point of a
    section 1 m ahead in a 5 m tunnel is in view, as a lidar would give (the Table I simulations
    assume the whole section is sensed)."""
    turn = math.radians(70.0)
    specs = {"front": (0.0, 0.0, 0.0), "left": (0.0, 0.0, turn), "right": (0.0, 0.0, -turn),
             "up": (0.0, -turn, 0.0), "down": (0.0, turn, 0.0)}
    mounts = tuple(make_mount(name, "D435", translation=(0.1, 0.0, 0.0), rotation=rpy) for name, rpy in specs.items())
    return Rig("wide5_d435", "five D435s around the body axis (about 227 x 198 deg)", mounts)


#: Rigs known without a file (``rig=<name>``); config/rigs/<name>.yaml files come first.
BUILTIN_RIGS = {"wide5_d435": _wide_rig}


def resolve_rig(name: str) -> Rig:
    """A rig file (path, or a name in config/rigs), else a built-in rig; InputError otherwise."""
    try:
        return load_rig(name, rig_search_dirs())
    except InputError:
        if name in BUILTIN_RIGS:
            return BUILTIN_RIGS[name]()
        raise


# --- the emulated flight controller ------------------------------------------------------------

@dataclass
class EmulatedFcu:
    """Answers the mission's requests like PX4 would (module docstring); lands by itself on
    request (AUTO.LAND) or when the offboard setpoint stream stops."""

    offboard_loss_timeout: float
    armed: bool = False
    offboard: bool = False
    auto_land: bool = False
    last_setpoint_t: float | None = None
    log: list[tuple[float, str, str]] = field(default_factory=list)

    def handle(self, t: float, action: str, landed: bool) -> str:
        if action == "arm":
            answer = "accepted" if landed else "denied: not on the ground"
            self.armed = self.armed or landed
        elif action == "offboard":
            ok = self.last_setpoint_t is not None and t - self.last_setpoint_t < self.offboard_loss_timeout
            answer = "accepted" if ok else "denied: no setpoint stream"
            if ok:
                self.offboard, self.auto_land = True, False
        elif action == "land":
            self.offboard, self.auto_land = False, True
            answer = "accepted"
        elif action == "disarm":
            answer = "accepted" if landed else "denied: in the air"
            if landed:
                self.armed = self.offboard = self.auto_land = False
        else:
            answer = f"denied: unknown request {action}"
        self.log.append((t, action, answer))
        return answer

    def supervise(self, t: float, landed: bool) -> None:
        """Offboard loss -> land; auto-disarm after an AUTO.LAND touchdown."""
        if self.offboard and (self.last_setpoint_t is None or t - self.last_setpoint_t > self.offboard_loss_timeout):
            self.offboard, self.auto_land = False, True
            self.log.append((t, "failsafe", "offboard setpoints lost: AUTO.LAND"))
        if self.auto_land and landed and self.armed:
            self.armed = self.auto_land = False
            self.log.append((t, "auto-disarm", "landed"))


# --- cameras -------------------------------------------------------------------------------------

class RigCameras:
    """The rig's cameras rendering one world (a shared raycasting scene)."""

    def __init__(self, rig: Rig, surface: WallSurface, scale: float, noise: bool):
        self.rig = rig
        self.noise = noise
        self.cameras: list[tuple[Any, DepthCamera]] = []
        scene: Any = surface
        for mount in rig.cameras:
            base = camera_model(mount.model)
            model = base.with_(width=max(8, int(round(base.width * scale))),
                               height=max(6, int(round(base.height * scale))))
            cam = DepthCamera(model, scene)
            scene = cam.scene
            self.cameras.append((mount, cam))

    def render(self, R_wb: np.ndarray, t_wb: np.ndarray, rng: np.random.Generator, extra_noise: float
               ) -> list[tuple[CameraMount, np.ndarray]]:
        """Each camera's organized cloud in its optical frame at the vehicle pose (R_wb, t_wb)."""
        out = []
        for mount, cam in self.cameras:
            R_wo, t_wo = optical_pose(R_wb, t_wb, mount.R_base_optical, mount.t_base_optical)
            img = cam.render(R_wo, t_wo, rng if self.noise else None)
            if extra_noise > 0:
                img = img + rng.normal(0.0, extra_noise, img.shape).astype(np.float32)
            out.append((mount, img))
        return out


def nearest_wall(views: list[CloudView]) -> tuple[float, np.ndarray | None]:
    """(distance to the nearest sensed point, horizontal unit direction away from it in base_link)."""
    pts = merge_views(views, stride=2)
    if pts.shape[0] == 0:
        return math.inf, None
    d = np.linalg.norm(pts, axis=1)
    i = int(np.argmin(d))
    horiz = pts[np.abs(pts[:, 2]) < 0.3]  # the side walls around the vehicle's height
    away = None
    if horiz.shape[0]:
        j = int(np.argmin(np.hypot(horiz[:, 0], horiz[:, 1])))
        v = -horiz[j, :2]
        if np.linalg.norm(v) > 1e-6:
            away = np.array([*unit(v), 0.0])
    return float(d[i]), away


# --- the flight log --------------------------------------------------------------------------------

@dataclass
class QuadrotorFlightLog(FlightLog):
    """FlightLog (``mode`` = the mission state) plus the signals of the paper's Fig. 15-20."""

    thrust: list[float] = field(default_factory=list)  # normalised setpoint [0, 1] (NaN: none sent)
    att_sp: list[np.ndarray] = field(default_factory=list)  # roll, pitch, yaw setpoint (rad)
    att: list[np.ndarray] = field(default_factory=list)  # roll, pitch, yaw (rad)
    ref: list[np.ndarray] = field(default_factory=list)  # reference position (NaN: none)
    clearance_pos: list[np.ndarray] = field(default_factory=list)  # where the clearance is judged
    hover_thrust: list[float] = field(default_factory=list)  # the controller's hover-thrust estimate
    hover_status: Any = None  # tunnel_control.hover_thrust.HoverThrustStatus at the end
    phases: list[tuple[float, str, str]] = field(default_factory=list)  # (t, state, reason)
    fcu_log: list[tuple[float, str, str]] = field(default_factory=list)
    perception: dict[str, Any] = field(default_factory=dict)
    touchdown_speed: float = math.nan
    landed: bool = False
    world_points: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    world_axis: np.ndarray | None = None

    _EXTRA = ("thrust", "att_sp", "att", "ref", "clearance_pos", "hover_thrust")

    def arrays(self) -> dict[str, np.ndarray]:
        a = super().arrays()
        a["thrust"] = np.asarray(self.thrust, dtype=float)
        a["hover_thrust"] = np.asarray(self.hover_thrust, dtype=float)
        for name in ("att_sp", "att", "ref", "clearance_pos"):
            a[name] = np.asarray(getattr(self, name), dtype=float).reshape(-1, 3)
        return a

    def truncate(self, n: int) -> None:
        super().truncate(n)
        for name in self._EXTRA:
            del getattr(self, name)[n:]
        t_end = self.t[-1] if self.t else 0.0
        self.phases = [p for p in self.phases if p[0] <= t_end]

    def extra_summary(self, a: dict[str, np.ndarray], params: dict[str, Any]) -> dict[str, Any]:
        """Quadrotor-only summary fields (merged into summary.json by tunnel_sim.run)."""
        t = a["t"]
        modes = a["mode"]
        airborne = ~np.isin(modes, list(NEAR_FLOOR))
        true_d = a.get("true_distance", np.full(t.shape, np.nan))
        thrust = a["thrust"]
        sent = np.isfinite(thrust)
        durations: dict[str, float] = {}
        for i, (t0, state, _) in enumerate(self.phases):
            t1 = self.phases[i + 1][0] if i + 1 < len(self.phases) else (float(t[-1]) if t.size else t0)
            durations[state] = durations.get(state, 0.0) + max(t1 - t0, 0.0)
        speed = np.linalg.norm(a["vel"], axis=1) if t.size else np.zeros(0)
        auto = modes == MissionState.AUTONOMOUS.value
        err = np.linalg.norm(a["ref"] - a["pos"], axis=1)
        return {
            "thrust_max": float(np.max(thrust[sent])) if np.any(sent) else None,
            "thrust_cap": params.get("max_thrust"),
            "min_true_distance_airborne_m": float(np.nanmin(true_d[airborne])) if np.any(airborne) else None,
            "min_perceived_distance_airborne_m": float(np.nanmin(a["perceived"][airborne]))
            if np.any(np.isfinite(a["perceived"][airborne])) else None,
            "mission_phases": [{"t": round(p[0], 3), "state": p[1], "reason": p[2]} for p in self.phases],
            "phase_durations_s": durations,
            "final_state": self.phases[-1][1] if self.phases else None,
            "landed": self.landed,
            "touchdown_speed_m_s": self.touchdown_speed,
            "autonomous_mean_speed_m_s": float(np.mean(speed[auto])) if np.any(auto) else None,
            "tracking_error_rms_m": float(np.sqrt(np.nanmean(err[auto] ** 2))) if np.any(auto) else None,
            "perception": self.perception,
            "fcu_requests": [{"t": round(x[0], 3), "request": x[1], "answer": x[2]} for x in self.fcu_log],
            **self._hover_summary(a, params),
        }

    def _hover_summary(self, a: dict[str, np.ndarray], params: dict[str, Any]) -> dict[str, Any]:
        """The hover-thrust estimate against the simulated vehicle's truth (issue 7's acceptance)."""
        est, t = a["hover_thrust"], a["t"]
        truth = params.get("vehicle_hover_thrust")
        st = self.hover_status
        within = None
        if truth is not None and est.size:
            outside = np.flatnonzero(np.abs(est - float(truth)) > 0.03)
            within = float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1]) if outside[-1] + 1 < t.size \
                else None
        return {
            "vehicle_hover_thrust": truth,
            "hover_thrust_estimate": float(est[-1]) if est.size else None,
            "hover_thrust_std": st.std if st is not None else None,
            "hover_thrust_converged": st.converged if st is not None else None,
            "hover_thrust_converged_t_s": st.converged_t if st is not None else None,
            "hover_thrust_within_0_03_t_s": within,  # from then on the estimate stays within 0.03 of the truth
        }

    def write_plots(self, out: Path, a: dict[str, np.ndarray], params: dict[str, Any], title: str) -> None:
        """velocity_distance.png (Fig. 15/17/19), thrust_attitude.png (Fig. 16/18/20), phases.png."""
        from tunnel_sim import plots

        airborne = ~np.isin(a["mode"], list(NEAR_FLOOR))
        true_d = np.where(airborne, a["true_distance"], np.nan)  # on the floor the distance is the gear's
        plots.plot_velocity_distance(out / "velocity_distance.png", a["t"], a["vel"], true_d, a["perceived"],
                                     a["mode"], params.get("d_safe"), params.get("vehicle_radius", 0.25), title)
        plots.plot_thrust_attitude(out / "thrust_attitude.png", a["t"], a["thrust"], a["att_sp"], a["att"],
                                   a["mode"], params.get("max_thrust"), title)
        plots.plot_phase_path(out / "phases.png", self.world_points, a["pos"], a["ref"], a["mode"], title,
                              self.world_axis)


# --- the closed loop -------------------------------------------------------------------------------

def fly_quadrotor(world: World, params: dict[str, Any], duration: float, noise: float = 0.0,
                  surface: WallSurface | None = None, on_sample: Any = None) -> QuadrotorFlightLog:
    """Fly the mission in ``world`` for at most ``duration`` simulated seconds (module docstring)."""
    p = QUADROTOR_SIM_PARAMS.validate(params, allow_unknown=True)
    surface = surface or WallSurface(world)
    rng = np.random.default_rng(int(params.get("seed", 0)))
    rig = resolve_rig(p["rig"])
    cams = RigCameras(rig, surface, p["camera_scale"], p["camera_noise"])

    floor = surface.floor_below(world.start)
    if floor is None:
        raise InputError(f"world '{world.name}': no floor below the start {world.start.tolist()} to take off from")
    ground = floor + p["gear_height"]
    control = dict(p)
    if p["takeoff_to_start"]:
        control["takeoff_altitude"] = max(float(world.start[2] - ground), 0.3)
    core = ControlCore(control)
    stack = SimulatedStack({k: p[k] for k in PERCEPTION_CORE_PARAMS.names},
                           {"v": p["v_avg"], "delta": 1.0 / p["camera_rate"], "d1": p["d1"], "d2": p["d2"],
                            "r": p["r"], "beta0": p["beta0"]}, rig.cameras, p["perception_latency"])
    yaw0 = math.atan2(world.heading[1], world.heading[0])
    qparams = QuadrotorParams.from_params({"hover_thrust": p["vehicle_hover_thrust"], "drag": p["vehicle_drag"],
                                           "attitude_time_constant": p["attitude_time_constant"],
                                           "integration_step": p["integration_step"]}, ground_z=ground)
    model = QuadrotorModel(qparams, QuadrotorState.at_rest([world.start[0], world.start[1], ground], yaw0, True))
    fcu = EmulatedFcu(p["offboard_loss_timeout"])
    radius = float(params.get("vehicle_radius", 0.25))

    dt = 1.0 / p["rate"]
    frame_every = max(1, int(round(p["rate"] / p["camera_rate"])))
    log_every = max(1, int(round(p["rate"] / p["log_rate"])))
    stack.on_mission(MissionState.PREFLIGHT.value)  # the mission's first state, as the graph latches it
    log = QuadrotorFlightLog(world_points=world.points, world_axis=world.axis)
    perceived, g1_map, g2_map = math.nan, None, None
    switched_to_simple = False
    last_state: MissionState | None = None
    n_steps = int(math.floor(duration / dt + 1e-9))
    below: float | None = floor
    log.stop_reason = f"duration {duration:g} s reached"
    wall0 = time.perf_counter()
    reported: deque = deque()  # (t, position, attitude, velocity) as the FCU reports them, oldest first
    for k in range(n_steps + 1):
        t = k * dt
        s = model.state
        R_wb = quat_to_matrix(s.attitude_xyzw)
        # the vehicle as the flight controller reports it (/vehicle/pose)
        pos_seen = s.position + (rng.normal(0.0, p["pose_noise"], 3) if p["pose_noise"] > 0 else 0.0)
        stack.on_pose(t, pos_seen, s.attitude_xyzw)
        # sensing: a camera frame -> perception and navigation (delivered after the latency)
        if k % frame_every == 0:
            frames = cams.render(R_wb, s.position, rng, noise)
            core.on_cloud(t)
            stack.on_frame(t, frames, s.velocity, s.attitude_xyzw)
            perceived, away_b = nearest_wall([CloudView(img, m.R_base_optical, m.t_base_optical) for m, img in frames])
            core.set_away_direction(None if away_b is None else R_wb @ away_b)
        for delivery in stack.due(t):
            core.on_terminated(t, delivery.output.terminated)
            cmd = delivery.command
            if cmd is not None:
                g1_map, g2_map = cmd.goal_position, cmd.g2
                core.on_goal(t, g1_map, g2_map - g1_map, stamp=delivery.stamp)
                if p["trajectory"] == "velocity":
                    core.on_velocity_command(t, cmd.velocity, stamp=delivery.stamp)
        reported.append((t, np.array(pos_seen, dtype=float), s.attitude_xyzw.copy(), s.velocity.copy()))
        while len(reported) > 1 and reported[1][0] <= t - p["state_latency"] + 1e-9:
            reported.popleft()
        _, pos_r, att_r, vel_r = reported[0]
        core.on_pose(t, pos_r, att_r)
        core.on_twist(t, vel_r)
        core.on_vehicle_state(fcu.armed, fcu.offboard, True, model.landed)
        out = core.step(t)
        for action in out.mission.actions:
            fcu.handle(t, action, model.landed)
        if out.mission.state != last_state:
            log.phases.append((t, out.mission.state.value, out.mission.reason))
            stack.on_mission(out.mission.state.value)  # /control/mission_state: step 9's gating
            if out.mission.state == MissionState.HOLD and not switched_to_simple \
                    and p["continue_algorithm"] == "simple":
                stack.use_simple()  # "continue with the simple algorithm"
                switched_to_simple = True
            last_state = out.mission.state
        sp = out.setpoint
        if sp is not None:
            fcu.last_setpoint_t = t
        fcu.supervise(t, model.landed)
        # actuation: offboard setpoints, the FCU's own landing, or motors off
        if fcu.armed and fcu.offboard and sp is not None:
            model.step(sp.attitude_xyzw, sp.thrust_normalised, dt, sp.yaw_rate_ff)
        elif fcu.armed and fcu.auto_land:
            u = p["vehicle_hover_thrust"] * (1.0 - 0.05 - 0.3 * (s.velocity[2] + 0.5))  # descend at ~0.5 m/s
            model.step([0.0, 0.0, math.sin(s.yaw / 2), math.cos(s.yaw / 2)], u, dt)
        elif fcu.armed and sp is not None:  # armed, not yet in offboard: PX4 idles the motors
            model.step(sp.attitude_xyzw, 0.0, dt)
        else:
            model.step([0.0, 0.0, math.sin(s.yaw / 2), math.cos(s.yaw / 2)], 0.0, dt)
        ground_z = model.params.ground_z
        near_floor = ground_z is None or model.state.position[2] - ground_z < 0.5
        if near_floor or k % 10 == 0 or k % log_every == 0:  # the floor matters near it; else 10 Hz
            found = surface.floor_below(model.state.position + np.array([0.0, 0.0, 0.05]))
            if found is not None:
                below = found
                model.set_ground(below + p["gear_height"])
        if k % log_every == 0:
            _record(log, t, model, out, sp, perceived, g1_map, g2_map, below, radius, core.hover.estimate)
            if on_sample is not None:
                on_sample(t, model.state.position, model.state.velocity, out.mission.state.value)
        if out.mission.state == MissionState.LANDED and not fcu.armed and model.landed:
            log.stop_reason = f"mission complete: {out.mission.reason}, landed and disarmed"
            if k % log_every != 0:
                _record(log, t, model, out, sp, perceived, g1_map, g2_map, below, radius, core.hover.estimate)
            break
    log.wall_clock_s = time.perf_counter() - wall0
    st = stack.stats
    def percentiles(seconds: list[float]) -> dict[str, float] | None:
        ms = np.asarray(seconds) * 1e3
        return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))} if ms.size else None

    log.perception = {
        "algorithm": p["algorithm"], "rig": rig.name, "cameras": [m.model for m in rig.cameras],
        "frames": st.frames, "valid_fraction": st.valid / max(st.frames, 1),
        "adjusted_fraction": st.adjusted / max(st.frames, 1),
        "free_space_fraction": st.free_space / max(st.frames, 1),
        "latency_ms": percentiles(st.latency_s),  # steps 2-9
        "cycle_ms": percentiles(st.cycle_s),  # the whole cycle: map insert and query, sizing, junctions, steps 2-9
        "terminated_cycles": st.terminations, "switched_to_simple": switched_to_simple,
        "navigation": dict(stack.navigation.counts.__dict__),
        "termination": st.termination,
        "junction_events": [{"t": round(t, 2), "state": text} for t, text in st.route_events],
    }
    log.fcu_log = fcu.log
    log.hover_status = core.hover.status()
    log.landed = model.landed
    log.touchdown_speed = model.touchdown_speed
    return log


def _record(log: QuadrotorFlightLog, t: float, model: QuadrotorModel, out: Any, sp: Any, perceived: float,
            g1: np.ndarray | None, g2: np.ndarray | None, floor: float | None, radius: float,
            hover_thrust: float) -> None:
    s = model.state
    log.hover_thrust.append(hover_thrust)
    log.t.append(t)
    log.pos.append(s.position.copy())
    log.vel.append(s.velocity.copy())
    log.mode.append(out.mission.state.value)
    log.h.append(math.nan)
    log.perceived.append(perceived)
    log.g1.append(None if g1 is None else g1.copy())
    log.g2.append(None if g2 is None else g2.copy())
    log.thrust.append(sp.thrust_normalised if sp is not None else math.nan)
    log.att_sp.append(np.array(rpy_from_quat(sp.attitude_xyzw)) if sp is not None else np.full(3, np.nan))
    log.att.append(np.array(rpy_from_quat(s.attitude_xyzw)))
    log.ref.append(out.reference.position.copy() if out.reference is not None else np.full(3, np.nan))
    on_floor = out.mission.state in NEAR_FLOOR and floor is not None  # on / near the floor by intent
    log.clearance_pos.append(contact_height_position(s.position, floor, radius) if on_floor else s.position.copy())
