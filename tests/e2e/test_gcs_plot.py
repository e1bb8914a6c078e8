"""``gcs plot`` of real flights: every figure of a lockstep run file (a short helix with a
motor fault), written as a PNG that is not blank and shows the data; and the onboard log of
the same flight reads into the same trace as its run file (both sources, one plotting path).

"Not blank" is measured on the pixels: the image varies, enough of it is not background,
and the colours the figures draw with are there (the flight in blue, the reference in
orange, fault onsets in red), so an empty axes frame would fail.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image

from gcs_tools.traces import read_trace
from tests.support import Processes, expect, gcs, run_firmware

RUN_FIGURES = ("path", "states", "controls", "phase", "surface", "ftc")
"""What a run file and an onboard log both carry (ftc: the fault estimate and its truth)."""
BLUE = (0x1F, 0x77, 0xB4)
ORANGE = (0xFF, 0x7F, 0x0E)
RED = (0xD6, 0x27, 0x28)
MIN_INK = 0.03
"""Fraction of pixels not background that a figure with data has at least (axes, ticks and
labels alone make about 1-2 %)."""
MIN_COLOUR_PIXELS = 200


def colour_pixels(pixels: np.ndarray, colour: tuple[int, int, int]) -> int:
    """Pixels within a small distance of ``colour`` (anti-aliasing blurs line edges)."""
    rgb = pixels[..., :3] * 255.0
    distance = np.abs(rgb - np.asarray(colour, dtype=float)).max(axis=-1)
    return int((distance < 30).sum())


def check_png(path: Path, reference: bool, faults: bool) -> None:
    assert path.is_file(), f"{path} was not written"
    pixels = image.imread(path)
    ink = float((pixels[..., :3].min(axis=-1) < 0.9).mean())
    assert pixels.std() > 0.05, f"{path.name}: pixel std {pixels.std():.3f}, looks blank"
    assert ink > MIN_INK, f"{path.name}: {ink:.1%} of pixels drawn, fewer than {MIN_INK:.0%}"
    assert colour_pixels(pixels, BLUE) > MIN_COLOUR_PIXELS, f"{path.name}: no flight drawn"
    if reference:
        assert colour_pixels(pixels, ORANGE) > MIN_COLOUR_PIXELS, f"{path.name}: no reference"
    if faults:
        assert colour_pixels(pixels, RED) > 50, f"{path.name}: no fault onset marked"


@pytest.fixture(scope="module")
def run_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12 s helix (cascaded SMC) with motor 2 losing 40 % of its speed at 6 s; its onboard
    log in ``logs/`` beside the run file."""
    out = tmp_path_factory.mktemp("run") / "helix.npz"
    processes = Processes()
    try:
        result = run_firmware(
            processes,
            ["--lockstep", "--trajectory", "helix", "--duration", "12", "--fault",
             "motor2:speed:0.4@6", "--out", str(out), "--log-dir", str(out.parent / "logs"),
             "--plant", "inproc"],
        )  # fmt: skip
    finally:
        processes.stop_all()
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    return out


def test_every_figure_of_a_run_file(run_file: Path, tmp_path: Path) -> None:
    result = gcs("plot", str(run_file), "--out", str(tmp_path))
    expect(result, 0)
    written = [Path(line) for line in result.stdout.split()]
    assert [p.name for p in written] == [f"helix-{name}.png" for name in RUN_FIGURES]
    for path in written:
        name = path.stem.removeprefix("helix-")
        check_png(
            path,
            reference=name in ("path", "states", "ftc"),  # ftc: the truth, as a reference
            faults=name in ("path", "states", "controls", "ftc"),
        )


def test_one_figure_by_name_and_bad_input_named(run_file: Path, tmp_path: Path) -> None:
    one = gcs("plot", str(run_file), "--out", str(tmp_path), "--figure", "phase")
    expect(one, 0)
    assert one.stdout.split() == [str(tmp_path / "helix-phase.png")]
    as_json = gcs("plot", str(run_file), "--out", str(tmp_path), "--figure", "phase", "--json")
    expect(as_json, 0)
    assert json.loads(as_json.stdout) == [str(tmp_path / "helix-phase.png")], as_json.stdout
    unknown = gcs("plot", str(run_file), "--out", str(tmp_path), "--figure", "bode")
    expect(unknown, 2)
    assert "bode" in unknown.stderr and "path" in unknown.stderr, unknown.stderr
    missing = gcs("plot", str(tmp_path / "nothing.bin"))
    expect(missing, 2)
    assert "nothing.bin" in missing.stderr, missing.stderr
    text = tmp_path / "notes.csv"
    text.write_text("1,2,3\n")
    wrong = gcs("plot", str(text))
    expect(wrong, 2)
    assert ".csv" in wrong.stderr, wrong.stderr
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip")
    unreadable = gcs("plot", str(broken))
    expect(unreadable, 1)
    assert "broken.npz" in unreadable.stderr, unreadable.stderr


def test_the_onboard_log_and_the_run_file_give_the_same_trace(run_file: Path) -> None:
    [log] = (run_file.parent / "logs").glob("*.BIN")
    from_log, from_run = read_trace(log), read_trace(run_file)
    for name in ("position", "position_reference", "attitude", "attitude_reference",
                 "controls", "motor_commanded", "motor_delivered", "errors", "error_rates",
                 "surfaces"):  # fmt: skip
        logged, recorded = getattr(from_log, name), getattr(from_run, name)
        assert logged is not None and recorded is not None, name
        np.testing.assert_array_equal(logged.time_s, recorded.time_s, err_msg=name)
        # The log stores float32: the same numbers to float32 rounding.
        np.testing.assert_allclose(logged.values, recorded.values, rtol=1e-6, atol=1e-6,
                                   err_msg=name)  # fmt: skip
    assert [(e.time_s, e.text) for e in from_log.faults()] == [(6.0, "motor2 speed 40%")]
    assert [(e.time_s, e.text) for e in from_run.faults()] == [(6.0, "motor2 speed 40%")]
    # A scripted flight (no ground-station link) still names its mode, for the log viewers.
    assert [(e.time_s, e.text) for e in from_log.events if e.kind == "mode"] == [(0.0, "GUIDED")]
