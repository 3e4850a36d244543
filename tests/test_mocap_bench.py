"""The ``ik_real`` benchmark runs end to end on a few real clips (``--smoke`` size).

The figures depend on the IK of the day; what is checked is that the benchmark imports the
clips with both placements, solves them with and without orientation through the live
path, and that its table holds what it says (medians of the per-clip figures it lists).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import MOCAP, require_shared


@pytest.mark.slow
def test_ik_real_smoke(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    require_shared(MOCAP)
    monkeypatch.setenv("STREAMPRIM_BENCH_MODE", "smoke")
    from benchmarks.bench_ik_real import COLUMNS, bench_ik_real

    res = bench_ik_real(True, tmp_path)
    assert res["clips"] == 3
    cases = [row["case"] for row in res["table"]]
    assert cases == [
        "skin, with orientation",
        "skin, positions only",
        "on-axis, with orientation",
        "on-axis, positions only",
    ]
    for row in res["table"]:
        rows = res["per_clip"][row["case"]]
        assert row["clips"] == len(rows) == 3
        ok = [r for r in rows if r["calibrated"]]
        assert row["calibrated"] == len(ok)
        for c in COLUMNS:
            vals = [r[c] for r in ok if r[c] is not None]
            if vals:
                assert row[c] == pytest.approx(float(np.median(vals)))
                assert 0.0 <= row[c] < 90.0
        long_rows = [r for r in rows if r["duration_s"] >= 3.0]
        assert row["long_clips"] == len(long_rows)
        assert row["wrong_branch_clips"] == sum(r["wrong_branch"] > 0.01 for r in ok)
    assert "Skin, with orientation" in res["summary"]
