"""Scaling of ``tunnelnav campaign`` on Ray (``tunnelnav bench --only campaign``).

A fixed campaign of FLIGHTS kinematic flights (seed 0, pipes, drifts and clutter drifts with
``length`` at its floor, DURATION_S of simulated time) is flown with 1 and with 2 local workers,
each in a fresh Ray whose workers are warmed first by WARM_UP flights a worker (a worker's first
task imports the simulator and loads numba's kernels, a few seconds: that cold start is its own
row). Rows: Ray's start-up (import + ``ray.init``) and shut-down,
flights per minute with K = 1 and K = 2 and their ratio, and a flight's cost three ways: a plain
:func:`tunnel_sim.run.run_sim` on the run's world file, the campaign's :func:`fly_run` in-process
(+ building the tunnel, writing its files, scoring the row), and through Ray with one worker (+ the
task, the object store, the results file).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from tunnel_bench.results import BenchResult

FLIGHTS = 16
WARM_UP = 2
PARAMS = ["world.length=8"]  # the floor of pipe (x diameter) and clutter/drift (x width) ranges
DURATION_S = 60.0
FAMILIES = "pipe,drift,clutter"


def _spec(runs: int = FLIGHTS, seed: int = 0):
    from tunnel_bringup.campaign_plan import make_spec

    return make_spec(runs, FAMILIES, "kinematic", PARAMS, [], seed=seed, duration=DURATION_S)


def _campaign(workers: int, out: Path) -> tuple[float, float, float, float]:
    """(Ray start-up s, warm-up wall s, campaign wall s, Ray shut-down s) of the bench campaign
    on ``workers``."""
    from tunnel_bringup.campaign_engine import EngineStats, fly_campaign, ray_session
    from tunnel_bringup.campaign_plan import plan_runs
    from tunnel_bringup.campaign_results import CampaignFolder

    session = ray_session(workers)
    ray, stats = session.__enter__()
    try:
        warm = CampaignFolder(out / "warm-up")
        warm.open({}, resume=False)
        warm_stats = fly_campaign(ray, EngineStats(cpus=stats.cpus), plan_runs(_spec(WARM_UP * workers, seed=1)),
                                  warm, timeout_s=600.0)
        folder = CampaignFolder(out / "timed")
        spec = _spec()
        folder.open(spec.as_dict(), resume=False)
        fly_campaign(ray, stats, plan_runs(spec), folder, timeout_s=600.0)
    finally:
        t0 = time.perf_counter()
        session.__exit__(None, None, None)
        down = time.perf_counter() - t0
    return stats.ray_start_s, warm_stats.wall_s, stats.wall_s, down


def bench_campaign() -> list[BenchResult]:
    from tunnel_bringup.campaign_flight import fly_run
    from tunnel_bringup.campaign_plan import plan_runs
    from tunnel_sim.run import SimRequest, run_sim

    rows: list[BenchResult] = []
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        tmp_path = Path(tmp)
        runs = plan_runs(_spec(3))  # the timed campaign's first three
        fly_run(runs[0])  # warm: imports, numba's kernels
        in_process, plain, statuses = [], [], []
        for i, run in enumerate(runs):
            t0 = time.perf_counter()
            outcome = fly_run(run, keep=tmp_path / f"run{i}")
            in_process.append(time.perf_counter() - t0)
            world = str(tmp_path / f"run{i}" / "world.ply")
            t0 = time.perf_counter()
            run_sim(SimRequest(world=world, model="kinematic", params={"seed": run.seed}, duration=DURATION_S,
                               noise=0.0, out=tmp_path / f"plain{i}", plots=False), log=lambda _m: None)
            plain.append(time.perf_counter() - t0)
            statuses.append(outcome.row["status"])
        results = {}
        for k in (1, 2):
            results[k] = _campaign(k, tmp_path / f"k{k}")
    start = statistics.median(r[0] for r in results.values())
    down = statistics.median(r[3] for r in results.values())
    rate = {k: 60 * FLIGHTS / r[2] for k, r in results.items()}
    note = f"{FLIGHTS} kinematic flights ({FAMILIES}, length 8, {DURATION_S:g} s each), warm workers"
    rows.append(BenchResult("campaign", "Ray start-up (import + ray.init, local)", start, "s", "",
                            f"median of 2; shut-down {down:.1f} s"))
    rows.append(BenchResult("campaign", "warm-up: first flights of cold workers", results[1][1] / WARM_UP, "s", "",
                            f"a flight of the {WARM_UP} a worker first flies (K = 1): its import and kernels"))
    rows.append(BenchResult("campaign", "flights per minute, K = 1", rate[1], "1/min", "", note))
    rows.append(BenchResult("campaign", "flights per minute, K = 2", rate[2], "1/min", "", note))
    rows.append(BenchResult("campaign", "speed-up K = 2 / K = 1", rate[2] / rate[1], "x", ">= 1.7x (issue 15)",
                            "2 cores shared with the other work of the machine"))
    p, f = statistics.median(plain), statistics.median(in_process)
    ray_flight = results[1][2] / FLIGHTS
    rows.append(BenchResult("campaign", "flight: plain run_sim on the world file", p, "s", "",
                            "median of 3 (load, fly, score, trajectory.csv)"))
    rows.append(BenchResult("campaign", "flight: fly_run in-process, overhead over run_sim", f - p, "s", "",
                            f"building the tunnel, world.ply + sidecar, the row (fly_run {f:.2f} s; "
                            f"{', '.join(statuses)})"))
    rows.append(BenchResult("campaign", "flight: through Ray (K = 1), overhead over run_sim", ray_flight - p, "s", "",
                            f"campaign wall / flights = {ray_flight:.2f} s (warm worker)"))
    return rows


BENCHES = {"campaign": bench_campaign}
