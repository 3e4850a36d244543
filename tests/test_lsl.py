"""The LSL outlets, read back by real LSL inlets in the same process."""

from __future__ import annotations

import json
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import missing

from streamprim.messages import SegmentMessage

try:
    import pylsl
except ImportError as exc:  # pragma: no cover - the test extra installs it
    missing(f"pylsl cannot be imported ({exc})", "pip install -e '.[lsl]'")

from streamprim.publish.lsl import JOINTS, LslClock, LslOutlets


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
def test_replay_with_lsl_streams_every_angle_and_every_segment(
    tracker: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`streamprim replay --lsl`: inlets in this process get every joint-angle sample the
    online IK computes and every segment the replay prints, exactly, on one clock.

    LSL delivers to an inlet what is pushed after it subscribed, and drops what a closed
    outlet still held; so the replay's outlets, once created, wait for the inlets to
    subscribe, and on closing wait until the inlets have read what was sent (events, not
    timing)."""
    from streamprim.cli import main
    from streamprim.corpus import generate_item
    from streamprim.kinematics import recording_angles
    from streamprim.primitives.classify import classify_recording
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.recordings import write_recording
    from streamprim.resources import model_path

    item = generate_item(1, 2, seed=0)
    rec = tmp_path / "rec.csv"
    write_recording(rec, item.recording)
    subscribed, closing, drained = threading.Event(), threading.Event(), threading.Event()
    sent: dict[str, int] = {}
    real_init, real_close = LslOutlets.__init__, LslOutlets.close

    def init(self: LslOutlets, *args: Any, **kwargs: Any) -> None:
        real_init(self, *args, **kwargs)
        assert subscribed.wait(60), "the test's inlets did not subscribe"

    def close(self: LslOutlets) -> None:
        sent.update(angles=self.angles.samples, markers=self.segments.markers)
        closing.set()
        assert drained.wait(60), "the test's inlets did not finish reading"
        real_close(self)

    monkeypatch.setattr(LslOutlets, "__init__", init)
    monkeypatch.setattr(LslOutlets, "close", close)
    got: dict[str, Any] = {}

    def read() -> None:
        try:
            angles_in = _inlet(f"streamprim/{tracker}/angles")
            markers_in = _inlet(f"streamprim/{tracker}/segment")
            subscribed.set()
            assert closing.wait(120), "the replay did not close its outlets"
            got["angles"] = _pull(angles_in, sent["angles"])
            got["markers"] = _pull(markers_in, sent["markers"])
            got["more"] = angles_in.pull_chunk(timeout=0.0)[0] + markers_in.pull_chunk(0.0)[0]
        except BaseException as exc:
            got["error"] = exc
        finally:
            subscribed.set()
            drained.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    for var in [v for v in os.environ if v.startswith("STREAMPRIM_")]:
        monkeypatch.delenv(var)
    argv = ["-q", "replay", str(rec), "--lsl", "--json", "--speed", "max", "--tracker", tracker]
    assert main(argv) == 0
    reader.join(60)
    if "error" in got:
        raise got["error"]
    printed = [SegmentMessage.from_json(line) for line in capsys.readouterr().out.splitlines()]
    t, angles = recording_angles(item.recording)
    # every angle sample, in order, as float32, stamped device time + one fixed offset
    samples, stamps = got["angles"]
    assert sent["angles"] == len(samples) == len(t)
    np.testing.assert_array_equal(np.array(samples, dtype=np.float32), angles.astype(np.float32))
    offset = np.asarray(stamps) - t
    np.testing.assert_allclose(offset, offset[0], rtol=0, atol=1e-6)
    # every segment the replay printed, as a marker stamped at its start
    markers, mstamps = got["markers"]
    batch = classify_recording(item.recording, PrimitiveModel.load(model_path()))
    assert len(printed) == sent["markers"] == len(markers) == len(batch) > 0
    for (payload,), stamp, m in zip(markers, mstamps, printed, strict=True):
        assert SegmentMessage.from_dict(json.loads(payload)).to_dict() == m.to_dict()
        assert stamp == pytest.approx(m.t_start + offset[0], abs=1e-6)
    assert got["more"] == []
