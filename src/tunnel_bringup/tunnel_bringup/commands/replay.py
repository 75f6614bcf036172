"""``tunnelnav replay BAG``: perception + navigation offline on a recorded bag, or ``--play`` it
onto the live graph (see :mod:`tunnel_bringup.replay` and :mod:`tunnel_bringup.bag_player`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tunnel_common.errors import InputError
from tunnel_common.params import parse_assignments

HELP = "run perception and navigation offline on a ROS 2 bag (mcap/sqlite3) into a new bag, or --play it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="a bag folder (metadata.yaml), a .mcap or a .db3 file")
    p.add_argument("--out", type=Path, help="output bag folder (default: BAG_replay next to BAG)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME=VALUE",
                   help="override a perception_node / navigation_node parameter (repeatable)")
    p.add_argument("--rig", help="camera rig file or name in config/rigs (overrides the bag's camera transforms)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output bag")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="output storage (default mcap)")
    p.add_argument("--outputs-only", action="store_true",
                   help="write only the replay's topics, not copies of the input's (faster for big clouds)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--play", action="store_true", help="publish the bag's messages onto the live ROS 2 graph "
                   "with their original timing instead of replaying offline")
    p.add_argument("--rate", type=float, default=1.0, help="--play speed factor (default 1.0)")


def run(args: argparse.Namespace) -> int:
    if args.play:
        if not args.rate > 0:
            raise InputError(f"--rate must be > 0, got {args.rate:g}")
        from tunnel_bringup.bag_player import play_bag

        return play_bag(args.bag, rate=args.rate, progress=not args.no_progress)
    if args.rate != 1.0:
        raise InputError("--rate applies to --play only")
    from tunnel_bringup.cli import repo_root
    from tunnel_bringup.replay import replay_bag
    from tunnel_perception.rig import load_rig

    rig = None
    if args.rig:
        rig = load_rig(args.rig, search_dirs=(repo_root() / "config" / "rigs", Path("config") / "rigs"))
    summary = replay_bag(args.bag, args.out, parse_assignments(args.param), rig, overwrite=args.overwrite,
                         storage=args.storage, progress=not args.no_progress, copy_inputs=not args.outputs_only)
    print(summary.line(), flush=True)
    if summary.recording_interrupted:
        print(f"tunnelnav replay: {args.bag}: the recorder was killed while recording it "
              "(its last open segment, at most segment_s seconds, is missing)", file=sys.stderr)
    if summary.error is not None:
        print(f"tunnelnav replay: {args.bag}: {summary.error}", file=sys.stderr)
        return 2
    if summary.interrupted:
        print("tunnelnav replay: interrupted; the output bag is closed and holds the part replayed", file=sys.stderr)
        return 130
    return 0
