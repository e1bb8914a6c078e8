"""The plant hosted in the firmware's process (``--plant inproc``), on its zenoh session.

Lockstep: a motor command put on the session is integrated inside the put, so its state is
waiting when the put returns, and it equals the simulator advanced by direct calls, bit for
bit. The same records travel on the same keys: a second session on the network sees them.
Only this session's commands drive the plant. Realtime: the plant runs on its own thread and
publishes on the wall clock; ``close`` stops it.

These open a zenoh session with a loopback listener, so they are protocol tests.
"""

import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from firmware_sim.autopilot.plant_link import PlantLink
from firmware_sim.core.model import PELICAN
from firmware_sim.plant.hosted import HostedPlant
from firmware_sim.plant.simulator import PlantWorld
from firmware_sim.wire import keys, records
from firmware_sim.wire.errors import WireTimeoutError
from firmware_sim.wire.transport import Inbox, Outbox, open_session
from tests.support import zenoh_endpoint

pytestmark = pytest.mark.protocol

VEHICLE = "hosted"
SIM_RATE_HZ = 1200
LOOP_RATE_HZ = 400
SUBSTEPS = SIM_RATE_HZ // LOOP_RATE_HZ
START = (20.0, 10.0, 0.0)
HOVER_RAD_S = 480.0
"""A motor speed that lifts the Pelican off the ground (hover is about 450 rad/s)."""


@pytest.fixture
def endpoint() -> str:
    return zenoh_endpoint()


@pytest.fixture
def session(endpoint: str) -> Iterator[zenoh.Session]:
    opened = open_session([endpoint], [])
    try:
        yield opened
    finally:
        opened.close()


@pytest.fixture
def other_session(endpoint: str) -> Iterator[zenoh.Session]:
    """A second participant on the network, connected to ``session``'s listener."""
    opened = open_session([], [endpoint])
    try:
        yield opened
    finally:
        opened.close()


@pytest.fixture
def lockstep(session: zenoh.Session) -> Iterator[tuple[HostedPlant, PlantLink]]:
    """A hosted lockstep plant and the firmware's link to it, which has heard from it."""
    plant = hosted(session, lockstep=True)
    link = PlantLink(session, VEHICLE, lockstep=True)
    try:
        info = link.wait_for_plant(5.0)
        assert (info.lockstep, info.loop_rate_hz) == (1, LOOP_RATE_HZ)
        yield plant, link
    finally:
        link.close()
        plant.close()


def hosted(session: zenoh.Session, *, lockstep: bool) -> HostedPlant:
    return HostedPlant(
        session,
        VEHICLE,
        sim_rate_hz=SIM_RATE_HZ,
        loop_rate_hz=LOOP_RATE_HZ,
        lockstep=lockstep,
        initial_position=START,
    )


def motor_speeds(tick: int) -> np.ndarray:
    """A command that changes every tick, so that a tick applied twice or skipped shows."""
    return np.full(4, HOVER_RAD_S) + np.array([0.0, 1.0, 2.0, 3.0]) * (tick % 7)


def test_lockstep_state_is_ready_when_the_put_returns_and_equals_direct_calls(
    lockstep: tuple[HostedPlant, PlantLink],
) -> None:
    _, link = lockstep
    reference = PlantWorld(PELICAN, SIM_RATE_HZ, [START])
    for tick in range(200):
        link.send_motors(tick, tick * 2500, motor_speeds(tick), armed=True)
        # A zero timeout: the state must already be queued, no waiting on any thread.
        sample = link.receive_state(tick + 1, 0.0)
        reference.advance(motor_speeds(tick)[None], SUBSTEPS)
        assert np.array_equal(sample.state, reference.states[0]), f"tick {tick}: state differs"
        assert np.array_equal(sample.plant_output[:8], reference.outputs[0, :8]), f"tick {tick}"
        assert sample.time_us == reference.time_us(0), f"tick {tick}: time"
        assert sample.command_frame == tick, f"tick {tick}: the state names another command"
    assert reference.states[0, 2] > 0.0, "the commands never lifted the vehicle: a weak test"


def next_state(states: Inbox) -> tuple[records.Header, records.PlantState]:
    return records.decode(keys.state_key(VEHICLE), states.receive(5.0), records.PlantState)


def test_an_observer_on_the_network_sees_the_same_records_on_the_same_keys(
    lockstep: tuple[HostedPlant, PlantLink], other_session: zenoh.Session
) -> None:
    _, link = lockstep
    with Inbox(other_session, keys.state_key(VEHICLE), capacity=64) as states:
        # The observer's subscription reaches the firmware's session a little after the
        # link is up; until then a state published is not sent to it. Wait for the first.
        tick = 0
        deadline = time.monotonic() + 10.0
        seen: bytes | None = None
        while seen is None:
            assert time.monotonic() < deadline, "the observer never received a state"
            link.send_motors(tick, tick * 2500, motor_speeds(tick), armed=True)
            local = link.receive_state(tick + 1, 0.0)
            tick += 1
            try:
                seen = states.receive(0.05)
            except WireTimeoutError:
                continue
        header, _ = records.decode(keys.state_key(VEHICLE), seen, records.PlantState)
        assert header.frame <= local.frame, "the observer saw a state from the future"
        for later in range(tick, tick + 20):
            link.send_motors(later, later * 2500, motor_speeds(later), armed=True)
            local = link.receive_state(later + 1, 0.0)
            header, remote = next_state(states)
            while header.frame < local.frame:  # one publisher's samples arrive in order
                header, remote = next_state(states)
            assert header.frame == local.frame
            assert np.array_equal(remote.position, local.state[0:3]), f"tick {later}"


def test_motor_commands_from_another_session_do_not_drive_a_hosted_plant(
    lockstep: tuple[HostedPlant, PlantLink], session: zenoh.Session, other_session: zenoh.Session
) -> None:
    plant, link = lockstep
    # The other session is connected once it can query the plant's info across the link.
    deadline = time.monotonic() + 10.0
    while not list(other_session.get(keys.info_key(VEHICLE), timeout=0.5)):
        assert time.monotonic() < deadline, "the second session never reached the plant"
    # A witness on the plant's session takes every origin: once it has all the foreign
    # commands, zenoh has dispatched them (one receive thread, in order) to the plant's
    # subscriber too, which must have let them pass.
    with (
        Inbox(session, keys.motors_key(VEHICLE), capacity=64) as witness,
        Outbox(other_session, keys.motors_key(VEHICLE), lockstep=True) as foreign,
    ):
        sent, frame, received = 50, 0, 0
        while received < sent:
            assert time.monotonic() < deadline, f"the witness got {received}/{sent}"
            if frame < sent:
                foreign.publish(records.MotorCommand(motor_speeds(frame), True), frame, 0)
                frame += 1
            try:
                header, _ = records.decode(
                    keys.motors_key(VEHICLE), witness.receive(0.05), records.MotorCommand
                )
            except WireTimeoutError:
                continue
            received = header.frame + 1
    assert plant.server.world_steps == 0, (
        f"a foreign session drove the hosted plant {plant.server.world_steps} ticks"
    )
    link.send_motors(0, 0, motor_speeds(0), armed=True)
    assert link.receive_state(1, 0.0).frame == 1, "the firmware's own command failed"


def test_realtime_hosted_plant_publishes_on_the_wall_clock_and_stops_on_close(
    session: zenoh.Session,
) -> None:
    plant = hosted(session, lockstep=False)
    link = PlantLink(session, VEHICLE, lockstep=False)
    try:
        info = link.wait_for_plant(5.0)
        assert info.lockstep == 0
        frames: list[int] = []
        deadline = time.monotonic() + 10.0
        while len(frames) < 20:
            assert time.monotonic() < deadline, f"only {len(frames)} states in 10 s"
            sample = link.latest_state()
            if sample is not None:
                frames.append(sample.frame)
            time.sleep(0.005)
        assert frames == sorted(frames) and frames[-1] > frames[0], f"frames {frames}"
    finally:
        plant.close()
        thread = plant._thread
        assert thread is not None and not thread.is_alive(), "the plant thread outlived close"
        link.close()
        plant.close()  # idempotent
