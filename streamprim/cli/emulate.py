"""Run a simulated FASTRAK on a virtual serial port (a pseudo-terminal).

Prints the port's device path on the first line of stdout (and makes the symlink --link,
kept pointing at the current pty: use it as the port, it survives the `unplug` fault),
then runs until Ctrl-C or SIGTERM. The device starts as a real one powers up (ASCII,
inches, output list 2,4,1, not streaming): the driver sets it up.

The receivers move as in --motion RECORDING (any CSV recording, docs/recordings.md), or,
without it, as one subject imitating the 20 stimuli of the synthetic corpus, one after
another. --loop repeats the motion; without it the receivers hold the last pose.

--faults SPEC injects faults, seeded by --seed and counted (printed at exit):
comma-separated KIND=P[:ARG] (probability P per record) or KIND@T[:ARG] (once at T s);
KIND is garbage, truncate, runtogether, stray, lost, oob (receiver out of the motion box
for ARG s), silence (ARG s) or unplug (the port vanishes for ARG s). See docs/fastrak.md.

    streamprim emulate --link /tmp/fastrak --stations 4 --loop
    streamprim emulate --motion s01-m07.csv --link /tmp/fastrak --faults lost=0.01,unplug@30:2
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fastrak.emulator import Motion

    from streamprim.recordings import Recording

HELP = "simulate a FASTRAK on a pseudo-terminal (motion from a recording or the corpus)"
ORDER = 11


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--motion", metavar="RECORDING", help="CSV recording to play")
    parser.add_argument("--link", metavar="PATH", help="symlink to the pty (kept up to date)")
    parser.add_argument(
        "--stations", type=int, default=4, choices=(1, 2, 3, 4), help="receivers (default 4)"
    )
    parser.add_argument("--baud", type=int, default=115200, help="line rate (default 115200)")
    parser.add_argument("--loop", action="store_true", help="repeat the motion")
    parser.add_argument("--faults", default="", metavar="SPEC", help="faults to inject")
    parser.add_argument("--seed", type=int, default=0, help="seed of the faults and the corpus")
    parser.add_argument(
        "--subject", type=int, default=1, help="corpus subject to play without --motion"
    )
    parser.add_argument(
        "--stimuli",
        default="1-20",
        metavar="A-B",
        help="corpus stimuli to play without --motion, in order (default 1-20)",
    )
    parser.add_argument(
        "--reset-time", type=float, default=10.0, help="seconds a ^Y reset takes (default 10)"
    )
    parser.add_argument(
        "--continuous", action="store_true", help="power up streaming (C) instead of polled"
    )


def motion_from_recording(rec: Recording, stations: int, *, source: str = "") -> Motion:
    """The recording's first ``stations`` stations as emulator motion (their own times)."""
    from fastrak.emulator import Motion

    from streamprim.errors import RecordingError

    fr = rec.frames()
    if fr.positions.shape[1] < stations:
        raise RecordingError(
            f"the recording has {fr.positions.shape[1]} station(s); --stations asks for {stations}",
            path=source or None,
        )
    if len(fr) < 1:
        raise RecordingError("the recording has no complete frame", path=source or None)
    t = fr.station_t[:, :stations] - float(fr.t[0])
    ori = None if fr.orientation is None else fr.orientation[:, :stations]
    # each station's own sample times must increase (a recording guarantees non-decreasing)
    keep = (t[1:] > t[:-1]).all(axis=1)
    if not keep.all():
        import numpy as np

        idx = np.concatenate([[0], 1 + np.flatnonzero(keep)])
        t, pos = t[idx], fr.positions[idx, :stations]
        ori = None if ori is None else ori[idx]
    else:
        pos = fr.positions[:, :stations]
    return Motion(t, pos, ori)


def corpus_motion(subject: int, stations: int, seed: int, stimuli: range = range(1, 21)) -> Motion:
    """Subject ``subject`` imitating ``stimuli`` of the synthetic corpus, back to back."""
    import numpy as np
    from fastrak.emulator import Motion

    from streamprim.corpus import generate_item

    ts, ps, os_ = [], [], []
    offset = 0.0
    for stim in stimuli:
        item = generate_item(subject, stim, seed=seed)
        m = motion_from_recording(item.recording, stations)
        tt = np.asarray(m.t, np.float64)
        ts.append(tt + offset)
        ps.append(m.positions)
        os_.append(m.quaternions)
        offset = float(ts[-1][-1, 0] if tt.ndim == 2 else ts[-1][-1]) + 1.0 / 30
    return Motion(np.concatenate(ts), np.concatenate(ps), np.concatenate(os_))


def run(args: argparse.Namespace) -> int:
    import signal
    import threading
    from pathlib import Path

    from fastrak.clock import SystemClock
    from fastrak.emulator import EmulatorConfig, FastrakDevice, PtyEmulator, parse_faults
    from fastrak.errors import FastrakError

    from streamprim.errors import ConfigError, DeviceError
    from streamprim.recordings import read_recording

    try:
        faults = parse_faults(args.faults)
    except FastrakError as exc:
        raise ConfigError(f"--faults: {exc}") from exc
    if args.baud <= 0 or args.reset_time < 0:
        raise ConfigError("--baud must be positive and --reset-time >= 0")
    if args.motion:
        motion = motion_from_recording(
            read_recording(args.motion), args.stations, source=args.motion
        )
        what = args.motion
    else:
        try:
            a, _, b = args.stimuli.partition("-")
            stimuli = range(int(a), int(b or a) + 1)
        except ValueError:
            raise ConfigError(
                f"--stimuli: expected A-B such as 1-20; got {args.stimuli!r}"
            ) from None
        if not stimuli or stimuli.start < 1 or stimuli.stop > 21:
            raise ConfigError(f"--stimuli: the corpus has stimuli 1 to 20; got {args.stimuli!r}")
        motion = corpus_motion(args.subject, args.stations, args.seed, stimuli)
        what = f"corpus subject {args.subject}, stimuli {stimuli.start}-{stimuli.stop - 1}"
    try:
        cfg = EmulatorConfig(
            stations=args.stations,
            baud=args.baud,
            reset_time_s=args.reset_time,
            loop=args.loop,
            faults=faults,
            seed=args.seed,
            power_up_continuous=args.continuous,
        )
    except FastrakError as exc:
        raise ConfigError(str(exc)) from exc
    clock = SystemClock()
    dev = FastrakDevice(motion, cfg, start=clock.now())
    first = True

    def on_port(path: str) -> None:
        nonlocal first
        if first:
            print(path, flush=True)
            first = False
        else:
            print(f"emulate: the port is back at {path}", file=sys.stderr, flush=True)

    try:
        emu = PtyEmulator(dev, link=args.link, clock=clock, on_port=on_port)
    except OSError as exc:
        raise DeviceError(f"cannot create the pseudo-terminal or link {args.link}: {exc}") from exc
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    print(
        f"emulate: FASTRAK with {args.stations} receiver(s) at {args.baud} baud on {emu.path}"
        + (f" (link {Path(args.link)})" if args.link else "")
        + f"; motion: {what} ({motion.duration:.1f} s{', looped' if args.loop else ''})"
        + (f"; faults: {faults}" if faults.rules else ""),
        file=sys.stderr,
        flush=True,
    )
    try:
        emu.run(stop)
    finally:
        emu.stop()
        for s, h in old.items():
            signal.signal(s, h)
        injected = {k: v for k, v in dev.faults_injected.items() if v}
        print(
            f"emulate: stopped; {dev.records_sent} records sent, {dev.solutions_dropped} "
            f"solutions dropped, {emu.overrun_bytes} bytes nobody read; faults injected: "
            + (", ".join(f"{k} {v}" for k, v in injected.items()) or "none"),
            file=sys.stderr,
            flush=True,
        )
    return 0
