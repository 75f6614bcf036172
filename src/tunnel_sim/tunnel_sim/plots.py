"""Flight plots in the style of the paper's figures (matplotlib, PNG, headless)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

MODE_COLOURS = {"M1": "tab:blue", "M2": "tab:orange", "M3": "tab:purple", "COAST": "tab:gray", "END": "tab:red"}


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".partial.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)


def _wall_sample(points: np.ndarray, n: int = 12000, seed: int = 0) -> np.ndarray:
    if points.shape[0] <= n:
        return points
    return points[np.random.default_rng(seed).choice(points.shape[0], n, replace=False)]


def plot_path(path: Path, wall: np.ndarray, pos: np.ndarray, modes: np.ndarray, title: str,
              axis: np.ndarray | None = None) -> None:
    """Fig. 3-5: the executed path inside the tunnel, in 3D and in the XY and XZ views, coloured by
    the mode of law (6)."""
    w = _wall_sample(wall)
    fig = plt.figure(figsize=(15, 5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.scatter(w[:, 0], w[:, 1], w[:, 2], s=0.3, c="0.6", alpha=0.25, depthshade=False)
    views = [(fig.add_subplot(1, 3, 2), 0, 1, "XY view"), (fig.add_subplot(1, 3, 3), 0, 2, "XZ view")]
    for ax, i, j, name in views:
        ax.scatter(w[:, i], w[:, j], s=0.2, c="0.7", alpha=0.3)
        ax.set_title(name)
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
    for mode, colour in MODE_COLOURS.items():
        sel = modes == mode
        if not np.any(sel):
            continue
        p = pos[sel]
        ax3.scatter(p[:, 0], p[:, 1], p[:, 2], s=2, c=colour, label=mode)
        for ax, i, j, _ in views:
            ax.scatter(p[:, i], p[:, j], s=2, c=colour, label=mode)
    ax3.plot(pos[:, 0], pos[:, 1], pos[:, 2], c="k", lw=0.6)
    if axis is not None:
        for ax, i, j, _ in views:
            ax.plot(axis[:, i], axis[:, j], "--", c="tab:green", lw=0.7, label="tunnel axis")
    ax3.scatter(*pos[0], c="tab:green", s=30, marker="o")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    _equal_3d(ax3, np.vstack([w, pos]))
    ax3.set_title(title)
    views[1][0].legend(loc="best", fontsize=8, markerscale=4)
    _save(fig, path)


def _equal_3d(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, span = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)


def plot_position(path: Path, t: np.ndarray, pos: np.ndarray, title: str) -> None:
    """Fig. 6: the time evolution of the vehicle position c(t)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, name in enumerate("xyz"):
        ax.plot(t, pos[:, j], label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def plot_wall_distance(path: Path, t: np.ndarray, true_d: np.ndarray, perceived_d: np.ndarray | None,
                       d_safe: float, title: str, vehicle_radius: float | None = None) -> None:
    """Fig. 7: distance between the vehicle and the tunnel wall versus time, with the safe distance."""
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, true_d, label="true distance to wall", c="tab:blue")
    if perceived_d is not None:
        ax.plot(t, perceived_d, label="distance to perceived (noisy) cloud", c="tab:orange", lw=0.8, alpha=0.8)
    ax.axhline(d_safe, c="tab:red", ls="--", label=f"d_safe = {d_safe:g} m")
    if vehicle_radius is not None:
        ax.axhline(vehicle_radius, c="k", ls=":", label=f"vehicle radius = {vehicle_radius:g} m")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _save(fig, path)


# --- quadrotor flights: the paper's Fig. 15-20 -------------------------------------------------

#: Mission phases of tunnel_control.mission, as the shaded regions of Fig. 15-20.
PHASE_COLOURS = {
    "PREFLIGHT": "#d9d9d9", "ARMING": "#bdbdbd", "TAKEOFF": "#9ecae1", "AUTONOMOUS": "#c7e9c0",
    "TERMINATING": "#fdd0a2", "HOLD": "#dadaeb", "LANDING": "#fcbba1", "LANDED": "#f0f0f0",
    "FAILSAFE_HOLD": "#fee391", "FAILSAFE_LAND": "#fb6a4a",
}


def _shade_phases(ax, t: np.ndarray, phases: np.ndarray, legend: bool = False) -> None:
    """Shade the time axis by mission phase (a region per run of equal phase)."""
    if t.size == 0:
        return
    change = np.flatnonzero(phases[1:] != phases[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [t.size - 1]])
    seen: set[str] = set()
    for a, b in zip(starts, ends, strict=True):
        name = str(phases[a])
        colour = PHASE_COLOURS.get(name, "#ffffff")
        label = name if legend and name not in seen else None
        seen.add(name)
        ax.axvspan(t[a], t[b], color=colour, alpha=0.6, lw=0, label=label)


def plot_velocity_distance(path: Path, t: np.ndarray, vel: np.ndarray, true_d: np.ndarray,
                           perceived_d: np.ndarray, phases: np.ndarray, d_safe: float | None,
                           vehicle_radius: float, title: str) -> None:
    """Fig. 15, 17, 19: the vehicle's velocity and its distance to the closest wall point versus
    time, with the mission phases shaded."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    _shade_phases(ax1, t, phases, legend=True)
    for j, name in enumerate(("v_x", "v_y", "v_z")):
        ax1.plot(t, vel[:, j], lw=1.0, label=name)
    ax1.plot(t, np.linalg.norm(vel, axis=1), c="k", lw=1.2, label="|v|")
    ax1.set_ylabel("velocity (m/s)")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="upper right", fontsize=7, ncol=4)
    ax1.set_title(title)
    _shade_phases(ax2, t, phases)
    ax2.plot(t, true_d, c="tab:blue", label="true distance to the wall")
    ax2.plot(t, perceived_d, c="tab:orange", lw=0.8, label="distance to the closest sensed point")
    if d_safe is not None:
        ax2.axhline(d_safe, c="tab:red", ls="--", lw=0.8, label=f"d_safe = {d_safe:g} m")
    ax2.axhline(vehicle_radius, c="k", ls=":", lw=0.8, label=f"vehicle radius = {vehicle_radius:g} m")
    ax2.set_ylim(bottom=0)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("distance (m)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="upper right", fontsize=7)
    _save(fig, path)


def plot_thrust_attitude(path: Path, t: np.ndarray, thrust: np.ndarray, att_sp: np.ndarray, att: np.ndarray,
                         phases: np.ndarray, max_thrust: float | None, title: str) -> None:
    """Fig. 16, 18, 20: the normalised collective thrust command and the attitude commands
    (with the vehicle's attitude) versus time, mission phases shaded."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    _shade_phases(axes[0], t, phases, legend=True)
    axes[0].plot(t, thrust, c="k", lw=1.0, label="thrust command [0, 1]")
    if max_thrust is not None:
        axes[0].axhline(max_thrust, c="tab:red", ls="--", lw=0.8, label=f"cap {max_thrust:g}")
    axes[0].set_ylim(0, 1)
    axes[0].set_ylabel("thrust")
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[0].set_title(title)
    for ax, j, name in zip(axes[1:], range(3), ("roll", "pitch", "yaw"), strict=True):
        _shade_phases(ax, t, phases)
        ax.plot(t, np.degrees(att_sp[:, j]), c="tab:red", lw=1.0, label=f"{name} command")
        ax.plot(t, np.degrees(att[:, j]), c="tab:blue", lw=0.8, label=name)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    _save(fig, path)


def plot_phase_path(path: Path, wall: np.ndarray, pos: np.ndarray, ref: np.ndarray, phases: np.ndarray,
                    title: str, axis: np.ndarray | None = None) -> None:
    """Top (XY) and side (XZ) views of the flight coloured by mission phase, with the reference."""
    w = _wall_sample(wall)
    fig, axes = plt.subplots(1, 2, figsize=(14, 5))
    for ax, (i, j, name) in zip(axes, ((0, 1, "XY view"), (0, 2, "XZ view")), strict=True):
        ax.scatter(w[:, i], w[:, j], s=0.2, c="0.7", alpha=0.3)
        if axis is not None:
            ax.plot(axis[:, i], axis[:, j], "--", c="tab:green", lw=0.7, label="tunnel axis")
        ax.plot(ref[:, i], ref[:, j], c="k", lw=0.6, ls=":", label="reference")
        for phase in dict.fromkeys(phases.tolist()):
            sel = phases == phase
            colour = PHASE_COLOURS.get(str(phase), "#000000")
            ax.scatter(pos[sel, i], pos[sel, j], s=3, color=colour, edgecolors="none", label=str(phase))
        ax.set_title(f"{title}: {name}")
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.2)
    axes[0].legend(loc="best", fontsize=7, markerscale=3)
    _save(fig, path)


# --- worlds: plan views (docs/worlds.md) --------------------------------------------------------

ROUTE_COLOURS = {"straight": "tab:blue", "main": "tab:blue", "left": "tab:green", "right": "tab:orange"}


def plot_world_plan(path: Path, world, title: str | None = None, section_x: float | None = None) -> None:
    """Top view of a world (its walls cut at the start's height, the clutter's footprints, the
    open spaces, the routes from the start, the junctions, the start and its heading) and its
    cross-section by the plane x = ``section_x`` (default: the first clutter item's or junction's
    x, else an open space's centre, else the start's), seen along +x."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    from tunnel_sim.tunnel_mesh import horizontal_section, plane_section
    from tunnel_sim.worlds import Box

    fig = plt.figure(figsize=(8.0, 6.0))
    grid = fig.add_gridspec(2, 2, height_ratios=(1.6, 1.0), width_ratios=(1.0, 1.3))
    ax = fig.add_subplot(grid[0, :])
    ax_sec = fig.add_subplot(grid[1, 0])
    ax_leg = fig.add_subplot(grid[1, 1])
    ax_leg.axis("off")
    segs = horizontal_section(world.vertices, world.triangles, float(world.start[2]))
    ax.add_collection(LineCollection(segs[:, :, :2], colors="k", linewidths=0.8,
                                     label=f"wall at z = {world.start[2]:.2f} m (start height)"))
    for name, item in world.clutter.items():
        if isinstance(item, Box):
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * item.size[:2] / 2
            xy = corners @ item.rotation[:2, :2] + item.centre[:2]
            ax.add_patch(Polygon(xy, closed=True, fc="tab:red", alpha=0.5,
                                 label=f"{name}: {' x '.join(f'{v:.2f}' for v in item.size)} m"))
        else:
            d = item.p1[:2] - item.p0[:2]
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d) * item.radius
            xy = np.array([item.p0[:2] + n, item.p1[:2] + n, item.p1[:2] - n, item.p0[:2] - n])
            ax.add_patch(Polygon(xy, closed=True, fc="tab:purple", alpha=0.4,
                                 label=f"{name}: diameter {2 * item.radius:.2f} m, axis at z = {item.p0[2]:.2f} m"))
    for name, box in world.open_spaces.items():
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * box.size[:2] / 2
        xy = corners @ box.rotation[:2, :2] + box.centre[:2]
        ax.plot(xy[:, 0], xy[:, 1], ls="--", c="tab:cyan", lw=1.2,
                label=f"open space '{name}': {' x '.join(f'{v:.0f}' for v in box.size)} m")
    for k, (name, route) in enumerate(world.routes.items()):
        ax.plot(route[:, 0], route[:, 1], c=ROUTE_COLOURS.get(name, "tab:gray"), lw=1.4, ls="-" if k == 0 else "--",
                label=f"route '{name}'")
    for i, j in enumerate(world.junctions):
        ax.plot(*j.position[:2], "D", c="tab:red", ms=6, label=None if i else f"{j.kind} junction")
    ax.plot(*world.start[:2], "o", c="k", ms=5, label="start, heading")
    ax.annotate("", xy=world.start[:2] + 3.0 * world.heading[:2], xytext=world.start[:2],
                arrowprops=dict(arrowstyle="->", lw=1.2))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(textwrap.fill(title or world.name, 100), fontsize=9)
    ax.grid(alpha=0.3)
    if section_x is None:
        firsts = [float(c.centre[0]) if isinstance(c, Box) else float((c.p0[0] + c.p1[0]) / 2)
                  for c in world.clutter.values()] + [float(j.position[0]) - 1.0 for j in world.junctions]
        firsts = firsts or [float(b.centre[0]) for b in world.open_spaces.values()]
        section_x = min(firsts) if firsts else float(world.start[0])
    sec = plane_section(world.vertices, world.triangles, np.array([section_x, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    ax_sec.add_collection(LineCollection(sec[:, :, 1:], colors="k", linewidths=0.8))
    on_route = world.axis[int(np.argmin(np.abs(world.axis[:, 0] - section_x)))] if world.axis is not None \
        else world.start
    ax_sec.plot(on_route[1], on_route[2], "o", c="tab:blue", ms=4)
    ax_sec.autoscale_view()
    ax_sec.invert_xaxis()  # seen along +x: left (+y) on the left
    ax_sec.set_aspect("equal", adjustable="datalim")
    ax_sec.set_xlabel("y (m)")
    ax_sec.set_ylabel("z (m)")
    ax_sec.set_title(f"cross-section at x = {section_x:.1f} m (dot: the route)", fontsize=9)
    ax_sec.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    ax_leg.legend(handles, labels, loc="center", fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
