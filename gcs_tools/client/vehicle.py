"""The vehicle: one connection, and one plugin per concern on it.

What it is for: :meth:`Vehicle.connect` opens the :class:`~gcs_tools.client.link.Link`, hangs
the concern plugins on it (``params``, ``action``, ``mission``, ``faults``, ``logs``,
``telemetry``, ``signing``, as MAVSDK hangs its plugins on a System) and waits for the vehicle's
HEARTBEAT; :meth:`Vehicle.close` (or the ``with`` block's end) stops it.

Must not import: ``firmware_sim``.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import TracebackType

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.action import ActionPlugin
from gcs_tools.client.faults import FaultsPlugin
from gcs_tools.client.link import Link
from gcs_tools.client.logs import LogsPlugin
from gcs_tools.client.mission import MissionPlugin
from gcs_tools.client.params import ParamsPlugin
from gcs_tools.client.signing import SigningPlugin
from gcs_tools.client.telemetry import TelemetryPlugin
from gcs_tools.vocabulary import DEFAULT_TIMEOUT_S


class Vehicle:
    """One MAVLink vehicle, seen from a ground station. Make it with :meth:`connect`.

    Thread-safe: calls from several threads are fine (each waits for its own answers). Every
    method that talks to the vehicle takes ``timeout_s`` (default: the ``timeout_s`` given to
    :meth:`connect`, ``vehicle.link.timeout_s``) and raises GcsTimeoutError naming what it
    waited for.
    """

    def __init__(self, link: Link) -> None:
        """Use :meth:`connect`; this hangs the plugins on an opened, not yet started link."""
        self.link = link
        """The connection: url, ids, default timeout, and raw messages (send, subscribe,
        command) for any protocol the plugins do not speak."""
        self.telemetry = TelemetryPlugin(link)
        """The newest telemetry, waits on it, STATUSTEXT."""
        self.params = ParamsPlugin(link)
        """Parameters: get, set, all, load, save, diff, reset."""
        self.action = ActionPlugin(link, self.telemetry)
        """Arm, disarm, modes, take-off, go to, land, RTL, reboot."""
        self.mission = MissionPlugin(link, self.telemetry)
        """Mission upload, download, clear, start, progress."""
        self.faults = FaultsPlugin(link, self.params)
        """Motor faults: inject, switch off and on, clear, what the plant applies."""
        self.logs = LogsPlugin(link)
        """Onboard logs: list, download, erase."""
        self.signing = SigningPlugin(link)
        """MAVLink 2 signing: set the vehicle's key, turn it off."""

    @classmethod
    def connect(
        cls,
        url: str,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        source_system: int = 255,
        source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER,
        tlog: str | Path | None = None,
        signing_key: bytes | None = None,
        system_id: int | None = None,
    ) -> Vehicle:
        """Open ``url`` (``tcp:H:P``, ``udpout:H:P``, ``udpin:H:P``, ``udp:H:P``) and wait
        for the vehicle's HEARTBEAT; GcsTimeoutError naming the url and the timeout,
        GcsUsageError for a malformed url or a tlog that cannot be written.

        ``timeout_s`` bounds the whole connect (a TCP port that refuses is retried until
        then) and is the default timeout of every later call. ``tlog``: record the session's
        packets, both ways, in MAVProxy's ``.tlog`` format (a ``.tlog`` file to append to, a
        directory for a fresh timestamped file, or None / ``none`` for no recording; see
        :func:`gcs_tools.tlog.open_tlog`). ``signing_key``: sign every frame with this MAVLink 2
        key (32 bytes: :func:`gcs_tools.signing_keys.key_from_passphrase` or
        :func:`~gcs_tools.signing_keys.read_key_file`) and drop the vehicle's frames not signed
        with it; needed to command a vehicle whose signing is on, over a link it does not count
        as secure. ``system_id``: the vehicle to talk to where several share the link (a
        swarm's UDP port, ``udpin:127.0.0.1:14550``): only its autopilot's messages are taken,
        and everything sent addresses it (1-255; GcsUsageError otherwise). None: the first
        autopilot heard, and a second one heard later is logged once as a warning and ignored
        (:func:`gcs_tools.client.list_systems` lists the ones a link hears).
        """
        deadline = time.monotonic() + timeout_s
        link = Link.open(
            url, timeout_s, source_system, source_component, tlog, deadline, signing_key,
            system_id,
        )  # fmt: skip
        vehicle = cls(link)
        try:
            link.start(deadline)
        except BaseException:
            link.close()
            raise
        return vehicle

    def close(self) -> None:
        """Stop the heartbeat and the reader, close the link and the tlog. Idempotent."""
        self.link.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
