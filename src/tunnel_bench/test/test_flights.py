"""The flights bench: its world list and the row a flight becomes (the flights themselves are the
simulator's, tested in tunnel_sim)."""

from __future__ import annotations

import math
from pathlib import Path

from tunnel_bench.flights import MINE, _cycle_row, _row, flight_worlds, fly_world


def test_the_family_is_flown_and_the_mine_only_when_its_map_is_there(tmp_path):
    (tmp_path / "repo").mkdir()
    worlds = flight_worlds(tmp_path / "repo")
    assert {"lab1", "lab2", "lab3", "a", "g", "t_junction", "duct", "machine", "floor_block"} <= set(worlds)
    assert not any(w.endswith(MINE) for w in worlds)
    data = tmp_path / "shared" / "data"
    data.mkdir(parents=True)
    (data / MINE).write_text("")
    assert flight_worlds(tmp_path / "repo")[-1] == str(data / MINE)


def test_a_flight_becomes_one_row_with_its_figures():
    row = _row({"world": "/x/lab2.ply", "collided": False, "fraction": 0.84, "rms": 0.28, "clearance": 0.61,
                "d_safe": 0.45, "speed": 0.39, "time": 23.0, "ended": "fewer than 2 valid points"})
    assert row.name == "lab2: axis flown" and abs(row.value - 84.0) < 1e-9 and row.unit == "%"
    assert "RMS <= 0.25 m" in row.target
    for words in ("no collision", "axis RMS 0.28 m", "closest airborne 0.61 m (d_safe 0.45 m)", "0.39 m/s",
                  "ended: fewer than 2 valid points"):
        assert words in row.note, row.note
    assert "COLLIDED" in _row({"world": "a", "collided": True, "fraction": None, "rms": None, "clearance": None,
                               "d_safe": 0.45, "speed": None, "time": None, "ended": "time limit"}).note


def test_a_world_that_cannot_be_flown_is_a_row_that_says_why(tmp_path):
    r = fly_world(str(tmp_path / "missing.ply"), str(Path.cwd()))
    assert "does not exist" in r["error"]
    row = _row(r)
    assert math.isnan(row.value) and row.note.startswith("not flown:")


def test_the_mine_flight_reports_its_perception_cycle_time():
    row = _cycle_row({"world": f"/d/{MINE}", "cycle_ms": {"p50": 4.2, "p99": 8.8}})
    assert row.name.endswith("perception cycle p50 / p99") and row.value == 4.2 and row.unit == "ms"
    assert "p99 8.80 ms" in row.note and "<= 5 ms" in row.target
    assert _cycle_row({"world": f"/d/{MINE}", "cycle_ms": None}) is None
