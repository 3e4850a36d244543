"""The arm in a clip: its joints by name, the trunk's frame, and the arm's motion in it.

* **Joints by name.** The upper arm, forearm and hand joints of the chosen side (defaults for
  CMU ASF, the Bandai Namco skeleton, common BVH rigs and Mixamo's ``mixamorig:`` prefix;
  names compare without a ``prefix:`` namespace and without case), or a ``--joints`` map.
  Shoulder centre = the upper-arm joint's origin, elbow = the forearm joint's origin, wrist
  = the hand joint's origin.
* **Trunk.** The joint where the two arms' chains meet (chest or spine: ``Chest``,
  ``thorax``, ``Spine2``), or the ``trunk`` of the map. Its frame gets the project's body
  axes from the skeleton's own geometry, averaged over the clip: *right* from the left to
  the right shoulder centre, *down* opposite to the shoulders' midpoint seen from the trunk
  joint (made perpendicular to right), *forward* = right x down. So walking, turning or
  bending moves nothing: the arm is expressed relative to the trunk.
* **Motion at any time.** Each chain joint's local rotation is interpolated by slerp between
  the two nearest mocap frames (its translation linearly), and the chain's forward
  kinematics runs at each requested time, so positions and rotations stay consistent.
* **Left arm.** ``arm="left"`` takes the left arm and mirrors it through the sagittal plane
  (body y -> -y; rotations ``S·R·S``) into the right-arm convention.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from fastrak.orientation import matrix_to_quaternion, quaternion_to_matrix

from streamprim.errors import ConfigError
from streamprim.mocap.clip import FloatArray, MocapClip, MocapError

ROLES = ("upper", "forearm", "hand", "trunk", "other")
"""Keys of a ``--joints`` map: the arm's upper-arm, forearm and hand joints; optionally the
trunk joint and the other arm's upper-arm joint (used for the body's right axis)."""

RIGS: tuple[tuple[str, dict[str, tuple[str, str, str]]], ...] = (
    ("cmu", {"right": ("rhumerus", "rradius", "rhand"), "left": ("lhumerus", "lradius", "lhand")}),
    (
        "bandai",
        {
            "right": ("UpperArm_R", "LowerArm_R", "Hand_R"),
            "left": ("UpperArm_L", "LowerArm_L", "Hand_L"),
        },
    ),
    (
        "biped",
        {
            "right": ("RightArm", "RightForeArm", "RightHand"),
            "left": ("LeftArm", "LeftForeArm", "LeftHand"),
        },
    ),
)
"""Known skeletons: (name, {side: (upper arm, forearm, hand)}). CMU's clavicle is
``rclavicle`` and its forearm twist is in ``rwrist`` (between ``rradius`` and ``rhand``);
Bandai's clavicle is ``Shoulder_R``; biped rigs (and Mixamo, ``mixamorig:RightArm``...)
``RightShoulder``. Neither the clavicle nor the twist joint needs naming: the chain from the
trunk to the hand is read from the hierarchy."""

SIDES = ("right", "left")
_MIRROR = np.diag([1.0, -1.0, 1.0])


def _canon(name: str) -> str:
    return name.rsplit(":", 1)[-1].lower()


def find_joint(clip: MocapClip, name: str) -> int | None:
    """The joint called ``name``: exactly, else ignoring case and a ``prefix:``."""
    if name in clip.names:
        return clip.names.index(name)
    want = _canon(name)
    hits = [k for k, n in enumerate(clip.names) if _canon(n) == want]
    return hits[0] if len(hits) == 1 else None


def parse_joint_map(text: str) -> dict[str, str]:
    """``upper=A,forearm=B,hand=C[,trunk=D][,other=E]`` -> dict; :class:`ConfigError` if bad."""
    out: dict[str, str] = {}
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise ConfigError(f"--joints: expected ROLE=JOINT; got {part!r}")
        k, v = (s.strip() for s in part.split("=", 1))
        k = {"fore": "forearm", "lower": "forearm"}.get(k, k)
        if k not in ROLES:
            raise ConfigError(f"--joints: unknown role {k!r}; expected one of {', '.join(ROLES)}")
        if not v:
            raise ConfigError(f"--joints: {k}= needs a joint name")
        out[k] = v
    return out


@dataclass(frozen=True)
class ArmJoints:
    """The joints found (indices into the clip) and how."""

    rig: str
    upper: int
    forearm: int
    hand: int
    trunk: int
    other: int | None
    chain: tuple[int, ...]  # trunk (excluded) ... hand, in order
    names: dict[str, str] = field(default_factory=dict)


_SIDE_SWAPS = (
    ("Right", "Left"),
    ("right", "left"),
    ("RIGHT", "LEFT"),
    ("_R", "_L"),
    ("_r", "_l"),
    (".R", ".L"),
    (".r", ".l"),
    ("R_", "L_"),
    ("r_", "l_"),
)


def _mirror_joint(clip: MocapClip, name: str) -> int | None:
    """The other side's joint of ``name`` by the usual naming (Right/Left, _R/_L, ...; CMU's
    leading r/l), if exactly one such joint exists."""
    cands: set[int] = set()
    for a, b in _SIDE_SWAPS:
        for x, y in ((a, b), (b, a)):
            if x in name:
                k = find_joint(clip, name.replace(x, y))
                if k is not None:
                    cands.add(k)
    base = name.rsplit(":", 1)[-1]
    if base[:1] in ("r", "l") and len(base) > 1:
        k = find_joint(clip, {"r": "l", "l": "r"}[base[0]] + base[1:])
        if k is not None:
            cands.add(k)
    return cands.pop() if len(cands) == 1 else None


def _ancestors(clip: MocapClip, j: int) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = clip.parents[j]
    return out


def resolve_arm(
    clip: MocapClip, side: str = "right", joints: Mapping[str, str] | None = None
) -> ArmJoints:
    """Find the arm of ``side`` by joint name (see the module doc)."""
    if side not in SIDES:
        raise ConfigError(f"arm must be 'right' or 'left'; got {side!r}")
    given = dict(joints or {})
    rig = "--joints"
    names: dict[str, str]
    if {"upper", "forearm", "hand"} <= given.keys():
        names = {k: given[k] for k in ("upper", "forearm", "hand")}
    elif given.keys() & {"upper", "forearm", "hand"}:
        raise ConfigError("--joints: give all of upper=, forearm= and hand= (or none of them)")
    else:
        for rig_name, sides in RIGS:
            u, f, h = sides[side]
            if all(find_joint(clip, n) is not None for n in (u, f, h)):
                rig, names = rig_name, {"upper": u, "forearm": f, "hand": h}
                break
        else:
            known = "; ".join(f"{r}: {', '.join(s[side])}" for r, s in RIGS)
            raise MocapError(
                f"no {side} arm found by joint name (known skeletons: {known}); name the "
                f"joints with --joints upper=...,forearm=...,hand=...  Joints in the file: "
                f"{', '.join(clip.names[:40])}",
                path=clip.source,
            )
    idx: dict[str, int] = {}
    for role, n in names.items():
        k = find_joint(clip, n)
        if k is None:
            raise MocapError(f"--joints: no joint {n!r} ({role}) in the file", path=clip.source)
        idx[role] = k
    up, fo, ha = idx["upper"], idx["forearm"], idx["hand"]
    anc_h = _ancestors(clip, ha)
    if fo not in anc_h[1:] or up not in _ancestors(clip, fo)[1:]:
        raise MocapError(
            f"the arm's joints are not one chain: expected {clip.names[up]!r} above "
            f"{clip.names[fo]!r} above {clip.names[ha]!r} in the hierarchy",
            path=clip.source,
        )
    # the other arm's upper-arm joint, for the body's right axis
    other: int | None = None
    if "other" in given:
        other = find_joint(clip, given["other"])
        if other is None:
            raise MocapError(f"--joints: no joint {given['other']!r} (other)", path=clip.source)
    elif rig != "--joints":
        opp = "left" if side == "right" else "right"
        other = find_joint(clip, dict(RIGS)[rig][opp][0])
    else:
        other = _mirror_joint(clip, clip.names[up])
    if "trunk" in given:
        tr = find_joint(clip, given["trunk"])
        if tr is None:
            raise MocapError(f"--joints: no joint {given['trunk']!r} (trunk)", path=clip.source)
        if tr not in _ancestors(clip, up)[1:]:
            raise MocapError(
                f"trunk joint {clip.names[tr]!r} is not above {clip.names[up]!r}",
                path=clip.source,
            )
    elif other is not None:
        anc_o = set(_ancestors(clip, other))
        common = [a for a in _ancestors(clip, up)[1:] if a in anc_o]
        if not common:
            raise MocapError("the two arms share no joint", path=clip.source)
        tr = common[0]
    else:
        a = _ancestors(clip, up)
        tr = a[2] if len(a) > 2 else a[-1]
    chain = list(reversed(anc_h[: anc_h.index(tr)]))
    nm = {
        "upper": clip.names[up],
        "forearm": clip.names[fo],
        "hand": clip.names[ha],
        "trunk": clip.names[tr],
    }
    if other is not None:
        nm["other"] = clip.names[other]
    return ArmJoints(rig, up, fo, ha, tr, other, tuple(chain), nm)


# ------------------------------------------------------------------------- rotation helpers


def slerp(q0: FloatArray, q1: FloatArray, a: FloatArray) -> FloatArray:
    """Spherical interpolation of unit quaternions ``(n, 4)`` at fractions ``a`` ``(n,)``."""
    d = np.einsum("ni,ni->n", q0, q1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1.0, 1.0))
    sth = np.sin(th)
    small = sth < 1e-9
    safe = np.where(small, 1.0, sth)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * th) / safe)
    w1 = np.where(small, a, np.sin(a * th) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    out: FloatArray = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def axis_angle(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """``(n, 3, 3)`` rotations by ``angle`` (rad, ``(n,)``) about unit ``axis`` ``(n, 3)``."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    out = np.empty((axis.shape[0], 3, 3))
    out[:, 0, 0] = c + x * x * C
    out[:, 0, 1] = x * y * C - z * s
    out[:, 0, 2] = x * z * C + y * s
    out[:, 1, 0] = y * x * C + z * s
    out[:, 1, 1] = c + y * y * C
    out[:, 1, 2] = y * z * C - x * s
    out[:, 2, 0] = z * x * C - y * s
    out[:, 2, 1] = z * y * C + x * s
    out[:, 2, 2] = c + z * z * C
    return out


def twist_angle(r: FloatArray, axis: FloatArray) -> FloatArray:
    """The twist (rad, in [-pi, pi]) of rotations ``r`` ``(n, 3, 3)`` about ``axis`` ``(n, 3)``
    (swing-twist decomposition)."""
    q = matrix_to_quaternion(r)
    along = np.einsum("ni,ni->n", q[:, 1:], axis)
    out: FloatArray = 2.0 * np.arctan2(along, q[:, 0])
    return (out + np.pi) % (2 * np.pi) - np.pi


def unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out: FloatArray = v / np.where(n < 1e-12, 1.0, n)
    return out


# ------------------------------------------------------------------------- the arm's motion


_UNITS = (("cm", 1.0), ("m", 100.0), ("mm", 0.1), ("in", 2.54))
UPPER_ARM_RANGE_CM = (15.0, 50.0)
"""Upper-arm lengths that count as a human's: the BVH length unit is the one (cm, m, mm,
inch, tried in that order) that puts the upper arm in this range."""


@dataclass(frozen=True, eq=False)
class ArmMotion:
    """The arm relative to the trunk, in the body frame (x forward, y right, z down; cm),
    at times ``t`` ``(m,)`` s from the clip's first frame: joint centres ``shoulder``,
    ``elbow``, ``wrist`` ``(m, 3)``; bone rotations ``w_upper``, ``w_forearm``, ``w_hand``
    ``(m, 3, 3)`` (the skeleton's own bone frames, in body axes), and the forearm's and
    hand's rotations at the skeleton's rest pose, ``rest_forearm``, ``rest_hand``."""

    t: FloatArray
    shoulder: FloatArray
    elbow: FloatArray
    wrist: FloatArray
    w_upper: FloatArray
    w_forearm: FloatArray
    w_hand: FloatArray
    rest_forearm: FloatArray
    rest_hand: FloatArray
    twist_deg: dict[str, float]
    units: str


def _chain_at(
    clip: MocapClip, chain: tuple[int, ...], times: FloatArray | None
) -> tuple[dict[int, FloatArray], dict[int, FloatArray]]:
    """World-in-trunk rotations and origins of every chain joint at ``times`` (None: every
    mocap frame), composed down the chain."""
    n_f = clip.frames
    if times is None:
        i0 = np.arange(n_f)
        a = np.zeros(n_f)
        i1 = i0
    else:
        f = np.clip(times / clip.frame_time, 0.0, n_f - 1.0)
        i0 = np.minimum(np.floor(f).astype(np.intp), max(n_f - 2, 0))
        i1 = np.minimum(i0 + 1, n_f - 1)
        a = f - i0
    m = i0.shape[0]
    rot: dict[int, FloatArray] = {}
    pos: dict[int, FloatArray] = {}
    w = np.broadcast_to(np.eye(3), (m, 3, 3))
    p = np.zeros((m, 3))
    for j in chain:
        lr = clip.local_rotation(j)
        lt = clip.local_translation(j)
        if times is None:
            rj, tj = lr, lt
        else:
            q = matrix_to_quaternion(lr)
            rj = quaternion_to_matrix(slerp(q[i0], q[i1], a))
            tj = lt[i0] + a[:, None] * (lt[i1] - lt[i0])
        p = p + np.einsum("nij,nj->ni", w, tj)
        w = w @ rj
        rot[j] = w
        pos[j] = p
    return rot, pos


def _rest(clip: MocapClip, chain: tuple[int, ...]) -> dict[int, FloatArray]:
    w = np.eye(3)
    out = {}
    for j in chain:
        w = w @ clip.pre[j]
        out[j] = w
    return out


def _path(clip: MocapClip, top: int, j: int) -> tuple[int, ...]:
    a = _ancestors(clip, j)
    if top not in a:
        return ()
    return tuple(reversed(a[: a.index(top)]))


def arm_motion(
    clip: MocapClip, arm: ArmJoints, times: FloatArray, side: str = "right"
) -> ArmMotion:
    """The arm's motion at ``times`` (s from the first frame), in the body frame."""
    chain = arm.chain
    # body axes in trunk coordinates, from every mocap frame
    _, pos_f = _chain_at(clip, chain, None)
    sh_f = pos_f[arm.upper]
    el_f = pos_f[arm.forearm]
    upper_len = float(np.median(np.linalg.norm(el_f - sh_f, axis=1)))
    units, scale = "cm", 1.0
    if clip.fmt == "bvh":
        for name, s in _UNITS:
            if UPPER_ARM_RANGE_CM[0] <= upper_len * s <= UPPER_ARM_RANGE_CM[1]:
                units, scale = name, s
                break
        else:
            raise MocapError(
                f"the upper arm ({arm.names['upper']} to {arm.names['forearm']}) is "
                f"{upper_len:.4g} file units long: no length unit (cm, m, mm, in) makes it "
                f"{UPPER_ARM_RANGE_CM[0]:g}-{UPPER_ARM_RANGE_CM[1]:g} cm",
                path=clip.source,
            )
    elif not UPPER_ARM_RANGE_CM[0] <= upper_len <= UPPER_ARM_RANGE_CM[1]:
        raise MocapError(
            f"the upper arm is {upper_len:.4g} cm long (expected "
            f"{UPPER_ARM_RANGE_CM[0]:g}-{UPPER_ARM_RANGE_CM[1]:g}): check the ASF's :units",
            path=clip.source,
        )
    if arm.other is not None:
        oc = _path(clip, arm.trunk, arm.other)
        _, pos_o = _chain_at(clip, oc, None)
        lr_o = pos_o[arm.other]
        right = sh_f - lr_o if side == "right" else lr_o - sh_f
        mid = 0.5 * (sh_f + lr_o)
    else:
        # no other arm: right is the trunk-to-shoulder direction, made horizontal below
        right = sh_f if side == "right" else -sh_f
        mid = sh_f
    r_axis = unit(right.mean(axis=0))
    up = mid.mean(axis=0)
    up = up - (up @ r_axis) * r_axis
    if np.linalg.norm(up) < 1e-9 or np.linalg.norm(right.mean(axis=0)) < 1e-9:
        raise MocapError(
            f"cannot tell the body's axes: the shoulders coincide with the trunk joint "
            f"{arm.names['trunk']!r}; name another with --joints trunk=...",
            path=clip.source,
        )
    down = -unit(up)
    fwd = np.cross(r_axis, down)
    body = np.stack([fwd, r_axis, down])  # rows: body axes in trunk coordinates
    rot, pos = _chain_at(clip, chain, times)
    rest = _rest(clip, chain)
    mirror = side == "left"

    def vec(v: FloatArray) -> FloatArray:
        b = v @ body.T * scale
        return b @ _MIRROR if mirror else b

    def mat(r: FloatArray) -> FloatArray:
        b = body @ r
        return _MIRROR @ b @ _MIRROR if mirror else b

    w_up, w_fo, w_ha = mat(rot[arm.upper]), mat(rot[arm.forearm]), mat(rot[arm.hand])
    rest_fo, rest_ha = mat(rest[arm.forearm]), mat(rest[arm.hand])
    shoulder, elbow, wrist = vec(pos[arm.upper]), vec(pos[arm.forearm]), vec(pos[arm.hand])
    # where the forearm's twist lives: each joint from the forearm down to the hand
    f_axis = unit(wrist - elbow)
    twist: dict[str, float] = {}

    def spread(g: FloatArray, prev: FloatArray) -> float:
        tw = np.degrees(twist_angle(g @ np.swapaxes(prev, 1, 2), f_axis))
        return float(np.percentile(tw, 97.5) - np.percentile(tw, 2.5))

    # the forearm joint's own twist, relative to the upper arm (a hinge has none)
    prev = w_fo @ rest_fo.T
    twist[clip.names[arm.forearm]] = spread(prev, w_up @ mat(rest[arm.upper]).T)
    for j in chain[chain.index(arm.forearm) + 1 :]:
        g = mat(rot[j]) @ mat(rest[j]).T
        twist[clip.names[j]] = spread(g, prev)
        prev = g
    return ArmMotion(
        t=np.asarray(times, dtype=np.float64),
        shoulder=shoulder,
        elbow=elbow,
        wrist=wrist,
        w_upper=w_up,
        w_forearm=w_fo,
        w_hand=w_ha,
        rest_forearm=rest_fo,
        rest_hand=rest_ha,
        twist_deg=twist,
        units=units,
    )


_BANDAI = re.compile(r"^dataset-(\d+)_(?P<content>[a-z0-9-]+)_(?P<style>[a-z0-9-]+)_(?P<take>\d+)$")
_CMU = re.compile(r"^(?P<subject>\d+)_(?P<trial>\d+)(?:-(?P<content>[A-Za-z0-9-]+))?$")


def clip_labels(stem: str) -> dict[str, str]:
    """Labels parsed from a file's name: Bandai Namco ``dataset-2_{content}_{style}_{take}``
    gives content, style, take; CMU ``{subject}_{trial}[-{content}]`` subject and trial."""
    m = _BANDAI.match(stem)
    if m:
        return {
            "content": m["content"],
            "style": m["style"],
            "take": m["take"],
            "label": m["content"],
        }
    m = _CMU.match(stem)
    if m:
        out = {"cmu_subject": m["subject"], "trial": m["trial"]}
        if m["content"]:
            out["content"] = out["label"] = m["content"]
        return out
    return {}


__all__ = [
    "RIGS",
    "ROLES",
    "SIDES",
    "UPPER_ARM_RANGE_CM",
    "ArmJoints",
    "ArmMotion",
    "arm_motion",
    "axis_angle",
    "clip_labels",
    "find_joint",
    "parse_joint_map",
    "resolve_arm",
    "slerp",
    "twist_angle",
    "unit",
]
