"""tunnel_common.allocator: glibc's mallopt is applied, unless the user's environment says otherwise."""

from __future__ import annotations

import subprocess
import sys

import pytest

CALL = "from tunnel_common.allocator import keep_large_blocks_in_the_heap as k; print(k())"


def _run(env_extra: dict[str, str]) -> str:
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")} | env_extra
    return subprocess.run([sys.executable, "-c", CALL], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_the_setting_is_applied_in_a_fresh_process():
    assert _run({}) == "True"


@pytest.mark.parametrize("var", ["MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"])
def test_the_users_environment_wins(var):
    assert _run({var: "131072"}) == "False"
