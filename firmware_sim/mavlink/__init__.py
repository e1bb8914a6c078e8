"""MAVLink endpoint of the emulated flight controller.

Link, parameter and mission protocols, commands, log download, telemetry streams and signing.
This is the only package of ``firmware_sim`` that imports ``pymavlink``, and the only place that
converts the paper's world-z-up frame to NED / FRD and to latitude, longitude and altitude.
It may import from the project only ``firmware_sim.core`` (for its types); it must not import
``zenoh``, ``firmware_sim.parameters``, ``firmware_sim.wire``, ``firmware_sim.autopilot``,
``firmware_sim.plant`` or ``gcs_tools``: the autopilot hands it what it needs.
"""
