"""The model file: no pickle, byte-identical, and validated on load."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from streamprim.errors import ModelError
from streamprim.primitives.model import OnlineSettings, PrimitiveModel
from streamprim.primitives.modelfile import FORMAT_VERSION, model_bytes, read_metadata
from streamprim.primitives.vectors import vectorise


def _data(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 1, 30)
    m = 10 * u**3 - 15 * u**4 + 6 * u**5
    out = []
    for _ in range(40):
        a, b = rng.uniform(-30, 90, 4), rng.uniform(-30, 90, 4)
        out.append(vectorise(a + (b - a) * m[:, None] + rng.normal(0, 0.2, (30, 4))))
    return np.array(out)


@pytest.fixture(scope="module")
def model() -> PrimitiveModel:
    settings = OnlineSettings(
        fs_hz=30.0,
        segmenter="seg2",
        segmenter_params={"threshold": 420.0, "min_duration_s": 0.2, "max_duration_s": 4.0},
        threshold_rule="given",
    )
    m = PrimitiveModel(
        components=6,
        clusters=5,
        position_correction="endpoints",
        settings=settings,
        description="unit-test model",
    ).fit(_data())
    m.training_set = {"recordings": 40, "names": ["a", "b"], "sha256": "0" * 64}
    return m


@pytest.fixture
def saved(model: PrimitiveModel, tmp_path: Path) -> Path:
    return model.save(tmp_path / "m.npz")


def _rewrite(path: Path, change: Callable[[dict[str, bytes]], None]) -> Path:
    """Rewrite a model file's members through ``change`` (a dict name -> bytes)."""
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    change(members)
    out = path.with_name("changed.npz")
    with zipfile.ZipFile(out, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    return out


def _npy(a: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, allow_pickle=allow_pickle)
    return buf.getvalue()


def _meta(members: dict[str, bytes]) -> dict[str, object]:
    arr = np.load(io.BytesIO(members["metadata.npy"]), allow_pickle=False)
    meta: dict[str, object] = json.loads(arr.tobytes())
    return meta


def _set_meta(members: dict[str, bytes], meta: dict[str, object]) -> None:
    members["metadata.npy"] = _npy(np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))


def test_round_trip_keeps_every_array_and_parameter(model: PrimitiveModel, saved: Path) -> None:
    back = PrimitiveModel.load(saved)
    for name in ("mean_", "eigenvalues_", "components_", "centroids_", "cluster_sizes_"):
        assert np.array_equal(getattr(back, name), getattr(model, name)), name
    assert back.model_id == model.model_id
    assert back.model_id.startswith("sp-")
    assert back.known_threshold == model.known_threshold
    assert back.settings == model.settings
    assert back.settings.segmenter_object().threshold == 420.0
    assert back.position_correction == "endpoints"
    assert back.description == "unit-test model"
    v = _data(1)
    np.testing.assert_array_equal(back.project(v), model.project(v))


def test_same_model_same_bytes_and_resaving_a_loaded_model_changes_nothing(
    model: PrimitiveModel, saved: Path, tmp_path: Path
) -> None:
    assert model_bytes(model) == saved.read_bytes()
    again = PrimitiveModel(**model.get_params()).fit(_data())
    again.training_set = model.training_set
    assert model_bytes(again) == saved.read_bytes()
    resaved = PrimitiveModel.load(saved).save(tmp_path / "again.npz")
    assert resaved.read_bytes() == saved.read_bytes()


def test_file_is_a_plain_npz_without_pickle_or_wall_clock(saved: Path) -> None:
    with zipfile.ZipFile(saved) as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos] == [
        "mean.npy",
        "eigenvalues.npy",
        "components.npy",
        "centroids.npy",
        "cluster_sizes.npy",
        "metadata.npy",
    ]
    assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    with np.load(saved, allow_pickle=False) as npz:
        assert all(npz[n].dtype != object for n in npz.files)
    meta = read_metadata(saved)
    text = json.dumps(meta)
    assert str(saved.parent) not in text
    assert meta["format_version"] == FORMAT_VERSION
    online = meta["online"]
    assert online["filter"] == {
        "kind": "butterworth",
        "form": "sos",
        "order": 10,
        "cutoff": 0.25,
        "cutoff_unit": "fraction of Nyquist",
        "causal": True,
    }
    assert online["segmenter"]["params"]["threshold"] == 420.0
    assert meta["params"]["components"] == 6
    assert meta["params"]["clusters"] == 5
    assert meta["known"]["threshold"] > 0
    assert set(meta["libraries"]) >= {"numpy", "scipy", "scikit-learn", "streamprim"}
    assert meta["model_id"] == "sp-" + meta["checksum"]["value"][:12]


def _version(members: dict[str, bytes]) -> None:
    meta = _meta(members)
    meta["format_version"] = FORMAT_VERSION + 1
    _set_meta(members, meta)


def _checksum(members: dict[str, bytes]) -> None:
    meta = _meta(members)
    meta["known"]["threshold"] = 1e9  # type: ignore[index]
    _set_meta(members, meta)


def _nan(members: dict[str, bytes]) -> None:
    a = np.load(io.BytesIO(members["mean.npy"]))
    a[7] = np.nan
    members["mean.npy"] = _npy(a)


def _shape(members: dict[str, bytes]) -> None:
    a = np.load(io.BytesIO(members["centroids.npy"]))
    members["centroids.npy"] = _npy(a[:, :-1])


def _pickled(members: dict[str, bytes]) -> None:
    members["mean.npy"] = _npy(np.array([{"evil": 1}], dtype=object), allow_pickle=True)


def _tampered(members: dict[str, bytes]) -> None:
    a = np.load(io.BytesIO(members["components.npy"]))
    a[0, 0] += 1e-9
    members["components.npy"] = _npy(a)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (_version, "format version 2 is not supported.*upgrade streamprim"),
        (lambda m: m.pop("centroids.npy"), "missing array.*centroids.npy"),
        (lambda m: m.update({"extra.npy": m["mean.npy"]}), "unexpected member.*extra.npy"),
        (_shape, r"array 'centroids' has shape \(5, 5\), expected \(5, 6\)"),
        (_nan, "array 'mean' contains NaN"),
        (_pickled, "cannot read arrays safely"),
        (_checksum, "checksum mismatch"),
        (_tampered, "checksum mismatch"),
        (
            lambda m: m.update({"metadata.npy": _npy(np.frombuffer(b"{no", np.uint8))}),
            "not valid UTF-8 JSON",
        ),
    ],
)
def test_loading_refuses_a_damaged_or_foreign_file(
    saved: Path, change: Callable[[dict[str, bytes]], object], match: str
) -> None:
    bad = _rewrite(saved, lambda m: change(m) and None)
    with pytest.raises(ModelError, match=match) as err:
        PrimitiveModel.load(bad)
    assert str(bad) in str(err.value)


def test_loading_refuses_what_is_not_a_model_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"definitely not a zip")
    with pytest.raises(ModelError, match="not a streamprim model file"):
        PrimitiveModel.load(junk)
    with pytest.raises(ModelError, match="not found"):
        PrimitiveModel.load(tmp_path / "missing.npz")
    plain = tmp_path / "plain.npz"
    np.savez(plain, mean=np.zeros(3))
    with pytest.raises(ModelError, match="missing array"):
        PrimitiveModel.load(plain)
