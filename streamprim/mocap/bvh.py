"""A small strict BVH (Biovision hierarchy) reader.

The format::

    HIERARCHY
    ROOT Hips
    {
        OFFSET 0 0 0
        CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
        JOINT Spine
        {
            OFFSET 0 10 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {
                OFFSET 0 10 0
            }
        }
    }
    MOTION
    Frames: 2
    Frame Time: 0.0333333
    0 90 0 0 0 0 0 0 0
    0 90 0 5 0 0 0 0 0

A joint's rotation channels are applied in the order listed, intrinsically (the listed
order left to right: ``Zrotation Xrotation Yrotation`` is ``Rz·Rx·Ry``); angles in degrees.
Position channels give the joint's translation in its parent's frame and replace the
``OFFSET`` components they name (as the Bandai Namco and most exporters write them: their
values equal the offsets). One ``ROOT`` per file. Lengths are in the file's unit (the
importer infers it from the arm's size). Everything read is bounded (file size, joints,
nesting, frames, values) and checked; anything wrong is one :class:`MocapError` naming the
file and line.
"""

from __future__ import annotations

import math

import numpy as np

from streamprim.mocap.clip import (
    MAX_ABS_VALUE,
    MAX_DEPTH,
    MAX_FRAMES,
    MAX_JOINTS,
    MAX_VALUES,
    MocapClip,
    MocapError,
    read_text,
)

_CHANNELS = {
    "xposition": ("pos", 0),
    "yposition": ("pos", 1),
    "zposition": ("pos", 2),
    "xrotation": ("rot", 0),
    "yrotation": ("rot", 1),
    "zrotation": ("rot", 2),
}


class _Tokens:
    def __init__(self, lines: list[str], path: str) -> None:
        self.toks: list[tuple[str, int]] = []
        for i, line in enumerate(lines):
            self.toks.extend((tok, i + 1) for tok in line.split())
        self.pos = 0
        self.path = path
        self.last_line = len(lines)

    def err(self, msg: str, line: int | None = None) -> MocapError:
        if line is None:
            line = self.toks[self.pos][1] if self.pos < len(self.toks) else self.last_line
        return MocapError(msg, path=self.path, line=line)

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.toks):
            raise self.err(f"file ends inside the hierarchy (expected {what})")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def peek(self) -> str | None:
        return self.toks[self.pos][0] if self.pos < len(self.toks) else None

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok.upper() != word.upper():
            raise self.err(f"expected {word!r}; got {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            v = float(tok)
        except ValueError:
            raise self.err(f"{what}: not a number: {tok!r}", line) from None
        if not math.isfinite(v) or abs(v) > MAX_ABS_VALUE:
            raise self.err(f"{what}: must be finite and below {MAX_ABS_VALUE:g}; got {tok!r}", line)
        return v


def parse_bvh(text: str, *, source: str = "<string>") -> MocapClip:
    """Parse BVH text; raises :class:`MocapError` naming ``source`` and the line."""
    lines = text.splitlines()
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise MocapError("no MOTION section (the file is cut short?)", path=source, line=len(lines))
    toks = _Tokens(lines[:motion_at], source)
    first = toks.peek()
    if first is None or first.upper() != "HIERARCHY":
        raise toks.err(f"expected 'HIERARCHY' at the start; got {first!r}")
    toks.next("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    rot_axes: list[tuple[int, ...]] = []
    rot_cols: list[tuple[int, ...]] = []
    pos_axes: list[tuple[int, ...]] = []
    pos_cols: list[tuple[int, ...]] = []
    ncols = 0

    def joint(parent: int, depth: int, line: int) -> None:
        nonlocal ncols
        if depth > MAX_DEPTH:
            raise toks.err(f"joints nested deeper than {MAX_DEPTH}", line)
        name, nline = toks.next("a joint name")
        if name in ("{", "}"):
            raise toks.err("joint without a name", nline)
        if name in names:
            raise toks.err(f"joint {name!r} defined twice", nline)
        if len(names) >= MAX_JOINTS:
            raise toks.err(f"more than {MAX_JOINTS} joints", nline)
        toks.expect("{")
        toks.expect("OFFSET")
        off = (toks.number("OFFSET x"), toks.number("OFFSET y"), toks.number("OFFSET z"))
        j = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        ra: list[int] = []
        rc: list[int] = []
        pa: list[int] = []
        pc: list[int] = []
        if (toks.peek() or "").upper() == "CHANNELS":
            _, cline = toks.next("CHANNELS")
            count_tok, _ = toks.next("the channel count")
            try:
                count = int(count_tok)
            except ValueError:
                raise toks.err(f"channel count is not an integer: {count_tok!r}", cline) from None
            if not 0 <= count <= 6:
                raise toks.err(f"joint {name!r}: channel count must be 0..6; got {count}", cline)
            seen: set[str] = set()
            for _ in range(count):
                ch, chline = toks.next("a channel name")
                key = ch.lower()
                if key not in _CHANNELS:
                    raise toks.err(
                        f"joint {name!r}: {count} channels declared, but {ch!r} is not a "
                        "channel name (Xposition..Zrotation)",
                        chline,
                    )
                if key in seen:
                    raise toks.err(f"joint {name!r}: channel {ch!r} given twice", chline)
                seen.add(key)
                kind, axis = _CHANNELS[key]
                (ra if kind == "rot" else pa).append(axis)
                (rc if kind == "rot" else pc).append(ncols)
                ncols += 1
        rot_axes.append(tuple(ra))
        rot_cols.append(tuple(rc))
        pos_axes.append(tuple(pa))
        pos_cols.append(tuple(pc))
        while True:
            tok, tline = toks.next("'JOINT', 'End Site' or '}'")
            up = tok.upper()
            if up == "}":
                return
            if up == "JOINT":
                joint(j, depth + 1, tline)
            elif up == "END":
                toks.expect("Site")
                toks.expect("{")
                toks.expect("OFFSET")
                for c in "xyz":
                    toks.number(f"End Site OFFSET {c}")
                toks.expect("}")
            else:
                raise toks.err(f"expected 'JOINT', 'End Site' or '}}'; got {tok!r}", tline)

    root_line = toks.expect("ROOT")
    joint(-1, 0, root_line)
    if toks.peek() is not None:
        tok, line = toks.next("end of hierarchy")
        raise toks.err(f"unexpected {tok!r} after the root joint (one ROOT per file)", line)

    # MOTION header
    i = motion_at + 1

    def header(label: str) -> tuple[str, int]:
        nonlocal i
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise MocapError(f"file ends before '{label}'", path=source, line=len(lines))
        ln = lines[i].strip()
        if not ln.lower().startswith(label.lower()):
            raise MocapError(f"expected '{label} ...'; got {ln[:60]!r}", path=source, line=i + 1)
        i += 1
        return ln[len(label) :].strip(), i

    frames_txt, fline = header("Frames:")
    try:
        n_frames = int(frames_txt)
    except ValueError:
        raise MocapError(
            f"Frames: not an integer: {frames_txt!r}", path=source, line=fline
        ) from None
    if not 1 <= n_frames <= MAX_FRAMES:
        raise MocapError(
            f"Frames: must be 1..{MAX_FRAMES}; got {n_frames}", path=source, line=fline
        )
    if n_frames * max(ncols, 1) > MAX_VALUES:
        raise MocapError(
            f"{n_frames} frames x {ncols} channels is more than {MAX_VALUES} values",
            path=source,
            line=fline,
        )
    ft_txt, tline = header("Frame Time:")
    try:
        frame_time = float(ft_txt)
    except ValueError:
        raise MocapError(f"Frame Time: not a number: {ft_txt!r}", path=source, line=tline) from None
    if not (math.isfinite(frame_time) and 1e-4 <= frame_time <= 1.0):
        raise MocapError(
            f"Frame Time: must be 0.0001..1 s; got {ft_txt!r}", path=source, line=tline
        )
    motion = _motion(lines, i, n_frames, ncols, source)
    return MocapClip(
        source=source,
        fmt="bvh",
        names=tuple(names),
        parents=tuple(parents),
        offsets=np.asarray(offsets, dtype=np.float64),
        pre=np.broadcast_to(np.eye(3), (len(names), 3, 3)).copy(),
        rot_axes=tuple(rot_axes),
        rot_cols=tuple(rot_cols),
        pos_axes=tuple(pos_axes),
        pos_cols=tuple(pos_cols),
        motion=motion,
        angle_scale=math.pi / 180.0,
        length_scale=1.0,
        frame_time=frame_time,
    )


def _motion(lines: list[str], start: int, n_frames: int, ncols: int, source: str) -> np.ndarray:
    data_idx = [k for k in range(start, len(lines)) if lines[k].strip()]
    if len(data_idx) < n_frames:
        raise MocapError(
            f"file is cut short: Frames: says {n_frames}, {len(data_idx)} frame lines follow",
            path=source,
            line=len(lines),
        )
    if len(data_idx) > n_frames:
        k = data_idx[n_frames]
        raise MocapError(
            f"more frame lines than Frames: says ({n_frames})", path=source, line=k + 1
        )
    counts = [len(lines[k].split()) for k in data_idx]
    for k, c in zip(data_idx, counts, strict=True):
        if c != ncols:
            raise MocapError(
                f"expected {ncols} channel values (the hierarchy's channels); got {c}",
                path=source,
                line=k + 1,
            )
    try:
        flat = np.fromstring("\n".join(lines[k] for k in data_idx), dtype=np.float64, sep=" ")
        if flat.size != n_frames * ncols:
            raise ValueError("count")
    except ValueError:
        for k in data_idx:
            for c, v in enumerate(lines[k].split()):
                try:
                    float(v)
                except ValueError:
                    raise MocapError(
                        f"channel {c + 1}: not a number: {v[:40]!r}", path=source, line=k + 1
                    ) from None
        raise MocapError("unreadable frame values", path=source, line=start + 1) from None
    arr = flat.reshape(n_frames, ncols)
    bad = ~np.isfinite(arr) | (np.abs(arr) > MAX_ABS_VALUE)
    if bad.any():
        r, c = (int(x) for x in np.argwhere(bad)[0])
        raise MocapError(
            f"channel {c + 1}: must be finite and below {MAX_ABS_VALUE:g}; got {arr[r, c]!r}",
            path=source,
            line=data_idx[r] + 1,
        )
    return arr


def read_bvh(path: str) -> MocapClip:
    """Read a BVH file (see :func:`parse_bvh`)."""
    return parse_bvh(read_text(path, "BVH"), source=str(path))


__all__ = ["parse_bvh", "read_bvh"]
