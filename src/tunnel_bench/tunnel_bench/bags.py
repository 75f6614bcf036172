"""Benchmarks of recording and replay (``tunnelnav bench``; printed, never asserted).

- ``bringup.replay``: ``tunnelnav replay`` on a 30 Hz 640 x 480 bag (a D435 at full resolution
  flown through the lab2 tunnel by :mod:`tunnel_bringup.sample_bag`, generated in a temporary
  folder): speed against real time with the input copied into the output bag (the default) and
  with ``--outputs-only``, and the share of the estimator in it.
- ``bringup.recorder``: the bag_recorder node (its own process) recording 640 x 480 clouds
  published at 30 Hz over loopback DDS: MB/s written and messages lost; and the segmented
  writer alone (no DDS) as fast as it goes.
- ``bringup.play``: ``tunnelnav replay --play`` of a sample-sized bag at 1x: how far behind the
  bag's schedule the player publishes (p50, p99, max) and its wall time against the bag's.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from tunnel_bench.results import BenchResult

BAG_S = 5.0  # seconds of the 30 Hz 640 x 480 bench bag (about 560 MB)
RECORD_S = 5.0
PLAY_S = 5.0  # seconds of flight in the --play bench's bag
CLOUD_BYTES = 640 * 480 * 12


def bench_replay() -> list[BenchResult]:
    from tunnel_bringup.replay import replay_bag
    from tunnel_bringup.sample_bag import FlightSpec, generate

    spec = FlightSpec(width=640, height=480, camera_rate=30.0, pose_rate=100.0, compress=False, max_s=BAG_S)
    with tempfile.TemporaryDirectory(prefix="tunnelnav_bench_") as tmp:
        bag = Path(tmp) / "d435_30hz"
        info = generate(bag, spec)
        mb = info["bytes"] / 1e6
        full = replay_bag(bag, Path(tmp) / "full", progress=False, warn=lambda _: None)
        lean = replay_bag(bag, Path(tmp) / "lean", progress=False, copy_inputs=False, warn=lambda _: None)
    s = full.stats
    per_frame = s.perception_s / max(1, s.frames) * 1e3
    note = f"{info['clouds']} clouds of 640x480 in {full.bag_s:.1f} s ({mb:.0f} MB), perception at 10 Hz"
    return [
        BenchResult("replay", "30 Hz 640x480 bag: replay speed (input copied)", full.speed, "x real time", ">= 5x",
                    f"{note}; {full.wall_s:.1f} s wall"),
        BenchResult("replay", "30 Hz 640x480 bag: replay speed (--outputs-only)", lean.speed, "x real time", "",
                    f"{lean.wall_s:.1f} s wall"),
        BenchResult("replay", "estimator per frame in replay", per_frame, "ms", "",
                    f"{s.frames} frames, {100 * s.perception_s / max(full.wall_s, 1e-9):.0f} % of the replay's wall "
                    "time"),
        BenchResult("replay", "bag read + copy + write throughput", mb / max(full.wall_s - s.perception_s, 1e-9),
                    "MB/s", "", "wall time without the estimator's"),
    ]


def _recorder_command(output: Path) -> list[str]:
    from ament_index_python.packages import get_package_prefix

    exe = Path(get_package_prefix("tunnel_bringup")) / "lib" / "tunnel_bringup" / "bag_recorder"
    return [str(exe), "--ros-args", "-p", f"output:={output}", "-p", "topics:=[/bench/points]"]


def bench_recorder() -> list[BenchResult]:
    import rclpy
    from rclpy.context import Context
    from rosbags.rosbag2 import Reader
    from sensor_msgs.msg import PointCloud2

    from tunnel_bringup.bag_io import SegmentedBagWriter, topic_spec
    from tunnel_common.node_support import SENSOR_QOS, seconds_to_stamp
    from tunnel_perception.pointcloud2 import encode

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rows: list[BenchResult] = []
    pts = np.random.default_rng(0).uniform(0.5, 4.0, (480, 640, 3)).astype(np.float32)
    msg = encode(pts, "front_optical")
    with tempfile.TemporaryDirectory(prefix="tunnelnav_bench_") as tmp:
        out = Path(tmp) / "rec"
        proc = subprocess.Popen(_recorder_command(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        ctx = Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node("bench_publisher", context=ctx)
        pub = node.create_publisher(PointCloud2, "/bench/points", SENSOR_QOS)
        try:
            deadline = time.monotonic() + 30
            while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)  # let the match settle on both ends
            sent, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < RECORD_S:
                msg.header.stamp = seconds_to_stamp(1000.0 + sent / 30.0)
                pub.publish(msg)
                sent += 1
                time.sleep(max(0.0, t0 + sent / 30.0 - time.monotonic()))
            elapsed = time.monotonic() - t0
            time.sleep(1.0)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
            node.destroy_node()
            ctx.try_shutdown()
        with Reader(out) as r:
            got = r.topics["/bench/points"].msgcount if "/bench/points" in r.topics else 0
        rows.append(BenchResult("recorder", "640x480 clouds at 30 Hz: written", got * CLOUD_BYTES / 1e6 / elapsed,
                                "MB/s", "", f"{got}/{sent} clouds recorded over loopback DDS (best effort)"))
        rows.append(BenchResult("recorder", "640x480 clouds at 30 Hz: lost", 100.0 * (sent - got) / max(sent, 1), "%",
                                "0 %", "published but not in the bag"))
        writer = SegmentedBagWriter(Path(tmp) / "raw", segment_s=1.0)
        writer.add_topic(topic_spec("/bench/points", "sensor_msgs/msg/PointCloud2"))
        data = bytes(CLOUD_BYTES + 100)
        t0 = time.perf_counter()
        for i in range(100):
            writer.write("/bench/points", i * 33_000_000, data)
            writer.tick()
        writer.close()
        dt = time.perf_counter() - t0
        rows.append(BenchResult("recorder", "segmented writer alone (no DDS)", 100 * len(data) / 1e6 / dt, "MB/s", "",
                                f"100 messages of {len(data) / 1e6:.1f} MB, 1 s segments, mcap"))
    return rows


def bench_play() -> list[BenchResult]:
    from tunnel_bringup.bag_player import PlayRecord, play_bag
    from tunnel_bringup.sample_bag import FlightSpec, generate

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    record = PlayRecord()
    with tempfile.TemporaryDirectory(prefix="tunnelnav_bench_") as tmp:
        bag = Path(tmp) / "sample"
        generate(bag, FlightSpec(max_s=PLAY_S))
        code = play_bag(bag, rate=1.0, discovery_s=0.0, progress=False, say=lambda _: None, record=record)
    late = np.asarray(record.lateness_s) * 1e3 if record.lateness_s else np.full(1, math.nan)
    note = f"{record.played} messages over {record.bag_span_s:.1f} s of bag time (exit {code})"
    return [
        BenchResult("replay", "--play: behind the bag's schedule, p50", float(np.percentile(late, 50)), "ms", "", note),
        BenchResult("replay", "--play: behind the bag's schedule, p99", float(np.percentile(late, 99)), "ms",
                    "<= 10 ms", f"max {late.max():.1f} ms"),
        BenchResult("replay", "--play: wall time / bag time at 1x", record.last_sent_s / max(record.bag_span_s, 1e-9),
                    "x", "1.00", "the last message's send time against its bag time"),
    ]


BENCHES = {"bringup.replay": bench_replay, "bringup.recorder": bench_recorder, "bringup.play": bench_play}
