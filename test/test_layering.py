"""The layering the folder tree promises, checked on the sources (every import statement, top-level
or inside a function):

- no import cycle between the modules of the workspace;
- every import of another workspace package, of ROS or of a third-party library is declared in the
  importing package's package.xml (``depend`` / ``exec_depend``; ``test_depend`` for its tests);
- the algorithm packages never import the simulator, the bringup or the benchmarks;
- the algorithm cores import no rclpy: only the modules that are nodes (or node support) may;
- no runtime package imports ``tunnel_bench``;
- every ``python -m pkg.mod`` a process is started with names a module that exists.
"""

from __future__ import annotations

import ast
import itertools
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").is_file())

#: What no algorithm package may import.
ALGORITHMS = ("tunnel_common", "tunnel_perception", "tunnel_navigation", "tunnel_control", "tunnel_mavlink_bridge")
ABOVE_ALGORITHMS = ("tunnel_sim", "tunnel_bringup", "tunnel_bench")

#: Python module -> the package.xml key that provides it (ROS packages are their own key).
THIRD_PARTY = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "numba": "python3-numba", "yaml": "python3-yaml",
    "open3d": "python3-open3d-pip", "pymavlink": "python3-pymavlink-pip", "serial": "python3-serial",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "psutil": "python3-psutil",
    "rosbags": "python3-rosbags-pip", "ray": "python3-ray-pip", "pytest": "python3-pytest",
    "apsw": "python3-apsw-pip", "ruamel": "python3-ruamel.yaml",
}
ROS = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "std_srvs", "geometry_msgs", "sensor_msgs",
       "nav_msgs", "diagnostic_msgs", "visualization_msgs", "ament_index_python", "rosidl_runtime_py"}
#: Modules that are nodes or node support: the only ones that may import rclpy (and messages).
NODE_MODULES_SUFFIXES = ("_node", ".node", ".node_support", ".messages", ".pointcloud2", ".bag_recorder",
                         ".orchestrator", ".processes")


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC).with_suffix("")
    parts = rel.parts[1:]  # drop the package folder: src/<pkg>/<pkg>/mod.py -> <pkg>.mod
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_files(package: str) -> list[Path]:
    return sorted(p for p in (SRC / package / package).rglob("*.py") if "__pycache__" not in p.parts)


def _test_files(package: str) -> list[Path]:
    root = SRC / package / "test"
    return sorted(root.rglob("*.py")) if root.is_dir() else []


def _imports(path: Path) -> list[tuple[str, int]]:
    """(imported module, line) of every import in the file; relative imports resolved."""
    tree = ast.parse(path.read_text(), str(path))
    here = _module_name(path) if path.is_relative_to(SRC) and path.parent.name != "test" else ""
    out: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here.split(".")[: -node.level] if path.name != "__init__.py" else here.split(".")[
                    : len(here.split(".")) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            out.append((mod, node.lineno))
            # `from pkg import module` imports pkg.module when it is a module of the workspace
            out += [(f"{mod}.{a.name}", node.lineno) for a in node.names]
    return out


def _declared(package: str) -> tuple[set[str], set[str]]:
    """(runtime dependencies, test-only dependencies) of a package.xml."""
    root = ET.parse(SRC / package / "package.xml").getroot()
    run = {e.text.strip() for e in root if e.tag in ("depend", "exec_depend") and e.text}
    test = {e.text.strip() for e in root if e.tag == "test_depend" and e.text}
    return run, test


def _workspace_modules() -> set[str]:
    return {_module_name(f) for pkg in PACKAGES for f in _runtime_files(pkg)}


MODULES = _workspace_modules()


def _key(module: str) -> str | None:
    """The package.xml key an import needs (None: the standard library or the package itself)."""
    top = module.split(".")[0]
    if not top or top in sys.stdlib_module_names or top == "__future__":
        return None
    if top in PACKAGES or top in ROS:
        return top
    if top in THIRD_PARTY:
        return THIRD_PARTY[top]
    return f"<unknown module {top}>"


@pytest.mark.parametrize("package", PACKAGES)
def test_every_import_is_declared_in_package_xml(package):
    run, test = _declared(package)
    missing = []
    for files, allowed, what in ((_runtime_files(package), run, "exec_depend"),
                                 (_test_files(package), run | test, "test_depend")):
        for f in files:
            for mod, line in _imports(f):
                key = _key(mod)
                if key is None or key == package or key in allowed:
                    continue
                if key.startswith("<unknown") and mod.split(".")[0] in ("conftest", "tunnelnav_testing"):
                    continue
                missing.append(f"{f.relative_to(SRC)}:{line} imports {mod}: needs <{what}>{key}</{what}>")
    assert not missing, "\n".join(sorted(set(missing)))


@pytest.mark.parametrize("package", ALGORITHMS)
def test_algorithm_packages_import_no_simulator_bringup_or_bench(package):
    bad = [f"{f.relative_to(SRC)}:{line} imports {mod}" for f in _runtime_files(package)
           for mod, line in _imports(f) if mod.split(".")[0] in ABOVE_ALGORITHMS]
    assert not bad, "\n".join(bad)
    run, _ = _declared(package)
    assert not run & set(ABOVE_ALGORITHMS), f"{package}/package.xml depends on {run & set(ABOVE_ALGORITHMS)}"


@pytest.mark.parametrize("package", [p for p in PACKAGES if p != "tunnel_bench"])
def test_no_runtime_package_imports_the_benchmarks(package):
    bad = [f"{f.relative_to(SRC)}:{line}" for f in _runtime_files(package) for mod, line in _imports(f)
           if mod.split(".")[0] == "tunnel_bench"]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("package", ALGORITHMS)
def test_cores_import_no_rclpy(package):
    bad = []
    for f in _runtime_files(package):
        name = _module_name(f)
        if name.endswith(NODE_MODULES_SUFFIXES):
            continue
        bad += [f"{f.relative_to(SRC)}:{line} imports {mod}" for mod, line in _imports(f)
                if mod.split(".")[0] in ROS - {"ament_index_python"}]
    assert not bad, "algorithm cores must stay free of ROS:\n" + "\n".join(bad)


def _graph() -> dict[str, set[str]]:
    """module -> the workspace modules it imports (an import names its longest workspace prefix)."""
    graph: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for f in _runtime_files(pkg):
            me = _module_name(f)
            deps = set()
            for mod, _ in _imports(f):
                while mod and mod not in MODULES:
                    mod = mod.rpartition(".")[0]
                if mod and mod != me:
                    deps.add(mod)
            graph[me] = deps
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, or None (iterative depth-first search)."""
    state: dict[str, int] = {}
    for root in sorted(graph):
        if state.get(root):
            continue
        stack = [(root, iter(sorted(graph[root])))]
        path = [root]
        state[root] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
                continue
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if not state.get(nxt):
                state[nxt] = 1
                stack.append((nxt, iter(sorted(graph.get(nxt, ())))))
                path.append(nxt)
    return None


def test_no_import_cycles():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_checks_find_what_they_look_for():
    """The cycle finder and the declaration check on a made-up case (so they can fail)."""
    assert _cycle({"a.x": {"a.y"}, "a.y": {"a.z"}, "a.z": {"a.x"}}) == ["a.x", "a.y", "a.z", "a.x"]
    assert _cycle({"a.x": {"a.y"}, "a.y": set()}) is None
    assert _key("numpy.linalg") == "python3-numpy" and _key("os.path") is None and _key("rclpy.node") == "rclpy"
    assert _key("somethingelse").startswith("<unknown")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_is_a_python_package(package):
    """colcon's setup.py (find_packages) installs nothing of a folder without __init__.py."""
    assert (SRC / package / package / "__init__.py").is_file()
    assert (SRC / package / "resource" / package).is_file() and (SRC / package / "setup.py").is_file()


def _module_file(module: str) -> Path | None:
    """The source file of a workspace module ``pkg.mod`` (a module or a package), or None."""
    parts = module.split(".")
    base = SRC / parts[0] / Path(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py", base / "__main__.py"):
        if candidate.is_file():
            return candidate
    return None


def test_every_module_started_with_python_dash_m_exists():
    """A child process started as ``python -m pkg.mod`` names a module that is there (a module moved
    without its callers would only fail when that process starts)."""
    missing = []
    for path in SRC.rglob("*.py"):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if not isinstance(node, ast.List | ast.Tuple):
                continue
            items = node.elts
            for a, b in itertools.pairwise(items):
                if (isinstance(a, ast.Constant) and a.value == "-m" and isinstance(b, ast.Constant)
                        and isinstance(b.value, str) and b.value.split(".")[0] in PACKAGES
                        and _module_file(b.value) is None):
                    missing.append(f"{path.relative_to(SRC)}:{b.lineno}: python -m {b.value}")
    assert not missing, "\n".join(missing)
