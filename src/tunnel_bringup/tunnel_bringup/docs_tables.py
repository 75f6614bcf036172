"""The generated parts of the documentation: parameter tables from the ParamSets, topic and service
tables from the nodes' sources.

``python -m tunnel_bringup.docs_tables`` rewrites ``docs/parameters.md`` (every parameter of every node
and command) and the blocks of ``README.md`` between ``<!-- generated: NAME -->`` and
``<!-- end generated -->`` (the key parameters, the topics, the services). ``--check`` writes nothing
and exits 1 with a one-line hint when a file differs from what the code says.

Parameters come from the ParamSets themselves (name, default, unit, bounds, description), so a
parameter added to a node appears on regenerating. Topics are collected from the ``create_publisher``
/ ``create_subscription`` / ``create_service`` / ``create_client`` calls of the node modules (read as
source, nothing is started); their meanings are :data:`TOPIC_MEANINGS` here.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib.util
import math
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tunnel_common.params import Param, ParamSet

# --- parameter tables -----------------------------------------------------------------------


@dataclass(frozen=True)
class Group:
    """A labelled part of a table: the parameters of ``params`` (names carrying ``prefix``)."""

    label: str
    params: ParamSet
    prefix: str = ""


@dataclass(frozen=True)
class Table:
    """Every parameter one program accepts (``full``), shown in ``groups``."""

    key: str  # anchor in docs/parameters.md
    title: str
    how: str  # how the parameters are set, one sentence
    full: ParamSet
    groups: tuple[Group, ...] = ()


def _prefixed(ps: ParamSet, prefix: str) -> ParamSet:
    return ParamSet(ps.name, tuple(dataclasses.replace(p, name=prefix + p.name) for p in ps))


def tables() -> list[Table]:
    """Every parameter table, in the order of docs/parameters.md (imports the packages)."""
    from tunnel_bringup.bag_recorder import RECORDER_PARAMS
    from tunnel_bringup.profile import ORCHESTRATOR_PARAMS
    from tunnel_control import control_core, hover_thrust, mission, reference, smc
    from tunnel_control.control_node import CONTROL_NODE_PARAMS
    from tunnel_control.control_node import NODE_PARAMS as CONTROL_OWN
    from tunnel_mavlink_bridge.params import BRIDGE_PARAMS
    from tunnel_navigation.core import CORE_PARAMS as NAVIGATION_CORE
    from tunnel_navigation.law import NAVIGATION_PARAMS
    from tunnel_navigation.navigation_node import NODE_PARAMS as NAVIGATION_NODE
    from tunnel_perception.core import CORE_PARAMS as PERCEPTION_CORE
    from tunnel_perception.node import NODE_PARAMS as PERCEPTION_NODE
    from tunnel_perception.pipeline import PERCEPTION_PARAMS
    from tunnel_perception.rig import camera_param_set
    from tunnel_sim.kinematic_sim import KINEMATIC_PARAMS
    from tunnel_sim.quadrotor_sim import SIM_ONLY_PARAMS
    from tunnel_sim.run import SIM_PARAMS, sim_param_set
    from tunnel_sim.sim_fcu import SIM_FCU_PARAMS
    from tunnel_sim.sim_node import BASE_PARAMS as SIM_NODE_BASE
    from tunnel_sim.sim_node import sim_node_params
    from tunnel_sim.worlds import FILE_WORLD_PARAMS

    camera = camera_param_set("<name>")
    control_groups = (
        Group("sliding-mode controller (15)-(24), (28)", smc.CONTROLLER_PARAMS),
        Group("hover-thrust estimator", hover_thrust.HOVER_THRUST_PARAMS),
        Group("trajectories (25)-(27), trapezoid, velocity mode", reference.TRAJECTORY_PARAMS),
        Group("mission and failsafes", mission.MISSION_PARAMS),
        Group("control loop", control_core.LOOP_PARAMS),
    )
    perception_groups = (
        Group("estimator (Section 5.4)", PERCEPTION_PARAMS),
        Group("rate budget, merging, heading, step-9 gating", PERCEPTION_CORE),
    )
    ros = "`--ros-args -p NAME:=VALUE`, or the node's section of a `--params-file`"
    return [
        Table("perception_node", "perception_node", f"`ros2 run tunnel_perception perception_node`: {ros}; "
              "`tunnelnav demo/fly -p perception_node.NAME=VALUE`.",
              PERCEPTION_NODE.merged(camera),
              (*perception_groups, Group("node", PERCEPTION_NODE), Group("per camera (one set per name in "
                                                                          "`cameras`)", camera))),
        Table("navigation_node", "navigation_node", f"`ros2 run tunnel_navigation navigation_node`: {ros}.",
              NAVIGATION_NODE, (Group("law (6)", NAVIGATION_PARAMS), Group("node", NAVIGATION_CORE))),
        Table("control_node", "control_node", f"`ros2 run tunnel_control control_node`: {ros} "
              "(`config/control.yaml` holds the tuned values).",
              CONTROL_NODE_PARAMS, (*control_groups, Group("node", CONTROL_OWN))),
        Table("mavlink_bridge_node", "mavlink_bridge_node", f"`ros2 run tunnel_mavlink_bridge mavlink_bridge_node`: "
              f"{ros} (`config/bridge.yaml`: the vehicle; `config/bridge_sim.yaml`: sim_fcu or PX4 SITL).",
              BRIDGE_PARAMS),
        Table("sim_fcu", "sim_fcu", "`ros2 run tunnel_sim sim_fcu --param NAME=VALUE` (or its flags, "
              "`sim_fcu --help`); on sim_node as `fcu.NAME`.", SIM_FCU_PARAMS),
        Table("sim_node", "sim_node", f"`ros2 run tunnel_sim sim_node` (simulation only): {ros}.",
              sim_node_params(["<name>"]),
              (Group("world, cameras, logging", SIM_NODE_BASE),
               Group("per camera (one set per name in `cameras`)", camera),
               Group("the simulated flight controller, as `fcu.<name>`", SIM_FCU_PARAMS, prefix="fcu."))),
        Table("bag_recorder", "bag_recorder", f"`ros2 run tunnel_bringup bag_recorder`: {ros}.", RECORDER_PARAMS),
        Table("tunnelnav", "orchestrator (`tunnelnav:` section of a profile)",
              "the `tunnelnav:` section of `config/sim.yaml` / `config/vehicle.yaml`, or "
              "`tunnelnav demo/fly -p tunnelnav.NAME=VALUE`.", ORCHESTRATOR_PARAMS),
        Table("sim-kinematic", "`tunnelnav sim --model kinematic`",
              "`tunnelnav sim -p NAME=VALUE`; every world sets its own defaults for some (Table I, the lab "
              "experiments), which `-p` overrides.",
              sim_param_set("kinematic"),
              (Group("law (6)", NAVIGATION_PARAMS), Group("kinematic sensing", KINEMATIC_PARAMS),
               Group("world files", FILE_WORLD_PARAMS), Group("scoring", SIM_PARAMS))),
        Table("sim-quadrotor", "`tunnelnav sim --model quadrotor`",
              "`tunnelnav sim --model quadrotor -p NAME=VALUE`; lab worlds set the experiments' values.",
              sim_param_set("quadrotor"),
              (Group("closed-loop simulation", SIM_ONLY_PARAMS), Group("world files", FILE_WORLD_PARAMS),
               Group("scoring", SIM_PARAMS), *perception_groups, *control_groups)),
        Table("perceive", "`tunnelnav perceive`", "`tunnelnav perceive -p NAME=VALUE`.", PERCEPTION_PARAMS,
              (Group("estimator (Section 5.4)", PERCEPTION_PARAMS),)),
    ]


#: The README's short table: per table key, the parameters a user sets first.
KEY_PARAMS: dict[str, tuple[str, ...]] = {
    "perception_node": ("algorithm", "cameras", "d1", "d2", "n_sections", "d_safe", "max_range", "rate_hz", "k"),
    "navigation_node": ("v", "d1", "d2", "r", "beta0"),
    "control_node": ("trajectory", "v_avg", "takeoff_altitude", "stop_policy", "land_mode", "hover_thrust",
                     "estimate_hover_thrust", "max_thrust", "pose_timeout", "cloud_hold_timeout",
                     "cloud_land_timeout", "axis_timeout"),
    "mavlink_bridge_node": ("fcu_url", "autopilot", "vision_topic", "setpoint_rate", "setpoint_timeout",
                            "max_thrust", "signing_key_file"),
    "sim_node": ("world", "fcu", "camera_rate", "vision_topic"),
    "tunnelnav": ("rig", "nodes", "record", "mission_timeout", "fcu_timeout", "link_lost_grace"),
}


#: Angles written as the command line accepts them (tunnel_common.params reads "pi/4", "2*pi").
_PI_FRACTIONS = (("pi", math.pi), ("2*pi", 2 * math.pi), *((f"pi/{n}", math.pi / n) for n in (2, 3, 4, 5, 6, 8)))


def format_value(value: Any) -> str:
    """A default as it is written on the command line."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        for text, x in _PI_FRACTIONS:
            if math.isclose(value, x, rel_tol=1e-12):
                return text
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, str):
        return '""' if value == "" else value
    return str(value)


def _cell(text: str) -> str:
    """Text for a Markdown table cell: pipes escaped, and <...> outside code spans (HTML to a renderer)."""
    parts = text.replace("|", "\\|").replace("\n", " ").split("`")
    return "`".join(p if i % 2 else p.replace("<", "&lt;") for i, p in enumerate(parts))


def _default(p: Param) -> str:
    text = f"`{format_value(p.default)}`"
    return f"{text} {p.unit}" if p.unit else text


def param_rows(params: Iterable[Param]) -> list[str]:
    out = ["| parameter | default | allowed | meaning |", "|---|---|---|---|"]
    out += [f"| `{p.name}` | {_cell(_default(p))} | {_cell(p.bounds_text())} | {_cell(p.description)} |"
            for p in params]
    return out


def _assign(table: Table) -> list[tuple[Group, list[Param]]]:
    """The table's parameters by group (the first group naming a parameter takes it)."""
    groups = [(g, {g.prefix + n for n in g.params.names}) for g in table.groups]
    taken: dict[str, list[Param]] = {g.label: [] for g, _ in groups}
    other: list[Param] = []
    for p in table.full:
        for g, names in groups:
            if p.name in names:
                taken[g.label].append(p)
                break
        else:
            other.append(p)
    out = [(g, taken[g.label]) for g, _ in groups if taken[g.label]]
    if other:
        out.append((Group("other" if groups else "", ParamSet("other", ())), other))
    return out


def render_parameters(all_tables: list[Table]) -> str:
    """docs/parameters.md: every table; a group already shown identically is referenced, not repeated."""
    lines = [
        "# Parameters",
        "",
        GENERATED_NOTE,
        "",
        "Every parameter of every node and command: name, default (with its unit), the values allowed, and what",
        "it does. A bad value makes a node refuse to start (one line, exit status 2) and a command exit with",
        "status 2. Angles accept `pi/4`-style values on the command line.",
        "",
        *(f"- [{t.title}](#{t.key})" for t in all_tables),
        "",
    ]
    shown: dict[str, list[tuple[Param, str]]] = {}  # name -> (spec, table key) of every parameter rendered
    order: list[str] = []  # table keys in the order rendered
    titles = {t.key: t.title for t in all_tables}
    for t in all_tables:
        lines += [f'<a id="{t.key}"></a>', "", f"## {t.title}", "", t.how, ""]
        for g, params in _assign(t):
            bare = [dataclasses.replace(p, name=p.name[len(g.prefix):]) for p in params]
            # a table that already showed every one of these parameters with the same spec
            common = set(order)
            for p in bare:
                common &= {key for spec, key in shown.get(p.name, []) if spec == p}
            if g.label:
                lines += [f"### {t.title}: {g.label}", ""]
            if common:
                ref = next(k for k in order if k in common)
                names = ", ".join(f"`{g.prefix}{p.name}`" for p in bare)
                lines += [f"The {len(bare)} parameters of [{titles[ref]}](#{ref}), same defaults: {names}.", ""]
                continue
            lines += [*param_rows(params), ""]
            for p in bare:
                shown.setdefault(p.name, []).append((p, t.key))
        order.append(t.key)
    return "\n".join(lines).rstrip() + "\n"


def render_key_parameters(all_tables: list[Table]) -> str:
    by_key = {t.key: t for t in all_tables}
    lines = ["| node | parameter | default | meaning |", "|---|---|---|---|"]
    for key, names in KEY_PARAMS.items():
        t = by_key[key]
        for n in names:
            try:
                p = t.full[n]
            except KeyError:
                raise KeyError(f"docs_tables.KEY_PARAMS: {key} has no parameter '{n}'") from None
            lines.append(f"| {key} | `{n}` | {_cell(_default(p))} | {_cell(p.description)} |")
    return "\n".join(lines)


# --- topics and services --------------------------------------------------------------------

#: node name -> module whose source holds its publishers, subscriptions, services and clients.
NODE_MODULES: dict[str, str] = {
    "sim_node": "tunnel_sim.sim_node",
    "mavlink_bridge_node": "tunnel_mavlink_bridge.node",
    "perception_node": "tunnel_perception.node",
    "navigation_node": "tunnel_navigation.navigation_node",
    "control_node": "tunnel_control.control_node",
    "bag_recorder": "tunnel_bringup.bag_recorder",
    "orchestrator": "tunnel_bringup.orchestrator",
    "every node": "tunnel_common.node_support",
}

#: (node, source expression of a topic that is not a literal) -> the names shown (empty: not shown).
DYNAMIC_TOPICS: dict[tuple[str, str], tuple[str, ...]] = {
    ("perception_node", "m.topic"): ("/camera/<name>/points",),
    ("sim_node", "mount.topic"): ("/camera/<name>/points",),
    ("control_node", "topic"): ("/camera/<name>/points",),
    ("sim_node", "self.p['vision_topic']"): ("<vision_topic>",),
    ("mavlink_bridge_node", "values['vision_topic']"): ("<vision_topic>",),
    ("sim_node", "self.p['pose_topic']"): ("/vehicle/pose",),
    ("sim_node", "self.p['truth_topic']"): ("<truth_topic>",),
    ("mavlink_bridge_node", "values['truth_topic']"): ("<truth_topic>",),
    ("mavlink_bridge_node", "f'/vehicle/{name}'"): ("/vehicle/<command>",),
    ("control_node", "f'/vehicle/{a}'"): ("/vehicle/<command>",),
    ("every node", "topic or f'/{node.get_name()}/status'"): ("/<node>/status",),
    ("orchestrator", "f'/{name}/status'"): ("/<node>/status",),
    ("orchestrator", "name"): ("/control/land", "/vehicle/land"),
    ("bag_recorder", "name"): (),  # every topic of the graph: said below the table
}

#: What each topic or service carries (frames: map = world ENU, base_link = body FLU).
TOPIC_MEANINGS: dict[str, str] = {
    "/camera/<name>/points": "a depth camera's cloud in `<name>_optical` (parameter `<name>.topic`); only the "
                             "newest per camera is used. control_node takes them (raw) only with "
                             "`cloud_heartbeat: clouds`",
    "/perception/heartbeat": "the header of every cloud perception_node receives, sent on arrival: "
                             "control_node's \"clouds alive\"",
    "/perception/axis": "G1 in base_link at the cloud's stamp, x axis toward G2; only when valid",
    "/perception/terminated": "true once the step-9 counter reached k or an open space ends the mission (stays true)",
    "/perception/junction": "the junction policy's state when it changes: tunnel, junction (M3 straight on), "
                            "bend (a junction whose straight corridor met a wall: its sections are followed), "
                            "approach / turn (into the route's branch), open (an open space ends the mission)",
    "/perception/route": "in: the routes of the next junctions, e.g. `left` or `straight right` (replaces the `route` "
                         "parameter)",
    "/perception/debug/points": "candidate points (valid yellow, invalid red, adjusted orange), arrow G1 -> G2",
    "/perception/debug/sections": "section points with a UINT8 `section` field",
    "/navigation/goal": "G1 in map (placed with the pose at the cloud's stamp), x axis toward G2",
    "/navigation/velocity": "law (6)'s velocity in map, for `trajectory: velocity` (28)",
    "/navigation/terminated": "perception's termination, forwarded",
    "/control/setpoint": "attitude + thrust, 100 Hz: orientation = desired base_link in map; position.x = "
                         "thrust in [0, 1] (capped), position.y = yaw-rate feed-forward (rad/s), z = 0",
    "/control/mission_state": "PREFLIGHT, ARMING, TAKEOFF, AUTONOMOUS, TERMINATING, HOLD, LANDING, LANDED, "
                              "FAILSAFE_HOLD, FAILSAFE_LAND",
    "/vehicle/pose": "the flight controller's pose of base_link in map (50 Hz)",
    "/vehicle/velocity": "its velocity in map",
    "/vehicle/state": "armed, mode, offboard, link, landed, battery, estimator_ok (on change and at 1 Hz)",
    "<vision_topic>": "visual odometry of base_link in map, forwarded to the FCU with its velocity (parameters "
                      "`vision_topic`, `vision_type`; the sim profile: `/t265/odom`, sim_node's simulated T265)",
    "<truth_topic>": "SITL only: the simulator's ground truth of base_link, ENU from its first fix (parameter "
                     "`truth_topic`; `demo --fcu URL --vision`: `/sim/fcu_truth`, sim_node renders from it)",
    "/sim/true_pose": "the simulated vehicle's true pose",
    "/sim/clearance": "true distance from the vehicle to the nearest wall (m)",
    "/<node>/status": "every node's DiagnosticStatus, 1 Hz (counters, latencies, state)",
    "/vehicle/<command>": "`arm`, `disarm`, `offboard`, `takeoff`, `land`: the FCU's answer in words "
                          "(`accepted`, `denied: <reason>`, `timeout: ...`, `failed: no link ...`)",
    "/control/start": "start the mission when `autostart` is false",
    "/control/land": "land now (operator; the orchestrator's `land` policy)",
    "/vehicle/land": "the bridge's land command (the orchestrator's fallback)",
}

QOS_NAMES = {"SENSOR_QOS": "sensor", "COMMAND_QOS": "command", "LATCHED_QOS": "latched"}
_KINDS = {"create_publisher": "pub", "create_subscription": "sub", "create_service": "server",
          "create_client": "client"}


@dataclass(frozen=True)
class Endpoint:
    node: str
    kind: str  # pub, sub, server, client
    topic: str
    type: str  # e.g. geometry_msgs/PoseStamped
    qos: str  # sensor, command, latched, ... ('' for services)


def _source_path(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"no module {module}")
    return Path(spec.origin)


def _message_types(tree: ast.Module) -> dict[str, str]:
    """Imported message/service class name -> 'pkg/Name'."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[-1] in ("msg", "srv"):
            for a in node.names:
                out[a.asname or a.name] = f"{node.module.split('.')[0]}/{a.name}"
    return out


def _constants(tree: ast.Module) -> dict[str, str]:
    """Module-level NAME = "string" assignments."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            out.update({t.id: node.value.value for t in node.targets if isinstance(t, ast.Name)})
    return out


def endpoints_in_source(node: str, source: str) -> list[Endpoint]:
    """The publishers, subscriptions, services and clients a node's source creates."""
    tree = ast.parse(source)
    types, consts = _message_types(tree), _constants(tree)
    out = []
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute) and call.func.attr in _KINDS):
            continue
        kind = _KINDS[call.func.attr]
        args = list(call.args) + [None] * 4
        type_expr, topic_expr = args[0], args[1]
        qos_expr = args[2] if kind == "pub" else args[3] if kind == "sub" else None
        for kw in call.keywords:
            if kw.arg == "qos_profile":
                qos_expr = kw.value
        msg = types.get(type_expr.id, type_expr.id) if isinstance(type_expr, ast.Name) else "(any)"
        if isinstance(topic_expr, ast.Constant) and isinstance(topic_expr.value, str):
            topics: tuple[str, ...] = (topic_expr.value,)
        elif isinstance(topic_expr, ast.Name) and topic_expr.id in consts:
            topics = (consts[topic_expr.id],)
        else:
            expr = ast.unparse(topic_expr)
            topics = DYNAMIC_TOPICS.get((node, expr), (_placeholder(topic_expr),))
        qos = "" if qos_expr is None else QOS_NAMES.get(ast.unparse(qos_expr), "as offered")
        out += [Endpoint(node, kind, t, msg, qos) for t in topics]
    return out


def _placeholder(expr: ast.expr) -> str:
    """A topic expression shown with placeholders: f"/a/{name}" -> "/a/<name>", other code -> "<code>"."""
    if isinstance(expr, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else f"<{ast.unparse(v.value)}>"
                       for v in expr.values if isinstance(v, ast.Constant | ast.FormattedValue))
    return f"<{ast.unparse(expr)}>"


def collect_endpoints() -> list[Endpoint]:
    out: list[Endpoint] = []
    for node, module in NODE_MODULES.items():
        out += endpoints_in_source(node, _source_path(module).read_text())
    return out


def _join(items: Iterable[str]) -> str:
    return ", ".join(dict.fromkeys(items))


def render_topics(endpoints: list[Endpoint]) -> str:
    lines = ["| topic | type | published by | subscribed by | QoS | meaning |", "|---|---|---|---|---|---|"]
    topics = sorted({e.topic for e in endpoints if e.kind in ("pub", "sub")}, key=_topic_order)
    for t in topics:
        es = [e for e in endpoints if e.topic == t and e.kind in ("pub", "sub")]
        pubs = [e for e in es if e.kind == "pub"]
        subs = [e for e in es if e.kind == "sub"]
        qos = list(dict.fromkeys(e.qos for e in pubs + subs))
        qos_text = qos[0] if len(qos) == 1 else " / ".join(
            f"{q} ({'pub' if any(e.qos == q for e in pubs) else 'sub'})" for q in qos)
        lines.append(f"| `{t}` | {_join(e.type for e in es)} | {_join(e.node for e in pubs)} | "
                     f"{_join(e.node for e in subs)} | {qos_text} | {_cell(TOPIC_MEANINGS.get(t, ''))} |")
    return "\n".join(lines)


def render_services(endpoints: list[Endpoint]) -> str:
    lines = ["| service | type | server | called by | meaning |", "|---|---|---|---|---|"]
    for t in sorted({e.topic for e in endpoints if e.kind in ("server", "client")}, key=_topic_order):
        es = [e for e in endpoints if e.topic == t and e.kind in ("server", "client")]
        lines.append(f"| `{t}` | {_join(e.type for e in es)} | {_join(e.node for e in es if e.kind == 'server')} | "
                     f"{_join(e.node for e in es if e.kind == 'client')} | {_cell(TOPIC_MEANINGS.get(t, ''))} |")
    return "\n".join(lines)


def _topic_order(topic: str) -> tuple[int, str]:
    return (1 if topic.startswith(("/<", "<")) else 0, topic)


# --- files ----------------------------------------------------------------------------------

GENERATED_NOTE = ("<!-- generated by `python -m tunnel_bringup.docs_tables` from the code: edit the ParamSets "
                  "(descriptions, defaults, bounds), then regenerate -->")
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


@dataclass
class Rendered:
    """What the generated parts of the documentation should be."""

    parameters: str
    blocks: dict[str, str] = field(default_factory=dict)


def render() -> Rendered:
    all_tables = tables()
    endpoints = collect_endpoints()
    return Rendered(render_parameters(all_tables), {
        "key-parameters": render_key_parameters(all_tables),
        "topics": render_topics(endpoints),
        "services": render_services(endpoints),
    })


def fill_blocks(text: str, blocks: dict[str, str], where: str = "README.md") -> str:
    """``text`` with every generated block replaced; an unknown block name is a ValueError."""

    def body(m: re.Match[str]) -> str:
        name = m.group("name")
        if name not in blocks:
            raise ValueError(f"{where}: unknown generated block '{name}' (known: {', '.join(blocks)})")
        return f"{m.group(1)}{blocks[name]}\n{m.group(4)}"

    return BLOCK.sub(body, text)


def expected_files(root: Path, rendered: Rendered | None = None) -> dict[Path, str]:
    """path -> the content it should have."""
    rendered = rendered or render()
    readme = root / "README.md"
    return {root / "docs" / "parameters.md": rendered.parameters,
            readme: fill_blocks(readme.read_text(), rendered.blocks)}


def stale_files(root: Path, rendered: Rendered | None = None) -> list[Path]:
    """The files whose generated parts differ from the code."""
    return [p for p, text in expected_files(root, rendered).items() if not p.is_file() or p.read_text() != text]


def default_root() -> Path:
    """The workspace this module belongs to (symlink-install: src/tunnel_bringup/tunnel_bringup/), else '.'."""
    here = Path(__file__).resolve().parents[3]
    return here if (here / "README.md").is_file() and (here / "src").is_dir() else Path.cwd()


def main(argv: list[str] | None = None, say: Callable[[str], None] = print) -> int:
    ap = argparse.ArgumentParser(prog="python -m tunnel_bringup.docs_tables", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when a file is out of date")
    ap.add_argument("--root", type=Path, default=None, help="workspace root (default: this module's workspace)")
    args = ap.parse_args(argv)
    root = args.root or default_root()
    if not (root / "README.md").is_file():
        say(f"docs_tables: no README.md in {root} (pass --root)")
        return 2
    if args.check:
        stale = stale_files(root)
        if stale:
            names = ", ".join(str(p.relative_to(root)) for p in stale)
            say(f"{names} out of date with the code: run `python -m tunnel_bringup.docs_tables` and commit")
            return 1
        return 0
    for path, text in expected_files(root).items():
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            say(f"wrote {path.relative_to(root)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
