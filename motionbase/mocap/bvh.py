"""BVH (Biovision Hierarchy) reader, writer and forward kinematics.

A BVH file has two sections::

    HIERARCHY
    ROOT Hips
    {
        OFFSET 0 0 0
        CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
        JOINT LHipJoint
        {
            OFFSET 0 0 0
            CHANNELS 3 Zrotation Yrotation Xrotation
            ...
            End Site
            {
                OFFSET 0 0 0
            }
        }
    }
    MOTION
    Frames: 534
    Frame Time: 0.008333
    <one line of C numbers per frame>

:func:`parse_bvh` reads the hierarchy token by token (any whitespace and indentation, LF or CRLF,
keywords in any letter case) and the motion section line by line (one frame per non-blank line).
Every problem raises :class:`~motionbase.mocap.errors.MocapFormatError` with the file and the 1-based
line number; no other exception escapes the parser.

End Sites are not joints: they carry no channels, so they are kept apart in
``BvhMotion.end_site_names`` / ``end_site_parents`` / ``end_site_offsets``, each named
``"<parent>_end"`` (``"<parent>_end<k>"`` for the k-th further End Site of the same joint, k = 1, 2 ...).
``joint_names`` lists only ``ROOT`` and ``JOINT`` entries, in file order.

Values are kept as the file has them: rotation channels in degrees, lengths in the file's own unit
(the CMU conversion ``16_11.bvh`` is in ASF length units x 1.0143). :func:`bvh_forward_kinematics`
converts degrees to radians internally and returns positions in the file's length unit.

:func:`format_bvh` / :func:`save_bvh` write an ASF skeleton and its AMC motion as BVH, the format
Blender, Maya and most tools import as is (see the function for the mapping of ASF bones onto BVH
joints).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
import torch
from motionbase.body.rotations import axis_and_angle_to_matrix_33
from torch import nn

from motionbase._validation import check_floating, check_same_device, check_tensor
from motionbase.errors import DataNotFoundError, InputError
from motionbase.mocap.errors import MocapFormatError

__all__ = [
    "BvhMotion",
    "BvhForwardKinematics",
    "CHANNEL_NAMES",
    "parse_bvh",
    "load_bvh",
    "bvh_forward_kinematics",
    "format_bvh",
    "save_bvh",
    "BVH_ROTATION_ORDER",
]

#: Rotation channels the writer gives every joint, in file order: ``R = Ry · Rx · Rz``. Yaw comes
#: first: this Y-up rig turns about Y freely (a walker at any heading), and the order's singular
#: pose (X at ±90°) is a body pitched flat, not a person turned sideways, as Z·Y·X's is.
BVH_ROTATION_ORDER = ("Yrotation", "Xrotation", "Zrotation")

#: The six BVH channel names, canonical spelling.
CHANNEL_NAMES: tuple[str, ...] = (
    "Xposition",
    "Yposition",
    "Zposition",
    "Xrotation",
    "Yrotation",
    "Zrotation",
)
_CHANNEL_BY_LOWER = {c.lower(): c for c in CHANNEL_NAMES}
#: Index of the coordinate axis (x = 0, y = 1, z = 2) a channel moves along or about.
_CHANNEL_AXIS = {c: "XYZ".index(c[0]) for c in CHANNEL_NAMES}
#: Suffix of an End Site name: ``"<parent>_end"``.
END_SITE_SUFFIX = "_end"
_OFFSET_SIZE = 3

_FRAMES_RE = re.compile(r"^frames\s*:\s*(.*)$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^frame\s+time\s*:\s*(.*)$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class BvhMotion:
    """A parsed BVH file.

    Attributes:
        joint_names: ``ROOT``/``JOINT`` names in file order (J entries). End Sites are not in it.
        parents: parent joint index of each joint, ``-1`` for a root (J entries). A parent always
            comes before its children.
        offsets: joint offsets from the parent, file length units.
        channels: the channel names of each joint, in file order, canonical spelling (e.g.
            ``("Zrotation", "Yrotation", "Xrotation")``; ``()`` for a joint without channels).
        channel_names: ``"<joint>.<channel>"`` for every column of ``frames`` (C entries).
        frames: the motion values, one row per frame, as in the file (degrees, file length units).
        frame_time: seconds per frame.
        end_site_names: ``"<parent>_end"`` per End Site (E entries).
        end_site_parents: joint index each End Site hangs from.
        end_site_offsets: End Site offsets from their joint.
        path: the file the motion was read from (``"<string>"`` for text).

    Shapes:
        - offsets: (J, 3) float64
        - frames: (T, C) float64
        - end_site_offsets: (E, 3) float64
    """

    joint_names: list[str]
    parents: list[int]
    offsets: torch.Tensor
    channels: list[tuple[str, ...]]
    channel_names: list[str]
    frames: torch.Tensor
    frame_time: float
    end_site_names: list[str]
    end_site_parents: list[int]
    end_site_offsets: torch.Tensor
    path: str = "<string>"

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    @property
    def num_joints(self) -> int:
        """J, the number of ROOT/JOINT entries."""
        return len(self.joint_names)

    @property
    def num_channels(self) -> int:
        """C, the number of values per frame."""
        return len(self.channel_names)

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.frames.shape[0])

    @property
    def channel_starts(self) -> list[int]:
        """Column of ``frames`` where each joint's channels begin (J entries)."""
        starts, c = [], 0
        for ch in self.channels:
            starts.append(c)
            c += len(ch)
        return starts

    def channel_index(self, joint: str, channel: str) -> int:
        """Column of ``frames`` holding ``channel`` of ``joint`` (e.g. ``("Hips", "Xposition")``).

        Raises:
            KeyError: no such joint or channel.
        """
        key = f"{joint}.{_CHANNEL_BY_LOWER.get(channel.lower(), channel)}"
        try:
            return self.channel_names.index(key)
        except ValueError:
            raise KeyError(f"no channel {key!r} in this BVH motion") from None


# --------------------------------------------------------------------------------------------------
# parsing


class _Lines:
    """Token reader over the hierarchy; knows the 1-based line of every token."""

    def __init__(self, lines: list[str], path: str):
        self.lines = lines
        self.path = path
        self.row = 0  # 0-based index of the current line
        self.toks: list[str] = lines[0].split() if lines else []
        self.col = 0

    @property
    def eof_line(self) -> int:
        return _eof_line(self.lines)

    def _skip_blank(self) -> None:
        while self.col >= len(self.toks) and self.row + 1 < len(self.lines):
            self.row += 1
            self.toks = self.lines[self.row].split()
            self.col = 0

    def peek(self) -> tuple[str | None, int]:
        """The next token and its line (``None`` and the last line at end of file)."""
        self._skip_blank()
        if self.col >= len(self.toks):
            return None, self.eof_line
        return self.toks[self.col], self.row + 1

    def next(self, expected: str) -> tuple[str, int]:
        tok, line = self.peek()
        if tok is None:
            raise MocapFormatError(self.path, line, f"expected {expected}, reached end of file")
        self.col += 1
        return tok, line

    def rest_of_line(self) -> list[str]:
        """Consume and return the tokens left on the current line."""
        rest = self.toks[self.col:]
        self.col = len(self.toks)
        return rest

    def expect(self, word: str) -> int:
        tok, line = self.next(f"'{word}'")
        if tok.lower() != word.lower():
            raise MocapFormatError(self.path, line, f"expected '{word}', got {tok!r}")
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        return _parse_float(tok, self.path, line, what)


def _eof_line(lines: list[str]) -> int:
    """1-based number of the last line (a final newline does not start another line)."""
    n = len(lines) - 1 if len(lines) > 1 and not lines[-1] else len(lines)
    return max(n, 1)


def _parse_float(tok: str, path: str, line: int, what: str) -> float:
    try:
        v = _strict_float(tok)
    except ValueError:
        raise MocapFormatError(path, line, f"expected {what} (a number), got {tok!r}") from None
    if not math.isfinite(v):
        raise MocapFormatError(path, line, f"expected {what} (a finite number), got {tok!r}")
    return v


def _parse_hierarchy(r: _Lines):
    """Parse ``ROOT ... { ... }`` blocks up to ``MOTION``; iterative (no recursion limit)."""
    path = r.path
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    ends: list[tuple[str, int, list[float]]] = []
    end_count: dict[int, int] = {}
    seen: dict[str, int] = {}

    def offset(what: str) -> list[float]:
        r.expect("OFFSET")
        return [r.number(f"{'xyz'[k]} value of the OFFSET of {what}") for k in range(_OFFSET_SIZE)]

    def open_joint(kind: str, parent: int, kw_line: int) -> None:
        rest = r.rest_of_line()  # the name is the rest of the keyword's line (may contain spaces)
        if rest and rest[-1] == "{":
            rest = rest[:-1]
            opened = True
        else:
            opened = False
        if not rest:
            raise MocapFormatError(path, kw_line, f"expected a name after {kind}")
        name = " ".join(rest)
        if name in seen:
            raise MocapFormatError(
                path, kw_line,
                f"expected a unique joint name, {name!r} was already defined at line {seen[name]}",
            )
        seen[name] = kw_line
        if not opened:
            r.expect("{")
        off = offset(f"joint {name!r}")
        r.expect("CHANNELS")
        n_tok, n_line = r.next(f"the channel count of joint {name!r}")
        try:
            n = _strict_int(n_tok)
        except ValueError:
            raise MocapFormatError(
                path, n_line,
                f"expected the channel count of joint {name!r} (an integer 0..{len(CHANNEL_NAMES)}), got {n_tok!r}",
            ) from None
        if not 0 <= n <= len(CHANNEL_NAMES):
            raise MocapFormatError(
                path, n_line,
                f"expected a channel count of 0..{len(CHANNEL_NAMES)} for joint {name!r}, got {n}",
            )
        chs: list[str] = []
        for k in range(n):
            tok, line = r.next(f"channel {k + 1} of {n} of joint {name!r}")
            canon = _CHANNEL_BY_LOWER.get(tok.lower())
            if canon is None:
                raise MocapFormatError(
                    path, line,
                    f"expected channel {k + 1} of {n} of joint {name!r} to be one of "
                    f"{', '.join(CHANNEL_NAMES)}, got {tok!r} (bad channel count or unknown channel name)",
                )
            if canon in chs:
                raise MocapFormatError(
                    path, line, f"expected distinct channels for joint {name!r}, {canon} is repeated"
                )
            chs.append(canon)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        channels.append(tuple(chs))
        stack.append((len(names) - 1, kw_line))

    stack: list[tuple[int, int]] = []  # (joint index, line of its keyword)
    while True:
        tok, line = r.peek()
        if not stack:
            if tok is not None and tok.lower() == "root":
                open_joint("ROOT", -1, r.next("ROOT")[1])
                continue
            if tok is not None and tok.lower() == "motion":
                if not names:
                    raise MocapFormatError(path, line, "expected at least one ROOT before MOTION")
                return names, parents, offsets, channels, ends
            if tok is None:
                raise MocapFormatError(path, line, "expected a MOTION section, reached end of file")
            want = "ROOT or MOTION" if names else "ROOT"
            raise MocapFormatError(path, line, f"expected {want}, got {tok!r} (unbalanced braces?)")
        joint, open_line = stack[-1]
        if tok is None:
            raise MocapFormatError(
                path, line,
                f"expected '}}' closing joint {names[joint]!r} opened at line {open_line} "
                "(unbalanced braces), reached end of file",
            )
        low = tok.lower()
        if low == "motion":
            raise MocapFormatError(
                path, line,
                f"expected '}}' closing joint {names[joint]!r} opened at line {open_line} "
                "(unbalanced braces), got MOTION",
            )
        if low == "joint":
            open_joint("JOINT", joint, r.next("JOINT")[1])
        elif low == "end":
            r.next("End Site")
            r.expect("Site")
            r.expect("{")
            k = end_count.get(joint, 0)
            end_count[joint] = k + 1
            end_name = names[joint] + END_SITE_SUFFIX + (str(k) if k else "")
            ends.append((end_name, joint, offset(f"End Site of {names[joint]!r}")))
            r.expect("}")
        elif low == "}":
            r.next("'}'")
            stack.pop()
        else:
            raise MocapFormatError(
                path, line,
                f"expected JOINT, End Site or '}}' inside joint {names[joint]!r}, got {tok!r}",
            )


def _header_value(lines: list[str], row: int, path: str, regex: re.Pattern, what: str) -> tuple[str, int]:
    """Find the next non-blank line at/after ``row``; it must match ``regex``. Returns (value, next row)."""
    while row < len(lines) and not lines[row].strip():
        row += 1
    if row >= len(lines):
        raise MocapFormatError(path, _eof_line(lines), f"expected '{what}', reached end of file")
    m = regex.match(lines[row].strip())
    if m is None:
        raise MocapFormatError(path, row + 1, f"expected '{what} <value>', got {lines[row].strip()[:60]!r}")
    return m.group(1).strip(), row + 1


def parse_bvh(text: str, path: str | Path = "<string>") -> BvhMotion:
    """Parse the text of a BVH file.

    Args:
        text: the whole file (LF, CRLF or mixed line endings).
        path: name used in error messages and stored in :attr:`BvhMotion.path`.

    Returns:
        a :class:`BvhMotion` with float64 tensors on the CPU.

    Shapes:
        - output.offsets: (J, 3); output.frames: (T, C); output.end_site_offsets: (E, 3)

    Raises:
        MocapFormatError: missing ``HIERARCHY`` or ``MOTION``, unbalanced braces, a bad channel count
            or unknown channel name, a non-numeric or non-finite value, a frame line with the wrong
            number of values, fewer (or more) frame lines than ``Frames:`` declares, a bad
            ``Frames:`` or ``Frame Time:``. The message gives the file and the 1-based line.
    """
    path = str(path)
    if not isinstance(text, str):
        raise MocapFormatError(path, None, f"expected the BVH text as str, got {type(text).__name__}")
    if text.startswith("\ufeff"):
        text = text[1:]
    # Split on '\n' only (so line numbers match editors); a trailing '\r' is whitespace to split().
    lines = text.split("\n")
    r = _Lines(lines, path)
    tok, line = r.peek()
    if tok is None or tok.lower() != "hierarchy":
        got = "an empty file" if tok is None else repr(tok)
        raise MocapFormatError(path, line, f"expected 'HIERARCHY' at the start of the file, got {got}")
    r.next("HIERARCHY")
    names, parents, offsets, channels, ends = _parse_hierarchy(r)

    # MOTION keyword: peek() left the reader on it.
    _, motion_line = r.next("MOTION")
    extra = r.rest_of_line()
    if extra:
        raise MocapFormatError(path, motion_line, f"expected nothing after MOTION on its line, got {extra[0]!r}")
    value, row = _header_value(lines, motion_line, path, _FRAMES_RE, "Frames:")
    try:
        n_frames = _strict_int(value)
    except ValueError:
        raise MocapFormatError(path, row, f"expected a non-negative integer after 'Frames:', got {value!r}") from None
    if n_frames < 0:
        raise MocapFormatError(path, row, f"expected a non-negative integer after 'Frames:', got {n_frames}")
    value, row = _header_value(lines, row, path, _FRAME_TIME_RE, "Frame Time:")
    try:
        frame_time = _strict_float(value)
    except ValueError:
        raise MocapFormatError(path, row, f"expected a positive number after 'Frame Time:', got {value!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0.0):
        raise MocapFormatError(path, row, f"expected a positive number after 'Frame Time:', got {value!r}")

    n_channels = sum(len(c) for c in channels)
    rows: list[list[float]] = []
    for i in range(row, len(lines)):
        toks = lines[i].split()
        if not toks:
            continue
        if len(rows) == n_frames:
            raise MocapFormatError(
                path, i + 1, f"expected end of file after the {n_frames} frames declared by 'Frames:', got more"
            )
        if len(toks) != n_channels:
            raise MocapFormatError(
                path, i + 1,
                f"expected {n_channels} values in frame {len(rows) + 1}, got {len(toks)}",
            )
        try:
            vals = [_strict_float(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise MocapFormatError(
                path, i + 1, f"expected a number in frame {len(rows) + 1}, got {bad!r}"
            ) from None
        if not all(map(math.isfinite, vals)):
            bad = next(t for t, v in zip(toks, vals) if not math.isfinite(v))
            raise MocapFormatError(
                path, i + 1, f"expected a finite number in frame {len(rows) + 1}, got {bad!r}"
            )
        rows.append(vals)
    if len(rows) < n_frames:
        raise MocapFormatError(
            path, _eof_line(lines),
            f"expected {n_frames} frames as 'Frames:' declares, found {len(rows)} (file truncated?)",
        )

    channel_names = [f"{n}.{c}" for n, chs in zip(names, channels) for c in chs]
    frames = torch.tensor(rows, dtype=torch.float64).reshape(n_frames, n_channels)
    return BvhMotion(
        joint_names=names,
        parents=parents,
        offsets=torch.tensor(offsets, dtype=torch.float64).reshape(len(names), _OFFSET_SIZE),
        channels=channels,
        channel_names=channel_names,
        frames=frames,
        frame_time=frame_time,
        end_site_names=[e[0] for e in ends],
        end_site_parents=[e[1] for e in ends],
        end_site_offsets=torch.tensor([e[2] for e in ends], dtype=torch.float64).reshape(len(ends), _OFFSET_SIZE),
        path=path,
    )


def _strict_float(tok: str) -> float:
    """``float(tok)`` without Python's extras that no BVH writer emits (``1_000``, non-ASCII digits)."""
    if "_" in tok or not tok.isascii():
        raise ValueError(tok)
    return float(tok)


def _strict_int(tok: str) -> int:
    """``int(tok)`` for plain ASCII decimal integers only."""
    if "_" in tok or not tok.isascii():
        raise ValueError(tok)
    return int(tok)


def _is_float(tok: str) -> bool:
    try:
        _strict_float(tok)
    except ValueError:
        return False
    return True


def load_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file from disk (see :func:`parse_bvh`).

    Shapes:
        - output.offsets: (J, 3); output.frames: (T, C); output.end_site_offsets: (E, 3)

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: it cannot be read (a folder, no permission); the message names it.
        MocapFormatError: the file is not valid BVH (including non-UTF-8 bytes).
    """
    p = Path(path)
    if not p.exists():
        raise DataNotFoundError(f"BVH file not found: {p}")
    try:
        raw = p.read_bytes()
    except OSError as e:  # a folder, no permission, an I/O error
        raise InputError(f"cannot read BVH file {p}: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise MocapFormatError(p, line, f"expected UTF-8/ASCII text, got byte 0x{raw[e.start]:02x}") from None
    return parse_bvh(text, p)


# --------------------------------------------------------------------------------------------------
# forward kinematics


class BvhForwardKinematics(nn.Module):
    """World positions of the joints (and End Sites) of a BVH hierarchy from channel values.

    Standard BVH kinematics: the local transform of joint j is
    ``translate(offset_j + position channels) · R_j`` with ``R_j`` the product of its rotation
    channels in the listed order (``Zrotation Yrotation Xrotation`` → ``R = Rz @ Ry @ Rx``, angles in
    degrees); the global transform is ``G_j = G_parent · local_j``. Vectorised over frames and over
    the joints of one tree depth; differentiable in the channel values.

    The offsets are buffers (``.to()`` moves them); the output follows the dtype of ``frames``.

    Args:
        motion: the parsed file whose hierarchy is used (its frames are not stored).
        include_end_sites: also return the End Site positions, after the joints.

    Shapes:
        - frames: (..., C)
        - output: (..., J, 3), or (..., J + E, 3) with ``include_end_sites``
    """

    def __init__(self, motion: BvhMotion, include_end_sites: bool = False):
        super().__init__()
        self.num_channels = motion.num_channels
        self.include_end_sites = bool(include_end_sites)
        J = motion.num_joints
        self.register_buffer("offsets", motion.offsets.clone())
        self.register_buffer("end_site_offsets", motion.end_site_offsets.clone())
        self.register_buffer("end_site_parents", torch.tensor(motion.end_site_parents, dtype=torch.long))

        # Rotation channels: frame column, unit axis, (joint, slot) position in the padded stack.
        rot_cols, rot_axes, rot_joint, rot_slot = [], [], [], []
        # Position channels: frame column, joint, axis.
        pos_cols, pos_joint, pos_axis = [], [], []
        slots = [0] * J
        for j, (start, chs) in enumerate(zip(motion.channel_starts, motion.channels)):
            for k, ch in enumerate(chs):
                if ch.endswith("rotation"):
                    rot_cols.append(start + k)
                    axis = [0.0, 0.0, 0.0]
                    axis[_CHANNEL_AXIS[ch]] = 1.0
                    rot_axes.append(axis)
                    rot_joint.append(j)
                    rot_slot.append(slots[j])
                    slots[j] += 1
                else:
                    pos_cols.append(start + k)
                    pos_joint.append(j)
                    pos_axis.append(_CHANNEL_AXIS[ch])
        self.max_rotations = max(slots, default=0)
        long = dict(dtype=torch.long)
        self.register_buffer("rot_cols", torch.tensor(rot_cols, **long))
        self.register_buffer("rot_axes", torch.tensor(rot_axes, dtype=torch.float64).reshape(-1, 3))
        # slot s of joint j in the (J * max_rotations) stack of elementary rotations
        rot_flat = [j * self.max_rotations + s for j, s in zip(rot_joint, rot_slot)]
        self.register_buffer("rot_flat", torch.tensor(rot_flat, **long))
        self.register_buffer("pos_cols", torch.tensor(pos_cols, **long))
        self.register_buffer("pos_flat", torch.tensor([j * 3 + a for j, a in zip(pos_joint, pos_axis)], **long))

        # Tree levels: joints of equal depth are processed together; parents precede children.
        depth = []
        for p in motion.parents:
            depth.append(0 if p < 0 else depth[p] + 1)
        levels = [[j for j in range(J) if depth[j] == d] for d in range(max(depth, default=-1) + 1)]
        pos_in_level = {}
        for lv in levels:
            for i, j in enumerate(lv):
                pos_in_level[j] = i
        self._levels = len(levels)
        for d, lv in enumerate(levels):
            self.register_buffer(f"level{d}_joints", torch.tensor(lv, **long))
            self.register_buffer(
                f"level{d}_parents", torch.tensor([pos_in_level[motion.parents[j]] if d else 0 for j in lv], **long)
            )
        order = [j for lv in levels for j in lv]
        inverse = [0] * J
        for i, j in enumerate(order):
            inverse[j] = i
        self.register_buffer("inverse_order", torch.tensor(inverse, **long))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """Joint (and End Site) positions; see the class docstring for the shapes.

        Raises:
            ShapeError: ``frames`` does not end in C channels.
            DTypeError: ``frames`` is not floating point.
            DeviceError: ``frames`` is not on the module's device (move one with ``.to()``).
        """
        check_tensor(frames, "frames", min_ndim=1, trailing=(self.num_channels,))
        check_floating(frames, "frames")
        check_same_device(("BvhForwardKinematics buffers", self.offsets), ("frames", frames))
        dt = frames.dtype
        batch = frames.shape[:-1]
        J = self.offsets.shape[0]
        K = self.max_rotations

        # local translation t_j = offset_j + (Xposition, Yposition, Zposition)_j
        trans = self.offsets.to(dtype=dt).expand(*batch, J, 3).reshape(*batch, J * 3)
        if self.pos_cols.numel():
            add = torch.zeros_like(trans).index_add(-1, self.pos_flat, frames[..., self.pos_cols])
            trans = trans + add
        trans = trans.reshape(*batch, J, 3)

        # R_j = R_axis1(θ1) @ R_axis2(θ2) @ ...  (channels in file order; identity pads the rest)
        eye = torch.eye(3, device=frames.device, dtype=dt)
        rot = eye.expand(*batch, J * max(K, 1), 3, 3)
        if self.rot_cols.numel():
            theta = torch.deg2rad(frames[..., self.rot_cols])
            axes = self.rot_axes.to(dtype=dt).expand(*theta.shape, 3)
            elem = axis_and_angle_to_matrix_33(axes, theta)  # (..., Crot, 3, 3)
            index = self.rot_flat.view(*([1] * len(batch)), -1, 1, 1).expand(*batch, -1, 3, 3)
            rot = rot.scatter(-3, index, elem)
        rot = rot.reshape(*batch, J, max(K, 1), 3, 3)
        local = rot[..., 0, :, :]
        for k in range(1, K):
            local = local @ rot[..., k, :, :]

        # G_j = G_parent @ R_j ;  p_j = p_parent + G_parent @ t_j   (one tree level at a time)
        g_levels, p_levels = [], []
        for d in range(self._levels):
            joints = getattr(self, f"level{d}_joints")
            r_l, t_l = local[..., joints, :, :], trans[..., joints, :]
            if d == 0:
                g, p = r_l, t_l
            else:
                par = getattr(self, f"level{d}_parents")
                g_par, p_par = g_levels[-1][..., par, :, :], p_levels[-1][..., par, :]
                g = g_par @ r_l
                p = p_par + (g_par @ t_l.unsqueeze(-1)).squeeze(-1)
            g_levels.append(g)
            p_levels.append(p)
        inv = self.inverse_order
        glob = torch.cat(g_levels, dim=-3)[..., inv, :, :]
        pos = torch.cat(p_levels, dim=-2)[..., inv, :]
        if not self.include_end_sites or self.end_site_parents.numel() == 0:
            return pos

        # End Site e: p_e = p_parent + G_parent @ offset_e
        ep = self.end_site_parents
        eoff = self.end_site_offsets.to(dtype=dt)
        ends = pos[..., ep, :] + (glob[..., ep, :, :] @ eoff.unsqueeze(-1)).squeeze(-1)
        return torch.cat([pos, ends], dim=-2)


def bvh_forward_kinematics(
    motion: BvhMotion,
    frames: torch.Tensor | None = None,
    include_end_sites: bool = False,
) -> torch.Tensor:
    """World positions of the BVH joints for each frame (see :class:`BvhForwardKinematics`).

    Args:
        motion: the parsed BVH file (its hierarchy, and its frames when ``frames`` is None).
        frames: channel values to pose the hierarchy with (degrees / file length units), any device
            and floating dtype; defaults to ``motion.frames``.
        include_end_sites: append the End Site positions after the J joints.

    Returns:
        joint positions in the file's length unit, world frame of the file.

    Shapes:
        - frames: (..., C), default (T, C)
        - output: (..., J, 3), or (..., J + E, 3) with ``include_end_sites``

    Raises:
        ShapeError: ``frames`` does not end in C = ``motion.num_channels``.
        DTypeError: ``frames`` is not a floating-point tensor.
    """
    if frames is None:
        frames = motion.frames
    check_tensor(frames, "frames", min_ndim=1, trailing=(motion.num_channels,))
    return BvhForwardKinematics(motion, include_end_sites=include_end_sites).to(frames.device)(frames)



# --------------------------------------------------------------------------------------------------
# writer


def _elementary(axis: str, angle: torch.Tensor) -> torch.Tensor:
    """Right-handed rotation about the world axis ``axis`` ("x", "y" or "z") by ``angle`` radians.

    Shapes:
        angle: (...,) → (..., 3, 3).
    """
    v = torch.zeros(angle.shape + (3,), dtype=angle.dtype)
    v[..., "xyz".index(axis)] = 1.0
    return axis_and_angle_to_matrix_33(v, angle)


def _asf_euler(angles: dict[str, torch.Tensor], order: str) -> torch.Tensor:
    """``R_last · … · R_first`` for axes applied in ``order`` (ASF ``axis XYZ`` → ``Rz · Ry · Rx``).

    Shapes:
        angles: axis → (...,) radians → (..., 3, 3).
    """
    R = None
    for ax in order.lower():
        E = _elementary(ax, angles[ax])
        R = E if R is None else E @ R
    return R


def format_bvh(asf, poses: torch.Tensor, fps: float) -> str:
    """BVH text of an ASF skeleton moving as AMC poses.

    The mapping (docs/design.md §3's ASF convention, ``G = G_parent · L``, ``L = C · M · C⁻¹``): every ASF bone
    becomes a BVH joint at the bone's start (its parent's end) whose rotation channels are the
    bone's local rotation ``L`` (:data:`BVH_ROTATION_ORDER`, degrees, ``L = Ry · Rx · Rz``;
    zero for bones without DOFs), whose OFFSET is its parent bone's vector ``length · direction``
    (the rest pose is the ASF's, every rotation the identity), and leaf bones end in an End Site at
    their own vector. The root has 6 channels (``Xposition Yposition Zposition`` then the three
    rotations) from the AMC root channels, its OFFSET is the ASF's root position. Lengths are in
    metres (ASF units × ``metres_per_unit``), Y up as in the ASF. Angles of a channel are kept
    continuous over time (no ±180° jumps).

    Args:
        asf: the :class:`~motionbase.mocap.asf.AsfData`.
        poses: AMC channels (degrees, ASF length units) in :func:`~motionbase.mocap.asf.amc_channel_names` order.
        fps: frames per second (``Frame Time: 1 / fps``).

    Shapes:
        poses: (T, C) → str.

    Raises:
        ShapeError: ``poses`` not (T, C) for this skeleton. ConfigError: a bad ``fps``.
    """
    from motionbase.body.rotations import matrix_to_euler_angles

    from motionbase.errors import ConfigError
    from motionbase.mocap.asf import amc_channel_names

    names = amc_channel_names(asf)
    check_tensor(poses, "poses", shape=("T", len(names)))
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < math.inf:
        raise ConfigError(f"fps must be a positive finite number, got {fps!r}")
    P = poses.detach().to("cpu", torch.float64)
    T = P.shape[0]
    col = {n: i for i, n in enumerate(names)}
    s = asf.metres_per_unit
    to_rad = math.pi / 180.0 if asf.angles_in_degrees else 1.0
    zero = torch.zeros(T, dtype=torch.float64)

    def channel(n: str) -> torch.Tensor:
        return P[:, col[n]] if n in col else zero

    def euler_degrees(R: torch.Tensor) -> torch.Tensor:
        # R = Ry(a) Rx(b) Rz(c): pytorch3d's "YXZ" convention (BVH_ROTATION_ORDER); then unwrapped over time
        ang = torch.rad2deg(matrix_to_euler_angles(R, "YXZ"))
        if T > 1:
            d = torch.diff(ang, dim=0)
            ang[1:] = ang[:1] + torch.cumsum(d - 360.0 * torch.round(d / 360.0), dim=0)
        return ang

    # the root: G = orientation · R(rotation channels in their order)
    root = asf.root
    rot_order = "".join(c[1] for c in (c.lower() for c in root.order) if c.startswith("r"))
    orient = _asf_euler({a: torch.tensor(v * to_rad, dtype=torch.float64) for a, v in zip("xyz", root.orientation)},
                        root.axis)
    G = _asf_euler({a: channel(f"root.r{a}") * to_rad for a in "xyz"}, rot_order) if rot_order else torch.eye(3, dtype=torch.float64).expand(T, 3, 3)
    columns = [torch.stack([channel(f"root.t{a}") * s for a in "xyz"], -1), euler_degrees(orient @ G)]
    # every bone: L = C · M · Cᵀ with M the DOF rotations applied in their listed order
    bones = {b.name: b for b in asf.bones}
    children: dict[str, list[str]] = {}
    for parent, kids in asf.hierarchy:
        children.setdefault(parent, []).extend(kids)
    local: dict[str, torch.Tensor] = {}
    for b in asf.bones:
        C = _asf_euler({a: torch.tensor(v * to_rad, dtype=torch.float64) for a, v in zip("xyz", b.axis)}, b.axis_order)
        M = torch.eye(3, dtype=torch.float64).expand(T, 3, 3)
        for d in b.dof:
            if d.startswith("r"):
                M = _elementary(d[1], channel(f"{b.name}.{d}") * to_rad) @ M
        local[b.name] = C @ M @ C.transpose(0, 1)

    def vec(name: str) -> tuple[float, float, float]:
        b = bones[name]
        return tuple(b.length * s * c for c in b.direction)

    lines = ["HIERARCHY", "ROOT root", "{",
             "  OFFSET " + " ".join(f"{v * s:.6f}" for v in root.position),
             "  CHANNELS 6 Xposition Yposition Zposition " + " ".join(BVH_ROTATION_ORDER)]
    order: list[str] = []

    def write(name: str, offset: tuple[float, float, float], depth: int) -> None:
        pad = "  " * depth
        order.append(name)
        lines.extend([f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET " + " ".join(f"{v:.6f}" for v in offset),
                      f"{pad}  CHANNELS 3 " + " ".join(BVH_ROTATION_ORDER)])
        kids = children.get(name, [])
        for k in kids:
            write(k, vec(name), depth + 1)
        if not kids:
            end = vec(name)
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET " + " ".join(f"{v:.6f}" for v in end),
                          f"{pad}  }}"])
        lines.append(f"{pad}}}")

    for k in children.get("root", []):
        write(k, (0.0, 0.0, 0.0), 1)  # the root's children start where it is
    lines.append("}")
    columns += [euler_degrees(local[n]) for n in order]
    values = torch.cat(columns, dim=1)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values.tolist()]
    return "\n".join(lines) + "\n"


def save_bvh(path: str | Path, asf, poses: torch.Tensor, fps: float) -> Path:
    """Write :func:`format_bvh` to ``path`` (through a temporary file, renamed)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(format_bvh(asf, poses, fps), encoding="utf-8")
    tmp.replace(p)
    return p
