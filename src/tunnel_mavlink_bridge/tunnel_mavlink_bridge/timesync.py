"""FCU time -> ROS time with MAVLink TIMESYNC.

We send requests ``TIMESYNC(tc1=0, ts1=t_local)`` at 1 Hz (faster while unsynced); the FCU answers
``TIMESYNC(tc1=t_fcu, ts1=t_local)``. With ``t_back`` the local arrival time, the round trip is
``t_back - ts1`` and, assuming symmetric delays, ``offset = tc1 - (ts1 + t_back) / 2`` is FCU time
minus local time. The estimate is the offset of the sample with the smallest round trip among the
last ``window`` (the least queued one), as PX4's own timesync does, carried forward at the clocks'
drift rate when the window shows one: the slope of the samples' offsets over local time, used when
it stands out of their scatter (three standard errors). A SITL autopilot's clock runs at the
simulation's pace: PX4 SITL's ran 1 % slow (10 ms a second), and the least-queued of ten 1 Hz
samples put stamps up to 0.1 s off. A jump of more than 1 s (the FCU rebooted) restarts the
window. Timestamps are nanoseconds; "local" is the ROS clock.

The FCU also sends requests (PX4 does, to map our ODOMETRY stamps into its time): :func:`reply`
answers them with our clock.
"""

from __future__ import annotations

import math
from collections import deque

JUMP_NS = 1_000_000_000
#: Largest drift rate believed (a clock 5 % off is a broken one, or a jump the window has not seen).
MAX_DRIFT = 0.05


class TimeSync:
    """Offset estimator (see the module docstring)."""

    def __init__(self, window: int = 10, max_rtt_ns: int = 50_000_000):
        self._window = window
        self._max_rtt = max_rtt_ns
        self._samples: deque[tuple[int, int, int]] = deque(maxlen=window)  # (rtt, offset, local time)
        self._outstanding: deque[int] = deque(maxlen=16)
        self.offset_ns: int | None = None  # at local time _at_ns
        self.rtt_ns: int | None = None
        self.drift = 0.0  # d(offset)/d(local time)
        self._at_ns = 0
        self.rejected = 0

    @property
    def synced(self) -> bool:
        return self.offset_ns is not None

    def reset(self) -> None:
        self._samples.clear()
        self._outstanding.clear()
        self.offset_ns = None
        self.rtt_ns = None
        self.drift = 0.0

    def request(self, now_ns: int) -> tuple[int, int]:
        """(tc1, ts1) of a new request sent at ``now_ns``."""
        self._outstanding.append(int(now_ns))
        return 0, int(now_ns)

    def handle_response(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """Use an answer to one of our requests; False if it is not ours or implausible."""
        if ts1 not in self._outstanding:
            return False
        self._outstanding.remove(ts1)
        rtt = int(now_ns) - int(ts1)
        if rtt < 0 or rtt > self._max_rtt:
            self.rejected += 1
            return False
        mid = (int(ts1) + int(now_ns)) // 2
        offset = int(tc1) - mid
        if self.offset_ns is not None and abs(offset - self._offset_at(mid)) > JUMP_NS:
            self._samples.clear()
        self._samples.append((rtt, offset, mid))
        self.drift = self._drift()
        rtt_best, offset_best, at_best = min(self._samples)
        self.rtt_ns, self._at_ns = rtt_best, mid
        self.offset_ns = offset_best + round(self.drift * (mid - at_best))
        return True

    def _drift(self) -> float:
        """The offsets' slope over local time, 0 unless it stands out of their scatter."""
        if len(self._samples) < 4:
            return 0.0
        t = [s[2] * 1e-9 for s in self._samples]
        y = [s[1] * 1e-9 for s in self._samples]
        n, tm, ym = len(t), sum(t) / len(t), sum(y) / len(y)
        stt = sum((a - tm) ** 2 for a in t)
        if stt < 1e-6:
            return 0.0
        slope = sum((a - tm) * (b - ym) for a, b in zip(t, y, strict=True)) / stt
        resid = sum((b - ym - slope * (a - tm)) ** 2 for a, b in zip(t, y, strict=True))
        stderr = math.sqrt(resid / (n - 2) / stt)
        return slope if abs(slope) > 3.0 * stderr and abs(slope) <= MAX_DRIFT else 0.0

    def _offset_at(self, local_ns: int) -> int:
        return int(self.offset_ns + round(self.drift * (int(local_ns) - self._at_ns)))

    def fcu_to_local_ns(self, fcu_ns: int) -> int | None:
        """Local (ROS) time of an FCU timestamp, or None before the first good sample."""
        if self.offset_ns is None:
            return None
        guess = int(fcu_ns) - self.offset_ns
        return int(fcu_ns) - self._offset_at(guess)


def reply(tc1: int, ts1: int, now_ns: int) -> tuple[int, int] | None:
    """(tc1, ts1) answering a TIMESYNC request, or None when the message is itself an answer."""
    if tc1 != 0:
        return None
    return int(now_ns), int(ts1)
