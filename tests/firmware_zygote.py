"""Firmware processes forked from a warmed-up parent, for tests that start a vehicle dozens of
times (the kill -9 matrix): a start in about 0.2 s instead of about 2 s.

A fresh ``firmware-sim`` spends about a second importing (numpy, numba, pymavlink, zenoh)
and about a second loading its compiled kernels from numba's cache (numba's typing context is
built on the first load). The *zygote*, ``python -m tests.firmware_zygote``, pays that once:
it imports the firmware and builds one boot without links or plant (which runs every tick
kernel once; see :func:`warm_up`), then forks a child per request. The child runs
``firmware_sim.autopilot.main.main(argv)``, the program ``firmware-sim`` runs, with its stdin
and stdout on /dev/null and its stderr in a file; it opens its own zenoh session and sockets,
so it is a vehicle process like any other: a SIGKILL ends it without any clean-up, as it ends
a ``firmware-sim``.

Forking is safe because the zygote has one thread when it forks: numpy's BLAS thread pool is
switched off (``OPENBLAS_NUM_THREADS=1``; the vehicle's arrays are far too small to use it),
and the warm-up boot's log writer thread has ended before the first fork. The zygote never
opens a zenoh session (zenoh's runtime threads would not survive a fork).

The test talks to the zygote over its stdin and stdout, one JSON object per line: ``spawn``
(argv and stderr path; answered with the child's pid) and ``poll`` (a pid; answered with its
exit status once it has ended, reaped there, or null). A SIGKILLed child reports -9, as
``subprocess`` reports it. When the test closes the zygote's stdin (or dies), the zygote
SIGKILLs every child still running, reaps them and exits.

:class:`ForkedProcess` answers the part of ``subprocess.Popen`` that ``VehicleProcess`` and the
test clients use (``pid``, ``poll``, ``wait``, ``kill``, ``terminate``, ``send_signal``,
``returncode``), so a forked vehicle is a ``firmware_sim.testing.VehicleProcess``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, TextIO

from firmware_sim.testing import VehicleProcess, firmware_arguments, free_port

READY = "ready"
START_BOUND_S = 180.0
"""Bound on the zygote's warm-up (a cold compile cache takes tens of seconds)."""


class ForkedProcess:
    """One child of the zygote, seen as much like a ``subprocess.Popen`` as the tests need."""

    def __init__(self, zygote: Zygote, pid: int) -> None:
        self.zygote = zygote
        self.pid = pid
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
                raise subprocess.TimeoutExpired(f"forked firmware {self.pid}", timeout or 0.0)
            time.sleep(0.01)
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
    """The test's side of a running zygote (see the module docstring); a context manager."""

    def __init__(self, stderr_path: Path) -> None:
        environment = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        self._stderr = stderr_path.open("w")
        self._process = subprocess.Popen(
            [sys.executable, "-m", "tests.firmware_zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            env=environment,
        )
        assert self._process.stdout is not None
        line = self._process.stdout.readline().strip()
        if line != READY:
            self.close()
            raise RuntimeError(
                f"the firmware zygote did not start (said {line!r}); its stderr:\n"
                f"{stderr_path.read_text()[-3000:]}"
            )

    def _ask(self, request: dict[str, Any]) -> dict[str, Any]:
        assert self._process.stdin is not None and self._process.stdout is not None
        self._process.stdin.write(json.dumps(request) + "\n")
        self._process.stdin.flush()
        answer: dict[str, Any] = json.loads(self._process.stdout.readline())
        return answer

    def spawn(self, argv: list[str], stderr_path: Path) -> ForkedProcess:
        """Fork a firmware running ``main(argv)``, its stderr appended to ``stderr_path``."""
        answer = self._ask({"op": "spawn", "argv": argv, "stderr": str(stderr_path)})
        return ForkedProcess(self, int(answer["pid"]))

    def poll(self, pid: int) -> int | None:
        code = self._ask({"op": "poll", "pid": pid})["code"]
        return None if code is None else int(code)

    def launch(
        self,
        params_file: Path,
        arguments: list[str],
        *,
        ports: tuple[int, int, int] | None = None,
    ) -> VehicleProcess:
        """A vehicle as ``firmware_sim.testing.launch_vehicle`` starts it (plant in process),
        forked; ``ports`` (TCP, UDP, zenoh) repeat an earlier start's, as a restart with the
        same command line does."""
        tcp_port, udp_port, zenoh_port = ports or (
            free_port(),
            free_port(socket.SOCK_DGRAM),
            free_port(),
        )
        argv = firmware_arguments(params_file, tcp_port, udp_port, zenoh_port, "inproc", arguments)
        log_path = params_file.with_suffix(".log")
        process = self.spawn(argv, log_path)
        return VehicleProcess(
            process,  # type: ignore[arg-type]  # the part of Popen that VehicleProcess uses
            tcp_port,
            udp_port,
            log_path,
            params_file,
            zenoh_listen=f"tcp/127.0.0.1:{zenoh_port}",
        )

    def close(self) -> None:
        """Stop the zygote: it kills and reaps every child still running."""
        if self._process.stdin is not None:
            with contextlib.suppress(BrokenPipeError):
                self._process.stdin.close()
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


# -- the zygote process ----------------------------------------------------------------------


def warm_up() -> None:
    """Load every kernel a boot runs, as a boot does: one boot built without MAVLink links or
    a plant (its tick kernels run once in the flight loop's and the logger's warm-ups), and a
    plant simulator (its kernels run in its constructor). Then the boot is shut down, so its
    log writer thread has ended."""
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


def _child(argv: list[str], stderr_path: str, channels: tuple[TextIO, TextIO]) -> None:
    """In the forked child: detach from the zygote's pipes, run the firmware, exit."""
    code = 1
    try:
        for channel in channels:
            channel.close()
        null = os.open(os.devnull, os.O_RDWR)
        errors = os.open(stderr_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(null, 0)
        os.dup2(null, 1)
        os.dup2(errors, 2)
        os.close(null)
        os.close(errors)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        from firmware_sim.autopilot.main import main

        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 2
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


def serve() -> int:
    """The zygote's loop (``python -m tests.firmware_zygote``)."""
    warm_up()
    requests, answers = sys.stdin, sys.stdout
    children: dict[int, int | None] = {}
    print(READY, file=answers, flush=True)
    for line in requests:
        request = json.loads(line)
        if request["op"] == "spawn":
            pid = os.fork()
            if pid == 0:
                _child(request["argv"], request["stderr"], (requests, answers))
            children[pid] = None
            print(json.dumps({"pid": pid}), file=answers, flush=True)
        elif request["op"] == "poll":
            pid = int(request["pid"])
            if children.get(pid) is None:
                done, status = os.waitpid(pid, os.WNOHANG)
                if done == pid:
                    children[pid] = _status(status)
            print(json.dumps({"code": children.get(pid)}), file=answers, flush=True)
    for pid, code in children.items():
        if code is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
    return 0


if __name__ == "__main__":
    sys.exit(serve())
