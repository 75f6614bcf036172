"""Shared benchmark plumbing for ``tunnelnav bench``: every package's ``bench`` module exposes
``BENCHES = {name: function}``; each function returns a list of :class:`BenchResult` rows.
Figures are printed, never asserted (machines are shared and noisy)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BenchResult:
    group: str  # e.g. "kinematic", "perception"
    name: str  # what was measured
    value: float
    unit: str
    target: str = ""  # the goal it is judged against, in words ("<= 3 ms")
    note: str = ""  # context: sizes, comparisons, the paper's figure


def time_calls(fn: Callable[[], object], repeat: int, warmup: int = 3) -> np.ndarray:
    """Wall-clock seconds of ``repeat`` calls of fn after ``warmup`` unmeasured ones."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def percentiles_ms(samples_s: np.ndarray) -> tuple[float, float]:
    """(p50, p99) in milliseconds."""
    return float(np.percentile(samples_s, 50) * 1e3), float(np.percentile(samples_s, 99) * 1e3)
