"""A bus log read into the arrays the fit needs, on the LVDT's sample grid.

Each command is placed at the sample it echoes (the plant applies it from that sample on, or a
delay later: the fit estimates the delay); the motor speed at the sample it carries; the chamber
pressures, which carry no sample, at the last LVDT sample before them in the log (the plant sends
a sample's other frames right after its LVDT frame). A rig that speaks another DBC is read with
`--dbc FILE` and a signal map naming, per role, the message and signal that carry it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import numpy as np

from bench.rundata.recording import can_log_formats
from bench.tools.identify.errors import LogClipped, LogGaps, LogTooShort, MissingFrames
from protocols.codec import DBC_PATH
from protocols.e2e import SampleClock

ROLES = {  # role -> the bench DBC's Message.Signal; the first four are required
    "position": "EHA_LVDT.Position", "position_sample": "EHA_LVDT.Sample",
    "command": "EHA_MotorSpeedCmd.SpeedCmd", "command_echo": "EHA_MotorSpeedCmd.EchoSample",
    "command_enable": "EHA_MotorSpeedCmd.Enable", "speed": "EHA_MotorSpeed.Speed",
    "speed_sample": "EHA_MotorSpeed.Sample", "pressure_a": "EHA_Pressures.PressureA",
    "pressure_b": "EHA_Pressures.PressureB",
}  # fmt: skip
REQUIRED = ("position", "position_sample", "command", "command_echo")
MIN_SAMPLES = 2000  # a fit window and a held-out tail of at least a second each at 1 kHz
MAX_MISSING_COMMANDS = 0.01  # fraction of samples without a command (held, as the plant holds it)
READERS = {".blf": can.BLFReader, ".asc": can.ASCReader, ".log": can.CanutilsLogReader}


@dataclass(frozen=True)
class SignalMap:
    """Per role, (message, signal, scale to SI); the bench's own DBC by default."""

    dbc: Path = DBC_PATH
    roles: dict[str, tuple[str, str, float]] = field(
        default_factory=lambda: {r: (*ms.split("."), 1.0) for r, ms in ROLES.items()})  # type: ignore[misc]

    @classmethod
    def parse(cls, dbc: Path | None, items: list[str]) -> SignalMap:
        """`role=Message.Signal` or `role=Message.Signal*scale` (e.g. position=Rig.PosMM*0.001)."""
        base = cls() if dbc is None else cls(dbc=dbc, roles={})
        roles = dict(base.roles)
        for item in items:
            role, _, target = item.partition("=")
            if role not in ROLES:
                raise MissingFrames(f"--map {item!r}: expected a role among {sorted(ROLES)}, got {role!r}")
            ref, _, scale = target.partition("*")
            msg, _, sig = ref.partition(".")
            if not msg or not sig:
                raise MissingFrames(f"--map {item!r}: expected role=Message.Signal[*scale]")
            try:
                roles[role] = (msg, sig, float(scale) if scale else 1.0)
            except ValueError:
                raise MissingFrames(f"--map {item!r}: expected a number after '*', got {scale!r}") from None
        return cls(dbc=base.dbc, roles=roles)


@dataclass(frozen=True)
class IdLog:
    """One log on its LVDT sample grid; NaN where a signal was not sent at a sample."""

    source: str
    period: float
    y: np.ndarray  # LVDT position, m
    u: np.ndarray  # motor speed command echoing each sample, rad/s
    pa: np.ndarray | None  # chamber pressures, Pa (None: not in the log)
    pb: np.ndarray | None
    w: np.ndarray | None  # motor speed feedback, rad/s
    range_m: float

    @property
    def n(self) -> int:
        return int(self.y.size)

    @property
    def has_pressures(self) -> bool:
        return self.pa is not None

    def window(self, a: int, b: int) -> IdLog:
        cut = (lambda x: None if x is None else x[a:b])  # noqa: E731
        return IdLog(self.source, self.period, self.y[a:b], self.u[a:b], cut(self.pa), cut(self.pb), cut(self.w),
                     self.range_m)


def _messages(path: Path) -> list[Callable[[], Iterator[can.Message]]]:
    if path.is_dir():
        found = can_log_formats(path)
        if not found:
            raise MissingFrames(f"{path}: expected can.blf, can.log or can.asc in the run folder, found none")
        return found
    if not path.exists():
        raise MissingFrames(f"{path}: expected a run folder or a .blf, .asc or candump .log file, got no such path")
    reader = READERS.get(path.suffix.lower())
    if reader is None or not path.is_file():
        raise MissingFrames(f"{path}: expected a run folder or a .blf, .asc or candump .log file")
    return [lambda: iter(reader(str(path)))]


def read_log(path: Path, signals: SignalMap | None = None, rate_hz: float = 1000.0) -> IdLog:
    """The log at `path` (a run folder's best readable format, or one file), checked and aligned."""
    signals = signals or SignalMap()
    last: Exception | None = None
    for messages in _messages(path):
        try:
            msgs = list(messages())
        except Exception as exc:  # an unclosed BLF, a torn line: the next format has it
            last = exc
            continue
        return _align(str(path), msgs, signals, 1.0 / rate_hz)
    raise MissingFrames(f"{path}: no readable CAN log ({last})")


def _decoders(signals: SignalMap) -> dict[int, tuple[str, Callable[[bytes], dict[str, float]]]]:
    db = cantools.database.load_file(str(signals.dbc))
    missing = [r for r in REQUIRED if r not in signals.roles]
    if missing:
        raise MissingFrames(f"signal map: expected the roles {list(REQUIRED)}, missing {missing} (--map role=Msg.Signal)")
    out: dict[int, tuple[str, Callable[[bytes], dict[str, float]]]] = {}
    for role, (msg_name, sig, _) in signals.roles.items():
        try:
            m = db.get_message_by_name(msg_name)
        except KeyError:
            raise MissingFrames(f"{signals.dbc}: role {role}: expected a message {msg_name!r}, not in the DBC") from None
        if sig not in {s.name for s in m.signals}:
            raise MissingFrames(f"{signals.dbc}: role {role}: expected signal {sig!r} in {msg_name}, "
                                f"got {[s.name for s in m.signals]}")
        out[m.frame_id] = (m.name, lambda data, m=m: m.decode(bytes(data), decode_choices=False, scaling=True))
    return out


def _align(source: str, msgs: list[can.Message], signals: SignalMap, period: float) -> IdLog:
    dec = _decoders(signals)
    roles = signals.roles
    by_msg: dict[str, list[tuple[str, str, float]]] = {}
    for role, (m, s, scale) in roles.items():
        by_msg.setdefault(m, []).append((role, s, scale))
    clock = SampleClock()
    ky: list[tuple[int, float]] = []
    cmds: dict[int, float] = {}
    speed: list[tuple[int, float]] = []
    press: list[tuple[int, float, float]] = []
    seen_ids: set[int] = set()
    for msg in msgs:
        seen_ids.add(msg.arbitration_id)
        d = dec.get(msg.arbitration_id)
        if d is None or msg.is_error_frame or msg.is_remote_frame:
            continue
        try:
            v = d[1](msg.data)
        except Exception:  # noqa: S112 - a frame the DBC cannot decode (wrong length): not this rig's
            continue
        got = {role: v[s] * scale for role, s, scale in by_msg[d[0]] if s in v}
        if "position" in got and "position_sample" in got:
            raw = int(got["position_sample"])
            if clock.last_raw is not None and raw == clock.last_raw:
                continue  # a lockstep re-send of the same sample
            ky.append((clock.update(raw), got["position"]))
        if "command" in got and "command_echo" in got and ky:
            k = clock.nearest(int(got["command_echo"]))
            on = got.get("command_enable", 1.0)
            cmds.setdefault(k, got["command"] if on else 0.0)
        if "speed" in got and ky:
            k = clock.nearest(int(got["speed_sample"])) if "speed_sample" in got else ky[-1][0]
            speed.append((k, got["speed"]))
        if "pressure_a" in got and "pressure_b" in got and ky:
            press.append((ky[-1][0], got["pressure_a"], got["pressure_b"]))
    return _grid(source, ky, cmds, speed, press, seen_ids, signals, period)


def _grid(source: str, ky: list[tuple[int, float]], cmds: dict[int, float], speed: list[tuple[int, float]],
          press: list[tuple[int, float, float]], seen_ids: set[int], signals: SignalMap, period: float) -> IdLog:
    pos_msg, cmd_msg = signals.roles["position"][0], signals.roles["command"][0]
    if not ky or not cmds:
        which = [m for m, got in ((pos_msg, ky), (cmd_msg, cmds)) if not got]
        ids = ", ".join(f"0x{i:X}" for i in sorted(seen_ids)[:12]) or "none"
        raise MissingFrames(f"{source}: expected {' and '.join(which)} frames ({signals.dbc.name}), found none; "
                            f"the log's IDs: {ids} (another DBC? pass --dbc FILE and --map role=Msg.Signal)")
    ks = np.array([k for k, _ in ky], dtype=np.int64)
    steps = np.diff(ks)
    if np.any(steps != 1):
        i = int(np.flatnonzero(steps != 1)[0])
        lost = int(np.sum(steps[steps > 1] - 1))
        raise LogGaps(f"{source}: expected every {pos_msg} sample, got {lost} missing ({int(np.sum(steps != 1))} gaps, "
                      f"the first after sample {int(ks[i] - ks[0])})")
    k0 = int(ks[0])
    last_cmd = max(k for k in cmds if k <= ks[-1]) if any(k <= ks[-1] for k in cmds) else k0 - 1
    n = last_cmd - k0 + 1
    if n < MIN_SAMPLES:
        raise LogTooShort(f"{source}: expected at least {MIN_SAMPLES} samples with commands, got {max(n, 0)}")
    y = np.array([p for _, p in ky[:n]])
    u = np.full(n, np.nan)
    for k, c in cmds.items():
        if k0 <= k < k0 + n:
            u[k - k0] = c
    holes = np.isnan(u)
    if holes.mean() > MAX_MISSING_COMMANDS:
        raise LogGaps(f"{source}: expected a {cmd_msg} echoing each sample, got none for {int(holes.sum())} of {n}")
    if holes.any():  # the plant holds the last command it accepted
        idx = np.where(~holes, np.arange(n), 0)
        np.maximum.accumulate(idx, out=idx)
        u = u[idx]
    db = cantools.database.load_file(str(signals.dbc))
    pm, ps, pscale = signals.roles["position"]
    sig = db.get_message_by_name(pm).get_signal_by_name(ps)
    range_m = min(abs(sig.minimum or 0.1), abs(sig.maximum or 0.1)) * pscale
    at_limit = np.abs(y) >= range_m * (1 - 1e-6)
    if at_limit.any():
        raise LogClipped(f"{source}: expected positions inside the sensor's range +-{range_m:g} m, got "
                         f"{int(at_limit.sum())} samples at the limit (the first at sample {int(np.argmax(at_limit))})")
    w = _sparse(n, k0, speed)
    pa = pb = None
    if press:
        pa = _sparse(n, k0, [(k, a) for k, a, _ in press])
        pb = _sparse(n, k0, [(k, b) for k, _, b in press])
        _check_pressure_range(source, db, signals, pa, pb)
    return IdLog(source, period, y, u, pa, pb, w, range_m)


def _sparse(n: int, k0: int, rows: list[tuple[int, float]]) -> np.ndarray | None:
    if not rows:
        return None
    out = np.full(n, np.nan)
    for k, v in rows:
        if k0 <= k < k0 + n and np.isnan(out[k - k0]):
            out[k - k0] = v
    return out


def _check_pressure_range(source: str, db: cantools.database.can.Database, signals: SignalMap,
                          pa: np.ndarray, pb: np.ndarray) -> None:
    for role, p in (("pressure_a", pa), ("pressure_b", pb)):
        m, s, scale = signals.roles[role]
        sig = db.get_message_by_name(m).get_signal_by_name(s)
        if sig.minimum is None or sig.maximum is None:
            continue
        lo, hi = sig.minimum * scale, sig.maximum * scale
        bad = (p <= lo + abs(lo) * 1e-6) | (p >= hi * (1 - 1e-6))
        if np.any(bad[~np.isnan(p)]):
            raise LogClipped(f"{source}: expected {m}.{s} inside [{lo:g}, {hi:g}], got {int(np.nansum(bad))} "
                             f"samples at a limit")
