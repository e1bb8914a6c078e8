"""The DataFlash log format: pymavlink's own reader reads what we write, the torn tail.

Every message type is written with known values and read back by pymavlink's
``DFReader_binary`` (the reader behind mavlogdump.py and MAVExplorer), not only by ours; a log
cut anywhere inside its last record reads as the records before it plus a reported torn tail.
"""

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import DFReader

from firmware_sim.wire import dataflash
from firmware_sim.wire.dataflash import (
    SCHEMA,
    DataFlashError,
    MessageFormat,
    encode,
    index_log,
    parameter_hash,
    preamble,
    read_log,
)
from gcs_tools.traces import record_columns

SAMPLE_VALUES: dict[str, tuple[Any, ...]] = {
    "HDR": (1, "0.1.0", "0123456789abcdef", 42, 1, 400, 1200, 1),
    "PARM": (2, "SMC_TYPE", 1.0, 0.0),
    "MODE": (3, 4, 4, 0),
    "MSG": (4, "Arming motors"),
    "CMD": (5, 3, 1, 16, 0.0, 2.5, 0.0, float("nan"), 47.397742, 8.545594, 10.0, 3),
    "ARM": (6, 1, 0, 0, 0),
    "FLT": (7, 2, "speed", 0.54, 20.0, 1),
    "POS": (7, 47.3977432, 8.5455942, 490.5, 2.5, 2.5),
    "VER": (7, 3, 0, 0, 1, 0, 0, 0, "fcsim 0.1.0", 0, 2, 0),
    "EV": (7, 10),
    "ATT": (8, 1.5, 1.25, -2.0, -2.5, 270.0, 269.5),
    "EUL": (9, *np.linspace(-1, 1, 9)),
    "TRK": (10, *np.linspace(-3, 3, 12)),
    "MOT": (11, 100.0, 200.0, 300.0, 400.0, 101.0, 201.0, 301.0, 401.0, 0.0),
    "CTL": (12, 7.5, 0.1, -0.1, 0.01, 7.4, 0.09, -0.11, 0.02),
    "SMC": (13, 2, 0.5, -0.25, 1.0, 2.0, 3.0, 4.0, 5.0),
    "TICK": (14, 35.5, 2.0, 0.0, 0.0, 2.0),
    "FTC": (15, 1.0, 0.2116, 0.99, 1.0, 1.0, 2.0, 0.54, 1.0),
}
EVENT_AND_TICK = [name for name in SCHEMA if name not in ("FMT", "UNIT", "MULT", "FMTU")]


def _sample_log() -> bytes:
    return preamble() + b"".join(encode(name, *SAMPLE_VALUES[name]) for name in EVENT_AND_TICK)


def _same(read: Any, written: Any, char: str) -> bool:
    if char == "f":  # stored as float32
        return bool(
            np.float32(written) == np.float32(read) or (np.isnan(read) and written != written)
        )
    return bool(read == written)


def test_every_sample_message_is_declared() -> None:
    assert sorted(SAMPLE_VALUES) == sorted(EVENT_AND_TICK), "a message type without a sample"


def test_pymavlink_reads_every_message_with_its_values_and_units(tmp_path: Path) -> None:
    path = tmp_path / "00000001.BIN"
    path.write_bytes(_sample_log())
    reader = DFReader.DFReader_binary(str(path))
    for name in EVENT_AND_TICK:
        reader.rewind()  # recv_match keeps the first call's type filter until a rewind
        message = reader.recv_match(type=name)
        assert message is not None, f"pymavlink found no {name} record"
        spec = SCHEMA[name]
        for column, char, written in zip(
            spec.columns, spec.format, SAMPLE_VALUES[name], strict=True
        ):
            read = getattr(message, column)
            assert _same(read, written, char), f"{name}.{column}: read {read!r}, wrote {written!r}"
    reader.rewind()
    attitude = reader.recv_match(type="ATT")
    units = dict(zip(attitude.fmt.columns, attitude.fmt.units, strict=True))
    assert units["Roll"] == "deg" and units["TimeUS"] == "µs", f"ATT units from FMTU: {units}"
    reader.rewind()
    track = reader.recv_match(type="TRK")
    assert dict(zip(track.fmt.columns, track.fmt.units, strict=True))["VX"] == "m/s"


def test_our_reader_reads_the_same_values() -> None:
    log = read_log(_sample_log())
    assert log.torn_tail_bytes == 0 and log.valid_bytes == len(_sample_log())
    assert set(log.formats) == {f.type_id for f in SCHEMA.values() if f.name != "FMT"}
    for name in EVENT_AND_TICK:
        (message,) = log.named(name)
        spec = SCHEMA[name]
        for column, char, written in zip(
            spec.columns, spec.format, SAMPLE_VALUES[name], strict=True
        ):
            assert _same(message[column], written, char), f"{name}.{column}"


def test_the_array_reader_gives_what_the_record_reader_gives_and_skips_the_torn_tail() -> None:
    # Two more ticks of TRK and SMC, and a TRK cut 5 bytes short at the end.
    ticks = [encode(n, t, *SAMPLE_VALUES[n][1:]) for t in (100, 200) for n in ("TRK", "SMC")]
    data = _sample_log() + b"".join(ticks) + encode("TRK", 300, *SAMPLE_VALUES["TRK"][1:])[:-5]
    index, log = index_log(data), read_log(data)
    assert index.torn_tail_bytes == SCHEMA["TRK"].length - 5
    assert index.format_named("XYZ") is None and index.messages("XYZ") == []
    for name, fields in (("TRK", SCHEMA["TRK"].columns[1:]), ("SMC", ("C", "S", "IV"))):
        times, values = record_columns(index, name, fields)
        expected = log.named(name)
        assert [round(t * 1e6) for t in times] == [m["TimeUS"] for m in expected] == [
            SAMPLE_VALUES[name][0], 100, 200
        ]  # fmt: skip
        assert values.tolist() == [[m[f] for f in fields] for m in expected], name
    # CMD: float64 Lat next to a uint16.
    times, cmd = record_columns(index, "CMD", ("Lat", "CTot"))
    assert times.tolist() == [5e-6] and cmd.tolist() == [[47.397742, 3.0]]


def test_a_log_cut_inside_its_last_record_reports_the_torn_tail() -> None:
    whole = _sample_log()
    last = SCHEMA["FTC"].length
    complete = len(whole) - last
    expected = len(read_log(whole).messages) - 1
    for cut in range(1, last):  # header bytes too
        log = read_log(whole[: complete + cut])
        assert log.torn_tail_bytes == cut, (
            f"cut {cut} bytes into FTC: reported {log.torn_tail_bytes}"
        )
        assert log.valid_bytes == complete
        assert len(log.messages) == expected
        assert log.messages[-1].name == "TICK" and log.messages[-1]["Dur"] == pytest.approx(35.5)


def test_damage_before_the_tail_is_an_error_that_says_where() -> None:
    whole = bytearray(_sample_log())
    offset = read_log(bytes(whole)).named("MODE")[0].offset
    whole[offset] = 0x00
    with pytest.raises(DataFlashError, match=f"bad record header 0x00 0x95 at byte {offset}"):
        read_log(bytes(whole))
    whole[offset] = dataflash.HEAD1
    whole[offset + 2] = 99
    with pytest.raises(DataFlashError, match=f"undeclared type 99 at byte {offset}"):
        read_log(bytes(whole))


def test_strings_are_cut_to_their_width_and_padded() -> None:
    record = encode("MSG", 1, "x" * 100)
    assert len(record) == SCHEMA["MSG"].length == 3 + 8 + 64
    assert read_log(preamble() + record).named("MSG")[0]["Message"] == "x" * 64


def test_offsets_name_the_bytes_of_a_column() -> None:
    spec = SCHEMA["SMC"]
    record = encode("SMC", 77, 3, 0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 0.0)
    assert record[spec.offset_of("C")] == 3
    (integral,) = struct.unpack_from("<f", record, spec.offset_of("I"))
    assert integral == 1.5
    assert struct.unpack_from("<Q", record, spec.offset_of("TimeUS")) == (77,)


def test_declarations_are_checked() -> None:
    with pytest.raises(DataFlashError, match="differ in length"):
        MessageFormat("BAD", 200, "Qf", ("TimeUS",), "s-", "F-")
    with pytest.raises(DataFlashError, match="64 characters"):
        MessageFormat("BAD", 200, "Qf", ("TimeUS", "x" * 60), "s-", "F-")
    with pytest.raises(DataFlashError, match="undeclared unit"):
        MessageFormat("BAD", 200, "Qf", ("TimeUS", "A"), "s@", "F-")
    with pytest.raises(DataFlashError, match="cannot encode"):
        encode("MODE", 1, 300, 4, 0)


def test_parameter_hash_depends_on_values_not_order() -> None:
    a = parameter_hash({"A": 1, "B": 2.5})
    assert a == parameter_hash({"B": 2.5, "A": 1.0})
    assert a != parameter_hash({"A": 1, "B": 2.5000001})
    assert len(a) == 16 and int(a, 16) >= 0
