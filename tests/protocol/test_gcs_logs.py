"""``gcs logs`` against a real vehicle: list, pull (byte-exact against the files on the
vehicle's disk), bad ids named, a download interrupted and resumed, a lossy link mended by
re-requests, erase; and the session tlog of a ``gcs`` run read back by pymavlink.

Two logs of random bytes are placed in the vehicle's log directory before it starts (the
download service does not care what is in them); the vehicle adds its boot log, which grows
while it runs. Synchronisation is never a sleep: the interrupted download stops itself from
its progress callback, and every ``gcs`` run has a bound that only a broken build reaches.
"""

from __future__ import annotations

import json
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_tools.client import Progress, Vehicle
from gcs_tools.client.logs import partial_paths
from tests.lossy_proxy import LossyProxy, Rates
from tests.support import GCS_BOUND_S, Processes, VehicleProcess, expect, gcs, start_vehicle

pytestmark = pytest.mark.protocol

CONNECT_S = "60"
SIZES = (1_000_000, 12_345)
"""The placed logs, ids 1 and 2 (the boot log is id 3)."""


@pytest.fixture
def placed(tmp_path: Path) -> list[bytes]:
    directory = tmp_path / "vehicle-logs"  # launch_vehicle: "<params stem>-logs" beside it
    directory.mkdir()
    blobs = [random.Random(size).randbytes(size) for size in SIZES]
    for number, blob in enumerate(blobs, start=1):
        (directory / f"{number:08d}.BIN").write_bytes(blob)
    return blobs


@pytest.fixture
def vehicle(processes: Processes, tmp_path: Path, placed: list[bytes]) -> VehicleProcess:
    started = start_vehicle(processes, tmp_path / "vehicle.parm")
    first = gcs("--connect", started.tcp_url, "--timeout", CONNECT_S, "logs", "list")
    assert first.returncode == 0, (
        f"vehicle not reachable: {first.stderr}\nlog: {started.log_path.read_text()[-2000:]}"
    )
    return started


def boot_log(tmp_path: Path) -> bytes:
    return (tmp_path / "vehicle-logs" / "00000003.BIN").read_bytes()


def test_list_and_pull_are_byte_exact(
    vehicle: VehicleProcess, placed: list[bytes], tmp_path: Path
) -> None:
    url = ["--connect", vehicle.tcp_url]
    listed = gcs(*url, "logs", "list")
    expect(listed, 0)
    rows = [line.split() for line in listed.stdout.splitlines()[:-1]]
    assert [(row[0], row[1]) for row in rows[:2]] == [("1", "1000000"), ("2", "12345")], rows
    assert [row[0] for row in rows] == ["1", "2", "3"], "ids 1..N: the boot log is third"
    assert listed.stdout.splitlines()[-1].startswith("3 log(s), ")
    as_json = gcs(*url, "logs", "list", "--json")
    expect(as_json, 0)
    entries = json.loads(as_json.stdout)
    assert [(e["id"], e["size"]) for e in entries[:2]] == [(1, 1_000_000), (2, 12_345)], entries
    assert [e["id"] for e in entries] == [1, 2, 3] and entries[2]["size"] > 0, entries
    assert all(e["filename"].startswith(f"log_{e['id']}_") for e in entries), entries
    assert all(e["time_utc"] > 1_600_000_000 and e["time"].endswith(" UTC") for e in entries)
    assert as_json.stderr.startswith("3 log(s), "), "the summary goes to stderr"

    out = tmp_path / "pulled"
    two = gcs(*url, "logs", "pull", "1", "2", "--out", str(out))
    expect(two, 0)
    files = sorted(out.iterdir())
    assert [f.read_bytes() for f in files] == placed, "a download differs from the file on disk"
    assert re.match(r"log 1: 1000000 bytes to .*log_1_[\d_-]+\.bin in [\d.]+ s \([\d.]+ MB/s\)$",
                    two.stdout.splitlines()[0]), two.stdout  # fmt: skip
    assert "log 1 [##############################] 1.00/1.00 MB" in two.stderr, two.stderr

    latest = gcs(*url, "logs", "pull", "--out", str(tmp_path / "latest"))
    expect(latest, 0)
    [boot] = (tmp_path / "latest").iterdir()
    data = boot.read_bytes()
    # The boot log grows while the vehicle runs: what came is the file as it was when listed.
    assert len(data) > 0 and boot_log(tmp_path)[: len(data)] == data
    assert boot.name.startswith("log_3_")

    again = gcs(*url, "logs", "pull", "--all", "--out", str(out))
    expect(again, 0)
    assert "log 1: " in again.stdout and "already complete (1000000 bytes)" in again.stdout


def test_bad_log_ids_are_named(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    missing = gcs(*url, "logs", "pull", "9")
    expect(missing, 1)
    assert "no log 9" in missing.stderr and "ids 1-3" in missing.stderr, missing.stderr
    for bad in ("0", "x", "5-2"):
        refused = gcs(*url, "logs", "pull", bad)
        expect(refused, 2)
        assert repr(bad) in refused.stderr, refused.stderr
    both = gcs(*url, "logs", "pull", "1", "--all")
    expect(both, 2)


def test_an_interrupted_download_resumes(
    vehicle: VehicleProcess, placed: list[bytes], tmp_path: Path
) -> None:
    out = tmp_path / "resume"
    stop_after = 100_000

    def interrupt(progress: Progress) -> None:
        if progress.received >= stop_after:
            raise KeyboardInterrupt  # as Ctrl-C would, mid-download

    with Vehicle.connect(vehicle.tcp_url, timeout_s=30) as client:
        [first, *_] = client.logs.entries()
        with pytest.raises(KeyboardInterrupt):
            client.logs.download(first, out, interrupt)
        client.logs.end_transfer()
    final, part, sidecar = partial_paths(out, first)
    assert not final.exists() and part.exists() and sidecar.exists()
    kept = part.stat().st_size
    assert stop_after <= kept < SIZES[0]

    resumed = gcs("--connect", vehicle.tcp_url, "logs", "pull", "1", "--out", str(out))
    expect(resumed, 0)
    match = re.search(r"resumed after (\d+) bytes", resumed.stdout)
    assert match is not None and int(match[1]) >= stop_after, resumed.stdout
    assert final.read_bytes() == placed[0]
    assert not part.exists() and not sidecar.exists()


def test_a_lossy_link_is_mended_by_re_requests(
    vehicle: VehicleProcess, placed: list[bytes], tmp_path: Path
) -> None:
    loss = Rates(drop=0.05, duplicate=0.05, reorder=0.05)
    with LossyProxy(vehicle.udp_port, seed=5, uplink=loss, downlink=loss) as proxy:
        result = gcs("--connect", proxy.url, "logs", "pull", "1", "--out", str(tmp_path / "l"))
        dropped = proxy.downlink.dropped
    expect(result, 0)
    [pulled] = (tmp_path / "l").iterdir()
    assert pulled.read_bytes() == placed[0]
    assert dropped > 50, f"only {dropped} datagrams dropped: the loss this tests did not happen"
    assert re.search(r"\d+ re-request\(s\) for lost data", result.stdout), result.stdout


def test_erase_leaves_only_the_log_being_written(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    erased = gcs(*url, "logs", "erase")
    expect(erased, 0)
    assert erased.stdout.strip() == "logs erased; the vehicle still lists 1 log(s)", erased.stdout
    listed = gcs(*url, "logs", "list")
    expect(listed, 0)
    assert len(listed.stdout.splitlines()) == 2 and listed.stdout.startswith("    1 ")


def test_each_session_is_recorded_as_a_tlog_pymavlink_reads(
    vehicle: VehicleProcess, tmp_path: Path
) -> None:
    named = tmp_path / "session.tlog"
    expect(gcs("--tlog", str(named), "--connect", vehicle.tcp_url, "logs", "list"), 0)
    log = mavutil.mavlink_connection(str(named), dialect="ardupilotmega")
    seen: list[tuple[int, str]] = []
    while (message := log.recv_msg()) is not None:
        seen.append((message.get_srcSystem(), message.get_type()))
    log.close()
    assert (1, "HEARTBEAT") in seen and (255, "HEARTBEAT") in seen, "both sides recorded"
    assert (255, "LOG_REQUEST_LIST") in seen
    assert seen.count((1, "LOG_ENTRY")) >= 3, f"the three LOG_ENTRY answers: {seen}"

    # The default: a fresh timestamped file under logs/ of the working directory.
    work = tmp_path / "work"
    work.mkdir()
    default = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "--connect", vehicle.tcp_url, "logs", "list"],
        capture_output=True, text=True, timeout=GCS_BOUND_S, cwd=work, check=False,
    )  # fmt: skip
    assert default.returncode == 0, default.stderr
    [recorded] = (work / "logs").iterdir()
    assert re.fullmatch(r"gcs-\d{8}-\d{6}\.\d{3}\.tlog", recorded.name), recorded.name
    assert recorded.stat().st_size > 0
    none = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "--tlog", "none", "--connect", vehicle.tcp_url,
         "logs", "list"],
        capture_output=True, text=True, timeout=GCS_BOUND_S, cwd=work, check=False,
    )  # fmt: skip
    assert none.returncode == 0 and len(list((work / "logs").iterdir())) == 1
