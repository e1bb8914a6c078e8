"""The vehicle's signing key file: the MAVLink 2 key and the last signing timestamp, persisted.

What it is for: the signing state (:class:`firmware_sim.mavlink.signing.Signing`) survives a
restart and a reboot in place through this file, beside the parameters: ``params-1.parm`` →
``params-1.signing``. Its text:

    # MAVLink 2 signing state of this vehicle: secret, keep it mode 0600
    key 0123...ef          (64 hex digits; "none" when signing is off)
    timestamp 345678901234 (10 µs units since 2015-01-01 UTC, the last one saved)

It is written with the one atomic writer (``parameters.parm.atomic_write_text``) with mode
0600: the temporary file is created 0600 and renamed over the old one, so the key is never
readable by another user, not even for a moment, and a crash leaves the old file or the new
one. A file readable by group or others is refused at start (as ssh refuses such a key): the
key in it may have been read. A malformed file is refused too, naming the line: starting
without signing from a damaged key file would open the vehicle to everyone.

Writes: a SETUP_SIGNING is saved before it takes effect (on the loop's thread; it is refused if
the file cannot be written); the timestamp, every 10 s of it (``signing.SAVE_INTERVAL_UNITS``),
off the loop's thread in a short-lived writer thread so that a tick never waits on an fsync;
at exit, on the loop's thread again. Writes are serialised by one lock, and each writes the
newest state, so a late background write never puts an older timestamp over a newer one.

The key is never logged: messages name the file, never its contents.

Must not import: ``firmware_sim.plant``.
"""

import logging
import stat
import threading
from pathlib import Path

from firmware_sim.core.errors import ConfigError, StorageError, storage_reason
from firmware_sim.mavlink.signing import (
    KEY_SIZE,
    TIMESTAMP_LIMIT,
    Signing,
    SigningRecord,
    parse_key_hex,
)
from firmware_sim.parameters.parm import atomic_write_text, remove_orphaned_temporaries

log = logging.getLogger("firmware")

SUFFIX = ".signing"
MODE = 0o600
HEADER = "# MAVLink 2 signing state of this vehicle: secret, keep it mode 0600"


def signing_file_for(params_file: Path) -> Path:
    """Where the signing state of the vehicle whose parameters are ``params_file`` persists."""
    return params_file.with_suffix(SUFFIX)


def format_record(record: SigningRecord) -> str:
    """The file's text for ``record``."""
    key = record.key.hex() if record.key is not None else "none"
    return f"{HEADER}\nkey {key}\ntimestamp {record.timestamp}\n"


def parse_record(text: str, source: Path) -> SigningRecord:
    """The record in a key file's ``text``; ConfigError naming ``source``, the line and what
    is wrong (never the key)."""
    fields: dict[str, tuple[int, str]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        name, _, value = content.partition(" ")
        if name not in ("key", "timestamp") or not value.strip():
            raise ConfigError(f"{source}:{number}: expected 'key HEX' or 'timestamp N'")
        if name in fields:
            raise ConfigError(f"{source}:{number}: {name} given twice")
        fields[name] = (number, value.strip())
    for name in ("key", "timestamp"):
        if name not in fields:
            raise ConfigError(f"{source}: no {name} line")
    key_line, key_text = fields["key"]
    key = None
    if key_text != "none":
        key = parse_key_hex(key_text, f"{source}:{key_line}")
        if not any(key):
            raise ConfigError(f"{source}:{key_line}: the all-zero key; write 'key none' for off")
    timestamp_line, timestamp_text = fields["timestamp"]
    if not (timestamp_text.isascii() and timestamp_text.isdigit()):
        raise ConfigError(f"{source}:{timestamp_line}: timestamp is not a whole number")
    timestamp = int(timestamp_text)
    if timestamp >= TIMESTAMP_LIMIT:
        raise ConfigError(f"{source}:{timestamp_line}: timestamp is not a 48-bit number")
    return SigningRecord(key, timestamp)


class SigningFile:
    """The key file of one vehicle (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._latest: SigningRecord | None = None
        self._writer: threading.Thread | None = None
        self.failed_writes = 0
        """Background timestamp writes that failed (logged; the next interval tries again)."""

    def load(self) -> SigningRecord | None:
        """The stored record; None if there is no file. Removes temporaries of killed
        writers first. ConfigError for a file others may read, or one that is malformed."""
        for orphan in remove_orphaned_temporaries(self.path):
            log.info("removed %s, left by a signing key write that was killed", orphan)
        try:
            mode = stat.S_IMODE(self.path.stat().st_mode)
        except FileNotFoundError:
            return None
        if mode & 0o077:
            raise ConfigError(
                f"signing key file {self.path} is readable by others (mode {mode:04o}); the key "
                f"may be known: set a new one, or 'chmod 600 {self.path}' if it is not"
            )
        try:
            text = self.path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise ConfigError(f"signing key file {self.path}: cannot read: {error}") from None
        return parse_record(text, self.path)

    def write(self, record: SigningRecord) -> None:
        """Write ``record`` now (or a newer one a background write holds); StorageError naming
        the file and the reason if it cannot be written."""
        with self._lock:
            if self._latest is None or record.timestamp >= self._latest.timestamp:
                self._latest = record
            self._write_latest()

    def write_later(self, record: SigningRecord) -> None:
        """Write ``record`` off the caller's thread (the periodic timestamp save): a writer
        thread, unless one is still running (it then writes this newer record too)."""
        with self._lock:
            if self._latest is None or record.timestamp >= self._latest.timestamp:
                self._latest = record
            if self._writer is not None and self._writer.is_alive():
                return
            self._writer = threading.Thread(
                target=self._background, name="signing-writer", daemon=True
            )
            self._writer.start()

    def close(self) -> None:
        """Wait for a background write in flight."""
        writer = self._writer
        if writer is not None:
            writer.join()

    def _background(self) -> None:
        with self._lock:
            try:
                self._write_latest()
            except StorageError as error:
                self.failed_writes += 1
                log.warning("%s", error)

    def _write_latest(self) -> None:
        record = self._latest
        assert record is not None
        if record.key is not None and len(record.key) != KEY_SIZE:
            raise ValueError("signing key of the wrong size")
        try:
            atomic_write_text(self.path, format_record(record), mode=MODE)
        except OSError as error:
            raise StorageError(
                f"cannot write signing key file {self.path}: {storage_reason(error)}"
            ) from error


def open_signing(params_file: Path | None) -> tuple[Signing, SigningFile | None]:
    """The vehicle's signing state, continued from the key file beside ``params_file`` (and
    persisted there), or in memory only for None (a scripted flight keeps no files)."""
    if params_file is None:
        return Signing(), None
    key_file = SigningFile(signing_file_for(params_file))
    record = key_file.load()
    signing = Signing(record, persist=key_file.write, persist_timestamp=key_file.write_later)
    if record is not None:
        log.info("signing %s (state from %s)", "on" if record.key else "off", key_file.path)
    return signing, key_file


def close_signing(signing: Signing, key_file: SigningFile | None) -> None:
    """At exit: the last timestamp used, saved (a failure is logged: nothing can be refused
    any more), after any background write. A vehicle that never had a key writes no file."""
    if key_file is None:
        return
    key_file.close()
    if not signing.enabled and not key_file.path.exists():
        return
    try:
        signing.save()
    except StorageError as error:
        log.warning("%s", error)


__all__ = [
    "SigningFile",
    "close_signing",
    "format_record",
    "open_signing",
    "parse_record",
    "signing_file_for",
]
