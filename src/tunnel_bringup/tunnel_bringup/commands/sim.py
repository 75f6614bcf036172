"""``tunnelnav sim``: fly a simulated tunnel (Table I scenario a-g or a world file)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from tunnel_common.params import parse_assignments
from tunnel_sim.run import FLIGHT_MODELS, SimRequest, run_sim, sim_param_set
from tunnel_sim.worlds import SCENARIOS

HELP = ("fly a simulated tunnel (Table I scenario a-g, a lab or procedural world, or a .ply/.pcd/.npy file) "
        "and write outputs")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", "-w", help="scenario a-g (Table I), lab1-lab3, a procedural world (t_junction, duct, "
                   "chamber, ...: --list-worlds) or a world file .ply/.pcd/.npy")
    p.add_argument("--model", default="kinematic", choices=sorted(FLIGHT_MODELS),
                   help="vehicle model (default: kinematic, Section 4)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter (repeatable); see --list-params")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "Z"), help="start position (world frame, m)")
    p.add_argument("--heading", nargs=3, type=float, metavar=("X", "Y", "Z"), help="initial heading V0 direction")
    p.add_argument("--duration", type=float, help="maximum simulated time, s (default: per world)")
    p.add_argument("--noise", type=float, help="Gaussian sensing noise sigma, m (default: per world; g: 0.15)")
    p.add_argument("--out", type=Path, help="output folder (default: runs/sim-<world>-<time>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.add_argument("--list-worlds", action="store_true", help="list the built-in worlds and exit")
    p.add_argument("--list-params", action="store_true", help="list the parameters of --model and exit")


def run(args: argparse.Namespace) -> int:
    if args.list_worlds:
        from tunnel_sim.lab_worlds import LAB_TUNNELS
        from tunnel_sim.procedural import NAMED_WORLDS

        for name, sc in SCENARIOS.items():
            params = ", ".join(f"{k}={v:.3g}" for k, v in sc.params.items())
            print(f"{name:5s} {sc.description:45s} Table I: {params}")
        for name, lab in LAB_TUNNELS.items():
            print(f"{name:5s} {lab.description}")
        for name, spec in NAMED_WORLDS.items():
            print(f"{name:15s} {_named_world_text(spec.family, spec.seed, spec.overrides)} (docs/worlds.md)")
        return 0
    if args.list_params:
        for prm in sim_param_set(args.model):
            bounds = prm.bounds_text()
            unit = f" [{prm.unit}]" if prm.unit else ""
            print(f"{prm.name:20s} default {prm.default!s:10.10s} {bounds:22s} {prm.description}{unit}")
        return 0
    if not args.world:
        from tunnel_common.errors import InputError

        raise InputError("--world is required (a-g, lab1-lab3, a procedural world or a .ply/.pcd/.npy file; "
                         "see --list-worlds)")
    from tunnel_bringup.cli import repo_root

    out = args.out or repo_root() / "runs" / f"sim-{Path(args.world).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    req = SimRequest(world=args.world, model=args.model, params=parse_assignments(args.param),
                     start=args.start, heading=args.heading, duration=args.duration, noise=args.noise,
                     out=out, plots=not args.no_plots)
    summary = run_sim(req, config_dirs=(repo_root() / "config" / "worlds",))
    if args.json:
        json.dump(json.loads((Path(out) / "summary.json").read_text()), sys.stdout, indent=2)
        print()
    else:
        print(f"outputs in {out}")
    return 0 if not summary["collided"] else 1


def _named_world_text(family: str, seed: int, o: dict[str, Any]) -> str:
    """One line for a procedural world of NAMED_WORLDS, from its family and fixed overrides (no build)."""
    what = {"junction": f"{o.get('kind', '')}-junction", "clutter": f"{o.get('items', 'clutter')} (clutter)",
            "chamber": "drift into a chamber"}.get(family, family)
    size = f"{o['width']:g} m wide" if "width" in o else ""
    profile = {"arch": "arched", "rect": "rectangular"}.get(o.get("profile", ""), o.get("profile", ""))
    return ", ".join(x for x in (f"procedural {what}", profile, size, f"seed {seed}") if x)
