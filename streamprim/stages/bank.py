"""Slot banks: the state of many stages of one kind, one slot each, in shared arrays.

A live stage (the causal filter, the SEG-2 detector) keeps its state in a slot of a bank,
so that one compiled call can step every stage of a bank, indexing the arrays by slot (the
live service's step for all its trackers' frames of a loop turn). A stage alone has a bank
of one slot. :class:`SlotBank` holds the arrays and hands out slots; each stage's module
says which arrays its bank has.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class SlotBank:
    """Named arrays with a leading slot axis; grows by doubling; a slot lives as long as
    the bank. ``spec``: name -> (the shape of one slot's part, dtype); the arrays start
    zeroed (or empty, where ``spec`` says ``"empty"``)."""

    def __init__(self, spec: dict[str, tuple[tuple[int, ...], Any, str]], size: int = 1) -> None:
        self._spec = spec
        self.used = 0
        self.size = 0
        self._alloc(max(1, size))

    def _alloc(self, size: int) -> None:
        for name, (shape, dtype, init) in self._spec.items():
            make = np.empty if init == "empty" else np.zeros
            arr = make((size, *shape), dtype=dtype)
            if self.used:
                arr[: self.used] = getattr(self, name)[: self.used]
            setattr(self, name, arr)
        self.size = size

    def take(self) -> int:
        """A fresh slot."""
        if self.used == self.size:
            self._alloc(2 * self.size)
        k = self.used
        self.used += 1
        return k

    def move_from(self, src: SlotBank, slot: int) -> int:
        """A slot of this bank holding a copy of ``src``'s ``slot`` (same spec)."""
        k = self.take()
        for name in self._spec:
            getattr(self, name)[k] = getattr(src, name)[slot]
        return k


__all__ = ["SlotBank"]
