"""The shipped default model: found as a resource, described by its card, rebuilt to the byte."""

from __future__ import annotations

import platform
import re
import subprocess
import sys
from pathlib import Path

import pytest

from streamprim.corpus import generate_item
from streamprim.primitives.classify import classify_recording
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.modelfile import (
    FORMAT_VERSION,
    model_bytes,
    model_checksum,
    read_metadata,
)
from streamprim.resources import model_path

ROOT = Path(__file__).resolve().parents[1]
REBUILD = (
    "rebuild it with `python -m streamprim.primitives.build_default` (in a virtual "
    "environment installed with `pip install -c constraints.txt -e '.[test]'`) and commit "
    "models/default.npz and models/default.md"
)


def _pins() -> dict[str, str]:
    """``constraints.txt`` as {normalised name: version}; every line a comment or a pin."""
    pins: dict[str, str] = {}
    for n, line in enumerate((ROOT / "constraints.txt").read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9.+!-]+)", line)
        assert m, f"constraints.txt line {n}: {line!r} is not NAME==VERSION"
        pins[re.sub(r"[-_.]+", "-", m[1]).lower()] = m[2]
    return pins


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
    meta = read_metadata(path)
    assert meta["format_version"] == FORMAT_VERSION, (
        f"models/default.npz is format version {meta['format_version']}, this streamprim "
        f"writes {FORMAT_VERSION}: {REBUILD}"
    )


def test_a_library_version_leaves_the_default_models_id_and_checksum_unchanged(
    tmp_path: Path,
) -> None:
    """A numpy, scipy or scikit-learn release alone does not change the default model: the
    versions are recorded in the file, outside its checksum and id."""
    shipped = PrimitiveModel.load(model_path())
    stored = read_metadata(model_path())["checksum"]["value"]
    assert model_checksum(shipped) == stored, f"the content gives another checksum: {REBUILD}"
    shipped.libraries_ = {**shipped.libraries_, "numpy": "99.0.0", "scipy": "99.1.0"}
    shipped.libraries_["scikit-learn"] = "99.2.0"
    shipped.loaded_model_id_ = None  # the id from the content, not the one read
    assert model_checksum(shipped) == stored
    path = shipped.save(tmp_path / "newer-libraries.npz")
    assert path.read_bytes() != model_path().read_bytes()
    back = PrimitiveModel.load(path)
    assert read_metadata(path)["libraries"]["numpy"] == "99.0.0"
    assert read_metadata(path)["checksum"]["value"] == stored
    assert back.model_id == PrimitiveModel.load(model_path()).model_id == "sp-" + stored[:12]


def test_ci_installs_the_readme_test_command_from_the_lock_the_model_was_built_with() -> None:
    """CI runs the README's test command, which installs the test extra at the versions of
    constraints.txt; the shipped model was built with those versions (so CI rebuilds it to
    the byte), and pyproject.toml leaves them open for users."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = next(line for line in readme.splitlines() if "python -m pytest" in line)
    assert "pip install -q -c constraints.txt -e '.[test]'" in command
    assert command in ci.splitlines(), ".ci/run must run the README's test command as written"
    pins = _pins()
    assert "streamprim" not in pins
    pyproject = (ROOT / "pyproject.toml").read_text()
    built = PrimitiveModel.load(model_path()).libraries_
    for lib in ("numpy", "scipy", "scikit-learn", "numba", "threadpoolctl", "mypy", "ruff"):
        assert lib in pins, f"constraints.txt does not pin {lib}"
    for lib in ("numpy", "scipy", "scikit-learn"):
        assert f'"{lib}>=' in pyproject, f"pyproject.toml must leave {lib} a range"
        assert built[lib] == pins[lib], (
            f"models/default.npz was built with {lib} {built[lib]}, constraints.txt pins "
            f"{pins[lib]}: {REBUILD}"
        )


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
    shipped = PrimitiveModel.load(model_path())
    libs = {
        lib: (shipped.libraries_.get(lib), v)
        for lib, v in rebuilt.libraries_.items()
        if shipped.libraries_.get(lib) != v
    }
    lib_note = (
        " Built with other libraries than the shipped file ("
        + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in libs.items())
        + "): install from constraints.txt to compare, or refresh the lock (docs/development.md)."
        if libs
        else ""
    )
    if rebuilt.model_id != shipped.model_id:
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
            + REBUILD
            + "."
            + lib_note
        )
    # the same model, to the byte but for the versions it records
    shipped.libraries_ = dict(rebuilt.libraries_)
    assert model_bytes(shipped) == path.read_bytes(), f"same id, other bytes: {REBUILD}"
    if not libs:
        assert path.read_bytes() == model_path().read_bytes()
