"""``fcu_url``: where the flight controller is, in pymavlink's connection-string forms.

- serial: ``/dev/ttyACM0,921600`` (or ``/dev/ttyACM0``: 921600 baud; USB CDC ignores the rate);
- ``udpin:HOST:PORT``: listen there (PX4 SITL's offboard link sends to 14540), answer whoever speaks;
- ``udpout:HOST:PORT``: send there first (the FCU answers the sender);
- ``tcp:HOST:PORT``: connect there (PX4 SITL 4560 is the simulator port, not MAVLink; ArduPilot SITL
  serves 5760).

:func:`parse_fcu_url` checks the syntax, :func:`check_fcu_available` the resource (port free,
device present) so that a node fails at start with one clear line (InputError), never a traceback.
"""

from __future__ import annotations

import errno
import os
import socket
from dataclasses import dataclass

from tunnel_common.errors import InputError

DEFAULT_BAUD = 921600
_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device /dev/NAME[,BAUD]"


@dataclass(frozen=True)
class FcuUrl:
    """A parsed ``fcu_url``: kind is ``serial``, ``udpin``, ``udpout`` or ``tcp``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def pymavlink_device(self) -> str:
        """The string for ``mavutil.mavlink_connection`` (baud passed separately for serial)."""
        if self.kind == "serial":
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"{self.device},{self.baud}" if self.kind == "serial" else self.pymavlink_device


def parse_fcu_url(text: str) -> FcuUrl:
    """Parse and validate the syntax of an fcu_url; raises InputError with the accepted forms."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"fcu_url is empty: expected {_FORMS}")
    url = text.strip()
    if "://" in url:
        raise InputError(f"fcu_url '{url}' is not understood (MAVROS-style URLs are not pymavlink's): "
                         f"expected {_FORMS}")
    for kind in ("udpin", "udpout", "udp", "tcp"):
        if url.startswith(kind + ":"):
            host, port = _host_port(url, url[len(kind) + 1:])
            return FcuUrl("udpin" if kind == "udp" else kind, host=host, port=port)
    if url.startswith("/"):
        device, sep, baud_text = url.partition(",")
        baud = DEFAULT_BAUD
        if sep:
            try:
                baud = int(baud_text)
            except ValueError:
                raise InputError(f"fcu_url '{url}': baud rate '{baud_text}' is not an integer") from None
            if baud <= 0:
                raise InputError(f"fcu_url '{url}': baud rate must be positive")
        if device.endswith("/") or len(device) < 2:
            raise InputError(f"fcu_url '{url}': '{device}' is not a device path")
        return FcuUrl("serial", device=device, baud=baud)
    raise InputError(f"fcu_url '{url}' is not understood: expected {_FORMS}")


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise InputError(f"fcu_url '{url}': expected HOST:PORT after the scheme (e.g. 127.0.0.1:14540)")
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"fcu_url '{url}': port '{port_text}' is not an integer") from None
    if not 0 < port < 65536:
        raise InputError(f"fcu_url '{url}': port {port} is outside 1-65535")
    try:
        socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror:
        raise InputError(f"fcu_url '{url}': host '{host}' does not resolve to an IPv4 address") from None
    return host, port


def check_fcu_available(url: FcuUrl) -> None:
    """Raise InputError when the resource cannot be used: a UDP port to listen on that another
    process holds, or a serial device that does not exist / cannot be opened.

    pymavlink binds ``udpin`` ports with SO_REUSEADDR, which on Linux silently shares a port that
    another SO_REUSEADDR socket holds; the probe here binds without it, so a held port is reported.
    """
    if url.kind == "udpin":
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind((url.host, url.port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"fcu_url '{url}': UDP port {url.port} is already in use "
                                 f"(another bridge, MAVROS or QGroundControl?)") from None
            raise InputError(f"fcu_url '{url}': cannot listen on {url.host}:{url.port}: {exc.strerror}") from None
        finally:
            probe.close()
    elif url.kind == "serial":
        if not os.path.exists(url.device):
            raise InputError(f"fcu_url '{url}': serial device {url.device} not found (is the flight controller "
                             f"plugged in? ls /dev/ttyACM* /dev/ttyUSB*)")
        if not os.access(url.device, os.R_OK | os.W_OK):
            raise InputError(f"fcu_url '{url}': no permission to open {url.device} (add the user to group dialout)")
        try:
            import serial  # noqa: F401  (pyserial: pymavlink's serial transport)
        except ImportError:
            raise InputError(f"fcu_url '{url}': serial links need pyserial, which is not installed "
                             f"(pip install pyserial)") from None
