"""A firmware and its plant-sim child over the Unix-domain socket the firmware listens on
(``firmware_sim.autopilot.main._plant_socket``): the flight, and the folder gone after it."""

import re
import subprocess
from pathlib import Path

import pytest

from firmware_sim.testing import fresh_command

pytestmark = pytest.mark.protocol


def test_a_plant_child_on_a_port_0_listener_flies_over_the_socket_and_its_folder_goes(
    short_temporary: Path,
) -> None:
    # Port 0 is no endpoint a child could be told: the flight ends only if the plant came in
    # through the socket. The firmware's TMPDIR puts the socket's folder where the test can
    # look.
    flight = ["--lockstep", "--trajectory", "hover", "--duration", "0.5", "--mavlink", "none",
              "--log-dir", "none", "--zenoh-listen", "tcp/127.0.0.1:0"]  # fmt: skip
    finished = subprocess.run(
        [*fresh_command("firmware-sim"), *flight],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert finished.returncode == 0, finished.stderr
    assert "flew 0.5 s (200 ticks at 400 Hz)" in finished.stdout, finished.stdout
    # The loop timed its ticks after the first (which waited for the plant to come up).
    spread = re.search(r"tick wall time: p50 (\d+) µs, p99 (\d+) µs, max (\d+) µs", finished.stdout)
    assert spread is not None, finished.stdout
    p50, p99, most = (int(value) for value in spread.groups())
    assert 0 < p50 <= p99 <= most, spread.group(0)
    assert list(short_temporary.iterdir()) == []
