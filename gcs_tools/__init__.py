"""Ground-station tools: a Python client library and the ``gcs`` CLI.

Parameters, missions, fault injection, log download, plots and the offline ESA tuner.
gcs_tools talks to a vehicle only over MAVLink (``pymavlink``). From ``firmware_sim`` it may
import only ``core``, ``parameters`` and ``wire`` (for tuning and log reading); it must not import
``zenoh``, ``firmware_sim.mavlink``, ``firmware_sim.autopilot``, ``firmware_sim.plant`` or
``firmware_sim.testing``.
"""
