"""The ``gcs`` command line without a vehicle: the exit-status table of ``gcs --help``, and the
usage errors (exit status 2) found before anything is sent, each naming the bad value and the
values allowed. ``gcs_tools.cli.main`` runs in process; nothing listens on the URL used, so a
check that let a bad argument through would end in a timeout (3), not in 2."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from firmware_sim.testing import free_port
from gcs_tools import cli
from gcs_tools.errors import EXIT_FAILED, EXIT_NO_FLYING_SET, EXIT_OK, EXIT_TIMEOUT, EXIT_USAGE

pytestmark = pytest.mark.unit


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``gcs ARGV`` in process against a port nothing listens on: (status, stdout, stderr)."""
    url = f"tcp:127.0.0.1:{free_port()}"
    status = cli.main(["--connect", url, "--timeout", "0.2", "--tlog", "none", *argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_help_ends_with_the_exit_status_table(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(["--help"], capsys)
    assert status == EXIT_OK
    table = out[out.index("exit status:") :].splitlines()[1:]
    codes = [int(line.split()[0]) for line in table]
    assert codes == [EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_TIMEOUT, EXIT_NO_FLYING_SET]
    assert codes == [0, 1, 2, 3, 4], table
    for line, words in zip(
        table, ("success", "refused or failed", "usage", "timeout", "flies"), strict=True
    ):
        assert words in line, f"exit status line {line!r} does not say {words!r}"


def test_a_group_without_a_verb_prints_its_verbs(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run(["action"], capsys)
    assert status == EXIT_USAGE and out == ""
    for verb in ("arm", "disarm", "mode", "takeoff", "goto", "goto-local", "land", "rtl", "reboot"):
        assert f"    {verb} " in err or f"    {verb}\n" in err, f"{verb!r} not listed:\n{err}"


BAD_ARGUMENTS = [
    (["action", "mode", "SPORT"], ["'SPORT'", "AUTO, GUIDED, LOITER, RTL, LAND"]),
    (["action", "takeoff", "high"], ["'high' is not a number"]),
    (["action", "goto", "91", "8.5", "5"], ["latitude 91.0", "[-90, 90]"]),
    (["action", "goto", "47", "-181", "5"], ["longitude -181.0", "[-180, 180]"]),
    (["action", "goto-local", "1", "nan", "-2"], ["'nan' is not a finite number"]),
    (
        ["fault", "inject", "--motor", "5", "--type", "speed", "--loss", "0.2"],
        ["motor 5", "0 (all) or 1-4"],
    ),
    (["fault", "off", "--motor", "two"], ["motor 'two'", "0 (all) or 1-4"]),
    (
        ["fault", "inject", "--motor", "1", "--type", "wobble", "--loss", "0.2"],
        ["'wobble'", "'speed', 'thrust', 'supply'"],
    ),
    (
        ["fault", "inject", "--motor", "1", "--type", "speed", "--loss", "1.5"],
        ["loss 1.5", "[0, 1]"],
    ),
    (
        ["fault", "inject", "--motor", "1", "--type", "supply", "--loss", "0.5"],
        ["motor 1", "motor 0 (all)"],
    ),
    (["params", "set", "SMC_Z_K", "abc"], ["'abc' is not a number"]),
    (["params", "get", "A_NAME_OF_17_CHAR"], ["'A_NAME_OF_17_CHAR'", "1 to 16 characters"]),
    (["telemetry", "watch", "--count", "0"], ["'0' must be at least 1"]),
    (["logs", "pull", "abc"], ["'abc'", "range N-M"]),
    (["--connect", "nonsense", "params", "list"], ["'nonsense'", "tcp, udp, udpin, udpout"]),
    (["--sysid", "0", "params", "list"], ["--sysid", "system id 0 is not 1-255"]),
    (["--sysid", "256", "swarm", "status"], ["--sysid", "system id 256 is not 1-255"]),
    (["--sysid", "three", "action", "arm"], ["--sysid", "'three' is not a whole number 1-255"]),
    (["swarm", "status", "--listen", "0"], ["--listen: '0' must be a positive number"]),
    (["envelope", "--detection", "--noise", "1,2"], ["'1,2'", "POS,VEL,ATT,RATE"]),
    (["envelope", "--detection", "--noise", "0.1,-1,0,0"], ["'-1' must be finite and >= 0"]),
    (["envelope", "--seeds", "3"], ["--noise and --seeds go with --detection"]),
    (["envelope", "--detection", "--seeds", "3"], ["--seeds goes with --noise"]),
    (["envelope", "--detection", "--ftc-param", "FTC_BOGUS=1"], ["FTC_BOGUS", "FTC_PERSIST"]),
    (["envelope", "--detection", "--ftc-param", "FTC_PERSIST"], ["'FTC_PERSIST'", "NAME=VALUE"]),
    (
        ["envelope", "--detection", "--ftc-param", "FTC_PERSIST=-1"],
        ["persistence -1.0", "[0, inf)"],
    ),
    (["envelope", "--detection", "--ftc-param", "FTC_FORGET=nan"], ["FTC_FORGET", "'nan'"]),
]


@pytest.mark.parametrize(
    ("argv", "named"), BAD_ARGUMENTS, ids=[" ".join(argv) for argv, _ in BAD_ARGUMENTS]
)
def test_a_bad_argument_exits_2_naming_it_and_the_allowed_values(
    argv: list[str], named: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    if argv[0] == "--connect":  # the URL under test replaces the one run() gives
        status = cli.main(["--tlog", "none", *argv])
        captured = capsys.readouterr()
        out, err = captured.out, captured.err
    else:
        status, out, err = run(argv, capsys)
    assert status == EXIT_USAGE, f"gcs {' '.join(argv)} exited {status}: {err}"
    assert out == "", f"usage errors belong on stderr: {out!r}"
    for text in named:
        assert text in err, f"gcs {' '.join(argv)}: {text!r} not in {err!r}"


def test_file_arguments_are_checked_before_connecting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "missing.parm"
    cases = [
        (["params", "load", str(missing)], [str(missing), "does not exist"]),
        (["params", "diff", str(tmp_path)], [str(tmp_path), "is not a file"]),
        (["params", "save", str(tmp_path)], [str(tmp_path), "is a directory"]),
        (["mission", "upload", str(tmp_path / "m.plan")], ["m.plan", "does not exist"]),
        (
            ["mission", "download", str(tmp_path / "no" / "m.txt")],
            [str(tmp_path / "no"), "does not exist"],
        ),
        (["mission", "helix", str(tmp_path / "no" / "h.txt")], ["directory", "does not exist"]),
        (["plot", str(tmp_path / "flight.bin")], ["flight.bin", "does not exist"]),
    ]
    for argv, named in cases:
        status, out, err = run(argv, capsys)
        assert status == EXIT_USAGE, f"gcs {' '.join(argv)} exited {status}: {err}"
        assert out == "" and all(text in err for text in named), (
            f"gcs {' '.join(argv)}: {named} not all in {err!r}"
        )


def test_signing_keys_are_checked_before_connecting_naming_the_file_and_what_it_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(bytes(range(1, 17)))
    wrong_hex = tmp_path / "hex.key"
    wrong_hex.write_text("ab" * 31 + "zz\n")
    odd = tmp_path / "odd.key"
    odd.write_text("ab" * 20 + "\n")
    zero = tmp_path / "zero.key"
    zero.write_bytes(bytes(32))
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    cases = [
        (["--key-file", str(short), "params", "list"], [str(short), "holds 16 bytes",
                                                         "32 raw bytes or 64 hexadecimal"]),
        (["--key-file", str(wrong_hex), "params", "list"], [str(wrong_hex), "not all hexadecimal"]),
        (["--key-file", str(odd), "params", "list"], [str(odd), "holds 41 bytes"]),
        (["--key-file", str(zero), "params", "list"], [str(zero), "all-zero key"]),
        (["--key-file", str(tmp_path / "none.key"), "params", "list"], ["none.key", "cannot read"]),
        (["--passphrase", "", "params", "list"], ["passphrase is empty"]),
        (["--passphrase", "a", "--key-file", str(raw), "params", "list"], ["not allowed with"]),
        (["signing", "setup"], ["one of the arguments --passphrase --key-file is required"]),
        (["signing", "setup", "--key-file", str(short)], [str(short), "holds 16 bytes"]),
        (["signing"], ["setup", "off"]),
    ]  # fmt: skip
    for argv, named in cases:
        status, out, err = run(argv, capsys)
        assert status == EXIT_USAGE, f"gcs {' '.join(argv)} exited {status}: {err}"
        assert out == "" and all(text in err for text in named), (
            f"gcs {' '.join(argv)}: {named} not all in {err!r}"
        )


def test_a_good_key_file_raw_or_hex_and_a_passphrase_give_the_same_key_as_mavproxy(
    tmp_path: Path,
) -> None:
    import hashlib

    from gcs_tools.signing_keys import key_from_passphrase, read_key_file

    key = hashlib.sha256(b"correct horse").digest()  # MAVProxy: sha256(passphrase ascii)
    assert key_from_passphrase("correct horse") == key
    raw = tmp_path / "raw.key"
    raw.write_bytes(key)
    text = tmp_path / "hex.key"
    text.write_text(key.hex().upper() + "\n")
    assert read_key_file(raw) == read_key_file(text) == key


def test_swarm_status_hearing_no_vehicle_exits_1_naming_the_url(
    capsys: pytest.CaptureFixture[str],
) -> None:
    url = f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
    status = cli.main(["--connect", url, "--tlog", "none", "swarm", "status", "--listen", "0.3"])
    err = capsys.readouterr().err
    assert status == EXIT_FAILED, f"exited {status}: {err}"
    assert f"no vehicle heard on {url} in 0.3 s" in err, err
