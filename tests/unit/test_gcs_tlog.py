"""Session tlogs (``gcs_tools.tlog``) in MAVProxy's format, read back by pymavlink, and the
tlog half of ``gcs_tools.traces``: where each ``--tlog`` option records, the big-endian µs
stamps, appending, and what a plot gets out of a tlog's telemetry (and the figure names the
CLI offers)."""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.core.model import PELICAN
from gcs_tools import traces
from gcs_tools.errors import GcsUsageError
from gcs_tools.tlog import open_tlog

MOMENT = datetime(2026, 12, 14, 13, 45, 12, 345678)
T0_US = 1_800_000_000_000_000


def frame(codec: mavlink.MAVLink, message: object) -> bytes:
    return bytes(message.pack(codec))  # type: ignore[attr-defined]


def test_where_each_option_records(tmp_path: Path) -> None:
    assert open_tlog(None) is None and open_tlog("none") is None and open_tlog("NONE") is None
    with pytest.raises(GcsUsageError, match="empty"):
        open_tlog(" ")
    first = open_tlog(tmp_path / "logs", MOMENT)
    second = open_tlog(tmp_path / "logs", MOMENT)
    named = open_tlog(tmp_path / "flight" / "mine.tlog")
    assert first is not None and second is not None and named is not None
    assert first.path == tmp_path / "logs" / "gcs-20261214-134512.345.tlog"
    assert second.path == tmp_path / "logs" / "gcs-20261214-134512.345-2.tlog", (
        "a second session in the same millisecond must get a file of its own"
    )
    assert named.path == tmp_path / "flight" / "mine.tlog"
    for writer in (first, second, named):
        writer.close()


def test_pymavlink_reads_back_the_packets_and_their_stamps(tmp_path: Path) -> None:
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    path = tmp_path / "session.tlog"
    writer = open_tlog(path)
    assert writer is not None
    beat = mavlink.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3)
    writer.record(frame(vehicle, beat), T0_US)
    writer.record(frame(station, mavlink.MAVLink_param_request_read_message(1, 1, b"SMC_Z_K", -1)),
                  T0_US + 1000)  # fmt: skip
    writer.record(frame(vehicle, mavlink.MAVLink_param_value_message(b"SMC_Z_K", 155.5, 9, 80, 3)),
                  T0_US + 2500)  # fmt: skip
    writer.close()
    assert path.read_bytes()[:8] == T0_US.to_bytes(8, "big"), "stamp: big-endian uint64 µs"

    again = open_tlog(path)  # a second session appends
    assert again is not None
    again.record(frame(vehicle, beat), T0_US + 10_000_000)
    again.close()

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    read = []
    while (message := log.recv_msg()) is not None:
        read.append((message.get_type(), message.get_srcSystem(), round(message._timestamp, 4)))
    log.close()
    t0 = T0_US / 1e6
    assert read == [
        ("HEARTBEAT", 1, round(t0, 4)),
        ("PARAM_REQUEST_READ", 255, round(t0 + 0.001, 4)),
        ("PARAM_VALUE", 1, round(t0 + 0.0025, 4)),
        ("HEARTBEAT", 1, round(t0 + 10, 4)),
    ]


def test_a_tlog_trace_has_the_vehicles_telemetry_in_the_papers_frame(tmp_path: Path) -> None:
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    writer = open_tlog(tmp_path / "flight.tlog")
    assert writer is not None
    stamp = T0_US

    def put(codec: mavlink.MAVLink, message: object) -> None:
        nonlocal stamp
        stamp += 1000
        writer.record(frame(codec, message), stamp)

    put(station, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # ours: ignored
    put(vehicle, mavlink.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3))  # GUIDED
    healthy, faulty = [0.0] * 58, [0.0, 0.54] + [0.0] * 56
    for tick in range(20):
        ms = 1000 + 100 * tick
        put(vehicle, mavlink.MAVLink_local_position_ned_message(ms, 1.0, 2.0, -3.0, 0, 0, 0))
        put(vehicle, mavlink.MAVLink_attitude_message(ms, 0.1, 0.2, 0.3, 0, 0, 0))
        put(vehicle, mavlink.MAVLink_servo_output_raw_message(ms * 1000, 0, 1500, 1600, 1000,
                                                             2000, 0, 0, 0, 0))  # fmt: skip
        array = faulty if tick >= 10 else healthy
        put(vehicle, mavlink.MAVLink_debug_float_array_message(ms * 1000, b"FAULTS", 2, array))
        if tick == 15:
            put(vehicle, mavlink.MAVLink_heartbeat_message(2, 3, 0, 9, 3, 3))  # LAND
    writer.close()

    trace = traces.read_trace(tmp_path / "flight.tlog")
    assert trace.position is not None and trace.attitude is not None
    assert trace.motor_commanded is not None
    # NED (1, 2, -3) is world NWU (1, -2, 3); FRD roll, pitch, yaw (0.1, 0.2, 0.3) are
    # the paper's φ, θ, ψ = (0.1, -0.2, -0.3).
    assert trace.position.values[0].tolist() == [1.0, -2.0, 3.0]
    assert trace.attitude.values[0] == pytest.approx([0.1, -0.2, -0.3])
    assert trace.motor_commanded.values[0] == pytest.approx(
        [0.5 * PELICAN.motor_speed_max, 0.6 * PELICAN.motor_speed_max, 0.0,
         PELICAN.motor_speed_max]
    )  # fmt: skip
    assert trace.position.time_s[0] == 1.0 and trace.position.time_s[-1] == pytest.approx(2.9)
    assert [(e.kind, e.text) for e in trace.events] == [
        ("mode", "GUIDED"),
        ("fault", "motor2 speed 54%"),
        ("mode", "LAND"),
    ]
    assert trace.faults()[0].time_s == pytest.approx(2.0)
    assert trace.position_reference is None and trace.errors is None, "a tlog has no references"


def test_the_servo_scale_is_the_models() -> None:
    assert math.isclose(traces.MOTOR_SPEED_MAX, PELICAN.motor_speed_max)


def test_the_cli_names_the_figures_plot_draws() -> None:
    from gcs_tools import plot
    from gcs_tools.logs_cli import FIGURE_NAMES

    assert tuple(plot.FIGURES) == FIGURE_NAMES
