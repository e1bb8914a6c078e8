"""Mission files and the paper's helix as a mission.

Two file formats, both as ground stations write them: QGC WPL 110 (what MAVProxy's ``wp load``
and QGroundControl read and write: a header line, then one tab-separated line per item with
index, current, frame, command, param1-4, x/lat, y/lon, z/alt, autocontinue; item 0 is home)
and QGroundControl's ``.plan`` JSON (its ``mission.items`` of ``SimpleItem``). A frame is kept
as the file says it; the client uploads it and reports a downloaded one as the plain frame
(``gcs_tools.client.mission.PLAIN_FRAMES``: 6 GLOBAL_RELATIVE_ALT_INT goes up and comes back as 3
GLOBAL_RELATIVE_ALT), so a file of plain frames (0, 3, 10, ...) round-trips unchanged.

``helix_mission`` samples eqs (31)-(33) densely enough that the chords between waypoints
depart from the analytic helix by less than ``max_chord_error_m`` (the sagitta of an arc of
angle Δ on radius R is R·(1 − cos(Δ/2))). The helix is laid around its start point, which is
home; with the emulator's frame (x North, y West) and the paper's numbers, the centre (10, 10)
lies 10 m south of the start (20, 10).

Must not import: anything of ``firmware_sim`` but ``core``, ``parameters`` and ``wire``.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from firmware_sim.core.errors import ConfigError

EARTH_RADIUS_M = 6378137.0
FRAME_GLOBAL = 0
FRAME_GLOBAL_RELATIVE_ALT = 3
CMD_WAYPOINT = 16
CMD_LAND = 21
CMD_TAKEOFF = 22
CMD_CHANGE_SPEED = 178
QGC_WPL = "QGC WPL 110"


class MissionFileError(ConfigError):
    """A mission file cannot be read; the message names the file, the line and why."""


@dataclass(frozen=True)
class Waypoint:
    """One mission item as files and MISSION_ITEM_INT carry it (x, y in degrees for global
    frames)."""

    command: int
    frame: int = FRAME_GLOBAL_RELATIVE_ALT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True


@dataclass
class Mission:
    """Home (item 0) and the items after it."""

    home: Waypoint
    items: list[Waypoint] = field(default_factory=list)

    def all_items(self) -> list[Waypoint]:
        """Item 0 (home) then the rest, as the vehicle numbers them."""
        return [self.home, *self.items]


def write_wpl(path: Path, mission: Mission) -> None:
    """Write QGC WPL 110."""
    lines = [QGC_WPL]
    for index, item in enumerate(mission.all_items()):
        fields = [index, 1 if index == 0 else 0, item.frame, item.command, *item.params,
                  item.x, item.y, item.z, int(item.autocontinue)]  # fmt: skip
        lines.append("\t".join(f"{v:.10g}" if isinstance(v, float) else str(v) for v in fields))
    path.write_text("\n".join(lines) + "\n")


def read_wpl(path: Path) -> Mission:
    """Read QGC WPL 110; MissionFileError names the line that is wrong."""
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    if not lines or not lines[0].startswith("QGC WPL"):
        raise MissionFileError(f"{path}: not a QGC WPL file (first line {lines[:1]!r})")
    items = []
    for number, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if len(parts) != 12:
            raise MissionFileError(f"{path}:{number}: {len(parts)} fields, expected 12")
        try:
            values = [float(p) for p in parts]
        except ValueError as error:
            raise MissionFileError(f"{path}:{number}: {error}") from None
        items.append(
            Waypoint(
                command=int(values[3]), frame=int(values[2]),
                params=(values[4], values[5], values[6], values[7]),
                x=values[8], y=values[9], z=values[10], autocontinue=bool(values[11]),
            )
        )  # fmt: skip
    if not items:
        raise MissionFileError(f"{path}: no items (not even home)")
    return Mission(items[0], items[1:])


def write_plan(path: Path, mission: Mission) -> None:
    """Write a QGroundControl .plan (mission part; empty fence and rally)."""
    home = mission.home
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "fcsim gcs",
        "mission": {
            "version": 2,
            "firmwareType": 3,
            "vehicleType": 2,
            "cruiseSpeed": 2,
            "hoverSpeed": 2,
            "plannedHomePosition": [home.x, home.y, home.z],
            "items": [
                {
                    "type": "SimpleItem", "autoContinue": item.autocontinue,
                    "command": item.command, "doJumpId": index, "frame": item.frame,
                    "params": [*item.params, item.x, item.y, item.z],
                }
                for index, item in enumerate(mission.items, start=1)
            ],
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }  # fmt: skip
    path.write_text(json.dumps(plan, indent=2) + "\n")


def read_plan(path: Path) -> Mission:
    """Read a QGroundControl .plan (SimpleItem entries only)."""
    try:
        plan = json.loads(path.read_text())
        mission = plan["mission"]
        lat, lon, alt = mission["plannedHomePosition"]
        items = []
        for entry in mission["items"]:
            if entry.get("type") != "SimpleItem":
                raise MissionFileError(f"{path}: item type {entry.get('type')!r} unsupported")
            params = [0.0 if p is None else float(p) for p in entry["params"]]
            items.append(
                Waypoint(
                    command=int(entry["command"]), frame=int(entry["frame"]),
                    params=(params[0], params[1], params[2], params[3]),
                    x=params[4], y=params[5], z=params[6],
                    autocontinue=bool(entry.get("autoContinue", True)),
                )
            )  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise MissionFileError(f"{path}: not a readable .plan: {error}") from None
    return Mission(Waypoint(CMD_WAYPOINT, FRAME_GLOBAL, x=lat, y=lon, z=alt), items)


def read_mission(path: Path) -> Mission:
    """Either format, by its extension (.plan is JSON, anything else QGC WPL)."""
    return read_plan(path) if path.suffix == ".plan" else read_wpl(path)


def write_mission(path: Path, mission: Mission) -> None:
    """Either format, by its extension."""
    (write_plan if path.suffix == ".plan" else write_wpl)(path, mission)


def offset(home_lat: float, home_lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude ``north_m``, ``east_m`` from home (flat earth, as the vehicle)."""
    lat = home_lat + math.degrees(north_m / EARTH_RADIUS_M)
    mean = math.radians(0.5 * (home_lat + lat))
    return lat, home_lon + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(mean)))


@dataclass(frozen=True)
class Helix:
    """Eqs (31)-(33): x = cx + R cos(ωt), y = cy + R sin(ωt), z = z0 + v_z t (world frame)."""

    centre_x: float = 10.0
    centre_y: float = 10.0
    radius: float = 10.0
    rate: float = 0.1
    climb: float = 0.1
    duration: float = 100.0
    start_height: float = 1.0
    """m: a mission must take off before it flies, so the helix starts this high (the paper's
    starts on the ground)."""


def helix_mission(
    helix: Helix, home_lat: float, home_lon: float, home_alt: float,
    max_chord_error_m: float = 0.005, land: bool = False,
) -> Mission:  # fmt: skip
    """The helix as DO_CHANGE_SPEED, TAKEOFF and dense waypoints around home = its start;
    with ``land``, a NAV_LAND where the helix ends (latitude and longitude 0: "here")."""
    if not (helix.radius > 0 and helix.rate > 0 and helix.duration > 0):
        raise ConfigError(f"helix {helix} needs positive radius, rate and duration")
    if not max_chord_error_m > 0:
        raise ConfigError(f"chord error {max_chord_error_m} m must be positive")
    step = 2.0 * math.acos(max(-1.0, 1.0 - max_chord_error_m / helix.radius))
    count = max(1, math.ceil(helix.rate * helix.duration / step))
    start_x = helix.centre_x + helix.radius
    start_y = helix.centre_y
    speed = helix.radius * helix.rate  # horizontal, as WPNAV_SPEED: the climb follows the leg
    items = [
        Waypoint(CMD_CHANGE_SPEED, params=(1.0, speed, -1.0, 0.0)),
        Waypoint(CMD_TAKEOFF, z=helix.start_height),
    ]
    for k in range(count + 1):
        t = helix.duration * k / count
        x = helix.centre_x + helix.radius * math.cos(helix.rate * t) - start_x
        y = helix.centre_y + helix.radius * math.sin(helix.rate * t) - start_y
        lat, lon = offset(home_lat, home_lon, north_m=x, east_m=-y)
        items.append(Waypoint(CMD_WAYPOINT, x=lat, y=lon, z=helix.start_height + helix.climb * t))
    if land:
        items.append(Waypoint(CMD_LAND))
    home = Waypoint(CMD_WAYPOINT, FRAME_GLOBAL, x=home_lat, y=home_lon, z=home_alt)
    return Mission(home, items)
