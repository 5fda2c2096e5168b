"""A stand-in node for the launch tests: `main(argv)` says what it was started with, then ends as asked."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="forkprobe")
    ap.add_argument("--out", required=True, help="where to write what this process sees (JSON)")
    ap.add_argument("--exit", type=int, default=0)
    ap.add_argument("--sleep", type=float, default=0.0)
    ap.add_argument("--fail", action="store_true", help="raise instead of returning")
    args = ap.parse_args(argv)
    null = os.stat(os.devnull)
    stdin = os.fstat(0)
    seen = {"pid": os.getpid(), "pgid": os.getpgid(0), "sid": os.getsid(0), "cwd": os.getcwd(), "argv": sys.argv,
            "probe_env": os.environ.get("HIL_PROBE"),
            "stdin_devnull": (stdin.st_rdev, stdin.st_ino) == (null.st_rdev, null.st_ino)}
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(seen, fh)
    os.replace(tmp, args.out)
    print("forkprobe: to stdout", flush=True)
    print("forkprobe: to stderr", file=sys.stderr, flush=True)
    if args.sleep:
        time.sleep(args.sleep)
    if args.fail:
        raise RuntimeError("forkprobe failed as asked")
    return args.exit


if __name__ == "__main__":
    sys.exit(main())
