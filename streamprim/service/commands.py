"""What ``streamprim run``, ``replay`` and ``listen`` share: flags from the config table,
resolution at the edge, logging of what was resolved."""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable, Mapping
from typing import Any

from streamprim.service.config import KEYS_BY_DOTTED, ServiceConfig, config_file_from, resolve


def add_config_flags(parser: argparse.ArgumentParser, dotted: Iterable[str]) -> None:
    """Add the flags of these config keys (help and defaults from :data:`KEYS`)."""
    for name in dotted:
        key = KEYS_BY_DOTTED[name]
        assert key.flag is not None, name
        env = f" [env {key.env}]" if key.env else ""
        default = "" if key.default in (None, "") else f" (default {key.default})"
        if key.kind == "bool":
            parser.add_argument(
                key.flag, action="store_const", const=True, default=None, help=f"{key.help}{env}"
            )
        else:
            metavar = key.name.upper().removesuffix("_S")
            parser.add_argument(
                key.flag,
                default=None,
                metavar=metavar,
                choices=key.choices or None,
                help=f"{key.help}{default}{env}",
            )


def add_config_file_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="TOML config file (see docs/configuration.md) [env STREAMPRIM_CONFIG]",
    )


def resolve_from_args(
    args: argparse.Namespace,
    dotted: Iterable[str],
    env: Mapping[str, str] | None = None,
    **kw: Any,
) -> ServiceConfig:
    """Resolve flags > environment > config file > defaults, once."""
    env = os.environ if env is None else env
    flags = {}
    for name in dotted:
        key = KEYS_BY_DOTTED[name]
        assert key.flag is not None
        flags[key.flag] = getattr(args, key.flag.lstrip("-").replace("-", "_"), None)
    cfg_file = config_file_from(getattr(args, "config", None), env)
    return resolve(flags, env, cfg_file, **kw)
