"""Process glue of the emulated flight controller: clock, fixed-rate loop, plant link, recorder
and the ``firmware-sim`` command.

Must not import: ``firmware_sim.plant`` (the plant is another process, reached over zenoh) or
``gcs_tools``.
"""
