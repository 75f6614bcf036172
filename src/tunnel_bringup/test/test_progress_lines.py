"""What the user sees during the long waits: the orchestrator relays the nodes' progress lines,
and ``tunnelnav sim`` says what it is doing on a terminal (and nothing more in a pipe)."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
import time

from tunnel_bringup.orchestrator import Orchestrator
from tunnel_bringup.processes import Child
from tunnel_bringup.profile import load_profile


def test_a_child_log_yields_each_complete_line_once(tmp_path):
    log = tmp_path / "x.log"
    child = Child("x", ["true"], log)
    assert child.new_lines() == []  # no log yet
    log.write_text("--- start 1: x\n[INFO] [1.5] [x.progress]: loading...\n[INFO] [1.6] [x.progress]: par")
    assert child.new_lines() == ["--- start 1: x", "[INFO] [1.5] [x.progress]: loading..."]
    assert child.new_lines() == []  # the unfinished line waits
    with open(log, "a") as f:
        f.write("tial\n")
    assert child.new_lines() == ["[INFO] [1.6] [x.progress]: partial"]


def test_the_orchestrator_relays_the_progress_lines_of_the_nodes_only(repo, tmp_path):
    said: list[str] = []
    orch = Orchestrator(load_profile(repo / "config" / "sim.yaml", [], config_dir=repo / "config"), tmp_path, None,
                        say=said.append)
    logs = {name: tmp_path / f"{name}.log" for name in ("perception_node", "sim_node")}
    orch.children = {name: Child(name, ["true"], path) for name, path in logs.items()}
    logs["perception_node"].write_text(
        "--- start 1: perception_node --ros-args\n"
        "[INFO] [1797577342.819513640] [perception_node.progress]: loading the compiled kernels...\n"
        "[INFO] [1797577342.919513640] [perception_node]: robust pipeline at 10 Hz on front\n"
        "[WARN] [1797577343.019513640] [perception_node.progress]: 19 kernel signatures compiled in 60.1 s\n")
    logs["sim_node"].write_text("[INFO] [1797577342.8] [sim_node.progress]: loading world lab2...\n")
    t0 = time.monotonic()
    orch._relay(t0)
    assert [re.sub(r"^\[ *\d+\.\d s\] ", "", s) for s in said] == [
        "perception_node: loading the compiled kernels...",
        "perception_node: warn: 19 kernel signatures compiled in 60.1 s",
        "sim_node: loading world lab2...",
    ], said
    orch._relay(t0)
    assert len(said) == 3  # each line once


def test_sim_says_what_it_is_doing_on_a_terminal(tmp_path):
    """stderr a terminal: the world, the flight and its time; stdout stays the result."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "tunnel_bringup.cli", "sim", "--world", "lab1", "--duration", "2",
                             "--no-plots", "--out", str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=slave,
                            env=dict(os.environ))
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    stdout = proc.communicate(timeout=300)[0].decode()
    assert proc.returncode == 0, b"".join(chunks).decode(errors="replace")
    err = [ln.strip() for ln in re.split(r"[\r\n]+", b"".join(chunks).decode(errors="replace")) if ln.strip()]
    progress = [ln for ln in err if ln.startswith("sim: ")]
    assert progress[:2] == ["sim: importing the simulator...", "sim: loading world lab1..."], err
    assert re.fullmatch(r"sim: world lab1 \(\d+ wall points, \d+ triangles\): loaded in \d+\.\d s", progress[2]), err
    assert progress[3] == "sim: flying the kinematic model (at most 2 s of simulated time)...", err
    assert re.fullmatch(r"sim: flown \d+\.\d s of simulated time in \d+\.\d s", progress[4]), err
    assert "outputs in" in stdout and "sim: " not in stdout


def test_the_orchestrator_says_what_it_waits_for_after_a_silence_then_less_often(repo, tmp_path, monkeypatch):
    from tunnel_bringup import orchestrator

    clock = [100.0]
    monkeypatch.setattr(orchestrator.time, "monotonic", lambda: clock[0])
    said: list[str] = []
    orch = Orchestrator(load_profile(repo / "config" / "sim.yaml", [], config_dir=repo / "config"), tmp_path, None,
                        say=said.append)
    orch.children = {}
    q = orchestrator.QUIET_NOTE_S
    notes = []
    for t in (0.5 * q, 0.99 * q, q, 2 * q, 2.99 * q, 3 * q, 6.99 * q, 7 * q):
        clock[0] = 100.0 + t
        orch._note_if_quiet(100.0, lambda: "perception_node to finish starting")
        if said and said[-1] not in notes:
            notes.append(said[-1])
    # after QUIET_NOTE_S, then after twice that silence, then four times
    assert [n.split("]")[0] for n in notes] == [f"[{t:6.1f} s" for t in (q, 3 * q, 7 * q)], notes
    assert all(n.endswith("waiting for perception_node to finish starting") for n in notes)
    orch.say("[  80.0 s] mission ARMING")  # any other line: the next wait is noted after QUIET_NOTE_S again
    clock[0] += q
    orch._note_if_quiet(100.0, lambda: "the disarm")
    assert said[-1].endswith("waiting for the disarm")
