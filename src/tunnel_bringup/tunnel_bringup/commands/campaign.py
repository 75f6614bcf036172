"""``tunnelnav campaign``: a validation campaign, many closed-loop flights in seeded procedural
tunnels on Ray, on this machine or a cluster (docs/campaigns.md).

The plan (:mod:`tunnel_bringup.campaign_plan`) is checked before Ray starts, so bad input costs
no start-up; Ray, the simulator and matplotlib are imported inside ``run``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = ("fly a validation campaign: N seeded procedural tunnels (pipes, drifts, junctions, clutter, chambers), "
        "on Ray, locally or on a cluster; results.csv, summary.json, plots, the failures")

DEFAULT_TIMEOUT_S = 900.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", "-n", type=int, default=20, help="number of tunnels (default 20); each is flown once "
                   "in every cell of the --sweep grid")
    p.add_argument("--families", default=None, metavar="LIST",
                   help="comma-separated families: pipe, drift, junction, clutter, chamber (default: all)")
    p.add_argument("--model", default="kinematic", choices=("kinematic", "quadrotor"),
                   help="vehicle model of tunnelnav sim (default: kinematic)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME=VALUE",
                   help="fixed for every flight: a sim parameter (sim --list-params), noise=SIGMA or "
                   "world.NAME=VALUE (a family's geometry); repeatable")
    p.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="a grid axis over the same names as --param (repeatable: the grid is their product)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed: the tunnels and sensing noise (default 0)")
    p.add_argument("--duration", type=float, default=None,
                   help="maximum simulated seconds a flight (default: 2 x the route at cruise speed + 20 s)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", "-k", type=int, default=None,
                       help="flights at a time on a local Ray (default: all cores)")
    where.add_argument("--address", default=None, metavar="ADDR",
                       help="run on the existing Ray cluster at ADDR (HOST:PORT, ray://HOST:PORT or auto)")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                   help=f"wall seconds after which a flight is hung (retried once; default {DEFAULT_TIMEOUT_S:g})")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/campaign-<time>)")
    p.add_argument("--resume", action="store_true", help="finish the campaign in --out: recorded runs are not "
                   "flown again")
    p.add_argument("--report", action="store_true", help="only write summary.json, the plots and the table of the "
                   "rows --out holds so far (fly nothing; the campaign may still be running)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def run(args: argparse.Namespace) -> int:
    from tunnel_bringup.campaign_plan import make_spec, plan_runs
    from tunnel_bringup.campaign_results import CampaignFolder
    from tunnel_bringup.cli import repo_root
    from tunnel_common.errors import InputError

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be a positive integer, got {args.workers}")
    if not args.timeout > 0:
        raise InputError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if (args.resume or args.report) and args.out is None:
        raise InputError(f"--{'resume' if args.resume else 'report'} needs the --out of the campaign")
    if args.report:
        import json

        folder = CampaignFolder(args.out)
        options = args.out / "campaign.json"
        if not folder.results.is_file() or not options.is_file():
            raise InputError(f"{args.out} holds no campaign (no results.csv and campaign.json)")
        return _finish(folder, json.loads(options.read_text()), plots=not args.no_plots, sort=False)
    if args.address is not None:
        from tunnel_bringup.campaign_engine import check_address

        check_address(args.address)  # before any output: an unreachable cluster is one line
    spec = make_spec(args.runs, args.families, args.model, args.param, args.sweep, args.seed, args.duration)
    runs = plan_runs(spec)
    out = args.out or repo_root() / "runs" / f"campaign-{time.strftime('%Y%m%d-%H%M%S')}"
    folder = CampaignFolder(out)
    done = folder.open(spec.as_dict(), args.resume)
    todo = [r for r in runs if r.run_id not in done]
    print(f"campaign: {len(runs)} flights ({spec.runs} tunnels x {len(spec.cells)} cells, {spec.model}), "
          f"{len(done)} already recorded, {len(todo)} to fly; outputs in {out}", file=sys.stderr, flush=True)
    if todo:
        from tunnel_bringup.campaign_engine import Progress, fly_campaign, ray_session

        with ray_session(args.workers, args.address) as (ray, stats):
            print(f"campaign: Ray up in {stats.ray_start_s:.1f} s with {stats.cpus} CPUs"
                  f"{' at ' + args.address if args.address else ' (local, 127.0.0.1)'}", file=sys.stderr, flush=True)
            progress = Progress(len(runs), len(done))
            try:
                fly_campaign(ray, stats, todo, folder, args.timeout, on_done=progress)
            finally:
                progress.close()
        rate = 60 * stats.flown / max(stats.wall_s, 1e-9)
        print(f"campaign: {stats.flown} flown in {stats.wall_s:.0f} s ({rate:.1f} flights/min), {stats.retried} "
              f"retried, {stats.errors} errors", file=sys.stderr, flush=True)
    return _finish(folder, spec.as_dict(), plots=not args.no_plots)


def _finish(folder, options: dict, plots: bool, sort: bool = True) -> int:
    from tunnel_bringup.campaign_stats import markdown_table, summarize, write_plots
    from tunnel_sim.outputs import write_json

    if sort:
        folder.sort()
    rows = folder.read_rows()
    summary = summarize(rows, options)
    write_json(folder.root / "summary.json", summary)
    if plots and rows:
        write_plots(folder.root, rows, f"{options['model']} campaign, {len(rows)} flights, seed {options['seed']}")
    print(markdown_table(summary))
    print(f"outputs in {folder.root}", file=sys.stderr)
    return 0
