"""The live step: one frame of each of many trackers through every per-frame stage, in one
compiled call.

A live tracker's chunk is one whole frame. :func:`step_rows` takes a batch of them (the
trackers of one loop turn) with each tracker's slot in the banks where its stages keep
their state (:class:`~streamprim.kinematics.inverse.IKBank`,
:class:`~streamprim.stages.filter.FilterBank`, :class:`~streamprim.stages.seg2.Seg2Bank`)
and runs station alignment, inverse kinematics, the causal filter and the SEG-2 step on all
of them: the kernels each stage's own module runs (:func:`~streamprim.stages.ik.solve_slots`,
:func:`~streamprim.stages.filter.process_slots`, :func:`~streamprim.stages.seg2.push_slots`),
called from one compiled function instead of from Python, so the same bits and the same
state. A batch costs one call instead of some fifty small numpy and kernel calls (measured
in the live service at 200 trackers: ~390 us of fixed cost a batch, before).

Where the batch is not the plain case (a station out of order, a stage not yet past its
first frame, a value that is not finite, a singular pose) it stops at the first stage that
cannot go on, saying how far it got, and the caller finishes with the stages' own calls.

numba's cache does not notice a change in a kernel defined in another file, and this one
calls kernels of four: :data:`SOURCES` lists them with their digest, and a test fails when
one changes without it (update the digest: that changes this file, which recompiles it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from streamprim.jit import jit
from streamprim.kinematics.kernel import solve
from streamprim.stages.filter import _sosfilt_rows
from streamprim.stages.ik import _align_slots
from streamprim.stages.seg2 import _step_rows

FloatArray = NDArray[np.float64]

SOURCES = (
    "streamprim/kinematics/kernel.py",
    "streamprim/stages/filter.py",
    "streamprim/stages/ik.py",
    "streamprim/stages/seg2.py",
)
"""The files whose kernels :func:`step_rows` calls (relative to the repository root)."""

SOURCES_SHA256 = "5b98ed3bfda923a988d02e9a36e4ef945cb9781c49766b6d4d1fe47bf97f5e96"
"""sha256 of the files of :data:`SOURCES`, concatenated in that order."""

NOT_PLAIN = 1
""":func:`step_rows`: a row is not the plain case (nothing changed)."""
NOT_FINITE = 2
"""A frame time or position is not finite (nothing changed)."""
SOLVED = 3
"""The IK is done (its state advanced) and the angles are out, but a row is singular or
its angles are not finite: the filter and SEG-2 have not run."""
DONE = 0
"""Every stage has run."""


@jit
def step_rows(
    t4: FloatArray,
    pos: FloatArray,
    station: NDArray[Any],
    ik_slots: NDArray[np.int64],
    f_slots: NDArray[np.int64],
    s_slots: NDArray[np.int64],
    ik_row: FloatArray,
    ik_q: FloatArray,
    ik_tracked: NDArray[np.bool_],
    ik_state: FloatArray,
    ik_sfe: FloatArray,
    prev_pos: FloatArray,
    prev_st: FloatArray,
    has_prev: NDArray[np.bool_],
    cfg: FloatArray,
    max_gap: float,
    f_coef: FloatArray,
    f_state: FloatArray,
    f_ready: NDArray[np.bool_],
    si: NDArray[np.int64],
    sf: FloatArray,
    lx: FloatArray,
    bt: FloatArray,
    bx: FloatArray,
    bz: FloatArray,
) -> tuple[
    int,
    FloatArray,
    FloatArray,
    NDArray[np.bool_],
    NDArray[np.int64],
    NDArray[np.int64],
    FloatArray,
    FloatArray,
]:
    """Row j: the frame of station times ``t4[j]`` ``(4,)`` s, positions ``pos[j]``
    ``(4, 3)`` cm and stations ``station[j]``, for the IK stage in ``ik_slots[j]``, the
    filter in ``f_slots[j]`` and the detector in ``s_slots[j]`` of their banks' arrays
    (each slot once).

    Returns ``(status, raw (b, 4), filtered (b, 4), singular (b,), code (b,), length (b,),
    rotations (b, 9), elevation terms (b,))``: :data:`DONE`, :data:`SOLVED` (``filtered``,
    ``code``, ``length`` unset; the singular rows' angles and held sfe are the caller's to
    finish, from the rotations and elevation terms:
    :func:`~streamprim.kinematics.inverse.hold_singular`), or :data:`NOT_PLAIN` /
    :data:`NOT_FINITE` (nothing set, nothing changed). ``code``, ``length``: what
    :func:`~streamprim.stages.seg2.emit_closed` takes.
    """
    b = t4.shape[0]
    raw = np.empty((b, 4))
    filtered = np.empty((b, 4))
    singular = np.zeros(b, dtype=np.bool_)
    code = np.zeros(b, dtype=np.int64)
    length = np.zeros(b, dtype=np.int64)
    rm = np.empty((b, 9))
    er = np.empty(b)
    for j in range(b):
        for k in range(4):
            if station[j, k] != k + 1:
                return NOT_PLAIN, raw, filtered, singular, code, length, rm, er
        if not has_prev[ik_slots[j]] or not f_ready[f_slots[j]]:
            return NOT_PLAIN, raw, filtered, singular, code, length, rm, er
    t = np.empty(b)
    for j in range(b):
        t[j] = t4[j, 0]
    # station alignment (ik.solve_slots), the previous frame updated, or nothing changed
    aligned = np.empty((b, 4, 3))
    if not _align_slots(t, pos, t4, prev_pos, prev_st, ik_slots, max_gap, aligned):
        return NOT_FINITE, raw, filtered, singular, code, length, rm, er
    # the IK (inverse.solve_slots): the solvers' rows and state gathered, solved, put back
    rows = np.empty((b, ik_row.shape[1]))
    q = np.empty(b)
    tracked = np.empty(b, dtype=np.bool_)
    state = np.empty((b, ik_state.shape[1]))
    for j in range(b):
        s = ik_slots[j]
        rows[j] = ik_row[s]
        q[j] = ik_q[s]
        tracked[j] = ik_tracked[s]
        state[j] = ik_state[s]
    seg = np.arange(b + 1).astype(np.int64)
    resid = np.empty(b)
    sh = np.empty((b, 3))
    solve(rows, q, tracked, state, seg, aligned, t, cfg, rm, er, raw, resid, sh, singular)
    clean = True
    for j in range(b):
        s = ik_slots[j]
        ik_state[s] = state[j]
        if singular[j]:
            clean = False
        else:
            ik_sfe[s] = raw[j, 0]
        for c in range(4):
            if not math.isfinite(raw[j, c]):
                clean = False
    if not clean:
        return SOLVED, raw, filtered, singular, code, length, rm, er
    # the filter (filter.process_slots): finite angles, so it cannot refuse them
    _sosfilt_rows(f_coef, f_state, f_slots, raw, filtered)
    # SEG-2 (seg2.push_slots)
    _step_rows(s_slots, t, filtered, si, sf, lx, bt, bx, bz, code, length)
    return DONE, raw, filtered, singular, code, length, rm, er


__all__ = ["DONE", "NOT_FINITE", "NOT_PLAIN", "SOLVED", "SOURCES", "SOURCES_SHA256", "step_rows"]
