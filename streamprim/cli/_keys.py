"""Groups of configuration keys that several subcommands expose as flags.

Each key is a dotted name from the configuration table (docs/configuration.md); the
subcommand turns them into flags with ``streamprim.service.commands.add_config_flags``.
Kept free of imports so that ``streamprim --help`` stays fast.
"""

from __future__ import annotations

BROKER_KEYS: tuple[str, ...] = (
    "broker.url",
    "broker.username",
    "broker.password_file",
    "broker.protocol",
    "broker.ca_file",
    "broker.cert_file",
    "broker.key_file",
    "broker.connect_timeout_s",
    "broker.connect_retries",
)
"""How to reach the MQTT broker: every command that connects to one takes these."""

PUBLISH_KEYS: tuple[str, ...] = (
    "publish.queue_size",
    "publish.spool_dir",
    "publish.flush_timeout_s",
    "publish.angles",
)
"""How segments are published: the daemon and replay take these."""
