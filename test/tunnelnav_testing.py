"""pytest plugin loaded for every test (pyproject: ``-p tunnelnav_testing``).

DDS traffic stays on loopback, and every pytest worker gets its own ROS_DOMAIN_ID so that
parallel workers (and two test runs on one machine) never see each other's topics.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def _domain_id() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    base = int(os.environ.get("TUNNELNAV_TEST_DOMAIN_BASE", str((os.getppid() % 45) * 2)))
    return 1 + (base + index) % 100


def pytest_configure(config: pytest.Config) -> None:
    if "TUNNELNAV_TEST_DOMAIN_BASE" not in os.environ:
        os.environ["TUNNELNAV_TEST_DOMAIN_BASE"] = str((os.getpid() % 45) * 2)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(_domain_id())
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("TUNNELNAV_ROOT", str(REPO))


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def mine_map() -> Path:
    """The real mine map of ../shared/data (tests that need it say so when it is absent)."""
    path = SHARED / "data" / "mine_jinchuan_2025-04-21-11-04-46.pcd"
    if not path.is_file():
        pytest.skip(f"real mine map not found at {path} (it lives in ../shared/data beside the repo)")
    return path


def run_cli(*args: str, timeout: float = 600, check: bool = False) -> subprocess.CompletedProcess:
    """Run ``python -m tunnel_bringup.cli ARGS`` (the ./tunnelnav entry) and capture its output."""
    proc = subprocess.run([sys.executable, "-m", "tunnel_bringup.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))
    if check and proc.returncode != 0:
        raise AssertionError(f"tunnelnav {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-3000:]}")
    return proc


def node_executable(package: str, executable: str) -> str:
    """``install/<pkg>/lib/<pkg>/<exe>``, found through the ament index as ``ros2 run`` does."""
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix(package)) / "lib" / package / executable)


def _param_arg(name: str, value) -> str:
    if isinstance(value, bool):
        value = "true" if value else "false"
    elif isinstance(value, list | tuple):
        value = "[" + ", ".join(repr(v) if isinstance(v, str) else str(v) for v in value) + "]"
    return f"{name}:={value}"


def start_node(package: str, executable: str, params: dict | None = None, log: Path | None = None,
               extra_args: list[str] | None = None) -> subprocess.Popen:
    """Start a node as its own process, as the orchestrator does (``-p name:=value`` parameters)."""
    cmd = [node_executable(package, executable), *(extra_args or []), "--ros-args"]
    for k, v in (params or {}).items():
        cmd += ["-p", _param_arg(k, v)]
    out = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115 - the process owns it
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if log else subprocess.DEVNULL,
                            env=dict(os.environ), start_new_session=True)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT, then SIGKILL after ``timeout``; returns the exit status."""
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


class RosProbe:
    """An rclpy node in the test process, in its own context, to publish and listen.

    with RosProbe("probe") as probe:
        probe.node.create_publisher(...)
        probe.spin_until(lambda: got, timeout=10)
    """

    def __init__(self, name: str = "test_probe"):
        self.name = name

    def __enter__(self) -> RosProbe:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def spin_for(self, seconds: float) -> None:
        import time

        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout: float = 10.0) -> bool:
        import time

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    def __exit__(self, *exc: object) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


# --- whole-graph flights (tunnelnav demo in a subprocess) ------------------------------------

#: Freshness limits for flights on a shared CI machine: a process of the graph may be descheduled
#: there for more than a second (measured on the 2-core runners: the simulated autopilot's own clock
#: showed up to 1.65 s between two poses it sent in a plain `make test`, 3.4 s with one core kept
#: busy; never on the vehicle, where the autopilot has its own processor), which the flight tests
#: must not read as a lost pose, link or setpoint stream. The vehicle's defaults (0.3 s, 1 s,
#: 0.25 s) stay in config/; the failsafe tests set their own causes (a killed node, a frozen FCU)
#: and assert the cause, not the time.
SHARED_LINK_TIMEOUT = 4.0
SHARED_OFFBOARD_LOSS = 4.0
SHARED_MACHINE = ("control_node.pose_timeout=3.0", "mavlink_bridge_node.setpoint_timeout=0.6",
                  f"mavlink_bridge_node.link_timeout={SHARED_LINK_TIMEOUT}",
                  f"sim_node.fcu.offboard_loss_timeout={SHARED_OFFBOARD_LOSS}")
#: The same for an autopilot run on its own (``sim_fcu --param``): its offboard-loss time (PX4's
#: COM_OF_LOSS_T, 1 s by default) outlasts a descheduled second of the stack.
SHARED_AUTOPILOT = (f"offboard_loss_timeout={SHARED_OFFBOARD_LOSS}",)

#: Scheduling priority of a whole-graph flight and of the autopilot it flies (a nice value, inherited
#: by every node): on the vehicle the flight stack does not share its computer with batch work; here
#: it shares a 2-core machine with the other test worker (and whatever else runs), which must not
#: starve a real-time closed loop into a failsafe. Raising the priority needs root (CI runs as
#: root); without it the flights run at the normal priority.
FLIGHT_NICE = -10


def flight_priority() -> None:
    """``preexec_fn`` of a flight's processes: FLIGHT_NICE when permitted."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, FLIGHT_NICE)


#: Real-time priority (SCHED_RR) of an autopilot simulated in its own process. A flight controller
#: is its own hardware: the companion computer's load never deschedules it, and the world it
#: simulates does not pause. On this shared 2-core machine a normal-priority ``sim_fcu`` went
#: unscheduled for up to 3.4 s by its own clock with one core busy (its pose stream stopped, and
#: the stack rightly failed safe on a stale pose). It sleeps between physics steps (~15-25 % of
#: one core), so the priority costs the stack little; the stack's nodes keep FLIGHT_NICE.
AUTOPILOT_RT_PRIORITY = 10


def autopilot_priority() -> None:
    """``preexec_fn`` of a simulated autopilot's process: SCHED_RR when permitted, else FLIGHT_NICE."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(AUTOPILOT_RT_PRIORITY))
    except (OSError, AttributeError):
        flight_priority()


class Demo:
    """`tunnelnav demo` in a subprocess; its output lines are collected with their arrival times.

    Without ``fcu_url`` the built-in simulated PX4 (in sim_node) is flown on free UDP ports;
    with it, ``demo --fcu URL`` flies an autopilot running elsewhere (e.g. a ``sim_fcu`` process).
    ``SHARED_MACHINE`` comes first, so ``params`` may override it. ``launcher`` prefixes the command
    (e.g. ``nsenter --net=...``: the run in the network namespace of a SITL autopilot); ``cli_args`` go to
    ``tunnelnav demo`` (e.g. ``--vision``)."""

    def __init__(self, run_dir: Path, *params: str, world: str = "lab2", record: bool = True,
                 fcu_url: str | None = None, launcher: tuple[str, ...] = (), cli_args: tuple[str, ...] = ()):
        self.run_dir = run_dir
        args = [*launcher, sys.executable, "-m", "tunnel_bringup.cli", "demo", "--world", world, "--out", str(run_dir),
                *cli_args]
        if fcu_url:
            args += ["--fcu", fcu_url]
            ports = []
        else:
            from tunnel_bringup.processes import free_udp_port

            fcu, bridge = free_udp_port(), free_udp_port()  # not 14580/14540: another run may hold them
            ports = [f"sim_node.fcu.port={fcu}", f"sim_node.fcu.remote_port={bridge}",
                     f"mavlink_bridge_node.fcu_url=udpin:127.0.0.1:{bridge}"]
        for p in [*SHARED_MACHINE, *ports, *params]:
            args += ["-p", p]
        if not record:
            args.append("--no-record")
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=dict(os.environ), start_new_session=True, preexec_fn=flight_priority)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def wait_for(self, text: str, timeout: float = 120.0) -> float:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, line in self.lines:
                if text in line:
                    return t
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"'{text}' not seen; output:\n" + self.output())

    def finish(self, timeout: float = 180.0) -> int:
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            raise AssertionError("the demo did not finish; output:\n" + self.output()) from None
        self._reader.join(5)
        return code

    def output(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def child_pid(self, node: str) -> int:
        out = subprocess.run(["pgrep", "-f", f"{node} --ros-args --params-file {self.run_dir}/params.yaml"],
                             capture_output=True, text=True).stdout.split()
        assert out, f"no {node} process"
        return int(out[0])

    def phases(self) -> list[str]:
        return [p["state"] for p in json.loads((self.run_dir / "orchestrator.json").read_text())["phases"]]


def bag_topics(bag_dir: Path) -> dict[str, int]:
    """Messages per topic in a recorded bag folder."""
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    with AnyReader([bag_dir]) as reader:
        for con, _, _ in reader.messages():
            counts[con.topic] = counts.get(con.topic, 0) + 1
    return counts


def bag_statuses(bag_dir: Path, topic: str) -> list[dict[str, str]]:
    """The key/values of every DiagnosticStatus recorded on ``topic``, in time order."""
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([bag_dir]) as reader:
        cons = [c for c in reader.connections if c.topic == topic]
        for con, _, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            out.append({kv.key: kv.value for kv in msg.values})
    return out
