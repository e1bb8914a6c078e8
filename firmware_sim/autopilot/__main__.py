"""``python -m firmware_sim.autopilot``: ``firmware-sim``, started as its console script is
(``firmware_sim.startup``)."""

from firmware_sim.startup import firmware_sim

raise SystemExit(firmware_sim())
