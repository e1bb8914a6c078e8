"""The lockstep barrier of a plant world: when the world may step, with which commands, and
which vehicles it no longer waits for.

A lockstep world of N vehicles steps when every vehicle it waits for has sent its motor
command for the step; the one whose command completes the set steps the world (``server``).
What it guarantees:

- **Determinism as a whole.** The first step waits for every hosted vehicle's tick 0 (up to
  the join timeout), and from then on every step takes exactly one command of every active
  vehicle, whatever order and thread they arrive on. So an N-vehicle lockstep run in which all
  join at tick 0 is deterministic as a whole: each vehicle's run depends on its own commands
  only (the world integrates rows independently), and the whole world's history is the same
  every time. A vehicle that joins later (after the join timeout, or a new flight of its own)
  joins at a step boundary; its own run is still its own, deterministic in its own ticks.
- **Never a hang.** A vehicle the barrier has waited on for longer than the controller
  timeout is a **lost controller**: :meth:`LockstepBarrier.expire` names it, it leaves the
  barrier, and the others go on. Its motor command becomes zero (rotors stop; it falls and
  rests on the ground, still integrated in the world). Its later commands are dropped, but for
  a tick 0 (a new flight of its own) and the very tick it owed (it was slow, not gone: it
  flies on from where it is); a reset query brings it back too (``server``).
  Vehicles that have not sent their tick 0 when the join timeout has passed since the first
  one did are named, and the world steps without them; they join when their tick 0 comes.

No I/O, no threads, no zenoh: the caller serialises calls, and gives the clock (a function of
seconds, ``time.monotonic`` by default), so that tests drive timeouts without sleeping.

Must not import: ``firmware_sim.autopilot``.
"""

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.mixer import MOTOR_COUNT


class Presence(enum.Enum):
    """Where a vehicle stands with the barrier."""

    ABSENT = "absent"
    """Not (yet) in the world's flight: never sent a command, or reset; not waited for."""
    ACTIVE = "active"
    """Flying in lockstep: each step waits for its command."""
    LOST = "lost"
    """Its controller went silent: not waited for, zero motors, until a tick 0 or a reset."""


class Offer(enum.Enum):
    """What the barrier made of a motor command."""

    TAKEN = "taken"
    """The vehicle's command for the coming step."""
    JOINED = "joined"
    """A tick 0: a new flight of the vehicle, at rest at its initial pose, from the coming step."""
    RETURNED = "returned"
    """A tick 0 of a lost vehicle: it is back, with a new flight."""
    RESUMED = "resumed"
    """The tick a lost vehicle owed, late: it was slow, not gone, and flies on from where it
    is (with N = 1 nothing moved meanwhile, so its run is unchanged)."""
    FOLLOWED = "followed"
    """Another tick than expected: the vehicle's clock follows the firmware's."""
    DROPPED_LOST = "dropped-lost"
    """A lost vehicle's command (not a tick 0): dropped, the vehicle stays lost."""
    DROPPED_DUPLICATE = "dropped-duplicate"
    """A second command before the step: dropped."""


# The per-tick paths below read enum members from these module names: an attribute of an
# enum class is looked up through ``EnumType``'s machinery, measured 0.3 µs a read on this
# machine, and a lockstep tick of one vehicle read a dozen.
_ABSENT, _ACTIVE, _LOST = Presence.ABSENT, Presence.ACTIVE, Presence.LOST
_TAKEN, _JOINED, _RETURNED, _RESUMED = Offer.TAKEN, Offer.JOINED, Offer.RETURNED, Offer.RESUMED
_FOLLOWED, _DROPPED_LOST = Offer.FOLLOWED, Offer.DROPPED_LOST
_DROPPED_DUPLICATE = Offer.DROPPED_DUPLICATE


@dataclass
class WorldStep:
    """What one world step does: a command per vehicle, and the rows it moves."""

    commands: FloatArray
    """(N, 4) rad/s: active vehicles' commands, zero for every other row. On the usual step
    (every row active, no reset, no clock to follow) it is the barrier's own array, valid
    until the next offer: the world integrates it at once."""
    stepped: list[int]
    """Rows whose firmware is waiting for the state this step leads to."""
    resets: list[int] = field(default_factory=list)
    """Rows to put back at rest at their initial pose, time zero, before the step (tick 0)."""
    follows: dict[int, int] = field(default_factory=dict)
    """Row -> tick: the row's clock is set to this tick before the step."""


@dataclass
class Expired:
    """What :meth:`LockstepBarrier.expire` found."""

    lost: list[int] = field(default_factory=list)
    """Rows that became lost controllers now."""
    not_joined: list[int] = field(default_factory=list)
    """Rows the first step stops waiting for now (join timeout)."""


class LockstepBarrier:
    """The barrier of a lockstep world of ``count`` vehicles (rows 0..count-1)."""

    def __init__(
        self,
        count: int,
        *,
        controller_timeout_s: float,
        join_timeout_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.count = count
        self.controller_timeout_s = controller_timeout_s
        self.join_timeout_s = join_timeout_s
        self._clock = clock
        self.presence = [_ABSENT] * count
        self._commands = np.zeros((count, MOTOR_COUNT))
        self._pending = [False] * count
        self._reset = [False] * count
        self._follow: dict[int, int] = {}
        self._expected = [0] * count
        """Tick of each row's next command."""
        self._owed_since = [0.0] * count
        """When the barrier started waiting for each row's command (its last step)."""
        self.started = False
        """True once the world has made its first step."""
        self._first_join_s: float | None = None
        self._join_expired = False
        # Counts kept beside the per-row lists, so that asking whether the world may step,
        # which every command does, costs no pass over the rows (a pending row is active).
        self._active_count = 0
        self._pending_count = 0
        self._usual_step = WorldStep(self._commands, list(range(count)))
        """The step of every tick of a lockstep flight, built once (see :meth:`take`)."""

    def offer(self, row: int, frame: int, speeds: Sequence[float] | FloatArray) -> Offer:
        """Take vehicle ``row``'s motor command of tick ``frame``."""
        presence = self.presence[row]
        if frame == 0:
            outcome = _RETURNED if presence is _LOST else _JOINED
            self._reset[row] = True
            self._follow.pop(row, None)
        elif presence is _LOST:
            if frame != self._expected[row]:
                return _DROPPED_LOST
            outcome = _RESUMED
            self._follow[row] = frame  # its row was integrated meanwhile: back to its tick
        elif presence is _ACTIVE and self._pending[row]:
            return _DROPPED_DUPLICATE
        elif presence is _ABSENT or frame != self._expected[row]:
            outcome = _FOLLOWED
            self._follow[row] = frame
        else:
            outcome = _TAKEN
        if self._first_join_s is None:
            self._first_join_s = self._clock()
        if presence is not _ACTIVE:
            self._active_count += 1
        self.presence[row] = _ACTIVE
        self._commands[row] = speeds
        self._pending[row] = True
        self._pending_count += 1
        return outcome

    def leave(self, row: int) -> None:
        """Vehicle ``row`` starts a new flight (a reset query): not waited for until its next
        command, lost no more."""
        if self.presence[row] is _ACTIVE:
            self._active_count -= 1
            self._pending_count -= self._pending[row]
        self.presence[row] = _ABSENT
        self._pending[row] = False
        self._reset[row] = False
        self._follow.pop(row, None)
        self._expected[row] = 0

    def waiting_for(self) -> list[int]:
        """Rows whose command the next step still needs."""
        if not self.started and not self._join_expired:
            return [
                row
                for row in range(self.count)
                if self.presence[row] is not _ACTIVE or not self._pending[row]
            ]
        return [
            row
            for row in range(self.count)
            if self.presence[row] is _ACTIVE and not self._pending[row]
        ]

    def ready(self) -> bool:
        """True when the world may step: some vehicle is active and none is awaited."""
        if not self.started and not self._join_expired:
            return self._pending_count == self.count
        return 0 < self._active_count == self._pending_count

    def expire(self) -> Expired:
        """Apply the timeouts at the clock's now: the join timeout before the first step, the
        controller timeout after it."""
        now = self._clock()
        expired = Expired()
        if not self.started:
            if (
                not self._join_expired
                and self._first_join_s is not None
                and now - self._first_join_s >= self.join_timeout_s
            ):
                expired.not_joined = self.waiting_for()
                self._join_expired = True
            return expired
        for row in self.waiting_for():
            if now - self._owed_since[row] > self.controller_timeout_s:
                self.presence[row] = _LOST
                self._active_count -= 1
                expired.lost.append(row)
        return expired

    def take(self) -> WorldStep:
        """The step the barrier is ready for (call when :meth:`ready`); clears it."""
        now = self._clock()
        count = self.count
        if self._active_count == count and not self._follow and not any(self._reset):
            # The usual step, every tick of a lockstep flight: every row active, none starting
            # a new flight or following a clock. Done without the passes below, which cost
            # more than a one-vehicle world's integration.
            expected = self._expected
            for row in range(count):
                expected[row] += 1
            self._pending = [False] * count
            self._owed_since = [now] * count
            self._pending_count = 0
            self.started = True
            return self._usual_step
        stepped = [row for row in range(count) if self.presence[row] is _ACTIVE]
        commands = self._commands.copy()
        if len(stepped) < count:  # a row per vehicle: no index array for the few
            for row in range(count):
                if self.presence[row] is not _ACTIVE:
                    commands[row] = 0.0
        step = WorldStep(
            commands,
            stepped,
            [row for row in stepped if self._reset[row]],
            dict(self._follow),
        )
        for row in stepped:
            base = 0 if self._reset[row] else self._follow.get(row, self._expected[row])
            self._expected[row] = base + 1
            self._pending[row] = False
            self._reset[row] = False
            self._owed_since[row] = now
        self._follow.clear()
        self._pending_count = 0
        self.started = True
        return step
