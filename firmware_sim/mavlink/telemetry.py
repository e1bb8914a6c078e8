"""Outgoing telemetry: one function per MAVLink message, and the per-link stream schedulers.

Each ``<message>_message(view)`` builds one message from a :class:`VehicleView`; frames are
converted by ``frames`` only. Stream rates follow vehicle time (simulated in lockstep), so a
lockstep run sends the same telemetry per simulated second at any speed.

Every link (a :class:`~firmware_sim.mavlink.link.Peer`: one UDP remote or one TCP client) has
its own rates, as the MAVLink message-rates guide asks: MAV_CMD_SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM change what the link they came in on receives, and nothing else. A new
link starts at the default rates. A link gets at most ``STREAM_MESSAGES_PER_TICK`` streamed
messages a tick, the longest waiting first: the rest wait a tick (the default streams meet at
whole seconds), and one that asks for more than its ticks hold (every stream at the loop's
rate, as a flood's REQUEST_DATA_STREAM does) gets them in turn (counted,
``LinkStreams.deferred``), never in a burst, so what a link asks for cannot make a tick long.

Motor speeds are reported in SERVO_OUTPUT_RAW as PWM-like microseconds, 1000 + 1000·Ω/Ω_max
(ArduPilot's range), so ground stations draw them on their usual scale.

The onboard log's state is where ground stations look for it: SYS_STATUS has the logging bit
(MAV_SYS_STATUS_LOGGING) present and enabled when there is an onboard log and healthy while
it writes, as ArduPilot reports it; what it lost (a full disk, a disk behind) is counted in
NAMED_VALUE_INT ``LOG_LOSTKB`` (kB since boot, 1 Hz by default).

The fault estimator (``core.ftc``) goes out beside the controller's internals, in the same
messages, so that one stream-rate request (SET_MESSAGE_INTERVAL of NAMED_VALUE_FLOAT or
DEBUG_FLOAT_ARRAY) gives both: NAMED_VALUE_FLOAT ``FTC_E1``..``FTC_E4`` (estimated thrust
effectiveness η of each motor), ``FTC_DET`` (1 once a fault is detected), ``FTC_MOT`` (the
isolated motor, 0 none, 5 all), and the DEBUG_FLOAT_ARRAY "FTC" (array_id
``FTC_ARRAY_ID``) right after "SMC".

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

import math
from collections.abc import Callable, Iterable
from typing import Any, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import O_CONTROLS, O_DIAGNOSTICS, O_MOTOR
from firmware_sim.core.ftc import FO_DETECTED, FO_EFFECTIVENESS, FO_MOTOR, FTC_OUTPUT_SIZE
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import S_PITCH, S_ROLL, S_ROLL_RATE, S_VX, S_X, S_YAW
from firmware_sim.mavlink import frames
from firmware_sim.mavlink.interface import VehicleView
from firmware_sim.mavlink.link import Peer

Message: TypeAlias = Any
"""A pymavlink message object (pymavlink ships no type information)."""
Builder: TypeAlias = Callable[[VehicleView], list[Message]]

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
"""Simulated sensors: all present, enabled and healthy, so ground stations' checks pass; the
pre-arm bit is healthy while the plant is connected (MAVSDK's ``is_armable`` reads it)."""

BATTERY_VOLTAGE_V = 12.0
"""The Pelican's 12 V supply (section 2.1); the model has no battery discharge."""


def _ms(view: VehicleView) -> int:
    return view.time_us // 1000


def _ned(view: VehicleView) -> tuple[FloatArray, FloatArray]:
    position = frames.ned_from_world(view.state[S_X : S_X + 3])
    velocity = frames.ned_from_world(view.state[S_VX : S_VX + 3])
    return position, velocity


def _global(view: VehicleView) -> tuple[float, float, float]:
    position, _ = _ned(view)
    home_ned = frames.ned_from_world(view.home_world)
    return frames.global_from_ned(frames.Home(*view.home), position - home_ned)


def attitude_message(view: VehicleView) -> list[Message]:
    """ATTITUDE: FRD Euler angles and rates."""
    roll, pitch, yaw = frames.frd_attitude(
        view.state[S_ROLL], view.state[S_PITCH], view.state[S_YAW]
    )
    p, q, r = frames.frd_rates(*view.state[S_ROLL_RATE : S_ROLL_RATE + 3])
    return [mavlink.MAVLink_attitude_message(_ms(view), roll, pitch, yaw, p, q, r)]


def local_position_ned_message(view: VehicleView) -> list[Message]:
    """LOCAL_POSITION_NED relative to home."""
    position, velocity = _ned(view)
    position = position - frames.ned_from_world(view.home_world)
    return [mavlink.MAVLink_local_position_ned_message(_ms(view), *position, *velocity)]


def global_position_int_message(view: VehicleView) -> list[Message]:
    """GLOBAL_POSITION_INT around the home position."""
    lat, lon, alt = _global(view)
    _, velocity = _ned(view)
    relative = view.state[S_X + 2] - view.home_world[2]
    yaw = frames.frd_attitude(0.0, 0.0, view.state[S_YAW])[2]
    return [
        mavlink.MAVLink_global_position_int_message(
            _ms(view),
            frames.deg_e7(lat),
            frames.deg_e7(lon),
            frames.mm_from_m(alt),
            frames.mm_from_m(relative),
            frames.cm_s_from_m_s(velocity[0]),
            frames.cm_s_from_m_s(velocity[1]),
            frames.cm_s_from_m_s(velocity[2]),
            frames.heading_cdeg(yaw),
        )
    ]


def gps_raw_int_message(view: VehicleView) -> list[Message]:
    """GPS_RAW_INT: a perfect 3-D fix (the plant's truth)."""
    lat, lon, alt = _global(view)
    _, velocity = _ned(view)
    speed = math.hypot(velocity[0], velocity[1])
    course = math.degrees(math.atan2(velocity[1], velocity[0])) % 360.0
    return [
        mavlink.MAVLink_gps_raw_int_message(
            view.time_us,
            mavlink.GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            80,  # eph, cm: a good fix
            120,
            round(speed * 100),
            round(course * 100) % 36000,
            16,
        )
    ]


def vfr_hud_message(view: VehicleView) -> list[Message]:
    """VFR_HUD: speeds, heading, throttle (collective thrust command over its maximum)."""
    _, velocity = _ned(view)
    _, _, alt = _global(view)
    speed = math.hypot(velocity[0], velocity[1])
    yaw = frames.frd_attitude(0.0, 0.0, view.state[S_YAW])[2]
    thrust = view.control[O_CONTROLS]
    throttle = round(100 * min(max(thrust / PELICAN.max_collective_thrust, 0.0), 1.0))
    return [
        mavlink.MAVLink_vfr_hud_message(
            speed, speed, frames.heading_cdeg(yaw) // 100, throttle, alt, -velocity[2]
        )
    ]


LOGGING = mavlink.MAV_SYS_STATUS_LOGGING


def sys_status_message(view: VehicleView) -> list[Message]:
    """SYS_STATUS: every simulated sensor healthy; the 12 V supply; the onboard log (present
    and enabled when there is one, as ArduPilot reports it; unhealthy while it is stopped)."""
    present = SENSORS | (LOGGING if view.logging_healthy is not None else 0)
    health = SENSORS if view.plant_connected else 0
    health |= LOGGING if view.logging_healthy else 0
    return [
        mavlink.MAVLink_sys_status_message(
            present, present, health, 0, round(BATTERY_VOLTAGE_V * 1000), -1, 100,
            0, 0, 0, 0, 0, 0,
        )
    ]  # fmt: skip


def battery_status_message(view: VehicleView) -> list[Message]:
    """BATTERY_STATUS: one 3-cell 12 V pack, full."""
    cells = [4000, 4000, 4000] + [65535] * 7
    return [
        mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -1, -1, -1, 100,
        )
    ]  # fmt: skip


def servo_output_raw_message(view: VehicleView) -> list[Message]:
    """SERVO_OUTPUT_RAW: the commanded motor speeds as 1000-2000 µs."""
    speeds = view.control[O_MOTOR : O_MOTOR + 4]
    pwm = [round(1000 + 1000 * min(max(s / PELICAN.motor_speed_max, 0.0), 1.0)) for s in speeds]
    return [
        mavlink.MAVLink_servo_output_raw_message(view.time_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)
    ]


def home_position_message(view: VehicleView) -> list[Message]:
    """HOME_POSITION: the home parameters, local origin at home."""
    lat, lon, alt = view.home
    return [
        mavlink.MAVLink_home_position_message(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, view.time_us,
        )
    ]  # fmt: skip


def extended_sys_state_message(view: VehicleView) -> list[Message]:
    """EXTENDED_SYS_STATE: landed state."""
    if view.landed:
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND
    elif view.setpoint[5] > 0.05:  # P_VZ: climbing to a target
        landed = mavlink.MAV_LANDED_STATE_TAKEOFF
    else:
        landed = mavlink.MAV_LANDED_STATE_IN_AIR
    return [mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)]


LOG_LOST_NAME = "LOG_LOSTKB"


def named_value_int_message(view: VehicleView) -> list[Message]:
    """NAMED_VALUE_INT ``LOG_LOSTKB``: kB (1000 bytes) of onboard log data that never reached
    the disk since boot (logging stopped by a full disk, or data dropped while the disk was
    behind); none without an onboard log."""
    if view.logging_healthy is None:
        return []
    lost_kb = min(view.log_lost_bytes // 1000, 2**31 - 1)
    return [mavlink.MAVLink_named_value_int_message(_ms(view), LOG_LOST_NAME.encode(), lost_kb)]


DEBUG_NAMES = ("S_Z", "S_RLL", "S_PIT", "S_YAW")
FTC_NAMES = ("FTC_E1", "FTC_E2", "FTC_E3", "FTC_E4", "FTC_DET", "FTC_MOT")
"""NAMED_VALUE_FLOAT names of the fault estimate: η of motors 1..4, detected, motor."""
FTC_SLOTS = (*(FO_EFFECTIVENESS + i for i in range(4)), FO_DETECTED, FO_MOTOR)
"""The ``core.ftc.FO_*`` slot of each of FTC_NAMES."""


def named_value_float_message(view: VehicleView) -> list[Message]:
    """NAMED_VALUE_FLOAT: sliding surfaces per channel, tick jitter and overruns, then the
    fault estimate (FTC_NAMES)."""
    surfaces = view.control[O_DIAGNOSTICS : O_DIAGNOSTICS + 4]
    values = [*zip(DEBUG_NAMES, surfaces, strict=True)]
    values += [("JITTER_US", float(view.tick_jitter_us)), ("OVERRUNS", float(view.overruns))]
    if view.ftc_output is not None:
        values += [
            (n, float(view.ftc_output[s])) for n, s in zip(FTC_NAMES, FTC_SLOTS, strict=True)
        ]
    return [
        mavlink.MAVLink_named_value_float_message(_ms(view), name.encode(), float(value))
        for name, value in values
    ]


FTC_ARRAY_ID = 3
"""array_id of the "FTC" DEBUG_FLOAT_ARRAY ("SMC" is 1, "FAULTS" 2)."""


def debug_float_array_message(view: VehicleView) -> list[Message]:
    """DEBUG_FLOAT_ARRAY "SMC": s, s_outer, equivalent, switching, integral parts (4 each,
    channels z, φ, θ, ψ), then tick jitter (µs) and overruns; and "FTC": the fault
    estimator's output, element i its slot i (``core.ftc.FO_*``: η1..η4, detected, motor,
    detection time (s; NaN before a detection), speed loss, mode in force)."""
    data = [float(v) for v in view.control[O_DIAGNOSTICS : O_DIAGNOSTICS + 20]]
    data += [float(view.tick_jitter_us), float(view.overruns)]
    data += [0.0] * (58 - len(data))
    messages = [mavlink.MAVLink_debug_float_array_message(view.time_us, b"SMC", 1, data)]
    if view.ftc_output is not None:
        estimate = [float(v) for v in view.ftc_output[:FTC_OUTPUT_SIZE]]
        estimate += [0.0] * (58 - len(estimate))
        messages.append(
            mavlink.MAVLink_debug_float_array_message(view.time_us, b"FTC", FTC_ARRAY_ID, estimate)
        )
    return messages


FAULT_STREAM = -350
"""Stream key of the "FAULTS" DEBUG_FLOAT_ARRAY (array_id 2), on at 1 Hz; negative so that it
never collides with a message id (SET_MESSAGE_INTERVAL 350 controls the "SMC" and "FTC"
arrays)."""


FAULT_ARRAY_INJECTED = 9
"""Index in the "FAULTS" array of motor 1's switched-off-by-command flag (motors 1-4 follow)."""


def fault_array_message(view: VehicleView) -> list[Message]:
    """DEBUG_FLOAT_ARRAY "FAULTS": active speed loss (motors 1-4), thrust loss (1-4), supply
    drop, as the plant applies them; then, from FAULT_ARRAY_INJECTED, 1 for each motor (1-4)
    switched off by MAV_CMD_INJECT_FAILURE (run-time state, which a restart clears), 0
    otherwise: the source of a speed loss of 1 that no FLT_* parameter explains."""
    active = view.active_faults if view.active_faults is not None else np.zeros(9)
    data = [float(v) for v in active]
    data += [1.0 if motor in view.injected_off else 0.0 for motor in range(1, 5)]
    data += [0.0] * (58 - len(data))
    return [mavlink.MAVLink_debug_float_array_message(view.time_us, b"FAULTS", 2, data)]


BUILDERS: dict[int, Builder] = {
    FAULT_STREAM: fault_array_message,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status_message,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude_message,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned_message,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int_message,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int_message,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud_message,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw_message,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position_message,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state_message,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status_message,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: named_value_float_message,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT: named_value_int_message,
    mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: debug_float_array_message,
}
"""Every message the vehicle can stream, by id."""

DEFAULT_RATES_HZ: dict[int, float] = {
    FAULT_STREAM: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 4.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 0.0,  # controller internals: off until requested
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT: 1.0,  # LOG_LOSTKB
    mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: 0.0,
}

DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    ),
}
"""REQUEST_DATA_STREAM groups, as ArduCopter maps them onto messages."""


STREAM_MESSAGES_PER_TICK = 4
"""Streamed messages a link gets in one tick at most: 1600 a second at 400 Hz, four messages at
the loop's rate (the controller's internals, attitude, position and motors every tick), while
the default streams need one every few ticks. A message costs 30-120 µs to build and send
(the position messages convert frames), so a link asking for every stream every tick (a
flood's REQUEST_DATA_STREAM) costs a few hundred µs of the tick, not a millisecond."""


class StreamScheduler:
    """Which streamed messages are due at a vehicle time; intervals in µs (0 = off)."""

    def __init__(self) -> None:
        self.intervals_us: dict[int, int] = {}
        self._next_us: dict[int, int] = {}
        self._earliest_us = 0
        """No stream is due before this vehicle time: most ticks end the check here."""
        self._sent_at: dict[int, int] = {}
        """The order in which each message was last sent (ties of the cap go to the oldest)."""
        self._sends = 0
        self.deferred = 0
        """Due messages held back a tick because STREAM_MESSAGES_PER_TICK others went first:
        a few a second at the default rates (they meet at whole seconds), most of a tick's due
        messages for a link that asks for every stream every tick."""
        for message_id, rate in DEFAULT_RATES_HZ.items():
            self.set_rate(message_id, rate)

    def set_interval(self, message_id: int, interval_us: int, now_us: int = 0) -> None:
        """Stream ``message_id`` every ``interval_us`` (0 stops it)."""
        self.intervals_us[message_id] = max(0, interval_us)
        self._next_us[message_id] = now_us
        self._earliest_us = min(self._earliest_us, now_us)

    def set_rate(self, message_id: int, rate_hz: float, now_us: int = 0) -> None:
        """Stream ``message_id`` at ``rate_hz`` (0 stops it)."""
        interval = round(1e6 / rate_hz) if rate_hz > 0 else 0
        self.set_interval(message_id, interval, now_us)

    def reset(self, message_id: int, now_us: int = 0) -> None:
        """Back to the default rate."""
        self.set_rate(message_id, DEFAULT_RATES_HZ.get(message_id, 0.0), now_us)

    def due(self, now_us: int) -> list[int]:
        """Message ids due at ``now_us``, at most STREAM_MESSAGES_PER_TICK of them, the longest
        waiting first; each is then scheduled one interval later. One that does not fit stays
        due for the next tick (counted in ``deferred``); a message is never sent in a burst to
        make up for periods it missed."""
        if now_us < self._earliest_us:
            return []
        due = [
            message_id
            for message_id, interval in self.intervals_us.items()
            if interval > 0 and now_us >= self._next_us[message_id]
        ]
        if len(due) > STREAM_MESSAGES_PER_TICK:
            # The default rates meet at whole seconds, and a link may ask for every stream
            # every tick: the longest waiting go now, the rest next tick; of those due at the
            # same time, the one sent longest ago.
            due.sort(key=lambda m: (self._next_us[m], self._sent_at.get(m, -1)))
            self.deferred += len(due) - STREAM_MESSAGES_PER_TICK
            del due[STREAM_MESSAGES_PER_TICK:]
        for message_id in due:
            self._sends += 1
            self._sent_at[message_id] = self._sends
            next_us = self._next_us[message_id] + self.intervals_us[message_id]
            # Catch up without bursts after a pause: never schedule in the past.
            self._next_us[message_id] = max(next_us, now_us)
        waiting = [self._next_us[i] for i, interval in self.intervals_us.items() if interval > 0]
        self._earliest_us = min(waiting) if waiting else now_us + 1_000_000
        return due


class LinkStreams:
    """One :class:`StreamScheduler` per link, created at the default rates when first needed."""

    def __init__(self) -> None:
        self._by_peer: dict[Peer, StreamScheduler] = {}
        self._deferred_gone = 0

    @property
    def deferred(self) -> int:
        """Stream messages held back a tick because their link's tick was full, all links."""
        return self._deferred_gone + sum(s.deferred for s in self._by_peer.values())

    def of(self, peer: Peer) -> StreamScheduler:
        """The rates of ``peer``'s link."""
        scheduler = self._by_peer.get(peer)
        if scheduler is None:
            scheduler = self._by_peer[peer] = StreamScheduler()
        return scheduler

    def due(self, peers: Iterable[Peer], now_us: int) -> dict[int, list[Peer]]:
        """For each message id due at ``now_us`` on any of ``peers``, the peers it is due on.

        Each message is then built once and sent to all of them. Links that are gone are
        forgotten here, so a ground station that reconnects starts at the defaults again.
        """
        due: dict[int, list[Peer]] = {}
        for peer in peers:
            for message_id in self.of(peer).due(now_us):
                due.setdefault(message_id, []).append(peer)
        if any(not known.connected for known in self._by_peer):
            self._deferred_gone += sum(
                s.deferred for p, s in self._by_peer.items() if not p.connected
            )
            self._by_peer = {p: s for p, s in self._by_peer.items() if p.connected}
        return due
