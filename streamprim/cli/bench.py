"""Run the benchmark suite of a streamprim source tree (``python -m benchmarks``).

  streamprim bench --quick                 # under two minutes
  streamprim bench                         # full mode: the figures of benchmarks/README.md
  streamprim bench --only peers --out DIR  # benchmarks whose name contains 'peers'
  streamprim bench --list

The suite lives in the source tree's ``benchmarks/`` folder, not in the installed package:
this command needs a checkout of streamprim (an editable install, ``pip install -e
'.[bench]'``, or the checkout as the working directory). It writes ``results.json`` (the
machine, the method and every figure) and ``report.md`` with plots to ``--out``
(``benchmarks/results/`` by default). See benchmarks/README.md for what each benchmark
measures.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from types import ModuleType

from streamprim.errors import StreamprimError

HELP = "run the benchmark suite of a source checkout (python -m benchmarks)"
ORDER = 90


def add_arguments(p: argparse.ArgumentParser) -> None:
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="small sizes, few repeats (< 2 min)")
    size.add_argument(
        "--smoke", action="store_true", help="tiny sizes: only checks that every benchmark runs"
    )
    p.add_argument(
        "--out", type=Path, metavar="DIR", help="output folder (default: benchmarks/results)"
    )
    p.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help="run the benchmarks whose name contains NAME (repeatable)",
    )
    p.add_argument("--fresh", action="store_true", help="ignore the segment cache in DIR/.cache")
    p.add_argument("--list", action="store_true", help="print the benchmarks' names and exit")


def _is_suite(folder: Path) -> bool:
    return (folder / "__main__.py").is_file() and (folder / "_timing.py").is_file()


def find_suite() -> Path:
    """The source tree that holds ``benchmarks/``: the working directory's, or the one
    the (editable) streamprim package was imported from.

    Raises:
        StreamprimError: no such folder (e.g. streamprim installed from a wheel).
    """
    import streamprim

    candidates = [Path.cwd(), Path(str(streamprim.__file__)).resolve().parent.parent]
    for root in candidates:
        if _is_suite(root / "benchmarks"):
            return root
    looked = ", ".join(str(c / "benchmarks") for c in candidates)
    raise StreamprimError(
        "the benchmark suite is part of the source tree, not of the installed package: "
        f"no benchmarks/ folder with __main__.py at {looked}. Run this command from a "
        "streamprim checkout, or install one in editable mode "
        "(git clone ... && pip install -e '.[bench]')"
    )


def _load(root: Path) -> ModuleType:
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    loaded = sys.modules.get("benchmarks")
    if loaded is not None and Path(str(getattr(loaded, "__file__", ""))).parent != (
        root / "benchmarks"
    ):
        raise StreamprimError(
            f"another module named 'benchmarks' is already imported ({loaded.__file__}); "
            f"run python -m benchmarks in {root} instead"
        )
    try:
        return importlib.import_module("benchmarks.__main__")
    except ImportError as exc:
        raise StreamprimError(
            f"cannot import the benchmark suite at {root / 'benchmarks'}: {exc}. The peers "
            "and plots need the bench extra: pip install -e '.[bench]'"
        ) from exc


def run(args: argparse.Namespace) -> int:
    root = find_suite()
    suite = _load(root)
    argv: list[str] = []
    if args.quick:
        argv.append("--quick")
    if args.smoke:
        argv.append("--smoke")
    if args.out is not None:
        argv += ["--out", str(args.out)]
    for name in args.only:
        argv += ["--only", name]
    if args.fresh:
        argv.append("--fresh")
    if args.list:
        argv.append("--list")
    return int(suite.main(argv))
