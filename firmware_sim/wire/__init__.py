"""The zenoh contract between plant and firmware: keys, versioned binary records, QoS, sessions.

``keys`` builds every key (``fcsim/v1/<vehicle>/<producer>/<topic>``), ``records`` holds the
fixed-size little-endian records and their codec, ``qos`` the one table of publisher QoS,
``transport`` the session setup and the fast timed receive (``Inbox``), ``errors`` every error
raised here. ``keys``, ``records`` and ``errors`` do not import zenoh, so that log readers and
ground tools can use them without it; ``qos`` and ``transport`` do.

This package may import from the project only ``firmware_sim.core`` (for its types) and
itself; it must not import ``pymavlink``, ``firmware_sim.parameters``, ``firmware_sim.mavlink``,
``firmware_sim.autopilot``, ``firmware_sim.plant`` or ``gcs_tools``. This module imports
nothing, so importing a submodule never pulls zenoh in by accident.
"""
