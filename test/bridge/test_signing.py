"""MAVLink 2 signing between the bridge and the simulated PX4 (over UDP): a shared key works;
unsigned, badly signed and replayed messages are rejected and counted on either side."""

from __future__ import annotations

import time

import pytest

from tunnel_common.errors import InputError
from tunnel_mavlink_bridge.wire import load_signing_key

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "mavlink.key"
    path.write_bytes(KEY)
    return str(path)


def test_shared_key_accepted(make_fcu, make_bridge, wait, key_file):
    fcu = make_fcu(signing_key=KEY)
    bridge, _ = make_bridge(f"udpout:127.0.0.1:{fcu.port}", signing_key_file=key_file)
    assert wait(lambda: bridge.state.link_up, 15.0)
    assert bridge.arm().ok
    assert bridge.link.signing.rejected == 0 and fcu.signing.rejected == 0
    assert bridge.diagnostics()["signing_bad_signature"] == 0


def test_unsigned_fcu_rejected_by_a_signing_bridge(make_fcu, make_bridge, wait, key_file):
    fcu = make_fcu()  # unsigned FCU: it accepts the bridge's signed messages and answers unsigned
    bridge, _ = make_bridge(f"udpout:127.0.0.1:{fcu.port}", signing_key_file=key_file)
    assert wait(lambda: bridge.link.signing.unsigned_rejected > 5, 15.0)
    assert not bridge.state.link_up
    assert bridge.diagnostics()["signing_unsigned_rejected"] > 5


def test_wrong_key_rejected_both_ways(make_fcu, make_bridge, wait, key_file):
    probe = make_fcu()
    port = probe.port  # a free port for the bridge to listen on
    probe.stop()
    fcu = make_fcu(signing_key=OTHER, remote_port=port)  # sends to the bridge before it hears from it
    bridge, _ = make_bridge(f"udpin:127.0.0.1:{port}", signing_key_file=key_file)
    assert wait(lambda: bridge.link.signing.bad_signature > 5, 15.0)
    assert wait(lambda: fcu.signing.bad_signature > 0, 15.0)
    time.sleep(0.5)
    assert not bridge.state.link_up


def test_signing_fcu_rejects_an_unsigned_bridge(make_fcu, make_bridge, wait):
    probe = make_fcu()
    port = probe.port
    probe.stop()
    fcu = make_fcu(signing_key=KEY, remote_port=port)
    bridge, _ = make_bridge(f"udpin:127.0.0.1:{port}", command_retries=2, command_timeout=0.3)
    assert wait(lambda: bridge.state.link_up, 15.0)  # an unsigned bridge does not check signatures
    outcome = bridge.arm()
    assert not outcome.ok and outcome.words == "timeout: no COMMAND_ACK after 2 tries"
    assert fcu.signing.unsigned_rejected > 0 and not fcu.snapshot().armed


def test_replayed_messages_rejected(make_fcu, make_bridge, lossy_relay, wait, key_file):
    fcu = make_fcu(signing_key=KEY)
    with lossy_relay(fcu.port, loss=0.0, duplicate=True) as relay:  # every datagram arrives twice
        bridge, _ = make_bridge(f"udpout:127.0.0.1:{relay.port}", signing_key_file=key_file)
        assert wait(lambda: bridge.state.link_up, 15.0)
        assert bridge.arm().ok
        assert wait(lambda: bridge.link.signing.bad_signature > 5 and fcu.signing.bad_signature > 0, 15.0)


def test_key_file_forms(tmp_path):
    raw = tmp_path / "raw"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex"
    hexed.write_text(KEY.hex() + "\n")
    phrase = tmp_path / "phrase"
    phrase.write_text("tunnel secret\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexed)
    derived = load_signing_key(phrase)
    assert len(derived) == 32 and derived != KEY
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(InputError, match="empty"):
        load_signing_key(empty)
    with pytest.raises(InputError, match="signing key file"):
        load_signing_key(tmp_path / "missing")
