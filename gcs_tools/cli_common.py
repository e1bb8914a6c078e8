"""What the ``gcs`` command modules share: command groups, the ``--json`` flag, JSON output,
and file arguments.

A command group (``gcs params``, ``gcs action``, ...) puts its verb in ``args.verb`` and its
parser in ``args.group_parser``, so that ``gcs_tools.cli.main`` prints the group's help for a
group given no verb. A listing given ``--json`` prints one JSON document on stdout with
:func:`print_json` (NaN as null: JSON has no NaN) and its human lines on stderr. A file
argument is checked when the command line is parsed (:func:`input_file`,
:func:`output_file`): a usage error names the path.

Must not import: anything of the project; nothing but the standard library (``gcs`` builds
its parser from this module).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, TextIO, TypeAlias

Commands: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
"""What ``add_subparsers`` returns (argparse names it privately only)."""
JSON_HELP = "print one JSON document on stdout (human lines go to stderr)"


def add_group(
    commands: Commands, name: str, help_text: str, description: str | None = None
) -> Commands:
    """Register the command group ``name`` and return where its verbs go (``args.verb``)."""
    group = commands.add_parser(name, help=help_text, description=description)
    group.set_defaults(group_parser=group)
    return group.add_subparsers(dest="verb", metavar="VERB")


def add_json_flag(parser: argparse.ArgumentParser, help_text: str = JSON_HELP) -> None:
    """Give a listing ``--json`` (``args.json``)."""
    parser.add_argument("--json", action="store_true", help=help_text)


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float made None, recursively (tuples become lists)."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: json_safe(value) for key, value in data.items()}
    if isinstance(data, list | tuple):
        return [json_safe(value) for value in data]
    return data


def print_json(data: Any, out: TextIO, lines: bool = False) -> None:
    """``data`` as JSON on ``out``: an indented document, or one line with ``lines`` (JSON
    lines, one object per line)."""
    text = json.dumps(json_safe(data), indent=None if lines else 2, allow_nan=False)
    print(text, file=out, flush=True)


def finite_number(text: str) -> float:
    """An argparse type: a finite number, else an error naming the text."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_number(text: str) -> float:
    """An argparse type: a finite number > 0, else an error naming the text."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def input_file(text: str) -> Path:
    """An argparse type: ``text`` as the path of a file that exists (a usage error names it)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"file {text!r} does not exist")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r} is not a file")
    return path


def output_file(text: str) -> Path:
    """An argparse type: ``text`` as the path of a file to write, in a directory that exists
    (a usage error names it)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
    if not path.parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: directory {str(path.parent)!r} does not exist"
        )
    return path
