"""Tracking figures on the synthetic corpus: how well the servo executes reconstructed segments.

:func:`corpus_tracking` runs what ``streamprim simulate`` runs on corpus recordings
(IK, causal filter, the model's segmenter and classifier, reconstruction from the
coefficients, PD servo) under several controller configurations and pools the errors:

* ``tracking``: simulated vs desired over every executed step (holds included);
* ``tracking_in_segments``: the same inside segments only;
* ``reconstruction``: desired vs recorded (the filtered IK angles), inside segments.

Pooled RMS is the square root of the mean squared error over all steps of all items.
The figures in ``docs/simulation.md`` come from here (``python -m benchmarks --only
sim_tracking``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from streamprim import JOINTS
from streamprim.sim.execute import simulate_angles
from streamprim.sim.servo import ServoConfig
from streamprim.sim.simulator import ArmSimulator

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel

CONFIGURATIONS: dict[str, dict[str, Any]] = {
    "default (gravity compensation, no blend)": {"gravity_compensation": True, "blend_s": 0.0},
    "no gravity compensation (the paper's servo alone)": {
        "gravity_compensation": False,
        "blend_s": 0.0,
    },
    "gravity compensation, blend 0.1 s": {"gravity_compensation": True, "blend_s": 0.1},
    "gravity compensation, gains x 0.25": {
        "gravity_compensation": True,
        "blend_s": 0.0,
        "gain_scale": 0.25,
    },
}


def _pool(sq_sum: np.ndarray, count: int) -> dict[str, Any]:
    per = np.sqrt(sq_sum / max(count, 1))
    return {
        "rms_deg": {j: float(v) for j, v in zip(JOINTS, per, strict=True)},
        "rms_overall_deg": float(np.sqrt(sq_sum.sum() / max(4 * count, 1))),
        "samples": count,
    }


def corpus_items(quick: bool) -> list[Any]:
    """Corpus recordings for the figures: subjects 1-11 x stimuli 1-20 (quick: 10 of them)."""
    from streamprim.corpus import generate_item

    if quick:
        pairs = [
            (s, m) for s, m in zip(range(1, 11), (1, 3, 5, 7, 9, 11, 13, 15, 17, 19), strict=True)
        ]
    else:
        pairs = [(s, m) for s in range(1, 12) for m in range(1, 21)]
    return [generate_item(s, m) for s, m in pairs]


def corpus_tracking(
    *,
    quick: bool = True,
    model: PrimitiveModel | None = None,
    items: Sequence[Any] | None = None,
    configurations: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Pooled tracking and reconstruction errors over corpus items (see module docstring).

    ``model``: default the shipped model. ``items``: corpus items (default
    :func:`corpus_items`). Items whose IK or segmentation fails are counted and skipped.
    """
    from streamprim.errors import StreamprimError
    from streamprim.kinematics import recording_angles
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.resources import model_path

    mdl = model if model is not None else PrimitiveModel.load(model_path())
    its = list(items) if items is not None else corpus_items(quick)
    configs = configurations if configurations is not None else CONFIGURATIONS
    angles = []
    failed: list[str] = []
    for it in its:
        try:
            angles.append((it.name, *recording_angles(it.recording)))
        except StreamprimError as exc:
            failed.append(f"{it.name}: {exc}")
    out: dict[str, Any] = {
        "model": mdl.model_id,
        "items": len(its),
        "items_failed": failed,
        "configurations": {},
    }
    rows = []
    for name, cfg in configs.items():
        servo = ServoConfig(gravity_compensation=cfg["gravity_compensation"])
        if cfg.get("gain_scale", 1.0) != 1.0:
            servo = servo.scaled(cfg["gain_scale"])
        sums = {k: np.zeros(4) for k in ("tracking", "tracking_in_segments", "reconstruction")}
        counts = dict.fromkeys(sums, 0)
        worst: list[float] = []
        segments = 0
        for item_name, t, a in angles:
            try:
                rep = simulate_angles(
                    t, a, mdl, simulator=ArmSimulator(servo=servo), blend_s=cfg["blend_s"]
                )
            except StreamprimError as exc:
                if name == next(iter(configs)):
                    failed.append(f"{item_name}: {exc}")
                continue
            ex = rep.execution
            inside = ex.label >= 0
            e_all = ex.actual - ex.desired
            sums["tracking"] += (e_all**2).sum(axis=0)
            counts["tracking"] += len(ex)
            sums["tracking_in_segments"] += (e_all[inside] ** 2).sum(axis=0)
            counts["tracking_in_segments"] += int(inside.sum())
            if rep.reconstruction is not None:
                n = rep.reconstruction.samples
                sums["reconstruction"] += rep.reconstruction.rms_per_joint**2 * n
                counts["reconstruction"] += n
            worst.append(float(np.max(np.abs(e_all))))
            segments += len(rep.messages)
        res: dict[str, Any] = {k: _pool(sums[k], counts[k]) for k in sums}
        res["max_abs_deg_median_item"] = float(np.median(worst)) if worst else float("nan")
        res["segments"] = segments
        res["settings"] = cfg
        out["configurations"][name] = res
        rows.append(
            {
                "configuration": name,
                "tracking RMS (deg)": res["tracking"]["rms_overall_deg"],
                "in segments": res["tracking_in_segments"]["rms_overall_deg"],
                **{f"{j}": res["tracking"]["rms_deg"][j] for j in JOINTS},
                "reconstruction RMS (deg)": res["reconstruction"]["rms_overall_deg"],
                "segments": segments,
            }
        )
    out["table"] = rows
    first = rows[0] if rows else None
    if first is not None:
        out["summary"] = (
            f"Reconstructed segments of {len(angles)} corpus recordings (model "
            f"{mdl.model_id}, {first['segments']} segments) executed by the PD servos with "
            f"the default gains: tracking error (simulated vs desired) "
            f"**{first['tracking RMS (deg)']:.2f} deg RMS** overall with gravity "
            f"compensation; the reconstruction itself is {first['reconstruction RMS (deg)']:.2f} "
            "deg RMS from the recorded angles."
        )
    return out
