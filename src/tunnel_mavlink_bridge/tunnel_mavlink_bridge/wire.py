"""MAVLink 2 on the wire: the pymavlink dialect, opening a connection, and message signing.

Importing this module selects MAVLink 2 (``MAVLINK20``) and the ``ardupilotmega`` dialect (a
superset of ``common`` that also parses ArduPilot's own messages) before any connection exists;
everything else in the package takes the generated message module from here as ``mavlink``.

Signing (MAVLink 2 message authentication): with a key, every outgoing message is signed, and an
incoming message is accepted only with a good signature. Unsigned and badly signed (or replayed,
old-timestamp) messages are rejected and counted in :class:`SigningGuard`; pymavlink drops them
before they reach the bridge.
"""

from __future__ import annotations

import hashlib
import os
import string
import time
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # imported after MAVLINK20 is set

from tunnel_common.errors import InputError

DIALECT = "ardupilotmega"
mavutil.set_dialect(DIALECT)
mavlink: Any = mavutil.mavlink


def text_field(raw: Any) -> str:
    """A MAVLink char[] field (STATUSTEXT.text, PARAM_VALUE.param_id) as a str: NUL padding and spaces stripped."""
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).rstrip("\x00").strip()

#: Unsigned messages accepted even when signing is on (the MAVLink guide's advice: radio status
#: from a modem cannot be signed). Nothing that commands or informs the flight is in here.
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNING_EPOCH = 1420070400  # 2015-01-01 00:00:00 UTC


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret key from a file: 32 raw bytes, 64 hexadecimal characters, or a
    passphrase whose SHA-256 is the key (as MAVProxy's ``signing setup`` and QGroundControl do)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"signing key file '{p}': {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    text = data.decode("utf-8", errors="replace").strip()
    if not text:
        raise InputError(f"signing key file '{p}' is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


class SigningGuard:
    """pymavlink's ``allow_unsigned_callback`` that rejects everything except UNSIGNED_ALLOWED and
    counts why: pymavlink calls it for unsigned messages and, right after incrementing
    ``signing.badsig_count``, for badly signed ones."""

    def __init__(self) -> None:
        self.unsigned_rejected = 0
        self.bad_signature = 0
        self.unsigned_accepted = 0
        self._badsig_seen = 0

    def __call__(self, mav: Any, msg_id: int) -> bool:
        if mav.signing.badsig_count != self._badsig_seen:
            self._badsig_seen = mav.signing.badsig_count
            self.bad_signature += 1
            return False
        if msg_id in UNSIGNED_ALLOWED:
            self.unsigned_accepted += 1
            return True
        self.unsigned_rejected += 1
        return False

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature


def configure_signing(mav: Any, key: bytes, link_id: int = 1) -> SigningGuard:
    """Sign everything ``mav`` (a pymavlink MAVLink instance) sends and reject unsigned/badly signed
    input, as ``mavfile.setup_signing`` does; the signing timestamp starts at now (10 us units
    since 2015-01-01, the MAVLink signing epoch)."""
    if len(key) != 32:
        raise InputError(f"a MAVLink signing key has 32 bytes, got {len(key)}")
    guard = SigningGuard()
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = guard
    mav.signing.link_id = link_id
    mav.signing.timestamp = int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)
    return guard


def enable_signing(conn: Any, key: bytes, link_id: int = 1) -> SigningGuard:
    """Signing on a mavutil connection (see :func:`configure_signing`)."""
    return configure_signing(conn.mav, key, link_id)


def open_connection(device: str, baud: int, system_id: int, component_id: int, *, autoreconnect: bool = False) -> Any:
    """A pymavlink connection speaking MAVLink 2 with our own ids (``mavutil.mavlink_connection``)."""
    conn = mavutil.mavlink_connection(device, baud=baud, source_system=system_id, source_component=component_id,
                                      autoreconnect=autoreconnect, dialect=DIALECT, retries=1)
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False  # never fall back to MAVLink 1 on what the first byte looks like
    return conn
