"""Closed-loop flights of the whole stack over the family of worlds (``tunnelnav bench --only flights``).

Each world is flown as ``./tunnelnav sim --world W --model quadrotor`` would fly it: one forward
D435 (``rig1_d435``), the default parameters plus the world's sidecar, in simulated time (so the
figures do not move with the machine's load; only the bench's own duration does). A row per world:
the share of its axis flown, and in the note the RMS distance from the axis, the closest approach
while airborne, whether it collided, the mean speed and why the flight ended; and the mine
flight's perception cycle time (wall clock).
"""

from __future__ import annotations

import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tunnel_bench.results import BenchResult
from tunnel_bringup.cli import repo_root

#: The worlds flown, in table order: the paper's lab tunnels and Table I, the procedural junction
#: and clutter worlds, and the shared real mine map (when ../shared/data is there).
LAB_WORLDS = ("lab1", "lab2", "lab3")
TABLE_I_WORLDS = ("a", "b", "c", "d", "e", "f", "g")
PROCEDURAL_WORLDS = ("lab_t_junction", "lab_duct", "lab_floor_block", "t_junction", "x_junction", "duct", "machine",
                     "floor_block", "chamber")
MINE = "mine_jinchuan_2025-04-21-11-04-46.pcd"


def flight_worlds(root: Path) -> list[str]:
    worlds = [*LAB_WORLDS, *TABLE_I_WORLDS, *PROCEDURAL_WORLDS]
    mine = root.parent / "shared" / "data" / MINE
    if mine.is_file():
        worlds.append(str(mine))
    return worlds


def fly_world(world: str, root: str) -> dict[str, Any]:
    """One flight (in a worker process); the summary's figures, or the error in one line."""
    from tunnel_common.errors import InputError
    from tunnel_sim.run import SimRequest, run_sim

    with tempfile.TemporaryDirectory(prefix="tunnelnav-bench-flight-") as out:
        try:
            s = run_sim(SimRequest(world=world, model="quadrotor", out=Path(out), plots=False),
                        config_dirs=(Path(root) / "config" / "worlds",), log=lambda _m: None)
        except InputError as exc:
            return {"world": world, "error": str(exc)}
    perception = s.get("perception") or {}
    return {"world": world, "collided": bool(s["collided"]), "fraction": s.get("progress_fraction"),
            "rms": s.get("axis_offset_rms_m"), "clearance": s.get("min_true_distance_airborne_m"),
            "speed": s.get("autonomous_mean_speed_m_s"), "time": s.get("flight_time_s"),
            "d_safe": s.get("d_safe_m"), "ended": perception.get("termination") or "time limit",
            "cycle_ms": perception.get("cycle_ms")}


def _cycle_row(r: dict[str, Any]) -> BenchResult | None:
    """The mine flight's perception cycles (wall clock: the one figure here that moves with load)."""
    cycle = r.get("cycle_ms")
    if not cycle:
        return None
    return BenchResult("flights", f"{Path(r['world']).stem}: perception cycle p50 / p99", cycle["p50"], "ms",
                       "<= 5 ms, <= 10 ms", f"p99 {cycle['p99']:.2f} ms; one 640x480 D435 frame a cycle into the "
                       "local map, its query, sizing, junctions, steps 2-9; wall clock, one thread, beside the "
                       "other flights")


def _row(r: dict[str, Any]) -> BenchResult:
    name = Path(r["world"]).stem
    if "error" in r:
        return BenchResult("flights", f"{name}: axis flown", float("nan"), "%", "", f"not flown: {r['error']}")

    def m(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f} m"

    note = (f"{'COLLIDED' if r['collided'] else 'no collision'}; axis RMS {m(r['rms'])}; closest airborne "
            f"{m(r['clearance'])} (d_safe {m(r['d_safe'])}); mean speed {r['speed'] or 0:.2f} m/s over "
            f"{r['time'] or 0:.0f} s; ended: {r['ended']}")
    target = "through, collision-free, RMS <= 0.25 m" if name.startswith("lab") else "through, collision-free"
    value = float("nan") if r["fraction"] is None else 100.0 * float(r["fraction"])
    return BenchResult("flights", f"{name}: axis flown", value, "%", target, note)


def bench_flights() -> list[BenchResult]:
    root = repo_root()
    worlds = flight_worlds(root)
    workers = max(1, min(len(worlds), os.cpu_count() or 1))
    print(f"bench flights: {len(worlds)} closed-loop flights on {workers} processes (minutes each)...",
          file=sys.stderr, flush=True)
    results: dict[str, dict[str, Any]] = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(fly_world, w, str(root)): w for w in worlds}
        for done in as_completed(futures):
            r = done.result()
            results[futures[done]] = r
            print(f"bench flights: {Path(r['world']).stem} flown ({len(results)}/{len(worlds)})", file=sys.stderr,
                  flush=True)
    rows = [_row(results[w]) for w in worlds]
    mine = next((results[w] for w in worlds if Path(w).name == MINE), None)
    cycle = _cycle_row(mine) if mine is not None and "error" not in mine else None
    return rows + ([cycle] if cycle is not None else [])


BENCHES = {"flights": bench_flights}
