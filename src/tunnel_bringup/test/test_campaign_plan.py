"""The campaign's plain parts: the plan (seeds, families, sweep grid, checks), Wilson intervals, the summary."""

import json
import math

import pytest

from tunnel_bringup.campaign_plan import make_spec, parse_sweep, plan_runs, run_seed
from tunnel_bringup.campaign_stats import markdown_table, summarize, wilson_interval
from tunnel_common.errors import InputError


def test_run_seeds_depend_on_campaign_seed_and_index_only():
    seeds = [run_seed(7, i) for i in range(50)]
    assert len(set(seeds)) == 50 and all(0 <= s < 2**31 for s in seeds)
    assert seeds == [run_seed(7, i) for i in range(50)]
    assert seeds != [run_seed(8, i) for i in range(50)]


def test_plan_shares_families_and_flies_every_tunnel_in_every_cell():
    spec = make_spec(5, "pipe,drift", "kinematic", ["v=0.5"], ["noise=0,0.05", "world.roughness=0,0.02"], seed=3)
    runs = plan_runs(spec)
    assert len(runs) == 5 * 4 and [r.index for r in runs] == list(range(20))
    assert [r.family for r in runs[::4]] == ["pipe", "drift", "pipe", "drift", "pipe"]
    first = runs[:4]  # tunnel 0 in the four cells: one seed, the grid's values
    assert {r.seed for r in first} == {run_seed(3, 0)} and [r.run_id for r in first][-1] == "00000-03"
    assert [(r.noise, r.world_overrides["roughness"]) for r in first] == [(0.0, 0.0), (0.0, 0.02), (0.05, 0.0),
                                                                          (0.05, 0.02)]
    assert all(r.flight_params == {"v": "0.5"} for r in runs)
    assert plan_runs(spec) == runs


@pytest.mark.parametrize("kwargs, message", [
    (dict(families="pipe,tube"), "unknown world family 'tube'"),
    (dict(sweep=["v="]), "--sweep v has no values"),
    (dict(sweep=["v"]), "--sweep expects NAME=V1,V2"),
    (dict(params=["nope=1"]), "nope"),
    (dict(params=["world.radius=9"]), "outside its range"),
    (dict(params=["world.kind=T"], families="pipe"), "no family of pipe has a geometry parameter 'kind'"),
    (dict(params=["seed=4"]), "seed is the campaign's"),
    (dict(params=["v=1"], sweep=["v=1,2"]), "both a --param and a --sweep"),
    (dict(runs=0), "--runs must be a positive integer"),
    (dict(params=["noise=-1"]), "noise must be a non-negative"),
])
def test_bad_campaign_input_is_one_line(kwargs, message):
    args = dict(runs=2, families=None, model="kinematic", params=[], sweep=[], seed=0) | kwargs
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace("+", r"\+")) as exc:
        make_spec(**args)
    assert "\n" not in str(exc.value)


def test_parse_sweep_keeps_the_order():
    assert parse_sweep(["v=0.3, 0.5", "noise=0"]) == {"v": ["0.3", "0.5"], "noise": ["0"]}


def test_wilson_interval_matches_the_closed_form():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0) and wilson_interval(0, 0) == (0.0, 1.0)


def _row(run_id, family, through, collided, clearance, swept):
    return dict(run_id=run_id, family=family, status="ok", through="true" if through else "false",
                collided="true" if collided else "false", min_wall_distance_m=str(clearance), axis_offset_rms_m="0.1",
                failure="" if through else "collision", swept=json.dumps(swept))


def test_summary_counts_per_family_and_per_swept_value():
    rows = [_row("00000-00", "pipe", True, False, 0.5, {"v": "1"}),
            _row("00000-01", "pipe", False, True, 0.1, {"v": "2"}),
            _row("00001-00", "drift", True, False, 0.7, {"v": "1"}),
            _row("00001-01", "drift", True, False, 0.6, {"v": "2"})]
    rows[3]["status"], rows[3]["through"], rows[3]["min_wall_distance_m"] = "error", "false", ""
    s = summarize(rows, {"families": ["pipe", "drift"], "sweep": {"v": ["1", "2"]}})
    assert (s["n"], s["through"], s["collided"], s["errors"]) == (4, 2, 1, 1)
    assert s["success_rate"] == 0.5 and s["success_ci95"] == list(wilson_interval(2, 4))
    assert s["per_family"]["pipe"]["collision_rate"] == 0.5 and s["per_family"]["drift"]["errors"] == 1
    assert s["per_sweep"]["v"]["1"]["success_rate"] == 1.0 and s["per_sweep"]["v"]["2"]["through"] == 0
    assert s["min_wall_distance_median_m"] == pytest.approx(0.5)
    assert [f["run_id"] for f in s["failures"]] == ["00000-01", "00001-01"]
    table = markdown_table(s)
    assert "| pipe | 2 | 50 % |" in table and table.count("\n") == 4
    assert not math.isnan(s["per_family"]["drift"]["min_wall_distance_median_m"])
