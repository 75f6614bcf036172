"""bag_recorder: every topic of the graph (or the listed ones) into a crash-safe rosbag2 bag.

``ros2 run tunnel_bringup bag_recorder --ros-args -p output:=bags/<run> [-p topics:="[/a, /b]"]
[-p storage:=sqlite3] [-p params_file:=<run params>.yaml]``

- Topics are discovered continuously (every ``discovery_period`` s), so topics that appear late
  are recorded too. A topic is subscribed once it has a publisher, with a QoS that matches all
  of them (rosbag2's adaptive rule): best effort if any publisher is best effort, transient
  local if every publisher is (latched state then arrives even if it was published before the
  recorder started).
- Subscriptions are raw: the serialized CDR bytes go into the bag unchanged, stamped with the
  receive time (node clock, kept non-decreasing).
- Crash safety (:class:`tunnel_bringup.bag_io.SegmentedBagWriter`): the bag is a sequence of
  closed ``segment_s`` segments listed in an atomically replaced ``metadata.yaml``. SIGINT /
  SIGTERM close the open segment; a SIGKILL loses only the open segment (<= ``segment_s`` s).
- ``params_file`` (the run's parameter YAML) is copied into the bag as ``tunnelnav_params.yaml``;
  ``tunnelnav replay`` reads the camera transforms and node parameters from it.
- Restarted on the same ``output`` (the orchestrator's restart policy), it appends new segments
  to the bag it wrote before (``append``, default true).
- ``/bag_recorder/status``: topics, messages, megabytes and segments written.
"""

from __future__ import annotations

import importlib
import shutil
import sys
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tunnel_bringup.bag_io import PARAMS_FILE, STORAGES, BagError, SegmentedBagWriter, make_qos, topic_spec
from tunnel_common.errors import ParameterError
from tunnel_common.node_support import StatusPublisher, declare_parameters, run_node
from tunnel_common.params import Param, ParamSet


class StrListParam(Param):
    """A list-of-strings parameter whose default may be empty (Param infers the kind from the
    default's elements)."""

    @property
    def kind(self) -> str:
        return "str_list"


RECORDER_PARAMS = ParamSet("bag_recorder", (
    Param("output", "", "bag folder to create, e.g. bags/<run> (must not hold a bag yet)"),
    StrListParam("topics", [], "topics to record; empty = every topic of the graph, discovered continuously"),
    Param("storage", "mcap", "rosbag2 storage of the segments", choices=STORAGES),
    Param("params_file", "", "the run's parameter YAML, copied into the bag as " + PARAMS_FILE + " ('' = none)"),
    Param("segment_s", 1.0, "a segment is closed (and safe from a crash) every this many seconds", "s",
          greater_than=0.0, at_most=3600.0),
    Param("discovery_period", 0.5, "how often the graph is searched for new topics", "s", greater_than=0.0),
    Param("queue_depth", 50, "subscription queue depth (KEEP_LAST)", at_least=1),
    Param("append", True, "continue a bag that bag_recorder wrote into 'output' before (a restart after a "
          "crash adds segments to the same bag); false: refuse an existing bag"),
), relations=(lambda p: None if p["output"].strip() else "parameter 'output' (the bag folder) is required",))


def message_class(msgtype: str) -> Any:
    """The Python class of 'pkg/msg/Name', or None when it is not installed."""
    pkg, kind, name = [*msgtype.split("/"), "", ""][:3]
    if kind != "msg" or not name:
        return None
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        return None


def subscription_qos(publishers: list[Any], depth: int) -> QoSProfile:
    """A QoS compatible with every publisher: best effort if any is, transient local if all are."""
    best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers)
    latched = bool(publishers) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                       for p in publishers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def offered_qos(publishers: list[Any]) -> list[Any]:
    """The publishers' QoS as rosbags stores it in the bag (``offered_qos_profiles``)."""
    return [make_qos(p.qos_profile.reliability != ReliabilityPolicy.BEST_EFFORT,
                     p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                     max(1, int(p.qos_profile.depth))) for p in publishers]


def normalise_topic(name: str) -> str:
    name = name.strip()
    return name if name.startswith("/") else "/" + name


class BagRecorder(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_recorder", **kwargs)
        self.p = declare_parameters(self, RECORDER_PARAMS)
        params_file = self.p["params_file"].strip()
        if params_file and not Path(params_file).is_file():
            raise ParameterError(f"parameter 'params_file': {params_file} is not a readable file")
        self.wanted = {normalise_topic(t) for t in self.p["topics"] if t.strip()}
        output = Path(self.p["output"]).expanduser()
        appending = (output / "metadata.yaml").exists()
        self.writer = SegmentedBagWriter(output, self.p["storage"], self.p["segment_s"], append=self.p["append"])
        if appending:
            self.get_logger().warning(f"{output} holds a bag written before (a restart?): appending segments to it")
        if params_file:
            try:
                shutil.copyfile(params_file, self.writer.folder / PARAMS_FILE)
            except OSError as exc:
                raise ParameterError(f"cannot copy params_file {params_file}: {exc.strerror}") from None
        self.subscriptions_: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self.failed: str | None = None
        self.discover()
        self.create_timer(self.p["discovery_period"], self.discover)
        self.create_timer(min(0.25, self.p["segment_s"] / 2), self._tick)
        self.status = StatusPublisher(self, self._status)
        what = ", ".join(sorted(self.wanted)) if self.wanted else "every topic"
        self.get_logger().info(f"recording {what} into {self.writer.folder} ({self.p['storage']}, "
                               f"{self.p['segment_s']:g} s segments)")

    # discovery ------------------------------------------------------------------------------

    def discover(self) -> None:
        """Subscribe every new topic that has a publisher (and is wanted)."""
        for name, types in self.get_topic_names_and_types():
            if name in self.subscriptions_ or name in self.skipped or (self.wanted and name not in self.wanted):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # the QoS to match is unknown until a publisher exists
            msgtype = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"{name} has several types {types}: recording {msgtype}")
            cls = message_class(msgtype)
            if cls is None:
                self._skip(name, f"message type {msgtype} is not installed")
                continue
            try:
                spec = topic_spec(name, msgtype, offered_qos(publishers))
            except BagError as exc:
                self._skip(name, str(exc))
                continue
            self.writer.add_topic(spec)
            self.subscriptions_[name] = self.create_subscription(
                cls, name, lambda data, topic=name: self._on_message(topic, data),
                subscription_qos(publishers, self.p["queue_depth"]), raw=True)
            self.get_logger().info(f"recording {name} ({msgtype})")

    def _skip(self, name: str, why: str) -> None:
        self.skipped[name] = why
        self.get_logger().warning(f"not recording {name}: {why}")

    # recording ------------------------------------------------------------------------------

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.failed:
            return
        try:
            self.writer.write(topic, self.get_clock().now().nanoseconds, data)
        except (OSError, BagError) as exc:
            self.failed = f"writing {topic} failed: {exc}"
            self.get_logger().error(f"{self.failed}; recording stopped")

    def _tick(self) -> None:
        if self.failed:
            return
        try:
            self.writer.tick()
        except OSError as exc:
            self.failed = f"closing a segment failed: {exc}"
            self.get_logger().error(f"{self.failed}; recording stopped")

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        w = self.writer
        values = {"output": str(w.folder), "storage": w.storage, "topics": len(self.subscriptions_),
                  "skipped": len(self.skipped), "messages": w.message_count,
                  "megabytes": round(w.bytes_written / 1e6, 3), "segments": len(w.segments)}
        if self.failed:
            return "ERROR", self.failed, values
        return "OK", f"recording {len(self.subscriptions_)} topics", values

    def close(self) -> None:
        """Close the bag (run_node calls this on Ctrl-C / SIGTERM / shutdown). The context is shut
        down by then, so the last line goes to stderr rather than through the ROS logger."""
        w = self.writer
        try:
            w.close()
        except OSError as exc:
            print(f"bag_recorder: closing the bag {w.folder} failed: {exc}", file=sys.stderr, flush=True)
            return
        print(f"bag_recorder: recorded {w.message_count} messages on {len(w.topics)} topics "
              f"({w.bytes_written / 1e6:.1f} MB, {len(w.segments)} segments) into {w.folder}",
              file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(BagRecorder, args))


if __name__ == "__main__":
    main()
