"""A world file's sidecar for the ROS graph (``tunnelnav demo --world map.pcd``).

``tunnelnav sim`` reads ``<stem>.json`` (next to the file or in ``config/worlds``): its start,
heading and axis, and its ``params`` as the flight's defaults. The demo flies the same world with
the nodes: sim_node is told where to find the sidecar, and each sidecar parameter goes to every
node that has a parameter of that name (perception_node's ``d1``, control_node's ``v_avg``, ...),
before the user's ``-p`` overrides, which win. Built-in worlds keep the profile's parameters.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tunnel_common.params import ParamSet


def node_param_sets() -> dict[str, ParamSet]:
    """The parameters of the nodes a world's parameters may set."""
    from tunnel_control.control_node import CONTROL_NODE_PARAMS
    from tunnel_navigation.navigation_node import NODE_PARAMS as NAVIGATION_NODE
    from tunnel_perception.node import NODE_PARAMS as PERCEPTION_NODE

    return {"perception_node": PERCEPTION_NODE, "navigation_node": NAVIGATION_NODE, "control_node": CONTROL_NODE_PARAMS}


def world_overrides(world: str, config_dirs: tuple[Path, ...],
                    node_sets: dict[str, ParamSet] | None = None) -> list[str]:
    """``NODE.NAME=VALUE`` overrides for flying ``world`` with the graph (none for a built-in world)."""
    from tunnel_sim.worlds import is_builtin, world_file_sidecar

    if is_builtin(world):
        return []
    out = [f"sim_node.world_config_dirs={json.dumps([str(d) for d in config_dirs])}"]
    params: dict[str, Any] = dict(world_file_sidecar(world, config_dirs).get("params", {}))
    for node, ps in (node_sets if node_sets is not None else node_param_sets()).items():
        out += [f"{node}.{name}={json.dumps(value)}" for name, value in params.items() if name in ps.names]
    return out
