"""Durable state of one tracker's publication: the next ``seq`` and an on-disk spool.

Both live in a state directory (``spool_dir``), one set of files per tracker:

* ``<tracker>.seq``: the next sequence number, rewritten atomically after each segment, so a
  restarted service continues the numbering instead of reusing numbers;
* ``<tracker>.spool.jsonl``: segments that could not be kept in memory (the bounded queue
  overflowed while the broker was away) or were still undelivered at shutdown, one JSON
  object per line, oldest first; ``<tracker>.spool.offset``: how many bytes of it have been
  delivered. They are delivered, with their original ``seq``, before anything newer.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

from streamprim.errors import ConfigError, MessageError
from streamprim.messages import MAX_PAYLOAD_BYTES, SegmentMessage, validate_tracker_id

log = logging.getLogger(__name__)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class SeqCounter:
    """Per-tracker sequence numbers: 0, 1, 2, ... never reused.

    With ``path`` the next number is persisted (atomically) after each :meth:`take`, and
    read back at construction, so the numbering survives a restart of the service.
    """

    def __init__(self, start: int = 0, path: Path | None = None) -> None:
        self.path = path
        self._next = start
        if path is not None and path.exists():
            text = path.read_text().strip()
            try:
                self._next = max(start, int(text))
            except ValueError as exc:
                raise ConfigError(
                    f"{path}: expected the next sequence number (an integer), got {text!r:.40}"
                ) from exc

    @property
    def next(self) -> int:
        return self._next

    def take(self) -> int:
        seq = self._next
        self._next += 1
        if self.path is not None:
            _atomic_write(self.path, f"{self._next}\n")
        return seq


class Spool:
    """Append-only JSON-lines file of undelivered segments with a delivered-bytes offset.

    ``append`` adds segments at the end; ``read`` returns the oldest undelivered ones with
    the file offset just after each; ``commit(offset)`` marks everything before ``offset``
    delivered. When everything is delivered the files are truncated.
    """

    def __init__(self, directory: Path, tracker: str) -> None:
        validate_tracker_id(tracker)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"spool_dir {directory}: cannot create it: {exc}") from exc
        self.path = directory / f"{tracker}.spool.jsonl"
        self.offset_path = directory / f"{tracker}.spool.offset"
        self._offset = 0
        if self.offset_path.exists():
            try:
                self._offset = int(self.offset_path.read_text().strip() or 0)
            except ValueError:
                log.warning("%s: unreadable offset; delivering the whole spool again", self.path)
                self._offset = 0
        self._size = self.path.stat().st_size if self.path.exists() else 0
        self._offset = min(self._offset, self._size)
        self._pending = self._count_pending()

    def _count_pending(self) -> int:
        if self._size <= self._offset:
            return 0
        with self.path.open("rb") as fh:
            fh.seek(self._offset)
            return sum(1 for line in fh if line.strip())

    def __len__(self) -> int:
        """Segments in the spool not yet delivered."""
        return self._pending

    def append(self, messages: Iterable[SegmentMessage]) -> int:
        lines = [m.to_json() + "\n" for m in messages]
        if not lines:
            return 0
        with self.path.open("a", encoding="utf-8") as fh:
            fh.writelines(lines)
            fh.flush()
            os.fsync(fh.fileno())
        self._size = self.path.stat().st_size
        self._pending += len(lines)
        return len(lines)

    def read(self, limit: int, start: int | None = None) -> list[tuple[int, SegmentMessage]]:
        """Up to ``limit`` undelivered segments from byte ``start`` (default: the offset).

        Returns ``(offset after the line, message)`` pairs. A line that does not parse
        (a torn write after a crash) is logged and skipped.
        """
        pos = self._offset if start is None else start
        out: list[tuple[int, SegmentMessage]] = []
        if pos >= self._size:
            return out
        with self.path.open("rb") as fh:
            fh.seek(pos)
            while len(out) < limit:
                # bounded: a damaged spool's endless line is read (and skipped) in parts
                line = fh.readline(MAX_PAYLOAD_BYTES + 1)
                if not line:
                    break
                pos += len(line)
                if not line.strip():
                    continue
                try:
                    out.append((pos, SegmentMessage.from_json(line)))
                except MessageError as exc:
                    log.warning(
                        "%s: skipping unreadable spooled line at byte %d: %s",
                        self.path,
                        pos - len(line),
                        exc,
                    )
                    self._pending = max(0, self._pending - 1)
        return out

    def commit(self, offset: int, count: int) -> None:
        """Mark the bytes before ``offset`` (``count`` segments) delivered."""
        self._offset = max(self._offset, offset)
        self._pending = max(0, self._pending - count)
        if self._offset >= self._size:
            # everything delivered: start afresh rather than grow forever
            self.path.write_bytes(b"")
            self._size = self._offset = self._pending = 0
            self.offset_path.unlink(missing_ok=True)
        else:
            _atomic_write(self.offset_path, f"{self._offset}\n")
