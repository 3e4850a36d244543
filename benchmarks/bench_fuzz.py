"""Fuzzing every parser a stranger can feed, and the byte-flip study of the FASTRAK decoder.

``python -m benchmarks --only fuzz`` runs, per parser, random cases made by mutating a
valid seed (byte flips, insertions, deletions, repeats, splices of hostile tokens such as
``01 ``, ``1e300``, 20,000 ``[``) and, where the input has structure, by replacing one of
its values with random JSON or text. Each case ends in one of:

* ``ok`` — parsed, and every value it gave passed the oracle below;
* ``refused`` — one of the project's errors (:class:`streamprim.errors.StreamprimError`,
  :class:`fastrak.errors.FastrakError`): the clear error a user gets;
* ``crash`` — any other exception (a traceback for the user);
* ``hang`` — still running after :data:`HANG_S` seconds (interrupted by an alarm);
* ``wrong`` — parsed, but a value the oracle rejects passed silently.

The oracles: a decoded FASTRAK record is plausible (positions within the device's range,
angles in range, unit quaternion), re-encodes to its own bytes, and the same records come
out whether the bytes arrive whole or in random pieces; a recording read from CSV or
decoded from a capture holds finite values within the position range, stations 1..s in
complete frames, time non-decreasing; a segment message accepted is within the schema's
bounds and survives its own round trip; a model file or config file either loads or is
refused.

The byte-flip study (:func:`flip_study`) damages the shared real capture at random and
counts how many of the records it damaged still come out: from the codec alone, and after
the station stream's jump check, as the share of damaged records emitted.

Each function can be called on its own::

    python -c "from benchmarks.bench_fuzz import run_targets as f; print(f(cases=200))"
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import signal
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from benchmarks._data import ROOT, mode

SHARED_CAPTURE = ROOT.parent / "shared" / "data" / "fastrak" / "capture-2013-09-28.raw"
REAL_LIST = "0,2,0,0,11,1"
POSITION_LIMIT = 1000.0
"""The oracle's bound on a decoded position, in device units (the FASTRAK's range with a
wide margin; the oracle's own number, not the decoder's)."""
HANG_S = 5.0
"""A case still running after this long is a hang (a real input of these sizes takes ms)."""

Rng = np.random.Generator


class WrongValueError(AssertionError):
    """A parser accepted an input and gave a value the oracle rejects."""


class _Hang(BaseException):
    pass


@contextlib.contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Interrupt the block after ``seconds`` (SIGALRM: the main thread only)."""

    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise _Hang

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def expected_errors() -> tuple[type[BaseException], ...]:
    from fastrak.errors import FastrakError

    from streamprim.errors import StreamprimError

    return (StreamprimError, FastrakError)


# -------------------------------------------------------------------------------------
# mutations

TOKENS = (
    b"01 ",
    b"02A",
    b"2 S",
    b"2 E*ERROR*",
    b"\r\n",
    b"\r",
    b"\n",
    b"\x00",
    b"\xff",
    b"-",
    b".",
    b",",
    b"#",
    b"9" * 12,
    b"1e300",
    b"-1e308",
    b"nan",
    b"inf",
    b"[" * 20_000,
    b'{"a":' * 3000,
    b"0" * 400,
    b"# units=in\n",
    b"# stations=3\n",
    b'"',
    b"=",
)


def mutate(data: bytes, rng: Rng, *, edits: int | None = None) -> bytes:
    """``data`` with 1-8 random edits (flip, insert, delete, repeat, splice a token)."""
    out = bytearray(data)
    for _ in range(int(rng.integers(1, 9)) if edits is None else edits):
        n = len(out)
        op = int(rng.integers(0, 6))
        at = int(rng.integers(0, n + 1))
        if op == 0 and n:
            at = min(at, n - 1)
            out[at] = int(rng.integers(0, 256))
        elif op == 1:
            out[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
        elif op == 2 and n:
            del out[at : at + int(rng.integers(1, 33))]
        elif op == 3 and n:
            a = min(at, n - 1)
            piece = out[a : a + int(rng.integers(1, 65))]
            out[a:a] = piece * int(rng.integers(1, 4))
        elif op == 4:
            out[at:at] = TOKENS[int(rng.integers(0, len(TOKENS)))]
        elif n:  # a digit changed into another: the damage framing cannot see
            digits = [i for i in range(max(0, at - 64), min(n, at + 64)) if 48 <= out[i] <= 57]
            if digits:
                i = digits[int(rng.integers(0, len(digits)))]
                out[i] = 48 + (out[i] - 48 + int(rng.integers(1, 10))) % 10
    return bytes(out)


def random_json(rng: Rng, depth: int = 0) -> Any:
    """A random JSON value, hostile leaning (huge, tiny, negative, nested, wrong type)."""
    k = int(rng.integers(0, 10 if depth < 3 else 7))
    if k == 0:
        return None
    if k == 1:
        return bool(rng.integers(0, 2))
    if k == 2:
        return int(rng.choice([0, -1, 1, 2**31, 2**53, 10**30, -(10**30)]))
    if k == 3:
        return float(rng.choice([0.0, -0.0, 1e-300, 1e300, -1e308, 0.5, 1e7]))
    if k == 4:
        return str(rng.choice(["", "x" * 70_000, "\n\x00", "1-4", "ascii", "in", "2,4,1"]))
    if k == 5:
        return int(rng.integers(-5, 300))
    if k == 6:
        return float(rng.normal() * 10 ** int(rng.integers(0, 6)))
    if k == 7:
        return [random_json(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    if k == 8:
        return {str(rng.integers(0, 9)): random_json(rng, depth + 1) for _ in range(2)}
    return [[[[]]]] * int(rng.integers(1, 3))


# -------------------------------------------------------------------------------------
# seeds


def _motion(n: int, rng: Rng) -> np.ndarray:
    return 20.0 + np.cumsum(rng.normal(0.0, 0.3, (n, 3)), axis=0)


def _quats(n: int, rng: Rng) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    out: np.ndarray = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def fastrak_stream(fmt: str, output_list: str, records: int, stations: int, seed: int) -> bytes:
    """``records`` valid records of ``stations`` stations in turn, arm-like motion, in cm."""
    from fastrak.codec import encode_record
    from fastrak.outputlist import ITEMS, Format, OutputList, RecordFormat, Units

    rf = RecordFormat(OutputList.parse(output_list), Format(fmt), Units.CM)
    rng = np.random.default_rng(seed)
    pos = _motion(records, rng)
    quat = _quats(records, rng)
    out = bytearray()
    for i in range(records):
        vals: list[float] = []
        for code in rf.output_list.items:
            it = ITEMS[code]
            if it.quantity == "quaternion":
                vals.extend(quat[i].tolist())
            elif it.quantity == "euler":
                vals.extend([float(rng.uniform(-179, 179)), float(rng.uniform(-89, 89)), 0.5])
            elif it.quantity in ("x_axis", "y_axis", "z_axis"):
                vals.extend([0.6, 0.0, -0.8])
            elif it.quantity == "stylus":
                vals.append(float(i % 2))
            elif it.quantity is not None:
                vals.extend(pos[i].tolist())
        out += encode_record(i % stations + 1, vals, rf)
    return bytes(out)


def csv_seed(rng: Rng) -> bytes:
    kind = int(rng.integers(0, 3))
    s = int(rng.integers(1, 5))
    n = 8
    cols = [
        "t,station,x,y,z",
        "t,station,x,y,z,azimuth,elevation,roll",
        "t,station,x,y,z,q0,q1,q2,q3",
    ]
    lines = ["# units=" + str(rng.choice(["cm", "in", "mm"])), f"# stations={s}", cols[kind]]
    pos = _motion(n * s, rng)
    q = _quats(n * s, rng)
    for i in range(n * s):
        row = [repr(i / 120.0), str(i % s + 1), *(repr(float(v)) for v in pos[i])]
        if kind == 1:
            row += ["10.5", "-20.25", "3.0"]
        elif kind == 2:
            row += [repr(float(v)) for v in q[i]]
        lines.append(",".join(row))
    return ("\n".join(lines) + "\n").encode()


def capture_seed(rng: Rng) -> tuple[dict[str, Any], list[tuple[float, bytes]]]:
    stations = int(rng.integers(1, 3))
    meta: dict[str, Any] = {
        "clock": "monotonic",
        "started_utc": "2026-01-01T00:00:00.000+00:00",
        "baud": 115200,
        "format": "ascii",
        "units": "cm",
        "stations": list(range(1, stations + 1)),
        "output_lists": {str(s): "2,11,1" for s in range(1, stations + 1)},
    }
    data = fastrak_stream("ascii", "2,11,1", 24, stations, int(rng.integers(0, 1000)))
    L = len(data) // 24
    chunks = [(0.1 + i / 120.0, data[i * L : (i + 1) * L]) for i in range(24)]
    return meta, chunks


def capture_bytes(meta: dict[str, Any] | bytes, chunks: list[tuple[float, bytes]]) -> bytes:
    from fastrak.capture import CHUNK, MAGIC, RX

    head = meta if isinstance(meta, bytes) else json.dumps(meta).encode()
    return MAGIC + head + b"\n" + b"".join(CHUNK.pack(t, len(d), RX) + d for t, d in chunks)


# -------------------------------------------------------------------------------------
# oracles


def check_table(table: Any, formats: dict[int, Any]) -> None:
    """Every record of a :class:`fastrak.codec.RecordTable` is physically plausible."""
    pos = table.get("position")
    if pos is not None:
        p = pos[np.isfinite(pos).all(axis=1)]
        if p.size and np.abs(p).max() > POSITION_LIMIT:
            raise WrongValueError(f"position {np.abs(p).max()!r} beyond ±{POSITION_LIMIT}")
    q = table.get("quaternion")
    if q is not None:
        qq = q[np.isfinite(q).all(axis=1)]
        if qq.size and np.abs((qq**2).sum(axis=1) - 1).max() > 0.02:
            raise WrongValueError(f"quaternion of squared norm {(qq**2).sum(axis=1).max()!r}")
    e = table.get("euler")
    if e is not None:
        ee = e[np.isfinite(e).all(axis=1)]
        if ee.size and (np.abs(ee[:, 1]).max() > 90.01 or np.abs(ee[:, [0, 2]]).max() > 180.01):
            raise WrongValueError("Euler angle out of range")
    if len(table) and not set(np.unique(table.station).tolist()) <= set(formats):
        raise WrongValueError(f"station {sorted(set(table.station.tolist()))} not decoded for")


def check_records(recs: list[Any], data: bytes) -> None:
    """Decoded records: plausible, their bytes where they say, re-encoding to themselves."""
    for r in recs:
        if data[r.offset : r.offset + len(r.raw)] != r.raw:
            raise WrongValueError(f"record at {r.offset} does not hold the stream's bytes")
        if r.encode() != r.raw:
            raise WrongValueError(f"record at {r.offset} does not re-encode to its bytes")
        if not all(math.isfinite(v) for v in r.values):
            raise WrongValueError(f"record at {r.offset}: a value is not finite")
        p = r.position
        if p is not None and max(abs(v) for v in p) > POSITION_LIMIT:
            raise WrongValueError(f"record at {r.offset}: position {p}")
        q = r.quaternion
        if q is not None and abs(sum(v * v for v in q) - 1) > 0.02:
            raise WrongValueError(f"record at {r.offset}: quaternion {q}")
        e = r.euler
        if e is not None and (abs(e[1]) > 90.01 or max(abs(e[0]), abs(e[2])) > 180.01):
            raise WrongValueError(f"record at {r.offset}: angles {e}")


def check_recording(rec: Any, limit_cm: float) -> None:
    """A recording holds what the CSV contract promises."""
    if not (np.isfinite(rec.t).all() and np.isfinite(rec.xyz).all()):
        raise WrongValueError("a time or position is not finite")
    if len(rec) and np.abs(rec.xyz).max() > limit_cm:
        raise WrongValueError(f"position {np.abs(rec.xyz).max()!r} cm beyond ±{limit_cm} cm")
    if rec.orientation is not None and not np.isfinite(rec.orientation).all():
        raise WrongValueError("an orientation value is not finite")
    if len(rec) > 1 and (np.diff(rec.t) < 0).any():
        raise WrongValueError("time goes backwards")
    if len(rec) and not (rec.station.min() >= 1 and rec.station.max() <= rec.stations <= 4):
        raise WrongValueError(f"stations {sorted(set(rec.station.tolist()))} of {rec.stations}")
    from streamprim.errors import RecordingError

    try:
        rec.frames()
    except RecordingError as exc:  # the reader promised complete frames
        raise WrongValueError(f"incomplete frames passed: {exc}") from None


# -------------------------------------------------------------------------------------
# targets


@dataclass(frozen=True)
class Target:
    """A parser: ``make(rng)`` one random input, ``run(input)`` parses it and checks."""

    name: str
    make: Callable[[Rng], Any]
    run: Callable[[Any], None]


def _csv_make(rng: Rng) -> tuple[bytes, bool]:
    return mutate(csv_seed(rng), rng), bool(rng.integers(0, 2))


def csv_run(case: tuple[bytes, bool]) -> None:
    from streamprim.errors import RecordingError
    from streamprim.recordings import POSITION_LIMIT_CM, parse_recording

    raw, skip_bad = case
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:  # as read_recording does
        raise RecordingError(f"not UTF-8 text ({exc.reason})") from None
    rec = parse_recording(text, source="fuzz.csv", skip_bad=skip_bad)
    check_recording(rec, POSITION_LIMIT_CM)


def _decoder_make(fmt: str) -> Callable[[Rng], tuple[bytes, str, int]]:
    lists = {
        "ascii": ["2,1", "2,4,1", REAL_LIST, "52,54,61,1", "2,11,16,1"],
        "binary": ["2,4,1", "2,11,0", "18,19,20,1", "52,54,61,50"],
    }[fmt]

    def make(rng: Rng) -> tuple[bytes, str, int]:
        ol = lists[int(rng.integers(0, len(lists)))]
        stations = int(rng.integers(1, 5))
        data = fastrak_stream(fmt, ol, 12, stations, int(rng.integers(0, 1 << 30)))
        if rng.random() < 0.1:  # pure noise, or junk of false headers
            data = bytes(rng.integers(0, 256, int(rng.integers(1, 2000)), dtype=np.uint8))
        return mutate(data, rng), ol, int(rng.integers(0, 1 << 30))

    return make


def _decoder_run(fmt: str) -> Callable[[tuple[bytes, str, int]], None]:
    def run(case: tuple[bytes, str, int]) -> None:
        from fastrak.codec import Decoder
        from fastrak.outputlist import Format, Units

        data, ol, seed = case
        whole = Decoder(ol, format=Format(fmt), units=Units.CM)
        recs = whole.feed(data) + whole.flush()
        check_records(recs, data)
        rng = np.random.default_rng(seed)
        cuts = np.sort(rng.integers(0, len(data) + 1, int(rng.integers(1, 8))))
        pieces = Decoder(ol, format=Format(fmt), units=Units.CM)
        got = []
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(data)], strict=True):
            got += pieces.feed(data[a:b], t=float(b))
        got += pieces.flush()
        if [(r.offset, r.raw) for r in got] != [(r.offset, r.raw) for r in recs]:
            raise WrongValueError("the records depend on how the bytes were split")
        if pieces.stats.rejected != whole.stats.rejected:
            raise WrongValueError("the rejections depend on how the bytes were split")

    return run


def _capture_make(rng: Rng) -> bytes:
    meta, chunks = capture_seed(rng)
    how = int(rng.integers(0, 3))
    if how == 0:  # one setting replaced by a random JSON value
        key = str(rng.choice([*meta, "output_lists", "stations", "baud"]))
        meta[key] = random_json(rng)
        return capture_bytes(meta, chunks)
    if how == 1:  # the header text mutated
        return capture_bytes(mutate(json.dumps(meta).encode(), rng), chunks)
    return mutate(capture_bytes(meta, chunks), rng)


def capture_run(raw: bytes) -> None:
    from fastrak.capture import decode_capture, parse_capture

    from streamprim.captures import decoded_to_recording
    from streamprim.recordings import POSITION_LIMIT_CM

    dec = decode_capture(parse_capture(raw, path="fuzz.raw"))
    check_table(dec.table, dec.formats)
    rec, _ = decoded_to_recording(dec)
    check_recording(rec, POSITION_LIMIT_CM)


CONFIG_SEED = b"""model = "default"

[broker]
url = "mqtt://127.0.0.1:1883"
username = "streamprim"

[publish]
queue_size = 10000
angles = false

[serial]
baud = 115200
stations = 4

[[tracker]]
id = "arm1"
port = "/dev/fastrak"
"""


def _config_make(rng: Rng) -> bytes:
    if rng.random() < 0.4:  # a value replaced by random TOML-ish text
        lines = CONFIG_SEED.decode().splitlines()
        idx = [i for i, line in enumerate(lines) if "=" in line]
        i = idx[int(rng.integers(0, len(idx)))]
        key = lines[i].split("=", 1)[0]
        v = random_json(rng)
        lines[i] = f"{key}= {json.dumps(v)}" if not isinstance(v, dict) else f"{key}= {{}}"
        return ("\n".join(lines) + "\n").encode()
    return mutate(CONFIG_SEED, rng)


def config_run(raw: bytes) -> None:
    from streamprim.service.config import resolve

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.toml"
        p.write_bytes(raw)
        resolve({}, {}, p)


def _model_seed() -> dict[str, bytes]:
    with zipfile.ZipFile(ROOT / "models" / "default.npz") as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def _model_make(rng: Rng) -> bytes:
    members = _model_seed()
    how = int(rng.integers(0, 3))
    if how == 0:  # the metadata JSON mutated (a valid archive around it)
        meta = np.load(io.BytesIO(members["metadata.npy"]))
        text = mutate(meta.tobytes(), rng)
        buf = io.BytesIO()
        np.save(buf, np.frombuffer(text, np.uint8))
        members["metadata.npy"] = buf.getvalue()
    elif how == 1:  # one array's .npy bytes mutated (its header: dtype, shape)
        name = str(rng.choice(sorted(members)))
        members[name] = mutate(members[name][:256], rng) + members[name][256:]
    else:
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w") as zf:
            for n, b in members.items():
                zf.writestr(n, b)
        return mutate(out.getvalue(), rng)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    return out.getvalue()


def model_run(raw: bytes) -> None:
    from streamprim.primitives.modelfile import load_model

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.npz"
        p.write_bytes(raw)
        load_model(p)


def message_seed() -> dict[str, Any]:
    return {
        "schema": "streamprim.segment/1",
        "tracker": "arm1",
        "seq": 7,
        "t_start": 10.0,
        "t_end": 10.5,
        "cluster": 3,
        "distance": 1.25,
        "known": True,
        "coefficients": [0.5, -0.25, 0.125],
        "reconstruction_rms_deg": 2.5,
        "model": "default",
        "segmenter": "seg2",
        "published_at": 1766540000.0,
        "n_samples": 60,
        "fs_hz": 120.0,
    }


def _message_make(rng: Rng) -> bytes:
    from streamprim.messages import SCHEMA

    d = message_seed()
    d["schema"] = SCHEMA
    if rng.random() < 0.5:
        key = str(rng.choice([*d, "duration_s", "start_angles", "source"]))
        d[key] = random_json(rng)
        return json.dumps(d).encode()
    return mutate(json.dumps(d).encode(), rng)


def message_run(raw: bytes) -> None:
    from streamprim.messages import MAX_N_SAMPLES, MAX_SEQ, SegmentMessage

    m = SegmentMessage.from_json(raw)
    if not 0 <= m.seq <= MAX_SEQ:
        raise WrongValueError(f"seq {m.seq} accepted")
    if m.n_samples is not None and not 1 <= m.n_samples <= MAX_N_SAMPLES:
        raise WrongValueError(f"n_samples {m.n_samples} accepted")
    if m.fs_hz is not None and not m.fs_hz > 0:
        raise WrongValueError(f"fs_hz {m.fs_hz} accepted")
    if not (math.isfinite(m.t_start) and math.isfinite(m.t_end) and m.t_end >= m.t_start):
        raise WrongValueError(f"times {m.t_start}..{m.t_end} accepted")
    if SegmentMessage.from_json(m.to_json()) != m:
        raise WrongValueError("an accepted message does not survive its own round trip")


def targets() -> dict[str, Target]:
    """Every parser a stranger can feed, by name."""
    return {
        "csv": Target("csv", _csv_make, csv_run),
        "capture": Target("capture", _capture_make, capture_run),
        "decoder_ascii": Target("decoder_ascii", _decoder_make("ascii"), _decoder_run("ascii")),
        "decoder_binary": Target("decoder_binary", _decoder_make("binary"), _decoder_run("binary")),
        "config": Target("config", _config_make, config_run),
        "model": Target("model", _model_make, model_run),
        "message": Target("message", _message_make, message_run),
    }


def classify(target: Target, case: Any, hang_s: float = HANG_S) -> tuple[str, str]:
    """Run one case: ``(outcome, detail)``, outcome one of ok/refused/crash/hang/wrong."""
    errors = expected_errors()
    try:
        with _deadline(hang_s):
            target.run(case)
    except _Hang:
        return "hang", f"still running after {hang_s} s"
    except WrongValueError as exc:
        return "wrong", str(exc)[:200]
    except errors:
        return "refused", ""
    except Exception as exc:  # what the fuzzer is looking for
        return "crash", f"{type(exc).__name__}: {str(exc)[:200]}"
    return "ok", ""


def run_targets(
    cases: int = 200, seed: int = 0, budget_s: float | None = None
) -> dict[str, dict[str, Any]]:
    """``cases`` random cases per parser (or as many as ``budget_s`` seconds allow each):
    counts by outcome, the slowest case, and the first failures' details."""
    out: dict[str, dict[str, Any]] = {}
    for i, (name, target) in enumerate(targets().items()):
        rng = np.random.default_rng([seed, i])
        counts = dict.fromkeys(("ok", "refused", "crash", "hang", "wrong"), 0)
        failures: list[str] = []
        slowest = 0.0
        classify(target, target.make(np.random.default_rng([seed, i, 1])))  # warm-up: imports
        t_end = None if budget_s is None else time.perf_counter() + budget_s
        n = 0
        while n < cases or (t_end is not None and time.perf_counter() < t_end):
            if t_end is not None and time.perf_counter() >= t_end and n >= cases:
                break
            case = target.make(rng)
            t0 = time.perf_counter()
            outcome, detail = classify(target, case)
            slowest = max(slowest, time.perf_counter() - t0)
            counts[outcome] += 1
            if outcome in ("crash", "hang", "wrong") and len(failures) < 5:
                failures.append(f"{outcome}: {detail}")
            n += 1
        out[name] = {"cases": n, **counts, "slowest_case_s": slowest, "failures": failures}
    return out


# -------------------------------------------------------------------------------------
# the byte-flip study


def flip_study(
    trials: int = 20, rate: float = 1e-4, digits: int = 100, seed: int = 0
) -> dict[str, Any]:
    """Damage the real capture at random and count the damaged records still emitted.

    Two kinds of damage, ``trials`` files each: ``byte`` replaces a share ``rate`` of the
    bytes with random others (line noise); ``digit`` changes ``digits`` digits into other
    digits (the damage no framing can see). A record is *damaged* when a changed byte lies
    in it; it is *emitted* when a record with its offset but other bytes comes out. Both
    the codec's output and what the station stream's jump check keeps are counted."""
    from fastrak.codec import Decoder
    from fastrak.outputlist import Units

    from streamprim.stages.frames import JumpFilter

    real = SHARED_CAPTURE.read_bytes()
    arr = np.frombuffer(real, np.uint8)
    digit_at = np.flatnonzero((arr >= 48) & (arr <= 57))

    def decode(data: bytes) -> Any:
        dec = Decoder(REAL_LIST, units=Units.CM, stations=(1,))
        return RecordTableWithRaw(dec, data)

    clean = decode(real)
    clean_raw = dict(zip(clean.offsets, clean.raws, strict=True))
    starts = np.array(sorted(clean_raw))
    out: dict[str, Any] = {}
    rng = np.random.default_rng(seed)
    for kind in ("byte", "digit"):
        damaged = emitted = kept = codec_rejected = 0
        dev: list[float] = []
        t0 = time.perf_counter()
        for _ in range(trials):
            buf = bytearray(real)
            if kind == "byte":
                idx = rng.choice(len(real), size=max(1, round(len(real) * rate)), replace=False)
                for i in idx.tolist():
                    buf[i] = (buf[i] + int(rng.integers(1, 256))) % 256
            else:
                idx = rng.choice(digit_at, size=digits, replace=False)
                for i in idx.tolist():
                    buf[i] = 48 + (buf[i] - 48 + int(rng.integers(1, 10))) % 10
            k = np.searchsorted(starts, idx, side="right") - 1
            hit = {int(starts[j]) for j, i in zip(k.tolist(), idx.tolist(), strict=True)
                   if j >= 0 and i < starts[j] + len(clean_raw[int(starts[j])])}  # fmt: skip
            got = decode(bytes(buf))
            codec_rejected += got.rejected
            bad = np.array(
                [
                    o not in clean_raw or clean_raw[o] != r
                    for o, r in zip(got.offsets, got.raws, strict=True)
                ]
            )
            ok = JumpFilter().keep(got.t, np.ones(len(got.t), np.int8), got.pos)
            damaged += len(hit)
            emitted += int(bad.sum())
            kept += int((bad & ok).sum())
            for j in np.flatnonzero(bad & ok).tolist():
                o = got.offsets[j]
                if o in clean_raw:
                    c = clean.index[o]
                    dev.append(float(np.abs(got.pos[j] - clean.pos[c]).max()))
        d = np.array(dev) if dev else np.zeros(1)
        out[kind] = {
            "trials": trials,
            "damaged_records": damaged,
            "codec_rejected": codec_rejected,
            "emitted_by_codec": emitted,
            "emitted_after_jump_check": kept,
            "share_emitted_codec": emitted / max(damaged, 1),
            "share_emitted": kept / max(damaged, 1),
            "emitted_position_error_over_1cm": int((d > 1.0).sum()) if dev else 0,
            "emitted_position_error_cm_p50": float(np.median(d)),
            "emitted_position_error_cm_max": float(d.max()),
            "seconds": time.perf_counter() - t0,
        }
    return out


class RecordTableWithRaw:
    """A decode of the real capture kept as offsets, raw bytes, times and positions."""

    def __init__(self, dec: Any, data: bytes) -> None:
        recs = dec.feed(data) + dec.flush()
        self.rejected = dec.stats.rejected_total
        self.offsets = [r.offset for r in recs]
        self.raws = [r.raw for r in recs]
        self.index = {o: i for i, o in enumerate(self.offsets)}
        self.pos = np.array([r.position for r in recs], dtype=np.float64).reshape(-1, 3)
        # a plain dump: 120 Hz ticks, damaged records keeping theirs (decode_capture's rule)
        L = 57
        off = np.array(self.offsets, np.int64)
        self.t = np.round(off / L) / 120.0 if len(off) else np.zeros(0)


# -------------------------------------------------------------------------------------
# the resync's cost on pathological input


def resync_scaling(base_bytes: int = 150_000) -> list[dict[str, Any]]:
    """Decode time of hostile junk at n and 2n bytes (median of 3): the ratio is ~2 when
    the resync is linear."""
    from fastrak.capture import decode_capture, parse_capture
    from fastrak.outputlist import Units

    from benchmarks._timing import measure

    junks = {
        "01 01 01 ...": b"01 ",
        "2 X2 X ... (reply headers)": b"2 X",
        "record + '01 ' + record ...": fastrak_stream("ascii", REAL_LIST, 1, 1, 0) + b"01 ",
    }
    rows = []
    for name, junk in junks.items():
        times = []
        for n in (base_bytes, 2 * base_bytes):
            cap = parse_capture(junk * (n // len(junk)))
            m = measure(
                lambda cap=cap: decode_capture(cap, output_list=REAL_LIST, units=Units.CM),
                repeat=3,
                warmup=0,
            )
            times.append(m["median_s"])
        rows.append(
            {
                "input": name,
                "bytes": base_bytes,
                "t_n_s": times[0],
                "t_2n_s": times[1],
                "ratio": times[1] / times[0],
                "s_per_MB": times[1] / (2 * base_bytes / 1e6),
            }
        )
    return rows


def bench_fuzz(quick: bool, out: Path) -> dict[str, Any]:
    m = mode()
    cases, budget, trials, base = {
        "smoke": (20, None, 1, 20_000),
        "quick": (300, None, 5, 100_000),
        "full": (2000, 30.0, 20, 450_000),
    }[m]
    import logging

    logging.disable(logging.WARNING)  # --skip-bad warns once a file: thousands of cases
    try:
        parsers = run_targets(cases=cases, budget_s=budget)
    finally:
        logging.disable(logging.NOTSET)
    res: dict[str, Any] = {"mode": m, "parsers": parsers}
    res["resync"] = resync_scaling(base)
    if SHARED_CAPTURE.is_file():
        res["flips"] = flip_study(trials=trials)
    table = [
        {"parser": k, **{c: v[c] for c in ("cases", "ok", "refused", "crash", "hang", "wrong")},
         "slowest_ms": 1e3 * v["slowest_case_s"]}
        for k, v in res["parsers"].items()
    ]  # fmt: skip
    total = {
        c: sum(v[c] for v in res["parsers"].values()) for c in ("cases", "crash", "hang", "wrong")
    }
    summary = (
        f"{total['cases']} cases over {len(table)} parsers: {total['crash']} crashes, "
        f"{total['hang']} hangs, {total['wrong']} wrong values passed. Resync on junk: "
        + ", ".join(f"{r['input']} x2 size -> x{r['ratio']:.2f} time" for r in res["resync"])
    )
    if "flips" in res:
        b, d = res["flips"]["byte"], res["flips"]["digit"]
        summary += (
            f". Real capture, 1 byte in 10^4 replaced ({b['trials']} files): "
            f"{b['emitted_after_jump_check']} of {b['damaged_records']} damaged records "
            f"emitted ({100 * b['share_emitted']:.1f} %; codec alone "
            f"{100 * b['share_emitted_codec']:.1f} %); 100 digits changed: "
            f"{d['emitted_after_jump_check']} of {d['damaged_records']} "
            f"({100 * d['share_emitted']:.1f} %; codec alone "
            f"{100 * d['share_emitted_codec']:.1f} %), "
            f"their position off by at most {d['emitted_position_error_cm_max']:.2f} cm "
            f"(median {d['emitted_position_error_cm_p50']:.2f} cm; "
            f"{d['emitted_position_error_over_1cm']} by more than 1 cm)"
        )
    res["summary"] = summary
    res["table"] = table
    failures = {k: v["failures"] for k, v in res["parsers"].items() if v["failures"]}
    if failures:
        res["failures"] = failures
    return res


BENCHMARKS = {"fuzz": bench_fuzz}


if __name__ == "__main__":  # pragma: no cover
    import pprint

    pprint.pprint(run_targets(cases=100))
