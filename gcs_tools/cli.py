"""Entry point of the ``gcs`` command.

Subcommands (params, mission, fault, logs, plot, tune) are registered here as they are written.
Only ``main`` prints or chooses an exit status.
"""

import argparse
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    """Return the ``gcs`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="gcs",
        description=(
            "Ground-station tools for the fcsim flight-controller emulator: parameters, "
            "missions, faults, logs, plots and the ESA tuner, all over MAVLink."
        ),
    )
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``gcs`` CLI; return the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    parser.error(f"unknown command {args.command!r}")  # unreachable until subcommands exist


if __name__ == "__main__":
    raise SystemExit(main())
