"""THE declaration of every parameter of the emulated flight controller: :data:`PARAMETERS`.

Everything else reads these specs: the MAVLink parameter table (their order is
``param_index``), the runtime store, the ``.parm`` validator, the generated
``params/PARAMETERS.md`` and the controller-gain mapping. A parameter that is not declared
here does not exist.

Gain defaults are taken from ``firmware_sim.core.gains`` (Table 2 of the paper, k_i = 2 and the
position loop of section 5.1), not retyped, so the two cannot drift apart. Equation numbers are
the paper's (Merheb, Noura, Bateman).

Channels are named ``Z``, ``RLL``, ``PIT``, ``YAW`` (height z and the angles φ, θ, ψ), motors
1..4 as in the paper.

REAL32 caveat: float32 has about 7 significant digits, so ``HOME_LAT`` and ``HOME_LON`` resolve
about 4e-6° (0.4 m); that is what MAVLink's float parameters carry.

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

from collections.abc import Mapping
from types import MappingProxyType

from firmware_sim.core.control import CONTROLLER_KINDS
from firmware_sim.core.ftc import (
    DEFAULT_COMMON_TOLERANCE,
    DEFAULT_FORGETTING,
    DEFAULT_PERSISTENCE_S,
    DEFAULT_PRIOR,
    DEFAULT_RELAXED_PERSISTENCE_S,
    DEFAULT_THRESHOLD,
    DEFAULT_TOTAL_LOSS,
    FTC_MODES,
)
from firmware_sim.core.gains import TABLE2_CASCADED, TABLE2_REGULAR, PositionGains
from firmware_sim.parameters.spec import ParamSpec, ParamType, Registry

INT8 = ParamType.INT8
INT32 = ParamType.INT32
REAL32 = ParamType.REAL32

CHANNELS = ("Z", "RLL", "PIT", "YAW")
"""Parameter-name spelling of the SMC channels z, φ, θ, ψ (the order of ``core.gains``)."""
_CHANNEL_WORDS = ("height z", "roll φ", "pitch θ", "yaw ψ")
_CONTROL_UNITS = ("N", "N", "N", "N·m")
"""Units of U1..U4: the paper's roll and pitch controls are forces (multiplied by l in 4-5)."""
_ERROR_UNITS = ("m", "rad", "rad", "rad")
_RATE_UNITS = ("m/s", "rad/s", "rad/s", "rad/s")

MOTORS = (1, 2, 3, 4)

REGULAR_NAMES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "c": tuple(f"SMC_{channel}_C" for channel in CHANNELS),
        "k": tuple(f"SMC_{channel}_K" for channel in CHANNELS),
        "ki": tuple(f"SMC_{channel}_KI" for channel in CHANNELS),
    }
)
"""Parameter names of each ``RegularSmcGains`` field, channel by channel."""

CASCADED_NAMES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "c_inner": tuple(f"CSMC_{channel}_C_IN" for channel in CHANNELS),
        "k_inner": tuple(f"CSMC_{channel}_K_IN" for channel in CHANNELS),
        "c_outer": tuple(f"CSMC_{channel}_C_OUT" for channel in CHANNELS),
        "k_outer": tuple(f"CSMC_{channel}_K_OUT" for channel in CHANNELS),
    }
)
"""Parameter names of each ``CascadedSmcGains`` field, channel by channel."""

SMC_TYPE_VALUES: Mapping[int, str] = MappingProxyType(
    {number: name for name, number in sorted(CONTROLLER_KINDS.items(), key=lambda kv: kv[1])}
)
"""SMC_TYPE value → ``ControllerGains.controller``: core's controller kinds, numbered as core
numbers them (0 regular, 1 cascaded)."""

FTC_MODE_VALUES: Mapping[int, str] = MappingProxyType(
    {number: name for name, number in sorted(FTC_MODES.items(), key=lambda kv: kv[1])}
)
"""FTC_MODE value → ``core.ftc.FTC_MODES`` name, numbered as core numbers them."""

FTC_CONFIG_NAMES: Mapping[str, str] = MappingProxyType(
    {
        "FTC_FORGET": "forgetting",
        "FTC_THRESH": "threshold",
        "FTC_PERSIST": "persistence_s",
        "FTC_COMMON_TOL": "common_tolerance",
        "FTC_TOTAL_LOSS": "total_loss",
        "FTC_PRIOR": "prior",
        "FTC_RLX_PERSIST": "relaxed_persistence_s",
    }
)
"""The estimator's parameters → their keyword of ``core.ftc.ftc_config`` (the switches
FTC_EARLY and FTC_ATT_PRIO are ``early_reallocation`` and ``attitude_priority``)."""

GROUP_TITLES: Mapping[str, str] = MappingProxyType(
    {
        "SMC": "Controller selection and the regular SMC with integrator (eq. 15)",
        "CSMC": "Cascaded SMC (eqs 16-23)",
        "POS": "Position PD loop (eq. 37)",
        "ATT": "Attitude limits of the position loop (eqs 34-35)",
        "SIM": "Loop and simulation rates, random seed",
        "SYSID": "MAVLink identity",
        "HOME": "Home position, the origin of the world frame",
        "WPNAV": "Waypoint navigation",
        "LAND": "Landing",
        "RTL": "Return to launch",
        "FS": "Failsafes",
        "FAULT": "Motor faults applied by the plant (eq. 9, section 5.3)",
        "FTC": "Active fault tolerance: the fault estimator and the reconfiguration",
        "MIS": "Mission storage",
        "LOG": "Onboard log (DataFlash .BIN files in the log directory)",
    }
)
"""Every group a parameter may belong to, with the heading of its PARAMETERS.md section."""

_DEFAULT_POSITION = PositionGains()


def _controller_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "SMC_TYPE",
            INT8,
            1,
            0,
            1,
            "",
            "SMC",
            "Sliding-mode controller that flies the vehicle: the regular SMC with integrator "
            "(eq. 15) or the cascaded SMC (eq. 23).",
            values=dict(SMC_TYPE_VALUES),
        ),
        ParamSpec(
            "SMC_ANTIWINDUP",
            INT8,
            1,
            0,
            1,
            "",
            "SMC",
            "Hold a channel's integrals while the mixer clamps its control (conditional "
            "integration); 0 runs the paper's free-running integrators of eqs (15), (16) "
            "and (19).",
            values={0: "free-running integrators", 1: "hold integrals while clamped"},
        ),
    ]


def _regular_specs() -> list[ParamSpec]:
    specs: list[ParamSpec] = []
    for i, channel in enumerate(CHANNELS):
        word = _CHANNEL_WORDS[i]
        control = _CONTROL_UNITS[i]
        specs += [
            ParamSpec(
                f"SMC_{channel}_C",
                REAL32,
                TABLE2_REGULAR.c[i],
                0.01,
                100.0,
                "1/s",
                "SMC",
                f"Sliding-surface slope c of {word} in s = ė + c·e of the regular SMC (eq. 15).",
            ),
            ParamSpec(
                f"SMC_{channel}_K",
                REAL32,
                TABLE2_REGULAR.k[i],
                0.0,
                500.0,
                control,
                "SMC",
                f"Switching gain k of {word}, multiplying sat(s) in the regular SMC (eq. 15).",
            ),
            ParamSpec(
                f"SMC_{channel}_KI",
                REAL32,
                TABLE2_REGULAR.ki[i],
                0.0,
                50.0,
                f"{control}/({_ERROR_UNITS[i]}·s)",
                "SMC",
                f"Integrator gain k_i of {word}, multiplying ∫e in the regular SMC (eq. 15).",
            ),
        ]
    return specs


def _cascaded_specs() -> list[ParamSpec]:
    specs: list[ParamSpec] = []
    for i, channel in enumerate(CHANNELS):
        word = _CHANNEL_WORDS[i]
        specs += [
            ParamSpec(
                f"CSMC_{channel}_C_IN",
                REAL32,
                TABLE2_CASCADED.c_inner[i],
                0.0,
                100.0,
                "1/s",
                "CSMC",
                f"Inner (velocity) surface slope c_inner of {word} in "
                "s_inner = e_v + c_inner·∫e_v (eq. 16).",
            ),
            ParamSpec(
                f"CSMC_{channel}_K_IN",
                REAL32,
                TABLE2_CASCADED.k_inner[i],
                0.0,
                500.0,
                _CONTROL_UNITS[i],
                "CSMC",
                f"Inner switching gain k_inner of {word}, multiplying sat(s_inner) in the "
                "control of the cascaded SMC (eqs 18, 23).",
            ),
            ParamSpec(
                f"CSMC_{channel}_C_OUT",
                REAL32,
                TABLE2_CASCADED.c_outer[i],
                0.0,
                100.0,
                "1/s",
                "CSMC",
                f"Outer surface slope c_outer of {word} in s_outer = e + c_outer·∫e (eq. 19).",
            ),
            ParamSpec(
                f"CSMC_{channel}_K_OUT",
                REAL32,
                TABLE2_CASCADED.k_outer[i],
                0.0,
                500.0,
                _RATE_UNITS[i],
                "CSMC",
                f"Outer switching gain k_outer of {word}, multiplying sat(s_outer) in the "
                "desired velocity of the cascaded SMC (eqs 21, 22).",
            ),
        ]
    return specs


def _position_specs() -> list[ParamSpec]:
    kp = _DEFAULT_POSITION.kp
    kd = _DEFAULT_POSITION.kd
    return [
        ParamSpec(
            "POS_XY_P",
            REAL32,
            kp[0],
            0.0,
            20.0,
            "1/s²",
            "POS",
            "Proportional gain k_p of the x and y position loop, whose accelerations give "
            "the desired roll and pitch (eqs 34, 35, 37).",
        ),
        ParamSpec(
            "POS_XY_D",
            REAL32,
            kd[0],
            0.0,
            20.0,
            "1/s",
            "POS",
            "Derivative gain k_d of the x and y position loop, on the vehicle's velocity (eq. 37).",
        ),
        ParamSpec(
            "POS_Z_P",
            REAL32,
            kp[2],
            0.0,
            20.0,
            "1/s²",
            "POS",
            "Proportional gain k_p of the height PD term, which only shapes the desired roll "
            "and pitch while the SMC controls height (eqs 34, 35, 37).",
        ),
        ParamSpec(
            "POS_Z_D",
            REAL32,
            kd[2],
            0.0,
            20.0,
            "1/s",
            "POS",
            "Derivative gain k_d of the height PD term that shapes the desired roll and pitch "
            "(eq. 37).",
        ),
        ParamSpec(
            "ATT_TILT_MAX",
            REAL32,
            _DEFAULT_POSITION.tilt_max,
            0.01,
            1.0,
            "rad",
            "ATT",
            "Limit of the desired roll and pitch from the position loop, the Pelican's ±18° "
            "envelope by default (eqs 34, 35).",
        ),
    ]


def _system_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "LOOP_RATE_HZ",
            INT32,
            400,
            50,
            2000,
            "Hz",
            "SIM",
            "Rate of the firmware's fixed-rate control loop, read at boot.",
            reboot_required=True,
        ),
        ParamSpec(
            "SIM_RATE_HZ",
            INT32,
            1200,
            100,
            10000,
            "Hz",
            "SIM",
            "Integration rate of the plant, which in lockstep takes SIM_RATE_HZ / "
            "LOOP_RATE_HZ sub-steps per control tick.",
            reboot_required=True,
        ),
        ParamSpec(
            "SYSID_THISMAV",
            INT32,
            1,
            1,
            255,
            "",
            "SYSID",
            "MAVLink system id of this vehicle.",
            reboot_required=True,
        ),
        ParamSpec(
            "HOME_LAT",
            REAL32,
            47.397742,
            -90.0,
            90.0,
            "deg",
            "HOME",
            "Latitude of the home position, the origin of the world frame.",
        ),
        ParamSpec(
            "HOME_LON",
            REAL32,
            8.545594,
            -180.0,
            180.0,
            "deg",
            "HOME",
            "Longitude of the home position, the origin of the world frame.",
        ),
        ParamSpec(
            "HOME_ALT",
            REAL32,
            488.0,
            -500.0,
            9000.0,
            "m",
            "HOME",
            "Altitude above mean sea level of the home position, where the world frame has z = 0.",
        ),
    ]


def _navigation_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "WPNAV_SPEED",
            REAL32,
            2.0,
            0.1,
            20.0,
            "m/s",
            "WPNAV",
            "Horizontal speed along mission legs.",
        ),
        ParamSpec(
            "WPNAV_SPEED_UP",
            REAL32,
            1.0,
            0.1,
            10.0,
            "m/s",
            "WPNAV",
            "Climb rate along mission legs and take-off.",
        ),
        ParamSpec(
            "WPNAV_SPEED_DN",
            REAL32,
            0.5,
            0.1,
            10.0,
            "m/s",
            "WPNAV",
            "Descent rate along mission legs.",
        ),
        ParamSpec(
            "LAND_SPEED",
            REAL32,
            0.5,
            0.1,
            5.0,
            "m/s",
            "LAND",
            "Descent rate of a landing.",
        ),
        ParamSpec(
            "RTL_ALT",
            REAL32,
            15.0,
            1.0,
            300.0,
            "m",
            "RTL",
            "Height above home at which return-to-launch flies back.",
        ),
        ParamSpec(
            "WPNAV_RADIUS",
            REAL32,
            0.5,
            0.05,
            50.0,
            "m",
            "WPNAV",
            "Distance from a waypoint within which it counts as reached.",
        ),
    ]


def _failsafe_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "FS_GCS_ENABLE",
            INT8,
            1,
            0,
            2,
            "",
            "FS",
            "Action when no ground-station heartbeat arrives for FS_GCS_TIMEOUT while armed.",
            values={0: "disabled", 1: "RTL", 2: "LAND"},
        ),
        ParamSpec(
            "FS_GCS_TIMEOUT",
            REAL32,
            5.0,
            1.0,
            120.0,
            "s",
            "FS",
            "Time without a ground-station heartbeat after which the GCS failsafe acts.",
        ),
        ParamSpec(
            "FS_PLANT_TIMEOUT",
            REAL32,
            0.5,
            0.05,
            10.0,
            "s",
            "FS",
            "Time without a state from the plant after which the firmware treats the plant "
            "link as lost.",
        ),
    ]


def _fault_specs() -> list[ParamSpec]:
    specs = [
        ParamSpec(
            "FAULT_ENABLE",
            INT8,
            1,
            0,
            1,
            "",
            "FAULT",
            "Gate for fault injection: 0 keeps every motor healthy whatever the FLT_* and "
            "SIM_ENGINE_* parameters say, refuses MAV_CMD_INJECT_FAILURE OFF and forgets the "
            "motors it switched off.",
            values={0: "disabled", 1: "enabled"},
        )
    ]
    for motor in MOTORS:
        specs.append(
            ParamSpec(
                f"FLT_SPD_M{motor}",
                REAL32,
                0.0,
                0.0,
                1.0,
                "",
                "FAULT",
                f"Partial loss of speed f of motor {motor}: its speed scales by (1 − f), so "
                "its thrust falls with (1 − f)² (section 5.3).",
            )
        )
    for motor in MOTORS:
        specs.append(
            ParamSpec(
                f"FLT_THR_M{motor}",
                REAL32,
                0.0,
                0.0,
                1.0,
                "",
                "FAULT",
                f"Loss of thrust effectiveness f of motor {motor}: its thrust and reaction "
                "torque scale by (1 − f) at unchanged speed (eq. 9).",
            )
        )
    specs += [
        ParamSpec(
            "FLT_SUPPLY",
            REAL32,
            0.0,
            0.0,
            1.0,
            "",
            "FAULT",
            "Supply drop f on all motors at once: every motor's speed scales by (1 − f) "
            "(section 5.3).",
        ),
        ParamSpec(
            "FLT_START",
            REAL32,
            -1.0,
            -1.0,
            100000.0,
            "s",
            "FAULT",
            "Time after arming at which the FLT_* faults start (the motor faults of a motor "
            "whose FLT_START_M<i> is -2, and FLT_SUPPLY); -1 starts them as soon as they are "
            "set.",
        ),
        ParamSpec(
            "SIM_ENGINE_MUL",
            REAL32,
            1.0,
            0.0,
            1.0,
            "",
            "FAULT",
            "ArduPilot SITL's thrust multiplier of engine SIM_ENGINE_FAIL, 1 healthy and "
            "0 without thrust (a diagonal entry of F_a in eq. 9).",
        ),
        ParamSpec(
            "SIM_ENGINE_FAIL",
            INT32,
            0,
            0,
            3,
            "",
            "FAULT",
            "ArduPilot SITL's 0-based index of the engine SIM_ENGINE_MUL applies to "
            "(0 is motor 1).",
        ),
    ]
    for motor in MOTORS:
        specs.append(
            ParamSpec(
                f"FLT_START_M{motor}",
                REAL32,
                -2.0,
                -2.0,
                100000.0,
                "s",
                "FAULT",
                f"Time after arming at which the faults of motor {motor} (FLT_SPD_M{motor}, "
                f"FLT_THR_M{motor}, SIM_ENGINE_MUL on it) start, so that motors fail at "
                "different times; -1 as soon as they are set; -2 at FLT_START.",
            )
        )
    return specs


def _ftc_specs() -> list[ParamSpec]:
    mode = ParamSpec(
        "FTC_MODE",
        INT8,
        FTC_MODES["passive"],
        min(FTC_MODES.values()),
        max(FTC_MODES.values()),
        "",
        "FTC",
        "What the vehicle does about a fault its estimator detects: 0 passive (the paper's "
        "controllers, unchanged), 1 reallocate (the mixer uses the estimated motor "
        "effectiveness), 2 bank (the bank's fault gain set, --ftc-bank-gains), 3 relaxed "
        "(on the total loss of a motor, give up yaw and hold position). The estimator runs "
        "and reports in every mode. Takes effect at the next tick, in flight too.",
        values={number: name for number, name in FTC_MODE_VALUES.items()},
    )
    return [mode, *_ftc_estimator_specs()]


def _ftc_estimator_specs() -> list[ParamSpec]:
    """The estimator's settings (``core.ftc``: recursive least squares on the measured
    accelerations, then a threshold held for a persistence time); defaults are core's."""
    return [
        ParamSpec(
            "FTC_FORGET",
            REAL32,
            DEFAULT_FORGETTING,
            0.5,
            1.0,
            "",
            "FTC",
            "Forgetting factor λ of the effectiveness estimator's recursive least squares, "
            f"per tick: it remembers about 1/(1 − λ) ticks ({DEFAULT_FORGETTING:g}: "
            f"{1 / (1 - DEFAULT_FORGETTING):.0f} ticks); 1 never forgets.",
        ),
        ParamSpec(
            "FTC_THRESH",
            REAL32,
            DEFAULT_THRESHOLD,
            0.01,
            0.99,
            "",
            "FTC",
            "Detection threshold: a motor counts as faulty while its estimated thrust "
            f"effectiveness η is below 1 − FTC_THRESH ({DEFAULT_THRESHOLD:g}: a speed loss "
            f"above {100 * (1 - (1 - DEFAULT_THRESHOLD) ** 0.5):.1f} %).",
        ),
        ParamSpec(
            "FTC_PERSIST",
            REAL32,
            DEFAULT_PERSISTENCE_S,
            0.0,
            10.0,
            "s",
            "FTC",
            "How long an estimated effectiveness must stay below the threshold before a "
            "fault is detected (and announced, and acted on); longer is fewer false alarms, "
            "later detection.",
        ),
        ParamSpec(
            "FTC_COMMON_TOL",
            REAL32,
            DEFAULT_COMMON_TOLERANCE,
            0.0,
            1.0,
            "",
            "FTC",
            "When every motor is below the threshold and their estimates lie within this of "
            "each other, the fault is one common to all motors (a supply drop, motor 5).",
        ),
        ParamSpec(
            "FTC_TOTAL_LOSS",
            REAL32,
            DEFAULT_TOTAL_LOSS,
            0.0,
            1.0,
            "",
            "FTC",
            "FTC_MODE relaxed: a motor whose one-tick effectiveness estimate stays below this "
            "for FTC_RLX_PERSIST, while the three others read healthy, counts as lost, and "
            "the vehicle gives up yaw to hold height and position on the other rotors.",
        ),
        ParamSpec(
            "FTC_RLX_PERSIST",
            REAL32,
            DEFAULT_RELAXED_PERSISTENCE_S,
            0.0,
            1.0,
            "s",
            "FTC",
            "FTC_MODE relaxed: how long one motor must read lost (FTC_TOTAL_LOSS) before "
            "relaxed hover takes over; a take-over later than about 30 ms after a total loss "
            "falls.",
        ),
        ParamSpec(
            "FTC_PRIOR",
            REAL32,
            DEFAULT_PRIOR,
            0.001,
            1.0e6,
            "N²",
            "FTC",
            "Weight ε of the estimator's prior toward healthy motors (never forgotten): it "
            "decides the estimate before the first informative tick; larger is slower to "
            "believe a fault.",
        ),
        ParamSpec(
            "FTC_EARLY",
            INT8,
            1,
            0,
            1,
            "",
            "FTC",
            "FTC_MODE reallocate and bank: 1 mixes with the estimated effectiveness from the "
            "first tick, 0 only once a fault is detected.",
            values={0: "after a detection", 1: "always"},
        ),
        ParamSpec(
            "FTC_ATT_PRIO",
            INT8,
            1,
            0,
            1,
            "",
            "FTC",
            "FTC_MODE reallocate and bank: 1 gives attitude priority when the rotors cannot "
            "deliver every control (the collective thrust, then yaw, give way), 0 mixes all "
            "four as the paper's mixer does.",
            values={0: "paper's mixer", 1: "attitude first"},
        ),
    ]


def _simulation_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "SIM_SEED",
            INT32,
            0,
            0,
            2**31 - 1,
            "",
            "SIM",
            "Seed of the sensor noise (SIM_NOISE_*): the same seed gives the same noise, "
            "counted from arming, so that a lockstep flight repeats bit for bit.",
        ),
        *(
            ParamSpec(
                name,
                REAL32,
                0.0,
                0.0,
                maximum,
                unit,
                "SIM",
                f"Standard deviation of the {what} error the controller sees (a Gaussian "
                "per axis and tick, seeded by SIM_SEED; the plant, the metrics and the log "
                "keep the true state). 0: none, the paper's noiseless model.",
            )
            for name, what, unit, maximum in (
                ("SIM_NOISE_POS", "position", "m", 10.0),
                ("SIM_NOISE_VEL", "velocity", "m/s", 10.0),
                ("SIM_NOISE_ATT", "roll, pitch and yaw", "rad", 1.0),
                ("SIM_NOISE_RATE", "attitude-rate (Euler-angle rate)", "rad/s", 10.0),
            )
        ),
    ]


def _mission_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "MIS_CAPACITY",
            INT32,
            1000,
            1,
            65535,
            "items",
            "MIS",
            "Most items a mission upload may announce in MISSION_COUNT, home (item 0) "
            "included; a larger count is refused with MAV_MISSION_NO_SPACE and the mission in "
            "force stays. Lowering it does not shorten the mission in force. 65535 is the most "
            "MISSION_COUNT can carry.",
        ),
    ]


def _log_specs() -> list[ParamSpec]:
    return [
        ParamSpec(
            "LOG_BACKEND_TYPE",
            INT8,
            1,
            0,
            1,
            "",
            "LOG",
            "Onboard log: 0 none, 1 files in the log directory (ArduPilot's name; its other "
            "backends do not exist here). Read at start.",
            values={0: "none", 1: "file"},
        ),
        ParamSpec(
            "LOG_MAX_MB",
            INT32,
            500,
            1,
            1_000_000,
            "MB",
            "LOG",
            "Most space the logs may take: when a new log starts, and every few seconds while "
            "one is written, the oldest logs are removed until the total is under this "
            "(the log being written is never removed).",
        ),
        ParamSpec(
            "LOG_FILE_BUFSIZE",
            INT32,
            16,
            1,
            1024,
            "MB",
            "LOG",
            "Most log data waiting for the writer thread; what arrives while it is full is "
            "dropped and counted (the control loop never waits for the disk). Read at start.",
        ),
    ]


PARAMETERS = Registry(
    _controller_specs()
    + _regular_specs()
    + _cascaded_specs()
    + _position_specs()
    + _system_specs()
    + _navigation_specs()
    + _failsafe_specs()
    + _fault_specs()
    + _simulation_specs()
    + _mission_specs()
    + _log_specs()
    + _ftc_specs()  # last: the indices of the parameters before them stay what they were
)
"""Every parameter, in ``param_index`` order."""
