"""Headless rendering of the humanoid with ``mujoco.Renderer``: MP4, GIF or PNG frames.

MuJoCo picks its OpenGL back end from ``MUJOCO_GL`` *when it is first imported*:
``egl`` (headless, needs libEGL and Mesa's drivers: Debian/Ubuntu ``libegl1
libgl1-mesa-dri``), ``osmesa`` (pure software: ``libosmesa6``) or ``glfw`` (a window
system). :func:`ensure_headless_gl` sets ``egl`` when nothing is chosen and there is no
display; the command line calls it before importing MuJoCo.

Output by file name: ``*.mp4`` (imageio with imageio-ffmpeg, the ``plot``/``demo``
extras), ``*.gif`` (Pillow), anything else is a folder that receives ``frame_00000.png``...
(Pillow). Frames are ``(height, width, 3)`` uint8 RGB.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import SimulationError
from streamprim.sim.humanoid import Humanoid

FloatArray = NDArray[np.float64]
Frame = NDArray[np.uint8]

DEFAULT_CAMERA = "right_arm"
DEFAULT_SIZE = (480, 640)  # (height, width) pixels
DEFAULT_FPS = 30.0


def ensure_headless_gl(environ: dict[str, str] | None = None) -> str | None:
    """Choose ``MUJOCO_GL=egl`` when unset and no display exists; returns the back end.

    Must run before ``mujoco`` is first imported to have an effect.
    """
    # PyOpenGL (imported with MuJoCo's EGL and OSMesa back ends) announces at INFO level
    # that its optional accelerator module is missing: not worth a line in every run
    logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
    env = os.environ if environ is None else environ
    if "MUJOCO_GL" not in env and not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
        env["MUJOCO_GL"] = "egl"
    return env.get("MUJOCO_GL")


def output_kind(path: str | Path) -> str:
    """``"mp4"``, ``"gif"`` or ``"png"`` (a folder of frames) for an output path."""
    suffix = Path(path).suffix.lower()
    if suffix == ".mp4":
        return "mp4"
    if suffix == ".gif":
        return "gif"
    if suffix in ("", ".png", ".frames"):
        return "png"
    raise SimulationError(
        f"render output {str(path)!r}: expected a .mp4 or .gif file, or a folder for PNG frames"
    )


class FrameWriter:
    """Writes frames to an MP4, a GIF or a folder of PNGs (by ``path``), as they come.

    A context manager; ``write(frame)`` takes ``(h, w, 3)`` uint8. GIF frames are kept in
    memory until ``close`` (GIF is meant for short clips).
    """

    def __init__(self, path: str | Path, fps: float = DEFAULT_FPS) -> None:
        self.path = Path(path)
        self.kind = output_kind(self.path)
        if not fps > 0:
            raise SimulationError(f"frame rate must be > 0; got {fps!r}")
        self.fps = float(fps)
        self.frames = 0
        self._mp4: Any = None
        self._gif: list[Any] = []
        if self.kind == "mp4":
            try:
                import imageio.v2 as imageio

                self._mp4 = imageio.get_writer(
                    str(self.path),
                    fps=self.fps,
                    codec="libx264",
                    quality=8,
                    macro_block_size=8,
                    ffmpeg_log_level="error",
                )
            except ImportError as exc:
                raise SimulationError(
                    "MP4 output needs imageio and imageio-ffmpeg "
                    "(pip install 'streamprim[plot]'); or write a .gif or a folder of PNGs"
                ) from exc
            except (OSError, RuntimeError, ValueError) as exc:
                raise SimulationError(f"cannot open {self.path} for MP4 output: {exc}") from exc
        elif self.kind == "png":
            self.path.mkdir(parents=True, exist_ok=True)

    def write(self, frame: ArrayLike) -> None:
        img = np.asarray(frame)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise SimulationError(f"a frame must be (h, w, 3) uint8; got {img.shape} {img.dtype}")
        if self.kind == "mp4":
            self._mp4.append_data(img)
        else:
            from PIL import Image

            im = Image.fromarray(img)
            if self.kind == "gif":
                self._gif.append(im)
            else:
                im.save(self.path / f"frame_{self.frames:05d}.png")
        self.frames += 1

    def close(self) -> None:
        if self._mp4 is not None:
            self._mp4.close()
            self._mp4 = None
        if self.kind == "gif" and self._gif:
            self._gif[0].save(
                self.path,
                save_all=True,
                append_images=self._gif[1:],
                duration=round(1000.0 / self.fps),
                loop=0,
            )
            self._gif = []

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class HumanoidRenderer:
    """Renders poses of a :class:`Humanoid` from one of its cameras.

    ``size``: ``(height, width)`` pixels (at most the MJCF's offscreen buffer, 960 x 1280).
    Call :meth:`close` (or use as a context manager) to free the GL context.
    """

    def __init__(
        self,
        humanoid: Humanoid,
        *,
        camera: str = DEFAULT_CAMERA,
        size: tuple[int, int] = DEFAULT_SIZE,
    ) -> None:
        import mujoco

        self.humanoid = humanoid
        self.height, self.width = int(size[0]), int(size[1])
        m = humanoid.model
        try:
            self.camera_id = int(m.camera(camera).id)
        except KeyError as exc:
            names = [m.camera(i).name for i in range(m.ncam)]
            raise SimulationError(f"no camera {camera!r} in the MJCF; it has {names}") from exc
        self.camera = camera
        backend = str(getattr(getattr(mujoco, "GLContext", None), "__module__", ""))
        if backend.endswith("glfw") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            # GLFW without a display aborts the whole process rather than raising
            raise SimulationError(
                "MuJoCo was imported with the GLFW back end but there is no display: set "
                "MUJOCO_GL=egl (or osmesa) before MuJoCo is first imported, e.g. in the "
                "environment; streamprim's commands do this themselves"
            )
        try:
            self._renderer: Any = mujoco.Renderer(m, self.height, self.width)
        except Exception as exc:  # GL back ends raise several unrelated types
            raise SimulationError(
                f"cannot create a MuJoCo renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
                f"{exc}. Headless rendering needs EGL (apt install libegl1 libgl1-mesa-dri; "
                "MUJOCO_GL=egl) or OSMesa (apt install libosmesa6; MUJOCO_GL=osmesa)"
            ) from exc
        self._data: Any = mujoco.MjData(m)

    def render(self, qpos: ArrayLike) -> Frame:
        """One RGB frame ``(height, width, 3)`` uint8 of the body at ``qpos`` ``(nq,)`` rad."""
        import mujoco

        m, d = self.humanoid.model, self._data
        d.qpos[:] = np.asarray(qpos, dtype=np.float64)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        self._renderer.update_scene(d, camera=self.camera_id)
        return np.asarray(self._renderer.render(), dtype=np.uint8).copy()

    def project(self, qpos: ArrayLike, points_world: ArrayLike) -> FloatArray:
        """Pixel coordinates ``(k, 2)`` (column, row; origin top left) of world points (m).

        Uses the camera's pose and vertical field of view at ``qpos``, the same pinhole
        model MuJoCo renders with.
        """
        import mujoco

        m, d = self.humanoid.model, self._data
        d.qpos[:] = np.asarray(qpos, dtype=np.float64)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        pos = np.asarray(d.cam_xpos[self.camera_id], dtype=np.float64)
        rot = np.asarray(d.cam_xmat[self.camera_id], dtype=np.float64).reshape(3, 3)
        p = np.atleast_2d(np.asarray(points_world, dtype=np.float64))
        cam = (p - pos) @ rot  # camera frame: x right, y up, looking along -z
        fovy = np.deg2rad(float(m.cam_fovy[self.camera_id]))
        f = 0.5 * self.height / np.tan(0.5 * fovy)
        col = 0.5 * self.width + f * cam[:, 0] / -cam[:, 2]
        row = 0.5 * self.height - f * cam[:, 1] / -cam[:, 2]
        return np.stack([col, row], axis=1)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> HumanoidRenderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def frame_times(t_start: float, t_end: float, fps: float = DEFAULT_FPS) -> FloatArray:
    """Frame times (s) from ``t_start`` to ``t_end`` at ``fps``."""
    n = int(np.floor((t_end - t_start) * fps + 1e-9)) + 1
    return np.asarray(t_start + np.arange(max(n, 0)) / fps, dtype=np.float64)


def render_qpos(
    humanoid: Humanoid,
    t: ArrayLike,
    qpos: ArrayLike,
    path: str | Path,
    *,
    fps: float = DEFAULT_FPS,
    camera: str = DEFAULT_CAMERA,
    size: tuple[int, int] = DEFAULT_SIZE,
) -> int:
    """Render a pose history (``t`` ``(n,)`` s, ``qpos`` ``(n, nq)`` rad) to ``path``.

    One frame every ``1/fps`` s of simulated time (the pose at or just before it).
    Returns the number of frames written.
    """
    tt = np.asarray(t, dtype=np.float64)
    q = np.asarray(qpos, dtype=np.float64)
    if tt.shape[0] == 0:
        raise SimulationError("nothing to render: the execution is empty")
    times = frame_times(float(tt[0]), float(tt[-1]), fps)
    idx = np.clip(np.searchsorted(tt, times + 1e-9, side="right") - 1, 0, tt.shape[0] - 1)
    with HumanoidRenderer(humanoid, camera=camera, size=size) as r, FrameWriter(path, fps) as w:
        for i in idx:
            w.write(r.render(q[i]))
        return w.frames
