"""Pose vectors: AMC channels ↔ the paper's 59-D state ↔ the heading-canonical state.

* **AMC channels** (…, C = 62): root TX TY TZ RX RY RZ then the 56 joint DOFs, degrees and ASF
  lengths (what :func:`~motionbase.mocap.load_amc` returns).
* **Paper state** (…, 59): the 3 root rotations and the 56 joint DOFs in radians (the paper's
  state vector; the base-space PCA of the paper's Table 1 is fit on it).
* **Heading-canonical state** (docs/design.md §3): the root rotation ``G`` is split as
  ``G = Ry(heading) · Rx(a) · Rz(b)`` — a yaw about world Y (the direction the body faces, CMU
  bodies face +Z at rest) and a tilt ``(a, b)`` expressed in the heading frame. The state is the
  58-D vector ``[a, b, 56 DOFs]`` (radians); the heading is tracked on its own. A base space learnt
  on it does not depend on the walking direction of the training trials.

The inverse of every map is exact: rotations agree to machine precision, and the Euler angles of
the AMC root are chosen on the branch nearest a reference (e.g. the original angles or the previous
frame) so that a round trip returns the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch

from motionbase._validation import check_tensor
from motionbase.body import rotations
from motionbase.errors import ShapeError

__all__ = [
    "PoseLayout",
    "CanonicalPose",
    "amc_to_state",
    "state_to_amc",
    "amc_to_canonical",
    "canonical_to_amc",
    "root_rotation",
    "unwrap_angles",
    "wrap_angle",
    "continuous_canonical",
    "HEADING_CONVENTION",
]

#: The heading decomposition: G = Ry(heading) · Rx(a) · Rz(b) (pytorch3d/pytorch-kinematics convention).
HEADING_CONVENTION = "YXZ"


@dataclass(frozen=True)
class PoseLayout:
    """Where each part of the state sits among the AMC channels of a skeleton.

    Attributes:
        channel_names: the C AMC channel names.
        translation: indices of root TX, TY, TZ.
        rotation: indices of root RX, RY, RZ.
        dofs: indices of the joint DOFs (every non-root channel), in channel order.
        root_order: root rotation axes in application order (``"XYZ"`` → G = Rz·Ry·Rx).
        orientation: (3, 3) float64 rest orientation of the root (ASF ``orientation``).
        degrees: AMC angles are in degrees.
        metres_per_unit: metres per ASF length unit.
    """

    channel_names: tuple[str, ...]
    translation: tuple[int, int, int]
    rotation: tuple[int, int, int]
    dofs: tuple[int, ...]
    root_order: str
    orientation: torch.Tensor
    degrees: bool = True
    metres_per_unit: float = 1.0

    @classmethod
    def from_skeleton(cls, skel) -> "PoseLayout":
        """Layout of a :class:`~motionbase.body.skeleton.Skeleton` (or anything with ``.asf``)."""
        from motionbase.body.skeleton import euler_matrix

        asf = skel.asf
        names = tuple(skel.channel_names)
        idx = {n: i for i, n in enumerate(names)}
        missing = [c for c in ("root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz") if c not in idx]
        if missing:
            raise ShapeError(f"the root must have all six channels TX TY TZ RX RY RZ; missing {missing}")
        rot_order = "".join(c[1].upper() for c in (c.lower() for c in asf.root.order) if c.startswith("r"))
        unit = math.pi / 180.0 if asf.angles_in_degrees else 1.0
        orient = euler_matrix({k: v * unit for k, v in zip("xyz", asf.root.orientation)}, asf.root.axis)
        return cls(
            channel_names=names,
            translation=(idx["root.tx"], idx["root.ty"], idx["root.tz"]),
            rotation=(idx["root.rx"], idx["root.ry"], idx["root.rz"]),
            dofs=tuple(i for i, n in enumerate(names) if not n.startswith("root.")),
            root_order=rot_order,
            orientation=orient,
            degrees=asf.angles_in_degrees,
            metres_per_unit=asf.metres_per_unit,
        )

    @property
    def n_channels(self) -> int:
        return len(self.channel_names)

    @property
    def state_dim(self) -> int:
        """Dimension of the paper state (59 for CMU)."""
        return 3 + len(self.dofs)

    @property
    def canonical_dim(self) -> int:
        """Dimension of the heading-canonical state (58 for CMU)."""
        return 2 + len(self.dofs)

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("root.rx", "root.ry", "root.rz") + tuple(self.channel_names[i] for i in self.dofs)

    @property
    def canonical_names(self) -> tuple[str, ...]:
        return ("root.tilt_x", "root.tilt_z") + tuple(self.channel_names[i] for i in self.dofs)

    def _to_rad(self, x: torch.Tensor) -> torch.Tensor:
        return torch.deg2rad(x) if self.degrees else x

    def _from_rad(self, x: torch.Tensor) -> torch.Tensor:
        return torch.rad2deg(x) if self.degrees else x


def _check_channels(poses: torch.Tensor, layout: PoseLayout) -> None:
    check_tensor(poses, "poses", trailing=(layout.n_channels,))


def amc_to_state(poses: torch.Tensor, layout: PoseLayout) -> torch.Tensor:
    """The paper's state: root RX RY RZ and the joint DOFs, in radians.

    Shapes:
        poses: (..., C) AMC channels → (..., 3 + C − 6) (59 for CMU).
    """
    _check_channels(poses, layout)
    idx = torch.tensor(list(layout.rotation) + list(layout.dofs), device=poses.device)
    return layout._to_rad(poses[..., idx])


def state_to_amc(state: torch.Tensor, layout: PoseLayout, translation: torch.Tensor | None = None) -> torch.Tensor:
    """AMC channels from the paper's state (and the root translation in ASF units, default 0).

    Shapes:
        state: (..., 59), translation: (..., 3) → (..., 62).
    """
    check_tensor(state, "state", trailing=(layout.state_dim,))
    out = state.new_zeros(*state.shape[:-1], layout.n_channels)
    idx = torch.tensor(list(layout.rotation) + list(layout.dofs), device=state.device)
    out[..., idx] = layout._from_rad(state)
    if translation is not None:
        check_tensor(translation, "translation", trailing=(3,))
        out[..., list(layout.translation)] = translation.to(out.dtype).expand(*state.shape[:-1], 3)
    return out


def root_rotation(angles: torch.Tensor, layout: PoseLayout) -> torch.Tensor:
    """Global root rotation ``G = orientation · R(channels)`` from root RX RY RZ in radians.

    Shapes:
        angles: (..., 3) ordered (rx, ry, rz) → (..., 3, 3).
    """
    check_tensor(angles, "angles", trailing=(3,))
    conv = layout.root_order[::-1]  # "XYZ" application order → R = Rz @ Ry @ Rx ("ZYX")
    pick = torch.tensor(["XYZ".index(c) for c in conv], device=angles.device)
    R = rotations.euler_angles_to_matrix(angles[..., pick], conv)
    return layout.orientation.to(R) @ R


def root_angles_from_matrix(R: torch.Tensor, layout: PoseLayout, reference: torch.Tensor | None) -> torch.Tensor:
    """(rx, ry, rz) in radians with ``root_rotation(angles) == R``, on the branch nearest ``reference``."""
    a, b = root_angle_branches(R, layout)
    return a if reference is None else nearest_branch(a, b, reference)


def root_angle_branches(R: torch.Tensor, layout: PoseLayout) -> tuple[torch.Tensor, torch.Tensor]:
    """The two Tait–Bryan solutions (rx, ry, rz) in radians of ``root_rotation(angles) == R``: the
    principal one and the other.

    Shapes:
        R: (..., 3, 3) → two of (..., 3).
    """
    conv = layout.root_order[::-1]
    Rc = layout.orientation.to(R).transpose(-1, -2) @ R
    a = rotations.matrix_to_euler_angles(Rc, conv)  # principal branch, angles in conv order
    # the other Tait–Bryan solution: (a0 + π, π − a1, a2 + π)
    b = torch.stack([a[..., 0] + math.pi, math.pi - a[..., 1], a[..., 2] + math.pi], dim=-1)
    back = torch.tensor([conv.index(c) for c in "XYZ"], device=R.device)
    return a[..., back], b[..., back]


def nearest_branch(a: torch.Tensor, b: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Of the branches ``a`` and ``b`` (..., 3), each moved by whole turns next to ``reference``
    (..., 3), the one nearer it (L1)."""
    two_pi = 2 * math.pi

    def nearest(x: torch.Tensor) -> torch.Tensor:
        # x + 2πk closest to the reference, element-wise
        return x + two_pi * torch.round((reference - x) / two_pi)

    a, b = nearest(a), nearest(b)
    da = (a - reference).abs().sum(-1, keepdim=True)
    db = (b - reference).abs().sum(-1, keepdim=True)
    return torch.where(db < da, b, a)


@dataclass(frozen=True)
class CanonicalPose:
    """A pose split into heading, heading-free state and root translation.

    Attributes:
        heading: (...,) yaw about world Y in radians (0: facing world +Z).
        state: (..., 58) ``[tilt_x, tilt_z, joint DOFs]`` in radians.
        translation: (..., 3) root translation in ASF units (as in the AMC file).
    """

    heading: torch.Tensor
    state: torch.Tensor
    translation: torch.Tensor


def amc_to_canonical(poses: torch.Tensor, layout: PoseLayout) -> CanonicalPose:
    """Split AMC channels into heading, tilt + DOFs, and translation.

    ``G = Ry(heading) · Rx(tilt_x) · Rz(tilt_z)`` (docs/design.md §3).

    Shapes:
        poses: (..., C) → heading (...,), state (..., C − 4), translation (..., 3).
    """
    _check_channels(poses, layout)
    ang = layout._to_rad(poses[..., list(layout.rotation)])
    G = root_rotation(ang, layout)
    yxz = rotations.matrix_to_euler_angles(G, HEADING_CONVENTION)  # (heading, tilt_x, tilt_z)
    dofs = layout._to_rad(poses[..., list(layout.dofs)])
    state = torch.cat([yxz[..., 1:], dofs], dim=-1)
    return CanonicalPose(heading=yxz[..., 0], state=state, translation=poses[..., list(layout.translation)])


def canonical_to_amc(
    heading: torch.Tensor,
    state: torch.Tensor,
    layout: PoseLayout,
    translation: torch.Tensor | None = None,
    reference: torch.Tensor | None = None,
) -> torch.Tensor:
    """AMC channels from heading, canonical state and translation (exact inverse of the split).

    Args:
        heading: yaw about world Y, radians.
        state: ``[tilt_x, tilt_z, DOFs]`` radians.
        translation: root translation in ASF units (default 0).
        reference: AMC channels (or just root angles (..., 3) in AMC units) whose root angles the
            result's Euler branch should be nearest to; default the principal branch.

    Shapes:
        heading: (...,), state: (..., C − 4), translation: (..., 3), reference: (..., C) or (..., 3)
        → (..., C).
    """
    check_tensor(state, "state", trailing=(layout.canonical_dim,))
    check_tensor(heading, "heading")
    if heading.shape != state.shape[:-1]:
        raise ShapeError(f"heading must have shape {tuple(state.shape[:-1])} to match state, got {tuple(heading.shape)}")
    yxz = torch.cat([heading.unsqueeze(-1), state[..., :2]], dim=-1)
    G = rotations.euler_angles_to_matrix(yxz, HEADING_CONVENTION)
    ref = None
    if reference is not None:
        ref = reference[..., list(layout.rotation)] if reference.shape[-1] == layout.n_channels else reference
        ref = layout._to_rad(ref.to(state.dtype))
    ang = root_angles_from_matrix(G, layout, ref)
    out = state.new_zeros(*state.shape[:-1], layout.n_channels)
    out[..., list(layout.rotation)] = layout._from_rad(ang)
    out[..., list(layout.dofs)] = layout._from_rad(state[..., 2:])
    if translation is not None:
        check_tensor(translation, "translation", trailing=(3,))
        out[..., list(layout.translation)] = translation.to(out.dtype).expand(*state.shape[:-1], 3)
    return out


def wrap_angle(h: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [−π, π).

    Shapes:
        (...) -> (...)
    """
    # h ← ((h + π) mod 2π) − π
    return torch.remainder(h + math.pi, 2.0 * math.pi) - math.pi


def unwrap_angles(x: torch.Tensor, dim: int = 0, period: float = 2 * math.pi) -> torch.Tensor:
    """Remove jumps larger than half a period along ``dim`` (``numpy.unwrap`` for tensors).

    Shapes:
        x: any shape → same shape.
    """
    check_tensor(x, "x", min_ndim=1)
    d = torch.diff(x, dim=dim)
    # d' = d − period · round(d / period): each step folded into [−period/2, period/2]
    corr = d - period * torch.round(d / period)
    first = x.narrow(dim, 0, 1)
    return torch.cat([first, first + torch.cumsum(corr, dim=dim)], dim=dim)


def continuous_canonical(cp: CanonicalPose) -> CanonicalPose:
    """The same sequence with heading and angles unwrapped over time (no ±π jumps).

    Shapes:
        cp.heading: (T,), cp.state: (T, D) — time is the first axis.
    """
    return CanonicalPose(heading=unwrap_angles(cp.heading, 0), state=unwrap_angles(cp.state, 0), translation=cp.translation)
