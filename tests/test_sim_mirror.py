"""The mirror's player: received segments played on the arm in seq order, as their messages say."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest
from test_sim_support import small_model, strokes

from streamprim.messages import SegmentMessage
from streamprim.primitives.classify import classify_angles
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.reconstruction import trajectory_from_message
from streamprim.sim.mirror import MirrorPlayer
from streamprim.sim.simulator import Execution


@pytest.fixture(scope="module")
def model() -> PrimitiveModel:
    return small_model()


@pytest.fixture(scope="module")
def messages(model: PrimitiveModel) -> list[SegmentMessage]:
    t, a = strokes(99)
    msgs = classify_angles(t, a, model, tracker="arm1")
    assert len(msgs) >= 6
    return msgs


def _play(player: MirrorPlayer, until: float, step: float = 0.05) -> Execution:
    parts = []
    while player.now < until - 1e-9:
        parts.append(player.advance(min(until, player.now + step)))
    return Execution.concatenate(parts)


def _feed(player: MirrorPlayer, msgs: Iterator[SegmentMessage], at: float = 0.0) -> None:
    for m in msgs:
        player.receive(m, at)


def test_segments_play_in_seq_order_and_the_arm_follows_their_messages(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    player = MirrorPlayer(model)
    order = [2, 0, 1, *range(3, len(messages))]  # seq 2 arrives first: it must wait
    _feed(player, (messages[i] for i in order))
    ex = _play(player, player.busy_until + 0.5)
    assert [p.seq for p in player.played] == list(range(len(messages)))
    for p, msg in zip(player.played, messages, strict=True):
        # a pause between segments in the tracker's time is kept on the arm
        assert p.play_end - p.play_start == pytest.approx(msg.duration_s)
        t, want = trajectory_from_message(msg, model)
        sel = ex.label == msg.seq
        assert sel.sum() >= 0.9 * msg.duration_s / player.sim.dt
        # the desired trajectory is the message's reconstruction, shifted to play time
        shifted = t + (p.play_start - msg.t_start)
        ref = np.column_stack([np.interp(ex.t[sel], shifted, want[:, j]) for j in range(4)])
        np.testing.assert_allclose(ex.desired[sel], ref, atol=0.5)
        # and the arm executes it
        rms = float(np.sqrt(np.mean((ex.actual[sel] - ref) ** 2)))
        assert rms < 2.0, f"seq {msg.seq}: executed vs message {rms:.2f} deg RMS"
    gaps = [b.play_start - a.play_end for a, b in itertools.pairwise(player.played)]
    want_gaps = [b.t_start - a.t_end for a, b in itertools.pairwise(messages)]
    np.testing.assert_allclose(gaps, want_gaps, atol=1e-9)
    assert player.counters.played == len(messages)


def test_duplicates_are_dropped_and_a_missing_seq_is_given_up(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    player = MirrorPlayer(model, reorder_wait_s=0.5)
    player.receive(messages[0], 0.0)
    player.receive(messages[0], 0.1)  # at-least-once delivery: a copy
    player.receive(messages[2], 0.2)  # seq 1 lost
    assert [p.seq for p in player.played] == [0]
    player.advance(0.6)
    assert [p.seq for p in player.played] == [0]  # still waiting for seq 1
    player.advance(0.8)
    assert [p.seq for p in player.played] == [0, 2]
    player.receive(messages[1], 0.9)  # too late now
    assert player.counters.duplicates == 2
    assert player.counters.skipped == 1


def test_a_segment_of_another_model_is_logged_counted_and_skipped(
    model: PrimitiveModel, messages: list[SegmentMessage], caplog: pytest.LogCaptureFixture
) -> None:
    """Its coefficients would make a wrong movement; it is not played, and the mirror goes
    on (docs/troubleshooting.md): the next segment of the right model plays."""
    player = MirrorPlayer(model)
    other = replace(messages[0], model="sp-0123456789ab")
    short = replace(messages[0], seq=5, coefficients=messages[0].coefficients[:3])
    long = replace(messages[0], seq=6, t_end=messages[0].t_start + 120.0)
    with caplog.at_level("WARNING", logger="streamprim.sim.mirror"):
        for bad in (other, short, long):
            player.receive(bad, 0.0)
    assert player.played == []
    assert player.counters.rejected == 3
    text = caplog.text
    assert "sp-0123456789ab" in text
    assert model.model_id in text
    assert "3 coefficients" in text
    assert "longer than the mirror plays (60 s)" in text
    player.receive(messages[0], 0.1)
    assert [p.seq for p in player.played] == [0]


def test_only_one_tracker_is_mirrored(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    player = MirrorPlayer(model, tracker="arm1")
    player.receive(replace(messages[0], tracker="arm2"), 0.0)
    assert player.played == []
    assert player.counters.other_trackers == 1
    player.receive(messages[0], 0.0)
    assert [p.seq for p in player.played] == [0]


def test_a_late_segment_starts_at_once_and_the_arm_holds_meanwhile(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    player = MirrorPlayer(model)
    player.receive(messages[0], 0.0)
    ex = _play(player, messages[0].duration_s + 3.0)
    after = ex.t > player.played[0].play_end + 0.01
    assert after.sum() > 100
    np.testing.assert_array_equal(ex.desired[after], np.tile(ex.desired[-1], (after.sum(), 1)))
    assert np.all(ex.label[after] == -1)
    player.receive(messages[1], player.now)
    assert player.played[1].play_start == pytest.approx(player.now)


def test_joining_midway_starts_with_the_lowest_seq_heard(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    player = MirrorPlayer(model, reorder_wait_s=0.5)
    player.receive(messages[4], 0.0)
    player.receive(messages[3], 0.2)
    assert player.played == []
    player.advance(0.6)
    assert [p.seq for p in player.played] == [3, 4]


def test_a_seq_far_ahead_cannot_hijack_the_stream(
    model: PrimitiveModel, messages: list[SegmentMessage]
) -> None:
    """A valid message with seq 2**53 - 1 would make every later real segment look like a
    copy of one played already; it is rejected, and the stream goes on."""
    player = MirrorPlayer(model)
    player.receive(messages[0], 0.0)
    assert [p.seq for p in player.played] == [0]
    player.receive(replace(messages[1], seq=2**53 - 1), 0.1)
    assert player.counters.rejected == 1
    player.receive(messages[1], 0.2)
    assert [p.seq for p in player.played] == [0, 1]
