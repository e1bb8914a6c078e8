"""The plant's batched world and its lockstep barrier, as direct calls (no zenoh).

A world of N equals N worlds of one, bit for bit, with each vehicle's own faults, start and
resets; a reset of one vehicle leaves the others untouched. The barrier steps only when every
vehicle it waits for has sent its command; the first step waits for every tick 0 up to the
join timeout; a vehicle it waits on for longer than the controller timeout is lost, and the
others go on. Timeouts run on an injected clock, never on sleeps.
"""

import numpy as np
import pytest

from firmware_sim.core.faults import fault_vector, parse_fault
from firmware_sim.core.model import PELICAN
from firmware_sim.plant import main as plant_main
from firmware_sim.plant.barrier import LockstepBarrier, Offer, Presence
from firmware_sim.plant.simulator import PlantWorld
from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.transport import DEFAULT_TUNING, QUEUED_TUNING, TransportTuning

pytestmark = pytest.mark.unit

SIM_RATE_HZ = 1200
SUBSTEPS = 3
POSITIONS = [(0.0, 0.0, 0.0), (20.0, 5.0, 0.0), (-3.0, 7.0, 0.0)]
FAULTS = [[], ["motor2:speed:0.54@0.2"], ["supply:0.3@0.1", "motor1:thrust:0.4@0.3"]]
LIFT_RAD_S = 480.0
"""Lifts the Pelican off the ground (hover is about 450 rad/s)."""


def command(row: int, tick: int) -> np.ndarray:
    """A command that differs per vehicle and changes every tick."""
    return np.full(4, LIFT_RAD_S) + np.array([0.0, 1.0, 2.0, 3.0]) * ((tick + 3 * row) % 5)


def test_a_world_of_three_equals_three_worlds_of_one_bit_for_bit() -> None:
    world = PlantWorld(PELICAN, SIM_RATE_HZ, POSITIONS)
    singles = [PlantWorld(PELICAN, SIM_RATE_HZ, [position]) for position in POSITIONS]
    for row, texts in enumerate(FAULTS):
        schedule = fault_vector([parse_fault(text) for text in texts])
        world.set_faults(row, schedule)
        singles[row].set_faults(0, schedule)
    # Vehicle 2 starts its flight 40 ticks late: its own clock, as in a world it joined later.
    for tick in range(400):
        commands = np.array([command(row, tick) for row in range(3)])
        if tick == 40:
            world.reset(2)
            singles[2].reset(0)
        world.advance(commands, SUBSTEPS)
        for row, single in enumerate(singles):
            single.advance(commands[row : row + 1], SUBSTEPS)
    for row, single in enumerate(singles):
        assert np.array_equal(world.states[row], single.states[0]), f"vehicle {row}: state"
        assert np.array_equal(world.outputs[row], single.outputs[0]), f"vehicle {row}: output"
        assert world.time_us(row) == single.time_us(0), f"vehicle {row}: time"
        assert np.array_equal(world.active_faults(row), single.active_faults(0)), f"{row}"
    assert world.time_us(2) == 360 * 2500, f"vehicle 2 at {world.time_us(2)} µs, expected 0.9 s"
    moved = np.abs(world.states - world.initial).max(axis=1)
    assert moved.min() > 0.1, f"vehicles moved {moved} from their poses: a weak test"
    assert world.active_faults(1)[1] == pytest.approx(0.54), "vehicle 2's fault not in force"
    assert not world.active_faults(0).any(), "vehicle 1 has no fault, yet one is active"


def test_a_reset_of_one_vehicle_leaves_the_others_untouched() -> None:
    world = PlantWorld(PELICAN, SIM_RATE_HZ, POSITIONS)
    for tick in range(200):
        world.advance(np.array([command(row, tick) for row in range(3)]), SUBSTEPS)
    before = world.states.copy(), world.outputs.copy(), world.steps.copy()
    world.reset(1)
    assert np.array_equal(world.states[1], world.initial[1]), "vehicle 2 not back at its pose"
    assert world.steps[1] == 0 and world.time_us(1) == 0, "vehicle 2's clock not at zero"
    assert np.array_equal(world.initial[1, 0:3], POSITIONS[1]), "initial pose is its own"
    for row in (0, 2):
        assert np.array_equal(world.states[row], before[0][row]), f"vehicle {row + 1} moved"
        assert np.array_equal(world.outputs[row], before[1][row]), f"vehicle {row + 1} output"
        assert world.steps[row] == before[2][row] == 600, f"vehicle {row + 1}'s clock moved"


class FakeClock:
    """Seconds that pass only when a test says so."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def barrier(clock: FakeClock, count: int = 3) -> LockstepBarrier:
    return LockstepBarrier(count, controller_timeout_s=2.0, join_timeout_s=10.0, clock=clock)


SPEEDS = np.full(4, LIFT_RAD_S)


def test_the_first_step_waits_for_every_tick_zero_then_steps_once_per_set() -> None:
    clock = FakeClock()
    gate = barrier(clock)
    assert gate.offer(0, 0, SPEEDS) is Offer.JOINED
    assert gate.offer(2, 0, SPEEDS * 2) is Offer.JOINED
    assert not gate.ready(), "stepped with vehicle 2's tick 0 missing"
    assert gate.waiting_for() == [1]
    gate.offer(1, 0, SPEEDS * 3)
    assert gate.ready(), "all three tick 0s are in, yet no step"
    step = gate.take()
    assert step.stepped == [0, 1, 2] and step.resets == [0, 1, 2], step
    assert np.array_equal(step.commands[:, 0], LIFT_RAD_S * np.array([1.0, 3.0, 2.0])), step
    assert not gate.ready(), "ready again with no command of tick 1 in"
    for row in (2, 0):
        assert gate.offer(row, 1, SPEEDS) is Offer.TAKEN
        assert not gate.ready(), f"stepped after vehicle {row + 1}'s command alone"
    assert gate.offer(0, 1, SPEEDS) is Offer.DROPPED_DUPLICATE
    gate.offer(1, 1, SPEEDS)
    assert gate.ready()
    step = gate.take()
    assert step.resets == [] and step.follows == {}, step


def test_the_join_timeout_steps_without_the_missing_vehicle_who_joins_later() -> None:
    clock = FakeClock()
    gate = barrier(clock)
    gate.offer(0, 0, SPEEDS)
    gate.offer(1, 0, SPEEDS)
    clock.now += 9.9
    assert gate.expire().not_joined == [] and not gate.ready(), "gave up before 10 s"
    clock.now += 0.1
    assert gate.expire().not_joined == [2], "vehicle 3 not named at the join timeout"
    assert gate.ready()
    assert gate.take().stepped == [0, 1]
    # Vehicle 3 joins later with its tick 0: in the next step, with a new flight.
    gate.offer(2, 0, SPEEDS)
    assert not gate.ready(), "vehicles 1 and 2 have not sent tick 1"
    gate.offer(0, 1, SPEEDS)
    gate.offer(1, 1, SPEEDS)
    step = gate.take()
    assert step.stepped == [0, 1, 2] and step.resets == [2], step


def test_a_vehicle_waited_on_past_the_controller_timeout_is_lost_and_the_others_go_on() -> None:
    clock = FakeClock()
    gate = barrier(clock)
    for row in range(3):
        gate.offer(row, 0, SPEEDS)
    gate.take()
    gate.offer(0, 1, SPEEDS)
    gate.offer(2, 1, SPEEDS)
    clock.now += 2.0
    assert gate.expire().lost == [], "lost at exactly the timeout, not after it"
    clock.now += 0.01
    assert gate.expire().lost == [1], "vehicle 2 was waited on 2.01 s, yet not lost"
    assert gate.presence[1] is Presence.LOST
    assert gate.expire().lost == [], "a lost vehicle is named once"
    assert gate.ready(), "the others must go on"
    step = gate.take()
    assert step.stepped == [0, 2] and not step.commands[1].any(), step
    # A late command of another tick is dropped; the tick it owed resumes it; tick 0 too.
    assert gate.offer(1, 5, SPEEDS) is Offer.DROPPED_LOST
    assert gate.offer(1, 1, SPEEDS) is Offer.RESUMED
    assert gate.presence[1] is Presence.ACTIVE
    gate.offer(0, 2, SPEEDS)
    gate.offer(2, 2, SPEEDS)
    step = gate.take()
    assert step.stepped == [0, 1, 2] and step.follows == {1: 1}, step


def test_a_lost_vehicle_returns_with_tick_zero_and_a_reset_leaves_the_barrier() -> None:
    clock = FakeClock()
    gate = barrier(clock, count=2)
    gate.offer(0, 0, SPEEDS)
    gate.offer(1, 0, SPEEDS)
    gate.take()
    gate.offer(0, 1, SPEEDS)
    clock.now += 3.0
    assert gate.expire().lost == [1]
    gate.take()
    assert gate.offer(1, 0, SPEEDS) is Offer.RETURNED
    gate.offer(0, 2, SPEEDS)
    assert gate.take().resets == [1]
    # A reset query: the vehicle is not waited for until its next command.
    gate.leave(1)
    gate.offer(0, 3, SPEEDS)
    assert gate.ready(), "waited for a vehicle that has reset and not flown since"
    assert gate.take().stepped == [0]


def test_a_lone_silent_vehicle_never_steps_the_world() -> None:
    clock = FakeClock()
    gate = barrier(clock, count=1)
    assert not gate.ready(), "an empty world stepped"
    gate.offer(0, 7, SPEEDS)  # a plant started again in the middle of a flight
    assert gate.ready()
    step = gate.take()
    assert step.follows == {0: 7} and step.resets == [], step
    clock.now += 5.0
    assert gate.expire().lost == [0]
    assert not gate.ready(), "stepped a world whose only vehicle is lost"


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (["--vehicles", "0"], "--vehicles 0"),
        (["--vehicles", "-3"], "--vehicles -3"),
        (["--vehicles", "257"], "--vehicles 257"),
        (["--vehicles", "2", "--vehicle", "7"], "--vehicle 7"),
        (["--vehicles", "3", *["--initial-position", "1,2,0"] * 2], "given 2 times"),
        (
            ["--vehicles", "2", *["--initial-position", "1,2,0"] * 2, "--offset-line", "90,5"],
            "--offset-line 90,5",
        ),
        (["--vehicles", "2", "--offset-line", "90,-5"], "'90,-5'"),
        (["--controller-timeout", "0"], "--controller-timeout 0"),
        (["--join-timeout", "-1"], "--join-timeout -1"),
        (["--vehicle", "a/b"], "'a/b'"),
    ],
)
def test_plant_sim_refuses_a_bad_world_naming_the_value(
    options: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        plant_main.main(options)
    stderr = capsys.readouterr().err
    assert exited.value.code == 2, f"exit {exited.value.code}, expected 2: {stderr}"
    assert named in stderr, f"{named!r} not named in: {stderr}"


def test_plant_sim_lays_vehicles_out_on_the_offset_line_or_as_given() -> None:
    parser = plant_main.build_parser()
    vehicles, positions = plant_main.world_layout(
        parser.parse_args(
            ["--vehicles", "3", "--initial-position", "10,0,0", "--offset-line", "90,5"]
        )
    )
    assert vehicles == ["1", "2", "3"]
    # Bearing 90 is East, which is −y in the NWU world frame.
    assert np.allclose(positions, [(10, 0, 0), (10, -5, 0), (10, -10, 0)], atol=1e-12), positions
    given = ["--initial-position", "1,2,0", "--initial-position", "3,4,0"]
    _, positions = plant_main.world_layout(parser.parse_args(["--vehicles", "2", *given]))
    assert positions == [(1.0, 2.0, 0.0), (3.0, 4.0, 0.0)], positions
    vehicles, positions = plant_main.world_layout(parser.parse_args(["--vehicle", "hosted"]))
    assert (vehicles, positions) == (["hosted"], [(0.0, 0.0, 0.0)])


def test_a_world_of_several_vehicles_takes_the_queued_transport(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # zenoh 1.10's lowlatency transport froze a world of 32 that instances were joining
    # (transport.QUEUED_TUNING); one vehicle keeps the faster round trip.
    asked: list[TransportTuning] = []

    def open_nothing(*args: object, tuning: TransportTuning, **options: object) -> None:
        asked.append(tuning)
        raise WireConfigError("no session in this test")

    monkeypatch.setattr(plant_main.transport, "open_session", open_nothing)
    # main installs its SIGTERM and SIGINT handlers before it opens the session: not in the
    # test runner's process.
    monkeypatch.setattr(plant_main.signal, "signal", lambda *handler: None)
    assert plant_main.main(["--vehicles", "3"]) == 2
    assert plant_main.main(["--vehicle", "7"]) == 2
    assert asked == [QUEUED_TUNING, DEFAULT_TUNING]
    assert (QUEUED_TUNING.lowlatency, QUEUED_TUNING.qos) == (False, True)
