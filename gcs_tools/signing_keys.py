"""MAVLink 2 signing keys as a ground station gets them: from a passphrase, or from a key file.

- A passphrase gives the SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing setup
  PASSPHRASE`` does (MAVProxy encodes ASCII: the same key for every ASCII passphrase), so a
  vehicle set up with MAVProxy is reached with the same passphrase here, and the other way.
- A key file holds the 32 key bytes either raw (exactly 32 bytes) or as 64 hexadecimal digits
  (surrounding white space, such as a final newline, ignored). Anything else is refused,
  naming the file and the length found. Keep it mode 0600, as the vehicle keeps its own.

The all-zero key is no key: SETUP_SIGNING with it turns signing off (``gcs signing off``).

Here, apart from :mod:`gcs_tools.client.signing`, so that ``gcs`` checks ``--passphrase`` and
``--key-file`` while it parses its command line, without importing pymavlink.

Must not import: anything of the project but ``gcs_tools.errors``; no third-party package.
"""

import hashlib
from pathlib import Path

from gcs_tools.errors import GcsUsageError

KEY_SIZE = 32
HEX_DIGITS = 2 * KEY_SIZE


def check_key(key: bytes) -> bytes:
    """``key`` if it is a usable signing key (32 bytes, not all zero); GcsUsageError if not."""
    if not isinstance(key, bytes | bytearray):
        raise GcsUsageError(f"a signing key is bytes, not {type(key).__name__}")
    if len(key) != KEY_SIZE:
        raise GcsUsageError(f"a signing key is {KEY_SIZE} bytes, not {len(key)}")
    if not any(key):
        raise GcsUsageError("the all-zero signing key is no key (it turns signing off)")
    return bytes(key)


def key_from_passphrase(passphrase: str) -> bytes:
    """The key of ``passphrase``: SHA-256 of its UTF-8 bytes (MAVProxy's ``signing setup``)."""
    if not passphrase:
        raise GcsUsageError("the signing passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_key_file(path: Path | str) -> bytes:
    """The key in a key file (32 raw bytes, or 64 hex digits); GcsUsageError naming the file
    and what it holds otherwise (never the key)."""
    source = Path(path)
    try:
        data = source.read_bytes()
    except OSError as error:
        raise GcsUsageError(f"key file {str(source)!r}: cannot read: {error.strerror}") from None
    if len(data) == KEY_SIZE:
        key = data
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii")) if len(text) == HEX_DIGITS else b""
        except (UnicodeDecodeError, ValueError):
            raise GcsUsageError(
                f"key file {str(source)!r} holds {HEX_DIGITS} characters that are not all "
                "hexadecimal digits"
            ) from None
        if len(key) != KEY_SIZE:
            raise GcsUsageError(
                f"key file {str(source)!r} holds {len(data)} bytes; expected {KEY_SIZE} raw "
                f"bytes or {HEX_DIGITS} hexadecimal digits"
            )
    if not any(key):
        raise GcsUsageError(f"key file {str(source)!r} holds the all-zero key, which is no key")
    return key
