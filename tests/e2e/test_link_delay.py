"""``firmware-sim --link-delay-ticks`` / ``--command-delay-ticks`` in lockstep: bit-reproducible,
zero is today's run, and the firmware flies the delay ``core.sim.simulate`` (and so ``gcs
envelope``) flies. Bad values: ``tests/unit/test_link_impairment.py``."""

import re
from pathlib import Path

import numpy as np

from tests.support import Processes, batch_helix, firmware_helix, first_difference, run_firmware

DURATION_S = 10.0
"""The firmware's flight and the batch core's are the same bit for bit however long (the 100 s
helix with both faults, delays and noise, 2026-12-25); 10 s is 4000 ticks of a chattering
SMC, which would have spread any rounding difference to the whole state within 2 s. A delay
line off by one tick differs by hundreds of rad/s within K ticks."""

FIELDS = ("time_us", "state", "setpoint", "control", "plant", "faults", "metrics")


def fly(
    processes: Processes, tmp_path: Path, name: str, delays: list[str], seconds: float = 5.0
) -> dict[str, np.ndarray]:
    options = ["--gains", "table2", *delays]
    run = firmware_helix(processes, tmp_path, name, options, seconds)
    return {field: run[field] for field in FIELDS}


def test_delayed_lockstep_runs_are_bit_reproducible_and_zero_is_the_undelayed_run(
    processes: Processes, tmp_path: Path
) -> None:
    undelayed = fly(processes, tmp_path, "plain", [])
    zero = fly(processes, tmp_path, "zero", ["--link-delay-ticks", "0"])
    difference = first_difference(undelayed, zero, FIELDS)
    assert difference is None, difference
    three = ["--link-delay-ticks", "3", "--command-delay-ticks", "3"]
    first = fly(processes, tmp_path, "first", three)
    second = fly(processes, tmp_path, "second", three)
    difference = first_difference(first, second, FIELDS)
    assert difference is None, difference
    moved = float(np.abs(first["state"] - undelayed["state"]).max())
    assert moved > 1e-3, f"3 + 3 ticks of delay moved the flight by only {moved:.2e}"


def test_the_firmware_flies_the_delay_the_batch_simulation_flies(
    processes: Processes, tmp_path: Path
) -> None:
    state_delay, command_delay = 3, 2
    flown = fly(
        processes,
        tmp_path,
        "delayed",
        ["--link-delay-ticks", str(state_delay), "--command-delay-ticks", str(command_delay)],
        seconds=DURATION_S,
    )
    batched = batch_helix(DURATION_S, (), state_delay, command_delay)
    difference = first_difference(flown, batched, ("state", "setpoint", "control", "plant"))
    assert difference is None, (
        f"firmware and simulate with delays {state_delay}/{command_delay} ticks: {difference}"
    )


def test_a_realtime_flight_through_the_impairment_stage_drops_its_share_of_states(
    processes: Processes,
) -> None:
    """Realtime, both directions impaired: the firmware flies on what the stage releases and
    says what it dropped; the loss fraction is the seeded draw's, within 3 sigma."""
    loss = 0.3
    result = run_firmware(
        processes,
        [
            "--trajectory", "hover", "--duration", "4", "--plant", "inproc", "--vehicle",
            "impaired", "--link-impair", f"delay=5,jitter=2,loss={loss},seed=3,commands=1",
        ],
    )  # fmt: skip
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    counts = re.findall(
        r"link impairment \([^)]*\): (\d+) (states|commands), (\d+) dropped", result.stdout
    )
    assert [kind for _, kind, _ in counts] == ["states", "commands"], result.stdout
    for pushed, kind, dropped in counts:
        total, lost = int(pushed), int(dropped)
        assert total > 1000, f"only {total} {kind} passed the stage in 4 s at 400 Hz"
        sigma = (loss * (1 - loss) / total) ** 0.5
        assert abs(lost / total - loss) <= 3 * sigma, (
            f"{lost} of {total} {kind} dropped ({lost / total:.3f}), expected {loss} ± "
            f"{3 * sigma:.3f}"
        )
