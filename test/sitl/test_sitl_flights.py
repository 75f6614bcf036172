"""`tunnelnav demo --fcu URL --vision` through the lab tunnels and a Table I world on real PX4 and ArduCopter SITL.

Vision only, as in a tunnel: GPS off, the autopilot's EKF on the simulated T265, the cameras rendered from
the SITL's ground truth (with its simulated GPS on, PX4's estimate strays 0.1-0.3 m and the walls, rendered
from it, move with it: docs/autopilots.md). Each flight: the whole mission (every phase, no failsafe),
never closer to a wall than ``d_safe``;
its clearance, axis RMS, setpoint rate and hover-thrust estimate go to results.jsonl in the SITL
folder (docs/autopilots.md has the numbers and how they compare with ``tunnelnav sim --model quadrotor``)."""

from __future__ import annotations

import pytest
from sitl_support import VISION, WORLDS, flight_figures

pytestmark = [pytest.mark.ros, pytest.mark.slow]

MISSION = ("PREFLIGHT", "ARMING", "TAKEOFF", "AUTONOMOUS", "TERMINATING", "LANDING", "LANDED")


@pytest.mark.parametrize("world", WORLDS)
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_real_autopilot_flies_the_tunnel_clear_of_its_walls(tmp_path, sitl, autopilot, world):
    ap = sitl(autopilot, VISION[autopilot], ready=False)
    # ArduCopter's IMUs settle after the vision pose has made the stack ready: arming may take 60 s
    demo = ap.demo(tmp_path / "out", "control_node.arming_timeout=60", world=world, vision=True)
    code = demo.finish(timeout=420)
    out = demo.output()
    assert code == 0, out + f"\n--- {autopilot}:\n" + ap.log.read_text(errors="replace")[-3000:]
    assert "mission complete: landed, disarmed" in out, out
    figures = flight_figures(autopilot, world, demo)
    print(figures.line())
    for state in MISSION:
        assert state in figures.phases, figures.line()
    assert "FAILSAFE_LAND" not in figures.phases, figures.line()
    assert not figures.collided, figures.line()
    assert figures.clearance_m >= figures.d_safe_m, figures.line()
