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
        header, state, output, active = plant_vectors_from_payload(self.state_key, payload)
        return PlantSample(header.frame, header.time_us, state, output, active)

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
            raise WireFormatError(f"{key}: the plant refused: {reply.err.payload.to_string()}")
        return None
