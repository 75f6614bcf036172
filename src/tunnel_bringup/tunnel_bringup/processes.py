"""Child processes of the orchestrator: one per node, started the way ``ros2 run`` starts them,
with their output in ``<run>/logs/<node>.log``, and never left behind as orphans."""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil
from ament_index_python.packages import PackageNotFoundError, get_package_prefix

from tunnel_common.errors import InputError

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the orchestrator dies, however it dies (Linux)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _child_setup(nice: int) -> Callable[[], None]:
    """``preexec_fn``: die with the parent, then run ``nice`` steps nicer than the orchestrator."""
    def setup() -> None:
        _die_with_parent()
        if nice:
            with contextlib.suppress(OSError):
                os.nice(nice)
    return setup


def node_command(package: str, executable: str) -> list[str]:
    """``ros2 run PKG EXE`` where ros2cli exists, else the executable the ament index names
    (``<prefix>/lib/<pkg>/<exe>``) -- the same lookup."""
    if shutil.which("ros2"):
        return ["ros2", "run", package, executable]
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError, OSError):
        raise InputError(f"package {package} is not installed (run make setup)") from None
    exe = Path(prefix) / "lib" / package / executable
    if not os.access(exe, os.X_OK):
        raise InputError(f"{exe} is missing: run make setup")
    return [str(exe)]


@dataclass
class Child:
    name: str
    command: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    starts: int = 0
    started_at: float = 0.0
    exit_code: int | None = None
    peak_rss_mb: float = 0.0  # largest resident set size seen (sample_memory)
    log_file: object = field(default=None, repr=False)
    log_read: int = 0  # bytes of the log already returned by new_lines()
    nice: int = 0  # scheduling: this many steps nicer than the orchestrator (best-effort nodes)

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_file = open(self.log_path, "a", buffering=1)  # noqa: SIM115 - closed in reap()
        self.log_file.write(f"--- start {self.starts + 1}: {' '.join(self.command)}\n")
        self.proc = subprocess.Popen(self.command, stdout=self.log_file, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ),
                                     preexec_fn=_child_setup(self.nice))
        self.starts += 1
        self.started_at = time.monotonic()
        self.exit_code = None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def poll(self) -> int | None:
        """The exit status once the process has ended (negative: killed by that signal)."""
        if self.proc is None:
            return None
        code = self.proc.poll()
        if code is not None and self.exit_code is None:
            self.exit_code = code
            self.reap()
        return code

    def sample_memory(self) -> None:
        """Update peak_rss_mb with the process's (and its children's: ros2 run) current RSS."""
        if not self.alive:
            return
        try:
            proc = psutil.Process(self.proc.pid)
            rss = proc.memory_info().rss + sum(c.memory_info().rss for c in proc.children(recursive=True))
        except (OSError, psutil.Error):
            return
        self.peak_rss_mb = max(self.peak_rss_mb, rss / 2**20)

    def last_line(self) -> str:
        """The last non-empty line of the node's log (its error message when it refused to start)."""
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def new_lines(self) -> list[str]:
        """The complete lines the node wrote to its log since the last call."""
        try:
            if self.log_path.stat().st_size <= self.log_read:
                return []
            with open(self.log_path, "rb") as f:
                f.seek(self.log_read)
                data = f.read()
        except OSError:
            return []
        end = data.rfind(b"\n") + 1  # a line still being written waits for the next call
        self.log_read += end
        return data[:end].decode(errors="replace").splitlines()

    def stop(self, timeout: float = 10.0, while_waiting: Callable[[float], None] | None = None) -> int | None:
        """SIGINT (the node shuts down cleanly), SIGKILL after ``timeout``. ``while_waiting(seconds
        waited)`` is called about every 0.1 s until the node has exited."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            t0 = time.monotonic()
            try:
                while True:
                    try:
                        self.proc.wait(0.1)
                        break
                    except subprocess.TimeoutExpired:
                        if time.monotonic() - t0 >= timeout:
                            raise
                        if while_waiting is not None:
                            while_waiting(time.monotonic() - t0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.poll()

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.poll()

    def reap(self) -> None:
        if self.log_file is not None:
            self.log_file.close()
            self.log_file = None


def describe_exit(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that nothing holds right now (for simulated links in benches and tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
