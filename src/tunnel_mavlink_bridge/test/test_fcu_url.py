"""fcu_url parsing and the start-up checks (port in use, device absent)."""

from __future__ import annotations

import socket

import pytest

from tunnel_common.errors import InputError
from tunnel_mavlink_bridge.fcu_url import DEFAULT_BAUD, FcuUrl, check_fcu_available, parse_fcu_url


@pytest.mark.parametrize(("text", "expected"), [
    ("/dev/ttyACM0,921600", FcuUrl("serial", device="/dev/ttyACM0", baud=921600)),
    ("/dev/ttyUSB1", FcuUrl("serial", device="/dev/ttyUSB1", baud=DEFAULT_BAUD)),
    ("udpin:127.0.0.1:14540", FcuUrl("udpin", host="127.0.0.1", port=14540)),
    ("udp:0.0.0.0:14550", FcuUrl("udpin", host="0.0.0.0", port=14550)),
    ("udpout:localhost:14580", FcuUrl("udpout", host="localhost", port=14580)),
    ("tcp:127.0.0.1:5760", FcuUrl("tcp", host="127.0.0.1", port=5760)),
])
def test_accepted_forms(text, expected):
    url = parse_fcu_url(text)
    assert url == expected
    assert parse_fcu_url(str(url)) == url


@pytest.mark.parametrize(("text", "why"), [
    ("", "empty"),
    ("udp://:14540@127.0.0.1:14557", "not understood"),
    ("udpin:127.0.0.1", "HOST:PORT"),
    ("udpin:127.0.0.1:port", "not an integer"),
    ("udpout:127.0.0.1:70000", "outside 1-65535"),
    ("tcp::5760", "HOST:PORT"),
    ("/dev/ttyACM0,fast", "baud rate"),
    ("/dev/ttyACM0,-5", "positive"),
    ("serial0", "not understood"),
    ("udpin:no-such-host.invalid:14540", "does not resolve"),
])
def test_malformed_urls_are_one_clear_line(text, why):
    with pytest.raises(InputError, match=why) as info:
        parse_fcu_url(text)
    assert "\n" not in str(info.value)


def test_port_in_use_is_reported_even_against_so_reuseaddr():
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as pymavlink binds
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        with pytest.raises(InputError, match="already in use"):
            check_fcu_available(parse_fcu_url(f"udpin:127.0.0.1:{port}"))
    finally:
        holder.close()
    check_fcu_available(parse_fcu_url(f"udpin:127.0.0.1:{port}"))  # free again


def test_absent_serial_device():
    with pytest.raises(InputError, match="not found"):
        check_fcu_available(parse_fcu_url("/dev/ttyTunnelNavAbsent,921600"))
