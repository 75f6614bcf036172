"""Real autopilots for `make test-sitl` (test/sitl/): PX4 v1.16 SITL (SIH quadrotor) and ArduCopter SITL, built by
`make sitl` (tools/sitl.sh) into TUNNELNAV_SITL_DIR, each run in its own network namespace that has
nothing but loopback (ArduPilot SITL binds 0.0.0.0: it must never listen on a real interface).

A namespace is held by one ``unshare -n`` process; the autopilot and the whole ``tunnelnav demo`` graph
join it with ``nsenter --net``, so that each keeps its own PID (the link-loss test kills the autopilot
alone). Without a build every test is skipped with the same one-line reason (``make test`` never
collects this folder: pyproject's ``--ignore=test/sitl``)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import statistics
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from tunnelnav_testing import Demo, autopilot_priority, bag_statuses

SITL_DIR = Path(os.environ.get("TUNNELNAV_SITL_DIR",
                               Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tunnelnav" / "sitl"))
PX4_BIN = SITL_DIR / "PX4-Autopilot" / "build" / "px4_sitl_nofft" / "bin" / "px4"
AP_SRC = SITL_DIR / "ardupilot"
AP_BIN = AP_SRC / "build" / "sitl" / "bin" / "arducopter"
BINARIES = {"px4": PX4_BIN, "ardupilot": AP_BIN}
URLS = {"px4": "udpin:127.0.0.1:14540", "ardupilot": "tcp:127.0.0.1:5760"}

#: Vision only (GPS off, the estimator on external vision), per autopilot: test_sitl_vision.py says where each
#: name is defined in the built sources.
VISION = {
    "px4": {"SIM_GPS_USED": 0, "SYS_HAS_GPS": 0, "EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3,
            "EKF2_MAG_TYPE": 5, "EKF2_EVP_NOISE": 0.05, "EKF2_EVV_NOISE": 0.05, "EKF2_EVA_NOISE": 0.05},
    "ardupilot": {"GPS1_TYPE": 0, "VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6, "EK3_SRC1_POSZ": 6,
                  "EK3_SRC1_YAW": 6},
}

#: The stack's parameters per autopilot (a vehicle's tuning, as MPC_* is PX4's). PX4 SIH's attitude follows
#: its setpoint 0.17 s late (measured in its log, vehicle_attitude_setpoint -> vehicle_attitude_groundtruth)
#: and the pose reaches control_node some 30 ms old: with the position loop's default gains that rings at
#: ~1 Hz (docs/autopilots.md); control_node's Smith predictor models it. ArduCopter flies without.
STACK = {"px4": ("control_node.state_prediction=0.2",), "ardupilot": ()}

#: The worlds flown on each autopilot: the paper's lab tunnels and one Table I scenario.
WORLDS = ("lab1", "lab2", "lab3", "a")

class LoopbackNamespace:
    """A network namespace with only ``lo`` (up), held by a sleeping ``unshare -n`` process."""

    def __init__(self) -> None:
        self.holder = subprocess.Popen(["unshare", "-n", "bash", "-c", "ip link set lo up && exec sleep 86400"],
                                       start_new_session=True)
        self.enter = ("nsenter", f"--net=/proc/{self.holder.pid}/ns/net", "--")
        deadline = time.monotonic() + 10
        own = os.readlink("/proc/self/ns/net")
        while True:  # until unshare has made the namespace (before that the holder's is ours) and lo is up
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/{self.holder.pid}/ns/net") != own:
                    break
            assert self.holder.poll() is None and time.monotonic() < deadline, "unshare -n made no namespace"
            time.sleep(0.02)
        while True:
            links = subprocess.run([*self.enter, "ip", "-o", "link"], capture_output=True, text=True).stdout
            if ": lo:" in links and "UP" in links:
                break
            assert self.holder.poll() is None and time.monotonic() < deadline, f"namespace not ready: {links}"
            time.sleep(0.05)
        names = [line.split(":")[1].strip() for line in links.splitlines()]
        assert names == ["lo"], f"the namespace has more than loopback: {names}"

    def close(self) -> None:
        if self.holder.poll() is None:
            self.holder.kill()
            self.holder.wait(5)


class Autopilot:
    """One SITL autopilot in its own namespace; ``params`` are set at boot (PX4: ``PX4_PARAM_<name>``
    environment variables, which its rcS applies before the modules start; ArduCopter: an extra
    ``--defaults`` file)."""

    def __init__(self, name: str, work: Path, params: dict[str, float] | None = None, ready: bool = True):
        self.name, self.work, self.ready = name, work, ready
        self.ns = LoopbackNamespace()
        self.run_dir = work / f"{name}run"
        self.log = work / f"{name}.log"
        self.run_dir.mkdir(parents=True)
        self._out = open(self.log, "w")  # noqa: SIM115 - closed in stop()
        self.url = URLS[name]
        if name == "px4":
            self._start_px4(params or {})
        else:
            self._start_ardupilot(params or {})

    def _popen(self, cmd: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        return subprocess.Popen([*self.ns.enter, *cmd], cwd=self.run_dir, stdin=subprocess.DEVNULL,
                                stdout=self._out, stderr=subprocess.STDOUT, env=env or dict(os.environ),
                                start_new_session=True, preexec_fn=autopilot_priority)

    def _start_px4(self, params: dict[str, float]) -> None:
        # as the recipe's run_px4_sih.sh: SIH airframe 10040, headless, fresh parameters, loopback sockets
        build = PX4_BIN.parent.parent
        # parameters as PX4_PARAM_<name> (rcS sets them before any module starts: no reboot needed)
        self.env = dict(os.environ, PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx", PX4_SYS_AUTOSTART="10040",
                        HEADLESS="1", PX4_RUNTIME_DIR=str(self.run_dir), PATH=f"{build / 'bin'}:{os.environ['PATH']}",
                        **{f"PX4_PARAM_{name}": str(value) for name, value in params.items()})
        self.proc = self._popen([str(PX4_BIN), "-d", "-w", str(self.run_dir), str(build / "etc")], self.env)
        self.wait_log("Startup script returned successfully", 60)
        if self.ready:  # PX4 says so once its estimator has converged and the preflight checks pass
            self.wait_log("Ready for takeoff", 90)

    def px4_shell(self, *args: str) -> str:
        """A PX4 shell command (``px4-<cmd>`` client over the daemon socket of this instance)."""
        exe = PX4_BIN.parent / f"px4-{args[0]}"
        out = subprocess.run([str(exe), *args[1:]], capture_output=True, text=True, env=self.env, timeout=20,
                             cwd=self.run_dir)
        assert out.returncode == 0, f"px4 {' '.join(args)}: {out.stdout}{out.stderr}"
        return out.stdout

    def _start_ardupilot(self, params: dict[str, float]) -> None:
        # as the recipe's run_arducopter.sh, plus a defaults file of our own
        defaults = str(AP_SRC / "Tools" / "autotest" / "default_params" / "copter.parm")
        if params:
            extra = self.run_dir / "tunnelnav.parm"
            extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
            defaults += f",{extra}"
        self.proc = self._popen([str(AP_BIN), "--model", "quad", "--speedup", "1", "--defaults", defaults, "-I0"])
        self.wait_log("5760", 60)

    def wait_log(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.log.read_text(errors="replace"):
            assert self.proc.poll() is None and time.monotonic() < deadline, \
                f"{self.name}: '{text}' not in its log:\n" + self.log.read_text(errors="replace")[-3000:]
            time.sleep(0.2)

    def kill(self) -> None:
        """The autopilot gone at once (SIGKILL): the link is lost, nothing more comes."""
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._out.close()
        self.ns.close()

    def demo(self, run_dir: Path, *params: str, world: str = "lab2", record: bool = True, vision: bool = False) -> Demo:
        """``tunnelnav demo --fcu URL`` (``--vision``: vision-only from the SITL's truth) in this autopilot's
        namespace."""
        return Demo(run_dir, *STACK[self.name], *params, world=world, record=record, fcu_url=self.url,
                    launcher=self.ns.enter, cli_args=("--vision",) if vision else ())


@dataclass
class FlightFigures:
    """What one SITL flight is measured by (docs/autopilots.md)."""

    autopilot: str
    world: str
    clearance_m: float
    d_safe_m: float
    axis_rms_m: float
    progress_m: float
    collided: bool
    phases: list[str]
    setpoint_hz: float
    hover_thrust: float

    def line(self) -> str:
        return (f"SITL {self.autopilot} {self.world}: clearance {self.clearance_m:.2f} m (d_safe {self.d_safe_m}), "
                f"axis RMS {self.axis_rms_m:.2f} m, progress {self.progress_m:.1f} m, setpoints {self.setpoint_hz:.0f} "
                f"Hz, hover thrust {self.hover_thrust:.3f}, phases {' '.join(self.phases)}")


def flight_figures(autopilot: str, world: str, demo: Demo) -> FlightFigures:
    summary = json.loads((demo.run_dir / "summary.json").read_text())
    bag = demo.run_dir / "bag"
    rates = [float(s["setpoint_stream_hz"]) for s in bag_statuses(bag, "/mavlink_bridge_node/status")
             if float(s.get("setpoint_stream_hz", 0)) > 0]
    control = [s for s in bag_statuses(bag, "/control_node/status") if s.get("state") == "AUTONOMOUS"]
    hover = float(control[-1]["hover_thrust"]) if control else float("nan")
    figures = FlightFigures(autopilot, world, summary["min_wall_distance_m"], summary["d_safe_m"],
                            summary.get("axis_offset_rms_m") or float("nan"), summary["progress_m"],
                            summary["collided"], demo.phases(), statistics.median(rates) if rates else 0.0, hover)
    # one JSON line per flight, for docs/autopilots.md (outside the checkout)
    with open(os.environ.get("TUNNELNAV_SITL_RESULTS", SITL_DIR / "results.jsonl"), "a") as f:
        f.write(json.dumps(figures.__dict__) + "\n")
    return figures


def estimate_error(bag: Path, truth_topic: str = "/sim/fcu_truth") -> tuple[float, float]:
    """(horizontal RMS, largest 3-D distance) in m between the autopilot's estimate (/vehicle/pose) and the
    SITL's ground truth over the recorded flight (the truth interpolated at each estimate's stamp)."""
    import numpy as np
    from rosbags.highlevel import AnyReader

    tracks: dict[str, list[tuple[float, float, float, float]]] = {"/vehicle/pose": [], truth_topic: []}
    with AnyReader([bag]) as reader:
        cons = [c for c in reader.connections if c.topic in tracks]
        for con, _, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            pose = msg.pose.pose if con.msgtype == "nav_msgs/msg/Odometry" else msg.pose
            p, s = pose.position, msg.header.stamp
            tracks[con.topic].append((s.sec + s.nanosec * 1e-9, p.x, p.y, p.z))
    est, truth = np.array(tracks["/vehicle/pose"]), np.array(tracks[truth_topic])
    assert len(est) > 10 and len(truth) > 10, {k: len(v) for k, v in tracks.items()}
    inside = (est[:, 0] >= truth[0, 0]) & (est[:, 0] <= truth[-1, 0])
    est = est[inside]
    at = np.stack([np.interp(est[:, 0], truth[:, 0], truth[:, i]) for i in (1, 2, 3)], axis=1)
    err = est[:, 1:] - at
    return float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)))), float(np.max(np.linalg.norm(err, axis=1)))
