"""``fastrak-sim://NAME?query``: a simulated FASTRAK opened like a serial port.

``NAME`` selects a simulator registered with :func:`fastrak.emulator.register_simulator`;
an unknown name builds a fresh one from the query (``stations``, ``baud``, ``faults``,
``seed``, ``reset``, ``clock=virtual``, ``continuous=1``), moving the demo motion.
"""

from __future__ import annotations

from fastrak.emulator import SimulatedSerial as Serial

__all__ = ["Serial"]
