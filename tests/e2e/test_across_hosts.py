"""Vehicles across hosts: network namespaces joined by veth pairs stand for the hosts, and every
zenoh link goes through one router with mutual TLS and access control (docs/across-hosts.md).

The hosts: ``hub`` (a bridge, and the router on 10.77.0.1: ``python -m
firmware_sim.wire.router``), ``plant`` (``plant-sim --vehicles 2``, one process for both
vehicles), ``fc0`` and ``fc1`` (``firmware-sim --instance 0`` and ``--instance 1``, MAVLink
``tcpin`` on their own address), ``gcs`` (the ground station: this test's pymavlink
connections, whose sockets are made inside that namespace, and a zenoh listener). Namespace
names are unique per run and always removed; a machine that refuses ``ip netns add`` (not
root) skips, saying so.

- lockstep: both vehicles, driven over TCP from the ground station's namespace, take off and
  reach their hover height;
- realtime: the same; a client with another vehicle's certificate, subscribed to vehicle 1's
  state through the router, hears nothing while vehicle 1's own certificate hears it; the
  router killed in flight gives each firmware the plant-loss failsafe (STATUSTEXT, CRITICAL),
  and a new router on the same endpoint gives the link back (the firmware says so, the
  heartbeat leaves CRITICAL).
"""

import contextlib
import ctypes
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from firmware_sim.wire import certs, router
from tests.support import Processes

HUB_ADDRESS = "10.77.0.1"
ADDRESSES = {"plant": "10.77.0.2", "fc0": "10.77.0.3", "fc1": "10.77.0.4", "gcs": "10.77.0.5"}
"""Each host's address on the hub's bridge (the namespaces are private to the run, so fixed
addresses clash with nothing)."""
ROUTER_ENDPOINT = f"tls/{HUB_ADDRESS}:7447"
MAVLINK_PORT = 5760
HOVER_M = 2.0
BOUND_S = 90.0
"""Bound on each wait, so that a broken build fails instead of hanging; never a speed
assertion."""
CLONE_NEWNET = 0x40000000
CRITICAL = mavutil.mavlink.MAV_STATE_CRITICAL
STANDBY = mavutil.mavlink.MAV_STATE_STANDBY
GUIDED = 4


def ip(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *arguments], capture_output=True, text=True, check=False)


def must(*arguments: str) -> None:
    result = ip(*arguments)
    assert result.returncode == 0, f"ip {' '.join(arguments)}: {result.stderr.strip()}"


@dataclass
class Hosts:
    """The namespaces of one run, their certificates and zenoh configurations."""

    token: str
    folder: Path

    def name(self, host: str) -> str:
        return f"fcsim-{self.token}-{host}"

    def run_in(self, host: str, command: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name(host), *command]

    def build(self) -> None:
        hub = self.name("hub")
        must("netns", "add", hub)
        must("-n", hub, "link", "set", "lo", "up")
        must("-n", hub, "link", "add", "br0", "type", "bridge")
        must("-n", hub, "addr", "add", f"{HUB_ADDRESS}/24", "dev", "br0")
        must("-n", hub, "link", "set", "br0", "up")
        for host, address in ADDRESSES.items():
            name = self.name(host)
            must("netns", "add", name)
            must("-n", name, "link", "set", "lo", "up")
            # Made in the hub with its far end in the host: no name lands in the root namespace.
            must("-n", hub, "link", "add", f"v-{host}", "type", "veth", "peer", "name", "eth0",
                 "netns", name)  # fmt: skip
            must("-n", hub, "link", "set", f"v-{host}", "master", "br0", "up")
            must("-n", name, "addr", "add", f"{address}/24", "dev", "eth0")
            must("-n", name, "link", "set", "eth0", "up")

    def remove(self) -> None:
        for host in ("hub", *ADDRESSES):
            ip("netns", "del", self.name(host))

    @contextlib.contextmanager
    def inside(self, host: str) -> Iterator[None]:
        """Run this thread in ``host``'s namespace: the sockets made meanwhile stay there."""
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        target = os.open(f"/run/netns/{self.name(host)}", os.O_RDONLY)
        try:
            if libc.setns(target, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), f"setns into {self.name(host)}")
            try:
                yield
            finally:
                assert libc.setns(own, CLONE_NEWNET) == 0, "setns back to the test's namespace"
        finally:
            os.close(own)
            os.close(target)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Hosts]:
    token = secrets.token_hex(3)
    if shutil.which("ip") is None:
        pytest.skip("no ip command (iproute2) to build network namespaces with")
    probe = ip("netns", "add", f"fcsim-{token}-probe")
    if probe.returncode != 0:
        pytest.skip(f"ip netns add is refused here ({probe.stderr.strip()}): needs root")
    ip("netns", "del", f"fcsim-{token}-probe")
    folder = tmp_path_factory.mktemp("hosts")
    # The router's certificate names the address the clients connect to; one certificate
    # for the plant process of both vehicles; fcsim-gcs-1, a ground tool's, has no rights.
    certs.make_all(folder / "certs", ["1", "2"], [router.ROUTER_NAME, router.WORLD_PLANT_NAME,
                   "fcsim-gcs-1"], hosts=[HUB_ADDRESS])  # fmt: skip
    router.write_configs(folder, ["1", "2"])
    built = Hosts(token, folder)
    try:
        built.build()
        yield built
    finally:
        built.remove()


class Fleet:
    """The router, the plant and two firmware instances of one flight, on ``hosts``."""

    def __init__(self, hosts: Hosts, processes: Processes, folder: Path, clock: list[str]):
        self.hosts, self.processes, self.folder, self.clock = hosts, processes, folder, clock
        self.router: subprocess.Popen[str] | None = None
        self.routers = 0
        self.firmware: list[subprocess.Popen[str]] = []

    def log(self, name: str) -> Path:
        return self.folder / f"{name}.log"

    def start(self, host: str, name: str, command: list[str]) -> subprocess.Popen[str]:
        with self.log(name).open("w") as log:
            return self.processes.start(
                self.hosts.run_in(host, [sys.executable, "-m", *command]),
                stdout=log, stderr=subprocess.STDOUT, cwd=self.folder,
                env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])},
            )  # fmt: skip

    def start_router(self) -> None:
        self.routers += 1
        name = f"router-{self.routers}"
        self.router = self.start("hub", name, [
            "firmware_sim.wire.router", "run", "--zenoh-config",
            str(self.hosts.folder / "router.json5"), "--listen", ROUTER_ENDPOINT])  # fmt: skip
        wait(f"{name} listening", lambda: "router listening" in self.log(name).read_text())

    def start_all(self) -> None:
        (self.folder / "logs").mkdir(parents=True, exist_ok=True)
        self.start_router()
        client = ["--zenoh-connect", ROUTER_ENDPOINT, "--offset-line", "90,5"]
        self.start("plant", "plant", [
            "firmware_sim.plant", "--vehicles", "2", *self.clock, *client,
            "--zenoh-config", str(self.hosts.folder / "plant-world-client.json5")])  # fmt: skip
        for instance in (0, 1):
            host = f"fc{instance}"
            self.firmware.append(self.start(host, host, [
                "firmware_sim.autopilot", "--instance", str(instance), *self.clock, *client,
                "--zenoh-config", str(self.hosts.folder / f"firmware-{instance + 1}-client.json5"),
                "--mavlink", f"tcpin:{ADDRESSES[host]}:{MAVLINK_PORT}", "--log-dir", "none",
            ]))  # fmt: skip

    def logs(self) -> str:
        return "\n".join(
            f"--- {path.name}:\n{path.read_text(errors='replace')[-1500:]}"
            for path in sorted(self.folder.glob("*.log"))
        )


def wait(what: str, condition: Callable[[], bool]) -> None:
    deadline = time.monotonic() + BOUND_S
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {BOUND_S:g} s"
        time.sleep(0.05)


class Ground:
    """A ground station's pymavlink link to one vehicle (system ``system``) over TCP."""

    def __init__(self, fleet: Fleet, instance: int) -> None:
        self.fleet, self.system = fleet, instance + 1
        self.texts: list[str] = []
        url = f"tcp:{ADDRESSES[f'fc{instance}']}:{MAVLINK_PORT}"
        deadline = time.monotonic() + BOUND_S
        with fleet.hosts.inside("gcs"):
            while True:
                try:
                    self.conn: Any = mavutil.mavlink_connection(url, source_system=255, retries=0)
                    break
                except ConnectionRefusedError:
                    assert time.monotonic() < deadline, f"{url}: no listener\n{fleet.logs()}"
                    assert fleet.firmware[instance].poll() is None, fleet.logs()
                    time.sleep(0.1)  # the firmware opens its listener after its imports

    def wait(self, what: str, condition: Callable[[Any], bool]) -> Any:
        deadline = time.monotonic() + BOUND_S
        while time.monotonic() < deadline:
            message = self.conn.recv_match(blocking=True, timeout=0.5)
            if message is None or message.get_srcSystem() != self.system:
                continue
            if message.get_type() == "STATUSTEXT":
                self.texts.append(str(message.text))
            if condition(message):
                return message
        raise AssertionError(
            f"vehicle {self.system}: {what} not within {BOUND_S:g} s; texts {self.texts}\n"
            f"{self.fleet.logs()}"
        )

    def text(self, fragment: str) -> None:
        self.wait(f"STATUSTEXT {fragment!r}",
                  lambda m: m.get_type() == "STATUSTEXT" and fragment in m.text)  # fmt: skip

    def heartbeat(self, what: str, condition: Callable[[Any], bool]) -> Any:
        return self.wait(what, lambda m: m.get_type() == "HEARTBEAT" and condition(m))

    def command(self, command: int, *params: float) -> None:
        values = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(self.system, 1, command, 0, *values)
        ack = self.wait(f"ACK of {command}", lambda m: m.get_type() == "COMMAND_ACK"
                        and m.command == command)  # fmt: skip
        assert ack.result == 0, f"vehicle {self.system}: command {command} refused: {ack}"

    def take_off(self) -> None:
        self.heartbeat("STANDBY", lambda m: m.system_status == STANDBY)
        self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOVER_M)

    def hovering(self) -> float:
        """The height once within 0.15 m of the hover height."""
        message = self.wait(f"{HOVER_M} m ± 0.15", lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                            and abs(m.relative_alt / 1000 - HOVER_M) < 0.15)  # fmt: skip
        return float(message.relative_alt / 1000)


def fly_both(fleet: Fleet) -> list[Ground]:
    fleet.start_all()
    grounds = [Ground(fleet, instance) for instance in (0, 1)]
    for ground in grounds:
        ground.take_off()
    heights = [ground.hovering() for ground in grounds]
    print(f"both vehicles hover through the router: {heights} m")
    return grounds


def test_two_vehicles_on_four_hosts_fly_in_lockstep_through_the_router(
    hosts: Hosts, processes: Processes, tmp_path: Path
) -> None:
    grounds = fly_both(Fleet(hosts, processes, tmp_path, ["--lockstep"]))
    for ground in grounds:
        ground.conn.close()


LISTENER = textwrap.dedent(
    """
    import json, os, sys, time
    from firmware_sim.wire import router, transport
    folder, key, endpoint, wanted, bound_s = sys.argv[1:6]
    heard = {}
    sessions = []
    for name in ("fcsim-fc-2", "fcsim-gcs-1", "fcsim-fc-1"):  # the rightful one last
        path = f"{folder}/listener-{name}.json5"
        with open(path, "w") as config:
            json.dump(router.client_config(name, f"{folder}/certs"), config)
        session = transport.open_session((), [endpoint], path)
        heard[name] = 0
        def count(sample, name=name):
            heard[name] += 1
        sessions.append((session, session.declare_subscriber(key, count)))
    deadline = time.monotonic() + float(bound_s)
    while heard["fcsim-fc-1"] < int(wanted) and time.monotonic() < deadline:
        time.sleep(0.05)
    print(json.dumps(heard), flush=True)
    os._exit(0)  # closing three sessions adds nothing to the answer, and may take long
    """
)


def test_realtime_through_the_router_a_wrong_peer_hears_nothing_and_a_router_restart_recovers(
    hosts: Hosts, processes: Processes, tmp_path: Path
) -> None:
    fleet = Fleet(hosts, processes, tmp_path, [])
    grounds = fly_both(fleet)
    # Subscribed to vehicle 1's state before the rightful listener, so that it had every
    # chance: another vehicle's firmware and a ground tool, both with certificates of the CA.
    listener = subprocess.run(
        hosts.run_in("gcs", [sys.executable, "-c", LISTENER, str(hosts.folder),
                     "fcsim/v1/1/plant/state", ROUTER_ENDPOINT, "200", str(BOUND_S)]),
        capture_output=True, text=True, timeout=BOUND_S * 2, check=False,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])},
    )  # fmt: skip
    assert listener.returncode == 0, listener.stderr
    heard = json.loads(listener.stdout.strip().splitlines()[-1])
    assert heard["fcsim-fc-1"] >= 200, f"vehicle 1's firmware identity heard {heard}"
    assert heard["fcsim-fc-2"] == 0, f"vehicle 2's firmware heard vehicle 1's state: {heard}"
    assert heard["fcsim-gcs-1"] == 0, f"a ground tool's certificate heard the state: {heard}"

    assert fleet.router is not None
    fleet.router.send_signal(signal.SIGKILL)
    fleet.router.wait(BOUND_S)
    for ground in grounds:
        ground.text("Failsafe: plant state lost, motors idle")
        lost = ground.heartbeat("CRITICAL", lambda m: m.system_status == CRITICAL)
        assert lost.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "disarmed by the loss"
    fleet.start_router()  # the same endpoint, a new process: the clients reconnect by themselves
    for ground in grounds:
        ground.text("Plant link restored")
        ground.heartbeat("no longer CRITICAL", lambda m: m.system_status != CRITICAL)
    assert all(process.poll() is None for process in fleet.firmware), fleet.logs()
    plant_log = fleet.log("plant").read_text()
    print("the plant during the router's absence:",
          [line for line in plant_log.splitlines() if "lost" in line])  # fmt: skip
    for ground in grounds:
        ground.conn.close()
