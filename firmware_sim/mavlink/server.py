"""The vehicle's MAVLink endpoint: dispatch, heartbeat, streams, output pumps.

Two entry points, both called by the flight loop between control ticks (never during one),
so a parameter, command or mission change always takes effect at a tick boundary and there is
no second thread to compete with the control loop:

- :meth:`MavlinkServer.service`, once per tick with the vehicle's view: it reads what arrived
  on every link (non-blocking, a few reads a socket at a time), hands each message to the
  ``handle_<message_name>`` method of the service that owns it (for at most
  ``SERVICE_INPUT_BUDGET_NS``), sends the heartbeat and, to each link, the streams due on it
  in vehicle time, repeats timed-out mission requests, and gives every output pump its
  per-tick budget.
- :meth:`MavlinkServer.serve_idle`, in the idle time before the next tick (the flight loop
  decides when: see ``firmware_sim.autopilot.flight``): it reads and dispatches what arrived
  and runs the output pumps, starting nothing after the deadline it is given, and says
  whether output is still pending (so it wants to be called again without waiting for
  input). :meth:`MavlinkServer.wait_input` waits for input in between. This is what lets a
  request/response protocol (a mission transfer) advance many items per tick.

Input that backs up (a read leaves a socket with more to read), in both, is served within one
budget a tick (``INPUT_BUDGET_PER_TICK_NS``, checked before each read and each message):
under a flood the loop reads what the budget allows and sleeps the rest of the tick as an
idle loop does, and the rest of the flood waits in the kernel's socket buffers, which drop
what overflows (counted, ``LinkCounters.udp_kernel_drops``; ticks that ran out of budget are
counted in ``ServerCounters.input_budget_spent``); a request/response exchange, which finds
the sockets empty after each read, is served as it comes. Each socket is read in turn, a few
reads at a time, so a flood on one link leaves the others served; a datagram of a message no service
handles is counted and never decoded (``MavlinkLinks.accepted_ids``). What a flood makes the
vehicle say is bounded too: every request gets its protocol answer, but the STATUSTEXTs (and
log lines) of its refusals are limited per peer (``REFUSAL_TEXTS_PER_S``), the rest counted
(``ServerCounters.texts_held``) and told once a second.

An output pump is a queue of messages that a request started (the parameter list; a log
download) and that goes out a budget at a time: ``pump(budget) -> bool`` sends at most
``budget`` messages and returns whether more could go now (a log download paced to a ground
station's rate, or held by a full socket, says False while it waits: the next tick's call
sends it, and the idle time is not spent polling it). Register one with
:meth:`MavlinkServer.add_pump`, with the size of its idle-time rounds (a datagram's worth of
LOG_DATA for the log pump). The idle-time rounds of all pumps together start only within
``IDLE_OUTPUT_BUDGET_PER_TICK_NS`` a tick.

Parameter changes are two-phase (``ParameterStore.request``): in realtime a set is answered
once a background thread has written it to the parameter file. Both entry points first apply
what has become durable (``apply_durable``: the PARAM_VALUE echo and broadcast, the COMMAND_ACK
of a command that set parameters), and while sets are pending the server dispatches only
further PARAM_SETs (they join the same coalesced write) and keeps every other message until
the sets are answered, so answers still come in the order of the requests (a PARAM_REQUEST_READ
after a PARAM_SET sees the new value, after its echo). Meanwhile :meth:`wait_input` waits for
the write rather than for input, so the echo goes out as soon as the write ends, not a tick
later. In lockstep nothing is written in the background and none of this changes anything.

Once a reboot is accepted (it happens at the end of the tick), the boot handles no further
input: what is read stays in the backlog, and the next boot's server takes it
(:meth:`MavlinkServer.take_backlog`) and handles it first. An arm sent right behind the reboot
was ACCEPTED by the ending boot, and the new one came up disarmed.

Messages addressed to another system are dropped, as the spec says; an error while handling a
message is logged and reported in STATUSTEXT, and never escapes into the control loop.

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.commands import CommandService
from firmware_sim.mavlink.identity import heartbeat_message
from firmware_sim.mavlink.interface import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    Outcome,
    ParameterTable,
    VehicleControl,
    VehicleView,
)
from firmware_sim.mavlink.link import MavlinkLinks, Peer
from firmware_sim.mavlink.logs import FRAMES_PER_DATAGRAM, LogService, LogStorage, NoLogs
from firmware_sim.mavlink.missions import MissionItem, MissionProtocol
from firmware_sim.mavlink.params import ParameterService
from firmware_sim.mavlink.signing import SigningService
from firmware_sim.mavlink.telemetry import BUILDERS, LinkStreams

log = logging.getLogger("mavlink")

HEARTBEAT_INTERVAL_US = 1_000_000
PARAM_BUDGET_PER_TICK = 4
"""PARAM_VALUE messages sent per tick: 1600 a second at 400 Hz (the whole table in under 50 ms
even with no idle time; the idle time sends most of it) while a tick's MAVLink work stays a
small part of its period."""
LOG_BUDGET_PER_SERVICE = 3 * FRAMES_PER_DATAGRAM
"""LOG_DATA packets sent per tick (36: three full UDP datagrams): 14400 a second (1.3 MB/s) at
400 Hz, about 100 µs of a tick; more go out in the idle time between ticks, as the peers'
paces allow."""
INPUT_POLL_INTERVAL_NS = 200_000
"""The sockets are read at most this often (wall clock). A realtime tick is longer, so it
reads every tick; lockstep ticks faster than real time may be a few tens of µs apart, and
reading on every one of them would cost more than the tick's control work. A message waits
at most 0.2 ms more, far under any ground station's retry time."""
INPUT_BUDGET_PER_TICK_NS = 250_000
"""Wall time per tick that reading and handling backed-up input may take, the tick's
:meth:`MavlinkServer.service` and the idle time after it together (a tenth of a 400 Hz
tick). Input is backed up when a read leaves a socket with more to read: it arrives faster
than the vehicle serves it (a flood). The rest then waits for the next tick in the kernel's
socket buffers, which drop what overflows (a UDP sender's loss, as on a saturated radio,
counted in ``LinkCounters.udp_kernel_drops``; a TCP sender is slowed), not in this
process's memory and not in the loop's time: under a flood (50 000 frames a second) the
loop reads what the budget allows and sleeps the rest of the tick like an idle one. A
request/response exchange (a mission transfer, item by item) drains the sockets at each read
and is served as it comes until the idle margin, at the ground station's pace."""
SERVICE_INPUT_BUDGET_NS = 100_000
"""Of the tick's input budget, what :meth:`MavlinkServer.service` may use before it sends the
heartbeat and the streams due (so they never wait behind input), and the shorter a tick's own
work, the less a stall of the machine (another process, the hypervisor) makes it overrun; the
rest is for the idle time (:meth:`MavlinkServer.serve_idle`)."""
READS_PER_SLICE = 4
"""Datagrams or TCP reads taken from each socket per read, dispatched before the next. The
budget is checked before each datagram or TCP read and each message, and what was read when
it ends stays in the backlog for the next tick."""
REFUSAL_TEXTS_PER_S = 10
"""STATUSTEXTs (each with its log line) a second that requests from one peer may cause, in
vehicle time, after a burst of :data:`REFUSAL_TEXT_BURST`: a ground station hears why a
request was refused, a flood of refused requests costs no STATUSTEXT and no log line per
message. Every request still gets its protocol answer (COMMAND_ACK, PARAM_ERROR,
MISSION_ACK). What the limit holds back is counted (``ServerCounters.texts_held``) and told
once a second, per peer, in one line and one STATUSTEXT."""
REFUSAL_TEXT_BURST = 20
HELD_TEXTS_REPORT_US = 1_000_000
"""How often (vehicle time) the texts held back for a peer are told."""
IDLE_OUTPUT_BUDGET_PER_TICK_NS = 1_000_000
"""Wall time per tick the output pumps may take in the idle time (rounds start only within
it): 40 % of a 400 Hz tick, so that queued output that a flood keeps asking for (a parameter
list requested again and again) cannot keep the loop busy until the next tick, while a log
download to a fast reader is limited by the reader. At 250 µs it was limited here instead:
``benchmarks.log_download --size-mb 3 --runs 3`` on a quiet machine (load 0.0-1.1) gave the
vehicle's send rate to a bare TCP reader 1.88 MB/s, gcs over TCP 1.63, over UDP 1.46, MAVSDK
0.90; at 1 ms in the next run 3.27, 2.40, 1.83 and 1.23."""
IDLE_PUMP_BATCH = 4
"""Messages each output pump sends per round in the idle time, unless it says otherwise
(:meth:`MavlinkServer.add_pump`); the deadline is checked between rounds, so a round must stay
well inside the idle margin (a PARAM_VALUE takes ~20 µs)."""
LOG_IDLE_BATCH = FRAMES_PER_DATAGRAM
"""LOG_DATA per idle round: one full UDP datagram (12 packed frames, ~50 µs)."""


class OutputPump(Protocol):
    """Queued output sent a budget at a time (see the module docstring)."""

    def __call__(self, budget: int) -> bool:
        """Send at most ``budget`` queued messages; True while more could go now."""
        ...


STATUSTEXT_CHUNK = 50


@dataclass
class ServerCounters:
    """What the endpoint's budgets and limits held back."""

    input_budget_spent: int = 0
    """Ticks whose input budget (:data:`INPUT_BUDGET_PER_TICK_NS`) ended with input left."""
    texts_held: int = 0
    """STATUSTEXTs caused by a peer's requests and not sent, nor logged, by the per-peer limit
    (:data:`REFUSAL_TEXTS_PER_S`)."""


@dataclass
class _TextAllowance:
    """One peer's token bucket of request-caused STATUSTEXTs, in vehicle time."""

    tokens: float
    at_us: int
    held: int = 0
    """Texts held back since the last report."""
    reported_us: int = 0


class MavlinkServer:
    """Every ground station's view of one vehicle."""

    def __init__(
        self,
        links: MavlinkLinks,
        store: ParameterTable,
        vehicle: VehicleControl,
        system_id: int,
        software_version: str,
        on_mission_change: Callable[[list[MissionItem]], None] = lambda items: None,
        wall_clock: Callable[[], float] = time.monotonic,
        log_storage: LogStorage | None = None,
        budget_clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.links = links
        self.store = store
        self.system_id = system_id
        self.streams = LinkStreams()
        self.params = ParameterService(store, self.send, self.statustext)
        self.missions = MissionProtocol(
            self.send,
            self.statustext,
            lambda: store.count,
            on_mission_change,
            wall_clock,
            capacity=lambda: int(store.get("MIS_CAPACITY")),
        )
        self.commands = CommandService(
            vehicle,
            self.streams,
            lambda: self.system_id,
            self.send,
            self.statustext,
            software_version,
            lambda: self.missions.current,
            self._set_mission_current,
        )
        self._wall_clock = wall_clock
        self._budget_clock_ns = budget_clock_ns
        """The clock of the input budget and of serve_idle's deadline (the pacer's)."""
        self.gcs_heard_at: float | None = None
        """Wall-clock time of the last ground-station HEARTBEAT, None before the first."""
        self._next_heartbeat_us = 0
        self._statustext_id = 0
        self.text_listeners: list[Callable[[int, str], None]] = []
        """Called with (severity, text) of every STATUSTEXT sent (the onboard log)."""
        self.logs = LogService(
            log_storage if log_storage is not None else NoLogs(), links, self.send, self.statustext
        )
        self.signing = SigningService(links.signing, self.statustext, lambda: self.system_id)
        """SETUP_SIGNING, and the STATUSTEXT of what signing dropped."""
        self._handlers: dict[str, Callable[[Peer, Any], None]] = {}
        services = [self.params, self.commands, self.missions, self.signing, self.logs]
        for service in services:
            for attribute in dir(service):
                if attribute.startswith("handle_"):
                    self._handlers[attribute[len("handle_") :].upper()] = getattr(
                        service, attribute
                    )
        store.subscribe(lambda name, value: self.params.broadcast(name))
        links.accepted_ids = frozenset(
            getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (*self._handlers, "HEARTBEAT")
        )
        self.counters = ServerCounters()
        self._pumps: list[tuple[OutputPump, int, int]] = []
        self._backlog: deque[tuple[Peer, Any]] = deque()
        """Messages read but not yet dispatched: what a slice read when the budget ended, or
        what is held behind a pending parameter write. The sockets are read only when it is
        empty, so it never holds more than a slice (READS_PER_SLICE a socket)."""
        self._polled_ns = -INPUT_POLL_INTERVAL_NS
        self._input_waiting = False
        """The last read left a socket with more to read (or saw one readable)."""
        self._backed_up = False
        """The last read left a socket with more to read: input arrives faster than it is
        served, which is what the tick's input budget limits."""
        self._input_left_ns = INPUT_BUDGET_PER_TICK_NS
        """What is left of this tick's input budget."""
        self._budget_counted = False
        self._output_left_ns = IDLE_OUTPUT_BUDGET_PER_TICK_NS
        """What is left of this tick's idle output budget."""
        self._time_us = 0
        """Vehicle time of the last tick served (the clock of the per-peer text limit)."""
        self._allowances: dict[Peer, _TextAllowance] = {}
        self.add_pump(self.params.pump, PARAM_BUDGET_PER_TICK)
        self.add_pump(self.logs.pump, LOG_BUDGET_PER_SERVICE, LOG_IDLE_BATCH)

    def add_pump(self, pump: OutputPump, per_tick: int, idle_batch: int = IDLE_PUMP_BATCH) -> None:
        """Run ``pump`` with ``per_tick`` messages each tick, and in rounds of ``idle_batch``
        in the idle time (see the module docstring)."""
        self._pumps.append((pump, per_tick, idle_batch))

    def service(self, view: VehicleView) -> None:
        """Once per tick: read and dispatch, then heartbeat, due streams, parameter values."""
        self.commands.view = view
        self._time_us = view.time_us
        self.store.apply_durable()
        self._input_left_ns = INPUT_BUDGET_PER_TICK_NS
        self._budget_counted = False
        self._output_left_ns = IDLE_OUTPUT_BUDGET_PER_TICK_NS
        self._serve_input(self._budget_clock_ns() + SERVICE_INPUT_BUDGET_NS)
        self._report_held_texts()
        self.signing.service(view.time_us)
        self.missions.service()
        if view.time_us >= self._next_heartbeat_us:
            self.send(heartbeat_message(view))
            self.missions.send_current()
            self._next_heartbeat_us = max(self._next_heartbeat_us + HEARTBEAT_INTERVAL_US,
                                          view.time_us)  # fmt: skip
        for message_id, peers in self.streams.due(self.links.peers, view.time_us).items():
            for message in BUILDERS[message_id](view):
                self.links.send_to(message, peers)
        for pump, budget, _ in self._pumps:
            pump(budget)

    def wait_input(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` wall seconds for MAVLink input; True if some is there.
        While parameter sets are being written, wait for the write instead: True once it is
        done (their answers, and the messages held behind them, are then due). Once the tick's
        input budget is spent on backed-up input, the rest waits for the next tick: this only
        sleeps, False."""
        if self.store.pending:
            return self.store.wait_written(timeout_s)
        if self._budget_spent() or self.commands.vehicle.reboot_requested:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return False
        if self._backlog or self.links.wait_readable(timeout_s):
            self._input_waiting = True
            return True
        return False

    def take_backlog(self, previous: "MavlinkServer") -> None:
        """Handle first what ``previous``, the server of the boot that rebooted into this
        one, had read and not dispatched (all it read after it accepted the reboot)."""
        self._backlog.extend(previous._backlog)
        previous._backlog.clear()

    def _budget_spent(self) -> bool:
        """Whether the tick's input budget stops input now: spent, and input backed up."""
        return self._backed_up and self._input_left_ns <= 0

    def _serve_input(self, until_ns: int) -> None:
        """Read and dispatch, a slice at a time, until ``until_ns``, or until nothing is left
        that may be handled now, or, while input is backed up (the last read left a socket
        with more to read: arrivals beyond what the vehicle serves), until the end of the
        tick's input budget. Reads at most every INPUT_POLL_INTERVAL_NS unless the last read
        left input waiting."""
        clock = self._budget_clock_ns
        started = clock()
        backlog = self._backlog
        # Most calls: nothing read and waiting, and the last poll too recent to poll again
        # (the loop below would return at its first poll; two calls a tick).
        if (
            not backlog
            and not self._input_waiting
            and started - self._polled_ns < INPUT_POLL_INTERVAL_NS
        ):
            return
        budget_ends = started + self._input_left_ns
        links = self.links

        def over() -> bool:
            now = clock()
            return now >= until_ns or (self._backed_up and now >= budget_ends)

        try:
            while True:
                if backlog:
                    if not self._may_dispatch():
                        return  # held behind a pending parameter write: wait_input waits
                    if over():
                        break
                    self.dispatch(*backlog.popleft())
                    continue
                if over():
                    break
                now = clock()
                if not self._input_waiting and now - self._polled_ns < INPUT_POLL_INTERVAL_NS:
                    return
                self._polled_ns = now
                backlog.extend(links.poll(0.0, READS_PER_SLICE, over))
                # A read cut short by the budget or the deadline says nothing new on whether
                # input backs up: what the last full read said holds.
                self._backed_up = links.more_input or (links.stopped and self._backed_up)
                self._input_waiting = links.more_input or links.stopped
                if not backlog and not self._input_waiting:
                    return
        finally:
            self._input_left_ns -= clock() - started
        if self._budget_spent() and not self._budget_counted:
            self._budget_counted = True
            self.counters.input_budget_spent += 1

    def _may_dispatch(self) -> bool:
        """Whether the next backlog message may be handled now: nothing once a reboot is
        accepted (it is the next boot's); anything when no parameter set is pending; only a
        further PARAM_SET while one is."""
        if self.commands.vehicle.reboot_requested:
            return False
        return not self.store.pending or self._backlog[0][1].get_type() == "PARAM_SET"

    def serve_idle(self, deadline_ns: int) -> bool:
        """Between ticks: read and dispatch what arrived (within what is left of the tick's
        input budget), then run the output pumps (within what is left of the tick's idle
        output budget), starting nothing once the budget clock (``time.monotonic_ns``) reaches
        ``deadline_ns``. Returns True while something is left that it may do this tick without
        new input (messages it may still handle, queued output).

        Each message handler and pump round is short (tens of µs), so the work ends at most
        that long after the deadline; the caller leaves a margin for it."""
        clock = self._budget_clock_ns
        self.store.apply_durable()
        self._serve_input(deadline_ns)
        pending = [(pump, batch) for pump, _, batch in self._pumps]
        started = now = clock()
        ends = min(deadline_ns, started + self._output_left_ns)
        while pending and now < ends:
            pending = [(pump, batch) for pump, batch in pending if pump(batch)]
            now = clock()
        self._output_left_ns -= now - started
        if self._backlog and self._may_dispatch() and not self._budget_spent():
            return True
        return bool(pending) and self._output_left_ns > 0 and now < deadline_ns

    def dispatch(self, peer: Peer, message: Any) -> None:
        """Hand one received message to its handler."""
        name = message.get_type()
        target = getattr(message, "target_system", 0)
        if target not in (0, self.system_id):
            return  # for another vehicle
        if name == "HEARTBEAT":
            if message.type == mavlink.MAV_TYPE_GCS:
                self.gcs_heard_at = self._wall_clock()
            return
        handler = self._handlers.get(name)
        if handler is None:
            return  # a message this vehicle does not use
        try:
            handler(peer, message)
        except Exception as error:
            if self._text_allowed(peer):
                log.exception("handling %s from %s", name, peer)
                self._send_text(mavlink.MAV_SEVERITY_ERROR, f"{name} failed: {error}")

    def _set_mission_current(self, seq: int) -> Outcome:
        if not 0 < seq < len(self.missions.items):
            return Outcome(RESULT_DENIED, f"mission item {seq} does not exist")
        self.missions.set_current(seq)
        self.missions.on_set_current(seq)
        return Outcome(RESULT_ACCEPTED)

    def gcs_silent_s(self) -> float | None:
        """Wall seconds since the last ground-station heartbeat; None if none was ever heard."""
        if self.gcs_heard_at is None:
            return None
        return self._wall_clock() - self.gcs_heard_at

    def send(self, message: mavlink.MAVLink_message, peer: Peer | None = None) -> None:
        """Send to ``peer``, or to every link."""
        self.links.send(message, peer)

    def statustext(self, severity: int, text: str, peer: Peer | None = None) -> None:
        """STATUSTEXT to every link (the requester too), and its log line; long texts in
        50-character chunks. A text caused by ``peer``'s request (a refusal) is subject to
        that peer's limit (:data:`REFUSAL_TEXTS_PER_S`): past it, it is counted, not sent."""
        if peer is None or self._text_allowed(peer):
            self._send_text(severity, text)

    def _text_allowed(self, peer: Peer) -> bool:
        """Take one of ``peer``'s text tokens if it has one; else count the text held."""
        now_us = self._time_us
        allowance = self._allowances.get(peer)
        if allowance is None:
            # Forgotten once the peer is gone and its held texts told (_report_held_texts).
            allowance = self._allowances[peer] = _TextAllowance(REFUSAL_TEXT_BURST, now_us)
        elapsed_s = max(0, now_us - allowance.at_us) / 1e6
        allowance.tokens = min(
            REFUSAL_TEXT_BURST, allowance.tokens + elapsed_s * REFUSAL_TEXTS_PER_S
        )
        allowance.at_us = now_us
        if allowance.tokens >= 1.0:
            allowance.tokens -= 1.0
            return True
        if allowance.held == 0:
            allowance.reported_us = now_us  # the report comes one interval after the first
        allowance.held += 1
        self.counters.texts_held += 1
        return False

    def _report_held_texts(self) -> None:
        """Once an interval, per peer: how many texts its requests caused were held back."""
        for peer, allowance in list(self._allowances.items()):
            if allowance.held and self._time_us - allowance.reported_us >= HELD_TEXTS_REPORT_US:
                held, allowance.held = allowance.held, 0
                allowance.reported_us = self._time_us
                self._send_text(
                    mavlink.MAV_SEVERITY_WARNING,
                    f"{held} refusals to {peer.address[0]}:{peer.address[1]} untold "
                    f"(max {REFUSAL_TEXTS_PER_S}/s)",
                )
            elif not allowance.held and not peer.connected:
                del self._allowances[peer]

    def _send_text(self, severity: int, text: str) -> None:
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO,
                "%s", text)  # fmt: skip
        for listener in self.text_listeners:
            listener(severity, text)
        raw = text.encode("ascii", "replace")
        chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
        if len(chunks) > 1 and len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")  # a full last chunk needs an empty one to mark the end
        self._statustext_id = (self._statustext_id % 65535) + 1
        multi = len(chunks) > 1
        for sequence, chunk in enumerate(chunks or [b""]):
            self.send(
                mavlink.MAVLink_statustext_message(
                    severity, chunk, self._statustext_id if multi else 0, sequence
                )
            )
