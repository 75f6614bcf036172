import pytest
import yaml

from tunnel_bringup.profile import load_profile, write_params_file
from tunnel_common.errors import InputError


def test_sim_profile_gets_the_rig_and_includes(repo, tmp_path):
    p = load_profile(repo / "config" / "sim.yaml", ["control_node.v_avg=0.3", "sim_node.world=lab1"],
                     config_dir=repo / "config")
    assert p.settings["nodes"][0] == "bag_recorder"  # record: true adds the recorder
    perception = p.node_params("perception_node")
    assert perception["cameras"] == ["front"]
    assert perception["front.topic"] == "/camera/front/points"
    assert len(perception["front.rotation"]) == 4  # the static camera -> base_link transform
    assert p.node_params("sim_node")["front.translation"] == perception["front.translation"]
    control = p.node_params("control_node")
    assert control["v_avg"] == 0.3 and control["cloud_topics"] == ["/camera/front/points"]
    assert "k1" in control  # from the included control.yaml
    assert p.node_params("sim_node")["world"] == "lab1"
    out = tmp_path / "params.yaml"
    write_params_file(p, out)
    data = yaml.safe_load(out.read_text())
    assert {"sim_node", "perception_node", "control_node"} <= set(data) <= set(p.settings["nodes"])
    assert all("ros__parameters" in v for v in data.values())


@pytest.mark.parametrize(("override", "recorded"), [("tunnelnav.fcu_timeout=4", True),
                                                    ("tunnelnav.record=false", False)])
def test_a_tunnelnav_setting_override_keeps_recording_as_set(repo, override, recorded):
    p = load_profile(repo / "config" / "sim.yaml", [override], config_dir=repo / "config")
    assert ("bag_recorder" in p.settings["nodes"]) is recorded


def test_vehicle_profile(repo):
    p = load_profile(repo / "config" / "vehicle.yaml", ["mavlink_bridge_node.fcu_url=/dev/ttyUSB0,57600"],
                     config_dir=repo / "config")
    assert "sim_node" not in p.settings["nodes"]
    assert p.node_params("mavlink_bridge_node")["fcu_url"] == "/dev/ttyUSB0,57600"


@pytest.mark.parametrize(
    ("text", "override", "fragment"),
    [
        ("tunnelnav: {nodes: [sim_node, warp_drive]}", None, "unknown node 'warp_drive'"),
        ("tunnelnav: {policy: {perception_node: panic}}", None, "must be one of restart, failsafe, land, stop"),
        ("tunnelnav: {rig: nowhere.yaml}", None, "rig file nowhere.yaml not found"),
        ("control_node: [1, 2]", None, "must hold ros__parameters"),
        ("{{{", None, "not valid YAML"),
        ("tunnelnav: {}", "v_avg=3", "expected NODE.NAME=VALUE"),
        ("tunnelnav: {}", "robot.v=3", "unknown node 'robot'"),
    ],
)
def test_bad_profiles(tmp_path, repo, text, override, fragment):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        load_profile(path, [override] if override else [], config_dir=repo / "config")
    assert fragment in str(exc.value)
