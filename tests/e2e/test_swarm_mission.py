"""Issue 15's ground-station test: four vehicles of one ``firmware-sim --count 4`` in
lockstep (one batched plant world), through the plugin's ``swarm`` fixture. Vehicles 1 and 2
fly a short mission in AUTO, with a motor fault on vehicle 2; vehicles 3 and 4 stay on the
ground. Each vehicle is driven once through its own TCP port and once through the shared UDP
port by system id, and what one system id was told changes no other: both flyers reach the
mission's waypoint, the faulted one reports its fault (the others none), the grounded ones
stay disarmed at height 0, and a PARAM_SET addressed to system 3 leaves system 4's value.

Positions are the vehicles' own reports (LOCAL_POSITION_NED relative to each one's home);
every wait is on a message, inside a wall-clock bound that only a broken build reaches."""

import math

import pytest

from firmware_sim.testing import Swarm, SwarmFactory
from gcs_tools.client import Vehicle
from gcs_tools.missions import Mission, Waypoint
from tests.support import NO_LOGS

COUNT = 4
FLYERS, GROUNDED = (1, 2), (3, 4)
"""System ids (instance i is system i + 1)."""
FAULTED = 2
FAULT_MOTOR, FAULT_LOSS, FAULT_AT_S = 2, 0.3, 1.0
"""The paper's motor 2 with a 30 % speed loss, from 1 s after arming."""
TAKEOFF_M = 4.0
WAYPOINT_NORTH_M, WAYPOINT_EAST_M = 6.0, 0.0
REACHED_M = 1.0
"""How far from the waypoint a flyer may be when it reports the waypoint reached (the
vehicle's WPNAV_RADIUS is 0.5 m)."""
GROUND_M = 0.05
"""How far above home a vehicle that never armed may be."""
FLIGHT_BOUND_S = 300.0
"""Wall-clock bound of the flights (about 15 vehicle s each): reached only when broken."""
NAV_WAYPOINT, NAV_TAKEOFF, FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT = 16, 22, 0, 3


def short_mission(vehicle: Vehicle) -> Mission:
    """Take off to TAKEOFF_M, then a waypoint WAYPOINT_NORTH_M north of the vehicle's home
    (where it stands: it has not armed yet)."""
    from gcs_tools.missions import offset

    here = vehicle.telemetry.wait_for(lambda t: not math.isnan(t.lat_deg), "a position")
    lat, lon = offset(here.lat_deg, here.lon_deg, WAYPOINT_NORTH_M, WAYPOINT_EAST_M)
    return Mission(
        Waypoint(NAV_WAYPOINT, FRAME_GLOBAL, x=here.lat_deg, y=here.lon_deg, z=here.alt_m),
        [
            Waypoint(NAV_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, z=TAKEOFF_M),
            Waypoint(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, x=lat, y=lon, z=TAKEOFF_M),
        ],
    )


def distance_to_waypoint(vehicle: Vehicle) -> float:
    t = vehicle.telemetry.latest()
    return math.dist(
        (t.north_m, t.east_m, t.down_m), (WAYPOINT_NORTH_M, WAYPOINT_EAST_M, -TAKEOFF_M)
    )


@pytest.fixture
def four(swarm: SwarmFactory) -> Swarm:
    return swarm(COUNT, ["--lockstep", *NO_LOGS])


def test_two_fly_a_mission_one_faulted_two_stay_on_the_ground(four: Swarm) -> None:
    for system_id in range(1, COUNT + 1):  # each TCP port is its own instance
        tcp = four.vehicle(system_id - 1)
        tcp.link.timeout_s = 30.0
        assert tcp.link.target_system == system_id
        assert tcp.params.get("SYSID_THISMAV") == system_id

    # Vehicle 1: mission by TCP; mode and arming by system id on the shared port.
    four.vehicle(0).mission.upload(short_mission(four.vehicle(0)))
    one = four.vehicle_by_sysid(1)
    assert one.link.target_system == 1
    one.action.set_mode("AUTO")
    one.action.arm()
    # Vehicle 2: mission and fault by system id on the shared port; mode and arming by TCP.
    two = four.vehicle_by_sysid(2)
    two.mission.upload(short_mission(two))
    two.faults.inject(FAULT_MOTOR, "speed", FAULT_LOSS, at_s=FAULT_AT_S)
    four.vehicle(1).action.set_mode("AUTO")
    four.vehicle(1).action.arm()

    # Vehicles 3 and 4: a PARAM_SET by system id on the shared port reaches its system only.
    before = {k: four.vehicle(k - 1).params.get("SMC_PIT_K") for k in GROUNDED}
    three = four.vehicle_by_sysid(3)
    assert three.params.set("SMC_PIT_K", before[3] + 1.0) == pytest.approx(before[3] + 1.0)
    four_by_sysid = four.vehicle_by_sysid(4)
    assert four_by_sysid.params.get("SYSID_THISMAV") == 4
    assert four_by_sysid.params.get("SMC_PIT_K") == pytest.approx(before[4]), (
        "a PARAM_SET addressed to system 3 changed system 4's SMC_PIT_K"
    )
    assert four.vehicle(2).params.get("SMC_PIT_K") == pytest.approx(before[3] + 1.0)

    for system_id in FLYERS:
        vehicle = four.vehicle(system_id - 1)
        vehicle.mission.wait_reached(2, timeout_s=FLIGHT_BOUND_S)
        distance = distance_to_waypoint(vehicle)
        assert distance <= REACHED_M, (
            f"system {system_id} reported the waypoint reached {distance:.2f} m from it "
            f"(limit {REACHED_M} m); {vehicle.telemetry.latest().summary()}"
        )

    faulted = four.vehicle(FAULTED - 1).faults.wait_active(
        lambda a: a.speed_loss[FAULT_MOTOR - 1] > 0, "motor 2's speed loss"
    )
    assert faulted.speed_loss[FAULT_MOTOR - 1] == pytest.approx(FAULT_LOSS), faulted.summary()
    assert faulted.time_us >= FAULT_AT_S * 1e6, faulted.summary()
    for system_id in (1, *GROUNDED):
        active = four.vehicle(system_id - 1).faults.wait_active(lambda _: True)
        assert active.healthy(), f"system {system_id}: {active.summary()}"

    for system_id in GROUNDED:
        vehicle = four.vehicle(system_id - 1)
        t = vehicle.telemetry.wait_for(
            lambda t: t.time_boot_ms > 0 and not math.isnan(t.relative_alt_m), "a position"
        )
        assert not t.armed, f"system {system_id} armed: {t.summary()}"
        assert abs(t.relative_alt_m) <= GROUND_M, (
            f"system {system_id} at {t.relative_alt_m:.3f} m above home (limit {GROUND_M} m)"
        )
    for system_id in FLYERS:  # still flying at the waypoint's height: a finished mission loiters
        t = four.vehicle(system_id - 1).telemetry.latest()
        assert t.armed and t.mode in ("AUTO", "LOITER"), f"system {system_id}: {t.summary()}"
        assert abs(t.relative_alt_m - TAKEOFF_M) <= REACHED_M, (
            f"system {system_id} at {t.relative_alt_m:.2f} m, waypoint at {TAKEOFF_M} m"
        )
