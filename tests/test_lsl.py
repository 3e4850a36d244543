"""The LSL outlets, read back by real LSL inlets in the same process."""

from __future__ import annotations

import json
import time
import uuid
from typing import Any

import numpy as np
import pytest

from streamprim.messages import SegmentMessage

pylsl = pytest.importorskip("pylsl")

from streamprim.publish.lsl import JOINTS, LslClock, LslOutlets  # noqa: E402


def _inlet(source_id: str) -> Any:
    (info,) = pylsl.resolve_byprop("source_id", source_id, timeout=10)
    inlet = pylsl.StreamInlet(info, recover=False)
    inlet.open_stream(timeout=10)
    return inlet


def _pull(inlet: Any, n: int, timeout: float = 10.0) -> tuple[list[Any], list[float]]:
    """Pull until ``n`` samples arrived (fails after ``timeout`` s)."""
    samples: list[Any] = []
    stamps: list[float] = []
    deadline = time.monotonic() + timeout
    while len(samples) < n:
        assert time.monotonic() < deadline, f"got {len(samples)} of {n} samples from LSL"
        s, ts = inlet.pull_chunk(timeout=0.2)
        samples.extend(s)
        stamps.extend(ts)
    return samples, stamps


@pytest.fixture
def tracker() -> str:
    # a unique id per test: LSL streams are visible machine-wide
    return f"lsltest-{uuid.uuid4().hex[:8]}"


def _message(tracker: str, seq: int, t0: float, t1: float) -> SegmentMessage:
    return SegmentMessage(
        tracker=tracker,
        seq=seq,
        t_start=t0,
        t_end=t1,
        cluster=3,
        distance=1.5,
        known=True,
        coefficients=(1.0, -2.0, 0.5),
        reconstruction_rms_deg=2.25,
        model="test-model",
        segmenter="seg2",
    )


def test_clock_offset_is_fixed_at_the_first_sample() -> None:
    now = iter([1000.0, 5000.0])
    clock = LslClock(now=lambda: next(now))
    assert clock.offset is None
    np.testing.assert_allclose(clock.to_lsl(np.array([10.0, 10.5])), [1000.0, 1000.5])
    # later samples keep the first offset (the clock is not consulted again)
    np.testing.assert_allclose(clock.to_lsl(12.0), [1002.0])
    assert clock.offset == 990.0
    assert LslClock(0.0).to_lsl(3.0)[0] == 3.0


def test_angles_and_markers_reach_an_inlet_on_one_clock(tracker: str) -> None:
    outlets = LslOutlets(tracker, now=lambda: 500.0)
    angles_in = _inlet(f"streamprim/{tracker}/angles")
    markers_in = _inlet(f"streamprim/{tracker}/segment")

    info = angles_in.info()
    assert info.channel_count() == 4
    assert info.nominal_srate() == 30.0
    assert info.type() == "MoCap"
    ch = info.desc().child("channels").child("channel")
    labels = []
    while not ch.empty():
        labels.append(ch.child_value("label"))
        assert ch.child_value("unit") == "degrees"
        ch = ch.next_sibling()
    assert tuple(labels) == JOINTS
    assert markers_in.info().nominal_srate() == pylsl.IRREGULAR_RATE
    assert markers_in.info().type() == "Markers"

    # device time starts at 20 s; the first sample fixes the offset at 500 - 20 = 480 s
    t = 20.0 + np.arange(90) / 30.0
    angles = np.column_stack([np.sin(t), np.cos(t) * 10, t, np.full_like(t, 90.0)]).astype(
        np.float32
    )
    for lo in range(0, 90, 7):  # in uneven chunks, as the pipeline hands them over
        outlets.push_angles(t[lo : lo + 7], angles[lo : lo + 7])
    msgs = [_message(tracker, 0, 20.4, 21.1), _message(tracker, 1, 21.1, 22.3)]
    for m in msgs:
        outlets.push_segment(m)

    samples, stamps = _pull(angles_in, 90)
    np.testing.assert_allclose(np.array(samples), angles, rtol=0, atol=1e-5)
    np.testing.assert_allclose(stamps, t + 480.0, rtol=0, atol=1e-9)

    markers, mstamps = _pull(markers_in, 2)
    np.testing.assert_allclose(mstamps, [20.4 + 480.0, 21.1 + 480.0], rtol=0, atol=1e-9)
    for (payload,), stamp, m in zip(markers, mstamps, msgs, strict=True):
        d = json.loads(payload)
        assert SegmentMessage.from_dict(d) == m  # the segment message, unchanged
        assert d["lsl_t_start"] == pytest.approx(stamp, abs=1e-9)
        assert d["lsl_t_end"] == pytest.approx(m.t_end + 480.0, abs=1e-9)
    outlets.close()


def test_default_clock_is_lsl_local_clock(tracker: str) -> None:
    """Without an injected clock, the first sample is stamped with the current LSL time."""
    outlets = LslOutlets(tracker)
    inlet = _inlet(f"streamprim/{tracker}/angles")
    before = pylsl.local_clock()
    outlets.push_angles(np.array([7.0, 7.1]), np.zeros((2, 4)))
    after = pylsl.local_clock()
    _, stamps = _pull(inlet, 2)
    assert before <= stamps[0] <= after
    assert stamps[1] - stamps[0] == pytest.approx(0.1, abs=1e-9)
    outlets.close()


@pytest.mark.slow
def test_replay_with_lsl_streams_angles_and_segment_markers(tracker: str, tmp_path: Any) -> None:
    """`streamprim replay --lsl`: the daemon's listener wiring, read by inlets in this process."""
    import os
    import subprocess
    import sys

    from streamprim.corpus import generate_item

    item = generate_item(1, 2, seed=0)
    from streamprim.recordings import write_recording

    rec = tmp_path / "rec.csv"
    write_recording(rec, item.recording)
    env = {k: v for k, v in os.environ.items() if not k.startswith("STREAMPRIM_")}
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "streamprim", "-q", "replay", str(rec), "--lsl", "--json"),
            *("--speed", "4", "--tracker", tracker),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        angles_in = _inlet(f"streamprim/{tracker}/angles")
        markers_in = _inlet(f"streamprim/{tracker}/segment")
        samples: list[Any] = []
        stamps: list[float] = []
        markers: list[Any] = []
        lost = {"angles": False, "markers": False}
        quiet = 0  # empty pulls of both inlets since the replay ended
        # pull until the replay has ended and nothing more comes (on loopback what was
        # sent arrives within milliseconds), or both outlets are gone (LostError)
        while not all(lost.values()) and quiet < 3:
            before = len(samples) + len(markers)
            for name, inlet, into, times in (
                ("angles", angles_in, samples, stamps),
                ("markers", markers_in, markers, None),
            ):
                if lost[name]:
                    continue
                try:
                    got, ts = inlet.pull_chunk(timeout=0.1)
                except pylsl.util.LostError:
                    lost[name] = True
                    continue
                into += got
                if times is not None:
                    times += ts
            ended = proc.poll() is not None
            quiet = quiet + 1 if ended and len(samples) + len(markers) == before else 0
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    printed = [SegmentMessage.from_json(line) for line in out.splitlines() if line]
    assert printed, "the replay produced no segment"
    # angles: 4 channels at the stream's 30 Hz, device time differences kept on LSL's clock
    arr = np.array(samples)
    assert arr.ndim == 2
    assert arr.shape[1] == 4
    assert arr.shape[0] > 100
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=2e-3)
    # markers: the very messages the replay printed, with their LSL times
    got = [SegmentMessage.from_dict(json.loads(p)) for (p,) in markers]
    assert [m.seq for m in got] == [m.seq for m in printed][: len(got)]
    # the last segment is closed at the end of the stream, as the outlets close
    assert len(got) >= len(printed) - 1
    for g in got:
        (p,) = [m for m in printed if m.seq == g.seq]
        assert g.to_dict() == p.to_dict()
