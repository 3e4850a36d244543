"""The segment message: the contract every subscriber relies on."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from streamprim.errors import MessageError
from streamprim.messages import SegmentMessage, validate_tracker_id

SCHEMA = json.loads(
    (Path(__file__).parents[1] / "docs" / "schema" / "segment.schema.json").read_text()
)


def _msg(**kw: object) -> SegmentMessage:
    base: dict[str, object] = {
        "tracker": "arm1",
        "seq": 3,
        "t_start": 1.0,
        "t_end": 2.5,
        "cluster": 7,
        "distance": 12.5,
        "known": True,
        "coefficients": (1.0, -2.0, 3.5),
        "reconstruction_rms_deg": 4.2,
        "model": "abc123",
        "segmenter": "seg2",
    }
    base.update(kw)
    return SegmentMessage(**base)  # type: ignore[arg-type]


def test_round_trip_and_schema() -> None:
    m = _msg(
        published_at=1.7e9,
        n_samples=45,
        fs_hz=30.0,
        start_angles=(1, 2, 3, 4),
        end_angles=(4, 3, 2, 1),
    )
    d = json.loads(m.to_json())
    jsonschema.validate(d, SCHEMA)
    assert d["duration_s"] == pytest.approx(1.5)
    assert SegmentMessage.from_dict(d) == SegmentMessage.from_dict(
        json.loads(SegmentMessage.from_dict(d).to_json())
    )
    assert SegmentMessage.from_json(m.to_json()).coefficients == (1.0, -2.0, 3.5)


def test_the_json_object_s_fields_order_and_nulls() -> None:
    # what subscribers parse: schema first, duration last, vectors as JSON arrays of numbers
    # (numpy floats too), unset optional fields left out but published_at always present
    import numpy as np

    m = _msg(coefficients=(np.float64(1.5), 2.0), start_angles=(1, 2, 3, 4), source="/dev/x")
    d = m.to_dict()
    assert list(d) == [
        "schema", "tracker", "seq", "t_start", "t_end", "cluster", "distance", "known",
        "coefficients", "reconstruction_rms_deg", "model", "segmenter", "published_at",
        "start_angles", "source", "duration_s",
    ]  # fmt: skip
    assert d["published_at"] is None
    assert d["duration_s"] == 1.5
    assert d["coefficients"] == [1.5, 2.0]
    assert type(d["coefficients"][0]) is float
    assert d["start_angles"] == [1.0, 2.0, 3.0, 4.0]
    assert type(d["start_angles"][0]) is float
    text = m.to_json()
    assert text.startswith('{"schema":"streamprim.segment/1","tracker":"arm1",')
    assert '"published_at":null' in text
    assert text.endswith('"duration_s":1.5}')
    jsonschema.validate(json.loads(text), SCHEMA)


def test_shipped_schema_equals_docs_schema() -> None:
    shipped = Path(__file__).parents[1] / "streamprim" / "schema" / "segment.schema.json"
    assert json.loads(shipped.read_text()) == SCHEMA


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("schema", "other/1", "schema"),
        ("seq", -1, "seq"),
        ("known", "yes", "known"),
        ("coefficients", [], "coefficients"),
        ("coefficients", [1, "x"], "coefficients"),
        ("t_end", 0.5, "t_end"),
        ("tracker", "a/b", "tracker"),
        ("segmenter", "seg9", "segmenter"),
    ],
)
def test_bad_messages_name_the_field(field: str, value: object, needle: str) -> None:
    d = _msg().to_dict()
    d[field] = value
    with pytest.raises(MessageError, match=needle):
        SegmentMessage.from_dict(d)


def test_not_json() -> None:
    with pytest.raises(MessageError, match="not valid JSON"):
        SegmentMessage.from_json(b"\xff{")


@pytest.mark.parametrize("bad", ["", "a/b", "+", "x#"])
def test_tracker_ids(bad: str) -> None:
    with pytest.raises(MessageError):
        validate_tracker_id(bad)
    assert validate_tracker_id("lab-1_arm") == "lab-1_arm"
