"""The plant's side of the zenoh contract: answer info and fault queries, turn motor commands
into states.

Lockstep: each motor command of tick n advances the simulation by exactly
``SIM_RATE_HZ / LOOP_RATE_HZ`` sub-steps and is answered with the state of tick n+1; tick 0
resets the vehicle to rest at its initial pose (a new flight). Realtime: the simulation follows
the wall clock, integrating the sub-steps that are due with the newest motor command, and
publishes at the loop rate.

**Where the lockstep work runs.** A lockstep motor command is handled in a zenoh callback
(``Callback(indirect=False)``), on whichever thread delivers the sample, not on a Python thread
of the plant's own that a queue would have to wake:

- in its own process (``plant-sim``) that is zenoh's receive thread: the command is read off
  the socket, integrated and answered on one thread, and the plant's only wake-up per tick is
  the transport's own (``benchmarks/zenoh_roundtrip.py --waiters`` measures what a queue and a
  second thread cost; the two-process helix went from 345.8 to 242.7 µs a tick);
- hosted in the firmware's process (``firmware-sim --plant inproc``, ``local_only``), on the
  same zenoh session, that is the firmware's own thread: zenoh delivers a publication to a
  subscriber of the same session inside the ``put``, so the state of tick n+1 is queued for
  the firmware before its ``put`` of tick n returns, with no thread hand-over at all. The
  subscriber then takes samples of this session only, so that a second firmware elsewhere on
  the network cannot drive the same simulator from zenoh's receive thread at the same time.

Either way the records and keys are the same, so an observer on the zenoh network sees the
same traffic whichever placement runs. A lock serialises commands in case zenoh ever delivers
two at once (a user's ``ZENOH_RUNTIME`` with several receive threads), and serialises a reset
with them and with the realtime loop's steps.

**A new flight.** A firmware that reboots in place asks on ``fc/reset``
(``records.ResetCommand``): the vehicle goes back to rest at its initial pose and the clock to
zero, with the fault schedule kept (the firmware sends its own next, as at any start), and the
answer goes out once that is done. In lockstep a motor command of tick 0 does the same; in
realtime the loop restarts its wall-clock epoch and frame count at the reset.

Must not import: ``firmware_sim.autopilot``.
"""

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from firmware_sim import __version__
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.plant.simulator import PlantSimulator
from firmware_sim.wire import keys, records
from firmware_sim.wire.convert import fault_vector_from_command, plant_state_payload
from firmware_sim.wire.errors import WireFormatError
from firmware_sim.wire.transport import Inbox, Outbox, undeclare

log = logging.getLogger("plant")

IDLE_POLL_S = 0.25
"""How often a waiting plant looks up from its inbox to check whether it should stop."""


class PlantServer:
    """Serves one simulated vehicle on an open zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle: str,
        simulator: PlantSimulator,
        loop_rate_hz: int,
        lockstep: bool,
        *,
        local_only: bool = False,
    ) -> None:
        """Serve ``vehicle`` on ``session``; ``local_only`` takes motor commands of this session
        only (a plant hosted in its firmware's process)."""
        if simulator.sim_rate_hz % loop_rate_hz != 0:
            raise ConfigError(
                f"SIM_RATE_HZ {simulator.sim_rate_hz} must be a multiple of LOOP_RATE_HZ "
                f"{loop_rate_hz}"
            )
        self.session = session
        self.vehicle = vehicle
        self.simulator = simulator
        self.loop_rate_hz = loop_rate_hz
        self.substeps = simulator.sim_rate_hz // loop_rate_hz
        self.period_us = 1_000_000 // loop_rate_hz
        self.lockstep = lockstep
        self.motors_key = keys.motors_key(vehicle)
        self.state_key = keys.state_key(vehicle)
        self._state = Outbox(session, self.state_key, lockstep=lockstep)
        self._command = np.zeros(MOTOR_COUNT)
        self.frames_served = 0
        self._inbox: Inbox | None = None
        self._motors: zenoh.Subscriber[None] | None = None
        self._lock = threading.Lock()
        self._epoch = 0
        """Resets so far; the realtime loop restarts its clock when this changes."""
        self._epoch_started_ns = 0
        origin = zenoh.Locality.SESSION_LOCAL if local_only else zenoh.Locality.ANY
        if lockstep:
            # See the module docstring: the command is handled on the delivering thread.
            self._motors = session.declare_subscriber(
                self.motors_key,
                zenoh.handlers.Callback(self._on_motor_sample, indirect=False),
                allowed_origin=origin,
            )
        else:
            self._inbox = Inbox(session, self.motors_key, allowed_origin=origin)
        self._fault = session.declare_queryable(keys.fault_key(vehicle), self._answer_fault)
        self._reset = session.declare_queryable(keys.reset_key(vehicle), self._answer_reset)
        # Declared last: a firmware that hears from the info queryable can rely on the rest.
        self._info = session.declare_queryable(keys.info_key(vehicle), self._answer_info)

    def close(self) -> None:
        """Undeclare everything (the session stays open); a lockstep command being handled
        finishes first."""
        if self._motors is not None:
            undeclare(self._motors)
        undeclare(self._reset)
        with self._lock:  # no command is half handled once this is taken
            pass
        if self._inbox is not None:
            self._inbox.close()
        self._state.close()
        undeclare(self._info)
        undeclare(self._fault)

    def serve(self, should_stop: Callable[[], bool]) -> None:
        """Run until ``should_stop()`` is true (checked at least every ``IDLE_POLL_S``).

        In lockstep the work is done by zenoh's callbacks (see the module docstring) and this
        only waits; a plant hosted in another process's lockstep loop need not call it."""
        if self.lockstep:
            while not should_stop():
                time.sleep(IDLE_POLL_S)
        else:
            self._serve_realtime(should_stop)

    def _on_motor_sample(self, sample: zenoh.Sample) -> None:
        """Lockstep: advance one tick on a motor command and publish the state it leads to."""
        command = self._decode_command(sample.payload.to_bytes())
        if command is None:
            return
        header, speeds = command
        with self._lock:
            if header.frame == 0:
                self.simulator.reset()
            elif header.frame != self.frames_served:
                log.warning(
                    "%s: tick %d received, tick %d expected; following the firmware",
                    self.motors_key,
                    header.frame,
                    self.frames_served,
                )
                self.simulator.step = header.frame * self.substeps
            self._command[:] = speeds
            self.simulator.advance(self._command, self.substeps)
            self.frames_served = header.frame + 1
            self._publish(self.frames_served, self.frames_served * self.period_us)

    def _serve_realtime(self, should_stop: Callable[[], bool]) -> None:
        assert self._inbox is not None  # declared for realtime in __init__
        epoch = self._epoch
        started_ns = time.monotonic_ns()
        next_ns = started_ns
        frame = 0
        while not should_stop():
            next_ns += self.period_us * 1000
            delay = (next_ns - time.monotonic_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                if self._epoch != epoch:  # a reset: a new flight from time zero
                    epoch = self._epoch
                    started_ns = next_ns = self._epoch_started_ns
                    frame = 0
                payload = self._inbox.latest()
                if payload is not None:
                    command = self._decode_command(payload)
                    if command is not None:
                        self._command[:] = command[1]
                due = (time.monotonic_ns() - started_ns) * self.simulator.sim_rate_hz
                steps = int(due // 1_000_000_000 - self.simulator.step)
                if steps > 0:
                    self.simulator.advance(self._command, steps)
                frame += 1
                self._publish(frame, self.simulator.time_us)

    def _decode_command(
        self, payload: bytes
    ) -> tuple[records.Header, tuple[float, float, float, float]] | None:
        """The header and motor speeds of a command; None (logged) if it is not one or a speed
        is not finite or negative."""
        try:
            header, speeds, _armed = records.decode_motor_command(self.motors_key, payload)
        except WireFormatError as error:
            log.error("%s", error)  # a bad packet is dropped, never fatal
            return None
        if not all(math.isfinite(speed) and speed >= 0.0 for speed in speeds):
            log.error(
                "%s: motor command %s dropped (not finite or negative)", self.motors_key, speeds
            )
            return None
        return header, speeds

    def _publish(self, frame: int, time_us: int) -> None:
        simulator = self.simulator
        self._state.put(
            plant_state_payload(
                simulator.state, simulator.output, simulator.active_faults(), frame, time_us
            )
        )

    def _answer_info(self, query: Any) -> None:
        info = records.PlantInfo(
            sim_rate_hz=self.simulator.sim_rate_hz,
            loop_rate_hz=self.loop_rate_hz,
            lockstep=self.lockstep,
            plant_version=__version__,
            position=self.simulator.initial[0:3].copy(),
            attitude=self.simulator.initial[6:9].copy(),
        )
        # On its own key, not the query's: a query of every vehicle's info
        # (``fcsim/v1/*/plant/info``) learns from the reply which vehicle answered.
        query.reply(keys.info_key(self.vehicle), records.encode(info, 0, self.simulator.time_us))

    def _answer_reset(self, query: Any) -> None:
        key = keys.reset_key(self.vehicle)
        try:
            if query.payload is None:
                raise WireFormatError(f"{key}: a reset query needs a ResetCommand payload")
            _, command = records.decode(key, bytes(query.payload.to_bytes()), records.ResetCommand)
        except WireFormatError as error:
            query.reply_err(str(error))
            return
        with self._lock:
            self.simulator.reset()
            self.frames_served = 0
            self._command[:] = 0.0
            if self._inbox is not None:
                self._inbox.latest()  # a command of the flight before must not drive this one
            self._epoch_started_ns = time.monotonic_ns()
            self._epoch += 1
        log.info("%s: reset %d: a new flight at rest at the initial pose", key, command.sequence)
        query.reply(query.key_expr, records.encode(command, 0, 0))

    def _answer_fault(self, query: Any) -> None:
        key = keys.fault_key(self.vehicle)
        try:
            if query.payload is None:
                raise WireFormatError(f"{key}: a fault query needs a FaultCommand payload")
            header, command = records.decode(
                key, bytes(query.payload.to_bytes()), records.FaultCommand
            )
            faults: FloatArray = fault_vector_from_command(command)
        except (WireFormatError, ConfigError) as error:
            query.reply_err(str(error))
            return
        self.simulator.set_faults(faults)
        log.info("%s: fault schedule %d applied", key, command.sequence)
        query.reply(query.key_expr, records.encode(command, header.frame, self.simulator.time_us))
