"""MAVProxy as a real peer of the running vehicle, over TCP and over UDP: set and show a
parameter, GUIDED, arm, take off to 5 m, LAND, disarm on touchdown; a refused ``param set``
reported as failed with the vehicle's reason, then a valid set shown; ``wp load`` of a QGC WPL
110 file whose ``wp list`` and ``wp save`` give back the file's frames; the helix mission.

MAVProxy runs headless (``tests.mavproxy_client``) with only the modules the sequence needs
(``param,mode,arm,cmdlong``). It forwards the vehicle's traffic to ``--out``, where a pymavlink
observer listens (``udpin``); a second pymavlink station on the vehicle's other endpoint reads
the parameter from the vehicle itself.

Synchronisation is never a sleep: every wait polls MAVProxy's output and the observer until a
condition holds, inside a wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import math
import re
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.testing import free_port
from gcs_tools.missions import Mission, Waypoint, offset, read_mission, write_wpl
from tests.mavlink_client import (
    HEARTBEAT_PERIOD_S,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    log_tail,
    pin_udpout,
    send_heartbeat,
)
from tests.mavproxy_client import MAVPROXY, MavProxy
from tests.support import (
    Processes,
    VehicleProcess,
    expect,
    gcs,
    start_vehicle,
)

MODULES = "param,mode,arm,cmdlong"
"""MAVProxy modules the sequence uses: parameters, modes, arming, take-off."""
BOUND_S = 60.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""
GUIDED, LAND = 4, 9
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ALTITUDE_BAND_M = 0.3


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    # mavutil picks its dialect (v10 or v20) from this process-wide variable per connection.
    monkeypatch.setenv("MAVLINK20", "1")


LOG_LINES = 20
"""Lines of the vehicle's log in assertion messages."""


class Observer:
    """pymavlink on a udpin port: what MAVProxy forwards from the vehicle (``--out``), or a
    direct station on one of the vehicle's endpoints."""

    def __init__(self, url: str, vehicle: VehicleProcess, beating: bool) -> None:
        self.vehicle = vehicle
        self.beating = beating
        self.conn: Any = mavutil.mavlink_connection(
            url, source_system=254, source_component=191, dialect="ardupilotmega", retries=0
        )
        pin_udpout(self.conn, url)
        self.pending: deque[Any] = deque()
        """Messages read from the socket that no wait on this station has looked at yet."""
        self.texts: list[str] = []
        self._beat_at = -math.inf

    def close(self) -> None:
        self.conn.close()

    def drain(self) -> None:
        """Move every vehicle message waiting on the socket to :attr:`pending` (beating
        first, if beating)."""
        now = time.monotonic()
        if self.beating and now - self._beat_at >= HEARTBEAT_PERIOD_S:
            send_heartbeat(self.conn)
            self._beat_at = now
        while (message := self.conn.recv_match(blocking=False)) is not None:
            if message.get_type() == "BAD_DATA" or message.get_srcSystem() != VEHICLE_SYSTEM:
                continue
            self.pending.append(message)
            if message.get_type() == "STATUSTEXT":
                self.texts.append(str(message.text))


class Scene:
    """MAVProxy and the two pymavlink stations; every wait reads both stations, so that no
    socket buffer overflows while the test looks at the other."""

    def __init__(self, vehicle: VehicleProcess, direct: Observer, observer: Observer) -> None:
        self.vehicle = vehicle
        self.direct = direct
        self.observer = observer
        self.mavproxy: MavProxy | None = None

    def wait(
        self,
        what: str,
        station: Observer | None,
        condition: Callable[[Any], bool],
        types: tuple[str, ...] = (),
    ) -> Any:
        """Read both stations until the next message of ``types`` at ``station`` that
        satisfies ``condition`` (with no station, until ``condition(None)``); what the other
        station receives meanwhile waits in its :attr:`Observer.pending`. Fails naming
        ``what``."""
        deadline = time.monotonic() + BOUND_S
        stations = (self.direct, self.observer)
        while time.monotonic() < deadline:
            if self.mavproxy is not None:
                assert self.mavproxy.process.poll() is None, (
                    f"{what}: MAVProxy exited with {self.mavproxy.process.returncode}:\n"
                    f"{self.mavproxy.output}"
                )
            select.select([s.conn.fd for s in stations], [], [], 0.05)
            for source in stations:
                source.drain()
            while station is not None and station.pending:
                message = station.pending.popleft()
                if message.get_type() in types and condition(message):
                    return message
            if station is None and condition(None):
                return None
        output = self.mavproxy.output[-3000:] if self.mavproxy is not None else "(not started)"
        raise AssertionError(
            f"{what}: not seen within {BOUND_S} s wall.\nMAVProxy output:\n{output}\n"
            f"vehicle STATUSTEXT: {self.observer.texts or self.direct.texts}\n"
            f"{log_tail(self.vehicle, LOG_LINES)}"
        )

    def printed(self, what: str, pattern: str) -> re.Match[str]:
        """Wait for MAVProxy to print ``pattern`` (both stations keep being read)."""
        assert self.mavproxy is not None
        mavproxy = self.mavproxy
        found: list[re.Match[str]] = []

        def seen(_: Any) -> bool:
            match = mavproxy.printed(pattern)
            if match is not None:
                found.append(match)
            return bool(found)

        self.wait(f"MAVProxy printing {pattern!r} ({what})", None, seen)
        return found[0]


def direct_station(vehicle: VehicleProcess, url: str) -> Observer:
    """A beating pymavlink station on one of the vehicle's endpoints, once it listens."""
    deadline = time.monotonic() + BOUND_S
    while True:
        try:
            return Observer(url, vehicle, beating=True)
        except ConnectionRefusedError:
            assert vehicle.process.poll() is None, log_tail(vehicle, LOG_LINES)
            assert time.monotonic() < deadline, f"{url} not listening within {BOUND_S} s"
            time.sleep(0.05)  # the firmware opens its listener after its imports


def standby_scene(
    vehicle: VehicleProcess, stations: list[Observer], direct_url: str
) -> tuple[Scene, int]:
    """A direct station on ``direct_url`` and a silent observer on a free UDP port (where
    MAVProxy is to send its output, the port returned), both in ``stations`` to be closed,
    once the direct station sees the vehicle in STANDBY."""
    direct = direct_station(vehicle, direct_url)
    stations.append(direct)
    out_port = free_port(socket.SOCK_DGRAM)
    observer = Observer(f"udpin:127.0.0.1:{out_port}", vehicle, beating=False)
    stations.append(observer)
    scene = Scene(vehicle, direct, observer)
    scene.wait(
        "a STANDBY vehicle heartbeat on the direct station", direct,
        lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, ("HEARTBEAT",),
    )  # fmt: skip
    return scene, out_port


def wp_load(scene: Scene, mavproxy: MavProxy, direct: Observer, path: Path, count: int) -> None:
    """Once MAVProxy has the parameters, ``wp load PATH``: it uploads ``count`` items and the
    vehicle counts them in MISSION_CURRENT."""
    scene.printed("parameter download", r"Received (\d+) parameters")
    mavproxy.send(f"wp load {path}")
    loaded = scene.printed("the upload", r"Loaded (\d+) waypoints in")
    assert int(loaded.group(1)) == count, f"MAVProxy sent {loaded.group(1)} of {count} items"
    scene.wait(
        "MISSION_CURRENT counting the uploaded mission", direct,
        lambda m: m.total == count, ("MISSION_CURRENT",),
    )  # fmt: skip


@pytest.fixture
def vehicle(processes: Processes, tmp_path: Path) -> VehicleProcess:
    return start_vehicle(processes, tmp_path / "vehicle.parm")


@pytest.fixture
def stations(vehicle: VehicleProcess) -> Iterator[list[Observer]]:
    made: list[Observer] = []
    yield made
    for station in made:
        station.close()


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_mavproxy_sets_a_parameter_takes_off_and_lands(
    processes: Processes,
    tmp_path: Path,
    vehicle: VehicleProcess,
    stations: list[Observer],
    transport: str,
) -> None:
    assert MAVPROXY.exists(), f"no {MAVPROXY}: MAVProxy is a dev dependency (pip install .[dev])"
    # A direct station on the other endpoint: the vehicle is up before MAVProxy starts, and
    # parameters are read from the vehicle itself, not from MAVProxy's copy.
    direct_url = vehicle.udp_url if transport == "tcp" else vehicle.tcp_url
    scene, out_port = standby_scene(vehicle, stations, direct_url)
    direct, observer = scene.direct, scene.observer
    master = (
        f"tcp:127.0.0.1:{vehicle.tcp_port}" if transport == "tcp"
        else f"udpout:127.0.0.1:{vehicle.udp_port}"
    )  # fmt: skip
    mavproxy = MavProxy(processes, master, tmp_path / "mavproxy", MODULES, out_port)
    scene.mavproxy = mavproxy
    try:
        fetched = scene.printed("parameter download", r"Received (\d+) parameters")
        assert int(fetched.group(1)) == len(PARAMETERS), (
            f"MAVProxy received {fetched.group(1)} parameters, the vehicle has {len(PARAMETERS)}"
        )

        mavproxy.send("param set SMC_Z_K 150")
        scene.wait(
            "the vehicle's PARAM_VALUE SMC_Z_K = 150 forwarded by MAVProxy", observer,
            lambda m: m.param_id == "SMC_Z_K" and m.param_value == 150.0, ("PARAM_VALUE",),
        )  # fmt: skip
        scene.wait(
            "the PARAM_VALUE SMC_Z_K = 150 broadcast to the direct station", direct,
            lambda m: m.param_id == "SMC_Z_K" and m.param_value == 150.0, ("PARAM_VALUE",),
        )  # fmt: skip
        direct.conn.mav.param_request_read_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"SMC_Z_K", -1)
        own = scene.wait(
            "the vehicle's answer to PARAM_REQUEST_READ SMC_Z_K", direct,
            lambda m: m.param_id == "SMC_Z_K", ("PARAM_VALUE",),
        )  # fmt: skip
        assert own.param_value == 150.0, f"vehicle reports SMC_Z_K = {own.param_value}"
        mavproxy.send("param show SMC_Z_K")
        shown = scene.printed("param show", r"^.*SMC_Z_K\s+(\S+)\s*$")
        assert float(shown.group(1)) == 150.0, f"MAVProxy shows {shown.group(0)!r}"

        mavproxy.send("mode GUIDED")
        scene.wait("a GUIDED heartbeat", observer,
                   lambda m: m.custom_mode == GUIDED, ("HEARTBEAT",))  # fmt: skip
        scene.printed("mode ack", r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
        mavproxy.send("arm throttle")
        scene.wait("an armed heartbeat", observer,
                   lambda m: bool(m.base_mode & ARMED), ("HEARTBEAT",))  # fmt: skip
        scene.printed("arm ack", r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mavproxy.send("takeoff 5")
        scene.printed("take-off ack", r"COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
        reached = scene.wait(
            "relative_alt within 0.3 m of 5 m", observer,
            lambda m: abs(m.relative_alt / 1000 - 5.0) <= ALTITUDE_BAND_M,
            ("GLOBAL_POSITION_INT",),
        )  # fmt: skip
        # Hold for 2 vehicle seconds inside the band.
        until_ms = reached.time_boot_ms + 2000
        held: list[float] = []

        def hold(m: Any) -> bool:
            held.append(m.relative_alt / 1000)
            return bool(m.time_boot_ms >= until_ms)

        scene.wait("2 vehicle s at 5 m", observer, hold, ("GLOBAL_POSITION_INT",))
        worst = max(abs(h - 5.0) for h in held)
        assert worst <= ALTITUDE_BAND_M, (
            f"after reaching 5 m the height varied {min(held):.2f}..{max(held):.2f} m, "
            f"band ±{ALTITUDE_BAND_M} m"
        )

        mavproxy.send("mode LAND")
        scene.wait("a LAND heartbeat", observer,
                   lambda m: m.custom_mode == LAND, ("HEARTBEAT",))  # fmt: skip
        scene.wait("a disarmed heartbeat after touchdown", observer,
                   lambda m: not m.base_mode & ARMED, ("HEARTBEAT",))  # fmt: skip
        landed = scene.wait("GLOBAL_POSITION_INT after touchdown", observer,
                            lambda m: True, ("GLOBAL_POSITION_INT",))  # fmt: skip
        assert landed.relative_alt < 100, f"disarmed at {landed.relative_alt} mm above home"
        scene.printed("MAVProxy noticing the disarm", r"DISARMED")
    finally:
        code = mavproxy.stop()
    assert code is not None, "MAVProxy still running after stop"
    home = tmp_path / "mavproxy"
    assert (home / "mav.tlog").exists(), f"MAVProxy wrote no telemetry log in {home}"


def test_mavproxy_reports_a_refused_set_then_sets_and_shows_a_valid_value(
    processes: Processes, tmp_path: Path, vehicle: VehicleProcess, stations: list[Observer]
) -> None:
    """``param set SMC_PIT_K 1e9`` (maximum 500): MAVProxy shows the vehicle's reason and,
    having had no PARAM_VALUE of 1e9, reports the set failed; ``param set SMC_PIT_K 7.5``
    then takes, and ``param show`` and the vehicle itself say 7.5."""
    scene, out_port = standby_scene(vehicle, stations, vehicle.udp_url)
    direct = scene.direct
    mavproxy = MavProxy(processes, f"tcp:127.0.0.1:{vehicle.tcp_port}", tmp_path / "mavproxy",
                        MODULES, out_port)  # fmt: skip
    scene.mavproxy = mavproxy
    try:
        scene.printed("parameter download", r"Received (\d+) parameters")
        mavproxy.send("param set SMC_PIT_K 1e9")
        scene.printed("the vehicle's reason", r"SMC_PIT_K = 1000000000 rejected: above maximum 500")
        scene.printed("MAVProxy giving up on the refused set", r"Failed to set SMC_PIT_K")
        mavproxy.send("param set SMC_PIT_K 7.5")
        scene.wait(
            "the PARAM_VALUE SMC_PIT_K = 7.5 broadcast to the direct station", direct,
            lambda m: m.param_id == "SMC_PIT_K" and m.param_value == 7.5, ("PARAM_VALUE",),
        )  # fmt: skip
        # MAVProxy's own copy changes when it has read the echo, which it forwards after:
        scene.wait(
            "the echo SMC_PIT_K = 7.5 forwarded by MAVProxy", scene.observer,
            lambda m: m.param_id == "SMC_PIT_K" and m.param_value == 7.5, ("PARAM_VALUE",),
        )  # fmt: skip
        mavproxy.send("param show SMC_PIT_K")
        shown = scene.printed("param show", r"^.*SMC_PIT_K\s+(\S+)\s*$")
        assert float(shown.group(1)) == 7.5, f"MAVProxy shows {shown.group(0)!r}"
        direct.conn.mav.param_request_read_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"SMC_PIT_K", -1)
        own = scene.wait(
            "the vehicle's answer to PARAM_REQUEST_READ SMC_PIT_K", direct,
            lambda m: m.param_id == "SMC_PIT_K", ("PARAM_VALUE",),
        )  # fmt: skip
        assert own.param_value == 7.5, f"vehicle reports SMC_PIT_K = {own.param_value}"
    finally:
        mavproxy.stop()


MISSION_MODULES = "param,mode,arm,wp"
"""Modules of the mission sequence: parameters, modes, arming and ``wp``."""
FRAMES_FILE_ITEMS = (
    (22, 3, 0.0, 0.0, 5.0),  # take-off, GLOBAL_RELATIVE_ALT
    (16, 3, 12.0, -7.0, 6.5),  # waypoint, GLOBAL_RELATIVE_ALT
    (16, 10, 12.0, 1.0, 7.25),  # waypoint, GLOBAL_TERRAIN_ALT
    (16, 0, 20.0, -7.0, 496.0),  # waypoint, GLOBAL (AMSL: the default home is at 488 m)
    (21, 3, 12.0, -7.0, 0.0),  # land, GLOBAL_RELATIVE_ALT
)
"""(command, frame, metres north and east of home, z) of the items after home."""
MAVPROXY_WP_LINE = re.compile(
    r"^(?:\S+> )*(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+) p1=", re.MULTILINE
)
"""A line of MAVProxy's ``wp list``: command, frame, x, y, z, then the params."""


def test_mavproxy_wp_load_then_list_and_save_give_the_files_frames(
    processes: Processes, tmp_path: Path, vehicle: VehicleProcess, stations: list[Observer]
) -> None:
    """``wp load`` of a QGC WPL 110 file in frames 0 (home), 3, 10 and 0; ``wp list`` prints
    and ``wp save`` writes the same frames, commands and positions (the vehicle reports the
    plain frames, not GLOBAL_RELATIVE_ALT_INT 6 for 3)."""
    scene, out_port = standby_scene(vehicle, stations, vehicle.udp_url)
    direct = scene.direct
    defaults = {spec.name: float(spec.default) for spec in PARAMETERS}
    lat0, lon0, alt0 = (defaults[name] for name in ("HOME_LAT", "HOME_LON", "HOME_ALT"))
    items = []
    for command, frame, north, east, z in FRAMES_FILE_ITEMS:
        lat, lon = offset(lat0, lon0, north_m=north, east_m=east) if north or east else (0, 0)
        items.append(Waypoint(command, frame, x=round(lat, 7), y=round(lon, 7), z=z))
    mission = Mission(Waypoint(16, 0, x=lat0, y=lon0, z=alt0), items)
    sent = tmp_path / "frames.waypoints"
    write_wpl(sent, mission)
    mavproxy = MavProxy(
        processes, f"tcp:127.0.0.1:{vehicle.tcp_port}", tmp_path / "mavproxy", MISSION_MODULES,
        out_port,
    )  # fmt: skip
    scene.mavproxy = mavproxy
    count = len(mission.all_items())
    try:
        wp_load(scene, mavproxy, direct, sent, count)
        listed_from = len(mavproxy.output)
        mavproxy.send("wp list")
        scene.printed("the download of wp list", rf"Saved {count} waypoints to")
        lines = MAVPROXY_WP_LINE.findall(mavproxy.output, listed_from)
        listed = [(int(c), int(f)) for c, f, *_ in lines]
        expected = [(w.command, w.frame) for w in mission.all_items()]
        assert listed == expected, (
            f"wp list printed (command, frame) {listed}, the file has {expected}:\n"
            f"{mavproxy.output[listed_from:]}"
        )
        saved = tmp_path / "saved.waypoints"
        mavproxy.send(f"wp save {saved}")
        scene.printed("wp save", rf"Saved {count} waypoints to {re.escape(str(saved))}")
        back = read_mission(saved)
        got = [(w.command, w.frame) for w in back.all_items()]
        assert got == expected, f"wp save wrote (command, frame) {got}, the file has {expected}"
        for seq, (a, b) in enumerate(zip(back.items, mission.items, strict=True), start=1):
            # MAVProxy writes 6 decimals of a degree (0.1 m): compare to that.
            assert abs(a.x - b.x) <= 1e-6 and abs(a.y - b.y) <= 1e-6 and a.z == b.z, (
                f"wp save item {seq} at {a.x}, {a.y}, {a.z}; the file has {b.x}, {b.y}, {b.z}"
            )
    finally:
        mavproxy.stop()


SHORT_HELIX_S = 20.0
"""The paper's helix, shortened to 20 s (of 100) to keep the suite short; the whole 100 s is
flown in tests/e2e/test_helix_mission.py."""
MISSION_BOUND_S = 300.0
AUTO = 3


def test_mavproxy_flies_the_helix_mission_with_a_fault_parameter(
    processes: Processes, tmp_path: Path, vehicle: VehicleProcess, stations: list[Observer]
) -> None:
    """``wp load`` of the ``gcs mission helix`` file, ``param set`` of motor 2's speed loss
    (54 %, 5 s after arming), ``mode AUTO``, ``arm throttle``: the mission flies to touchdown
    and the vehicle reports the fault in effect (FAULTS array and STATUSTEXT)."""
    mission = tmp_path / "helix.waypoints"
    written = gcs("mission", "helix", str(mission), "--duration", f"{SHORT_HELIX_S:g}", "--land")
    expect(written, 0)
    count = len(read_mission(mission).all_items())
    scene, out_port = standby_scene(vehicle, stations, vehicle.udp_url)
    direct, observer = scene.direct, scene.observer
    mavproxy = MavProxy(
        processes, f"tcp:127.0.0.1:{vehicle.tcp_port}", tmp_path / "mavproxy", MISSION_MODULES,
        out_port,
    )  # fmt: skip
    scene.mavproxy = mavproxy
    try:
        wp_load(scene, mavproxy, direct, mission, count)
        for name, value in (("FLT_START_M2", 5.0), ("FLT_SPD_M2", 0.54)):
            mavproxy.send(f"param set {name} {value:g}")
            scene.wait(
                f"the vehicle's PARAM_VALUE {name} = {value:g}", direct,
                lambda m, n=name, v=value: m.param_id == n and abs(m.param_value - v) < 1e-6,
                ("PARAM_VALUE",),
            )  # fmt: skip
        mavproxy.send("mode AUTO")
        scene.wait("an AUTO heartbeat, disarmed", observer,
                   lambda m: m.custom_mode == AUTO, ("HEARTBEAT",))  # fmt: skip
        mavproxy.send("arm throttle")
        armed = scene.wait("an armed heartbeat", observer,
                           lambda m: bool(m.base_mode & ARMED), ("HEARTBEAT",))  # fmt: skip
        assert armed.custom_mode == AUTO, f"armed in mode {armed.custom_mode}, not AUTO"
        faulted = scene.wait(
            "the FAULTS array showing motor 2's 54 % speed loss", direct,
            lambda m: m.name == "FAULTS" and abs(m.data[1] - 0.54) < 1e-6,
            ("DEBUG_FLOAT_ARRAY",),
        )  # fmt: skip
        others = [value for index, value in enumerate(faulted.data[:9]) if index != 1]
        assert not any(others), f"FAULTS {list(faulted.data[:9])}: only motor 2 is faulted"
        scene.wait(
            f"MISSION_ITEM_REACHED of the NAV_LAND (item {count - 1})", direct,
            lambda m: m.seq == count - 1, ("MISSION_ITEM_REACHED",),
        )  # fmt: skip
        scene.wait("a disarmed heartbeat after touchdown", observer,
                   lambda m: not m.base_mode & ARMED, ("HEARTBEAT",))  # fmt: skip
        landed = scene.wait("GLOBAL_POSITION_INT after touchdown", direct,
                            lambda m: True, ("GLOBAL_POSITION_INT",))  # fmt: skip
        assert landed.relative_alt < 100, f"disarmed at {landed.relative_alt} mm above home"
        announced = [text for text in direct.texts if text.startswith("Fault:")]
        assert any("m2 speed 0.54" in text for text in announced), (
            f"no STATUSTEXT announced motor 2's fault: {direct.texts}"
        )
    finally:
        mavproxy.stop()


def test_mavproxy_reboot_reboots_the_vehicle_in_place(
    processes: Processes, tmp_path: Path, vehicle: VehicleProcess, stations: list[Observer]
) -> None:
    """MAVProxy's ``reboot`` (its misc module) over TCP: accepted, the vehicle process and
    MAVProxy's link stay up, and the telemetry MAVProxy forwards starts again from 0."""
    scene, out_port = standby_scene(vehicle, stations, vehicle.udp_url)
    mavproxy = MavProxy(processes, f"tcp:127.0.0.1:{vehicle.tcp_port}", tmp_path / "mavproxy",
                        MODULES + ",misc", out_port)  # fmt: skip
    scene.mavproxy = mavproxy
    try:
        scene.printed("parameter download", r"Received \d+ parameters")
        before = scene.wait(
            "an ATTITUDE past 1 s forwarded by MAVProxy", scene.observer,
            lambda m: m.time_boot_ms > 1000, ("ATTITUDE",),
        ).time_boot_ms  # fmt: skip
        mavproxy.send("reboot")
        scene.wait(
            "the reboot's COMMAND_ACK ACCEPTED forwarded by MAVProxy", scene.observer,
            lambda m: m.command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
            and m.result == mavlink.MAV_RESULT_ACCEPTED, ("COMMAND_ACK",),
        )  # fmt: skip
        scene.wait(
            "an ATTITUDE of the new boot forwarded by MAVProxy", scene.observer,
            lambda m: m.time_boot_ms < before, ("ATTITUDE",),
        )  # fmt: skip
        scene.wait(
            "a vehicle heartbeat of the new boot forwarded by MAVProxy", scene.observer,
            lambda m: m.get_srcComponent() == VEHICLE_COMPONENT, ("HEARTBEAT",),
        )  # fmt: skip
        assert vehicle.process.poll() is None, "a reboot in place keeps the process"
        assert mavproxy.process.poll() is None
    finally:
        mavproxy.stop()
