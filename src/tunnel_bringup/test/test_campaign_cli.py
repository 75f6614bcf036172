"""``tunnelnav campaign`` end to end through Ray: a 4-flight campaign on 2 workers and the same on 1
(identical rows but wall time), a failure's folder flown again by ``tunnelnav sim``, ``--resume``
after a kill, hung flights recorded as errors, bad input -> one line, exit 2. Short kinematic
flights in small tunnels; no ROS."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from tunnelnav_testing import run_cli

# Ray's servers and two flying workers load both cores: never beside the ROS-graph flights, whose
# nodes must keep their heartbeats (the external-autopilot flight failed safe next to them)
pytestmark = pytest.mark.xdist_group("graph")

#: small tunnels, short flights: 4 flights in a few seconds of CPU
SMALL = ("--families", "pipe,clutter", "--param", "world.length=8", "--duration", "25", "--no-plots")


def _rows(out):
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "k2"
    proc = run_cli("campaign", "--runs", "4", "--workers", "2", "--seed", "5", "--out", str(out), *SMALL,
                   "--sweep", "noise=0,0.05")
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_campaign_on_two_workers_writes_rows_summary_and_failures(two_workers):
    out, proc = two_workers
    rows = _rows(out)
    assert [r["run_id"] for r in rows] == [f"{i:05d}-{c:02d}" for i in range(4) for c in range(2)]
    assert [r["family"] for r in rows[::2]] == ["pipe", "clutter", "pipe", "clutter"]
    assert all(r["status"] == "ok" and r["attempts"] == "1" for r in rows)
    assert [r["noise_m"] for r in rows[:2]] == ["0", "0.05"] and rows[0]["seed"] == rows[1]["seed"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 8 and set(summary["per_family"]) == {"pipe", "clutter"}
    assert set(summary["per_sweep"]["noise"]) == {"0", "0.05"}
    assert summary["through"] == sum(r["through"] == "true" for r in rows)
    lo, hi = summary["success_ci95"]
    assert lo <= summary["success_rate"] <= hi
    failed = [r for r in rows if r["through"] != "true"]
    assert sorted(p.name for p in (out / "failures").iterdir()) == [r["run_id"] for r in failed]
    assert "| pipe | 4 |" in proc.stdout


def test_failed_flight_is_reproduced_by_tunnelnav_sim(two_workers, tmp_path):
    out, _ = two_workers
    failed = [r for r in _rows(out) if r["through"] != "true"]
    if not failed:
        pytest.skip("every flight of this campaign got through")  # the seed's tunnels; not expected
    row = failed[0]
    folder = out / "failures" / row["run_id"]
    command = (folder / "reproduce.txt").read_text().split()
    assert command[:2] == ["./tunnelnav", "sim"]
    args = [a.replace("DIR", str(out)) for a in command[2:]]
    proc = run_cli("sim", *args, "--out", str(tmp_path), "--no-plots", "--json")
    assert proc.returncode in (0, 1), proc.stderr
    again = json.loads(proc.stdout)
    assert again["collided"] == (row["collided"] == "true")
    assert f"{again['min_wall_distance_m']:.6g}" == row["min_wall_distance_m"]
    assert f"{again['flight_time_s']:.6g}" == row["flight_time_s"]
    assert (tmp_path / "trajectory.csv").read_text() == (folder / "trajectory.csv").read_text()


def test_one_worker_flies_the_same_rows(two_workers, tmp_path):
    out, _ = two_workers
    proc = run_cli("campaign", "--runs", "4", "--workers", "1", "--seed", "5", "--out", str(tmp_path / "k1"),
                   *SMALL, "--sweep", "noise=0,0.05")
    assert proc.returncode == 0, proc.stderr
    assert _without_wall(_rows(tmp_path / "k1")) == _without_wall(_rows(out))


def _listening_addresses(pid):
    try:
        tree = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return set()
    pids = {p.pid for p in tree}
    return {c.laddr.ip for c in psutil.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN and c.pid in pids}


def test_resume_after_a_kill_flies_each_run_once(tmp_path):
    out = tmp_path / "c"
    args = [sys.executable, "-m", "tunnel_bringup.cli", "campaign", "--runs", "6", "--workers", "1", "--seed", "2",
            "--out", str(out), *SMALL]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    addresses = set()
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            addresses |= _listening_addresses(proc.pid)
            if (out / "results.csv").exists() and len(_rows(out)) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read()
        os.killpg(proc.pid, signal.SIGKILL)  # the campaign and its Ray, mid-campaign
    finally:
        proc.wait()
        proc.stderr.close()
    assert addresses and addresses <= {"127.0.0.1", "::ffff:127.0.0.1"}, addresses  # Ray binds loopback only
    before = _rows(out)
    assert 2 <= len(before) < 6
    resumed = run_cli("campaign", "--runs", "6", "--workers", "1", "--seed", "2", "--out", str(out), *SMALL,
                      "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{len(before)} already recorded, {6 - len(before)} to fly" in resumed.stderr
    after = _rows(out)
    assert [r["run_id"] for r in after] == [f"{i:05d}-00" for i in range(6)]  # each once, none missing
    assert all(r in after for r in before)  # the recorded rows untouched (not flown again)
    fresh = run_cli("campaign", "--runs", "6", "--workers", "1", "--seed", "2", "--out", str(tmp_path / "d"), *SMALL)
    assert fresh.returncode == 0, fresh.stderr
    assert _without_wall(_rows(tmp_path / "d")) == _without_wall(after)


def test_hung_flights_are_retried_once_then_recorded_as_errors(tmp_path):
    out = tmp_path / "h"
    proc = run_cli("campaign", "--runs", "2", "--workers", "1", "--out", str(out), *SMALL, "--timeout", "0.2")
    assert proc.returncode == 0, proc.stderr
    rows = _rows(out)
    assert [r["status"] for r in rows] == ["error", "error"] and all(r["attempts"] == "2" for r in rows)
    assert all(r["failure"].startswith("hung: no result within the time-out of 0.2 s") for r in rows)
    assert json.loads((out / "summary.json").read_text())["errors"] == 2


#: a one-node Ray cluster on 127.0.0.1 (as the campaign starts its own), alive until stdin closes
HEAD = """import sys
from tunnel_bringup.campaign_engine import ray_session
with ray_session(1) as (ray, _):
    print(ray.get_runtime_context().gcs_address, flush=True)
    sys.stdin.read()
"""


def test_campaign_on_an_existing_cluster(tmp_path):
    head = subprocess.Popen([sys.executable, "-c", HEAD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        address = head.stdout.readline().strip()  # a line: the head prints its address or exits
        assert address.startswith("127.0.0.1:"), address
        proc = run_cli("campaign", "--runs", "2", "--address", address, "--out", str(tmp_path / "a"), *SMALL)
        assert proc.returncode == 0, proc.stderr
        assert "Ray up in" in proc.stderr and f"with 1 CPUs at {address}" in proc.stderr
        assert [r["status"] for r in _rows(tmp_path / "a")] == ["ok", "ok"]
    finally:
        head.stdin.close()
        head.wait(timeout=60)


@pytest.mark.parametrize("args, message", [
    (("--families", "pipe,tube"), "unknown world family 'tube'"),
    (("--sweep", "v="), "--sweep v has no values"),
    (("--address", "127.0.0.1:9"), "cannot reach the Ray cluster at 127.0.0.1:9"),
    (("--param", "world.radius=99"), "outside its range"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = run_cli("campaign", "--runs", "2", "--out", str(tmp_path / "x"), *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not (tmp_path / "x").exists()


def test_a_folder_holding_a_campaign_needs_resume(two_workers):
    out, _ = two_workers
    proc = run_cli("campaign", "--runs", "4", "--out", str(out), *SMALL)
    assert proc.returncode == 2 and "--resume" in proc.stderr
    proc = run_cli("campaign", "--runs", "5", "--out", str(out), *SMALL, "--resume")
    assert proc.returncode == 2 and "other options (runs" in proc.stderr
