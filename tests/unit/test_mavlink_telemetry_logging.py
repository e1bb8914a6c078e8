"""How telemetry shows the onboard log to a ground station: SYS_STATUS's logging bit (present
and enabled with a log, healthy while it writes) and NAMED_VALUE_INT ``LOG_LOSTKB``."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.interface import VehicleView
from firmware_sim.mavlink.telemetry import (
    DEFAULT_RATES_HZ,
    SENSORS,
    named_value_int_message,
    sys_status_message,
)

pytestmark = pytest.mark.unit

LOGGING = mavlink.MAV_SYS_STATUS_LOGGING


def _view(logging_healthy: bool | None, lost: int = 0) -> VehicleView:
    return VehicleView(
        time_us=3_000_000, state=np.zeros(12), setpoint=np.zeros(10), control=np.zeros(31),
        plant_output=np.zeros(9), armed=True, mode=4, system_status=4, landed=False,
        plant_connected=True, home=(47.0, 8.0, 400.0), home_world=np.zeros(3),
        logging_healthy=logging_healthy, log_lost_bytes=lost,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("logging_healthy", "present", "healthy"),
    [(None, False, False), (True, True, True), (False, True, False)],
)
def test_sys_status_reports_the_log_as_arducopter_does(
    logging_healthy: bool | None, present: bool, healthy: bool
) -> None:
    (status,) = sys_status_message(_view(logging_healthy))
    assert bool(status.onboard_control_sensors_present & LOGGING) == present
    assert bool(status.onboard_control_sensors_enabled & LOGGING) == present
    assert bool(status.onboard_control_sensors_health & LOGGING) == healthy
    assert status.onboard_control_sensors_health & SENSORS == SENSORS, "the sensors stay healthy"


def test_log_lost_kb_counts_kilobytes_and_is_streamed_by_default() -> None:
    assert named_value_int_message(_view(None, 5000)) == [], "no log: no counter"
    (message,) = named_value_int_message(_view(False, 1_234_567))
    assert (message.name, message.value, message.time_boot_ms) == ("LOG_LOSTKB", 1234, 3000)
    (huge,) = named_value_int_message(_view(False, 10**13))
    assert huge.value == 2**31 - 1, "saturates at the int32 maximum"
    assert DEFAULT_RATES_HZ[mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT] == 1.0
