"""A small strict reader of Acclaim ASF (skeleton) and AMC (motion) files, as CMU publishes.

ASF: ``:units`` (``length`` L: one file unit is 1/L inch, CMU's ``length 0.45``; ``angle
deg|rad``), ``:root`` (``order`` of the AMC root values, ``axis`` order and ``position``,
``orientation``), ``:bonedata`` (``begin`` ... ``end`` blocks: ``name``, ``direction``
(unit, world axes at rest), ``length``, ``axis a b c XYZ`` (the bone's local axes at rest),
``dof`` and ``limits``), ``:hierarchy`` (``parent child...`` lines). AMC: ``:FULLY-
SPECIFIED``/``:DEGREES``/``:RADIANS`` keywords, then per frame its number and one line per
bone with degrees of freedom, the values in the order of the bone's ``dof``.

Conventions (those of the CMU viewer): a bone's axis frame ``C = Rz(c)·Ry(b)·Rx(a)`` for
``axis a b c XYZ`` (other orders likewise, the first axis applied first); a bone's motion
``M = Rz(rz)·Ry(ry)·Rx(rx)`` (whichever of them it has); its frame in the world
``W = W_parent · C_parent⁻¹ · C · M``; it starts where its parent ends and ends at its start
plus ``W·C⁻¹·direction·length``. Each bone becomes a joint at its start. AMC files carry no
frame rate: CMU captures at 120 Hz (the default). Bounded and checked like
:mod:`streamprim.mocap.bvh`; one :class:`MocapError` naming file and line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from streamprim.mocap.clip import (
    MAX_ABS_VALUE,
    MAX_DEPTH,
    MAX_FRAMES,
    MAX_JOINTS,
    MAX_VALUES,
    FloatArray,
    MocapClip,
    MocapError,
    elementary,
    read_text,
)

CMU_RATE_HZ = 120.0
"""Frame rate assumed for AMC files (they do not say; CMU's are 120 Hz)."""

_AXIS = {"x": 0, "y": 1, "z": 2}
_ROT_DOF = {"rx": 0, "ry": 1, "rz": 2}
_POS_DOF = {"tx": 0, "ty": 1, "tz": 2}


@dataclass
class _Bone:
    name: str
    line: int
    direction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    length: float = 0.0
    axis: FloatArray = field(default_factory=lambda: np.eye(3))
    dof: tuple[str, ...] = ()


@dataclass
class AsfSkeleton:
    """The parsed ASF: bones (the root first), parents, units and the root's DOF order."""

    source: str
    bones: list[_Bone]
    parents: list[int]
    length_cm: float
    angle_scale: float
    root_offset: FloatArray


def _floats(parts: list[str], n: int, what: str, path: str, line: int) -> list[float]:
    if len(parts) != n:
        raise MocapError(f"{what}: expected {n} numbers; got {len(parts)}", path=path, line=line)
    out = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise MocapError(f"{what}: not a number: {p!r}", path=path, line=line) from None
        if not math.isfinite(v) or abs(v) > MAX_ABS_VALUE:
            raise MocapError(f"{what}: must be finite; got {p!r}", path=path, line=line)
        out.append(v)
    return out


def _axis_matrix(angles: list[float], order: str, scale: float, path: str, line: int) -> FloatArray:
    o = order.lower()
    if sorted(o) != ["x", "y", "z"]:
        raise MocapError(
            f"axis order must be a permutation of XYZ; got {order!r}", path=path, line=line
        )
    m = np.eye(3)
    # the first axis is applied first: C = R(last) ... R(first)
    for ch, a in zip(o, angles, strict=True):
        m = elementary(_AXIS[ch], np.array([a * scale]))[0] @ m
    return m


def parse_asf(text: str, *, source: str = "<string>") -> AsfSkeleton:
    """Parse ASF text (see the module doc)."""
    lines = text.splitlines()
    section = ""
    length_unit = 1.0
    angle_scale = math.pi / 180.0
    root = _Bone("root", 1)
    root_order: tuple[str, ...] = ()
    root_axis_order = "XYZ"
    root_orient = [0.0, 0.0, 0.0]
    root_pos = [0.0, 0.0, 0.0]
    bones: list[_Bone] = [root]
    cur: _Bone | None = None
    axis_pending: tuple[list[float], str, int] | None = None
    pending_axes: dict[int, tuple[list[float], str, int]] = {}
    children: dict[str, list[tuple[str, int]]] = {}
    saw_hierarchy = False
    for i, raw in enumerate(lines):
        ln = i + 1
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        key = parts[0].lower()
        if key.startswith(":"):
            section = key
            if section == ":hierarchy":
                saw_hierarchy = True
            continue
        if section == ":units":
            if key == "length":
                (length_unit,) = _floats(parts[1:], 1, "units length", source, ln)
                if not 1e-6 < length_unit < 1e6:
                    raise MocapError(
                        f"units length out of range: {parts[1]!r}", path=source, line=ln
                    )
            elif key == "angle":
                unit = parts[1].lower() if len(parts) > 1 else ""
                if unit not in ("deg", "rad"):
                    raise MocapError(
                        f"units angle must be deg or rad; got {unit!r}", path=source, line=ln
                    )
                angle_scale = math.pi / 180.0 if unit == "deg" else 1.0
        elif section == ":root":
            if key == "order":
                root_order = tuple(p.lower() for p in parts[1:])
                for d in root_order:
                    if d not in _ROT_DOF and d not in _POS_DOF:
                        raise MocapError(f"root order: unknown channel {d!r}", path=source, line=ln)
            elif key == "axis":
                root_axis_order = parts[1] if len(parts) > 1 else ""
            elif key == "position":
                root_pos = _floats(parts[1:], 3, "root position", source, ln)
            elif key == "orientation":
                root_orient = _floats(parts[1:], 3, "root orientation", source, ln)
        elif section == ":bonedata":
            if key == "begin":
                if cur is not None:
                    raise MocapError("'begin' inside a bone (missing 'end')", path=source, line=ln)
                if len(bones) > MAX_JOINTS:
                    raise MocapError(f"more than {MAX_JOINTS} bones", path=source, line=ln)
                cur = _Bone("", ln)
                axis_pending = None
            elif key == "end":
                if cur is None:
                    raise MocapError("'end' without 'begin'", path=source, line=ln)
                if not cur.name:
                    raise MocapError("bone without a name", path=source, line=cur.line)
                if any(b.name == cur.name for b in bones):
                    raise MocapError(f"bone {cur.name!r} defined twice", path=source, line=cur.line)
                if axis_pending is not None:
                    pending_axes[len(bones)] = axis_pending
                bones.append(cur)
                cur = None
            elif cur is None:
                if key != "limits" and not key.startswith("("):
                    raise MocapError(f"{parts[0]!r} outside a bone block", path=source, line=ln)
            elif key == "name":
                if len(parts) != 2:
                    raise MocapError("name: expected one word", path=source, line=ln)
                cur.name = parts[1]
            elif key == "direction":
                dvec = _floats(parts[1:], 3, "direction", source, ln)
                nrm = math.sqrt(sum(v * v for v in dvec))
                if nrm < 1e-9:
                    raise MocapError("direction is a zero vector", path=source, line=ln)
                cur.direction = (dvec[0] / nrm, dvec[1] / nrm, dvec[2] / nrm)
            elif key == "length":
                (cur.length,) = _floats(parts[1:], 1, "length", source, ln)
                if cur.length < 0:
                    raise MocapError(f"length must be >= 0; got {parts[1]!r}", path=source, line=ln)
            elif key == "axis":
                if len(parts) != 5:
                    raise MocapError("axis: expected 'axis a b c ORDER'", path=source, line=ln)
                axis_pending = (_floats(parts[1:4], 3, "axis", source, ln), parts[4], ln)
            elif key == "dof":
                dof = tuple(p.lower() for p in parts[1:])
                for d in dof:
                    if d not in _ROT_DOF and d not in _POS_DOF and d != "l":
                        raise MocapError(
                            f"dof: unknown degree of freedom {d!r}", path=source, line=ln
                        )
                if len(set(dof)) != len(dof):
                    raise MocapError("dof: a degree of freedom given twice", path=source, line=ln)
                if "l" in dof:
                    raise MocapError(
                        "dof 'l' (bone stretch) is not supported", path=source, line=ln
                    )
                cur.dof = dof
            elif key in ("id", "limits", "bodymass", "cofmass") or key.startswith("("):
                pass
            else:
                raise MocapError(f"unknown bone field {parts[0]!r}", path=source, line=ln)
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                continue
            if len(parts) < 2:
                raise MocapError("hierarchy line needs a parent and children", path=source, line=ln)
            children.setdefault(parts[0], []).extend((c, ln) for c in parts[1:])
    if cur is not None:
        raise MocapError(f"bone block at line {cur.line} never ends", path=source, line=len(lines))
    if not saw_hierarchy:
        raise MocapError(
            "no :hierarchy section (the file is cut short?)", path=source, line=len(lines)
        )
    scale = angle_scale
    root.axis = _axis_matrix(root_orient, root_axis_order, scale, source, 1)
    root.direction = (0.0, 0.0, 0.0)
    root.dof = root_order
    root_offset = np.asarray(root_pos)
    for k, (ang, order, ln) in pending_axes.items():
        bones[k].axis = _axis_matrix(ang, order, scale, source, ln)
    index = {b.name: k for k, b in enumerate(bones)}
    parents = [-2] * len(bones)
    parents[0] = -1
    for parent, kids in children.items():
        if parent not in index:
            raise MocapError(f"hierarchy: unknown bone {parent!r}", path=source, line=kids[0][1])
        for c, ln in kids:
            if c not in index:
                raise MocapError(f"hierarchy: unknown bone {c!r}", path=source, line=ln)
            if parents[index[c]] != -2:
                raise MocapError(f"hierarchy: bone {c!r} has two parents", path=source, line=ln)
            parents[index[c]] = index[parent]
    for k, p in enumerate(parents):
        if p == -2:
            raise MocapError(
                f"bone {bones[k].name!r} is not in the hierarchy", path=source, line=bones[k].line
            )
    # depth and cycles
    for k in range(len(bones)):
        depth, j = 0, k
        while parents[j] >= 0:
            j = parents[j]
            depth += 1
            if depth > MAX_DEPTH:
                raise MocapError(
                    f"bone {bones[k].name!r} nested deeper than {MAX_DEPTH} (or a cycle)",
                    path=source,
                    line=bones[k].line,
                )
    return AsfSkeleton(source, bones, parents, 2.54 / length_unit, angle_scale, root_offset)


def parse_amc(
    text: str, skeleton: AsfSkeleton, *, source: str = "<string>", rate_hz: float = CMU_RATE_HZ
) -> MocapClip:
    """Parse AMC text against its skeleton into a :class:`MocapClip`."""
    bones = skeleton.bones
    index = {b.name: k for k, b in enumerate(bones)}
    # columns: every bone's dof in ASF order
    col0: list[int] = []
    ncols = 0
    for b in bones:
        col0.append(ncols)
        ncols += len(b.dof)
    lines = text.splitlines()
    angle_scale = skeleton.angle_scale
    frames: list[FloatArray] = []
    current: FloatArray | None = None
    seen: set[int] = set()
    frame_line = 0
    expected_no = None
    need = {k for k, b in enumerate(bones) if b.dof}

    def close() -> None:
        if current is None:
            return
        missing = need - seen
        if missing:
            names = ", ".join(bones[k].name for k in sorted(missing)[:5])
            raise MocapError(
                f"frame {expected_no} lacks bone(s) {names}", path=source, line=frame_line
            )
        frames.append(current)

    for i, raw in enumerate(lines):
        ln = i + 1
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            kw = s.split()[0].upper()
            if kw == ":RADIANS":
                angle_scale = 1.0
            elif kw == ":DEGREES":
                angle_scale = math.pi / 180.0
            continue
        parts = s.split()
        if len(parts) == 1 and parts[0].isdigit():
            close()
            no = int(parts[0])
            if expected_no is not None and no != expected_no + 1:
                raise MocapError(
                    f"frame number {no} does not follow {expected_no}", path=source, line=ln
                )
            expected_no = no
            if len(frames) + 1 > MAX_FRAMES or (len(frames) + 1) * max(ncols, 1) > MAX_VALUES:
                raise MocapError(f"more than {MAX_FRAMES} frames", path=source, line=ln)
            current = np.zeros(ncols)
            seen = set()
            frame_line = ln
            continue
        if current is None:
            raise MocapError(
                f"expected a frame number before {parts[0][:40]!r}", path=source, line=ln
            )
        k = index.get(parts[0])
        if k is None:
            raise MocapError(
                f"unknown bone {parts[0][:40]!r} (not in the ASF)", path=source, line=ln
            )
        if k in seen:
            raise MocapError(f"bone {parts[0]!r} given twice in one frame", path=source, line=ln)
        dof = bones[k].dof
        vals = _floats(
            parts[1:], len(dof), f"bone {parts[0]!r} ({' '.join(dof) or 'no dof'})", source, ln
        )
        current[col0[k] : col0[k] + len(dof)] = vals
        seen.add(k)
    close()
    if not frames:
        raise MocapError("no frames", path=source, line=len(lines))
    motion = np.vstack(frames)

    # the generic skeleton: one joint per bone, at its start
    n = len(bones)
    cms = skeleton.length_cm
    offsets = np.zeros((n, 3))
    pre = np.zeros((n, 3, 3))
    rot_axes: list[tuple[int, ...]] = []
    rot_cols: list[tuple[int, ...]] = []
    pos_axes: list[tuple[int, ...]] = []
    pos_cols: list[tuple[int, ...]] = []
    root_offset = skeleton.root_offset
    for k, b in enumerate(bones):
        p = skeleton.parents[k]
        if p < 0:
            pre[k] = b.axis
            offsets[k] = root_offset * cms
        else:
            pb = bones[p]
            pre[k] = pb.axis.T @ b.axis
            offsets[k] = pb.axis.T @ (np.asarray(pb.direction) * pb.length * cms)
        # M = Rz·Ry·Rx over the dof present: multiplication order z, y, x
        rots = [(d, c) for c, d in enumerate(b.dof) if d in _ROT_DOF]
        rots.sort(key=lambda dc: -_ROT_DOF[dc[0]])
        rot_axes.append(tuple(_ROT_DOF[d] for d, _ in rots))
        rot_cols.append(tuple(col0[k] + c for _, c in rots))
        poss = [(d, c) for c, d in enumerate(b.dof) if d in _POS_DOF]
        pos_axes.append(tuple(_POS_DOF[d] for d, _ in poss))
        pos_cols.append(tuple(col0[k] + c for _, c in poss))
    # translations are in file units: scale their columns to cm here
    motion = motion.copy()
    for cols in pos_cols:
        for c in cols:
            motion[:, c] *= cms
    return MocapClip(
        source=source,
        fmt="amc",
        names=tuple(b.name for b in bones),
        parents=tuple(skeleton.parents),
        offsets=offsets,
        pre=pre,
        rot_axes=tuple(rot_axes),
        rot_cols=tuple(rot_cols),
        pos_axes=tuple(pos_axes),
        pos_cols=tuple(pos_cols),
        motion=motion,
        angle_scale=angle_scale,
        length_scale=1.0,
        frame_time=1.0 / rate_hz,
    )


def read_asf(path: str) -> AsfSkeleton:
    return parse_asf(read_text(path, "ASF"), source=str(path))


def read_amc(path: str, skeleton: AsfSkeleton, *, rate_hz: float = CMU_RATE_HZ) -> MocapClip:
    return parse_amc(read_text(path, "AMC"), skeleton, source=str(path), rate_hz=rate_hz)


__all__ = ["CMU_RATE_HZ", "AsfSkeleton", "parse_amc", "parse_asf", "read_amc", "read_asf"]
