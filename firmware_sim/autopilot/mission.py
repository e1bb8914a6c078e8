"""AUTO: flying an uploaded mission item by item through the commander's navigation.

Each navigation item becomes a target in the world frame (``mavlink.frames`` converts
latitude, longitude and altitude around home; latitude and longitude 0 mean "where the
vehicle is"). Its z is metres above mean sea level in GLOBAL, above home in
GLOBAL_RELATIVE_ALT, and above the ground in GLOBAL_TERRAIN_ALT: the emulated world is flat,
its ground the plane world z = 0, so that is world z itself (the same as above home when the
vehicle started on the ground). The commander's reference point moves toward the target at
the navigation speed; when it arrives, a waypoint without hold time hands over to the next
item in the same tick, so a dense list of waypoints is flown as one continuous path (as
ArduPilot's waypoint navigation does), while a hold time, a loiter or the last item wait until
the vehicle itself is within the acceptance radius. Items:

- NAV_TAKEOFF: climb to z (relative) above the point where AUTO started, if on the ground.
- NAV_WAYPOINT: go there; param1 hold seconds, param2 acceptance radius (0: WPNAV_RADIUS).
- NAV_LOITER_TIME: go there, hold param1 seconds.
- NAV_LOITER_TURNS: go to the circle (radius param3, default 5 m), fly param1 turns around it.
- NAV_LAND: go above the point (if given) at the present height, then land like LAND; the
  mission ends on touchdown.
- NAV_RETURN_TO_LAUNCH: RTL.
- NAV_DELAY: wait param1 seconds.
- DO_CHANGE_SPEED: param2 m/s horizontal speed from now on (-1: back to WPNAV_SPEED).
- DO_JUMP: to item param1, param2 times (-1: forever).
- DO_SET_PARAMETER: parameter number param1 (its index) set to param2.

Must not import: ``firmware_sim.plant``.
"""

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.mavlink import frames
from firmware_sim.mavlink.missions import (
    DO_CHANGE_SPEED,
    DO_JUMP,
    DO_SET_PARAMETER,
    LOCAL_FRAMES,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_LOITER_TURNS,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    POSITION_COMMANDS,
    RELATIVE_FRAMES,
    TERRAIN_FRAMES,
    MissionItem,
    plain_frame,
)
from firmware_sim.parameters.parm import atomic_write_text

DEFAULT_TURN_RADIUS_M = 5.0


class Navigation(Protocol):
    """What the mission runner asks of the commander."""

    def reference(self) -> FloatArray:
        """The moving reference point (3,), world frame."""

    def vehicle_position(self) -> FloatArray:
        """Where the vehicle is (3,), world frame."""

    def fly_to(self, target: FloatArray) -> None:
        """Move the reference point toward ``target`` from now on."""

    def arrived(self) -> bool:
        """Whether the reference point is at its target."""

    def is_landed(self) -> bool: ...

    def start_takeoff(self, altitude_world: float) -> None: ...

    def start_landing(self) -> None: ...

    def start_return(self) -> None: ...

    def set_speed(self, speed_m_s: float | None) -> None:
        """Horizontal speed override, None for WPNAV_SPEED."""

    def set_parameter(self, index: int, value: float) -> None: ...

    def acceptance_radius(self) -> float:
        """WPNAV_RADIUS, m."""


class Report(Protocol):
    """Where progress goes: MISSION_CURRENT and MISSION_ITEM_REACHED."""

    def current(self, seq: int) -> None: ...

    def reached(self, seq: int) -> None: ...

    def say(self, text: str) -> None: ...


@dataclass
class _Active:
    seq: int
    phase: int = 0
    until_us: int = 0
    angle: float = 0.0


class MissionRunner:
    """Runs one mission from a start item; one instance per AUTO session."""

    def __init__(
        self,
        items: list[MissionItem],
        home: frames.Home,
        home_world: FloatArray,
        navigation: Navigation,
        report: Report,
        start_seq: int = 1,
    ) -> None:
        if len(items) < 2:
            raise ConfigError("the mission has no items after home")
        self.items = items
        self.home = home
        self.home_world = np.asarray(home_world, dtype=np.float64)
        self.nav = navigation
        self.report = report
        self.finished = False
        self._jumps: dict[int, int] = {}
        self._active: _Active | None = None
        self._start(max(1, min(start_seq, len(items) - 1)))

    def target_of(self, item: MissionItem) -> FloatArray:
        """The world-frame point of a navigation item."""
        here = self.nav.vehicle_position()
        if item.frame in LOCAL_FRAMES:
            return frames.world_from_ned(np.array([item.x, item.y, item.z])) + self.home_world
        if item.x == 0.0 and item.y == 0.0:
            north_east = here.copy()
        else:
            north_east = (
                frames.world_from_ned(
                    frames.ned_from_global(self.home, item.x, item.y, self.home.alt_m)
                )
                + self.home_world
            )
        if item.frame in TERRAIN_FRAMES:
            height = item.z  # above the flat ground, world z = 0
        else:
            altitude = item.z + (self.home.alt_m if item.frame in RELATIVE_FRAMES else 0.0)
            height = altitude - self.home.alt_m + self.home_world[2]
        return np.array([north_east[0], north_east[1], height])

    def _start(self, seq: int) -> None:
        self._active = _Active(seq)
        self.report.current(seq)
        item = self.items[seq]
        if item.command in POSITION_COMMANDS and item.command != NAV_TAKEOFF:
            self.nav.fly_to(self.target_of(item))
        elif item.command == NAV_LAND and not (item.x == 0.0 and item.y == 0.0):
            above = self.target_of(item)
            above[2] = self.nav.reference()[2]  # go over the point at the height it has now
            self.nav.fly_to(above)

    def _next(self, time_us: int) -> None:
        assert self._active is not None
        self.report.reached(self._active.seq)
        seq = self._active.seq + 1
        if seq >= len(self.items):
            self.finished = True
            self._active = None
            self.report.say("Mission complete")
            return
        self._start(seq)
        self.step(time_us)  # hand over within the tick: a dense path stays continuous

    def step(self, time_us: int) -> None:
        """Advance the mission at vehicle time ``time_us``."""
        active = self._active
        if active is None or self.finished:
            return
        item = self.items[active.seq]
        command = item.command
        if command == NAV_TAKEOFF:
            target = self.target_of(item)
            if active.phase == 0:
                if self.nav.is_landed():
                    self.nav.start_takeoff(target[2])
                else:
                    here = self.nav.reference()
                    self.nav.fly_to(np.array([here[0], here[1], max(here[2], target[2])]))
                active.phase = 1
            elif self.nav.arrived() and self._near(self.nav.reference()):
                self._next(time_us)
        elif command in (NAV_WAYPOINT, NAV_LOITER_TIME):
            hold_s = item.param1
            if active.phase == 0 and self.nav.arrived():
                last = active.seq == len(self.items) - 1
                if hold_s <= 0 and not last and command == NAV_WAYPOINT:
                    self._next(time_us)
                    return
                radius = item.param2 if command == NAV_WAYPOINT and item.param2 > 0 else None
                if self._near(self.nav.reference(), radius):
                    active.phase = 1
                    active.until_us = time_us + round(hold_s * 1e6)
            elif active.phase == 1 and time_us >= active.until_us:
                self._next(time_us)
        elif command == NAV_LOITER_TURNS:
            self._turns(item, active, time_us)
        elif command == NAV_LAND:
            if active.phase == 0 and ((item.x == 0.0 and item.y == 0.0) or self.nav.arrived()):
                self.nav.start_landing()
                active.phase = 1
            elif active.phase == 1 and self.nav.is_landed():
                self._next(time_us)
        elif command == NAV_RETURN_TO_LAUNCH:
            if active.phase == 0:
                self.nav.start_return()
                active.phase = 1
            elif self.nav.is_landed():
                self._next(time_us)
        elif command == NAV_DELAY:
            if active.phase == 0:
                active.phase, active.until_us = 1, time_us + round(item.param1 * 1e6)
            elif time_us >= active.until_us:
                self._next(time_us)
        elif command == DO_CHANGE_SPEED:
            self.nav.set_speed(None if item.param2 == -1 else item.param2)
            self._next(time_us)
        elif command == DO_SET_PARAMETER:
            self.nav.set_parameter(int(item.param1), item.param2)
            self._next(time_us)
        elif command == DO_JUMP:
            done = self._jumps.get(active.seq, 0)
            if item.param2 == -1 or done < item.param2:
                self._jumps[active.seq] = done + 1
                self.report.reached(active.seq)
                self._start(int(item.param1))
                self.step(time_us)
            else:
                self._next(time_us)
        else:  # refused at upload; never reached
            self._next(time_us)

    def _turns(self, item: MissionItem, active: _Active, time_us: int) -> None:
        centre = self.target_of(item)
        radius = item.param3 if item.param3 > 0 else DEFAULT_TURN_RADIUS_M
        if active.phase == 0:
            self.nav.fly_to(centre + np.array([radius, 0.0, 0.0]))
            active.phase = 1
        elif active.phase == 1 and self.nav.arrived():
            active.phase = 2
        elif active.phase == 2 and self.nav.arrived():
            # Step around the circle a little ahead of the reference point each tick.
            active.angle += 0.02
            if active.angle >= 2 * math.pi * item.param1:
                self._next(time_us)
                return
            offset = np.array([math.cos(active.angle), math.sin(active.angle), 0.0]) * radius
            self.nav.fly_to(centre + offset)

    def _near(self, point: FloatArray, radius: float | None = None) -> bool:
        limit = radius if radius is not None else self.nav.acceptance_radius()
        return bool(np.linalg.norm(self.nav.vehicle_position() - point) <= limit)


def save_mission(path: Path, items: list[MissionItem]) -> None:
    """Persist a mission as JSON, atomically (temp file, fsync, rename), one item per line.

    It runs in the flight loop before the MISSION_ACK (so an acknowledged mission survives even
    a SIGKILL), so it must be quick: ``vars`` rather than ``dataclasses.asdict`` (which deep-
    copies every field) and no indentation render 700 items in about 3 ms instead of 140 ms.
    """
    lines = ",\n".join(json.dumps(vars(item)) for item in items)
    atomic_write_text(path, f"[\n{lines}\n]\n" if items else "[]\n")


def load_mission(path: Path) -> tuple[list[MissionItem], str | None]:
    """The mission stored at ``path`` (empty if none) and a warning if it could not be read:
    a vehicle boots with no mission rather than not at all. Frames are made plain
    (``missions.plain_frame``): a file written before uploads were stored so may hold
    ``_INT`` frames."""
    if not path.exists():
        return [], None
    try:
        items = [MissionItem(**entry) for entry in json.loads(path.read_text())]
        return [replace(item, frame=plain_frame(item.frame)) for item in items], None
    except (OSError, ValueError, TypeError) as error:
        return [], f"mission file {path} ignored: {error}"
