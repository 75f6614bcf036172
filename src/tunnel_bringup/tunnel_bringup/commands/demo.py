"""``tunnelnav demo`` (= make demo): the whole stack over real DDS and MAVLink in a simulated tunnel."""

from __future__ import annotations

import argparse
from pathlib import Path

#: Where the bridge publishes a SITL's ground truth for sim_node (``--fcu URL --vision``).
TRUTH_TOPIC = "/sim/fcu_truth"
HELP = "closed-loop flight in a simulated tunnel: five nodes over real DDS, MAVLink over UDP (make demo)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", "-w", help="world to fly (default: lab2, the paper's experiment-2 tunnel)")
    p.add_argument("--config", type=Path, help="profile (default: config/sim.yaml)")
    p.add_argument("--out", type=Path, help="run folder (default: runs/demo-<time>)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NODE.NAME=VALUE",
                   help="override a node parameter (repeatable)")
    p.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--fcu", metavar="URL", help="fly an external autopilot instead of the built-in simulated PX4 "
                   "(PX4 SITL: udpin:127.0.0.1:14540); sim_node then only renders the cameras from its pose")
    p.add_argument("--vision", action="store_true", help="with --fcu, a SITL flown vision-only: the cameras and the "
                   "simulated T265 come from the SITL's ground truth (HIL_STATE_QUATERNION / SIM_STATE), the bridge "
                   "sends the T265 pose to the autopilot (set it up for vision, GPS off: docs/autopilots.md)")


def run(args: argparse.Namespace) -> int:
    import time

    from tunnel_bringup.cli import repo_root
    from tunnel_bringup.orchestrator import run_orchestrator
    from tunnel_bringup.world_overrides import world_overrides

    root = repo_root()
    overrides = list(args.param)
    if args.world:
        # the world's sidecar first: the user's -p win
        overrides = [f"sim_node.world={args.world}", *world_overrides(args.world, (root / "config" / "worlds",)),
                     *overrides]
    if args.no_record:
        overrides.append("tunnelnav.record=false")
    if args.vision and not args.fcu:
        print("tunnelnav demo: --vision needs --fcu URL (a SITL autopilot; the built-in one flies on vision already)")
        return 2
    if args.fcu and args.vision:
        # the SITL's ground truth renders the cameras and drives the simulated T265, which the autopilot fuses
        overrides = ["sim_node.fcu=external", f"sim_node.truth_topic={TRUTH_TOPIC}",
                     f"mavlink_bridge_node.truth_topic={TRUTH_TOPIC}", f"mavlink_bridge_node.fcu_url={args.fcu}",
                     *overrides]
    elif args.fcu:
        # the autopilot's own simulator (or sensors) gives it a position: no simulated T265
        overrides = ["sim_node.fcu=external", "sim_node.vision_topic=", "mavlink_bridge_node.vision_topic=",
                     f"mavlink_bridge_node.fcu_url={args.fcu}", *overrides]
    out = args.out or root / "runs" / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    bag = out / "bag" if args.fcu and args.out else root / "bags" / out.name
    return run_orchestrator(args.config or root / "config" / "sim.yaml", overrides, run_dir=out,
                            bag_dir=bag, root=root, say=lambda m: print(m, flush=True))
