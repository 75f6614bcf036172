"""Vision only, as in a tunnel: GPS off on both SITLs, the bridge sends the simulated T265 (the SITL's own
ground truth + drift + noise, `demo --fcu URL --vision`) as ODOMETRY with its velocity, and the autopilot's
estimate follows it.

Parameter names checked in the built sources: PX4 ekf2 params_external_vision.yaml (EKF2_EV_CTRL bits 0
horizontal position, 1 vertical position, 2 velocity, 3 yaw; EKF2_EVP_NOISE / EVV_NOISE / EVA_NOISE, the
floors under the message's variances, set to the bridge's vision_*_std), params_gnss.yaml
(EKF2_GPS_CTRL), module.yaml (EKF2_HGT_REF 3 = Vision), sensor_gps_sim (SIM_GPS_USED: 0 satellites);
ArduPilot AP_GPS.cpp (GPS1_TYPE), AP_NavEKF_Source.cpp (EK3_SRC1_POSXY/VELXY/POSZ/YAW 6 = ExternalNav),
AP_VisualOdom.cpp (VISO_TYPE 1 = MAVLink), system_params.c (SYS_HAS_GPS), params_magnetometer.yaml
(EKF2_MAG_TYPE 5 = None: yaw from vision). PX4's are set at boot (PX4_PARAM_<name>, applied by its rcS);
ArduCopter's come in a --defaults file."""

from __future__ import annotations

import pytest
from sitl_support import VISION, estimate_error, flight_figures

from tunnelnav_testing import bag_statuses

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: The autopilot's estimate against the truth its vision came from: a fused estimate stays within a few
#: decimetres (measured: docs/autopilots.md); dead reckoning without the vision drifts metres in a flight.
ESTIMATE_RMS_M = 0.3
ESTIMATE_MAX_M = 1.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_vision_only_the_autopilot_follows_our_pose_through_the_tunnel(tmp_path, sitl, autopilot):
    ap = sitl(autopilot, VISION[autopilot], ready=False)
    # ArduCopter's arming checks ("Gyros inconsistent" while its IMUs settle) outlast control_node's 10 s of
    # arming when the vision pose makes the stack ready within seconds of boot: it keeps asking for 60 s
    demo = ap.demo(tmp_path / "vision", "control_node.arming_timeout=60", world="lab2", vision=True)
    code = demo.finish(timeout=420)
    out = demo.output()
    assert code == 0 and "mission complete: landed, disarmed" in out, \
        out + f"\n--- {autopilot}:\n" + ap.log.read_text(errors="replace")[-3000:]
    bridge = bag_statuses(demo.run_dir / "bag", "/mavlink_bridge_node/status")[-1]
    assert int(bridge["vision_forwarded"]) > 100 and int(bridge["truth_received"]) > 100, bridge
    rms, largest = estimate_error(demo.run_dir / "bag")
    figures = flight_figures(f"{autopilot}-vision", "lab2", demo)
    print(figures.line(), f"estimate-truth horizontal RMS {rms:.3f} m, max {largest:.3f} m")
    assert rms < ESTIMATE_RMS_M and largest < ESTIMATE_MAX_M, (rms, largest)
    assert not figures.collided and figures.clearance_m >= figures.d_safe_m, figures.line()
