"""``tunnelnav bench``: performance figures of every package, printed and never asserted.

Each module of BENCH_MODULES has ``BENCHES = {name: function}``; a function returns a list of
:class:`tunnel_bench.results.BenchResult`.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

from tunnel_bench.results import BenchResult

HELP = "print performance figures (never asserted): step costs, latencies, rates"

#: Modules whose ``BENCHES`` are collected, in print order.
BENCH_MODULES = ("tunnel_bench.kinematic", "tunnel_bench.perception", "tunnel_bench.control", "tunnel_bench.mavlink",
                 "tunnel_bench.bags", "tunnel_bench.graph")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", action="append", default=[], metavar="NAME",
                   help="run only benches whose name starts with NAME (repeatable)")
    p.add_argument("--list", action="store_true", help="list the benches and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON lines")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table (for README.md)")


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
    rows: list[BenchResult] = []
    for name, fn in selected.items():
        t0 = time.perf_counter()
        print(f"bench {name} ...", file=sys.stderr, flush=True)
        results = fn()
        rows += results
        if args.json:
            for r in results:
                print(json.dumps(r.__dict__), flush=True)
        print(f"bench {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    if args.json:
        return 0
    print(format_markdown(rows) if args.markdown else format_table(rows))
    return 0


def _value(r: BenchResult) -> str:
    return f"{r.value:.4g} {r.unit}".strip()


def format_table(rows: list[BenchResult]) -> str:
    head = ("group", "measure", "value", "target", "note")
    body = [(r.group, r.name, _value(r), r.target, r.note) for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


def format_markdown(rows: list[BenchResult]) -> str:
    lines = ["| group | measure | value | target | note |", "|---|---|---|---|---|"]
    lines += [f"| {r.group} | {r.name} | {_value(r)} | {r.target} | {r.note} |" for r in rows]
    return "\n".join(lines)
