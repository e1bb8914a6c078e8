"""Where AUTO flies an item of each global frame: the height it aims for (GLOBAL above mean sea
level, GLOBAL_RELATIVE_ALT above home, GLOBAL_TERRAIN_ALT above the flat ground at world
z = 0; each ``_INT`` variant as its plain frame), and a stored mission's ``_INT`` frames read
back plain."""

from pathlib import Path

import numpy as np
import pytest

from firmware_sim.autopilot.mission import MissionRunner, load_mission, save_mission
from firmware_sim.core.arrays import FloatArray
from firmware_sim.mavlink.frames import Home
from firmware_sim.mavlink.missions import MAV_FRAME_GLOBAL, NAV_WAYPOINT, MissionItem

HOME = Home(47.0, 8.0, 400.0)
HOME_WORLD = np.array([0.0, 0.0, 2.0])
"""Home 2 m above the ground plane (a vehicle started on a 2 m platform), so that above home
and above the ground differ by 2 m: a sign a person can check."""


class Recorder:
    """The Navigation a runner drives, recording where it is sent."""

    def __init__(self) -> None:
        self.targets: list[FloatArray] = []

    def reference(self) -> FloatArray:
        return HOME_WORLD.copy()

    def vehicle_position(self) -> FloatArray:
        return HOME_WORLD.copy()

    def fly_to(self, target: FloatArray) -> None:
        self.targets.append(np.asarray(target, dtype=np.float64))

    def arrived(self) -> bool:
        return False

    def is_landed(self) -> bool:
        return False

    def start_takeoff(self, altitude_world: float) -> None: ...

    def start_landing(self) -> None: ...

    def start_return(self) -> None: ...

    def set_speed(self, speed_m_s: float | None) -> None: ...

    def set_parameter(self, index: int, value: float) -> None: ...

    def acceptance_radius(self) -> float:
        return 1.0


class Silent:
    def current(self, seq: int) -> None: ...

    def reached(self, seq: int) -> None: ...

    def say(self, text: str) -> None: ...


HOME_ITEM = MissionItem(command=NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL, x=47.0, y=8.0, z=400.0)


@pytest.mark.parametrize(
    ("frame", "z", "height"),
    [
        (0, 405.0, 7.0),  # GLOBAL: 405 m AMSL is 5 m above home, which is 2 m up
        (5, 405.0, 7.0),  # GLOBAL_INT, the same
        (3, 5.0, 7.0),  # GLOBAL_RELATIVE_ALT: 5 m above home
        (6, 5.0, 7.0),  # GLOBAL_RELATIVE_ALT_INT, the same
        (10, 5.0, 5.0),  # GLOBAL_TERRAIN_ALT: 5 m above the ground, world z 5
        (11, 5.0, 5.0),  # GLOBAL_TERRAIN_ALT_INT, the same
    ],
)
def test_a_waypoint_is_flown_at_the_height_its_frame_means(
    frame: int, z: float, height: float
) -> None:
    item = MissionItem(command=NAV_WAYPOINT, frame=frame, x=47.0001, y=8.0, z=z)
    navigation = Recorder()
    MissionRunner([HOME_ITEM, item], HOME, HOME_WORLD, navigation, Silent())
    (target,) = navigation.targets
    assert target[2] == pytest.approx(height, abs=1e-9), (
        f"frame {frame}, z {z}: aimed at world z {target[2]}, expected {height}"
    )
    assert target[0] == pytest.approx(11.1, abs=0.1), f"0.0001 deg north is 11.1 m: {target}"


def test_a_stored_mission_with_int_frames_is_read_back_plain(tmp_path: Path) -> None:
    path = tmp_path / "mission.json"
    stored = [
        MissionItem(command=NAV_WAYPOINT, frame=frame, x=47.0, y=8.0, z=5.0)
        for frame in (0, 5, 3, 6, 10, 11, 1, 2)
    ]
    save_mission(path, stored)
    items, warning = load_mission(path)
    assert warning is None, warning
    frames = [item.frame for item in items]
    assert frames == [0, 0, 3, 3, 10, 10, 1, 2], f"frames read back {frames}"
