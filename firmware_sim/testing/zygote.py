"""Vehicle and tool processes forked from a warmed-up parent: ``firmware-sim --help`` runs
in 0.04 s of wall time forked against 1.2-1.8 s as a fresh interpreter (measured at load 2).

A fresh ``firmware-sim`` spends about 1.3 s of CPU importing (numpy, numba, pymavlink,
zenoh) and about a second loading its compiled kernels from numba's cache; a ``gcs`` command
that talks MAVLink pays the pymavlink part of that. A test suite that starts hundreds of
vehicles and tools spends most of its time there. The *zygote*, a fresh interpreter running
:func:`serve`, pays it once per test process: it imports the firmware, the plant and the
ground-station CLI, builds one boot without links or plant (which runs every tick kernel once;
see :func:`warm_up`), then forks a child per request. The child runs the
program's ``main(argv)``, which is what ``firmware-sim``, ``plant-sim`` and ``gcs`` run, with
the requester's working directory and environment and its standard streams on the files it
asked for. It opens its own zenoh session and sockets, so it is a process like any other: a
SIGKILL ends it without any clean-up, as it ends a ``firmware-sim``, and a SIGTERM is the
Ctrl-C it handles.

What a child does not repeat from a fresh start is only the imports and the kernel loads; what
it differs in: ``sys.argv[0]`` is the module's file, as under ``python -m``; it ends with
``os._exit`` once ``main`` has returned and its streams are flushed (no atexit handlers of
the zygote's run in it).

Forking is safe because the zygote has one thread when it forks: numpy's BLAS thread pool is
switched off (``OPENBLAS_NUM_THREADS=1``; the vehicle's arrays are far too small to use it),
and the warm-up boot's log writer thread has ended before the first fork. The zygote never
opens a zenoh session (zenoh's runtime threads would not survive a fork).

The requester talks to the zygote over its stdin and stdout, one JSON object per line:
``spawn`` (program, argv, working directory, environment, the paths of the child's stdout and
stderr, the niceness it adds; answered with the child's pid) and ``poll`` (a pid; answered
with its exit status once it has ended, reaped there, or null). A SIGKILLed child reports -9,
as ``subprocess`` reports it. When the requester closes the zygote's stdin (or dies), the
zygote SIGKILLs every child still running, reaps them and exits.

A command a shell runs reaches the zygote through its *door*, which it opens on the
requester's ``door`` request (:meth:`Zygote.door_command`): a Unix socket on which
``door.py`` hands over its standard streams and waits for the program's exit status (the
protocol is in ``door.py``). So the zygote's loop waits on stdin, the door, the door
commands' connections and a SIGCHLD wake-up pipe at once; a door command's child is reaped
when it ends and answered then, the requester's children when the requester polls them.

:class:`ForkedProcess` answers the part of ``subprocess.Popen`` that the plugin and tests use
(``pid``, ``args``, ``poll``, ``wait``, ``kill``, ``terminate``, ``send_signal``,
``returncode``).
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib
import json
import os
import secrets
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from firmware_sim.testing import door
from firmware_sim.testing.door import socket_address

READY = "ready"
START_BOUND_S = 180.0
"""Bound on the zygote's warm-up (a cold compile cache takes tens of seconds)."""
POLL_S = 0.01
"""How often :meth:`ForkedProcess.wait` asks whether the child has ended."""

PROGRAMS = {
    "firmware-sim": "firmware_sim.autopilot.main",
    "plant-sim": "firmware_sim.plant.main",
    "gcs": "gcs_tools.cli",
}
"""The programs a zygote forks, by command name: the module whose ``main(argv)`` runs."""


def program_refusal(program: object) -> str | None:
    """Why the zygote cannot run ``program`` (None if it is one of :data:`PROGRAMS`)."""
    if program in PROGRAMS:
        return None
    return f"program {program!r}: the zygote runs {sorted(PROGRAMS)}"


class ForkedProcess:
    """One child of a zygote, seen as much like a ``subprocess.Popen`` as tests need."""

    def __init__(self, zygote: Zygote, pid: int, args: list[str]) -> None:
        self.zygote = zygote
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """Its exit status if it has ended (-N for signal N), else None."""
        if self.returncode is None:
            self.returncode = self.zygote.poll(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait until it has ended (``subprocess.TimeoutExpired`` after ``timeout``)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            time.sleep(POLL_S)
        return code

    def send_signal(self, number: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, number)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)


class Zygote:
    """The requester's side of a running zygote (see the module docstring); a context
    manager. Safe to use from several threads."""

    def __init__(self) -> None:
        environment = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        self._lock = threading.Lock()
        # The zygote's stderr, read back only to say why it failed: a file without a name,
        # so that nothing is left behind however this process ends.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115
        # Not ``-m``: the package's ``__init__`` imports this module first, and runpy would
        # warn of running it a second time as ``__main__``.
        self._process = subprocess.Popen(
            [sys.executable, "-c", f"import sys; from {__name__} import serve; sys.exit(serve())"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            env=environment,
        )
        assert self._process.stdout is not None
        line = self._process.stdout.readline().strip()
        if line != READY:
            said = self._stderr_tail()  # before close() closes the file
            self.close()
            raise RuntimeError(f"the zygote did not start (said {line!r}); its stderr:\n{said}")

    @property
    def pid(self) -> int:
        """The zygote's process id: its children's parent."""
        return self._process.pid

    def _stderr_tail(self, characters: int = 3000) -> str:
        """The end of what the zygote wrote to its stderr (read without moving the offset the
        zygote writes at)."""
        size = os.fstat(self._stderr.fileno()).st_size
        start = max(0, size - 4 * characters)
        data = os.pread(self._stderr.fileno(), size - start, start)
        return data.decode(errors="replace")[-characters:]

    def _ask(self, request: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            if self._process.stdin is None or self._process.stdout is None:
                raise RuntimeError("the zygote is closed")
            self._process.stdin.write(json.dumps(request) + "\n")
            self._process.stdin.flush()
            line = self._process.stdout.readline()
        if not line:
            raise RuntimeError(f"the zygote has exited; its stderr:\n{self._stderr_tail()}")
        answer: dict[str, Any] = json.loads(line)
        return answer

    def spawn(
        self,
        program: str,
        argv: list[str],
        *,
        stderr: Path,
        stdout: Path | None = None,
        cwd: Path | None = None,
        nice: int = 0,
    ) -> ForkedProcess:
        """Fork ``program`` (a key of :data:`PROGRAMS`) running ``main(argv)`` in ``cwd``
        (this process's working directory by default) with this process's environment, its
        stdout written to ``stdout`` (discarded if None) and its stderr appended to
        ``stderr``, ``nice`` added to its niceness (``os.nice``) before it runs anything, so
        that every thread it starts has it."""
        if (refusal := program_refusal(program)) is not None:
            raise ValueError(refusal)
        answer = self._ask(
            {
                "op": "spawn",
                "program": program,
                "argv": argv,
                "cwd": str(cwd or Path.cwd()),
                "env": dict(os.environ),
                "stdout": None if stdout is None else str(stdout),
                "stderr": str(stderr),
                "nice": nice,
            }
        )
        return ForkedProcess(self, int(answer["pid"]), [program, *argv])

    def run(
        self,
        program: str,
        argv: list[str],
        *,
        timeout_s: float,
        cwd: Path | None = None,
        started: list[Any] | None = None,
    ) -> subprocess.CompletedProcess[str]:
        """``subprocess.run(..., capture_output=True, text=True)`` of a forked ``program``:
        its stdout and stderr as text; killed and ``subprocess.TimeoutExpired`` after
        ``timeout_s``. The child is appended to ``started`` as soon as it runs."""
        with tempfile.TemporaryDirectory(prefix="fcsim-run-") as folder:
            out, err = Path(folder) / "stdout", Path(folder) / "stderr"
            process = self.spawn(program, argv, stdout=out, stderr=err, cwd=cwd)
            if started is not None:
                started.append(process)
            try:
                code = process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                raise
            return subprocess.CompletedProcess(
                process.args, code, out.read_text(errors="replace"), err.read_text(errors="replace")
            )

    def door_command(self, program: str) -> list[str]:
        """The command line that runs ``program`` (a key of :data:`PROGRAMS`) forked from this
        zygote as if it were the program itself, for a shell to run (``door.py``): this
        interpreter without ``site`` running the door script on the zygote's door, which the
        zygote opens on the first call."""
        if (refusal := program_refusal(program)) is not None:
            raise ValueError(refusal)
        address = str(self._ask({"op": "door"})["address"])
        return [sys.executable, "-S", door.__file__, address, program]

    def poll(self, pid: int) -> int | None:
        code = self._ask({"op": "poll", "pid": pid})["code"]
        return None if code is None else int(code)

    def close(self) -> None:
        """Stop the zygote: it kills and reaps every child still running."""
        with self._lock:
            if self._process.stdin is not None:
                with contextlib.suppress(BrokenPipeError):
                    self._process.stdin.close()
                self._process.stdin = None
        try:
            self._process.wait(30)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._stderr.close()

    def __enter__(self) -> Zygote:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_shared: Zygote | None = None
_shared_lock = threading.Lock()


def shared_zygote() -> Zygote:
    """This process's zygote, started on first use (a second or two) and stopped at exit."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = Zygote()
            atexit.register(_shared.close)
        return _shared


# -- the zygote process ----------------------------------------------------------------------


def warm_up() -> None:
    """Import every program and load every kernel a boot runs, as a boot does: one boot
    built without MAVLink links or a plant (its tick kernels run once in the flight loop's and
    the logger's warm-ups), and a plant world (its kernels run in its constructor). Then the
    boot is shut down, so its log writer thread has ended."""
    # gcs_tools.client: what every gcs command that talks to a vehicle imports.
    for module in [*PROGRAMS.values(), "gcs_tools.client"]:
        importlib.import_module(module)
    from firmware_sim.autopilot import main
    from firmware_sim.core.model import PELICAN
    from firmware_sim.plant.simulator import PlantWorld

    with tempfile.TemporaryDirectory(prefix="fcsim-zygote-") as folder:
        arguments = main.build_parser().parse_args(
            ["--params-file", f"{folder}/warm.parm", "--log-dir", f"{folder}/logs"]
        )
        kind, params, start = main._reference(arguments)
        store = main._store(arguments)
        config = main._flight_config(arguments, store)
        boot = main._boot(arguments, store, config, None, None, start, kind, params)  # type: ignore[arg-type]
        boot.shutdown()
        PlantWorld(PELICAN, config.sim_rate_hz, [start])


def _child(request: dict[str, Any], streams: list[int] | None, inherited: list[int]) -> None:
    """In the forked child: let go of the zygote's descriptors (``inherited``: its door, its
    wake-up pipe; its pipes to the requester are replaced below), take the requester's working
    directory, environment and standard streams (``streams``, a door command's descriptors 0
    to 2, or else the request's files), run the program, exit."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        for descriptor in inherited:
            os.close(descriptor)
        if streams is None:
            null = os.open(os.devnull, os.O_RDWR)
            out = null
            if request["stdout"] is not None:
                out = os.open(request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            errors = os.open(request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            streams = [null, out, errors]
        for target, descriptor in enumerate(streams):
            os.dup2(descriptor, target)
        for descriptor in set(streams) - {0, 1, 2}:
            os.close(descriptor)
        # The zygote's streams hold its pipes' buffers: fresh ones on the new descriptors,
        # as a fresh interpreter has (stderr line-buffered, the others by block).
        sys.stdin = open(0, encoding="utf-8", closefd=False)  # noqa: SIM115
        sys.stdout = open(1, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
        sys.stderr = open(  # noqa: SIM115
            2, "w", encoding="utf-8", errors="backslashreplace", buffering=1, closefd=False
        )
        if request.get("nice"):
            os.nice(request["nice"])
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        module = importlib.import_module(PROGRAMS[request["program"]])
        sys.argv = [str(module.__file__), *request["argv"]]
        code = module.main(request["argv"])
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        if exit_.code is not None and not isinstance(exit_.code, int):
            print(exit_.code, file=sys.stderr)
    except BaseException:  # the child must never return into the zygote's loop
        import traceback

        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _status(wait_status: int) -> int:
    """A wait status as ``subprocess`` reports it: the exit code, or -N for signal N."""
    if os.WIFSIGNALED(wait_status):
        return -os.WTERMSIG(wait_status)
    return os.WEXITSTATUS(wait_status)


DOOR_REQUEST_BYTES = 1 << 20
"""The largest door request the zygote reads (its environment is most of it)."""


def _door_refusal(message: bytes, streams: list[int]) -> str | None:
    """Why a door request cannot run (None if it can): the loop must not fall over a bad one."""
    if len(streams) != 3:
        return f"a door request carries descriptors 0, 1 and 2, not {len(streams)} descriptors"
    try:
        request = json.loads(message)
    except ValueError as error:
        return f"a door request is JSON: {error}"
    missing = {"program", "argv", "cwd", "env"} - set(request if isinstance(request, dict) else ())
    if missing:
        return f"a door request lacks {sorted(missing)}"
    return program_refusal(request["program"])


class _Server:
    """The zygote's loop: the requester's requests on stdin, answered on stdout, and, once the
    requester has asked for the door (``door`` op), door commands (``door.py``) on a Unix
    socket, answered when their program ends; a SIGCHLD wakes the loop for that."""

    def __init__(self) -> None:
        self.children: dict[int, int | None] = {}
        """The requester's children: pid -> exit status once polled after it ended."""
        self.door_children: dict[int, socket.socket | None] = {}
        """Door commands' children: pid -> the connection to answer (None once it closed)."""
        self.selector = selectors.DefaultSelector()
        self.door: socket.socket | None = None
        self.door_name = ""
        self.wake_read, self.wake_write = os.pipe()
        os.set_blocking(self.wake_read, False)
        os.set_blocking(self.wake_write, False)
        self.pending = b""

    def inherited(self) -> list[int]:
        """What a child must close: every descriptor of the loop's besides stdin and stdout."""
        open_ = [self.wake_read, self.wake_write, self.selector.fileno()]
        if self.door is not None:
            open_.append(self.door.fileno())
        open_ += [c.fileno() for c in self.door_children.values() if c is not None]
        return open_

    def run(self) -> None:
        # A handler, not SIG_DFL, so that the wake-up descriptor is written on SIGCHLD.
        signal.signal(signal.SIGCHLD, lambda number, frame: None)
        signal.set_wakeup_fd(self.wake_write)
        self.selector.register(0, selectors.EVENT_READ, self._read_requests)
        self.selector.register(self.wake_read, selectors.EVENT_READ, self._reap_door_children)
        print(READY, flush=True)
        while self.selector.get_map().get(0) is not None:
            for key, _ in self.selector.select():
                key.data(key.fileobj)
        self._stop()

    def _answer(self, answer: dict[str, Any]) -> None:
        os.write(1, (json.dumps(answer) + "\n").encode())

    def _read_requests(self, _: object) -> None:
        data = os.read(0, 1 << 16)
        if not data:  # the requester closed stdin, or died
            self.selector.unregister(0)
            return
        self.pending += data
        *lines, self.pending = self.pending.split(b"\n")
        for line in lines:
            self._request(json.loads(line))

    def _request(self, request: dict[str, Any]) -> None:
        if request["op"] == "spawn":
            pid = self._fork(request, None, [])
            self.children[pid] = None
            self._answer({"pid": pid})
        elif request["op"] == "poll":
            pid = int(request["pid"])
            if self.children.get(pid) is None:
                done, status = os.waitpid(pid, os.WNOHANG)
                if done == pid:
                    self.children[pid] = _status(status)
            self._answer({"code": self.children.get(pid)})
        elif request["op"] == "door":
            if self.door is None:
                self.door = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
                name = f"@fcsim-zygote-{os.getpid()}-{secrets.token_hex(8)}"
                self.door.bind(socket_address(name))
                self.door.listen(16)
                self.door.setblocking(False)
                self.door_name = name
                self.selector.register(self.door, selectors.EVENT_READ, self._open_door)
            self._answer({"address": self.door_name})

    def _fork(self, request: dict[str, Any], streams: list[int] | None, also: list[int]) -> int:
        """Fork the child of ``request``; it closes the loop's descriptors and ``also``."""
        pid = os.fork()
        if pid == 0:
            _child(request, streams, [*self.inherited(), *also])
        return pid

    def _open_door(self, door: socket.socket) -> None:
        connection, _ = door.accept()
        connection.settimeout(5.0)  # a command sends its request as soon as it connects
        try:
            message, streams, _, _ = socket.recv_fds(connection, DOOR_REQUEST_BYTES, 3)
        except OSError:
            connection.close()
            return
        try:
            refusal = _door_refusal(message, streams)
            if refusal is not None:
                with contextlib.suppress(OSError):
                    connection.sendall(json.dumps({"error": refusal}).encode())
                connection.close()
                return
            pid = self._fork(json.loads(message), streams, [connection.fileno()])
        finally:
            for descriptor in streams:
                os.close(descriptor)
        connection.setblocking(False)
        self.door_children[pid] = connection
        self.selector.register(connection, selectors.EVENT_READ, self._door_closed)

    def _door_closed(self, connection: socket.socket) -> None:
        """A door command's connection is readable only when the command has gone: its
        program is killed (and answered to no one when it is reaped)."""
        self.selector.unregister(connection)
        connection.close()
        for pid, open_ in self.door_children.items():
            if open_ is connection:
                self.door_children[pid] = None
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)

    def _reap_door_children(self, _: object) -> None:
        with contextlib.suppress(BlockingIOError):
            while os.read(self.wake_read, 512):
                pass
        for pid, connection in list(self.door_children.items()):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done != pid:
                continue
            del self.door_children[pid]
            if connection is not None:
                self.selector.unregister(connection)
                with contextlib.suppress(OSError):
                    connection.sendall(json.dumps({"code": _status(status)}).encode())
                connection.close()

    def _stop(self) -> None:
        running = [pid for pid, code in self.children.items() if code is None]
        for pid in [*running, *self.door_children]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)


def serve() -> int:
    """The zygote's loop, which :class:`Zygote` starts in a fresh interpreter."""
    warm_up()
    # Frozen out of the collector, as a firmware freezes what its start built: a child's
    # collections then walk only what the child built, and the zygote's pages stay shared
    # with it instead of being copied when the collector would write to them.
    gc.freeze()
    _Server().run()
    return 0
