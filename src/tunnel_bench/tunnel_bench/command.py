"""``tunnelnav bench``: performance figures of every package, printed and never asserted.

Each module of BENCH_MODULES has ``BENCHES = {name: function}``; a function returns a list of
:class:`tunnel_bench.results.BenchResult`. ``--markdown`` also writes docs/benchmarks.md (``--out PATH``:
elsewhere) with the machine the figures come from (:mod:`tunnel_bench.report`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

from tunnel_bench.report import BenchRun, Machine, Moment, value_text, write_report
from tunnel_bench.results import BenchResult

HELP = "print performance figures (never asserted): step costs, latencies, rates"

#: Modules whose ``BENCHES`` are collected, in print order.
BENCH_MODULES = ("tunnel_bench.kinematic", "tunnel_bench.perception", "tunnel_bench.local_map", "tunnel_bench.control",
                 "tunnel_bench.mavlink", "tunnel_bench.bags", "tunnel_bench.graph", "tunnel_bench.flights",
                 "tunnel_bench.campaign")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", action="append", default=[], metavar="NAME",
                   help="run only benches whose name starts with NAME (repeatable)")
    p.add_argument("--list", action="store_true", help="list the benches and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON lines")
    p.add_argument("--markdown", action="store_true",
                   help="also write the results with the machine they ran on to docs/benchmarks.md")
    p.add_argument("--out", type=Path, metavar="PATH", help="write that Markdown report here instead (implies "
                   "--markdown)")


def collect() -> dict[str, object]:
    benches: dict[str, object] = {}
    for name in BENCH_MODULES:
        benches.update(importlib.import_module(name).BENCHES)
    return benches


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    print("bench: importing the benchmarks (every package)...", file=sys.stderr, flush=True)
    benches = collect()
    print(f"bench: {len(benches)} benchmarks imported in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    if args.list:
        for name in benches:
            print(name)
        return 0
    selected = {n: f for n, f in benches.items() if not args.only or any(n.startswith(o) for o in args.only)}
    if not selected:
        from tunnel_common.errors import InputError

        raise InputError(f"no bench matches --only {' '.join(args.only)} (see --list)")
    markdown_path = args.out or (_default_report_path() if args.markdown else None)
    start = Moment.now()
    runs: list[BenchRun] = []
    for name, fn in selected.items():
        t0 = time.perf_counter()
        print(f"bench {name} ...", file=sys.stderr, flush=True)
        results = fn()
        runs.append(BenchRun(name, tuple(results), time.perf_counter() - t0))
        if args.json:
            for r in results:
                print(json.dumps(r.__dict__), flush=True)
        print(f"bench {name}: {runs[-1].seconds:.1f} s", file=sys.stderr, flush=True)
    if markdown_path is not None:
        write_report(markdown_path, runs, Machine.here(), start, Moment.now(), list(benches))
        print(f"bench: wrote {markdown_path}", file=sys.stderr, flush=True)
    if not args.json:
        print(format_table([r for run in runs for r in run.rows]))
    return 0


def _default_report_path() -> Path:
    from tunnel_bringup.cli import repo_root

    return repo_root() / "docs" / "benchmarks.md"


def format_table(rows: list[BenchResult]) -> str:
    head = ("group", "measure", "value", "target", "note")
    body = [(r.group, r.name, value_text(r), r.target, r.note) for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)
