"""Hostile or unlucky input at the command line: one clear line, never a traceback.

Each case here ended in a Python traceback once. Each now exits 1 with one line naming
what was wrong (the file, the field, the flag), as docs/troubleshooting.md promises. A
password given in a broker URL is never shown, however malformed the URL.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port

from streamprim.cli import main
from streamprim.corpus import generate_item
from streamprim.recordings import write_recording

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "s02-m04.csv"
    write_recording(path, generate_item(2, 4).recording)
    return path


def _header_only(recording: Path, tmp_path: Path) -> Path:
    lines = recording.read_text().splitlines(keepends=True)
    first = next(i for i, ln in enumerate(lines) if ln[:1].isdigit())
    out = tmp_path / "header.csv"
    out.write_text("".join(lines[:first]))
    return out


def _all_bad(recording: Path, tmp_path: Path) -> Path:
    out = tmp_path / "bad.csv"
    rows = []
    for ln in recording.read_text().splitlines():
        if ln[:1].isdigit():
            t, st, _x, *rest = ln.split(",")
            ln = ",".join([t, st, "abc", *rest])
        rows.append(ln)
    out.write_text("\n".join(rows) + "\n")
    return out


def one_error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f"streamprim {command}: error: ")]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("command", ["classify", "train", "evaluate", "simulate"])
def test_a_header_only_recording(
    command: str, recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _header_only(recording, tmp_path)
    argv = {
        "classify": ["classify", str(path)],
        "train": ["train", str(path), "-o", str(tmp_path / "m.npz")],
        "evaluate": ["evaluate", str(ROOT / "models" / "default.npz"), "--test", str(path)],
        "simulate": ["simulate", str(path)],
    }[command]
    assert main(["-q", *argv]) == 1
    line = one_error_line(capsys.readouterr().err, command)
    assert "no data lines (a header only)" in line
    assert "header.csv" in line or "header:" in line
    assert not (tmp_path / "m.npz").exists()


@pytest.mark.parametrize("command", ["classify", "train", "evaluate"])
def test_a_recording_whose_every_line_skip_bad_drops(
    command: str, recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _all_bad(recording, tmp_path)
    argv = {
        "classify": ["classify", "--skip-bad", str(path)],
        "train": ["train", "--skip-bad", str(path), "-o", str(tmp_path / "m.npz")],
        "evaluate": ["evaluate", "--skip-bad", str(ROOT / "models" / "default.npz"),
                     "--test", str(path)],
    }[command]  # fmt: skip
    assert main(["-q", *argv]) == 1
    line = one_error_line(capsys.readouterr().err, command)
    assert "malformed and skipped" in line


def test_coordinates_of_1e300(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "huge.csv"
    rows = []
    for ln in recording.read_text().splitlines():
        if ln[:1].isdigit():
            t, st, *_ = ln.split(",")
            ln = ",".join([t, st, "1e300", "1e300", "1e300"])
        rows.append(ln)
    out.write_text("\n".join(rows) + "\n")
    assert main(["-q", "classify", str(out)]) == 1
    line = one_error_line(capsys.readouterr().err, "classify")
    assert "huge.csv" in line


def test_numerical_failures_in_a_command_become_one_line() -> None:
    """What the IK's linear algebra raises on numbers it cannot use is an input error."""
    import numpy as np

    from streamprim.cli._inputs import numeric_guard
    from streamprim.errors import KinematicsError

    with (
        pytest.raises(KinematicsError, match=r"rec\.csv: the computation failed") as info,
        numeric_guard("rec.csv"),
    ):
        np.linalg.svd(np.full((3, 3), np.nan))
    assert isinstance(info.value.__cause__, np.linalg.LinAlgError)


@pytest.fixture(scope="module")
def huge_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped model with its eigenmovements scaled by 1e300, re-saved (checksum ok)."""
    from streamprim.primitives.model import PrimitiveModel

    m = PrimitiveModel.load(ROOT / "models" / "default.npz")
    m.components_ = m.components_ * 1e300
    path = tmp_path_factory.mktemp("model") / "huge.npz"
    m.save(path)
    return path


@pytest.mark.parametrize("command", ["classify", "evaluate", "simulate"])
def test_a_model_with_components_times_1e300(
    command: str,
    huge_model: Path,
    recording: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = {
        "classify": ["classify", str(recording), "--model", str(huge_model), "--json"],
        "evaluate": ["evaluate", str(huge_model), "--test", str(recording)],
        "simulate": ["simulate", str(recording), "--model", str(huge_model)],
    }[command]
    assert main(["-q", *argv]) == 1
    captured = capsys.readouterr()
    line = one_error_line(captured.err, command)
    assert "huge.npz" in line
    assert "'components'" in line
    assert captured.out == ""


def test_a_tracker_id_of_70000_characters(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tid = "a" * 70_000
    for argv in (
        ["classify", str(recording), "--tracker", tid],
        ["listen", "--tracker", tid, "--seconds", "1"],
        ["replay", str(recording), "--tracker", tid, "--spool-dir", str(tmp_path)],
        ["health", "--tracker", tid, "--timeout", "1"],
    ):
        assert main(["-q", *argv]) == 1, argv[0]
        line = one_error_line(capsys.readouterr().err, argv[0])
        assert "at most 64" in line
        assert len(line) < 400


def test_a_tracker_id_with_a_newline(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-q", "listen", "--tracker", "arm1\nFAKE LOG LINE", "--seconds", "1"]) == 1
    err = capsys.readouterr().err
    line = one_error_line(err, "listen")
    assert "line break" in line
    assert "\nFAKE LOG LINE" not in err


def test_a_ca_file_that_does_not_exist(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no-ca.pem"
    url = f"mqtts://127.0.0.1:{free_port()}"
    for argv in (
        ["listen", "--broker", url, "--ca-file", str(missing), "--seconds", "1"],
        ["health", "--broker", url, "--ca-file", str(missing), "--timeout", "1"],
    ):
        assert main(["-q", *argv]) == 1
        line = one_error_line(capsys.readouterr().err, argv[0])
        assert f"broker.ca_file {missing}: cannot read: No such file or directory" in line


def test_tls_files_without_tls_and_a_key_without_a_certificate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = tmp_path / "client.key"
    key.write_text("not a key")
    port = free_port()
    assert main(["-q", "listen", "--broker", f"mqtt://127.0.0.1:{port}", "--ca-file", str(key),
                 "--seconds", "1"]) == 1  # fmt: skip
    assert "use mqtts://" in one_error_line(capsys.readouterr().err, "listen")
    assert main(["-q", "listen", "--broker", f"mqtts://127.0.0.1:{port}", "--key-file", str(key),
                 "--seconds", "1"]) == 1  # fmt: skip
    assert "without broker.cert_file" in one_error_line(capsys.readouterr().err, "listen")
    assert main(["-q", "listen", "--broker", f"mqtts://127.0.0.1:{port}", "--cert-file", str(key),
                 "--seconds", "1"]) == 1  # fmt: skip
    line = one_error_line(capsys.readouterr().err, "listen")
    assert f"broker.cert_file/key_file {key}: not usable" in line


@pytest.mark.parametrize(
    "url",
    [
        "[::1",
        "mqtt://[::1",
        "user:S3CRET@127.0.0.1:1883",
        "mqtt:/user:S3CRET@127.0.0.1:1883",
        "mqtt://user:S3CRET@[::1",
        "mqtt://user:S3CRET@127.0.0.1:port",
        "http://user:S3CRET@127.0.0.1:1883",
        "mqtt://user:S3CRET@127.0.0.1:1883/path",
    ],
)
def test_malformed_broker_urls_never_show_the_password(
    url: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    for command in ("listen", "health"):
        assert main(["-q", command, "--broker", url, "--tracker", "arm1"]) == 1
        err = capsys.readouterr().err
        line = one_error_line(err, command)
        assert "S3CRET" not in err
        assert "broker URL" in line
    # the same through the environment, which the message names
    monkeypatch.setenv("STREAMPRIM_BROKER", url)
    assert main(["-q", "listen", "--tracker", "arm1"]) == 1
    err = capsys.readouterr().err
    assert "S3CRET" not in err
    assert "environment variable STREAMPRIM_BROKER" in one_error_line(err, "listen")


def test_an_unreachable_broker_in_logs_never_shows_the_password(tmp_path: Path) -> None:
    url = f"mqtt://ops:S3CRET@127.0.0.1:{free_port()}"
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "-v", "listen", "--broker", url, "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "mqtt://ops@127.0.0.1" in res.stderr  # it said which broker it could not reach
    assert "S3CRET" not in res.stderr + res.stdout


_BLOCKER = """
import importlib.abc
import sys

BLOCKED = {"matplotlib", "imageio", "imageio_ffmpeg", "PIL"}


class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, Block())
"""


@pytest.mark.parametrize("target", ["arm.gif", "arm.mp4"])
def test_render_without_the_plot_extra_names_the_extra(
    target: str, recording: Path, tmp_path: Path
) -> None:
    """The plot extra's modules are made unimportable (as in an install without it)."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_BLOCKER)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]),
    }
    env.setdefault("MUJOCO_GL", "egl")
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "-q", "simulate", str(recording), "--render",
         str(tmp_path / target)],
        capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 1, res.stderr
    line = one_error_line(res.stderr, "simulate")
    assert "pip install 'streamprim[plot]'" in line
    assert not (tmp_path / target).exists()


def test_a_strangers_status_counters_are_not_echoed() -> None:
    from streamprim.publish.subscriber import StatusEvent
    from streamprim.publish.topics import Topic
    from streamprim.service.listen import _status_line

    ev = StatusEvent(
        Topic("arm1", "status"),
        {"state": "online", "frames": "x" * 100_000, "segments": 3, "queue_depth": [1] * 99},
        retained=True,
    )
    assert _status_line(ev) == "# arm1 online (segments=3)"


def test_a_password_file_that_is_not_text(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pw = tmp_path / "pw"
    pw.write_bytes(b"S3CRET\xff\xfe\n")
    assert main(["-q", "listen", "--password-file", str(pw), "--seconds", "1"]) == 1
    err = capsys.readouterr().err
    assert f"broker.password_file {pw}: not UTF-8 text" in one_error_line(err, "listen")
    assert "S3CRET" not in err
