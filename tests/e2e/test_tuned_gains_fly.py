"""The tuner's result flies as reported: ``gcs tune`` writes a ``.parm``, ``firmware-sim``
(its plant in process, over zenoh, in lockstep) flies the step test with that file, and the
fitness of the flight (eqs 24-25 from the run file's metrics) equals the one in the tuner's
report to 1e-9: same kernels, same float32-rounded gains, same ticks. The firmware's
``attitude-step`` trajectory is the simultaneous step of Fig. 6, so the tuner runs with
``--steps simultaneous``. The regular SMC is tuned under the paper's motor-1 fault of section
5.2 and flown with it; the cascaded SMC fault-free (under that fault the cascaded search rarely
finds a set that flies the height step; when none flies, ``gcs tune`` exits 4).
"""

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.core.fitness import fitness_from_metrics
from firmware_sim.core.smc import CHANNELS
from tests.support import Processes, expect, gcs, run_firmware

pytestmark = pytest.mark.e2e

FAULT = "motor1:speed:0.3"
DURATION_S = 1.0
LOOP_RATE_HZ = 400


@pytest.mark.parametrize(("controller", "faults"), [("regular", [FAULT]), ("cascaded", [])])
def test_the_tuned_parm_flies_the_reported_fitness(
    processes: Processes, tmp_path: Path, controller: str, faults: list[str]
) -> None:
    parm, report = tmp_path / "tuned.parm", tmp_path / "tuned.json"
    fault_options = [option for spec in faults for option in ("--fault", spec)]
    tuned = gcs(
        "tune", "--controller", controller, "--seed", "5", *fault_options,
        "--steps", "simultaneous", "--duration", str(DURATION_S), "--generations", "4",
        "--esa", "prey_population=16", "--out", str(parm), "--report", str(report), "--quiet",
    )  # fmt: skip
    expect(tuned, 0)
    reported = json.loads(report.read_text())
    assert reported["seed"] == 5 and reported["options"]["controller"] == controller
    assert [f["magnitude"] for f in reported["options"]["faults"]] == [0.3] * len(faults)
    assert reported["upright"] is True and reported["total_fitness"] > 25.0, reported["fitness"]
    expected = np.array([reported["fitness"][c] for c in CHANNELS])

    run = tmp_path / "run.npz"
    flown = run_firmware(
        processes,
        [
            "--lockstep", "--trajectory", "attitude-step", "--duration", str(DURATION_S),
            "--params-file", str(parm), *fault_options, "--out", str(run), "--plant", "inproc",
        ],
    )  # fmt: skip
    assert flown.returncode == 0, flown.stderr
    with np.load(run) as data:
        metrics = data["metrics"]
        metadata = json.loads(str(data["metadata"]))
    assert metadata["parameters"]["SMC_TYPE"] == (0 if controller == "regular" else 1)
    measured = fitness_from_metrics(metrics, round(DURATION_S * LOOP_RATE_HZ))
    np.testing.assert_allclose(measured, expected, rtol=0.0, atol=1e-9)
