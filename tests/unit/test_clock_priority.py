"""The flight loop's realtime priority (``firmware-sim --realtime-priority N``): a bad value or
a refusal is a clear error naming the value, what is allowed and what grants it; granted, the
calling thread runs under SCHED_FIFO at that priority and the others do not."""

import os
import threading

import pytest

from firmware_sim.autopilot import clock
from firmware_sim.autopilot.clock import (
    check_realtime_priority,
    realtime_priorities,
    use_realtime_priority,
)
from firmware_sim.autopilot.main import main
from firmware_sim.core.errors import ConfigError

pytestmark = pytest.mark.unit

needs_fifo = pytest.mark.skipif(realtime_priorities() is None, reason="no SCHED_FIFO here")


@needs_fifo
@pytest.mark.parametrize("priority", [0, -1, 100, 1000])
def test_a_priority_outside_the_range_names_the_value_and_the_range(priority: int) -> None:
    allowed = realtime_priorities()
    assert allowed is not None
    with pytest.raises(ConfigError) as raised:
        check_realtime_priority(priority)
    assert str(raised.value) == (
        f"realtime priority {priority} is outside {allowed.start}..{allowed.stop - 1}"
    )


def test_a_system_without_realtime_scheduling_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(clock.os, "sched_setscheduler", raising=False)
    with pytest.raises(ConfigError, match="realtime priority 10: this system has no SCHED_FIFO"):
        use_realtime_priority(10)


@needs_fifo
def test_a_refusal_says_what_grants_the_priority(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(clock.os, "sched_setscheduler", refuse)
    with pytest.raises(ConfigError) as raised:
        use_realtime_priority(20)
    text = str(raised.value)
    assert text.startswith("realtime priority 20 refused: SCHED_FIFO needs root, CAP_SYS_NICE")
    assert "RLIMIT_RTPRIO of at least 20" in text


@needs_fifo
def test_granted_the_calling_thread_runs_fifo_at_that_priority_and_no_other() -> None:
    seen: dict[str, object] = {}

    def loop_thread() -> None:
        try:
            use_realtime_priority(5)
        except ConfigError as error:
            seen["refused"] = str(error)
            return
        seen["policy"] = os.sched_getscheduler(0)
        seen["priority"] = os.sched_getparam(0).sched_priority

    thread = threading.Thread(target=loop_thread)
    thread.start()
    thread.join()
    if "refused" in seen:
        pytest.skip(f"this test process may not have SCHED_FIFO: {seen['refused']}")
    assert seen == {"policy": os.SCHED_FIFO, "priority": 5}
    assert os.sched_getscheduler(0) == os.SCHED_OTHER, "the test's own thread is untouched"


@needs_fifo
def test_firmware_sim_refuses_a_bad_priority_before_starting_anything(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["--realtime-priority", "0", "--duration", "1"])
    allowed = realtime_priorities()
    assert allowed is not None
    assert exited.value.code == 2
    expected = f"realtime priority 0 is outside {allowed.start}..{allowed.stop - 1}"
    assert expected in capsys.readouterr().err
