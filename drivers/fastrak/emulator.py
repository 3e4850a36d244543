"""A simulated FASTRAK: the device's behaviour (sans-I/O), on a pseudo-terminal or by URL.

:class:`FastrakDevice` is the device itself, with no I/O: feed it the host's bytes
(:meth:`~FastrakDevice.receive`) and ask it what it has put on the line by a given time
(:meth:`~FastrakDevice.advance`). Time always comes from the caller, so a test can drive
it with a :class:`~fastrak.clock.VirtualClock` and never sleep.

What it does, as the real unit does (see ``docs/fastrak.md``):

* one 120 Hz measurement cycle shared by the active receivers (one receiver a tick, so
  each of n stations updates at 120/n Hz); in continuous mode (``C``) each tick's record
  goes out in station order, and when the baud rate cannot carry it (the previous record
  is still on the line) the solution is dropped silently, the station order kept;
* the commands the public drivers send, with CR, LF, CR LF or LF CR terminators (single
  letters need none; stray terminators are ignored): ``C c P F f U u S O l H X o D d W T``,
  ``^Y`` (a reset during which it neither listens nor talks), ``^S``/``^Q`` flow control;
  anything else gets the device's error record;
* faults on demand, seeded and counted (:class:`FaultPlan`): garbage, truncated records,
  records run together, stray bytes, lost bytes, a receiver out of the motion box (BIT
  letter ``x``), silence, and the port disappearing and coming back.

Two runners put it on a port: :class:`PtyEmulator` (a real pseudo-terminal, optionally
behind a stable symlink) and :class:`SimulatedSerial`, a pyserial URL handler for
``fastrak-sim://NAME?stations=4&baud=115200&faults=...`` (see :mod:`fastrak.urlhandler`).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import select
import threading
import tty
import urllib.parse
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fastrak.clock import Clock, SystemClock, VirtualClock
from fastrak.codec import (
    encode_error_reply,
    encode_output_list_reply,
    encode_record,
    encode_station_states,
    encode_status,
)
from fastrak.errors import EncodeError, FaultSpecError, MotionError, OutputListError
from fastrak.orientation import (
    euler_to_quaternion,
    quaternion_to_euler,
    quaternion_to_matrix,
)
from fastrak.outputlist import (
    DEFAULT_OUTPUT_LIST,
    ITEMS,
    STATIONS,
    Format,
    OutputList,
    RecordFormat,
    Units,
)

log = logging.getLogger(__name__)
F64 = NDArray[np.float64]

# -------------------------------------------------------------------------------------
# motion


@dataclass(frozen=True)
class Motion:
    """What the receivers do: positions (and orientations) of each station over time.

    ``t``: ``(n,)`` seconds, increasing, shared by the stations, or ``(n, s)``: each
    station's own sample times (as in a recording, where the stations are measured in
    turn); ``positions``: ``(n, s, 3)`` cm in the transmitter frame; ``orientation``:
    ``(n, s, 3)`` azimuth/elevation/roll degrees or ``(n, s, 4)`` scalar-first quaternions,
    or None (the receivers keep the identity attitude). The device samples it at each tick,
    interpolating linearly (positions) and by normalised linear interpolation (attitudes).
    """

    t: F64
    positions: F64
    orientation: F64 | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t, np.float64)
        p = np.asarray(self.positions, np.float64)
        if p.ndim != 3 or p.shape[2] != 3 or not 1 <= p.shape[1] <= 4 or p.shape[0] < 1:
            raise MotionError(
                f"motion positions must have shape (n, s, 3) with n >= 1, s in 1..4; got {p.shape}"
            )
        n, s = p.shape[:2]
        if t.shape not in ((n,), (n, s)):
            raise MotionError(f"motion t must have shape ({n},) or ({n}, {s}); got {t.shape}")
        tt = t.reshape(n, -1)
        if not np.isfinite(tt).all():
            raise MotionError("motion t must be finite")
        d = np.diff(tt, axis=0)
        if n > 1 and not (d > 0).all():
            i = int(np.flatnonzero((d <= 0).any(axis=1))[0])
            raise MotionError(
                f"motion t must increase; sample {i + 1} is not after sample {i} "
                f"({tt[i].tolist()} -> {tt[i + 1].tolist()})"
            )
        if not np.isfinite(p).all():
            i = int(np.flatnonzero(~np.isfinite(p).all(axis=(1, 2)))[0])
            raise MotionError(f"motion positions must be finite; sample {i} is not")
        if self.orientation is not None:
            o = np.asarray(self.orientation, np.float64)
            if o.shape[:2] != p.shape[:2] or o.ndim != 3 or o.shape[2] not in (3, 4):
                raise MotionError(
                    f"motion orientation must have shape {(n, s, 3)} (Euler degrees) "
                    f"or {(n, s, 4)} (quaternion); got {o.shape}"
                )
            if not np.isfinite(o).all():
                raise MotionError("motion orientation must be finite")
            q = euler_to_quaternion(o) if o.shape[2] == 3 else o.copy()
            norm = np.linalg.norm(q, axis=-1)
            if (norm < 1e-6).any():
                raise MotionError("motion quaternions must not be zero")
            q = q / norm[..., None]
        else:
            q = np.zeros((n, s, 4))
            q[..., 0] = 1.0
        # make consecutive quaternions agree in sign so interpolation takes the short way
        if n > 1:
            flip = np.cumprod(np.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0), axis=0)
            q[1:] *= flip[..., None]
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "_quat", q)
        object.__setattr__(self, "_tt", np.broadcast_to(tt, (n, s)))
        t0 = tt[:, 0]
        dt = float(np.median(np.diff(t0))) if n > 1 else 1.0 / 120
        object.__setattr__(self, "period", float(t0[-1] - t0[0]) + dt)

    @property
    def stations(self) -> int:
        return int(self.positions.shape[1])

    @property
    def quaternions(self) -> F64:
        """``(n, s, 4)`` the attitudes as unit quaternions."""
        q: F64 = self._quat  # type: ignore[attr-defined]
        return q

    @property
    def duration(self) -> float:
        """Length of one pass through the motion, s (to the wrap when looping)."""
        p: float = self.period  # type: ignore[attr-defined]
        return p

    def sample(self, t: float, *, loop: bool = True) -> tuple[F64, F64]:
        """Positions ``(s, 3)`` cm and quaternions ``(s, 4)`` at motion time ``t`` (s),
        ``t`` counted from the first sample. Past the end the motion wraps (``loop``) or
        holds its last sample."""
        tt: F64 = self._tt  # type: ignore[attr-defined]
        n, s = self.positions.shape[:2]
        t0 = float(tt[0, 0])
        period = self.duration
        tm = t0 + (math.fmod(t, period) if loop and t > 0 else max(t, 0.0))
        pos = np.empty((s, 3))
        quat = np.empty((s, 4))
        P, Q = self.positions, self.quaternions
        for k in range(s):
            ts = tt[:, k]
            if n == 1 or tm <= ts[0]:
                pos[k], quat[k] = P[0, k], Q[0, k]
                continue
            if tm >= ts[-1]:
                if not loop:
                    pos[k], quat[k] = P[-1, k], Q[-1, k]
                    continue
                # between the last sample and the wrap: blend towards the first
                span = max(ts[0] + period - ts[-1], 1e-9)
                w = min(1.0, (tm - ts[-1]) / span)
                a, b = P[-1, k], P[0, k]
                qa = Q[-1, k]
                qb = Q[0, k] if float(Q[0, k] @ qa) >= 0 else -Q[0, k]
            else:
                i = int(np.searchsorted(ts, tm, side="right")) - 1
                w = (tm - ts[i]) / (ts[i + 1] - ts[i])
                a, b, qa, qb = P[i, k], P[i + 1, k], Q[i, k], Q[i + 1, k]
            pos[k] = (1 - w) * a + w * b
            qq = (1 - w) * qa + w * qb
            quat[k] = qq / np.linalg.norm(qq)
        return pos, quat

    @classmethod
    def still(cls, positions: ArrayLike) -> Motion:
        """Receivers that do not move: ``positions`` ``(s, 3)`` cm."""
        p = np.asarray(positions, np.float64)
        return cls(np.array([0.0]), p[None, :, :])

    @classmethod
    def demo(cls, stations: int = 4, seconds: float = 10.0, rate_hz: float = 120.0) -> Motion:
        """A smooth, repeating movement of ``stations`` receivers (for a FASTRAK-only user)."""
        t = np.arange(0.0, seconds, 1.0 / rate_hz)
        w = 2 * np.pi / seconds
        base = np.array(
            [[20.0, 15.0, 15.0], [30.0, 18.0, 35.0], [38.0, 20.0, 52.0], [45.0, 22.0, 62.0]]
        )[:stations]
        amp = np.linspace(2.0, 12.0, stations)
        pos = (
            base[None, :, :]
            + amp[None, :, None]
            * np.stack(
                [np.sin(w * t), np.cos(2 * w * t) * 0.5, np.sin(w * t + 0.7) * 0.8], axis=-1
            )[:, None, :]
        )
        eul = np.zeros((t.size, stations, 3))
        eul[..., 0] = 30 * np.sin(w * t)[:, None]
        eul[..., 1] = 20 * np.cos(w * t)[:, None]
        eul[..., 2] = 45 * np.sin(2 * w * t)[:, None]
        return cls(t, pos, eul)


# -------------------------------------------------------------------------------------
# faults

RECORD_FAULTS = ("garbage", "truncate", "runtogether", "stray", "lost", "flip")
EPISODE_FAULTS = ("oob", "silence", "unplug")
FAULT_KINDS = RECORD_FAULTS + EPISODE_FAULTS
_DEFAULT_ARG = {"garbage": 16.0, "oob": 1.0, "silence": 1.0, "unplug": 1.0}


@dataclass(frozen=True)
class FaultRule:
    """``kind=P[:ARG]`` (random, probability P per record) or ``kind@T[:ARG]`` (once)."""

    kind: str
    probability: float = 0.0
    at: float | None = None
    arg: float = 0.0


@dataclass(frozen=True)
class FaultPlan:
    """A parsed fault specification (see :func:`parse_faults`)."""

    rules: tuple[FaultRule, ...] = ()

    @property
    def random(self) -> tuple[FaultRule, ...]:
        return tuple(r for r in self.rules if r.at is None and r.probability > 0)

    @property
    def scheduled(self) -> tuple[FaultRule, ...]:
        return tuple(sorted((r for r in self.rules if r.at is not None), key=lambda r: r.at or 0))

    def __str__(self) -> str:
        parts = []
        for r in self.rules:
            head = f"{r.kind}@{r.at:g}" if r.at is not None else f"{r.kind}={r.probability:g}"
            parts.append(head + (f":{r.arg:g}" if r.arg else ""))
        return ",".join(parts)


def parse_faults(spec: str | FaultPlan | None) -> FaultPlan:
    """Parse a fault SPEC: comma-separated items, each

    * ``KIND=P[:ARG]``: at every record the device sends, inject KIND with probability P;
    * ``KIND@T[:ARG]``: inject KIND once, at the first record at or after T seconds of
      device time (episode faults start at T exactly).

    KIND is one of ``garbage`` (ARG: at most this many random bytes, default 16),
    ``truncate``, ``runtogether``, ``stray``, ``lost``, ``flip`` (a digit of the record
    replaced by another, in binary one bit of a byte inverted: the record stays well formed,
    only the checks of its values can catch it), ``oob`` (the record's receiver
    reports BIT letter ``x`` for ARG seconds, default 1), ``silence`` (the device neither
    sends nor listens for ARG s) and ``unplug`` (the port vanishes for ARG s). A record
    gets at most one fault. Example: ``lost=0.01,stray=0.01,silence@5:1.5,unplug@10:2``.
    """
    if spec is None:
        return FaultPlan()
    if isinstance(spec, FaultPlan):
        return spec
    rules: list[FaultRule] = []
    total = 0.0
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        if "@" in item:
            kind, _, rest = item.partition("@")
        elif "=" in item:
            kind, _, rest = item.partition("=")
        else:
            raise FaultSpecError(
                f"fault {item!r}: expected KIND=PROBABILITY[:ARG] or KIND@SECONDS[:ARG]"
            )
        kind = kind.strip()
        if kind not in FAULT_KINDS:
            raise FaultSpecError(
                f"fault {item!r}: unknown kind {kind!r} (one of {', '.join(FAULT_KINDS)})"
            )
        num, _, arg_s = rest.partition(":")
        try:
            value = float(num)
            arg = float(arg_s) if arg_s else _DEFAULT_ARG.get(kind, 0.0)
        except ValueError:
            raise FaultSpecError(f"fault {item!r}: {num!r} / {arg_s!r} is not a number") from None
        if not math.isfinite(value) or not math.isfinite(arg) or arg < 0:
            raise FaultSpecError(f"fault {item!r}: values must be finite and ARG >= 0")
        if "@" in item:
            if value < 0:
                raise FaultSpecError(f"fault {item!r}: the time must be >= 0")
            rules.append(FaultRule(kind, at=value, arg=arg))
        else:
            if not 0 <= value <= 1:
                raise FaultSpecError(f"fault {item!r}: a probability is between 0 and 1")
            total += value
            rules.append(FaultRule(kind, probability=value, arg=arg))
        if kind == "garbage" and arg < 1:
            raise FaultSpecError(f"fault {item!r}: garbage needs at least 1 byte")
    if total > 1:
        raise FaultSpecError(f"fault probabilities add up to {total:g}; at most 1 per record")
    return FaultPlan(tuple(rules))


@dataclass(frozen=True)
class LogEntry:
    """One record the device produced: the clean bytes and what actually went out."""

    t: float
    station: int
    clean: bytes
    sent: bytes
    fault: str | None


# -------------------------------------------------------------------------------------
# the device


@dataclass(frozen=True)
class EmulatorConfig:
    """Settings of a simulated FASTRAK.

    ``stations``: receivers plugged in (stations 1..n); ``baud``: the line rate (10 bits a
    byte); ``reset_time_s``: how long ``^Y`` keeps it deaf and mute; ``power_up_*``: the
    state after power-up and ``^Y`` (the factory defaults: ASCII, inches, ``2,4,1``,
    polled); ``keep_log``: remember every record produced (:attr:`FastrakDevice.log`).
    """

    stations: int = 4
    baud: int = 115200
    rate_hz: float = 120.0
    reset_time_s: float = 10.0
    loop: bool = True
    faults: FaultPlan = field(default_factory=FaultPlan)
    seed: int = 0
    power_up_format: Format = Format.ASCII
    power_up_units: Units = Units.INCHES
    power_up_output_list: OutputList = DEFAULT_OUTPUT_LIST
    power_up_continuous: bool = False
    firmware: str = "3.000"
    system_id: str = "streamprim emulated FASTRAK"
    keep_log: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.stations <= 4:
            raise MotionError(f"stations must be 1-4; got {self.stations}")
        if self.baud <= 0 or self.rate_hz <= 0 or self.reset_time_s < 0:
            raise MotionError("baud and rate must be positive, the reset time >= 0")


_SINGLE = frozenset(b"CcPFfUuSDdWT")
_CTRL_RESET, _CTRL_SAVE, _XOFF, _XON = 0x19, 0x0B, 0x13, 0x11
_MAX_COMMAND = 250
_BAUD_CODES = {
    12: 1200,
    24: 2400,
    48: 4800,
    96: 9600,
    192: 19200,
    384: 38400,
    576: 57600,
    1152: 115200,
}


class FastrakDevice:
    """The simulated device (sans-I/O). See the module docstring.

    ``start``: the clock reading at power-up (cycles are at ``start + k / rate``).
    """

    def __init__(self, motion: Motion, config: EmulatorConfig | None = None, *, start: float):
        self.config = cfg = config or EmulatorConfig()
        if motion.stations < cfg.stations:
            raise MotionError(
                f"the motion has {motion.stations} station(s); the emulator needs {cfg.stations}"
            )
        self.motion = motion
        self.start = float(start)
        self.period = 1.0 / cfg.rate_hz
        self.baud = cfg.baud
        self.rng = np.random.default_rng(cfg.seed)
        self.faults_injected: dict[str, int] = dict.fromkeys(FAULT_KINDS, 0)
        self.records_sent = 0
        self.solutions_dropped = 0
        self.commands: list[bytes] = []
        self.log: list[LogEntry] = []
        self.generation = 0
        self._random = cfg.faults.random
        self._cum = np.cumsum([r.probability for r in self._random])
        self._scheduled: deque[FaultRule] = deque(cfg.faults.scheduled)
        self._pending_record_faults: deque[FaultRule] = deque()
        self._tx: deque[list[Any]] = deque()  # [start, bytes, sent_count]
        self._tx_free = self.start
        self._next_cycle = 0
        self._cmd: bytearray | None = None
        self.resetting_until = -math.inf
        self.hung_until = -math.inf
        self.unplugged_until = -math.inf
        self._oob_until: dict[int, float] = {}
        self._last_pos: dict[int, F64] = {}
        self._solution_t = self.start
        self._power_up()

    # --- state -----------------------------------------------------------------------

    def _power_up(self) -> None:
        cfg = self.config
        self.format = cfg.power_up_format
        self.units = cfg.power_up_units
        self.continuous = cfg.power_up_continuous
        self.output_lists: dict[int, OutputList] = dict.fromkeys(STATIONS, cfg.power_up_output_list)
        self.on: dict[int, bool] = {s: s <= cfg.stations for s in STATIONS}
        self.suspended = False
        self.compensation = False
        self.system_id = cfg.system_id
        self.hemisphere: dict[int, tuple[float, float, float]] = dict.fromkeys(
            STATIONS, (1.0, 0.0, 0.0)
        )
        self._pointer = 0

    @property
    def byte_time(self) -> float:
        return 10.0 / self.baud

    @property
    def active(self) -> list[int]:
        return [s for s in STATIONS if self.on[s]]

    def connected(self, now: float) -> bool:
        """False while the port has vanished (``unplug`` fault) at ``now``."""
        self._catch_up(now)
        return now >= self.unplugged_until

    def record_format(self, station: int) -> RecordFormat:
        return RecordFormat(self.output_lists[station], self.format, self.units)

    # --- time ------------------------------------------------------------------------

    def cycle_time(self, k: int) -> float:
        return self.start + k * self.period

    def next_event(self, now: float) -> float:
        """The next time at which output may change (a cycle, a byte done, a state end)."""
        t = self.cycle_time(self._next_cycle)
        if self._tx:
            # wake when the record on the line is complete (not at every byte)
            start, data, _sent = self._tx[0]
            t = min(t, start + len(data) * self.byte_time)
        for end in (self.resetting_until, self.hung_until, self.unplugged_until):
            if end > now:
                t = min(t, end)
        return max(t, now)

    def _catch_up(self, now: float) -> None:
        while self.cycle_time(self._next_cycle) <= now:
            tc = self.cycle_time(self._next_cycle)
            self._next_cycle += 1
            self._cycle(tc)

    def advance(self, now: float) -> bytes:
        """Run the device up to ``now``; return the bytes fully sent on the line since the
        last call (none while the port is unplugged: they are lost)."""
        self._catch_up(now)
        out = bytearray()
        bt = self.byte_time
        while self._tx:
            seg = self._tx[0]
            start, data, sent = seg
            done = len(data) if now >= start + len(data) * bt else max(0, int((now - start) / bt))
            done = min(done, len(data))
            if done > sent:
                out += data[sent:done]
                seg[2] = done
            if done >= len(data):
                self._tx.popleft()
            else:
                break
        if not self.connected(now):
            return b""
        return bytes(out)

    def _send(self, data: bytes, at: float) -> None:
        if not data:
            return
        start = max(at, self._tx_free)
        self._tx.append([start, data, 0])
        self._tx_free = start + len(data) * self.byte_time

    # --- the measurement cycle ---------------------------------------------------------

    def _mute(self, t: float) -> bool:
        return t < self.resetting_until or t < self.hung_until

    def _cycle(self, tc: float) -> None:
        """One 8.33 ms tick: the receivers are measured in turn, one per tick, so each of n
        active stations updates at 120/n Hz. The record goes out if the line is free;
        otherwise the solution is discarded and the same receiver is measured again at the
        next tick, so the order 1, 2, ..., n is kept and every station slows down alike."""
        self._run_scheduled(tc)
        self._solution_t = tc
        if self._mute(tc) or not self.continuous or self.suspended:
            return
        act = self.active
        if not act:
            return
        s = act[self._pointer % len(act)]
        if self._tx_free > tc + 1e-9:
            self.solutions_dropped += 1
            return
        self._emit(s, tc)
        self._pointer = (self._pointer + 1) % len(act)

    def _run_scheduled(self, tc: float) -> None:
        while self._scheduled and (self._scheduled[0].at or 0.0) <= tc - self.start:
            rule = self._scheduled.popleft()
            if rule.kind in ("silence", "unplug"):
                self._episode(rule.kind, rule.arg, self.start + (rule.at or 0.0))
            else:
                self._pending_record_faults.append(rule)

    def _episode(self, kind: str, seconds: float, t: float, station: int | None = None) -> None:
        self.faults_injected[kind] += 1
        if kind == "silence":
            self.hung_until = max(self.hung_until, t + seconds)
            self._cmd = None
        elif kind == "unplug":
            self.unplugged_until = max(self.unplugged_until, t + seconds)
            self.generation += 1
        elif kind == "oob" and station is not None:
            self._oob_until[station] = t + seconds
        log.debug("fault %s for %.3f s at %.3f", kind, seconds, t)

    def _values(self, station: int, t: float) -> tuple[list[float], str]:
        pos_cm, q = self.motion.sample(t - self.start, loop=self.config.loop)
        p = pos_cm[station - 1] / self.units.to_cm
        quat = q[station - 1]
        rf = self.record_format(station)
        vals: list[float] = []
        R: F64 | None = None
        eul: F64 | None = None
        for code in rf.output_list.items:
            it = ITEMS[code]
            qn = it.quantity
            if qn is None:
                continue
            if qn == "position":
                lim = 999.99 if it.scale16 == 0 else it.scale16 * 0.9999
                vals.extend(np.clip(p, -lim, lim).tolist())
            elif qn == "relative":
                prev = self._last_pos.get(station, p)
                vals.extend(np.clip(p - prev, -999.99, 999.99).tolist())
            elif qn == "euler":
                if eul is None:
                    eul = quaternion_to_euler(quat)
                e = eul.copy()
                if it.scale16:
                    e = np.clip(e, -179.99, 179.97)
                vals.extend(e.tolist())
            elif qn == "quaternion":
                qq = quat * (1.0 if quat[0] >= 0 else -1.0)
                if it.scale16:
                    qq = np.clip(qq, -0.9998, 0.9998)
                vals.extend(qq.tolist())
            elif qn in ("x_axis", "y_axis", "z_axis"):
                if R is None:
                    R = quaternion_to_matrix(quat)
                vals.extend(R["xyz".index(qn[0])].tolist())
            elif qn == "stylus":
                vals.append(0.0)
        self._last_pos[station] = p
        letter = "x" if self._oob_until.get(station, -math.inf) > t else " "
        return vals, letter

    def _record(self, station: int, t: float) -> bytes:
        vals, letter = self._values(station, t)
        fmt = self.record_format(station)
        try:
            return encode_record(station, vals, fmt, error=letter)
        except EncodeError:
            # where the format cannot print the value the device flags the record
            return encode_record(station, [0.0] * len(vals), fmt, error="y")

    def _draw(self) -> FaultRule | None:
        if self._pending_record_faults:
            return self._pending_record_faults.popleft()
        if self._random:
            u = float(self.rng.random())
            i = int(np.searchsorted(self._cum, u, side="right"))
            if i < len(self._random):
                return self._random[i]
        return None

    def _emit(self, station: int, t: float) -> None:
        if self._mute(t):
            return
        try:
            self.record_format(station)
        except OutputListError:
            return  # e.g. 16-bit items while in ASCII: nothing the device can print
        rule = self._draw()
        kind = None if rule is None else rule.kind
        if rule is not None and kind in EPISODE_FAULTS:
            self._episode(rule.kind, rule.arg, t, station)
            if kind == "silence":
                return
        clean = self._record(station, t)
        data = clean
        if rule is not None and kind in RECORD_FAULTS:
            data = self._damage(clean, rule, station)
            self.faults_injected[rule.kind] += 1
        self.records_sent += 1
        if self.config.keep_log:
            self.log.append(LogEntry(t, station, clean, data, kind))
        self._send(data, t)

    def _damage(self, rec: bytes, rule: FaultRule, station: int) -> bytes:
        kind = rule.kind
        L = len(rec)
        rng = self.rng
        if kind == "garbage":
            n = int(rng.integers(1, int(rule.arg) + 1))
            return bytes(rng.integers(0, 256, n, dtype=np.uint8).tolist()) + rec
        if kind == "truncate":
            return rec[: int(rng.integers(3, max(4, L - 2)))]
        if kind == "runtogether":
            # the terminator is lost, so this record runs into the next one
            return rec[: -2 if self.output_lists[station].terminated else -1]
        if kind == "stray":
            at = int(rng.integers(1, L))
            return rec[:at] + bytes([int(rng.integers(0, 256))]) + rec[at:]
        if kind == "flip":
            digits = [i for i in range(3, L) if 0x30 <= rec[i] <= 0x39]
            out = bytearray(rec)
            if digits:
                at = digits[int(rng.integers(0, len(digits)))]
                out[at] = 0x30 + (rec[at] - 0x30 + int(rng.integers(1, 10))) % 10
            else:
                at = int(rng.integers(3, L))
                out[at] ^= 1 << int(rng.integers(0, 8))
            return bytes(out)
        # lost
        at = int(rng.integers(0, L))
        return rec[:at] + rec[at + 1 :]

    # --- commands --------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """The host wrote ``data`` at ``now``."""
        self._catch_up(now)
        if self._mute(now):
            return  # resetting or hung: deaf
        for b in data:
            if b == _CTRL_RESET:
                self._cmd = None
                self.commands.append(b"\x19")
                self._reset(now)
                return  # deaf until the reset is over
            if b == _XOFF:
                self.suspended = True
                continue
            if b == _XON:
                self.suspended = False
                continue
            if b == _CTRL_SAVE:
                continue
            if self._cmd is None:
                if b in (0x0D, 0x0A, 0x20):
                    continue
                if b in _SINGLE:
                    self.commands.append(bytes([b]))
                    self._single(chr(b), now)
                elif 0x41 <= b <= 0x7A and chr(b).isalpha():
                    self._cmd = bytearray([b])
                continue
            if b in (0x0D, 0x0A):
                cmd, self._cmd = bytes(self._cmd), None
                self.commands.append(cmd)
                self._param(cmd.decode("latin-1"), now)
                continue
            self._cmd.append(b)
            if len(self._cmd) > _MAX_COMMAND:
                text = self._cmd.decode("latin-1")
                self._cmd = None
                self._send(encode_error_reply(text, -5), now)

    def _reset(self, now: float) -> None:
        self.resetting_until = now + self.config.reset_time_s
        self._tx.clear()
        self._tx_free = now
        self._power_up()

    def _single(self, c: str, now: float) -> None:
        if c == "C":
            self.continuous = True
        elif c == "c":
            self.continuous = False
        elif c == "P":
            if not self.continuous:
                for s in self.active:
                    self._emit(s, self._solution_t)
        elif c == "F":
            self.format = Format.ASCII
        elif c == "f":
            self.format = Format.BINARY
        elif c == "U":
            self.units = Units.INCHES
        elif c == "u":
            self.units = Units.CM
        elif c == "S":
            act = self.active
            st = act[self._pointer % len(act)] if act else None
            mask = sum(1 << (s - 1) for s in STATIONS if s <= self.config.stations)
            self._send(
                encode_status(
                    station=st,
                    fmt=self.format,
                    units=self.units,
                    continuous=self.continuous,
                    compensation=self.compensation,
                    sensor_map=f"{mask:X}",
                    firmware=self.config.firmware,
                    system_id=self.system_id,
                ),
                now,
            )
        elif c == "D":
            self.compensation = True
        elif c == "d":
            self.compensation = False
        elif c == "W":
            self._power_up()
        elif c == "T":
            self._send(b"2 T   0\r\n", now)

    def _param(self, text: str, now: float) -> None:
        letter, args = text[0], text[1:]
        parts = [p.strip() for p in args.split(",")] if args else []

        def error(code: int, fld: int = 1) -> None:
            self._send(encode_error_reply(text, code, field=fld), now)

        def station_arg() -> int | None:
            if not parts or not parts[0]:
                error(-1)
                return None
            if parts[0] not in ("1", "2", "3", "4"):
                error(-3)
                return None
            return int(parts[0])

        if letter == "O":
            s = station_arg()
            if s is None:
                return
            if len(parts) == 1:
                self._send(encode_output_list_reply(s, self.output_lists[s]), now)
                return
            try:
                ol = OutputList(tuple(int(p) for p in parts[1:]))
                ol.check(Format.BINARY)
                if all(ITEMS[i].ascii is not None for i in ol.items):
                    ol.check(Format.ASCII)
            except (ValueError, OutputListError):
                error(-3, 2)
                return
            self.output_lists[s] = ol
        elif letter == "l":
            s = station_arg()
            if s is None:
                return
            if len(parts) == 1:
                self._send(encode_station_states(s, [self.on[k] for k in STATIONS]), now)
                return
            if parts[1] not in ("0", "1"):
                error(-3, 2)
                return
            # a station without a receiver plugged in cannot be turned on
            self.on[s] = parts[1] == "1" and s <= self.config.stations
            self._pointer = 0
        elif letter == "H":
            s = station_arg()
            if s is None:
                return
            if len(parts) == 1:
                h = self.hemisphere[s]
                body = "".join(f"{v:7.2f}" for v in h)
                self._send(f"2{s}H{body}\r\n".encode(), now)
                return
            try:
                x, y, z = (float(p) for p in parts[1:4])
            except ValueError:
                error(-2, 2)
                return
            self.hemisphere[s] = (x, y, z)
        elif letter == "X":
            self.system_id = args[:32]
        elif letter == "o":
            try:
                code = int(parts[0])
            except (ValueError, IndexError):
                error(-2)
                return
            if code not in _BAUD_CODES:
                error(-3)
                return
            self.baud = _BAUD_CODES[code]
        elif letter in "ARBbGrIxveNyQV":
            pass  # accepted; no effect on the simulated data
        else:
            error(-99)


# -------------------------------------------------------------------------------------
# pseudo-terminal runner


class PtyEmulator:
    """Run a :class:`FastrakDevice` on a real pseudo-terminal.

    ``link``: a symlink kept pointing at the current pty (it is removed while the port is
    unplugged and recreated, to the new pty, when it comes back, as udev does for a USB
    adapter). ``on_port`` is called with the new path each time a pty is (re)created.
    """

    def __init__(
        self,
        device: FastrakDevice,
        *,
        link: str | os.PathLike[str] | None = None,
        clock: Clock | None = None,
        on_port: Callable[[str], None] | None = None,
    ) -> None:
        self.device = device
        self.link = None if link is None else Path(link)
        self.clock = clock or SystemClock()
        self.on_port = on_port
        self.path: str | None = None
        self.overrun_bytes = 0
        self.ports_created = 0
        self.write_log: list[tuple[float, bytes]] | None = None
        """Set to a list to record (clock time after the write, bytes) of every write."""
        self._master: int | None = None
        self._slave: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._received = threading.Condition()
        self._open()

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self.ports_created += 1
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.path)
            tmp.replace(self.link)
        if self.on_port is not None:
            self.on_port(self.path)

    def _close_pty(self) -> None:
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def step(self, max_wait: float = 0.05) -> None:
        """One turn of the loop: deliver due output, wait for input or the next event."""
        dev = self.device
        now = self.clock.now()
        up = dev.connected(now)
        if not up and self._master is not None:
            log.info("emulated port unplugged")
            self._close_pty()
        elif up and self._master is None:
            self._open()
            log.info("emulated port back at %s", self.path)
        out = dev.advance(now)
        master = self._master
        if out and master is not None:
            try:
                n = os.write(master, out)
                self.overrun_bytes += len(out) - n
                if self.write_log is not None:
                    self.write_log.append((self.clock.now(), out[:n]))
            except BlockingIOError:
                self.overrun_bytes += len(out)  # nobody reads: the bytes are lost
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
        wait = max(0.0, min(dev.next_event(now) - now, max_wait))
        if master is None:
            self._stop.wait(wait)
            return
        try:
            ready, _, _ = select.select([master], [], [], wait)
        except (OSError, ValueError):
            return
        if ready:
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return
                raise
            if data:
                with self._received:
                    dev.receive(data, self.clock.now())
                    self._received.notify_all()

    def wait_until(self, done: Callable[[FastrakDevice], bool], timeout: float) -> bool:
        """Wait (up to ``timeout`` s) until ``done(device)`` holds, checked each time the
        device has taken in what the host wrote: e.g. until it has read a command the host
        sent, which this thread picks off the pty a moment after the write. Returns
        whether it holds."""
        with self._received:
            return self._received.wait_for(lambda: done(self.device), timeout)

    def run(self, stop: threading.Event | None = None) -> None:
        """Loop until :meth:`stop` (or ``stop`` is set)."""
        ev = stop or self._stop
        try:
            while not ev.is_set() and not self._stop.is_set():
                self.step()
        finally:
            self._close_pty()

    def start(self) -> PtyEmulator:
        """Run in a daemon thread."""
        self._thread = threading.Thread(target=self.run, name="fastrak-pty", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, close the pty and remove the symlink (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5)
            self._thread = None
        self._close_pty()

    def __enter__(self) -> PtyEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# -------------------------------------------------------------------------------------
# in-process port (pyserial URL handler)


class Simulator:
    """A device and its clock, shared by every :class:`SimulatedSerial` opened on it.

    Holds what the device has sent and the host has not read yet (the host's input buffer,
    ``buffer_size`` bytes; beyond that bytes are lost, as in a kernel tty buffer).
    """

    def __init__(self, device: FastrakDevice, clock: Clock, *, buffer_size: int = 16384):
        self.device = device
        self.clock = clock
        self.buffer_size = buffer_size
        self.rx = bytearray()
        self.overrun_bytes = 0
        self.lock = threading.RLock()

    def pump(self) -> None:
        with self.lock:
            out = self.device.advance(self.clock.now())
            if out:
                self.rx += out
                extra = len(self.rx) - self.buffer_size
                if extra > 0:
                    del self.rx[-extra:]
                    self.overrun_bytes += extra


_REGISTRY: dict[str, Simulator] = {}
_REGISTRY_LOCK = threading.Lock()


def register_simulator(name: str, sim: Simulator) -> None:
    """Make ``fastrak-sim://NAME`` open ``sim`` (state survives closing and reopening)."""
    with _REGISTRY_LOCK:
        _REGISTRY[name] = sim


def unregister_simulator(name: str) -> None:
    with _REGISTRY_LOCK:
        _REGISTRY.pop(name, None)


def simulator_from_url(url: str) -> Simulator:
    """The registered simulator NAME of ``fastrak-sim://NAME?...``, or a new one built from
    the query: ``stations``, ``baud``, ``faults``, ``seed``, ``reset`` (s), ``clock``
    (``system`` or ``virtual``), ``continuous`` (0/1: power up streaming)."""
    parts = urllib.parse.urlsplit(url)
    name = parts.netloc
    with _REGISTRY_LOCK:
        if name in _REGISTRY:
            return _REGISTRY[name]
    q = {k: v[-1] for k, v in urllib.parse.parse_qs(parts.query).items()}
    try:
        stations = int(q.get("stations", "4"))
        cfg = EmulatorConfig(
            stations=stations,
            baud=int(q.get("baud", "115200")),
            reset_time_s=float(q.get("reset", "10")),
            faults=parse_faults(q.get("faults", "")),
            seed=int(q.get("seed", "0")),
            power_up_continuous=q.get("continuous", "0") == "1",
        )
    except ValueError as exc:
        raise FaultSpecError(f"bad fastrak-sim URL {url!r}: {exc}") from exc
    clock: Clock = VirtualClock() if q.get("clock") == "virtual" else SystemClock()
    dev = FastrakDevice(Motion.demo(stations), cfg, start=clock.now())
    return Simulator(dev, clock)


def _serial_base() -> type:
    import serial

    return serial.SerialBase  # type: ignore[no-any-return]


class SimulatedSerial(_serial_base()):  # type: ignore[misc]
    """A pyserial port connected to a :class:`Simulator` (``fastrak-sim://`` URLs).

    Reads block like a real port's (until ``size`` bytes or the timeout), waiting on the
    simulator's clock: with a :class:`VirtualClock` they return at once, time having
    jumped. A port opened before an ``unplug`` fault stays dead, like the node of a USB
    adapter that went away; open a new one once the device is back.
    """

    is_open: bool
    sim: Simulator
    _generation: int

    def open(self) -> None:
        import serial

        if self._port is None:
            raise serial.SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise serial.SerialException("Port is already open.")
        try:
            self.sim = simulator_from_url(self.portstr)
        except Exception as exc:
            raise serial.SerialException(f"could not open {self.portstr}: {exc}") from exc
        with self.sim.lock:
            now = self.sim.clock.now()
            if not self.sim.device.connected(now):
                raise serial.SerialException(
                    f"could not open port {self.portstr}: no such device (unplugged)"
                )
            self.sim.pump()
            self._generation = self.sim.device.generation
        self.is_open = True

    def _check(self) -> None:
        import serial

        if not self.is_open:
            raise serial.PortNotOpenError()
        dev = self.sim.device
        if dev.generation != self._generation or not dev.connected(self.sim.clock.now()):
            raise serial.SerialException(
                "device reports readiness to read but returned no data "
                "(device disconnected or multiple access on port?)"
            )

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self) -> None:
        pass

    def from_url(self, url: str) -> str:
        return url

    @property
    def in_waiting(self) -> int:
        with self.sim.lock:
            self._check()
            self.sim.pump()
            return len(self.sim.rx)

    def read(self, size: int = 1) -> bytes:
        sim = self.sim
        clock = sim.clock
        out = bytearray()
        deadline = None if self._timeout is None else clock.now() + self._timeout
        while True:
            with sim.lock:
                self._check()
                sim.pump()
                take = min(size - len(out), len(sim.rx))
                if take:
                    out += sim.rx[:take]
                    del sim.rx[:take]
                now = clock.now()
                if len(out) >= size or (deadline is not None and now >= deadline):
                    return bytes(out)
                nxt = sim.device.next_event(now)
            wait = nxt - now if deadline is None else min(nxt, deadline) - now
            clock.sleep(max(wait, 1e-6))

    def write(self, data: bytes) -> int:
        sim = self.sim
        with sim.lock:
            self._check()
            sim.pump()
            sim.device.receive(bytes(data), sim.clock.now())
        return len(data)

    def reset_input_buffer(self) -> None:
        with self.sim.lock:
            self._check()
            self.sim.pump()
            self.sim.rx.clear()

    def reset_output_buffer(self) -> None:
        pass

    def flush(self) -> None:
        pass

    @property
    def out_waiting(self) -> int:
        return 0


__all__ = [
    "EPISODE_FAULTS",
    "FAULT_KINDS",
    "RECORD_FAULTS",
    "EmulatorConfig",
    "FastrakDevice",
    "FaultPlan",
    "FaultRule",
    "LogEntry",
    "Motion",
    "PtyEmulator",
    "SimulatedSerial",
    "Simulator",
    "parse_faults",
    "register_simulator",
    "simulator_from_url",
    "unregister_simulator",
]
