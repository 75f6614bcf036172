"""Plan views and the size table of the named procedural worlds for docs/worlds.md:
``python -m tunnel_sim.world_docs docs`` writes ``docs/img/world_<name>.png`` (and a few
``family_<family>_<seed>.png``) and prints the table."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from tunnel_sim.plots import plot_world_plan
from tunnel_sim.procedural import NAMED_WORLDS, generate, named_world
from tunnel_sim.tunnel_mesh import arc_lengths

#: family examples drawn for docs/worlds.md (the named worlds show the other families)
FAMILY_EXAMPLES = (("pipe", 2), ("drift", 1))


def world_table_row(name: str, out_dir: Path) -> str:
    t0 = time.perf_counter()
    w = named_world(name)
    build = time.perf_counter() - t0
    plot_world_plan(out_dir / f"world_{name}.png", w, f"{name}: {w.description}")
    lo, hi = w.vertices.min(axis=0), w.vertices.max(axis=0)
    routes = ", ".join(f"{r} {arc_lengths(a)[-1]:.1f} m" for r, a in w.routes.items())
    return (f"| `{name}` | {w.geometry['family']} | {hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} x {hi[2] - lo[2]:.1f} | "
            f"{routes} | {w.triangles.shape[0] / 1e3:.0f} k | {w.points.shape[0] / 1e3:.0f} k | "
            f"{w.geometry['voxel_m'] * 100:.1f} | {build:.1f} |")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    docs = Path(args[0] if args else "docs")
    img = docs / "img"
    img.mkdir(parents=True, exist_ok=True)
    named_world("lab_duct", density=1.0)  # load the compiled kernels before timing
    print("| world | family | extent x, y, z (m) | routes (from the start) | triangles | wall points | voxel (cm) "
          "| build (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in NAMED_WORLDS:
        print(world_table_row(name, img), flush=True)
    for family, seed in FAMILY_EXAMPLES:
        w = generate(family, seed)
        plot_world_plan(img / f"family_{family}_{seed}.png", w, f"generate('{family}', {seed}): {w.description}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
