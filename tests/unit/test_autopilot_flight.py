"""The lockstep flight loop against a scripted plant link: what it waits for and in which order
a tick's work happens (the motor command before the tick's log records)."""

from types import SimpleNamespace
from typing import Any

import numpy as np

from firmware_sim.autopilot.flight import FlightConfig, FlightLoop, ScriptedReference
from firmware_sim.autopilot.plant_link import PlantSample
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX
from firmware_sim.core.model import PELICAN
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore


class ScriptedLink:
    """Answers every tick at once with the vehicle at rest 1 m up; records what the loop did."""

    def __init__(self, events: list[tuple[str, int, float]]) -> None:
        self.events = events

    def send_faults(self, faults: Any) -> Any:
        return SimpleNamespace(sequence=1)

    def initial_sample(self) -> PlantSample:
        return self._sample(0)

    def send_motors(self, frame: int, time_us: int, speeds: Any, armed: bool) -> None:
        self.events.append(("motors", frame, 0.0))

    def receive_state(self, frame: int, timeout_s: float) -> PlantSample:
        self.events.append(("wait", frame, timeout_s))
        return self._sample(frame)

    @staticmethod
    def _sample(frame: int) -> PlantSample:
        state = np.zeros(12)
        state[2] = 1.0
        return PlantSample(frame, frame * 2500, state, np.zeros(9), np.zeros(9))


class RecordingLogger:
    """Stands in for the onboard logger: notes each tick it is given."""

    def __init__(self, events: list[tuple[str, int, float]]) -> None:
        self.events = events

    def tick(self, time_us: int, *values: Any) -> None:
        self.events.append(("log", time_us // 2500, 0.0))


def _fly(ticks: int, config: dict[str, float]) -> list[tuple[str, int, float]]:
    events: list[tuple[str, int, float]] = []
    flight = FlightConfig(model=PELICAN, duration_s=ticks / 400, **config)
    source = ScriptedReference(REF_HELIX, np.array(PAPER_HELIX, dtype=np.float64))
    link: Any = ScriptedLink(events)
    logger: Any = RecordingLogger(events)
    store = ParameterStore(PARAMETERS, None)
    summary = FlightLoop(flight, link, store, source, logger=logger).run()
    assert summary.ticks == ticks
    return events


def test_the_first_answer_may_take_the_startup_allowance_later_ones_the_plant_timeout() -> None:
    events = _fly(3, {"plant_timeout_s": 2.0, "first_answer_timeout_s": 45.0})
    waits = [(frame, timeout) for kind, frame, timeout in events if kind == "wait"]
    assert waits == [(1, 45.0), (2, 2.0), (3, 2.0)]


def test_a_plant_timeout_longer_than_the_allowance_is_kept_for_the_first_answer() -> None:
    events = _fly(2, {"plant_timeout_s": 90.0, "first_answer_timeout_s": 45.0})
    assert [timeout for kind, _, timeout in events if kind == "wait"] == [90.0, 90.0]


def test_a_tick_logs_its_records_after_its_motor_command_went_out() -> None:
    events = _fly(3, {})
    assert [(kind, frame) for kind, frame, _ in events] == [
        ("motors", 0), ("log", 0), ("wait", 1),
        ("motors", 1), ("log", 1), ("wait", 2),
        ("motors", 2), ("log", 2), ("wait", 3),
    ]  # fmt: skip
