"""The vehicle's MAVLink endpoint under a flood (issue 12, point 4): input is served within a
per-tick budget and the rest waits (its kernel drops counted), a flood on one link leaves
another served, and refused requests each get their protocol answer but a STATUSTEXT and a log
line only up to a per-peer rate, the rest counted and told once a second.

A real server on free loopback sockets, driven tick by tick by the test, with raw sockets
playing the flooding ground station. The budget's clock is a fake one that advances a fixed
step on every read, so what a tick may do is a count, never a race with the machine's speed.
"""

from __future__ import annotations

import gc
import logging
import select
import socket
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.autopilot import main as firmware
from firmware_sim.autopilot.flight import FlightLoop
from firmware_sim.autopilot.ground import ScriptedControl
from firmware_sim.mavlink import server as server_module
from firmware_sim.mavlink.interface import VehicleView
from firmware_sim.mavlink.link import MavlinkLinks
from firmware_sim.mavlink.server import MavlinkServer
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore
from firmware_sim.testing import free_port

pytestmark = pytest.mark.protocol

SYSTEM_ID = 1
GCS_SYSTEM, GCS_COMPONENT = 255, 190
STEP_NS = 20_000
"""What the fake budget clock advances on every read: each message dispatched reads it at
least once, so a budget of B ns admits at most B / STEP_NS messages."""
TICK_NS = 2_500_000
"""Time between two ticks (400 Hz)."""
BOUND_TICKS = 1000
"""Ticks a test may run to drain what it sent: reached only when something is broken."""


class StepClock:
    """A monotonic nanosecond clock that advances ``step_ns`` each time it is read."""

    def __init__(self, step_ns: int) -> None:
        self.now_ns = 0
        self.step_ns = step_ns

    def __call__(self) -> int:
        self.now_ns += self.step_ns
        return self.now_ns

    def advance(self, ns: int) -> None:
        """Time passing between ticks (a clock of step 0 moves only so)."""
        self.now_ns += ns


def view_at(time_us: int) -> VehicleView:
    return VehicleView(
        time_us=time_us, state=np.zeros(12), setpoint=np.zeros(10), control=np.zeros(31),
        plant_output=np.zeros(9), armed=False, mode=4, system_status=3, landed=True,
        plant_connected=True, home=(47.0, 8.0, 400.0), home_world=np.zeros(3),
    )  # fmt: skip


class Bench:
    """A server on a UDP and a TCP endpoint, a raw UDP socket to flood it, and a count of the
    messages the server dispatched."""

    def __init__(self, clock: StepClock) -> None:
        self.clock = clock
        self.links = MavlinkLinks(["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"], SYSTEM_ID)
        self.server = MavlinkServer(self.links, ParameterStore(PARAMETERS, None), ScriptedControl(),
                                    SYSTEM_ID, "1.0.0", budget_clock_ns=clock)  # fmt: skip
        self.dispatched: list[str] = []
        dispatch = self.server.dispatch

        def counted(peer: Any, message: Any) -> None:
            self.dispatched.append(message.get_type())
            dispatch(peer, message)

        self.server.dispatch = counted  # type: ignore[method-assign]
        self.udp_address = self.links.endpoints[0].local_address[:2]
        self.tcp_address = self.links.endpoints[1].local_address[:2]
        self.flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.flooder.bind(("127.0.0.1", 0))
        self.flooder.setblocking(False)
        # Room for every answer, so that the test reads all it was sent.
        self.flooder.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.encoder = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.answers: list[Any] = []
        self._parser = mavlink.MAVLink(None)

    def close(self) -> None:
        self.flooder.close()
        self.links.close()

    def flood(self, message: Any, count: int) -> None:
        """Send ``count`` copies of ``message``, one datagram each (they are in the vehicle's
        socket buffer when this returns: loopback delivers in the send)."""
        frame = bytes(message.pack(self.encoder))
        for _ in range(count):
            self.flooder.sendto(frame, self.udp_address)

    def read_answers(self) -> list[Any]:
        """What the vehicle sent the flooder since the last call."""
        new: list[Any] = []
        while True:
            try:
                data = self.flooder.recv(65536)
            except BlockingIOError:
                break
            for message in self._parser.parse_buffer(data) or []:
                new.append(message)
        self.answers.extend(new)
        return new


@pytest.fixture
def bench() -> Iterator[Bench]:
    made = Bench(StepClock(STEP_NS))
    yield made
    made.close()


def param_read(index: int) -> Any:
    return mavlink.MAVLink_param_request_read_message(SYSTEM_ID, 1, b"", index)


def test_a_tick_handles_input_within_its_budget_and_the_rest_waits_for_later_ticks(
    bench: Bench,
) -> None:
    sent = 120  # 5 ticks' worth, well inside a default socket buffer (~270 such datagrams)
    bench.flood(param_read(0), sent)
    server = bench.server
    service_limit = server_module.SERVICE_INPUT_BUDGET_NS // STEP_NS
    tick_limit = server_module.INPUT_BUDGET_PER_TICK_NS // STEP_NS

    server.service(view_at(0))
    in_service = len(bench.dispatched)
    # Reading takes from the budget too (the clock is read before each datagram), so the
    # tick's own pass may have spent its share on reading what the idle time then handles.
    assert in_service <= service_limit, (
        f"service() handled {in_service} messages; its budget allows at most {service_limit}"
    )
    server.serve_idle(deadline_ns=2**62)
    in_tick = len(bench.dispatched)
    assert 0 < in_tick <= tick_limit, (
        f"one tick handled {in_tick} messages; its budget allows at most {tick_limit}"
    )
    assert server.counters.input_budget_spent == 1
    assert server.serve_idle(deadline_ns=2**62) is False, "nothing more to do this tick"
    assert len(bench.dispatched) == in_tick, "the spent budget admits nothing more"
    assert server.wait_input(0.0) is False, "input waits for the next tick, unread"

    ticks = 1
    while len(bench.dispatched) < sent:
        assert ticks < BOUND_TICKS, f"{len(bench.dispatched)} of {sent} handled"
        before = len(bench.dispatched)
        server.service(view_at(ticks * 2500))
        server.serve_idle(deadline_ns=2**62)
        assert len(bench.dispatched) - before <= tick_limit, f"tick {ticks} over its budget"
        ticks += 1
    assert ticks >= sent / tick_limit
    values = [m for m in bench.read_answers() if m.get_type() == "PARAM_VALUE"]
    assert len(values) == sent, f"every request answered once: {len(values)} of {sent}"


def test_idle_output_stays_within_its_budget_and_the_rest_goes_out_at_later_ticks() -> None:
    # Each clock reading a round's worth of time, so that one tick's idle budget holds
    # fewer rounds than the parameter list needs.
    step_ns = server_module.IDLE_OUTPUT_BUDGET_PER_TICK_NS // 10
    bench = Bench(StepClock(step_ns))
    try:
        bench.flood(mavlink.MAVLink_param_request_list_message(SYSTEM_ID, 1), 1)
        per_tick = server_module.PARAM_BUDGET_PER_TICK
        rounds = server_module.IDLE_OUTPUT_BUDGET_PER_TICK_NS // step_ns
        limit = per_tick + rounds * server_module.IDLE_PUMP_BATCH
        total = len(PARAMETERS)
        assert limit < total, "the test needs a list longer than one tick's output"
        values: list[Any] = []
        held_back = 0
        for tick in range(BOUND_TICKS):
            if len(values) == total:
                break
            bench.server.service(view_at(tick * 2500))
            more = bench.server.serve_idle(deadline_ns=2**62)
            new = [m for m in bench.read_answers() if m.get_type() == "PARAM_VALUE"]
            assert len(new) <= limit, f"tick {tick}: {len(new)} PARAM_VALUEs, limit {limit}"
            if bench.server.params.pending:
                assert more is False, "the budget is spent: nothing more to do this tick"
                held_back += bool(new)
            values += new
        assert held_back > 0, "some tick had more to send than its budget"
        assert sorted(m.param_index for m in values) == list(range(total)), "each one once"
    finally:
        bench.close()


def test_without_a_flood_a_tick_handles_everything_that_arrived(bench: Bench) -> None:
    bench.flood(param_read(1), 3)
    bench.server.service(view_at(0))
    bench.server.serve_idle(deadline_ns=2**62)
    assert bench.dispatched == ["PARAM_REQUEST_READ"] * 3
    assert bench.server.counters.input_budget_spent == 0


def test_input_that_does_not_back_up_is_served_whatever_the_budget() -> None:
    step_ns = server_module.INPUT_BUDGET_PER_TICK_NS // 2  # two clock reads spend it
    bench = Bench(StepClock(step_ns))
    try:
        bench.flood(param_read(1), 3)  # fewer than a slice: the first read drains the socket
        bench.server.service(view_at(0))
        bench.server.serve_idle(deadline_ns=2**62)
        assert bench.dispatched == ["PARAM_REQUEST_READ"] * 3, bench.dispatched
        assert bench.server.counters.input_budget_spent == 0
    finally:
        bench.close()


def _tcp_station(bench: Bench) -> socket.socket:
    """A raw TCP ground station, accepted and heard by the vehicle."""
    station = socket.create_connection(bench.tcp_address, timeout=5.0)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
    station.sendall(bytes(heartbeat.pack(bench.encoder)))
    for _ in range(BOUND_TICKS):
        if any(p.counters.received for p in bench.links.peers if p.kind == "tcpin"):
            return station
        bench.links.wait_readable(0.05)
        bench.links.poll(0.0)
    raise AssertionError("the vehicle never heard the TCP station")


def test_a_flood_on_udp_leaves_the_tcp_link_read_in_every_slice(bench: Bench) -> None:
    station = _tcp_station(bench)
    try:
        bench.flood(param_read(0), 200)
        request = mavlink.MAVLink_param_request_read_message(SYSTEM_ID, 1, b"SMC_Z_K", -1)
        station.sendall(bytes(request.pack(bench.encoder)))
        tcp_socket = bench.links.sockets()[-1]
        readable, _, _ = select.select([tcp_socket], [], [], 5.0)
        assert readable, "the TCP request never reached the vehicle's socket"
        slice_reads = server_module.READS_PER_SLICE
        received = bench.links.poll(0.0, slice_reads)
        kinds = [(peer.kind.value, message.get_type()) for peer, message in received]
        assert ("tcpin", "PARAM_REQUEST_READ") in kinds, kinds
        udp = [kind for kind in kinds if kind[0] == "udpin"]
        assert len(udp) == slice_reads, f"one slice of the flood: {kinds}"
        assert bench.links.more_input, "the flood is still waiting"
    finally:
        station.close()


def test_a_poll_stops_reading_as_soon_as_its_caller_says_so(bench: Bench) -> None:
    bench.flood(param_read(0), 10)
    asked: list[int] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 3  # three reads, then the budget is spent

    received = bench.links.poll(0.0, 100, stop)
    assert len(received) == 3, f"{len(received)} messages read after the caller said stop"
    assert bench.links.stopped, "the poll says it was stopped, the rest still waiting"
    assert len(bench.links.poll(0.0)) == 7, "and is read by the next poll"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL is Linux's")
def test_datagrams_a_full_socket_buffer_dropped_are_counted() -> None:
    with MavlinkLinks(["udpin:127.0.0.1:0"], SYSTEM_ID) as links:
        links.sockets()[0].setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        encoder = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        frame = bytes(param_read(0).pack(encoder))
        sent = 2000
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flooder:
            for _ in range(sent):
                flooder.sendto(frame, links.endpoints[0].local_address[:2])
        taken = 0
        while batch := links.poll(0.0):
            taken += len(batch)
        # The count comes with a datagram queued after the drops: send one more.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flooder:
            flooder.sendto(frame, links.endpoints[0].local_address[:2])
        taken += len(links.poll(0.0))
        dropped = links.counters.udp_kernel_drops
        assert dropped > 0, "a 4 kB buffer cannot hold 2000 datagrams"
        assert taken + dropped == sent + 1, f"read {taken} + dropped {dropped} != sent {sent + 1}"


def _unknown_param_set() -> Any:
    return mavlink.MAVLink_param_set_message(
        SYSTEM_ID, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32
    )


def test_refused_requests_get_every_answer_but_texts_and_log_lines_only_up_to_a_rate(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bench = Bench(StepClock(0))  # a budget that never ends: all of them in one tick
    try:
        burst, rate = server_module.REFUSAL_TEXT_BURST, server_module.REFUSAL_TEXTS_PER_S
        told: list[tuple[int, str]] = []
        bench.server.text_listeners.append(lambda severity, text: told.append((severity, text)))
        refused = 100
        bench.flood(_unknown_param_set(), refused)
        with caplog.at_level(logging.INFO, logger="mavlink"):
            bench.server.service(view_at(0))
        answers = bench.read_answers()
        errors = [m for m in answers if m.get_type() == "PARAM_ERROR"]
        texts = [m for m in answers if m.get_type() == "STATUSTEXT"]
        assert len(errors) == refused, "every refused set still gets its PARAM_ERROR"
        assert len(texts) == burst, f"{len(texts)} STATUSTEXTs, limit {burst}"
        assert len(told) == burst, "the onboard log gets what was sent, no more"
        lines = [r for r in caplog.records if "no such parameter" in r.getMessage()]
        assert len(lines) == burst, f"{len(lines)} log lines for {refused} refusals"
        assert bench.server.counters.texts_held == refused - burst

        caplog.clear()
        bench.clock.advance(TICK_NS)
        with caplog.at_level(logging.INFO, logger="mavlink"):
            bench.server.service(view_at(server_module.HELD_TEXTS_REPORT_US))
        summary = "".join(m.text for m in bench.read_answers() if m.get_type() == "STATUSTEXT")
        assert summary == told[-1][1], "the report is a STATUSTEXT"
        assert summary.startswith(f"{refused - burst} refusals to 127.0.0.1:"), summary
        assert [r.getMessage() for r in caplog.records] == [told[-1][1]], "one line, the same"

        # The bucket refills at `rate` a second of vehicle time, up to the burst.
        quiet_s = 2 * burst // rate
        bench.flood(_unknown_param_set(), 2 * burst)
        bench.clock.advance(TICK_NS)
        bench.server.service(view_at(quiet_s * 1_000_000))
        texts = [m for m in bench.read_answers() if m.get_type() == "STATUSTEXT"]
        assert len(texts) == burst, f"{len(texts)} texts after {quiet_s} s quiet: the burst"
        bench.flood(_unknown_param_set(), rate)
        bench.clock.advance(TICK_NS)
        bench.server.service(view_at(quiet_s * 1_000_000 + 500_000))
        texts = [m for m in bench.read_answers() if m.get_type() == "STATUSTEXT"]
        assert len(texts) == rate // 2, f"{len(texts)} texts half a second later, {rate}/s"
    finally:
        bench.close()


def test_texts_the_vehicle_says_of_its_own_are_never_limited(bench: Bench) -> None:
    bench.flood(param_read(0), 1)
    bench.server.service(view_at(0))  # the flooder is a peer now, reached by broadcasts
    bench.read_answers()
    for number in range(3 * server_module.REFUSAL_TEXT_BURST):
        bench.server.statustext(mavlink.MAV_SEVERITY_INFO, f"vehicle text {number}")
    texts = [m for m in bench.read_answers() if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 3 * server_module.REFUSAL_TEXT_BURST
    assert bench.server.counters.texts_held == 0


def test_the_firmware_freezes_its_start_out_of_the_collector_before_the_first_tick(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the start's objects (modules, kernels, the boot) frozen, a full collection walks
    only what the flight allocated: 1-2 ms, where it took 76-117 ms, 30-47 realtime ticks."""
    frozen_at_first_tick: list[int] = []
    fly = FlightLoop.run

    def counting_run(self: FlightLoop, *arguments: Any, **options: Any) -> Any:
        frozen_at_first_tick.append(gc.get_freeze_count())
        return fly(self, *arguments, **options)

    monkeypatch.setattr(FlightLoop, "run", counting_run)
    gc.unfreeze()  # whatever an earlier test in this process froze
    try:
        code = firmware.main(
            ["--lockstep", "--duration", "0.05", "--plant", "inproc", "--mavlink", "none",
             "--log-dir", "none", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
        )  # fmt: skip
    finally:
        gc.unfreeze()
    assert code == 0
    [frozen] = frozen_at_first_tick
    assert frozen > 50_000, f"{frozen} objects frozen at the first tick"
