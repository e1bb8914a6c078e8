"""The MAVLink parameter protocol of the running vehicle, driven by real pymavlink ground
stations: list, read by name and index, set with echo and broadcast, the stored type winning
over the one sent, every kind of rejection (exactly a STATUSTEXT naming the limit and the value
kept, then PARAM_ERROR, and no PARAM_VALUE; value unchanged), a set the vehicle cannot write
refused the same way (PERMISSION_DENIED), pymavlink's own ``mavset`` through a rejection and
the valid set after it, a set during a list download, persistence across a restart, the reset
to defaults, and messages for another system being ignored.

Most tests share one vehicle (module scope), because starting one costs more than the test;
each of them restores what it changed (in a ``finally``), and the ``shared`` fixture checks
before every test that the table is still at its defaults, so no test sees another's values.
The restart, the reset to defaults and the unwritable file start their own vehicle.

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside
a wall-clock bound that only a broken build reaches. Where the point is that something does
*not* happen, a PARAM_REQUEST_READ is sent after it: the vehicle handles messages in order
and answers at once, so anything the first message caused arrives before that answer.
"""

from __future__ import annotations

import math
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavparm
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.errors import number_text
from firmware_sim.parameters.parm import read_parm
from tests.mavlink_client import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    REAL32,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    Gcs,
    float32,
)
from tests.support import (
    Processes,
    VehicleProcess,
    alive,
    child_pids,
    start_two_station_vehicle,
    start_vehicle,
)

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

BOUND_S = 30.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""
INT8 = mavlink.MAV_PARAM_TYPE_INT8


DEFAULTS = {spec.name: float32(float(spec.default)) for spec in PARAMETERS}
"""Every parameter's default as PARAM_VALUE carries it (C-cast: integers as floats)."""


# --- vehicles -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shared_vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VehicleProcess]:
    """One vehicle for the tests that restore what they change."""
    tracker = Processes()
    try:
        yield start_vehicle(tracker, tmp_path_factory.mktemp("shared") / "vehicle.parm")
    finally:
        tracker.stop_all()


@pytest.fixture
def shared(shared_vehicle: VehicleProcess) -> Iterator[Callable[[str], Gcs]]:
    """Ground stations on the shared vehicle, whose table must be at its defaults."""
    checker = Gcs(
        shared_vehicle,
        shared_vehicle.tcp_url,
        component=GCS_COMPONENT + 9,
        bound_s=BOUND_S,
        standby=False,
    )
    table = download(checker)
    checker.close()
    changed = {n: v for n, (v, _, _) in table.items() if v != DEFAULTS[n]}
    assert not changed, f"an earlier test left non-default values on the shared vehicle: {changed}"
    made: list[Gcs] = []

    def make(transport: str) -> Gcs:
        url = shared_vehicle.tcp_url if transport == "tcp" else shared_vehicle.udp_url
        made.append(
            Gcs(
                shared_vehicle,
                url,
                component=GCS_COMPONENT + len(made),
                bound_s=BOUND_S,
                standby=False,
            )
        )
        return made[-1]

    yield make
    for gcs in made:
        gcs.close()


@pytest.fixture
def own_vehicle(processes: Processes, tmp_path: Path) -> VehicleProcess:
    return start_vehicle(processes, tmp_path / "vehicle.parm")


def all_indices(count: int) -> Callable[[Any], bool]:
    """A wait condition: true once PARAM_VALUE of ``count`` distinct indices went by."""
    indices: set[int] = set()

    def complete(message: Any) -> bool:
        indices.add(int(message.param_index))
        return len(indices) == count

    return complete


def download(gcs: Gcs) -> dict[str, tuple[float, int, int]]:
    """The whole table by PARAM_REQUEST_LIST: name -> (value, type, index); asserts that every
    index arrives exactly once with the right param_count."""
    start = gcs.mark()
    gcs.conn.mav.param_request_list_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT)
    count = len(PARAMETERS)
    gcs.wait(f"all {count} parameters", "PARAM_VALUE", all_indices(count))
    # Nothing more may follow: a read round-trip flushes what the download could still send.
    gcs.read_param("SYSID_THISMAV")
    values = [m for m in gcs.since(start, "PARAM_VALUE")][:-1]  # the read's answer last
    counts = {m.param_count for m in values}
    assert counts == {count}, f"param_count {sorted(counts)}, expected {count} (declared)"
    seen = sorted(m.param_index for m in values)
    assert seen == list(range(count)), (
        f"{len(values)} PARAM_VALUE for indices {seen}, expected each of 0..{count - 1} once"
    )
    return {str(m.param_id): (float(m.param_value), m.param_type, m.param_index) for m in values}


ANSWER_TYPES = ("PARAM_VALUE", "PARAM_ERROR", "STATUSTEXT")


def answer_types(gcs: Gcs, start: int) -> list[str]:
    """The types of the PARAM_VALUE, PARAM_ERROR and STATUSTEXT messages since ``start``, in
    order; the chunks of one STATUSTEXT (same non-zero id) count once."""
    kinds: list[str] = []
    chunked: int | None = None
    for message in gcs.since(start, ANSWER_TYPES):
        kind = message.get_type()
        if kind == "STATUSTEXT" and message.id != 0 and message.id == chunked:
            continue  # the next chunk of the text just counted
        chunked = int(message.id) if kind == "STATUSTEXT" else None
        kinds.append(kind)
    return kinds


# --- list and read --------------------------------------------------------------------------


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_param_request_list_yields_every_index_once(
    shared: Callable[[str], Gcs], transport: str
) -> None:
    table = download(shared(transport))
    for index, spec in enumerate(PARAMETERS):
        assert spec.name in table, f"{spec.name} (index {index}) missing from the list"
        value, param_type, at = table[spec.name]
        assert at == index, f"{spec.name} listed at index {at}, declared at {index}"
        assert param_type == int(spec.type), (
            f"{spec.name} param_type {param_type}, declared {int(spec.type)}"
        )
        assert value == DEFAULTS[spec.name], (
            f"{spec.name} = {value}, default {DEFAULTS[spec.name]} (C-cast float)"
        )


def test_param_request_read_by_name_and_by_index(shared: Callable[[str], Gcs]) -> None:
    gcs = shared("udp")
    by_name = gcs.read_param("SMC_Z_K")
    assert by_name.param_index == PARAMETERS.index_of("SMC_Z_K"), (
        f"SMC_Z_K read by name reports index {by_name.param_index}"
    )
    assert by_name.param_value == DEFAULTS["SMC_Z_K"] and by_name.param_type == REAL32, (
        f"SMC_Z_K = {by_name.param_value} type {by_name.param_type}, expected "
        f"{DEFAULTS['SMC_Z_K']} REAL32"
    )
    assert by_name.param_count == len(PARAMETERS)
    index = PARAMETERS.index_of("FS_GCS_ENABLE")
    by_index = gcs.read_param(index=index)
    assert by_index.param_id == "FS_GCS_ENABLE", f"index {index} answered {by_index.param_id!r}"
    assert (by_index.param_value, by_index.param_type) == (1.0, INT8), (
        f"FS_GCS_ENABLE = {by_index.param_value} type {by_index.param_type}, expected 1.0 INT8"
    )
    # A name of the full 16 characters travels without a NUL terminator.
    sixteen = gcs.read_param("FS_PLANT_TIMEOUT")
    assert sixteen.param_index == PARAMETERS.index_of("FS_PLANT_TIMEOUT")
    assert sixteen.param_value == DEFAULTS["FS_PLANT_TIMEOUT"]

    start = gcs.mark()
    gcs.conn.mav.param_request_read_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"", 999)
    error = gcs.wait("PARAM_ERROR for index 999", "PARAM_ERROR", since=start)
    assert (error.param_index, error.error) == (999, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST), (
        f"PARAM_ERROR index {error.param_index} error {error.error}, expected 999 DOES_NOT_EXIST"
    )
    assert answer_types(gcs, start) == ["STATUSTEXT", "PARAM_ERROR"], (
        f"answer to a read of index 999: {answer_types(gcs, start)}, expected the reason, then "
        "PARAM_ERROR"
    )


# --- set ------------------------------------------------------------------------------------


def test_accepted_set_is_echoed_and_broadcast_to_a_second_ground_station(
    processes: Processes, tmp_path: Path
) -> None:
    vehicle = start_two_station_vehicle(processes, tmp_path / "vehicle.parm")
    setter = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S, standby=False)
    watcher = Gcs(
        vehicle, vehicle.udp_url, component=GCS_COMPONENT + 1, bound_s=BOUND_S, standby=False
    )
    watched = watcher.mark()
    try:
        echo = setter.set_param("SMC_Z_K", 150.0)
        assert echo.param_value == 150.0 and echo.param_type == REAL32
        assert echo.param_index == PARAMETERS.index_of("SMC_Z_K")
        seen = watcher.wait(
            "the second GCS's PARAM_VALUE SMC_Z_K = 150",
            "PARAM_VALUE",
            lambda m: m.param_id == "SMC_Z_K" and m.param_value == 150.0,
            since=watched,
        )
        assert seen.param_count == len(PARAMETERS)
        assert watcher.value("SMC_Z_K") == 150.0, "SMC_Z_K read back by the second GCS"
    finally:
        setter.close()
        watcher.close()


def test_stored_type_wins_over_the_type_sent(shared: Callable[[str], Gcs]) -> None:
    gcs = shared("tcp")
    try:
        # MAVProxy sends every PARAM_SET as REAL32; SMC_TYPE is stored as INT8.
        echo = gcs.set_param("SMC_TYPE", 0.0, REAL32)
        assert echo.param_type == INT8, (
            f"PARAM_VALUE SMC_TYPE param_type {echo.param_type}, expected the stored INT8 ({INT8})"
        )
        assert echo.param_value == 0.0
        assert gcs.read_param("SMC_TYPE").param_type == INT8
    finally:
        gcs.set_param("SMC_TYPE", 1.0, INT8)


REJECTIONS = [
    ("SMC_Z_K", math.nan, "not a finite number"),
    ("SMC_Z_K", math.inf, "not a finite number"),
    ("SMC_Z_K", 900.0, "above maximum 500"),
    ("SMC_Z_K", -1.0, "below minimum 0"),
    ("FS_GCS_ENABLE", 3.0, "above maximum 2"),
    ("SMC_TYPE", 0.5, "not an integer"),
]


@pytest.mark.parametrize(
    ("name", "value", "reason"), REJECTIONS, ids=[f"{n}={v}" for n, v, _ in REJECTIONS]
)
def test_rejected_set_is_answered_by_its_reason_then_param_error_and_no_value(
    shared: Callable[[str], Gcs], name: str, value: float, reason: str
) -> None:
    """Exactly STATUSTEXT (name, value, limit, value kept), then PARAM_ERROR: no PARAM_VALUE,
    which MAVSDK would take as the answer to its next request (firmware_sim.mavlink.params)."""
    gcs = shared("tcp")
    old = DEFAULTS[name]
    start, texts = gcs.mark(), len(gcs.texts)
    gcs.send_set(name, value)
    gcs.read_param("SYSID_THISMAV")  # everything the set caused has arrived before this answer
    kinds = answer_types(gcs, start)
    assert kinds == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"], (
        f"answer to PARAM_SET {name} = {value}, then a read of SYSID_THISMAV: {kinds}, expected "
        "STATUSTEXT, PARAM_ERROR, then the read's PARAM_VALUE"
    )
    (error,) = gcs.since(start, "PARAM_ERROR")
    assert (error.target_system, error.target_component) == (GCS_SYSTEM, gcs.component), (
        f"PARAM_ERROR addressed to {error.target_system}/{error.target_component}"
    )
    assert error.param_id == name and error.param_index == PARAMETERS.index_of(name), (
        f"PARAM_ERROR names {error.param_id!r} index {error.param_index}"
    )
    assert error.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, (
        f"PARAM_ERROR error {error.error}, expected VALUE_OUT_OF_RANGE "
        f"({mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE})"
    )
    values = [m.param_id for m in gcs.since(start, "PARAM_VALUE")]
    assert values == ["SYSID_THISMAV"], f"PARAM_VALUE {values} after the rejected set of {name}"
    told = gcs.texts[texts:]
    prefix, kept = f"{name} = {number_text(value)} rejected: ", f"; kept {number_text(old)}"
    assert len(told) == 1 and told[0].startswith(prefix) and told[0].endswith(kept), (
        f"STATUSTEXT {told}, expected one '{prefix}...{kept}'"
    )
    assert reason in told[0], f"STATUSTEXT {told[0]!r} does not say {reason!r}"
    assert gcs.value(name) == old, f"{name} changed by a rejected set of {value}"


@pytest.mark.parametrize("name", ["NO_SUCH_PARAM", "ABCDEFGHIJKLMNOP"], ids=["short", "16-char"])
def test_set_of_an_unknown_name_is_refused(shared: Callable[[str], Gcs], name: str) -> None:
    gcs = shared("udp")
    start, texts = gcs.mark(), len(gcs.texts)
    gcs.send_set(name, 1.0)
    gcs.read_param("SYSID_THISMAV")  # everything the set caused has arrived before this answer
    kinds = answer_types(gcs, start)
    assert kinds == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"], (
        f"answer to PARAM_SET {name}, then a read of SYSID_THISMAV: {kinds}, expected "
        "STATUSTEXT, PARAM_ERROR, then the read's PARAM_VALUE"
    )
    (error,) = gcs.since(start, "PARAM_ERROR")
    assert (error.param_id, error.param_index) == (name, -1), (
        f"PARAM_ERROR names {error.param_id!r} index {error.param_index}, sent {name!r}"
    )
    assert error.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, (
        f"PARAM_ERROR error {error.error}, expected DOES_NOT_EXIST"
    )
    told = gcs.texts[texts:]
    assert told == [f"PARAM_SET {name!r}: no such parameter"], f"STATUSTEXT {told}"
    values = [m.param_id for m in gcs.since(start, "PARAM_VALUE")]
    assert values == ["SYSID_THISMAV"], f"PARAM_VALUE {values} for an unknown name"


def test_a_set_that_cannot_be_written_is_refused_with_permission_denied(
    processes: Processes, tmp_path: Path
) -> None:
    """The parameter file's directory replaced by a plain file (so even root cannot write
    there): a valid set is refused as a rejection is, STATUSTEXT (naming the file) then
    PARAM_ERROR PERMISSION_DENIED and no PARAM_VALUE, and the old value stays in force."""
    folder = tmp_path / "params"
    folder.mkdir()
    vehicle = start_vehicle(processes, folder / "vehicle.parm")
    gcs = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S, standby=False)
    try:
        folder.rename(tmp_path / "moved")  # the vehicle's open log moves with it
        folder.write_text("not a directory\n")
        start, texts = gcs.mark(), len(gcs.texts)
        gcs.send_set("SMC_Z_K", 150.0)
        error = gcs.wait("PARAM_ERROR for SMC_Z_K", "PARAM_ERROR", since=start)
        gcs.read_param("SYSID_THISMAV")  # everything the set caused has arrived before this
        kinds = answer_types(gcs, start)
        assert kinds == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"], (
            f"answer to an unwritable PARAM_SET, then a read of SYSID_THISMAV: {kinds}"
        )
        assert error.error == mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED, (
            f"PARAM_ERROR error {error.error}, expected PERMISSION_DENIED"
        )
        assert (error.param_id, error.param_index) == ("SMC_Z_K", PARAMETERS.index_of("SMC_Z_K"))
        told = gcs.texts[texts:]
        assert len(told) == 1 and told[0].startswith("cannot write parameter file "), (
            f"STATUSTEXT {told}, expected one 'cannot write parameter file ...'"
        )
        values = [m.param_id for m in gcs.since(start, "PARAM_VALUE")]
        assert values == ["SYSID_THISMAV"], f"PARAM_VALUE {values} after the refused set"
        assert gcs.value("SMC_Z_K") == DEFAULTS["SMC_Z_K"], "SMC_Z_K changed, though not written"
    finally:
        gcs.close()


def test_pymavlink_mavset_reports_a_rejection_and_then_sets_a_valid_value(
    shared: Callable[[str], Gcs],
) -> None:
    """pymavlink's own setter (``MAVParmDict.mavset``): waiting for a PARAM_VALUE, it repeats
    the refused set and returns False with its cache untouched; the valid set after it is
    echoed and read back. (Were the old value echoed, ``mavset`` would return True and cache
    the refused value.)"""
    gcs = shared("tcp")
    cache = mavparm.MAVParmDict()
    try:
        # mavset reads the connection itself (3 sends, a second each, for the refusal).
        assert cache.mavset(gcs.conn, "SMC_Z_K", 900.0) is False, "mavset took 900 as set"
        assert "SMC_Z_K" not in cache, f"mavset cached {cache.get('SMC_Z_K')} for a refusal"
        assert cache.mavset(gcs.conn, "SMC_Z_K", 150.0) is True, "mavset of a valid 150 failed"
        assert cache["SMC_Z_K"] == 150.0, f"mavset cached {cache['SMC_Z_K']}"
        assert gcs.value("SMC_Z_K") == 150.0, "SMC_Z_K read back after the valid set"
    finally:
        gcs.set_param("SMC_Z_K", DEFAULTS["SMC_Z_K"])


def test_set_during_a_list_download_completes_both(shared: Callable[[str], Gcs]) -> None:
    gcs = shared("tcp")
    count = len(PARAMETERS)
    start = gcs.mark()
    # One write: both reach the vehicle in one read, so the set lands while the whole
    # download is still queued.
    request = gcs.conn.mav.param_request_list_encode(VEHICLE_SYSTEM, VEHICLE_COMPONENT)
    setting = gcs.conn.mav.param_set_encode(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"WPNAV_SPEED", 3.5, REAL32
    )
    try:
        gcs.conn.write(request.pack(gcs.conn.mav) + setting.pack(gcs.conn.mav))
        gcs.wait(f"all {count} parameters", "PARAM_VALUE", all_indices(count))
        assert gcs.value("WPNAV_SPEED") == 3.5, "WPNAV_SPEED after the set during the download"
        values = gcs.since(start, "PARAM_VALUE")[:-1]
        index = PARAMETERS.index_of("WPNAV_SPEED")
        others = sorted(m.param_index for m in values if m.param_index != index)
        assert others == [i for i in range(count) if i != index], (
            f"download during a set: indices {others}, expected every other index once"
        )
        speeds = [m.param_value for m in values if m.param_index == index]
        assert 3.5 in speeds and len(speeds) <= 2, (
            f"WPNAV_SPEED values {speeds}: expected the set's 3.5 (and its list entry)"
        )
    finally:
        gcs.set_param("WPNAV_SPEED", DEFAULTS["WPNAV_SPEED"])


def test_set_for_another_system_changes_nothing(shared: Callable[[str], Gcs]) -> None:
    gcs = shared("tcp")
    start = gcs.mark()
    gcs.send_set("SMC_Z_K", 150.0, target=42)
    answer = gcs.read_param("SMC_Z_K")
    assert answer.param_value == DEFAULTS["SMC_Z_K"], (
        f"SMC_Z_K = {answer.param_value} after a PARAM_SET to system 42"
    )
    caused = [m.get_type() for m in gcs.history[start:] if m.get_type().startswith("PARAM")]
    assert caused == ["PARAM_VALUE"], f"answers to a PARAM_SET for system 42: {caused}"


# --- persistence and reset ------------------------------------------------------------------


def kill(vehicle: VehicleProcess) -> None:
    """SIGKILL the firmware and its plant: no chance to save anything on the way out."""
    children = child_pids(vehicle.process.pid)
    vehicle.process.send_signal(signal.SIGKILL)
    vehicle.process.wait(BOUND_S)
    for pid in children:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + BOUND_S
    while any(alive(pid) for pid in children):
        assert time.monotonic() < deadline, f"plant {children} still running after the firmware"
        time.sleep(0.05)


def test_accepted_values_persist_across_a_restart(processes: Processes, tmp_path: Path) -> None:
    params_file = tmp_path / "vehicle.parm"
    first = start_vehicle(processes, params_file)
    gcs = Gcs(first, first.tcp_url, bound_s=BOUND_S, standby=False)
    gcs.set_param("SMC_Z_K", 150.0)
    gcs.set_param("FS_GCS_ENABLE", 2.0, INT8)
    gcs.close()
    kill(first)

    second = start_vehicle(processes, params_file)
    gcs = Gcs(second, second.udp_url, bound_s=BOUND_S, standby=False)
    table = download(gcs)
    changed = {n: v for n, (v, _, _) in table.items() if v != DEFAULTS[n]}
    assert changed == {"SMC_Z_K": 150.0, "FS_GCS_ENABLE": 2.0}, (
        f"after a restart on {params_file.name} the non-defaults are {changed}"
    )
    gcs.close()


def test_preflight_storage_reset_restores_defaults_only_disarmed(
    own_vehicle: VehicleProcess,
) -> None:
    gcs = Gcs(own_vehicle, own_vehicle.tcp_url, bound_s=BOUND_S, standby=False)
    gcs.set_param("SMC_Z_K", 150.0)
    gcs.set_param("RTL_ALT", 8.0)
    reset = mavlink.MAV_CMD_PREFLIGHT_STORAGE

    ack = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"arm on the ground: result {ack.result}"
    ack = gcs.command(reset, 2)
    assert ack.result == mavlink.MAV_RESULT_DENIED, f"reset while armed: result {ack.result}"
    assert gcs.value("SMC_Z_K") == 150.0, "SMC_Z_K reset while armed"
    ack = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"disarm on the ground: result {ack.result}"

    start = gcs.mark()
    ack = gcs.command(reset, 2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"reset while disarmed: result {ack.result}"
    gcs.read_param("SYSID_THISMAV")
    told = {m.param_id: m.param_value for m in gcs.since(start, "PARAM_VALUE")}
    assert told.get("SMC_Z_K") == DEFAULTS["SMC_Z_K"] and told.get("RTL_ALT") == 15.0, (
        f"PARAM_VALUE broadcasts after the reset: {told}, expected SMC_Z_K and RTL_ALT defaults"
    )
    table = download(gcs)
    changed = {n: v for n, (v, _, _) in table.items() if v != DEFAULTS[n]}
    assert not changed, f"non-default values after MAV_CMD_PREFLIGHT_STORAGE 2: {changed}"
    gcs.close()


def test_a_realtime_set_is_written_off_the_loop_thread_before_its_echo(
    processes: Processes, tmp_path: Path
) -> None:
    params_file = tmp_path / "vehicle.parm"
    vehicle = start_vehicle(processes, params_file, ["--log-level", "INFO"])  # realtime
    gcs = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S, standby=False)
    for value in (150.0, 151.5, 152.0, 153.25, 154.0):
        gcs.set_param("SMC_Z_K", value)
        # Read the file at once: the echo may only go out once the value is durable.
        written = {entry.name: entry.value for entry in read_parm(params_file)}
        assert written.get("SMC_Z_K") == value, (
            f"PARAM_VALUE SMC_Z_K = {value} echoed, but {params_file.name} holds {written}"
        )
    gcs.close()
    log = vehicle.log_path.read_text(errors="replace")
    threads = set(re.findall(r"parameter file written on thread (\S+)", log))
    assert threads == {"param-writer"}, (
        f"parameter writes ran on threads {threads or 'none logged'}, expected only the "
        f"background writer (the loop runs on MainThread):\n{log[-2000:]}"
    )
