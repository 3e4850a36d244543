"""The package as a user installs it: a non-editable wheel, run from another directory."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(ROOT),
        ],
        check=True,
        cwd=out,
    )
    (whl,) = out.glob("streamprim-*.whl")
    return whl


def test_wheel_carries_every_resource(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in (
        "streamprim/py.typed",
        "streamprim/schema/segment.schema.json",
        "streamprim/models/default.npz",
        "streamprim/models/default.md",
        "streamprim/models/humanoid.xml",
        "fastrak/__init__.py",
        "fastrak/py.typed",
    ):
        assert required in names, f"{required} missing from {wheel.name}"
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)


@pytest.mark.slow
def test_non_editable_install_runs_from_elsewhere(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = (
        "import streamprim, fastrak, pathlib\n"
        "from streamprim.resources import model_path\n"
        f"assert pathlib.Path(streamprim.__file__).is_relative_to({str(target)!r})\n"
        "for name in ('default.npz', 'humanoid.xml'):\n"
        f"    assert model_path(name).is_relative_to({str(target)!r})\n"
        "print('ok')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
    r = subprocess.run(
        [sys.executable, "-m", "streamprim", "--help"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    for cmd in (
        "demo",
        "corpus",
        "angles",
        "train",
        "evaluate",
        "classify",
        "emulate",
        "record",
        "decode",
        "run",
        "replay",
        "listen",
        "simulate",
        "mirror",
    ):
        assert cmd in r.stdout, f"subcommand {cmd!r} missing from streamprim --help"
