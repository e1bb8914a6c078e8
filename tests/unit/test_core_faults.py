"""Motor fault models and their schedule (``firmware_sim.core.faults``).

Covers the three fault models as the plant sees them (speed loss: thrust and reaction torque
fall with the square of the speed; thrust loss: eq. (9)'s effectiveness at unchanged speed;
supply drop: every speed scaled), start times (inactive before, active at and after), the
rotor imbalance γ taken from delivered speeds, the kernel fault vector, and the text form
``motorN:KIND:MAGNITUDE[@SECONDS]`` that ``parse_fault`` accepts and rejects.
"""

import math

import numpy as np
import pytest

from firmware_sim.core import faults, mixer
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import FaultSpec, parse_fault
from firmware_sim.core.model import M_THRUST_MAX, PELICAN

MODEL = PELICAN.to_vector()
B = PELICAN.thrust_factor
D = PELICAN.drag_factor
SPEED = 250.0
"""rad/s on every motor: 4·b·Ω² = 13.6 N stays under the 15.7 N bound, so U1 is not capped."""
HALF_THRUST = 1.0 - 1.0 / math.sqrt(2.0)


def delivered(
    fault_text: list[str], time_s: float, command: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(speeds, effectiveness, controls, γ) the rotors deliver under the given faults."""
    vector = faults.fault_vector([parse_fault(text) for text in fault_text])
    cmd = np.full(4, SPEED) if command is None else np.asarray(command, dtype=np.float64)
    speed = np.empty(4)
    effectiveness = np.empty(4)
    faults.faulted_speeds_one(cmd, vector, float(time_s), speed, effectiveness)
    controls = np.empty(4)
    gamma = mixer.rotor_controls_one(speed, effectiveness, MODEL, MODEL[M_THRUST_MAX], controls)
    return speed, effectiveness, controls, gamma


def test_speed_loss_halves_thrust_and_reaction_torque() -> None:
    speed, effectiveness, controls, gamma = delivered([f"motor1:speed:{HALF_THRUST!r}"], 0.0)
    assert abs(speed[0] - SPEED / math.sqrt(2.0)) < 1e-9, f"motor 1 speed {speed[0]} rad/s"
    assert np.all(effectiveness == 1.0), f"speed loss changed effectiveness to {effectiveness}"
    # Motor 1 alone appears in U3 = b(Ω3² − Ω1²) and U4 = d(Ω1² − Ω2² + Ω3² − Ω4²).
    thrust1 = B * SPEED**2 - controls[2]
    assert abs(thrust1 - 0.5 * B * SPEED**2) < 1e-12, (
        f"motor 1 thrust {thrust1:.9f} N at f = 1 − 1/√2, expected half of {B * SPEED**2:.9f} N"
    )
    torque1 = controls[3] + D * SPEED**2
    assert abs(torque1 - 0.5 * D * SPEED**2) < 1e-15, (
        f"motor 1 reaction torque {torque1:.3e} N·m, expected half of {D * SPEED**2:.3e} N·m"
    )
    expected_u1 = 3.5 * B * SPEED**2
    assert abs(controls[0] - expected_u1) < 1e-12, f"U1 {controls[0]} N, expected {expected_u1}"
    assert abs(gamma - (speed[0] - SPEED)) < 1e-9, f"γ = {gamma}, expected Ω1 − Ω_healthy"


@pytest.mark.parametrize("loss", [0.1, 0.3, 0.55])
def test_thrust_loss_scales_thrust_at_unchanged_speed(loss: float) -> None:
    speed, effectiveness, controls, gamma = delivered([f"motor3:thrust:{loss}"], 0.0)
    assert np.all(speed == SPEED), f"thrust loss changed the speeds to {speed}"
    assert gamma == 0.0, f"γ = {gamma} at four equal speeds, expected 0"
    assert effectiveness[2] == pytest.approx(1.0 - loss, abs=1e-15), f"eff {effectiveness}"
    thrust3 = controls[2] + B * SPEED**2  # U3 = b(e3·Ω3² − Ω1²)
    expected = (1.0 - loss) * B * SPEED**2
    assert abs(thrust3 - expected) < 1e-12, f"motor 3 thrust {thrust3} N, expected {expected} N"
    torque = controls[3]  # d(Ω1² − Ω2² + e3·Ω3² − Ω4²) = −loss·d·Ω²
    assert abs(torque + loss * D * SPEED**2) < 1e-15, (
        f"yaw torque {torque:.4e} N·m, expected {-loss * D * SPEED**2:.4e} N·m"
    )


def test_supply_drop_scales_every_speed() -> None:
    command = np.array([230.0, 240.0, 250.0, 260.0])
    speed, effectiveness, controls, _ = delivered(["supply:0.4"], 0.0, command)
    assert np.abs(speed - 0.6 * command).max() < 1e-12, f"speeds {speed}, expected 0.6×command"
    assert np.all(effectiveness == 1.0), f"supply drop changed effectiveness to {effectiveness}"
    healthy = mixer.rotor_controls(command[None], MODEL)[0]
    assert abs(controls[0] - 0.36 * healthy[0]) < 1e-12, (
        f"U1 {controls[0]:.6f} N under a 40 % supply drop, expected 0.36 × {healthy[0]:.6f} N"
    )


def test_supply_drop_and_speed_loss_compose() -> None:
    speed, _, _, _ = delivered(["supply:0.5", "motor4:speed:0.2"], 1.0)
    expected = SPEED * np.array([0.5, 0.5, 0.5, 0.4])
    assert np.abs(speed - expected).max() < 1e-12, f"speeds {speed}, expected {expected}"


@pytest.mark.parametrize(
    "text", ["motor2:speed:0.54@20", "motor2:thrust:0.54@20", "supply:0.54@20"]
)
def test_fault_inactive_before_start_active_at_and_after(text: str) -> None:
    healthy_speed = np.full(4, SPEED)
    for time_s in (0.0, 19.999999, math.nextafter(20.0, 0.0)):
        speed, effectiveness, _, _ = delivered([text], time_s)
        assert np.all(speed == healthy_speed) and np.all(effectiveness == 1.0), (
            f"{text} at t = {time_s!r} s (before 20 s): speeds {speed}, effectiveness "
            f"{effectiveness}, expected healthy"
        )
    for time_s in (20.0, 20.0025, 60.0):
        speed, effectiveness, _, _ = delivered([text], time_s)
        changed = np.concatenate([speed != healthy_speed, effectiveness != 1.0])
        assert changed.any(), f"{text} at t = {time_s} s (at/after 20 s) has no effect"
    active = np.empty(faults.ACTIVE_SIZE)
    vector = faults.fault_vector([parse_fault(text)])
    faults.active_faults_one(vector, math.nextafter(20.0, 0.0), active)
    assert np.all(active == 0.0), f"{text}: active record just before 20 s is {active}"
    faults.active_faults_one(vector, 20.0, active)
    assert active.max() == 0.54, f"{text}: active record at 20 s is {active}, expected a 0.54"


def test_gamma_comes_from_delivered_speeds() -> None:
    _, _, _, gamma = delivered(["motor2:speed:0.5"], 0.0, np.full(4, 300.0))
    # Ω = (300, 150, 300, 300): γ = Ω1 − Ω2 + Ω3 − Ω4 = 150.
    assert abs(gamma - 150.0) < 1e-12, f"γ = {gamma} rad/s with motor 2 at half speed, expected 150"
    _, _, _, gamma = delivered(["motor2:thrust:0.5"], 0.0, np.full(4, 300.0))
    assert gamma == 0.0, f"γ = {gamma} rad/s under thrust loss at equal speeds, expected 0"


def test_fault_vector_slots() -> None:
    vector = faults.fault_vector(
        [
            parse_fault("motor2:speed:0.54@20"),
            parse_fault("all:thrust:0.3"),
            parse_fault("supply:0.55@40"),
        ]
    )
    want = {
        faults.F_SPEED_LOSS + 1: 0.54,
        faults.F_SPEED_START + 1: 20.0,
        faults.F_SUPPLY_DROP: 0.55,
        faults.F_SUPPLY_START: 40.0,
    }
    for motor in range(4):
        want[faults.F_THRUST_LOSS + motor] = 0.3
        want[faults.F_THRUST_START + motor] = 0.0
    for slot in (0, 2, 3):
        want[faults.F_SPEED_LOSS + slot] = 0.0
        want[faults.F_SPEED_START + slot] = faults.NEVER
    for slot in range(faults.STEP_FAULT_SIZE, faults.FAULT_SIZE):
        want[slot] = 0.0  # step faults: no ramp, no period
    assert len(want) == faults.FAULT_SIZE, f"test covers {len(want)} of {faults.FAULT_SIZE} slots"
    wrong = {slot: (vector[slot], value) for slot, value in want.items() if vector[slot] != value}
    assert not wrong, f"fault vector slots (got, expected): {wrong}"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "motor2:speed:0.54@20",
            FaultSpec(motors=(2,), kind="speed", magnitude=0.54, start_s=20.0),
        ),
        ("all:thrust:0.3", FaultSpec(motors=(1, 2, 3, 4), kind="thrust", magnitude=0.3)),
        (
            "supply:0.55@40",
            FaultSpec(motors=(1, 2, 3, 4), kind="supply", magnitude=0.55, start_s=40),
        ),
        (
            " motor4:thrust:1@0.5 ",
            FaultSpec(motors=(4,), kind="thrust", magnitude=1.0, start_s=0.5),
        ),
    ],
)
def test_parse_fault_accepts(text: str, expected: FaultSpec) -> None:
    parsed = parse_fault(text)
    assert parsed == expected, f"parse_fault({text!r}) = {parsed}, expected {expected}"


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("motor5:speed:0.5", "motor5"),
        ("motor1:speed:1.5", "1.5"),
        ("motor1:speed:-0.1", "-0.1"),
        ("motor1:bogus:0.2", "bogus"),
        ("motor1:speed:nan", "nan"),
        ("motor1:supply:0.5", "motor1"),
        ("motor1:speed:0.5@-3", "-3"),
        ("motor1:speed:0.5@inf", "inf"),
        ("motor1:speed:half", "half"),
    ],
)
def test_parse_fault_rejects_naming_the_bad_value(text: str, named: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_fault(text)
    message = str(caught.value)
    assert named in message, f"parse_fault({text!r}) message {message!r} does not name {named!r}"
    assert isinstance(caught.value, ValueError), (
        f"{type(caught.value).__mro__} of the error for {text!r} lacks ValueError"
    )


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("motor1:speed:0.5@40,ramp=-1", "ramp -1.0 s must be finite and >= 0"),
        ("motor1:speed:0.5@40,slope=3", "option 'slope=3' is not NAME=SECONDS with NAME one of"),
        ("motor1:speed:0.5@40,ramp", "option 'ramp' is not NAME=SECONDS"),
        ("motor1:speed:0.5@40,ramp=x", "ramp 'x' is not a number"),
        ("motor1:speed:0.5@40,on=1", "on-time 1.0 s needs a period"),
        ("motor1:speed:0.5@40,period=2,on=3", r"on-time 3.0 s is outside \(0, period = 2.0 s\]"),
        ("motor1:speed:0.5@40,ramp=1,ramp=2", "option 'ramp' is given twice"),
    ],
)
def test_fault_shape_errors_name_the_bad_part(text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        parse_fault(text)


def test_ramp_grows_linearly_and_intermittent_switches() -> None:
    ramp = faults.fault_vector([parse_fault("motor1:speed:0.6@40,ramp=10")])
    intermittent = faults.fault_vector([parse_fault("motor3:thrust:0.5@10,period=2,on=0.5")])
    active = np.empty(faults.ACTIVE_SIZE)
    for time_s, level in ((39.99, 0.0), (40.0, 0.0), (42.5, 0.15), (45.0, 0.3), (50.0, 0.6),
                          (80.0, 0.6)):  # fmt: skip
        faults.active_faults_one(ramp, time_s, active)
        assert abs(active[0] - level) < 1e-12, f"ramp at {time_s} s: {active[0]}, want {level}"
    for time_s, level in ((9.9, 0.0), (10.0, 0.5), (10.4, 0.5), (10.5, 0.0), (11.9, 0.0),
                          (12.0, 0.5), (13.0, 0.0)):  # fmt: skip
        faults.active_faults_one(intermittent, time_s, active)
        got = active[faults.MOTOR_COUNT + 2]
        assert got == level, f"intermittent at {time_s} s: {got}, want {level}"
    speed = np.empty(4)
    effectiveness = np.empty(4)
    faults.faulted_speeds_one(np.full(4, 400.0), ramp, 45.0, speed, effectiveness)
    assert abs(speed[0] - 0.7 * 400.0) < 1e-9, f"motor 1 at 45 s turns {speed[0]}, want 280"
    faults.faulted_speeds_one(np.full(4, 400.0), intermittent, 12.2, speed, effectiveness)
    assert effectiveness[2] == 0.5, f"motor 3 effectiveness {effectiveness[2]} at 12.2 s"


def test_the_plant_link_carries_shaped_faults_slot_for_slot() -> None:
    from firmware_sim.wire import records
    from firmware_sim.wire.convert import fault_command_from_vector, fault_vector_from_command

    shaped = faults.fault_vector(
        [
            parse_fault("motor1:speed:0.5@40,ramp=10"),
            parse_fault("motor3:thrust:0.4@12,period=2,on=0.5"),
            parse_fault("supply:0.2@5,ramp=3,period=4,on=1"),
        ]
    )
    command = fault_command_from_vector(shaped, 7)
    _, received = records.decode(
        "p/fc/fault", records.encode(command, 3, 2500), records.FaultCommand
    )
    assert fault_vector_from_command(received).tobytes() == shaped.tobytes()
    bad = records.FaultCommand(
        1, np.zeros(4), np.zeros(4, np.int64), np.zeros(4), np.zeros(4, np.int64), 0.0, 0,
        np.full(records.FAULT_SHAPE_FLOATS, 1.0),
    )  # fmt: skip
    bad.shapes[5] = -2.0
    with pytest.raises(ConfigError, match=r"fault shapes\[5\] = -2.0 s is not a time >= 0"):
        fault_vector_from_command(bad)
