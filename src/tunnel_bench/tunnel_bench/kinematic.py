"""Benchmarks of the kinematic simulator (``tunnelnav bench``)."""

from __future__ import annotations

from tunnel_bench.results import BenchResult
from tunnel_sim.kinematic_sim import fly_kinematic
from tunnel_sim.run import sim_param_set
from tunnel_sim.scoring import WallSurface
from tunnel_sim.worlds import builtin_world


def bench_kinematic() -> list[BenchResult]:
    rows = []
    for name in ("a", "g"):
        world = builtin_world(name)
        params = sim_param_set("kinematic").with_defaults(**world.params).validate()
        surface = WallSurface(world)
        runs = [fly_kinematic(world, params, 60.0, noise=world.noise, surface=surface) for _ in range(3)]
        best = min(runs, key=lambda f: f.wall_clock_s)
        steps = len(best.t)
        sim_time = steps * params["delta"]
        rows.append(BenchResult("kinematic", f"world {name}: cost per law (6) cycle", best.wall_clock_s / steps * 1e6,
                                "us", "", f"{world.points.shape[0]} wall points, sensing={params['sensing']}, "
                                f"noise={world.noise:g} m"))
        rows.append(BenchResult("kinematic", f"world {name}: simulated / wall-clock time", sim_time / best.wall_clock_s,
                                "x", ">= 100x (world a)" if name == "a" else "",
                                f"{sim_time:.0f} s simulated, best of 3"))
    return rows


def bench_procedural_worlds() -> list[BenchResult]:
    """Build time (best of 2, compiled kernels loaded) and mesh size of the named procedural worlds
    and of a 70 m mine drift (arched, 4.67 m x 4.2 m, a 45 deg bend, a climb, rough walls)."""
    import time

    from tunnel_sim.procedural import NAMED_WORLDS, generate, named_world

    named_world("lab_duct", density=1.0)  # load the numba kernels
    cases = {name: (lambda n=name: named_world(n)) for name in NAMED_WORLDS}
    cases["70 m mine drift"] = lambda: generate("drift", 0, profile="arch", width=4.67, height_ratio=0.9,
                                                length=15.0, bend_angle=45.0, bend_style="smooth", slope=5.0,
                                                narrowing=1.0, roughness=0.02)
    rows = []
    for name, build in cases.items():
        best, world = float("inf"), None
        for _ in range(2):
            t0 = time.perf_counter()
            world = build()
            best = min(best, time.perf_counter() - t0)
        budget = " (budget <= 1.5 M)" if name.startswith("70 m") else ""
        rows.append(BenchResult("procedural", f"world {name}: build (mesh + wall points)", best, "s",
                                "a few seconds", f"{world.triangles.shape[0]} triangles{budget}, "
                                f"{world.points.shape[0]} wall points, voxel {world.geometry['voxel_m'] * 100:.1f} cm"))
    return rows


BENCHES = {"kinematic": bench_kinematic, "procedural_worlds": bench_procedural_worlds}
