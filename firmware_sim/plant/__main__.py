"""``python -m firmware_sim.plant``: ``plant-sim``, started as its console script is
(``firmware_sim.startup``)."""

from firmware_sim.startup import plant_sim

raise SystemExit(plant_sim())
