"""MAVProxy as a test's ground station: a headless ``mavproxy.py`` fed commands on its stdin,
whose prints a test waits for (the end-to-end flights, the onboard-log download, the protocol
tests of the link's loss count and of log download over UDP).

MAVProxy runs headless: interactive mode reading commands from a pipe (``--daemon`` and
``--non-interactive`` never read stdin), only the modules a test names (``--default-modules``;
``link`` always loads; no wx or matplotlib module), HOME, working directory and
``--state-basedir`` in the test's tmp dir so that it writes nothing into the repository, and
unbuffered output. A reader thread copies that output into memory and into
``<home>/mavproxy.out`` (for a failing test's message) and wakes whoever waits for a print, so
a wait is on the print itself, inside a bound that only a broken build reaches, never a sleep.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.support import Processes

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
STOP_S = 10.0
BOUND_S = 60.0
"""Default bound of a wait for a print: generous, reached only when something is broken."""
LINK_LINE = re.compile(
    r"(?:^|> )link (?P<link>\S+) (?P<state>OK|DOWN) \((?P<packets>\d+) packets, .*?, "
    r"(?P<lost>\d+) lost, (?P<loss>[\d.]+)% loss",
    re.MULTILINE,
)
"""What MAVProxy's ``link`` command prints per link (after its prompt, ``MODE>``): messages
received and lost (gaps in the sender's sequence numbers, pymavlink's ``mav_loss``) and the
loss in per cent."""


class MavProxy:
    """A headless MAVProxy fed commands on its stdin (see the module docstring)."""

    def __init__(
        self,
        processes: Processes,
        master: str,
        home: Path,
        modules: str,
        out_port: int | None = None,
    ) -> None:
        """Start MAVProxy on ``master`` (``tcp:...`` or ``udpout:...``) with ``modules``,
        forwarding to ``udpout:127.0.0.1:out_port`` if given. ``processes`` kills it (and any
        child) at the end of the test, whatever happens."""
        home.mkdir()
        self.output_path = home / "mavproxy.out"
        command = [
            sys.executable, str(MAVPROXY),
            f"--master={master}",
            f"--default-modules={modules}",
            f"--state-basedir={home}",
        ]  # fmt: skip
        if out_port is not None:
            command.append(f"--out=udpout:127.0.0.1:{out_port}")
        environment = {**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"}
        self.process: subprocess.Popen[str] = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=home, env=environment,
        )  # fmt: skip
        processes.started.append(self.process)
        self.read_to = 0
        self._text: list[str] = []
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="mavproxy-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        with self.output_path.open("w") as copy:
            for line in self.process.stdout:
                copy.write(line)
                copy.flush()
                with self._changed:
                    self._text.append(line)
                    self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()  # the end of its output: waits fail at once

    @property
    def output(self) -> str:
        """Everything MAVProxy printed so far."""
        with self._changed:
            return "".join(self._text)

    def send(self, line: str) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()

    def printed(self, pattern: str | re.Pattern[str]) -> re.Match[str] | None:
        """``pattern`` in the output printed since the last match (which then moves on)."""
        compiled = re.compile(pattern, re.MULTILINE) if isinstance(pattern, str) else pattern
        found = compiled.search(self.output, self.read_to)
        if found is not None:
            self.read_to = found.end()
        return found

    def wait_printed(
        self, pattern: str | re.Pattern[str], what: str, bound_s: float = BOUND_S
    ) -> re.Match[str]:
        """Wait for ``pattern`` to be printed after the last match; fail naming ``what``,
        with the end of the output, after ``bound_s`` or if MAVProxy exits first."""
        deadline = time.monotonic() + bound_s
        with self._changed:
            while True:
                found = self.printed(pattern)
                if found is not None:
                    return found
                remaining = deadline - time.monotonic()
                assert remaining > 0 and self._reader.is_alive(), (
                    f"{what}: MAVProxy did not print {pattern!r} within {bound_s} s "
                    f"(exit status {self.process.poll()}):\n{self.output[-3000:]}"
                )
                self._changed.wait(remaining)

    def link_status(self, bound_s: float = BOUND_S) -> re.Match[str]:
        """MAVProxy's ``link`` line of its first link (see :data:`LINK_LINE`), asked now."""
        self.send("link")
        return self.wait_printed(LINK_LINE, "the answer to MAVProxy's link command", bound_s)

    def stop(self) -> int | None:
        """EOF on stdin ends MAVProxy's input loop; kill it if it does not go."""
        if self.process.poll() is None:
            assert self.process.stdin is not None
            self.process.stdin.close()
            try:
                self.process.wait(STOP_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._reader.join(STOP_S)
        return self.process.returncode
