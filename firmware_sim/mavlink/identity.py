"""Who the vehicle says it is: HEARTBEAT and AUTOPILOT_VERSION, ArduCopter-like.

Ground stations pick their behaviour from these: type QUADROTOR and autopilot ARDUPILOTMEGA
make MAVProxy, QGroundControl and MAVSDK treat the emulator as an ArduCopter and use its
custom-mode numbers; the capabilities announce MAVLink 2, MISSION_INT, COMMAND_INT, PARAM_FLOAT
and the C-cast parameter encoding (integers travel as the float of their value).

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.interface import VehicleView

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)


def _version_word(version: str) -> int:
    """major.minor.patch packed as MAVLink wants (major << 24 | minor << 16 | patch << 8),
    release type "official" (255) in the low byte."""
    major, minor, patch = (int(part) for part in version.split(".")[:3])
    return (major << 24) | (minor << 16) | (patch << 8) | 255


def heartbeat_message(view: VehicleView) -> mavlink.MAVLink_message:
    """HEARTBEAT: QUADROTOR, ARDUPILOTMEGA, custom mode, armed bit, MAV_STATE."""
    base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base_mode |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if view.armed:
        base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        view.mode,
        view.system_status,
        3,
    )


def autopilot_version_message(system_id: int, version: str) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION with the capabilities above and the firmware's ``version``."""
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES,
        _version_word(version),
        0,
        0,
        0,
        b"\0" * 8,
        b"\0" * 8,
        b"\0" * 8,
        0,
        0,
        system_id,
    )
