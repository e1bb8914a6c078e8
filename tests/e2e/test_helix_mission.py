"""The paper's fault experiment as a user runs it over MAVLink, in lockstep: the helix of
eqs (31)-(33) written by ``gcs mission helix``, uploaded by ``gcs mission upload``, the
cascaded SMC with Table 2 gains loaded from ``params/table2-cascaded.parm``, the paper's
faults injected by ``gcs fault inject`` (motor 2 loses 54 % of its speed 20 s after arming,
motor 1 55 % at 40 s), ``gcs action mode AUTO`` and ``gcs action arm``: the mission starts on
the arming tick, flies 100 s of helix and lands. The flown trajectory comes from the firmware's
run file (``--out``), written when the firmware is stopped after touchdown.

Tracking is measured as the distance from each recorded position to the nearest point of the
analytic helix (the mission's reference moves along chords at the commanded speed, so it is
not time-aligned with the analytic t), over the rows where the mission flies the helix (its
setpoint is within 1 cm of the curve, which excludes the climb to the helix's start and the
landing) and after the take-off transient, the first 10 s after arming (the same 10 s the
scripted flights exclude).

The same module flies the mission a second time through the client library instead of the
CLI, armed at a later vehicle time, with the plant in the firmware's process (``--plant
inproc``) instead of a ``plant-sim`` child: the two trajectories relative to arming must be
identical bit for bit (the determinism the pytest plugin promises, across plant placements).
A third flight is the second's after a reboot in place: the vehicle first takes off in GUIDED,
lands and disarms (its controller memory, metrics, mode and mission progress all move), is
rebooted with MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, and then flies the library sequence: relative
to arming it must be identical bit for bit to the flight of a fresh start.

The flights are module-scoped, so each is flown once for all the assertions on it.
"""

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_sim.testing import (
    CONNECT_BOUND_S,
    VehicleProcess,
    launch_vehicle,
    wait_vehicle_time,
)
from gcs_tools.client import Vehicle
from gcs_tools.missions import Helix, read_mission
from tests.support import REPO_ROOT, expect, gcs

HELIX = Helix()
"""The paper's helix: centre (10, 10), radius 10 m, 0.1 rad/s, climb 0.1 m/s, 100 s."""
PARAMS = REPO_ROOT / "params" / "table2-cascaded.parm"
PAPER_FAULTS = (("2", "0.54", "20"), ("1", "0.55", "40"))
"""(motor, speed loss, seconds after arming)."""
FLIGHT_BOUND_S = 600.0
"""Wall bound on one 100 s flight (about 20 s on an idle 2-core machine); not a speed test."""
TRANSIENT_S = 10.0
ON_HELIX_M = 0.01
TRACKING_LIMIT_M = 3.0
TILT_LIMIT_RAD = 1.2
TICK_US = 2500
EXTRA_GROUND_S = 3.0
COMPARED_S = 45.0
"""Vehicle seconds after arming over which the second flight is compared with the first."""
"""The second flight waits this much longer on the ground before arming."""


@dataclass
class Flight:
    """One flight's run file, cut at arming: row 0 is the first tick after the arming tick."""

    rows: dict[str, np.ndarray[Any, Any]]
    armed_at_us: int
    """Vehicle time of the tick that handled the arming command."""
    statustexts: list[str]


def analytic_helix(t: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Eqs (31)-(33) in the run file's world frame (x North, y West, z up; home at the
    helix's start, 1 m up: the mission must take off before it flies)."""
    angle = HELIX.rate * t
    return np.stack(
        [
            HELIX.radius * np.cos(angle) - HELIX.radius,
            HELIX.radius * np.sin(angle),
            HELIX.start_height + HELIX.climb * t,
        ],
        axis=-1,
    )


def distance_to_helix(points: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Distance (m) from each point (N, 3) to the nearest point of the analytic helix over
    t in [0, duration]: a first guess of t from the angle about the centre, then the nearest
    of a 10 ms grid ±1 s around it, then of a 0.1 ms grid ±10 ms around that (at 1 m/s, a
    0.1 ms grid is 0.05 mm from the true nearest point)."""
    centre = np.array([-HELIX.radius, 0.0])
    angle = np.unwrap(np.arctan2(points[:, 1] - centre[1], points[:, 0] - centre[0]))
    guess = angle / HELIX.rate
    distance = np.empty(len(points))
    for first in range(0, len(points), 5000):  # bounded memory: 5000 x 201 candidates
        chunk = points[first : first + 5000]
        best_t = guess[first : first + 5000]
        rows = np.arange(len(chunk))
        for half_width, step in ((1.0, 1e-2), (1e-2, 1e-4)):
            offsets = np.arange(-half_width, half_width + step / 2, step)
            t = np.clip(best_t[:, None] + offsets[None, :], 0.0, HELIX.duration)
            gaps = np.sqrt(((analytic_helix(t) - chunk[:, None, :]) ** 2).sum(axis=-1))
            nearest = gaps.argmin(axis=1)
            best_t = t[rows, nearest]
        distance[first : first + len(chunk)] = gaps[rows, nearest]
    return distance


def cut_at_arming(out: Path) -> tuple[dict[str, np.ndarray[Any, Any]], int]:
    """The run file's rows from the first tick after arming to the last tick before the
    motors stop at touchdown, and the arming tick's time. Before arming the motors are
    stopped (command 0); armed, they turn (idle or flying) until the disarm."""
    with np.load(out) as data:
        run = {name: data[name] for name in data.files if name != "metadata"}
    turning = np.flatnonzero(run["control"][:, 0:4].any(axis=1))
    assert len(turning), f"the motors never turned in {out}"
    first, last = int(turning[0]), int(turning[-1])
    assert np.all(np.diff(turning) == 1), "the motors stopped and started again in flight"
    rows = {name: value[first : last + 1] for name, value in run.items() if name != "metrics"}
    return rows, int(run["time_us"][first]) - TICK_US


def connect(url: str) -> Vehicle:
    client = Vehicle.connect(url, timeout_s=CONNECT_BOUND_S)
    client.link.timeout_s = 60.0
    return client


def finish(vehicle: VehicleProcess, client: Vehicle | None) -> str:
    """Close the client and stop the firmware as Ctrl-C does (it writes its run file); "" if
    it exited 0, else what went wrong (asserted by the caller after its ``finally``, so that
    an error of the flight itself is not hidden)."""
    if client is not None:
        client.close()
    status = vehicle.finish()
    vehicle.stop()
    return "" if status == 0 else f"firmware exit {status}: {vehicle.log_path.read_text()[-2000:]}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("helix-mission")


@pytest.fixture(scope="module")
def mission_file(workdir: Path) -> Path:
    path = workdir / "helix.waypoints"
    expect(gcs("mission", "helix", str(path), "--land"), 0)
    return path


@pytest.fixture(scope="module")
def cli_flight(workdir: Path, mission_file: Path) -> Iterator[Flight]:
    """The mission flown with the ``gcs`` CLI, as a user types it."""
    out = workdir / "cli.npz"
    vehicle = launch_vehicle(
        workdir / "cli.parm", ["--lockstep", "--plant", "process", "--out", str(out)]
    )
    watcher: Vehicle | None = None
    try:
        watcher = connect(vehicle.udp_url)  # watches; the CLI does everything
        url = ("--connect", vehicle.tcp_url)
        expect(gcs(*url, "params", "load", str(PARAMS)), 0)
        expect(gcs(*url, "mission", "upload", str(mission_file)), 0)
        for motor, loss, at in PAPER_FAULTS:
            injected = gcs(*url, "fault", "inject", "--motor", motor, "--type", "speed",
                           "--loss", loss, "--at", at)  # fmt: skip
            expect(injected, 0)
            assert f"FLT_START_M{motor} = {at}" in injected.stdout, injected.stdout
        expect(gcs(*url, "action", "mode", "AUTO"), 0)
        expect(gcs(*url, "action", "arm"), 0)
        last = len(read_mission(mission_file).all_items()) - 1
        watcher.mission.wait_reached(last, FLIGHT_BOUND_S)  # NAV_LAND is reached on touchdown
        watcher.telemetry.wait_disarmed(60.0)
        texts = [text.text for text in watcher.telemetry.statustexts()]
    finally:
        problem = finish(vehicle, watcher)
    assert not problem, problem
    rows, armed_at_us = cut_at_arming(out)
    yield Flight(rows, armed_at_us, texts)


@pytest.fixture(scope="module")
def library_flight(workdir: Path, mission_file: Path, cli_flight: Flight) -> Iterator[Flight]:
    """The same mission file, parameters and faults through the client library, armed
    later in vehicle time, with the plant in process, flown for :data:`COMPARED_S` after
    arming."""
    out = workdir / "library.npz"
    vehicle = launch_vehicle(workdir / "library.parm", ["--lockstep", "--out", str(out)])
    client: Vehicle | None = None
    try:
        client = connect(vehicle.tcp_url)
        texts = fly_library_sequence(client, mission_file, cli_flight.armed_at_us)
    finally:
        problem = finish(vehicle, client)
    assert not problem, problem
    rows, armed_at_us = cut_at_arming(out)
    yield Flight(rows, armed_at_us, texts)


def test_cascaded_smc_flies_the_helix_mission_through_the_papers_faults(
    cli_flight: Flight,
) -> None:
    rows = cli_flight.rows
    since_arming_s = (rows["time_us"] - cli_flight.armed_at_us) / 1e6
    position, setpoint = rows["state"][:, 0:3], rows["setpoint"][:, 0:3]
    on_helix = distance_to_helix(setpoint) <= ON_HELIX_M
    helix_s = on_helix.sum() * TICK_US / 1e6
    assert abs(helix_s - HELIX.duration) < 5.0, (
        f"the mission's setpoint was within {ON_HELIX_M} m of the helix for {helix_s:.1f} s, "
        f"expected about {HELIX.duration:g} s"
    )
    judged = on_helix & (since_arming_s >= TRANSIENT_S)
    errors = distance_to_helix(position[judged])
    worst, rms = float(errors.max()), float(np.sqrt((errors**2).mean()))
    print(f"distance to the analytic helix after {TRANSIENT_S:g} s: max {worst:.3f} m, "
          f"RMS {rms:.3f} m over {judged.sum()} ticks")  # fmt: skip
    assert worst < TRACKING_LIMIT_M, (
        f"max distance to the analytic helix {worst:.3f} m (RMS {rms:.3f} m) after the first "
        f"{TRANSIENT_S:g} s, limit {TRACKING_LIMIT_M} m"
    )
    roll, pitch = rows["state"][:, 6], rows["state"][:, 7]
    tilt = float(np.maximum(np.abs(roll), np.abs(pitch)).max())
    assert tilt < TILT_LIMIT_RAD, f"max tilt {tilt:.3f} rad, limit {TILT_LIMIT_RAD} (upright)"
    landed = position[-1]
    assert landed[2] < 0.05, f"the flight ended {landed[2]:.3f} m above the ground"
    end = analytic_helix(np.array([HELIX.duration]))[0]
    assert math.dist(landed[0:2], end[0:2]) < TRACKING_LIMIT_M, (
        f"landed at {landed[0:2]}, the helix ends above {end[0:2]}"
    )


def test_the_faults_start_20_and_40_s_after_arming_and_are_announced(cli_flight: Flight) -> None:
    rows = cli_flight.rows
    since_arming_us = rows["time_us"] - cli_flight.armed_at_us
    speed_loss = rows["faults"][:, 0:4]
    for motor, loss, at in PAPER_FAULTS:
        column = speed_loss[:, int(motor) - 1]
        onset = int(np.flatnonzero(column > 0)[0])
        assert since_arming_us[onset] == round(float(at) * 1e6), (
            f"motor {motor}'s speed loss began {since_arming_us[onset] / 1e6} s after arming, "
            f"scheduled at {at} s"
        )
        assert np.allclose(column[onset:], float(loss), atol=1e-6), f"motor {motor} magnitude"
    assert not speed_loss[:, [2, 3]].any(), "motors 3 and 4 must stay healthy"
    announced = [text for text in cli_flight.statustexts if text.startswith("Fault:")]
    assert any("m1 speed 0.55" in text and "m2 speed 0.54" in text for text in announced), (
        f"no STATUSTEXT announces both faults: {announced}"
    )


PRE_REBOOT_TAKEOFF_M = 2.0


def fly_library_sequence(client: Vehicle, mission_file: Path, armed_at_us: int) -> list[str]:
    """Parameters, mission and faults through the library, AUTO, armed :data:`EXTRA_GROUND_S`
    later in vehicle time than ``armed_at_us``, then :data:`COMPARED_S` of flight; the
    STATUSTEXT seen."""
    client.params.load(PARAMS)
    client.mission.upload(read_mission(mission_file))
    for motor, loss, at in PAPER_FAULTS:
        client.faults.inject(int(motor), "speed", float(loss), float(at))
    client.action.set_mode("AUTO")
    # Arm later in vehicle time than the CLI flight did: the flight must not care.
    ground_s = armed_at_us / 1e6 + EXTRA_GROUND_S
    wait_vehicle_time(client, max(0.0, ground_s - client.telemetry.latest().time_boot_ms / 1e3))
    client.action.arm()
    # Past both fault onsets (20 s, 40 s) is enough to compare; the rest of the helix is
    # the first flight's alone, which keeps the suite a few seconds shorter.
    wait_vehicle_time(client, COMPARED_S, FLIGHT_BOUND_S)
    return [text.text for text in client.telemetry.statustexts()]


@pytest.fixture(scope="module")
def rebooted_flight(workdir: Path, mission_file: Path, cli_flight: Flight) -> Iterator[Flight]:
    """The library flight on a vehicle that flew, landed and was rebooted in place first."""
    out = workdir / "rebooted.npz"
    vehicle = launch_vehicle(workdir / "rebooted.parm", ["--lockstep", "--out", str(out)])
    client: Vehicle | None = None
    try:
        client = connect(vehicle.tcp_url)
        client.action.set_mode("GUIDED")
        client.action.arm()
        client.action.takeoff(PRE_REBOOT_TAKEOFF_M)
        client.telemetry.wait_altitude(PRE_REBOOT_TAKEOFF_M, timeout_s=FLIGHT_BOUND_S)
        client.action.land()
        client.telemetry.wait_disarmed(FLIGHT_BOUND_S)
        client.action.reboot()
        texts = fly_library_sequence(client, mission_file, cli_flight.armed_at_us)
    finally:
        problem = finish(vehicle, client)
    assert not problem, problem
    before_reboot, _ = cut_at_arming(out.with_name("rebooted.boot1.npz"))
    assert before_reboot["state"][:, 2].max() > PRE_REBOOT_TAKEOFF_M / 2, "no flight before"
    rows, armed_at_us = cut_at_arming(out)
    yield Flight(rows, armed_at_us, texts)


def assert_identical_relative_to_arming(first: Flight, second: Flight) -> None:
    """``second`` (flown for :data:`COMPARED_S` after arming) equals ``first`` bit for bit,
    tick by tick from arming."""
    assert second.armed_at_us > first.armed_at_us, (
        f"the second flight armed at {second.armed_at_us} µs, not after the first "
        f"({first.armed_at_us} µs): the test would not show anything"
    )
    ticks = len(second.rows["time_us"])  # the second flight stops after COMPARED_S
    assert COMPARED_S * 1e6 / TICK_US <= ticks <= len(first.rows["time_us"]), (
        f"second flight of {ticks} ticks, first of {len(first.rows['time_us'])}; expected at "
        f"least {COMPARED_S:g} s of the second"
    )
    assert np.array_equal(
        first.rows["time_us"][:ticks] - first.armed_at_us,
        second.rows["time_us"] - second.armed_at_us,
    ), "tick times relative to arming differ"
    for name in ("state", "setpoint", "control", "plant", "faults"):
        same = first.rows[name][:ticks] == second.rows[name]
        if not same.all():
            row = int(np.flatnonzero(~same.all(axis=1))[0])
            pytest.fail(
                f"{name} differs from {row * TICK_US / 1e6:.4f} s after arming: "
                f"{first.rows[name][row]} vs {second.rows[name][row]}"
            )


def test_two_flights_armed_at_different_times_are_identical_relative_to_arming(
    cli_flight: Flight, library_flight: Flight
) -> None:
    assert_identical_relative_to_arming(cli_flight, library_flight)


def test_a_flight_after_a_reboot_in_place_is_identical_to_one_after_a_fresh_start(
    cli_flight: Flight, rebooted_flight: Flight
) -> None:
    assert_identical_relative_to_arming(cli_flight, rebooted_flight)
