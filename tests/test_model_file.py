"""The model file: no pickle, byte-identical, and validated on load."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from streamprim.errors import ModelError
from streamprim.primitives import model as model_module
from streamprim.primitives.model import OnlineSettings, PrimitiveModel
from streamprim.primitives.modelfile import (
    ARRAY_ORDER,
    FORMAT_VERSION,
    model_bytes,
    model_checksum,
    read_metadata,
)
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


def _documented_checksum(members: dict[str, bytes], *, with_libraries: bool = False) -> str:
    """The checksum as docs/training.md defines it, computed from the file's members alone:
    SHA-256 over each array's ``name|dtype|shape|`` and bytes, in the documented order, then
    the canonical JSON of the metadata without ``model_id``, ``checksum`` and ``libraries``
    (format version 1 kept ``libraries`` in)."""
    h = hashlib.sha256()
    for name in ("mean", "eigenvalues", "components", "centroids", "cluster_sizes"):
        a = np.load(io.BytesIO(members[f"{name}.npy"]), allow_pickle=False)
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    left_out = {"model_id", "checksum"} | (set() if with_libraries else {"libraries"})
    body = {k: v for k, v in _meta(members).items() if k not in left_out}
    h.update(json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii"))
    return h.hexdigest()


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def test_the_file_holds_the_documented_members_checksum_and_id(
    model: PrimitiveModel, saved: Path
) -> None:
    """Read with zipfile and numpy alone, the file is what docs/training.md describes."""
    with zipfile.ZipFile(saved) as zf:
        infos = zf.infolist()
    assert {i.compress_type for i in infos} == {zipfile.ZIP_STORED}
    assert {i.external_attr >> 16 for i in infos} == {0o100644}
    members = _members(saved)
    assert list(members) == [f"{n}.npy" for n in (*ARRAY_ORDER, "metadata")]
    for name in ARRAY_ORDER:
        assert np.lib.format.read_magic(io.BytesIO(members[f"{name}.npy"])) == (1, 0), name
        a = np.load(io.BytesIO(members[f"{name}.npy"]), allow_pickle=False)
        assert a.dtype.str == ("<i8" if name == "cluster_sizes" else "<f8"), name
        assert np.array_equal(a, getattr(model, name + "_")), name
    assert _meta(members)["arrays"] == {
        "mean": {"dtype": "<f8", "shape": [400]},
        "eigenvalues": {"dtype": "<f8", "shape": [400]},
        "components": {"dtype": "<f8", "shape": [6, 400]},
        "centroids": {"dtype": "<f8", "shape": [5, 6]},
        "cluster_sizes": {"dtype": "<i8", "shape": [5]},
    }
    text = np.load(io.BytesIO(members["metadata.npy"])).tobytes()
    meta = json.loads(text)
    # canonical JSON: sorted keys, no spaces, ASCII
    assert text == json.dumps(meta, sort_keys=True, separators=(",", ":")).encode("ascii")
    digest = _documented_checksum(members)
    assert meta["checksum"] == {"algorithm": "sha256", "value": digest}
    assert meta["model_id"] == "sp-" + digest[:12] == model.model_id
    assert model_checksum(model) == digest
    assert int(np.sum(model.cluster_sizes_)) == 40  # every training segment in one cluster


def test_a_library_version_changes_neither_the_id_nor_the_checksum(
    model: PrimitiveModel, saved: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A numpy (scipy, scikit-learn, Python) release that computes the same numbers is the
    same model: the versions are kept in the file as information, outside the checksum."""
    real = model_module.library_versions()
    monkeypatch.setattr(
        model_module,
        "library_versions",
        lambda: {**real, "numpy": "99.0.0", "scikit-learn": "99.1", "python": "3.99.0"},
    )
    other = PrimitiveModel(**model.get_params()).fit(_data())
    other.training_set = model.training_set
    assert other.libraries_["numpy"] == "99.0.0"
    assert other.model_id == model.model_id
    assert model_checksum(other) == model_checksum(model)
    path = other.save(tmp_path / "other.npz")
    assert path.read_bytes() != saved.read_bytes()  # the versions are in the file ...
    back = PrimitiveModel.load(path)  # ... and it loads: they are not checked
    assert back.model_id == model.model_id
    assert back.libraries_["numpy"] == "99.0.0"
    assert read_metadata(path)["libraries"]["numpy"] == "99.0.0"


def test_a_format_version_1_file_still_loads(model: PrimitiveModel, saved: Path) -> None:
    """Version 1 files (whose checksum also covered the library versions) load, with the id
    they carry; changing their libraries is still an altered file."""

    def as_v1(members: dict[str, bytes]) -> None:
        meta = _meta(members)
        meta["format_version"] = 1
        _set_meta(members, meta)
        digest = _documented_checksum(members, with_libraries=True)
        meta["checksum"] = {"algorithm": "sha256", "value": digest}
        meta["model_id"] = "sp-" + digest[:12]
        _set_meta(members, meta)

    old = _rewrite(saved, as_v1)
    back = PrimitiveModel.load(old)
    assert back.model_id == read_metadata(old)["model_id"] != model.model_id
    np.testing.assert_array_equal(back.centroids_, model.centroids_)

    def bump_numpy(members: dict[str, bytes]) -> None:
        meta = _meta(members)
        meta["libraries"]["numpy"] = "99.0.0"  # type: ignore[index]
        _set_meta(members, meta)

    with pytest.raises(ModelError, match="checksum mismatch"):
        PrimitiveModel.load(_rewrite(old, bump_numpy))


def test_same_model_same_bytes_and_resaving_a_loaded_model_changes_nothing(
    model: PrimitiveModel, saved: Path, tmp_path: Path
) -> None:
    """Two fits of the same data give the same bytes; loading and saving keeps them."""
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
        (_version, f"format version {FORMAT_VERSION + 1} is not supported.*upgrade streamprim"),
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
