"""``tunnelnav sim``: load a world, fly it with a vehicle model, score the flight against the
true wall and write trajectory.csv, world.ply, summary.json and the plots."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import angle_between, unit
from tunnel_common.params import Param, ParamSet
from tunnel_common.progress import Say, bar, quiet
from tunnel_control.mission import NEAR_FLOOR
from tunnel_navigation.law import MODE_COAST, MODE_M1, MODE_M2, MODE_M3
from tunnel_sim import plots
from tunnel_sim.kinematic_sim import KINEMATIC_PARAMS, FlightLog, fly_kinematic
from tunnel_sim.outputs import TrajectoryWriter, write_json, write_trajectory
from tunnel_sim.quadrotor_sim import QUADROTOR_SIM_PARAMS, fly_quadrotor
from tunnel_sim.scoring import (
    AxisTrack,
    WallSurface,
    axis_offset_rms,
    first_inside,
    line_progress,
    nan_min,
    path_length,
    route_scores,
)
from tunnel_sim.worlds import FILE_WORLD_PARAMS, SCENARIOS, World, load_world, save_world_ply

SIM_PARAMS = ParamSet(
    "sim",
    (
        Param("vehicle_radius", 0.25, "radius of the vehicle: closer to the true wall than this is a collision",
              "m", greater_than=0.0),
        Param("seed", 0, "random seed of the sensing noise", at_least=0),
    ),
)

FlyFunction = Callable[..., FlightLog]


def _fly_kinematic(world: World, params: dict[str, Any], duration: float, noise: float, surface: WallSurface,
                   on_sample: Callable[..., None], say: Say = quiet) -> FlightLog:
    return fly_kinematic(world, params, duration, noise=noise, seed=params["seed"], surface=surface,
                         on_sample=on_sample)


def _fly_quadrotor(world: World, params: dict[str, Any], duration: float, noise: float, surface: WallSurface,
                   on_sample: Callable[..., None], say: Say = quiet) -> FlightLog:
    from tunnel_perception import kernels

    kernels.warm_up(say=say)  # the robust pipeline's, before the flight starts the clock
    return fly_quadrotor(world, params, duration, noise=noise, surface=surface, on_sample=on_sample)


#: Vehicle models of ``tunnelnav sim --model``. Each flies ``world`` and returns a FlightLog; ``say``
#: hears its progress lines (e.g. loading the kernels).
FLIGHT_MODELS: dict[str, FlyFunction] = {"kinematic": _fly_kinematic, "quadrotor": _fly_quadrotor}
#: Extra parameter sets a model accepts (``--param``), merged with the navigation ones.
MODEL_PARAMS: dict[str, ParamSet] = {"kinematic": KINEMATIC_PARAMS, "quadrotor": QUADROTOR_SIM_PARAMS}


def sim_param_set(model: str) -> ParamSet:
    return MODEL_PARAMS[model].merged(FILE_WORLD_PARAMS, SIM_PARAMS, name=f"sim --model {model}")


@dataclass
class SimRequest:
    world: str
    model: str = "kinematic"
    params: dict[str, Any] | None = None
    start: list[float] | None = None
    heading: list[float] | None = None
    duration: float | None = None
    noise: float | None = None
    out: Path = Path("runs/sim")
    plots: bool = True


def describe_world(world: World) -> str:
    """``name (N wall points[, T triangles])``: a world in one line, for progress lines."""
    mesh = f", {world.triangles.shape[0]} triangles" if world.has_mesh else ""
    return f"{world.name} ({world.points.shape[0]} wall points{mesh})"


def run_sim(req: SimRequest, config_dirs: tuple[Path, ...] = (), log: Callable[[str], None] | None = None,
            progress: Say | None = None) -> dict[str, Any]:
    """Run one simulation; returns the summary (also written to ``req.out/summary.json``).
    ``progress`` hears what each long step is doing (world loaded, kernels, flight, plots); the
    flight also draws a bar on a terminal then."""
    log = log or (lambda m: print(m, file=sys.stderr))
    say = progress or quiet
    if req.model not in FLIGHT_MODELS:
        raise InputError(f"unknown model '{req.model}' (choose {', '.join(FLIGHT_MODELS)})")
    pset = sim_param_set(req.model)
    user = dict(req.params or {})
    pset.validate(user)  # unknown names and bad values fail before the world is loaded
    say(f"loading world {req.world}...")
    t0 = time.perf_counter()
    world = load_world(req.world, user, req.start, req.heading, config_dirs)
    scenario_defaults = {k: v for k, v in world.params.items() if k in pset.names}
    params = pset.with_defaults(**scenario_defaults).validate(user)
    duration = req.duration if req.duration is not None else _default_duration(world)
    noise = req.noise if req.noise is not None else world.noise
    if not (duration > 0 and math.isfinite(duration)):
        raise InputError(f"--duration must be a positive number of seconds, got {duration}")
    if not (noise >= 0 and math.isfinite(noise)):
        raise InputError(f"--noise must be a non-negative standard deviation in metres, got {noise}")

    surface = WallSurface(world)
    say(f"world {describe_world(world)}: loaded in {time.perf_counter() - t0:.1f} s")
    start_clearance = float(surface.distance(world.start[None])[0])
    if start_clearance <= params["vehicle_radius"]:
        raise InputError(f"start {world.start.tolist()} is {start_clearance:.2f} m from the wall, inside "
                         f"the vehicle radius {params['vehicle_radius']:g} m: choose a start inside the tunnel")
    if surface.is_inside(world.start) is False:
        raise InputError(f"start {world.start.tolist()} is outside the tunnel's wall: choose a start inside it")
    if "d_sensing" in params and start_clearance > params["d_sensing"]:
        raise InputError(f"start {world.start.tolist()} is {start_clearance:.1f} m from the nearest wall, beyond "
                         f"d_sensing = {params['d_sensing']:g} m: choose a start inside the tunnel")
    out = Path(req.out)
    out.mkdir(parents=True, exist_ok=True)
    traj_path = out / "trajectory.csv"
    with TrajectoryWriter(traj_path) as writer:
        fly = FLIGHT_MODELS[req.model]
        flown: list[Any] = []  # the bar of simulated seconds, from the first sample (after the model's set-up lines)

        def on_sample(t: float, c: np.ndarray, V: np.ndarray, mode: str) -> None:
            if not flown:
                say(f"flying the {req.model} model (at most {duration:g} s of simulated time)...")
                flown.append(bar(duration, "s", "fly", enabled=progress is not None))
            writer.write(t, c, V, mode)
            flown[0].update(min(t, duration) - flown[0].n)

        try:
            flight = fly(world, params, duration, noise, surface, on_sample, say=say)
        finally:
            for b in flown:
                b.close()
        say(f"flown {flight.t[-1] if flight.t else 0.0:.1f} s of simulated time in {flight.wall_clock_s:.1f} s")
    summary, arrays = score_flight(world, flight, params, surface, req.model, noise, duration)
    extra_summary = getattr(flight, "extra_summary", None)  # model-specific fields (quadrotor: thrust, phases)
    if extra_summary is not None:
        summary.update(extra_summary(arrays, params))
    if summary["collided"]:  # the streamed CSV went on past the collision: rewrite it to the collision
        n = arrays["t"].shape[0]
        write_trajectory(traj_path, arrays["t"][:n], arrays["pos"][:n], arrays["vel"][:n], arrays["mode"][:n])
    save_world_ply(world, out / "world.ply")
    write_json(out / "summary.json", summary)
    if req.plots:
        say(f"writing the plots to {out}...")
        write_plots(out, world, arrays, params, noise, title=f"world {world.name} ({req.model})")
        extra_plots = getattr(flight, "write_plots", None)  # quadrotor: Fig. 15-20
        if extra_plots is not None:
            extra_plots(out, arrays, params, title=f"world {world.name} ({req.model})")
    log(f"sim {world.name}: {summary['stop_reason']}; progress {summary['progress_m']:.1f} m, "
        f"min wall distance {summary['min_wall_distance_m']:.2f} m, collided={summary['collided']}")
    return summary


def _default_duration(world: World) -> float:
    sc = SCENARIOS.get(world.name) if world.source == "builtin" else None
    return sc.default_duration if sc else 120.0


def score_flight(world: World, flight: FlightLog, params: dict[str, Any], surface: WallSurface, model: str,
                 noise: float, duration: float) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Summary of a flight against the true wall: collision (closer than the vehicle radius or a
    path segment through the mesh), min distance, progress along the axis, mode shares; for a
    world with routes, the offset from and fraction of each route, and when the flight entered
    each open space (None: never)."""
    a = flight.arrays()
    true_d = surface.distance(a.get("clearance_pos", a["pos"]))  # a model may judge clearance elsewhere
    collided_at = None
    close = np.flatnonzero(true_d < params["vehicle_radius"])
    crossing = surface.first_crossing(a.get("clearance_pos", a["pos"]))
    candidates = [int(close[0])] if close.size else []
    if crossing is not None:
        candidates.append(crossing + 1)
    if candidates:
        collided_at = min(candidates)
        n = collided_at + 1
        flight.truncate(n)
        a = {k: v[:n] for k, v in a.items()}
        true_d = true_d[:n]
        flight.stop_reason = f"collision with the wall at t = {a['t'][-1]:.1f} s"
    # the statistic is the flight's: on the floor by intent the judged distance is the landing gear's
    near_floor = np.isin(a["mode"], list(NEAR_FLOOR))
    flown_d = true_d if np.all(near_floor) else np.where(near_floor, np.nan, true_d)
    pos = a["pos"]
    if world.axis is not None:
        track = AxisTrack(world.axis, world.closed)
        prog = track.progress(pos)
        s_start, r_start = track.project(pos[:1])
        axis_len = track.length
        remaining = axis_len if world.closed else max(axis_len - float(s_start[0]), 1e-9)
        i = min(int(np.searchsorted(track.s0, s_start[0])), track.d.shape[0] - 1)
        heading_err = angle_between(world.heading, track.d[i])
    else:
        prog = line_progress(pos, world.heading)
        axis_len, remaining, r_start, heading_err = math.nan, math.nan, [math.nan], math.nan
    progress = float(prog[-1]) if prog.size else 0.0
    delta = params["delta"] if "delta" in params else float(np.median(np.diff(a["t"]))) if a["t"].size > 1 else 0.0
    modes = a["mode"]
    times = {m: float(np.count_nonzero(modes == m) * delta) for m in (MODE_M1, MODE_M2, MODE_M3, MODE_COAST)}
    law_time = max(times[MODE_M1] + times[MODE_M2], 1e-9)
    flight_time = float(a["t"][-1]) if a["t"].size else 0.0
    eps0 = params["v"] * params["delta"] if "v" in params else math.nan
    summary: dict[str, Any] = {
        "world": world.name,
        "world_source": world.source,
        "description": world.description,
        "model": model,
        "collided": collided_at is not None,
        "min_wall_distance_m": nan_min(flown_d),
        "min_wall_distance_t_s": float(a["t"][int(np.nanargmin(flown_d))]) if np.any(np.isfinite(flown_d))
        else math.nan,
        "min_perceived_wall_distance_m": nan_min(a["perceived"]) if noise > 0 else None,
        "d_safe_m": params.get("d_safe"),
        "vehicle_radius_m": params["vehicle_radius"],
        "progress_m": progress,
        "axis_length_m": axis_len,
        "progress_fraction": progress / remaining if math.isfinite(remaining) else None,
        "loops": progress / axis_len if world.closed else None,
        "path_length_m": path_length(pos),
        "flight_time_s": flight_time,
        "time_in_mode_s": times,
        "m1_share": times[MODE_M1] / law_time,
        "m2_share": times[MODE_M2] / law_time,
        "stop_reason": flight.stop_reason,
        "steps": int(a["t"].size),
        "duration_limit_s": duration,
        "noise_sigma_m": noise,
        "wall_clock_s": flight.wall_clock_s,
        "realtime_factor": flight_time / flight.wall_clock_s if flight.wall_clock_s > 0 else None,
        "assumption_3_1": {
            "heading_error_rad": heading_err,
            "within_alpha": bool(heading_err < params["alpha"]) if math.isfinite(heading_err) and "alpha" in params
            else None,
            "start_axis_offset_m": float(r_start[0]),
            "within_R_minus_eps0": bool(r_start[0] <= params["r"] - eps0) if math.isfinite(r_start[0])
            and "r" in params and math.isfinite(eps0) else None,
        },
        "start": world.start.tolist(),
        "heading": unit(world.heading).tolist(),
        "params": params,
    }
    if world.axis is not None:  # how well the axis was followed: in the air (the quadrotor starts on the floor)
        flying = ~np.isin(modes, list(NEAR_FLOOR))
        summary["axis_offset_rms_m"] = axis_offset_rms(pos[flying], world.axis) if np.any(flying) else None
    if world.routes:
        summary["routes"] = route_scores(world, pos, surface)
    if world.open_spaces:
        entered = {name: first_inside(pos, box) for name, box in world.open_spaces.items()}
        summary["entered_open_space_t_s"] = {name: None if i is None else float(a["t"][i])
                                             for name, i in entered.items()}
    a["true_distance"] = true_d
    return summary, a


def write_plots(out: Path, world: World, a: dict[str, np.ndarray], params: dict[str, Any], noise: float,
                title: str) -> None:
    """path.png (Fig. 3-5), position.png (Fig. 6), wall_distance.png (Fig. 7)."""
    plots.plot_path(out / "path.png", world.points, a["pos"], a["mode"], title, world.axis)
    plots.plot_position(out / "position.png", a["t"], a["pos"], title)
    plots.plot_wall_distance(out / "wall_distance.png", a["t"], a["true_distance"],
                             a["perceived"] if noise > 0 else None, params.get("d_safe", 0.0), title,
                             params["vehicle_radius"])
