"""``tunnelnav perceive``: the JSON contract of docs/cli.md and one-line errors with exit status 2."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tunnelnav_testing import run_cli


@pytest.fixture(scope="module")
def pipe_npy(tmp_path_factory):
    """A circular pipe (radius 1.2 m) along the body x axis, axis through (0, 0.2, 0)."""
    rng = np.random.default_rng(0)
    n = 30000
    x = rng.uniform(0.3, 5.0, n)
    a = rng.uniform(0, 2 * math.pi, n)
    pts = np.stack([x, 0.2 + 1.2 * np.cos(a), 1.2 * np.sin(a)], axis=1)
    pts[:50] = np.nan
    path = tmp_path_factory.mktemp("perceive") / "pipe.npy"
    np.save(path, pts)
    return path


def test_json_output_and_latency(pipe_npy):
    proc = run_cli("perceive", "--cloud", str(pipe_npy), "--velocity", "1", "0", "0", "--repeat", "5", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["valid"] is True and out["mode"] == "direct" and out["algorithm"] == "robust"
    g1, g2 = np.array(out["g1"]), np.array(out["g2"])
    assert abs(g1[0] - 1.25) < 0.03 and abs(g2[0] - 1.5) < 0.03
    assert np.hypot(g1[1] - 0.2, g1[2]) < 0.05 and np.hypot(g2[1] - 0.2, g2[2]) < 0.05
    assert out["latency_ms"]["p99"] >= out["latency_ms"]["p50"] > 0 and out["latency_ms"]["runs"] == 5


def test_simple_algorithm_and_params(pipe_npy, tmp_path):
    proc = run_cli("perceive", "--cloud", str(pipe_npy), "--velocity", "0.5", "0", "0", "--algorithm", "simple",
                   "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["algorithm"] == "simple" and out["valid"] and "latency_ms" not in out
    proc = run_cli("perceive", "--cloud", str(pipe_npy), "--velocity", "1", "0", "0", "-p", "d1=2.0", "-p", "d2=3.0")
    assert proc.returncode == 0 and "section 2: valid" in proc.stdout, proc.stdout
    assert abs(float(proc.stdout.split("G1 [")[1].split(",")[0]) - 2.0) < 0.03
    far = tmp_path / "far.npy"
    np.save(far, np.array([[30.0, 0.0, 0.0]]))
    proc = run_cli("perceive", "--cloud", str(far), "--velocity", "1", "0", "0", "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["valid"] is False


@pytest.mark.parametrize("make, extra, words", [
    (lambda d: d / "missing.npy", [], "does not exist"),
    (lambda d: _write(d / "bad.npy", b"not numpy"), [], "cannot read"),
    (lambda d: _save(d / "flat.npy", np.zeros((5, 2))), [], "N x 3"),
    (lambda d: _write(d / "cloud.txt", b"1 2 3"), [], ".npy, .pcd or .ply"),
    (lambda d: _write(d / "junk.pcd", b"garbage garbage"), [], "not a readable"),
    (lambda d: _save(d / "ok.npy", np.zeros((5, 3))), ["-p", "d2=0.5"], "d2"),
    (lambda d: _save(d / "ok.npy", np.zeros((5, 3))), ["-p", "d_safe=-1"], "d_safe"),
    (lambda d: _save(d / "ok.npy", np.zeros((5, 3))), ["-p", "nonsense=1"], "unknown parameter"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, make, extra, words):
    path = make(tmp_path)
    proc = run_cli("perceive", "--cloud", str(path), "--velocity", "1", "0", "0", *extra)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], proc.stderr


def test_missing_velocity_is_an_error(pipe_npy):
    proc = run_cli("perceive", "--cloud", str(pipe_npy))
    assert proc.returncode == 2 and "--velocity" in proc.stderr


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


def _save(path, arr):
    np.save(path, arr)
    return path
