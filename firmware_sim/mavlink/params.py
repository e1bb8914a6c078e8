"""The MAVLink parameter protocol over the vehicle's parameter store.

PARAM_REQUEST_LIST queues every index once for the requester, drained a budget at a time (an
output pump of the server: each tick, and in the idle time between ticks) so that a download
never stalls the control loop; PARAM_REQUEST_READ answers by
name or index; PARAM_SET stores the value with the *stored* type (MAVProxy always sends
REAL32), answers with PARAM_VALUE and broadcasts the change on every link. Values travel
C-cast: an integer parameter's value is the float of the integer.

A refused request gets two messages, to the requester only: a STATUSTEXT that says why (for
a set: the value, the limit and the value kept), then PARAM_ERROR with the MAV_PARAM_ERROR
code; the STATUSTEXT goes first so that a client that ends its request on PARAM_ERROR already
has the reason. A refused PARAM_SET (unknown name, out of range, not finite, not an integer
for an integer parameter, not writable) keeps the old value and is *not* answered with
PARAM_VALUE, although the parameter guide asks for the unchanged value:

- MAVSDK (4.1) takes any PARAM_VALUE of the name as the answer to the request it has in
  flight: one that does not carry the value it is setting makes it send the set again (up to
  five times), one that comes during a read is the read's value. So a second answer to a
  refused set answers MAVSDK's *next* request, whose own answer is then left over for the one
  after, and so on. Reject, valid set, read, 50 rounds (150 requests): 105 wrong results with
  the old value echoed before PARAM_ERROR, 85 with it echoed after (valid sets failing
  VALUE_OUT_OF_RANGE on a late PARAM_ERROR, reads returning the value before the set), 0
  with PARAM_ERROR alone. ArduPilot also answers a non-finite value with PARAM_ERROR alone.
- pymavlink's ``mavset`` waits for a PARAM_VALUE of the name: it sends the refused set 3
  times, a second apart, and returns False with its cache untouched (with the old value
  echoed it returned True and cached the refused value). MAVProxy's ``param set`` waits for a
  PARAM_VALUE carrying the value: it sends 3 times either way and reports "Failed to set"; its
  ``param show`` keeps the value in force.

A set is two-phase (``ParameterStore.request``): the check and the rejections above are
answered at once; an accepted value is echoed and broadcast only once it is in the parameter
file, which in realtime a background thread writes while the loop keeps ticking, so the echo
comes a write later (a few ms) from the loop's next service pass: a value a ground station has
seen echoed survives a crash. A set that cannot be written is refused as a rejection is
(STATUSTEXT, PARAM_ERROR PERMISSION_DENIED). Until the pending sets are answered the server
dispatches only further PARAM_SETs (see ``server``), so answers keep the order of the
requests.

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

from collections import deque
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.core.errors import ConfigError
from firmware_sim.mavlink.interface import ParameterTable, SetCompletion
from firmware_sim.mavlink.link import Peer

Send = Callable[[mavlink.MAVLink_message, Peer | None], None]
StatusText = Callable[[int, str, Peer | None], None]


def _name(raw: str | bytes) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    return text.split("\0", 1)[0]


class ParameterService:
    """Answers the parameter messages of every ground station."""

    def __init__(self, store: ParameterTable, send: Send, statustext: StatusText) -> None:
        self.store = store
        self._send = send
        self._statustext = statustext
        self._queue: deque[tuple[Peer, int]] = deque()

    def value_message(self, index: int) -> mavlink.MAVLink_message:
        """PARAM_VALUE of the parameter at ``index``."""
        spec = self.store.spec_at(index)
        return mavlink.MAVLink_param_value_message(
            spec.name.encode("ascii"),
            float(self.store.get(spec.name)),
            int(spec.type),
            self.store.count,
            index,
        )

    def broadcast(self, name: str) -> None:
        """Tell every link the current value of ``name`` (after any change)."""
        self._send(self.value_message(self.store.index_of(name)), None)

    def queue_all(self, peer: Peer) -> None:
        """Queue every parameter for ``peer``."""
        # A repeated request restarts the download instead of doubling it.
        self._queue = deque(item for item in self._queue if item[0] is not peer)
        self._queue.extend((peer, index) for index in range(self.store.count))

    @property
    def pending(self) -> int:
        """PARAM_VALUE messages still queued."""
        return len(self._queue)

    def pump(self, budget: int) -> bool:
        """Send up to ``budget`` queued PARAM_VALUE messages; True while more are queued."""
        for _ in range(min(budget, len(self._queue))):
            peer, index = self._queue.popleft()
            self._send(self.value_message(index), peer)
        return bool(self._queue)

    def handle_param_request_list(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        self.queue_all(peer)

    def handle_param_request_read(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        index = int(message.param_index)
        name = _name(message.param_id)
        if index < 0:
            try:
                index = self.store.index_of(name)
            except ConfigError:
                self._reject(peer, message, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                             f"PARAM {name!r} does not exist")  # fmt: skip
                return
        elif index >= self.store.count:
            self._reject(peer, message, name, index, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                         f"PARAM index {index} beyond {self.store.count - 1}")  # fmt: skip
            return
        self._send(self.value_message(index), peer)

    def handle_param_set(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        name = _name(message.param_id)
        try:
            index = self.store.index_of(name)
        except ConfigError:
            self._reject(peer, message, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                         f"PARAM_SET {name!r}: no such parameter")  # fmt: skip
            return

        def done(completion: SetCompletion) -> None:
            if completion.error is not None:  # valid, but it could not be persisted: refused
                denied = mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED
                self._reject(peer, message, name, index, denied, str(completion.error))
            elif not completion.changed:
                self._send(self.value_message(index), peer)  # no change, so no broadcast
            # A change was broadcast to every link (the requester too) by the store's listener.

        try:
            self.store.request_set(name, float(message.param_value), done)
        except ConfigError as error:
            out_of_range = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            self._reject(peer, message, name, index, out_of_range, str(error))  # no PARAM_VALUE

    def _reject(
        self,
        peer: Peer,
        request: mavlink.MAVLink_message,
        name: str,
        index: int,
        error: int,
        text: str,
    ) -> None:
        """Refuse ``request``: STATUSTEXT ``text``, then PARAM_ERROR ``error`` (see the module
        docstring for the order, and for why a refused set gets no PARAM_VALUE)."""
        self._statustext(mavlink.MAV_SEVERITY_WARNING, text, peer)
        self._send(
            mavlink.MAVLink_param_error_message(
                request.get_srcSystem(), request.get_srcComponent(),
                name.encode("ascii", "replace")[:16], index, error,
            ),
            peer,
        )  # fmt: skip
