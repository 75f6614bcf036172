"""tools/precompile_kernels.py (``make setup``): every numba kernel compiled ahead of time, once per
change (its stamp), with exactly the signatures the runtime looks up (a fresh process then compiles
nothing)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "precompile_kernels.py"


def _tool():
    spec = importlib.util.spec_from_file_location("precompile_kernels", TOOL)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("precompile_kernels", mod)  # its dataclass looks its module up
    spec.loader.exec_module(sys.modules["precompile_kernels"])
    return sys.modules["precompile_kernels"]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=900,
                          env=dict(os.environ))


def _fake_tree(root: Path) -> Path:
    """src/ with a kernel module, a module without numba and a test that imports numba."""
    pkg = root / "src" / "tunnel_fake" / "tunnel_fake"
    (root / "src" / "tunnel_fake" / "test").mkdir(parents=True)
    pkg.mkdir(parents=True)
    (pkg / "kern.py").write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x\n")
    (pkg / "lazy.py").write_text("def g():\n    import numba\n    return numba\n")
    (pkg / "plain.py").write_text("import numpy\n")
    (root / "src" / "tunnel_fake" / "test" / "test_kern.py").write_text("import numba\n")
    return root / "src"


def test_the_kernel_sources_are_the_package_modules_that_import_numba(tmp_path):
    tool = _tool()
    assert sorted(tool.kernel_sources(_fake_tree(tmp_path))) == ["tunnel_fake.kern", "tunnel_fake.lazy"]
    real = tool.kernel_sources(REPO / "src")
    assert {"tunnel_perception.kernels", "tunnel_perception.sections", "tunnel_sim.sdf_mesh"} <= set(real)
    assert tool.uncovered(real) == []  # every kernel module has a warm-up


def test_the_stamp_key_follows_the_kernel_sources_and_nothing_else(tmp_path):
    tool = _tool()
    src = _fake_tree(tmp_path)
    key = tool.stamp_key(tool.kernel_sources(src))
    (src / "tunnel_fake" / "tunnel_fake" / "plain.py").write_text("import numpy  # changed\n")
    assert tool.stamp_key(tool.kernel_sources(src)) == key
    kern = src / "tunnel_fake" / "tunnel_fake" / "kern.py"
    st = kern.stat()
    os.utime(kern, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # numba's index checks the mtime: so does the key
    touched = tool.stamp_key(tool.kernel_sources(src))
    assert touched != key
    kern.write_text(kern.read_text().replace("return x", "return x + 1"))
    os.utime(kern, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert tool.stamp_key(tool.kernel_sources(src)) not in (key, touched)


def test_up_to_date_needs_the_key_and_every_cache_file(tmp_path):
    tool = _tool()
    cached = tmp_path / "kern.f-3.py312.nbi"
    cached.write_text("x")
    assert tool.up_to_date({"key": "k", "cache_files": [str(cached)]}, "k")
    assert not tool.up_to_date({"key": "k", "cache_files": [str(cached)]}, "other")
    assert not tool.up_to_date({"key": "k", "cache_files": [str(cached), str(tmp_path / "gone.nbc")]}, "k")
    assert not tool.up_to_date({"key": "k", "cache_files": []}, "k")
    assert not tool.up_to_date({}, "k")


def test_a_second_run_is_a_no_op_by_its_stamp(tmp_path):
    """``--check`` fails on a missing stamp; the first run compiles (or loads: setup ran already)
    every group and writes the stamp; the second finds the stamp current and does nothing (and
    ``--check`` passes); a stamp whose cache files are gone does not count."""
    stamp = tmp_path / "kernels-stamp"
    stale = _run("--stamp", str(stamp), "--check")  # setup.sh's test, before it runs the warm-ups
    assert (stale.returncode, stale.stdout) == (1, "") and not stamp.exists()
    first = _run("--stamp", str(stamp), "--verbose")
    assert first.returncode == 0, first.stdout + first.stderr
    for group in ("perception", "simulator"):
        assert f"{group} kernels loaded from numba's cache" in first.stdout or \
            f"{group} kernels compiled in" in first.stdout, first.stdout
    saved = json.loads(stamp.read_text())
    assert saved["cache_files"] and all(Path(f).is_file() for f in saved["cache_files"])
    assert {Path(f).suffix for f in saved["cache_files"]} == {".nbi", ".nbc"}
    before = stamp.stat().st_mtime_ns

    second = _run("--stamp", str(stamp), "--verbose")
    assert second.returncode == 0, second.stderr
    assert second.stdout.strip().splitlines() == [f"tunnelnav setup: numba kernels up to date ({stamp})"]
    assert stamp.stat().st_mtime_ns == before
    current = _run("--stamp", str(stamp), "--check")
    assert (current.returncode, current.stdout) == (0, "")

    stamp.write_text(json.dumps({**saved, "cache_files": [*saved["cache_files"], str(tmp_path / "deleted.nbc")]}))
    third = _run("--stamp", str(stamp))
    assert third.returncode == 0 and "perception kernels" in third.stdout, third.stdout + third.stderr
    assert json.loads(stamp.read_text()) == saved


FRESH_PERCEPTION = textwrap.dedent("""
    import json
    import math
    import numpy as np
    from tunnel_common.geometry import quat_from_yaw, quat_to_matrix
    from tunnel_perception import kernels
    from tunnel_perception.core import PerceptionCore
    from tunnel_perception.pipeline import PERCEPTION_PARAMS
    from tunnel_perception.pointcloud2 import cloud_from_cdr, decode_view, encode
    from tunnel_perception.rig import make_mount
    from tunnel_sim.depth_camera import D435, DepthCamera, optical_pose
    from tunnel_sim.scoring import WallSurface
    from tunnel_sim.worlds import load_world
    from rclpy.serialization import serialize_message

    world = load_world("lab2", {})
    camera = DepthCamera(D435.with_(max_range=6.0), WallSurface(world))  # 640 x 480, the D435's depth stream
    mount = make_mount("front", translation=(0.1, 0.0, 0.0))  # looking ahead, as in the demo's rig
    R_wb = quat_to_matrix(quat_from_yaw(math.atan2(world.heading[1], world.heading[0])))
    R, t = optical_pose(R_wb, world.start, mount.R_base_optical, mount.t_base_optical)
    cloud = camera.render(R, t, np.random.default_rng(0))
    raw = serialize_message(encode(cloud, mount.frame, None))
    kernels.warm_up()  # what the precompile runs
    from tunnel_perception.sections import _KERNEL
    warm = {k.py_func.__name__: set(k.signatures) for k in (*kernels.COMPILED, _KERNEL)}
    core = PerceptionCore(PERCEPTION_PARAMS.validate({"algorithm": "robust"}), [mount])
    msg = cloud_from_cdr(raw)  # as perception_node reads a cloud: in place, read-only
    core.on_cloud("front", decode_view(msg), 1, msg.frame_id, 0.0)
    core.on_velocity((0.4, 0.0, 0.0), 0.0)
    out = core.poll(1.0).output
    compiled, loaded = kernels.compile_counts()
    new = {k.py_func.__name__: [str(s) for s in set(k.signatures) - warm[k.py_func.__name__]]
           for k in (*kernels.COMPILED, _KERNEL)}
    print(json.dumps({"compiled": compiled, "loaded": loaded, "beyond_warm_up": {k: v for k, v in new.items() if v},
                      "points": int(np.isfinite(cloud).all(-1).sum()), "shape": list(cloud.shape),
                      "estimated": out is not None}))
""")


def test_after_precompiling_a_fresh_process_compiles_nothing_for_a_d435_cloud(tmp_path):
    """The signatures warm_up compiles are the runtime's: one cycle of perception_node's core on a
    full-size D435 cloud read from CDR bytes needs no signature beyond warm_up's (whatever else the
    shared cache holds), and in a new process every kernel loads from the cache."""
    pre = _run("--stamp", str(tmp_path / "stamp"))
    assert pre.returncode == 0, pre.stdout + pre.stderr
    proc = subprocess.run([sys.executable, "-c", FRESH_PERCEPTION], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["shape"] == [480, 640, 3] and got["points"] > 10000 and got["estimated"], got
    assert got["beyond_warm_up"] == {}, got
    assert got["compiled"] == 0 and got["loaded"] > 0, got


FRESH_SIMULATOR = textwrap.dedent("""
    import importlib.util, json, sys
    from numba.core.registry import CPUDispatcher
    from tunnel_sim import sdf_mesh
    from tunnel_sim.procedural import named_world

    spec = importlib.util.spec_from_file_location("precompile_kernels", sys.argv[1])
    tool = sys.modules["precompile_kernels"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    tool.simulator_warm_up()  # what the precompile runs
    ds = [d for d in vars(sdf_mesh).values() if isinstance(d, CPUDispatcher)]
    warm = {d.py_func.__name__: set(d.signatures) for d in ds}
    for name in ("t_junction", "duct", "chamber"):  # one world of each family
        named_world(name)
    new = {d.py_func.__name__: [str(s) for s in set(d.signatures) - warm[d.py_func.__name__]] for d in ds}
    print(json.dumps({"compiled": sum(len(d.stats.cache_misses) for d in ds),
                      "loaded": sum(len(d.stats.cache_hits) for d in ds),
                      "beyond_warm_up": {k: v for k, v in new.items() if v}}))
""")


@pytest.mark.slow
def test_after_precompiling_a_fresh_process_compiles_nothing_for_the_procedural_worlds(tmp_path):
    pre = _run("--stamp", str(tmp_path / "stamp"))
    assert pre.returncode == 0, pre.stdout + pre.stderr
    proc = subprocess.run([sys.executable, "-c", FRESH_SIMULATOR, str(TOOL)], capture_output=True, text=True,
                          timeout=600, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["beyond_warm_up"] == {}, got
    assert got["compiled"] == 0 and got["loaded"] > 0, got
