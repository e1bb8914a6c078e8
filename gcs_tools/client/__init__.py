"""A Python ground-station client of one MAVLink vehicle, one plugin per concern.

What it is for: scripts, tests and the ``gcs`` CLI drive a vehicle (this project's emulator, or
any ArduCopter-like autopilot) through :class:`Vehicle`, shaped as MAVSDK is: one connection,
and on it one plugin per concern::

    with Vehicle.connect("udpin:127.0.0.1:14550") as vehicle:
        vehicle.params.set("SMC_PIT_K", 8.2)
        vehicle.action.set_mode("GUIDED")
        vehicle.action.arm()
        vehicle.action.takeoff(5)
        vehicle.telemetry.wait_altitude(5, tolerance=0.3, timeout_s=60)

The modules: ``link`` (the connection core: the link, the reader and heartbeat threads,
dispatch, subscriptions, request and retry, COMMAND_LONG, the tlog, STATUSTEXT; the only one
that touches the link), and one per concern, each owning its protocol, its waits and its
errors: ``params``, ``action``, ``mission``, ``faults``, ``logs``, ``telemetry``, ``signing``;
``vehicle`` puts them together. Where several vehicles share one link (a swarm's UDP port),
``Vehicle.connect(url, system_id=K)`` talks to one of them, and :func:`list_systems` lists the
ones heard. This package exports :class:`Vehicle`, the data types the
plugins return and the errors they raise (the errors every concern shares are in
:mod:`gcs_tools.errors`).

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire`` (a vehicle is
reached over MAVLink only); no ``zenoh``.
"""

from gcs_tools.client.faults import ActiveFaults, FaultInjectionDisabledError
from gcs_tools.client.link import HeardSystem, StatusText, list_systems
from gcs_tools.client.logs import Download, LogDownloadError, LogEntry, LogNotFoundError, Progress
from gcs_tools.client.mission import MissionProgress, MissionRefusedError
from gcs_tools.client.params import Change, ParameterNotFoundError, ParameterRejectedError
from gcs_tools.client.telemetry import Telemetry
from gcs_tools.client.vehicle import Vehicle

__all__ = [
    "ActiveFaults",
    "Change",
    "Download",
    "FaultInjectionDisabledError",
    "HeardSystem",
    "LogDownloadError",
    "LogEntry",
    "LogNotFoundError",
    "MissionProgress",
    "MissionRefusedError",
    "ParameterNotFoundError",
    "ParameterRejectedError",
    "Progress",
    "StatusText",
    "Telemetry",
    "Vehicle",
    "list_systems",
]
