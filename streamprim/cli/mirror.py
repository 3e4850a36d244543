"""Mirror a tracker's classified segments on the simulated humanoid, live, over MQTT.

Subscribes to streamprim/<tracker>/segment, rebuilds each segment from its message (its
primitive coefficients, or its nearest centroid with --source centroid) and plays it on the
arm's PD servos in real time, in seq order (a segment that arrives early waits for the ones
before it; a copy of one already played is dropped), holding the last pose in between.

The model comes from --model FILE, or else from the tracker's retained model card
(streamprim/<tracker>/model), which names the model id: the shipped default model is used
if it is that one. A model that differs from the segments' is an error, never a wrong
movement.

    streamprim mirror --broker mqtt://localhost:1883 --tracker arm1 --viewer
    streamprim mirror --tracker arm1 --render mirror.mp4 --seconds 60      # headless

--viewer opens MuJoCo's passive viewer (needs a display); without a display, --render FILE
writes an MP4, a GIF or a folder of PNG frames. --angles FILE logs every simulation step
(desired and executed angles) as CSV. Stops after --seconds, after --count segments, or
on Ctrl-C; prints a summary (JSON with --json).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from streamprim.cli._keys import BROKER_KEYS

HELP = "mirror a tracker's segments live on the simulated humanoid (MQTT -> MuJoCo)"
ORDER = 71

MIRROR_KEYS = (*BROKER_KEYS, "tracker.id")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from streamprim.cli.simulate import add_servo_arguments
    from streamprim.service.commands import add_config_file_flag, add_config_flags

    add_config_flags(p, MIRROR_KEYS)
    add_config_file_flag(p)
    p.add_argument(
        "--model",
        default=None,
        metavar="MODEL",
        help="primitive model file (default: the model the tracker's retained model card "
        "names, if it is the shipped one)",
    )
    p.add_argument(
        "--viewer", action="store_true", help="show MuJoCo's passive viewer (needs a display)"
    )
    p.add_argument("--seconds", type=float, default=None, metavar="N", help="stop after N seconds")
    p.add_argument(
        "--count", type=int, default=None, metavar="N", help="stop after N segments have played"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="play X times faster than real time (default 1)",
    )
    p.add_argument(
        "--angles",
        type=Path,
        default=None,
        metavar="FILE",
        help="write every simulation step (t, seq, desired and executed angles) as CSV",
    )
    p.add_argument(
        "--model-wait",
        type=float,
        default=None,
        metavar="S",
        help="without --model: give up after S seconds without the tracker's model card "
        "(default: wait until it comes)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_servo_arguments(p)


def _check(args: argparse.Namespace) -> None:
    from streamprim.errors import ConfigError

    if args.seconds is not None and not args.seconds > 0:
        raise ConfigError(f"--seconds: expected > 0, got {args.seconds}")
    if args.count is not None and args.count < 1:
        raise ConfigError(f"--count: expected >= 1, got {args.count}")
    if not args.speed > 0:
        raise ConfigError(f"--speed: expected > 0, got {args.speed}")
    if args.model_wait is not None and not args.model_wait > 0:
        raise ConfigError(f"--model-wait: expected > 0 seconds, got {args.model_wait}")
    if args.viewer and args.render is not None:
        raise ConfigError("--viewer and --render: choose one")
    if args.viewer and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError(
            "--viewer needs a display (DISPLAY is not set); headless, use --render FILE"
        )


def run(args: argparse.Namespace) -> int:
    _check(args)
    from streamprim.sim.render import ensure_headless_gl

    if args.viewer:
        os.environ.setdefault("MUJOCO_GL", "glfw")
    ensure_headless_gl()
    if args.render is not None:
        from streamprim.cli._inputs import require_render_modules

        require_render_modules(args.render)
    from streamprim.cli.simulate import load_model, parse_size, servo_from_args
    from streamprim.errors import StreamprimError
    from streamprim.resources import model_path
    from streamprim.service.commands import resolve_from_args
    from streamprim.sim.mirror import (
        AnglesLog,
        FrameWorker,
        MirrorOutputs,
        MirrorPlayer,
        MirrorSettings,
        PlayedSegment,
        run_mirror,
    )

    size = parse_size(args.size)
    servo = servo_from_args(args)
    any_tracker = args.tracker == "+"
    if any_tracker:
        args.tracker = None
    cfg = resolve_from_args(args, MIRROR_KEYS)
    tracker = "+" if any_tracker else cfg.trackers[0].id
    model = load_model(args.model) if args.model is not None else None
    candidates = []
    # without a shipped model only --model can help; that is said when it matters
    with contextlib.suppress(StreamprimError):
        candidates.append(model_path())
    settings = MirrorSettings(
        tracker=tracker,
        seconds=args.seconds,
        count=args.count,
        speed=args.speed,
        model_wait_s=args.model_wait,
        source=args.source,
        blend_s=args.blend,
        servo=servo,
    )

    def make_outputs(sim: Any) -> MirrorOutputs:
        out = MirrorOutputs(fps=args.fps)
        try:
            if args.angles is not None:
                out.angles = AnglesLog(args.angles)
            if args.render is not None:
                out.frames = FrameWorker(
                    sim.humanoid, args.render, fps=args.fps, size=size, camera=args.camera
                )
            if args.viewer:
                import mujoco.viewer

                out.viewer = mujoco.viewer.launch_passive(sim.humanoid.model, sim.data)
        except BaseException:
            out.close()
            raise
        return out

    def ready(player: Any) -> None:
        print(
            f"mirroring tracker {tracker} from {cfg.broker.url} with model {player.model_id}",
            file=sys.stderr,
            flush=True,
        )

    def played(seg: PlayedSegment) -> None:
        if args.json:
            print(json.dumps({"played": seg.to_dict()}), flush=True)
        else:
            print(
                f"played seq {seg.seq:>4}  cluster {seg.cluster:>3} "
                f"{'known  ' if seg.known else 'unknown'}  {seg.t_end - seg.t_start:5.2f} s  "
                f"at {seg.play_start:8.2f} s",
                flush=True,
            )

    async def main() -> MirrorPlayer | None:
        # Ctrl-C (or SIGTERM) ends the run cleanly: the video is finished and the summary
        # printed; a second Ctrl-C interrupts at once.
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()

        def on_signal(sig: signal.Signals) -> None:
            stop.set()
            loop.remove_signal_handler(sig)
            if sig == signal.SIGINT:
                print("stopping (Ctrl-C again to interrupt)", file=sys.stderr, flush=True)

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
        try:
            return await run_mirror(
                cfg.broker,
                settings,
                model=model,
                model_candidates=candidates,
                make_outputs=make_outputs,
                on_ready=ready,
                on_played=played,
                stop=stop,
            )
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    player = asyncio.run(main())
    if player is None:
        print("stopped before any segment could be played", file=sys.stderr)
        return 0
    c = player.counters
    summary = {
        "summary": {
            "tracker": player.tracker,
            "model": player.model_id,
            "received": c.received,
            "played": len([p for p in player.played if p.play_end <= player.now]),
            "scheduled": c.played,
            "duplicates": c.duplicates,
            "skipped": c.skipped,
            "other_trackers": c.other_trackers,
            "rejected": c.rejected,
            "malformed": c.malformed,
            "simulated_s": player.now,
        }
    }
    if args.render is not None:
        summary["summary"]["render"] = str(args.render)
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        s = summary["summary"]
        print(
            f"mirrored {s['played']} segments of tracker {s['tracker']} "
            f"({s['received']} received, {s['duplicates']} duplicates, {s['skipped']} missing"
            + (f", {s['rejected']} rejected" if s["rejected"] else "")
            + (f", {s['malformed']} malformed" if s["malformed"] else "")
            + ")"
            + (f"; video in {args.render}" if args.render is not None else ""),
            file=sys.stderr,
        )
    return 0
