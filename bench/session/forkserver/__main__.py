"""`python -m bench.session.forkserver FD`: the fork server's process (started by `ForkServer`)."""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Sequence

from bench.session.forkserver.server import serve


def main(argv: Sequence[str]) -> int:
    if len(argv) not in (1, 2) or not argv[0].isdigit():  # the second: room for the children's titles
        print(f"usage: python -m bench.session.forkserver FD [ROOM] (FD: a SOCK_SEQPACKET socket); got {list(argv)[:2]}",
              file=sys.stderr)
        return 2
    sock = socket.socket(fileno=int(argv[0]))
    return serve(sock)


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # no teardown of numba and llvmlite (0.45 s), as a node's own exit
