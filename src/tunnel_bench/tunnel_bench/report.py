"""docs/benchmarks.md as ``tunnelnav bench --markdown`` writes it: the machine the figures come from
(CPU, cores, RAM, OS, Python, numba, load average at the start and the end, UTC times), which benches
ran, then one results table per bench with each target beside its value."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

from tunnel_bench.results import BenchResult


@dataclass(frozen=True)
class BenchRun:
    """The rows one bench returned and how long it took."""

    name: str
    rows: tuple[BenchResult, ...]
    seconds: float


@dataclass(frozen=True)
class Machine:
    cpu: str
    logical_cores: int
    physical_cores: int | None
    ram_bytes: int | None
    os: str
    python: str
    numba: str

    @classmethod
    def here(cls) -> Machine:
        return cls(cpu=_cpu_model(), logical_cores=os.cpu_count() or 0, physical_cores=_physical_cores(),
                   ram_bytes=_ram_bytes(), os=_os_name(), python=platform.python_version(),
                   numba=_version("numba"))


@dataclass(frozen=True)
class Moment:
    """A UTC time and the load average (1, 5, 15 min) then."""

    utc: float
    load: tuple[float, float, float]

    @classmethod
    def now(cls) -> Moment:
        try:
            load = os.getloadavg()
        except OSError:
            load = (float("nan"),) * 3
        return cls(time.time(), (load[0], load[1], load[2]))

    def date(self) -> str:
        return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.utc))

    def load_text(self) -> str:
        return " / ".join(f"{x:.2f}" for x in self.load) + " (1 / 5 / 15 min)"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "Processor") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _physical_cores() -> int | None:
    try:
        import psutil

        return psutil.cpu_count(logical=False)
    except ImportError:
        return None


def _ram_bytes() -> int | None:
    try:
        import psutil

        return int(psutil.virtual_memory().total)
    except ImportError:
        return None


def _os_name() -> str:
    pretty = ""
    try:
        for line in Path("/etc/os-release").read_text().splitlines():
            if line.startswith("PRETTY_NAME="):
                pretty = line.partition("=")[2].strip().strip('"')
    except OSError:
        pass
    kernel = f"{platform.system()} {platform.release()}"
    return f"{pretty} ({kernel})" if pretty else kernel


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def value_text(r: BenchResult) -> str:
    return f"{r.value:.4g} {r.unit}".strip()


def format_report(runs: list[BenchRun], machine: Machine, start: Moment, end: Moment,
                  available: list[str]) -> str:
    """The whole docs/benchmarks.md."""
    ran = [r.name for r in runs]
    missing = [n for n in available if n not in ran]
    if missing:
        scope = (f"**A partial run**: {len(ran)} of {len(available)} benches; not run: {', '.join(missing)}. "
                 "`./tunnelnav bench --markdown` runs them all.")
    else:
        scope = f"A full run: all {len(available)} benches."
    cores = f"{machine.logical_cores} logical" + (
        f", {machine.physical_cores} physical" if machine.physical_cores else "")
    ram = f"{machine.ram_bytes / 2**30:.1f} GiB" if machine.ram_bytes else "unknown"
    lines = [
        "# Benchmarks",
        "",
        "<!-- written by `./tunnelnav bench --markdown`: run it again rather than editing this file -->",
        "",
        f"Written by `./tunnelnav bench --markdown` on {start.date()}. Every figure is measured by a bench "
        "function of `tunnel_bench` (never asserted by a test) on the machine below, and moves with its load: "
        "compare figures from the same machine and a similar load average.",
        "",
        scope,
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {_cell(machine.cpu)} |",
        f"| cores | {cores} |",
        f"| RAM | {ram} |",
        f"| OS | {_cell(machine.os)} |",
        f"| Python | {machine.python} |",
        f"| numba | {machine.numba} |",
        f"| started | {start.date()}, load average {start.load_text()} |",
        f"| finished | {end.date()}, load average {end.load_text()} |",
        f"| benches run | {', '.join(ran) or 'none'} |",
        "",
    ]
    for run in runs:
        lines += [f"## {run.name}", "", f"`./tunnelnav bench --only {run.name}`: {run.seconds:.1f} s.", ""]
        if not run.rows:
            lines += ["No rows.", ""]
            continue
        lines += ["| measure | value | target | note |", "|---|---|---|---|"]
        lines += [f"| {_cell(r.name)} | {_cell(value_text(r))} | {_cell(r.target)} | {_cell(r.note)} |"
                  for r in run.rows]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def write_report(path: Path, runs: list[BenchRun], machine: Machine, start: Moment, end: Moment,
                 available: list[str]) -> None:
    """Write the report atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(format_report(runs, machine, start, end, available))
    tmp.replace(path)
