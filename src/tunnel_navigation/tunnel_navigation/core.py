"""The navigation stage without ROS: perception's axis estimates and the vehicle pose in, goals and
law (6) velocities out. navigation_node, ``tunnelnav replay`` and the closed-loop simulator run this
one :class:`NavigationCore`.

Perception reports G1 and the direction toward G2 in ``base_link`` at the cloud's time. Each
estimate is placed in ``map`` with the vehicle pose *at that time* (interpolated from the last
``pose_history`` seconds, so a late cloud is not misplaced by the motion since;
:class:`tunnel_common.poses.PoseHistory`), and law (6) is evaluated there
(:func:`tunnel_navigation.axis_goal.navigation_command`). An estimate whose pose is unknown (older
than the history, or newer than the latest pose by more than ``max_extrapolation``) is dropped and
counted; so is a malformed pose or estimate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.params import Param, ParamSet
from tunnel_common.poses import Pose, PoseHistory
from tunnel_navigation.axis_goal import NavigationCommand, axis_in_map, navigation_command
from tunnel_navigation.law import NAVIGATION_PARAMS

CORE_PARAMS = ParamSet("navigation", tuple(p for p in NAVIGATION_PARAMS if p.name in (
    "v", "delta", "d1", "d2", "r", "beta0", "alpha")), NAVIGATION_PARAMS.relations[:3]).merged(
    ParamSet("navigation core", (
        Param("pose_history", 2.0, "seconds of vehicle poses kept to place estimates at the cloud's time", "s",
              greater_than=0.0),
        Param("max_extrapolation", 0.15, "an estimate newer than the latest pose by more than this is dropped", "s",
              at_least=0.0),
    )),
    name="navigation",
)


@dataclass
class NavigationCounts:
    axes: int = 0
    goals: int = 0
    dropped_no_pose: int = 0
    dropped_malformed: int = 0


def _finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


class NavigationCore:
    """Axis estimates -> goals and velocity commands (module docstring)."""

    def __init__(self, params: Mapping[str, Any]):
        self.p = CORE_PARAMS.validate(dict(params), allow_unknown=True)
        self.poses = PoseHistory(self.p["pose_history"], self.p["max_extrapolation"])
        self.counts = NavigationCounts()
        self.terminated = False
        self.last: NavigationCommand | None = None

    def on_pose(self, stamp: float, position: Sequence[float], quat_xyzw: Sequence[float]) -> bool:
        """A vehicle pose (map); False (counted) when it is not finite or not a unit quaternion."""
        p, q = np.asarray(position, dtype=float), np.asarray(quat_xyzw, dtype=float)
        if not (p.shape == (3,) and q.shape == (4,) and _finite(p, q) and abs(np.linalg.norm(q) - 1) < 1e-2):
            self.counts.dropped_malformed += 1
            return False
        self.poses.add(Pose(float(stamp), p, q))
        return True

    def on_terminated(self, terminated: bool) -> bool:
        """Perception's termination; True the first time (to forward it)."""
        if terminated and not self.terminated:
            self.terminated = True
            return True
        return False

    def on_axis(self, stamp: float, g1_body: Sequence[float], direction_body: Sequence[float]
                ) -> NavigationCommand | None:
        """An axis estimate (G1 and the direction toward G2, base_link at ``stamp``) -> the goal and
        the law (6) velocity in map, or None (dropped, counted)."""
        self.counts.axes += 1
        g1, d = np.asarray(g1_body, dtype=float), np.asarray(direction_body, dtype=float)
        if not (_finite(g1, d) and np.linalg.norm(d) > 0.5):
            self.counts.dropped_malformed += 1
            return None
        pose = self.poses.at(stamp)
        if pose is None:
            self.counts.dropped_no_pose += 1
            return None
        p = self.p
        g1_map, g2_map = axis_in_map(g1, d, pose, p["d2"] - p["d1"])
        try:
            cmd = navigation_command(g1_map, g2_map, pose.position, p["v"], p["r"], p["beta0"], p["delta"])
        except ValueError:
            self.counts.dropped_malformed += 1
            return None
        self.counts.goals += 1
        self.last = cmd
        return cmd

    def status(self) -> tuple[str, str, dict[str, Any]]:
        mode = self.last.mode if self.last else ""
        level = "WARN" if self.terminated else "OK"
        msg = "terminated" if self.terminated else f"following the axis ({mode or 'no estimate yet'})"
        h = self.last.h if self.last else math.nan
        return level, msg, {**self.counts.__dict__, "mode": mode or "none", "h": h}
