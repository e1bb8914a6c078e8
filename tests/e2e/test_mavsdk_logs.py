"""MAVSDK's LogFiles plugin (the 4.x native binding) as a real client of the log service: it
lists the vehicle's logs with their sizes and downloads one byte-identical to the file.

The vehicle arms and disarms on the ground first (MAVSDK's Action plugin), so that it has a
boot log and a short flight log that are both closed: their files no longer change.
"""

import threading
import time
from pathlib import Path
from typing import Any

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.log_files import LogFiles, LogFilesResult
from mavsdk.plugins.telemetry import Telemetry

from firmware_sim.testing import free_port
from firmware_sim.wire.dataflash import read_log
from tests.support import Processes, start_vehicle

BOUND_S = 60.0
"""Bound on each wait, so a broken build fails instead of hanging; not a speed assertion."""


def wait_until(condition: Any, what: str) -> None:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.1)  # polling MAVSDK's latest-value getters and a file; bounded
    raise AssertionError(f"{what} not within {BOUND_S:g} s")


def _closed(path: Path) -> bool:
    """The flight log is complete once it ends with the disarming."""
    if not path.exists():
        return False
    log = read_log(path.read_bytes())
    names = [m.name for m in log.messages]
    if log.torn_tail_bytes or "ARM" not in names:
        return False
    # The disarming and what is told about it are written together, as the log's last chunk.
    last_arm = len(names) - 1 - names[::-1].index("ARM")
    tail = names[last_arm + 1 :]
    return log.messages[last_arm]["ArmState"] == 0 and set(tail) <= {"MSG"}


def test_mavsdk_lists_and_downloads_a_log_byte_identical(
    processes: Processes, tmp_path: Path
) -> None:
    port = free_port()
    vehicle = start_vehicle(
        processes,
        tmp_path / "params.parm",
        ["--lockstep", "--speedup", "2", "--mavlink", f"udpout:127.0.0.1:{port}"],
    )
    logs = tmp_path / "params-logs"  # testing.launch_vehicle: <params stem>-logs
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = sdk.first_autopilot(BOUND_S)
    assert system is not None, f"MAVSDK found no autopilot: {vehicle.log_path.read_text()}"
    telemetry, action, log_files = Telemetry(system), Action(system), LogFiles(system)
    wait_until(telemetry.health_all_ok, "MAVSDK health_all_ok")
    action.arm()
    wait_until(telemetry.armed, "armed")
    action.disarm()
    wait_until(lambda: _closed(logs / "00000002.BIN"), "the flight log closed")

    entries = log_files.get_entries()
    sizes = [(logs / f"{n:08d}.BIN").stat().st_size for n in (1, 2)]
    assert [e.size_bytes for e in entries] == sizes, f"MAVSDK entries {[vars(e) for e in entries]}"
    results: list[Any] = []
    done = threading.Event()

    def progress(result: LogFilesResult, data: Any, _user: Any) -> None:
        if result != LogFilesResult.NEXT:
            results.append(result)
            done.set()

    target = tmp_path / "mavsdk-2.bin"
    log_files.download_log_file_async(entries[1], str(target), progress)
    assert done.wait(BOUND_S), "MAVSDK's download did not finish"
    assert results == [LogFilesResult.SUCCESS], f"MAVSDK download result {results}"
    assert target.read_bytes() == (logs / "00000002.BIN").read_bytes(), (
        f"MAVSDK got {target.stat().st_size} bytes, the file has {sizes[1]}"
    )
