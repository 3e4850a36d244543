"""Tracking error of the default servo on reconstructed corpus segments (the aim: < 2 deg RMS).

A model is trained here on one corpus subject through the online path (so the test does not
depend on the shipped model's training), and another subject's recordings are classified,
reconstructed and executed as `streamprim simulate` does. Measured when written (2 ms step,
default gains): 0.16 deg RMS overall with gravity compensation, 0.66 without; the limits
below fail a controller change that makes it about three times worse (the default gains
scaled by 0.25 give 0.77 with gravity compensation on the whole corpus).
"""

from __future__ import annotations

import pytest

from streamprim.corpus import generate_item
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.training import input_from_corpus_item, train
from streamprim.sim.evaluation import CONFIGURATIONS, corpus_tracking

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model() -> PrimitiveModel:
    items = [generate_item(1, m) for m in range(1, 13)]
    return train(
        [input_from_corpus_item(i) for i in items], components=10, clusters=8, tables=False
    ).model


@pytest.fixture(scope="module")
def figures(model: PrimitiveModel) -> dict[str, dict[str, object]]:
    configs = dict(list(CONFIGURATIONS.items())[:2])  # with and without gravity compensation
    res = corpus_tracking(
        model=model, items=[generate_item(2, m) for m in (3, 7, 11)], configurations=configs
    )
    assert res["items_failed"] == []
    assert all(c["segments"] >= 6 for c in res["configurations"].values())
    return dict(zip(("gc", "no_gc"), res["configurations"].values(), strict=True))


def test_default_servo_tracks_reconstructed_segments_with_gravity_compensation(
    figures: dict[str, dict[str, object]],
) -> None:
    tracking = figures["gc"]["tracking"]
    assert isinstance(tracking, dict)
    print("tracking with gravity compensation:", tracking)
    assert 0 < tracking["rms_overall_deg"] < 0.6
    assert max(tracking["rms_deg"].values()) < 1.0


def test_default_servo_alone_stays_within_the_aim(figures: dict[str, dict[str, object]]) -> None:
    tracking = figures["no_gc"]["tracking"]
    assert isinstance(tracking, dict)
    print("tracking without gravity compensation:", tracking)
    assert 0 < tracking["rms_overall_deg"] < 2.0
    assert tracking["rms_overall_deg"] > figures["gc"]["tracking"]["rms_overall_deg"]  # type: ignore[index]
