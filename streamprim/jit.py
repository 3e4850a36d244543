"""How the package compiles its per-frame kernels (numba), in one place.

Every kernel is compiled on its first call and cached on disk (beside the module, or in
numba's user cache, or in ``NUMBA_CACHE_DIR``), so a process after the first loads it in a
fraction of a second. Division follows IEEE (inf/NaN, no ZeroDivisionError: as numpy does)
and there is no fast-math: every operation rounds as written, so a kernel written with the
operations of its numpy twin in the same order gives the same bits (the tests hold them to
it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])


def jit(f: F) -> F:
    """Compile ``f`` (no Python objects inside) with the package's settings."""
    return cast(F, njit(cache=True, error_model="numpy", nogil=True)(f))


__all__ = ["jit"]
