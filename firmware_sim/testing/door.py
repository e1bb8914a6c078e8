"""The zygote's door: a command a shell runs (``python -S door.py ADDRESS PROGRAM ARGS...``)
that has the zygote fork ``PROGRAM`` on the command's own standard streams, waits for it and
exits with its status, as if the shell had run the program itself.

What it saves: a ``gcs`` command that talks to a vehicle costs 0.35-0.40 s of CPU as a fresh
interpreter (pymavlink, numpy and the client's imports), and the docs' runnable blocks
(``tests/e2e/test_docs.py``) run about 90 of them; this command starts in about 20 ms, since
it imports nothing beyond the standard library and runs without ``site`` (``-S``). It is run
as a script, not as a module of its package, for the same reason: importing
``firmware_sim.testing`` imports the whole plugin.

The protocol, over a Unix socket in the abstract namespace (Linux; no file to remove),
``SOCK_SEQPACKET`` so that each message arrives whole:

- the command connects and sends one message: the JSON of its request (``program``,
  ``argv``, its working directory ``cwd`` and environment ``env``) with its descriptors 0, 1
  and 2 attached (``SCM_RIGHTS``); the zygote forks the program onto them;
- the zygote answers one message, ``{"code": N}``, once the program has ended: its exit status,
  or -N for signal N (as ``subprocess`` reports it), which the command exits with as a shell
  does, 128 + N; or at once ``{"error": "..."}`` for a request it cannot run (a program it
  does not run, say), which the command prints and exits with :data:`REFUSED_STATUS`;
- if the command goes away first (killed with its shell's process group, say), the zygote
  sees the connection close and SIGKILLs the program.

An address is written with a leading ``@`` for the abstract namespace's leading NUL byte,
which a command line cannot hold.
"""

from __future__ import annotations

import json
import os
import socket
import sys

LOST_STATUS = 125
"""What the command exits with when the zygote does not answer (it has gone away)."""
REFUSED_STATUS = 126
"""What the command exits with when the zygote refuses its request (a shell's "cannot
execute")."""


def socket_address(address: str) -> str:
    """An address as ``socket`` takes it: ``@name`` is ``name`` in the abstract namespace."""
    return "\0" + address[1:] if address.startswith("@") else address


def shell_status(code: int) -> int:
    """A ``subprocess``-style status (-N for signal N) as a shell reports it (128 + N)."""
    return 128 - code if code < 0 else code


def run(address: str, program: str, argv: list[str]) -> int:
    """Have the zygote at ``address`` run ``program`` with ``argv`` on this process's
    standard streams, working directory and environment; its shell status."""
    request = {
        "program": program,
        "argv": argv,
        "cwd": os.getcwd(),
        "env": dict(os.environ),
    }
    with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as door:
        door.connect(socket_address(address))
        socket.send_fds(door, [json.dumps(request).encode()], [0, 1, 2])
        answer = door.recv(4096)
    if not answer:
        print(f"door {address}: the zygote went away before {program} ended", file=sys.stderr)
        return LOST_STATUS
    reply = json.loads(answer)
    if "error" in reply:
        print(f"door {address}: {reply['error']}", file=sys.stderr)
        return REFUSED_STATUS
    return shell_status(int(reply["code"]))


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: door.py ADDRESS PROGRAM [ARGUMENT ...]")
    sys.exit(run(sys.argv[1], sys.argv[2], sys.argv[3:]))
