"""The left/right mirror of a pose as an exact linear map of its channels, and the depth mirror.

The *left/right exchange* reflects the body through its own sagittal plane: every ``l…`` bone
takes its ``r…`` partner's rotation and back, reflected. With ``S = diag(−1, 1, 1)`` (the body's
x axis points to its left in CMU's rest pose), a bone's mirrored local rotation is
``S · L_partner · S``. CMU's ASF axes are themselves mirrored between partners
(``C_r = S C_l S``: ``lfemur`` ``axis 0 0 20``, ``rfemur`` ``axis 0 0 −20``), and
``S Rz(a) Ry(b) Rx(c) S = Rz(−a) Ry(−b) Rx(c)``, so on the channels the exchange is a signed
permutation: partners swap, ``rx`` keeps its sign, ``ry`` and ``rz`` change it. A bone without
a partner (the spine, the neck, the head) maps onto itself the same way.

The root's global rotation ``G = Ry(h) Rx(a) Rz(b)`` (the heading split of
:mod:`motionbase.body.pose`) becomes ``Ry(h) Rx(a) Rz(−b)`` when the body is mirrored where it
stands: the heading-canonical state ``[tilt_x, tilt_z, DOFs]`` maps linearly, the heading is kept.
Mirrored in the world's ``x = 0`` plane instead (a whole clip and its path mirrored, what
:func:`mirror_canonical_sequence` does for training), the heading becomes ``−h`` and the path's
x changes sign.

The *depth mirror* is the body reflected through the image plane: for a camera at azimuth 0 it is
the left/right exchange at heading ``π − h``. Under an orthographic camera its silhouette is the
same as the body's own (exactly so for a symmetric body): a silhouette has the two readings
``(s, h)`` and ``(E s, π − h)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from motionbase._validation import check_tensor
from motionbase.body.pose import wrap_angle
from motionbase.errors import ShapeError

__all__ = ["ChannelMirror", "BaseMirror", "channel_mirror", "base_mirror", "mirror_canonical_sequence",
           "depth_mirror_heading"]

#: The sign each rotation channel takes under the exchange (``S R_axis(θ) S = R_axis(±θ)``).
ROTATION_SIGN = {"rx": 1.0, "ry": -1.0, "rz": -1.0}
#: ... and each root translation channel (the x axis reflected).
TRANSLATION_SIGN = {"tx": -1.0, "ty": 1.0, "tz": 1.0}
#: Largest difference (degrees) between a bone's ASF axis and its partner's mirrored axis that
#: still counts as mirrored (CMU writes ``7.6e-16`` against ``−7.6e-16``).
AXIS_TOLERANCE_DEG = 1e-6


def _partner(name: str, names: set[str]) -> str:
    """``l…`` ↔ ``r…`` when the other exists, else the bone itself (``lowerback`` has no ``rowerback``)."""
    if name[:1] in ("l", "r"):
        other = ("r" if name[0] == "l" else "l") + name[1:]
        if other in names:
            return other
    return name


@dataclass(frozen=True)
class ChannelMirror:
    """The left/right exchange as a signed permutation ``y = sign · x[index]`` of a pose vector.

    Attributes:
        index: (D,) source position of every output entry.
        sign: (D,) float64 signs.
        names: the D channel names it was built for.

    Shapes:
        __call__: (..., D) → (..., D).
    """

    index: torch.Tensor
    sign: torch.Tensor
    names: tuple[str, ...]

    @property
    def dim(self) -> int:
        return len(self.names)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        check_tensor(x, "x", trailing=(self.dim,))
        return x[..., self.index.to(x.device)] * self.sign.to(x)

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The (D, D) matrix ``E`` with ``E x = self(x)`` (an involution: ``E E = I``)."""
        E = torch.zeros(self.dim, self.dim, dtype=dtype)
        E[torch.arange(self.dim), self.index] = self.sign.to(dtype)
        return E


def channel_mirror(skeleton, kind: str = "canonical") -> ChannelMirror:
    """The exchange on a skeleton's pose vectors.

    Args:
        skeleton: a :class:`~motionbase.body.skeleton.Skeleton` (anything with ``.asf`` and
            ``.channel_names``).
        kind: ``"canonical"`` (``[tilt_x, tilt_z, DOFs]``, the root mirrored where it stands),
            ``"raw"`` (the paper's ``[rx, ry, rz, DOFs]``, the root mirrored in the world's
            ``x = 0`` plane) or ``"amc"`` (all AMC channels, the translation's x reflected too).

    Raises:
        ShapeError: an unknown ``kind``; a bone whose partner has other DOFs or an axis that is not
            its mirror (the skeleton is not left/right symmetric in its conventions); a root whose
            rest orientation is not mirror-symmetric.
    """
    from motionbase.body.pose import PoseLayout

    if kind not in ("canonical", "raw", "amc"):
        raise ShapeError(f"kind must be 'canonical', 'raw' or 'amc', got {kind!r}")
    asf = skeleton.asf
    bones = {b.name: b for b in asf.bones}
    names = set(bones)
    for name, b in bones.items():
        other = bones[_partner(name, names)]
        if tuple(b.dof) != tuple(other.dof):
            raise ShapeError(f"bones {name} and {other.name} have other DOFs ({b.dof} and {other.dof}): "
                             "the skeleton has no left/right mirror")
        want = (b.axis[0], -b.axis[1], -b.axis[2])
        if any(abs(math.remainder(u - v, 360.0)) > AXIS_TOLERANCE_DEG for u, v in zip(want, other.axis)) \
                or b.axis_order != other.axis_order:
            raise ShapeError(f"bone {other.name}'s axis {other.axis} is not the mirror of {name}'s {b.axis}: "
                             "the skeleton has no left/right mirror")
    layout = PoseLayout.from_skeleton(skeleton)
    Sx = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    if not torch.allclose(Sx @ layout.orientation @ Sx, layout.orientation, atol=1e-9):
        raise ShapeError("the root's rest orientation is not left/right symmetric: the skeleton has no mirror")
    channels = list(skeleton.channel_names)
    pos = {c: i for i, c in enumerate(channels)}
    index, sign = [], []
    for c in channels:
        bone, dof = c.split(".")
        if bone == "root":
            index.append(pos[c])
            sign.append(TRANSLATION_SIGN.get(dof, ROTATION_SIGN.get(dof)))
        else:
            index.append(pos[f"{_partner(bone, names)}.{dof}"])
            sign.append(ROTATION_SIGN[dof])
    if kind == "amc":
        keep = list(range(len(channels)))
        out_names = tuple(channels)
    elif kind == "raw":
        keep = list(layout.rotation) + list(layout.dofs)
        out_names = layout.state_names
    else:
        keep = list(layout.dofs)
        out_names = layout.canonical_names
    where = {c: k for k, c in enumerate(keep)}
    idx = [where[index[c]] for c in keep]
    sg = [sign[c] for c in keep]
    if kind == "canonical":
        # Ry(h) Rx(a) Rz(b) → Ry(h) Rx(a) Rz(−b): tilt_x kept, tilt_z negated
        idx = [0, 1] + [k + 2 for k in idx]
        sg = [1.0, -1.0] + sg
    return ChannelMirror(index=torch.tensor(idx), sign=torch.tensor(sg, dtype=torch.float64), names=out_names)


def mirror_canonical_sequence(heading: torch.Tensor, state: torch.Tensor, translation: torch.Tensor,
                              mirror: ChannelMirror) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A clip mirrored in the world's ``x = 0`` plane: ``(−h, E s, (−x, y, z))``.

    Shapes:
        heading: (T,), state: (T, D), translation: (T, 3) → the same shapes.
    """
    check_tensor(translation, "translation", trailing=(3,))
    if heading.shape != state.shape[:-1] or translation.shape[:-1] != heading.shape:
        raise ShapeError(f"heading {tuple(heading.shape)}, state {tuple(state.shape)} and translation "
                         f"{tuple(translation.shape)} must share their leading shape")
    flip = translation.new_tensor([-1.0, 1.0, 1.0])
    return -heading, mirror(state), translation * flip


def depth_mirror_heading(heading: torch.Tensor, sight: float | torch.Tensor = 0.0) -> torch.Tensor:
    """The heading of the depth mirror, wrapped to [−π, π).

    A body at heading ``h`` seen along a line of sight at azimuth ``α`` shows the silhouette of
    ``h + α``; its mirror through the image plane shows ``π − (h + α)``, so it sits at
    ``π − h − 2α`` relative to the optical axis.

    Shapes:
        heading: any → same.
    """
    # h' = π − h − 2α
    return wrap_angle(math.pi - heading - 2 * sight)


@dataclass(frozen=True)
class BaseMirror:
    """The left/right exchange in a base space's coordinates: ``x' = x M + c``.

    For a base space learnt from clips and their mirrors the mirrored data has the same mean and
    covariance, the space is mapped onto itself, ``M`` is orthogonal, ``c = 0`` and the map is an
    involution; for another space it is the exchange followed by the projection back onto the
    space, and ``residual`` says how much of the exchange that projection loses.

    Attributes:
        matrix: ``M = Θ_p Eᵀ Θ_pᵀ``.
        offset: ``c = (X_m Eᵀ − X_m) Θ_pᵀ``.
        residual: ``‖Θ_p Eᵀ (I − Θ_pᵀ Θ_p)‖_F / √p``, the share of the mirrored basis outside the
            space (0 when the space maps onto itself).

    Shapes:
        matrix: (p, p); offset: (p,); __call__: (..., p) → (..., p).
    """

    matrix: torch.Tensor
    offset: torch.Tensor
    residual: float

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        check_tensor(x, "x", trailing=(self.matrix.shape[0],))
        # x' = x M + c
        return x @ self.matrix.to(x) + self.offset.to(x)


def base_mirror(mean: torch.Tensor, basis: torch.Tensor, mirror: ChannelMirror) -> BaseMirror:
    """The exchange ``mirror`` (on the D-dimensional pose vectors) in the coordinates of a base
    space with mean ``X_m`` and orthonormal rows ``Θ_p``, so ``x = (X − X_m) Θ_pᵀ``.

    Shapes:
        mean: (D,), basis: (p, D) → BaseMirror of p.

    Raises:
        ShapeError: the space's width is not the mirror's D.
    """
    check_tensor(basis, "basis", shape=("p", "D"))
    if basis.shape[1] != mirror.dim or tuple(mean.shape) != (mirror.dim,):
        raise ShapeError(f"a base space of width {basis.shape[1]} (mean {tuple(mean.shape)}) cannot take a mirror "
                         f"of {mirror.dim} channels")
    B = basis.to(torch.float64)
    Et = mirror.matrix(torch.float64).T
    # M = Θ Eᵀ Θᵀ; c = (X_m Eᵀ − X_m) Θᵀ
    M = B @ Et @ B.T
    m = mean.to(torch.float64)
    c = (m @ Et - m) @ B.T
    outside = B @ Et - M @ B
    residual = float(outside.norm() / math.sqrt(B.shape[0]))
    return BaseMirror(matrix=M.to(basis.dtype), offset=c.to(basis.dtype), residual=residual)
