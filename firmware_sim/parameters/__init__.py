"""Parameters: ParamSpec declarations, validation, the runtime store and .parm read/write.

The same declarations feed the MAVLink parameter table, the generated ``params/PARAMETERS.md``
and the ``.parm`` validator. This package may import from the project only ``firmware_sim.core``
(for its types); it must not import ``pymavlink``, ``zenoh``, ``firmware_sim.wire``,
``firmware_sim.mavlink``, ``firmware_sim.autopilot``, ``firmware_sim.plant`` or ``gcs_tools``.
"""
