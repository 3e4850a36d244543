"""The compiled CSV pass: the same doubles as float() and np.loadtxt, or it gives up."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim.csvscan import scan_rows
from streamprim.recordings import parse_recording


def bits(a: np.ndarray) -> list[int]:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64).ravel().tolist()


def expect_same(lines: list[str], ncols: int) -> None:
    got = scan_rows(("\n".join(lines) + "\n").encode(), ncols)
    assert got is not None, lines
    want = [float(v) for line in lines for v in line.split(",")]
    assert bits(got) == bits(np.array(want)), lines
    ref = np.loadtxt(lines, delimiter=",", ndmin=2, comments=None)
    assert bits(got) == bits(ref)


formats = st.sampled_from(["r", "%.1f", "%.4f", "%.9f", "%.17f", "%.3e", "%.16e", "%.17g"])
finite = st.floats(allow_nan=False, allow_infinity=False)


def render(x: float, fmt: str) -> str:
    return repr(x) if fmt == "r" else fmt % x


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(finite, formats), min_size=1, max_size=40))
def test_any_double_in_any_usual_format_reads_as_float_does(vals: list[tuple[float, str]]) -> None:
    texts = [render(x, f) for x, f in vals]
    expect_same([",".join(texts)], len(texts))


def decimal(m: int, k: int, neg: bool = False) -> str:
    """``m / 10**k`` written out: ``k`` digits after the point."""
    digits = str(m).rjust(k + 1, "0")
    return ("-" if neg else "") + digits[: len(digits) - k] + ("." + digits[-k:] if k else "")


@settings(max_examples=300, deadline=None)
@given(
    st.integers(min_value=0, max_value=10**19 - 1),
    st.integers(min_value=0, max_value=25),
    st.booleans(),
)
def test_long_mantissas_round_correctly(m: int, k: int, neg: bool) -> None:
    expect_same([decimal(m, k, neg)], 1)


def test_many_long_mantissas_round_correctly() -> None:
    # 16 to 19 significant digits, the long-division path (repr writes times with 17):
    # arbitrary digits, unlike repr's, often lie just past a halfway point between doubles
    rng = np.random.default_rng(7)
    ms = rng.integers(2**53, 9 * 10**18, size=20_000, dtype=np.int64).tolist()
    ks = rng.integers(1, 23, size=20_000).tolist()
    expect_same([decimal(m, k) for m, k in zip(ms, ks, strict=True)], 1)


@pytest.mark.parametrize(
    "text",
    [
        "0",
        "-0",
        "-0.0",
        "1.",
        ".5",
        "0.1",
        "9007199254740992",  # 2**53
        "9007199254740993",  # halfway: to even, 2**53
        "9007199254740995",  # halfway: to even, 2**53 + 4
        "9007199254740993.5",
        "0.016666666666666666",
        "599.99166666666667",
        "123456789012345678",
        "9223372036854775807",
        "99999999999999999999999",  # more digits than 64 bits hold
        "1e22",
        "1e23",
        "1E-22",
        "1.5e-300",
        "4.9406564584124654e-324",  # the smallest subnormal
        "1.7976931348623157e308",
        "2.5e+3",
        "0.000000000000000000000000001",
    ],
)
def test_edge_cases(text: str) -> None:
    expect_same([text, "-" + text.lstrip("-")], 1)


def test_rows_and_line_endings() -> None:
    got = scan_rows(b"0.5,1,2\r\n1.5,2,-3\n2.5,3,4", 3)
    assert got is not None
    assert got.tolist() == [[0.5, 1, 2], [1.5, 2, -3], [2.5, 3, 4]]


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"1,2\n\n3,4\n",  # a blank line
        b"1,2\n3\n",  # a field missing
        b"1,2,3\n",  # one too many
        b"1, 2\n",  # a space
        b"+1,2\n",
        b"nan,2\n",
        b"inf,2\n",
        b"1e,2\n",
        b"-,2\n",
        b".,2\n",
        b"1,,2\n",
        b"1,2\r3,4\n",  # a lone carriage return
        b"1,2 # note\n",
        b"1_0,2\n",
    ],
)
def test_gives_up_on_anything_else(data: bytes) -> None:
    assert scan_rows(data, 2) is None


BODY = (
    "# units=mm\n# subject=s07\nt,station,x,y,z\n"
    "0.0,1,10.5,4.5,150.0\n0.008333333333333333,2,20.1,3.5,430.0\n"
    "0.016666666666666666,1,10.6,4.4,151.0\n0.025,2,20.2,3.6,431.0\n"
)


def test_the_fast_and_the_general_path_read_the_same_recording() -> None:
    fast = parse_recording(BODY)
    # a blank line and a comment among the data send the reader down the general path
    lines = BODY.splitlines()
    general = parse_recording("\n".join([*lines[:4], "", "# a note", *lines[4:]]) + "\n")
    for a, b in ((fast.t, general.t), (fast.station, general.station), (fast.xyz, general.xyz)):
        assert np.array_equal(a, b)
    assert fast.metadata == general.metadata
    assert fast.metadata["subject"] == "s07"
    assert math.isclose(float(fast.xyz[0, 2]), 15.0)  # mm -> cm


def test_line_numbers_on_the_fast_path() -> None:
    from streamprim.errors import RecordingError

    bad = BODY.replace("0.025,2", "0.001,2")  # time goes backwards on file line 7
    with pytest.raises(RecordingError, match="line 7") as ei:
        parse_recording(bad, source="s07.csv")
    assert "s07.csv" in str(ei.value)
    assert "backwards" in str(ei.value)


def test_more_long_numbers_than_lines_read_the_same() -> None:
    # more tokens that need float() than there are lines: the scan makes room for them
    lines = [f"{i / 30!r},1,1e-30,2.5e-31,-7e+40" for i in range(40)]
    expect_same(lines, 5)
    rec = parse_recording("t,station,x,y,z\n" + "\n".join(lines) + "\n", position_limit_cm=math.inf)
    assert rec.xyz[0].tolist() == [1e-30, 2.5e-31, -7e40]
