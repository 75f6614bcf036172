"""`tunnelnav demo --world map.pcd`: the map's sidecar reaches sim_node and the nodes."""

from __future__ import annotations

import json

from tunnel_bringup.world_overrides import world_overrides
from tunnel_common.params import Param, ParamSet

NODES = {"perception_node": ParamSet("p", (Param("d1", 1.25, ""), Param("d2", 1.75, ""))),
         "control_node": ParamSet("c", (Param("v_avg", 0.4, ""),))}


def test_a_map_s_sidecar_parameters_go_to_the_nodes_that_have_them(tmp_path):
    world = tmp_path / "drift.pcd"
    world.write_text("")
    conf = tmp_path / "worlds"
    conf.mkdir()
    (conf / "drift.json").write_text(json.dumps({"start": [0, 0, 1], "heading": [1, 0, 0],
                                                 "params": {"d1": 1.0, "v_avg": 0.8, "branch_gate": 5.0}}))
    out = world_overrides(str(world), (conf,), NODES)
    assert out[0] == f"sim_node.world_config_dirs={json.dumps([str(conf)])}"
    assert set(out[1:]) == {"perception_node.d1=1.0", "control_node.v_avg=0.8"}  # branch_gate: no node has it


def test_a_built_in_world_keeps_the_profile_and_a_map_without_sidecar_only_finds_none(tmp_path):
    assert world_overrides("lab2", (tmp_path,), NODES) == []
    assert world_overrides(str(tmp_path / "bare.ply"), (tmp_path,), NODES) == [
        f"sim_node.world_config_dirs={json.dumps([str(tmp_path)])}"]
