"""Missions over a lossy link: the vehicle's mission protocol and the ``gcs_tools`` client
through :class:`tests.lossy_proxy.LossyProxy`, which drops, duplicates and reorders datagrams
in both directions at seeded rates.

Covered: a 60-item upload and download by a pymavlink ground station that resends on its own
timer (as every ground station does) come out exact on several seeds, with the proxy's
counters showing that items and requests were dropped, duplicated and reordered on the way;
the client's ``mission.upload`` / ``mission.download`` round trip the same way, and ``gcs
mission upload`` / ``download`` through the proxy give the file back; a link that dies halfway
through an upload makes the client give up with a GcsTimeoutError naming the item, and the
vehicle keeps its old mission (checked over a clean TCP link).

The rules each have a test on a clean link in ``test_mission_protocol.py`` (a silent
uploader, a lost request, an out-of-sequence item, a second uploader); here they work together
under random loss. Each test has its own vehicle (lockstep at 5x real time). Synchronisation is
never a sleep; the resend timers are the ground station's own.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.client import Vehicle
from gcs_tools.errors import GcsTimeoutError
from gcs_tools.missions import (
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    FRAME_GLOBAL,
    Mission,
    Waypoint,
    read_mission,
    write_mission,
)
from gcs_tools.missions import offset as gcs_offset
from tests.lossy_proxy import DirectionCounters, LossyProxy, Rates
from tests.mavlink_client import Gcs, Item, assert_mission, home_item, result_name, waypoint
from tests.support import VehicleProcess, expect, gcs

pytestmark = [pytest.mark.protocol, pytest.mark.usefixtures("mavlink2_clients")]

LOSS = Rates(drop=0.08, duplicate=0.08, reorder=0.08)
"""Per datagram and direction: about one exchange in four meets one of the three."""
SEEDS = (1, 2, 3)
ITEMS = 60
RESEND_S = 0.2
"""The ground stations' resend timer here: shorter than the client's default (0.5 s), so that
the tests spend little wall time waiting out losses; still far above a loopback round trip."""
CONNECT_S = 60.0
BOUND_S = 60.0


@pytest.fixture
def direct(vehicle: VehicleProcess) -> Iterator[Gcs]:
    """A ground station on a clean TCP link, for the facts a test checks."""
    station = Gcs(vehicle, vehicle.tcp_url)
    yield station
    station.close()


def long_mission(home: tuple[float, float], count: int) -> list[Item]:
    """Home, a take-off and ``count - 2`` waypoints on a 30 m circle with distinct heights and
    hold times, so that any item out of place shows."""
    legs = [
        waypoint(
            home,
            30.0 * math.cos(2 * math.pi * i / (count - 2)),
            30.0 * math.sin(2 * math.pi * i / (count - 2)),
            alt_m=5.0 + 0.25 * i,
            hold_s=float(i % 4),
        )
        for i in range(count - 2)
    ]
    return [home_item(home), Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0), *legs]


def assert_lossy(counters: DirectionCounters, direction: str) -> None:
    """The proxy did drop, duplicate and reorder in ``direction`` (else the test tested
    nothing)."""
    assert counters.dropped and counters.duplicated and counters.reordered, (
        f"{direction}: {counters}: the loss the test is about did not happen"
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_upload_and_download_through_a_lossy_link_are_exact(
    vehicle: VehicleProcess, direct: Gcs, seed: int
) -> None:
    items = long_mission(direct.home(), ITEMS)
    with LossyProxy(vehicle.udp_port, seed, LOSS, LOSS) as proxy:
        lossy = Gcs(vehicle, proxy.url, component=191)
        try:
            ack = lossy.upload(items, resend_s=RESEND_S)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED, (
                f"seed {seed}: lossy upload ended in MISSION_ACK {result_name(ack.type)}"
            )
            assert_mission(direct.download(), items, f"seed {seed}: clean download after it")
            downloaded = lossy.download(resend_s=RESEND_S)
            assert_mission(downloaded, items, f"seed {seed}: lossy download")
        finally:
            lossy.close()
        assert_lossy(proxy.uplink, f"seed {seed} uplink")
        assert_lossy(proxy.downlink, f"seed {seed} downlink")


def client_mission(home: tuple[float, float], count: int) -> Mission:
    """The same shape as :func:`long_mission`, as a ``gcs_tools`` Mission."""
    legs = []
    for i in range(count - 2):
        angle = 2 * math.pi * i / (count - 2)
        lat, lon = gcs_offset(home[0], home[1], 30.0 * math.cos(angle), 30.0 * math.sin(angle))
        hold = (float(i % 4), 0.0, 0.0, 0.0)
        legs.append(Waypoint(CMD_WAYPOINT, params=hold, x=lat, y=lon, z=5.0 + 0.25 * i))
    home_point = Waypoint(CMD_WAYPOINT, FRAME_GLOBAL, x=home[0], y=home[1])
    return Mission(home_point, [Waypoint(CMD_TAKEOFF, z=5.0), *legs])


def assert_same(got: Mission, sent: Mission, label: str) -> None:
    assert len(got.items) == len(sent.items), (
        f"{label}: {len(got.items)} items back, sent {len(sent.items)}"
    )
    for seq, (a, b) in enumerate(zip(got.items, sent.items, strict=True), 1):
        same = (a.command, a.frame, a.params) == (b.command, b.frame, b.params)
        near = round(a.x * 1e7) == round(b.x * 1e7) and round(a.y * 1e7) == round(b.y * 1e7)
        assert same and near and abs(a.z - b.z) <= 1e-4, f"{label}: item {seq} is {a}, sent {b}"


def test_the_client_round_trips_a_mission_through_a_lossy_link(
    vehicle: VehicleProcess, direct: Gcs
) -> None:
    mission = client_mission(direct.home(), ITEMS)
    with LossyProxy(vehicle.udp_port, 7, LOSS, LOSS) as proxy:
        with Vehicle.connect(proxy.url, timeout_s=CONNECT_S) as client:
            client.mission.resend_s = RESEND_S
            client.mission.upload(mission, timeout_s=BOUND_S)
            uploaded_resends = client.mission.resends
            back = client.mission.download(timeout_s=BOUND_S)
        assert_same(back, mission, "client download through the lossy link")
        assert uploaded_resends + client.mission.resends > 0, (
            f"no resend in either transfer (proxy {proxy.uplink}, {proxy.downlink})"
        )
    assert_lossy(proxy.uplink, "uplink")


def test_gcs_mission_upload_and_download_through_a_lossy_link(
    vehicle: VehicleProcess, direct: Gcs, tmp_path: Path
) -> None:
    mission = client_mission(direct.home(), 40)
    sent = tmp_path / "sent.waypoints"
    write_mission(sent, mission)
    back = tmp_path / "back.waypoints"
    with LossyProxy(vehicle.udp_port, 11, LOSS, LOSS) as proxy:
        # The CLI keeps the client's own resend timer (0.5 s); its timeout bounds each transfer.
        expect(gcs("--connect", proxy.url, "--timeout", "60", "mission", "upload", str(sent)), 0)
        expect(gcs("--connect", proxy.url, "--timeout", "60", "mission", "download", str(back)), 0)
    assert_same(read_mission(back), read_mission(sent), "gcs mission download through the proxy")


def test_a_link_lost_halfway_through_an_upload_names_the_item_and_keeps_the_old_mission(
    vehicle: VehicleProcess, direct: Gcs
) -> None:
    home = direct.home()
    old = long_mission(home, 5)
    direct.accept(old)
    passed = 20
    with (
        LossyProxy(vehicle.udp_port, 3, Rates(), Rates()) as proxy,
        Vehicle.connect(proxy.url, timeout_s=CONNECT_S) as client,
    ):
        client.mission.resend_s = RESEND_S
        proxy.blackhole_after(mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT, passed)
        with pytest.raises(GcsTimeoutError) as raised:
            client.mission.upload(client_mission(home, ITEMS), timeout_s=BOUND_S)
    message = str(raised.value)
    assert f"item {passed - 1}" in message and "sent 6 times" in message, (
        f"giving up after item {passed - 1} went through: {message!r} should name that item "
        "and its 1 + 5 sends"
    )
    assert_mission(direct.download(), old, "download after an upload abandoned halfway")
