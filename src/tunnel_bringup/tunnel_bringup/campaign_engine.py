"""The campaign engine: every flight (:func:`tunnel_bringup.campaign_flight.fly_run`) a Ray task.

Ray runs locally with ``workers`` CPUs (one flight each; default: every core), its servers bound
to 127.0.0.1 only, no dashboard, no usage statistics; or it joins an existing cluster
(``address``, e.g. ``HOST:6379``; every node needs this workspace installed and sourced). At most
as many tasks are in flight as there are CPUs, so a task's submission is about its start: a task
that runs longer than ``timeout_s`` is cancelled (its worker killed) and counted as hung. A crashed
or hung flight (the worker died, the flight raised, the time-out) is flown once more, then recorded
as an ``error`` row with the reason: the campaign goes on. Each finished row is appended to
results.csv at once (:class:`tunnel_bringup.campaign_results.CampaignFolder`).
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from tunnel_bringup.campaign_flight import RunOutcome, error_row, fly_run
from tunnel_bringup.campaign_plan import RunSpec
from tunnel_bringup.campaign_results import CampaignFolder
from tunnel_common.errors import InputError

LOOPBACK = "127.0.0.1"
RETRIES = 1  # a crashed or hung flight is flown once more


@dataclass
class EngineStats:
    """What a campaign's engine did: Ray's start-up (import + init + the first task's return not
    included), the CPUs it had, the flights flown, retried and recorded as errors."""

    ray_start_s: float = 0.0
    cpus: int = 0
    flown: int = 0
    retried: int = 0
    errors: int = 0
    wall_s: float = 0.0
    failures: list[str] = field(default_factory=list)


def check_address(address: str, timeout_s: float = 3.0) -> None:
    """A ``HOST:PORT`` (or ``ray://HOST:PORT``) address answers on TCP, else InputError (one line)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise InputError(f"--address must be HOST:PORT, ray://HOST:PORT or auto, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise InputError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


@contextmanager
def ray_session(workers: int | None = None, address: str | None = None):
    """Ray started locally with ``workers`` CPUs (default: all cores) on 127.0.0.1, or connected to
    the cluster at ``address`` (one on 127.0.0.1 of this machine too); yields (ray module,
    EngineStats with the start-up cost and CPUs)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    stats = EngineStats()
    if address is not None:
        check_address(address)
    t0 = time.perf_counter()
    import logging

    import ray

    try:
        if address is not None and _host(address) in ("127.0.0.1", "localhost"):
            with _loopback_node_address():  # a cluster on this machine's loopback (as the local one)
                ray.init(address=address, _node_ip_address=LOOPBACK, logging_level=logging.ERROR,
                         log_to_driver=False)
        elif address is not None:
            ray.init(address=address, logging_level=logging.ERROR, log_to_driver=False)
        else:
            start_local(ray, workers or os.cpu_count() or 1)
    except ConnectionError as exc:
        raise InputError(f"cannot connect to the Ray cluster at {address}: {str(exc).splitlines()[0]}") from None
    stats.ray_start_s = time.perf_counter() - t0
    stats.cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    try:
        yield ray, stats
    finally:
        ray.shutdown()


#: Ray's own limit for its raylet to register (ray._private.node, not configurable) is 30 s: on a
#: loaded machine the local start is tried this many times.
START_ATTEMPTS = 2


def start_local(ray: Any, cpus: int, say: Callable[[str], None] | None = None) -> None:
    """``ray.init`` of a local Ray with ``cpus`` CPUs on 127.0.0.1; a start that timed out (Ray's
    "node timed out during startup": its 30 s for the raylet under load) is shut down and tried
    again, up to :data:`START_ATTEMPTS` times."""
    import logging

    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    for attempt in range(1, START_ATTEMPTS + 1):
        try:
            with _loopback_node_address():
                ray.init(address="local", num_cpus=cpus, include_dashboard=False, _node_ip_address=LOOPBACK,
                         logging_level=logging.ERROR, log_to_driver=False, object_store_memory=200 * 2**20)
            return
        except Exception as exc:  # Ray raises a bare Exception for this
            if attempt == START_ATTEMPTS or "timed out during startup" not in str(exc):
                raise
            ray.shutdown()
            say("campaign: Ray's start-up timed out (a loaded machine?): starting it again")


@contextmanager
def _loopback_node_address():
    """ray.init turns a loopback ``_node_ip_address`` into this machine's outward address
    (``ray._private.services.resolve_ip_for_localhost``) and its servers then listen on every
    interface; keeping 127.0.0.1 there binds every server of the local cluster to 127.0.0.1."""
    import ray._private.services as services

    saved = services.resolve_ip_for_localhost
    services.resolve_ip_for_localhost = _keep
    try:
        yield
    finally:
        services.resolve_ip_for_localhost = saved


def _host(address: str) -> str:
    return address.split("://", 1)[-1].rpartition(":")[0]


def _keep(host: str) -> str:
    return host


def _reason(exc: BaseException) -> str:
    """One line for a failed task: the flight's own exception when it raised one."""
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}".strip()


@dataclass
class _Attempt:
    run: RunSpec
    attempt: int
    started: float
    wall_before: float = 0.0  # wall seconds of the earlier attempts


def fly_campaign(ray: Any, stats: EngineStats, runs: list[RunSpec], folder: CampaignFolder, timeout_s: float,
                 on_done: Callable[[dict[str, Any]], None] | None = None) -> EngineStats:
    """Fly ``runs`` as tasks, at most ``stats.cpus`` at a time, appending each row to ``folder``
    as it finishes (module docstring)."""
    task = ray.remote(num_cpus=1, max_retries=0)(fly_run)
    pending = list(reversed(runs))  # popped from the end: the campaign's order
    in_flight: dict[Any, _Attempt] = {}
    t_start = time.perf_counter()

    def submit(run: RunSpec, attempt: int, wall_before: float = 0.0) -> None:
        in_flight[task.remote(run)] = _Attempt(run, attempt, time.perf_counter(), wall_before)

    def finish(outcome: RunOutcome) -> None:
        folder.append(outcome)
        stats.flown += 1
        if outcome.row["status"] == "error":
            stats.errors += 1
        if not outcome.row["through"]:
            stats.failures.append(outcome.row["run_id"])
        if on_done is not None:
            on_done(outcome.row)

    def failed(a: _Attempt, reason: str) -> None:
        wall = a.wall_before + time.perf_counter() - a.started
        if a.attempt <= RETRIES:
            stats.retried += 1
            submit(a.run, a.attempt + 1, wall)
        else:
            finish(RunOutcome(error_row(a.run, reason, wall, a.attempt)))

    while pending or in_flight:
        while pending and len(in_flight) < stats.cpus:
            submit(pending.pop(), 1)
        ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.5)
        for ref in ready:
            a = in_flight.pop(ref)
            try:
                outcome: RunOutcome = ray.get(ref)
            except (ray.exceptions.RayError, InputError) as exc:
                failed(a, _reason(exc))
                continue
            outcome.row["attempts"] = a.attempt
            outcome.row["wall_s"] += a.wall_before
            finish(outcome)
        now = time.perf_counter()
        for ref, a in list(in_flight.items()):
            if now - a.started > timeout_s:
                ray.cancel(ref, force=True)
                del in_flight[ref]
                failed(a, f"hung: no result within the time-out of {timeout_s:g} s")
    stats.wall_s = time.perf_counter() - t_start
    return stats


class Progress:
    """Finished flights with the success count and an ETA: a tqdm bar on a terminal, else a line on
    stderr every 5 % of the campaign."""

    def __init__(self, total: int, done: int, stream=sys.stderr):
        self.total, self.done, self.through, self.stream = total, done, 0, stream
        self.t0 = time.perf_counter()
        self.started_at = done
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="flight", desc="campaign", file=stream,
                            mininterval=0.5, dynamic_ncols=True)
        self.every = max(1, total // 20)

    def __call__(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.through += bool(row["through"])
        flown = self.done - self.started_at
        if self.bar is not None:
            self.bar.set_postfix_str(f"through {self.through}/{flown}", refresh=False)
            self.bar.update(1)
        elif flown % self.every == 0 or self.done == self.total:
            rate = flown / max(time.perf_counter() - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            print(f"campaign: {self.done}/{self.total} flights, {self.through}/{flown} through, "
                  f"{60 * rate:.1f} flights/min, ETA {eta / 60:.1f} min", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
