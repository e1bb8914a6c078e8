"""Commands, modes and flights of the running vehicle, driven by a real pymavlink ground
station: COMMAND_ACK results addressed to the requester, arming rules, take-off, GUIDED
position targets (local NED, DO_REPOSITION, global int), LOITER, LAND, RTL, SET_MODE, and the
ground-station-loss failsafe.

Each test flies its own vehicle (firmware + plant in lockstep at 5x real time). Positions and
altitudes are the vehicle's own reports (LOCAL_POSITION_NED, GLOBAL_POSITION_INT); durations
are *vehicle* seconds from ``time_boot_ms``, except the failsafe, which by design runs on the
wall clock (a ground station beats on its own clock). The ground station beats a HEARTBEAT
every 0.2 wall seconds throughout, so that no failsafe interferes unless a test stops it.

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside
a wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from itertools import pairwise
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mavlink_client import ARMED, EARTH_RADIUS_M, VEHICLE_COMPONENT, VEHICLE_SYSTEM, Gcs
from tests.support import Processes, VehicleProcess, start_vehicle

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9
FORCE_ARM, FORCE_DISARM = 2989, 21196
POSITION_ONLY = 0b0000_1101_1111_1000
"""SET_POSITION_TARGET type_mask: use x, y, z; ignore velocity, acceleration, yaw, yaw rate."""

ALTITUDE_BAND_M = 0.3
ARRIVAL_M = 0.5
SETTLE_S = 2.0
"""Vehicle seconds a position must stay within its band to count as reached."""


# --- a ground station -----------------------------------------------------------------------


@pytest.fixture
def gcs(vehicle: VehicleProcess) -> Any:
    station = Gcs(vehicle, vehicle.tcp_url)
    yield station
    station.close()


# --- flight helpers -------------------------------------------------------------------------


def ned(message: Any) -> tuple[float, float, float]:
    return (message.x, message.y, message.z)


def height_m(message: Any) -> float:
    """GLOBAL_POSITION_INT.relative_alt in m."""
    return float(message.relative_alt) / 1000.0


def take_off(gcs: Gcs, altitude_m: float = 5.0) -> None:
    """GUIDED, arm, take off to ``altitude_m`` and settle there (asserted)."""
    gcs.set_mode(GUIDED)
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0,
               altitude_m)  # fmt: skip
    reached = gcs.wait(
        f"relative_alt within {ALTITUDE_BAND_M} m of {altitude_m} m",
        "GLOBAL_POSITION_INT",
        lambda m: abs(height_m(m) - altitude_m) <= ALTITUDE_BAND_M,
    )
    assert reached.time_boot_ms > 0
    held = [height_m(m) for m in gcs.collect(SETTLE_S, "GLOBAL_POSITION_INT")]
    worst = max(abs(h - altitude_m) for h in held)
    assert worst <= ALTITUDE_BAND_M, (
        f"after reaching {altitude_m} m the height left the ±{ALTITUDE_BAND_M} m band by "
        f"{worst:.3f} m within {SETTLE_S} vehicle s ({min(held):.2f}..{max(held):.2f} m)"
    )


def arrive(gcs: Gcs, target: tuple[float, float, float], what: str) -> list[Any]:
    """Wait until LOCAL_POSITION_NED is within :data:`ARRIVAL_M` of ``target`` and stays there
    for :data:`SETTLE_S` vehicle seconds (asserted); the positions of that stay."""
    gcs.wait(
        f"{what}: within {ARRIVAL_M} m of NED {target}",
        "LOCAL_POSITION_NED",
        lambda m: math.dist(ned(m), target) <= ARRIVAL_M,
    )
    stay = gcs.collect(SETTLE_S, "LOCAL_POSITION_NED")
    worst = max(math.dist(ned(m), target) for m in stay)
    assert worst <= ARRIVAL_M, (
        f"{what}: reached NED {target} but then {worst:.3f} m from it within {SETTLE_S} "
        f"vehicle s, limit {ARRIVAL_M} m"
    )
    return stay


def north_of_home(gcs: Gcs, metres: float) -> tuple[int, int]:
    """(lat_int, lon_int) ``metres`` north of HOME_POSITION."""
    home = gcs.wait("HOME_POSITION", "HOME_POSITION", since=0)
    return home.latitude + round(math.degrees(metres / EARTH_RADIUS_M) * 1e7), home.longitude


def go_local(gcs: Gcs, target: tuple[float, float, float]) -> None:
    gcs.conn.mav.set_position_target_local_ned_send(
        0, VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
        *target, 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


# --- command results ------------------------------------------------------------------------


def test_arm_is_refused_in_land_mode_and_force_arm_passes(gcs: Gcs) -> None:
    gcs.set_mode(LAND)
    texts = len(gcs.texts)
    gcs.expect(mavlink.MAV_RESULT_DENIED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    reason = gcs.text_containing("LAND", texts)
    assert "arm" in reason.lower(), f"STATUSTEXT {reason!r} does not say why arming failed"
    assert not gcs.armed(), "heartbeat armed after a refused arm"

    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM)
    assert gcs.wait("an armed heartbeat", "HEARTBEAT", lambda m: bool(m.base_mode & ARMED))
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)


def test_unknown_command_is_unsupported_and_acked_to_the_requester(
    vehicle: VehicleProcess,
) -> None:
    other = Gcs(vehicle, vehicle.udp_url, component=77)  # the ACK must not assume 190
    try:
        texts = len(other.texts)
        other.expect(mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_CMD_DO_SET_SERVO, 5, 1500)
        other.text_containing(str(mavlink.MAV_CMD_DO_SET_SERVO), texts)
        other.conn.mav.command_int_send(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        ack = other.ack(31999)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED, (
            f"COMMAND_INT 31999: result {ack.result}, expected UNSUPPORTED"
        )
    finally:
        other.close()


def test_takeoff_while_disarmed_is_denied(gcs: Gcs) -> None:
    gcs.set_mode(GUIDED)
    texts = len(gcs.texts)
    gcs.expect(mavlink.MAV_RESULT_DENIED, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    gcs.text_containing("arm", texts)
    heights = [height_m(m) for m in gcs.collect(2.0, "GLOBAL_POSITION_INT")]
    assert max(heights) < 0.05, f"climbed to {max(heights):.3f} m after a denied take-off"
    assert not gcs.armed()


# --- flights --------------------------------------------------------------------------------


def test_guided_takeoff_reaches_five_metres(gcs: Gcs) -> None:
    start = gcs.mark()
    take_off(gcs, 5.0)
    heights = [height_m(m) for m in gcs.history[start:] if m.get_type() == "GLOBAL_POSITION_INT"]
    assert max(heights) <= 5.0 + ALTITUDE_BAND_M, (
        f"take-off to 5 m overshot to {max(heights):.3f} m, limit {5 + ALTITUDE_BAND_M} m"
    )
    state = gcs.wait("EXTENDED_SYS_STATE", "EXTENDED_SYS_STATE")
    assert state.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, (
        f"landed_state {state.landed_state} hovering at 5 m, expected IN_AIR (2)"
    )


def test_local_ned_target_is_reached(gcs: Gcs) -> None:
    take_off(gcs, 5.0)
    target = (3.0, -2.0, -5.0)
    go_local(gcs, target)
    arrive(gcs, target, "SET_POSITION_TARGET_LOCAL_NED")


@pytest.mark.parametrize("how", ["DO_REPOSITION", "SET_POSITION_TARGET_GLOBAL_INT"])
def test_global_target_five_metres_north_is_reached(gcs: Gcs, how: str) -> None:
    take_off(gcs, 5.0)
    lat, lon = north_of_home(gcs, 5.0)
    if how == "DO_REPOSITION":
        gcs.conn.mav.command_int_send(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan, lat, lon, 5.0,
        )  # fmt: skip
        ack = gcs.ack(mavlink.MAV_CMD_DO_REPOSITION)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"DO_REPOSITION result {ack.result}"
    else:
        gcs.conn.mav.set_position_target_global_int_send(
            0, VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            POSITION_ONLY, lat, lon, 5.0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
    arrive(gcs, (5.0, 0.0, -5.0), how)
    position = gcs.wait("GLOBAL_POSITION_INT", "GLOBAL_POSITION_INT")
    error_m = math.radians(abs(position.lat - lat) / 1e7) * EARTH_RADIUS_M
    assert error_m <= ARRIVAL_M, f"{how}: latitude {error_m:.3f} m from the target"


def test_loiter_holds_position(gcs: Gcs) -> None:
    take_off(gcs, 5.0)
    gcs.set_mode(LOITER)
    held = gcs.collect(5.0, "LOCAL_POSITION_NED")
    origin = ned(held[0])
    drift = max(math.dist(ned(m), origin) for m in held)
    assert drift <= 0.3, (
        f"LOITER drifted {drift:.3f} m from NED {tuple(round(v, 3) for v in origin)} over "
        f"5 vehicle s ({len(held)} samples), limit 0.3 m"
    )
    assert gcs.heartbeat.custom_mode == LOITER


def descend_and_disarm(gcs: Gcs, what: str) -> list[Any]:
    """Read until the vehicle disarms; every GLOBAL_POSITION_INT meanwhile."""
    start = gcs.mark()
    gcs.wait(f"{what}: a disarmed heartbeat", "HEARTBEAT", lambda m: not m.base_mode & ARMED)
    return [m for m in gcs.history[start:] if m.get_type() == "GLOBAL_POSITION_INT"]


def test_land_descends_detects_touchdown_and_disarms(gcs: Gcs) -> None:
    take_off(gcs, 5.0)
    texts = len(gcs.texts)
    gcs.set_mode(LAND)
    track = descend_and_disarm(gcs, "LAND")
    heights = [height_m(m) for m in track]
    assert heights[-1] < 0.1, f"disarmed at {heights[-1]:.3f} m, not on the ground (< 0.1 m)"
    # Descent rate in the middle of the way down: LAND_SPEED, 0.5 m/s by default.
    middle = [m for m in track if 1.0 <= height_m(m) <= 4.0]
    assert len(middle) >= 2, f"only {len(middle)} samples between 4 m and 1 m"
    rate = (height_m(middle[0]) - height_m(middle[-1])) / (
        (middle[-1].time_boot_ms - middle[0].time_boot_ms) / 1000
    )
    assert abs(rate - 0.5) <= 0.1, f"descent at {rate:.3f} m/s from 4 m to 1 m, LAND_SPEED 0.5"
    climbs = [b - a for a, b in pairwise(heights) if b - a > 0.05]
    assert not climbs, f"LAND climbed by {max(climbs):.3f} m between samples"
    gcs.text_containing("Landed", texts)
    state = gcs.wait("EXTENDED_SYS_STATE", "EXTENDED_SYS_STATE")
    assert state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, (
        f"landed_state {state.landed_state} after touchdown, expected ON_GROUND (1)"
    )


@pytest.fixture(scope="module")
def rtl_track(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[Any]]:
    """One RTL flight shared by the RTL tests, which only read it: RTL_ALT 8 m, take off to
    5 m, fly 5 m north, MAV_CMD_NAV_RETURN_TO_LAUNCH; every LOCAL_POSITION_NED from the RTL
    command until the vehicle disarmed."""
    tracker = Processes()
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MAVLINK20", "1")
        try:
            vehicle = start_vehicle(tracker, tmp_path_factory.mktemp("rtl") / "vehicle.parm")
            gcs = Gcs(vehicle, vehicle.tcp_url)
            gcs.set_param("RTL_ALT", RTL_ALT_M)
            take_off(gcs, 5.0)
            go_local(gcs, (5.0, 0.0, -5.0))
            arrive(gcs, (5.0, 0.0, -5.0), "5 m north")
            start = gcs.mark()
            gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            gcs.wait("a heartbeat in RTL", "HEARTBEAT", lambda m: m.custom_mode == RTL)
            gcs.wait("a disarmed heartbeat after RTL", "HEARTBEAT",
                     lambda m: not m.base_mode & ARMED)  # fmt: skip
            yield [m for m in gcs.history[start:] if m.get_type() == "LOCAL_POSITION_NED"]
            gcs.close()
        finally:
            tracker.stop_all()


RTL_ALT_M = 8.0


def first_index(values: list[float], condition: Callable[[float], bool]) -> int | None:
    return next((i for i, v in enumerate(values) if condition(v)), None)


def test_rtl_climbs_to_rtl_alt_before_flying_home(rtl_track: list[Any]) -> None:
    away = [math.hypot(m.x, m.y) for m in rtl_track]
    up = [-m.z for m in rtl_track]
    top = first_index(up, lambda h: h >= RTL_ALT_M - ALTITUDE_BAND_M)
    assert top is not None, f"RTL never climbed to RTL_ALT {RTL_ALT_M} m: highest {max(up):.3f} m"
    assert away[top] >= 5.0 - ARRIVAL_M, (
        f"RTL reached {up[top]:.2f} m only {away[top]:.2f} m from home: it must climb to "
        "RTL_ALT before flying back"
    )
    assert max(up) <= RTL_ALT_M + ALTITUDE_BAND_M, f"RTL overshot RTL_ALT to {max(up):.3f} m"


def test_rtl_returns_home_lands_and_disarms(rtl_track: list[Any]) -> None:
    away = [math.hypot(m.x, m.y) for m in rtl_track]
    up = [-m.z for m in rtl_track]
    home = first_index(away, lambda d: d <= ARRIVAL_M)
    assert home is not None, f"RTL never came within {ARRIVAL_M} m of home: {min(away):.3f} m"
    drift = max(away[home:])
    assert drift <= ARRIVAL_M, f"landing drifted {drift:.3f} m from home, limit {ARRIVAL_M} m"
    assert up[-1] < 0.1, f"disarmed at {up[-1]:.3f} m, not on the ground"


def test_rtl_starts_its_descent_only_over_home(rtl_track: list[Any]) -> None:
    away = [math.hypot(m.x, m.y) for m in rtl_track]
    up = [-m.z for m in rtl_track]
    top = first_index(up, lambda h: h >= RTL_ALT_M - ALTITUDE_BAND_M)
    assert top is not None
    descent = top + (first_index(up[top:], lambda h: h < RTL_ALT_M - ALTITUDE_BAND_M) or 0)
    assert away[descent] <= ARRIVAL_M, (
        f"RTL descended below {RTL_ALT_M - ALTITUDE_BAND_M} m while {away[descent]:.2f} m from "
        f"home, limit {ARRIVAL_M} m (WPNAV_RADIUS)"
    )


def test_disarm_in_flight_is_refused_without_force(gcs: Gcs) -> None:
    gcs.set_mode(GUIDED)
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    gcs.wait("relative_alt above 2 m", "GLOBAL_POSITION_INT", lambda m: height_m(m) > 2.0)
    texts = len(gcs.texts)
    gcs.expect(mavlink.MAV_RESULT_DENIED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.text_containing("isarm", texts)
    assert gcs.armed(), "heartbeat disarmed after a refused disarm in flight"
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM)
    gcs.wait("a disarmed heartbeat after the forced disarm", "HEARTBEAT",
             lambda m: not m.base_mode & ARMED)  # fmt: skip


def test_set_mode_message_works_like_do_set_mode(gcs: Gcs) -> None:
    def set_mode_message(mode: int, target: int = VEHICLE_SYSTEM) -> None:
        gcs.conn.mav.set_mode_send(target, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    set_mode_message(GUIDED)
    gcs.wait("a GUIDED heartbeat after SET_MODE", "HEARTBEAT", lambda m: m.custom_mode == GUIDED)
    gcs.set_mode(LAND)  # DO_SET_MODE
    set_mode_message(LOITER)
    gcs.wait("a LOITER heartbeat after SET_MODE", "HEARTBEAT", lambda m: m.custom_mode == LOITER)

    set_mode_message(GUIDED, target=42)  # another vehicle's
    texts = len(gcs.texts)
    set_mode_message(99)
    gcs.text_containing("99", texts)
    start = gcs.mark()
    gcs.wait("a heartbeat after the ignored SET_MODEs", "HEARTBEAT", since=start)
    assert gcs.heartbeat.custom_mode == LOITER, (
        f"mode {gcs.heartbeat.custom_mode} after SET_MODE for system 42 and to mode 99"
    )
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
    assert ack.result != mavlink.MAV_RESULT_ACCEPTED, "DO_SET_MODE to mode 99 accepted"


# --- failsafe -------------------------------------------------------------------------------


def test_ground_station_loss_switches_to_rtl(gcs: Gcs) -> None:
    timeout_s = 2.0
    gcs.set_param("FS_GCS_TIMEOUT", timeout_s)
    take_off(gcs, 5.0)
    texts = len(gcs.texts)
    gcs.beating = False
    silent_from = gcs.beat_at
    beat = gcs.wait("a heartbeat in RTL after the GCS fell silent", "HEARTBEAT",
                    lambda m: m.custom_mode == RTL, bound_s=timeout_s + 10)  # fmt: skip
    silent_s = time.monotonic() - silent_from
    assert timeout_s <= silent_s <= timeout_s + 3.0, (
        f"RTL after {silent_s:.2f} wall s without GCS heartbeats, FS_GCS_TIMEOUT {timeout_s} s"
    )
    assert beat.system_status == mavlink.MAV_STATE_CRITICAL, (
        f"system_status {beat.system_status} in the GCS failsafe, expected CRITICAL (5)"
    )
    text = gcs.text_containing("GCS", texts)
    assert "RTL" in text, f"failsafe STATUSTEXT {text!r} does not say RTL"
    texts = len(gcs.texts)
    gcs.beating = True
    gcs.text_containing("restored", texts)
