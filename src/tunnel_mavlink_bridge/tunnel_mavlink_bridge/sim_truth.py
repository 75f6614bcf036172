"""A SITL autopilot's own ground truth (not its estimate), as a pose in a local ENU frame.

SITL only: PX4's SIH streams HIL_STATE_QUATERNION from its ground-truth topics
(``vehicle_{attitude,local_position,global_position}_groundtruth``, PX4 mavlink
streams/HIL_STATE_QUATERNION.hpp) when asked with SET_MESSAGE_INTERVAL; ArduPilot SITL streams
SIM_STATE, the simulator's state (GCS_Common.cpp MSG_SIM_STATE). Both give the true attitude
(FRD in NED, [w, x, y, z]) and the true WGS-84 position; a real vehicle sends neither.

With GPS off the autopilot's local frame is the one of the vision poses it is sent, so the truth
frame here is anchored at the first fix: ENU metres from it (x east, y north, z up), a local
tangent plane (the error of the flat-earth step is below 1 mm over the few hundred metres of a
tunnel flight). ``tunnelnav demo --fcu URL --vision`` renders the cameras from this pose and
derives the simulated visual odometry from it (sim_node), which the bridge sends to the autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_mavlink_bridge.frames import mavlink_attitude_to_ros
from tunnel_mavlink_bridge.wire import mavlink

#: The ground-truth message of each SITL: autopilot name -> MAVLink message id.
TRUTH_MESSAGES = {"px4": mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, "ardupilot": mavlink.MAVLINK_MSG_ID_SIM_STATE}
#: WGS-84 equatorial radius and flattening (the local tangent plane's radii of curvature).
EARTH_A = 6378137.0
EARTH_F = 1.0 / 298.257223563


@dataclass(frozen=True)
class TruePose:
    """The simulator's true pose of base_link: position ENU from the first fix (m), velocity ENU
    (m/s), attitude FLU-in-ENU [x, y, z, w]."""

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray


def geodetic_to_local_enu(lat_deg: float, lon_deg: float, alt_m: float,
                          origin: tuple[float, float, float]) -> np.ndarray:
    """ENU metres of (lat, lon, alt) from ``origin`` on the tangent plane at the origin (WGS-84 radii)."""
    lat0 = math.radians(origin[0])
    e2 = EARTH_F * (2.0 - EARTH_F)
    s = math.sin(lat0)
    w = math.sqrt(1.0 - e2 * s * s)
    meridian = EARTH_A * (1.0 - e2) / w ** 3  # north-south radius of curvature
    normal = EARTH_A / w  # east-west
    north = math.radians(lat_deg - origin[0]) * meridian
    east = math.radians(lon_deg - origin[1]) * normal * math.cos(lat0)
    return np.array([east, north, alt_m - origin[2]])


class SimTruthDecoder:
    """HIL_STATE_QUATERNION / SIM_STATE -> :class:`TruePose` (None for other messages or bad values)."""

    def __init__(self) -> None:
        self.origin: tuple[float, float, float] | None = None
        self.received = 0

    def handle(self, msg: Any) -> TruePose | None:
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            q_wxyz = list(msg.attitude_quaternion)
            lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
            v_ned = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
        elif kind == "SIM_STATE":
            q_wxyz = [msg.q1, msg.q2, msg.q3, msg.q4]
            lat_int, lon_int = getattr(msg, "lat_int", 0), getattr(msg, "lon_int", 0)
            # the int fields (degE7) when present; ArduPilot fills the float ones with degE7 too, against
            # the spec's degrees, and a float32 of degE7 is metres coarse
            lat, lon = (lat_int * 1e-7, lon_int * 1e-7) if lat_int or lon_int else (msg.lat, msg.lon)
            if abs(lat) > 90.0 or abs(lon) > 180.0:
                lat, lon = lat * 1e-7, lon * 1e-7
            alt, v_ned = msg.alt, (msg.vn, msg.ve, msg.vd)
        else:
            return None
        q = np.asarray(q_wxyz, dtype=float)
        values = np.array([*q, lat, lon, alt, *v_ned], dtype=float)
        if not np.all(np.isfinite(values)) or np.linalg.norm(q) < 0.5 or (lat == 0.0 and lon == 0.0):
            return None
        if self.origin is None:
            self.origin = (lat, lon, alt)
        self.received += 1
        return TruePose(geodetic_to_local_enu(lat, lon, alt, self.origin),
                        np.array([v_ned[1], v_ned[0], -v_ned[2]]), mavlink_attitude_to_ros(q))
