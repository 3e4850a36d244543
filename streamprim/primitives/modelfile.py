"""The model file: a safe, reproducible ``.npz`` (no pickle anywhere).

Layout (format version 2). The file is an uncompressed zip archive that ``numpy.load``
opens as an ``.npz`` with ``allow_pickle=False``; its members, always in this order:

=================  ===========  ===========================================================
member             dtype        shape / content
=================  ===========  ===========================================================
``mean.npy``        ``<f8``      ``(d,)`` mean segment vector (degrees), ``d = 4 * points``
``eigenvalues.npy`` ``<f8``      ``(d,)`` all eigenvalues of the covariance, descending
                                 (degrees^2)
``components.npy``  ``<f8``      ``(f, d)`` the kept eigenvectors, one per row
``centroids.npy``   ``<f8``      ``(k, f)`` cluster centroids in the ``f``-D space
``cluster_sizes.npy`` ``<i8``    ``(k,)`` training segments in each cluster
``metadata.npy``    ``|u1``      UTF-8 JSON (below), as bytes
=================  ===========  ===========================================================

The JSON metadata holds ``format`` (``"streamprim.model"``), ``format_version``,
``model_id``, ``checksum`` (SHA-256, see :func:`model_checksum`), ``description``,
``params`` (the estimator's parameters), ``online`` (stream rate, filter and segmenter
with every parameter the online path needs), ``known`` (the known/unknown threshold in
degrees and the rule and figures that set it), ``training`` (segment count and a
description and hash of the training set: recording names and a SHA-256 of their
contents, never absolute paths), ``metrics`` (the paper's tables on the training set),
``libraries`` (versions of streamprim, Python, numpy, scipy, scikit-learn) and ``arrays``
(dtype and shape of each member, for readers).

What the checksum and the model id cover: the arrays and all the metadata except
``model_id``, ``checksum`` and ``libraries``. The library versions are information about the
build, not part of the model: a numpy, scipy or scikit-learn release that gives the same
numbers gives the same model id (format version 1, written before version 2, covered
``libraries`` too; :func:`load_model` still reads it and checks it that way).

Reproducible to the byte: members are written in a fixed order with a fixed timestamp
(1980-01-01 00:00:00, the zip epoch), fixed permissions and no compression; the JSON has
sorted keys and no wall-clock time. :func:`save_model` writes atomically (temporary file,
then rename).

Loading (:func:`load_model`) refuses, with a :class:`~streamprim.errors.ModelError` that
names the file and the problem: a file that is not a zip, a missing or unexpected member,
an object array (pickle), a wrong dtype or shape, NaN or infinity, unreadable or
incomplete metadata, a format or version it does not know, and a checksum or model id that
does not match the content.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import tokenize
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ModelError

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel

FORMAT = "streamprim.model"
FORMAT_VERSION = 2
READABLE_VERSIONS: tuple[int, ...] = (1, 2)
"""Format versions :func:`load_model` reads: 1 differs from 2 only in that its checksum
also covers the ``libraries`` metadata."""
UNCHECKED_METADATA: tuple[str, ...] = ("model_id", "checksum", "libraries")
"""Metadata keys outside the checksum (format version 2)."""
ARRAY_ORDER: tuple[str, ...] = ("mean", "eigenvalues", "components", "centroids", "cluster_sizes")
_DTYPES = {
    "mean": "<f8",
    "eigenvalues": "<f8",
    "components": "<f8",
    "centroids": "<f8",
    "cluster_sizes": "<i8",
}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _arrays(model: PrimitiveModel) -> dict[str, NDArray[Any]]:
    return {
        "mean": np.ascontiguousarray(model.mean_, dtype="<f8"),
        "eigenvalues": np.ascontiguousarray(model.eigenvalues_, dtype="<f8"),
        "components": np.ascontiguousarray(model.components_, dtype="<f8"),
        "centroids": np.ascontiguousarray(model.centroids_, dtype="<f8"),
        "cluster_sizes": np.ascontiguousarray(model.cluster_sizes_, dtype="<i8"),
    }


def _metadata(model: PrimitiveModel, arrays: dict[str, NDArray[Any]]) -> dict[str, Any]:
    """Everything except ``model_id`` and ``checksum``."""
    p = model.get_params()
    params = {k: v for k, v in p.items() if k not in ("settings", "description")}
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "description": model.description,
        "params": params,
        "online": model.settings.to_dict(),
        "known": {"threshold": float(model.known_threshold_), "unit": "deg", **model.known_rule_},
        "training": {
            "segments": int(model.n_segments_),
            "inertia": float(model.inertia_),
            "set": model.training_set,
        },
        "metrics": model.training_metrics,
        "libraries": dict(model.libraries_),
        "arrays": {k: {"dtype": a.dtype.str, "shape": list(a.shape)} for k, a in arrays.items()},
    }


def _canonical_json(obj: Any) -> bytes:
    try:
        return json.dumps(
            obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
        ).encode("ascii")
    except (TypeError, ValueError) as exc:
        raise ModelError(f"model metadata cannot be written as JSON: {exc}") from exc


def _checksum(
    arrays: dict[str, NDArray[Any]], meta: dict[str, Any], version: int = FORMAT_VERSION
) -> str:
    h = hashlib.sha256()
    for name in ARRAY_ORDER:
        a = arrays[name]
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    left_out = UNCHECKED_METADATA if version >= 2 else ("model_id", "checksum")
    body = {k: v for k, v in meta.items() if k not in left_out}
    h.update(_canonical_json(body))
    return h.hexdigest()


def model_checksum(model: PrimitiveModel) -> str:
    """SHA-256 (hex) over the arrays (name, dtype, shape, bytes, in :data:`ARRAY_ORDER`) and
    the canonical JSON of the metadata without ``model_id``, ``checksum`` and ``libraries``
    (:data:`UNCHECKED_METADATA`)."""
    arrays = _arrays(model)
    return _checksum(arrays, _metadata(model, arrays))


def _npy_bytes(a: NDArray[Any]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, version=(1, 0), allow_pickle=False)
    return buf.getvalue()


def model_bytes(model: PrimitiveModel) -> bytes:
    """The model file's exact bytes."""
    model._check_fitted()
    arrays = _arrays(model)
    meta = _metadata(model, arrays)
    digest = _checksum(arrays, meta)
    meta["checksum"] = {"algorithm": "sha256", "value": digest}
    meta["model_id"] = "sp-" + digest[:12]
    members = [(f"{name}.npy", _npy_bytes(arrays[name])) for name in ARRAY_ORDER]
    members.append(
        ("metadata.npy", _npy_bytes(np.frombuffer(_canonical_json(meta), dtype=np.uint8)))
    )
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, data in members:
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = 3
            info.external_attr = 0o100644 << 16
            zf.writestr(info, data)
    return out.getvalue()


def save_model(model: PrimitiveModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` atomically; returns the path."""
    path = Path(path)
    data = model_bytes(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _need(d: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise ModelError(f"metadata {where}: missing {key!r}")
    v = d[key]
    if not isinstance(v, kind) or (isinstance(v, bool) and kind in (int, float, (int, float))):
        raise ModelError(f"metadata {where}{key}: expected {kind}, got {v!r:.60}")
    return v


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The JSON metadata of a model file, unvalidated except that it parses."""
    return _read(Path(path))[1]


def _read(path: Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise ModelError(
            f"{path}: not a streamprim model file (not an .npz archive: {exc})"
        ) from exc
    expected = [f"{n}.npy" for n in (*ARRAY_ORDER, "metadata")]
    missing = [n for n in expected if n not in names]
    extra = [n for n in names if n not in expected]
    if missing:
        raise ModelError(f"{path}: missing array(s) {', '.join(missing)}")
    if extra:
        raise ModelError(f"{path}: unexpected member(s) {', '.join(extra)}")
    arrays: dict[str, NDArray[Any]] = {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            for name in (*ARRAY_ORDER, "metadata"):
                arrays[name] = np.asarray(npz[name])
    except (
        ValueError,
        OSError,
        zipfile.BadZipFile,
        EOFError,
        # numpy parses an array's header with the tokenizer: a damaged one raises these
        tokenize.TokenError,
        SyntaxError,
        RecursionError,
        MemoryError,
    ) as exc:
        raise ModelError(f"{path}: cannot read arrays safely: {exc}") from exc
    raw = arrays.pop("metadata")
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelError(f"{path}: metadata must be a 1-D uint8 array, got {raw.dtype} {raw.shape}")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelError(f"{path}: metadata is not valid UTF-8 JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ModelError(f"{path}: metadata must be a JSON object")
    return arrays, meta


def load_model(path: str | Path) -> PrimitiveModel:
    """Read, validate and return the model in ``path``."""
    from streamprim.primitives.model import POSITION_CORRECTIONS, OnlineSettings, PrimitiveModel

    path = Path(path)
    arrays, meta = _read(path)

    def fail(msg: str) -> ModelError:
        return ModelError(f"{path}: {msg}")

    if meta.get("format") != FORMAT:
        raise fail(f"metadata 'format': expected {FORMAT!r}, got {meta.get('format')!r}")
    version = meta.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise fail(f"metadata 'format_version': expected an integer, got {version!r}")
    if version not in READABLE_VERSIONS:
        newer = version > FORMAT_VERSION
        readable = " and ".join(str(v) for v in READABLE_VERSIONS)
        raise fail(
            f"model format version {version} is not supported (this streamprim reads "
            f"versions {readable}{'; upgrade streamprim' if newer else ''})"
        )
    try:
        params = _need(meta, "params", dict, "")
        points = _need(params, "points", int, "params.")
        f = _need(params, "components", int, "params.")
        k = _need(params, "clusters", int, "params.")
        pc = _need(params, "position_correction", str, "params.")
        known = _need(meta, "known", dict, "")
        threshold = _need(known, "threshold", (int, float), "known.")
        training = _need(meta, "training", dict, "")
        n_segments = _need(training, "segments", int, "training.")
        checksum = _need(meta, "checksum", dict, "")
        digest = _need(checksum, "value", str, "checksum.")
        model_id = _need(meta, "model_id", str, "")
        online = OnlineSettings.from_dict(_need(meta, "online", dict, ""))
        libraries = meta.get("libraries", {})
        if not isinstance(libraries, dict) or not all(
            isinstance(v, str) and len(v) <= 100 for v in libraries.values()
        ):
            raise ModelError(
                f"metadata libraries: expected an object of version strings, got {libraries!r:.60}"
            )
    except ModelError as exc:
        raise fail(str(exc)) from None
    if pc not in POSITION_CORRECTIONS:
        raise fail(f"params.position_correction {pc!r}: expected one of {POSITION_CORRECTIONS}")
    if points < 2 or f < 1 or k < 1:
        raise fail(f"params: points={points}, components={f}, clusters={k} out of range")
    d = 4 * points
    shapes = {
        "mean": (d,),
        "eigenvalues": (d,),
        "components": (f, d),
        "centroids": (k, f),
        "cluster_sizes": (k,),
    }
    for name in ARRAY_ORDER:
        a = arrays[name]
        if a.dtype.str != _DTYPES[name]:
            raise fail(f"array {name!r} has dtype {a.dtype.str}, expected {_DTYPES[name]}")
        if a.shape != shapes[name]:
            raise fail(
                f"array {name!r} has shape {a.shape}, expected {shapes[name]} "
                f"(points={points}, f={f}, k={k})"
            )
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise fail(f"array {name!r} contains NaN or infinity")
    if not (threshold >= 0 and np.isfinite(threshold)):
        raise fail(f"known.threshold {threshold!r}: expected a finite number >= 0")
    actual = _checksum(arrays, meta, version)
    if actual != digest:
        raise fail(
            f"checksum mismatch: the file says {digest[:16]}..., its content gives "
            f"{actual[:16]}... (the file was altered or damaged)"
        )
    if model_id != "sp-" + digest[:12]:
        raise fail(f"model id {model_id!r} does not match its checksum")

    model = PrimitiveModel(
        components=f,
        clusters=k,
        points=points,
        position_correction=pc,
        seed=int(params.get("seed", 0)),
        n_init=int(params.get("n_init", 10)),
        known_rule=str(params.get("known_rule", "auto")),
        known_quantile=float(params.get("known_quantile", 0.95)),
        unknown_stimuli=int(params.get("unknown_stimuli", 3)),
        known_threshold=params.get("known_threshold"),
        settings=online,
        description=str(meta.get("description", "")),
    )
    model.mean_ = arrays["mean"].astype(np.float64)
    model.eigenvalues_ = arrays["eigenvalues"].astype(np.float64)
    model.components_ = np.ascontiguousarray(arrays["components"], dtype=np.float64)
    model.centroids_ = np.ascontiguousarray(arrays["centroids"], dtype=np.float64)
    model.cluster_sizes_ = arrays["cluster_sizes"].astype(np.int64)
    model.n_segments_ = n_segments
    model.inertia_ = float(training.get("inertia", float("nan")))
    model.known_threshold_ = float(threshold)
    model.known_rule_ = {k2: v for k2, v in known.items() if k2 not in ("threshold", "unit")}
    model.training_set = dict(training.get("set", {}))
    model.training_metrics = dict(meta.get("metrics", {}))
    model.libraries_ = {str(k): v for k, v in libraries.items()}
    model.loaded_model_id_ = model_id
    model.source_path_ = path
    return model
