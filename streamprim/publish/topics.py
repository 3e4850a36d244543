"""MQTT topics as small validated value objects.

Every topic streamprim publishes is ``streamprim/<tracker>/<kind>``, where ``<tracker>``
is a validated id (non-empty, no ``/``, ``+`` or ``#``) and ``<kind>`` one of
:data:`KINDS`. Subscribers may use ``+`` for the tracker (:meth:`TopicFilter.any`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from streamprim.errors import MessageError
from streamprim.messages import validate_tracker_id

PREFIX = "streamprim"
Kind = Literal["segment", "status", "model", "angles"]
KINDS: tuple[str, ...] = get_args(Kind)


def _check_kind(kind: str) -> Kind:
    if kind not in KINDS:
        raise MessageError(f"unknown topic kind {kind!r}: expected one of {', '.join(KINDS)}")
    return kind  # type: ignore[return-value]


@dataclass(frozen=True)
class Topic:
    """A concrete topic ``streamprim/<tracker>/<kind>`` (publishable)."""

    tracker: str
    kind: Kind

    def __post_init__(self) -> None:
        validate_tracker_id(self.tracker)
        _check_kind(self.kind)

    def __str__(self) -> str:
        return f"{PREFIX}/{self.tracker}/{self.kind}"

    @classmethod
    def segment(cls, tracker: str) -> Topic:
        return cls(tracker, "segment")

    @classmethod
    def status(cls, tracker: str) -> Topic:
        return cls(tracker, "status")

    @classmethod
    def model(cls, tracker: str) -> Topic:
        return cls(tracker, "model")

    @classmethod
    def angles(cls, tracker: str) -> Topic:
        return cls(tracker, "angles")

    @classmethod
    def parse(cls, topic: str) -> Topic:
        """Parse a received topic string; raises :class:`MessageError` if it is not ours."""
        parts = topic.split("/")
        if len(parts) != 3 or parts[0] != PREFIX:
            raise MessageError(
                f"topic {topic[:80]!r}: expected '{PREFIX}/<tracker>/<kind>' "
                f"with kind one of {', '.join(KINDS)}"
            )
        return cls(parts[1], _check_kind(parts[2]))


@dataclass(frozen=True)
class TopicFilter:
    """A subscription filter: one tracker or every tracker (``+``), one kind."""

    tracker: str  # a tracker id, or "+"
    kind: Kind
    share: str | None = None
    """An MQTT 5 shared-subscription group: the broker hands each message to one member."""

    def __post_init__(self) -> None:
        if self.tracker != "+":
            validate_tracker_id(self.tracker)
        _check_kind(self.kind)
        if self.share is not None:
            try:
                validate_tracker_id(self.share)
            except MessageError:
                raise MessageError(
                    f"invalid share group {self.share!r}: expected a non-empty name "
                    "without '/', '+' or '#'"
                ) from None

    def __str__(self) -> str:
        plain = f"{PREFIX}/{self.tracker}/{self.kind}"
        return plain if self.share is None else f"$share/{self.share}/{plain}"

    @classmethod
    def any(cls, kind: Kind) -> TopicFilter:
        return cls("+", kind)

    def matches(self, topic: Topic) -> bool:
        return topic.kind == self.kind and self.tracker in ("+", topic.tracker)
