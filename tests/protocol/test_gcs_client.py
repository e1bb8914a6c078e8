"""``gcs_tools.client.Vehicle`` against a real vehicle: firmware-sim and its plant as processes,
lockstep at 5x real time, on free loopback ports (``tests.support.start_vehicle``).

Covered: the HEARTBEAT identity over TCP and UDP, the full parameter download against the
declared defaults, set (persisted across a restart) and reject, ``.parm`` load and its diff,
a GUIDED take-off, position targets, RTL and landing, refused commands with their reasons,
the ground-station heartbeat the vehicle's failsafe depends on, a lost link, and chunked
STATUSTEXT, including a STATUSTEXT of 50·k characters (it must end with an empty chunk) and
non-finite position targets (refused with a warning like every other bad target).

Synchronisation is never a sleep: every wait is a bounded wait on a condition (the client's
own ``telemetry.wait_for``, or ``recv_match`` with a timeout inside an overall bound).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymavlink import mavutil

from firmware_sim.parameters import PARAMETERS, read_parm
from firmware_sim.testing import free_port
from gcs_tools.client import ParameterNotFoundError, ParameterRejectedError, Vehicle
from gcs_tools.client.action import FORCE_ARM, POSITION_ONLY
from gcs_tools.client.params import float32, same_float32
from gcs_tools.errors import (
    CommandRefusedError,
    GcsConnectionError,
    GcsError,
    GcsTimeoutError,
    GcsUsageError,
)
from gcs_tools.vocabulary import MODES
from tests.support import (
    REPO_ROOT,
    Processes,
    VehicleProcess,
    connect_client,
    start_vehicle,
    stop_gracefully,
    vehicle_log,
)

pytestmark = pytest.mark.protocol

TABLE6 = REPO_ROOT / "params" / "table6-cascaded.parm"
BOUND_S = 20.0
"""Bound of every other wait."""


# --- identity ---------------------------------------------------------------------------------


def test_connect_over_tcp_and_udp_reports_arducopter_identity(
    vehicle: VehicleProcess,
) -> None:
    with (
        connect_client(vehicle) as tcp,
        connect_client(vehicle, vehicle.udp_url) as udp,
    ):
        for client in (tcp, udp):
            seen = client.telemetry.latest()
            assert (seen.vehicle_type, seen.autopilot) == ("QUADROTOR", "ARDUPILOTMEGA"), (
                f"{client.link.url}: HEARTBEAT identity {seen.vehicle_type}/{seen.autopilot}, "
                "expected QUADROTOR/ARDUPILOTMEGA"
            )
            assert client.link.target_system == 1, (
                f"{client.link.url}: system id {client.link.target_system}, not 1"
            )
            assert seen.mode == "LOITER" and seen.custom_mode == MODES["LOITER"], (
                f"{client.link.url}: boots in {seen.mode} ({seen.custom_mode}), expected LOITER (5)"
            )
            assert not seen.armed, f"{client.link.url}: armed at boot"
            # Streams arrive without asking: wait for the first position and attitude.
            found = client.telemetry.wait_for(
                lambda t: not math.isnan(t.relative_alt_m) and not math.isnan(t.roll_rad),
                "GLOBAL_POSITION_INT and ATTITUDE",
                BOUND_S,
            )
            assert abs(found.relative_alt_m) < 0.05, (
                f"{client.link.url}: on the ground at boot, relative_alt {found.relative_alt_m} m"
            )
            assert client.params.get("SYSID_THISMAV") == 1.0, (
                f"{client.link.url}: SYSID_THISMAV read back"
            )


def test_connect_to_a_port_nothing_listens_on_times_out_naming_url_and_timeout() -> None:
    url = f"tcp:127.0.0.1:{free_port()}"
    with pytest.raises(GcsTimeoutError) as caught:
        Vehicle.connect(url, timeout_s=0.5)
    message = str(caught.value)
    assert url in message and "0.5 s" in message, f"timeout message {message!r}"
    assert isinstance(caught.value, TimeoutError)


def test_malformed_urls_are_usage_errors() -> None:
    with pytest.raises(GcsUsageError, match="SCHEME:HOST:PORT"):
        Vehicle.connect("127.0.0.1:5760", timeout_s=0.5)
    with pytest.raises(GcsUsageError, match="port"):
        Vehicle.connect("tcp:127.0.0.1:notaport", timeout_s=0.5)


def test_close_stops_the_heartbeat_and_reader(vehicle: VehicleProcess) -> None:
    client = connect_client(vehicle)
    threads = [client.link._beater, client.link._reader]
    assert all(t.is_alive() for t in threads), "heartbeat and reader threads run while open"
    client.close()
    client.close()  # idempotent
    assert not any(t.is_alive() for t in threads), f"threads still alive after close: {threads}"
    with pytest.raises(GcsConnectionError):
        client.params.get("SMC_Z_K", timeout_s=1.0)


# --- parameters -------------------------------------------------------------------------------


def test_params_returns_every_parameter_with_its_default(client: Vehicle) -> None:
    values = client.params.all()
    assert client.params.count is not None
    assert len(values) == client.params.count, (
        f"{len(values)} parameters downloaded, PARAM_VALUE param_count {client.params.count}"
    )
    declared = {spec.name: spec.default for spec in PARAMETERS}
    assert set(values) == set(declared), (
        f"names differ: vehicle only {sorted(set(values) - set(declared))}, "
        f"declared only {sorted(set(declared) - set(values))}"
    )
    wrong = {n: (v, declared[n]) for n, v in values.items() if not same_float32(v, declared[n])}
    assert not wrong, f"(vehicle, default) of parameters off their defaults: {wrong}"
    assert values["SMC_Z_K"] == 155.5


def test_concurrent_reads_each_get_their_own_answer(client: Vehicle) -> None:
    names = ["SMC_Z_K", "SMC_Z_C", "WPNAV_SPEED", "FS_GCS_TIMEOUT", "SYSID_THISMAV", "RTL_ALT"]
    declared = {spec.name: float(spec.default) for spec in PARAMETERS}
    results: dict[str, float] = {}
    errors: list[BaseException] = []

    def read(name: str) -> None:
        try:
            results[name] = client.params.get(name)
        except BaseException as error:
            errors.append(error)

    threads = [threading.Thread(target=read, args=(name,)) for name in names * 3]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(BOUND_S)
    assert not errors, f"concurrent reads failed: {errors}"
    for name in names:
        assert same_float32(results[name], declared[name]), (
            f"{name} read {results[name]}, default {declared[name]}"
        )


def test_set_param_is_accepted_and_persists_across_a_restart(
    processes: Processes, tmp_path: Path
) -> None:
    params_file = tmp_path / "params.parm"
    first = start_vehicle(processes, params_file)
    with connect_client(first) as client:
        assert client.params.set("SMC_Z_K", 201.25) == 201.25
        assert client.params.set("WPNAV_SPEED", 0.7) == float32(0.7)
        assert client.params.get("SMC_Z_K") == 201.25
    stop_gracefully(first)
    second = start_vehicle(processes, params_file)
    with connect_client(second) as client:
        assert client.params.get("SMC_Z_K") == 201.25, (
            f"SMC_Z_K after a restart; log:\n{vehicle_log(second)}"
        )
        assert client.params.get("WPNAV_SPEED") == float32(0.7), "WPNAV_SPEED after a restart"


def test_rejected_values_and_unknown_names_change_nothing(client: Vehicle, tmp_path: Path) -> None:
    with pytest.raises(ParameterRejectedError) as caught:
        client.params.set("SMC_Z_K", 900)
    error = caught.value
    message = str(error)
    assert "900" in message and "maximum 500" in message, (
        f"rejection message {message!r} should name the value and the limit"
    )
    assert error.kept == 155.5 and error.error == "MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE", (
        f"kept {error.kept}, error {error.error!r}"
    )
    assert isinstance(error, ValueError)
    assert client.params.get("SMC_Z_K") == 155.5, "the value changed although the set was rejected"
    with pytest.raises(ParameterRejectedError, match="SMC_Z_K"):
        client.params.set("SMC_Z_K", math.nan)
    with pytest.raises(ParameterNotFoundError, match="NO_SUCH_PARAM"):
        client.params.set("NO_SUCH_PARAM", 1.0)

    bad = tmp_path / "bad.parm"
    bad.write_text("SMC_Z_K 160\nNOT_A_PARAM 1\n")
    with pytest.raises(ParameterNotFoundError, match=r"bad.parm:2 NOT_A_PARAM"):
        client.params.load(bad)
    assert client.params.get("SMC_Z_K") == 155.5, "a file with an unknown name was partly applied"


def test_load_params_sets_exactly_the_differing_values(client: Vehicle, tmp_path: Path) -> None:
    entries = {entry.name: entry.value for entry in read_parm(TABLE6)}
    already = "CSMC_Z_C_IN"  # make one line of the file already true on the vehicle
    client.params.set(already, entries[already])
    before = client.params.all()
    expected = {n for n, v in entries.items() if not same_float32(before[n], v)}
    # SMC_TYPE 1 (cascaded) is also the default: the file changes the 15 other gains.
    assert already not in expected and "SMC_TYPE" not in expected and len(expected) == 15

    planned = client.params.load(TABLE6, dry_run=True)
    assert {c.name for c in planned} == expected, "dry-run diff"
    assert client.params.all() == before, "a dry run changed parameters"

    changes = client.params.load(TABLE6)
    assert {c.name for c in changes} == expected, (
        f"load changed {sorted(c.name for c in changes)}, expected {sorted(expected)}"
    )
    for change in changes:
        assert same_float32(change.old, before[change.name]) and change.new == entries[change.name]
    after = client.params.all()
    for name, value in after.items():
        want = entries.get(name, before[name])
        assert same_float32(value, want), f"{name} = {value} after the load, expected {want}"
    assert client.params.load(TABLE6) == [], "a second load of the same file is not empty"

    saved = tmp_path / "saved.parm"
    client.params.save(saved)
    written = {entry.name: entry.value for entry in read_parm(saved)}
    assert set(written) == set(after), "the saved file does not hold every parameter"
    off = {n: (v, after[n]) for n, v in written.items() if not same_float32(v, after[n])}
    assert not off, f"(saved, vehicle) values that differ: {off}"
    assert client.params.diff(saved) == [], "the saved file differs from the vehicle"


# --- flight -----------------------------------------------------------------------------------


@contextmanager
def diagnosed(vehicle: VehicleProcess) -> Iterator[None]:
    """A lost link fails the test with the vehicle's exit status and log (why it went)."""
    try:
        yield
    except GcsConnectionError as error:
        pytest.fail(
            f"{error}; vehicle exit status {vehicle.process.poll()}, log:\n{vehicle_log(vehicle)}"
        )


def test_guided_takeoff_goto_rtl_land(client: Vehicle, vehicle: VehicleProcess) -> None:
    with diagnosed(vehicle):
        fly_guided_takeoff_goto_rtl_land(client)


def fly_guided_takeoff_goto_rtl_land(client: Vehicle) -> None:
    client.params.set("LAND_SPEED", 1.0)  # the default 0.5 m/s is slow for a test
    client.action.set_mode("GUIDED")
    client.action.arm()
    assert client.telemetry.latest().armed and client.telemetry.latest().mode == "GUIDED"
    client.action.takeoff(5.0)
    reached = client.telemetry.wait_altitude(5.0, 0.3, timeout_s=BOUND_S)
    assert abs(reached.relative_alt_m - 5.0) <= 0.3
    with pytest.raises(CommandRefusedError, match="flying"):
        client.action.disarm()  # in the air, unforced

    client.action.goto_local(2.0, -1.0, -5.0)
    client.telemetry.wait_for(
        lambda t: math.dist((t.north_m, t.east_m, t.down_m), (2.0, -1.0, -5.0)) < 0.3,
        "NED 2, -1, -5 m",
        BOUND_S,
    )
    home = client.telemetry.latest()
    # 2e-5 degrees of latitude north of here, 1.5 m higher: about 2.2 m north.
    north = math.radians(2e-5) * 6378137.0
    client.action.goto(home.lat_deg + 2e-5, home.lon_deg, 6.5)
    client.telemetry.wait_for(
        lambda t: (
            abs(t.north_m - (home.north_m + north)) < 0.3
            and abs(t.east_m - home.east_m) < 0.3
            and abs(t.relative_alt_m - 6.5) < 0.3
        ),
        f"{north:.2f} m north of NED {home.north_m:.2f}, {home.east_m:.2f} at 6.5 m",
        BOUND_S,
    )

    client.action.rtl()  # confirmed by a HEARTBEAT in RTL; it climbs toward RTL_ALT 15 m
    climbing = client.telemetry.wait_for(lambda t: t.relative_alt_m > 6.8, "the RTL climb", BOUND_S)
    assert climbing.mode == "RTL", climbing.summary()

    client.action.land()
    landed = client.telemetry.wait_disarmed(timeout_s=BOUND_S)
    assert landed.relative_alt_m < 0.1 and landed.mode == "LAND", landed.summary()


def test_arm_in_land_mode_is_refused_with_the_reason_and_force_arms(client: Vehicle) -> None:
    client.action.set_mode("LAND")
    with pytest.raises(CommandRefusedError) as caught:
        client.action.arm()
    error = caught.value
    assert error.result == "MAV_RESULT_DENIED", f"arm in LAND answered {error.result}"
    assert "LAND" in error.reason, f"reason {error.reason!r} should say why (LAND)"
    assert isinstance(error, RuntimeError)
    assert not client.telemetry.latest().armed
    client.action.arm(force=True)  # past the pre-arm checks
    assert client.telemetry.latest().armed, f"force-arm ({FORCE_ARM}) in LAND did not arm"
    client.action.disarm()
    assert not client.telemetry.latest().armed


def test_commands_out_of_place_are_refused_with_reasons(client: Vehicle) -> None:
    with pytest.raises(CommandRefusedError, match="takeoff needs GUIDED"):
        client.action.takeoff(5.0)  # in LOITER
    client.action.set_mode("GUIDED")
    with pytest.raises(CommandRefusedError, match="armed"):
        client.action.takeoff(5.0)
    with pytest.raises(CommandRefusedError, match=r"-3 m.*invalid|invalid.*-3"):
        client.action.takeoff(-3.0)
    with pytest.raises(CommandRefusedError, match="flying"):
        client.action.goto_local(1.0, 0.0, -2.0)  # on the ground
    with pytest.raises(CommandRefusedError, match="mission"):
        client.action.set_mode("AUTO")
    with pytest.raises(GcsUsageError, match="STABILIZE"):
        client.action.set_mode("STABILIZE")
    with pytest.raises(GcsUsageError, match="latitude"):
        client.action.goto(123.0, 8.0, 5.0)


FS_TIMEOUT_S = 3.0


def test_ground_station_heartbeat_holds_off_the_failsafe(
    processes: Processes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While the client is open its 1 Hz HEARTBEAT keeps the vehicle flying GUIDED; once it
    closes, the vehicle (FS_GCS_TIMEOUT 3 s) goes RTL, seen by a silent second client."""
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil picks its dialect from this
    # Capped: the failsafe times the client's heartbeats on the wall clock, and an uncapped
    # vehicle takes a whole core; on a busy 2-core machine that starved the client's beating
    # thread past the 1 s timeout (seen once). At 5x the vehicle mostly waits.
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm", ["--lockstep", "--speedup", "5"])
    client = connect_client(vehicle)  # waits for the vehicle
    observer = mavutil.mavlink_connection(
        vehicle.tcp_url, source_system=254, dialect="ardupilotmega", retries=0
    )
    try:
        with client, diagnosed(vehicle):
            # 3 s: the client beats at 1 Hz, and a 1 s timeout left no margin for a busy
            # machine's scheduling (it failed at load 1-9 in fresh-clone runs).
            client.params.set("FS_GCS_TIMEOUT", FS_TIMEOUT_S)
            client.action.set_mode("GUIDED")
            client.action.arm()
            client.action.takeoff(2.0)
            client.telemetry.wait_altitude(2.0, 0.3, timeout_s=BOUND_S)
            # 2.5 failsafe timeouts of wall clock with the client beating: no failsafe.
            with pytest.raises(GcsTimeoutError):
                client.telemetry.wait_for(
                    lambda t: t.mode != "GUIDED", "a mode change", 2.5 * FS_TIMEOUT_S
                )
            assert client.link.heartbeats_sent >= 7, (
                f"only {client.link.heartbeats_sent} heartbeats sent"
            )
        deadline = time.monotonic() + BOUND_S
        mode = None
        while time.monotonic() < deadline and mode != MODES["RTL"]:
            beat = observer.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if beat is not None and beat.type != mavutil.mavlink.MAV_TYPE_GCS:
                mode = int(beat.custom_mode)
        assert mode == MODES["RTL"], f"no GCS failsafe RTL after the client closed (mode {mode})"
    finally:
        observer.close()


def test_a_lost_link_fails_waiters_instead_of_hanging(vehicle: VehicleProcess) -> None:
    with connect_client(vehicle) as client:
        vehicle.process.send_signal(signal.SIGTERM)  # it closes its links, then exits
        with pytest.raises(GcsConnectionError, match="closed the connection"):
            client.telemetry.wait_for(lambda t: False, "something that never happens", BOUND_S)
        with pytest.raises(GcsError):
            client.params.get("SMC_Z_K", timeout_s=1.0)


# --- STATUSTEXT chunks ------------------------------------------------------------------------

PREARM_TEXT = "PreArm: bad parameters: {path}:1: SMC_Z_K = 900 rejected: above maximum 500; skipped"
"""The vehicle's refusal to arm with a bad line in its parameter file (its current wording)."""


def _vehicle_with_a_50k_character_refusal(processes: Processes, tmp_path: Path) -> VehicleProcess:
    """A vehicle whose parameter file has a bad line, named so that the arm refusal's text is
    an exact multiple of 50 characters: chunks of 50 and nothing shorter to end them."""
    base = len(PREARM_TEXT.format(path=tmp_path / ".parm"))
    padding = -base % 50 or 50
    params_file = tmp_path / ("p" * padding + ".parm")
    params_file.write_text("SMC_Z_K 900\n")
    return start_vehicle(processes, params_file)


def _refusal(client: Vehicle, vehicle: VehicleProcess) -> str:
    """The arm refusal's reason; RuntimeError (not an assertion) if the premise is off."""
    try:
        client.action.arm()
    except CommandRefusedError as error:
        reason = error.reason
    else:
        raise RuntimeError("premise: arming with a bad parameter file was not refused")
    if len(reason) % 50 or not reason.startswith("PreArm: bad parameters"):
        raise RuntimeError(
            f"premise: refusal {reason!r} ({len(reason)} characters) is not the expected "
            f"multiple of 50; update PREARM_TEXT. Log:\n{vehicle_log(vehicle)}"
        )
    return reason


def test_a_chunked_reason_without_an_end_marker_still_arrives_whole(
    processes: Processes, tmp_path: Path
) -> None:
    vehicle = _vehicle_with_a_50k_character_refusal(processes, tmp_path)
    with connect_client(vehicle) as client:
        reason = _refusal(client, vehicle)
        expected = PREARM_TEXT.format(path=vehicle.log_path.with_suffix(".parm"))
        assert reason == expected, f"reassembled {reason!r}, vehicle sent {expected!r}"


def test_a_statustext_of_50k_characters_marks_its_last_chunk(
    processes: Processes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MAVLINK20", "1")
    vehicle = _vehicle_with_a_50k_character_refusal(processes, tmp_path)
    with connect_client(vehicle) as client:
        observer = mavutil.mavlink_connection(
            vehicle.tcp_url, source_system=253, dialect="ardupilotmega", retries=0
        )
        try:
            # The observer must be known to the vehicle before the refusal is broadcast.
            observer.mav.param_request_read_send(client.link.target_system, 1, b"SYSID_THISMAV", -1)
            if observer.recv_match(type="PARAM_VALUE", blocking=True, timeout=BOUND_S) is None:
                raise RuntimeError("premise: the observer link got no PARAM_VALUE")
            reason = _refusal(client, vehicle)
            chunks: dict[int, list[str]] = {}
            deadline = time.monotonic() + BOUND_S
            while time.monotonic() < deadline:
                text = observer.recv_match(type="STATUSTEXT", blocking=True, timeout=1.0)
                if text is not None and text.id:
                    chunks.setdefault(int(text.id), []).append(str(text.text))
                    if "".join(chunks[int(text.id)]) == reason:
                        break
            else:
                raise RuntimeError(f"premise: the observer never saw {reason!r}: {chunks}")
            (identifier,) = [i for i, parts in chunks.items() if "".join(parts) == reason]
            # Barrier: whatever the vehicle sends after the last chunk comes before this answer.
            observer.mav.param_request_read_send(client.link.target_system, 1, b"SYSID_THISMAV", -1)
            while time.monotonic() < deadline:
                late = observer.recv_match(
                    type=["STATUSTEXT", "PARAM_VALUE"], blocking=True, timeout=1.0
                )
                if late is None or late.get_type() == "PARAM_VALUE":
                    break
                if int(late.id) == identifier:
                    chunks[identifier].append(str(late.text))
            sizes = [len(part) for part in chunks[identifier]]
            assert sizes[-1] < 50, (
                f"STATUSTEXT id {identifier} of {len(reason)} characters came as chunks of "
                f"{sizes} characters: none shorter than 50 marks the end"
            )
        finally:
            observer.close()


# --- position targets the client never sends ----------------------------------------------------


def test_non_finite_position_targets_are_refused_with_a_warning(
    vehicle: VehicleProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MAVLINK20", "1")
    connect_client(vehicle).close()  # waits until the vehicle is up
    raw = mavutil.mavlink_connection(
        vehicle.tcp_url, source_system=252, dialect="ardupilotmega", retries=0
    )
    mav = raw.mav
    try:
        targets = {
            "LOCAL_NED x=NaN": mavutil.mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                math.nan, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0,
            ),
            "GLOBAL_INT alt=NaN": mavutil.mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
                473977432, 85455942, math.nan, 0, 0, 0, 0, 0, 0, 0, 0,
            ),
        }  # fmt: skip
        answers: dict[str, list[tuple[int, str]]] = {}
        for label, target in targets.items():
            mav.send(target)
            # Barrier: a refusal of the target comes before this command's ACK.
            command = mavutil.mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
            mav.command_long_send(1, 1, command, 0, 0, 0, 0, 0, 0, 0, 0)
            texts: list[tuple[int, str]] = []
            deadline = time.monotonic() + BOUND_S
            while time.monotonic() < deadline:
                got = raw.recv_match(type=["STATUSTEXT", "COMMAND_ACK"], blocking=True, timeout=1)
                if got is None:
                    continue
                if got.get_type() == "COMMAND_ACK" and got.command == command:
                    break
                if got.get_type() == "STATUSTEXT":
                    texts.append((int(got.severity), str(got.text)))
            else:
                raise RuntimeError(f"premise: no ACK of the barrier after {label}")
            answers[label] = texts
        wrong = {
            label: texts or "nothing"
            for label, texts in answers.items()
            if not any(s == mavutil.mavlink.MAV_SEVERITY_WARNING for s, _ in texts)
            or any("failed:" in t for _, t in texts)
        }
        assert not wrong, f"expected a WARNING refusal of each; the vehicle sent {wrong}"
    finally:
        raw.close()
