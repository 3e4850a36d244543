"""FASTRAK driver figures: decode throughput and the time from a record's last byte to it.

Each measuring function returns a plain dict and can be called on its own::

    python -c "from benchmarks.bench_fastrak import decode_throughput as f; print(f())"

* :func:`decode_throughput` — records per second through :class:`fastrak.Decoder` on one
  core, for ASCII and binary, as columns (``feed_table``, what replaying a capture uses) and
  as :class:`fastrak.Record` objects (``feed``, what the live driver hands out);
* :func:`real_capture_throughput` — the same on the shared real capture (faults included);
* :func:`decode_latency` — sans-I/O: the bytes of a record but its last are already in the
  decoder; time ``feed(last byte)`` until the Record is returned;
* :func:`pty_latency` — end to end in one process: the emulator thread's ``os.write`` of the
  record's last byte into a real pseudo-terminal returns, to the main thread holding the
  decoded Record from ``Fastrak.read()`` (so it includes the kernel, the wake-up and a GIL
  hand-over).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._timing import measure, percentiles

SHARED_CAPTURE = (
    Path(__file__).resolve().parents[2] / "shared" / "data" / "fastrak" / "capture-2013-09-28.raw"
)


def synthetic_stream(
    fmt: str = "ascii", records: int = 200_000, stations: int = 4, output_list: str = "2,4,1"
) -> bytes:
    """``records`` valid records of ``stations`` stations in turn (moving, in cm)."""
    from fastrak.codec import encode_record
    from fastrak.outputlist import Format, OutputList, RecordFormat, Units

    rf = RecordFormat(OutputList.parse(output_list), Format(fmt), Units.CM)
    rng = np.random.default_rng(0)
    # a pool of distinct records, repeated: encoding 200k records one by one is slower than
    # what is being measured
    pool = []
    for i in range(2000):
        s = i % stations + 1
        vals: list[float] = []
        for code in rf.output_list.items:
            from fastrak.outputlist import ITEMS

            it = ITEMS[code]
            if it.quantity == "quaternion":
                q = rng.normal(size=4)
                vals.extend((q / np.linalg.norm(q)).tolist())
            elif it.quantity == "euler":
                vals.extend([rng.uniform(-179, 179), rng.uniform(-89, 89), rng.uniform(-179, 179)])
            elif it.quantity is not None:
                vals.extend(rng.uniform(-90, 90, it.count).tolist())
        pool.append(encode_record(s, vals, rf))
    reps = -(-records // len(pool))
    return b"".join(pool * reps)[: records * rf.length]


def decode_throughput(
    fmt: str = "ascii",
    *,
    records: int = 200_000,
    stations: int = 4,
    output_list: str = "2,4,1",
    api: str = "table",
    chunk: int = 1 << 16,
    repeat: int = 5,
) -> dict[str, Any]:
    """Records/s decoding a synthetic stream fed in ``chunk``-byte reads."""
    from fastrak.codec import Decoder
    from fastrak.outputlist import Format, Units

    data = synthetic_stream(fmt, records, stations, output_list)
    pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    got = {}

    def run() -> None:
        dec = Decoder(
            output_list, format=Format(fmt), units=Units.CM, stations=range(1, stations + 1)
        )
        n = 0
        for i, p in enumerate(pieces):
            if api == "table":
                n += len(dec.feed_table(p, float(i)))
            else:
                n += len(dec.feed(p, float(i)))
        got["n"] = n + len(dec.flush())

    m = measure(run, repeat=repeat)
    assert got["n"] == records, got
    return {
        "format": fmt,
        "api": api,
        "output_list": output_list,
        "stations": stations,
        "records": records,
        "bytes": len(data),
        "records_per_s": records / m["median_s"],
        "mb_per_s": len(data) / m["median_s"] / 1e6,
        "timing": m,
    }


def real_capture_throughput(api: str = "table", repeat: int = 5) -> dict[str, Any]:
    """Records/s on the shared real capture (672 kB, 11,793 records, 7 damaged), fed as
    4 KiB reads one by one (``table``/``records``: as the live driver would) or all reads
    in one call (``replay``: ``feed_table_many``, what ``decode_capture`` does)."""
    from fastrak.codec import Decoder
    from fastrak.outputlist import Units

    if not SHARED_CAPTURE.exists():
        return {"skipped": f"no capture at {SHARED_CAPTURE}"}
    data = SHARED_CAPTURE.read_bytes()
    pieces = [data[i : i + 4096] for i in range(0, len(data), 4096)]
    got = {}

    def run() -> None:
        dec = Decoder("0,2,0,0,11,1", units=Units.CM, stations=(1,))
        n = 0
        if api == "replay":
            n += len(dec.feed_table_many([(p, float(i)) for i, p in enumerate(pieces)]))
        for p in pieces if api != "replay" else ():
            n += len(dec.feed_table(p)) if api == "table" else len(dec.feed(p))
        got["n"] = n + len(dec.flush())
        got["rejected"] = dec.stats.rejected_total

    m = measure(run, repeat=repeat)
    return {
        "api": api,
        "records": got["n"],
        "rejected": got["rejected"],
        "records_per_s": got["n"] / m["median_s"],
        "timing": m,
    }


def decode_latency(fmt: str = "ascii", n: int = 3000, output_list: str = "2,4,1") -> dict[str, Any]:
    """Microseconds from handing the decoder a record's last byte to getting the Record."""
    from fastrak.codec import Decoder
    from fastrak.outputlist import Format, OutputList, RecordFormat, Units

    L = RecordFormat(OutputList.parse(output_list), Format(fmt), Units.CM).length
    data = synthetic_stream(fmt, n, 4, output_list)
    dec = Decoder(output_list, format=Format(fmt), units=Units.CM)
    lat = []
    clock = time.perf_counter
    for i in range(n):
        rec = data[i * L : (i + 1) * L]
        dec.feed(rec[:-1], 0.0)
        t0 = clock()
        out = dec.feed(rec[-1:], 0.0)
        t1 = clock()
        if fmt == "binary" and i == 0:
            continue
        if out:
            lat.append((t1 - t0) * 1e6)
    return {"format": fmt, "output_list": output_list, "latency_us": percentiles(lat)}


def pty_latency(seconds: float = 3.0, stations: int = 4, fmt: str = "ascii") -> dict[str, Any]:
    """Milliseconds from the emulator's write of a record's last byte into a real pty to
    the driver handing out the decoded Record (one process: emulator thread + reader)."""
    from fastrak.emulator import EmulatorConfig, FastrakDevice, Motion, PtyEmulator
    from fastrak.outputlist import Format, OutputList
    from fastrak.transport import Fastrak, FastrakConfig

    with tempfile.TemporaryDirectory() as tmp:
        dev = FastrakDevice(
            Motion.demo(stations), EmulatorConfig(stations=stations), start=time.monotonic()
        )
        emu = PtyEmulator(dev, link=Path(tmp) / "ft")
        emu.write_log = []
        emu.start()
        cfg = FastrakConfig(
            str(Path(tmp) / "ft"),
            stations=tuple(range(1, stations + 1)),
            format=Format(fmt),
            output_list=OutputList((2, 4, 1)),
        )
        trk = Fastrak(cfg)
        trk.open()
        got: list[tuple[float, bytes]] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for r in trk.read(timeout=0.1):
                got.append((time.monotonic(), r.raw))
        trk.close()
        log = list(emu.write_log)
        emu.stop()
    # where each write ends in the byte stream the emulator sent
    stream = b"".join(d for _, d in log)
    ends = np.cumsum([len(d) for _, d in log])
    times = np.array([t for t, _ in log])
    lat = []
    cursor = 0
    for t_out, raw in got:
        at = stream.find(raw, cursor)
        if at < 0:
            continue
        last = at + len(raw) - 1
        cursor = at + len(raw)
        k = int(np.searchsorted(ends, last, side="right"))
        lat.append((t_out - times[k]) * 1e3)
    return {
        "format": fmt,
        "stations": stations,
        "records": len(got),
        "matched": len(lat),
        "latency_ms": percentiles(lat, (50, 90, 99)),
        "mean_ms": statistics.fmean(lat) if lat else float("nan"),
    }


# ------------------------------------------------------------------------------ suite


def bench_fastrak_decode(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import smoke

    n = 5_000 if smoke() else 50_000 if quick else 200_000
    rep = 1 if smoke() else 3 if quick else 7
    rows = []
    for fmt, ol in (("ascii", "2,4,1"), ("ascii", "2,1"), ("binary", "2,4,1"), ("binary", "2,1")):
        for api in ("table", "records"):
            r = decode_throughput(fmt, records=n, output_list=ol, api=api, repeat=rep)
            rows.append(
                {
                    "format": fmt,
                    "output_list": ol,
                    "api": api,
                    "records_per_s": r["records_per_s"],
                    "mb_per_s": r["mb_per_s"],
                }
            )
    cap = [real_capture_throughput(api, repeat=rep) for api in ("replay", "table", "records")]
    for c in cap:
        if "records_per_s" in c:
            rows.append(
                {
                    "format": "ascii (real capture)",
                    "output_list": "0,2,0,0,11,1",
                    "api": c["api"],
                    "records_per_s": c["records_per_s"],
                    "mb_per_s": None,
                }
            )
    best = {
        (r["format"], r["api"]): r["records_per_s"] for r in rows if r["output_list"] == "2,4,1"
    }
    return {
        "summary": (
            f"decode on one core, 2,4,1, 4 stations: ASCII {best[('ascii', 'table')]:,.0f} "
            f"records/s as columns ({best[('ascii', 'records')]:,.0f} as Record objects), "
            f"binary {best[('binary', 'table')]:,.0f} ({best[('binary', 'records')]:,.0f}); "
            "a 115,200-baud line carries at most 245 records/s of 47 bytes"
        ),
        "table": rows,
    }


def bench_fastrak_latency(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import smoke

    rows = []
    for fmt in ("ascii", "binary"):
        r = decode_latency(fmt, n=200 if smoke() else 1000 if quick else 5000)
        rows.append({"path": f"decoder feed(last byte), {fmt}", "unit": "us", **r["latency_us"]})
    p = pty_latency(seconds=0.5 if smoke() else 2.0 if quick else 6.0)
    rows.append(
        {
            "path": "emulator write -> Fastrak.read() record, real pty",
            "unit": "ms",
            **p["latency_ms"],
        }
    )
    return {
        "summary": (
            f"last byte -> Record: decoder p50 {rows[0]['p50']:.0f} us (ASCII), "
            f"{rows[1]['p50']:.0f} us (binary); through a real pty p50 "
            f"{p['latency_ms']['p50']:.2f} ms, p99 {p['latency_ms']['p99']:.2f} ms"
        ),
        "table": rows,
    }


BENCHMARKS = {
    "fastrak_decode": bench_fastrak_decode,
    "fastrak_latency": bench_fastrak_latency,
}


if __name__ == "__main__":  # pragma: no cover
    import json

    res = {
        "decode": bench_fastrak_decode(False, Path(".")),
        "latency": bench_fastrak_latency(False, Path(".")),
    }
    print(json.dumps(res, indent=1, default=float))
