"""The Unix-domain socket a firmware listens on for its plant child
(``firmware_sim.autopilot.main._plant_socket``, ``_plant_connect``): when there is one, where
the child connects, and who may enter its folder."""

import argparse
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_sim.autopilot import main as firmware
from firmware_sim.wire.transport import (
    build_config,
    endpoints,
    is_unix_socket,
    unix_socket_endpoint,
)

pytestmark = pytest.mark.unit


def _arguments(*options: str) -> argparse.Namespace:
    return firmware.build_parser().parse_args(["--lockstep", *options])


def test_a_plant_child_connects_to_the_unix_socket_only_when_there_is_one(
    tmp_path: Path,
) -> None:
    socket = unix_socket_endpoint(tmp_path / "plant.sock")
    assert is_unix_socket(socket)
    both = build_config(["tcp/0.0.0.0:7447", socket], (), None)
    assert firmware._plant_connect(both) == [socket]
    tcp_only = build_config(["tcp/0.0.0.0:7447"], (), None)
    assert firmware._plant_connect(tcp_only) == ["tcp/127.0.0.1:7447"]


def test_the_socket_lies_in_a_fresh_folder_only_its_user_may_enter(short_temporary: Path) -> None:
    first = firmware._plant_socket(_arguments())
    second = firmware._plant_socket(_arguments())
    assert first is not None and second is not None
    assert first.parent.parent == short_temporary and first.parent != second.parent
    assert first.name == firmware.PLANT_SOCKET_NAME and not first.exists()
    assert stat.S_IMODE(first.parent.stat().st_mode) == 0o700
    assert first.parent.name.startswith(f"{firmware.PLANT_SOCKET_PREFIX}{os.getpid()}-")
    firmware._remove_plant_socket(first)
    assert not first.parent.exists() and second.parent.exists()


def test_a_new_socket_removes_the_folders_of_firmwares_that_are_gone(short_temporary: Path) -> None:
    # A SIGKILLed firmware leaves its folder; the next one that makes a socket removes it.
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)  # fmt: skip
    prefix = firmware.PLANT_SOCKET_PREFIX
    gone = short_temporary / f"{prefix}{int(ended.stdout)}-abc"
    alive = short_temporary / f"{prefix}{os.getppid()}-def"
    unnamed = short_temporary / f"{prefix}xyz123"  # not a name of ours: left alone
    for folder in (gone, alive, unnamed):
        folder.mkdir()
        (folder / firmware.PLANT_SOCKET_NAME).touch()
    made = firmware._plant_socket(_arguments())
    assert made is not None
    assert not gone.exists()
    assert alive.exists() and unnamed.exists() and made.parent.exists()


def test_a_temporary_directory_too_deep_for_a_socket_address_gives_a_folder_in_tmp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    deep = tmp_path / ("d" * 100)
    deep.mkdir()
    monkeypatch.setenv("TMPDIR", str(deep))
    monkeypatch.setattr("tempfile.tempdir", None)
    made = firmware._plant_socket(_arguments())
    assert made is not None
    try:
        assert made.parent.parent == Path("/tmp"), made
        assert len(os.fsencode(made)) <= firmware.SOCKET_PATH_BYTES
        assert list(deep.iterdir()) == []  # nothing left where it did not fit
    finally:
        firmware._remove_plant_socket(made)


@pytest.mark.parametrize(
    "options",
    [["--plant", "inproc"], ["--no-plant"], ["--zenoh-config", "config/zenoh/firmware-1.json5"]],
)
def test_no_socket_without_a_plant_child_or_with_a_config_file(options: list[str]) -> None:
    # A config file names its own transports (the secured ones: TLS on every link).
    assert firmware._plant_socket(_arguments(*options)) is None


def test_no_socket_in_realtime() -> None:
    # A stopped plant filled the socket's buffer and zenoh's put then blocked the loop.
    arguments = firmware.build_parser().parse_args(["--trajectory", "hover"])
    assert firmware._plant_socket(arguments) is None


def test_the_firmware_listens_on_its_tcp_endpoint_and_the_socket(tmp_path: Path) -> None:
    socket = tmp_path / "plant.sock"
    arguments = _arguments("--zenoh-listen", "tcp/127.0.0.1:7450")
    config, _plant_config = firmware._zenoh_configs(arguments, socket)
    listen = endpoints(config)[0]
    assert listen == ["tcp/127.0.0.1:7450", unix_socket_endpoint(socket)]
