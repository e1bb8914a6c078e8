"""The runtime parameter store: checked sets, float32 values, versions, listeners, persistence."""

import math
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.parameters import store as store_module
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.errors import (
    ParameterPersistError,
    ParameterRangeError,
    UnknownParameterError,
)
from firmware_sim.parameters.parm import read_parm, write_parm
from firmware_sim.parameters.store import Completion, ParameterStore, SetStatus

pytestmark = pytest.mark.unit


@pytest.fixture
def store() -> ParameterStore:
    return ParameterStore(PARAMETERS, None)


def _leftovers(directory: Path, keep: str) -> list[str]:
    return sorted(path.name for path in directory.iterdir() if path.name != keep)


def test_a_fresh_store_holds_every_default_at_float32(store: ParameterStore):
    assert store.count == len(PARAMETERS) == 86
    for spec in PARAMETERS:
        value = store.get(spec.name)
        if spec.type.is_integer:
            assert type(value) is int and value == spec.default
        else:
            assert value == float(np.float32(spec.default)), f"{spec.name}: {value}"
    assert store.version == 0
    assert store.load_warnings == ()


def test_index_and_spec_lookups(store: ParameterStore):
    index = store.index_of("SMC_Z_K")
    assert store.spec_at(index).name == "SMC_Z_K"
    with pytest.raises(UnknownParameterError):
        store.spec_at(store.count)


def test_an_accepted_set_rounds_real32_to_float32_and_bumps_the_version(store: ParameterStore):
    result = store.set("SMC_Z_K", 123.456)
    assert result.status is SetStatus.CHANGED and result.changed
    assert result.value == float(np.float32(123.456)) == store.get("SMC_Z_K")
    assert result.value != 123.456, "float32 rounding should be visible in the stored value"
    assert result.previous == float(np.float32(155.5))
    assert store.version == 1


def test_setting_the_stored_value_again_is_unchanged_and_keeps_the_version(
    store: ParameterStore,
):
    store.set("SMC_Z_K", 123.456)
    result = store.set("SMC_Z_K", 123.456)
    assert result.status is SetStatus.UNCHANGED and not result.changed
    assert store.version == 1


def test_integer_parameters_take_integral_floats_and_store_ints(store: ParameterStore):
    result = store.set("SMC_TYPE", 0.0)
    assert result.value == 0 and type(store.get("SMC_TYPE")) is int
    assert store.set("LOOP_RATE_HZ", 800).reboot_required


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("SMC_Z_K", 900, "SMC_Z_K = 900 rejected: above maximum 500; kept 155.5"),
        ("SMC_Z_K", -1.0, "SMC_Z_K = -1 rejected: below minimum 0; kept 155.5"),
        ("SMC_Z_K", math.nan, "SMC_Z_K = nan rejected: not a finite number; kept 155.5"),
        ("SMC_Z_K", math.inf, "SMC_Z_K = inf rejected: not a finite number; kept 155.5"),
        ("SMC_Z_K", -math.inf, "SMC_Z_K = -inf rejected: not a finite number"),
        ("SMC_Z_K", 1e39, "above maximum 500"),
        ("SMC_TYPE", 0.5, "SMC_TYPE = 0.5 rejected: not an integer (INT8); kept 1"),
        ("SMC_TYPE", 2, "SMC_TYPE = 2 rejected: above maximum 1; kept 1"),
        ("SYSID_THISMAV", 0, "SYSID_THISMAV = 0 rejected: below minimum 1; kept 1"),
        ("SMC_Z_K", "12", "rejected: not a number"),
        ("SMC_ANTIWINDUP", True, "rejected: not a number"),
    ],
)
def test_a_rejected_set_keeps_the_old_value_and_names_the_limit(
    store: ParameterStore, name: str, value: object, reason: str
):
    before = store.get(name)
    with pytest.raises(ParameterRangeError) as info:
        store.set(name, value)
    assert reason in str(info.value), f"message {str(info.value)!r} lacks {reason!r}"
    assert info.value.kept == before
    assert store.get(name) == before, f"{name} changed to {store.get(name)} by a rejected set"
    assert store.version == 0


def test_an_unknown_name_is_rejected(store: ParameterStore):
    with pytest.raises(UnknownParameterError, match="'NOT_A_PARAM'"):
        store.set("NOT_A_PARAM", 1.0)
    with pytest.raises(UnknownParameterError):
        store.get("NOT_A_PARAM")
    assert store.version == 0


def test_a_snapshot_is_an_immutable_copy_at_one_version(store: ParameterStore):
    snapshot = store.snapshot()
    store.set("POS_XY_P", 4.0)
    assert snapshot["POS_XY_P"] == 2.0 and snapshot.version == 0
    assert store.snapshot()["POS_XY_P"] == 4.0 and store.snapshot().version == 1
    assert list(snapshot) == list(PARAMETERS.names)
    with pytest.raises(TypeError):
        snapshot["POS_XY_P"] = 1.0  # type: ignore[index]


def test_listeners_hear_every_change_and_can_unsubscribe(store: ParameterStore):
    heard: list[tuple[str, float | int]] = []
    unsubscribe = store.subscribe(lambda name, value: heard.append((name, value)))
    store.set("RTL_ALT", 20.0)
    store.set("RTL_ALT", 20.0)  # unchanged: no call
    with pytest.raises(ParameterRangeError):
        store.set("RTL_ALT", 1000.0)  # rejected: no call
    unsubscribe()
    store.set("RTL_ALT", 30.0)
    assert heard == [("RTL_ALT", 20.0)]


def test_a_failing_listener_does_not_undo_the_change(store: ParameterStore):
    def broken(name: str, value: float | int) -> None:
        raise RuntimeError("listener bug")

    heard: list[str] = []
    store.subscribe(broken)
    store.subscribe(lambda name, value: heard.append(name))
    assert store.set("LAND_SPEED", 1.0).changed
    assert store.get("LAND_SPEED") == 1.0 and heard == ["LAND_SPEED"]


def test_reset_to_defaults(store: ParameterStore):
    store.set("SMC_TYPE", 0)
    store.set("WPNAV_SPEED", 5.0)
    heard: list[str] = []
    store.subscribe(lambda name, value: heard.append(name))
    assert store.reset_to_defaults() == ("SMC_TYPE", "WPNAV_SPEED")
    assert heard == ["SMC_TYPE", "WPNAV_SPEED"]
    assert store.non_defaults() == {} and store.version == 3
    assert store.reset_to_defaults() == () and store.version == 3


def test_persistence_round_trip_writes_only_non_defaults(tmp_path: Path):
    path = tmp_path / "vehicle.parm"
    first = ParameterStore(PARAMETERS, path)
    assert not path.exists(), "nothing should be written before a change"
    first.set("SMC_Z_C", 12.34)
    first.set("SIM_SEED", 42)
    first.set("POS_XY_D", 3.0)  # equal to the default: unchanged, not written
    written = {entry.name: entry.value for entry in read_parm(path)}
    assert written == {"SMC_Z_C": 12.34, "SIM_SEED": 42.0}, "shortest decimals, non-defaults"
    second = ParameterStore(PARAMETERS, path)
    assert second.load_warnings == ()
    assert second.snapshot() == first.snapshot()
    assert second.get("SMC_Z_C") == float(np.float32(12.34))
    first.set("SMC_Z_C", PARAMETERS.spec("SMC_Z_C").default)  # back to default: line removed
    assert {entry.name for entry in read_parm(path)} == {"SIM_SEED"}
    first.reset_to_defaults()
    assert read_parm(path) == []
    assert _leftovers(tmp_path, "vehicle.parm") == [], "a temporary file was left behind"


def test_a_crash_before_the_rename_leaves_the_old_file_and_the_old_value(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    path = tmp_path / "vehicle.parm"
    store = ParameterStore(PARAMETERS, path)
    store.set("RTL_ALT", 25.0)
    before = path.read_bytes()

    def crash(source: object, target: object) -> None:
        raise OSError("simulated power loss before the rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(ParameterPersistError, match="simulated power loss"):
        store.set("RTL_ALT", 50.0)
    assert path.read_bytes() == before, "the parameter file was modified by a failed write"
    assert store.get("RTL_ALT") == 25.0 and store.version == 1
    assert _leftovers(tmp_path, "vehicle.parm") == [], "a temporary file was left behind"


def test_a_bad_file_boots_with_defaults_for_the_bad_lines_and_reports_them(tmp_path: Path):
    path = tmp_path / "vehicle.parm"
    path.write_text(
        "# saved by hand\n"
        "SMC_Z_C 12.5\n"
        "SMC_Z_K 900\n"
        "NOT_A_PARAM 1\n"
        "SMC_TYPE 0.5\n"
        "RTL_ALT twenty\n"
        "WPNAV_SPEED 3 extra\n"
        "SIM_SEED 7\n"
        "SIM_SEED 8\n",
        encoding="utf-8",
    )
    store = ParameterStore(PARAMETERS, path)
    assert store.get("SMC_Z_C") == 12.5
    assert store.get("SIM_SEED") == 8, "the later of two lines wins"
    for name in ("SMC_Z_K", "SMC_TYPE", "RTL_ALT", "WPNAV_SPEED"):
        assert store.get(name) == PARAMETERS.spec(name).stored_default, f"{name} not default"
    warnings = store.load_warnings
    expected = [
        (3, "above maximum 500"),
        (4, "unknown parameter NOT_A_PARAM"),
        (5, "not an integer"),
        (6, "not a decimal number"),
        (7, "expected NAME VALUE"),
        (9, "already set on line 8"),
    ]
    assert len(warnings) == len(expected), "\n".join(warnings)
    for warning, (line, reason) in zip(warnings, expected, strict=True):
        assert warning.startswith(f"{path}:{line}: ") and reason in warning, warning
    assert store.version == 0


def test_an_unreadable_file_boots_on_defaults_with_a_warning(tmp_path: Path):
    path = tmp_path / "vehicle.parm"
    path.write_bytes(b"\xff\xfe\x00garbage")
    store = ParameterStore(PARAMETERS, path)
    assert store.non_defaults() == {}
    assert len(store.load_warnings) == 1 and "cannot read" in store.load_warnings[0]


def test_a_missing_directory_is_a_configuration_error(tmp_path: Path):
    with pytest.raises(ValueError, match="does not exist"):
        ParameterStore(PARAMETERS, tmp_path / "absent" / "vehicle.parm")


def test_concurrent_sets_from_several_threads_each_count_once(store: ParameterStore):
    names = ("WPNAV_SPEED", "RTL_ALT", "LAND_SPEED", "FS_GCS_TIMEOUT")
    changed = dict.fromkeys(names, 0)

    def worker(name: str) -> None:
        for i in range(200):
            if store.set(name, 2.0 + (i % 2)).changed:
                changed[name] += 1

    threads = [threading.Thread(target=worker, args=(name,)) for name in names]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert store.version == sum(changed.values()), (
        f"version {store.version}, changes reported {sum(changed.values())}"
    )
    assert all(store.get(name) == 3.0 for name in names)


# --- two-phase sets with the background writer ------------------------------------------------


class GatedWriter:
    """Stands in for ``write_parm``: records each write and the thread it ran on, blocks while
    ``gate`` is clear, and fails the next ``failures`` writes; then writes the real file."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Semaphore(0)
        self.failures = 0
        self.threads: list[str] = []
        self.written: list[dict[str, float | int]] = []

    def __call__(self, path: Path, values: dict[str, float | int], header: str) -> None:
        self.threads.append(threading.current_thread().name)
        failing = self.failures > 0
        self.failures -= 1 if failing else 0
        self.entered.release()
        assert self.gate.wait(30), "the test never opened the gate"
        if failing:
            raise OSError("simulated read-only file system")
        self.written.append(dict(values))
        write_parm(path, values, header)


@pytest.fixture
def writer(monkeypatch: pytest.MonkeyPatch) -> GatedWriter:
    fake = GatedWriter()
    monkeypatch.setattr(store_module, "write_parm", fake)
    return fake


@pytest.fixture
def background(tmp_path: Path) -> Iterator[ParameterStore]:
    store = ParameterStore(PARAMETERS, tmp_path / "vehicle.parm")
    store.start_writer()
    assert store.writer_running
    yield store
    store.close()
    assert not store.writer_running


def _file(store: ParameterStore) -> dict[str, float]:
    assert store.persist_path is not None
    return {entry.name: entry.value for entry in read_parm(store.persist_path)}


def test_a_requested_set_is_applied_only_after_its_write(
    background: ParameterStore, writer: GatedWriter
):
    writer.gate.clear()
    done: list[Completion] = []
    background.request_set("RTL_ALT", 25.0, done.append)
    assert writer.entered.acquire(timeout=30), "the writer never started the write"
    assert background.apply_durable() == 0, "applied while the write was still running"
    assert (background.get("RTL_ALT"), background.version, done) == (15.0, 0, [])
    assert background.pending == 1
    writer.gate.set()
    background.flush()
    assert background.get("RTL_ALT") == 15.0 and background.version == 0, (
        "the written value took effect before the loop applied it"
    )
    assert background.apply_durable() == 1
    assert background.get("RTL_ALT") == 25.0 and background.version == 1
    assert [c.results[0].value for c in done] == [25.0] and done[0].changed
    assert done[0].error is None and _file(background) == {"RTL_ALT": 25.0}


def test_sets_made_during_a_write_are_coalesced_into_one_more_write(
    background: ParameterStore, writer: GatedWriter
):
    writer.gate.clear()
    done: list[str] = []
    background.request_set("RTL_ALT", 20.0, lambda c: done.append("RTL_ALT 20"))
    assert writer.entered.acquire(timeout=30)
    # While the first write runs: four more requests, one of them several values at once.
    background.request_set("WPNAV_SPEED", 4.0, lambda c: done.append("WPNAV_SPEED"))
    background.request_set("RTL_ALT", 30.0, lambda c: done.append("RTL_ALT 30"))
    background.request({"FLT_SPD_M3": 1.0, "FLT_START_M3": -1.0}, lambda c: done.append("M3"))
    background.request_set("LAND_SPEED", 1.0, lambda c: done.append("LAND_SPEED"))
    writer.gate.set()
    background.flush()
    assert len(writer.written) == 2, f"{len(writer.written)} writes for 5 requests, expected 2"
    assert writer.written[0] == {"RTL_ALT": 20.0}
    expected = {"RTL_ALT": 30.0, "WPNAV_SPEED": 4.0, "FLT_SPD_M3": 1.0, "FLT_START_M3": -1.0,
                "LAND_SPEED": 1.0}  # fmt: skip
    assert _file(background) == expected, "the last write lacks a pending change"
    assert background.apply_durable() == 5
    assert done == ["RTL_ALT 20", "WPNAV_SPEED", "RTL_ALT 30", "M3", "LAND_SPEED"], done
    assert background.version == 5, "one version per request applied"
    assert background.non_defaults() == expected


def test_a_failed_write_refuses_every_change_it_covered_and_keeps_the_old_values(
    background: ParameterStore, writer: GatedWriter
):
    background.set("RTL_ALT", 25.0)
    assert writer.entered.acquire(timeout=0)  # that write's entry, so the next wait is the next's
    heard: list[str] = []
    background.subscribe(lambda name, value: heard.append(name))
    writer.gate.clear()
    writer.failures = 2  # the write of RTL_ALT and the one of the requests made meanwhile
    done: list[Completion] = []
    background.request_set("RTL_ALT", 50.0, done.append)
    assert writer.entered.acquire(timeout=30)
    background.request({"WPNAV_SPEED": 4.0, "LAND_SPEED": 1.0}, done.append)
    background.request_set("SMC_Z_K", 150.0, done.append)
    writer.gate.set()
    background.flush()
    background.apply_durable()
    assert len(done) == 3 and all(c.error is not None and not c.changed for c in done), done
    assert "simulated read-only" in str(done[0].error)
    assert all(isinstance(c.error, ParameterPersistError) for c in done)
    assert [r.value for c in done for r in c.results] == [25.0, 2.0, 0.5, 155.5], (
        "a refused change must report the value kept"
    )
    assert background.non_defaults() == {"RTL_ALT": 25.0} and background.version == 1
    assert heard == [], f"listeners heard refused changes: {heard}"
    assert _file(background) == {"RTL_ALT": 25.0}, "the file no longer holds what is in force"
    # The disk is back: the next change is written on top of what the file really holds.
    background.request_set("LAND_SPEED", 1.0, done.append)
    background.flush()
    background.apply_durable()
    assert done[-1].error is None and done[-1].changed
    assert _file(background) == {"RTL_ALT": 25.0, "LAND_SPEED": 1.0}


def test_a_failed_write_spares_the_requests_made_after_it_began(
    background: ParameterStore, writer: GatedWriter
):
    writer.gate.clear()
    writer.failures = 1
    done: list[Completion] = []
    background.request_set("RTL_ALT", 50.0, done.append)
    assert writer.entered.acquire(timeout=30)  # this (failing) write covers RTL_ALT only
    background.request_set("WPNAV_SPEED", 4.0, done.append)
    writer.gate.set()
    background.flush()
    assert background.apply_durable() == 2
    assert done[0].error is not None and done[1].error is None and done[1].changed
    assert background.non_defaults() == {"WPNAV_SPEED": 4.0}
    assert _file(background) == {"WPNAV_SPEED": 4.0}, "the refused RTL_ALT was written after all"
    assert len(writer.threads) == 2


def test_listeners_and_callbacks_run_on_the_applying_thread_never_the_writer(
    background: ParameterStore, writer: GatedWriter
):
    threads: list[str] = []
    background.subscribe(lambda name, value: threads.append(threading.current_thread().name))
    background.request_set(
        "RTL_ALT", 25.0, lambda c: threads.append(threading.current_thread().name)
    )
    background.flush()
    applier = threading.Thread(target=background.apply_durable, name="the-loop")
    applier.start()
    applier.join()
    assert writer.threads == ["param-writer"], f"written on {writer.threads}"
    assert threads == ["the-loop", "the-loop"], f"listener and callback ran on {threads}"


def test_an_unchanged_set_with_nothing_pending_is_answered_at_once_without_a_write(
    background: ParameterStore, writer: GatedWriter
):
    done: list[Completion] = []
    background.request_set("RTL_ALT", 15.0, done.append)
    assert len(done) == 1 and not done[0].changed and done[0].error is None
    assert writer.written == [] and background.pending == 0 and background.version == 0


def test_a_range_error_is_raised_at_once_and_queues_nothing(background: ParameterStore):
    with pytest.raises(ParameterRangeError, match=r"above maximum 500; kept 155\.5"):
        background.request({"RTL_ALT": 20.0, "SMC_Z_K": 900.0})
    assert background.pending == 0 and background.writes == 0


def test_set_and_reset_still_apply_before_they_return_with_the_writer(
    background: ParameterStore, writer: GatedWriter
):
    assert background.set("RTL_ALT", 25.0).changed and background.get("RTL_ALT") == 25.0
    assert background.reset_to_defaults() == ("RTL_ALT",) and background.version == 2
    assert writer.threads == ["param-writer", "param-writer"]
    assert _file(background) == {}


def test_close_flushes_pending_writes_and_applies_them(tmp_path: Path, writer: GatedWriter):
    store = ParameterStore(PARAMETERS, tmp_path / "vehicle.parm")
    store.start_writer()
    writer.gate.clear()
    done: list[Completion] = []
    store.request_set("RTL_ALT", 25.0, done.append)
    store.request_set("WPNAV_SPEED", 4.0, done.append)
    writer.gate.set()
    store.close()
    assert not store.writer_running and store.pending == 0
    assert [c.changed for c in done] == [True, True]
    assert ParameterStore(PARAMETERS, tmp_path / "vehicle.parm").non_defaults() == {
        "RTL_ALT": 25.0,
        "WPNAV_SPEED": 4.0,
    }
    # After close, requests are written and applied on the caller's thread again.
    store.request_set("LAND_SPEED", 1.0, done.append)
    assert done[-1].changed and writer.threads[-1] == threading.current_thread().name
