"""PerceptionCore on the caller's clock: the rate budget, the merge, frames, heading, step 9's gating."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_yaw
from tunnel_perception.core import BURST, FrameError, PerceptionCore
from tunnel_perception.pipeline import AxisEstimator
from tunnel_perception.rig import make_mount

NS = 1_000_000_000


def pipe_points(n: int = 20000, seed: int = 0) -> np.ndarray:
    """A straight circular pipe (radius 1.2 m) along base_link x, axis through (0, 0.2, -0.1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.3, 5.0, n)
    a = rng.uniform(0, 2 * math.pi, n)
    return np.stack([x, 0.2 + 1.2 * np.cos(a), -0.1 + 1.2 * np.sin(a)], axis=1)


FRONT = make_mount("front", translation=(0.1, 0.0, 0.05))
BODY = pipe_points()
OPTICAL = ((BODY - FRONT.t_base_optical) @ FRONT.R_base_optical).astype(np.float32)  # the same points, seen


def core(**params) -> tuple[PerceptionCore, list[tuple[str, str]]]:
    """A core on one frame at a time (no local map) unless the params say otherwise."""
    warnings: list[tuple[str, str]] = []
    return PerceptionCore({"map_horizon": 0.0, **params}, [FRONT], warn=lambda k, t: warnings.append((k, t))), warnings


def test_a_cloud_in_the_optical_frame_and_the_same_cloud_in_base_link_give_the_same_estimate():
    expected = AxisEstimator().estimate(BODY)
    for points, frame in ((OPTICAL, "front_optical"), (BODY.astype(np.float32), "base_link")):
        c, warnings = core()
        c.on_cloud("front", points, 5 * NS, frame, now=0.0)
        out = c.poll(0.0).output
        assert out is not None and out.result.valid and not warnings
        np.testing.assert_allclose(out.result.g1, expected.g1, atol=1e-3)
        np.testing.assert_allclose(out.result.g2, expected.g2, atol=1e-3)
        assert out.stamp_ns == 5 * NS
        assert out.cycle_s >= out.result.latency_s > 0  # the whole cycle holds steps 2-9


def test_a_cloud_in_another_frame_is_refused_naming_the_parameters():
    c, warnings = core()
    with pytest.raises(FrameError, match=r"front.frame.*front.translation and front.rotation"):
        c.view_of(FRONT, OPTICAL, "lidar_link")
    c.on_cloud("front", OPTICAL, 1 * NS, "lidar_link", now=0.0)
    assert c.poll(0.0).output is None
    assert c.counts.wrong_frame == 1 and warnings and warnings[0][0] == "frame"
    c.on_cloud("front", OPTICAL, 2 * NS, "front_optical", now=0.1)  # the right frame again: estimates resume
    assert c.poll(0.2).output is not None


def test_the_rate_budget_processes_a_burst_then_one_cloud_per_period():
    c, _ = core(rate_hz=2.0)
    done = []
    for i in range(int(BURST)):  # a burst on arrival
        c.on_cloud("front", OPTICAL, i * NS // 10, "front_optical", now=i * 0.01)
        done.append(c.poll(i * 0.01).output)
    assert all(o is not None for o in done)
    c.on_cloud("front", OPTICAL, 3 * NS // 10, "front_optical", now=0.03)
    waiting = c.poll(0.03)
    # tokens: 2 -> 1 (t 0) -> 0.02 (t 0.01, +0.02 refilled) -> 0.06 at t 0.03: the next one in 0.94 / 2 Hz
    assert waiting.output is None and waiting.retry_in == pytest.approx((1 - 0.06) / 2.0)
    c.on_cloud("front", OPTICAL, 4 * NS // 10, "front_optical", now=0.1)  # a newer one takes its place
    later = c.poll(0.03 + waiting.retry_in)
    assert later.output is not None and later.output.stamp_ns == 4 * NS // 10
    assert c.poll(0.6).output is None and c.poll(0.6).retry_in is None  # nothing waits


def test_clouds_older_than_max_age_are_not_merged():
    up = make_mount("up", rotation=(0.0, -1.2, 0.0))
    c = PerceptionCore({"max_age": 0.3, "map_horizon": 0.0}, [FRONT, up])
    c.on_cloud("front", OPTICAL, 10 * NS, "front_optical", now=0.0)
    c.on_cloud("up", OPTICAL, 9 * NS, "up_optical", now=0.0)  # a second older: not merged
    out = c.poll(0.0).output
    assert out is not None and out.stamp_ns == 10 * NS and c.counts.not_merged == 1


def test_heading_from_the_velocity_in_base_link_and_unknown_when_stale():
    c, _ = core(velocity_timeout=0.5)
    assert c.velocity_base(0.0) is None
    c.on_attitude(quat_from_yaw(math.pi / 2), now=0.0)  # facing +y in map
    c.on_velocity((0.0, 1.0, 0.0), now=0.0)  # flying +y: forward in base_link
    np.testing.assert_allclose(c.velocity_base(0.2), [1.0, 0.0, 0.0], atol=1e-12)
    assert c.velocity_base(0.6) is None
    c.on_attitude((0.0, 0.0, 0.0, 0.0), now=0.7)  # refused, the last attitude stays
    assert c._attitude[0] == 0.0


def test_step_9_counts_only_in_the_counting_states_and_terminates_once():
    empty = np.full((10, 3), np.nan, dtype=np.float32)
    c, _ = core(k=3, rate_hz=100.0)
    c.on_mission("TAKEOFF")
    for i in range(5):
        c.on_cloud("front", empty, i * NS // 100, "front_optical", now=i * 0.01)
        out = c.poll(i * 0.01).output
        assert out is not None and not out.counting and not out.terminated_now
    c.on_mission("AUTONOMOUS")
    ended = []
    for i in range(5, 12):
        c.on_cloud("front", empty, i * NS // 100, "front_optical", now=i * 0.01)
        ended.append(c.poll(i * 0.01).output.terminated_now)
    assert ended.count(True) == 1 and ended.index(True) == 2 and c.terminated
    assert c.status(0.2)[:2] == ("WARN", "terminated (step 9)")


def test_a_malformed_cloud_is_counted_and_the_last_good_one_stays():
    c, warnings = core()
    c.on_cloud("front", OPTICAL, NS, "front_optical", now=0.0)
    c.on_malformed("front", "no z field")
    assert c.counts.malformed == 1 and warnings[-1][0] == "malformed"
    assert c.poll(0.0).output is not None


# --- the local map ---------------------------------------------------------------------------------

def camera_view(x: float, radius: float = 1.2, n: int = 60000, seed: int = 0) -> np.ndarray:
    """What a forward D435 (87 x 58 deg) at (x, 0, 0) sees of a pipe of ``radius`` along +x (axis
    through y = z = 0): the wall points inside its field of view within 6 m, in base_link."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(x - 1.0, x + 8.0, n)
    a = rng.uniform(0, 2 * math.pi, n)
    pts = np.stack([u - x, radius * np.cos(a), radius * np.sin(a)], axis=1)
    ahead = pts[:, 0] > 0.05
    yaw = np.abs(np.arctan2(pts[:, 1], pts[:, 0])) < math.radians(43.5)
    pitch = np.abs(np.arctan2(pts[:, 2], pts[:, 0])) < math.radians(29.0)
    near = np.linalg.norm(pts, axis=1) < 6.0
    return pts[ahead & yaw & pitch & near].astype(np.float32)


def fly_pipe(core: PerceptionCore, xs, with_pose: bool = True) -> list:
    """Frames at x along the pipe, 10 Hz, the vehicle level and facing +x."""
    outs = []
    for i, x in enumerate(xs):
        t = 10.0 + 0.1 * i
        if with_pose:
            core.on_pose(t, (x, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), now=t)
        core.on_velocity((1.0, 0.0, 0.0), now=t)
        core.on_cloud("body", camera_view(x, seed=i), int(round(t * NS)), "base_link", now=t)
        outs.append(core.poll(t).output)
    return outs


BODY_CAM = make_mount("body")


def test_the_local_map_completes_the_cross_sections_one_camera_sees():
    one = PerceptionCore({"map_horizon": 0.0}, [BODY_CAM])
    mapped = PerceptionCore({"map_horizon": 6.0, "map_radius": 6.0}, [BODY_CAM])
    xs = np.arange(0.0, 4.0, 0.1)
    single, merged = fly_pipe(one, xs)[-1].result, fly_pipe(mapped, xs)[-1].result
    assert merged.valid and len(mapped.map) > 0 and mapped.counts.unregistered == 0
    off_axis = lambda r: float(np.hypot(r.g1[1], r.g1[2]))  # noqa: E731
    assert off_axis(merged) < 0.08  # the whole ring: its centre is the axis
    # one frame sees only the ring's parts inside the field of view: the centroid is biased
    assert not single.valid or off_axis(single) > 2 * off_axis(merged)


def test_clouds_without_a_pose_are_never_put_in_the_map():
    core = PerceptionCore({"map_horizon": 6.0}, [BODY_CAM], warn=lambda k, t: None)
    outs = fly_pipe(core, np.arange(0.0, 1.0, 0.1), with_pose=False)
    assert len(core.map) == 0 and core.counts.unregistered == 10 and core.counts.one_frame == 10
    assert all(o is not None for o in outs)  # still estimating: one frame at a time


def test_a_pose_jump_clears_the_map_with_a_warning():
    warnings: list[tuple[str, str]] = []
    core = PerceptionCore({"map_horizon": 6.0}, [BODY_CAM], warn=lambda k, t: warnings.append((k, t)))
    fly_pipe(core, np.arange(0.0, 1.0, 0.1))
    assert len(core.map) > 0
    t = 20.0  # 9 s later, 50 m away: a relocalisation, not motion
    core.on_pose(t, (50.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), now=t)
    core.on_cloud("body", camera_view(1.0), int(t * NS), "base_link", now=t)
    core.poll(t)
    assert core.counts.map_clears == 1 and any(k == "jump" and "relocalisation" in m for k, m in warnings)
