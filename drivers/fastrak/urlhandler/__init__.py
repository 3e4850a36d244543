"""pyserial URL handlers of the ``fastrak`` package: ``fastrak-sim://`` (and ``fastrak_sim://``).

pyserial finds a handler for ``scheme://`` as the module ``protocol_<scheme>`` of a package
listed in ``serial.protocol_handler_packages``. :func:`register` adds this package there
(``import fastrak`` does it). A module name cannot contain ``-``, so the ``fastrak-sim``
module is entered in ``sys.modules`` under that name, pointing at ``protocol_fastrak_sim``.
"""

from __future__ import annotations

import sys

from fastrak.urlhandler import protocol_fastrak_sim

PACKAGE = __name__
sys.modules[f"{PACKAGE}.protocol_fastrak-sim"] = protocol_fastrak_sim


def register() -> None:
    """Let ``serial.serial_for_url`` open ``fastrak-sim://`` URLs (idempotent)."""
    import serial

    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)


__all__ = ["register"]
