"""MAVProxy on a swarm's shared ground-station port (``--master=udpin:127.0.0.1:P``, the
port ``firmware-sim --count N`` sends to from every instance) sees every vehicle, and
``vehicle K`` switches to system K: a parameter fetch after it is answered by that vehicle,
each with its own SYSID_THISMAV."""

import re
from pathlib import Path

from firmware_sim.testing import SwarmFactory
from tests.mavproxy_client import MavProxy
from tests.support import NO_LOGS, Processes

COUNT = 2


def test_mavproxy_on_the_shared_port_lists_and_switches_vehicles(
    swarm: SwarmFactory, processes: Processes, tmp_path: Path
) -> None:
    two = swarm(COUNT, ["--lockstep", *NO_LOGS])
    for instance in range(COUNT):  # both are up before MAVProxy listens
        assert two.vehicle(instance).link.target_system == instance + 1
    mavproxy = MavProxy(processes, two.process.gcs_udp_url, tmp_path / "mavproxy", "param")
    try:
        for system_id in range(1, COUNT + 1):
            mavproxy.read_to = 0  # the vehicles are detected in either order
            mavproxy.wait_printed(
                rf"Detected vehicle {system_id}:1 on link", f"vehicle {system_id} detected"
            )
        for system_id in (2, 1):
            mavproxy.send(f"vehicle {system_id}")
            mavproxy.wait_printed(rf"Set vehicle {system_id} \(link 1\)", f"vehicle {system_id}")
            mavproxy.send("param fetch SYSID_THISMAV")
            # The answer may follow MAVProxy's prompt on its line ("LOITER> SYSID_THISMAV
            # = 1.0000000"), as the link lines do (mavproxy_client.LINK_LINE).
            fetched = mavproxy.wait_printed(
                re.compile(r"(?:^|> )SYSID_THISMAV = (\S+)\s*$", re.MULTILINE),
                f"SYSID_THISMAV of vehicle {system_id}",
            )
            assert float(fetched.group(1)) == system_id, (
                f"after 'vehicle {system_id}' the fetch answered SYSID_THISMAV "
                f"{fetched.group(1)}:\n{mavproxy.output[-2000:]}"
            )
    finally:
        mavproxy.stop()
