"""The plant hosted inside another program's process, on that program's zenoh session.

``firmware-sim --plant inproc`` runs its plant this way: the world (of one vehicle) and the
server of ``plant-sim``, the same keys and records on the same session, so that the firmware cannot
tell the two placements apart and an observer on the zenoh network sees the same traffic.
What changes is only who runs the work:

- lockstep: nobody of its own. The motor-command subscriber is a direct callback, and zenoh
  delivers a publication to a subscriber of the same session inside the publisher's ``put``,
  so the firmware's put of tick n integrates the tick and queues the state of tick n+1 before
  it returns (``server``'s module docstring). No thread, no wake-up, no socket;
- realtime: a daemon thread runs the server's wall-clock loop, as ``plant-sim``'s main thread
  does.

A plant in the firmware's process cannot die or stall on its own, so the plant-loss failsafe
(``FS_PLANT_TIMEOUT``) has nothing to detect there; it is tested with a plant process.

Must not import: ``firmware_sim.autopilot``.
"""

import threading

import zenoh

from firmware_sim.core.model import PELICAN, QuadrotorModel
from firmware_sim.plant.server import WorldServer
from firmware_sim.plant.simulator import PlantWorld

STOP_BOUND_S = 5.0
"""How long ``close`` waits for the realtime thread to finish its period."""


class HostedPlant:
    """One vehicle's plant serving on an open session of the process that hosts it."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle: str,
        *,
        sim_rate_hz: int,
        loop_rate_hz: int,
        lockstep: bool,
        initial_position: tuple[float, float, float],
        initial_yaw: float = 0.0,
        model: QuadrotorModel = PELICAN,
    ) -> None:
        world = PlantWorld(model, sim_rate_hz, [initial_position], initial_yaw)
        self.server = WorldServer(
            session, [vehicle], world, loop_rate_hz, lockstep, local_only=True
        )
        self._stop = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        if not lockstep:
            self._thread = threading.Thread(
                target=self.server.serve, args=(self._stop.is_set,), name="plant", daemon=True
            )
            self._thread.start()

    def close(self) -> None:
        """Stop the realtime thread, if any, and undeclare the server (the session stays
        open). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(STOP_BOUND_S)
        self.server.close()
