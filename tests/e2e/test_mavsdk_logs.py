"""MAVSDK's LogFiles plugin (the 4.x native binding) as a real client of the log service: it
lists the vehicle's logs with their sizes and downloads one byte-identical to the file.

The vehicle arms and disarms on the ground first (MAVSDK's Action plugin), so that it has a
boot log and a short flight log that are both closed: their files no longer change.
"""

import threading
from pathlib import Path
from typing import Any

from mavsdk.plugins.action import Action
from mavsdk.plugins.log_files import LogFiles, LogFilesResult
from mavsdk.plugins.telemetry import Telemetry

from tests.mavsdk_client import BOUND_S, mavsdk_vehicle, wait_until
from tests.support import Processes, log_ends_disarmed


def test_mavsdk_lists_and_downloads_a_log_byte_identical(
    processes: Processes, tmp_path: Path
) -> None:
    _vehicle, _sdk, system = mavsdk_vehicle(processes, tmp_path / "params.parm")
    logs = tmp_path / "params-logs"  # testing.launch_vehicle: <params stem>-logs
    telemetry, action, log_files = Telemetry(system), Action(system), LogFiles(system)
    wait_until(telemetry.health_all_ok, "MAVSDK health_all_ok")
    action.arm()
    wait_until(telemetry.armed, "armed")
    action.disarm()
    wait_until(lambda: log_ends_disarmed(logs / "00000002.BIN"), "the flight log closed")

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
