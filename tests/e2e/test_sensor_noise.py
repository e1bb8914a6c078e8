"""Sensor noise in the firmware (SIM_SEED, SIM_NOISE_*; ``core.sensors``), lockstep: a seed
repeats bit for bit, another seed flies another flight, the run file keeps the true state, and
the firmware flies the noise ``core.sim.simulate`` (and so ``gcs envelope --detection
--noise``) flies."""

from pathlib import Path

import numpy as np

from firmware_sim.core.sensors import sensor_noise
from tests.support import REPO_ROOT, Processes, batch_helix, firmware_helix, first_difference

DURATION_S = 10.0
"""As in ``test_link_delay``: the firmware and the batch core fly the same bits."""

NOISE = {
    "SIM_NOISE_POS": 0.02,
    "SIM_NOISE_VEL": 0.03,
    "SIM_NOISE_ATT": 0.004,
    "SIM_NOISE_RATE": 0.006,
}


def fly(processes: Processes, tmp_path: Path, name: str, seed: int) -> dict[str, np.ndarray]:
    parameters = tmp_path / f"{name}.parm"
    lines = (REPO_ROOT / "params" / "table2-cascaded.parm").read_text(encoding="utf-8")
    lines += f"SIM_SEED {seed}\n" + "".join(f"{key} {value}\n" for key, value in NOISE.items())
    parameters.write_text(lines, encoding="utf-8")
    run = firmware_helix(processes, tmp_path, name, ["--params-file", str(parameters)], DURATION_S)
    return {field: run[field] for field in ("state", "control", "plant")}


def test_a_seed_repeats_bit_for_bit_and_the_firmware_flies_the_batch_simulations_noise(
    processes: Processes, tmp_path: Path
) -> None:
    first = fly(processes, tmp_path, "first", seed=3)
    again = fly(processes, tmp_path, "again", seed=3)
    for field in first:
        assert first[field].tobytes() == again[field].tobytes(), f"{field} of seed 3 differs"
    other = fly(processes, tmp_path, "other", seed=4)
    moved = float(np.abs(other["control"] - first["control"]).max())
    assert moved > 1e-3, f"seeds 3 and 4 gave controls within {moved:.1e} of each other"

    batched = batch_helix(DURATION_S, sensor_noise=sensor_noise(3, *NOISE.values()))
    difference = first_difference(first, batched, ("state", "control", "plant"))
    assert difference is None, f"firmware and simulate with noise seed 3: {difference}"
    # The run file holds the plant's state: continuous, not the noisy measurement.
    step = float(np.abs(np.diff(first["state"][:, :3], axis=0)).max())
    assert step < 0.02, f"the recorded position jumped {step:.3f} m in one tick"
