"""Visual odometry -> the FCU's EKF (paper Section 6: the T265 pose fused by PX4's EKF2).

A vision pose (PoseStamped: base_link in map, ENU/FLU) goes out as ODOMETRY (default) or
VISION_POSITION_ESTIMATE, in NED/FRD, at most ``rate`` Hz (PX4 wants 30-50 Hz: a faster camera is
decimated, a slower one forwarded as it comes). ODOMETRY uses frame_id MAV_FRAME_LOCAL_FRD (PX4:
"vision frame, heading not aligned with north"; EKF2 estimates the yaw offset when EKF2_EV_CTRL
fuses vision yaw) and child_frame_id MAV_FRAME_BODY_FRD, with unknown (NaN) velocities. The pose
covariance is diagonal from the standard-deviation parameters (position in map ENU, rotation about
base_link FLU axes), rotated into NED/FRD. ``time_usec`` is on our (ROS) clock: PX4 maps it into its
own time with the TIMESYNC exchange the bridge answers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tunnel_common.geometry import rpy_from_quat
from tunnel_mavlink_bridge.frames import (
    attitude_enu_flu_to_ned_frd,
    covariance_urt,
    enu_to_ned,
    pose_covariance_enu_flu_to_ned_frd,
    xyzw_to_wxyz,
)
from tunnel_mavlink_bridge.wire import mavlink

VISION_MESSAGES = ("odometry", "vision_position_estimate")
RATE_TOLERANCE = 0.9  # forward when 90 % of a period has passed: a camera at exactly `rate` is not halved


class VisionForwarder:
    """Rate-limits and encodes vision poses (see the module docstring)."""

    def __init__(self, rate_hz: float = 30.0, position_std: Sequence[float] = (0.05, 0.05, 0.05),
                 angle_std: Sequence[float] = (0.05, 0.05, 0.05), message: str = "odometry"):
        if message not in VISION_MESSAGES:
            raise ValueError(f"vision message must be one of {VISION_MESSAGES}")
        self.message = message
        self._min_interval = RATE_TOLERANCE / rate_hz
        cov = np.diag([*(float(s) ** 2 for s in position_std), *(float(s) ** 2 for s in angle_std)])
        self.pose_covariance = covariance_urt(pose_covariance_enu_flu_to_ned_frd(cov))
        self._last = -math.inf
        self.forwarded = 0
        self.decimated = 0
        self.reset_counter = 0

    def encode(self, position_enu: Sequence[float], q_enu_flu: Sequence[float], stamp_us: int,
               now: float) -> Any | None:
        """The MAVLink message for this pose, or None when it falls inside the rate limit.
        Raises ValueError for a non-finite pose."""
        p = np.asarray(position_enu, dtype=float).reshape(3)
        q = np.asarray(q_enu_flu, dtype=float).reshape(4)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))) or np.linalg.norm(q) < 0.5:
            raise ValueError("non-finite or degenerate vision pose")
        if now - self._last < self._min_interval:
            self.decimated += 1
            return None
        self._last = now
        self.forwarded += 1
        p_ned = [float(x) for x in enu_to_ned(p)]
        q_ned = attitude_enu_flu_to_ned_frd(q / np.linalg.norm(q))
        if self.message == "odometry":
            nan6 = [math.nan] + [0.0] * 20
            return mavlink.MAVLink_odometry_message(
                int(stamp_us), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, *p_ned,
                [float(x) for x in xyzw_to_wxyz(q_ned)], math.nan, math.nan, math.nan, math.nan, math.nan, math.nan,
                self.pose_covariance, nan6, self.reset_counter, mavlink.MAV_ESTIMATOR_TYPE_VIO, 0)
        roll, pitch, yaw = rpy_from_quat(q_ned)
        return mavlink.MAVLink_vision_position_estimate_message(int(stamp_us), *p_ned, roll, pitch, yaw,
                                                                self.pose_covariance, self.reset_counter)
