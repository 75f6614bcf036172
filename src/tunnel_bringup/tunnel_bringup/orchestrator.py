"""The orchestrator: starts every node as its own process, passes all parameters (the camera
rig's static transforms included), waits until each is in the graph, follows the mission,
supervises the nodes and shuts everything down in order (landing first if airborne).

    ros2 run tunnel_bringup orchestrator --config config/sim.yaml [--run-dir DIR] [--param NODE.NAME=VALUE]

Its console says what it is waiting for: the nodes it starts, the lines of the nodes' progress
loggers (``[<node>.progress]`` in their logs: perception_node loading its compiled kernels,
sim_node loading the world or writing its plots; :mod:`tunnel_common.progress`), the mission's
phases, and after ``QUIET_NOTE_S`` without a line, what it is still waiting for (nodes that have
not joined the graph or not published a status yet, the preflight checks, the disarm, a node that
is slow to stop; then after 10, 20, ... s more while that wait lasts).

No launch files, no tf2: static camera transforms are node parameters. Exit status: 0 mission
flown and landed; 1 flown but with a failsafe landing; 2 bad configuration (a node refused its
parameters); 3 a node died (the run ended after its policy: stop, or a failsafe / land landing);
4 mission timeout; 5 the flight controller never answered (``fcu_timeout``), reported its
estimator without a position for ``estimator_timeout`` before arming, refused to arm, or its
link was lost in flight for ``link_lost_grace`` (its own failsafe is then in charge); 130
interrupted (after landing).
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tunnel_bringup.processes import Child, describe_exit, node_command
from tunnel_bringup.profile import NODE_TABLE, START_ORDER, Profile, load_profile, write_params_file
from tunnel_common.errors import InputError
from tunnel_common.progress import PROGRESS_LOGGER

AIRBORNE = ("TAKEOFF", "AUTONOMOUS", "TERMINATING", "HOLD", "LANDING", "FAILSAFE_HOLD", "FAILSAFE_LAND")
EXIT_OK, EXIT_DEGRADED, EXIT_CONFIG, EXIT_NODE_DIED, EXIT_TIMEOUT, EXIT_FCU, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 5, 130
#: Nodes that publish ``/<node>/status`` once built: until then they are still starting.
STATUS_NODES = ("perception_node", "navigation_node", "control_node", "mavlink_bridge_node", "sim_node")
#: A line of a node's progress logger in its log (rcutils' default output format).
PROGRESS_LINE = re.compile(rf"^\[(?P<level>[A-Z]+)\] \[[0-9.]+\] \[(?P<node>[\w.]+?)\.{PROGRESS_LOGGER}\]: "
                           r"(?P<text>.*)$")
#: Seconds without a line after which the orchestrator says what it is still waiting for; each
#: further note of the same wait comes after twice the silence of the one before.
QUIET_NOTE_S = 5.0


@dataclass
class MissionLog:
    """What the orchestrator saw of the flight, from the topics."""

    phases: list[tuple[float, str]] = field(default_factory=list)
    airborne: bool = False
    armed: bool | None = None
    link: str = "unknown"
    link_seen_up: bool = False
    link_lost_at: float | None = None  # monotonic time the link went from up to lost
    estimator: str = "unknown"  # /vehicle/state's estimator_ok: true, false, unknown
    estimator_bad_since: float | None = None  # monotonic time estimator_ok became false
    min_clearance: float = float("inf")
    statuses: dict[str, dict[str, str]] = field(default_factory=dict)
    failsafe_said: tuple[str, str] = ("", "")  # the last failsafe (state, reason) printed

    @property
    def state(self) -> str:
        return self.phases[-1][1] if self.phases else "unknown"

    def durations(self, end: float) -> dict[str, float]:
        out: dict[str, float] = {}
        for (t, s), nxt in zip(self.phases, [*self.phases[1:], (end, "")][: len(self.phases)], strict=True):
            out[s] = out.get(s, 0.0) + nxt[0] - t
        return out


class Monitor:
    """The orchestrator's own rclpy node: mission state, link, clearance, statuses; land requests."""

    def __init__(self, log: MissionLog, say: Callable[[str], None], t0: float):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from std_msgs.msg import Float64, String
        from std_srvs.srv import Trigger

        from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS

        rclpy.init(args=None, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.rclpy = rclpy
        self.node = rclpy.create_node("orchestrator")
        self.log, self.say, self.t0 = log, say, t0
        self.node.create_subscription(String, "/control/mission_state", self._on_mission, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/vehicle/state", self._on_vehicle, LATCHED_QOS)
        self.node.create_subscription(Float64, "/sim/clearance", self._on_clearance, COMMAND_QOS)
        for name in STATUS_NODES:
            self.node.create_subscription(DiagnosticStatus, f"/{name}/status",
                                          lambda m, n=name: self._on_status(n, m), COMMAND_QOS)
        self.clients = {name: self.node.create_client(Trigger, name) for name in ("/control/land", "/vehicle/land")}
        self._trigger = Trigger

    def _on_mission(self, msg: Any) -> None:
        if msg.data != self.log.state:
            t = time.monotonic() - self.t0
            self.log.phases.append((t, msg.data))
            self.log.airborne |= msg.data in AIRBORNE
            self.say(f"[{t:6.1f} s] mission {msg.data}")

    def _on_vehicle(self, msg: Any) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        self.log.armed = values.get("armed") == "true"
        link = values.get("link", "unknown")
        if link != self.log.link and self.log.link != "unknown":
            self.say(f"[{time.monotonic() - self.t0:6.1f} s] FCU link {link}")
        if link == "up":
            self.log.link_seen_up = True
            self.log.link_lost_at = None
        elif self.log.link_seen_up and self.log.link_lost_at is None:
            self.log.link_lost_at = time.monotonic()
        self.log.link = link
        estimator = values.get("estimator_ok", "unknown")
        if estimator != "false":
            self.log.estimator_bad_since = None
        elif self.log.estimator_bad_since is None:
            self.log.estimator_bad_since = time.monotonic()
        self.log.estimator = estimator

    def _on_clearance(self, msg: Any) -> None:
        self.log.min_clearance = min(self.log.min_clearance, msg.data)

    def _on_status(self, name: str, msg: Any) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        self.log.statuses[name] = values | {"_message": msg.message}
        if name == "control_node" and values.get("state", "").startswith("FAILSAFE"):
            why = (values["state"], values.get("reason", ""))
            if why != self.log.failsafe_said:  # each failsafe's cause once, under its phase line
                self.log.failsafe_said = why
                self.say(f"{'':10}{why[0]}: {why[1]}")

    def spin(self, seconds: float) -> None:
        self.rclpy.spin_once(self.node, timeout_sec=seconds)

    def node_names(self) -> set[str]:
        return set(self.node.get_node_names())

    def request_land(self) -> str:
        """Ask control_node to land (it flies the descent), else the FCU through the bridge."""
        for name, client in self.clients.items():
            if client.service_is_ready():
                client.call_async(self._trigger.Request())
                return name
        return ""

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


class Orchestrator:
    def __init__(self, profile: Profile, run_dir: Path, bag_dir: Path | None, say: Callable[[str], None] = print):
        self.profile = profile
        self.run_dir = run_dir
        self.bag_dir = bag_dir
        self._print = say
        self._said_at = time.monotonic()  # the last line said (for the notes after QUIET_NOTE_S)
        self._note_after = QUIET_NOTE_S  # silence before the next note
        self.children: dict[str, Child] = {}
        self.log = MissionLog()
        self.stop_reason = ""
        self.died: list[str] = []  # every node death, in order
        self.landing_expected_since: float | None = None  # a death whose policy lands the vehicle
        self._signal: int | None = None

    # --- the console ----------------------------------------------------------------------
    def say(self, text: str, note: bool = False) -> None:
        self._print(text)
        self._said_at = time.monotonic()
        self._note_after = 2 * self._note_after if note else QUIET_NOTE_S

    def _relay(self, t0: float) -> None:
        """Say the new lines of the nodes' progress loggers."""
        for child in self.children.values():
            for line in child.new_lines():
                m = PROGRESS_LINE.match(line)
                if m:
                    level = "" if m["level"] == "INFO" else f"{m['level'].lower()}: "
                    self.say(f"[{time.monotonic() - t0:6.1f} s] {m['node'].rsplit('.', 1)[-1]}: {level}{m['text']}")

    def _note_if_quiet(self, t0: float, waiting_for: Callable[[], str]) -> None:
        """Relay, then after QUIET_NOTE_S without a line say what the run is waiting for."""
        self._relay(t0)
        now = time.monotonic()
        if now - self._said_at >= self._note_after:
            self.say(f"[{now - t0:6.1f} s] waiting for {waiting_for()}", note=True)

    def _starting(self) -> list[str]:
        """Nodes in the run that have not published a status yet (still building themselves)."""
        return [n for n in self.children if n in STATUS_NODES and n not in self.log.statuses]

    def _preflight_wait(self) -> str:
        starting = self._starting()
        if starting:
            return f"{', '.join(starting)} to finish starting (no status yet)"
        waiting = self.log.statuses.get("control_node", {}).get("preflight_waiting", "none")
        if waiting != "none":
            return f"the preflight checks of control_node: {waiting}"
        return (f"the preflight checks of control_node (camera clouds, pose, FCU link: {self.log.link}, "
                f"estimator: {self.log.estimator})")

    # --- set-up ---------------------------------------------------------------------------
    def prepare(self) -> Path:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        nodes = self.profile.settings["nodes"]
        if "sim_node" in nodes:
            self.profile.node_params("sim_node").setdefault("output_dir", str(self.run_dir))
        if "bag_recorder" in nodes:
            if self.bag_dir is None:
                raise InputError("recording needs a bag folder")
            rec = self.profile.node_params("bag_recorder")
            rec.setdefault("output", str(self.bag_dir))
            rec.setdefault("params_file", str(self.run_dir / "params.yaml"))
        params_file = self.run_dir / "params.yaml"
        write_params_file(self.profile, params_file)
        for name in [n for n in START_ORDER if n in nodes]:
            pkg, exe = NODE_TABLE[name]
            cmd = [*node_command(pkg, exe), "--ros-args", "--params-file", str(params_file)]
            nice = self.profile.settings["recorder_nice"] if name == "bag_recorder" else 0
            self.children[name] = Child(name, cmd, self.run_dir / "logs" / f"{name}.log", nice=nice)
        return params_file

    # --- run ------------------------------------------------------------------------------
    def run(self) -> int:
        self.prepare()
        t0 = time.monotonic()
        self.say(f"[{0.0:6.1f} s] starting {len(self.children)} nodes: {', '.join(self.children)} "
                 f"(their logs: {self.run_dir / 'logs'})")
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        monitor = Monitor(self.log, self.say, t0)
        try:
            for child in self.children.values():
                child.start()
            code = self._wait_ready(monitor, t0)
            if code is None:
                self.say(f"[{time.monotonic() - t0:6.1f} s] all {len(self.children)} nodes up: "
                         f"{', '.join(self.children)}")
                code = self._supervise(monitor, t0, time.monotonic())
        finally:
            self._shutdown(monitor, t0)
            monitor.close()
            for s, h in old.items():
                signal.signal(s, h)
        self._summarise(t0)
        return code

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self._signal is not None:  # a second Ctrl-C: stop now, without waiting for the landing
            self.say("second signal: stopping the nodes now")
            for child in self.children.values():
                child.kill()
            raise SystemExit(EXIT_INTERRUPTED)
        self._signal = signum

    def _wait_ready(self, monitor: Monitor, t0: float) -> int | None:
        deadline = t0 + self.profile.settings["ready_timeout"]
        while time.monotonic() < deadline:
            for child in self.children.values():
                code = child.poll()
                if code is not None:
                    self.stop_reason = f"{child.name} did not start ({describe_exit(code)}): {child.last_line()}"
                    self.say(self.stop_reason)
                    return EXIT_CONFIG if code == 2 else EXIT_NODE_DIED
            if self._signal is not None:
                self.stop_reason = "interrupted during start-up"
                return EXIT_INTERRUPTED
            if set(self.children) <= monitor.node_names():
                return None
            monitor.spin(0.1)
            self._note_if_quiet(t0, lambda: ", ".join(sorted(set(self.children) - monitor.node_names()))
                                + " to join the ROS graph")
        missing = sorted(set(self.children) - monitor.node_names())
        self.stop_reason = f"nodes not in the graph after {self.profile.settings['ready_timeout']:g} s: {missing}"
        self.say(self.stop_reason)
        return EXIT_NODE_DIED

    def _supervise(self, monitor: Monitor, t0: float, up_at: float) -> int:
        s = self.profile.settings
        landed_at = None
        next_sample = 0.0
        while True:
            monitor.spin(0.05)
            now = time.monotonic()
            if now >= next_sample:
                for child in self.children.values():
                    child.sample_memory()
                next_sample = now + 1.0
            if self.log.state in ("unknown", "PREFLIGHT"):
                self._note_if_quiet(t0, self._preflight_wait)
            elif landed_at is not None:
                self._note_if_quiet(t0, lambda: f"the disarm (at most landed_grace = {s['landed_grace']:g} s)")
            else:
                self._relay(t0)
            if self._signal is not None:
                self.stop_reason = f"{signal.Signals(self._signal).name} received"
                self.say(f"[{now - t0:6.1f} s] {self.stop_reason}: landing first" if self._airborne() else
                         f"[{now - t0:6.1f} s] {self.stop_reason}")
                return EXIT_INTERRUPTED
            for child in self.children.values():
                code = child.poll()
                if code is not None and child.exit_code is not None:
                    result = self._on_death(child, monitor, now - t0)
                    if result is not None:
                        return result
            fcu = self._check_fcu(now, up_at)
            if fcu is not None:
                self.say(f"[{now - t0:6.1f} s] {self.stop_reason}")
                return fcu
            state = self.log.state
            if state == "LANDED" and self.log.airborne:
                landed_at = landed_at or now
                if self.log.armed is False or now - landed_at > s["landed_grace"]:
                    landed = "landed" + (", disarmed" if self.log.armed is False else "")
                    if self.died:
                        self.stop_reason = f"{landed} after {self.died[0]}"
                        return EXIT_NODE_DIED
                    self.stop_reason = f"mission complete: {landed}"
                    return EXIT_DEGRADED if any(p == "FAILSAFE_LAND" for _, p in self.log.phases) else EXIT_OK
            expected = self.landing_expected_since
            if expected is not None and state != "LANDED" and now - expected > s["land_timeout"] + s["landed_grace"]:
                self.stop_reason = f"no landing reported {s['land_timeout']:g} s after {self.died[-1]}"
                return EXIT_NODE_DIED
            if now - t0 > s["mission_timeout"]:
                self.stop_reason = f"mission timeout ({s['mission_timeout']:g} s)"
                self.say(f"[{now - t0:6.1f} s] {self.stop_reason}")
                return EXIT_TIMEOUT

    def _check_fcu(self, now: float, up_at: float) -> int | None:
        """The flight controller never answered, refused to arm, or was lost in flight (EXIT_FCU)."""
        s, log = self.profile.settings, self.log
        url = self.profile.nodes.get("mavlink_bridge_node", {}).get("fcu_url", "?")
        if not log.link_seen_up and now - up_at > s["fcu_timeout"]:
            self.stop_reason = (f"no answer from the flight controller at {url} in {s['fcu_timeout']:g} s "
                                "(is it running? check fcu_url: port, baud rate, udpin/udpout)")
            return EXIT_FCU
        bad = log.estimator_bad_since
        waiting = log.statuses.get("control_node", {}).get("preflight_waiting", "")
        if log.state == "PREFLIGHT" and "estimator" in waiting and bad is not None \
                and now - bad > s["estimator_timeout"]:
            self.stop_reason = (f"the flight controller's estimator has had no position for "
                                f"{s['estimator_timeout']:g} s (estimator_ok false): control_node does not arm "
                                "without one (is its vision or GPS input running?)")
            return EXIT_FCU
        if log.state == "LANDED" and not log.airborne and "ARMING" in (p for _, p in log.phases):
            control = log.statuses.get("control_node", {})
            answer = control.get("answer_arm") or control.get("answer_offboard") or "no answer"
            self.stop_reason = f"the flight controller did not arm: {control.get('reason', '?')}; it said: {answer}"
            return EXIT_FCU
        if log.link_lost_at is not None and self._airborne() and now - log.link_lost_at > s["link_lost_grace"]:
            self.stop_reason = (f"FCU link lost in flight for {s['link_lost_grace']:g} s: the autopilot's own "
                                "offboard-loss failsafe is flying the vehicle")
            return EXIT_FCU
        return None

    def _on_death(self, child: Child, monitor: Monitor, t: float) -> int | None:
        """A node died: report it at once and apply its policy (restart | failsafe | land | stop)."""
        policy = self.profile.settings[f"policy.{child.name}"]
        what = f"{child.name} died ({describe_exit(child.exit_code)})"
        self.died.append(what)
        if policy == "restart" and child.starts <= self.profile.settings["max_restarts"]:
            self.say(f"[{t:6.1f} s] {what}: restarting it")
            child.start()
            return None
        if policy == "failsafe" and self._airborne():
            self.say(f"[{t:6.1f} s] {what}: the flight stack's failsafe takes over (hold, then land)")
            child.exit_code = None  # reported once
            child.proc = None
            self.landing_expected_since = time.monotonic()
            return None
        if policy == "land" or (policy == "restart" and self._airborne()):
            via = monitor.request_land() if self._airborne() else ""
            self.say(f"[{t:6.1f} s] {what}: " + (f"landing via {via}" if via else "not airborne, stopping"))
            child.exit_code = None  # reported once
            child.proc = None
            if via:
                self.landing_expected_since = time.monotonic()
                return None
        self.stop_reason = what
        self.say(f"[{t:6.1f} s] {what}: stopping the run")
        return EXIT_NODE_DIED

    def _airborne(self) -> bool:
        return self.log.state in AIRBORNE

    # --- shutdown -------------------------------------------------------------------------
    def _shutdown(self, monitor: Monitor, t0: float) -> None:
        if self._airborne() and self.log.link_lost_at is not None:
            self.say(f"[{time.monotonic() - t0:6.1f} s] airborne without a link: the FCU's failsafe lands it")
        elif self._airborne():
            via = monitor.request_land()
            self.say(f"[{time.monotonic() - t0:6.1f} s] airborne: landing via {via or 'the FCU failsafe'}")
            deadline = time.monotonic() + self.profile.settings["land_timeout"]
            while self._airborne() and time.monotonic() < deadline:
                monitor.spin(0.1)
                self._note_if_quiet(t0, lambda: "the landing")
        running = [c for c in reversed(list(self.children.values())) if c.alive]
        if running:
            self.say(f"[{time.monotonic() - t0:6.1f} s] stopping the nodes: {', '.join(c.name for c in running)}")
        for child in running:
            child.stop(while_waiting=lambda _waited, c=child: self._note_if_quiet(t0, lambda: f"{c.name} to stop"))
        self._relay(t0)
        self.say(f"[{time.monotonic() - t0:6.1f} s] all nodes stopped")

    def _summarise(self, t0: float) -> None:
        end = time.monotonic() - t0
        summary_path = self.run_dir / "summary.json"
        sim = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        durations = self.log.durations(end)
        flight = sum(v for k, v in durations.items() if k in AIRBORNE)
        run = {
            "stop_reason": self.stop_reason,
            "phases": [{"t_s": round(t, 2), "state": s} for t, s in self.log.phases],
            "time_in_state_s": {k: round(v, 2) for k, v in durations.items()},
            "flight_time_s": round(flight, 2),
            "node_statuses": self.log.statuses,
            "nodes": {n: {"starts": c.starts, "exit": describe_exit(c.exit_code),
                          "peak_rss_mb": round(c.peak_rss_mb, 1)} for n, c in self.children.items()},
        }
        (self.run_dir / "orchestrator.json").write_text(json.dumps(run, indent=2) + "\n")
        self.say(f"run finished: {self.stop_reason}")
        if sim:
            collided = sim.get("collided")
            self.say(f"  collision-free: {'no' if collided else 'yes'}; min true wall distance "
                     f"{sim.get('min_wall_distance_m', float('nan')):.2f} m; progress {sim.get('progress_m', 0):.1f} m")
        if self.log.min_clearance < float("inf") and not sim:
            self.say(f"  min true wall distance {self.log.min_clearance:.2f} m")
        self.say(f"  flight time {flight:.1f} s (autonomous {durations.get('AUTONOMOUS', 0.0):.1f} s)")
        lat = _latencies(self.log.statuses)
        if lat:
            self.say("  latencies: " + ", ".join(lat))
        self.say(f"  outputs: {self.run_dir}" + (f"; bag: {self.bag_dir}" if self.bag_dir else ""))


def _latencies(statuses: dict[str, dict[str, str]]) -> list[str]:
    out = []
    for node, keys in (("perception_node", ("latency_p50_ms", "latency_p99_ms")),
                       ("control_node", ("loop_period_p50_ms", "loop_period_p99_ms"))):
        values = statuses.get(node, {})
        found = [f"{k[:-3]} {float(values[k]):.1f} ms" for k in keys if k in values and values[k] != "nan"]
        if found:
            out.append(f"{node.split('_')[0]} " + " / ".join(found))
    return out


def build_parser() -> argparse.ArgumentParser:
    from tunnel_bringup.cli import OneLineParser

    p = OneLineParser(prog="orchestrator", description="start, supervise and stop the TunnelNav nodes")
    p.add_argument("--config", required=True, type=Path, help="profile: config/sim.yaml, config/vehicle.yaml, ...")
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<profile>-<time>)")
    p.add_argument("--bag-dir", type=Path, help="recording folder (default bags/<run>)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NODE.NAME=VALUE",
                   help="override a node parameter (repeatable)")
    return p


def default_dirs(root: Path, profile_path: Path, run_dir: Path | None, bag_dir: Path | None,
                 record: bool) -> tuple[Path, Path | None]:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = run_dir or root / "runs" / f"{profile_path.stem}-{stamp}"
    if record:
        bag_dir = bag_dir or root / "bags" / run_dir.name
    return run_dir, bag_dir if record else None


def run_orchestrator(config: Path, overrides: list[str], run_dir: Path | None = None, bag_dir: Path | None = None,
                     root: Path | None = None, say: Callable[[str], None] = print) -> int:
    root = root or Path.cwd()
    profile = load_profile(config, overrides, config_dir=root / "config")
    run_dir, bag_dir = default_dirs(root, config, run_dir, bag_dir, profile.settings["record"])
    return Orchestrator(profile, run_dir, bag_dir, say).run()


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        code = run_orchestrator(args.config, args.param, args.run_dir, args.bag_dir,
                                root=Path(__import__("os").environ.get("TUNNELNAV_ROOT", ".")))
    except InputError as exc:
        print(f"orchestrator: {exc}", file=sys.stderr)
        code = EXIT_CONFIG
    sys.exit(code)


if __name__ == "__main__":
    main()
