"""perception_node and navigation_node of the ROS graph, in the closed-loop simulation's time.

The same cores the nodes run (:class:`tunnel_perception.core.PerceptionCore`,
:class:`tunnel_navigation.core.NavigationCore`) are fed what the nodes would get -- every camera's
cloud in its optical frame, the vehicle velocity and attitude, the mission state, the pose -- and
their estimates reach the controller ``latency`` seconds after the frame, stamped with the frame
time, as the graph delivers them. A cloud that finds perception's rate budget empty is processed
when its token comes (the core says when), as perception_node's one-shot timer does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_navigation.axis_goal import NavigationCommand
from tunnel_navigation.core import NavigationCore
from tunnel_perception.core import PerceptionCore, PerceptionOutput, axis_direction
from tunnel_perception.rig import CameraMount

NS = 1_000_000_000


@dataclass(frozen=True)
class Delivery:
    """An estimate as the controller receives it: perception's output and navigation's command
    (None when the estimate was invalid or could not be placed)."""

    output: PerceptionOutput
    command: NavigationCommand | None

    @property
    def stamp(self) -> float:
        return self.output.stamp_ns / NS


@dataclass
class StackStats:
    frames: int = 0
    valid: int = 0
    adjusted: int = 0
    free_space: int = 0  # estimates on the free-space path round clutter
    terminations: int = 0
    latency_s: list[float] = field(default_factory=list)  # steps 2-9 of each estimate
    cycle_s: list[float] = field(default_factory=list)  # each whole perception cycle (map, sizing, junctions too)
    route_events: list[tuple[float, str]] = field(default_factory=list)  # (t, the junction state, when it changed)
    termination: str = ""  # why perception terminated (first time)


class SimulatedStack:
    """Perception (robust, or simple after a hold when asked) and navigation on simulated time."""

    def __init__(self, perception: Mapping[str, Any], navigation: Mapping[str, Any],
                 mounts: Sequence[CameraMount], latency: float):
        self.robust = PerceptionCore(perception, mounts)
        self.simple: PerceptionCore | None = None
        self._simple_params = {**perception, "algorithm": "simple"}
        self._mounts = tuple(mounts)
        self.perception = self.robust
        self.navigation = NavigationCore(navigation)
        self.latency = latency
        self.stats = StackStats()
        self._next_poll: float | None = None
        self._pending: list[tuple[float, Delivery]] = []
        self._mission: str | None = None

    def use_simple(self) -> None:
        """Continue with the simple algorithm (the paper's suggestion after a hover-and-rotate)."""
        if self.simple is None:
            self.simple = PerceptionCore(self._simple_params, self._mounts)
            if self._mission is not None:
                self.simple.on_mission(self._mission)
        self.perception = self.simple

    def on_mission(self, state: str) -> None:
        self._mission = state
        for core in (self.robust, self.simple):
            if core is not None:
                core.on_mission(state)

    def on_pose(self, t: float, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """/vehicle/pose, stamped t: navigation's and perception's pose histories."""
        self.navigation.on_pose(t, position, quat_xyzw)
        for core in (self.robust, self.simple):
            if core is not None:
                core.on_pose(t, position, quat_xyzw, t)

    def on_frame(self, t: float, frames: Sequence[tuple[CameraMount, np.ndarray]], velocity_map: np.ndarray,
                 quat_xyzw: np.ndarray) -> None:
        """A camera frame at t: every camera's cloud (optical frame), the velocity and attitude."""
        core = self.perception
        core.on_velocity(velocity_map, t)
        for mount, img in frames:
            core.on_cloud(mount.name, img, int(round(t * NS)), mount.frame, t)
        self._poll(t)

    def due(self, t: float) -> list[Delivery]:
        """The estimates that reach the controller by t (a waiting cloud is processed first)."""
        if self._next_poll is not None and t >= self._next_poll - 1e-9:
            self._poll(t)
        out = []
        while self._pending and self._pending[0][0] <= t + 1e-9:
            out.append(self._pending.pop(0)[1])
        return out

    def _poll(self, t: float) -> None:
        poll = self.perception.poll(t)
        self._next_poll = None if poll.retry_in is None else t + poll.retry_in
        po = poll.output
        if po is None:
            return
        r, st = po.result, self.stats
        st.frames += 1
        st.valid += int(r.valid)
        st.adjusted += int(r.mode == "adjusted")
        st.free_space += int(r.free_space)
        st.terminations += int(po.terminated)
        st.latency_s.append(r.latency_s)
        st.cycle_s.append(po.cycle_s)
        if po.route is not None and (not st.route_events or st.route_events[-1][1] != po.route.describe()):
            st.route_events.append((t, po.route.describe()))
        if po.terminated_now:
            st.termination = po.reason
        cmd = self.navigation.on_axis(po.stamp_ns / NS, r.g1, axis_direction(r.g1, r.g2)) if r.valid else None
        self._pending.append((po.stamp_ns / NS + self.latency, Delivery(po, cmd)))
