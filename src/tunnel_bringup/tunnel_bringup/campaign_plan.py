"""What a validation campaign flies (``tunnelnav campaign``, docs/campaigns.md): the runs, each
from the campaign's seed and its index alone, so the same options give the same runs in the same
order on any number of workers.

A campaign is ``runs`` tunnels (``world_index`` 0 ... runs - 1). Tunnel ``i`` is of family
``families[i % len(families)]`` (the families share the tunnels evenly) and its seed is
:func:`run_seed` (campaign seed, i): it draws the tunnel's geometry
(:func:`tunnel_sim.procedural.generate`) and seeds the flight's sensing noise (the ``seed`` of
``sim``). Every tunnel is flown once in each cell of the ``--sweep`` grid (the product of the
swept values, the last name varying fastest), so the cells are compared on the same tunnels.

Parameter names (``--param`` / ``--sweep``): a parameter of ``tunnelnav sim --model M``
(``--list-params``), ``noise`` (the sensing noise sigma, m, ``sim --noise``) or ``world.NAME``, a
geometry parameter of the families (``tunnel_sim.procedural.FAMILIES``, checked against its
range), applied to the tunnels of the families that have it.

No Ray here (plain Python, tested alone): :mod:`tunnel_bringup.campaign_engine` flies the runs.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tunnel_common.errors import InputError, ParameterError
from tunnel_common.params import parse_assignments

#: Campaign-level names that are not parameters of the vehicle model.
NOISE = "noise"
WORLD_PREFIX = "world."
MODELS = ("kinematic", "quadrotor")


def run_seed(campaign_seed: int, world_index: int) -> int:
    """The seed of tunnel ``world_index``: a hash of (campaign seed, index) (numpy SeedSequence),
    independent of the order the runs are flown in; < 2**31."""
    return int(np.random.SeedSequence([int(campaign_seed), int(world_index)]).generate_state(1)[0] & 0x7FFFFFFF)


def run_id(world_index: int, cell: int) -> str:
    """``<tunnel>-<cell>``, e.g. ``00012-00``: sorts in flying order."""
    return f"{world_index:05d}-{cell:02d}"


@dataclass(frozen=True)
class RunSpec:
    """One flight of a campaign."""

    run_id: str
    index: int  # position in the campaign's order
    world_index: int
    cell: int
    family: str
    seed: int
    model: str
    flight_params: dict[str, Any]  # --param/--sweep of the model, strings as given (validated by sim)
    world_overrides: dict[str, Any]  # world.NAME values of this family
    noise: float | None  # sensing noise sigma, m (None: the world's, 0)
    duration: float | None  # maximum simulated time, s (None: from the route, campaign_flight)
    swept: dict[str, str]  # the cell's swept values, as given


@dataclass
class CampaignSpec:
    """The options of a campaign (also DIR/campaign.json, compared on ``--resume``)."""

    runs: int
    families: list[str]
    model: str = "kinematic"
    params: dict[str, str] = field(default_factory=dict)
    sweep: dict[str, list[str]] = field(default_factory=dict)
    seed: int = 0
    duration: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def cells(self) -> list[dict[str, str]]:
        """The sweep grid: one dict name -> value per cell (one empty cell without a sweep)."""
        names = list(self.sweep)
        return [dict(zip(names, values, strict=True)) for values in itertools.product(*self.sweep.values())]


def parse_sweep(items: list[str] | None) -> dict[str, list[str]]:
    """``["v=0.3,0.5", "noise=0,0.05"]`` -> ``{"v": ["0.3", "0.5"], "noise": ["0", "0.05"]}``."""
    out: dict[str, list[str]] = {}
    for item in items or ():
        name, sep, values = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--sweep expects NAME=V1,V2,..., got {item!r}")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not vals:
            raise ParameterError(f"--sweep {name} has no values (NAME=V1,V2,...)")
        if len(set(vals)) != len(vals):
            raise ParameterError(f"--sweep {name} repeats a value: {values}")
        if name in out:
            raise ParameterError(f"--sweep {name} is given twice")
        out[name] = vals
    return out


def make_spec(runs: int, families: str | list[str] | None, model: str, params: list[str] | None,
              sweep: list[str] | None, seed: int, duration: float | None = None) -> CampaignSpec:
    """A checked CampaignSpec from the command line's values (InputError: one line)."""
    from tunnel_sim.procedural import FAMILIES

    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError(f"--runs must be a positive integer, got {runs!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {seed!r}")
    if model not in MODELS:
        raise InputError(f"unknown model '{model}' (choose {', '.join(MODELS)})")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration must be a positive number of seconds, got {duration}")
    fams = list(FAMILIES) if families is None else (
        [f.strip() for f in families.split(",") if f.strip()] if isinstance(families, str) else list(families))
    if not fams:
        raise InputError(f"--families is empty (choose among {', '.join(FAMILIES)})")
    for f in fams:
        if f not in FAMILIES:
            raise InputError(f"unknown world family '{f}' (known: {', '.join(FAMILIES)})")
    if len(set(fams)) != len(fams):
        raise InputError(f"--families repeats a family: {','.join(fams)}")
    fixed = parse_assignments(params)
    grid = parse_sweep(sweep)
    both = sorted(set(fixed) & set(grid))
    if both:
        raise InputError(f"{both[0]} is both a --param and a --sweep: give it once")
    spec = CampaignSpec(runs=runs, families=fams, model=model, params=fixed, sweep=grid, seed=seed,
                        duration=duration)
    for cell in spec.cells or [{}]:  # every value of every cell checked before a flight
        _split(spec, {**fixed, **cell}, fams)
    return spec


def _split(spec: CampaignSpec, values: dict[str, str], families: list[str]
           ) -> tuple[dict[str, str], dict[str, dict[str, Any]], float | None]:
    """(model parameters, world overrides per family, noise), every value checked."""
    from tunnel_sim.procedural import FAMILIES
    from tunnel_sim.run import sim_param_set

    pset = sim_param_set(spec.model)
    flight: dict[str, str] = {}
    worlds: dict[str, dict[str, Any]] = {f: {} for f in families}
    noise = None
    for name, value in values.items():
        if name == NOISE:
            try:
                noise = float(value)
            except ValueError:
                raise ParameterError(f"noise needs a number of metres, got {value!r}") from None
            if not (math.isfinite(noise) and noise >= 0):
                raise ParameterError(f"noise must be a non-negative sigma in metres, got {value!r}")
        elif name.startswith(WORLD_PREFIX):
            g = name[len(WORLD_PREFIX):]
            having = [f for f in families if g in FAMILIES[f]]
            if not having:
                raise ParameterError(f"no family of {','.join(families)} has a geometry parameter '{g}'")
            for f in having:
                spec_g = FAMILIES[f][g]
                worlds[f][g] = spec_g.check(name, value)
        elif name == "seed":
            raise ParameterError("seed is the campaign's (--seed): each run's seed is drawn from it")
        else:
            flight[name] = value
    pset.validate(dict(flight))  # unknown names, bad values: one line
    return flight, worlds, noise


def plan_runs(spec: CampaignSpec) -> list[RunSpec]:
    """Every run of the campaign, in order (module docstring)."""
    cells = spec.cells
    split = [_split(spec, {**spec.params, **cell}, spec.families) for cell in cells]
    out = []
    for i in range(spec.runs):
        family = spec.families[i % len(spec.families)]
        seed = run_seed(spec.seed, i)
        for c, (cell, (flight, worlds, noise)) in enumerate(zip(cells, split, strict=True)):
            out.append(RunSpec(run_id=run_id(i, c), index=len(out), world_index=i, cell=c, family=family,
                               seed=seed, model=spec.model, flight_params=dict(flight),
                               world_overrides=dict(worlds[family]), noise=noise, duration=spec.duration,
                               swept=dict(cell)))
    return out
