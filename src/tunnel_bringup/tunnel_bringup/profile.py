"""Orchestrator profiles: one YAML file per way of running the stack (config/sim.yaml for the
simulation, config/vehicle.yaml for a real flight controller).

A profile is a ROS 2 parameter file (``<node>: {ros__parameters: {...}}`` sections) plus a
``tunnelnav`` section for the orchestrator itself::

    tunnelnav:
      include: [control.yaml]        # other parameter files (relative to this one), merged first
      rig: rigs/rig1_d435.yaml       # camera rig: sets the camera parameters of the nodes
      nodes: [sim_node, mavlink_bridge_node, perception_node, navigation_node, control_node]
      record: true
      policy: {perception_node: land, ...}   # what a node's death triggers

The orchestrator turns it into ``<run>/params.yaml`` (node sections only: the standard file
that ``--params-file`` reads) with the rig's camera parameters filled in.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from tunnel_common.errors import InputError
from tunnel_common.params import Param, ParamSet, parse_assignments
from tunnel_perception.rig import load_rig, rig_parameters

#: Every node the orchestrator can start: name -> (package, executable).
NODE_TABLE: dict[str, tuple[str, str]] = {
    "sim_node": ("tunnel_sim", "sim_node"),
    "mavlink_bridge_node": ("tunnel_mavlink_bridge", "mavlink_bridge_node"),
    "perception_node": ("tunnel_perception", "perception_node"),
    "navigation_node": ("tunnel_navigation", "navigation_node"),
    "control_node": ("tunnel_control", "control_node"),
    "bag_recorder": ("tunnel_bringup", "bag_recorder"),
}
POLICIES = ("restart", "failsafe", "land", "stop")
#: Start order: the world and the link first, the controller last (it arms when all is up).
START_ORDER = ("bag_recorder", "sim_node", "mavlink_bridge_node", "perception_node", "navigation_node",
               "control_node")

ORCHESTRATOR_PARAMS = ParamSet("tunnelnav profile", (
    Param("include", [""], "parameter files merged before this one (relative to it)"),
    Param("rig", "rigs/rig1_d435.yaml", "camera rig file (relative to the profile, or config/)"),
    Param("nodes", ["sim_node", "mavlink_bridge_node", "perception_node", "navigation_node", "control_node"],
          "nodes to start"),
    Param("record", True, "record every topic into bags/<run>/"),
    Param("recorder_nice", 5, "bag_recorder runs this many nice steps below the flight nodes: on a loaded "
          "computer the bag is written late, the control loop is never starved", at_least=0, at_most=19),
    Param("ready_timeout", 60.0, "every node must be in the graph within this", "s", greater_than=0.0),
    Param("mission_timeout", 300.0, "land and stop after this long", "s", greater_than=0.0),
    Param("landed_grace", 20.0, "after LANDED, wait this long for the disarm before stopping", "s", at_least=0.0),
    Param("land_timeout", 40.0, "on shutdown or a node's death, wait this long for the landing", "s",
          greater_than=0.0),
    Param("fcu_timeout", 20.0, "the flight controller must answer (link up) within this once the nodes are up",
          "s", greater_than=0.0),
    Param("estimator_timeout", 60.0, "before arming, the FCU's estimator reported without a position this long: "
          "stop (control_node does not arm without one; an EKF on GPS may need 40 s)", "s", greater_than=0.0),
    Param("link_lost_grace", 10.0, "link to the FCU lost in flight this long: stop (the autopilot's own "
          "offboard-loss failsafe flies the vehicle)", "s", greater_than=0.0),
    Param("max_restarts", 2, "restarts of one node (policy restart) before it counts as dead", at_least=0),
    Param("policy.sim_node", "stop", "sim_node died: stop (the world is gone)", choices=POLICIES),
    Param("policy.mavlink_bridge_node", "restart", "bridge died: restart it (the FCU's offboard-loss failsafe "
          "lands meanwhile)", choices=POLICIES),
    Param("policy.perception_node", "failsafe", "perception died: control_node's failsafe holds, then lands "
          "(no axis estimates)", choices=POLICIES),
    Param("policy.navigation_node", "failsafe", "navigation died: control_node's failsafe holds, then lands",
          choices=POLICIES),
    Param("policy.control_node", "land", "control died: land through the bridge (the FCU's own landing)",
          choices=POLICIES),
    Param("policy.bag_recorder", "restart", "the recorder died: restart it (a new bag segment)", choices=POLICIES),
))


@dataclass
class Profile:
    path: Path
    settings: dict[str, Any]  # validated tunnelnav section
    nodes: dict[str, dict[str, Any]]  # node name -> ros__parameters

    def node_params(self, name: str) -> dict[str, Any]:
        return self.nodes.setdefault(name, {})

    def params_file_data(self) -> dict[str, Any]:
        return {n: {"ros__parameters": p} for n, p in self.nodes.items() if n in self.settings["nodes"]}


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise InputError(f"cannot read profile {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"profile {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise InputError(f"profile {path} must be a mapping of sections")
    return data


def _node_sections(data: dict[str, Any], source: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for name, section in data.items():
        if name == "tunnelnav":
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}), dict):
            raise InputError(f"{source}: section '{name}' must hold ros__parameters")
        out[name] = dict(section.get("ros__parameters") or {})
    return out


def load_profile(path: str | Path, overrides: list[str] | None = None, config_dir: Path | None = None) -> Profile:
    """Read and validate a profile, apply ``node.param=value`` overrides, fill the rig."""
    path = Path(path)
    data = _read_yaml(path)
    settings_raw = dict(data.get("tunnelnav") or {})
    policy = settings_raw.pop("policy", {}) or {}
    settings_raw.update({f"policy.{k}": v for k, v in policy.items()})
    settings = ORCHESTRATOR_PARAMS.validate(settings_raw)
    unknown = [n for n in settings["nodes"] if n not in NODE_TABLE]
    if unknown:
        raise InputError(f"{path}: unknown node '{unknown[0]}' (known: {', '.join(NODE_TABLE)})")
    nodes: dict[str, dict[str, Any]] = {}
    for inc in [i for i in settings["include"] if i]:
        inc_path = (path.parent / inc) if not Path(inc).is_absolute() else Path(inc)
        for name, params in _node_sections(_read_yaml(inc_path), inc_path).items():
            nodes.setdefault(name, {}).update(params)
    for name, params in _node_sections(data, path).items():
        nodes.setdefault(name, {}).update(params)
    profile = Profile(path, settings, nodes)
    _apply_overrides(profile, overrides or [])
    _apply_rig(profile, config_dir or path.parent)
    settings = profile.settings  # a tunnelnav.* override replaced it
    if settings["record"] and "bag_recorder" not in settings["nodes"]:
        settings["nodes"] = ["bag_recorder", *settings["nodes"]]
    return profile


def _apply_overrides(profile: Profile, overrides: list[str]) -> None:
    """``node.param=value`` (YAML-typed value) or ``tunnelnav.setting=value``."""
    for key, value in parse_assignments(overrides).items():
        node, _, name = key.partition(".")
        if not name:
            raise InputError(f"--param {key}: expected NODE.NAME=VALUE (e.g. control_node.v_avg=0.3)")
        parsed = yaml.safe_load(value) if value else ""
        if node == "tunnelnav":
            profile.settings = ORCHESTRATOR_PARAMS.validate({**profile.settings, name: parsed})
        elif node in NODE_TABLE:
            profile.node_params(node)[name] = parsed
        else:
            raise InputError(f"--param {key}: unknown node '{node}' (known: tunnelnav, {', '.join(NODE_TABLE)})")


def _apply_rig(profile: Profile, config_dir: Path) -> None:
    """The rig's cameras become parameters of perception_node and sim_node (static camera ->
    base_link transforms as parameters), and control_node's cloud heartbeat topics."""
    spec = profile.settings["rig"]
    for base in (profile.path.parent, config_dir):
        if (base / spec).is_file():
            spec = str(base / spec)
            break
    rig = load_rig(spec, search_dirs=(profile.path.parent / "rigs", config_dir / "rigs"))
    cams = rig_parameters(rig)
    for node in ("perception_node", "sim_node"):
        params = profile.node_params(node)
        for k, v in cams.items():
            params.setdefault(k, copy.deepcopy(v))
    profile.node_params("control_node").setdefault("cloud_topics", [c.topic for c in rig.cameras])


def write_params_file(profile: Profile, path: Path) -> None:
    path.write_text(yaml.safe_dump(profile.params_file_data(), sort_keys=False))
