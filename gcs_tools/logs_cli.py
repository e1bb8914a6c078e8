"""The ``gcs logs`` and ``gcs plot`` commands: onboard logs over MAVLink, and their figures.

    gcs logs list [--json]
    gcs logs pull [ID|N-M ...] [--latest] [--all] [--out DIR]
    gcs logs erase
    gcs plot LOG [--out DIR] [--figure NAME ...] [--json]

``logs pull`` downloads into ``--out`` (default: the current directory, as MAVProxy's
``log download`` does) as ``log_<id>_<UTC time>.bin``, with a progress bar on stderr (bytes,
rate, time left), re-requesting lost ranges and resuming an interrupted download of the same
log (``gcs_tools.client.logs``); without ids or ``--all`` it fetches the latest log. A DataFlash log
that ends inside a record (a vehicle killed, or its disk full, while writing it) is reported
with a second line, ``log N: torn tail: the last K bytes ...``, as ``plot`` reports it on
stderr (:func:`log_end_note`): readers leave those bytes out. A file already
complete is not fetched again. ``logs erase`` erases every log and says what the vehicle still
lists. ``plot`` needs no vehicle: it draws a DataFlash ``.BIN``, a lockstep run file
(``.npz``) or a ``.tlog`` (``gcs_tools.plot``) and lists the PNGs it wrote. ``logs list
--json`` and ``plot --json`` print their listing as one JSON list.

Registered in ``gcs_tools.cli`` through :func:`add_parser`: the ``logs`` group is dispatched to
``gcs_tools.vehicle_cli.run`` (which connects and calls :func:`run`), ``plot`` to :func:`plot`.
Exit statuses are the CLI's (0, 1 refused/failed, e.g. a log id the vehicle does not list, 2
usage, 3 timeout). Only prints on the streams it is given.

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire``; at module level
nothing heavier than the standard library (``gcs`` builds its parser from this module, so
``gcs_tools.logs``, which pulls pymavlink, is imported by the functions that use it), and
matplotlib only when plotting (a download should not pay for it).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from gcs_tools.cli_common import Commands, add_group, add_json_flag, input_file, print_json
from gcs_tools.errors import EXIT_OK, GcsUsageError

if TYPE_CHECKING:
    from gcs_tools.client import Vehicle
    from gcs_tools.client.logs import Download, LogEntry, Progress

FIGURE_NAMES = ("path", "states", "controls", "phase", "surface", "ftc")
"""``gcs_tools.plot.FIGURES``, named here so that ``--help`` does not import matplotlib (a unit
test pins the copy)."""
BAR_WIDTH = 30
REDRAW_S = 0.1
"""The bar is redrawn at most this often (a download reports every batch)."""
MB = 1e6


def add_parser(commands: Commands) -> None:
    """Register ``logs`` and ``plot`` under the ``gcs`` subcommands."""
    verbs = add_group(commands, "logs", "list, pull, erase the vehicle's onboard logs")
    listing = verbs.add_parser("list", help="one line per log: id, size in bytes, start time (UTC)")
    add_json_flag(listing)
    pull = verbs.add_parser("pull", help="download logs (default: the latest)")
    pull.add_argument("ids", nargs="*", metavar="ID", help="log ids or ranges N-M")
    choice = pull.add_mutually_exclusive_group()
    choice.add_argument("--latest", action="store_true", help="the newest log (the default)")
    choice.add_argument("--all", action="store_true", help="every log the vehicle lists")
    pull.add_argument(
        "--out",
        type=Path,
        default=Path("."),
        metavar="DIR",
        help="directory to write log_<id>_<time>.bin into (default: the current directory)",
    )
    verbs.add_parser("erase", help="erase every onboard log (LOG_ERASE)")

    plot = commands.add_parser(
        "plot", help="PNG figures of a flight: .BIN log, .npz run file or .tlog (no vehicle)"
    )
    plot.add_argument("log", type=input_file, metavar="LOG", help=".bin, .npz or .tlog")
    plot.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="directory for the PNGs (default: LOG's name without suffix + '-plots' beside it)",
    )
    plot.add_argument(
        "--figure",
        action="append",
        default=None,
        metavar="NAME",
        help=f"only this figure (repeatable): {', '.join(FIGURE_NAMES)}; default every "
        "figure the log has data for",
    )
    add_json_flag(plot, "print the paths of the PNGs written as one JSON list")
    plot.set_defaults(handler="gcs_tools.logs_cli:plot")


def check(args: argparse.Namespace) -> None:
    """Usage errors of ``logs VERB`` found before connecting (GcsUsageError)."""
    if args.verb == "pull":
        from gcs_tools.client import logs

        ids = logs.parse_log_ids(args.ids)
        if ids and (args.latest or args.all):
            raise GcsUsageError("give log ids, or --latest, or --all, not both")


def run(args: argparse.Namespace, vehicle: Vehicle, out: TextIO, err: TextIO) -> None:
    """Do ``logs VERB`` with ``vehicle``; results on ``out``, the progress bar on ``err``."""
    if args.verb == "list":
        entries = vehicle.logs.entries()
        total = sum(entry.size for entry in entries)
        summary = f"{len(entries)} log(s), {total} bytes"
        if args.json:
            print_json([entry_json(entry) for entry in entries], out)
            print(summary, file=err)
            return
        for entry in entries:
            print(f"{entry.id:>5} {entry.size:>12} {entry.when()}", file=out)
        print(summary, file=out)
    elif args.verb == "erase":
        left = vehicle.logs.erase()
        print(
            "logs erased" + (f"; the vehicle still lists {len(left)} log(s)" if left else ""),
            file=out,
        )
    else:
        _pull(args, vehicle, out, err)


def _pull(args: argparse.Namespace, vehicle: Vehicle, out: TextIO, err: TextIO) -> None:
    from gcs_tools.client import logs

    entries = vehicle.logs.entries()
    ids = logs.parse_log_ids(args.ids)
    if args.all:
        wanted = entries
    elif ids:
        wanted = [logs.find_entry(entries, identifier, vehicle.link.url) for identifier in ids]
    else:
        if not entries:
            raise logs.LogNotFoundError(f"{vehicle.link.url} lists no logs")
        wanted = [entries[-1]]
    bar = ProgressBar(err)
    try:
        for entry in wanted:
            try:
                done = vehicle.logs.download(entry, args.out, bar.update)
            except KeyboardInterrupt:
                bar.finish()
                _, part, _ = logs.partial_paths(args.out, entry)
                print(
                    f"gcs: download of log {entry.id} interrupted; what arrived is kept in "
                    f"{part}: the same command resumes it",
                    file=err,
                )
                raise
            print(describe(done), file=out, flush=True)
            note = log_end_note(done.path)
            if note is not None:
                print(f"log {entry.id}: {note}", file=out, flush=True)
    finally:
        bar.finish()
        vehicle.logs.end_transfer()


def entry_json(entry: LogEntry) -> dict[str, object]:
    """One log of the listing, for JSON: id, size (bytes), time_utc (s since the epoch, 0
    unknown), time (UTC, for a person) and the file name a pull writes."""
    return {
        "id": entry.id,
        "size": entry.size,
        "time_utc": entry.time_utc,
        "time": entry.when(),
        "filename": entry.filename,
    }


def describe(done: Download) -> str:
    """One line for a person about a finished download."""
    entry = done.entry
    if done.skipped:
        return f"log {entry.id}: {done.path} already complete ({entry.size} bytes)"
    rate = done.fetched / done.seconds / MB if done.seconds > 0 else math.inf
    resumed = f", resumed after {done.resumed} bytes" if done.resumed else ""
    lost = f", {done.retries} re-request(s) for lost data" if done.retries else ""
    return (
        f"log {entry.id}: {entry.size} bytes to {done.path} in {done.seconds:.2f} s "
        f"({rate:.2f} MB/s{resumed}{lost})"
    )


def log_end_note(path: Path) -> str | None:
    """What a person should know about how a DataFlash log ends, or None when it ends on a
    whole record (or is not a DataFlash log: a PX4 vehicle sends ULog). A log cut inside a
    record (a crash, a full disk) has a *torn tail*: readers leave those bytes out, and so
    this says, with their number; a log damaged before its end is named as such."""
    from firmware_sim.wire import dataflash

    data = path.read_bytes()
    if not data.startswith(dataflash.HEADER):
        return None
    try:
        index = dataflash.index_log(data)
    except dataflash.DataFlashError as error:
        return f"damaged DataFlash log: {error}; readers stop there"
    if index.torn_tail_bytes == 0:
        return None
    return (
        f"torn tail: the last {index.torn_tail_bytes} bytes are a record cut short (the "
        f"vehicle stopped writing inside it: a crash or a full disk); the log reads to byte "
        f"{index.valid_bytes}"
    )


class ProgressBar:
    """A progress line on a stream: bar, bytes, rate, time left. Redrawn in place on a
    terminal; elsewhere (a pipe, a test) only the last state of each log is written."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._pending: str | None = None
        self._log: int | None = None
        self._drawn_at = -math.inf

    def update(self, progress: Progress) -> None:
        """Draw ``progress`` (the download's callback): at most every REDRAW_S, and the end."""
        if self._log is not None and self._log != progress.entry.id:
            self._end_line()
        self._log = progress.entry.id
        if progress.done:
            self._pending = line(progress)
            self._end_line()
            return
        now = time.monotonic()
        if now - self._drawn_at < REDRAW_S:
            return
        self._drawn_at = now
        self._pending = line(progress)
        if self.tty:
            print("\r" + self._pending, end="", file=self.stream, flush=True)

    def finish(self) -> None:
        """End the current line (an interrupted download keeps its last state)."""
        self._end_line()

    def _end_line(self) -> None:
        if self._pending is None:
            return
        print(("\r" if self.tty else "") + self._pending, file=self.stream, flush=True)
        self._pending = None


def line(progress: Progress) -> str:
    """``log 3 [#####.....]  4.20/10.00 MB  1.31 MB/s  0:04 left``."""
    size = progress.entry.size
    fraction = progress.received / size if size else 1.0
    filled = round(fraction * BAR_WIDTH)
    remaining = progress.remaining_s
    if progress.done:
        left = f"done in {_clock(progress.elapsed_s)}"
    else:
        left = "--:-- left" if math.isinf(remaining) else f"{_clock(remaining)} left"
    return (
        f"log {progress.entry.id} [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] "
        f"{progress.received / MB:.2f}/{size / MB:.2f} MB  "
        f"{progress.rate_bytes_s / MB:.2f} MB/s  {left}"
    )


def _clock(seconds: float) -> str:
    whole = round(seconds)
    return f"{whole // 60}:{whole % 60:02d}"


def plot(args: argparse.Namespace, argv: list[str]) -> int:
    """The ``gcs plot`` handler (no vehicle): the figures' paths on stdout; exit status 0."""
    _plot(args, sys.stdout, sys.stderr)
    return EXIT_OK


def _plot(args: argparse.Namespace, out: TextIO, err: TextIO) -> None:
    from gcs_tools.plot import plot_log  # matplotlib: only when plotting

    directory = args.out if args.out is not None else args.log.with_name(args.log.stem + "-plots")
    note = log_end_note(args.log) if args.log.suffix.lower() == ".bin" else None
    if note is not None:
        print(f"gcs: {args.log}: {note}", file=err)
    written = plot_log(args.log, directory, args.figure)
    if args.json:
        print_json([str(path) for path in written], out)
        return
    for path in written:
        print(path, file=out)
