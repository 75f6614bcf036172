"""What every TunnelNav node shares: parameters from a :class:`ParamSet`, the status topic,
QoS profiles and a ``main`` that turns bad parameters into one line and exit status 2.

This is the only module of the package that imports rclpy; the algorithm cores do not.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from tunnel_common.allocator import keep_large_blocks_in_the_heap
from tunnel_common.errors import InputError
from tunnel_common.params import ParamSet

#: Sensor streams: best effort, keep the newest few (depth 1-5, never a backlog).
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
#: Commands and estimates between our nodes: reliable, newest only matters.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: State that late joiners need (mission state, link state).
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

STATUS_LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR,
                 "STALE": DiagnosticStatus.STALE}


def declare_parameters(node: Node, pset: ParamSet) -> dict[str, Any]:
    """Declare every parameter of ``pset`` on the node (with its description and bounds as the
    descriptor) and return the validated values. Raises ParameterError on a bad value.

    Parameters are dynamically typed at the ROS level so that ``-p v:=1`` (an int for a float)
    reaches our validation and its clear message instead of an rclpy type exception.
    """
    raw: dict[str, Any] = {}
    for p in pset:
        if node.has_parameter(p.name):  # declared earlier (e.g. a list that decides the other names)
            raw[p.name] = node.get_parameter(p.name).value
            continue
        desc = p.description + (f" [{p.unit}]" if p.unit else "")
        bounds = p.bounds_text()
        descriptor = ParameterDescriptor(
            description=desc, additional_constraints=bounds, dynamic_typing=True, read_only=False
        )
        default = list(p.default) if isinstance(p.default, tuple | list) else p.default
        value = node.declare_parameter(p.name, default, descriptor).value
        raw[p.name] = value
    return pset.validate(raw)


class StatusPublisher:
    """Publishes ``/<node>/status`` (diagnostic_msgs/DiagnosticStatus) at a fixed rate.

    ``source`` returns (level, message, values); level is OK, WARN, ERROR or STALE."""

    def __init__(self, node: Node, source: Callable[[], tuple[str, str, Mapping[str, Any]]],
                 period_s: float = 1.0, topic: str | None = None):
        self._node = node
        self._source = source
        self._pub = node.create_publisher(DiagnosticStatus, topic or f"/{node.get_name()}/status", COMMAND_QOS)
        self._timer = node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        level, message, values = self._source()
        msg = DiagnosticStatus()
        msg.level = STATUS_LEVELS.get(level, DiagnosticStatus.ERROR)
        msg.name = self._node.get_fully_qualified_name()
        msg.message = message
        msg.hardware_id = "tunnelnav"
        msg.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
        self._pub.publish(msg)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class LatencyStats:
    """Rolling latency percentiles (ms) for status values and benches."""

    def __init__(self, window: int = 200):
        self._window = window
        self._samples: list[float] = []

    def add(self, seconds: float) -> None:
        self._samples.append(seconds * 1e3)
        if len(self._samples) > self._window:
            del self._samples[: len(self._samples) - self._window]

    def percentile(self, q: float) -> float:
        if not self._samples:
            return float("nan")
        s = sorted(self._samples)
        return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def stamp_to_seconds(stamp: Any) -> float:
    """builtin_interfaces/Time -> float seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def seconds_to_stamp(t: float) -> Any:
    """float seconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    sec = int(t // 1)
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *, multithreaded: bool = False) -> int:
    """Init rclpy, build the node, spin until Ctrl-C / SIGTERM / shutdown, clean up.

    A bad parameter (InputError) prints ``<program>: <message>`` on stderr and returns 2."""
    keep_large_blocks_in_the_heap()  # clouds: see tunnel_common.allocator
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        executor = MultiThreadedExecutor() if multithreaded else SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except InputError as exc:
        prog = sys.argv[0].rsplit("/", 1)[-1] if sys.argv else "node"
        print(f"{prog}: {exc}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # Under load a take() racing the SIGINT/SIGTERM shutdown of the context fails inside rclpy
        # ("Unable to convert call argument '0' to Python object", cf. ros/joint_state_publisher#117):
        # that is an orderly stop, not a crash. While the context is still up, it is a real error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def monotonic() -> float:
    return time.monotonic()
