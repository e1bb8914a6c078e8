"""A realtime plant world of two vehicles on one zenoh session (``plant.server.WorldServer``).

One wall-clock loop steps both with their newest commands and publishes both states; each
vehicle answers its own info with its own initial position; a vehicle whose firmware goes
silent past the controller timeout (an injected clock: no sleeping through it) is named a lost
controller and its motors stop, while the other's state goes on; a command brings it back.

These open a zenoh session with a loopback listener, so they are protocol tests.
"""

import logging
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh

from firmware_sim.autopilot.plant_link import PlantLink, PlantSample
from firmware_sim.core.model import PELICAN
from firmware_sim.plant.server import WorldServer
from firmware_sim.plant.simulator import PlantWorld
from firmware_sim.testing import free_port
from firmware_sim.wire.transport import open_session

pytestmark = pytest.mark.protocol

VEHICLES = ["a", "b"]
POSITIONS = [(0.0, 0.0, 0.0), (5.0, -2.0, 0.0)]
LIFT_RAD_S = 480.0
WAIT_BOUND_S = 20.0


class FakeClock:
    """The lost-controller clock, moved by the test (the loop's pacing keeps the wall clock)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    opened = open_session([f"tcp/127.0.0.1:{free_port()}"], [])
    try:
        yield opened
    finally:
        opened.close()


def wait_for(
    link: PlantLink, condition: Callable[[PlantSample], bool], what: str, tick: Callable[[], None]
) -> PlantSample:
    """The first state of ``link`` that meets ``condition``, calling ``tick`` between polls."""
    deadline = time.monotonic() + WAIT_BOUND_S
    last = None
    while time.monotonic() < deadline:
        tick()
        sample = link.latest_state()
        if sample is not None:
            last = sample
            if condition(sample):
                return sample
        time.sleep(0.005)
    pytest.fail(f"{link.state_key}: no state where {what} within {WAIT_BOUND_S:g} s; last {last}")


def test_a_realtime_world_steps_both_and_stops_a_lost_controllers_motors(
    session: zenoh.Session, caplog: pytest.LogCaptureFixture
) -> None:
    clock = FakeClock()
    world = PlantWorld(PELICAN, 1200, POSITIONS)
    server = WorldServer(
        session, VEHICLES, world, 400, lockstep=False, controller_timeout_s=2.0, clock=clock
    )
    stop = threading.Event()
    loop = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    loop.start()
    links = [PlantLink(session, vehicle, lockstep=False) for vehicle in VEHICLES]
    frame = [0]

    def drive() -> None:
        links[0].send_motors(frame[0], 0, np.full(4, LIFT_RAD_S), armed=True)
        frame[0] += 1

    try:
        for link, position in zip(links, POSITIONS, strict=True):
            info = link.wait_for_plant(5.0)
            assert np.array_equal(info.position, position), f"{link.info_key}: {info.position}"
        lifted = wait_for(links[0], lambda s: s.state[2] > 0.05, "vehicle a has lifted off", drive)
        # Each state names the command its step integrated: one a's firmware sent.
        assert lifted.command_frame is not None and 0 <= lifted.command_frame < frame[0], lifted
        idle = wait_for(links[1], lambda s: s.frame > 10, "vehicle b is published", lambda: None)
        assert np.array_equal(idle.state[0:3], POSITIONS[1]), f"b moved: {idle.state[0:3]}"
        assert not idle.plant_output[0:4].any(), "vehicle b never commanded, yet its rotors turn"
        assert idle.command_frame is None, "vehicle b never commanded, yet a command is named"
        # Two loop periods after a's last command has been sent, the loop has taken it: only
        # then may the clock move, or the command would be heard after the silence.
        sent = wait_for(links[0], lambda s: True, "any state", lambda: None).frame
        wait_for(links[0], lambda s: s.frame >= sent + 2, "two periods later", lambda: None)
        with caplog.at_level(logging.ERROR, logger="plant"):
            clock.now += 2.5  # a's firmware silent past the controller timeout
            stopped = wait_for(
                links[0],
                lambda s: not s.plant_output[0:4].any(),
                "a's rotors stopped",
                lambda: None,
            )
        assert "lost controller: vehicle a (fcsim/v1/a/fc/motors)" in caplog.text, caplog.text
        assert "vehicle b" not in caplog.text, f"b was never flying, yet named: {caplog.text}"
        assert stopped.frame > 0
        assert stopped.command_frame is None, "a lost controller's stopped rotors name a command"
        # Heard again: its rotors turn again (realtime, as over a radio link come back).
        wait_for(links[0], lambda s: s.plant_output[0] > 0.0, "a's rotors turn again", drive)
    finally:
        stop.set()
        loop.join(5.0)
        for link in links:
            link.close()
        server.close()
    assert not loop.is_alive(), "the realtime loop outlived its stop"
