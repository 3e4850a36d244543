"""End to end, as an operator runs it: `streamprim emulate` -> `streamprim run` -> Mosquitto
-> `streamprim listen --json`, every one a separate process on a real pseudo-terminal.

The emulator sends ASCII with 0.01 cm resolution and the transport times each record at
its read, so the reference is what the daemon actually received: its recorder writes the
complete frames it processed (``--record-dir``), and ``streamprim classify`` on that file
must give exactly the segments that reached the subscriber (cluster, distance,
coefficients, times, seq), though the emulator injects serial faults all along.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from conftest import Mosquitto, wait_until
from service_support import SCHEMA, Proc, corpus_paths, model_path

pytestmark = [pytest.mark.broker, pytest.mark.pty, pytest.mark.slow]

COMPARED = (
    "seq",
    "t_start",
    "t_end",
    "cluster",
    "distance",
    "known",
    "coefficients",
    "reconstruction_rms_deg",
    "n_samples",
    "start_angles",
    "end_angles",
    "model",
)


def test_emulator_to_daemon_to_listener(mosquitto: Mosquitto, tmp_path: Path) -> None:
    link = tmp_path / "fastrak"
    rec_dir = tmp_path / "rec"
    model = model_path()
    procs: list[Proc] = []
    try:
        emu = Proc(
            "emulate",
            "--motion",
            str(corpus_paths()[0]),
            "--loop",
            "--link",
            str(link),
            "--faults",
            "lost=0.004,garbage=0.004,stray=0.002",
            "--seed",
            "4",
        )
        procs.append(emu)
        wait_until(link.exists, 20, "the emulator's pty link")
        lis = Proc("listen", "--broker", mosquitto.url, "--tracker", "e2e", "--json")
        procs.append(lis)
        wait_until(lambda: "subscribed to" in lis.stderr, 20, "listen to subscribe")
        run = Proc(
            "run",
            "--port",
            str(link),
            "--broker",
            mosquitto.url,
            "--tracker",
            "e2e",
            "--model",
            str(model),
            "--record-dir",
            str(rec_dir),
        )
        procs.append(run)

        def segments() -> list[dict[str, object]]:
            return [
                d
                for d in map(json.loads, list(lis.lines))
                if d.get("schema") == "streamprim.segment/1"
            ]

        wait_until(
            lambda: len(segments()) >= 3 or run.p.poll() is not None,
            60,
            "three segments from the daemon",
        )
        assert run.stop() == 0, run.stderr  # SIGINT: finish, flush, offline, exit 0
        wait_until(lambda: any('"offline"' in ln for ln in lis.lines), 10, "offline status")
        assert lis.stop() == 0
    finally:
        for p in procs:
            if p.p.poll() is None:
                p.p.kill()
                p.p.wait()

    live = segments()
    status = [d for d in map(json.loads, lis.lines) if d.get("schema") == "streamprim.status/1"]
    for d in live:
        jsonschema.validate(d, SCHEMA)
    assert [d["seq"] for d in live] == list(range(len(live)))  # no gaps
    assert status[0]["state"] == "online"
    final = status[-1]
    assert final["state"] == "offline"
    assert final["segments"] == len(live)
    assert final["serial_faults"] > 0  # faults were injected, and the daemon went on
    assert final["queue_depth"] == 0
    assert "connected to broker" in run.stderr
    assert "initialised" in run.stderr

    cls = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "classify",
            str(rec_dir / "e2e.csv"),
            "--model",
            str(model),
            "--json",
            "--tracker",
            "e2e",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cls.returncode == 0, cls.stderr
    batch = [json.loads(ln) for ln in cls.stdout.splitlines()]
    assert [{k: d[k] for k in COMPARED} for d in live] == [
        {k: d[k] for k in COMPARED} for d in batch
    ]
