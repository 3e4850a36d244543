"""The benchmark suite runs and reports: a smoke run, no timing assertions.

``python -m benchmarks --smoke`` is the quick mode made smaller still (a 2 x 6 corpus, a
few repeats, seconds of streaming): the timings mean nothing, but every benchmark's code
runs end to end, through the real stages, the real peers (tslearn, movement-primitives),
a real Mosquitto and a real MuJoCo, and the report must come out whole. What is checked is
what the figures are made of: every method scored on the same segments, times per call
derived from the timings as stated, the report quoting the results.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from streamprim.cli import main

ROOT = Path(__file__).resolve().parent.parent

# every benchmark the suite must have; the report is keyed by these names
EXPECTED = {
    "fastrak_decode",
    "fastrak_latency",
    "pipeline_stages",
    "pipeline_training",
    "peers_classification",
    "peers_representation",
    "peers_rejection",
    "peers_verdict",
    "service_replay",
    "service_latency",
    "service_detection",
    "service_capacity",
    "service_live",
    "sim_speed",
    "sim_render",
    "sim_tracking",
}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, str]:
    out = tmp_path_factory.mktemp("bench")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--smoke", "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert (out / "results.json").is_file(), proc.stderr[-4000:]
    results = json.loads((out / "results.json").read_text())
    return out, results, proc.stderr + f"\n(exit {proc.returncode})"


@pytest.mark.slow
@pytest.mark.broker
@pytest.mark.render
def test_smoke_run_reports_every_benchmark_without_errors(
    smoke_run: tuple[Path, dict, str],
) -> None:
    out, results, log = smoke_run
    assert results["schema"] == "streamprim.bench/1"
    assert results["mode"] == "smoke"
    names = set(results["benchmarks"])
    assert names >= EXPECTED, f"missing: {sorted(EXPECTED - names)}"
    errors = {k: v["error"] for k, v in results["benchmarks"].items() if "error" in v}
    assert not errors, f"{errors}\n{log[-4000:]}"
    m = results["machine"]
    assert m["cores"] >= 1
    assert m["cpu"]
    assert m["libraries"]["numpy"]
    # the benchmarks ran one after the other within the run the report says it took
    assert f"took {results['elapsed_s']:.1f} s" in (out / "report.md").read_text()
    assert sum(r["elapsed_s"] for r in results["benchmarks"].values()) <= results["elapsed_s"]
    for name, res in results["benchmarks"].items():
        for fig in res.get("figures", []):
            assert (out / fig).is_file(), (name, fig)
            assert (out / fig).stat().st_size > 1000, (name, fig)
    report = (out / "report.md").read_text()
    for name in EXPECTED:
        assert f"## {name}" in report

    # strict JSON (no NaN or Infinity), for tools that read it
    def reject(c: str) -> None:
        raise AssertionError(f"results.json holds {c}")

    json.loads((out / "results.json").read_text(), parse_constant=reject)


@pytest.mark.slow
@pytest.mark.broker
@pytest.mark.render
def test_smoke_run_compares_peers_on_the_same_segments(smoke_run: tuple[Path, dict, str]) -> None:
    _, results, _ = smoke_run
    b = results["benchmarks"]
    pc = b["peers_classification"]
    n = pc["segments"]
    assert n["train"] + n["test"] == n["all"]
    assert n["test"] >= 6  # the 2 x 6 corpus: at least one held-out segment per stimulus
    cls = pc["methods"]
    assert len(cls) == 5
    assert any(k.startswith("tslearn DTW") for k in cls)

    def whole(fraction: float, of: int) -> bool:
        """``fraction`` is a count of ``of`` things (to rounding)."""
        return math.isclose(fraction * of, round(fraction * of), abs_tol=1e-9)

    # every method scored on the same held-out segments: each accuracy is a count of them
    for name, m in cls.items():
        assert whole(m["accuracy"], n["test"]), (name, m["accuracy"], n["test"])
    one = pc["one_subject_trains"]
    assert one["train_segments"] + one["test_segments"] == n["all"]
    for name, m in one["methods"].items():
        assert whole(m["accuracy"], one["test_segments"]), (name, m["accuracy"])
    # streamprim tells the six stimuli apart (chance: 1/6)
    sp = cls["streamprim: nearest primitive (cluster -> majority stimulus)"]
    assert sp["accuracy"] >= 0.5
    # time per call is the median pass over the held-out segments divided by their number
    for name in (
        "streamprim: nearest primitive (cluster -> majority stimulus)",
        "streamprim: nearest stimulus centroid (projection)",
        "scikit-learn PCA + KMeans, per call",
        "scikit-learn PCA + KMeans, whole test set in one call",
    ):
        m = cls[name]
        assert m["us_per_call"] == pytest.approx(m["timing"]["median_s"] / n["test"] * 1e6)
    reps = {r["representation"] for r in b["peers_representation"]["table"]}
    assert {"DCT basis (scipy.fft)", "DMP (movement_primitives)"} <= reps
    assert any(r.startswith("ProMP") for r in reps)
    # every rejection score on the same known and unknown segments: each ROC AUC is a
    # count of (known, unknown) pairs, ties counting half
    rej = b["peers_rejection"]
    pairs = rej["known_test_segments"] * rej["unknown_segments"]
    assert pairs > 0
    for r in rej["table"]:
        assert whole(2 * r["roc_auc"], 2 * pairs), r
        assert rej["auc"][r["score"]] == r["roc_auc"]
    assert rej["auc"]["streamprim: distance to nearest centroid"] >= 0.75
    # the verdict quotes the figures it compares, with the signed difference
    v = b["peers_verdict"]
    assert v["ahead"] or v["not_ahead"]
    best = max(
        sp["accuracy"], cls["streamprim: nearest stimulus centroid (projection)"]["accuracy"]
    )
    dtw = cls["tslearn DTW 1-NN, per call"]["accuracy"]
    (line,) = [
        t for k in ("ahead", "level", "not_ahead") for t in v[k] if t.startswith("accuracy, 75/25")
    ]
    assert f"{best:.3f} - {dtw:.3f} = {best - dtw:+.3f}" in line


def test_bench_command_lists_the_suite(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--list"]) == 0
    listed = set(capsys.readouterr().out.split())
    assert listed >= EXPECTED


def test_bench_command_without_a_source_tree_says_what_is_needed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import streamprim

    # as after a wheel install: the package sits in site-packages, no benchmarks/ beside it
    fake = tmp_path / "site-packages" / "streamprim" / "__init__.py"
    monkeypatch.setattr(streamprim, "__file__", str(fake))
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--quick"]) == 1
    err = capsys.readouterr().err
    assert "source tree" in err
    assert "pip install -e" in err
