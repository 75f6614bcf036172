"""docs/benchmarks.md as ``tunnelnav bench --markdown`` writes it, on made-up BenchResult rows."""

import argparse

import pytest

from tunnel_bench import command
from tunnel_bench.report import BenchRun, Machine, Moment, format_report, write_report
from tunnel_bench.results import BenchResult

MACHINE = Machine(cpu="Test CPU @ 2.0GHz", logical_cores=4, physical_cores=2, ram_bytes=8 * 2**30,
                  os="Test OS 1 (Linux 6.0)", python="3.12.9", numba="0.61.0")
START = Moment(utc=1_800_000_000.0, load=(1.25, 1.5, 2.0))
END = Moment(utc=1_800_000_090.0, load=(2.5, 1.75, 2.0))
RUNS = [
    BenchRun("kinematic", (BenchResult("kinematic", "world a: cost per cycle", 718.64, "us", "", "107385 points"),
                           BenchResult("kinematic", "world a: real-time factor", 139.2, "x", ">= 100x", "best of 3")),
             12.34),
    BenchRun("perception_codec", (BenchResult("perception", "max |G - G_ref|", 0.004, "cm", "<= 2 cm", "a | b"),),
             1.0),
]


def _rows(text: str, heading: str) -> list[list[str]]:
    """The table rows under "## heading", header first (cells stripped; an escaped pipe is \\0)."""
    block = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in block.splitlines() if line.startswith("| ")]
    return [[c.strip() for c in line.replace("\\|", "\0").strip("|").split("|")] for line in rows]


def test_header_names_the_machine_and_the_load():
    text = format_report(RUNS, MACHINE, START, END, ["kinematic", "perception_codec"])
    assert text.startswith("# Benchmarks\n")
    for fragment in ("Test CPU @ 2.0GHz", "4 logical, 2 physical", "8.0 GiB", "Test OS 1 (Linux 6.0)", "3.12.9",
                     "0.61.0", "2027-01-15 08:00:00 UTC", "2027-01-15 08:01:30 UTC", "1.25 / 1.50 / 2.00",
                     "2.50 / 1.75 / 2.00", "A full run: all 2 benches.",
                     "| benches run | kinematic, perception_codec |"):
        assert fragment in text, fragment


def test_results_grouped_by_bench_with_targets_beside_values():
    text = format_report(RUNS, MACHINE, START, END, ["kinematic", "perception_codec"])
    assert text.index("## kinematic") < text.index("## perception_codec")
    kin = _rows(text, "kinematic")
    assert kin[0] == ["measure", "value", "target", "note"]
    assert kin[1] == ["world a: cost per cycle", "718.6 us", "", "107385 points"]
    assert kin[2] == ["world a: real-time factor", "139.2 x", ">= 100x", "best of 3"]
    assert "12.3 s" in text.split("## kinematic", 1)[1].split("## perception_codec")[0]
    # a pipe inside a cell is escaped, so the row keeps its four cells
    codec = _rows(text, "perception_codec")
    assert codec[1] == ["max \0G - G_ref\0", "0.004 cm", "<= 2 cm", "a \0 b"]


def test_a_partial_run_says_which_benches_did_not_run():
    text = format_report(RUNS, MACHINE, START, END, ["kinematic", "perception_codec", "graph", "control_step"])
    assert "**A partial run**: 2 of 4 benches; not run: graph, control_step." in text


def test_write_report_replaces_the_file(tmp_path):
    path = tmp_path / "docs" / "benchmarks.md"
    write_report(path, RUNS[:1], MACHINE, START, END, ["kinematic"])
    write_report(path, RUNS, MACHINE, START, END, ["kinematic", "perception_codec"])
    assert "## perception_codec" in path.read_text()
    assert [p.name for p in path.parent.iterdir()] == ["benchmarks.md"]


def _args(**kw):
    base = dict(only=[], list=False, json=False, markdown=False, out=None)
    return argparse.Namespace(**{**base, **kw})


def test_the_command_writes_the_report_of_the_benches_it_ran(tmp_path, monkeypatch, capsys):
    fake = {"fast_one": lambda: [BenchResult("g", "thing", 1.5, "ms", "<= 2 ms")],
            "fast_two": lambda: [BenchResult("g", "other", 3.0, "x")],
            "slow": lambda: pytest.fail("not selected, must not run")}
    monkeypatch.setattr(command, "collect", lambda: fake)
    out = tmp_path / "b.md"
    assert command.run(_args(only=["fast"], out=out)) == 0
    text = out.read_text()
    assert "## fast_one" in text and "## fast_two" in text and "## slow" not in text
    assert _rows(text, "fast_one")[1] == ["thing", "1.5 ms", "<= 2 ms", ""]
    assert "**A partial run**: 2 of 3 benches; not run: slow." in text
    assert "thing" in capsys.readouterr().out  # the plain table still goes to stdout


def test_no_matching_bench_is_an_input_error(monkeypatch):
    from tunnel_common.errors import InputError

    monkeypatch.setattr(command, "collect", lambda: {"kinematic": list})
    with pytest.raises(InputError, match="no bench matches --only nothing"):
        command.run(_args(only=["nothing"]))
