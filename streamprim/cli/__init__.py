"""The ``streamprim`` command: one entry point, thin subcommands.

Each subcommand lives in its own module ``streamprim/cli/<name>.py`` that defines

* ``HELP``: one line for ``streamprim --help``;
* ``ORDER``: an int that sorts the subcommands in the help text (data-flow order);
* ``add_arguments(parser)``: its flags;
* ``COMMAND`` (optional): the subcommand's name when it cannot be the module's
  (``import_.py`` is ``streamprim import``);
* ``run(args) -> int``: the work; heavy imports (scipy, MuJoCo, MQTT) happen here, not at
  module import, so ``streamprim --help`` stays fast.

Errors derived from :class:`streamprim.errors.StreamprimError` are printed as one clear
line and exit with status 1; usage errors exit with 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

from streamprim import __version__
from streamprim.errors import StreamprimError

_DESCRIPTION = """\
Classify human arm movement live from a Polhemus FASTRAK, after Fod, Mataric & Jenkins,
"Automated Derivation of Primitives for Movement Classification" (2002).

Data flow: bytes -> records -> frames -> angles -> segments -> messages.
Start with `streamprim demo` (no hardware, no broker needed)."""


def _command_modules() -> list[tuple[str, ModuleType]]:
    mods: list[tuple[str, ModuleType]] = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "run") and hasattr(mod, "add_arguments"):
            mods.append((info.name, mod))
    mods.sort(key=lambda nm: (getattr(nm[1], "ORDER", 100), nm[0]))
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="streamprim",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"streamprim {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _command_modules():
        help_line = getattr(mod, "HELP", "")
        p = sub.add_parser(
            # COMMAND names a subcommand whose module name cannot (`import` is a keyword)
            getattr(mod, "COMMAND", name.replace("_", "-")),
            help=help_line,
            description=getattr(mod, "DESCRIPTION", None) or mod.__doc__ or help_line,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(
        level=level,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    _setup_logging(args.verbose, args.quiet)
    try:
        rc = args._run(args)
        return int(rc or 0)
    except StreamprimError as exc:
        print(f"streamprim {args.command}: error: {exc}", file=sys.stderr)
        if os.environ.get("STREAMPRIM_TRACEBACK"):
            raise
        return 1
    except KeyboardInterrupt:
        print(f"streamprim {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
