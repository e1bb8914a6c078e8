"""Tracking on an impaired realtime plant link: the paper's helix flown by ``firmware-sim`` in
realtime with ``--link-impair delay=MS,loss=P`` on the received plant states, over a grid of
delays and losses, against the unimpaired flight of the same run.

Each flight: the helix, cascaded SMC, Table 2 gains, ``--duration 60`` (wall seconds), the
plant in its own process (the default, so the states cross a real zenoh link before the
stage), MAVLink off, on a vehicle id of its own (so that no other vehicle on the zenoh
network can answer it). The figures are the firmware's own summary: max and RMS distance from
the reference after t = 10 s, upright, and its loop counters (stale ticks: no fresh state for
``FS_PLANT_TIMEOUT``), with the machine's load average beside each flight. It is a measured
figure on a shared machine, not a pass/fail test: there is no floor, and the unimpaired
flight of the same run is the reference.

    .venv/bin/python -m benchmarks.link_impairment [--seconds 60] [--delays 0,5,10,20]
        [--losses 0,0.1,0.3] [--seed 1] [--realtime-priority P] [--markdown FILE]
"""

import argparse
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

from benchmarks._firmware_run import figures_of, firmware_command

TRACKING = re.compile(
    r"position error after t = [\d.]+ s: max (?P<max_error>[\d.]+|nan|inf) m, "
    r"RMS (?P<rms_error>[\d.]+|nan|inf) m"
)
UPRIGHT = re.compile(r"upright: (?P<upright>yes|NO)")
STAGE = re.compile(r"link impairment \([^)]*\): (?P<states>\d+) states, (?P<dropped>\d+) dropped")


def fly(
    seconds: float, delay_ms: float, loss: float, seed: int, folder: Path, priority: int | None
) -> dict[str, float | str]:
    """One realtime helix flight with the impairment (its parameter file in ``folder``); its
    summary figures and the load."""
    arguments = [
        "--trajectory", "helix", "--duration", f"{seconds:g}", "--controller", "cascaded",
        "--gains", "table2", "--mavlink", "none", "--log-dir", "none", "--wipe-params",
        "--vehicle", f"impair-{os.getpid()}",
        "--params-file", str(folder / "params.parm"),
    ]  # fmt: skip
    if priority is not None:
        arguments += ["--realtime-priority", str(priority)]
    if delay_ms > 0 or loss > 0:
        arguments += ["--link-impair", f"delay={delay_ms:g},loss={loss:g},seed={seed}"]
    load_before = os.getloadavg()[0]
    result = subprocess.run(
        firmware_command(arguments), capture_output=True, text=True, timeout=seconds + 300,
        check=False,
    )  # fmt: skip
    if result.returncode != 0:
        raise RuntimeError(f"firmware-sim exited {result.returncode}:\n{result.stderr}")
    figures: dict[str, float | str] = dict(figures_of(result.stdout))
    for pattern in (TRACKING, STAGE):
        match = pattern.search(result.stdout)
        if match is not None:
            figures.update({k: float(v) for k, v in match.groupdict().items()})
    upright = UPRIGHT.search(result.stdout)
    figures["upright"] = upright.group("upright") if upright else "?"
    figures["load"] = max(load_before, os.getloadavg()[0])
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--delays", default="0,5,10,20", help="ms, comma-separated")
    parser.add_argument("--losses", default="0,0.1,0.3", help="fractions, comma-separated")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--markdown", type=Path, default=None)
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        metavar="P",
        help="firmware-sim --realtime-priority P (SCHED_FIFO for the loop's thread; the plant "
        "keeps the normal scheduler)",
    )
    args = parser.parse_args()
    delays = [float(v) for v in args.delays.split(",")]
    losses = [float(v) for v in args.losses.split(",")]
    lines = [
        "| delay | loss | max error | RMS error | upright | states dropped | stale ticks "
        "| tick p99 error | overruns | load |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    began = time.perf_counter()
    folder = Path(tempfile.mkdtemp(prefix="link-impairment-"))
    for delay_ms in delays:
        for loss in losses:
            f = fly(args.seconds, delay_ms, loss, args.seed, folder, args.realtime_priority)
            dropped = f"{f['dropped']:.0f} of {f['states']:.0f}" if "states" in f else "(no stage)"
            line = (
                f"| {delay_ms:g} ms | {100 * loss:g} % | {f.get('max_error', float('nan')):.3f} m "
                f"| {f.get('rms_error', float('nan')):.3f} m | {f['upright']} | {dropped} "
                f"| {f.get('stale', float('nan')):.0f} | {f.get('p99', float('nan')):.0f} µs "
                f"| {f.get('overruns', float('nan')):.0f} | {f['load']:.2f} |"
            )
            lines.append(line)
            print(line, flush=True)
    table = "\n".join(lines) + "\n"
    print(f"\n{table}\n{len(lines) - 2} flights in {time.perf_counter() - began:.0f} s wall")
    if args.markdown is not None:
        args.markdown.write_text(table, encoding="utf-8")


if __name__ == "__main__":
    main()
