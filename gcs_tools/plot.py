"""PNG figures of a flight, like the paper's Figs 7-12: the drawing half of ``gcs plot``.

What it is for: :func:`plot_log` reads any flight record (``gcs_tools.traces``: DataFlash
``.bin``, run file ``.npz``, ``.tlog``) and writes these figures, each only if the record
carries its data:

- ``path``: the path against its reference in 3-D and seen from above (Figs 11-12, top);
- ``states``: z, φ, θ, ψ against their references (Figs 11-12);
- ``controls``: U1..U4 and the rotor speeds Ω1..Ω4, commanded and delivered (Figs 9-10);
- ``phase``: the phase plane e against ė of each controlled variable (Figs 7-8: the first 50
  samples as open discs, the last as a cross);
- ``surface``: each channel's sliding variable s against its derivative ṡ;
- ``ftc``: the fault estimator's effectiveness η of each motor against the truth of the
  plant's fault records (a DataFlash log's FLT, a tlog's "FAULTS" array), for the
  estimate's error and its time to detect.

Fault onsets are marked on every time axis (dashed red lines, labelled) and on the path
(where the vehicle was); the estimator's detections as dash-dotted purple lines; mode
changes as dotted grey lines. Figures are drawn with
matplotlib's Agg canvas through ``matplotlib.figure.Figure`` (no pyplot, no global state, no
display), so plotting works headless and from threads.

Must not import: ``firmware_sim`` beyond ``core`` and ``wire``; pyplot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from gcs_tools.errors import GcsUsageError
from gcs_tools.traces import CHANNELS, FloatArray, Series, Trace, read_trace

DPI = 100
FAULT_COLOUR = "tab:red"
MODE_COLOUR = "0.55"
DETECTION_COLOUR = "tab:purple"
EVENT_STYLES: dict[str, tuple[str, str]] = {
    "fault": (FAULT_COLOUR, "--"),
    "detection": (DETECTION_COLOUR, "-."),
    "mode": (MODE_COLOUR, ":"),
}
"""Colour and line style of each kind of event on a time axis."""
REFERENCE_STYLE: dict[str, Any] = {"color": "tab:orange", "linestyle": "--", "linewidth": 1.2}
ACTUAL_STYLE: dict[str, Any] = {"color": "tab:blue", "linewidth": 1.2}
LABEL_BOX: dict[str, Any] = {"facecolor": "white", "alpha": 0.75, "edgecolor": "none", "pad": 1}
PHASE_FIRST = 50
"""The paper's Figs 7-8 mark the first 50 points of the portrait as open discs."""
ANGLE_UNIT = "rad"
TIME_LABEL = "vehicle time (s)"
"""Every source stamps in vehicle time (simulated in lockstep): a run file from its first
tick, an onboard log and a tlog from the vehicle's boot."""
CONTROL_UNITS = ("U1 (N)", "U2 (N)", "U3 (N)", "U4 (N·m)")


def _title(trace: Trace, what: str) -> str:
    controller = f", {trace.controller} SMC" if trace.controller else ""
    faults = trace.faults()
    told = "; ".join(f"{e.text} at {e.time_s:.1f} s" for e in faults[:4])
    more = f" (+{len(faults) - 4})" if len(faults) > 4 else ""
    return f"{what}: {trace.source}{controller}" + (f"\nfaults: {told}{more}" if told else "")


def _mark_events(axes: Axes, trace: Trace, label: bool) -> None:
    """Fault onsets and mode changes as vertical lines on a time axis; labels on top."""
    for event in trace.events:
        colour, style = EVENT_STYLES.get(event.kind, EVENT_STYLES["mode"])
        axes.axvline(event.time_s, color=colour, linestyle=style, linewidth=1.0)
        if label:
            axes.annotate(
                event.text,
                xy=(event.time_s, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(2, -2),
                textcoords="offset points",
                rotation=90,
                va="top",
                fontsize=7,
                color=colour,
                bbox=LABEL_BOX,  # legible over the curves
            )


def _time_plot(
    axes: Axes,
    trace: Trace,
    actual: Series | None,
    reference: Series | None,
    column: int,
    ylabel: str,
    label_events: bool,
    scale: float = 1.0,
) -> None:
    if reference is not None:
        axes.plot(
            reference.time_s, reference.column(column) * scale, label="reference", **REFERENCE_STYLE
        )
    if actual is not None:
        axes.plot(actual.time_s, actual.column(column) * scale, label="actual", **ACTUAL_STYLE)
    axes.set_ylabel(ylabel)
    axes.grid(True, alpha=0.3)
    _mark_events(axes, trace, label_events)


# --- the figures ------------------------------------------------------------------------------


def path_figure(trace: Trace) -> Figure | None:
    """The path against its reference: 3-D and top view."""
    position = trace.position
    if position is None:
        return None
    reference = trace.position_reference
    figure = Figure(figsize=(13, 6), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Path"), fontsize=10)
    space = figure.add_subplot(1, 2, 1, projection="3d")
    top = figure.add_subplot(1, 2, 2)
    if reference is not None:
        space.plot(*(reference.column(i) for i in range(3)), label="reference", **REFERENCE_STYLE)
        top.plot(reference.column(0), reference.column(1), label="reference", **REFERENCE_STYLE)
    space.plot(*(position.column(i) for i in range(3)), label="actual", **ACTUAL_STYLE)
    top.plot(position.column(0), position.column(1), label="actual", **ACTUAL_STYLE)
    for event in trace.faults():
        x, y, z = position.at(event.time_s)
        space.scatter([x], [y], [z], color=FAULT_COLOUR, marker="x", s=50)
        top.scatter([x], [y], color=FAULT_COLOUR, marker="x", s=50, zorder=3)
        top.annotate(
            event.text, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8,
            color=FAULT_COLOUR,
        )  # fmt: skip
    space.set_xlabel("x (m)")
    space.set_ylabel("y (m)")
    space.set_zlabel("z (m)")
    space.set_title("3-D", fontsize=9)
    space.legend(fontsize=8, loc="upper left")
    top.set_xlabel("x (m, North)")
    top.set_ylabel("y (m, West)")
    top.set_title("top view (x-y)", fontsize=9)
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(fontsize=8)
    return figure


def states_figure(trace: Trace) -> Figure | None:
    """z, φ, θ, ψ against their references."""
    if trace.position is None and trace.attitude is None:
        return None
    figure = Figure(figsize=(11, 9), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Height and attitude"), fontsize=10)
    axes = figure.subplots(4, 1, sharex=True)
    _time_plot(axes[0], trace, trace.position, trace.position_reference, 2, "z (m)", True)
    for row, name in enumerate(("φ", "θ", "ψ"), start=1):
        _time_plot(
            axes[row], trace, trace.attitude, trace.attitude_reference, row - 1,
            f"{name} ({ANGLE_UNIT})", False,
        )  # fmt: skip
    axes[0].legend(fontsize=8, loc="lower right")
    axes[-1].set_xlabel(TIME_LABEL)
    figure.align_ylabels(axes)
    return figure


def controls_figure(trace: Trace) -> Figure | None:
    """U1..U4 (left) and rotor speeds (right), commanded and delivered."""
    if trace.controls is None and trace.motor_commanded is None:
        return None
    figure = Figure(figsize=(13, 9), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Control signals and rotor speeds"), fontsize=10)
    axes = figure.subplots(4, 2, sharex=True)
    for row in range(4):
        left, right = axes[row, 0], axes[row, 1]
        if trace.controls is not None:
            left.plot(trace.controls.time_s, trace.controls.column(row), **ACTUAL_STYLE)
        left.set_ylabel(CONTROL_UNITS[row])
        left.grid(True, alpha=0.3)
        _mark_events(left, trace, row == 0)
        if trace.motor_commanded is not None:
            right.plot(
                trace.motor_commanded.time_s, trace.motor_commanded.column(row),
                label="commanded", **ACTUAL_STYLE,
            )  # fmt: skip
        if trace.motor_delivered is not None:
            right.plot(
                trace.motor_delivered.time_s, trace.motor_delivered.column(row),
                label="delivered", color="tab:green", linewidth=1.0, alpha=0.8,
            )  # fmt: skip
        right.set_ylabel(f"Ω{row + 1} (rad/s)")
        right.grid(True, alpha=0.3)
        _mark_events(right, trace, row == 0)
    if trace.motor_commanded is not None or trace.motor_delivered is not None:
        axes[0, 1].legend(fontsize=8, loc="lower right")
    axes[-1, 0].set_xlabel(TIME_LABEL)
    axes[-1, 1].set_xlabel(TIME_LABEL)
    axes[0, 0].set_title("control signals", fontsize=9)
    axes[0, 1].set_title("rotor speeds", fontsize=9)
    return figure


def _portrait(axes: Axes, x: FloatArray, y: FloatArray, xlabel: str, ylabel: str) -> None:
    """One phase portrait as in Figs 7-8: the curve, the first points as open discs, the
    final point as a cross, the origin's axes."""
    axes.axhline(0.0, color="0.6", linewidth=0.8)
    axes.axvline(0.0, color="0.6", linewidth=0.8)
    axes.plot(x, y, color="tab:blue", linewidth=0.9)
    first = slice(0, PHASE_FIRST)
    axes.scatter(
        x[first], y[first], facecolors="none", edgecolors="tab:blue", s=18,
        label=f"first {PHASE_FIRST} points",
    )  # fmt: skip
    axes.scatter(x[-1:], y[-1:], color="black", marker="x", s=60, zorder=3, label="final point")
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    axes.xaxis.set_major_locator(MaxNLocator(5))  # small errors have long tick labels
    axes.grid(True, alpha=0.3)


def phase_figure(trace: Trace) -> Figure | None:
    """e against ė for z, φ, θ, ψ (Figs 7-8)."""
    errors, rates = trace.errors, trace.error_rates
    if errors is None or rates is None:
        return None
    figure = Figure(figsize=(11, 9), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Phase plane e-ė"), fontsize=10)
    axes = figure.subplots(2, 2)
    for channel, name in enumerate(CHANNELS):
        _portrait(
            axes.flat[channel], errors.column(channel), rates.column(channel),
            f"e_{name}", f"ė_{name}",
        )  # fmt: skip
        axes.flat[channel].set_title(name, fontsize=9)
    axes.flat[0].legend(fontsize=8)
    return figure


def surface_figure(trace: Trace) -> Figure | None:
    """Each channel's sliding variable s against ṡ (its derivative, by central differences)."""
    surfaces = trace.surfaces
    if surfaces is None or len(surfaces.time_s) < 3:
        return None
    figure = Figure(figsize=(11, 9), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Sliding variables s-ṡ"), fontsize=10)
    axes = figure.subplots(2, 2)
    for channel, name in enumerate(CHANNELS):
        s = surfaces.column(channel)
        rate = np.gradient(s, surfaces.time_s)
        _portrait(axes.flat[channel], s, rate, f"s_{name}", f"ṡ_{name}")
        axes.flat[channel].set_title(name, fontsize=9)
    axes.flat[0].legend(fontsize=8)
    return figure


def ftc_figure(trace: Trace) -> Figure | None:
    """η1..η4 estimated against the plant's truth, one axis per motor (the truth drawn over
    the estimate, dashed: a good estimate would hide it otherwise)."""
    estimate = trace.effectiveness
    if estimate is None:
        return None
    truth = trace.effectiveness_truth
    figure = Figure(figsize=(11, 9), dpi=DPI, layout="constrained")
    figure.suptitle(_title(trace, "Fault estimate: thrust effectiveness η"), fontsize=10)
    axes = figure.subplots(4, 1, sharex=True)
    for motor in range(4):
        ax = axes[motor]
        ax.plot(estimate.time_s, estimate.column(motor), label="estimate", **ACTUAL_STYLE)
        if truth is not None:
            ax.plot(truth.time_s, truth.column(motor), label="truth (plant)", **REFERENCE_STYLE)
        ax.set_ylabel(f"η{motor + 1}")
        ax.set_ylim(-0.05, 1.1)
        ax.grid(True, alpha=0.3)
        _mark_events(ax, trace, motor == 0)
    axes[0].legend(fontsize=8, loc="lower left")
    axes[-1].set_xlabel(TIME_LABEL)
    figure.align_ylabels(axes)
    return figure


FIGURES: dict[str, Callable[[Trace], Figure | None]] = {
    "path": path_figure,
    "states": states_figure,
    "controls": controls_figure,
    "phase": phase_figure,
    "surface": surface_figure,
    "ftc": ftc_figure,
}
"""Every figure by name, in the order they are written."""


def plot_trace(trace: Trace, directory: Path, stem: str, names: Sequence[str] | None) -> list[Path]:
    """Write the figures ``names`` (default: every one the trace has data for) of ``trace`` as
    ``directory/<stem>-<name>.png``; return the paths written. A figure asked for by name whose
    data the trace lacks raises GcsUsageError naming what is missing."""
    wanted = list(FIGURES) if names is None else list(dict.fromkeys(names))
    unknown = [name for name in wanted if name not in FIGURES]
    if unknown:
        raise GcsUsageError(
            f"figure {', '.join(unknown)} unknown; figures are {', '.join(FIGURES)}"
        )
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name in wanted:
        figure = FIGURES[name](trace)
        if figure is None:
            if names is not None:
                raise GcsUsageError(f"{trace.source} has no data for the {name} figure")
            continue
        path = directory / f"{stem}-{name}.png"
        figure.savefig(path)
        written.append(path)
    return written


def plot_log(path: Path, directory: Path, names: Sequence[str] | None = None) -> list[Path]:
    """Read ``path`` (``.bin``, ``.npz``, ``.tlog``) and write its figures into ``directory``
    (see :func:`plot_trace`)."""
    return plot_trace(read_trace(path), directory, path.stem, names)
