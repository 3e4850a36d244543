"""Butterworth filtering: design, causal vs zero-phase, the stage's chunk invariance."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from streamprim.errors import SegmentationError, StreamprimError
from streamprim.primitives.filtering import (
    butterworth_sos,
    causal,
    group_delay_s,
    group_delay_samples,
    steady_state_zi,
    zero_phase,
)
from streamprim.stages.filter import CausalButterworth

FS = 30.0


def _walk(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 2.0, size=(n, 4)), axis=0) + rng.normal(0, 30, size=4)


def test_design_is_order_10_sos_with_cutoff_a_fraction_of_nyquist() -> None:
    sos = butterworth_sos()
    assert sos.shape == (5, 6)
    # 0.25 of Nyquist at 30 Hz is 3.75 Hz: -3 dB there, unity at DC, strong stop band.
    f = np.array([0.0, 1.0, 3.75, 7.5, 12.0])
    _, h = signal.sosfreqz(sos, worN=f, fs=FS)
    mag = np.abs(h)
    assert mag[0] == pytest.approx(1.0, abs=1e-9)
    assert mag[1] == pytest.approx(1.0, abs=1e-6)
    assert mag[2] == pytest.approx(1 / np.sqrt(2), abs=1e-6)
    assert mag[3] < 1e-3  # an octave above: about -60 dB for order 10
    assert mag[4] < 1e-5


@pytest.mark.parametrize(("order", "cutoff"), [(0, 0.25), (10, 0.0), (10, 1.0), (10, -0.1)])
def test_design_rejects_bad_parameters(order: int, cutoff: float) -> None:
    with pytest.raises(SegmentationError, match=r"order|cutoff"):
        butterworth_sos(order, cutoff)


def test_causal_starts_in_steady_state_without_transient() -> None:
    x = np.tile([10.0, -20.0, 45.0, 90.0], (200, 1))
    y = causal(x)
    np.testing.assert_allclose(y, x, atol=1e-9)


def test_causal_delays_a_step_by_about_the_group_delay() -> None:
    x = np.zeros((120, 4))
    x[40:] = 10.0
    y = causal(x)
    half = int(np.argmax(y[:, 0] > 5.0)) - 40
    dc_delay = float(group_delay_samples(butterworth_sos(), [0.0], FS)[0])
    assert 7.0 < dc_delay < 8.5
    assert abs(half - dc_delay) <= 1.0


def test_group_delay_in_passband_is_about_a_quarter_second() -> None:
    gd = group_delay_s(butterworth_sos(), [0.0, 0.5, 1.0, 2.0], FS)
    assert np.all(np.diff(gd) > 0)  # grows towards the cutoff
    assert 0.24 < gd[0] < 0.27
    assert gd[3] < 0.35


def test_zero_phase_has_no_delay_and_causal_lags() -> None:
    t = np.arange(600) / FS
    x = np.column_stack([20 * np.sin(2 * np.pi * 0.5 * t)] * 4)
    mid = slice(150, 450)
    zp = zero_phase(x)
    np.testing.assert_allclose(zp[mid], x[mid], atol=0.05)
    lag = int(np.argmax(signal.correlate(causal(x)[mid, 0], x[mid, 0], mode="full"))) - (300 - 1)
    assert 7 <= lag <= 9


def test_zero_phase_accepts_short_signals() -> None:
    x = _walk(5)
    assert zero_phase(x).shape == (5, 4)
    assert zero_phase(x[:1]).shape == (1, 4)


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, 1000])
def test_stage_equals_batch_bit_for_bit_whatever_the_chunking(chunk: int) -> None:
    x = _walk(1000)
    stage = CausalButterworth()
    out = np.vstack([stage.process(x[i : i + chunk]) for i in range(0, len(x), chunk)])
    assert np.array_equal(out, causal(x))


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 200),
    cuts=st.lists(st.integers(0, 200), max_size=12),
    seed=st.integers(0, 2**16),
)
def test_stage_is_chunk_invariant_on_random_splits(n: int, cuts: list[int], seed: int) -> None:
    x = _walk(n, seed)
    bounds = sorted({0, n, *[c for c in cuts if c <= n]})
    stage = CausalButterworth()
    parts = [stage.process(x[a:b]) for a, b in itertools.pairwise(bounds)]
    assert np.array_equal(np.vstack(parts), causal(x))


def test_single_sample_shape_and_empty_chunk() -> None:
    stage = CausalButterworth()
    assert stage.process(np.zeros((0, 4))).shape == (0, 4)
    assert stage.state is None
    y = stage.process(np.array([1.0, 2.0, 3.0, 4.0]))
    assert y.shape == (1, 4)
    np.testing.assert_allclose(y[0], [1, 2, 3, 4], atol=1e-12)


def test_reset_and_clone_start_fresh_streams() -> None:
    x = _walk(300, 3)
    stage = CausalButterworth()
    stage.process(_walk(50, 9))
    twin = stage.clone()
    stage.reset()
    assert np.array_equal(stage.process(x), causal(x))
    assert np.array_equal(twin.process(x), causal(x))
    assert repr(twin) == "CausalButterworth(order=10, cutoff=0.25, channels=4)"


def test_bad_chunks_raise_and_leave_the_state_alone() -> None:
    x = _walk(100)
    stage = CausalButterworth()
    first = stage.process(x[:50])
    with pytest.raises(StreamprimError, match=r"expected shape \(n, 4\)"):
        stage.process(np.zeros((3, 3)))
    bad = x[50:60].copy()
    bad[4, 2] = np.nan
    with pytest.raises(SegmentationError, match="sample 54, column 2"):
        stage.process(bad)
    # one sample at a time, as live: the same check, the same message
    with pytest.raises(SegmentationError, match=r"sample 50, column 3 is inf"):
        stage.process(np.array([1.0, 2.0, 3.0, np.inf]))
    rest = stage.process(x[50:])
    assert np.array_equal(np.vstack([first, rest]), causal(x))
    # and on the very first sample, which sets the steady state
    fresh = CausalButterworth()
    with pytest.raises(SegmentationError, match=r"sample 0, column 0 is nan"):
        fresh.process(np.array([[np.nan, 0.0, 0.0, 0.0]]))
    assert fresh.state is None
    assert fresh.samples_seen == 0
    assert np.array_equal(fresh.process(x), causal(x))


def test_batch_functions_reject_bad_input() -> None:
    with pytest.raises(SegmentationError, match=r"\(n, channels\)"):
        causal(np.zeros(10))
    bad = np.zeros((10, 4))
    bad[3, 1] = np.inf
    with pytest.raises(SegmentationError, match="sample 3, column 1"):
        zero_phase(bad)


def test_designs_are_scipys_and_each_caller_gets_its_own_copy() -> None:
    # designs and settled states are computed once per (order, cutoff) and shared: the
    # values are scipy's, and what one caller does to its array reaches no other
    sos = butterworth_sos(8, 0.3)
    assert np.array_equal(sos, signal.butter(8, 0.3, btype="lowpass", output="sos"))
    sos[0, 0] = 99.0
    assert butterworth_sos(8, 0.3)[0, 0] != 99.0
    first = np.array([1.5, -20.0, 33.3, 7.0])
    ref = signal.sosfilt_zi(butterworth_sos())[:, :, None] * first[None, None, :]
    assert np.array_equal(steady_state_zi(butterworth_sos(), first), ref)
    with pytest.raises(ValueError, match="n_sections, 6"):
        steady_state_zi(np.zeros((2, 5)), first)


def test_filters_sharing_a_bank_step_together_as_each_would_alone() -> None:
    # the live service filters one sample of every tracker in one compiled call: each
    # filter's output and state are those of its own process(), bit for bit, also across
    # the bank's growth, a mid-stream move into the bank and a first (steady-state) sample
    from streamprim.stages.filter import FilterBank, process_rows

    rng = np.random.default_rng(5)
    n, k = 6, 300
    x = np.cumsum(rng.normal(0, 3, (k, n, 4)), axis=0)
    alone = [CausalButterworth() for _ in range(n)]
    banked = [CausalButterworth() for _ in range(n)]
    bank = FilterBank(4, banked[0].sections)
    for i in range(k):
        if i == 3:
            for f in banked[: n // 2]:
                bank.adopt(f)
        if i == 40:
            for f in banked:
                bank.adopt(f)
        row = np.ascontiguousarray(x[i])
        want = np.concatenate([f.process(row[j]) for j, f in enumerate(alone)])
        got = process_rows(banked, row)
        assert got.tobytes() == want.tobytes()
    for a, b in zip(alone, banked, strict=True):
        assert a.state is not None
        assert b.state is not None
        assert a.state.tobytes() == b.state.tobytes()
        assert a.samples_seen == b.samples_seen == k


def test_a_banked_filter_stepped_alone_gives_what_it_would_alone() -> None:
    # a batch of one tracker (the serial path's usual case) takes the compiled row step too
    from streamprim.stages.filter import FilterBank, process_rows

    rng = np.random.default_rng(7)
    x = np.cumsum(rng.normal(0, 3, (200, 1, 4)), axis=0)
    alone, banked = CausalButterworth(), CausalButterworth()
    FilterBank(4, banked.sections).adopt(banked)
    for i in range(x.shape[0]):
        row = np.ascontiguousarray(x[i])
        assert process_rows([banked], row).tobytes() == alone.process(row[0]).tobytes()
    assert alone.state is not None
    assert banked.state is not None
    assert alone.state.tobytes() == banked.state.tobytes()
    bad = np.array([[1.0, np.inf, 0.0, 0.0]])
    before = banked.state.tobytes()
    with pytest.raises(SegmentationError, match="column 1"):
        process_rows([banked], bad)
    assert banked.state.tobytes() == before


def test_a_bad_sample_among_banked_filters_names_itself_and_changes_none() -> None:
    from streamprim.stages.filter import FilterBank, process_rows

    filters = [CausalButterworth() for _ in range(3)]
    bank = FilterBank(4, filters[0].sections)
    for f in filters:
        bank.adopt(f)
    process_rows(filters, np.ones((3, 4)))
    before = [f.state.copy() for f in filters if f.state is not None]
    x = np.ones((3, 4))
    x[1, 2] = np.nan
    with pytest.raises(SegmentationError, match="sample 1, column 2"):
        process_rows(filters, x)
    assert [f.state.tobytes() for f in filters if f.state is not None] == [
        b.tobytes() for b in before
    ]
    assert [f.samples_seen for f in filters] == [1, 1, 1]
