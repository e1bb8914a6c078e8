"""The secured zenoh link (``config/zenoh``: mutual TLS, access control by certificate common
name) with real processes on free loopback ports and certificates made at test time.

- with it the two processes fly the paper's helix in lockstep, with the plant as the
  firmware's child and started on its own (as across hosts), and the run equals the plain
  link's bit for bit;
- a peer without credentials (no certificate, one of another CA, a wrong password) cannot
  connect: it sees no sample of the vehicle's keys, and the flight is unchanged; the same peer
  with a certificate of the CA, the vehicle's processes without access control, sees them;
- a peer with a certificate of the CA but not the firmware's (CN ``fcsim-gcs-1``), publishing
  motor commands of tick 0 (a new flight) and asking for resets throughout, changes nothing;
  without access control the same publications change the flight.
"""

import json
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from benchmarks._firmware_run import SecuredLink, secured_link
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, reference
from firmware_sim.wire import certs, keys, records, security
from firmware_sim.wire.errors import WireTimeoutError
from firmware_sim.wire.transport import Inbox, build_config, close_session, open_config
from tests.support import (
    FIRMWARE,
    NO_LOGS,
    PLANT,
    RUN_BOUND_S,
    Processes,
    run_firmware,
    zenoh_endpoint,
)

HELIX = ["--lockstep", "--trajectory", "helix", "--controller", "cascaded", "--gains", "table2"]
DURATION = ["--duration", "6"]
RUN_ARRAYS = ("time_us", "state", "setpoint", "control", "plant", "faults", "metrics")
LINK_BOUND_S = 30.0
"""Bound on a link coming up; never a speed assertion."""


def load(path: Path) -> dict[str, Any]:
    with np.load(path) as data:
        return {name: data[name] for name in data.files}


def differing_array(run: dict[str, Any], reference: dict[str, Any]) -> str | None:
    """The first of RUN_ARRAYS that differs between the two runs, or None."""
    for name in RUN_ARRAYS:
        if run[name].shape != reference[name].shape or not (run[name] == reference[name]).all():
            return name
    return None


@pytest.fixture(scope="module")
def link(tmp_path_factory: pytest.TempPathFactory) -> SecuredLink:
    return secured_link(tmp_path_factory.mktemp("secured"), names=["fcsim-gcs-1"])


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The helix over the plain (tcp/) link, the plant as the firmware's child."""
    processes = Processes()
    out = tmp_path_factory.mktemp("plain") / "plain.npz"
    try:
        result = run_firmware(processes, [*HELIX, *DURATION, "--out", str(out)])
    finally:
        processes.stop_all()
    assert result.returncode == 0, f"plain run exited {result.returncode}:\n{result.stderr}"
    return load(out)


def derived_config(folder: Path, shipped: Path, *, acl: bool, **usrpwd: str) -> Path:
    """``shipped`` (its TLS settings, and its access control if ``acl``) as a new file, with
    ``usrpwd`` (user/password authentication) added if given."""
    source = build_config(config_file=str(shipped))
    config: dict[str, Any] = {
        "transport": {
            "link": {
                "protocols": security.config_value(source, security.PROTOCOLS),
                "tls": security.config_value(source, security.TLS),
            }
        }
    }
    if acl:
        config["access_control"] = security.config_value(source, security.ACCESS_CONTROL)
    if usrpwd:
        config["transport"]["auth"] = {"usrpwd": usrpwd}
    path = folder / f"{shipped.stem}-{'acl' if acl else 'tls'}{'-usrpwd' if usrpwd else ''}.json5"
    path.write_text(json.dumps(config))
    return path


def passwords(folder: Path, intruder: str, user: str) -> dict[str, str]:
    """For the wrong-password intruder, user/password authentication on the vehicle's side:
    each process logs in as ``user`` and checks whoever connects against one dictionary."""
    if intruder != "wrong-password":
        return {}
    dictionary = folder / "passwords.txt"
    dictionary.write_text("".join(f"{name}:secret-of-{name}\n" for name in IDENTITIES))
    return {"user": user, "password": f"secret-of-{user}", "dictionary_file": str(dictionary)}


IDENTITIES = ("fcsim-fc-1", "fcsim-plant-1", "fcsim-gcs-1")


def helix_start() -> str:
    """Where the helix begins, on the ground: the initial position the firmware gives the
    plant child it starts (``firmware_sim.autopilot.main``), so that the runs compare."""
    start = reference(REF_HELIX, np.asarray(PAPER_HELIX)[None], 0.0)[0]
    return f"{start[0]:.17g},{start[1]:.17g},0"


def start_plant(processes: Processes, config: Path, endpoint: str) -> subprocess.Popen[str]:
    return processes.start(
        [*PLANT, "--lockstep", "--initial-position", helix_start(),
         "--zenoh-config", str(config), "--zenoh-listen", endpoint,
         "--zenoh-connect", "tls/127.0.0.1:1"],  # nothing there: the firmware connects to it
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip


def start_firmware(
    processes: Processes, config: Path, plant_endpoint: str, endpoint: str, out: Path
) -> subprocess.Popen[str]:
    firmware = processes.start(
        [*FIRMWARE, "--no-plant", "--zenoh-config", str(config), "--zenoh-listen", endpoint,
         "--zenoh-connect", plant_endpoint, "--mavlink", "none", *NO_LOGS, *HELIX, *DURATION,
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    return firmware


def finish(firmware: subprocess.Popen[str]) -> tuple[int, str]:
    _, stderr = firmware.communicate(timeout=RUN_BOUND_S)
    return firmware.returncode, stderr


def intruder_config(
    connect: list[str], tls: dict[str, Any] | None, usrpwd: dict[str, str] | None = None
) -> zenoh.Config:
    """A peer of its own (no file of ours) that connects to ``connect``."""
    config: dict[str, Any] = {
        "mode": "peer",
        "listen": {"endpoints": []},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": tls or {}}},
    }
    if usrpwd:
        config["transport"]["auth"] = {"usrpwd": usrpwd}
    return zenoh.Config.from_json5(json.dumps(config))


def identity(folder: Path, name: str) -> dict[str, Any]:
    """TLS settings presenting certificate ``name`` of the CA in ``folder``."""
    return {
        "root_ca_certificate": str(folder / "ca.pem"),
        "connect_private_key": str(folder / f"{name}.key"),
        "connect_certificate": str(folder / f"{name}.pem"),
        "enable_mtls": True,
    }


@dataclass
class Listener:
    """Counts the samples of one vehicle's keys a session hears."""

    samples: list[str] = field(default_factory=list)

    def __call__(self, sample: zenoh.Sample) -> None:
        self.samples.append(str(sample.key_expr))


def wait_for_peer(session: zenoh.Session) -> None:
    deadline = time.monotonic() + LINK_BOUND_S
    while not list(session.info.peers_zid()):
        assert time.monotonic() < deadline, f"no link within {LINK_BOUND_S} s"
        time.sleep(0.05)


def test_secured_helix_with_the_plant_as_child_equals_the_plain_run(
    processes: Processes, link: SecuredLink, plain_run: dict[str, Any], tmp_path: Path
) -> None:
    out = tmp_path / "secured.npz"
    result = run_firmware(
        processes,
        [*HELIX, *DURATION, "--out", str(out), *link.firmware_arguments()],
        zenoh_listen=zenoh_endpoint("tls"),
    )
    assert result.returncode == 0, f"secured run exited {result.returncode}:\n{result.stderr}"
    run = load(out)
    assert len(run["time_us"]) == 6 * 400, f"{len(run['time_us'])} ticks, expected 2400"
    assert differing_array(run, plain_run) is None, "the secured run differs from the plain one"


def test_plant_with_access_control_needs_its_own_configuration(
    processes: Processes, link: SecuredLink
) -> None:
    result = run_firmware(
        processes,
        [*HELIX, *DURATION, "--zenoh-config", str(link.firmware)],
        zenoh_listen=zenoh_endpoint("tls"),
    )
    assert result.returncode == 2, f"exit {result.returncode}, expected 2:\n{result.stderr}"
    assert "--plant-zenoh-config" in result.stderr and str(link.firmware) in result.stderr


def test_a_bad_plant_configuration_is_named_before_the_plant_starts(
    processes: Processes, link: SecuredLink
) -> None:
    broken = link.plant.parent / "plant-broken.json5"  # beside certs/
    broken.write_text(link.plant.read_text().replace("certs/ca.pem", "certs/missing-ca.pem"))
    result = run_firmware(
        processes,
        [*HELIX, *DURATION, "--zenoh-config", str(link.firmware), "--plant-zenoh-config",
         str(broken)],
        zenoh_listen=zenoh_endpoint("tls"),
    )  # fmt: skip
    assert result.returncode == 2, f"exit {result.returncode}, expected 2:\n{result.stderr}"
    for part in (str(broken), "transport/link/tls/root_ca_certificate", "missing-ca.pem"):
        assert part in result.stderr, f"{part!r} not named in: {result.stderr}"


def test_firmware_sim_refuses_a_configuration_that_cannot_work(
    processes: Processes, link: SecuredLink
) -> None:
    broken = link.firmware.parent / "firmware-broken.json5"  # beside certs/
    broken.write_text(link.firmware.read_text().replace("enable_mtls: true", "enable_mtls: false"))
    result = run_firmware(
        processes,
        [*HELIX, *DURATION, "--zenoh-config", str(broken), "--plant", "inproc"],
        zenoh_listen=zenoh_endpoint("tls"),
    )
    assert result.returncode == 2, f"exit {result.returncode}, expected 2:\n{result.stderr}"
    for part in (str(broken), "cert_common_names", "enable_mtls"):
        assert part in result.stderr, f"{part!r} not named in: {result.stderr}"


def test_plant_sim_refuses_a_configuration_that_cannot_work(
    processes: Processes, link: SecuredLink
) -> None:
    plant = processes.start(
        [*PLANT, "--zenoh-config", str(link.plant), "--zenoh-listen", zenoh_endpoint("tcp")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    _, stderr = plant.communicate(timeout=RUN_BOUND_S)
    assert plant.returncode == 2, f"plant-sim exit {plant.returncode}, expected 2:\n{stderr}"
    assert str(link.plant) in stderr and "transport/link/protocols" in stderr, stderr


INTRUDERS = ["no-certificate", "other-ca", "wrong-password", "credentials-without-acl"]


@pytest.mark.parametrize("intruder", INTRUDERS)
def test_a_peer_without_credentials_sees_nothing_and_changes_nothing(
    processes: Processes,
    link: SecuredLink,
    plain_run: dict[str, Any],
    tmp_path: Path,
    intruder: str,
) -> None:
    """Plant and firmware started apart (as on two hosts); the intruder connects to both
    before the flight and listens to every key of the contract through it."""
    acl = intruder != "credentials-without-acl"
    plant_config, firmware_config = (
        derived_config(tmp_path, shipped, acl=acl, **passwords(tmp_path, intruder, name))
        for shipped, name in ((link.plant, "fcsim-plant-1"), (link.firmware, "fcsim-fc-1"))
    )
    plant_endpoint, firmware_endpoint = zenoh_endpoint("tls"), zenoh_endpoint("tls")
    start_plant(processes, plant_config, plant_endpoint)

    other_ca = tmp_path / "other-ca"
    if intruder == "other-ca":
        certs.make_all(other_ca, ["1"])  # the right names, the wrong CA
    tls = {
        "no-certificate": {"root_ca_certificate": str(link.certs / "ca.pem")},
        "other-ca": identity(other_ca, "fcsim-fc-1"),
        "wrong-password": identity(link.certs, "fcsim-gcs-1"),
        "credentials-without-acl": identity(link.certs, "fcsim-gcs-1"),
    }[intruder]
    wrong = {"user": "fcsim-gcs-1", "password": "a guess"} if intruder == "wrong-password" else None
    session = zenoh.open(intruder_config([plant_endpoint, firmware_endpoint], tls, wrong))
    heard = Listener()
    out = tmp_path / "run.npz"
    try:
        session.declare_subscriber(f"{keys.KEY_ROOT}/**", heard)
        if not acl:
            wait_for_peer(session)  # the control: linked to the plant before the flight
        firmware = start_firmware(
            processes, firmware_config, plant_endpoint, firmware_endpoint, out
        )
        status, stderr = finish(firmware)
        peers = list(session.info.peers_zid())
    finally:
        session.close()  # type: ignore[no-untyped-call]
    assert status == 0, f"firmware exited {status}:\n{stderr}"
    if intruder == "credentials-without-acl":
        # The control: the same peer, let in, hears the vehicle.
        assert heard.samples, "a peer with a certificate and no access control heard nothing"
        return
    assert heard.samples == [], (
        f"{intruder}: heard {len(heard.samples)} samples, e.g. {heard.samples[:3]}"
    )
    assert peers == [], f"{intruder}: linked to {peers}"
    assert differing_array(load(out), plain_run) is None, f"{intruder}: the flight changed"


@pytest.mark.parametrize("access_control", [True, False], ids=["acl", "no-acl"])
def test_a_peer_with_credentials_but_no_right_cannot_drive_the_plant(
    processes: Processes,
    link: SecuredLink,
    plain_run: dict[str, Any],
    tmp_path: Path,
    access_control: bool,
) -> None:
    """A ground tool's certificate of the same CA (CN fcsim-gcs-1), linked to the plant before
    the flight, sends motor commands of tick 0 (each starts a new flight at full speed) and
    reset queries throughout it."""
    plant_endpoint = zenoh_endpoint("tls")
    start_plant(processes, derived_config(tmp_path, link.plant, acl=access_control),
                plant_endpoint)  # fmt: skip
    session = zenoh.open(intruder_config([plant_endpoint], identity(link.certs, "fcsim-gcs-1")))
    stop = threading.Event()
    sent = [0]

    def attack() -> None:
        motors = records.encode_motor_command(np.full(4, 600.0), True, 0, 0)
        reset = records.encode(records.ResetCommand(1), 0, 0)
        while not stop.is_set():
            session.put(keys.motors_key("1"), motors)
            for _reply in session.get(keys.reset_key("1"), payload=reset, timeout=0.05):
                pass
            sent[0] += 1
            time.sleep(0.001)

    attacker = threading.Thread(target=attack, name="attacker")
    try:
        wait_for_peer(session)  # linked: TLS let it in, whatever the access control says
        attacker.start()
        out = tmp_path / "run.npz"
        firmware = start_firmware(
            processes, link.firmware, plant_endpoint, zenoh_endpoint("tls"), out
        )
        status, stderr = finish(firmware)
    finally:
        stop.set()
        if attacker.is_alive():
            attacker.join()
        session.close()  # type: ignore[no-untyped-call]
    assert sent[0] > 0, "the attacker sent nothing: the test would show nothing"
    changed = status != 0 or differing_array(load(out), plain_run) is not None
    if access_control:
        assert status == 0, f"firmware exited {status}:\n{stderr}"
        assert not changed, f"the flight changed under {sent[0]} denied publications"
    else:
        assert changed, f"{sent[0]} publications without access control changed nothing"


def test_the_inbox_watchdog_still_times_out_under_access_control(link: SecuredLink) -> None:
    """Its wake-up is a session-local DELETE on the inbox's own key, which the access control
    (no rule allows a delete) must not filter: it never crosses a link."""
    config = build_config([zenoh_endpoint("tls")], config_file=str(link.firmware), vehicle="1")
    session = open_config(config, str(link.firmware))
    outcome: list[BaseException] = []
    try:
        inbox = Inbox(session, keys.state_key("1"))

        def receive() -> None:
            try:
                inbox.receive(0.2)
            except WireTimeoutError as error:
                outcome.append(error)

        receiver = threading.Thread(target=receive, daemon=True)
        receiver.start()
        receiver.join(LINK_BOUND_S)
        alive = receiver.is_alive()
        inbox.close()  # wakes a receive that is still blocked
        receiver.join()
    finally:
        close_session(session)
    assert not alive, f"receive(0.2) still blocked after {LINK_BOUND_S} s: the wake-up was filtered"
    assert outcome and "no sample within 0.2 s" in str(outcome[0]), outcome


def test_an_instance_finds_its_plant_and_flies_with_the_shipped_files(
    processes: Processes, link: SecuredLink, tmp_path: Path
) -> None:
    """``firmware-sim --instance 0`` asks every vehicle's plant info before it flies: the
    shipped files allow that one wider query, and the secured peers fly."""
    endpoint = zenoh_endpoint("tls")
    plant = processes.start(
        [*PLANT, "--lockstep", "--zenoh-config", str(link.plant), "--zenoh-listen", endpoint,
         "--zenoh-connect", "tls/127.0.0.1:1"],  # nothing there: the firmware connects to it
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    (tmp_path / "logs").mkdir()
    firmware = processes.start(
        [*FIRMWARE, "--instance", "0", "--zenoh-config", str(link.firmware), "--zenoh-connect",
         endpoint, "--mavlink", "none", *NO_LOGS, "--lockstep", "--trajectory", "hover",
         "--duration", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    status, stderr = finish(firmware)
    assert status == 0, f"the instance exited {status}:\n{stderr}"
    assert plant.poll() is None, "the plant stopped"
