"""MAVLink 2 message signing of the vehicle: the key, the timestamps, the policy, the counters.

What it is for: :class:`Signing` is the one signing state of a vehicle, shared by all its links
(:class:`firmware_sim.mavlink.link.MavlinkLinks` signs each outgoing frame and checks each
incoming one with it); :class:`SigningService` handles SETUP_SIGNING and tells the drops in
STATUSTEXT. The rules are the MAVLink signing guide's and ArduPilot's:

- A signature is 13 bytes after the CRC: the sender's link id, a 48-bit timestamp (10 µs units
  since 2015-01-01 00:00:00 UTC, :data:`EPOCH_UNIX_S`) and the first 6 bytes of SHA-256 over
  the 32-byte secret key, the frame (header with the signed flag, payload, CRC), the link id
  and the timestamp.
- Outgoing: every frame gets a fresh timestamp, ``max(last + 1, wall clock)``, so the
  timestamps the vehicle sends never go backwards, whatever the wall clock does (in lockstep
  too: signing timestamps are real-world time, not simulated time; the wall clock only pushes
  them forward). Across a restart they continue from ``max(wall clock, stored + margin)``:
  the stored timestamp is saved whenever the one in use has moved :data:`SAVE_INTERVAL_UNITS`
  (10 s) past it and at exit, so ``margin`` (:data:`RESTART_MARGIN_UNITS`, 12 s) covers what
  was used after the last save.
- Incoming: a signed frame is accepted if its signature holds *and* its timestamp is newer
  than the last accepted from its stream, ``(link id, system, component)``, one table for all
  links (a frame captured on one link and replayed on another is a replay); the first frame of
  a stream may be at most a minute older than the vehicle's timestamp (:data:`REPLAY_WINDOW_UNITS`).
  That minute is checked on a stream's first frame only, as the C library and pymavlink do:
  later frames must beat the stream's own last timestamp, which is newer than any captured
  frame, while a ground station that only sends (pymavlink advances its timestamp by one per
  frame) would fall more than a minute behind the vehicle's clock and be refused for nothing.
  An accepted timestamp ahead of the vehicle's moves the vehicle's forward.
- The signature is checked *before* the stream's timestamp is taken: pymavlink records the
  timestamp of a frame whose signature then fails, so one forged frame with a timestamp far in
  the future would make every later genuine frame of that stream a "replay". This is why the
  link does not give the key to pymavlink's parser and checks here instead.
- Unsigned and badly signed frames are accepted on a secure link (:attr:`EndpointSpec.secure`,
  by default the TCP link: ArduPilot's USB port), and RADIO_STATUS everywhere (a radio
  inserts it unsigned); the rest is dropped and counted per reason (:class:`DropReason`).
- SETUP_SIGNING (:class:`SigningService`): while signing is off it is taken from any link;
  while on, only signed with the current key or from a secure link. It sets the key and the
  initial timestamp (the vehicle's never goes back: the larger one wins) and turns signing on
  at once on every link; the all-zero key with timestamp 0 turns it off. The new state is
  saved before it takes effect (:attr:`Signing.persist`); one that cannot be saved is
  refused with the reason, as a parameter is.

The key is never logged, never in a STATUSTEXT, never in a repr: :class:`SigningRecord`
prints ``key=<set>``.

Must not import: anything of the project but ``firmware_sim.core`` (``.link`` imports this
module); no file I/O here (the autopilot persists the record:
``firmware_sim.autopilot.signing_file``).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_sim.core.errors import ConfigError, FcsimError

log = logging.getLogger("mavlink")

KEY_SIZE = 32
"""Bytes of a MAVLink signing key."""
SIGNATURE_SIZE = 13
"""Bytes a signature adds after the CRC: link id, 6 of timestamp, 6 of SHA-256."""
SIGNED_FLAG = mavlink2.MAVLINK_IFLAG_SIGNED
EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC, the signing timestamps' epoch, in Unix seconds."""
UNITS_PER_S = 100_000
"""Signing timestamps count 10 µs units."""
TIMESTAMP_LIMIT = 1 << 48
REPLAY_WINDOW_UNITS = 60 * UNITS_PER_S
"""A stream's first frame may be at most this much older than the vehicle's timestamp."""
SAVE_INTERVAL_UNITS = 10 * UNITS_PER_S
"""The timestamp in use is saved once it has moved this far past the one saved (ArduPilot
saves its own every 30 s, to flash; a file costs less, and the shorter the interval, the less
a restart puts the vehicle's timestamps ahead of the wall clock: see the margin)."""
RESTART_MARGIN_UNITS = SAVE_INTERVAL_UNITS + 2 * UNITS_PER_S
"""A start continues this far after the stored timestamp (at least), past anything used after
the last save: the save interval, and 2 s for a save in flight when the process died. So a
vehicle started again soon after it stopped signs up to 12 s ahead of the wall clock, which
its peers accept (the MAVLink guide lets timestamps run ahead); a peer that follows the
vehicle's timestamps (pymavlink does) is then as far ahead, for as long."""
MAX_STREAMS = 1024
"""Streams (link id, system, component) whose last timestamp is kept; a new stream beyond it
is refused (counted ``streams_full``). Only a holder of the key can make one."""
UNSIGNED_ACCEPTED_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
"""Accepted unsigned on every link: a telemetry radio inserts RADIO_STATUS itself."""
DROP_REPORT_US = 1_000_000
"""At most one STATUSTEXT summing up the drops per this much vehicle time."""
_SIGNATURE_TIMESTAMP = slice(-12, -6)


class SigningError(FcsimError, ValueError):
    """A key or timestamp that cannot be used; the message says which and why."""


class Admission(enum.Enum):
    """What signing makes of an incoming frame (:meth:`Signing.admit`)."""

    VERIFIED = "verified"
    """Signed with our key, its timestamp new: handled, and ``get_signed()`` says so."""
    ALLOWED = "allowed"
    """Let through unverified: signing is off, a secure link, or RADIO_STATUS."""
    DROPPED = "dropped"


class DropReason(enum.Enum):
    """Why an incoming frame was dropped while signing is on."""

    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad"
    """Signed, but not with our key (or altered on the way)."""
    REPLAYED = "replayed"
    """Signed with our key, but its timestamp is not newer than its stream's last, or it starts
    a stream more than a minute behind the vehicle's timestamp."""
    STREAMS_FULL = "streams full"


@dataclass(frozen=True)
class SigningRecord:
    """What persists of the signing state: the key (None: off) and the last timestamp."""

    key: bytes | None = field(repr=False)
    timestamp: int

    def __repr__(self) -> str:
        return f"SigningRecord(key={'<set>' if self.key else None}, timestamp={self.timestamp})"


@dataclass
class SigningCounters:
    """What signing did since the start (frames)."""

    signed_accepted: int = 0
    """Frames whose signature and timestamp held."""
    unsigned_accepted: int = 0
    """Unsigned or badly signed frames let through: secure link, or RADIO_STATUS."""
    dropped: dict[DropReason, int] = field(default_factory=lambda: dict.fromkeys(DropReason, 0))
    """Frames dropped, per reason."""
    dropped_total: int = 0
    """Frames dropped, all reasons: what the once-a-tick check of new drops reads."""
    withheld_mavlink1: int = 0
    """Frames not sent to a peer that speaks only MAVLink 1, which cannot carry a signature."""


def timestamp_of(unix_s: float) -> int:
    """The signing timestamp (10 µs units since 2015) of a Unix time; 0 before 2015."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * UNITS_PER_S))


def check_key(key: bytes) -> bytes:
    """``key`` as bytes if it is a usable key (32 bytes, not all zero); SigningError if not."""
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_SIZE:
        size = len(key) if isinstance(key, bytes | bytearray) else type(key).__name__
        raise SigningError(f"a signing key is {KEY_SIZE} bytes, not {size}")
    if not any(key):
        raise SigningError("the all-zero signing key is no secret (it turns signing off)")
    return bytes(key)


class Signing:
    """The signing state of one vehicle, shared by its links (see the module docstring).

    ``record``: the persisted state to continue from (None: off, nothing stored);
    ``wall_clock``: Unix seconds (``time.time``; tests inject one that goes backwards);
    ``persist``: called with the new record before a SETUP_SIGNING takes effect and at exit
    (:meth:`save`); an ``OSError`` from it refuses the setup. None keeps the state in memory
    only (a scripted flight). ``persist_timestamp``: what saves the timestamp when it is due
    (:meth:`save_if_due`, from the flight loop: the autopilot writes it off the loop's thread);
    ``persist`` when None.
    """

    def __init__(
        self,
        record: SigningRecord | None = None,
        *,
        wall_clock: Callable[[], float] = time.time,
        persist: Callable[[SigningRecord], None] | None = None,
        persist_timestamp: Callable[[SigningRecord], None] | None = None,
    ) -> None:
        self._wall_clock = wall_clock
        self.persist = persist
        self.persist_timestamp = persist_timestamp or persist
        self.counters = SigningCounters()
        self._key: bytes | None = None
        self._timestamp = timestamp_of(wall_clock())
        self._saved = 0
        if record is not None:
            if record.key is not None:
                self._key = check_key(record.key)
            # Past anything used after the last save, whatever the wall clock says now.
            self._timestamp = max(self._timestamp, record.timestamp + RESTART_MARGIN_UNITS)
            self._saved = record.timestamp
        self._streams: dict[tuple[int, int, int], int] = {}

    def __repr__(self) -> str:
        return f"Signing({'on' if self.enabled else 'off'}, timestamp={self._timestamp})"

    @property
    def enabled(self) -> bool:
        """Whether frames are signed and checked."""
        return self._key is not None

    @property
    def timestamp(self) -> int:
        """The last timestamp used (or the one the next frame starts from)."""
        return self._timestamp

    def record(self) -> SigningRecord:
        """The state to persist now."""
        return SigningRecord(self._key, self._timestamp)

    def is_current_key(self, key: bytes) -> bool:
        """Whether ``key`` is the key in use (compared in constant time)."""
        return self._key is not None and hmac.compare_digest(self._key, bytes(key))

    # --- setting up ------------------------------------------------------------------------

    def setup(self, key: bytes, initial_timestamp: int) -> bool:
        """Use ``key`` from now on, on every link, with the timestamp at least
        ``initial_timestamp``; the all-zero key with timestamp 0 turns signing off. Returns
        whether signing is now on. The new state is persisted first: SigningError for a key or
        timestamp that cannot be used, OSError (from :attr:`persist`) if it cannot be saved,
        and in both cases nothing changes."""
        key = bytes(key)
        if not 0 <= initial_timestamp < TIMESTAMP_LIMIT:
            raise SigningError(f"initial timestamp {initial_timestamp} is not a 48-bit number")
        if len(key) == KEY_SIZE and not any(key) and initial_timestamp == 0:
            new_key = None
        elif len(key) == KEY_SIZE and not any(key):
            raise SigningError(
                "the all-zero key turns signing off only with initial timestamp 0, "
                f"not {initial_timestamp}"
            )
        else:
            new_key = check_key(key)
        timestamp = max(self._timestamp, initial_timestamp)
        if self.persist is not None:
            self.persist(SigningRecord(new_key, timestamp))
        if new_key != self._key:
            # Timestamps seen under another key say nothing about frames signed with this one.
            self._streams.clear()
        self._key = new_key
        self._timestamp = timestamp
        self._saved = timestamp
        return self.enabled

    def save_if_due(self) -> bool:
        """Persist the timestamp if it has moved :data:`SAVE_INTERVAL_UNITS` past the one
        saved (called once a tick; cheap otherwise). True if it saved. A failed save (a full
        disk) is logged and tried again at the next interval."""
        persist = self.persist_timestamp
        if persist is None or self._key is None:
            return False  # while off no timestamp is sent: none needs to be kept
        if self._timestamp - self._saved < SAVE_INTERVAL_UNITS:
            return False
        record = self.record()
        self._saved = record.timestamp
        try:
            persist(record)
        except OSError as error:
            log.warning("cannot save the signing timestamp: %s", error)
            return False
        return True

    def save(self) -> None:
        """Persist the state now (at exit); OSError if it cannot be written."""
        if self.persist is not None:
            record = self.record()
            self.persist(record)
            self._saved = record.timestamp

    # --- outgoing --------------------------------------------------------------------------

    def next_timestamp(self) -> int:
        """The timestamp of the next frame sent: one past the last, or the wall clock's."""
        now = int((self._wall_clock() - EPOCH_UNIX_S) * UNITS_PER_S)
        timestamp = self._timestamp + 1
        if now > timestamp:
            timestamp = now
        self._timestamp = timestamp
        return timestamp

    def signature(self, frame: bytes, link_id: int) -> bytes:
        """The 13 signature bytes of ``frame`` (header with the signed flag set, payload and
        CRC) sent on link ``link_id``, with a fresh timestamp. Signing must be on."""
        key = self._key
        assert key is not None, "signature() while signing is off"
        stamp = bytes((link_id,)) + self.next_timestamp().to_bytes(6, "little")
        return stamp + hashlib.sha256(key + frame + stamp).digest()[:6]

    # --- incoming --------------------------------------------------------------------------

    def check(self, frame: bytes | bytearray | memoryview) -> DropReason | None:
        """Check a signed MAVLink 2 frame (signature included); None if it is accepted (its
        stream's timestamp then moves to it), else why not. Signing must be on."""
        key = self._key
        assert key is not None, "check() while signing is off"
        expected = hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return DropReason.BAD_SIGNATURE
        timestamp = int.from_bytes(frame[_SIGNATURE_TIMESTAMP], "little")
        stream = (frame[-SIGNATURE_SIZE], frame[5], frame[6])
        last = self._streams.get(stream)
        if last is None:
            if timestamp + REPLAY_WINDOW_UNITS < self._timestamp:
                return DropReason.REPLAYED
            if len(self._streams) >= MAX_STREAMS:
                return DropReason.STREAMS_FULL
        elif timestamp <= last:
            return DropReason.REPLAYED
        self._streams[stream] = timestamp
        if timestamp > self._timestamp:
            self._timestamp = timestamp
        return None

    def admit(
        self, frame: bytes | bytearray | memoryview, message_id: int, secure: bool
    ) -> Admission:
        """The policy for one incoming frame with a good CRC while signing is on. Signed
        frames are checked (:meth:`check`); unsigned and badly signed ones pass on a secure
        link, RADIO_STATUS everywhere; the rest is dropped. Counted either way."""
        signed = frame[0] == mavlink2.PROTOCOL_MARKER_V2 and frame[2] & SIGNED_FLAG
        reason = self.check(frame) if signed else DropReason.UNSIGNED
        counters = self.counters
        if reason is None:
            counters.signed_accepted += 1
            return Admission.VERIFIED
        if secure or message_id in UNSIGNED_ACCEPTED_IDS:
            counters.unsigned_accepted += 1
            return Admission.ALLOWED
        counters.dropped[reason] += 1
        counters.dropped_total += 1
        return Admission.DROPPED


# --- SETUP_SIGNING and the drop report --------------------------------------------------------

StatusText = Callable[[int, str, Any], None]


class SigningService:
    """SETUP_SIGNING, and a STATUSTEXT at most once a second saying what signing dropped.

    ``statustext(severity, text, peer)`` sends a STATUSTEXT (and its log line, and so the
    onboard log's MSG); ``system_id()`` is the vehicle's MAVLink system id."""

    def __init__(
        self, signing: Signing, statustext: StatusText, system_id: Callable[[], int]
    ) -> None:
        self.signing = signing
        self._statustext = statustext
        self._system_id = system_id
        self._reported = dict(signing.counters.dropped)
        self._reported_total = signing.counters.dropped_total
        self._reported_us: int | None = None

    def handle_setup_signing(self, peer: Any, message: Any) -> None:
        """Set the key and timestamp (or turn signing off), as the module docstring says."""
        signing = self.signing
        target = int(message.target_system)
        if target != self._system_id():
            # The server drops messages for other systems; 0 (everyone) is refused here: a
            # key is set on one vehicle, named.
            self._statustext(
                mavlink2.MAV_SEVERITY_WARNING,
                f"SETUP_SIGNING refused: target system {target}, this is system "
                f"{self._system_id()}",
                peer,
            )
            return
        secure = bool(getattr(peer.endpoint, "secure", False))
        if signing.enabled and not (message.get_signed() or secure):
            self._statustext(
                mavlink2.MAV_SEVERITY_WARNING,
                "SETUP_SIGNING refused: signing is on; sign it with the key or use a secure link",
                peer,
            )
            return
        try:
            enabled = signing.setup(bytes(message.secret_key), int(message.initial_timestamp))
        except SigningError as error:
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"SETUP_SIGNING refused: {error}", peer)
            return
        except OSError as error:
            self._statustext(
                mavlink2.MAV_SEVERITY_ERROR,
                f"SETUP_SIGNING refused: cannot save the key: {error.strerror or error}",
                peer,
            )
            return
        self._statustext(
            mavlink2.MAV_SEVERITY_NOTICE,
            "Signing on: unsigned input dropped" if enabled else "Signing off",
            None,
        )

    def service(self, time_us: int) -> None:
        """Once a tick: save the timestamp if due; at most once a second of vehicle time, one
        STATUSTEXT with the frames dropped since the last one (none if nothing was)."""
        signing = self.signing
        signing.save_if_due()
        if self._reported_us is not None and time_us - self._reported_us < DROP_REPORT_US:
            return
        counters = signing.counters
        if counters.dropped_total == self._reported_total:
            return  # the usual tick: one comparison, not a pass over the reasons
        dropped = counters.dropped
        new = {reason: dropped[reason] - self._reported[reason] for reason in DropReason}
        self._reported = dict(dropped)
        self._reported_total = counters.dropped_total
        self._reported_us = time_us
        parts = ", ".join(f"{count} {reason.value}" for reason, count in new.items() if count)
        self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"Signing: {parts} dropped", None)


def parse_key_hex(text: str, source: str) -> bytes:
    """A key written as 64 hex digits; ConfigError naming ``source`` otherwise."""
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(f"{source}: the signing key is not hexadecimal") from None
    if len(key) != KEY_SIZE:
        raise ConfigError(
            f"{source}: the signing key has {len(key)} bytes, not {KEY_SIZE} (64 hex digits)"
        )
    return key


__all__ = [
    "DROP_REPORT_US",
    "EPOCH_UNIX_S",
    "KEY_SIZE",
    "REPLAY_WINDOW_UNITS",
    "RESTART_MARGIN_UNITS",
    "SAVE_INTERVAL_UNITS",
    "SIGNATURE_SIZE",
    "TIMESTAMP_LIMIT",
    "UNITS_PER_S",
    "Admission",
    "DropReason",
    "Signing",
    "SigningCounters",
    "SigningError",
    "SigningRecord",
    "SigningService",
    "check_key",
    "parse_key_hex",
    "timestamp_of",
]
