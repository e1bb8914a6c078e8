"""zenoh key builders of the plant <-> firmware contract: the only place key strings are spelled.

Every key is ``fcsim/v1/<vehicle>/<producer>/<topic>`` with exactly one writer per key
(DESIGN.md section 4 point 7). The ``v1`` segment is the version of this key layout, not of
the binary records: a record major-version bump keeps the key, so that a peer of another build
meets a :class:`~firmware_sim.wire.errors.WireFormatError` naming both versions instead of
silently hearing nothing.

Must not import: anything of the project, zenoh or numpy (stdlib only), so that tools that
only read logs can use it.
"""

import re
from enum import Enum

KEY_ROOT = "fcsim"
"""First chunk of every key of the contract."""

KEY_LAYOUT_VERSION = "v1"
"""Second chunk: the version of the key layout below (not the record version)."""

VEHICLE_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,32}")
"""A vehicle id: 1 to 32 ASCII letters, digits, ``_`` or ``-`` (safe as one key chunk)."""


class Producer(Enum):
    """Which process writes a key."""

    FIRMWARE = "fc"
    PLANT = "plant"


class Topic(Enum):
    """The five keys of one vehicle; the value is (producer, topic chunk)."""

    MOTORS = (Producer.FIRMWARE, "motors")
    """Firmware -> plant: commanded motor speeds (``records.MotorCommand``)."""
    FAULT = (Producer.FIRMWARE, "fault")
    """Firmware -> plant: the fault schedule (``records.FaultCommand``)."""
    RESET = (Producer.FIRMWARE, "reset")
    """Firmware -> plant: start a new flight at rest at the initial pose, time zero
    (``records.ResetCommand``; the firmware rebooted in place)."""
    STATE = (Producer.PLANT, "state")
    """Plant -> firmware: physical truth (``records.PlantState``)."""
    INFO = (Producer.PLANT, "info")
    """Plant -> anyone: rates, clock mode and version (``records.PlantInfo``)."""

    @property
    def producer(self) -> Producer:
        """The one process that writes this topic."""
        return self.value[0]

    @property
    def chunk(self) -> str:
        """The last key chunk, e.g. ``"motors"``."""
        return self.value[1]


def validate_vehicle_id(vehicle: str) -> str:
    """Return ``vehicle`` if it is a valid vehicle id, else raise ValueError naming it."""
    if not isinstance(vehicle, str) or VEHICLE_ID_PATTERN.fullmatch(vehicle) is None:
        raise ValueError(
            f"invalid vehicle id {vehicle!r}: it must match "
            f"^{VEHICLE_ID_PATTERN.pattern}$ (1-32 letters, digits, '_' or '-')"
        )
    return vehicle


def topic_key(vehicle: str, topic: Topic) -> str:
    """``fcsim/v1/<vehicle>/<producer>/<topic>`` for one vehicle and topic."""
    validate_vehicle_id(vehicle)
    return f"{KEY_ROOT}/{KEY_LAYOUT_VERSION}/{vehicle}/{topic.producer.value}/{topic.chunk}"


def all_vehicles_key(topic: Topic) -> str:
    """A key expression matching ``topic`` of every vehicle, e.g. ``fcsim/v1/*/plant/info``."""
    return f"{KEY_ROOT}/{KEY_LAYOUT_VERSION}/*/{topic.producer.value}/{topic.chunk}"


def vehicle_key_expression(vehicle: str) -> str:
    """A key expression matching every key of one vehicle: ``fcsim/v1/<vehicle>/**``."""
    return f"{KEY_ROOT}/{KEY_LAYOUT_VERSION}/{validate_vehicle_id(vehicle)}/**"


def motors_key(vehicle: str) -> str:
    """``fcsim/v1/<vehicle>/fc/motors``: motor commands, written by the firmware."""
    return topic_key(vehicle, Topic.MOTORS)


def fault_key(vehicle: str) -> str:
    """``fcsim/v1/<vehicle>/fc/fault``: the fault schedule, written by the firmware."""
    return topic_key(vehicle, Topic.FAULT)


def reset_key(vehicle: str) -> str:
    """``fcsim/v1/<vehicle>/fc/reset``: a new flight for the plant, written by the firmware."""
    return topic_key(vehicle, Topic.RESET)


def state_key(vehicle: str) -> str:
    """``fcsim/v1/<vehicle>/plant/state``: the plant state, written by the plant."""
    return topic_key(vehicle, Topic.STATE)


def info_key(vehicle: str) -> str:
    """``fcsim/v1/<vehicle>/plant/info``: plant rates, mode and version, written by the plant."""
    return topic_key(vehicle, Topic.INFO)


def parse_key(key: str) -> tuple[str, Topic]:
    """Split a concrete key of the contract into (vehicle id, topic); ValueError if it is not."""
    parts = key.split("/")
    if len(parts) == 5 and parts[0] == KEY_ROOT and parts[1] == KEY_LAYOUT_VERSION:
        for topic in Topic:
            if parts[3] == topic.producer.value and parts[4] == topic.chunk:
                return validate_vehicle_id(parts[2]), topic
    raise ValueError(
        f"{key!r} is not a key of the contract "
        f"({KEY_ROOT}/{KEY_LAYOUT_VERSION}/<vehicle>/<producer>/<topic>)"
    )
