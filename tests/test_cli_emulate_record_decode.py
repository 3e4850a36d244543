"""`streamprim emulate`, `streamprim record` and `streamprim decode`, against each other and
on the real capture."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from streamprim.cli import main
from streamprim.recordings import Recording, read_recording, write_recording


class Emulator:
    """`streamprim emulate` in a subprocess; the first stdout line is the pty path."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.link = tmp / "fastrak"
        self.err = tmp / "emulate.err"
        self._err = self.err.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "streamprim", "emulate", "--link", str(self.link), *args],
            stdout=subprocess.PIPE,
            stderr=self._err,
        )
        assert self.proc.stdout is not None
        self.path = self.proc.stdout.readline().decode().strip()
        wait_until(self.link.exists, 20, "the emulator's symlink")

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        rc = self.proc.wait(20)
        self.close()
        return rc

    def close(self) -> None:
        self._err.close()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    @property
    def stderr(self) -> str:
        return self.err.read_text()


@pytest.fixture
def emulators(tmp_path: Path) -> Iterator[list[Emulator]]:
    made: list[Emulator] = []
    yield made
    for e in made:
        if e.proc.poll() is None:
            e.proc.kill()
            e.proc.wait()
        e.close()


def arm_recording(seconds: float = 3.0, stations: int = 2) -> Recording:
    """Stations measured in turn at 120 Hz, moving slowly, with Euler angles."""
    n = int(seconds * 120)
    t = np.arange(n) / 120
    st = (np.arange(n) % stations + 1).astype(np.int8)
    xyz = np.column_stack([10 + 5 * np.sin(t), 20 + st, 30 + 3 * np.cos(t)])
    ori = np.column_stack([40 * np.sin(t), 10 * np.cos(t), 5.0 * st])
    return Recording(t, st, xyz, ori, "euler", {"stations": str(stations)})


@pytest.mark.pty
def test_emulate_record_decode_agree(
    emulators: list[Emulator], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    motion = tmp_path / "motion.csv"
    write_recording(motion, arm_recording())
    emu = Emulator(
        tmp_path,
        "--motion",
        str(motion),
        "--stations",
        "2",
        "--loop",
        "--faults",
        "lost@0.6,stray@0.8,garbage@1.0",
        "--seed",
        "3",
    )
    emulators.append(emu)
    assert emu.path.startswith("/dev/")
    assert os.path.realpath(emu.link) == emu.path
    cap, csv = tmp_path / "cap.raw", tmp_path / "rec.csv"
    rc = main(
        [
            "record",
            "--port",
            str(emu.link),
            "-o",
            str(cap),
            "--csv",
            str(csv),
            "--seconds",
            "1.5",
            "--stations",
            "2",
            "--format",
            "binary",
            "--output-list",
            "2,4,1",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "rejected" in err
    assert f"wrote {csv}" in err
    assert emu.stop() == 0
    assert not emu.link.exists()
    assert "faults injected: garbage 1, stray 1, lost 1" in emu.stderr
    # decoding the capture again gives the same CSV, byte for byte
    again = tmp_path / "again.csv"
    assert main(["decode", str(cap), "-o", str(again)]) == 0
    assert again.read_text() == csv.read_text()
    rec = read_recording(csv)
    assert rec.orientation_kind == "euler"
    assert rec.stations == 2
    assert 100 <= len(rec) <= 400
    assert (np.diff(rec.t) >= 0).all()
    # the positions are on the motion's path (x, z on an ellipse; y = 20 + station), the
    # roll is the station's (binary floats of cm and degrees)
    for s in (1, 2):
        x, y, z = rec.xyz[rec.station == s].T
        assert np.allclose(((x - 10) / 5) ** 2 + ((z - 30) / 3) ** 2, 1, atol=2e-3)
        assert np.allclose(y, 20 + s, atol=1e-4)
        assert np.allclose(rec.orientation[rec.station == s][:, 2], 5.0 * s, atol=1e-3)


def test_decode_the_real_capture(
    real_capture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "capture.csv"
    rc = main(
        [
            "decode",
            str(real_capture),
            "--output-list",
            "0,2,0,0,11,1",
            "--units",
            "cm",
            "-o",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0
    assert "11793 records decoded (station 1; 0 replies), 11793 rows written" in err
    assert "rejected 7 damaged records: truncated 4, malformed 3" in err
    assert "discarded 210 of 672411 bytes" in err
    rec = read_recording(out)
    assert len(rec) == 11_793
    assert rec.orientation_kind == "quaternion"
    assert rec.xyz[0].tolist() == [-38.79, 7.13, 16.82]
    assert rec.orientation[0].tolist() == [0.6716, -0.3726, -0.3203, 0.5546]
    assert rec.metadata["time"] == "120 Hz ticks"
    assert rec.t[-1] == pytest.approx((11_793 + 7 - 1) / 120)


def test_record_straight_to_csv_from_a_url(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo.csv"
    rc = main(
        [
            "record",
            "--port",
            "fastrak-sim://cli-demo?stations=3",
            "-o",
            str(out),
            "--seconds",
            "0.6",
            "--stations",
            "3",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [out]  # no raw capture left behind
    rec = read_recording(out)
    assert rec.stations == 3
    assert rec.orientation_kind is None
    assert len(rec) >= 30


@pytest.mark.pty
def test_emulate_plays_the_corpus_and_stops_on_sigint(
    emulators: list[Emulator], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    emu = Emulator(tmp_path, "--stations", "4", "--stimuli", "3-4")
    emulators.append(emu)
    out = tmp_path / "corpus.csv"
    assert main(["record", "--port", str(emu.link), "-o", str(out), "--seconds", "0.7"]) == 0
    assert emu.stop(signal.SIGINT) == 0
    assert "motion: corpus subject 1, stimuli 3-4" in emu.stderr
    rec = read_recording(out)
    # four receivers along a right arm: upper arm, forearm, wrist, finger (cm apart)
    fr = rec.frames()
    assert fr.positions.shape[1] == 4
    assert len(fr) >= 10
    gaps = np.linalg.norm(np.diff(fr.positions, axis=1), axis=2)
    assert (gaps > 3).all()
    assert (gaps < 60).all()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["decode", "missing.raw", "-o", "x.csv"], "cannot read"),
        (
            ["decode", "{cap}", "--output-list", "2,99", "-o", "x.csv"],
            "unknown output-list item 99",
        ),
        (["decode", "{cap}", "--output-list", "4,1", "-o", "x.csv"], "no position item"),
        (["record", "--port", "{tmp}/no-tty", "-o", "x.raw", "--seconds", "1"], "cannot open"),
        (["record", "--port", "x", "-o", "x.raw", "--stations", "7"], "stations are 1 to 4"),
        (["emulate", "--faults", "lost=3"], "--faults"),
        (["emulate", "--motion", "{tmp}/none.csv"], "none.csv"),
    ],
)
def test_clear_errors(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    cap = tmp_path / "c.raw"
    cap.write_bytes(b"01   10.00   0.00  -5.00  90.00   0.00 -45.00\r\n")
    monkeypatch.chdir(tmp_path)
    args = [a.format(cap=cap, tmp=tmp_path) for a in argv]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err


def test_emulate_help_documents_the_fault_syntax(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["emulate", "--help"])
    out = capsys.readouterr().out
    for kind in ("garbage", "truncate", "runtogether", "stray", "lost", "oob", "silence", "unplug"):
        assert kind in out
