"""Talking to a FASTRAK over a serial port: open, initialise, stream, recover, close.

:func:`open_port` is the one place that opens a port, by device path (``/dev/ttyUSB0``,
``/dev/fastrak``) or by pyserial URL (``fastrak-sim://``, ``rfc2217://``, ``socket://``).

:class:`Fastrak` (blocking) and :class:`AsyncFastrak` (asyncio, on pyserial-asyncio-fast)
share one initialisation plan, written once as a generator of steps (:func:`init_plan`):

1. (escalation only) ``^Y`` and wait ``reset_wait_s``; or a bare CR to end a half-typed
   command;
2. ``c`` (stop continuous output), let the record in flight finish, flush the input;
3. ``S``: a status record must come back (the device is there and listening);
4. units (``u``/``U``); station on/off (``l``) for 1-4, read back and checked;
5. each station's output list (``O``), read back and checked;
6. extra commands (hemisphere, filters...), then the data format (``F``/``f``);
7. ``S`` again: its flags must show the format and units asked for;
8. flush, then ``C`` (continuous) unless polling.

Each step is checked; a failure raises :class:`~fastrak.errors.InitError` naming the step,
what was sent and what came back. A failed attempt is retried one level harder (a CR first;
then ``^Y`` and the reset wait), as VRPN does, but the reset is the last resort.

While streaming, every record carries the monotonic time of its read (back-dated to its
first byte from the baud rate). A watchdog re-initialises when no complete record arrived
for ``watchdog_s``; a port that fails is closed and reopened with exponential backoff;
``close()`` stops the stream and is idempotent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
from collections.abc import AsyncIterator, Callable, Generator, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from fastrak.capture import RX, TX, CaptureWriter
from fastrak.clock import Clock, SystemClock
from fastrak.codec import Commands, Decoder
from fastrak.errors import (
    FastrakError,
    InitError,
    OutputListError,
    PortError,
    ReplyError,
    TrackerClosedError,
)
from fastrak.outputlist import STATIONS, Format, OutputList, RecordFormat, Units
from fastrak.records import (
    Record,
    Reply,
    StatusRecord,
    parse_output_list_reply,
    parse_station_states,
    parse_status,
)

log = logging.getLogger(__name__)

BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)


def open_port(
    port: str, *, baudrate: int = 115200, timeout: float = 0.05, exclusive: bool = True
) -> Any:
    """Open ``port`` (a device path or a pyserial URL) 8N1 without flow control.

    Returns the pyserial port object; raises :class:`PortError` naming the port and the
    reason.
    """
    import serial

    from fastrak.urlhandler import register

    register()
    try:
        if "://" in port:
            return serial.serial_for_url(
                port, baudrate=baudrate, timeout=timeout, write_timeout=2.0
            )
        return serial.Serial(
            port,
            baudrate=baudrate,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            timeout=timeout,
            write_timeout=2.0,
            xonxoff=False,
            rtscts=False,
            exclusive=exclusive,
        )
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PortError(f"cannot open serial port {port!r}: {exc}") from exc


@dataclass(frozen=True)
class FastrakConfig:
    """How to reach and set up the tracker. Times in seconds.

    The default output is ASCII ``2,1`` (position, CR LF: 26 bytes, 27 % of a 115,200-baud
    line at 120 records/s) in cm: the positions are all the arm model needs, and ASCII
    framing is checked byte for byte. Any record up to 96 bytes fits at 115,200 baud; at
    lower rates see :func:`baud_budget`.
    """

    port: str
    baudrate: int = 115200
    stations: tuple[int, ...] = (1, 2, 3, 4)
    output_list: OutputList | Mapping[int, OutputList] = field(
        default_factory=lambda: OutputList((2, 1))
    )
    format: Format = Format.ASCII
    units: Units = Units.CM
    continuous: bool = True
    watchdog_s: float = 0.5
    read_timeout_s: float = 0.05
    reply_timeout_s: float = 1.0
    settle_s: float = 0.05
    reset_wait_s: float = 15.0
    allow_reset: bool = True
    reopen_backoff_s: tuple[float, float] = (0.1, 5.0)
    give_up_s: float | None = None
    extra_commands: tuple[bytes, ...] = ()
    terminator: bytes = b"\r"
    exclusive: bool = True

    def __post_init__(self) -> None:
        st = tuple(sorted({int(s) for s in self.stations}))
        if not st or any(s not in STATIONS for s in st):
            raise OutputListError(
                f"stations must be a non-empty subset of 1-4; got {self.stations}"
            )
        object.__setattr__(self, "stations", st)
        for s in st:
            RecordFormat(self.list_for(s), self.format, self.units)  # validates
        if self.watchdog_s <= 0 or self.read_timeout_s <= 0 or self.reply_timeout_s <= 0:
            raise OutputListError("watchdog, read and reply timeouts must be positive")
        lo, hi = self.reopen_backoff_s
        if not 0 < lo <= hi:
            raise OutputListError(
                "reopen_backoff_s must be (initial, max) with 0 < initial <= max; "
                f"got {self.reopen_backoff_s}"
            )

    def list_for(self, station: int) -> OutputList:
        ol = self.output_list
        if isinstance(ol, OutputList):
            return ol
        if station not in ol:
            raise OutputListError(f"no output list given for station {station}")
        return ol[station]

    def formats(self) -> dict[int, RecordFormat]:
        return {s: RecordFormat(self.list_for(s), self.format, self.units) for s in self.stations}

    @property
    def byte_time(self) -> float:
        return 10.0 / self.baudrate


def baud_budget(
    formats: Mapping[int, RecordFormat], baudrate: int, rate_hz: float = 120.0
) -> float:
    """Fraction of the line the records need (> 1: the device drops solutions).

    The device measures one receiver per 1/120 s tick and sends its record; each byte takes
    10 bits (8N1), so the longest record must go out within one tick.
    """
    bits = max(f.length for f in formats.values()) * 10
    return bits * rate_hz / baudrate


# -------------------------------------------------------------------------------------
# the initialisation plan (shared by the blocking and the asyncio transports)


@dataclass(frozen=True)
class Send:
    step: str
    data: bytes


@dataclass(frozen=True)
class Pause:
    seconds: float


@dataclass(frozen=True)
class Flush:
    pass


@dataclass(frozen=True)
class Expect:
    """Wait up to ``timeout`` for a reply of ``kind`` (and ``station``); yields it or None."""

    step: str
    kind: str
    station: int | None
    timeout: float
    sent: bytes


Op = Send | Pause | Flush | Expect
Plan = Generator[Op, Reply | None, StatusRecord]


def init_plan(cfg: FastrakConfig, level: int = 0) -> Plan:
    """The initialisation sequence as steps; ``level`` 1 adds a CR first, 2 a ``^Y`` reset."""
    cmd = Commands(cfg.terminator)
    if level >= 2:
        yield Send("reset (^Y)", cmd.reinitialise)
        yield Pause(cfg.reset_wait_s)
    if level >= 1:
        yield Send("wake (CR)", b"\r")
    yield Send("stop continuous output", cmd.stop)
    longest = max(f.length for f in cfg.formats().values())
    yield Pause(max(cfg.settle_s, 3 * longest * cfg.byte_time))
    yield Flush()

    def expect(step: str, kind: str, station: int | None, sent: bytes) -> Expect:
        return Expect(step, kind, station, cfg.reply_timeout_s, sent)

    yield Send("status", cmd.status)
    r = yield expect("status", "S", None, cmd.status)
    if r is None:
        raise InitError(
            "no status record came back: is the tracker on, at this baud rate?",
            step="status",
            sent=cmd.status,
        )
    try:
        status = parse_status(r)
    except ReplyError as exc:
        raise InitError(str(exc), step="status", sent=cmd.status, received=r.raw) from exc
    if status.bit_error:
        log.warning("FASTRAK reports BIT error %s in its status record", status.bit_error)
    yield Send("units", cfg.units.command)
    for s in STATIONS:
        yield Send(
            f"station {s} {'on' if s in cfg.stations else 'off'}",
            cmd.station_state(s, s in cfg.stations),
        )
    q = cmd.read_station_state(1)
    yield Send("read station states", q)
    r = yield expect("read station states", "l", None, q)
    if r is None:
        raise InitError("no station-state record came back", step="read station states", sent=q)
    try:
        states = parse_station_states(r)
    except ReplyError as exc:
        raise InitError(str(exc), step="read station states", sent=q, received=r.raw) from exc
    want = tuple(s in cfg.stations for s in STATIONS)
    if states != want:
        missing = [s for s in cfg.stations if not states[s - 1]]
        raise InitError(
            f"stations on are {[s for s in STATIONS if states[s - 1]]}, expected "
            f"{list(cfg.stations)}" + (f" (no receiver at {missing}?)" if missing else ""),
            step="read station states",
            sent=q,
            received=r.raw,
        )
    for s in cfg.stations:
        ol = cfg.list_for(s)
        c = cmd.output_list(s, ol)
        yield Send(f"output list {s}", c)
        q = cmd.read_output_list(s)
        yield Send(f"read output list {s}", q)
        r = yield expect(f"read output list {s}", "O", s, q)
        if r is None:
            raise InitError("no output-list record came back", step=f"output list {s}", sent=c + q)
        try:
            got = parse_output_list_reply(r)
        except (ReplyError, OutputListError) as exc:
            raise InitError(str(exc), step=f"output list {s}", sent=c + q, received=r.raw) from exc
        if got != ol:
            raise InitError(
                f"station {s} output list reads back as {got}, expected {ol}",
                step=f"output list {s}",
                sent=c + q,
                received=r.raw,
            )
    for i, extra in enumerate(cfg.extra_commands):
        yield Send(f"extra command {i + 1}", extra)
    yield Send("data format", cfg.format.command)
    yield Send("check status", cmd.status)
    r = yield expect("check status", "S", None, cmd.status)
    if r is None:
        raise InitError("no status record after setting up", step="check status", sent=cmd.status)
    try:
        status = parse_status(r)
    except ReplyError as exc:
        raise InitError(str(exc), step="check status", sent=cmd.status, received=r.raw) from exc
    if status.format is not cfg.format or status.units is not cfg.units:
        raise InitError(
            f"status says {status.format.value}, {status.units.value}; expected "
            f"{cfg.format.value}, {cfg.units.value}",
            step="check status",
            sent=cmd.status,
            received=r.raw,
        )
    yield Flush()
    if cfg.continuous:
        yield Send("continuous output", cmd.continuous)
    return status


# -------------------------------------------------------------------------------------
# events and counters


@dataclass(frozen=True)
class TrackerEvent:
    """Something the transport did or saw: ``kind`` is one of ``opened``, ``initialised``,
    ``init-failed``, ``watchdog``, ``port-lost``, ``reopen-failed``, ``reopened``, ``closed``."""

    kind: str
    detail: str
    t: float


@dataclass
class TransportStats:
    """Counters of a transport; ``records`` counts the records handed to the caller."""

    opens: int = 0
    inits: int = 0
    init_failures: int = 0
    watchdog_trips: int = 0
    port_losses: int = 0
    reopens: int = 0
    records: int = 0


class _Core:
    """State and policy shared by the blocking and asyncio transports (no I/O here)."""

    def __init__(
        self,
        config: FastrakConfig,
        clock: Clock | None,
        on_event: Callable[[TrackerEvent], None] | None,
        capture: CaptureWriter | None,
    ) -> None:
        self.config = config
        self.clock: Clock = clock or SystemClock()
        self.on_event = on_event
        self.capture = capture
        self.stats = TransportStats()
        self.decoder = Decoder(config.formats(), byte_time=config.byte_time)
        self.status: StatusRecord | None = None
        self.closed = False
        self.last_record_t = self.clock.now()
        self.lost_since: float | None = None
        self.backoff = config.reopen_backoff_s[0]
        self.reopen_due = 0.0
        self.events: list[TrackerEvent] = []

    def event(self, kind: str, detail: str = "") -> None:
        ev = TrackerEvent(kind, detail, self.clock.now())
        self.events.append(ev)
        if len(self.events) > 1000:
            del self.events[:500]
        (
            log.warning
            if kind in ("watchdog", "port-lost", "init-failed", "reopen-failed")
            else log.info
        )("fastrak %s: %s %s", self.config.port, kind, detail)
        if self.on_event is not None:
            self.on_event(ev)

    def received(self, data: bytes, t: float) -> list[Record]:
        if self.capture is not None and data:
            self.capture.write(data, t, RX)
        recs = self.decoder.feed(data, t) if data else []
        if recs:
            self.last_record_t = t
        return recs

    def received_many(self, chunks: Sequence[tuple[float, bytes]]) -> list[Record]:
        """:meth:`received` for several reads, decoded in one pass (the same records)."""
        if len(chunks) == 1:
            return self.received(chunks[0][1], chunks[0][0])
        if self.capture is not None:
            for t, data in chunks:
                if data:
                    self.capture.write(data, t, RX)
        recs = self.decoder.feed_many([(data, t) for t, data in chunks if data])
        if recs:
            self.last_record_t = chunks[-1][0]
        return recs

    def sent(self, data: bytes) -> None:
        if self.capture is not None:
            self.capture.write(data, self.clock.now(), TX)

    def watchdog_due(self, now: float) -> bool:
        return self.config.continuous and now - self.last_record_t > self.config.watchdog_s

    def begin_stream(self) -> None:
        self.decoder.configure(self.config.formats())
        self.decoder.reset(anchored=True)
        self.last_record_t = self.clock.now()

    def lost(self, exc: BaseException) -> None:
        self.stats.port_losses += 1
        now = self.clock.now()
        if self.lost_since is None:
            self.lost_since = now
        self.backoff = self.config.reopen_backoff_s[0]
        self.reopen_due = now + self.backoff
        self.event("port-lost", str(exc))

    def reopen_failed(self, exc: BaseException) -> None:
        now = self.clock.now()
        self.backoff = min(self.backoff * 2, self.config.reopen_backoff_s[1])
        self.reopen_due = now + self.backoff
        self.event("reopen-failed", f"{exc}; next try in {self.backoff:.2f} s")
        gu = self.config.give_up_s
        if gu is not None and self.lost_since is not None and now - self.lost_since > gu:
            raise PortError(
                f"{self.config.port}: no working tracker for {now - self.lost_since:.1f} s "
                f"(gave up after {gu} s): {exc}"
            ) from exc

    def reopened(self) -> None:
        self.stats.reopens += 1
        self.lost_since = None
        self.backoff = self.config.reopen_backoff_s[0]
        self.event("reopened", self.config.port)

    def levels(self) -> list[int]:
        return [0, 1, 2] if self.config.allow_reset else [0, 1]

    def init_done(self, status: StatusRecord) -> None:
        self.status = status
        self.stats.inits += 1
        self.begin_stream()
        share = baud_budget(self.config.formats(), self.config.baudrate)
        self.event(
            "initialised",
            f"{len(self.config.stations)} station(s), {self.config.format.value}, "
            f"{self.config.units.value}, line {100 * share:.0f}% of {self.config.baudrate} baud",
        )
        if share > 1:
            log.warning(
                "a record needs %.0f%% of a 1/120 s tick at %d baud: the tracker will "
                "drop solutions (each station below %.0f Hz); use binary output, a shorter "
                "output list or a faster baud rate",
                100 * share,
                self.config.baudrate,
                120 / len(self.config.stations),
            )

    @staticmethod
    def matching(replies: Sequence[Reply], op: Expect) -> Reply | None:
        for r in replies:
            if r.kind == "E":
                raise InitError(
                    f"the device answered with an error: {r.body.strip()}",
                    step=op.step,
                    sent=op.sent,
                    received=r.raw,
                )
            if r.kind == op.kind and (op.station is None or r.station == op.station):
                return r
        return None


def _serial_errors() -> tuple[type[BaseException], ...]:
    import serial

    return (serial.SerialException, OSError)


# -------------------------------------------------------------------------------------
# blocking transport


class Fastrak:
    """A FASTRAK on a serial port, blocking API.

    ``open()`` opens the port and initialises the device; ``read()`` returns the records
    that arrived (within ``timeout``), recovering from silence and lost ports on the way;
    ``records()`` iterates for ever (until ``close()``). Use it from one thread (the one
    that reads); the service runs it in its own thread so read times stay accurate.
    ``capture``: a :class:`~fastrak.capture.CaptureWriter` that receives every byte read
    and written, with its time.
    """

    def __init__(
        self,
        config: FastrakConfig,
        *,
        clock: Clock | None = None,
        on_event: Callable[[TrackerEvent], None] | None = None,
        capture: CaptureWriter | None = None,
    ) -> None:
        self._core = _Core(config, clock, on_event, capture)
        self._port: Any = None
        self._lock = threading.Lock()

    # --- public ----------------------------------------------------------------------

    @property
    def config(self) -> FastrakConfig:
        return self._core.config

    @property
    def stats(self) -> TransportStats:
        return self._core.stats

    @property
    def decoder(self) -> Decoder:
        return self._core.decoder

    @property
    def status(self) -> StatusRecord | None:
        """The status record read at the last initialisation."""
        return self._core.status

    @property
    def events(self) -> list[TrackerEvent]:
        return self._core.events

    @property
    def connected(self) -> bool:
        return self._port is not None

    def open(self) -> StatusRecord:
        """Open the port and initialise the device; raise PortError / InitError."""
        core = self._core
        if core.closed:
            raise TrackerClosedError("this Fastrak was closed; make a new one")
        self._port = open_port(
            core.config.port,
            baudrate=core.config.baudrate,
            timeout=core.config.read_timeout_s,
            exclusive=core.config.exclusive,
        )
        core.stats.opens += 1
        core.event("opened", core.config.port)
        try:
            return self._initialise()
        except BaseException:
            self._drop_port()
            raise

    def read(self, timeout: float | None = None) -> list[Record]:
        """Records that arrive within ``timeout`` (default ``read_timeout_s``); [] if none.

        Handles the watchdog and reconnection (a re-initialisation runs inside the call,
        so it can take longer than ``timeout``: up to ``reset_wait_s`` more when it has to
        reset the device); raises PortError only when ``give_up_s`` has passed without a
        working device, TrackerClosedError after ``close()``.
        """
        core = self._core
        clock = core.clock
        deadline = clock.now() + (core.config.read_timeout_s if timeout is None else timeout)
        errors = _serial_errors()
        while True:
            if core.closed:
                raise TrackerClosedError("the tracker connection is closed")
            if self._port is None:
                self._reconnect(deadline)
            else:
                try:
                    port = self._port
                    data = port.read(max(1, port.in_waiting))
                except errors as exc:
                    if core.closed:  # close() from another thread, not a lost port
                        raise TrackerClosedError("the tracker connection is closed") from exc
                    self._drop_port()
                    core.lost(exc)
                    continue
                now = clock.now()
                recs = core.received(data, now)
                if recs:
                    core.stats.records += len(recs)
                    return recs
                if core.watchdog_due(now):
                    self._watchdog()
            if clock.now() >= deadline:
                return []

    def records(self) -> Iterator[Record]:
        """Every record, for ever (until :meth:`close` from another thread)."""
        while not self._core.closed:
            try:
                yield from self.read()
            except TrackerClosedError:
                return

    def poll(self) -> list[Record]:
        """Polled mode: send ``P``; return one record per active station (or what came)."""
        core = self._core
        if self._port is None:
            raise PortError(f"{core.config.port} is not open")
        self._write(Commands.poll)
        want = len(core.config.stations)
        got: list[Record] = []
        deadline = core.clock.now() + core.config.reply_timeout_s
        while len(got) < want and core.clock.now() < deadline:
            got.extend(self._read_chunk())
        return got

    def command(
        self, data: bytes, *, reply: str | None = None, station: int | None = None
    ) -> Reply | None:
        """Send raw command bytes; with ``reply``, wait for that kind of reply and return it."""
        self._write(data)
        if reply is None:
            return None
        op = Expect("command", reply, station, self._core.config.reply_timeout_s, data)
        return self._expect(op)

    def close(self) -> None:
        """Stop the stream (``c``) and close the port. Idempotent."""
        core = self._core
        if core.closed:
            return
        core.closed = True
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.write(Commands.stop)
                self._port.flush()
            self._drop_port()
        core.event("closed", core.config.port)

    def __enter__(self) -> Fastrak:
        if self._port is None:
            self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- internals -------------------------------------------------------------------

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _write(self, data: bytes) -> None:
        self._port.write(data)
        self._core.sent(data)

    def _read_chunk(self) -> list[Record]:
        port = self._port
        data = port.read(max(1, port.in_waiting))
        return self._core.received(data, self._core.clock.now())

    def _initialise(self) -> StatusRecord:
        core = self._core
        failures: list[InitError] = []
        for level in core.levels():
            try:
                status = self._run(init_plan(core.config, level))
            except InitError as exc:
                core.stats.init_failures += 1
                core.event("init-failed", str(exc))
                failures.append(exc)
                continue
            core.init_done(status)
            return status
        last = failures[-1]
        raise InitError(
            f"the tracker did not initialise after {len(failures)} attempts; last: {last.reason}",
            step=last.step,
            sent=last.sent,
            received=last.received,
        )

    def _run(self, plan: Plan) -> StatusRecord:
        result: Reply | None = None
        try:
            op = next(plan)
            while True:
                result = None
                if isinstance(op, Send):
                    self._write(op.data)
                elif isinstance(op, Pause):
                    self._pause(op.seconds)
                elif isinstance(op, Flush):
                    self._port.reset_input_buffer()
                    self._core.decoder.reset(anchored=True)
                    self._core.decoder.take_replies()
                elif isinstance(op, Expect):
                    result = self._expect(op)
                op = plan.send(result)
        except StopIteration as stop:
            status: StatusRecord = stop.value
            return status

    def _pause(self, seconds: float) -> None:
        clock = self._core.clock
        end = clock.now() + seconds
        while clock.now() < end:
            self._read_chunk()

    def _expect(self, op: Expect) -> Reply | None:
        core = self._core
        clock = core.clock
        end = clock.now() + op.timeout
        while True:
            r = core.matching(core.decoder.take_replies(), op)
            if r is not None:
                return r
            if clock.now() >= end:
                return None
            self._read_chunk()

    def _watchdog(self) -> None:
        core = self._core
        core.stats.watchdog_trips += 1
        core.event("watchdog", f"no record for {core.config.watchdog_s} s: re-initialising")
        try:
            self._initialise()
        except InitError as exc:
            # the device does not answer even to ^Y: close and reopen the port with backoff
            self._drop_port()
            core.lost(exc)
        except _serial_errors() as exc:
            self._drop_port()
            core.lost(exc)

    def _reconnect(self, deadline: float) -> None:
        core = self._core
        clock = core.clock
        now = clock.now()
        if now < core.reopen_due:
            clock.sleep(min(core.reopen_due, deadline) - now)
            return
        try:
            self._port = open_port(
                core.config.port,
                baudrate=core.config.baudrate,
                timeout=core.config.read_timeout_s,
                exclusive=core.config.exclusive,
            )
        except PortError as exc:
            core.reopen_failed(exc)
            return
        core.stats.opens += 1
        errors: tuple[type[BaseException], ...] = (InitError, *_serial_errors())
        try:
            self._initialise()
        except errors as exc:
            self._drop_port()
            core.reopen_failed(exc)
            return
        core.reopened()


# -------------------------------------------------------------------------------------
# asyncio transport


CYCLE_HOLD = 1.5
"""An incomplete measurement cycle is handed over after this many cycle times."""

DEVICE_RATE_HZ = 120.0
"""The FASTRAK measures one receiver per tick of this rate."""


@dataclass(frozen=True)
class _CycleEnd:
    """The last record of a measurement cycle: ``length`` bytes, starting with ``head``
    (``0`` and the last station's digit), ending with CR LF."""

    length: int
    head: bytes
    hold_s: float

    @classmethod
    def of(cls, config: FastrakConfig) -> _CycleEnd | None:
        """For ``config``'s stream; None when its last station's records have no CR LF to
        frame them by (then every read is handed over at once)."""
        last = config.stations[-1]
        fmt = config.formats()[last]
        if not fmt.output_list.terminated:
            return None
        hold = CYCLE_HOLD * len(config.stations) / DEVICE_RATE_HZ
        return cls(fmt.length, b"0" + str(last).encode(), hold)


def _direct_read(ser: Any) -> Callable[[int], bytes]:
    """``ser.read`` for a port the event loop watches: one ``os.read`` of what is there,
    with pyserial's errors (a readable fd that gives nothing: the device is gone)."""
    import serial

    fd = ser.fileno()

    def read(size: int = 1) -> bytes:
        try:
            data = os.read(fd, size)
        except BlockingIOError:
            return b""
        except OSError as exc:
            raise serial.SerialException(f"read failed: {exc}") from exc
        if not data:
            raise serial.SerialException(
                "device reports readiness to read but returned no data "
                "(device disconnected or multiple access on port?)"
            )
        return data

    return read


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class _AsyncPort(asyncio.Protocol):
    """Bytes from the port, each chunk with its read time; writes; flush; close.

    Ports with a file descriptor use pyserial-asyncio-fast (the event loop watches the
    fd); ports without one (URL handlers such as ``fastrak-sim://``) are read by a worker
    thread that hands each chunk to the loop.

    While streaming, :meth:`read` returns once a whole measurement cycle is in (``cycle``:
    the last station's record has come, wherever it lies in a read), not at each record: a
    FASTRAK sends one record per 1/120 s tick, so with four receivers a reader woken per
    read would wake four times per frame, although nothing downstream can use a frame
    before its last record.
    Bytes that do not complete a cycle (a record lost on the line, a receiver switched off)
    are handed over at most ``hold_s`` after the read began waiting.
    """

    def __init__(self, ser: Any, clock: Clock, loop: asyncio.AbstractEventLoop) -> None:
        self.ser = ser
        self.clock = clock
        self.loop = loop
        self.chunks: list[tuple[float, bytes]] = []
        self.error: BaseException | None = None
        self.transport: Any = None
        self.cycle: _CycleEnd | None = None
        """While streaming: what the bytes of a whole cycle end with (None: wake at once)."""
        self._tail = b""  # the last bytes received, one short of a record
        self._due = False  # what is buffered should be handed over now
        self._waiter: asyncio.Future[None] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @staticmethod
    def has_fd(ser: Any) -> bool:
        try:
            ser.fileno()
        except Exception:
            return False
        return True

    async def start(self) -> None:
        if self.has_fd(self.ser):
            import serial_asyncio_fast

            self.transport, _ = await serial_asyncio_fast.connection_for_serial(
                self.loop, lambda: self, self.ser
            )
            # the loop calls the transport's read when the fd is readable; pyserial's read
            # then runs two select() calls and a timeout object around one os.read (a
            # sixth of the live daemon's loop time): read the fd directly instead
            self.ser.read = _direct_read(self.ser)
        else:
            self._thread = threading.Thread(target=self._reader, name="fastrak-reader", daemon=True)
            self._thread.start()

    # asyncio.Protocol
    def data_received(self, data: bytes) -> None:
        self._deliver(self.clock.now(), bytes(data))

    def connection_lost(self, exc: Exception | None) -> None:
        if exc is not None:
            self.error = exc
        elif self.error is None:
            self.error = PortError("the port was closed")
        self._wake()

    def _reader(self) -> None:
        ser = self.ser
        while not self._stop.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except Exception as exc:
                if not self._stop.is_set():
                    self._post(self.connection_lost, exc)
                return
            if data:
                self._post(self._deliver, self.clock.now(), data)

    def _post(self, fn: Callable[..., None], *args: Any) -> None:
        # the loop may be gone already if the port is closed while a read is pending
        with contextlib.suppress(RuntimeError):
            self.loop.call_soon_threadsafe(fn, *args)

    def _deliver(self, t: float, data: bytes) -> None:
        self.chunks.append((t, data))
        cyc = self.cycle
        if cyc is None:
            self._wake()
            return
        # a last-station record that ends in these bytes completes a cycle, wherever it
        # lies: a USB adapter may hand it over with the start of the next cycle behind it
        old = self._tail
        buf = old + data
        L = cyc.length
        self._tail = buf[-(L - 1) :]
        p = buf.find(cyc.head, max(0, len(old) - L + 1))
        while 0 <= p <= len(buf) - L:
            if buf[p + L - 2 : p + L] == b"\r\n":
                self._wake()
                return
            p = buf.find(cyc.head, p + 1)

    def _wake(self) -> None:
        self._due = True
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def read(self, wait_s: float) -> list[tuple[float, bytes]]:
        """What has come, once it is due (see the class) or after ``wait_s``; while
        streaming, after ``hold_s`` at the latest (one timer a read: the wait's)."""
        if not self._due and self.error is None:
            cyc = self.cycle
            if cyc is not None and cyc.hold_s < wait_s:
                wait_s = cyc.hold_s
            waiter = self._waiter = self.loop.create_future()
            timer = self.loop.call_later(wait_s, _resolve, waiter)
            try:
                await waiter
            finally:
                timer.cancel()
                self._waiter = None
        self._due = False
        out, self.chunks = self.chunks, []
        if not out and self.error is not None:
            raise PortError(f"port lost: {self.error}")
        return out

    def write(self, data: bytes) -> None:
        if self.error is not None:
            raise PortError(f"port lost: {self.error}")
        if self.transport is not None:
            self.transport.write(data)
        else:
            self.ser.write(data)

    def flush_input(self) -> None:
        self.chunks.clear()
        self._tail = b""
        with contextlib.suppress(Exception):
            self.ser.reset_input_buffer()

    def close(self) -> None:
        self._stop.set()
        if self.transport is not None:
            self.transport.close()
            self.transport = None
        else:
            if self._thread is not None:
                self._thread.join(2.0)  # its read returns within the port's timeout
                self._thread = None
            with contextlib.suppress(Exception):
                self.ser.close()


class AsyncFastrak:
    """A FASTRAK on a serial port, asyncio API (same behaviour as :class:`Fastrak`)::

    async with AsyncFastrak(FastrakConfig("/dev/fastrak")) as trk:
        async for rec in trk:
            ...
    """

    def __init__(
        self,
        config: FastrakConfig,
        *,
        on_event: Callable[[TrackerEvent], None] | None = None,
        capture: CaptureWriter | None = None,
    ) -> None:
        # asyncio waits on the loop's monotonic clock, so this transport uses the real one
        self._core = _Core(config, SystemClock(), on_event, capture)
        self._port: _AsyncPort | None = None
        self._cycle = _CycleEnd.of(config)

    @property
    def config(self) -> FastrakConfig:
        return self._core.config

    @property
    def stats(self) -> TransportStats:
        return self._core.stats

    @property
    def decoder(self) -> Decoder:
        return self._core.decoder

    @property
    def status(self) -> StatusRecord | None:
        return self._core.status

    @property
    def events(self) -> list[TrackerEvent]:
        return self._core.events

    async def _open_port(self) -> _AsyncPort:
        cfg = self._core.config
        loop = asyncio.get_running_loop()
        ser = await loop.run_in_executor(
            None,
            lambda: open_port(
                cfg.port, baudrate=cfg.baudrate, timeout=cfg.read_timeout_s, exclusive=cfg.exclusive
            ),
        )
        port = _AsyncPort(ser, self._core.clock, loop)
        await port.start()
        self._core.stats.opens += 1
        return port

    async def open(self) -> StatusRecord:
        core = self._core
        if core.closed:
            raise TrackerClosedError("this AsyncFastrak was closed; make a new one")
        self._port = await self._open_port()
        core.event("opened", core.config.port)
        try:
            return await self._initialise()
        except BaseException:
            self._drop_port()
            raise

    async def read(self, timeout: float | None = None) -> list[Record]:  # noqa: ASYNC109
        """Records that arrive within ``timeout`` (as :meth:`Fastrak.read`)."""
        core = self._core
        clock = core.clock
        deadline = clock.now() + (core.config.read_timeout_s if timeout is None else timeout)
        while True:
            if core.closed:
                raise TrackerClosedError("the tracker connection is closed")
            if self._port is None:
                await self._reconnect(deadline)
            else:
                try:
                    self._port.cycle = self._cycle
                    chunks = await self._port.read(
                        max(0.0, min(deadline - clock.now(), core.config.read_timeout_s))
                    )
                except FastrakError as exc:
                    self._drop_port()
                    core.lost(exc)
                    continue
                # one decoder pass for all the reads of the cycle (a pty or a USB adapter
                # may split a record over several)
                recs = core.received_many(chunks) if chunks else []
                if recs:
                    core.stats.records += len(recs)
                    return recs
                if core.watchdog_due(clock.now()):
                    await self._watchdog()
            if clock.now() >= deadline:
                return []

    async def records(self) -> AsyncIterator[Record]:
        while not self._core.closed:
            try:
                for r in await self.read():
                    yield r
            except TrackerClosedError:
                return

    def __aiter__(self) -> AsyncIterator[Record]:
        return self.records()

    async def close(self) -> None:
        core = self._core
        if core.closed:
            return
        core.closed = True
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.write(Commands.stop)
                await asyncio.sleep(0)
            self._drop_port()
        core.event("closed", core.config.port)

    async def __aenter__(self) -> AsyncFastrak:
        if self._port is None:
            await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            port.close()

    def _write(self, data: bytes) -> None:
        assert self._port is not None
        self._port.write(data)
        self._core.sent(data)

    async def _read_chunk(self, wait_s: float) -> None:
        assert self._port is not None
        self._port.cycle = None  # replies: hand each read over at once
        for t, data in await self._port.read(wait_s):
            self._core.received(data, t)

    async def _initialise(self) -> StatusRecord:
        core = self._core
        failures: list[InitError] = []
        for level in core.levels():
            try:
                status = await self._run(init_plan(core.config, level))
            except InitError as exc:
                core.stats.init_failures += 1
                core.event("init-failed", str(exc))
                failures.append(exc)
                continue
            core.init_done(status)
            return status
        last = failures[-1]
        raise InitError(
            f"the tracker did not initialise after {len(failures)} attempts; last: {last.reason}",
            step=last.step,
            sent=last.sent,
            received=last.received,
        )

    async def _run(self, plan: Plan) -> StatusRecord:
        core = self._core
        clock = core.clock
        result: Reply | None = None
        try:
            op = next(plan)
            while True:
                result = None
                if isinstance(op, Send):
                    self._write(op.data)
                elif isinstance(op, Pause):
                    end = clock.now() + op.seconds
                    while clock.now() < end:
                        await self._read_chunk(end - clock.now())
                elif isinstance(op, Flush):
                    assert self._port is not None
                    self._port.flush_input()
                    core.decoder.reset(anchored=True)
                    core.decoder.take_replies()
                elif isinstance(op, Expect):
                    end = clock.now() + op.timeout
                    while True:
                        result = core.matching(core.decoder.take_replies(), op)
                        if result is not None or clock.now() >= end:
                            break
                        await self._read_chunk(end - clock.now())
                op = plan.send(result)
        except StopIteration as stop:
            status: StatusRecord = stop.value
            return status

    async def _watchdog(self) -> None:
        core = self._core
        core.stats.watchdog_trips += 1
        core.event("watchdog", f"no record for {core.config.watchdog_s} s: re-initialising")
        try:
            await self._initialise()
        except (InitError, PortError) as exc:
            self._drop_port()
            core.lost(exc)

    async def _reconnect(self, deadline: float) -> None:
        core = self._core
        now = core.clock.now()
        if now < core.reopen_due:
            await asyncio.sleep(max(0.0, min(core.reopen_due, deadline) - now))
            return
        try:
            self._port = await self._open_port()
        except PortError as exc:
            core.reopen_failed(exc)
            return
        try:
            await self._initialise()
        except (InitError, PortError) as exc:
            self._drop_port()
            core.reopen_failed(exc)
            return
        core.reopened()


__all__ = [
    "BAUD_RATES",
    "AsyncFastrak",
    "Expect",
    "Fastrak",
    "FastrakConfig",
    "Flush",
    "Pause",
    "Send",
    "TrackerEvent",
    "TransportStats",
    "baud_budget",
    "init_plan",
    "open_port",
]
