"""The generated documentation (docs/parameters.md, README.md's generated blocks) matches the code, and
the generator finds what it is meant to find."""

import shutil
from pathlib import Path

import pytest

from tunnel_bringup import docs_tables as dt
from tunnel_common.params import Param, ParamSet

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def rendered():
    return dt.render()


def test_readme_and_parameters_md_are_current(rendered):
    stale = dt.stale_files(ROOT, rendered)
    assert not stale, (f"{', '.join(str(p.relative_to(ROOT)) for p in stale)} out of date with the code: "
                       "run `python -m tunnel_bringup.docs_tables` and commit")


def test_readme_has_every_generated_block():
    text = (ROOT / "README.md").read_text()
    assert {m.group("name") for m in dt.BLOCK.finditer(text)} == {"key-parameters", "topics", "services"}


def test_every_parameter_of_every_table_is_in_parameters_md(rendered):
    for table in dt.tables():
        section = rendered.parameters.split(f'<a id="{table.key}"></a>', 1)[1].split("<a id=", 1)[0]
        missing = [p.name for p in table.full if f"`{p.name}`" not in section]
        assert not missing, f"{table.key}: {missing}"


def test_check_exits_1_with_a_one_line_hint_then_0_after_regenerating(tmp_path):
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "parameters.md").write_text("# Parameters\n\nold\n")
    readme = (tmp_path / "README.md").read_text()
    (tmp_path / "README.md").write_text(dt.fill_blocks(readme, {"key-parameters": "stale", "topics": "stale",
                                                                "services": "stale"}))
    said: list[str] = []
    assert dt.main(["--check", "--root", str(tmp_path)], say=said.append) == 1
    assert len(said) == 1 and "README.md" in said[0] and "docs/parameters.md" in said[0]
    assert "python -m tunnel_bringup.docs_tables" in said[0]
    assert dt.main(["--root", str(tmp_path)], say=said.append) == 0
    assert dt.main(["--check", "--root", str(tmp_path)], say=said.append) == 0
    assert (tmp_path / "README.md").read_text() == readme


def test_unknown_block_is_an_error():
    with pytest.raises(ValueError, match="unknown generated block 'nope'"):
        dt.fill_blocks("<!-- generated: nope -->\nx\n<!-- end generated -->\n", {"topics": ""})


def test_a_group_shown_before_is_referenced_and_a_changed_one_rendered():
    a = ParamSet("a", (Param("x", 1.0, "the x", "m", greater_than=0.0), Param("y", "s", "the y")))
    changed = a.with_defaults(x=2.0)
    text = dt.render_parameters([
        dt.Table("one", "one", "how", a, (dt.Group("g", a),)),
        dt.Table("two", "two", "how", a, (dt.Group("g", a),)),
        dt.Table("three", "three", "how", changed, (dt.Group("g", changed),)),
    ])
    assert "| `x` | `1` m | > 0 | the x |" in text
    assert "The 2 parameters of [one](#one), same defaults: `x`, `y`." in text.split('<a id="two">')[1]
    assert "| `x` | `2` m | > 0 | the x |" in text.split('<a id="three">')[1]


def test_endpoints_from_source():
    source = '''
from geometry_msgs.msg import PoseStamped
from std_srvs.srv import Trigger
TOPIC = "/a/const"

class N:
    def __init__(self):
        self.create_publisher(PoseStamped, "/a/literal", COMMAND_QOS)
        self.create_subscription(PoseStamped, TOPIC, self.cb, SENSOR_QOS)
        self.create_subscription(PoseStamped, f"/a/{x}", self.cb, qos_profile=LATCHED_QOS)
        self.create_service(Trigger, "/a/srv", self.cb)
'''
    got = dt.endpoints_in_source("n", source)
    assert got == [dt.Endpoint("n", "pub", "/a/literal", "geometry_msgs/PoseStamped", "command"),
                   dt.Endpoint("n", "sub", "/a/const", "geometry_msgs/PoseStamped", "sensor"),
                   dt.Endpoint("n", "sub", "/a/<x>", "geometry_msgs/PoseStamped", "latched"),
                   dt.Endpoint("n", "server", "/a/srv", "std_srvs/Trigger", "")]


def test_the_nodes_endpoints_are_collected_and_explained():
    eps = dt.collect_endpoints()
    assert dt.Endpoint("perception_node", "pub", "/perception/axis", "geometry_msgs/PoseStamped", "command") in eps
    assert dt.Endpoint("navigation_node", "sub", "/perception/axis", "geometry_msgs/PoseStamped", "command") in eps
    assert dt.Endpoint("control_node", "client", "/vehicle/<command>", "std_srvs/Trigger", "") in eps
    assert dt.Endpoint("every node", "pub", "/<node>/status", "diagnostic_msgs/DiagnosticStatus", "command") in eps
    unexplained = sorted({e.topic for e in eps} - set(dt.TOPIC_MEANINGS))
    assert not unexplained, f"add these to tunnel_bringup.docs_tables.TOPIC_MEANINGS: {unexplained}"
