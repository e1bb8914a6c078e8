"""Process glue of the plant: the physical vehicle, simulated with ``firmware_sim.core``,
reached by the firmware over zenoh. It owns physical truth (state, faults) and nothing else.

Must not import: ``firmware_sim.autopilot`` (the firmware is another process) or ``gcs_tools``.
"""
