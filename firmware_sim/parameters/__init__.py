"""Parameters: ParamSpec declarations, validation, the runtime store and .parm read/write.

The same declarations (``definitions.PARAMETERS``) feed the MAVLink parameter table, the
generated ``params/PARAMETERS.md`` and the ``.parm`` validator. Modules:

- ``spec``: ParamSpec, ParamType, Registry (the rules of a declaration and of a value);
- ``definitions``: the one declaration of every parameter;
- ``store``: the runtime ParameterStore (checked sets, version, snapshots, persistence);
- ``parm``: MAVProxy/ArduPilot ``.parm`` read, atomic write, validation;
- ``controller``: parameter values ↔ ``core.gains.ControllerGains``;
- ``reference``: ``python -m firmware_sim.parameters.reference [--check]``.

This package may import from the project only ``firmware_sim.core`` (for its types) and from
third parties only numpy; it must not import ``pymavlink``, ``zenoh``, ``firmware_sim.wire``,
``firmware_sim.mavlink``, ``firmware_sim.autopilot``, ``firmware_sim.plant`` or ``gcs_tools``.
``reference`` is not imported here, so that running it with ``-m`` does not import it twice.
The names below are exported lazily (a submodule is imported when one of its names is first
asked for), so that ``from firmware_sim.parameters import parm`` costs no numba.
"""

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from firmware_sim.parameters.controller import controller_gains, parameter_values
    from firmware_sim.parameters.definitions import PARAMETERS
    from firmware_sim.parameters.errors import (
        ParameterFileError,
        ParameterPersistError,
        ParameterRangeError,
        ParamSpecError,
        UnknownParameterError,
    )
    from firmware_sim.parameters.parm import read_parm, validate_parm, write_parm
    from firmware_sim.parameters.spec import ParamSpec, ParamType, Registry
    from firmware_sim.parameters.store import (
        ParameterSnapshot,
        ParameterStore,
        SetResult,
        SetStatus,
    )

_HOMES = {
    "controller": ("controller_gains", "parameter_values"),
    "definitions": ("PARAMETERS",),
    "errors": (
        "ParameterFileError", "ParameterPersistError", "ParameterRangeError", "ParamSpecError",
        "UnknownParameterError",
    ),
    "parm": ("read_parm", "validate_parm", "write_parm"),
    "spec": ("ParamSpec", "ParamType", "Registry"),
    "store": ("ParameterSnapshot", "ParameterStore", "SetResult", "SetStatus"),
}  # fmt: skip
"""The submodule of each name this package exports."""
_HOME_OF = {name: module for module, names in _HOMES.items() for name in names}


def __getattr__(name: str) -> object:
    """The exported names, each imported with its submodule on first use: ``definitions`` and
    ``controller`` pull the flight core (numba, 0.3 s), which reading a ``.parm`` file
    (``parm``: ``spec`` and numpy only) should not pay for."""
    module = _HOME_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "PARAMETERS",
    "ParamSpec",
    "ParamSpecError",
    "ParamType",
    "ParameterFileError",
    "ParameterPersistError",
    "ParameterRangeError",
    "ParameterSnapshot",
    "ParameterStore",
    "Registry",
    "SetResult",
    "SetStatus",
    "UnknownParameterError",
    "controller_gains",
    "parameter_values",
    "read_parm",
    "validate_parm",
    "write_parm",
]
