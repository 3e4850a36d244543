"""The standing fuzz suite: every parser a stranger can feed, property-based, bounded time.

Each case must end in a parse whose every value passes the oracle, or in one of the
project's errors (StreamprimError, FastrakError): never another exception (a traceback for
the user), never a hang (an alarm interrupts a case after a few seconds), never a wrong
value that passes. The cases and oracles are those of ``python -m benchmarks --only fuzz``
(benchmarks/bench_fuzz.py), which runs many more of them; here hypothesis draws the seeds
and the raw inputs and shrinks what fails.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks import bench_fuzz as fz

FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
SEEDS = st.integers(0, 2**63 - 1)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@pytest.fixture(autouse=True)
def _quiet() -> Iterator[None]:
    # --skip-bad warns once per file read; thousands of cases need no log
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def _holds(target: str, case: Any) -> None:
    outcome, detail = fz.classify(fz.targets()[target], case)
    assert outcome in ("ok", "refused"), f"{outcome}: {detail}"


# -------------------------------------------------------------------------------------
# the FASTRAK decoder


@pytest.mark.parametrize("fmt", ["ascii", "binary"])
@FUZZ
@given(seed=SEEDS)
def test_fuzz_decoder_on_mutated_streams(fmt: str, seed: int) -> None:
    target = fz.targets()[f"decoder_{fmt}"]
    _holds(target.name, target.make(np.random.default_rng(seed)))


@pytest.mark.parametrize(
    ("fmt", "ol"), [("ascii", "2,4,1"), ("ascii", fz.REAL_LIST), ("binary", "2,11,0")]
)
@FUZZ
@given(data=st.binary(max_size=3000), seed=SEEDS)
def test_fuzz_decoder_on_any_bytes(fmt: str, ol: str, data: bytes, seed: int) -> None:
    _holds(f"decoder_{fmt}", (data, ol, seed))


@FUZZ
@given(
    junk=st.lists(
        st.sampled_from([b"01 ", b"02A", b"0", b"1", b" ", b"2 X", b"\r\n", b"-0.00"]), max_size=400
    ),
    seed=SEEDS,
)
def test_fuzz_decoder_on_false_headers(junk: list[bytes], seed: int) -> None:
    # the resync's worst inputs: headers everywhere, records nowhere
    _holds("decoder_ascii", (b"".join(junk), fz.REAL_LIST, seed))


# -------------------------------------------------------------------------------------
# captures and CSV recordings


@FUZZ
@given(seed=SEEDS)
def test_fuzz_capture_files(seed: int) -> None:
    target = fz.targets()["capture"]
    _holds("capture", target.make(np.random.default_rng(seed)))


@FUZZ
@given(
    settings_=st.dictionaries(
        st.sampled_from(["baud", "format", "units", "stations", "output_lists", "clock"]),
        json_values,
        max_size=3,
    ),
    seed=SEEDS,
)
def test_fuzz_capture_header_values(settings_: dict[str, Any], seed: int) -> None:
    meta, chunks = fz.capture_seed(np.random.default_rng(seed))
    meta.update(settings_)
    _holds("capture", fz.capture_bytes(json.dumps(meta).encode(), chunks))


@FUZZ
@given(data=st.binary(max_size=2000))
def test_fuzz_capture_any_bytes(data: bytes) -> None:
    from fastrak.capture import MAGIC

    _holds("capture", data)
    _holds("capture", MAGIC + data)


@FUZZ
@given(seed=SEEDS)
def test_fuzz_csv_recordings(seed: int) -> None:
    target = fz.targets()["csv"]
    _holds("csv", target.make(np.random.default_rng(seed)))


@FUZZ
@given(
    text=st.text(
        alphabet=st.sampled_from(list("0123456789.,-+e#= \nstationxyzunicmq\r")), max_size=600
    ),
    skip=st.booleans(),
)
def test_fuzz_csv_text(text: str, skip: bool) -> None:
    _holds("csv", (("t,station,x,y,z\n" + text).encode(), skip))


# -------------------------------------------------------------------------------------
# the files and messages of the other parts (only called here)


@FUZZ
@given(seed=SEEDS)
def test_fuzz_segment_messages(seed: int) -> None:
    target = fz.targets()["message"]
    _holds("message", target.make(np.random.default_rng(seed)))


@FUZZ
@given(key=st.sampled_from(sorted(fz.message_seed())), value=json_values)
def test_fuzz_segment_message_fields(key: str, value: Any) -> None:
    from streamprim.messages import SCHEMA

    d = {**fz.message_seed(), "schema": SCHEMA, key: value}
    _holds("message", json.dumps(d).encode())


@FUZZ
@given(seed=SEEDS)
def test_fuzz_config_files(seed: int) -> None:
    _holds("config", fz.targets()["config"].make(np.random.default_rng(seed)))


def test_config_file_that_is_not_utf8_is_a_config_error() -> None:
    from streamprim.errors import ConfigError

    with pytest.raises(ConfigError, match="not UTF-8 text"):
        fz.config_run(b'model = "default"\n# \xff\xfe\n')


@FUZZ
@given(seed=SEEDS)
def test_fuzz_model_files(seed: int) -> None:
    raw = fz.targets()["model"].make(np.random.default_rng(seed))
    outcome, detail = fz.classify(fz.targets()["model"], raw)
    if detail.startswith("TokenError"):  # the known failure below
        return
    assert outcome in ("ok", "refused"), f"{outcome}: {detail}"


def test_model_file_with_a_damaged_array_header_is_a_model_error() -> None:
    import io
    import zipfile

    members = fz._model_seed()
    name = "mean.npy"
    head = members[name]
    members[name] = head[:10] + b"(((" + head[13:]
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    outcome, detail = fz.classify(fz.targets()["model"], out.getvalue())
    assert outcome in ("ok", "refused"), detail
