"""The shipped default model: found as a resource, described by its card, rebuilt to the byte."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest

from streamprim.corpus import generate_item
from streamprim.primitives.classify import classify_recording
from streamprim.primitives.model import PrimitiveModel
from streamprim.resources import model_path


def test_the_default_model_is_shipped_with_its_card() -> None:
    path = model_path()
    m = PrimitiveModel.load(path)
    assert (m.n_components_, m.n_clusters_, m.points) == (30, 100, 100)
    assert m.settings.segmenter == "seg2"
    assert m.settings.threshold_rule == "calibrate"
    assert m.settings.filter_causal
    assert m.position_correction == "none"
    assert m.training_set["recordings"] == 165  # 75 % of 11 subjects x 20 stimuli
    card = (path.parent / "default.md").read_text()
    assert m.model_id in card  # the card describes this very file


def test_the_default_model_classifies_a_corpus_recording() -> None:
    m = PrimitiveModel.load(model_path())
    item = generate_item(3, 5)
    msgs = classify_recording(item.recording, m)
    assert len(msgs) >= 1
    assert all(msg.model == m.model_id for msg in msgs)


@pytest.mark.slow
@pytest.mark.skipif(
    platform.machine().lower() not in ("x86_64", "amd64"),
    reason="the shipped bytes are pinned to OpenBLAS's x86-64 (Haswell) kernels",
)
def test_rebuilding_the_default_model_gives_the_same_bytes(tmp_path: Path) -> None:
    """The build's own command (it pins the numeric environment: any CPU, any --jobs)."""
    cmd = [sys.executable, "-m", "streamprim.primitives.build_default", "--out", str(tmp_path)]
    r = subprocess.run(
        [*cmd, "--no-card", "--jobs", "2"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    path = tmp_path / "default.npz"
    rebuilt = PrimitiveModel.load(path)
    if path.read_bytes() != model_path().read_bytes():
        shipped = PrimitiveModel.load(model_path())
        same_data = shipped.training_set.get("sha256") == rebuilt.training_set.get("sha256")
        pytest.fail(
            f"models/default.npz ({shipped.model_id}) is not what the tree builds "
            f"({rebuilt.model_id}): "
            + (
                "the same recordings gave another model, so the IK, filter, segmenter or "
                "training changed"
                if same_data
                else "the corpus changed"
            )
            + f" (segments {shipped.n_segments_} -> {rebuilt.n_segments_}). If intended, "
            "rebuild it with `python -m streamprim.primitives.build_default` and commit "
            "models/default.npz and models/default.md."
        )
