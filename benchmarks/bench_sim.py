"""The simulated arm: simulation speed (multiples of real time), rendering rate, tracking.

* ``sim_speed``: the humanoid under its PD servos following a sequence of reaches, without
  rendering. Three ways of stepping: the whole trajectory in one ``ArmSimulator.run``
  (control precomputed, ``mujoco.rollout`` steps in C), the same in chunks of 1/30 s (as
  ``streamprim mirror`` advances), and, for comparison, eq. 13 computed in Python before
  every ``mj_step``. Figure: simulated seconds per wall-clock second (x real time).
* ``sim_render``: headless frames per second at 480 x 640 (``mujoco.Renderer``).
* ``sim_tracking``: tracking error (simulated vs desired) on the reconstructed segments of
  the synthetic corpus, with and without gravity compensation (needs the corpus and the
  primitive model; see :func:`streamprim.sim.evaluation.corpus_tracking`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import smoke
from benchmarks._timing import measure


def _reaches(duration_s: float, seed: int = 0) -> Any:
    """A timeline of minimum-jerk reaches between random in-range poses, 0.6-1.2 s each."""
    from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece

    rng = np.random.default_rng(seed)
    lo, hi = np.array([-20.0, -10.0, -60.0, 5.0]), np.array([160.0, 70.0, 60.0, 140.0])
    pose = np.array([0.0, 5.0, 0.0, 10.0])
    tl = DesiredTimeline(pose)
    t0, label = 0.1, 0
    while t0 < duration_s:
        dur = float(rng.uniform(0.6, 1.2))
        target = rng.uniform(lo, hi)
        t = np.linspace(0.0, dur, 40)
        s = t / dur
        ramp = s**3 * (10 - 15 * s + 6 * s**2)
        tl.add(TrajectoryPiece(t0 + t, pose + np.outer(ramp, target - pose), label))
        pose, t0, label = target, t0 + dur + float(rng.uniform(0.0, 0.3)), label + 1
    return tl


def bench_sim_speed(quick: bool, out: Path) -> dict[str, Any]:
    import mujoco

    from streamprim.sim.humanoid import Humanoid
    from streamprim.sim.servo import ServoConfig, servo_torque
    from streamprim.sim.simulator import ArmSimulator

    duration = 1.0 if smoke() else 5.0 if quick else 30.0  # smoke: the test suite's run
    repeat = 1 if smoke() else 3 if quick else 7
    tl = _reaches(duration)
    sim = ArmSimulator(Humanoid(), ServoConfig())

    def whole() -> None:
        sim.reset((0.0, 5.0, 0.0, 10.0))
        sim.run(tl, duration)

    def chunked() -> None:
        sim.reset((0.0, 5.0, 0.0, 10.0))
        for t_end in np.arange(1 / 30, duration + 1e-9, 1 / 30):
            sim.run(tl, float(t_end))

    # eq. 13 in Python before each mj_step, the straightforward alternative
    h = Humanoid()
    py = ArmSimulator(h, ServoConfig())
    m = h.model
    for a in range(m.nu):  # turn the actuators into pure torque motors
        m.actuator_gainprm[a, 0] = 1.0
        m.actuator_biasprm[a, :] = 0.0
    d = py.data
    grid = np.arange(round(duration / py.dt)) * py.dt
    des, vel, _ = tl.sample(grid)
    des, vel = np.deg2rad(des), np.deg2rad(vel)
    rest = h.rest_qpos()
    kp, kd = py.kp, py.kd
    qadr = h.qpos_adr[
        [h.joint_names.index(h.joint_names[h.model.actuator_trnid[a, 0]]) for a in range(m.nu)]
    ]
    dadr = h.dof_adr[[h.model.actuator_trnid[a, 0] for a in range(m.nu)]]
    arm = h.arm_actuators

    def python_loop() -> None:
        mujoco.mj_resetData(m, d)
        d.qpos[:] = h.rest_qpos((0.0, 5.0, 0.0, 10.0))
        q_des = rest[qadr].copy()
        qd_des = np.zeros(m.nu)
        for k in range(grid.shape[0]):
            q_des[arm], qd_des[arm] = des[k], vel[k]
            d.ctrl[:] = servo_torque(q_des, qd_des, d.qpos[qadr], d.qvel[dadr], kp, kd)
            mujoco.mj_step(m, d)

    # MuJoCo reports a divergence as a warning (and a MUJOCO_LOG.TXT in the working folder);
    # collect them instead, to tell which way of stepping stayed stable.
    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)
    rows = []
    res: dict[str, Any] = {"simulated_s": duration, "timestep_s": sim.dt}
    for name, fn in (
        ("rollout, one call", whole),
        ("rollout, 1/30 s chunks", chunked),
        ("python eq. 13 + mj_step", python_loop),
    ):
        before = len(warnings)
        tm = measure(fn, repeat=repeat, warmup=1)
        x = duration / tm["median_s"]
        stable = len(warnings) == before
        res[name] = {**tm, "x_real_time": x, "stable": stable, "warnings": warnings[before:][:3]}
        rows.append(
            {
                "method": name,
                "median_s": tm["median_s"],
                "x real time": x,
                "steps/s": grid.shape[0] / tm["median_s"],
                "stable": stable,
            }
        )
    mujoco.set_mju_user_warning(previous)
    res["table"] = rows
    res["x_real_time"] = res["rollout, one call"]["x_real_time"]
    res["summary"] = (
        f"The humanoid (13 hinge joints, 2 ms step, implicitfast, contacts off) follows "
        f"{len(tl.pieces)} reaches over {duration:.0f} simulated seconds without rendering: "
        f"**{res['x_real_time']:.0f}x real time** in one `ArmSimulator.run` "
        f"(median of {repeat}), {res['rollout, 1/30 s chunks']['x_real_time']:.0f}x in the "
        f"mirror's 1/30 s chunks, {res['python eq. 13 + mj_step']['x_real_time']:.0f}x with "
        "eq. 13 computed in Python before every step"
        + (
            " (which diverges with the default gains: its damping is explicit, while the "
            "actuators' kv is integrated implicitly)."
            if not res["python eq. 13 + mj_step"]["stable"]
            else "."
        )
    )
    return res


def bench_sim_render(quick: bool, out: Path) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from streamprim.sim.humanoid import Humanoid
    from streamprim.sim.render import HumanoidRenderer

    h = Humanoid()
    n = 2 if smoke() else 10 if quick else 60
    poses = [h.rest_qpos((i * 2.5, 10.0, 0.0, 30.0)) for i in range(n)]
    res: dict[str, Any] = {"backend": os.environ.get("MUJOCO_GL")}
    rows = []
    for size in ((240, 320), (480, 640)):
        with HumanoidRenderer(h, size=size) as r:

            def frames(r: Any = r) -> None:
                for q in poses:
                    r.render(q)

            tm = measure(frames, repeat=3, warmup=1)
        fps = n / tm["median_s"]
        rows.append({"size": f"{size[1]}x{size[0]}", "frames/s": fps})
        res[f"{size[1]}x{size[0]}"] = {**tm, "frames_per_s": fps}
    res["table"] = rows
    res["summary"] = (
        f"Headless rendering ({res['backend']}, software GL on this machine): "
        + ", ".join(f"{r['size']}: {r['frames/s']:.1f} frames/s" for r in rows)
        + ". Rendering, not the physics, limits `--render` runs."
    )
    return res


def bench_sim_tracking(quick: bool, out: Path) -> dict[str, Any]:
    from streamprim.sim.evaluation import corpus_tracking

    t = time.perf_counter()
    from streamprim.sim.evaluation import corpus_items

    res = corpus_tracking(quick=quick, items=corpus_items(True)[:2] if smoke() else None)
    res["elapsed_eval_s"] = time.perf_counter() - t
    return res


BENCHMARKS = {
    "sim_speed": bench_sim_speed,
    "sim_render": bench_sim_render,
    "sim_tracking": bench_sim_tracking,
}
