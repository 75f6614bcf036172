"""COMMAND_LONG / COMMAND_ACK: retries, confirmation numbers, answers in words (a scripted FCU)."""

from __future__ import annotations

import threading

import pytest

from tunnel_mavlink_bridge.commands import CommandClient, result_words
from tunnel_mavlink_bridge.wire import mavlink

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
OWN = (1, 191)


class ScriptedFcu:
    """Answers each COMMAND_LONG from ``script`` (None = the command is lost). The first answer is
    handed to the client before its wait begins, so that no wake-up time decides whether it came in
    time; further answers (after IN_PROGRESS) come from another thread while the client waits."""

    def __init__(self, script, texts=(), ack_target=OWN):
        self.script = list(script)
        self.ack_target = ack_target
        self.texts = list(texts)
        self.sent = []
        self.client: CommandClient | None = None

    def send(self, msg) -> bool:
        self.sent.append(msg)
        answer = self.script.pop(0) if self.script else None
        if answer is not None:
            first, *later = answer if isinstance(answer, tuple) else (answer,)
            for text in self.texts:
                self.client.handle(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, text.encode()))
            self._ack(msg, first)
            if later:
                threading.Timer(0.01, lambda: [self._ack(msg, r) for r in later]).start()
        return True

    def _ack(self, msg, result: int) -> None:
        self.client.handle(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, *self.ack_target))


def client_for(fcu: ScriptedFcu, retries: int = 3, up: bool = True) -> CommandClient:
    client = CommandClient(fcu.send, lambda: (1, 1), OWN, lambda: up, timeout=0.1, retries=retries)
    fcu.client = client
    return client


def test_accepted_first_try():
    fcu = ScriptedFcu([mavlink.MAV_RESULT_ACCEPTED])
    out = client_for(fcu).send(ARM, (1.0,), "arm")
    assert out.ok and out.words == "accepted" and out.tries == 1
    msg = fcu.sent[0]
    assert (msg.target_system, msg.target_component, msg.command, msg.param1) == (1, 1, ARM, 1.0)


def test_retries_with_increasing_confirmation_until_acked():
    fcu = ScriptedFcu([None, None, mavlink.MAV_RESULT_ACCEPTED])
    out = client_for(fcu).send(ARM, (1.0,))
    assert out.ok and out.tries == 3
    assert [m.confirmation for m in fcu.sent] == [0, 1, 2]


def test_timeout_after_all_tries():
    fcu = ScriptedFcu([None] * 5)
    out = client_for(fcu, retries=3).send(ARM, (1.0,))
    assert not out.ok and out.result is None
    assert out.words == "timeout: no COMMAND_ACK after 3 tries"
    assert len(fcu.sent) == 3


def test_denial_carries_the_fcu_reason():
    fcu = ScriptedFcu([mavlink.MAV_RESULT_DENIED], texts=["Arming denied: not landed"])
    out = client_for(fcu).send(ARM, (1.0,))
    assert not out.ok and out.result == mavlink.MAV_RESULT_DENIED
    assert out.words == "denied: Arming denied: not landed"


def test_in_progress_waits_for_the_final_result_without_resending():
    fcu = ScriptedFcu([(mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_ACCEPTED)])
    out = client_for(fcu).send(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert out.ok and len(fcu.sent) == 1


def test_ack_for_another_system_is_ignored():
    fcu = ScriptedFcu([mavlink.MAV_RESULT_ACCEPTED] * 2, ack_target=(255, 190))  # answers to a GCS
    out = client_for(fcu, retries=2).send(ARM, (1.0,))
    assert not out.ok and out.words == "timeout: no COMMAND_ACK after 2 tries"


def test_no_link_fails_at_once():
    fcu = ScriptedFcu([mavlink.MAV_RESULT_ACCEPTED])
    out = client_for(fcu, up=False).send(ARM, (1.0,))
    assert not out.ok and out.words == "failed: no link to the flight controller" and not fcu.sent


@pytest.mark.parametrize(("result", "words"), [
    (mavlink.MAV_RESULT_ACCEPTED, "accepted"),
    (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "denied: temporarily rejected"),
    (mavlink.MAV_RESULT_DENIED, "denied: denied by the flight controller"),
    (mavlink.MAV_RESULT_UNSUPPORTED, "denied: unsupported command"),
    (mavlink.MAV_RESULT_FAILED, "failed: the flight controller could not execute it"),
    (99, "failed: result code 99"),
])
def test_result_words(result, words):
    assert result_words(result) == words
