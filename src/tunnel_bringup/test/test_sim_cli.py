"""``tunnelnav sim`` end to end: the outputs the CLI contract (docs/cli.md) fixes, and bad input -> exit 2, one line."""

import json

import numpy as np
import pytest

from tunnel_sim.outputs import TRAJECTORY_HEADER, read_trajectory
from tunnelnav_testing import run_cli


def test_sim_writes_every_output(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("sim", "--world", "a", "--duration", "12", "--out", str(out), "--param", "v=1.2", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary == json.loads((out / "summary.json").read_text())
    for key in ("collided", "min_wall_distance_m", "progress_m", "time_in_mode_s", "stop_reason", "params"):
        assert key in summary
    assert summary["params"]["v"] == 1.2 and not summary["collided"]
    assert summary["stop_reason"] == "duration 12 s reached"
    assert (out / "trajectory.csv").read_text().splitlines()[0] == TRAJECTORY_HEADER
    traj = read_trajectory(out / "trajectory.csv")
    assert traj["t"][-1] == pytest.approx(12.0)
    assert np.allclose(np.linalg.norm(np.stack([traj["vx"], traj["vy"], traj["vz"]], 1), axis=1), 1.2, atol=1e-3)
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(out / "world.ply"))
    assert len(mesh.triangles) > 1000
    for png in ("path.png", "position.png", "wall_distance.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*.partial*"))


def test_sim_noise_reports_perceived_distance(tmp_path):
    proc = run_cli("sim", "--world", "g", "--duration", "6", "--noise", "0.2", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["noise_sigma_m"] == 0.2 and summary["min_perceived_wall_distance_m"] is not None


def test_sim_lists():
    worlds = run_cli("sim", "--list-worlds").stdout
    assert "torus" in worlds and "lab2" in worlds
    from tunnel_sim.procedural import NAMED_WORLDS

    assert all(f"\n{name} " in worlds for name in NAMED_WORLDS)
    assert "beta0" in run_cli("sim", "--list-params").stdout


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--world", "a", "-p", "d2=0.5"], "'d2' = 0.5 must be greater than d1"),
        (["--world", "a", "-p", "beta0=1.3"], "'beta0' = 1.3 must be less than alpha"),
        (["--world", "a", "-p", "wobble=1"], "unknown parameter 'wobble'"),
        (["--world", "a", "-p", "v"], "--param expects NAME=VALUE"),
        (["--world", "a", "--noise", "-1"], "--noise must be a non-negative"),
        (["--world", "a", "--duration", "nan"], "--duration must be a positive"),
        (["--world", "zz"], "unknown world 'zz'"),
        (["--world", "/nonexistent/w.pcd"], "does not exist"),
        (["--world", "a", "--start", "100", "0", "0"], "outside the tunnel"),
        (["--world", "a", "--start", "2", "2.45", "0"], "inside the vehicle radius"),
        (["--world", "a", "--model", "bicycle"], "invalid choice"),
        ([], "--world is required"),
    ],
)
def test_sim_bad_input_exits_2_with_one_line(tmp_path, args, fragment):
    proc = run_cli("sim", *args, "--out", str(tmp_path / "x"), "--no-plots")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_sim_bad_world_files_exit_2(tmp_path):
    empty = tmp_path / "empty.npy"
    np.save(empty, np.zeros((0, 3)))
    nan = tmp_path / "nan.npy"
    np.save(nan, np.array([[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]]))
    unreadable = tmp_path / "bad.ply"
    unreadable.write_bytes(b"ply\nformat nonsense\n")
    for path, fragment in ((empty, "empty"), (nan, "NaN"), (unreadable, "empty or not a readable")):
        proc = run_cli("sim", "--world", str(path), "--start", "0", "0", "0", "--heading", "1", "0", "0",
                       "--out", str(tmp_path / "o"))
        assert proc.returncode == 2 and fragment in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
