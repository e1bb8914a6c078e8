"""The numbering of a swarm's instances, its port clashes, home files and offset homes
(``firmware_sim.autopilot.swarm``), and the options ``firmware-sim`` refuses with them."""

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_sim.autopilot import main as firmware
from firmware_sim.autopilot import swarm
from firmware_sim.autopilot.plant_link import LOCKSTEP_SPIN_US, state_spin_s
from firmware_sim.autopilot.processes import StopFlag
from firmware_sim.autopilot.swarm import (
    Numbering,
    Placement,
    parameter_registry,
    parse_home_file,
    placement,
    system_id,
    vehicle_id,
    without_options,
)
from firmware_sim.core.errors import ConfigError
from firmware_sim.mavlink import frames
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore
from tests.support import transport_settings

pytestmark = pytest.mark.unit


def test_instance_numbering_follows_the_contract() -> None:
    numbering = Numbering()
    assert [vehicle_id(i) for i in range(3)] == ["1", "2", "3"]
    assert [system_id(i) for i in range(3)] == [1, 2, 3]
    assert numbering.mavlink_specs(0) == list(firmware.DEFAULT_MAVLINK)
    assert numbering.mavlink_specs(3) == [
        "udpout:127.0.0.1:14550",
        "udpout:127.0.0.1:14543",
        "tcpin:127.0.0.1:5790",
    ]


def test_a_base_of_zero_turns_its_family_of_links_off() -> None:
    assert Numbering(tcp_base=0).mavlink_specs(2) == [
        "udpout:127.0.0.1:14550",
        "udpout:127.0.0.1:14542",
    ]
    assert Numbering(gcs_port=0, api_base=0).mavlink_specs(1) == ["tcpin:127.0.0.1:5770"]


@pytest.mark.parametrize(
    ("numbering", "count", "fragment"),
    [
        # PX4's API ports run into the GCS port at the eleventh vehicle.
        (Numbering(), 11, "API UDP port 14550 of instance 10 (--api-udp-port-base 14540 + 10)"),
        (Numbering(tcp_base=65000, api_base=20000), 60, "TCP port 65540 of instance 54"),
        (Numbering(tcp_base=14550), 1, "is also the shared GCS UDP port (--gcs-udp-port 14550)"),
        (Numbering(tcp_base=14541), 3, "TCP port 14541 of instance 0"),
        (Numbering(api_base=5770), 2, "TCP port 5770 of instance 1"),
        (Numbering(gcs_port=70000), 1, "--gcs-udp-port 70000"),
        (Numbering(api_base=-1), 1, "--api-udp-port-base -1"),
    ],
)
def test_clashing_or_impossible_ports_are_named(
    numbering: Numbering, count: int, fragment: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        numbering.check(range(count))
    assert fragment in str(caught.value)


def test_ports_that_do_not_clash_pass() -> None:
    Numbering().check(range(10))
    Numbering(api_base=15000).check(range(64))
    Numbering(gcs_port=0).check(range(11))


def test_an_instance_defaults_to_its_system_id_and_a_stored_value_wins(tmp_path: Path) -> None:
    registry = parameter_registry(PARAMETERS, 4)
    assert ParameterStore(registry, None).get("SYSID_THISMAV") == 5
    assert ParameterStore(PARAMETERS, None).get("SYSID_THISMAV") == 1
    stored = tmp_path / "params-5.parm"
    stored.write_text("SYSID_THISMAV 42\n")
    store = ParameterStore(registry, stored)
    assert store.get("SYSID_THISMAV") == 42
    store.reset_to_defaults()
    assert store.get("SYSID_THISMAV") == 5
    store.close()


def test_home_file_lines_comments_and_blank_lines(tmp_path: Path) -> None:
    path = tmp_path / "homes.txt"
    path.write_text("# lat,lon,alt\n-35.36,149.16,584\n\n-35.361, 149.161 ,585  # second\n")
    assert parse_home_file(path) == [(-35.36, 149.16, 584.0), (-35.361, 149.161, 585.0)]


@pytest.mark.parametrize(
    ("text", "line", "value"),
    [
        ("-35.36,149.16,584\n-35.36,149.16\n", 2, "'-35.36,149.16'"),
        ("# c\n-35.36,east,584\n", 2, "'-35.36,east,584'"),
        ("95,149.16,584\n", 1, "'95,149.16,584'"),
        ("-35.36,149.16,nan\n", 1, "'-35.36,149.16,nan'"),
    ],
)
def test_a_bad_home_line_is_named_with_its_file_and_number(
    tmp_path: Path, text: str, line: int, value: str
) -> None:
    path = tmp_path / "homes.txt"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        parse_home_file(path)
    message = str(caught.value)
    assert f"--home-file {path} line {line}: {value}" in message, message


def test_too_few_home_lines_are_named(tmp_path: Path) -> None:
    path = tmp_path / "homes.txt"
    path.write_text("-35.36,149.16,584\n-35.361,149.16,584\n")
    with pytest.raises(ConfigError, match="2 home lines for 3 instances"):
        placement(None, path).check(3)
    with pytest.raises(ConfigError, match="no home in it"):
        (tmp_path / "empty.txt").write_text("# nothing\n")
        parse_home_file(tmp_path / "empty.txt")


def _latitude_longitude(
    place: Placement, instance: int, base_home: tuple[float, float, float], point: np.ndarray
) -> tuple[float, float]:
    """Where instance ``instance`` reports the world point ``point``: its home is where its
    start (base 0 + its offset) is, as ``mavlink.telemetry`` converts positions."""
    home = frames.Home(*place.home(instance, base_home))
    start = place.offset(instance)
    lat, lon, _ = frames.global_from_ned(home, frames.ned_from_world(point - start))
    return lat, lon


def test_offset_homes_agree_on_the_latitude_and_longitude_of_a_point() -> None:
    base_home = (47.397742, 8.545594, 488.0)
    place = placement("90,25", None)
    # Instance 2 starts 50 m East of instance 0: -y in NWU.
    np.testing.assert_allclose(place.offset(2), [0.0, -50.0, 0.0], atol=1e-12)
    point = np.array([30.0, 40.0, 5.0])
    seen = [_latitude_longitude(place, i, base_home, point) for i in range(4)]
    metres_per_degree = np.radians(1.0) * frames.EARTH_RADIUS_M
    for lat, lon in seen[1:]:
        # Equal to well under a millimetre, 100 m from a home (the flat earth's composition).
        assert abs(lat - seen[0][0]) * metres_per_degree < 1e-3
        assert abs(lon - seen[0][1]) * metres_per_degree < 1e-3
    # And instance 2's home is 50 m East of HOME_*: its longitude is larger.
    assert place.home(2, base_home)[1] > base_home[1]
    assert place.home(0, base_home) == base_home


def test_home_file_offsets_are_each_line_seen_from_the_first(tmp_path: Path) -> None:
    path = tmp_path / "homes.txt"
    path.write_text("47.397742,8.545594,488\n47.398192,8.545594,488\n47.397742,8.546260,490\n")
    place = placement(None, path)
    north = place.offset(1)
    assert 49.9 < north[0] < 50.1 and abs(north[1]) < 1e-9 and north[2] == 0.0
    east = place.offset(2)
    assert east[1] < -49.0 and abs(east[0]) < 1e-9  # East is -y
    point = np.array([-20.0, 10.0, 0.0])
    seen = [_latitude_longitude(place, i, (0.0, 0.0, 0.0), point) for i in range(3)]
    metres_per_degree = np.radians(1.0) * frames.EARTH_RADIUS_M
    for lat, lon in seen[1:]:
        assert abs(lat - seen[0][0]) * metres_per_degree < 1e-3
        assert abs(lon - seen[0][1]) * metres_per_degree < 1e-3


def test_offset_line_and_home_file_exclude_each_other(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="give one"):
        placement("0,5", tmp_path / "homes.txt")
    with pytest.raises(ConfigError, match=r"--offset-line: .*'0,-5'"):
        placement("0,-5", None)


def test_supervisor_options_are_removed_from_what_instances_get() -> None:
    flags = firmware._option_flags(firmware.build_parser())
    argv = [
        "--count", "3", "--lockstep", "--zenoh-listen", "tcp/127.0.0.1:9000",
        "--cou=3", "--duration", "5", "--zenoh-conn", "tcp/x:1", "--offset-line", "0,5",
    ]  # fmt: skip
    kept = without_options(argv, firmware.SUPERVISOR_ONLY, flags)
    assert kept == ["--lockstep", "--duration", "5", "--offset-line", "0,5"]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--count", "0"], "--count 0: N must be 1..64"),
        (["--count", "65"], "--count 65: N must be 1..64"),
        (["--count", "3", "--instance", "1"], "--instance cannot go with it"),
        (["--count", "3", "--vehicle", "2"], "--vehicle cannot go with it"),
        (["--count", "3", "--params-file", "p.parm"], "--params-file cannot go with it"),
        (["--count", "3", "--mavlink", "none"], "--mavlink cannot go with it"),
        (["--count", "3", "--plant", "inproc"], "not with --plant inproc"),
        (["--count", "11"], "API UDP port 14550 of instance 10"),
        (["--count", "2", "--tcp-port-base", "65530"], "TCP port 65540 of instance 1"),
        (["--instance", "255"], "--instance 255: I must be 0..254"),
        (["--instance", "1", "--vehicle", "7"], "--instance 1 is vehicle 2"),
        (["--instance", "1", "--plant", "inproc"], "not --plant inproc"),
        (["--instance", "0", "--tcp-port-base", "14540"], "TCP port 14540 of instance 0"),
        (["--count", "2", "--offset-line", "north,5"], "--offset-line: "),
    ],
)
def test_bad_swarm_options_exit_2_naming_the_value(
    argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as caught:
        firmware.main(argv)
    assert caught.value.code == 2
    error = capsys.readouterr().err
    assert fragment in error, error


def test_an_instance_beyond_the_home_file_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "homes.txt"
    path.write_text("47.39,8.54,488\n")
    with pytest.raises(SystemExit) as caught:
        firmware.main(["--instance", "1", "--home-file", str(path)])
    assert caught.value.code == 2
    assert f"--home-file {path}: 1 home lines for 2 instances" in capsys.readouterr().err


def test_a_listener_on_port_0_with_a_plant_child_on_a_config_file_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Port 0 lets the system choose. On the built-in settings the plant-sim child connects
    through the firmware's Unix-domain socket, so port 0 is fine there; a config file names
    the transports, the child is told the listening endpoints, and port 0 is none it could
    connect to: refused at once, naming the endpoint (it waited 60 s for a plant before)."""
    file = tmp_path / "zenoh.json5"
    file.write_text("{}\n")
    options = ["--lockstep", "--zenoh-config", str(file), "--zenoh-listen", "tcp/127.0.0.1:0"]
    assert firmware.main(options) == 2
    error = capsys.readouterr().err
    assert "zenoh endpoint tcp/127.0.0.1:0: port 0" in error and "--plant inproc" in error, error


@pytest.mark.parametrize(
    ("options", "method"),
    [
        ([], "hybrid"),
        (["--instance", "3"], "sleep"),
        (["--instance", "3", "--wait", "hybrid"], "hybrid"),
        (["--wait", "spin"], "spin"),
    ],
)
def test_an_instance_of_a_swarm_sleeps_unless_told_a_vehicle_of_its_own_spins_last(
    options: list[str], method: str
) -> None:
    # Hybrid's spin is a quarter of an instance's CPU (benchmarks.swarm_realtime), time its
    # neighbours on the same cores need; a lone vehicle keeps hybrid's punctual starts.
    arguments = firmware.build_parser().parse_args(["--trajectory", "hover", *options])
    config = firmware._flight_config(arguments, ParameterStore(PARAMETERS, None))
    assert config.wait_method == method


@pytest.mark.parametrize(
    ("options", "spin_us"),
    [
        (["--lockstep"], LOCKSTEP_SPIN_US),
        (["--lockstep", "--wait", "spin"], LOCKSTEP_SPIN_US),
        (["--lockstep", "--wait", "sleep"], 0),
        (["--lockstep", "--instance", "3"], 0),
        (["--lockstep", "--instance", "3", "--wait", "hybrid"], LOCKSTEP_SPIN_US),
        ([], 0),
        (["--wait", "spin"], 0),
    ],
)
def test_a_lockstep_vehicle_of_its_own_polls_for_the_plants_state_before_it_blocks(
    options: list[str], spin_us: int
) -> None:
    # The poll spares the firmware's thread a wake-up per tick (plant_link.LOCKSTEP_SPIN_US);
    # an instance does not take its neighbours' cores for it, and realtime never waits.
    arguments = firmware.build_parser().parse_args(["--trajectory", "hover", *options])
    config = firmware._flight_config(arguments, ParameterStore(PARAMETERS, None))
    assert state_spin_s(config.lockstep, config.wait_method) == spin_us * 1e-6


@pytest.mark.parametrize(
    ("wait_method", "world_vehicles", "spin_us"),
    [("hybrid", 1, LOCKSTEP_SPIN_US), ("hybrid", 4, 0), ("spin", 4, LOCKSTEP_SPIN_US),
     ("sleep", 1, 0)],
)  # fmt: skip
def test_a_hybrid_firmware_blocks_at_once_in_a_world_of_several_vehicles(
    wait_method: str, world_vehicles: int, spin_us: int
) -> None:
    # The world steps once every vehicle's command is in: a firmware that polls meanwhile
    # takes the cores the others need (swarm_lockstep: 4 vehicles 3.3-3.4x polling, 4.4-4.5x
    # blocking); told to spin, it still does.
    assert state_spin_s(True, wait_method, world_vehicles) == spin_us * 1e-6


@pytest.mark.parametrize(
    ("options", "lowlatency"),
    [([], True), (["--no-plant"], True), (["--instance", "2"], False)],
)
def test_an_instance_asks_for_the_queued_transport_of_its_world(
    options: list[str], lowlatency: bool
) -> None:
    # A world of several vehicles takes zenoh's queued transport (transport.QUEUED_TUNING);
    # an instance asks for the same rather than leave zenoh to settle a mismatch.
    parser = firmware.build_parser()
    arguments = parser.parse_args(["--lockstep", *options])
    firmware._check_swarm_options(parser, arguments)
    config, _plant_config = firmware._zenoh_configs(arguments)
    settings = transport_settings(config)
    assert settings == [lowlatency, not lowlatency], settings


class _Child:
    """What the supervisor asks of a child process: it runs until told to end."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int | None:
        return self.returncode

    def terminate(self) -> None:
        self.returncode = -15

    kill = terminate


class _ColdStart:
    """A supervisor's world on a compile cache where, at the supervisor's third poll, instance
    0 has filled it ("warm"), has ended ("0 ended") or a Ctrl-C came ("stopped"), each event
    in order."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, warm: bool, third_poll: str) -> None:
        self.warm = warm
        self.third_poll = third_poll
        self.stop = StopFlag()
        self.events: list[str] = []
        self.children: dict[int, _Child] = {}
        self.polls = 0
        monkeypatch.setattr(swarm, "is_warm", self.is_warm)
        monkeypatch.setattr(swarm, "start_plant", lambda *args, **options: _Child(1))
        monkeypatch.setattr(swarm, "stop_process", lambda process: 0)
        monkeypatch.setattr(swarm, "_start_instance", self.start)
        monkeypatch.setattr(swarm.time, "sleep", self.sleep)

    def is_warm(self, program: str) -> bool:
        assert program == swarm.FIRMWARE_KERNELS
        return self.warm

    def start(self, instance: int, arguments: list[str]) -> Any:
        self.events.append(f"start {instance}")
        self.children[instance] = _Child(100 + instance)
        return self.children[instance]

    def sleep(self, seconds: float) -> None:
        self.polls += 1
        if self.polls == 3 and not self.warm:
            self.events.append(self.third_poll)
            if self.third_poll == "warm":
                self.warm = True
            elif self.third_poll == "0 ended":
                self.children[0].returncode = 1
            else:
                self.stop.set()
        if len(self.children) == 3:  # all started: the flight ends
            for child in self.children.values():
                child.returncode = 0 if child.returncode is None else child.returncode


@pytest.mark.parametrize(
    ("warm", "third_poll", "events", "status"),
    [
        (False, "warm", ["start 0", "warm", "start 1", "start 2"], 0),
        (True, "warm", ["start 0", "start 1", "start 2"], 0),
        (False, "0 ended", ["start 0", "0 ended", "start 1", "start 2"], 1),
        (False, "stopped", ["start 0", "stopped"], 0),
    ],
)
def test_on_a_cold_compile_cache_the_other_instances_start_once_the_first_filled_it(
    monkeypatch: pytest.MonkeyPatch, warm: bool, third_poll: str, events: list[str], status: int
) -> None:
    # 32 instances compiling the same kernels at once on two cores took 479 s to come up;
    # one compiles, the rest load (core._jit). An instance 0 that ends first (its own error)
    # does not hold the others back; a Ctrl-C meanwhile starts none of them.
    world = _ColdStart(monkeypatch, warm, third_poll)
    assert swarm.run_supervisor(swarm.SwarmPlan([], [], 3), world.stop) == status
    assert world.events == events
