"""The link watchdog on a simulated clock: when the link goes down, and why, without threads or sockets.

The bound is the point of these tests, so the time is the link's own clock (injected), never the
test's wake-up: a loaded machine cannot move it."""

from __future__ import annotations

import pytest

from tunnel_mavlink_bridge.fcu_url import parse_fcu_url
from tunnel_mavlink_bridge.link import WATCHDOG_PERIOD_S, FcuLink, LinkConfig
from tunnel_mavlink_bridge.wire import mavlink


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _message(build) -> object:
    """A message as the reader gets it: packed by a PX4-like sender (system 1, component 1) and parsed."""
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sender.robust_parsing = True
    raw = build(sender).pack(sender)
    receiver = mavlink.MAVLink(None)
    return receiver.parse_buffer(raw)[0]


def _heartbeat() -> object:
    return _message(lambda m: mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY, 3))


def _attitude() -> object:
    return _message(lambda m: mavlink.MAVLink_attitude_quaternion_message(0, 1, 0, 0, 0, 0, 0, 0))


@pytest.fixture
def link():
    clock = Clock()
    changes: list[tuple[float, bool, str]] = []
    cfg = LinkConfig(url=parse_fcu_url("udpout:127.0.0.1:14580"), link_timeout=1.0, heartbeat_timeout=5.0)
    lk = FcuLink(cfg, on_message=lambda msg: None,
                 on_link_change=lambda up, why: changes.append((clock.t, up, why)), clock=clock)
    return lk, clock, changes


def _run_watchdog(lk: FcuLink, clock: Clock, until: float) -> None:
    """The supervisor thread's checks, one every WATCHDOG_PERIOD_S of link time."""
    while clock.t < until:
        clock.t = min(clock.t + WATCHDOG_PERIOD_S, until)
        lk.watch(clock.t)


def test_silence_longer_than_link_timeout_is_link_loss_at_the_next_check(link):
    lk, clock, changes = link
    lk._dispatch(_heartbeat())
    assert lk.up and changes[-1][1] is True
    for _ in range(20):  # 50 Hz telemetry for 0.4 s keeps the link up
        clock.t += 0.02
        lk._dispatch(_attitude())
        lk.watch(clock.t)
    assert lk.up
    last_rx = clock.t
    _run_watchdog(lk, clock, last_rx + 3.0)  # then nothing: the FCU was killed
    lost = [c for c in changes if c[1] is False]
    assert len(lost) == 1, changes
    t_lost, _, why = lost[0]
    assert 1.0 < t_lost - last_rx <= 1.0 + WATCHDOG_PERIOD_S + 1e-9  # within one check after link_timeout
    assert why.startswith("no message from the FCU for 1.0")
    assert lk.stats.link_lost == 1 and not lk.up


def test_heartbeats_missing_while_other_messages_flow_is_link_loss_after_heartbeat_timeout(link):
    lk, clock, changes = link
    lk._dispatch(_heartbeat())
    start = clock.t
    while clock.t < start + 6.0:  # telemetry, but no HEARTBEAT after the first
        clock.t += 0.02
        lk._dispatch(_attitude())
        lk.watch(clock.t)
    lost = [c for c in changes if c[1] is False]
    assert len(lost) == 1, changes
    assert 5.0 < lost[0][0] - start <= 5.0 + 0.02 + 1e-9
    assert lost[0][2].startswith("no HEARTBEAT from the FCU")


def test_the_link_never_goes_down_early(link):
    lk, clock, changes = link
    lk._dispatch(_heartbeat())
    for _ in range(30):  # heartbeats at 1 Hz and nothing else, each 0.99 s after the last: always up
        _run_watchdog(lk, clock, clock.t + 0.99)
        lk._dispatch(_heartbeat())
    assert lk.up and [c for c in changes if c[1] is False] == []


def test_a_heartbeat_after_the_loss_brings_the_link_up_again(link):
    lk, clock, changes = link
    lk._dispatch(_heartbeat())
    _run_watchdog(lk, clock, clock.t + 2.0)
    assert not lk.up
    lk._dispatch(_heartbeat())
    assert lk.up and [c[1] for c in changes] == [True, False, True]
