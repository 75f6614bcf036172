#!/usr/bin/env python3
"""Compile every numba kernel of the workspace ahead of time into numba's cache (``make setup``).

The kernels are ``numba.njit(cache=True)``: the first process that calls one with a new signature
compiles it (the perception kernels take ~40 s, a minute on a busy machine) and stores the code in
numba's cache, ``__pycache__`` beside the source file (``src/<pkg>/<pkg>/__pycache__``: colcon's
symlink install imports the sources from src/; ``*.nbi`` index and ``*.nbc`` code files, ignored by
git and kept out of the Docker build context by .dockerignore). Every later process loads them from
there in about a second. This script runs, in one process, the warm-ups that the runtime itself runs
(:func:`tunnel_perception.kernels.warm_up`, which AxisEstimator calls, and a small world built by the
very function the procedural worlds call), so the signatures compiled are exactly those the runtime
looks up.

It runs once per change: ``--stamp`` (``install/.kernels-stamp``, next to colcon's build stamp) holds
a key of everything the cache depends on, and the cache files the warm-ups left. When the key matches
and those files are all still there, nothing is imported and nothing runs. The key covers:

- each kernel source (a ``.py`` of a package that imports numba): its bytes, and its size and
  modification time, which numba's index checks (a ``git checkout`` that rewrites a file invalidates
  numba's cache of that file even when the bytes are the same);
- the Python, numba, llvmlite and numpy versions;
- the CPU (numba keys the machine code by CPU name and features) and the NUMBA_* variables that
  change the code or the cache's place.

Where numba cannot write beside the sources (a read-only checkout) it uses ``~/.cache/numba``, and
``tools/env.sh`` points NUMBA_CACHE_DIR at a temporary folder when that is not writable either: the
kernels then compile in the first process that needs them (perception_node says so in its log).

Usage: ``tools/precompile_kernels.py [--stamp PATH] [--force] [--verbose]`` (inside ``tools/env.sh``).
Exit status 0 when every kernel is compiled and cached, 1 when a warm-up failed or left a kernel of a
kernel module uncompiled (a new kernel needs a warm-up: :data:`GROUPS`). ``--check`` only tells by
its exit status whether the stamp is current; it imports nothing of the workspace, so setup.sh runs
it with the venv's Python alone (sourcing tools/env.sh costs a second) and the rest only when needed.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import platform
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "tunnelnav setup:"
_NUMBA_IMPORT = re.compile(rb"^\s*(import numba|from numba[ .])", re.MULTILINE)
#: Environment variables that change numba's machine code or where its cache is.
_NUMBA_ENV = ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_OPT", "NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT",
              "NUMBA_BOUNDSCHECK", "NUMBA_FASTMATH")


def perception_warm_up() -> None:
    """The warm-up AxisEstimator runs: every kernel on every PointCloud2 layout, and eq. (10)."""
    from tunnel_perception import kernels

    kernels.warm_up()


def simulator_warm_up() -> None:
    """A small world through :func:`tunnel_sim.sdf_mesh.free_space_mesh` (what every procedural
    world calls): a tube with a chamber, roughness and both kinds of clutter, so every kernel runs
    with the argument types the worlds pass."""
    import numpy as np

    from tunnel_sim.sdf_mesh import FreeSpace, Roughness, Section, Tube, free_space_mesh
    from tunnel_sim.world import Box, Cylinder

    axis = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.6, 0.6, 0.0]])
    space = FreeSpace(tubes=(Tube(axis, Section("arch", 0.4, 0.9, 0.3)),),
                      rooms=(Box(np.array([0.5, 0.0, 0.0]), np.array([0.6, 0.9, 0.7])),),
                      solids=(Box(np.array([0.3, 0.0, -0.25]), np.array([0.1, 0.1, 0.1])),
                              Cylinder(np.array([0.0, 0.2, 0.25]), np.array([1.0, 0.2, 0.25]), 0.03)),
                      roughness=Roughness(0.01, 0.5, 0))
    free_space_mesh(space, 0.1)


@dataclass(frozen=True)
class Group:
    """Kernel modules compiled together, with one line of output."""

    name: str
    modules: tuple[str, ...]
    warm_up: Callable[[], None]
    expect: str  # the usual compile time, for the user


#: Every module that imports numba must be in one group (checked: :func:`uncovered`).
GROUPS = (
    Group("perception", ("tunnel_perception.kernels", "tunnel_perception.sections"), perception_warm_up, "~40 s"),
    Group("simulator", ("tunnel_sim.sdf_mesh",), simulator_warm_up, "~20 s"),
)


# --- the stamp -----------------------------------------------------------------------------

def kernel_sources(src: Path) -> dict[str, Path]:
    """module name -> file of every package module under ``src`` that imports numba
    (``src/<pkg>/<pkg>/mod.py``; tests excluded)."""
    out = {}
    for path in sorted(src.glob("*/*/**/*.py")):
        rel = path.relative_to(src)
        if rel.parts[0] != rel.parts[1] or "__pycache__" in rel.parts or not _NUMBA_IMPORT.search(path.read_bytes()):
            continue
        parts = rel.with_suffix("").parts[1:]
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _cpu() -> str:
    """The first processor's model name and feature flags (Linux), else the platform's name."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace").split("\n\n")[0]
    except OSError:
        return platform.processor()
    names = ("model name", "flags", "Features", "CPU part")
    keep = [ln for ln in text.splitlines() if ln.split(":")[0].strip() in names]
    return "\n".join(keep)


def _versions(dists: tuple[str, ...]) -> dict[str, str]:
    """Installed versions, from the ``<dist>-<version>.dist-info`` folder names on sys.path (what
    importlib.metadata reads, without its import time: this runs on every ``./tunnelnav``)."""
    found: dict[str, str] = {}
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            dist, _, rest = name.partition("-")
            if dist in dists and dist not in found and rest.endswith(".dist-info"):
                found[dist] = rest[: -len(".dist-info")]
    return {d: found.get(d, "-") for d in dists}


def stamp_key(sources: dict[str, Path]) -> str:
    """The key of everything numba's cached machine code depends on (module docstring)."""
    h = hashlib.sha256()
    for module, path in sorted(sources.items()):
        st = path.stat()
        h.update(f"{module}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
        h.update(hashlib.sha256(path.read_bytes()).digest())
    h.update(sys.version.encode())
    for dist, version in _versions(("numba", "llvmlite", "numpy")).items():
        h.update(f"\0{dist}={version}".encode())
    h.update(f"\0{platform.machine()}\0{_cpu()}".encode())
    for name in _NUMBA_ENV:
        h.update(f"\0{name}={os.environ.get(name, '')}".encode())
    return h.hexdigest()[:32]


def read_stamp(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def up_to_date(stamp: dict, key: str) -> bool:
    """The key matches and every cache file the last run left is still there."""
    files = stamp.get("cache_files")
    return stamp.get("key") == key and bool(files) and all(Path(f).is_file() for f in files)


# --- compiling -----------------------------------------------------------------------------

def _dispatchers(module: object) -> list:
    """The module's numba dispatchers that compile on their own (not those inlined into others)."""
    from numba.core.registry import CPUDispatcher

    return [obj for obj in vars(module).values()
            if isinstance(obj, CPUDispatcher) and obj.targetoptions.get("inline", "never") != "always"]


def _index_file(d: object) -> Path:
    """The index file numba keeps for a dispatcher (``<file stem>.<qualname>-<first line>.pyXY.nbi``)."""
    fn = d.py_func
    name = fn.__qualname__.replace("<", "").replace(">", "")
    stem = Path(fn.__code__.co_filename).stem
    return Path(d.stats.cache_path) / f"{stem}.{name}-{fn.__code__.co_firstlineno}.py{sys.version_info[0]}" \
        f"{sys.version_info[1]}.nbi"


def _cache_files(dispatchers: list, sources: list[Path]) -> list[str]:
    """The index and code files numba keeps for these sources, in the dispatchers' cache folders."""
    stems = {p.stem for p in sources}
    out = set()
    for folder in {Path(d.stats.cache_path).resolve() for d in dispatchers}:
        if folder.is_dir():
            out.update(str(f) for f in folder.iterdir()
                       if f.suffix in (".nbi", ".nbc") and f.name.split(".")[0] in stems)
    return sorted(out)


def _looks_cached(modules: list[object], sources: list[Path]) -> bool:
    """Every kernel of these (imported) modules has an index at least as new as its source: numba
    will most likely load them rather than compile (only for the line said before the warm-up)."""
    found = [d for m in modules for d in _dispatchers(m)]
    newest = max((p.stat().st_mtime for p in sources), default=0.0)
    return bool(found) and all(_index_file(d).is_file() and _index_file(d).stat().st_mtime >= newest for d in found)


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def compile_group(group: Group, sources: dict[str, Path], say: Callable[[str], None]) -> tuple[list[str], list[str]]:
    """Run the group's warm-up; (cache files, problems)."""
    files = [sources[m] for m in group.modules if m in sources]
    if _looks_cached([importlib.import_module(m) for m in group.modules], files):
        say(f"{PREFIX} loading the {group.name} kernels from numba's cache...")
    else:
        say(f"{PREFIX} compiling the {group.name} kernels (first run or after a change, {group.expect})...")
    t0 = time.perf_counter()
    group.warm_up()
    seconds = time.perf_counter() - t0
    dispatchers, problems = [], []
    for name in group.modules:
        found = _dispatchers(importlib.import_module(name))
        # compiled now, or loaded as part of a caller compiled earlier (its index is there)
        problems += [f"{name}.{d.py_func.__name__} was not compiled by the {group.name} warm-up (add it there)"
                     for d in found if not d.signatures and not _index_file(d).is_file()]
        dispatchers += found
    compiled = sum(len(d.stats.cache_misses) for d in dispatchers)
    loaded = sum(len(d.stats.cache_hits) for d in dispatchers)
    folders = sorted({_shown(Path(d.stats.cache_path).resolve()) for d in dispatchers})
    if compiled:
        say(f"{PREFIX} {group.name} kernels compiled in {seconds:.1f} s ({compiled} signatures compiled, {loaded} "
            f"loaded; numba's cache: {', '.join(folders)})")
    else:
        say(f"{PREFIX} {group.name} kernels loaded from numba's cache in {seconds:.1f} s ({loaded} signatures)")
    cached = _cache_files(dispatchers, files)
    if not cached:
        problems.append(f"the {group.name} kernels left no cache files (is {', '.join(folders)} writable?)")
    return cached, problems


def uncovered(sources: dict[str, Path]) -> list[str]:
    """Kernel modules that no group compiles."""
    covered = {m for g in GROUPS for m in g.modules}
    return sorted(set(sources) - covered)


def precompile(stamp_path: Path, src: Path = ROOT / "src", force: bool = False, verbose: bool = False,
               check: bool = False, say: Callable[[str], None] = print) -> int:
    """Compile the kernels unless the stamp says they are cached; exit status (module docstring).
    ``check``: only say by the exit status whether the stamp is current (0) or not (1)."""
    sources = kernel_sources(src)
    key = stamp_key(sources)
    if not force and up_to_date(read_stamp(stamp_path), key):
        if verbose:
            say(f"{PREFIX} numba kernels up to date ({stamp_path})")
        return 0
    if check:
        return 1
    missing = uncovered(sources)
    if missing:
        say(f"{PREFIX} {', '.join(missing)} import numba but no warm-up of tools/precompile_kernels.py covers "
            "them (add them to GROUPS)")
        return 1
    files, problems = [], []
    for group in GROUPS:
        f, p = compile_group(group, sources, say)
        files += f
        problems += p
    for p in problems:
        say(f"{PREFIX} {p}")
    if problems:
        return 1
    stamp_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = stamp_path.with_name(stamp_path.name + ".tmp")
    tmp.write_text(json.dumps({"key": key, "cache_files": files}, indent=1) + "\n")
    tmp.replace(stamp_path)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stamp", type=Path, default=ROOT / "install" / ".kernels-stamp", help="stamp file")
    p.add_argument("--force", action="store_true", help="run the warm-ups even when the stamp matches")
    p.add_argument("--verbose", action="store_true", help="say so when the kernels are up to date")
    p.add_argument("--check", action="store_true", help="exit 0 if the stamp is current, else 1; compile nothing "
                   "(needs no workspace environment: setup.sh runs it on every ./tunnelnav)")
    args = p.parse_args(argv)
    return precompile(args.stamp, force=args.force, verbose=args.verbose, check=args.check,
                      say=lambda m: print(m, flush=True))


if __name__ == "__main__":
    sys.exit(main())
