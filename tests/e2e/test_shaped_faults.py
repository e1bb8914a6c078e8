"""Ramp and intermittent faults over the plant link (``wire.records.FaultCommand`` since wire
1.1): ``firmware-sim --fault ...,ramp=R`` / ``...,period=P,on=O`` in lockstep flies what
``core.sim.simulate`` (and so ``gcs envelope``'s ramp and intermittent scenarios) flies: the
plant reports the same fault levels at every tick, and the flight agrees."""

from pathlib import Path

import numpy as np

from tests.support import Processes, batch_helix, firmware_helix, first_difference

DURATION_S = 2.0
"""Four of motor 3's periods, and motor 1's whole ramp."""
FAULTS = ("motor1:speed:0.5@0.5,ramp=1", "motor3:thrust:0.4@0.2512,period=0.5,on=0.2")
"""Motor 3's edges fall between ticks, and the plant's time (sub-steps / its rate) is the same
number in both runs, so both see an edge on the same tick."""


def test_the_firmware_flies_ramp_and_intermittent_faults_as_the_batch_simulation(
    processes: Processes, tmp_path: Path
) -> None:
    options = [
        "--gains",
        "table2",
        *(argument for spec in FAULTS for argument in ("--fault", spec)),
    ]
    flown = firmware_helix(processes, tmp_path, "shaped", options, DURATION_S)

    batched = batch_helix(DURATION_S, FAULTS)
    times = flown["time_us"] / 1e6
    ramp = flown["faults"][:, 0]
    during = (times > 0.6) & (times < 1.4)
    assert np.all((ramp[during] > 0.0) & (ramp[during] < 0.5)), "motor 1's ramp is not a ramp"
    assert np.all(ramp[times > 1.6] == 0.5), "motor 1's ramp did not reach 0.5 after 1.5 s"
    thrust = flown["faults"][:, 4 + 2]
    assert set(np.unique(thrust).tolist()) == {0.0, 0.4}, "motor 3's fault is not on/off"
    switches = int(np.count_nonzero(np.diff(thrust) != 0.0))
    assert switches == 8, (
        f"motor 3 switched {switches} times in 2 s, want 8 (on at 0.2512 s, off 0.2 s "
        "later, every 0.5 s)"
    )
    difference = first_difference(flown, batched, ("faults", "state", "control", "plant"))
    assert difference is None, f"firmware and simulate: {difference}"
