"""fcsim firmware side: an emulated quadrotor flight controller and the plant it flies.

The package holds the batch-first numeric core (dynamics, mixer, sliding-mode controllers,
guidance, faults), the parameter store, the zenoh wire contract between plant and firmware,
the MAVLink endpoint, and the process glue of the firmware (``autopilot``) and the plant
(``plant``). Imports point down only; ``tests/unit/test_import_directions.py`` enforces it.
This root module imports nothing.
"""

__version__ = "0.1.0"
