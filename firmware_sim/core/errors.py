"""The project's root exception and the errors raised by the pure core.

Every package raises subclasses of :class:`FcsimError`; each also subclasses the builtin that
describes it (``ValueError``, ``TimeoutError``, ``OSError``) so that callers can catch either.

Must not import: anything of the project.
"""

import errno

DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""No space left on the device, or the user's quota is used up: the disk is full to us."""


class FcsimError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(FcsimError, ValueError):
    """A value given by a user (option, parameter, file) is not acceptable; says which and why."""


class StorageError(FcsimError, OSError):
    """A file the vehicle keeps (parameters, mission) could not be written, so the change that
    needed it was refused; the message names the file and :func:`storage_reason`."""


def storage_reason(error: OSError) -> str:
    """Why a file operation failed, for a person and a ground station: ``disk full (ENOSPC)``
    for a full disk or quota, else the system's words and the errno name, e.g. ``Permission
    denied (EACCES)``."""
    name = errno.errorcode.get(error.errno) if error.errno is not None else None
    if error.errno in DISK_FULL_ERRNOS:
        return f"disk full ({name})"
    reason = error.strerror or str(error)
    return f"{reason} ({name})" if name else reason
