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


BENCHES = {"kinematic": bench_kinematic}
