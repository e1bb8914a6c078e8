"""The commander's reference point: a leg is flown along the straight line to its target, at
WPNAV_SPEED horizontally unless the vertical limit is the slower; AUTO may be entered disarmed
and arming in it starts the mission on that tick."""

import numpy as np
import pytest

from firmware_sim.autopilot.commander import Commander, Motors
from firmware_sim.core.guidance import P_VX, P_X, SETPOINT_SIZE
from firmware_sim.mavlink import interface as mavlink
from firmware_sim.mavlink.frames import Home
from firmware_sim.mavlink.missions import MAV_FRAME_GLOBAL, NAV_WAYPOINT, MissionItem
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore

TICK_US = 2500


class Silent:
    def current(self, seq: int) -> None: ...

    def reached(self, seq: int) -> None: ...

    def say(self, text: str) -> None: ...


def hovering_commander(height: float) -> tuple[Commander, np.ndarray]:
    store = ParameterStore(PARAMETERS, None)
    commander = Commander(store, np.zeros(3), Home(47.0, 8.0, 400.0))
    commander.plant_link(True)
    state = np.zeros(12)
    state[2] = height
    setpoint = np.zeros(SETPOINT_SIZE)
    commander.update(0, state, setpoint)
    assert commander.set_mode(mavlink.MODE_GUIDED).result == mavlink.RESULT_ACCEPTED
    assert commander.arm(force=False).result == mavlink.RESULT_ACCEPTED
    return commander, state


@pytest.mark.parametrize(
    ("target", "velocity"),
    [
        # 10 m north, 1 m up at WPNAV_SPEED 2: the climb is spread over the 5 s of the leg.
        ((10.0, 0.0, 6.0), (2.0, 0.0, 0.2)),
        # 1 m north, 5 m up: WPNAV_SPEED_UP 1 m/s is the slower, the leg takes 5 s.
        ((1.0, 0.0, 10.0), (0.2, 0.0, 1.0)),
    ],
)
def test_a_leg_is_flown_along_the_straight_line(
    target: tuple[float, float, float], velocity: tuple[float, float, float]
) -> None:
    commander, state = hovering_commander(5.0)
    assert commander.store.get("WPNAV_SPEED") == 2.0
    assert commander.store.get("WPNAV_SPEED_UP") == 1.0
    commander.fly_to(np.array(target))
    setpoint = np.zeros(SETPOINT_SIZE)
    for tick in range(1, 41):
        commander.update(tick * TICK_US, state, setpoint)
    assert setpoint[P_VX : P_VX + 3] == pytest.approx(velocity), (
        f"reference velocity {setpoint[P_VX : P_VX + 3]} toward {target}, expected {velocity}"
    )
    start, now = np.array([0.0, 0.0, 5.0]), setpoint[P_X : P_X + 3]
    direction = np.array(target) - start
    off_line = np.linalg.norm(np.cross(now - start, direction)) / np.linalg.norm(direction)
    assert off_line < 1e-9, f"reference point {now} is {off_line:.2e} m off the leg"


def test_arming_in_auto_starts_the_mission_on_that_tick() -> None:
    store = ParameterStore(PARAMETERS, None)
    commander = Commander(store, np.zeros(3), Home(47.0, 8.0, 400.0))
    commander.plant_link(True)
    commander.mission_report = Silent()
    home = MissionItem(command=NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL, x=47.0, y=8.0, z=400.0)
    takeoff = MissionItem(command=22, frame=3, z=2.0)
    setpoint = np.zeros(SETPOINT_SIZE)
    state = np.zeros(12)
    assert commander.update(0, state, setpoint) == Motors.STOPPED
    denied = commander.set_mode(mavlink.MODE_AUTO)
    assert denied.result == mavlink.RESULT_DENIED, "AUTO without a mission must be refused"
    commander.mission = [home, takeoff]
    assert commander.set_mode(mavlink.MODE_AUTO).result == mavlink.RESULT_ACCEPTED
    assert commander.mode == mavlink.MODE_AUTO and not commander.armed
    assert commander.update(TICK_US, state, setpoint) == Motors.STOPPED, "disarmed in AUTO"
    assert commander.arm(force=False).result == mavlink.RESULT_ACCEPTED
    assert commander.armed_at_us == TICK_US
    assert commander.update(2 * TICK_US, state, setpoint) == Motors.FLYING, (
        "the tick after arming in AUTO flies the take-off"
    )
    assert setpoint[P_VX + 2] > 0, f"climbing: setpoint velocity {setpoint[P_VX : P_VX + 3]}"


@pytest.mark.parametrize(
    ("height", "landed", "text"),
    [
        (0.0, True, "Plant link restored: on the ground"),  # a plant started again
        (1.2, False, "Plant link restored"),  # a plant resumed, the vehicle lower than held
    ],
)
def test_when_the_plant_returns_the_vehicle_holds_where_it_is(
    height: float, landed: bool, text: str
) -> None:
    commander, state = hovering_commander(2.0)
    commander.takeoff(5.0)
    setpoint = np.zeros(SETPOINT_SIZE)
    for tick in range(1, 400):  # 1 s of the climb: the reference is on its way up
        commander.update(tick * TICK_US, state, setpoint)
    commander.plant_link(False)
    assert commander.critical and commander.update(400 * TICK_US, state, setpoint) == Motors.IDLE
    state[2] = height  # where the plant says the vehicle is when it answers again
    motors = commander.update(401 * TICK_US, state, setpoint)
    commander.plant_link(True)
    assert (motors, commander.critical) == (Motors.IDLE, False)
    assert commander.messages[-1] == (mavlink.SEVERITY_NOTICE, text)
    assert commander.landed == landed and commander.armed
    expected = Motors.IDLE if landed else Motors.FLYING
    assert commander.update(402 * TICK_US, state, setpoint) == expected
    assert setpoint[P_X + 2] == pytest.approx(height, abs=1e-9), (
        f"the reference after the return: z {setpoint[P_X + 2]}, the vehicle at {height} m"
    )
