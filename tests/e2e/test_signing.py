"""MAVLink 2 signing end to end, with real clients: MAVProxy's ``signing setup PASSPHRASE``
over the vehicle's secure TCP link; then a pymavlink ground station signing with that key sets
a parameter, the mode and arms over UDP, while an unsigned one's PARAM_SET, arm and
MAV_CMD_INJECT_FAILURE change nothing and a captured signed PARAM_SET replayed is dropped;
signing holds across a restart of the process and a reboot in place (``gcs action reboot``
signed over UDP); ``gcs signing off`` (the zero key) ends it.

Synchronisation is never a sleep: a dropped frame is known dropped once the vehicle's
"Signing: ... dropped" STATUSTEXT has counted it (the vehicle handles one socket's frames in
order, and tells its drops at most once a second); the vehicle's state is then read over the
secure TCP link with the ``gcs_tools`` client, which needs no key there.

MAVSDK (4.1) is not tested: its Python API has no signing (no call takes a key, and its
library holds no MAVLink signing code), so it cannot talk to a vehicle whose signing is on
except over a secure link, where it is any unsigned client.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.client import Vehicle
from tests.mavlink_client import Gcs
from tests.mavproxy_client import MavProxy
from tests.support import (
    Processes,
    connect_client,
    expect,
    gcs,
    start_vehicle,
    stop_gracefully,
)

PASSPHRASE = "open-sesame"  # MAVProxy takes one word
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
GUIDED = 4
DROPPED = re.compile(r"Signing: (.*) dropped")


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    # mavutil picks its dialect (v10 or v20) from this process-wide variable per connection.
    monkeypatch.setenv("MAVLINK20", "1")


def signed_client(vehicle: Any, key: bytes = KEY) -> Gcs:
    """A pymavlink ground station on the vehicle's UDP link, signing with ``key`` from its
    first frame (an unsigned first frame would be dropped), up once a signed HEARTBEAT came."""
    client = Gcs(vehicle, vehicle.udp_url, standby=None)
    client.conn.setup_signing(key, sign_outgoing=True)
    client.wait("a HEARTBEAT signed with the key", "HEARTBEAT", lambda m: m.get_signed())
    return client


def unsigned_client(vehicle: Any) -> Gcs:
    """A pymavlink ground station on the UDP link that signs nothing (and beats nothing: every
    frame it sends is one a test chose)."""
    client = Gcs(vehicle, vehicle.udp_url, standby=None)
    client.beating = False
    return client


def drops_told(client: Gcs, start_texts: int) -> dict[str, int]:
    """What the vehicle's "Signing: ... dropped" texts counted since ``start_texts``."""
    told: dict[str, int] = {}
    for text in client.texts[start_texts:]:
        found = DROPPED.search(text)
        if found:
            for part in found.group(1).split(", "):
                count, reason = part.split(" ", 1)
                told[reason] = told.get(reason, 0) + int(count)
    return told


def wait_drops(client: Gcs, start_texts: int, reason: str, at_least: int) -> None:
    """Read until the vehicle has told at least ``at_least`` drops for ``reason``."""
    client.wait(
        f"{at_least} '{reason}' drops told",
        ("STATUSTEXT", "HEARTBEAT"),
        lambda m: drops_told(client, start_texts).get(reason, 0) >= at_least,
    )


def send_frame(client: Gcs, message: Any) -> bytes:
    """Pack ``message`` with the client's codec (signed if it signs), send it, return it."""
    frame = bytes(message.pack(client.conn.mav))
    client.conn.mav.seq = (client.conn.mav.seq + 1) % 256
    client.conn.write(frame)
    return frame


def test_mavproxy_sets_the_key_and_only_signed_clients_command_the_vehicle(
    processes: Processes, tmp_path: Path
) -> None:
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm")
    mavproxy = MavProxy(processes, vehicle.tcp_url, tmp_path / "mavproxy", "signing,param")
    mavproxy.wait_printed(r"Received \d+ parameters", "MAVProxy's parameter download")
    mavproxy.send(f"signing setup {PASSPHRASE}")
    mavproxy.wait_printed(r"Setup signing key", "MAVProxy taking the key")
    mavproxy.wait_printed(r"Signing on", "the vehicle's STATUSTEXT that signing is on")
    key_file = tmp_path / "vehicle.signing"
    assert key_file.stat().st_mode & 0o777 == 0o600
    assert KEY.hex() in key_file.read_text()

    signed = signed_client(vehicle)
    assert signed.set_param("WPNAV_SPEED", 3.0).get_signed()
    signed.set_mode(GUIDED)
    signed.arm()
    assert signed.armed()
    signed.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert not signed.armed()

    # An unsigned client: a PARAM_SET, an arm, a motor switched off. Nothing happens.
    start_texts = len(signed.texts)
    intruder = unsigned_client(vehicle)
    intruder.send_set("WPNAV_SPEED", 9.0)
    intruder.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        1, 21196, 0, 0, 0, 0, 0)  # fmt: skip
    intruder.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                        101, 1, 3, 0, 0, 0, 0)  # fmt: skip
    wait_drops(signed, start_texts, "unsigned", 3)
    with connect_client(vehicle) as state:  # the secure TCP link needs no key
        assert state.params.get("WPNAV_SPEED") == 3.0
        assert not state.telemetry.latest().armed
        faults = state.faults.active()
        assert faults is None or faults.off_by_command == (), faults

    # A captured signed PARAM_SET, replayed (from its own socket, and from another) is dropped.
    captured = send_frame(signed, mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 4.0, 9))
    signed.wait("the echo of 4", "PARAM_VALUE", lambda m: m.param_value == 4.0)
    signed.set_param("WPNAV_SPEED", 5.0)
    start_texts = len(signed.texts)
    signed.conn.write(captured)
    intruder.conn.write(captured)
    wait_drops(signed, start_texts, "replayed", 2)
    assert signed.value("WPNAV_SPEED") == 5.0
    signed.close()
    intruder.close()
    mavproxy.stop()

    # Signing survives a restart of the process: the key file, and timestamps moving on.
    stop_gracefully(vehicle)
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm")
    signed = signed_client(vehicle)
    assert signed.value("WPNAV_SPEED") == 5.0
    start_texts = len(signed.texts)
    intruder = unsigned_client(vehicle)
    intruder.send_set("WPNAV_SPEED", 9.0)
    wait_drops(signed, start_texts, "unsigned", 1)
    assert signed.value("WPNAV_SPEED") == 5.0

    # ... and a reboot in place, asked by gcs over UDP with the passphrase.
    expect(gcs("--connect", vehicle.udp_url, "--passphrase", PASSPHRASE, "action", "reboot"), 0)
    refused = gcs("--connect", vehicle.udp_url, "--timeout", "3", "params", "get", "WPNAV_SPEED")
    expect(refused, 3)
    got = gcs("--connect", vehicle.udp_url, "--passphrase", PASSPHRASE, "params", "get",
              "WPNAV_SPEED")  # fmt: skip
    expect(got, 0)
    assert float(got.stdout) == 5.0

    # The zero key turns it off: unsigned clients command the vehicle again.
    expect(gcs("--connect", vehicle.udp_url, "--passphrase", PASSPHRASE, "signing", "off"), 0)
    with Vehicle.connect(vehicle.udp_url, timeout_s=30) as plain:
        assert plain.params.set("WPNAV_SPEED", 6.0) == 6.0
    assert "key none" in (tmp_path / "vehicle.signing").read_text()
    intruder.close()
    signed.close()


def test_gcs_signing_setup_over_tcp_then_a_keyed_client_over_udp(
    processes: Processes, tmp_path: Path
) -> None:
    """``gcs signing setup --key-file`` on the secure link; the library's ``signing_key``
    client over UDP; a wrong key is told in the timeout's message; a SETUP_SIGNING from UDP
    unsigned (signing on) is dropped, the key unchanged."""
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm")
    key_path = tmp_path / "fleet.key"
    key = bytes(range(7, 39))
    key_path.write_text(key.hex() + "\n")
    expect(gcs("--connect", vehicle.tcp_url, "signing", "setup", "--key-file", str(key_path)), 0)
    with Vehicle.connect(vehicle.udp_url, timeout_s=30, signing_key=key) as keyed:
        assert keyed.signing.enabled
        assert keyed.params.set("WPNAV_SPEED", 2.5) == 2.5
        keyed.action.set_mode("GUIDED")
        keyed.action.arm()
        keyed.action.disarm()
        # A new key from the keyed UDP client (signed with the old one): taken.
        keyed.signing.setup(KEY)
        assert keyed.params.get("WPNAV_SPEED") == 2.5
    wrong = gcs("--connect", vehicle.tcp_url, "--timeout", "5", "--key-file", str(key_path),
                "params", "get", "WPNAV_SPEED")  # fmt: skip
    expect(wrong, 3)
    assert "not signed with our key" in wrong.stderr, wrong.stderr
    intruder = unsigned_client(vehicle)
    with Vehicle.connect(vehicle.tcp_url, timeout_s=30) as secure:
        send_frame(intruder, mavlink.MAVLink_setup_signing_message(1, 1, list(bytes(32)), 0))
        secure.link.wait_until(
            lambda: any("unsigned dropped" in t.text for t in secure.link.texts_since(0)),
            "the vehicle telling the unsigned SETUP_SIGNING dropped",
            timeout_s=30,
        )
    assert KEY.hex() in (tmp_path / "vehicle.signing").read_text()
    intruder.close()
