"""The IK on real movement: motion capture of real people as FASTRAK recordings.

* ``ik_real``: every clip of the shared real set (``../shared/data/mocap``: 147 Bandai Namco
  BVH files and two CMU ASF/AMC trials) imported as ``streamprim import`` does (seed 0:
  sensors on the skin 1.5-4 cm off the bone on any side, or on the bone axis (``--on-axis``);
  120 Hz cycle, 0.1 cm and 0.15 deg noise, 1 cm shoulder sway), then solved by the live path
  (:func:`streamprim.stages.ik.recording_ik`: self-calibrating on the first 10 s, no truth
  used) twice: with the receivers' orientation as recorded, and with it stripped (positions
  only). Per clip, the RMS error of each angle against the truth (hr only where the true
  elbow is bent > 20 deg) and of the elbow position, and the share of frames on the wrong
  elbow branch (er < -10 deg where the truth is > 10 deg), all from
  :func:`streamprim.mocap.truth.compare_to_truth` (what ``streamprim angles --truth``
  prints). The table: medians over the clips that calibrated, clips with more than 1 % of
  frames on the wrong branch, the share of clips of 3 s or more that calibrated on their
  own, and the worst clip of each column.

Sizes: smoke 3 clips, quick one take of each Bandai content and style (49) and the CMU
trials, full all 149. Not a timing benchmark: it measures whatever IK is current.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import ROOT, begin, pick

MOCAP = ROOT.parent / "shared" / "data" / "mocap"
WRONG_BRANCH_CLIP = 0.01
"""A clip counts as on the wrong branch when more than this share of its flexed frames is."""
LONG_S = 3.0
COLUMNS = ("sfe", "saa", "hr", "er", "elbow_cm")


def clip_files(which: str) -> list[Path]:
    """The shared clips for a size (BVH files, and the CMU AMC files whose ASF lies beside)."""
    if not MOCAP.is_dir():
        raise FileNotFoundError(
            f"the shared motion capture is not at {MOCAP} (it lives in ../shared beside the "
            "checkout)"
        )
    bvh = sorted((MOCAP / "bandai-namco-2").glob("*.bvh"))
    amc = sorted((MOCAP / "cmu").glob("*.amc"))
    if which == "smoke":
        return [bvh[0], bvh[len(bvh) // 2], *amc[-1:]]
    if which == "quick":
        return [p for p in bvh if p.stem.endswith("_002")] + amc
    return bvh + amc


def _strip(rec: Any) -> Any:
    from streamprim.recordings import Recording

    return Recording(t=rec.t, station=rec.station, xyz=rec.xyz, metadata=dict(rec.metadata))


def _score(rec: Any, truth: Any) -> dict[str, Any]:
    from streamprim.errors import StreamprimError
    from streamprim.mocap.truth import compare_to_truth, elbow_in_transmitter
    from streamprim.stages.ik import recording_ik

    t0 = time.perf_counter()
    try:
        out, used = recording_ik(rec)
    except StreamprimError as exc:
        return {"calibrated": False, "why": str(exc)[:300], "solve_s": time.perf_counter() - t0}
    _, elbow, _ = out.joints(used)
    res = compare_to_truth(out.t, out.angles, truth, elbow_in_transmitter(elbow, used))
    res["calibrated"] = True
    res["calibration_s"] = used.duration_s
    res["solve_s"] = time.perf_counter() - t0
    return res


def _summarise(rows: list[dict[str, Any]], label: str) -> tuple[dict[str, Any], dict[str, Any]]:
    ok = [r for r in rows if r["calibrated"]]
    line: dict[str, Any] = {"case": label, "clips": len(rows), "calibrated": len(ok)}
    worst: dict[str, Any] = {"case": label}
    for c in COLUMNS:
        vals = [(r[c], r["clip"]) for r in ok if r.get(c) is not None]
        line[c] = float(np.median([v for v, _ in vals])) if vals else None
        if vals:
            v, name = max(vals)
            worst[c] = f"{v:.1f} {name}"
    wrong = [r for r in ok if r["wrong_branch"] > WRONG_BRANCH_CLIP]
    line["wrong_branch_clips"] = len(wrong)
    long_rows = [r for r in rows if r["duration_s"] >= LONG_S]
    line["long_clips"] = len(long_rows)
    line["long_calibrated_share"] = (
        sum(r["calibrated"] for r in long_rows) / len(long_rows) if long_rows else None
    )
    if wrong:
        w = max(wrong, key=lambda r: r["wrong_branch"])
        worst["wrong_branch"] = f"{100 * w['wrong_branch']:.0f} % {w['clip']}"
    return line, worst


def bench_ik_real(quick: bool, out: Path) -> dict[str, Any]:
    from streamprim.mocap.importer import ImportOptions, import_clip, load_clips
    from streamprim.mocap.truth import Truth

    size = begin(quick)
    t0 = time.perf_counter()
    if not MOCAP.is_dir() and os.environ.get("CI", "").strip().lower() in ("", "0", "false"):
        return {"skipped": True, "summary": f"Skipped: no shared motion capture at {MOCAP}."}
    clips = load_clips(clip_files(size))
    load_s = time.perf_counter() - t0
    per_case: dict[str, list[dict[str, Any]]] = {}
    import_s = 0.0
    for name, clip in clips:
        for placement, on_axis in (("skin", False), ("on-axis", True)):
            t1 = time.perf_counter()
            it = import_clip(clip, name, ImportOptions(on_axis=on_axis))
            import_s += time.perf_counter() - t1
            truth = Truth(
                it.truth_t, it.truth_angles, it.truth_shoulder, it.truth_elbow, it.truth_wrist
            )
            dur = float(it.truth_t[-1] - it.truth_t[0])
            for orient, rec in (
                ("with orientation", it.recording),
                ("positions only", _strip(it.recording)),
            ):
                row = {"clip": name, "duration_s": dur, **_score(rec, truth)}
                per_case.setdefault(f"{placement}, {orient}", []).append(row)
    table, worst = [], []
    for label, rows in per_case.items():
        line, w = _summarise(rows, label)
        table.append(line)
        worst.append(w)
    elapsed = time.perf_counter() - t0
    res: dict[str, Any] = {
        "size": size,
        "clips": len(clips),
        "read_s": load_s,
        "import_s": import_s,
        "table": table,
        "worst": worst,
        "per_clip": per_case,
        "elapsed_eval_s": elapsed,
    }
    first = table[0]

    def f(v: Any) -> str:
        return "n/a" if v is None else f"{v:.1f}"

    res["summary"] = (
        f"{len(clips)} real clips ({pick('smoke', 'quick', 'full')} set), each imported with "
        "sensors on the skin and on the bone axis and solved with and without the receivers' "
        "orientation by the live path (self-calibrating). Medians over the calibrated clips "
        "of per-clip RMS (deg; hr where the true elbow is bent > 20 deg; elbow position cm). "
        f"Skin, with orientation: sfe {f(first['sfe'])}, saa {f(first['saa'])}, hr "
        f"{f(first['hr'])}, er {f(first['er'])}, elbow {f(first['elbow_cm'])} cm; worst "
        + ", ".join(f"{k} {v}" for k, v in worst[0].items() if k != "case")
        + ". Reading "
        f"the files took {load_s:.1f} s, importing them {import_s:.1f} s; the whole run "
        f"{elapsed:.0f} s."
    )
    return res


BENCHMARKS = {"ik_real": bench_ik_real}
