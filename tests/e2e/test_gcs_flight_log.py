"""A short mission with a motor fault, flown in lockstep, its onboard log pulled with ``gcs logs
pull`` and checked with pymavlink's DataFlash reader (``DFReader``, not the project's reader):
the fault, the mode changes and the parameters in it are those the test set. Then ``gcs
plot`` draws every figure of that log and of the flight's session tlog.

The flight (once per module): a 12 s piece of the paper's helix (``gcs mission helix``,
cascaded SMC), RTL_ALT set to 12 before arming and to 11 in flight, a 30 % speed loss of
motor 2 from 6 s after arming, AUTO entered disarmed and started by arming, LAND three
waypoints before the last, disarmed on touchdown. The client records the session's tlog and asks for
the "SMC" DEBUG_FLOAT_ARRAY, so the tlog carries the controls and sliding surfaces too.

Synchronisation is never a sleep: the client waits on the vehicle's own reports, inside
wall-clock bounds that only a broken build reaches.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.client import Vehicle
from gcs_tools.missions import read_mission
from tests.e2e.test_gcs_plot import RUN_FIGURES, check_png
from tests.support import Processes, expect, gcs, start_vehicle

FLIGHT_BOUND_S = 120.0
"""Wall-clock bound of the flight's waits (about 30 vehicle s at 10x): a broken build."""
FAULT_AT_S = 6.0
FAULT_LOSS = 0.3
RTL_ALT_BEFORE, RTL_ALT_DURING = 12.0, 11.0
AUTO, LAND = 3, 9
SMC_ARRAY_INTERVAL_US = 50_000
TICK_S = 1 / 400


@dataclass
class Flight:
    url: str
    log: Path
    """The flight log as ``gcs logs pull`` fetched it."""
    tlog: Path
    pull_stdout: str
    work: Path


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    work = tmp_path_factory.mktemp("flight")
    processes = Processes()
    try:
        vehicle = start_vehicle(processes, work / "vehicle.parm")
        url = ["--connect", vehicle.tcp_url]
        mission = work / "helix.plan"
        expect(gcs("mission", "helix", str(mission), "--duration", "12"), 0)
        expect(gcs(*url, "--timeout", "60", "mission", "upload", str(mission)), 0)
        last_item = len(read_mission(mission).all_items()) - 1
        tlog = work / "flight.tlog"
        with Vehicle.connect(vehicle.tcp_url, timeout_s=FLIGHT_BOUND_S, tlog=tlog) as client:
            client.link.command(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, SMC_ARRAY_INTERVAL_US, 0, 0, 0, 0, 0),
                "the SMC array in the tlog",
            )
            client.params.set("RTL_ALT", RTL_ALT_BEFORE)
            client.faults.inject(2, "speed", FAULT_LOSS, at_s=FAULT_AT_S)
            client.action.set_mode("AUTO")
            client.action.arm()  # arming in AUTO starts the mission
            client.mission.wait_reached(4)
            client.params.set("RTL_ALT", RTL_ALT_DURING)
            # LAND before the last item: what a vehicle does at a mission's end by itself
            # (ArduCopter: hold in LOITER) is not what this test is about.
            client.mission.wait_reached(last_item - 3)
            client.action.land()
            client.telemetry.wait_disarmed()
        pulled = gcs(*url, "logs", "pull", "--latest", "--out", str(work / "pulled"))
        expect(pulled, 0)
        [log] = (work / "pulled").iterdir()
        yield Flight(vehicle.tcp_url, log, tlog, pulled.stdout, work)
    finally:
        processes.stop_all()


def dataflash(path: Path) -> list[Any]:
    """Every message of the log, as pymavlink's DataFlash reader reads it."""
    reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    messages = []
    while (message := reader.recv_msg()) is not None:
        messages.append(message)
    return messages


def test_the_pulled_log_is_the_flight_as_flown(flight: Flight) -> None:
    messages = dataflash(flight.log)
    kinds = {m.get_type() for m in messages}
    assert {"FMT", "HDR", "PARM", "MODE", "ARM", "FLT", "EUL", "TRK", "MOT", "CTL"} <= kinds

    armed = [m for m in messages if m.get_type() == "ARM"]
    assert [m.ArmState for m in armed] == [1, 0], "one flight: armed, then disarmed"
    armed_us = armed[0].TimeUS

    active = [m for m in messages if m.get_type() == "FLT" and m.State == 1]
    assert len(active) == 1, f"one fault onset in the plant, got {active}"
    [onset] = active
    assert (onset.Motor, onset.Kind) == (2, "speed")
    assert onset.Mag == pytest.approx(FAULT_LOSS, abs=1e-6)
    onset_s = (onset.TimeUS - armed_us) / 1e6
    assert abs(onset_s - FAULT_AT_S) <= 2 * TICK_S, (
        f"fault onset {onset_s:.4f} s after arming, set for {FAULT_AT_S} s"
    )

    modes = [m.ModeNum for m in messages if m.get_type() == "MODE"]
    assert modes == [AUTO, LAND], f"mode records {modes}: AUTO at arming, then LAND"

    rtl_alt = [m.Value for m in messages if m.get_type() == "PARM" and m.Name == "RTL_ALT"]
    assert rtl_alt == [RTL_ALT_BEFORE, RTL_ALT_DURING], (
        f"RTL_ALT records {rtl_alt}: the value at arming, then the change in flight"
    )
    spd_m2 = [m.Value for m in messages if m.get_type() == "PARM" and m.Name == "FLT_SPD_M2"]
    assert spd_m2 and spd_m2[0] == pytest.approx(FAULT_LOSS, abs=1e-6)


def test_every_figure_of_the_pulled_log(flight: Flight, tmp_path: Path) -> None:
    result = gcs("plot", str(flight.log), "--out", str(tmp_path))
    expect(result, 0)
    written = [Path(line) for line in result.stdout.split()]
    names = [p.stem.rsplit("-", 1)[1] for p in written]
    assert names == list(RUN_FIGURES), result.stdout
    for path, name in zip(written, names, strict=True):
        check_png(
            path,
            reference=name in ("path", "states", "ftc"),  # ftc: the truth, as a reference
            faults=name in ("path", "states", "controls", "ftc"),
        )


def test_the_figures_a_tlog_carries(flight: Flight, tmp_path: Path) -> None:
    result = gcs("plot", str(flight.tlog), "--out", str(tmp_path))
    expect(result, 0)
    names = [Path(line).stem.rsplit("-", 1)[1] for line in result.stdout.split()]
    # No references in telemetry, so no e-ė phase plane; the SMC array gives U and s, the
    # FTC array beside it the estimate (against the FAULTS array's truth).
    assert names == ["path", "states", "controls", "surface", "ftc"], result.stdout
    for line in result.stdout.split():
        name = Path(line).stem.rsplit("-", 1)[1]
        check_png(
            Path(line),
            reference=name == "ftc",
            faults=name in ("path", "states", "controls", "ftc"),
        )


def test_the_passive_vehicle_detected_the_fault_and_flew_on_unchanged(flight: Flight) -> None:
    """FTC_MODE passive (the default): the estimator detects and isolates the 30 % speed loss
    of motor 2 from the controller's own measurements, says so once, and changes nothing."""
    messages = dataflash(flight.log)
    [onset] = [m for m in messages if m.get_type() == "FLT" and m.State == 1]
    ftc = [m for m in messages if m.get_type() == "FTC"]
    ticks = [m for m in messages if m.get_type() == "TICK"]
    assert len(ftc) == len(ticks), "an FTC record every tick"
    detected = [m for m in ftc if m.Det == 1.0]
    assert detected, "the fault was never detected"
    first = detected[0]
    delay_s = (first.TimeUS - onset.TimeUS) / 1e6
    assert 0.0 < delay_s < 0.5, f"detected {delay_s:.3f} s after the onset, limit 0.5 s"
    assert first.Mot == 2 and first.Mode == 0, "motor 2 isolated; passive: no reconfiguration"
    assert all(m.Det == 1.0 for m in ftc if m.TimeUS >= first.TimeUS), "latched"
    assert all(m.Det == 0.0 for m in ftc if m.TimeUS < onset.TimeUS), "no false alarm before"
    settled = [m for m in detected if m.TimeUS >= first.TimeUS + 1_000_000]
    assert settled, "a second of flight after the detection"
    eta = (1 - FAULT_LOSS) ** 2
    worst = max(abs(m.E2 - eta) for m in settled)
    assert worst < 0.03, f"η2 within {worst:.3f} of the true {eta:.2f}, limit 0.03"
    texts = [str(m.Message) for m in messages if m.get_type() == "MSG"]
    told = [t for t in texts if t.startswith("FTC: motor 2 fault, speed loss ")]
    assert len(told) == 1 and told[0].endswith(", passive"), texts
