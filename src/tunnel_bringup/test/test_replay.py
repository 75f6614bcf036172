"""tunnelnav replay on the sample bag (bags/samples): axes and goals produced, output bag readable
with every expected topic, mcap = sqlite3, damaged input -> the readable part + exit 2, bad
parameters -> exit 2, and --play: its schedule on a simulated clock, and onto a live graph in
order (the timing there as the player's own record says it; the lateness is measured by
``tunnelnav bench --only bringup.play``)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from tunnel_bringup.bag_io import PARAMS_FILE, BagSource, typestore
from tunnel_bringup.replay import (
    COMMAND_QOS,
    LATCHED_QOS,
    OUTPUT_TOPICS,
    RECORDED_PREFIX,
    SENSOR_QOS,
    read_params_file,
    resolve_settings,
    serialize,
)
from tunnel_bringup.sample_bag import SAMPLE_NAME
from tunnel_perception.rig import load_rig
from tunnelnav_testing import REPO, RosProbe, run_cli

SAMPLE = REPO / "bags" / "samples" / SAMPLE_NAME
SUMMARY = re.compile(r"(\d+) frames of .*?, (\d+) valid \(([\d.]+) %\), (\d) termination")


def summary_numbers(stdout: str) -> tuple[int, int, float, int]:
    m = SUMMARY.search(stdout)
    assert m, stdout
    return int(m[1]), int(m[2]), float(m[3]), int(m[4])


def messages(path: Path) -> dict[str, list[tuple[int, object]]]:
    store = typestore()
    out: dict[str, list[tuple[int, object]]] = {}
    with Reader(path) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
    return out


def stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture(scope="module")
def sample_replay(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path_factory.mktemp("replay") / "out"
    return run_cli("replay", str(SAMPLE), "--out", str(out), "--no-progress", timeout=300), out


def test_sample_bag_is_small_and_complete():
    size = sum(f.stat().st_size for f in SAMPLE.iterdir())
    assert size < 10e6
    with Reader(SAMPLE) as r:
        assert {"/camera/front/points", "/vehicle/pose", "/vehicle/velocity"} <= set(r.topics)
    assert "front.translation" in read_params_file(SAMPLE / PARAMS_FILE)["perception_node"]


def test_replay_of_the_sample_produces_axes_and_goals(sample_replay):
    proc, out = sample_replay
    assert proc.returncode == 0, proc.stderr
    frames, valid, share, terminations = summary_numbers(proc.stdout)
    assert frames >= 80 and share >= 65.0 and terminations == 1  # the hover at the open end terminates
    assert "real time" in proc.stdout and proc.stdout.count("\n") == 1
    got = messages(out)
    assert set(OUTPUT_TOPICS) | {"/camera/front/points", "/vehicle/pose", "/vehicle/velocity"} <= set(got)
    axes, goals = got["/perception/axis"], got["/navigation/goal"]
    assert len(axes) == valid == len(goals) == len(got["/navigation/velocity"])
    assert len(got["/perception/debug/points"]) == frames == len(got["/perception/debug/sections"])
    # stamped like the live nodes: the axis carries the stamp of a recorded cloud, in base_link;
    # the goal the axis's stamp, in map
    cloud_stamps = {stamp(m) for _, m in got["/camera/front/points"]}
    assert all(stamp(a) in cloud_stamps and a.header.frame_id == "base_link" for _, a in axes)
    assert [stamp(g) for _, g in goals] == [stamp(a) for _, a in axes]
    assert all(g.header.frame_id == "map" for _, g in goals)
    # the goals lie inside the lab tunnel, ahead of the vehicle, in the order flown
    gx = np.array([g.pose.position.x for _, g in goals])
    gy = np.array([g.pose.position.y for _, g in goals])
    assert np.all((gx > 0.5) & (gx < 6.0)) and np.all(np.abs(gy) < 1.2)
    assert np.all(np.diff(gx) > -0.3)
    terminated = [m.data for _, m in got["/perception/terminated"]]
    assert terminated == [False, True]
    v = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z] for _, m in got["/navigation/velocity"]])
    assert np.allclose(np.linalg.norm(v, axis=1), 0.4)  # law (6): ||V|| = v of the bag's parameters
    written = read_params_file(out / PARAMS_FILE)
    assert written["perception_node"]["cameras"] == ["front"]


def to_sqlite3(src: Path, dst: Path) -> Path:
    """The same bag as one .db3 file (rosbags Writer), with the parameter file beside it."""
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=typestore(),
                                        offered_qos_profiles=c.ext.offered_qos_profiles) for c in r.connections}
        for c, t, raw in r.messages():
            w.write(conns[c.id], t, raw)
    shutil.copy(src / PARAMS_FILE, dst / PARAMS_FILE)
    return dst / f"{dst.name}.db3"


def test_sqlite3_input_gives_the_same_replay(tmp_path, sample_replay):
    db3 = to_sqlite3(SAMPLE, tmp_path / "sample_db3")
    proc = run_cli("replay", str(db3), "--out", str(tmp_path / "out"), "--storage", "sqlite3", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert summary_numbers(proc.stdout) == summary_numbers(sample_replay[0].stdout)
    a = [(t, stamp(m), m.pose.position.x) for t, m in messages(tmp_path / "out")["/perception/axis"]]
    b = [(t, stamp(m), m.pose.position.x) for t, m in messages(sample_replay[1])["/perception/axis"]]
    assert a == b


def test_a_truncated_bag_is_replayed_up_to_the_damage(tmp_path, sample_replay):
    bag = tmp_path / "cut"
    bag.mkdir()
    for f in SAMPLE.iterdir():
        shutil.copy(f, bag / f.name)
    mcap = bag / f"{SAMPLE_NAME}.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    proc = run_cli("replay", str(bag), "--out", str(out), "--no-progress")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("tunnelnav replay:")]
    assert len(errors) == 1 and "truncated" in errors[0] and "Traceback" not in proc.stderr
    assert "PARTIAL" in proc.stdout
    frames, *_ = summary_numbers(proc.stdout)
    full, *_ = summary_numbers(sample_replay[0].stdout)
    assert 10 < frames < full
    got = messages(out)  # the output bag is closed properly
    assert len(got["/perception/debug/points"]) == frames


def test_a_damaged_sqlite3_bag_is_replayed_up_to_the_damage(tmp_path):
    db3 = to_sqlite3(SAMPLE, tmp_path / "db")
    data = db3.read_bytes()
    db3.write_bytes(data[: int(len(data) * 0.6)])
    proc = run_cli("replay", str(db3), "--out", str(tmp_path / "out"), "--no-progress")
    assert proc.returncode == 2, proc.stderr
    assert "sqlite3" in proc.stderr and "PARTIAL" in proc.stdout
    assert summary_numbers(proc.stdout)[0] > 5
    assert messages(tmp_path / "out")["/perception/axis"]


def test_replaying_a_replay_keeps_the_recorded_outputs_apart(tmp_path, sample_replay):
    proc = run_cli("replay", str(sample_replay[1]), "--out", str(tmp_path / "again"), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    with Reader(tmp_path / "again") as r:
        topics = r.topics
    assert RECORDED_PREFIX + "/perception/axis" in topics and "/perception/axis" in topics
    assert topics["/perception/axis"].msgcount == topics[RECORDED_PREFIX + "/perception/axis"].msgcount


@pytest.mark.parametrize(("args", "message"), [
    (["--param", "d2=1.0"], "d2"),
    (["--param", "no_such_parameter=1"], "unknown parameter 'no_such_parameter'"),
    (["--param", "v=fast"], "parameter 'v'"),
    (["--rig", "no_such_rig"], "rig"),
    (["--rate", "2"], "--play"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, message):
    proc = run_cli("replay", str(SAMPLE), "--out", str(tmp_path / "out"), *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_not_a_bag_exits_2(tmp_path):
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    for path in (tmp_path / "junk.mcap", tmp_path / "missing"):
        proc = run_cli("replay", str(path))
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_an_existing_output_needs_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("not a bag")
    proc = run_cli("replay", str(SAMPLE), "--out", str(out), "--overwrite")
    assert proc.returncode == 2 and "not a bag" in proc.stderr and (out / "keep.txt").exists()


# --- the core (no subprocess) ------------------------------------------------------------------

def test_settings_precedence_and_camera_sources():
    file_params = read_params_file(SAMPLE / PARAMS_FILE)
    warnings: list[str] = []
    s = resolve_settings(file_params, {"d1": "1.0", "v": "0.3"}, None, ["/camera/front/points"], warnings.append)
    assert s.perception["d1"] == 1.0 == s.navigation["d1"] and s.navigation["v"] == 0.3
    assert s.perception["d_safe"] == 0.45 and "tunnelnav_params" in s.cameras_from and not warnings
    assert np.allclose(s.mounts[0].t_base_optical, [0.12, 0.0, 0.02])
    rig = load_rig(REPO / "config" / "rigs" / "rig2_d435_l515.yaml")
    s = resolve_settings(file_params, {}, rig, [], warnings.append)
    assert [m.name for m in s.mounts] == ["front", "up"] and warnings  # --rig overrides, and says so
    warnings.clear()
    s = resolve_settings(None, {}, None, ["/camera/down/points", "/lidar"], warnings.append)
    assert [m.name for m in s.mounts] == ["down", "camera1"] and s.adopt_frames and "frame_id" in s.cameras_from


# --- frames: a bag without camera transforms is placed by its clouds' frame_id ------------------

def _rewrite_clouds(dst: Path, frame_id: str, to_body: bool) -> Path:
    """The sample's first 3 s without its parameter file, its clouds re-labelled ``frame_id`` (and
    moved into base_link with the sample's camera mount when ``to_body``)."""
    from builtin_interfaces.msg import Time

    from tunnel_perception.pointcloud2 import decode_organized, encode
    from tunnel_perception.rig import camera_param_set, mounts_from_parameters

    params = read_params_file(SAMPLE / PARAMS_FILE)["perception_node"]
    cset = camera_param_set("front")
    mount = mounts_from_parameters(cset.validate({k: v for k, v in params.items() if k in cset.names}), ["front"])[0]
    store = typestore()
    with Reader(SAMPLE) as r, Writer(dst, version=9) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=store,
                                        offered_qos_profiles=c.ext.offered_qos_profiles) for c in r.connections}
        t0 = None
        for c, t, raw in r.messages():
            t0 = t if t0 is None else t0
            if t - t0 > 3e9:
                break
            if c.msgtype == "sensor_msgs/msg/PointCloud2":
                msg = store.deserialize_cdr(raw, c.msgtype)
                pts = decode_organized(msg).astype(np.float64)
                if to_body:
                    pts = pts @ mount.R_base_optical.T + mount.t_base_optical
                stamp = Time(sec=int(msg.header.stamp.sec), nanosec=int(msg.header.stamp.nanosec))
                raw = serialize(encode(pts.astype(np.float32), frame_id, stamp))
            w.write(conns[c.id], t, raw)
    return dst


@pytest.mark.parametrize(("frame", "to_body"), [("base_link", True), ("front_optical", False)])
def test_a_bag_without_transforms_is_placed_by_the_frame_id_of_its_clouds(tmp_path, frame, to_body):
    bag = _rewrite_clouds(tmp_path / f"bag_{frame}", frame, to_body)
    proc = run_cli("replay", str(bag), "--out", str(tmp_path / "out"), "--no-progress", timeout=300)
    assert proc.returncode == 0, proc.stderr
    frames, valid, _, _ = summary_numbers(proc.stdout)
    assert frames >= 20 and valid >= 0.9 * frames, (proc.stdout, proc.stderr)  # every estimate valid
    if frame == "base_link":
        assert "clouds in base_link, used as they are" in proc.stderr
    else:
        assert "placed at base_link looking forward; pass --rig" in proc.stderr


def test_a_bag_in_an_unknown_frame_without_transforms_exits_2_naming_the_parameters(tmp_path):
    bag = _rewrite_clouds(tmp_path / "bag_lidar", "lidar", False)
    proc = run_cli("replay", str(bag), "--out", str(tmp_path / "out"), "--no-progress", timeout=300)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "clouds in frame 'lidar'" in line and "-p front.frame=lidar" in line and "--rig" in line, line


def test_messages_serialise_as_rclpy_reads_them():
    from rclpy.serialization import deserialize_message, serialize_message

    from tunnel_perception.messages import axis_pose, candidate_markers, sections_cloud
    from tunnel_perception.pipeline import AxisEstimator

    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, 4000)
    pts = np.stack([rng.uniform(0, 4, 4000), np.cos(ang), np.sin(ang)], axis=1)  # a 1 m pipe along x
    result = AxisEstimator().estimate(pts)
    assert result.valid
    from builtin_interfaces.msg import Time

    t = Time(sec=12, nanosec=345)
    for msg in (axis_pose(result, t, "base_link"), candidate_markers(result, t, "base_link"),
                sections_cloud(result, t, "base_link")):
        # equal up to the CDR padding bytes, which FastCDR leaves uninitialised
        ours, theirs = serialize(msg), serialize_message(msg)
        assert len(ours) == len(theirs)
        assert deserialize_message(ours, type(msg)) == deserialize_message(theirs, type(msg))


def test_replay_qos_mirrors_the_live_nodes():
    from tunnel_bringup.bag_player import publisher_qos
    from tunnel_common import node_support

    for bag_qos, live in ((SENSOR_QOS, node_support.SENSOR_QOS), (COMMAND_QOS, node_support.COMMAND_QOS),
                          (LATCHED_QOS, node_support.LATCHED_QOS)):
        q = publisher_qos((bag_qos,))
        assert (q.reliability, q.durability) == (live.reliability, live.durability)
        assert bag_qos.depth == live.depth


def test_bag_source_reads_folders_files_and_names_damage(tmp_path):
    with BagSource(SAMPLE) as src:
        assert src.error is None and src.params_file is not None and not src.interrupted
        n = sum(1 for _ in src.messages())
        assert n == src.message_count
    cut = tmp_path / "cut.mcap"
    data = (SAMPLE / f"{SAMPLE_NAME}.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    with BagSource(cut) as src:
        m = sum(1 for _ in src.messages())
        assert 0 < m < n and src.salvaged and "truncated" in src.error


# --- --play ---------------------------------------------------------------------------------

class SimulatedClock:
    """The player's clock: a sleep ends at its deadline, or ``stalls[i]`` s after it for the i-th
    sleep (a late wake-up on a loaded machine)."""

    def __init__(self, stalls: dict[int, float] | None = None, stop_at: int | None = None):
        self.t = 50.0
        self.sleeps = 0
        self.stalls = stalls or {}
        self.stop_at = stop_at

    def __call__(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> bool:
        if self.sleeps == self.stop_at:
            return False
        self.t = max(self.t, deadline) + self.stalls.get(self.sleeps, 0.0)
        self.sleeps += 1
        return True


BAG_S = [0.0, 0.1, 0.15, 0.5, 0.5, 1.3]  # bag times of the messages, s
BAG = [(f"/t{i % 2}", 7_000_000_000 + round(b * 1e9), bytes([i])) for i, b in enumerate(BAG_S)]


def played(rate: float, clock: SimulatedClock):
    from tunnel_bringup.bag_player import play_messages

    sent: list[tuple[float, str, bytes]] = []
    record = play_messages(iter(BAG), lambda topic, raw: sent.append((clock() - 50.0, topic, raw)), rate,
                           clock=clock, sleep_until=clock.sleep_until)
    return sent, record


@pytest.mark.parametrize("rate", [1.0, 2.0, 0.5])
def test_play_keeps_the_bag_timing_scaled_by_rate(rate):
    sent, record = played(rate, SimulatedClock())
    assert [(topic, raw) for _, topic, raw in sent] == [(topic, raw) for topic, _, raw in BAG]  # in order
    assert [t for t, _, _ in sent] == pytest.approx([b / rate for b in BAG_S], abs=1e-9)
    assert record.played == 6 and record.bag_span_s == pytest.approx(1.3)
    assert record.due_span_s == pytest.approx(1.3 / rate) and record.last_sent_s == pytest.approx(1.3 / rate)
    assert record.max_late_s == pytest.approx(0.0, abs=1e-9)


def test_a_late_wake_up_sends_what_it_delayed_at_once_and_the_rest_keeps_its_time():
    sent, record = played(2.0, SimulatedClock(stalls={1: 0.4}))  # the second sleep (due 0.05 s) ends at 0.45 s
    assert [t for t, _, _ in sent] == pytest.approx([0.0, 0.45, 0.45, 0.45, 0.45, 0.65], abs=1e-9)  # no drift
    assert record.lateness_s == pytest.approx([0.0, 0.4, 0.375, 0.2, 0.2, 0.0], abs=1e-9)
    assert record.last_sent_s == pytest.approx(record.due_span_s) and record.max_late_s == pytest.approx(0.4)
    assert "6 messages played, 1.300 s of bag time scheduled over 0.650 s at 2x" in record.summary()


def test_a_stop_ends_the_play_between_two_messages():
    sent, record = played(1.0, SimulatedClock(stop_at=3))
    assert len(sent) == record.played == 3 and record.bag_span_s == pytest.approx(0.15)


PLAY_DONE = re.compile(r"done: (\d+) messages played, ([\d.]+) s of bag time scheduled over ([\d.]+) s at ([\d.]+)x, "
                       r"the last sent at ([\d.]+) s")


@pytest.mark.ros
def test_play_publishes_the_bag_in_order_on_its_schedule():
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import PointCloud2

    from tunnel_bringup.bag_recorder import message_class
    from tunnel_common.node_support import SENSOR_QOS as LIVE_SENSOR_QOS

    rate = 2.0
    with Reader(SAMPLE) as r:  # what the player should play: every message of an installed type
        playable = [c for c in r.connections if message_class(c.msgtype) is not None]
        times = [t for _, t, _ in r.messages(connections=playable)]
    bag_poses = [stamp(m) for _, m in messages(SAMPLE)["/vehicle/pose"]]
    poses: list[int] = []
    clouds: list[PointCloud2] = []
    with RosProbe("play_probe") as probe:
        probe.node.create_subscription(PoseStamped, "/vehicle/pose", lambda m: poses.append(stamp(m)),
                                       LIVE_SENSOR_QOS)
        probe.node.create_subscription(PointCloud2, "/camera/front/points", clouds.append, LIVE_SENSOR_QOS)
        proc = subprocess.Popen([sys.executable, "-m", "tunnel_bringup.cli", "replay", str(SAMPLE), "--play",
                                 "--rate", str(rate)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert probe.spin_until(lambda: proc.poll() is not None, 120)
            probe.spin_for(0.2)
        finally:
            if proc.poll() is None:
                proc.kill()
        _, err = proc.communicate()
    assert proc.returncode == 0, err
    done = PLAY_DONE.search(err)
    assert done, err
    n, bag_span, due_span, at, last_sent = int(done[1]), *(float(x) for x in done.group(2, 3, 4, 5))
    # the player's own record: every message, the bag's time span, scheduled at --rate, never ahead of it
    assert n == len(times) and bag_span == pytest.approx((max(times) - min(times)) * 1e-9, abs=1e-3)
    assert at == rate and due_span == pytest.approx(bag_span / rate, abs=2e-3) and last_sent >= due_span
    # what arrived (best effort: not necessarily all) is the bag's, in the bag's order
    assert poses and set(poses) <= set(bag_poses) and poses == sorted(poses) and len(set(poses)) == len(poses)
    assert clouds and clouds[0].header.frame_id == "front_optical" and clouds[0].width == 128
