"""The envelope of ``gcs envelope`` against the firmware (``firmware-sim`` in lockstep, its
plant in process over zenoh), flown at the found magnitude (passes) and 1 % above it (fails),
with the same metrics as the batched search, bit for bit: one code path for flight and
search."""

from pathlib import Path

import numpy as np

from firmware_sim.core.gains import preset
from firmware_sim.core.sim import MT_MAX_POSITION_ERROR
from gcs_tools.envelope import (
    EnvelopeCase,
    GainSet,
    HelixFlight,
    TrackingCriterion,
    compute_envelope,
    fly_case,
    scenario,
)
from tests.support import Processes, first_difference, run_firmware

DURATION_S = 30.0
"""Motor 2 fails at 20 s; a regular SMC that loses it has fallen well before 30 s."""


def firmware_metrics(processes: Processes, tmp_path: Path, name: str, loss: float) -> np.ndarray:
    out = tmp_path / f"{name}.npz"
    result = run_firmware(
        processes,
        [
            "--lockstep", "--trajectory", "helix", "--duration", f"{DURATION_S:g}",
            "--controller", "regular", "--gains", "table2",
            "--fault", f"motor2:speed:{loss!r}@20", "--out", str(out), "--vehicle", name,
            "--plant", "inproc",
        ],
    )  # fmt: skip
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    with np.load(out) as run:
        return np.asarray(run["metrics"])


def test_firmware_agrees_with_the_envelope_at_and_above_the_found_magnitude(
    processes: Processes, tmp_path: Path
) -> None:
    case = EnvelopeCase(GainSet("table2", preset("table2", "regular")), scenario("motor2"), "speed")
    flight = HelixFlight(duration_s=DURATION_S)
    criterion = TrackingCriterion()
    (row,) = compute_envelope([case], flight, criterion).rows
    found = row.result.tolerated
    assert found is not None, f"regular Table 2 fails the helix without a fault: {row}"
    for name, loss, expected in (("at", found, True), ("above", found + 0.01, False)):
        flown = firmware_metrics(processes, tmp_path, name, loss)
        verdict = bool(criterion.passes(flown[None])[0])
        assert verdict is expected, (
            f"firmware at motor-2 loss {loss:.4f} (envelope {found:.4f}): passes {verdict}, "
            f"expected {expected}; max error {flown[MT_MAX_POSITION_ERROR]:.3f} m"
        )
        _, batched = fly_case(case, loss, flight, criterion)
        difference = first_difference({"metrics": flown}, {"metrics": batched}, ["metrics"])
        assert difference is None, f"firmware and batched at loss {loss:.4f}: {difference}"
