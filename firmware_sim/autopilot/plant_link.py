"""The firmware's side of the zenoh contract with the plant.

It finds the plant (a query on its info key, retried until it answers), hands it the fault
schedule (a query on the fault key, answered with the schedule as applied), starts a new
flight after a reboot in place (a query on the reset key, answered once the plant is back at
rest at its initial pose with its clock at zero), publishes motor
commands and receives plant states: in lockstep the answer to one tick, with a wall-clock
timeout that names the key; in realtime the newest state, without waiting.

In realtime, ``--link-impair`` puts a seeded impairment stage (``autopilot.link_impairment``)
between the inbox and the loop: every received state passes through it, and the newest one it
releases is the loop's; with ``commands=1`` the motor commands pass through a second stage
before they are put (released ones go out at the next tick's put).

Must not import: ``firmware_sim.plant``.
"""

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from firmware_sim.autopilot.link_impairment import Impairment, ImpairmentStage
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import ACTIVE_SIZE
from firmware_sim.core.state import VehicleState
from firmware_sim.wire import keys, records
from firmware_sim.wire.convert import fault_command_from_vector, plant_vectors_from_payload
from firmware_sim.wire.errors import WireFormatError, WireTimeoutError
from firmware_sim.wire.transport import Inbox, Outbox

RETRY_S = 0.05
"""Pause between queries nobody answered."""
LOCKSTEP_SPIN_US = 100
"""How long a lockstep firmware that waits ``hybrid`` (or ``spin``) polls for the plant's state
before it blocks (:func:`state_spin_s`). A plant process answers within one round trip and its
step, about 90-140 µs here, so most states arrive inside the poll and the firmware's thread
needs no wake-up; a longer poll catches the few late ones and takes the cores they are late
for. The 40 s helix with both faults, ``--plant process --mavlink none --log-dir none``,
interleaved, 2026-12-25, load 0.8-1.5 (the flight's ``tick wall time`` line, p50 / p99 µs):
100 µs 80 / 235, 75 / 240 and 91 / 234 (28.5x, 27.2x, 25.0x real time), at a whole core;
no poll 129 / 284, 125 / 261 and 124 / 273 (18.4x, 19.5x, 19.4x), at 47 % of one. A 300 µs
poll (the loop timed in a scratch copy, two runs) gave p99 454 and 418 µs against 256 and
306 µs without one."""


def state_spin_s(lockstep: bool, wait_method: str, world_vehicles: int = 1) -> float:
    """Seconds a firmware polls for each plant state before it blocks: LOCKSTEP_SPIN_US in
    lockstep when it waits ``spin``, or ``hybrid`` in a world of one vehicle; none when it waits
    ``sleep`` (an instance of a swarm, by default) or ``hybrid`` in a world of
    ``world_vehicles`` > 1, where the state comes only once every vehicle's command is in and
    the poll takes the cores the others need for theirs; none in realtime (it takes the newest
    state without waiting). A plant in the same process has the state queued before the
    firmware asks.

    ``benchmarks.swarm_lockstep --counts 1,4`` with ``firmware-sim --no-plant``, two rounds,
    2026-12-25 03:51-03:54: one vehicle 16.4x and 18.5x real time polling against 8.9x and
    10.8x blocking; a world of four 3.4x and 3.3x polling against 4.4x and 4.5x blocking."""
    if not lockstep or wait_method == "sleep":
        return 0.0
    if wait_method == "hybrid" and world_vehicles > 1:
        return 0.0
    return LOCKSTEP_SPIN_US * 1e-6


ZENOH_QUERY_TIMEOUT = "Timeout"
"""The error payload zenoh itself replies with when a query's timeout passes unanswered."""
HOSTED_QUERY_S = 2.0
"""Timeout of one query of every vehicle's info: a plant of many vehicles on a loaded machine
answers them one by one."""
HOSTED_GRACE_S = 5.0
"""After a plant answered without our vehicle, how long more answers are awaited (a plant's
vehicles may reach this session one after another)."""


def hosted_vehicles(
    session: zenoh.Session, vehicle: str, timeout_s: float
) -> tuple[list[str], str]:
    """The vehicle ids whose plant info answers on this zenoh network, sorted by number, and
    the key expression asked: asked until ``vehicle`` answers, or ``timeout_s`` passes with no
    answer at all, or :data:`HOSTED_GRACE_S` passes after answers without it."""
    key = keys.all_vehicles_key(keys.Topic.INFO)
    own = keys.info_key(vehicle)
    heard: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        answered = False
        for reply in session.get(key, timeout=min(HOSTED_QUERY_S, remaining)):
            if reply.ok is not None:
                answered = True
                # A plant that answers on the query's key, not its own, names nobody.
                with contextlib.suppress(ValueError):
                    heard.add(keys.parse_key(str(reply.ok.key_expr))[0])
        if answered and vehicle not in heard:
            # Some answered, not ours (yet): its own key, directly, before giving up on it.
            timeout = min(HOSTED_QUERY_S, max(0.01, deadline - time.monotonic()))
            if any(r.ok is not None for r in session.get(own, timeout=timeout)):
                heard.add(vehicle)
        if answered and not heard:
            heard.add("(unnamed)")
        if vehicle in heard:
            break
        if heard:
            deadline = min(deadline, time.monotonic() + HOSTED_GRACE_S)
        time.sleep(min(RETRY_S, max(0.0, deadline - time.monotonic())))
    ordered = sorted(heard, key=lambda v: (not v.isdigit(), int(v) if v.isdigit() else 0, v))
    return ordered, key


class PlantTimeoutError(WireTimeoutError):
    """The plant did not answer in time; the message names the key and the wait."""


@dataclass
class PlantSample:
    """One plant state as the firmware uses it: kernel-ready vectors and the plant's time."""

    frame: int
    time_us: int
    state: FloatArray
    """(12,) ``core.state.S_*`` slots."""
    plant_output: FloatArray
    """(9,) delivered speeds, delivered controls, on-ground flag."""
    active_faults: FloatArray
    """(9,) active speed loss, thrust loss, supply drop (logged, never fed to the controller)."""
    command_frame: int | None = None
    """The frame (mod 2**32) of the motor command the plant integrated into this state, as
    the plant names it (``records.PlantState.command_frame``); None if it names none."""


class PlantLink:
    """Talks to one vehicle's plant over an open zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle: str,
        *,
        lockstep: bool,
        impairment: Impairment | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if impairment is not None and lockstep:
            raise ConfigError(
                "--link-impair works on the wall clock (realtime); in lockstep use "
                "--link-delay-ticks and --command-delay-ticks"
            )
        self.session = session
        self.vehicle = vehicle
        self.state_key = keys.state_key(vehicle)
        self.motors_key = keys.motors_key(vehicle)
        self.fault_key = keys.fault_key(vehicle)
        self.info_key = keys.info_key(vehicle)
        self.reset_key = keys.reset_key(vehicle)
        self.info: records.PlantInfo | None = None
        self._inbox = Inbox(session, self.state_key)
        self._motors = Outbox(session, self.motors_key, lockstep=lockstep)
        self._fault_sequence = 0
        self._reset_sequence = 0
        self.state_stage: ImpairmentStage[bytes] | None = None
        self.command_stage: ImpairmentStage[bytes] | None = None
        if impairment is not None:
            self.state_stage = ImpairmentStage(impairment, clock, stream=0)
            if impairment.commands:
                self.command_stage = ImpairmentStage(impairment, clock, stream=1)

    def close(self) -> None:
        """Undeclare everything this link declared (the session stays open)."""
        self._inbox.close()
        self._motors.close()

    @property
    def state_spin_s(self) -> float:
        """How long :meth:`receive_state` polls before it blocks, s (:func:`state_spin_s`)."""
        return self._inbox.spin_s

    @state_spin_s.setter
    def state_spin_s(self, spin_s: float) -> None:
        self._inbox.spin_s = spin_s

    def wait_for_plant(self, timeout_s: float) -> records.PlantInfo:
        """Query the plant's info until it answers; PlantTimeoutError after ``timeout_s``."""
        reply = self._query_until(self.info_key, None, timeout_s)
        if reply is None:
            raise PlantTimeoutError(
                f"{self.info_key}: no plant answered within {timeout_s:g} s "
                "(is plant-sim running on the same zenoh network and vehicle id?)"
            )
        _, info = records.decode(self.info_key, reply, records.PlantInfo)
        self.info = info
        return info

    def initial_sample(self) -> PlantSample:
        """The state of tick 0: at rest at the plant's initial pose (frame 0 resets it)."""
        if self.info is None:
            raise RuntimeError("wait_for_plant() first")
        state = VehicleState.at_rest(
            tuple(float(v) for v in self.info.position),  # type: ignore[arg-type]
            float(self.info.attitude[2]),
        ).vector[0]
        return PlantSample(0, 0, state, np.zeros(PLANT_OUTPUT_SIZE), np.zeros(ACTIVE_SIZE))

    def send_faults(self, faults: FloatArray, timeout_s: float = 2.0) -> records.FaultCommand:
        """Hand the plant a fault schedule (18,); returns the schedule it applied."""
        self._fault_sequence += 1
        command = fault_command_from_vector(faults, self._fault_sequence)
        payload = records.encode(command, self._fault_sequence, 0)
        reply = self._query_until(self.fault_key, payload, timeout_s)
        if reply is None:
            raise PlantTimeoutError(
                f"{self.fault_key}: the plant did not acknowledge the fault schedule "
                f"within {timeout_s:g} s"
            )
        _, applied = records.decode(self.fault_key, reply, records.FaultCommand)
        return applied

    def reset_plant(self, timeout_s: float = 2.0) -> None:
        """Start a new flight: the plant at rest at its initial pose, its clock at zero.

        States the plant published before the reset are dropped, so the next one read is of
        the new flight."""
        self._reset_sequence += 1
        payload = records.encode(records.ResetCommand(self._reset_sequence), 0, 0)
        reply = self._query_until(self.reset_key, payload, timeout_s)
        if reply is None:
            raise PlantTimeoutError(
                f"{self.reset_key}: the plant did not acknowledge reset {self._reset_sequence} "
                f"within {timeout_s:g} s (a plant older than this firmware?)"
            )
        records.decode(self.reset_key, reply, records.ResetCommand)
        self._inbox.latest()
        for stage in (self.state_stage, self.command_stage):
            if stage is not None:
                stage.clear()

    def send_motors(self, frame: int, time_us: int, speeds: FloatArray, armed: bool) -> None:
        """Publish the motor command of tick ``frame`` at ``time_us`` (through the command
        stage, when there is one: then what it releases now goes out)."""
        payload = records.encode_motor_command(speeds, armed, frame, time_us)
        if self.command_stage is None:
            self._motors.put(payload)
            return
        self.command_stage.push(payload)
        for released in self.command_stage.pop_due():
            self._motors.put(released)

    def receive_state(self, frame: int, timeout_s: float) -> PlantSample:
        """Lockstep: the plant's state of tick ``frame``; PlantTimeoutError after the wait."""
        try:
            payload = self._inbox.receive(timeout_s)
        except WireTimeoutError as error:
            raise PlantTimeoutError(
                f"{self.state_key}: the plant did not answer tick {frame} within "
                f"{timeout_s:g} s (plant stopped or stalled)"
            ) from error
        sample = self._decode(payload)
        if sample.frame != frame:
            raise WireFormatError(
                f"{self.state_key}: expected the state of tick {frame}, received tick "
                f"{sample.frame} (two firmwares on one vehicle id?)"
            )
        return sample

    def latest_state(self) -> PlantSample | None:
        """Realtime: the newest state received since the last call, or None (with an
        impairment stage: the last one it released since the last call)."""
        if self.state_stage is None:
            payload = self._inbox.latest()
            return None if payload is None else self._decode(payload)
        while (arrived := self._inbox.next_nowait()) is not None:
            self.state_stage.push(arrived)
        released = self.state_stage.pop_due()
        return self._decode(released[-1]) if released else None

    def _decode(self, payload: bytes) -> PlantSample:
        header, state, output, active, command = plant_vectors_from_payload(self.state_key, payload)
        return PlantSample(header.frame, header.time_us, state, output, active, command)

    def _query_until(self, key: str, payload: bytes | None, timeout_s: float) -> bytes | None:
        """Ask until someone answers or ``timeout_s`` passes: a queryable that has just been
        declared may not have reached this session yet, and zenoh then answers nothing."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            reply = self._query(key, payload, min(0.5, remaining))
            if reply is not None:
                return reply
            time.sleep(min(RETRY_S, max(0.0, deadline - time.monotonic())))
        return None

    def _query(self, key: str, payload: bytes | None, timeout_s: float) -> bytes | None:
        options: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            options["payload"] = payload
        for reply in self.session.get(key, **options):
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            text = reply.err.payload.to_string()
            if text == ZENOH_QUERY_TIMEOUT:
                # zenoh's own answer to a query nobody answered in time (seen with 32
                # vehicles on a loaded machine): no answer yet, asked again, not a refusal.
                return None
            raise WireFormatError(f"{key}: the plant refused: {text}")
        return None
