"""Inverse kinematics and calibration: round trips, continuity, singular poses, calibration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim.errors import KinematicsError
from streamprim.kinematics import (
    Anthropometry,
    Calibration,
    IKSolver,
    ShoulderTracking,
    body_rotation_for_yaw,
    calibrate,
    forward,
    inverse,
    joint_positions,
    joint_ranges_array,
)
from streamprim.kinematics.calibration import (
    FINGER_SENSOR_FRACTION,
    WRIST_BEYOND_SENSOR3_CM,
    fit_sphere,
)

FIXED = ShoulderTracking(enabled=False)


def wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle differences in (-180, 180]."""
    return np.asarray((a - b + 180.0) % 360.0 - 180.0)


def jittered_arm(rng: np.random.Generator) -> Anthropometry:
    """A subject's arm: lengths and sensor placement off the defaults by up to a few cm."""
    base = Anthropometry.from_lengths(rng.uniform(26, 35), rng.uniform(22, 29), rng.uniform(16, 22))
    offs = base.offsets_array() + rng.uniform(-1, 1, (4, 3)) * np.array([0.8, 0.6, 1.5])
    return Anthropometry(
        base.upper_arm_cm,
        base.forearm_cm,
        base.hand_cm,
        tuple((float(o[0]), float(o[1]), float(o[2])) for o in offs),
    )


def smooth_motion(rng: np.random.Generator, seconds: float, fs: float = 30.0) -> np.ndarray:
    """A smooth random movement inside the joint ranges: ``(n, 4)`` degrees."""
    t = np.arange(0.0, seconds, 1.0 / fs)
    mid = np.array([55.0, 20.0, 0.0, 60.0])
    amp = np.array([45.0, 22.0, 40.0, 50.0])
    a = np.tile(mid, (t.size, 1))
    for j in range(4):
        for _ in range(3):
            f, ph = rng.uniform(0.1, 0.6), rng.uniform(0, 2 * np.pi)
            a[:, j] += amp[j] / 2 * np.sin(2 * np.pi * f * t + ph)
    r = joint_ranges_array()
    return np.clip(a, r[:, 0] + 1, r[:, 1] - 1)


# ------------------------------------------------------------------------------ round trip

pose = st.tuples(
    st.floats(-60, 180),
    st.floats(-45, 85),
    st.floats(-90, 90),
    st.floats(0, 150),
)


@settings(max_examples=60, deadline=None)
@given(
    poses=st.lists(pose, min_size=1, max_size=12),
    seed=st.integers(0, 2**32 - 1),
    shoulder=st.tuples(*[st.floats(-60, 60)] * 3),
    track=st.booleans(),
)
def test_round_trip_forward_inverse_within_0_01_deg(
    poses: list[tuple[float, float, float, float]],
    seed: int,
    shoulder: tuple[float, float, float],
    track: bool,
) -> None:
    angles = np.array(poses)
    anth = jittered_arm(np.random.default_rng(seed))
    sensors = forward(angles, anth, shoulder=shoulder).sensors
    calib = Calibration(
        shoulder_cm=shoulder,
        anthropometry=anth,
        tracking=ShoulderTracking() if track else FIXED,
    )
    out = inverse(sensors, calib)
    assert out.shape == angles.shape
    np.testing.assert_allclose(wrapped(out, angles), 0.0, atol=0.01)


def test_round_trip_under_a_configured_body_rotation() -> None:
    """Subject facing +Y of the transmitter: the calibration's body axes undo it."""
    rng = np.random.default_rng(3)
    angles = smooth_motion(rng, 4.0)
    anth = jittered_arm(rng)
    body = np.array(body_rotation_for_yaw(90.0))
    shoulder_tr = np.array([5.0, 30.0, -10.0])
    body_sensors = forward(angles, anth).sensors
    sensors_tr = shoulder_tr + body_sensors @ body  # p_tr = S + B^T p_body
    calib = Calibration(tuple(shoulder_tr), anth, body_rotation=tuple(map(tuple, body)))
    np.testing.assert_allclose(wrapped(inverse(sensors_tr, calib), angles), 0.0, atol=0.01)


# ------------------------------------------------------------------------------ continuity


def _path(*keys: tuple[float, float, float, float], n: int = 240) -> np.ndarray:
    """Piecewise-linear joint path through the key poses, ``n`` frames in all."""
    k = np.array(keys)
    s = np.linspace(0, len(k) - 1, n)
    return np.stack([np.interp(s, np.arange(len(k)), k[:, j]) for j in range(4)], axis=1)


@pytest.mark.parametrize(
    "path",
    [
        # arm hanging, humerus turning with the elbow straight (HR only seen via the offsets)
        _path((0, 0, -80, 0), (0, 0, 80, 0), (-30, 5, 0, 0)),
        # hanging -> reaching forward -> straight up, elbow straight, humerus turning
        _path((0, 0, 0, 0), (90, 0, 60, 0), (180, 0, -60, 0), (90, 0, 0, 0)),
        # reaching forward with the elbow straightening through 0 into slight hyperextension
        _path((90, 0, 30, 40), (90, 0, -30, -3), (90, 3, 10, 20)),
        # across the body and out to the side (near saa = 90, sfe and hr share the rotation
        # and noise is amplified by 1 / cos(saa): 70 keeps that under 3x)
        _path((90, -45, 0, 10), (90, 70, 20, 0), (20, 70, -40, 90)),
    ],
    ids=["hanging-hr", "forward-up", "extension", "sideways"],
)
def test_angles_are_continuous_through_common_poses(path: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    anth = jittered_arm(rng)
    sensors = forward(path, anth).sensors
    exact = inverse(sensors, Calibration((0.0, 0.0, 0.0), anth))
    np.testing.assert_allclose(wrapped(exact, path), 0.0, atol=0.01)
    assert np.max(np.abs(np.diff(exact, axis=0))) < 2.0 * np.max(np.abs(np.diff(path, axis=0)))
    # with 1 mm of sensor noise there are errors, never jumps (a wrong branch or a wrap is
    # 90-360 deg). With the elbow straight, hr is seen only through the sensors' skin offsets
    # (1.5-4.5 cm from the bone), so 1 mm of noise costs it a few degrees, and toward the
    # singular pose sfe shares that (x 1 / cos saa)
    noisy = sensors + rng.normal(0, 0.1, sensors.shape)
    out = inverse(noisy, Calibration((0.0, 0.0, 0.0), anth))
    assert np.max(np.abs(wrapped(out, path))) < 15.0
    assert np.max(np.abs(np.diff(out, axis=0))) < 20.0
    assert np.sqrt(np.mean(wrapped(out, path) ** 2)) < 3.0


def test_singular_pose_holds_sfe_and_reproduces_the_arm() -> None:
    """|saa| = 90: sfe is held from the previous frame and hr takes the rest of the rotation,
    so the angles still place every sensor where it was."""
    anth = Anthropometry()
    angles = np.array([[40.0, 85.0, 10.0, 30.0], [40.0, 90.0, 10.0, 30.0], [40.0, 85.0, 5.0, 30.0]])
    sensors = forward(angles, anth).sensors
    out = inverse(sensors, Calibration((0.0, 0.0, 0.0), anth, tracking=FIXED))
    assert out[1, 1] == pytest.approx(90.0, abs=1e-6)
    assert out[1, 0] == pytest.approx(out[0, 0], abs=1e-9)
    np.testing.assert_allclose(forward(out, anth).sensors, sensors, atol=1e-6)


# ------------------------------------------------------------------------------ drift


def test_shoulder_drift_is_tracked() -> None:
    """The shoulder sways by cm; the tracked centre follows it and the angles stay accurate,
    while a fixed centre gives errors of several degrees."""
    rng = np.random.default_rng(5)
    angles = smooth_motion(rng, 20.0)
    t = np.arange(angles.shape[0]) / 30.0
    anth = jittered_arm(rng)
    shoulder = np.array([20.0, 10.0, -15.0]) + np.outer(np.sin(2 * np.pi * t / 12), [2.0, 1.5, 1.0])
    sensors = forward(angles, anth, shoulder=shoulder).sensors + rng.normal(0, 0.1, (t.size, 4, 3))
    calib = Calibration(tuple(shoulder[0]), anth, tracking=ShoulderTracking(sensor_noise_cm=0.1))
    res = IKSolver(calib).solve(sensors, t)
    rms = np.sqrt(np.mean(wrapped(res.angles, angles) ** 2, axis=0))
    assert np.all(rms < [1.0, 1.0, 2.5, 1.0]), rms
    assert np.sqrt(np.mean(np.sum((res.shoulder_cm - shoulder) ** 2, axis=1))) < 0.4
    fixed = inverse(sensors, Calibration(tuple(shoulder[0]), anth, tracking=FIXED))
    assert np.sqrt(np.mean(wrapped(fixed, angles) ** 2)) > 2 * np.sqrt(np.mean(rms**2))


# ------------------------------------------------------------------------------ calibration


def test_sphere_fit_finds_the_centre() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.array([3.0, -4.0, 5.0]) + 15.0 * d[d[:, 2] > 0]
    c, r = fit_sphere(pts)
    np.testing.assert_allclose(c, [3.0, -4.0, 5.0], atol=1e-9)
    assert r == pytest.approx(15.0)


@pytest.mark.parametrize("noise_cm", [0.0, 0.1])
def test_calibration_recovers_shoulder_lengths_and_offsets(noise_cm: float) -> None:
    rng = np.random.default_rng(11)
    angles = smooth_motion(rng, 5.0)
    t = np.arange(angles.shape[0]) / 30.0
    anth = jittered_arm(rng)
    shoulder = np.array([25.0, 12.0, -18.0]) + np.outer(t, [0.1, -0.05, 0.05])
    sensors = forward(angles, anth, shoulder=shoulder).sensors
    sensors = sensors + rng.normal(0, noise_cm, sensors.shape)
    cal = calibrate(sensors, t)
    tol = 0.05 if noise_cm == 0 else 0.5
    np.testing.assert_allclose(cal.shoulder_cm, shoulder[0], atol=tol)
    assert cal.anthropometry.upper_arm_cm == pytest.approx(anth.upper_arm_cm, abs=tol)
    got, true = cal.anthropometry.offsets_array(), anth.offsets_array()
    # sensor 1 and the offsets along the forearm are observable; the elbow's zero is a
    # convention (forearm axis through the sensors), so compare the forearm sensors' distance
    # from the elbow and their offset along the hinge axis
    np.testing.assert_allclose(got[0], true[0], atol=2 * tol)
    np.testing.assert_allclose(
        np.linalg.norm(got[1:, [0, 2]], axis=1),
        np.linalg.norm(true[1:, [0, 2]], axis=1),
        atol=2 * tol,
    )
    np.testing.assert_allclose(got[1:, 1], true[1:, 1], atol=4 * tol)
    assert cal.method == "functional"
    assert cal.frames == t.size
    assert cal.residual_cm is not None
    assert cal.residual_cm < max(2 * noise_cm, 0.01) * np.sqrt(3)
    assert cal.shoulder_sd_cm is not None
    assert cal.shoulder_sd_cm < 0.5
    err = wrapped(IKSolver(cal).solve(sensors, t).angles, angles)
    # er's zero is the convention's: a constant offset of a degree or so where the true
    # sensors sit off to one side of the forearm axis (here up to 0.8 cm)
    er_offset = float(np.mean(err[:, 3]))
    assert abs(er_offset) < 2.0
    err[:, 3] -= er_offset
    rms = np.sqrt(np.mean(err**2, axis=0))
    # noise-free, the weak placement priors still pull a little (a tenth of a degree)
    assert np.all(rms < (0.3 if noise_cm == 0 else 2.0)), rms


def test_calibration_refuses_an_arm_that_did_not_move() -> None:
    anth = Anthropometry()
    angles = np.tile([20.0, 10.0, 0.0, 40.0], (150, 1))
    sensors = forward(angles, anth, shoulder=(10.0, 0.0, 0.0)).sensors
    sensors = sensors + np.random.default_rng(0).normal(0, 0.1, sensors.shape)
    with pytest.raises(KinematicsError, match=r"station 1\) moved too little"):
        calibrate(sensors)


def test_calibration_refuses_a_still_arm_on_a_swaying_body() -> None:
    """Sensor 1 moves (the whole body sways by cm) but the arm never turns at the shoulder:
    nothing locates the shoulder, and calibration says so instead of guessing."""
    anth = Anthropometry()
    n = 300
    t = np.arange(n) / 30.0
    angles = np.tile([20.0, 10.0, 0.0, 40.0], (n, 1))
    sway = np.array([10.0, 0.0, 0.0]) + np.outer(np.sin(2 * np.pi * t / 20), [3.0, 2.0, 1.5])
    sensors = forward(angles, anth, shoulder=sway).sensors
    sensors = sensors + np.random.default_rng(0).normal(0, 0.1, sensors.shape)
    with pytest.raises(KinematicsError, match=r"does not locate the shoulder"):
        calibrate(sensors, t)


def test_calibration_file_round_trip(tmp_path: Path) -> None:
    cal = Calibration(
        shoulder_cm=(1.5, -2.25, 3.0),
        anthropometry=jittered_arm(np.random.default_rng(2)),
        body_rotation=body_rotation_for_yaw(30.0),
        tracking=ShoulderTracking(drift_cm_per_sqrt_s=0.2, sensor_noise_cm=0.12),
        method="functional",
        frames=150,
        duration_s=4.97,
        residual_cm=0.13,
        shoulder_sd_cm=0.2,
    )
    path = tmp_path / "arm.json"
    cal.save(path)
    assert json.loads(path.read_text())["format"] == "streamprim-calibration"
    assert Calibration.load(path) == cal


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", r"line 1: not valid JSON"),
        ('{"anthropometry": {}}', r"field 'shoulder_cm' is missing"),
        ('{"shoulder_cm": [1, 2]}', r"'shoulder_cm' must be 3 numbers"),
        ('{"shoulder_cm": [1, 2, "x"]}', r"'shoulder_cm' must be 3 numbers"),
        ('{"shoulder_cm": [0, 0, 0], "version": 7}', r"'version' must be 1"),
        (
            '{"shoulder_cm": [0, 0, 0], "body_rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}',
            r"body_rotation must be a rotation",
        ),
        (
            '{"shoulder_cm": [0, 0, 0], "shoulder_tracking": {"drift": 1}}',
            r"unknown field\(s\) \['drift'\] in 'shoulder_tracking'",
        ),
        (
            '{"shoulder_cm": [0, 0, 0], "shoulder_tracking": {"sensor_noise_cm": -1}}',
            r"sensor_noise_cm must be a positive number",
        ),
        (
            '{"shoulder_cm": [0, 0, 0], "anthropometry": {"upper_arm_cm": 30}}',
            r"field 'anthropometry'",
        ),
    ],
)
def test_bad_calibration_file_names_file_and_field(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(KinematicsError, match=match) as exc:
        Calibration.load(path)
    assert str(path) in str(exc.value)


def test_missing_calibration_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(KinematicsError, match=r"cannot read calibration file .*nope\.json"):
        Calibration.load(tmp_path / "nope.json")


# ------------------------------------------------------------------------------ inputs


@pytest.mark.parametrize(
    ("sensors", "match"),
    [
        (np.zeros((5, 3, 3)), r"shape \(n, 4, 3\).*got shape \(5, 3, 3\)"),
        (np.zeros(12), r"shape \(n, 4, 3\)"),
    ],
)
def test_inverse_rejects_wrong_shapes(sensors: np.ndarray, match: str) -> None:
    with pytest.raises(KinematicsError, match=match):
        inverse(sensors, Calibration((0.0, 0.0, 0.0)))


def test_inverse_rejects_non_finite_positions() -> None:
    sensors = forward(np.tile([10.0, 10.0, 0.0, 20.0], (3, 1))).sensors
    sensors[2, 1, 0] = np.nan
    with pytest.raises(KinematicsError, match=r"frame 2 are not finite"):
        inverse(sensors, Calibration((0.0, 0.0, 0.0)))


def test_joint_positions_in_the_body_frame() -> None:
    anth = Anthropometry()
    shoulder = np.array([10.0, 5.0, -3.0])
    cal = Calibration(tuple(shoulder), anth)
    angles = np.array([[90.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 90.0]])
    sh, el, wr = joint_positions(
        angles, cal, shoulder_cm=np.tile(shoulder + np.array([0, 0, 1.0]), (2, 1))
    )
    np.testing.assert_allclose(sh, [[0, 0, 1.0]] * 2, atol=1e-12)
    # reaching forward: elbow and wrist straight ahead of the shoulder
    np.testing.assert_allclose(el[0], [anth.upper_arm_cm, 0, 1.0], atol=1e-9)
    np.testing.assert_allclose(wr[0], [anth.upper_arm_cm + anth.forearm_cm, 0, 1.0], atol=1e-9)
    # hanging with the elbow at 90: forearm forward
    np.testing.assert_allclose(wr[1], [anth.forearm_cm, 0, anth.upper_arm_cm + 1.0], atol=1e-9)


def test_unobservable_lengths_follow_the_default_placement() -> None:
    """Forearm and hand lengths move no sensor relative to another; calibration sets them
    from sensors 3 and 4 the way the default placement puts those sensors."""
    arm = Anthropometry.from_lengths(31.0, 27.0, 18.5)
    offs = arm.offsets_array()
    assert offs[2, 2] + WRIST_BEYOND_SENSOR3_CM == pytest.approx(arm.forearm_cm)
    assert (offs[3, 2] - arm.forearm_cm) / FINGER_SENSOR_FRACTION == pytest.approx(arm.hand_cm)


@pytest.fixture(params=["compiled", "numpy"])
def ik_impl(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Each test that takes it runs on the compiled solve and on the numpy one (what runs
    where numba cannot be imported)."""
    import importlib

    inv = importlib.import_module("streamprim.kinematics.inverse")
    if request.param == "numpy":
        monkeypatch.setattr(inv, "_KERNEL", None)
        monkeypatch.setattr(inv, "_KERNEL_TRIED", True)
    else:
        assert inv._kernel() is not None, "numba is a dependency: the compiled solve must load"
    return str(request.param)


@pytest.mark.parametrize("with_t", [True, False])
@pytest.mark.parametrize("tracked", [True, False])
def test_solver_gives_the_same_bits_whole_in_chunks_and_frame_by_frame(
    with_t: bool, tracked: bool, ik_impl: str
) -> None:
    """Chunks cut across the shoulder filter's blocks, down to one frame per call: all give
    exactly the whole-stream result, also with a subject turned away from the transmitter's
    axes, a gap in the times and a glitch frame that is solved afresh."""
    rng = np.random.default_rng(11)
    angles = smooth_motion(rng, 6.0)
    n = angles.shape[0]
    t = np.arange(n) / 30.0
    t[100:] += 0.5  # a gap
    anth = jittered_arm(rng)
    shoulder = np.array([20.0, 10.0, -15.0]) + np.outer(np.sin(2 * np.pi * t / 5), [2.0, 1.5, 1.0])
    body = Calibration((0.0, 0.0, 0.0), anth).with_body_yaw(30.0).body_rotation
    bmat = np.asarray(body)
    sensors = forward(angles, anth, shoulder=shoulder).sensors + rng.normal(0, 0.1, (n, 4, 3))
    sensors = sensors @ bmat  # transmitter frame: B^T body
    sensors[77, 3] += 6.0  # a glitch on the finger sensor
    tracking = ShoulderTracking(sensor_noise_cm=0.1) if tracked else FIXED
    s0 = bmat.T @ shoulder[0]
    calib = Calibration(
        (float(s0[0]), float(s0[1]), float(s0[2])), anth, body_rotation=body, tracking=tracking
    )
    tt = t if with_t else None
    whole = IKSolver(calib).solve(sensors, tt)
    if tracked:  # a fixed centre on a swaying shoulder is degrees off (see above)
        assert np.sqrt(np.mean(wrapped(whole.angles, angles) ** 2)) < 3.0
    assert whole.residual_cm[77] > 1.0
    for cuts in ([1] * n, [5, 64, 1, 1, 30, 7, 100, 1]):
        solver = IKSolver(calib)
        parts = []
        i = 0
        k = 0
        while i < n:
            j = min(n, i + cuts[k % len(cuts)])
            parts.append(solver.solve(sensors[i:j], None if tt is None else tt[i:j]))
            i, k = j, k + 1
        assert np.array_equal(np.concatenate([p.angles for p in parts]), whole.angles)
        assert np.array_equal(np.concatenate([p.shoulder_cm for p in parts]), whole.shoulder_cm)
        assert np.array_equal(np.concatenate([p.residual_cm for p in parts]), whole.residual_cm)


def test_solving_several_trackers_at_once_gives_each_its_own_bits(ik_impl: str) -> None:
    """The live daemon solves the frames of all its trackers in one call: each tracker (its
    own arm, body axes, shoulder, noise; one frame or several per call, sometimes none)
    gets exactly what solving it alone gives, including a glitch frame solved afresh."""
    from streamprim.kinematics.inverse import solve_many

    rng = np.random.default_rng(5)
    streams = []
    for k in range(12):
        angles = smooth_motion(rng, 4.0)
        n = angles.shape[0]
        anth = jittered_arm(rng)
        shoulder = np.array([20.0 + k, 10.0, -15.0]) + np.outer(
            np.sin(2 * np.pi * np.arange(n) / 30.0 / (4 + k)), [2.0, 1.0, 1.5]
        )
        body = Calibration((0.0, 0.0, 0.0), anth).with_body_yaw(20.0 * k).body_rotation
        bmat = np.asarray(body)
        sensors = forward(angles, anth, shoulder=shoulder).sensors + rng.normal(0, 0.1, (n, 4, 3))
        sensors = sensors @ bmat
        sensors[40 + k, 2] += 5.0  # a glitch
        s0 = bmat.T @ shoulder[0]
        calib = Calibration(
            (float(s0[0]), float(s0[1]), float(s0[2])),
            anth,
            body_rotation=body,
            tracking=ShoulderTracking(sensor_noise_cm=0.08 + 0.02 * k),
        )
        streams.append((calib, sensors, np.arange(n) / 30.0))
    alone = [IKSolver(c).solve(s, t) for c, s, t in streams]
    solvers = [IKSolver(c) for c, _, _ in streams]
    got: list[list] = [[] for _ in streams]
    pos = [0] * len(streams)
    step = 0
    while any(p < s[1].shape[0] for p, s in zip(pos, streams, strict=True)):
        work = []
        for k, (_, sensors, t) in enumerate(streams):
            # first every tracker one frame per call (as live), then mixed chunks
            size = 1 if step < 30 else [1, 1, 3, 0, 1, 17][(step + k) % 6]
            j = min(sensors.shape[0], pos[k] + size)
            work.append((solvers[k], sensors[pos[k] : j], t[pos[k] : j]))
            pos[k] = j
        for k, res in enumerate(solve_many(work)):
            got[k].append(res)
        step += 1
    for k, ref in enumerate(alone):
        assert np.array_equal(np.concatenate([r.angles for r in got[k]]), ref.angles)
        assert np.array_equal(np.concatenate([r.shoulder_cm for r in got[k]]), ref.shoulder_cm)
        assert np.array_equal(np.concatenate([r.residual_cm for r in got[k]]), ref.residual_cm)


def _solve_both(calib: Calibration, sensors: np.ndarray, t: np.ndarray | None) -> list:
    import importlib

    inv = importlib.import_module("streamprim.kinematics.inverse")
    kern = inv._kernel()
    assert kern is not None
    p = np.ascontiguousarray(sensors, dtype=np.float64)
    a = inv._solve_compiled(kern, [(IKSolver(calib), p, t)], p)[0]
    b = inv._solve_vectorised([(IKSolver(calib), p, t)], p)[0]
    return [a, b]


@pytest.mark.parametrize(("subject", "stimulus"), [(1, 3), (2, 9), (4, 16), (6, 16)])
def test_compiled_solve_gives_the_numpy_solve_bit_for_bit(subject: int, stimulus: int) -> None:
    """The compiled per-frame solve is the numpy solver's twin: on corpus recordings
    (self-calibrated: noise, glitches, drift; with another subject's calibration: most
    frames retried) every angle, centre and residual is the same to the bit."""
    from streamprim.corpus import generate_item
    from streamprim.stages.ik import OnlineIK, recording_ik

    item = generate_item(subject, stimulus, seed=0)
    _, calib = recording_ik(item.recording)
    frames = item.recording.frames()
    sensors = OnlineIK(calib)._align(frames)
    got, ref = _solve_both(calib, sensors, frames.t)
    for name in ("angles", "shoulder_cm", "residual_cm"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
    # another subject's calibration: most frames take both retries (measure, final fit)
    _, other = recording_ik(generate_item(subject % 8 + 1, stimulus, seed=0).recording)
    got, ref = _solve_both(other, sensors, frames.t)
    assert np.mean(ref.residual_cm > 1.0) > 0.3
    for name in ("angles", "shoulder_cm", "residual_cm"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
    # and with shoulder tracking off
    fixed = Calibration(calib.shoulder_cm, calib.anthropometry, tracking=FIXED)
    got, ref = _solve_both(fixed, sensors, None)
    assert np.array_equal(got.angles, ref.angles)
    assert np.array_equal(got.residual_cm, ref.residual_cm)


def _through_the_side(n: int = 40) -> np.ndarray:
    """Joint angles (n, 4) whose saa rises to 90 (the arm straight out to the side: the
    singular pose), stays there for a quarter of the frames, and comes back."""
    a = np.zeros((n, 4))
    a[:, 0] = np.linspace(10.0, 40.0, n)
    a[:, 1] = np.concatenate(
        [np.linspace(60.0, 90.0, n // 2), np.full(n // 4, 90.0), np.linspace(90, 70, n // 4)]
    )
    a[:, 2] = np.linspace(-20.0, 20.0, n)
    a[:, 3] = 45.0
    return a


def test_compiled_solve_holds_sfe_through_a_singular_pose_as_numpy_does() -> None:
    """Frames straight out to the side (saa = 90): the singular-pose hold is the same."""
    anth = Anthropometry.from_lengths(30.0, 26.0, 18.0)
    sensors = forward(_through_the_side(), anth).sensors
    calib = Calibration((0.0, 0.0, 0.0), anth)
    got, ref = _solve_both(calib, sensors, None)
    assert np.array_equal(got.angles, ref.angles)
    # the held frames really are singular and held
    assert np.any(np.abs(got.angles[:, 1]) == 90.0)


def test_banked_row_solve_holds_sfe_through_a_singular_pose_as_each_solver_alone() -> None:
    """Two solvers in one IKBank, one frame each per call (the live service's step), one of
    them passing straight out to the side (saa = 90, where sfe is held): every frame's
    angles and each solver's state and held sfe are those of the solver alone."""
    from streamprim.kinematics.inverse import IKBank, solve_rows

    anth = Anthropometry.from_lengths(30.0, 26.0, 18.0)
    n = 40
    a = _through_the_side(n)
    b = a.copy()
    b[:, 1] = np.linspace(20.0, 50.0, n)  # never singular
    calib = Calibration((0.0, 0.0, 0.0), anth)
    sensors = [forward(x, anth).sensors for x in (a, b)]
    t = np.arange(n) / 30.0
    alone = [IKSolver(calib) for _ in sensors]
    bank = IKBank()
    banked = [IKSolver(calib, bank=bank) for _ in sensors]
    assert [s._slot for s in banked] == [0, 1]
    held = 0
    for i in range(n):
        want = [
            sv.solve(s[i : i + 1], t[i : i + 1]).angles
            for sv, s in zip(alone, sensors, strict=True)
        ]
        p = np.ascontiguousarray(np.stack([s[i] for s in sensors]))
        got = solve_rows(banked, p, np.full(2, t[i]))
        assert got is not None
        assert got.tobytes() == np.concatenate(want).tobytes(), i
        held += int(abs(got[0, 1]) == 90.0)
        for x, y in zip(alone, banked, strict=True):
            assert x.state_.tobytes() == y.state_.tobytes()
            assert x.last_sfe_ == y.last_sfe_
    assert held >= 5  # the singular frames were reached, and held
