"""One launch description per node, rendered as a process's argv or as a thread of the bench.

The description is the node's own command line: its fixed configuration (what a real board is
flashed with: preset, rates, seed, schedule) as flags. On a bus only threads can share
(`virtual`), the same argv is parsed by the node's own parser and wired by the node's own
`launch`, so a thread runs exactly the wiring a process does. Live settings (the controller's
gains and kind) go over MAVLink only, set and read back in bring-up.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.errors import BenchError
from bench.plans.plan import Plan
from bench.session.bringup import STARTUP_TIMEOUT_ENV
from bench.session.children import Child, Children
from bench.session.topology import Topology
from protocols.runtime.mavlink import CONTROLLER_SYSID, PLANT_SYSID
from protocols.runtime.realtime import StopFlag

READY_S = 30.0  # a node that writes a ready file, the gateway


@dataclass(frozen=True)
class Launch:
    name: str  # plant, controller, gateway
    module: str  # python -m MODULE run
    args: tuple[str, ...]  # its command line after `run`
    ready: Path | None = None  # a node that says it is up by writing this file (else bring-up hears it)

    def argv(self) -> list[str]:
        """-P: the installed packages, whatever folders the current directory holds (a `plant_emulator/`
        there would otherwise come first on the node's sys.path)."""
        return [sys.executable, "-P", "-m", self.module, "run", *self.args]


def _events_json(plan: Plan) -> str:
    return json.dumps([asdict(e) for e in plan.scheduled_events() if e.action != "kill"])


def _fifo_flags(plan: Plan) -> list[str]:
    return ["--fifo", str(plan.realtime["fifo"])] if plan.realtime.get("fifo") else []


def _rt_flags(plan: Plan, top: Topology) -> list[str]:
    """The plant's and the controller's (the gateway takes the priority only: it never waits on one peer)."""
    return _fifo_flags(plan) + (["--mlock"] if plan.realtime.get("mlock") else []) + _spin_flags(plan, top)


def _spin_flags(plan: Plan, top: Topology) -> list[str]:
    """The lockstep poll (the nodes' default unless the plan sets it). Off where a third process is
    on the step's path, the gateway between the buses or the supervisor streaming the demand: on
    two cores the two polling nodes would hold the CPUs it needs, every step."""
    if top.gateway or plan.demand:
        return ["--spin-us", "0"]
    return ["--spin-us", repr(float(plan.realtime["spin_us"]))] if "spin_us" in plan.realtime else []


def _supervisor_flags(plan: Plan) -> list[str]:
    """A node stops when the bench's heartbeat is older than this: the control plane's patience."""
    return ["--supervisor-timeout", repr(max(3.0, plan.mavlink_timeout_s))]


def _cpus(cpus: str) -> list[str]:
    """The node pins its loop there once started up (bench/plans/placement.py); a thread of the bench is not pinned."""
    return ["--cpus", cpus] if cpus else []


def _first_sample(plan: Plan) -> list[str]:
    return ["--first-sample", str(plan.first_sample)] if plan.first_sample else []


def plant(plan: Plan, top: Topology, port: int, run_dir: Path, cpus: str = "") -> Launch:
    ps = plan.plant
    args = ["--transport", str(top.plant_bus), "--preset", ps.preset, "--mode", plan.mode, "--rate", repr(ps.io_hz),
            "--substeps", str(ps.substeps), "--speed-hz", repr(ps.speed_hz), "--pressure-hz", repr(ps.pressure_hz),
            "--status-hz", repr(ps.status_hz), "--watchdog", repr(ps.watchdog_s), "--seed", str(plan.seed),
            "--lockstep-timeout", repr(ps.lockstep_timeout_s), "--lockstep-repeats", str(ps.lockstep_repeats),
            "--duration", repr(plan.duration_s), "--mavlink", f"127.0.0.1:{port}", "--sysid", str(PLANT_SYSID),
            "--wait-start", "--report", str(run_dir / "plant.report.json"), "--events", _events_json(plan),
            *_rt_flags(plan, top), *_supervisor_flags(plan), *_first_sample(plan), *_cpus(cpus)]
    for k, v in ps.perturbation.items():
        args += ["--perturb", f"{k}={v!r}"]
    return Launch("plant", "plant_emulator", tuple(args))


def _flashed(plan: Plan) -> list[str]:
    """A board's fixed configuration, as it would be flashed: the law, its preset and every field the
    plan sets that is not live. The live ones (gains, kinds, switches: controller_target.node.PARAMS)
    travel one way only, by MAVLink: bring-up sets each and reads it back."""
    from controller_target.node import PARAMS

    live = {fld for fld, _, _ in PARAMS.values()}
    c = dict(plan.controller)
    args = ["--controller", str(c.pop("kind", "absc"))]
    if c.get("preset"):
        args += ["--preset", str(c.pop("preset"))]
    c.pop("preset", None)
    for key, value in c.items():
        if key == "model":
            args += [a for k, v in value.items() for a in ("--set", f"model.{k}={float(v)!r}")]
        elif key not in live:
            args += ["--set", f"{key}={float(value)!r}"]
    return args


def controller(plan: Plan, top: Topology, port: int, run_dir: Path, cpus: str = "") -> Launch:
    plan.controller_config()  # refuses a bad table here, with the plan's field names
    args = ["--transport", str(top.controller_bus), *_flashed(plan),
            "--reference", json.dumps(plan.reference), "--mavlink", f"127.0.0.1:{port}",
            "--sysid", str(CONTROLLER_SYSID), "--report", str(run_dir / "controller.report.json"),
            "--events", _events_json(plan), *_rt_flags(plan, top), *_supervisor_flags(plan), *_first_sample(plan),
            *(["--lockstep"] if plan.mode == "lockstep" else []), *_cpus(cpus)]
    return Launch("controller", "controller_target", tuple(args))


def gateway(plan: Plan, top: Topology, run_dir: Path, cpus: str = "") -> Launch:
    args = ["--plant-side", str(top.plant_bus), "--controller-side", str(top.controller_bus),
            "--events", _events_json(plan), "--seed", str(plan.seed),
            "--report", str(run_dir / "gateway.report.json"), "--ready", str(run_dir / "gateway.ready"),
            *_first_sample(plan), *_fifo_flags(plan), *_cpus(cpus)]
    return Launch("gateway", "bench.nodes.gateway", tuple(args), ready=run_dir / "gateway.ready")


def start(launch: Launch, children: Children, as_thread: bool) -> Child:
    """Every node one way: `python -m MODULE run ARGS` as a process, or its own `parse_run`, `launch`
    and `serve` (MODULE/__main__.py) on the same argv as a thread of the bench."""
    if not as_thread:
        child = children.spawn(launch.name, launch.argv())
        if launch.ready is not None:
            _wait_ready(children, launch.name, launch.ready)
        return child
    main = importlib.import_module(f"{launch.module}.__main__")
    stop = StopFlag()
    node = main.launch(main.parse_run(list(launch.args)), stop, in_process=True)
    box: list[Child] = []

    def body() -> None:
        code = main.serve(node)
        while not box:  # the child record is made right after the thread starts
            time.sleep(0.001)
        box[0].exit_code = int(code)

    child = children.thread(launch.name, body, stop)
    box.append(child)
    return child


def _wait_ready(children: Children, name: str, ready: Path) -> None:
    wait_s = max(READY_S, float(os.environ.get(STARTUP_TIMEOUT_ENV) or 0.0))
    deadline = time.monotonic() + wait_s
    while not ready.exists():
        if time.monotonic() > deadline or not children.alive(name):
            raise BenchError(f"{name} did not come up within {wait_s:g} s; see {name}.log")
        time.sleep(0.05)
