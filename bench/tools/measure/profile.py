"""Where each process's time goes during a real session: py-spy sampling the plant, the controller
and the supervisor: where to work first, from the biggest cost down.

    python -m bench.tools.measure.profile [--plan soak] [--duration 60] [--out DIR]

Runs `hil-bench run PLAN` as a user would, attaches `py-spy record --nonblocking` (never pauses
the real-time loops) to each process once its loop runs, and prints per process the functions
with the largest own and inclusive share of the samples; the collapsed stacks stay in DIR.
py-spy needs ptrace rights (root, or kernel.yama.ptrace_scope = 0). Never a test: it prints.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

PROCESSES = {"plant": "plant_emulator", "controller": "controller_target"}
RATE_HZ = 200  # py-spy samples per second: below the loop's 1 kHz, so the sampler itself costs little


def _descendants(root: int) -> dict[int, str]:
    """pid -> command line of every process under `root` (the session's own children only, never
    another run's nodes that happen to be on the machine)."""
    parent: dict[int, int] = {}
    cmd: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except (OSError, IndexError, ValueError):
                continue
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = cmd.get(c, "")
                todo.append(c)
    return out


def summarise(collapsed: Path, top: int = 12) -> dict[str, list[tuple[str, float]]]:
    """Own and inclusive shares of the samples per function (py-spy's collapsed 'a;b;c N' lines)."""
    own: Counter[str] = Counter()
    incl: Counter[str] = Counter()
    total = 0
    for line in collapsed.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack:
            continue
        count = int(n)
        total += count
        frames = stack.split(";")
        own[frames[-1]] += count
        for f in set(frames):
            incl[f] += count
    if total == 0:
        return {"own": [], "inclusive": []}
    return {"own": [(f, c / total) for f, c in own.most_common(top)],
            "inclusive": [(f, c / total) for f, c in incl.most_common(top)], "samples": total}  # type: ignore[dict-item]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="soak")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("runs") / f"profile-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    ap.add_argument("--realtime", default="auto", choices=("auto", "off"))
    args = ap.parse_args(argv)
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        print("profile: py-spy is not installed (pip install py-spy)", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    session = subprocess.Popen([sys.executable, "-m", "bench", "run", args.plan, "--duration", str(args.duration),
                                "--quiet", "--no-plots", "--realtime", args.realtime, "--runs-dir", str(args.out / "runs")],
                               stdout=(args.out / "session.log").open("w"), stderr=subprocess.STDOUT)
    pids: dict[str, int] = {"supervisor": session.pid}  # unshare execs in place: the same pid
    t0 = time.monotonic()
    while len(pids) <= len(PROCESSES) and time.monotonic() - t0 < 120 and session.poll() is None:
        for pid, cmd in _descendants(session.pid).items():
            for name, module in PROCESSES.items():
                if name not in pids and f"-m {module}" in cmd:
                    pids[name] = pid
        time.sleep(0.2)
    time.sleep(8.0)  # compile and start-up are not the loop
    length = max(5, int(args.duration - 8.0 - 8.0))
    spies = {}
    for name, pid in pids.items():
        argv = [spy, "record", "--pid", str(pid), "--nonblocking", "--rate", str(RATE_HZ), "--duration", str(length),
                "--nolineno", "--threads", "--format", "raw", "--output", str(args.out / f"{name}.txt")]
        spies[name] = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for p in spies.values():
        p.wait(timeout=length + 60)
    session.wait(timeout=args.duration * 3 + 300)
    report = {"plan": args.plan, "duration_s": args.duration, "profiled_s": length, "rate_hz": RATE_HZ,
              "pids": pids, "processes": {}}
    for name in pids:
        path = args.out / f"{name}.txt"
        if path.exists():
            report["processes"][name] = summarise(path)
    (args.out / "profile.json").write_text(json.dumps(report, indent=2))
    for name, s in report["processes"].items():
        print(f"\n== {name} ({s.get('samples', 0)} samples over {length} s at {RATE_HZ} Hz)")
        for kind in ("own", "inclusive"):
            print(f"  {kind}:")
            for f, share in s[kind]:
                print(f"    {share * 100:5.1f}%  {f}")
    print(f"\nsaved {args.out}/profile.json and the collapsed stacks beside it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
