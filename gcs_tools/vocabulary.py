"""The names and limits of a vehicle that the client and the ``gcs`` parser share: flight modes,
motors, fault kinds, link URLs, the default timeout.

They live here, apart from :mod:`gcs_tools.client`, so that ``gcs`` can build its argument
parser (``gcs --help``, option checks) without importing pymavlink; this is their one home.

Must not import: anything of the project but ``gcs_tools.errors``; no third-party package.
"""

from gcs_tools.errors import GcsUsageError

MODES: dict[str, int] = {"AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
"""ArduCopter custom-mode numbers of the modes the emulator has, by name."""
MODE_NAMES: dict[int, str] = {number: name for name, number in MODES.items()}
"""The modes' names by ArduCopter custom-mode number."""
DEFAULT_TIMEOUT_S = 10.0
"""Seconds to wait for the vehicle and for each answer, unless told otherwise."""
URL_SCHEMES = ("tcp", "udp", "udpin", "udpout")
MOTOR_COUNT = 4
"""Motors of the quadrotor (FLT_*_M1..4); not imported from ``firmware_sim.core.mixer``, whose
numba import a CLI run should not pay for."""
FAULT_KINDS = ("speed", "thrust", "supply")


def mode_name(custom_mode: int) -> str:
    """The name of ArduCopter custom mode ``custom_mode`` (``GUIDED``), ``MODE<n>`` for a
    number this client lacks."""
    return MODE_NAMES.get(custom_mode, f"MODE{custom_mode}")


def check_url(url: str) -> str:
    """``url`` if it is a link this client opens (``tcp:H:P``, ``udpout:H:P``, ``udpin:H:P``,
    ``udp:H:P``); raises GcsUsageError saying what is wrong otherwise."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in URL_SCHEMES or not parts[1]:
        raise GcsUsageError(
            f"connection {url!r} is not SCHEME:HOST:PORT with SCHEME one of "
            + ", ".join(URL_SCHEMES)
        )
    if not parts[2].isdigit() or not 0 < int(parts[2]) < 65536:
        raise GcsUsageError(f"connection {url!r}: port {parts[2]!r} is not 1-65535")
    return url
