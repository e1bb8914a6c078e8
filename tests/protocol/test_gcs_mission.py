"""Missions through ``gcs_tools``: the client's upload, download, clear and start against a real
vehicle (firmware-sim and its plant, lockstep at 5x real time, ``tests.support.start_vehicle``),
the ``gcs mission`` CLI as a subprocess, and the helix file ``gcs mission helix`` writes.

Covered: a 4-item mission (home, take-off to 5 m, a waypoint 10 m north, land) uploaded and
downloaded item for item; the mission persisting across a restart with the same parameters
file (the vehicle keeps it beside that file); ``clear`` leaving no item at all (the vehicle
answers MISSION_COUNT 0, not 1 with home); an unsupported command refused with
MAV_MISSION_UNSUPPORTED while the old mission stays; the mission flown in AUTO to touchdown
10 m north; the helix file's chords within 1 cm of eqs (31)-(33); the CLI round trip; and a
QGC WPL 110 file of frames 0, 3 and 10 coming back from ``gcs mission upload`` and ``gcs
mission download`` byte for byte, the same file in ``_INT`` frames (5, 6, 11) coming back in
the plain ones.

Synchronisation is never a sleep: every wait is a bounded wait on a condition.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gcs_tools.client import MissionProgress, MissionRefusedError, Vehicle
from gcs_tools.client.params import float32
from gcs_tools.errors import CommandRefusedError
from gcs_tools.missions import (
    CMD_LAND,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    EARTH_RADIUS_M,
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    Mission,
    Waypoint,
    offset,
    read_mission,
    write_mission,
    write_wpl,
)
from tests.support import (
    Processes,
    VehicleProcess,
    connect_client,
    expect,
    gcs,
    start_vehicle,
    stop_gracefully,
    vehicle_log,
)

pytestmark = pytest.mark.protocol

BOUND_S = 20.0
"""Bound of every other wait."""
FLIGHT_BOUND_S = 60.0
"""Bound of the whole AUTO flight (about 25 vehicle seconds, 5 s of wall clock at 5x)."""
LAT_LON_TOLERANCE_DEG = 1e-7
ALT_TOLERANCE_M = 1e-3
DO_DIGICAM_CONTROL = 203
"""A command this vehicle does not fly: its upload must be refused."""
NORTH_M = 10.0


def home_of(client: Vehicle) -> tuple[float, float, float]:
    """The vehicle's home as it uses it (HOME_* are float32 parameters)."""
    return (
        client.params.get("HOME_LAT"),
        client.params.get("HOME_LON"),
        client.params.get("HOME_ALT"),
    )


def four_items(home: tuple[float, float, float]) -> Mission:
    """Home, take-off to 5 m, a waypoint 10 m north at 5 m, land there."""
    lat, lon = offset(home[0], home[1], north_m=NORTH_M, east_m=0.0)
    return Mission(
        Waypoint(CMD_WAYPOINT, FRAME_GLOBAL, x=home[0], y=home[1], z=home[2]),
        [
            Waypoint(CMD_TAKEOFF, z=5.0),
            Waypoint(CMD_WAYPOINT, x=lat, y=lon, z=5.0),
            Waypoint(CMD_LAND, x=lat, y=lon, z=0.0),
        ],
    )


def assert_same_items(got: list[Waypoint], expected: list[Waypoint], label: str) -> None:
    """Command, frame, params and autocontinue equal; lat/lon to 1e-7 deg, alt to 1e-3 m."""
    assert len(got) == len(expected), f"{label}: {len(got)} items, expected {len(expected)}"
    for seq, (a, b) in enumerate(zip(got, expected, strict=True), start=1):
        where = f"{label}: item {seq}"
        assert (a.command, a.frame, a.autocontinue) == (b.command, b.frame, b.autocontinue), (
            f"{where}: command/frame/autocontinue {a.command}/{a.frame}/{a.autocontinue}, "
            f"expected {b.command}/{b.frame}/{b.autocontinue}"
        )
        assert a.params == pytest.approx(b.params, abs=1e-6), (
            f"{where}: params {a.params}, expected {b.params}"
        )
        for axis, measured, wanted in (("latitude", a.x, b.x), ("longitude", a.y, b.y)):
            assert abs(measured - wanted) <= LAT_LON_TOLERANCE_DEG, (
                f"{where}: {axis} {measured:.9f} deg, expected {wanted:.9f} "
                f"(off {abs(measured - wanted):.2e}, limit {LAT_LON_TOLERANCE_DEG:g} deg)"
            )
        assert abs(a.z - b.z) <= ALT_TOLERANCE_M, (
            f"{where}: altitude {a.z} m, expected {b.z} (limit {ALT_TOLERANCE_M:g} m)"
        )


# --- upload, download, persistence ------------------------------------------------------------


def test_upload_then_download_gives_the_items_back_and_they_survive_a_restart(
    processes: Processes, tmp_path: Path
) -> None:
    params_file = tmp_path / "params.parm"
    first = start_vehicle(processes, params_file)
    with connect_client(first) as link:
        mission = four_items(home_of(link))
        link.mission.upload(mission)
        downloaded = link.mission.download()
        assert link.mission.count == 4, f"MISSION_COUNT {link.mission.count}, uploaded 4 items"
        assert_same_items(downloaded.items, mission.items, "download")
        progress = link.mission.progress()
        assert (progress.current, progress.total) == (1, 4), (
            f"MISSION_CURRENT after the upload: seq {progress.current} of {progress.total}, "
            "expected 1 of 4"
        )
    stop_gracefully(first)
    kept = sorted(p.name for p in tmp_path.glob("mission-*.json"))
    assert kept, (
        f"no mission-*.json beside {params_file.name}: {sorted(p.name for p in tmp_path.iterdir())}"
    )
    second = start_vehicle(processes, params_file)
    with connect_client(second) as link:
        after = link.mission.download()
        assert link.mission.count == 4, (
            f"MISSION_COUNT after a restart {link.mission.count}, expected 4 (kept in {kept}); "
            f"log:\n{vehicle_log(second)}"
        )
        assert_same_items(after.items, mission.items, "download after a restart")


def test_downloaded_item_0_is_the_vehicles_home(client: Vehicle) -> None:
    home = home_of(client)
    client.mission.upload(four_items(home))
    got = client.mission.download().home
    for axis, measured, wanted, limit in (
        ("latitude", got.x, home[0], LAT_LON_TOLERANCE_DEG),
        ("longitude", got.y, home[1], LAT_LON_TOLERANCE_DEG),
        ("altitude", got.z, home[2], ALT_TOLERANCE_M),
    ):
        assert abs(measured - wanted) <= limit, (
            f"item 0 {axis} {measured}, vehicle home {wanted} (limit {limit:g})"
        )


def test_set_current_then_clear_leaves_no_items_not_even_home(client: Vehicle) -> None:
    client.mission.upload(four_items(home_of(client)))
    client.mission.set_current(2)
    assert client.mission.progress().current == 2, client.mission.progress().summary()
    with pytest.raises(CommandRefusedError, match="item 7 does not exist"):
        client.mission.set_current(7)
    client.mission.clear()
    cleared = client.mission.download()
    # What the vehicle does: MISSION_COUNT 0 (it drops home with the rest), so there is no
    # item 0 to download; the client's Mission then has no items.
    assert client.mission.count == 0, (
        f"MISSION_COUNT after MISSION_CLEAR_ALL {client.mission.count}, expected 0"
    )
    assert cleared.items == [], f"items after a clear: {cleared.items}"


def test_an_unsupported_command_is_refused_and_the_old_mission_is_kept(client: Vehicle) -> None:
    good = four_items(home_of(client))
    client.mission.upload(good)
    bad = Mission(good.home, [good.items[0], Waypoint(DO_DIGICAM_CONTROL), *good.items[1:]])
    with pytest.raises(MissionRefusedError) as caught:
        client.mission.upload(bad)
    error = caught.value
    assert error.result == "MAV_MISSION_UNSUPPORTED", f"refusal {error.result}: {error}"
    assert error.seq == 2 and "DO_DIGICAM_CONTROL" in str(error), f"refusal names {error}"
    kept = client.mission.download()
    assert client.mission.count == 4, f"MISSION_COUNT after a refused upload {client.mission.count}"
    assert_same_items(kept.items, good.items, "download after a refused upload")


# --- flying it ----------------------------------------------------------------------------------


def test_auto_flies_the_mission_and_disarms_after_landing_10_m_north(client: Vehicle) -> None:
    client.mission.upload(four_items(home_of(client)))
    client.action.set_mode("GUIDED")
    client.action.arm()
    client.mission.start()
    progress = MissionProgress()
    for seq in (1, 2, 3):
        progress = client.mission.wait_reached(seq, FLIGHT_BOUND_S)
    assert progress.order == (1, 2, 3), f"MISSION_ITEM_REACHED order {progress.order}"
    landed = client.telemetry.wait_disarmed(FLIGHT_BOUND_S)
    assert abs(landed.north_m - NORTH_M) <= 1.0, (
        f"landed at LOCAL_POSITION_NED x {landed.north_m:.3f} m, expected {NORTH_M:g} ± 1 m"
    )
    assert abs(landed.east_m) <= 1.0, f"landed at y {landed.east_m:.3f} m, expected 0 ± 1 m"
    assert abs(landed.relative_alt_m) <= 0.1, f"disarmed at {landed.relative_alt_m:.3f} m"


# --- the helix file -----------------------------------------------------------------------------

HELIX_CENTRE = (5.0, -3.0)
HELIX_RADIUS = 8.0
HELIX_RATE = 0.2
HELIX_CLIMB = 0.05
HELIX_DURATION = 40.0
HELIX_START_HEIGHT = 2.0
CHORD_LIMIT_M = 0.01
DEFAULT_HOME = (47.397742, 8.545594, 488.0)


def test_helix_file_chords_stay_within_1_cm_of_the_analytic_helix(tmp_path: Path) -> None:
    path = tmp_path / "helix.waypoints"
    (cx, cy), radius, rate = HELIX_CENTRE, HELIX_RADIUS, HELIX_RATE
    climb, duration, z0 = HELIX_CLIMB, HELIX_DURATION, HELIX_START_HEIGHT
    result = gcs(
        "mission", "helix", str(path), "--centre", str(cx), str(cy), "--radius", str(radius),
        "--rate", str(rate), "--climb", str(climb), "--duration", str(duration),
        "--start-height", str(z0), "--max-chord-error", "0.004",
    )  # fmt: skip
    expect(result, 0)
    mission = read_mission(path)
    home = mission.home
    # The vehicle's HOME_* are float32: the helix is written around the home it really has.
    vehicle_home = tuple(float32(value) for value in DEFAULT_HOME)
    assert (home.x, home.y, home.z) == pytest.approx(vehicle_home, abs=1e-8), f"home {home}"
    waypoints = [item for item in mission.items if item.command == CMD_WAYPOINT]
    assert len(waypoints) > 10, f"only {len(waypoints)} waypoints"

    def world(item: Waypoint) -> tuple[float, float, float]:
        # The inverse of gcs_tools.missions.offset (flat earth, longitude scaled at the mean
        # latitude), then the helix frame: x North, y West, around the start (cx + R, cy).
        north = math.radians(item.x - home.x) * EARTH_RADIUS_M
        mean = math.radians(0.5 * (home.x + item.x))
        east = math.radians(item.y - home.y) * EARTH_RADIUS_M * math.cos(mean)
        return north + cx + radius, -east + cy, item.z

    points = [world(item) for item in waypoints]
    angles = [0.0]
    for x, y, _ in points[1:]:
        raw = math.atan2(y - cy, x - cx)
        angles.append(raw + 2 * math.pi * round((angles[-1] - raw) / (2 * math.pi)))

    def helix(angle: float) -> tuple[float, float, float]:  # eqs (31)-(33), t = angle / ω
        return (
            cx + radius * math.cos(angle),
            cy + radius * math.sin(angle),
            z0 + climb * angle / rate,
        )

    # The file carries 8 decimals of a degree (1.1 mm of latitude, 0.75 mm of longitude here)
    # for each waypoint and for home (the vehicle's float32 home, not a round number): up to
    # about 1.4 mm of quantisation between a waypoint and the analytic point.
    for k, point in enumerate(points):
        off = math.dist(point, helix(angles[k]))
        assert off <= 1.5e-3, f"waypoint {k} is {off * 1e3:.2f} mm off the helix (limit 1.5 mm)"
    # 2e-4 rad is 1.6 mm at this radius: the same 8-decimal quantisation as above.
    assert angles[-1] == pytest.approx(rate * duration, abs=2e-4), (
        f"helix ends at angle {angles[-1]:.5f} rad, expected ω·T = {rate * duration:g}"
    )
    worst, where = 0.0, -1
    for k in range(len(points) - 1):
        midpoint = tuple((a + b) / 2 for a, b in zip(points[k], points[k + 1], strict=True))
        departure = math.dist(midpoint, helix((angles[k] + angles[k + 1]) / 2))
        if departure > worst:
            worst, where = departure, k
    assert worst < CHORD_LIMIT_M, (
        f"chord {where}-{where + 1} departs {worst * 1e3:.2f} mm from the helix "
        f"(limit {CHORD_LIMIT_M * 1e3:g} mm)"
    )


# --- the CLI --------------------------------------------------------------------------------------


def test_cli_mission_upload_show_download_round_trip(
    vehicle: VehicleProcess, client: Vehicle, tmp_path: Path
) -> None:
    url = ["--connect", vehicle.tcp_url]
    mission = four_items(home_of(client))
    plan = tmp_path / "four.plan"
    write_mission(plan, mission)

    expect(gcs(*url, "mission", "upload", str(plan)), 0)
    shown = gcs(*url, "mission", "show")
    expect(shown, 0)
    rows = [line.split() for line in shown.stdout.splitlines()]
    assert [row[:3] for row in rows] == [
        ["0", "NAV_WAYPOINT", "GLOBAL"],
        ["1", "NAV_TAKEOFF", "GLOBAL_RELATIVE_ALT"],
        ["2", "NAV_WAYPOINT", "GLOBAL_RELATIVE_ALT"],
        ["3", "NAV_LAND", "GLOBAL_RELATIVE_ALT"],
    ], f"mission show printed:\n{shown.stdout}"
    assert all(len(row) == 10 for row in rows), (
        f"seq, command, frame, 4 params, lat, lon, alt:\n{shown.stdout}"
    )
    north = mission.items[1]
    assert float(rows[2][7]) == pytest.approx(north.x, abs=1e-7), f"latitude of item 2: {rows[2]}"
    assert float(rows[2][9]) == pytest.approx(5.0, abs=1e-3), f"altitude of item 2: {rows[2]}"

    as_json = gcs(*url, "mission", "show", "--json")
    expect(as_json, 0)
    items = json.loads(as_json.stdout)
    assert [(i["seq"], i["command"], i["command_id"], i["frame"]) for i in items] == [
        (0, "NAV_WAYPOINT", CMD_WAYPOINT, "GLOBAL"),
        (1, "NAV_TAKEOFF", CMD_TAKEOFF, "GLOBAL_RELATIVE_ALT"),
        (2, "NAV_WAYPOINT", CMD_WAYPOINT, "GLOBAL_RELATIVE_ALT"),
        (3, "NAV_LAND", CMD_LAND, "GLOBAL_RELATIVE_ALT"),
    ], f"mission show --json: {items}"
    assert items[2]["x"] == pytest.approx(north.x, abs=1e-7), items[2]
    assert items[2]["y"] == pytest.approx(north.y, abs=1e-7), items[2]
    assert items[2]["z"] == pytest.approx(5.0, abs=1e-3) and items[2]["autocontinue"], items[2]
    assert items[1]["params"] == list(mission.items[0].params), items[1]

    wpl = tmp_path / "back.waypoints"
    expect(gcs(*url, "mission", "download", str(wpl)), 0)
    assert wpl.read_text().startswith("QGC WPL 110"), wpl.read_text()[:80]
    assert_same_items(read_mission(wpl).items, mission.items, "gcs mission download")

    broken = tmp_path / "broken.waypoints"
    broken.write_text("QGC WPL 110\n0\t1\t0\t16\n")
    refused = gcs(*url, "mission", "upload", str(broken))
    expect(refused, 1)
    assert "broken.waypoints:2" in refused.stderr, f"names the file and line: {refused.stderr}"
    assert client.mission.download().items, "a malformed file must not touch the vehicle"

    unarmed = gcs(*url, "mission", "start")
    expect(unarmed, 1)
    assert "MAV_CMD_MISSION_START" in unarmed.stderr and "arm first" in unarmed.stderr, (
        f"refusal of a start on the ground, disarmed: {unarmed.stderr}"
    )

    expect(gcs(*url, "mission", "clear"), 0)
    assert client.mission.download().items == [], "items left after gcs mission clear"
    emptied = gcs(*url, "mission", "show")
    expect(emptied, 0)
    assert emptied.stdout == "", f"gcs mission show of no mission printed {emptied.stdout!r}"
    none = gcs(*url, "mission", "show", "--json")
    expect(none, 0)
    assert json.loads(none.stdout) == [], f"no mission as JSON: {none.stdout!r}"


FRAME_GLOBAL_TERRAIN_ALT = 10
INT_FRAMES = {0: 5, 3: 6, 10: 11}
"""Each plain frame and its deprecated ``_INT`` variant."""


def frames_mission(home: Waypoint) -> Mission:
    """``home``, a take-off, waypoints in frames 3, 10 and 0, a landing: positions at 1e-7
    degrees and altitudes exact in float32, so that a file of it survives degE7 and float32."""
    lat, lon = (round(value, 7) for value in offset(home.x, home.y, north_m=12.0, east_m=-7.0))
    return Mission(
        home,
        [
            Waypoint(CMD_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, z=5.0),
            Waypoint(CMD_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, (1.0, 0.0, 0.0, 0.0), lat, lon, 6.5),
            Waypoint(CMD_WAYPOINT, FRAME_GLOBAL_TERRAIN_ALT, x=lat, y=round(lon + 1e-4, 7), z=7.25),
            Waypoint(CMD_WAYPOINT, FRAME_GLOBAL, x=round(lat + 1e-4, 7), y=lon, z=home.z + 8.0),
            Waypoint(CMD_LAND, FRAME_GLOBAL_RELATIVE_ALT, x=lat, y=lon),
        ],
    )


def test_a_qgc_wpl_file_round_trips_with_its_frames(
    vehicle: VehicleProcess, client: Vehicle, tmp_path: Path
) -> None:
    url = ["--connect", vehicle.tcp_url]
    # Item 0 of a download is the vehicle's home: take it as the file's home, so that the
    # whole file can come back unchanged.
    client.mission.upload(four_items(home_of(client)))
    mission = frames_mission(client.mission.download().home)
    sent = tmp_path / "frames.waypoints"
    write_wpl(sent, mission)
    back = tmp_path / "back.waypoints"
    expect(gcs(*url, "mission", "upload", str(sent)), 0)
    expect(gcs(*url, "mission", "download", str(back)), 0)
    assert back.read_text() == sent.read_text(), (
        f"gcs mission download of the file uploaded:\n{back.read_text()}\nsent:\n{sent.read_text()}"
    )

    int_framed = Mission(
        mission.home,
        [
            Waypoint(w.command, INT_FRAMES[w.frame], w.params, w.x, w.y, w.z, w.autocontinue)
            for w in mission.items
        ],
    )
    sent_int = tmp_path / "int-frames.waypoints"
    write_wpl(sent_int, int_framed)
    expect(gcs(*url, "mission", "upload", str(sent_int)), 0)
    expect(gcs(*url, "mission", "download", str(back)), 0)
    assert back.read_text() == sent.read_text(), (
        f"frames 6, 11, 5 uploaded came back as\n{back.read_text()}\nexpected 3, 10, 0:\n"
        f"{sent.read_text()}"
    )
