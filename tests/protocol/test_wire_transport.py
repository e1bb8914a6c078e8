"""Two zenoh sessions on free loopback ports: a record crosses, and Inbox times out and closes.

These open sockets, so they are protocol tests.
"""

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from firmware_sim.testing import free_port
from firmware_sim.wire.errors import WireClosedError, WireConfigError, WireTimeoutError
from firmware_sim.wire.keys import fault_key, motors_key, state_key
from firmware_sim.wire.records import MotorCommand, decode
from firmware_sim.wire.transport import Inbox, Outbox, open_session

pytestmark = pytest.mark.protocol

VEHICLE = "t1"


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plant = open_session([endpoint], [])
    try:
        firmware = open_session([], [endpoint])
        try:
            yield plant, firmware
        finally:
            firmware.close()
    finally:
        plant.close()


def wait_connected(session: zenoh.Session, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not session.info.peers_zid():
        assert time.monotonic() < deadline, f"no peer connected within {timeout_s} s"
        time.sleep(0.01)


def test_motor_command_published_by_one_session_is_received_by_the_other(
    sessions: tuple[zenoh.Session, zenoh.Session],
):
    plant, firmware = sessions
    key = motors_key(VEHICLE)
    with Inbox(plant, key) as inbox, Outbox(firmware, key, lockstep=True) as outbox:
        wait_connected(firmware)
        command = MotorCommand(np.array([400.0, 401.0, 402.0, 403.0]), armed=True)
        # The subscriber's declaration reaches the publisher shortly after the link is up:
        # publish until one arrives, then check it is the record that was sent.
        deadline = time.monotonic() + 5.0
        while True:
            outbox.publish(command, frame=7, time_us=12_500)
            try:
                payload = inbox.receive(timeout_s=0.1)
                break
            except WireTimeoutError:
                assert time.monotonic() < deadline, "no MotorCommand crossed within 5 s"
        header, received = decode(key, payload, MotorCommand)
        assert (header.frame, header.time_us) == (7, 12_500)
        np.testing.assert_array_equal(received.motor_speed, command.motor_speed)
        assert received.armed is True


def test_receive_on_a_silent_key_times_out_naming_key_and_timeout(
    sessions: tuple[zenoh.Session, zenoh.Session],
):
    _plant, firmware = sessions
    key = state_key(VEHICLE)
    with Inbox(firmware, key) as inbox:
        start = time.monotonic()
        with pytest.raises(WireTimeoutError) as info:
            inbox.receive(timeout_s=0.2)
        waited = time.monotonic() - start
        assert key in str(info.value) and "0.2 s" in str(info.value)
        assert 0.2 <= waited < 2.0, f"waited {waited:.3f} s for a 0.2 s timeout"
        # A shorter timeout after a longer one is honoured too (the watchdog is re-armed).
        with pytest.raises(WireTimeoutError):
            inbox.receive(timeout_s=1.0)
        start = time.monotonic()
        with pytest.raises(WireTimeoutError):
            inbox.receive(timeout_s=0.05)
        waited = time.monotonic() - start
        assert waited < 0.5, f"waited {waited:.3f} s for a 0.05 s timeout"
        with pytest.raises(WireTimeoutError):
            inbox.receive(timeout_s=0.0)


def test_latest_returns_the_newest_payload_and_then_none(
    sessions: tuple[zenoh.Session, zenoh.Session],
):
    plant, _firmware = sessions
    key = fault_key(VEHICLE)
    with Inbox(plant, key) as inbox:
        assert inbox.latest() is None
        # Session-local puts are delivered synchronously: no network timing in this test.
        for payload in (b"one", b"two", b"three"):
            plant.put(key, payload)
        assert inbox.latest() == b"three"
        assert inbox.latest() is None
        # A wake-up of an earlier timed-out receive must never show up as data.
        with pytest.raises(WireTimeoutError):
            inbox.receive(timeout_s=0.05)
        plant.put(key, b"four")
        assert inbox.receive(timeout_s=1.0) == b"four"
        assert inbox.latest() is None


def test_a_spinning_inbox_receives_and_times_out_within_its_deadline(
    sessions: tuple[zenoh.Session, zenoh.Session],
):
    plant, _firmware = sessions
    key = motors_key(VEHICLE)
    with Inbox(plant, key, spin_s=0.01) as inbox:
        plant.put(key, b"queued")
        assert inbox.receive(timeout_s=1.0) == b"queued"
        start = time.monotonic()
        with pytest.raises(WireTimeoutError):
            inbox.receive(timeout_s=0.05)  # 10 ms of spin count towards the 50 ms
        waited = time.monotonic() - start
        assert 0.05 <= waited < 0.5, f"waited {waited:.3f} s for a 0.05 s timeout"


def test_close_wakes_a_blocked_receive_with_wire_closed_error(
    sessions: tuple[zenoh.Session, zenoh.Session],
):
    _plant, firmware = sessions
    inbox = Inbox(firmware, state_key(VEHICLE))
    closer = threading.Timer(0.2, inbox.close)
    closer.start()
    try:
        start = time.monotonic()
        with pytest.raises(WireClosedError, match=state_key(VEHICLE)):
            inbox.receive(timeout_s=10.0)
        assert time.monotonic() - start < 5.0
    finally:
        closer.join()
        inbox.close()
    with pytest.raises(WireClosedError):
        inbox.receive(timeout_s=0.1)


def test_listening_twice_on_one_port_raises_wire_config_error():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = open_session([endpoint], [])
    try:
        with pytest.raises(WireConfigError, match="cannot open a zenoh session"):
            open_session([endpoint], []).close()
    finally:
        first.close()
