"""bag_recorder: segmented crash-safe writing (unit, on a simulated clock: at any instant the
folder holds all but the open segment), and the node as its own process on a real graph: every
topic (late ones, best effort, latched), SIGINT/SIGTERM close the bag with everything the recorder
says it wrote, a SIGKILL leaves a readable bag of the segments the recorder had closed. What is
lost is judged by the recorder's own records (metadata.yaml, its last line), never by this
process's clock; the messages lost on a loaded graph are measured by ``tunnelnav bench --only
bringup.recorder``."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from tunnel_bringup.bag_io import (
    PARAMS_FILE,
    PARTIAL_DIR,
    BagError,
    BagSource,
    SegmentedBagWriter,
    topic_spec,
    typestore,
)
from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, seconds_to_stamp
from tunnel_perception.pointcloud2 import encode
from tunnelnav_testing import RosProbe, node_executable, start_node, stop_process

SEGMENT_S = 0.5


def string_cdr(text: str) -> bytes:
    store = typestore()
    return bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))


def read_all(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(path) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, raw))
    return out


# --- SegmentedBagWriter (no ROS graph) -----------------------------------------------------------

class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_segments_are_a_readable_bag_at_every_moment(tmp_path, storage):
    clock = FakeClock()
    w = SegmentedBagWriter(tmp_path / "bag", storage, segment_s=1.0, clock=clock)
    w.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    w.add_topic(topic_spec("/never", "std_msgs/msg/String"))
    assert Reader(tmp_path / "bag") is not None  # an empty bag is already a bag
    store = typestore()
    for i in range(30):  # 3 s of messages at 10 Hz
        clock.t = i * 0.1
        w.write("/chatter", 1_000 + i * 100_000_000, string_cdr(f"m{i}"))
        w.tick()
        # at any instant (a SIGKILL now) the folder reads back with everything of the closed
        # segments, in order: all but the newest messages, those of less than segment_s
        got = [store.deserialize_cdr(raw, "std_msgs/msg/String").data
               for _, raw in read_all(tmp_path / "bag").get("/chatter", [])]
        assert len(got) == sum(s.count for s in w.segments) and got == [f"m{k}" for k in range(len(got))]
        assert (i + 1 - len(got)) * 0.1 <= 1.0 + 1e-9, (i, len(got))
    w.write("/chatter", 500, string_cdr("late clock"))  # a clock step back is clamped: order is kept
    w.close()
    with Reader(tmp_path / "bag") as r:
        assert r.topics["/chatter"].msgcount == 31 and r.topics["/never"].msgcount == 0
        stamps = [t for _, t, _ in r.messages()]
    assert stamps == sorted(stamps) and len(stamps) == 31
    files = sorted(p.name for p in (tmp_path / "bag").iterdir())
    assert f"bag_0.{'mcap' if storage == 'mcap' else 'db3'}" in files and len(files) == 4  # 3 segments + yaml
    assert not (tmp_path / "bag" / PARTIAL_DIR).exists()


def test_writer_refuses_an_existing_bag_unless_appending_to_its_own(tmp_path):
    w = SegmentedBagWriter(tmp_path / "bag")
    w.close()
    with pytest.raises(BagError, match="already holds a bag"):
        SegmentedBagWriter(tmp_path / "bag")
    with pytest.raises(BagError, match="cannot append"):
        SegmentedBagWriter(tmp_path / "bag", storage="sqlite3", append=True)
    with Writer(tmp_path / "foreign", version=9, storage_plugin=StoragePlugin.MCAP):
        pass
    with pytest.raises(BagError, match="not written by bag_recorder"):
        SegmentedBagWriter(tmp_path / "foreign", append=True)
    with pytest.raises(BagError, match="storage"):
        SegmentedBagWriter(tmp_path / "other", storage="rosbag1")


def test_a_restarted_writer_appends_to_the_crashed_bag(tmp_path):
    clock = FakeClock()
    crashed = SegmentedBagWriter(tmp_path / "bag", segment_s=1.0, clock=clock)
    crashed.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    for i in range(25):  # 2 closed segments, the third one open when the process "dies"
        clock.t = i * 0.1
        crashed.write("/chatter", 10**9 + i * 10**8, string_cdr(f"a{i}"))
    assert len(crashed.segments) == 2 and (tmp_path / "bag" / PARTIAL_DIR).exists()
    del crashed  # never closed, as after a SIGKILL
    clock.t = 100.0
    again = SegmentedBagWriter(tmp_path / "bag", segment_s=1.0, clock=clock, append=True)
    again.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    again.add_topic(topic_spec("/new", "std_msgs/msg/String"))
    for i in range(15):
        clock.t = 100.0 + i * 0.1
        again.write("/chatter", 5 * 10**9 + i * 10**8, string_cdr(f"b{i}"))
        again.write("/new", 5 * 10**9 + i * 10**8, string_cdr("n"))
    again.close()
    store = typestore()
    with Reader(tmp_path / "bag") as r:
        assert r.topics["/chatter"].msgcount == 20 + 15 and r.topics["/new"].msgcount == 15
        texts = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages() if c.topic == "/chatter"]
    assert texts == [f"a{i}" for i in range(20)] + [f"b{i}" for i in range(15)]
    assert not (tmp_path / "bag" / PARTIAL_DIR).exists()


# --- the node -----------------------------------------------------------------------------------

def _cloud(i: int) -> PointCloud2:
    pts = np.full((60, 80, 3), 1.0 + 0.001 * i, dtype=np.float32)
    msg = encode(pts, "front_optical", seconds_to_stamp(1000.0 + i * 0.05))
    return msg


def record_while_publishing(tmp_path: Path, params: dict, end, min_segments: int = 3):
    """Publish a latched string (before the recorder exists), best-effort clouds at 20 Hz and,
    after 1 s, a late reliable topic; ``end(proc)`` stops the recorder once ``min_segments``
    segments are closed (metadata.yaml lists them). Returns (bag, indices of the clouds published,
    exit status, segments listed when it was stopped)."""
    bag = tmp_path / "rec"
    params_file = tmp_path / "run_params.yaml"
    params_file.write_text("perception_node:\n  ros__parameters:\n    cameras: [front]\n")
    with RosProbe("recorder_probe") as probe:
        latched = probe.node.create_publisher(String, "/mission_state", LATCHED_QOS)
        latched.publish(String(data="PREFLIGHT"))
        clouds = probe.node.create_publisher(PointCloud2, "/camera/front/points", SENSOR_QOS)
        proc = start_node("tunnel_bringup", "bag_recorder", {"output": str(bag), "segment_s": SEGMENT_S,
                                                            "params_file": str(params_file), **params},
                          log=tmp_path / "recorder.log")
        try:
            assert probe.spin_until(lambda: clouds.get_subscription_count() > 0, 20), "the recorder did not subscribe"
            late = None
            sent, i, t_sub = [], 0, time.monotonic()
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                clouds.publish(_cloud(i))
                sent.append(i)
                if late is None and time.monotonic() - t_sub > 1.0:
                    late = probe.node.create_publisher(PoseStamped, "/late/topic", COMMAND_QOS)
                if late is not None:
                    late.publish(PoseStamped())
                i += 1
                probe.spin_for(0.05)
                n = len(metadata(bag)["relative_file_paths"])
                if n >= min_segments and time.monotonic() - t_sub > 2.5:
                    break
            code = end(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    return bag, sent, code, n


def metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def cloud_index(raw: bytes) -> int:
    """Which published cloud (its stamp says: 1000 s + i * 0.05 s)."""
    msg = typestore().deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
    return round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - 1000.0) / 0.05)


def assert_recorded_in_order(clouds: list[tuple[int, bytes]], sent: list[int]) -> None:
    """The clouds in the bag are published ones, each once, in the order published (best effort
    over loopback may drop some: how many is the bench's figure)."""
    got = [cloud_index(raw) for _, raw in clouds]
    assert got and set(got) <= set(sent) and got == sorted(set(got)), got[:20]
    stamps = [t for t, _ in clouds]
    assert stamps == sorted(stamps)


@pytest.mark.ros
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_leaves_a_readable_bag_missing_at_most_the_open_segment(tmp_path, storage):
    def kill(proc: subprocess.Popen) -> int:
        proc.send_signal(signal.SIGKILL)
        return proc.wait(10)

    bag, sent, code, listed = record_while_publishing(tmp_path, {"storage": storage}, kill)
    assert code == -signal.SIGKILL
    # what is kept is every segment the recorder had closed, whole, as its metadata.yaml lists them;
    # what is lost is the one segment open at the kill (at most segment_s of messages: the writer's
    # rule, tested on a simulated clock above)
    meta = metadata(bag)
    closed = meta["relative_file_paths"]
    assert len(closed) >= listed >= 3, (closed, listed)
    got = read_all(bag)  # plain rosbags reads the killed recording
    assert {"/camera/front/points", "/mission_state", "/late/topic"} <= set(got)  # latched before, late too
    clouds = got["/camera/front/points"]
    assert sum(len(v) for v in got.values()) == meta["message_count"] == sum(f["message_count"] for f in meta["files"])
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
            if t["message_count"]} == {t: len(v) for t, v in got.items()}
    partial = sorted(p.name for p in (bag / PARTIAL_DIR).iterdir()) if (bag / PARTIAL_DIR).exists() else []
    assert partial in ([], [f"{bag.name}_{len(closed)}"]), partial  # the open one, next in line, if any
    assert_recorded_in_order(clouds, sent)
    with BagSource(bag) as src:  # replay's reader says the recording was interrupted
        assert src.interrupted and src.error is None
    assert (bag / PARAMS_FILE).read_text().startswith("perception_node")
    if storage == "mcap":  # restarted on the same folder (the orchestrator's restart policy): it appends
        _, _, code, _ = record_while_publishing(tmp_path, {"storage": storage}, stop_process, min_segments=0)
        assert code == 0 and not (bag / PARTIAL_DIR).exists()
        again = read_all(bag)
        assert len(again["/camera/front/points"]) > len(clouds)
        assert again["/camera/front/points"][: len(clouds)] == clouds


RECORDED = re.compile(r"bag_recorder: recorded (\d+) messages on (\d+) topics \(.*?, (\d+) segments\)")


@pytest.mark.ros
@pytest.mark.parametrize(("sig", "storage"), [(signal.SIGINT, "mcap"), (signal.SIGTERM, "sqlite3")])
def test_sigint_and_sigterm_close_the_bag(tmp_path, sig, storage):
    def stop(proc: subprocess.Popen) -> int:
        proc.send_signal(sig)
        return proc.wait(15)

    bag, sent, code, _ = record_while_publishing(tmp_path, {"storage": storage}, stop, min_segments=2)
    assert code == 0
    assert not (bag / PARTIAL_DIR).exists()  # the open segment was closed into the bag
    got = read_all(bag)
    # nothing the recorder wrote is lost: the bag holds every message of its own count
    said = RECORDED.search((tmp_path / "recorder.log").read_text())
    assert said, (tmp_path / "recorder.log").read_text()[-2000:]
    with Reader(bag) as r:
        assert r.message_count == sum(len(v) for v in got.values()) == int(said[1])
    assert len(metadata(bag)["relative_file_paths"]) == int(said[3])
    assert_recorded_in_order(got["/camera/front/points"], sent)
    # the raw bytes are the published message, unchanged
    store = typestore()
    first = store.deserialize_cdr(got["/camera/front/points"][0][1], "sensor_msgs/msg/PointCloud2")
    assert first.header.frame_id == "front_optical" and first.width == 80 and first.height == 60


@pytest.mark.ros
def test_topics_parameter_records_only_those(tmp_path):
    bag, _, code, _ = record_while_publishing(
        tmp_path, {"topics": ["/late/topic", "camera/front/points"]}, lambda p: stop_process(p), min_segments=2)
    assert code == 0
    assert set(read_all(bag)) == {"/late/topic", "/camera/front/points"}


@pytest.mark.ros
@pytest.mark.parametrize(("params", "message"), [
    ({}, "'output'"),
    ({"output": "OUT", "storage": "rosbag1"}, "storage"),
    ({"output": "OUT", "segment_s": 0.0}, "segment_s"),
    ({"output": "OUT", "params_file": "/nonexistent/params.yaml"}, "params_file"),
    ({"output": "EXISTING", "append": "false"}, "already holds a bag"),
    ({"output": "FOREIGN"}, "not written by bag_recorder"),
])
def test_bad_parameters_exit_2_with_one_line(tmp_path, params, message):
    SegmentedBagWriter(tmp_path / "EXISTING").close()
    with Writer(tmp_path / "FOREIGN", version=9, storage_plugin=StoragePlugin.MCAP):
        pass
    params = {k: str(tmp_path / v) if v in ("OUT", "EXISTING", "FOREIGN") else v for k, v in params.items()}
    cmd = [node_executable("tunnel_bringup", "bag_recorder"), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "OUT").exists()
