"""Visual odometry -> the FCU's EKF (paper Section 6: the T265 pose fused by PX4's EKF2).

A vision pose (PoseStamped: base_link in map, ENU/FLU) goes out as ODOMETRY (default) or
VISION_POSITION_ESTIMATE, in NED/FRD, at most ``rate`` Hz on average (PX4 wants 30-50 Hz: a faster
camera is decimated, a slower one forwarded as it comes). The rate is kept by the poses' own stamps
with a credit of :data:`RATE_BURST` periods: a camera at ``rate`` whose poses come unevenly (an
executor busy with other callbacks delivers them in bunches) loses none of them; a pose not newer
than the last one is dropped. ODOMETRY uses frame_id MAV_FRAME_LOCAL_FRD (PX4:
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

from tunnel_common.geometry import quat_to_matrix, rpy_from_quat
from tunnel_mavlink_bridge.frames import (
    attitude_enu_flu_to_ned_frd,
    covariance_urt,
    enu_to_ned,
    pose_covariance_enu_flu_to_ned_frd,
    xyzw_to_wxyz,
)
from tunnel_mavlink_bridge.wire import mavlink

VISION_MESSAGES = ("odometry", "vision_position_estimate")
#: What the vision topic carries: a pose (geometry_msgs/PoseStamped) or a VIO's nav_msgs/Odometry.
VISION_TYPES = ("pose", "odometry")
#: Periods of credit the rate limit keeps. Measured on the simulated T265 at 30 Hz behind a busy executor:
#: stamp intervals 7.5-71 ms (5-95 %); "at least 0.9 periods since the last one" forwarded 19 Hz of them.
RATE_BURST = 2.0
#: A stamp this far behind the last one is a restarted clock (a replay, a VIO reset): start the count again.
CLOCK_RESTART_US = 1_000_000


class VisionForwarder:
    """Rate-limits and encodes vision poses (see the module docstring)."""

    def __init__(self, rate_hz: float = 30.0, position_std: Sequence[float] = (0.05, 0.05, 0.05),
                 angle_std: Sequence[float] = (0.05, 0.05, 0.05), message: str = "odometry",
                 velocity_std: float = 0.05):
        if message not in VISION_MESSAGES:
            raise ValueError(f"vision message must be one of {VISION_MESSAGES}")
        self.message = message
        self._period_us = 1e6 / rate_hz
        self._credit = RATE_BURST
        self._last_stamp_us: int | None = None
        cov = np.diag([*(float(s) ** 2 for s in position_std), *(float(s) ** 2 for s in angle_std)])
        self.pose_covariance = covariance_urt(pose_covariance_enu_flu_to_ned_frd(cov))
        # isotropic, so the same in any frame; the angular rates are not sent (unknown)
        self.velocity_covariance = covariance_urt(np.diag([float(velocity_std) ** 2] * 3 + [math.nan] * 3))
        self.forwarded = 0
        self.decimated = 0
        self.stale = 0
        self.reset_counter = 0

    def _admit(self, stamp_us: int) -> bool:
        """The rate limit: one period of credit earned per period of stamps, at most RATE_BURST kept."""
        last = self._last_stamp_us
        if last is not None and last - CLOCK_RESTART_US < stamp_us <= last:
            self.stale += 1
            return False
        if last is None or stamp_us < last:
            self._credit = RATE_BURST
        else:
            self._credit = min(RATE_BURST, self._credit + (stamp_us - last) / self._period_us)
        self._last_stamp_us = stamp_us
        if self._credit < 1.0:
            self.decimated += 1
            return False
        self._credit -= 1.0
        return True

    def encode(self, position_enu: Sequence[float], q_enu_flu: Sequence[float], stamp_us: int,
               velocity_enu: Sequence[float] | None = None) -> Any | None:
        """The MAVLink message for this pose (``stamp_us``: its capture time, microseconds; ``velocity_enu``:
        the odometry's velocity in map, sent by ODOMETRY only), or None when the rate limit holds it
        back or it is not newer than the last one. Raises ValueError for a non-finite pose."""
        p = np.asarray(position_enu, dtype=float).reshape(3)
        q = np.asarray(q_enu_flu, dtype=float).reshape(4)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))) or np.linalg.norm(q) < 0.5:
            raise ValueError("non-finite or degenerate vision pose")
        v = None if velocity_enu is None else np.asarray(velocity_enu, dtype=float).reshape(3)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError("non-finite vision velocity")
        if not self._admit(int(stamp_us)):
            return None
        self.forwarded += 1
        p_ned = [float(x) for x in enu_to_ned(p)]
        q_ned = attitude_enu_flu_to_ned_frd(q / np.linalg.norm(q))
        if self.message == "odometry":
            if v is None:
                v_frd, v_cov = [math.nan] * 3, [math.nan] + [0.0] * 20
            else:  # body FRD (child_frame_id), as a VIO reports it
                v_frd = [float(x) for x in quat_to_matrix(q_ned).T @ enu_to_ned(v)]
                v_cov = self.velocity_covariance
            return mavlink.MAVLink_odometry_message(
                int(stamp_us), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, *p_ned,
                [float(x) for x in xyzw_to_wxyz(q_ned)], *v_frd, math.nan, math.nan, math.nan,
                self.pose_covariance, v_cov, self.reset_counter, mavlink.MAV_ESTIMATOR_TYPE_VIO, 0)
        roll, pitch, yaw = rpy_from_quat(q_ned)
        return mavlink.MAVLink_vision_position_estimate_message(int(stamp_us), *p_ned, roll, pitch, yaw,
                                                                self.pose_covariance, self.reset_counter)
