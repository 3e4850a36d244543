"""Shared by the service tests: a tiny corpus and a small model, made once per session."""

from __future__ import annotations

import atexit
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from streamprim.messages import SegmentMessage
from streamprim.recordings import Recording

ROOT = Path(__file__).parents[1]
SCHEMA: dict[str, Any] = json.loads((ROOT / "docs" / "schema" / "segment.schema.json").read_text())
WALL_FIELDS = ("published_at", "detected_at")


@functools.cache
def workdir() -> Path:
    path = Path(tempfile.mkdtemp(prefix="streamprim-service-tests-"))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


@functools.cache
def corpus_paths() -> tuple[Path, ...]:
    """Two synthetic recordings (one subject, two stimuli, ~10 s each, 4 stations)."""
    from streamprim.corpus import generate

    items = generate(workdir() / "corpus", subjects=1, stimuli=2, seed=3)
    return tuple(sorted(p for it in items if (p := it.recording_path) is not None))


@functools.cache
def model_path() -> Path:
    """A small model trained on the tiny corpus through the online path."""
    from streamprim.primitives.training import load_inputs, train

    res = train(load_inputs(corpus_paths()), components=4, clusters=2, tables=False)
    return res.model.save(workdir() / "small.npz")


def positions_only(rec: Recording) -> Recording:
    """``rec`` without the receivers' attitudes (what a positions-only source gives)."""
    return Recording(t=rec.t, station=rec.station, xyz=rec.xyz, metadata=dict(rec.metadata))


def comparable(msg: SegmentMessage | dict[str, Any]) -> dict[str, Any]:
    """A message without its wall-clock fields, the only ones two runs of the same input may
    differ in (docs/replay.md); ``source`` stays."""
    d = msg.to_dict() if isinstance(msg, SegmentMessage) else dict(msg)
    for k in WALL_FIELDS:
        d.pop(k, None)
    return d


class Proc:
    """A streamprim subprocess whose stdout lines are collected by a thread."""

    def __init__(self, *args: str, env: dict[str, str] | None = None) -> None:
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.p = subprocess.Popen(
            [sys.executable, "-m", "streamprim", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=full_env,
        )
        self.lines: list[str] = []
        self.err: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self._te = threading.Thread(target=self._read_err, daemon=True)
        self._te.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def _read_err(self) -> None:
        assert self.p.stderr is not None
        for line in self.p.stderr:
            self.err.append(line.rstrip("\n"))

    def wait(self, timeout: float = 20) -> int:
        rc = self.p.wait(timeout=timeout)
        self._t.join(5)
        self._te.join(5)
        return rc

    def stop(self) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        return self.wait()

    @property
    def stderr(self) -> str:
        return "\n".join(self.err)
