"""glibc allocator settings for processes that move depth clouds (megabytes per message).

By default glibc serves an allocation of more than 128 KB-32 MB (a dynamic threshold) with a fresh
``mmap`` and gives it back with ``munmap`` when freed, and trims the heap top past twice that. A
640 x 480 cloud (3.7 MB) is copied several times on its way through Fast DDS and rclpy, so every
message then costs thousands of page faults of zeroed pages. Serving such blocks from the heap and
keeping the freed memory halves the CPU a cloud subscription costs and cuts the transport latency
by ~40 % (measured: 30 Hz 640 x 480 clouds, a raw subscription 25 % -> 12 % of a core, publish ->
callback p50 14.6 -> 8.4 ms). The price is resident memory that is not returned to the system
(a few clouds' worth).

The environment variables MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ say the same before
start; ``mallopt`` lets every node set it itself, however it was started (``ros2 run``, the
orchestrator, a test)."""

from __future__ import annotations

import ctypes
import os

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's largest (HEAP_MAX / 2 on 64-bit): clouds stay in the heap
TRIM_THRESHOLD = 256 * 1024 * 1024  # keep up to this much freed memory at the heap top


def keep_large_blocks_in_the_heap() -> bool:
    """Apply the settings unless the user set the environment variables; False where there is no
    glibc ``mallopt`` (musl, macOS) or it refused."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ or "MALLOC_TRIM_THRESHOLD_" in os.environ:
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the running program's C library (no ldconfig lookup)
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
