"""test/sitl: real autopilots (PX4 SITL, ArduCopter SITL) flown by the whole stack; helpers in
test/sitl_support.py. Run by `make test-sitl`, never by `make test` (pyproject: ``--ignore=test/sitl``)."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from sitl_support import BINARIES, SITL_DIR, Autopilot


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """No build, or no right to make a network namespace: every SITL test skipped with one reason."""
    reason = None
    if not any(b.is_file() for b in BINARIES.values()):
        reason = f"no SITL build in {SITL_DIR} (make sitl; TUNNELNAV_SITL_DIR)"
    elif shutil.which("unshare") is None or shutil.which("nsenter") is None:
        reason = "unshare/nsenter (util-linux) not found: the autopilots run only in a loopback-only namespace"
    elif subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        reason = "unshare -n not permitted (needs root or CAP_SYS_ADMIN): the autopilots run only in a namespace"
    here = Path(__file__).parent
    for item in items:
        if here not in item.path.parents:
            continue
        if reason:
            item.add_marker(pytest.mark.skip(reason=reason))
            continue
        autopilot = item.callspec.params.get("autopilot") if hasattr(item, "callspec") else None
        if autopilot and not BINARIES[autopilot].is_file():
            item.add_marker(pytest.mark.skip(reason=f"no {autopilot} SITL build at {BINARIES[autopilot]} (make sitl)"))


@pytest.fixture
def sitl(tmp_path) -> Iterator:
    started: list[Autopilot] = []

    def start(name: str, params: dict[str, float] | None = None, ready: bool = True) -> Autopilot:
        ap = Autopilot(name, tmp_path / f"{name}{len(started)}", params, ready)
        started.append(ap)
        return ap

    yield start
    for ap in started:
        ap.stop()
