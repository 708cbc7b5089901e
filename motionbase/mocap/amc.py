"""Acclaim AMC motion files: reader, writer and the :class:`Motion` container.

Values stay in AMC units (degrees, ASF length units) in a ``(T, C)`` float64 tensor whose columns
follow :func:`~motionbase.mocap.asf.amc_channel_layout` (root first, then the bones with DOFs in
ASF order), whatever the bone order inside the file's frames.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Union

import numpy as np
import torch

from motionbase.errors import ConfigError, DataNotFoundError, InputError, ShapeError
from motionbase.mocap.asf import AsfData, ascii_int, amc_channel_layout, amc_channel_names
from motionbase.mocap.errors import MocapFormatError

if TYPE_CHECKING:  # pragma: no cover
    from motionbase.body.skeleton import Skeleton

__all__ = ["Motion", "parse_amc", "load_amc", "save_amc", "format_amc", "CMU_FPS"]

#: Frame rate of every CMU AMC file.
CMU_FPS = 120.0

SkeletonLike = Union[AsfData, "Skeleton"]


def _asf_of(skel: SkeletonLike) -> AsfData:
    if isinstance(skel, AsfData):
        return skel
    asf = getattr(skel, "asf", None)
    if not isinstance(asf, AsfData):
        raise TypeError(f"expected an AsfData or a Skeleton built from one, got {type(skel).__name__}")
    return asf


@dataclass(frozen=True)
class Motion:
    """A motion in AMC units.

    Attributes:
        poses: (T, C) float64 tensor, columns named by ``channel_names`` (degrees, ASF lengths).
        channel_names: the C channel names ``"bone.dof"``.
        fps: frames per second (120 for CMU).
        first_frame: the frame number of the first row in the file (CMU: 1).
        path: the source file, if any.
    """

    poses: torch.Tensor
    channel_names: tuple[str, ...]
    fps: float = CMU_FPS
    first_frame: int = 1
    path: str = field(default="<memory>", compare=False)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.n_frames / self.fps

    def frames(self, start: int | None = None, stop: int | None = None) -> "Motion":
        """Rows ``start:stop`` (0-based, like Python slicing); ``first_frame`` follows.

        Raises:
            InputError: the range selects no frame.
        """
        idx = range(self.n_frames)[slice(start, stop)]
        if len(idx) == 0:
            raise InputError(f"frame range {start}:{stop} of a {self.n_frames}-frame motion is empty")
        return replace(self, poses=self.poses[idx.start : idx.stop], first_frame=self.first_frame + idx.start)

    def resample(self, fps: float) -> "Motion":
        """The motion at another frame rate, by linear interpolation in time.

        Angles are unwrapped over time before interpolating, so a channel crossing ±180° does not
        sweep through 0. When ``self.fps / fps`` is an integer this is plain subsampling.

        Shapes:
            poses: (T, C) → (T', C) with T' = floor((T − 1) · fps / self.fps) + 1.

        Raises:
            ConfigError: ``fps`` is not a positive, finite number.
        """
        if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not (fps > 0 and math.isfinite(fps)):
            raise ConfigError(f"fps must be positive and finite, got {fps}")
        ratio = self.fps / fps
        if abs(ratio - round(ratio)) < 1e-9:
            return replace(self, poses=self.poses[:: int(round(ratio))].clone(), fps=float(fps))
        t_new = torch.arange(0, (self.n_frames - 1) / self.fps + 1e-12, 1.0 / fps, dtype=torch.float64)
        pos = t_new * self.fps
        i0 = pos.floor().long().clamp(max=self.n_frames - 1)
        i1 = (i0 + 1).clamp(max=self.n_frames - 1)
        w = (pos - i0.to(pos.dtype)).unsqueeze(-1).to(self.poses.dtype)
        rot = torch.tensor([not n.endswith(("tx", "ty", "tz")) for n in self.channel_names])
        x = self.poses.clone()
        # unwrap angle channels (degrees) over time: x_t ← x_t − 360·round((x_t − x_{t−1})/360) cumulatively
        d = torch.diff(x[:, rot], dim=0)
        x[1:, rot] = x[:1, rot] + torch.cumsum(d - 360.0 * torch.round(d / 360.0), dim=0)
        # x(t) = (1 − w) x_{i0} + w x_{i1}
        out = (1 - w) * x[i0] + w * x[i1]
        return replace(self, poses=out, fps=float(fps))

    def channel(self, name: str) -> torch.Tensor:
        """Column ``name`` (e.g. ``"lfemur.rx"``) as a (T,) tensor."""
        try:
            return self.poses[:, self.channel_names.index(name)]
        except ValueError:
            raise KeyError(f"no channel {name!r}") from None


def parse_amc(text: str, skeleton: SkeletonLike, path: str | Path = "<string>", fps: float = CMU_FPS) -> Motion:
    """Parse the text of an AMC file against its skeleton.

    Accepts LF/CRLF, ``#`` comments, blank lines and any bone order within a frame. Every frame must
    list every bone with DOFs exactly once, with as many values as the bone's ``dof`` line.
    ``:RADIANS`` files are converted to degrees.

    Raises:
        MocapFormatError: truncated frame, unknown bone, wrong value count, non-numeric value, frame
            numbers out of order, header after frames, no frames.
    """
    path = str(path)
    asf = _asf_of(skeleton)
    layout = amc_channel_layout(asf)
    slots: dict[str, tuple[int, int]] = {}
    offset = 0
    for bone, dofs in layout:
        slots[bone] = (offset, len(dofs))
        offset += len(dofs)
    n_channels = offset
    no_dof_bones = {b.name for b in asf.bones if not b.dof}

    rows: list[list[float]] = []
    row: list[float] | None = None
    seen: set[str] = set()
    frame_no: int | None = None
    frame_line = 0
    first_frame = 1
    radians = False

    def close_frame(at_line: int) -> None:
        if row is not None and len(seen) != len(slots):
            missing = [b for b, _ in layout if b not in seen]
            raise MocapFormatError(
                path, at_line, f"frame {frame_no} (started at line {frame_line}) to list every DOF bone; missing {missing}"
            )

    lines = text.splitlines()
    for lineno, raw in enumerate(lines, 1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        if s[0] == ":":
            if frame_no is not None:
                raise MocapFormatError(path, lineno, f"frame data, got header keyword {s!r} after the first frame")
            kw = s.split()[0].upper()
            if kw == ":RADIANS":
                radians = True
            elif kw not in (":FULLY-SPECIFIED", ":DEGREES"):
                raise MocapFormatError(path, lineno, f"':FULLY-SPECIFIED', ':DEGREES' or ':RADIANS', got {s!r}")
            continue
        tok = s.split()
        if len(tok) == 1 and tok[0].isascii() and tok[0].isdigit():
            n = ascii_int(tok[0])
            if n is None:
                raise MocapFormatError(path, lineno, f"a frame number, got a {len(tok[0])}-digit number")
            close_frame(lineno)
            if frame_no is None:
                first_frame = n
            elif n != frame_no + 1:
                raise MocapFormatError(path, lineno, f"frame number {frame_no + 1}, got {n} (frames must be in order)")
            frame_no, frame_line = n, lineno
            row = [0.0] * n_channels
            rows.append(row)
            seen = set()
            continue
        if row is None:
            raise MocapFormatError(path, lineno, f"a frame number before bone data, got {s!r}")
        bone = tok[0]
        slot = slots.get(bone)
        if slot is None:
            why = "has no DOFs in the ASF" if bone in no_dof_bones else "is not in the ASF"
            raise MocapFormatError(path, lineno, f"a bone with DOFs, got {bone!r}, which {why}")
        if bone in seen:
            raise MocapFormatError(path, lineno, f"each bone once per frame, but {bone!r} repeats in frame {frame_no}")
        start, count = slot
        if len(tok) - 1 != count:
            raise MocapFormatError(path, lineno, f"{count} values for {bone!r}, got {len(tok) - 1}")
        try:
            vals = [float(t) for t in tok[1:]]
        except ValueError:
            raise MocapFormatError(path, lineno, f"{count} numbers for {bone!r}, got {' '.join(tok[1:])!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise MocapFormatError(path, lineno, f"finite numbers for {bone!r}, got {' '.join(tok[1:])!r}")
        row[start : start + count] = vals
        seen.add(bone)
    close_frame(len(lines))
    if not rows:
        raise MocapFormatError(path, None, "at least one frame")
    poses = torch.from_numpy(np.asarray(rows, dtype=np.float64))
    if radians:
        names = amc_channel_names(asf)
        rot = torch.tensor([not n.endswith(("tx", "ty", "tz")) for n in names])
        poses[:, rot] = torch.rad2deg(poses[:, rot])
    return Motion(poses=poses, channel_names=amc_channel_names(asf), fps=float(fps), first_frame=first_frame, path=path)


def load_amc(path: str | Path, skeleton: SkeletonLike, fps: float = CMU_FPS) -> Motion:
    """Read an AMC file (see :func:`parse_amc`).

    Shapes:
        returns Motion with poses (T, C) float64, C = len(skeleton.channel_names) (62 for CMU).

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: it cannot be read (a folder, no permission); the message names it.
        MocapFormatError: it is not a valid AMC file for ``skeleton``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="latin-1")
    except FileNotFoundError:
        raise DataNotFoundError(f"AMC file not found: {p}") from None
    except OSError as e:  # a folder, no permission, an I/O error
        raise InputError(f"cannot read AMC file {p}: {e.strerror or e}") from None
    return parse_amc(text, skeleton, p, fps=fps)


def format_amc(motion: Motion | torch.Tensor, skeleton: SkeletonLike) -> str:
    """AMC text for ``motion`` (a Motion or a (T, C) tensor in AMC units), read back exactly."""
    asf = _asf_of(skeleton)
    layout = amc_channel_layout(asf)
    poses = motion.poses if isinstance(motion, Motion) else motion
    first = motion.first_frame if isinstance(motion, Motion) else 1
    n_channels = sum(len(d) for _, d in layout)
    if not isinstance(poses, torch.Tensor) or poses.ndim != 2 or poses.shape[1] != n_channels:
        shape = tuple(poses.shape) if isinstance(poses, torch.Tensor) else type(poses).__name__
        raise ShapeError(f"poses must have shape (T, {n_channels}) for this skeleton, got {shape}")
    values = poses.detach().to("cpu", torch.float64).numpy()
    name = asf.name or "motionbase"
    lines = [f"#!OML:ASF {name}", "# written by motionbase", ":FULLY-SPECIFIED", ":DEGREES"]
    for t, row in enumerate(values):
        lines.append(str(first + t))
        k = 0
        for bone, dofs in layout:
            lines.append(bone + " " + " ".join(repr(float(v)) for v in row[k : k + len(dofs)]))
            k += len(dofs)
    return "\n".join(lines) + "\n"


def save_amc(motion: Motion | torch.Tensor, path: str | Path, skeleton: SkeletonLike) -> Path:
    """Write ``motion`` as an AMC file for ``skeleton`` (degrees, fully specified)."""
    p = Path(path)
    p.write_text(format_amc(motion, skeleton), encoding="latin-1")
    return p
