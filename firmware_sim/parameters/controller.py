"""Parameter values ↔ the controller gains the flight loop runs (``core.gains.ControllerGains``).

:func:`controller_gains` builds the gains from a store snapshot (the flight loop calls it at a
tick boundary when the store's version has moved); :func:`parameter_values` is the inverse,
used to write gain presets and tuner results as ``.parm`` files.

Fault tolerance (``core.ftc``): :func:`ftc_configuration` builds the kernel's configuration
vector from the ``FTC_*`` parameters; :func:`bank_parameters` reads the bank's fault gain set
(``table6`` or a ``.parm`` file) as controller-gain parameter values, and :func:`bank_gains`
lays them over the flown parameters. The bank's set is not made of parameters: 36 more of
them would double the gain table for one mode, and a set of gains that only matters after a
fault is a file to keep beside the tuner's results, not state to persist in the vehicle.

REAL32 values are read as the shortest decimal of their float32 (16.56, not
16.559999465942383): parameters travel as float32, and reading them back this way makes the
gains built from parameters bit-identical to the ``core.gains`` presets they came from, so a
flight configured through parameters and one configured from a preset log the same numbers.

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

from collections.abc import Mapping
from pathlib import Path

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.ftc import ftc_config
from firmware_sim.core.gains import (
    PRESETS,
    CascadedSmcGains,
    Channels,
    ControllerGains,
    PositionGains,
    RegularSmcGains,
)
from firmware_sim.core.sensors import sensor_noise
from firmware_sim.parameters.definitions import (
    CASCADED_NAMES,
    FTC_CONFIG_NAMES,
    FTC_MODE_VALUES,
    PARAMETERS,
    REGULAR_NAMES,
    SMC_TYPE_VALUES,
)
from firmware_sim.parameters.parm import read_parm
from firmware_sim.parameters.spec import float32_decimal

Value = float | int

POSITION_NAMES = ("POS_XY_P", "POS_XY_D", "POS_Z_P", "POS_Z_D", "ATT_TILT_MAX")
"""Parameters of the position loop, mapped onto ``PositionGains``."""


def _value(values: Mapping[str, Value], name: str) -> Value:
    """``values[name]`` checked by its spec, REAL32 as the shortest decimal of its float32."""
    spec = PARAMETERS.spec(name)
    try:
        raw = values[name]
    except KeyError:
        raise ConfigError(f"controller gains need parameter {name}, which is missing") from None
    coerced = spec.coerce(raw)
    return coerced if spec.type.is_integer else float32_decimal(coerced)


def _channels(values: Mapping[str, Value], names: tuple[str, ...]) -> Channels:
    z, roll, pitch, yaw = (float(_value(values, name)) for name in names)
    return (z, roll, pitch, yaw)


def controller_gains(values: Mapping[str, Value]) -> ControllerGains:
    """The gains described by parameter ``values`` (a store snapshot, or any full mapping).

    SMC_TYPE selects the controller, SMC_ANTIWINDUP the anti-windup switch; both SMCs' gains
    are filled so that switching SMC_TYPE in flight needs no other parameter. POS_XY_* apply to
    x and y alike. Raises ConfigError (ParameterRangeError for a bad value) if a parameter is
    missing or not acceptable.
    """
    kind = int(_value(values, "SMC_TYPE"))
    regular = RegularSmcGains(
        c=_channels(values, REGULAR_NAMES["c"]),
        k=_channels(values, REGULAR_NAMES["k"]),
        ki=_channels(values, REGULAR_NAMES["ki"]),
    )
    cascaded = CascadedSmcGains(
        c_inner=_channels(values, CASCADED_NAMES["c_inner"]),
        k_inner=_channels(values, CASCADED_NAMES["k_inner"]),
        c_outer=_channels(values, CASCADED_NAMES["c_outer"]),
        k_outer=_channels(values, CASCADED_NAMES["k_outer"]),
    )
    xy_p, xy_d, z_p, z_d, tilt_max = (float(_value(values, name)) for name in POSITION_NAMES)
    position = PositionGains(kp=(xy_p, xy_p, z_p), kd=(xy_d, xy_d, z_d), tilt_max=tilt_max)
    return ControllerGains(
        controller=SMC_TYPE_VALUES[kind],
        regular=regular,
        cascaded=cascaded,
        position=position,
        anti_windup=_value(values, "SMC_ANTIWINDUP") != 0,
    )


def _checked(name: str, value: Value) -> Value:
    """``value`` unchanged (so it prints as given) once its spec has accepted it."""
    spec = PARAMETERS.spec(name)
    spec.coerce(value)
    return int(value) if spec.type.is_integer else float(value)


def parameter_values(gains: ControllerGains, *, selected_only: bool = False) -> dict[str, Value]:
    """The parameter values that give ``gains`` under :func:`controller_gains`.

    With ``selected_only``, only SMC_TYPE and the selected SMC's gains (what a preset file of
    one controller holds); otherwise also the other SMC, SMC_ANTIWINDUP and the position loop.
    Raises ParameterRangeError if a gain is outside its parameter's range, and ConfigError if
    the x and y position gains differ (POS_XY_* hold one value for both).
    """
    type_numbers = {label: number for number, label in SMC_TYPE_VALUES.items()}
    values: dict[str, Value] = {"SMC_TYPE": type_numbers[gains.controller]}
    include_regular = not selected_only or gains.controller == "regular"
    include_cascaded = not selected_only or gains.controller == "cascaded"
    if not selected_only:
        values["SMC_ANTIWINDUP"] = 1 if gains.anti_windup else 0
    if include_regular:
        for field, names in REGULAR_NAMES.items():
            channels: Channels = getattr(gains.regular, field)
            values.update(zip(names, channels, strict=True))
    if include_cascaded:
        for field, names in CASCADED_NAMES.items():
            channels = getattr(gains.cascaded, field)
            values.update(zip(names, channels, strict=True))
    if not selected_only:
        position = gains.position
        for label, axis_values in (("kp", position.kp), ("kd", position.kd)):
            if axis_values[0] != axis_values[1]:
                raise ConfigError(
                    f"position {label} differs between x ({axis_values[0]}) and "
                    f"y ({axis_values[1]}); POS_XY_* hold one value for both"
                )
        values.update(
            {
                "POS_XY_P": position.kp[0],
                "POS_XY_D": position.kd[0],
                "POS_Z_P": position.kp[2],
                "POS_Z_D": position.kd[2],
                "ATT_TILT_MAX": position.tilt_max,
            }
        )
    # Declaration order, so that a written file reads like the parameter table.
    return {name: _checked(name, values[name]) for name in PARAMETERS.names if name in values}


# -- fault tolerance -------------------------------------------------------------------------


def ftc_configuration(
    values: Mapping[str, Value], loop_delay_ticks: int = 0, model: FloatArray | None = None
) -> FloatArray:
    """The ``core.ftc`` configuration vector (FTC_CONFIG_SIZE,) of parameter ``values``:
    FTC_MODE and the estimator's ``FTC_*`` settings (``FTC_CONFIG_NAMES``), for a loop whose
    state and command delays add up to ``loop_delay_ticks`` (``--link-delay-ticks`` and
    ``--command-delay-ticks``: the estimator pairs each state with the command that drove
    it), flying ``model`` (a model vector, default the paper's: relaxed hover's gains are
    solved for it)."""
    mode = FTC_MODE_VALUES[int(_value(values, "FTC_MODE"))]
    settings = {keyword: float(_value(values, name)) for name, keyword in FTC_CONFIG_NAMES.items()}
    early = _value(values, "FTC_EARLY") != 0
    priority = _value(values, "FTC_ATT_PRIO") != 0
    return ftc_config(
        mode=mode,
        early_reallocation=early,
        attitude_priority=priority,
        loop_delay_ticks=loop_delay_ticks,
        model=model,
        estimate=True,  # a vehicle always runs it: it streams and logs the estimate
        **settings,
    )


def sensor_noise_configuration(values: Mapping[str, Value]) -> FloatArray:
    """The ``core.sensors`` noise configuration (SENSOR_NOISE_SIZE,) of parameter ``values``:
    SIM_SEED and the SIM_NOISE_* standard deviations."""
    return sensor_noise(
        seed=int(_value(values, "SIM_SEED")),
        position_m=float(_value(values, "SIM_NOISE_POS")),
        velocity_ms=float(_value(values, "SIM_NOISE_VEL")),
        attitude_rad=float(_value(values, "SIM_NOISE_ATT")),
        rate_rads=float(_value(values, "SIM_NOISE_RATE")),
    )


BANK_DEFAULT = "table6"
"""``--ftc-bank-gains`` by default: Table 6, re-tuned by the paper under a motor-1 fault."""
_GAIN_NAMES = frozenset(
    name for names in (*REGULAR_NAMES.values(), *CASCADED_NAMES.values()) for name in names
)
"""The controller-gain parameters a bank set may hold (both SMCs' c, k, k_i)."""


def bank_parameters(source: str) -> dict[str, Value]:
    """The bank's fault gain set named by ``source``: ``table6`` (Table 6's gains of both
    SMCs), or a ``.parm`` file (MAVProxy's format, e.g. a ``gcs tune --fault`` result) whose
    ``SMC_*`` and ``CSMC_*`` gains replace the flown ones. The file's SMC_TYPE, if any, is
    ignored: the bank switches gains, never the controller. Raises ConfigError naming the
    file's line and the parameter for a name that is not a controller gain or a value its
    parameter refuses, and for an unreadable file."""
    if source == BANK_DEFAULT:
        gains = parameter_values(PRESETS[BANK_DEFAULT])
        return {name: value for name, value in gains.items() if name in _GAIN_NAMES}
    path = Path(source)
    if path.suffix.lower() != ".parm":
        raise ConfigError(
            f"--ftc-bank-gains {source!r}: give {BANK_DEFAULT} or a .parm file of SMC_* and "
            "CSMC_* gains"
        )
    try:
        entries = read_parm(path)
    except OSError as error:
        raise ConfigError(f"--ftc-bank-gains {source}: {error}") from None
    values: dict[str, Value] = {}
    for entry in entries:
        if entry.name == "SMC_TYPE":
            continue
        if entry.name not in _GAIN_NAMES:
            raise ConfigError(
                f"{path}:{entry.line}: {entry.name} is not a controller gain; a bank set holds "
                "the SMC_*_C/K/KI and CSMC_* gains only"
            )
        try:
            values[entry.name] = _checked(entry.name, entry.value)
        except ConfigError as error:
            raise ConfigError(f"{path}:{entry.line}: {error}") from None
    if not values:
        raise ConfigError(f"--ftc-bank-gains {source}: no SMC_* or CSMC_* gain in the file")
    return values


def bank_gains(values: Mapping[str, Value], bank: Mapping[str, Value]) -> ControllerGains:
    """The gains flown after a detected fault in FTC_MODE bank: the flown parameters
    ``values`` with the bank's gains (:func:`bank_parameters`) over them, so that the
    controller, anti-windup and position loop stay the flown ones."""
    return controller_gains({**values, **bank})
