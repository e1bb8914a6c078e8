"""The signing concern of the client: set a vehicle's MAVLink 2 signing key, or remove it.

What it is for: ``vehicle.signing.setup(key)`` sends SETUP_SIGNING (key and initial timestamp,
the wall clock's by default) to the vehicle, signs everything after it with that key, and
returns once a HEARTBEAT signed with it has come back: the vehicle took the key.
``vehicle.signing.off()`` sends the all-zero key with timestamp 0 and returns once the
vehicle's HEARTBEAT comes unsigned. To talk to a vehicle that already signs, connect with its
key: ``Vehicle.connect(url, signing_key=key)``. Keys come from a passphrase (SHA-256, as
MAVProxy's ``signing setup``) or a key file (:mod:`gcs_tools.signing_keys`).

SETUP_SIGNING has no acknowledgement. A vehicle that refuses it (signing already on and the
request neither signed with its key nor on a secure link, another target system) says why in a
STATUSTEXT, signed with its old key or not at all: while waiting, this client reads STATUSTEXT
however it is signed (:meth:`Link.reading_unsigned_texts`), and a refusal raises
CommandRefusedError with the vehicle's reason; the client's key is then put back.

The key never goes into the tlog (``link``) nor into an error message.

Must not import: of this package only ``link``.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import Link, Message, signing_timestamp_now
from gcs_tools.errors import CommandRefusedError, GcsTimeoutError, GcsUsageError
from gcs_tools.signing_keys import KEY_SIZE, check_key, key_from_passphrase, read_key_file

CONFIRMING_TYPES = frozenset({"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT"})
"""Messages a vehicle streams unasked: any of them signed (or not) says how it now sends."""
REQUEST = "SETUP_SIGNING"


class SigningPlugin:
    """MAVLink 2 signing: set up, turn off, and whether this link signs."""

    def __init__(self, link: Link) -> None:
        self._link = link

    @property
    def enabled(self) -> bool:
        """Whether this client signs what it sends (and checks what it receives)."""
        return self._link.signing_key is not None

    def setup(
        self, key: bytes, initial_timestamp: int | None = None, timeout_s: float | None = None
    ) -> None:
        """Give the vehicle ``key`` (32 bytes, not all zero) with ``initial_timestamp`` (10 µs
        units since 2015; default the wall clock's), sign from now on with it, and wait for
        the vehicle's HEARTBEAT signed with it. GcsUsageError for a bad key or timestamp,
        CommandRefusedError with the vehicle's reason if it refused, GcsTimeoutError if no
        signed HEARTBEAT came within ``timeout_s``; on both, this client's key is put back."""
        key = check_key(key)
        timestamp = signing_timestamp_now() if initial_timestamp is None else initial_timestamp
        if not 0 < timestamp < 1 << 48:
            raise GcsUsageError(f"initial timestamp {timestamp} is not in 1..2^48-1")
        self._exchange(key, timestamp, key, "set the signing key", timeout_s)

    def off(self, timeout_s: float | None = None) -> None:
        """Turn the vehicle's signing off (the all-zero key, timestamp 0) and this client's,
        and wait for its HEARTBEAT unsigned. Errors as :meth:`setup`."""
        self._exchange(bytes(KEY_SIZE), 0, None, "turn signing off", timeout_s)

    def _exchange(
        self,
        sent_key: bytes,
        timestamp: int,
        new_key: bytes | None,
        what: str,
        timeout_s: float | None,
    ) -> None:
        link = self._link
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        old_key = link.signing_key

        def confirms(message: Message) -> bool:
            signed = bool(message.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED)
            return bool(message.get_signed()) if new_key is not None else not signed

        mark = link.text_mark()
        with link.reading_unsigned_texts(), link.subscribe(set(CONFIRMING_TYPES)) as answers:
            request = mavlink2.MAVLink_setup_signing_message(
                link.target_system, link.target_component, list(sent_key), timestamp
            )
            link.send(request)  # signed with the old key, if any: a signing vehicle wants it
            link.use_signing_key(new_key)
            while True:
                answer = link.next_message(answers, deadline)
                if answer is not None and confirms(answer):
                    return
                refusal = [t.text for t in link.texts_since(mark) if REQUEST in t.text]
                if refusal:
                    link.use_signing_key(old_key)
                    raise CommandRefusedError(what, REQUEST, "STATUSTEXT", "; ".join(refusal))
                if answer is None:
                    link.use_signing_key(old_key)
                    expected = "signed with the new key" if new_key is not None else "unsigned"
                    raise GcsTimeoutError(
                        f"a vehicle HEARTBEAT {expected} after {REQUEST}",
                        timeout,
                        "the vehicle may have refused it without saying why",
                    )


__all__ = ["SigningPlugin", "key_from_passphrase", "read_key_file"]
