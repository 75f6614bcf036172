"""Benchmarks of tunnel_control (``tunnelnav bench``): controller step cost, the 100 Hz loop's
period jitter in a real control_node, tracking error on a reference lap, the closed-loop
simulation's speed. Printed, never asserted."""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from tunnel_bench.results import BenchResult, percentiles_ms, time_calls
from tunnel_control.control_core import ControlCore
from tunnel_control.mission import MissionState
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState
from tunnel_control.reference import ReferenceGenerator
from tunnel_control.smc import Reference, SlidingModeController


def bench_step_cost() -> list[BenchResult]:
    """SMC (15)-(24) alone, a min-jerk replan, and a whole ControlCore cycle in autonomous flight."""
    ctl = SlidingModeController()
    ref = Reference(np.array([1.0, 0.2, 1.0]), np.array([0.4, 0.0, 0.0]), np.zeros(3), 0.1)
    pos, vel, att = np.array([0.9, 0.25, 0.95]), np.array([0.35, 0.02, 0.0]), np.array([0.0, 0.0, 0.05, 1.0])
    smc = time_calls(lambda: ctl.track(ref, pos, vel, att), 3000)
    gen = ReferenceGenerator()
    gen.reset(0.0, [0, 0, 1], 0.0)
    k = [0]

    def replan() -> None:
        k[0] += 1
        gen.to_goal(0.1 * k[0], [0.04 * k[0] + 1.25, 0.1 * math.sin(k[0]), 1.0], [1.0, 0.05, 0.0])

    plan = time_calls(replan, 2000)
    core, _ = _core_in_flight()
    t = [core._last_t or 0.0]

    def cycle() -> None:  # as control_node: pose + velocity each cycle, a goal (and a replan) every 10th
        t[0] += 0.01
        x = 0.4 * t[0]
        core.on_pose(t[0], [x, 0.0, 1.0], [0, 0, 0, 1])
        core.on_twist(t[0], [0.4, 0.0, 0.0])
        core.on_cloud(t[0])
        if round(t[0] * 100) % 10 == 0:
            core.on_goal(t[0], [x + 1.25, 0.0, 1.0], [1.0, 0.0, 0.0], stamp=t[0])
        core.step(t[0])

    cyc = time_calls(cycle, 3000)
    rows = []
    for name, s in (("SMC (15)-(24) per call", smc), ("min-jerk replan (26)-(27)", plan),
                    ("ControlCore cycle (autonomous, replan every 10th)", cyc)):
        p50, p99 = percentiles_ms(s)
        rows.append(BenchResult("control", f"{name} p50", p50 * 1e3, "us", "", f"p99 {p99 * 1e3:.0f} us"))
    p50, _ = percentiles_ms(cyc)
    rows.append(BenchResult("control", "ControlCore cycle share of the 10 ms period", p50 / 10.0 * 100, "%",
                            "<= 10 %", f"100 Hz loop; mission state during the bench: {core.state.value}"))
    return rows


def _core_in_flight() -> tuple[ControlCore, float]:
    """A ControlCore driven through preflight, arming and takeoff into AUTONOMOUS by an ideal
    vehicle (its pose is the reference)."""
    core = ControlCore({"preflight_settle": 0.0, "offboard_lead": 0.0})
    armed = offboard = False
    pos = np.zeros(3)
    t = 0.0
    for _ in range(5000):
        t += 0.01
        core.on_pose(t, pos, [0, 0, 0, 1])
        core.on_twist(t, [0.0, 0.0, 0.0])
        core.on_cloud(t)
        core.on_vehicle_state(armed, offboard, True, bool(pos[2] < 0.01))
        core.on_goal(t, pos + np.array([1.25, 0.0, 0.0]), [1.0, 0.0, 0.0], stamp=t)
        out = core.step(t)
        armed = armed or "arm" in out.mission.actions
        offboard = offboard or "offboard" in out.mission.actions
        if out.reference is not None:
            pos = out.reference.position.copy()
        if core.state == MissionState.AUTONOMOUS:
            break
    return core, t


LAP_RADIUS = 3.0


def lap(s: float) -> np.ndarray:
    """The reference lap at arc length s: a circle of LAP_RADIUS with a 0.3 m vertical wave."""
    r = LAP_RADIUS
    return np.array([r * math.sin(s / r), r * (1 - math.cos(s / r)), 1.0 + 0.3 * math.sin(2 * s / r)])


def bench_tracking_lap() -> list[BenchResult]:
    """A lap of a 3 m-radius circle (with a 0.3 m vertical wave) flown as the mission flies the
    tunnel: a goal 1.25 m ahead on the lap every 0.1 s, min-jerk / trapezoid replans, SMC at 100 Hz,
    the quadrotor model. RMS of |reference - vehicle|."""
    rows = []
    for mode in ("minjerk", "trapezoid"):
        gen = ReferenceGenerator({"trajectory": mode, "v_avg": 0.4})
        ctl = SlidingModeController()
        radius = LAP_RADIUS
        model = QuadrotorModel(QuadrotorParams(), QuadrotorState.at_rest(lap(0.0), 0.0))
        gen.reset(0.0, lap(0.0), 0.0)
        errs, thrust = [], []
        length = 2 * math.pi * radius
        theta_prev, turns, t = 0.0, 0.0, 0.0
        s_along = 0.0
        while s_along < length and t < 150.0:
            st = model.state
            if round(t * 100) % 10 == 0:  # an axis estimate every 0.1 s
                theta = math.atan2(st.position[0], radius - st.position[1])
                if theta - theta_prev < -math.pi:
                    turns += 2 * math.pi
                theta_prev = theta
                s_along = radius * (theta + turns)
                g1, g2 = lap(s_along + 1.25), lap(s_along + 1.75)
                gen.to_goal(t, g1, g2 - g1, st.position, st.velocity)
            ref = gen.sample(t)
            out = ctl.track(ref, st.position, st.velocity, st.attitude_xyzw)
            model.step(out.attitude_xyzw, out.thrust_normalised, 0.01, out.yaw_rate_ff)
            errs.append(float(np.linalg.norm(ref.position - model.state.position)))
            thrust.append(out.thrust_normalised)
            t += 0.01
        e = np.asarray(errs)
        rows.append(BenchResult("control", f"tracking error RMS, lap ({mode})", float(np.sqrt(np.mean(e**2))) * 100,
                                "cm", "<= 5 cm", f"max {e.max() * 100:.1f} cm, thrust max {max(thrust):.3f}, "
                                f"{t:.0f} s lap at v_avg 0.4 m/s"))
    return rows


def bench_loop_jitter(seconds: float = 4.0) -> list[BenchResult]:
    """control_node's timer period in a real rclpy node (in-process, fed a pose at 100 Hz)."""
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from rclpy.executors import SingleThreadedExecutor

        from tunnel_common.node_support import COMMAND_QOS, seconds_to_stamp
        from tunnel_control.control_node import ControlNode
    except ImportError as exc:
        return [BenchResult("control", "100 Hz loop period", math.nan, "ms", "", f"rclpy unavailable: {exc}")]
    rclpy.init()
    try:
        node = ControlNode()
        feeder = rclpy.create_node("bench_pose_feeder")
        pose_pub = feeder.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
        vel_pub = feeder.create_publisher(TwistStamped, "/vehicle/velocity", COMMAND_QOS)

        def feed() -> None:
            msg = PoseStamped()
            msg.header.stamp = seconds_to_stamp(feeder.get_clock().now().nanoseconds * 1e-9)
            msg.header.frame_id = "map"
            msg.pose.orientation.w = 1.0
            pose_pub.publish(msg)
            tw = TwistStamped()
            tw.header = msg.header
            vel_pub.publish(tw)

        feeder.create_timer(0.01, feed)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        ex.add_node(feeder)
        stop = threading.Event()
        thread = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
                                  daemon=True)
        thread.start()
        time.sleep(seconds)
        stop.set()
        thread.join(timeout=2.0)
        p50, p99 = node.period.percentile(50), node.period.percentile(99)
        cost = node.step_cost.percentile(99)
        n = node.counts["setpoints"]
        ex.shutdown()
        node.destroy_node()
        feeder.destroy_node()
    finally:
        rclpy.try_shutdown()
    return [
        BenchResult("control", "100 Hz loop period p50 (control_node)", p50, "ms", "10 ms", "rclpy timer, in-process"),
        BenchResult("control", "100 Hz loop period p99 (control_node)", p99, "ms", "<= 15 ms",
                    f"{n} setpoints published in {seconds:g} s (idle on the floor: pose fed)"),
        BenchResult("control", "control_node tick cost p99", cost, "ms", "<= 2 ms", "core step + publish"),
    ]


def bench_closed_loop() -> list[BenchResult]:
    """``tunnelnav sim --model quadrotor --world lab2``: simulated / wall-clock time."""
    try:
        from tunnel_sim.quadrotor_sim import fly_quadrotor
        from tunnel_sim.run import sim_param_set
        from tunnel_sim.worlds import load_world
    except ImportError as exc:
        return [BenchResult("control", "closed-loop lab2", math.nan, "x", "", f"tunnel_sim unavailable: {exc}")]
    world = load_world("lab2")
    pset = sim_param_set("quadrotor")
    params = pset.with_defaults(**{k: v for k, v in world.params.items() if k in pset.names}).validate()
    flight = fly_quadrotor(world, params, 60.0)
    sim_t = flight.t[-1] if flight.t else 0.0
    return [BenchResult("control", "closed-loop quadrotor sim, lab2 (1 D435, robust)", sim_t / flight.wall_clock_s,
                        "x", ">= 3x", f"{sim_t:.0f} s mission simulated in {flight.wall_clock_s:.1f} s")]


BENCHES = {"control_step": bench_step_cost, "control_tracking": bench_tracking_lap,
           "control_loop": bench_loop_jitter, "control_closed_loop": bench_closed_loop}
