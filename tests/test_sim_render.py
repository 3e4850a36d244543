"""Rendering: the video shows the arm where the simulation put it, frame by frame.

A blank or frozen video cannot pass: at each checked frame the pixels at the projections of
the arm's own points (upper arm, forearm, hand) must have the right arm's orange, and
pixels the arm has left must have lost it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco

from streamprim.errors import SimulationError
from streamprim.sim.humanoid import Humanoid
from streamprim.sim.render import (
    FrameWriter,
    HumanoidRenderer,
    output_kind,
    render_qpos,
)
from streamprim.sim.simulator import ArmSimulator, Execution
from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece

pytestmark = pytest.mark.render

SIZE = (240, 320)
FPS = 10.0


def _is_arm_orange(rgb: np.ndarray) -> bool:
    """The right arm's material (0.95, 0.40, 0.05) under any shading: red >> green >> blue."""
    r, g, b = (float(x) for x in rgb[:3])
    return r > 80 and r > 1.5 * g and g > 1.5 * b and r - b > 60


@pytest.fixture(scope="module")
def movement() -> tuple[Humanoid, Execution]:
    """The arm raised from hanging to forward-up with the elbow bending, in 1.2 s.

    It moves in every frame: a GIF merges identical consecutive frames (Pillow does).
    """
    h = Humanoid()
    sim = ArmSimulator(h)
    start = np.array([0.0, 5.0, 0.0, 10.0])
    end = np.array([150.0, 30.0, -20.0, 70.0])
    t = np.linspace(0.0, 1.2, 50)
    s = t / 1.2
    ramp = s**3 * (10 - 15 * s + 6 * s**2)
    tl = DesiredTimeline(start)
    tl.add(TrajectoryPiece(t, start + np.outer(ramp, end - start)))
    sim.reset(start)
    return h, sim.run(tl, 1.2)


def _arm_points(h: Humanoid, qpos: np.ndarray) -> np.ndarray:
    """World points well inside the arm's geoms: mid upper arm, mid forearm, mid hand."""
    d = mujoco.MjData(h.model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(h.model, d)
    p = h.world_points(d)
    return np.array(
        [
            0.5 * (p["shoulder"] + p["elbow"]),
            0.5 * (p["elbow"] + p["wrist"]),
            0.5 * (p["wrist"] + p["hand"]),
        ]
    )


def _read_frames(path: Path) -> list[np.ndarray]:
    kind = output_kind(path)
    if kind == "png":
        from PIL import Image

        return [np.asarray(Image.open(f).convert("RGB")) for f in sorted(path.glob("*.png"))]
    import imageio.v3 as iio

    return [np.asarray(f)[..., :3] for f in iio.imiter(path)]


@pytest.mark.parametrize("name", ["frames", "clip.gif", "clip.mp4"])
def test_video_shows_the_arm_where_its_pose_says(
    movement: tuple[Humanoid, Execution], tmp_path: Path, name: str
) -> None:
    if name.endswith(".mp4"):
        pytest.importorskip("imageio_ffmpeg")
    h, ex = movement
    out = tmp_path / name
    n = render_qpos(h, ex.t, ex.qpos, out, fps=FPS, size=SIZE)
    frames = _read_frames(out)
    assert n == len(frames) == 12  # steps start at 0.0 .. 1.198 s: frames at 0.0 .. 1.1 s
    assert frames[0].shape == (*SIZE, 3)
    idx = np.clip(np.searchsorted(ex.t, np.arange(n) / FPS + 1e-9, side="right") - 1, 0, None)
    with HumanoidRenderer(h, size=SIZE) as r:
        pixels = [r.project(ex.qpos[i], _arm_points(h, ex.qpos[i])) for i in idx]
    for k in range(0, n, 3):
        for col, row in pixels[k]:
            assert 0 <= col < SIZE[1]
            assert 0 <= row < SIZE[0]
            rgb = frames[k][round(row), round(col)]
            assert _is_arm_orange(rgb), f"frame {k}: pixel ({col:.0f}, {row:.0f}) is {rgb}"
    # the hand has moved: where it was at the start there is no arm at the end, and back
    c0, r0 = pixels[0][2]
    c1, r1 = pixels[-1][2]
    assert np.hypot(c1 - c0, r1 - r0) > 40
    assert not _is_arm_orange(frames[-1][round(r0), round(c0)])
    assert not _is_arm_orange(frames[0][round(r1), round(c1)])
    # consecutive frames differ while the arm moves (not a frozen video)
    moving = [
        float(np.abs(frames[k + 1].astype(int) - frames[k].astype(int)).mean())
        for k in range(2, 10)
    ]
    assert min(moving) > 0.05


def test_unknown_output_kind_and_camera_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match=r"\.mp4 or \.gif"):
        FrameWriter(tmp_path / "x.avi")
    with pytest.raises(SimulationError, match="no camera 'top'"):
        HumanoidRenderer(Humanoid(), camera="top", size=SIZE)
