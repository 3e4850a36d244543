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

from streamprim.errors import SegmentationError


class SlotBank:
    """Named arrays with a leading slot axis; grows by doubling; a slot lives as long as
    the bank. ``spec``: name -> (the shape of one slot's part, dtype); the arrays start
    zeroed (or empty, where ``spec`` says ``"empty"``)."""

    def __init__(
        self,
        spec: dict[str, tuple[tuple[int, ...], Any, str]],
        shape: dict[str, int],
        size: int = 1,
    ) -> None:
        self._spec = spec
        self.shape = shape
        """What every stage of the bank shares (its attributes of these names)."""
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

    def adopt(self, stage: Any) -> None:
        """Move ``stage``'s state (its ``_bank``'s slot ``_slot``) into a slot of this
        bank; it goes on where it was. The stage must have this bank's :attr:`shape`."""
        theirs = {name: getattr(stage, name) for name in self.shape}
        if theirs != self.shape:
            raise SegmentationError(
                f"{type(self).__name__} for {_describe(self.shape)} cannot hold a "
                f"{type(stage).__name__} with {_describe(theirs)}"
            )
        if stage._bank is not self:
            src, j = stage._bank, stage._slot
            k = self.take()
            for name in self._spec:
                getattr(self, name)[k] = getattr(src, name)[j]
            stage._bank, stage._slot = self, k


def _describe(shape: dict[str, int]) -> str:
    return ", ".join(f"{name} {value}" for name, value in shape.items())


__all__ = ["SlotBank"]
