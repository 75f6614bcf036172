"""The documented failsafes (README "Failsafes", docs/mavlink.md#failsafes) on real PX4 and ArduCopter SITL.

- the autopilot killed in flight (SIGKILL: the link lost, as a cut cable): the bridge reports the link
  lost, control_node stops commanding, and after ``link_lost_grace`` the run ends with exit 5;
- a stale pose (PX4: its LOCAL_POSITION_NED stream stopped from its own shell, the link and the other
  streams up): control_node's FAILSAFE_LAND asks the autopilot to land, it lands and disarms, exit 1;
- arming refused (ArduCopter: a battery below ``BATT_ARM_VOLT``, AP_BattMonitor_Params.cpp): the autopilot
  says why ("PreArm: Battery 1 below minimum arming voltage"), the mission never takes off, exit 5 with
  the reason. PX4 v1.16 refused nothing the stack could see: with ``COM_ARM_BAT_MIN`` 0.999 its checks
  log "Low battery" and the arm command is accepted; with GPS off and EKF2 on vision and no vision, the
  arm request before OFFBOARD is denied and the one in OFFBOARD (attitude: no position needed) accepted
  (docs/autopilots.md)."""

from __future__ import annotations

import re
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_an_autopilot_killed_in_flight_is_a_lost_link_and_the_run_exits_5(tmp_path, sitl, autopilot):
    ap = sitl(autopilot)
    demo = ap.demo(tmp_path / "killed", "tunnelnav.link_lost_grace=3")
    demo.wait_for("mission AUTONOMOUS", timeout=240)
    time.sleep(1.0)
    ap.kill()
    demo.wait_for("FCU link lost", timeout=60)
    code = demo.finish(timeout=120)
    out = demo.output()
    bridge_log = (demo.run_dir / "logs" / "mavlink_bridge_node.log").read_text()
    # UDP (PX4): the silence; TCP (ArduCopter): the connection reset or closed
    lost = re.search(r"link LOST: (no message from the FCU for [0-9.]+ s|port failed: )", bridge_log)
    assert lost, bridge_log[-3000:]
    assert code == 5, out
    assert "FCU link lost in flight for 3 s: the autopilot's own offboard-loss failsafe" in out, out
    phases = demo.phases()
    assert phases.index("AUTONOMOUS") < len(phases) - 1, phases  # control_node noticed


def test_a_stale_pose_lands_px4_through_the_failsafe(tmp_path, sitl):
    ap = sitl("px4")
    demo = ap.demo(tmp_path / "stale", "control_node.pose_timeout=1.0")
    demo.wait_for("mission AUTONOMOUS", timeout=240)
    time.sleep(1.0)
    ap.px4_shell("mavlink", "stream", "-u", "14580", "-s", "LOCAL_POSITION_NED", "-r", "0")
    code = demo.finish(timeout=180)
    out = demo.output()
    phases = demo.phases()
    assert "FAILSAFE_LAND" in phases, (phases, out)
    assert phases[-1] == "LANDED", phases
    assert code == 1 and "mission complete: landed, disarmed" in out, out


#: A battery below the arming minimum (ArduPilot SITL's reads ~12.6 V).
LOW_BATTERY = {"BATT_ARM_VOLT": 20.0}


def test_arming_refused_stops_the_run_with_the_autopilots_reason(tmp_path, sitl):
    ap = sitl("ardupilot", LOW_BATTERY, ready=False)
    demo = ap.demo(tmp_path / "refused", "control_node.arming_timeout=8")
    code = demo.finish(timeout=300)
    out = demo.output()
    assert code == 5, out
    assert "the flight controller did not arm" in out and "bat" in out.lower(), out
    assert "TAKEOFF" not in demo.phases(), demo.phases()
