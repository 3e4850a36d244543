"""Lab Streaming Layer (LSL) outlets: joint angles and classified segments beside EEG, EMG, video.

Labs record a tracker together with other instruments through LSL (LabRecorder writes them
all to one XDF file on one clock). Two outlets per tracker:

* **angles**, a regular stream: 4 float32 channels ``sfe, saa, hr, er`` in degrees, nominal
  rate 30 Hz (the FASTRAK's frame rate with four receivers), type ``MoCap``, source id
  ``streamprim/<tracker>/angles``;
* **segments**, an irregular marker stream: one string channel, one JSON marker per
  classified segment (the segment message of ``docs/schema/segment.schema.json`` plus
  ``lsl_t_start`` and ``lsl_t_end``), type ``Markers``, source id
  ``streamprim/<tracker>/segment``, each marker stamped at its segment's start.

Device timestamps (seconds, the stream's own clock) are mapped to LSL's clock
(``pylsl.local_clock()``, seconds) by a constant offset fixed at the first sample, shared by
both outlets of a tracker (:class:`LslClock`), so that markers line up with the angles
exactly and with other instruments to within the pipeline's latency at that first sample.
A stable source id lets a recorder pick a restarted daemon up again.

pylsl is an optional extra (``pip install 'streamprim[lsl]'``); it is imported on first use.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from streamprim.errors import ConfigError, StreamprimError
from streamprim.messages import SegmentMessage, validate_tracker_id

log = logging.getLogger(__name__)

JOINTS = ("sfe", "saa", "hr", "er")
ANGLES_TYPE = "MoCap"
MARKERS_TYPE = "Markers"
NOMINAL_HZ = 30.0


class LslError(StreamprimError):
    """pylsl is missing, or an outlet cannot be created."""


def _pylsl() -> Any:
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:  # RuntimeError: liblsl not found
        raise LslError(
            f"the LSL outlet needs pylsl (and its liblsl): pip install 'streamprim[lsl]' ({exc})"
        ) from exc
    return pylsl


class LslClock:
    """Maps device time (s) to LSL time (s): ``lsl = device + offset``.

    The offset is fixed at the first sample (``now() - t_first``, ``now`` defaulting to
    ``pylsl.local_clock``), or given: on a live stream whose device times are the host's
    monotonic clock (as the FASTRAK transport stamps them on Linux), ``offset=0`` is exact,
    since ``local_clock`` is that same clock.
    """

    def __init__(self, offset: float | None = None, *, now: Callable[[], float] | None = None):
        if offset is not None and not math.isfinite(offset):
            raise ConfigError(f"LSL clock offset: expected a finite number of s, got {offset!r}")
        self._offset = offset
        self._now = now

    @property
    def offset(self) -> float | None:
        """The offset (s), or None before the first sample."""
        return self._offset

    def to_lsl(self, t: np.ndarray | float) -> np.ndarray:
        """Device times ``(n,)`` s -> LSL times ``(n,)`` s (fixing the offset if not yet)."""
        arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if self._offset is None:
            if arr.size == 0:
                return arr
            now = self._now if self._now is not None else _pylsl().local_clock
            self._offset = float(now()) - float(arr[0])
            log.info("LSL clock: device time + %.6f s", self._offset)
        return arr + self._offset


def _stream_info(
    pylsl: Any,
    *,
    name: str,
    type_: str,
    channels: int,
    rate: float,
    fmt: Any,
    source_id: str,
) -> Any:
    info = pylsl.StreamInfo(name, type_, channels, rate, fmt, source_id)
    desc = info.desc()
    desc.append_child_value("manufacturer", "streamprim")
    return info


class AnglesOutlet:
    """The regular angles stream of one tracker (4 channels, degrees, nominal ``nominal_hz``)."""

    def __init__(
        self,
        tracker: str,
        clock: LslClock,
        *,
        nominal_hz: float = NOMINAL_HZ,
        name: str | None = None,
    ) -> None:
        validate_tracker_id(tracker)
        if not (math.isfinite(nominal_hz) and nominal_hz > 0):
            raise ConfigError(f"LSL nominal rate: expected a positive Hz, got {nominal_hz!r}")
        pylsl = _pylsl()
        self.tracker = tracker
        self.clock = clock
        self.source_id = f"streamprim/{tracker}/angles"
        info = _stream_info(
            pylsl,
            name=name or f"streamprim {tracker} angles",
            type_=ANGLES_TYPE,
            channels=len(JOINTS),
            rate=nominal_hz,
            fmt=pylsl.cf_float32,
            source_id=self.source_id,
        )
        chans = info.desc().append_child("channels")
        for joint in JOINTS:
            ch = chans.append_child("channel")
            ch.append_child_value("label", joint)
            ch.append_child_value("unit", "degrees")
            ch.append_child_value("type", "JointAngle")
        try:
            self._outlet: Any = pylsl.StreamOutlet(info)
        except Exception as exc:  # liblsl raises plain RuntimeError/ValueError
            raise LslError(f"cannot create the LSL outlet {self.source_id}: {exc}") from exc
        self.samples = 0

    def push(self, t: np.ndarray, angles: np.ndarray) -> None:
        """Push samples: ``t`` ``(n,)`` device s, ``angles`` ``(n, 4)`` degrees."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        angles = np.asarray(angles, dtype=np.float32).reshape(-1, len(JOINTS))
        if angles.shape[0] != t.shape[0]:
            raise ConfigError(
                f"LSL angles: {t.shape[0]} times for {angles.shape[0]} samples (shape (n, 4))"
            )
        if t.size == 0:
            return
        stamps = self.clock.to_lsl(t)
        self._outlet.push_chunk(np.ascontiguousarray(angles), stamps.tolist())
        self.samples += int(t.size)

    def close(self) -> None:
        self._outlet = None


class SegmentOutlet:
    """The irregular marker stream of one tracker: one JSON string per classified segment."""

    def __init__(self, tracker: str, clock: LslClock, *, name: str | None = None) -> None:
        validate_tracker_id(tracker)
        pylsl = _pylsl()
        self.tracker = tracker
        self.clock = clock
        self.source_id = f"streamprim/{tracker}/segment"
        info = _stream_info(
            pylsl,
            name=name or f"streamprim {tracker} segments",
            type_=MARKERS_TYPE,
            channels=1,
            rate=pylsl.IRREGULAR_RATE,
            fmt=pylsl.cf_string,
            source_id=self.source_id,
        )
        info.desc().append_child_value("schema", "streamprim.segment/1")
        try:
            self._outlet: Any = pylsl.StreamOutlet(info)
        except Exception as exc:
            raise LslError(f"cannot create the LSL outlet {self.source_id}: {exc}") from exc
        self.markers = 0

    @staticmethod
    def marker(msg: SegmentMessage, lsl_start: float, lsl_end: float) -> str:
        """The marker string: the segment message's JSON plus its LSL start and end (s)."""
        d = msg.to_dict()
        d["lsl_t_start"] = lsl_start
        d["lsl_t_end"] = lsl_end
        return json.dumps(d, separators=(",", ":"), allow_nan=False)

    def push(self, msg: SegmentMessage) -> None:
        """Push one marker, stamped with the segment's start on LSL's clock."""
        start, end = self.clock.to_lsl(np.array([msg.t_start, msg.t_end]))
        self._outlet.push_sample([self.marker(msg, float(start), float(end))], float(start))
        self.markers += 1

    def close(self) -> None:
        self._outlet = None


class LslOutlets:
    """Both outlets of one tracker on one shared clock: angles and segment markers."""

    def __init__(
        self,
        tracker: str,
        *,
        offset: float | None = None,
        nominal_hz: float = NOMINAL_HZ,
        now: Callable[[], float] | None = None,
    ) -> None:
        self.clock = LslClock(offset, now=now)
        self.angles = AnglesOutlet(tracker, self.clock, nominal_hz=nominal_hz)
        self.segments = SegmentOutlet(tracker, self.clock)

    def push_angles(self, t: np.ndarray, angles: np.ndarray) -> None:
        self.angles.push(t, angles)

    def push_segment(self, msg: SegmentMessage) -> None:
        self.segments.push(msg)

    def close(self) -> None:
        self.angles.close()
        self.segments.close()
