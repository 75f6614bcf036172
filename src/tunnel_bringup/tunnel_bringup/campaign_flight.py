"""One flight of a campaign: build the run's tunnel, fly it with ``tunnelnav sim``'s own
:func:`tunnel_sim.run.run_sim` and score it (:func:`tunnel_sim.run.score_flight`), as a results row.

The tunnel is written as ``world.ply`` with its sidecar ``world.ply.json`` (start, heading, axis,
Table I defaults, noise; :func:`tunnel_sim.worlds.load_world`) and flown *from that file*, so a
failed run's folder is flown again, identically, by the command in its ``reproduce.txt``
(``./tunnelnav sim --world DIR/failures/<id>/world.ply ...``).

``through``: not collided and the flight ended within ``d2`` + half the tunnel's size of the far
end of its axis (the farthest section plane, at d2, leaves the tunnel there and law (6) stops
with an empty section; the quadrotor lands), or, for a ``chamber`` tunnel, inside the chamber.

No Ray here: :mod:`tunnel_bringup.campaign_engine` runs :func:`fly_run` as a task.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_bringup.campaign_plan import RunSpec

#: Default flight duration: this many times the route's length at the cruise speed, plus TAKEOFF_S.
DURATION_FACTOR = 2.0
TAKEOFF_S = 20.0
MAX_DURATION_S = 900.0
#: The files of a failed run's folder (DIR/failures/<id>/).
FAILURE_FILES = ("world.ply", "world.ply.json", "trajectory.csv", "summary.json", "reproduce.txt")

#: results.csv columns, in order (docs/campaigns.md).
COLUMNS = ("run_id", "family", "seed", "model", "status", "collided", "through", "min_wall_distance_m",
           "axis_offset_rms_m", "progress_fraction", "end_gap_m", "flight_time_s", "wall_s", "failure",
           "size_m", "bend_angle_deg", "slope_deg", "narrowing", "roughness_m", "variant", "noise_m", "duration_s",
           "swept", "params", "geometry", "world_index", "cell", "attempts")


@dataclass
class RunOutcome:
    """A finished flight: its results row and, for a failed one, its folder's files (name -> bytes)."""

    row: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return bool(self.files)


def geometry_columns(geometry: dict[str, Any]) -> dict[str, Any]:
    """The drawn geometry's columns common to every family: size_m (drift width or pipe diameter),
    bend_angle_deg, slope_deg, narrowing (0 where a family has none), roughness_m, variant (the
    family's choice: profile, junction kind, clutter items)."""
    fam = geometry["family"]
    size = 2 * geometry["radius"] if fam == "pipe" else geometry["width"]
    variant = {"junction": geometry.get("kind"), "clutter": geometry.get("items"), "pipe": "circle"}.get(
        fam, geometry.get("profile"))
    if fam == "junction" or fam == "clutter":
        variant = f"{geometry.get('profile')} {variant}"
    return dict(size_m=size, bend_angle_deg=geometry.get("bend_angle", 0.0), slope_deg=geometry.get("slope", 0.0),
                narrowing=geometry.get("narrowing", 1.0), roughness_m=geometry.get("roughness_m", 0.0),
                variant=variant or "")


def write_world_files(world, folder: Path) -> Path:
    """``folder/world.ply`` and its sidecar (what :func:`tunnel_sim.worlds.load_world` reads)."""
    from tunnel_sim.outputs import write_json
    from tunnel_sim.worlds import save_world_ply

    ply = folder / "world.ply"
    save_world_ply(world, ply)
    sidecar = dict(description=world.description, start=world.start.tolist(), heading=world.heading.tolist(),
                   axis=world.axis.tolist(), closed=world.closed, noise=world.noise, params=world.params,
                   geometry=world.geometry)
    write_json(folder / "world.ply.json", sidecar)
    return ply


def flight_duration(world, model: str, params: dict[str, Any]) -> float:
    """DURATION_FACTOR x the route's length at the cruise speed (``v_avg`` of the quadrotor's
    velocity mode, else ``v``) + TAKEOFF_S, at most MAX_DURATION_S."""
    from tunnel_sim.run import sim_param_set
    from tunnel_sim.scoring import AxisTrack

    pset = sim_param_set(model)
    p = pset.with_defaults(**{k: v for k, v in world.params.items() if k in pset.names}).validate(dict(params))
    speed = float(p.get("v_avg", p.get("v")))
    track = AxisTrack(world.axis)
    s0, _ = track.project(world.start[None])
    remaining = track.length - float(s0[0])
    return float(min(MAX_DURATION_S, DURATION_FACTOR * remaining / speed + TAKEOFF_S))


def _reproduce_command(run: RunSpec, params: dict[str, Any], duration: float, noise: float) -> str:
    args = [f"--world DIR/failures/{run.run_id}/world.ply", f"--model {run.model}", f"--duration {duration:.6g}",
            f"--noise {noise:.6g}"] + [f"--param {k}={v}" for k, v in params.items()]
    return "./tunnelnav sim " + " ".join(args) + "\n"


def fly_run(run: RunSpec, keep: Path | None = None) -> RunOutcome:
    """Build, fly and score one run (module docstring). ``keep``: copy the run's folder there too
    (tests, benches). Bad input raises InputError; anything else raised is the flight's crash."""
    from tunnel_sim.outputs import read_trajectory
    from tunnel_sim.procedural import generate
    from tunnel_sim.run import SimRequest, run_sim
    from tunnel_sim.scoring import AxisTrack

    t0 = time.perf_counter()
    world = generate(run.family, run.seed, **run.world_overrides)
    params = {**run.flight_params, "seed": run.seed}
    duration = run.duration if run.duration is not None else flight_duration(world, run.model, params)
    noise = run.noise if run.noise is not None else world.noise
    folder = Path(tempfile.mkdtemp(prefix=f"campaign-{run.run_id}-"))
    try:
        ply = write_world_files(world, folder)
        summary = run_sim(SimRequest(world=str(ply), model=run.model, params=dict(params), duration=duration,
                                     noise=noise, out=folder, plots=False), log=lambda _m: None)
        traj = read_trajectory(folder / "trajectory.csv")
        pos = np.stack([traj["x"], traj["y"], traj["z"]], axis=1)
        track = AxisTrack(world.axis)
        s, _ = track.project(np.vstack([world.start[None], pos[-1:]]))
        end_gap = max(track.length - float(s[1]), 0.0)
        d2 = float(summary["params"].get("d2", 0.0))
        size = _size(world.geometry)
        chamber = world.open_spaces.get("chamber")
        if chamber is not None:
            arrived = bool(np.any(chamber.contains(pos[np.all(np.isfinite(pos), axis=1)])))
        else:
            arrived = end_gap <= d2 + size / 2
        collided = bool(summary["collided"])
        through = arrived and not collided
        failure = "" if through else (summary["stop_reason"] if collided else
                                      f"{summary['stop_reason']}; ended {end_gap:.1f} m before the end")
        row = dict(run_id=run.run_id, family=run.family, seed=run.seed, model=run.model, status="ok",
                   collided=collided, through=through, min_wall_distance_m=summary["min_wall_distance_m"],
                   axis_offset_rms_m=summary.get("axis_offset_rms_m"), progress_fraction=summary["progress_fraction"],
                   end_gap_m=end_gap, flight_time_s=summary["flight_time_s"], wall_s=time.perf_counter() - t0,
                   failure=failure, **geometry_columns(world.geometry), noise_m=noise, duration_s=duration,
                   swept=run.swept, params={k: v for k, v in params.items() if k != "seed"},
                   geometry=world.geometry, world_index=run.world_index, cell=run.cell, attempts=1)
        files: dict[str, bytes] = {}
        if not through:
            (folder / "reproduce.txt").write_text(_reproduce_command(run, params, duration, noise))
            files = {name: (folder / name).read_bytes() for name in FAILURE_FILES}
        if keep is not None:
            shutil.copytree(folder, keep, dirs_exist_ok=True)
        return RunOutcome(row, files)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def error_row(run: RunSpec, reason: str, wall_s: float, attempts: int) -> dict[str, Any]:
    """The row of a run that crashed or hung on every attempt (status ``error``)."""
    nan = math.nan
    return dict(run_id=run.run_id, family=run.family, seed=run.seed, model=run.model, status="error",
                collided=False, through=False, min_wall_distance_m=nan, axis_offset_rms_m=nan, progress_fraction=nan,
                end_gap_m=nan, flight_time_s=nan, wall_s=wall_s, failure=reason, size_m=nan, bend_angle_deg=nan,
                slope_deg=nan, narrowing=nan, roughness_m=nan, variant="", noise_m=run.noise, duration_s=run.duration,
                swept=run.swept, params=run.flight_params, geometry={}, world_index=run.world_index, cell=run.cell,
                attempts=attempts)


def _size(geometry: dict[str, Any]) -> float:
    return float(min(geometry.get("width_m", math.inf), geometry.get("height_m", math.inf),
                     2 * geometry.get("radius_m", math.inf)))


def encode_cell(value: Any) -> str:
    """A results.csv cell: dicts as compact JSON, NaN/None empty, floats with 6 significant digits."""
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_json_default)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
