"""Hostile MQTT payloads: bounded parsing, the validator's bounds, tracker ids.

Anything read from the broker comes from whoever can publish there: every payload is
parsed with a bounded size and depth (rejected before it is decoded), then validated
against the schema's bounds. The validator and the JSON Schema agree on every case here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from streamprim.errors import MessageError
from streamprim.messages import (
    MAX_PAYLOAD_BYTES,
    TRACKER_ID_MAX,
    SegmentMessage,
    parse_payload,
    validate_tracker_id,
)

SCHEMA = json.loads(
    (Path(__file__).parents[1] / "docs" / "schema" / "segment.schema.json").read_text()
)


def _valid() -> dict[str, Any]:
    return SegmentMessage(
        tracker="arm1",
        seq=3,
        t_start=1.0,
        t_end=2.5,
        cluster=7,
        distance=12.5,
        known=True,
        coefficients=(1.0, -2.0, 3.5),
        reconstruction_rms_deg=4.2,
        model="sp-0123456789ab",
        segmenter="seg2",
        published_at=1.7e9,
        n_samples=46,
        fs_hz=30.0,
        start_angles=(1.0, 2.0, 3.0, 4.0),
        end_angles=(4.0, 3.0, 2.0, 1.0),
        source="/dev/fastrak",
        detected_at=1.7e9,
    ).to_dict()


# ------------------------------------------------------------------- bounded parsing


@pytest.mark.parametrize("opener", ["[", '{"a":'])
def test_deep_nesting_is_refused_before_decoding(opener: str) -> None:
    payload = (opener * 100_000).encode()
    with pytest.raises(MessageError, match="nested deeper than"):
        parse_payload(payload[:MAX_PAYLOAD_BYTES])


def test_a_hundred_thousand_brackets_as_a_segment_is_a_message_error() -> None:
    with pytest.raises(MessageError):
        SegmentMessage.from_json(b"[" * 100_000)


def test_oversized_payload_is_refused_by_its_length() -> None:
    big = json.dumps({"state": "online", "pad": "x" * MAX_PAYLOAD_BYTES}).encode()
    with pytest.raises(MessageError, match="bytes, more than"):
        parse_payload(big)


def test_brackets_inside_strings_do_not_count_as_depth() -> None:
    obj = parse_payload(json.dumps({"s": "[" * 10_000 + '\\"{'}).encode())
    assert obj["s"].startswith("[[[")


@pytest.mark.parametrize(
    "payload",
    [b"NaN", b'{"a": Infinity}', b'{"a": -Infinity}', b"\xff\xfe", b"{", b"[1,]", b""],
)
def test_not_json_or_non_standard_constants(payload: bytes) -> None:
    with pytest.raises(MessageError):
        parse_payload(payload)


def test_a_huge_integer_literal_is_a_message_error() -> None:
    with pytest.raises(MessageError):
        parse_payload(b'{"seq": ' + b"9" * 50_000 + b"}")


def test_parse_payload_wants_an_object() -> None:
    with pytest.raises(MessageError, match="JSON object"):
        parse_payload(b"[1, 2]")
    assert parse_payload(b'{"state": "online"}') == {"state": "online"}


# ------------------------------------------------------------ the validator's bounds

BAD: list[tuple[str, Any, str]] = [
    ("n_samples", 1_000_000_000, "n_samples"),
    ("n_samples", 0, "n_samples"),
    ("n_samples", 1, "n_samples"),
    ("fs_hz", 0, "fs_hz"),
    ("fs_hz", -30.0, "fs_hz"),
    ("fs_hz", 1e9, "fs_hz"),
    ("seq", 10**30, "seq"),
    ("seq", 1e30, "seq"),
    ("cluster", 10**30, "cluster"),
    ("t_start", -1e300, "t_start"),
    ("t_end", 1e300, "t_end"),
    ("coefficients", [1.0] * 100_000, "coefficients"),
    ("coefficients", [1e300, 1.0], "coefficients"),
    ("distance", 1e300, "distance"),
    ("reconstruction_rms_deg", 1e300, "reconstruction_rms_deg"),
    ("start_angles", [1e300, 0.0, 0.0, 0.0], "start_angles"),
    ("model", "m" * 10_000, "model"),
    ("source", "s" * 100_000, "source"),
    ("published_at", 1e300, "published_at"),
    ("tracker", "a" * 70_000, "tracker"),
    ("tracker", "arm\n1", "tracker"),
]


@pytest.mark.parametrize(("field", "value", "needle"), BAD)
def test_out_of_bounds_fields_are_refused_by_validator_and_schema(
    field: str, value: Any, needle: str
) -> None:
    d = _valid()
    d[field] = value
    with pytest.raises(MessageError, match=needle):
        SegmentMessage.from_dict(d)
    # the JSON Schema says the same (what other consumers validate against)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(json.loads(json.dumps(d)), SCHEMA)


def test_a_segment_longer_than_the_maximum_is_refused() -> None:
    d = _valid()
    d["t_end"] = d["t_start"] + 1e7
    d["duration_s"] = 1e7
    with pytest.raises(MessageError, match="duration"):
        SegmentMessage.from_dict(d)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(d, SCHEMA)


def test_n_samples_must_fit_the_duration_and_rate() -> None:
    # 1.5 s at 30 Hz is 46 samples; a message claiming 40,000 is refused (what the mirror
    # would otherwise allocate and play)
    d = _valid()
    d["n_samples"] = 40_000
    with pytest.raises(MessageError, match="n_samples"):
        SegmentMessage.from_dict(d)


def test_every_valid_message_stays_valid() -> None:
    d = _valid()
    jsonschema.validate(d, SCHEMA)
    assert SegmentMessage.from_dict(d).to_dict() == d
    # the extremes a real stream can produce: a long segment at a high rate, a large seq,
    # Unix-time device clocks, a model with many components
    d.update(
        seq=2**40,
        t_start=1.7e9,
        t_end=1.7e9 + 60.0,
        n_samples=60 * 1000 + 1,
        fs_hz=1000.0,
        coefficients=[123.4] * 400,
        duration_s=60.0,
    )
    jsonschema.validate(d, SCHEMA)
    assert SegmentMessage.from_dict(d).n_samples == 60_001


# -------------------------------------------------------------------------- tracker ids


@pytest.mark.parametrize(
    "bad",
    ["", "a/b", "+", "x#", "arm\n1", "arm\r", "a\x00b", "tab\there", "\x7f", "a\u0085b",
     "a" * (TRACKER_ID_MAX + 1), "a" * 70_000, "\ud800"],
)  # fmt: skip
def test_tracker_id_rule(bad: str) -> None:
    with pytest.raises(MessageError, match="invalid tracker id"):
        validate_tracker_id(bad)


def test_tracker_id_error_does_not_echo_a_huge_id() -> None:
    with pytest.raises(MessageError) as info:
        validate_tracker_id("a" * 70_000)
    assert len(str(info.value)) < 300
    assert str(TRACKER_ID_MAX) in str(info.value)


def test_tracker_ids_that_stay_valid() -> None:
    for ok in ("arm1", "lab-1_arm", "a" * TRACKER_ID_MAX, "bras-gauche", "arm.2", "ärm"):
        assert validate_tracker_id(ok) == ok


# ------------------------------------------------------------- schema and code in step


def test_the_schema_states_the_validators_bounds() -> None:
    from streamprim import messages as m

    p = SCHEMA["properties"]
    assert p["seq"]["maximum"] == m.MAX_SEQ
    assert p["cluster"]["maximum"] == m.MAX_CLUSTER
    assert p["duration_s"]["maximum"] == m.MAX_DURATION_S
    assert p["n_samples"] == {**p["n_samples"], "minimum": 2, "maximum": m.MAX_N_SAMPLES}
    assert p["fs_hz"]["maximum"] == m.MAX_FS_HZ
    assert p["coefficients"]["maxItems"] == m.MAX_COEFFICIENTS
    assert p["coefficients"]["items"]["maximum"] == m.MAX_COEFFICIENT
    assert p["distance"]["maximum"] == p["reconstruction_rms_deg"]["maximum"] == m.MAX_DISTANCE
    assert p["start_angles"]["items"]["maximum"] == m.MAX_ANGLE_DEG
    assert p["tracker"]["maxLength"] == TRACKER_ID_MAX
    assert p["model"]["maxLength"] == m.MAX_MODEL_ID
    assert p["source"]["maxLength"] == m.MAX_SOURCE
    for k in ("t_start", "t_end", "published_at", "detected_at"):
        assert p[k]["maximum"] == -p[k]["minimum"] == m.MAX_TIME_S


# --------------------------------------------------------------------- property based


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5)
    ),
    max_leaves=40,
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_any_bytes_are_a_message_error_or_an_object(payload: bytes) -> None:
    try:
        obj = parse_payload(payload)
    except MessageError:
        return
    assert isinstance(obj, dict)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(_valid())), _JSON, max_size=8))
def test_any_mutation_of_a_segment_is_valid_or_a_message_error(changes: dict[str, Any]) -> None:
    d = {**_valid(), **changes}
    try:
        msg = SegmentMessage.from_dict(d)
    except MessageError:
        return
    # what the validator lets through, the schema accepts, and it round-trips
    out = json.loads(msg.to_json())
    jsonschema.validate(out, SCHEMA)
    assert SegmentMessage.from_dict(out) == msg


def test_a_damaged_spool_line_is_skipped_not_fatal(tmp_path: Path) -> None:
    """A spool line torn by a crash, or garbage of any size, is skipped; the rest delivered."""
    from streamprim.publish.spool import Spool

    good = [SegmentMessage.from_dict({**_valid(), "seq": i}) for i in range(2)]
    lines = [
        good[0].to_json().encode(),
        b"[" * 100_000,
        b'{"schema": "streamprim.segment/1", "pad": "' + b"x" * (MAX_PAYLOAD_BYTES + 10) + b'"}',
        good[1].to_json().encode(),
    ]
    (tmp_path / "arm1.spool.jsonl").write_bytes(b"\n".join(lines) + b"\n")
    got = Spool(tmp_path, "arm1").read(100)
    assert [m.seq for _, m in got] == [0, 1]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[serial]\nbaud = inf\n", "serial.baud: expected an integer, got inf"),
        ("[serial]\nbaud = nan\n", "serial.baud: expected an integer"),
        ("[broker]\nkeepalive_s = 1e400\n", "broker.keepalive_s: expected an integer"),
        ("[publish]\nqueue_size = -inf\n", "publish.queue_size: expected an integer"),
        ("model = " + "[" * 50_000 + "\n", "nested too deeply"),
    ],
)
def test_config_files_that_overflow_are_config_errors(
    text: str, needle: str, tmp_path: Path
) -> None:
    from streamprim.errors import ConfigError
    from streamprim.service.config import resolve

    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[")):
        resolve({}, {}, path)


def test_the_subscribers_memory_of_seen_segments_is_bounded() -> None:
    """A stranger publishing segments of a million tracker ids and seqs."""
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.subscriber import DEDUP_PER_TRACKER, DEDUP_TRACKERS, Subscriber

    sub = Subscriber(BrokerSettings())
    base = _valid()
    for i in range(3 * DEDUP_TRACKERS):
        tid = f"t{i}"
        payload = json.dumps({**base, "tracker": tid, "seq": i}).encode()
        assert sub.decode(f"streamprim/{tid}/segment", payload, False) is not None
    for seq in range(2 * DEDUP_PER_TRACKER):
        payload = json.dumps({**base, "seq": seq}).encode()
        sub.decode("streamprim/arm1/segment", payload, False)
    assert len(sub._seen) <= DEDUP_TRACKERS
    assert all(len(s) <= DEDUP_PER_TRACKER for s in sub._seen.values())
    # a recent copy is still recognised
    again = json.dumps({**base, "seq": 2 * DEDUP_PER_TRACKER - 1}).encode()
    assert sub.decode("streamprim/arm1/segment", again, False) is None
    assert sub.duplicates == 1


def _true_depth(obj: Any) -> int:
    if isinstance(obj, list):
        return 1 + max((_true_depth(x) for x in obj), default=0)
    if isinstance(obj, dict):
        return 1 + max((_true_depth(x) for x in obj.values()), default=0)
    return 0


_TRICKY_TEXT = st.text(alphabet='[]{}"\\ax\n', max_size=12)
_NESTED = st.recursive(
    st.none() | st.integers() | _TRICKY_TEXT,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_TRICKY_TEXT, inner, max_size=3),
    max_leaves=60,
)


@settings(max_examples=300, deadline=None)
@given(_NESTED, st.integers(min_value=0, max_value=8))
def test_the_depth_check_counts_nesting_not_brackets_in_strings(obj: Any, limit: int) -> None:
    from streamprim.messages import _depth_exceeds

    for text in (json.dumps(obj), json.dumps(obj, ensure_ascii=False, indent=1)):
        assert _depth_exceeds(text.encode(), limit) == (_true_depth(obj) > limit)


def test_escaped_quotes_and_backslashes_do_not_hide_depth() -> None:
    from streamprim.messages import _depth_exceeds

    deep = '["\\\\", ' * 17 + "1" + "]" * 17  # each level opens after a string ending in \\
    assert json.loads(deep)
    assert _depth_exceeds(deep.encode(), 16)
    shallow = json.dumps({"s": '\\"[[[[' * 5000})
    assert not _depth_exceeds(shallow.encode(), 16)
    assert parse_payload(shallow)["s"].startswith('\\"[[[[')
