"""Run the benchmark suite and write ``results.json`` and ``report.md``.

python -m benchmarks --quick            # under two minutes
python -m benchmarks                    # full mode (see benchmarks/README.md for how long)
python -m benchmarks --only fastrak     # benchmarks whose name contains 'fastrak'
python -m benchmarks --smoke            # tiny sizes: only checks that everything runs
python -m benchmarks --list             # the benchmarks' names
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path
from typing import Any

from benchmarks._data import FRESH_ENV, MODE_ENV

HERE = Path(__file__).resolve().parent
LIBS = (
    "numpy",
    "scipy",
    "scikit-learn",
    "joblib",
    "mujoco",
    "aiomqtt",
    "paho-mqtt",
    "pyserial",
    "tslearn",
    "movement-primitives",
    "streamprim",
)


def machine() -> dict[str, Any]:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for lib in LIBS:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    mosq = None
    for p in ("/usr/sbin/mosquitto", "/usr/bin/mosquitto"):
        if Path(p).exists():
            mosq = p
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "libraries": versions,
        "mosquitto": mosq,
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
        # the machine may be shared: the load tells how much the timings can be trusted
        "load_average_1_5_15": list(os.getloadavg()),
    }


def discover() -> dict[str, Any]:
    found: dict[str, Any] = {}
    for path in sorted(HERE.glob("bench_*.py")):
        mod = importlib.import_module(f"benchmarks.{path.stem}")
        for name, fn in getattr(mod, "BENCHMARKS", {}).items():
            found[name] = fn
    return found


def jsonable(obj: Any) -> Any:
    """``obj`` as strict JSON values: numpy scalars and arrays to Python, NaN and
    infinities to None (JSON has neither), keys to strings."""
    import math

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _load(v: list[float]) -> str:
    return "/".join(f"{x:.1f}" for x in v)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e6:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v)


def write_report(out: Path, results: dict[str, Any]) -> None:
    lines = ["# streamprim benchmarks", ""]
    m = results["machine"]
    loads = [*m["load_average_1_5_15"], *results["load_average_at_end"]]
    busy = (
        "above the core count: other work shared the machine and the timings are pessimistic"
        if max(loads) > m["cores"]
        else "below the core count"
    )
    lines += [
        f"- mode: {results['mode']}; started {results['started']}; "
        f"took {results['elapsed_s']:.1f} s",
        f"- machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, {m['platform']}",
        f"- load average (1, 5, 15 min) at start {_load(m['load_average_1_5_15'])}, at end "
        f"{_load(results['load_average_at_end'])} ({busy})",
        "- libraries: " + ", ".join(f"{k} {v}" for k, v in m["libraries"].items() if v),
        "- method: each timing is the median of repeated runs after a warm-up "
        "(counts and spread are in results.json); latencies are percentiles over all samples.",
        "",
    ]
    for name, res in results["benchmarks"].items():
        lines.append(f"## {name}")
        lines.append("")
        if "error" in res:
            lines += [f"Failed: `{res['error']}`", ""]
            continue
        if res.get("summary"):
            lines += [res["summary"], ""]
        table = res.get("table")
        if table:
            cols = list(table[0].keys())
            lines.append("| " + " | ".join(cols) + " |")
            lines.append("|" + "---|" * len(cols))
            for row in table:
                lines.append("| " + " | ".join(_fmt(row.get(c)) for c in cols) + " |")
            lines.append("")
        for fig in res.get("figures", []):
            lines += [f"![{name}]({fig})", ""]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="small sizes, few repeats (< 2 min)")
    size.add_argument(
        "--smoke",
        action="store_true",
        help="tiny sizes (the test suite's): checks that every benchmark runs; figures "
        "are meaningless",
    )
    ap.add_argument("--out", type=Path, default=HERE / "results", help="output folder")
    ap.add_argument(
        "--only", action="append", default=[], help="run benchmarks whose name contains this"
    )
    ap.add_argument("--fresh", action="store_true", help="ignore the segment cache in OUT/.cache")
    ap.add_argument("--list", action="store_true", help="print the benchmarks' names and exit")
    args = ap.parse_args(argv)
    mode = "smoke" if args.smoke else ("quick" if args.quick else "full")
    # the benchmarks read the mode from here (benchmarks._data.mode()); quick=True for smoke
    os.environ[MODE_ENV] = mode
    if args.fresh:
        os.environ[FRESH_ENV] = "1"
    os.environ.setdefault("MUJOCO_GL", "egl")
    benches = discover()
    if args.only:
        benches = {k: v for k, v in benches.items() if any(s in k for s in args.only)}
    if args.list:
        print("\n".join(benches))
        return 0
    if not benches:
        print(f"no benchmark matches {args.only}; try --list", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")  # plots are files; never open a window
    t0 = time.time()
    results: dict[str, Any] = {
        "schema": "streamprim.bench/1",
        "quick": mode != "full",
        "mode": mode,
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
        "machine": machine(),
        "benchmarks": {},
    }
    for name, fn in benches.items():
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        try:
            res = fn(mode != "full", args.out)
        except Exception as exc:  # a failing benchmark is reported, the others still run
            traceback.print_exc()
            res = {"error": f"{type(exc).__name__}: {exc}"}
        res["elapsed_s"] = time.perf_counter() - t
        results["benchmarks"][name] = res
        print(f"[bench] {name} done in {res['elapsed_s']:.1f} s", file=sys.stderr, flush=True)
    results["elapsed_s"] = time.time() - t0
    results["load_average_at_end"] = list(os.getloadavg())
    results = jsonable(results)
    (args.out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    write_report(args.out, results)
    print(f"wrote {args.out / 'results.json'} and {args.out / 'report.md'}")
    failed = [k for k, v in results["benchmarks"].items() if "error" in v]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
