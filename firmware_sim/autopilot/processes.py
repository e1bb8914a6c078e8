"""Child processes and shutdown: a plant started by the firmware stops with it, however the
firmware ends (normal exit, Ctrl-C, SIGTERM, an exception, or being killed).

Killed outright, the firmware cannot clean up, so the child also asks the kernel to kill it
when its parent dies (``--parent-pid`` makes it set PR_SET_PDEATHSIG to SIGKILL and watch its
parent).

Must not import: ``firmware_sim.plant`` (the plant is started as a separate program).
"""

import signal
import subprocess
import sys
import threading
from types import FrameType

STOP_GRACE_S = 3.0


class StopFlag:
    """Set by SIGTERM or SIGINT; loops poll it between ticks."""

    def __init__(self) -> None:
        self._event = threading.Event()

    def __call__(self) -> bool:
        return self._event.is_set()

    def set(self) -> None:
        """Ask every loop polling this flag to stop."""
        self._event.set()

    def install(self) -> None:
        """Route SIGTERM and SIGINT to this flag (main thread only)."""

        def handle(signum: int, frame: FrameType | None) -> None:
            self._event.set()

        signal.signal(signal.SIGTERM, handle)
        signal.signal(signal.SIGINT, handle)


def start_plant(arguments: list[str], *, own_group: bool = False) -> subprocess.Popen[bytes]:
    """Start ``plant-sim`` with ``arguments`` as a child of this process; with ``own_group``
    in a process group of its own, so that a Ctrl-C at the terminal reaches only this
    process, which stops its children in its own order."""
    import os

    command = [sys.executable, "-m", "firmware_sim.plant", *arguments]
    command += ["--parent-pid", str(os.getpid())]
    return subprocess.Popen(
        command, stdin=subprocess.DEVNULL, process_group=0 if own_group else None
    )


def stop_process(process: subprocess.Popen[bytes]) -> int:
    """Terminate ``process`` (SIGTERM, then SIGKILL after a grace period); its exit code."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode
