"""The plant's side of the zenoh contract for a world of N vehicles: per-vehicle keys, info,
fault and reset queryables; motor commands in, states out.

One :class:`~firmware_sim.plant.simulator.PlantWorld` integrates every vehicle in one batch
call of the core per step; each vehicle has its own keys (``wire.keys`` builders with its
vehicle id), its own fault schedule, clock and resets. The single-vehicle plant is the world
with N = 1.

**Lockstep.** The world steps when every vehicle it waits for has sent its motor command of
the step (``barrier``): the command that completes the set integrates every vehicle by
exactly ``SIM_RATE_HZ / LOOP_RATE_HZ`` sub-steps and publishes each stepped vehicle's state of
its tick n+1; a tick 0 puts its vehicle at rest at its initial pose (a new flight). So an
N-vehicle lockstep run in which all join at tick 0 is deterministic as a whole (``barrier``'s
docstring says what is guaranteed and when). The first step waits for every vehicle's tick 0
up to the join timeout, counted from the first tick 0; then it steps without the missing
ones, named in the log, who join at a later step boundary with their tick 0.

**Lost controllers.** A vehicle the barrier has waited on for longer than the controller
timeout (lockstep), or whose firmware has sent nothing for that long (realtime), is a lost
controller: logged once as an error naming the vehicle and its motors key. Its motor command
becomes zero (rotors stop: it falls and rests on the ground, still integrated in the world),
and in lockstep it leaves the barrier, so that the others go on; its state is no longer
published in lockstep (nobody waits for it, and a stalled reader's queue must never fill up
and block the world). A reset query or a tick-0 command brings it back, with a new flight of
its own; so does, in lockstep, the very tick it owed (it was slow, not gone: it flies on from
where it is), and in realtime any command (as over a radio link that came back). Keep the
controller timeout below the firmwares' ``--plant-timeout``, so that the
others' firmwares do not give up on the plant first. The watchdog is :meth:`WorldServer.serve`,
which wakes every ``IDLE_POLL_S`` at most (and a quarter of the controller timeout, if that is
shorter) and applies the timeouts (:meth:`WorldServer.check_timeouts`).

**Realtime.** One wall-clock loop integrates the sub-steps that are due for every vehicle with
its newest motor command and publishes every vehicle's state at the loop rate; a reset puts
one vehicle back at time zero (its own clock; the world's wall clock goes on).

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
  the network cannot drive the same world from zenoh's receive thread at the same time.

Either way the records and keys are the same, so an observer on the zenoh network sees the
same traffic whichever placement runs. One lock serialises the commands of all vehicles
(zenoh delivers those of different firmwares on different threads), the watchdog, resets and
the realtime loop's steps.

**A new flight.** A firmware that reboots in place asks on ``fc/reset``
(``records.ResetCommand``): its vehicle goes back to rest at its initial pose and its clock to
zero, with its fault schedule kept (the firmware sends its own next, as at any start), and the
answer goes out once that is done. In lockstep a motor command of tick 0 does the same.

Must not import: ``firmware_sim.autopilot``.
"""

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
import zenoh

from firmware_sim import __version__
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.plant.barrier import LockstepBarrier, Offer, Presence, WorldStep
from firmware_sim.plant.simulator import PlantWorld
from firmware_sim.wire import keys, records
from firmware_sim.wire.convert import PlantStateWriter, fault_vector_from_command
from firmware_sim.wire.errors import WireFormatError
from firmware_sim.wire.transport import Inbox, Outbox, undeclare

log = logging.getLogger("plant")

IDLE_POLL_S = 0.25
"""How often a waiting plant looks up to check whether it should stop, and apply timeouts."""

DEFAULT_CONTROLLER_TIMEOUT_S = 2.0
"""Wall seconds of silence after which a vehicle's firmware is a lost controller."""

_TAKEN = Offer.TAKEN
_INF = math.inf
"""Read per tick: a module name costs less than an enum class attribute (``barrier``)."""

DEFAULT_JOIN_TIMEOUT_S = 60.0
"""Wall seconds the first lockstep step waits for every vehicle's tick 0."""


class WorldServer:
    """Serves a world of vehicles on an open zenoh session, one row per vehicle id."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicles: Sequence[str],
        world: PlantWorld,
        loop_rate_hz: int,
        lockstep: bool,
        *,
        local_only: bool = False,
        controller_timeout_s: float = DEFAULT_CONTROLLER_TIMEOUT_S,
        join_timeout_s: float = DEFAULT_JOIN_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Serve ``vehicles`` (row i is ``vehicles[i]``) on ``session``; ``local_only`` takes
        motor commands of this session only (a plant hosted in its firmware's process)."""
        if world.sim_rate_hz % loop_rate_hz != 0:
            raise ConfigError(
                f"SIM_RATE_HZ {world.sim_rate_hz} must be a multiple of LOOP_RATE_HZ {loop_rate_hz}"
            )
        if len(vehicles) != world.count:
            raise ConfigError(f"{len(vehicles)} vehicle ids for a world of {world.count}")
        if len(set(vehicles)) != len(vehicles):
            raise ConfigError(f"vehicle ids {list(vehicles)} repeat one")
        self.session = session
        self.vehicles = list(vehicles)
        self.world = world
        self.loop_rate_hz = loop_rate_hz
        self.substeps = world.sim_rate_hz // loop_rate_hz
        self.period_us = 1_000_000 // loop_rate_hz
        self.lockstep = lockstep
        self.controller_timeout_s = controller_timeout_s
        self._clock = clock
        self.motors_keys = [keys.motors_key(vehicle) for vehicle in self.vehicles]
        self.barrier = LockstepBarrier(
            world.count,
            controller_timeout_s=controller_timeout_s,
            join_timeout_s=join_timeout_s,
            clock=clock,
        )
        self.world_steps = 0
        """World steps made so far (lockstep: barrier steps; realtime: loop periods)."""
        self._lock = threading.Lock()
        self._commands = np.zeros((world.count, MOTOR_COUNT))
        """Realtime: each vehicle's newest motor command (zero when lost or never heard)."""
        self._command_frames: list[int | None] = [None] * world.count
        """Realtime: the frame of each vehicle's newest command (None when lost or never heard):
        each state names the command its step integrated (``PlantState.command_frame``)."""
        self._frames = [0] * world.count
        """Realtime: states published to each vehicle since its reset."""
        self._realtime_presence = [Presence.ABSENT] * world.count
        self._heard_s = [0.0] * world.count
        self._lost_drops_logged = [False] * world.count
        self._states = [
            Outbox(session, keys.state_key(vehicle), lockstep=lockstep) for vehicle in self.vehicles
        ]
        self._state_writer = PlantStateWriter()
        """Encodes every published state (under the lock)."""
        origin = zenoh.Locality.SESSION_LOCAL if local_only else zenoh.Locality.ANY
        self._motors: list[zenoh.Subscriber[None]] = []
        self._inboxes: list[Inbox] = []
        for row, key in enumerate(self.motors_keys):
            if lockstep:
                # See the module docstring: the command is handled on the delivering thread.
                self._motors.append(
                    session.declare_subscriber(
                        key,
                        zenoh.handlers.Callback(
                            partial(self._on_motor_sample, row), indirect=False
                        ),
                        allowed_origin=origin,
                    )
                )
            else:
                self._inboxes.append(Inbox(session, key, allowed_origin=origin))
        self._faults = [
            session.declare_queryable(keys.fault_key(vehicle), partial(self._answer_fault, row))
            for row, vehicle in enumerate(self.vehicles)
        ]
        self._resets = [
            session.declare_queryable(keys.reset_key(vehicle), partial(self._answer_reset, row))
            for row, vehicle in enumerate(self.vehicles)
        ]
        # Declared last: a firmware that hears from the info queryable can rely on the rest.
        self._infos = [
            session.declare_queryable(keys.info_key(vehicle), partial(self._answer_info, row))
            for row, vehicle in enumerate(self.vehicles)
        ]

    def close(self) -> None:
        """Undeclare everything (the session stays open); a lockstep command being handled
        finishes first."""
        for subscriber in self._motors:
            undeclare(subscriber)
        for queryable in self._resets:
            undeclare(queryable)
        with self._lock:  # no command is half handled once this is taken
            pass
        for inbox in self._inboxes:
            inbox.close()
        for outbox in self._states:
            outbox.close()
        for queryable in [*self._infos, *self._faults]:
            undeclare(queryable)

    def serve(self, should_stop: Callable[[], bool]) -> None:
        """Run until ``should_stop()`` is true (checked at least every ``IDLE_POLL_S``).

        In lockstep the stepping is done by zenoh's callbacks (see the module docstring) and
        this is the watchdog of the timeouts; a plant hosted in its one firmware's process
        need not call it."""
        if self.lockstep:
            poll_s = min(IDLE_POLL_S, self.controller_timeout_s / 4)
            while not should_stop():
                time.sleep(poll_s)
                self.check_timeouts()
        else:
            self._serve_realtime(should_stop)

    # -- lockstep ------------------------------------------------------------------------

    def _on_motor_sample(self, row: int, sample: zenoh.Sample) -> None:
        """Lockstep: take a vehicle's command; the one that completes the set steps the world."""
        command = self._decode_command(row, sample.payload.to_bytes())
        if command is None:
            return
        header, speeds = command
        with self._lock:
            outcome = self.barrier.offer(row, header.frame, speeds)
            if outcome is not _TAKEN:  # the usual case says nothing
                self._log_offer(row, outcome, header.frame)
            if self.barrier.ready():
                self._step_lockstep(self.barrier.take())

    def check_timeouts(self) -> None:
        """Lockstep: apply the join and controller timeouts now, and step the world if the
        barrier no longer waits for anyone."""
        with self._lock:
            expired = self.barrier.expire()
            if expired.not_joined:
                log.error(
                    "join timeout: no tick 0 from vehicle(s) %s within %g s of the first; the "
                    "world steps without them (they join with their tick 0)",
                    ", ".join(self.vehicles[row] for row in expired.not_joined),
                    self.barrier.join_timeout_s,
                )
            for row in expired.lost:
                self._log_lost(row, f"the world waited for its command for more than "
                               f"{self.controller_timeout_s:g} s")  # fmt: skip
            if self.barrier.ready():
                self._step_lockstep(self.barrier.take())

    def _log_offer(self, row: int, outcome: Offer, frame: int) -> None:
        key = self.motors_keys[row]
        if outcome is Offer.RETURNED:
            log.warning("%s: vehicle %s is back with tick 0: a new flight", key, self.vehicles[row])
        elif outcome is Offer.RESUMED:
            log.warning("%s: vehicle %s is back with tick %d, the one it owed: it flies on",
                        key, self.vehicles[row], frame)  # fmt: skip
        elif outcome is Offer.FOLLOWED:
            log.warning("%s: tick %d received, not the tick expected; following the firmware",
                        key, frame)  # fmt: skip
        elif outcome is Offer.DROPPED_DUPLICATE:
            log.warning("%s: tick %d dropped: a second command before the world stepped",
                        key, frame)  # fmt: skip
        elif outcome is Offer.DROPPED_LOST and not self._lost_drops_logged[row]:
            self._lost_drops_logged[row] = True
            log.warning("%s: tick %d dropped: vehicle %s is a lost controller until a tick 0 "
                        "or a reset", key, frame, self.vehicles[row])  # fmt: skip

    def _log_lost(self, row: int, why: str) -> None:
        self._lost_drops_logged[row] = False
        log.error(
            "lost controller: vehicle %s (%s): %s; its motors stop, the others go on",
            self.vehicles[row],
            self.motors_keys[row],
            why,
        )

    def _step_lockstep(self, step: WorldStep) -> None:
        """Integrate the world one tick and publish the stepped vehicles' states (lock held)."""
        world = self.world
        for row in step.resets:
            world.reset(row)
        for row, frame in step.follows.items():
            world.steps[row] = frame * self.substeps
        world.advance(step.commands, self.substeps)
        self.world_steps += 1
        for row in step.stepped:
            frame = int(world.steps[row]) // self.substeps
            # The barrier stepped it with the command of the tick before this state's.
            self._publish(row, frame, frame * self.period_us, frame - 1)

    # -- realtime ------------------------------------------------------------------------

    def _serve_realtime(self, should_stop: Callable[[], bool]) -> None:
        world = self.world
        started_ns = time.monotonic_ns()
        next_ns = started_ns
        world_step = 0
        while not should_stop():
            next_ns += self.period_us * 1000
            delay = (next_ns - time.monotonic_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                for row, inbox in enumerate(self._inboxes):
                    payload = inbox.latest()
                    if payload is not None:
                        self._take_realtime_command(row, payload)
                self._expire_realtime()
                due = (time.monotonic_ns() - started_ns) * world.sim_rate_hz
                steps = int(due // 1_000_000_000 - world_step)
                if steps > 0:
                    world.advance(self._commands, steps)
                    world_step += steps
                self.world_steps += 1
                for row in range(world.count):
                    self._frames[row] += 1
                    self._publish(
                        row, self._frames[row], world.time_us(row), self._command_frames[row]
                    )

    def _take_realtime_command(self, row: int, payload: bytes) -> None:
        command = self._decode_command(row, payload)
        if command is None:
            return
        header, speeds = command
        if self._realtime_presence[row] is Presence.LOST:
            # Realtime has no tick to owe: a controller heard again flies its vehicle on from
            # where it fell to, as over a radio link that came back; a tick 0 is a new flight.
            if header.frame == 0:
                self._log_offer(row, Offer.RETURNED, header.frame)
                self._reset_row(row)
            else:
                self._log_offer(row, Offer.RESUMED, header.frame)
        self._realtime_presence[row] = Presence.ACTIVE
        self._heard_s[row] = self._clock()
        self._commands[row] = speeds
        self._command_frames[row] = header.frame

    def _expire_realtime(self) -> None:
        now = self._clock()
        for row in range(self.world.count):
            if (
                self._realtime_presence[row] is Presence.ACTIVE
                and now - self._heard_s[row] > self.controller_timeout_s
            ):
                self._realtime_presence[row] = Presence.LOST
                self._commands[row] = 0.0
                self._command_frames[row] = None
                self._log_lost(row, f"no motor command for more than "
                               f"{self.controller_timeout_s:g} s")  # fmt: skip

    # -- shared --------------------------------------------------------------------------

    def _reset_row(self, row: int) -> None:
        """A new flight of vehicle ``row`` (lock held): at rest at its initial pose, time 0."""
        self.world.reset(row)
        self.barrier.leave(row)
        self._commands[row] = 0.0
        self._command_frames[row] = None
        self._frames[row] = 0
        self._realtime_presence[row] = Presence.ABSENT
        if self._inboxes:
            self._inboxes[row].latest()  # a command of the flight before must not drive this one

    def _decode_command(
        self, row: int, payload: bytes
    ) -> tuple[records.Header, tuple[float, float, float, float]] | None:
        """The header and motor speeds of a command; None (logged) if it is not one or a speed
        is not finite or negative."""
        key = self.motors_keys[row]
        try:
            header, speeds, _armed = records.decode_motor_command(key, payload)
        except WireFormatError as error:
            log.error("%s", error)  # a bad packet is dropped, never fatal
            return None
        s1, s2, s3, s4 = speeds
        # NaN fails every comparison; spelt out, not a generator: this runs every tick.
        if not (0.0 <= s1 < _INF and 0.0 <= s2 < _INF and 0.0 <= s3 < _INF and 0.0 <= s4 < _INF):
            log.error("%s: motor command %s dropped (not finite or negative)", key, speeds)
            return None
        return header, speeds

    def _publish(self, row: int, frame: int, time_us: int, command_frame: int | None) -> None:
        world = self.world
        self._states[row].put(
            self._state_writer.payload(
                world.states[row],
                world.outputs[row],
                world.active_faults(row),
                frame,
                time_us,
                command_frame,
            )
        )

    def _answer_info(self, row: int, query: Any) -> None:
        world = self.world
        info = records.PlantInfo(
            sim_rate_hz=world.sim_rate_hz,
            loop_rate_hz=self.loop_rate_hz,
            lockstep=self.lockstep,
            plant_version=__version__,
            position=world.initial[row, 0:3].copy(),
            attitude=world.initial[row, 6:9].copy(),
            world_vehicles=len(self.vehicles),
        )
        # On its own key, not the query's: a query of every vehicle's info
        # (``fcsim/v1/*/plant/info``) learns from the reply which vehicle answered.
        key = keys.info_key(self.vehicles[row])
        query.reply(key, records.encode(info, 0, world.time_us(row)))

    def _answer_reset(self, row: int, query: Any) -> None:
        key = keys.reset_key(self.vehicles[row])
        try:
            if query.payload is None:
                raise WireFormatError(f"{key}: a reset query needs a ResetCommand payload")
            _, command = records.decode(key, bytes(query.payload.to_bytes()), records.ResetCommand)
        except WireFormatError as error:
            query.reply_err(str(error))
            return
        with self._lock:
            self._reset_row(row)
        log.info("%s: reset %d: a new flight at rest at the initial pose", key, command.sequence)
        query.reply(query.key_expr, records.encode(command, 0, 0))

    def _answer_fault(self, row: int, query: Any) -> None:
        key = keys.fault_key(self.vehicles[row])
        try:
            if query.payload is None:
                raise WireFormatError(f"{key}: a fault query needs a FaultCommand payload")
            header, command = records.decode(
                key, bytes(query.payload.to_bytes()), records.FaultCommand
            )
            faults = fault_vector_from_command(command)
        except (WireFormatError, ConfigError) as error:
            query.reply_err(str(error))
            return
        self.world.set_faults(row, faults)
        log.info("%s: fault schedule %d applied", key, command.sequence)
        query.reply(query.key_expr, records.encode(command, header.frame, self.world.time_us(row)))
