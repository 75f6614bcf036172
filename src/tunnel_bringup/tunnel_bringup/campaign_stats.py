"""A campaign's numbers from its results.csv rows: rates with Wilson 95 % intervals, per family
and per swept value (``summary.json``), the Markdown table of docs/campaigns.md, and the plots
(success rate against tunnel size, bend angle and sensing noise; the clearance distribution)."""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % by default); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _flag(v: str) -> bool:
    return v == "true"


def _num(v: str) -> float:
    return float(v) if v not in ("", None) else math.nan


def rates(rows: list[dict[str, str]]) -> dict[str, Any]:
    """n, successes (through), success_rate, collision_rate, error count, their Wilson intervals and
    the clearance (min wall distance: median, 5th percentile) and axis offset (median) of the flown."""
    n = len(rows)
    ok = sum(_flag(r["through"]) for r in rows)
    col = sum(_flag(r["collided"]) for r in rows)
    err = sum(r["status"] == "error" for r in rows)
    clear = np.array([_num(r["min_wall_distance_m"]) for r in rows if r["status"] == "ok"], dtype=float)
    clear = clear[np.isfinite(clear)]
    rms = np.array([_num(r["axis_offset_rms_m"]) for r in rows if r["status"] == "ok"], dtype=float)
    rms = rms[np.isfinite(rms)]
    return {
        "n": n, "through": ok, "collided": col, "errors": err,
        "success_rate": ok / n if n else None, "success_ci95": list(wilson_interval(ok, n)),
        "collision_rate": col / n if n else None, "collision_ci95": list(wilson_interval(col, n)),
        "error_rate": err / n if n else None,
        "min_wall_distance_median_m": float(np.median(clear)) if clear.size else None,
        "min_wall_distance_p05_m": float(np.percentile(clear, 5)) if clear.size else None,
        "axis_offset_rms_median_m": float(np.median(rms)) if rms.size else None,
    }


def summarize(rows: list[dict[str, str]], options: dict[str, Any]) -> dict[str, Any]:
    """summary.json: the campaign's options, its totals, per family, per swept value, the failures
    (id, family, reason), in run order."""
    rows = sorted(rows, key=lambda r: r["run_id"])
    out: dict[str, Any] = {"options": options, **rates(rows)}
    families = list(dict.fromkeys([*options.get("families", []), *(r["family"] for r in rows)]))
    out["per_family"] = {f: rates([r for r in rows if r["family"] == f]) for f in families}
    per_sweep: dict[str, dict[str, Any]] = {}
    for name, values in (options.get("sweep") or {}).items():
        per_sweep[name] = {v: rates([r for r in rows if json.loads(r["swept"] or "{}").get(name) == v])
                           for v in values}
    out["per_sweep"] = per_sweep
    out["failures"] = [{"run_id": r["run_id"], "family": r["family"], "status": r["status"],
                        "reason": r["failure"]} for r in rows if not _flag(r["through"])]
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def markdown_table(summary: dict[str, Any]) -> str:
    """Families x success rate (Wilson 95 %), collisions, errors, clearance, axis offset."""
    head = ("family", "flights", "through", "95 % CI", "collided", "errors", "min clearance median / p5 (m)",
            "axis offset RMS median (m)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def line(name: str, s: dict[str, Any]) -> str:
        lo, hi = s["success_ci95"]
        clear = ("-" if s["min_wall_distance_median_m"] is None else
                 f"{s['min_wall_distance_median_m']:.2f} / {s['min_wall_distance_p05_m']:.2f}")
        rms = "-" if s["axis_offset_rms_median_m"] is None else f"{s['axis_offset_rms_median_m']:.2f}"
        return (f"| {name} | {s['n']} | {_pct(s['success_rate'])} | {100 * lo:.0f}-{100 * hi:.0f} % | "
                f"{_pct(s['collision_rate'])} | {s['errors']} | {clear} | {rms} |")

    lines += [line(f, s) for f, s in summary["per_family"].items() if s["n"]]
    lines.append(line("**all**", summary))
    return "\n".join(lines)


# --- plots -------------------------------------------------------------------------------

def _binned_rate(x: np.ndarray, ok: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, ...]:
    centres, rate, lo, hi, counts = [], [], [], [], []
    for a, b in itertools.pairwise(edges):
        sel = (x >= a) & (x < b) if b < edges[-1] else (x >= a) & (x <= b)
        n = int(np.count_nonzero(sel))
        if n == 0:
            continue
        k = int(np.count_nonzero(ok[sel]))
        ci = wilson_interval(k, n)
        centres.append((a + b) / 2)
        rate.append(k / n)
        lo.append(max(k / n - ci[0], 0.0))  # >= 0: the interval holds k / n up to rounding
        hi.append(max(ci[1] - k / n, 0.0))
        counts.append(n)
    return np.array(centres), np.array(rate), np.array([lo, hi]), np.array(counts)


def _rate_plot(path: Path, rows: list[dict[str, str]], column: str, label: str, title: str, bins: int,
               categorical: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    families = sorted({r["family"] for r in rows})
    flown = [r for r in rows if r["status"] == "ok"]
    allx = np.array([_num(r[column]) for r in flown], dtype=float)
    finite = allx[np.isfinite(allx)]
    if categorical or (finite.size and np.unique(finite).size <= 6):
        values = np.unique(finite)
        edges = None
    else:
        values = None
        edges = np.linspace(finite.min(), finite.max(), bins + 1) if finite.size else np.array([0.0, 1.0])
    for fam in [*families, "all"]:
        sub = flown if fam == "all" else [r for r in flown if r["family"] == fam]
        x = np.array([_num(r[column]) for r in sub], dtype=float)
        ok = np.array([_flag(r["through"]) for r in sub])
        keep = np.isfinite(x)
        x, ok = x[keep], ok[keep]
        if x.size == 0:
            continue
        if values is not None:
            e = np.concatenate([values - 1e-9, [values[-1] + 1e-9]])
            c, rate, err, _ = _binned_rate(x, ok, e)
            c = np.array([values[np.argmin(np.abs(values - ci))] for ci in c])
        else:
            c, rate, err, _ = _binned_rate(x, ok, edges)
        style = dict(color="black", lw=2, marker="o") if fam == "all" else dict(lw=1, marker=".", alpha=0.8)
        if fam == "all":
            ax.errorbar(c, rate, yerr=err, capsize=3, label=fam, **style)
        else:
            ax.plot(c, rate, label=fam, **style)
    ax.set_xlabel(label)
    ax.set_ylabel("success rate (through)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=3)
    else:  # e.g. success against bend angle in a campaign of straight junction tunnels
        ax.text(0.5, 0.5, "no flight to show", ha="center", va="center", fontsize=9, transform=ax.transAxes)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def _clearance_plot(path: Path, rows: list[dict[str, str]], title: str, vehicle_radius: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    flown = [r for r in rows if r["status"] == "ok"]
    families = sorted({r["family"] for r in flown})
    data = [np.array([_num(r["min_wall_distance_m"]) for r in flown if r["family"] == f], dtype=float)
            for f in families]
    data = [d[np.isfinite(d)] for d in data]
    allv = np.concatenate(data) if data else np.array([])
    if allv.size:
        edges = np.linspace(0.0, max(float(allv.max()), 0.1), 25)
        ax.hist(data, bins=edges, stacked=True, label=families)
    if vehicle_radius:
        ax.axvline(vehicle_radius, color="red", ls="--", lw=1, label="vehicle radius")
    ax.set_xlabel("minimum distance to the true wall (m)")
    ax.set_ylabel("flights")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def write_plots(out: Path, rows: list[dict[str, str]], title: str) -> list[Path]:
    """success_vs_size.png, success_vs_bend.png, success_vs_noise.png, clearance.png in ``out``."""
    paths = [out / "success_vs_size.png", out / "success_vs_bend.png", out / "success_vs_noise.png",
             out / "clearance.png"]
    _rate_plot(paths[0], rows, "size_m", "tunnel size: drift width / pipe diameter (m)", title, bins=6)
    from tunnel_sim.procedural import FAMILIES

    bent = [r for r in rows if "bend_angle" in FAMILIES.get(r["family"], {})]  # the others are straight
    _rate_plot(paths[1], bent, "bend_angle_deg", "bend angle (deg; the families with a bend)", title, bins=6)
    _rate_plot(paths[2], rows, "noise_m", "sensing noise sigma (m)", title, bins=5, categorical=True)
    radius = _vehicle_radius(rows)
    _clearance_plot(paths[3], rows, title, radius)
    return paths


def _vehicle_radius(rows: Iterable[dict[str, str]]) -> float | None:
    for r in rows:
        p = json.loads(r["params"] or "{}")
        if "vehicle_radius" in p:
            return float(p["vehicle_radius"])
    from tunnel_sim.run import SIM_PARAMS

    return float(SIM_PARAMS["vehicle_radius"].default)
