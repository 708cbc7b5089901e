"""The differentiable skeleton: an ASF hierarchy as a pytorch-kinematics chain in an ``nn.Module``.

Forward kinematics follows docs/design.md §3 (the ASF/AMC convention verified on the CMU data):

* local rotation of a bone ``L = C · Rz(rz) · Ry(ry) · Rx(rx) · C⁻¹`` (C from the ASF ``axis``; the
  DOF rotations are composed in reverse of their listed order, so ``dof rx ry rz`` gives Rz·Ry·Rx);
* global rotation ``G = G_parent · L``;
* bone end ``= parent end + length · G · direction``;
* the root: translation (``position`` + TX TY TZ), then its ``orientation`` and the RX RY RZ
  channels composed as given by its ``axis``/``order`` lines.

:meth:`Skeleton.forward_kinematics` evaluates these equations one depth of the bone tree at a time (10
steps for CMU's 31 joints), every joint's local rotation computed at once beforehand. The same
skeleton is also a pytorch-kinematics chain, built on its first use (``method="chain"``, the
reference the tests hold the default to, within 1e-12 m in float64): there each DOF is a frame of its own, so its tree is 35
frames deep and its FK is slower (docs/benchmarks/speed.md, "Forward kinematics").

Each bone becomes pytorch-kinematics frames ``fixed(C) → revolute z → revolute y → revolute x
(only the bone's DOFs) → fixed(C⁻¹) → translation length·direction``. The translation is a
*prismatic* joint along ``direction`` whose value is the bone length, read from the ``lengths``
buffer: the body can be rescaled (``skel.lengths *= 1.1``, or :meth:`Skeleton.scaled`) without
rebuilding the chain, and lengths are differentiable inputs like the angles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from motionbase._validation import check_floating, check_tensor
from motionbase.body import _fk_cpu, rotations
from motionbase.mocap.asf import AsfData, amc_channel_layout, amc_channel_names
from motionbase.mocap.errors import MocapFormatError
from motionbase.errors import DeviceError, ShapeError

__all__ = ["Skeleton", "FKResult", "euler_matrix", "joints_of_skeletons"]

_ROT_DOFS = ("rx", "ry", "rz")
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def euler_matrix(angles: dict[str, float], order: str, dtype=torch.float64) -> torch.Tensor:
    """Rotation ``R_last · … · R_first`` of ASF-style Euler angles.

    ``order`` lists the axes in application order (ASF ``axis XYZ`` → ``Rz · Ry · Rx``); ``angles``
    maps ``"x"``/``"y"``/``"z"`` to radians. Uses pytorch-kinematics' Euler conversion.

    Shapes:
        returns (3, 3).
    """
    conv = order.upper()[::-1]  # pytorch3d convention: R = R_conv[0] @ R_conv[1] @ R_conv[2]
    vals = torch.tensor([angles[c.lower()] for c in conv], dtype=dtype)
    return rotations.euler_angles_to_matrix(vals, conv)


@dataclass(frozen=True)
class FKResult:
    """Output of :meth:`Skeleton.forward_kinematics`.

    Attributes:
        joints: (..., J, 3) joint positions in metres, world frame (J = root + one per bone end).
        rotations: (..., J, 3, 3) global rotations G of the joints' frames.
    """

    joints: torch.Tensor
    rotations: torch.Tensor


class Skeleton(nn.Module):
    """An ASF skeleton with batched, differentiable forward kinematics.

    ``forward(poses)`` takes AMC channels (degrees, ASF length units; see
    :func:`~motionbase.mocap.asf.amc_channel_layout`) and returns joint positions in metres.

    Attributes:
        asf: the parsed ASF file (kept so the skeleton can be written back).
        joint_names: ``["root", <bone names in ASF order>]``; a bone's joint is its end point.
        parents: parent joint index per joint (-1 for the root).
        channel_names: the C AMC channel names (62 for CMU), e.g. ``"lfemur.rx"``.

    Buffers:
        lengths: (S,) bone lengths in metres (S = number of bones); scale to change the body.
        directions: (S, 3) unit bone directions (rest pose, world frame).
        channel_to_si: (C,) factors turning AMC units into radians / metres.
    """

    def __init__(self, asf: AsfData, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"):
        super().__init__()
        for b in asf.bones:
            bad = [d for d in b.dof if d not in _ROT_DOFS]
            if bad:
                raise MocapFormatError(asf.path, None, f"rotational DOFs only (rx ry rz); bone {b.name!r} has {bad}")
        self.asf = asf
        self.channel_names: tuple[str, ...] = amc_channel_names(asf)
        self.joint_names: tuple[str, ...] = ("root",) + tuple(b.name for b in asf.bones)
        parent_of = asf.parents()
        index = {n: i for i, n in enumerate(self.joint_names)}
        self.parents: tuple[int, ...] = (-1,) + tuple(index[parent_of[b.name]] for b in asf.bones)
        self.metres_per_unit = asf.metres_per_unit
        deg = math.pi / 180.0 if asf.angles_in_degrees else 1.0
        self._angle_unit = deg
        self.register_buffer("channel_to_si", torch.empty(0))
        self.register_buffer(
            "lengths", torch.tensor([b.length * self.metres_per_unit for b in asf.bones], dtype=dtype, device=device)
        )
        self.register_buffer("directions", torch.empty(0))
        self._set_constants()
        self._chain = None  # the pytorch-kinematics chain, built on its first use (method="chain")

    # ------------------------------------------------------------------------------------- chain

    @property
    def n_channels(self) -> int:
        """Number of AMC channels C."""
        return len(self.channel_names)

    @property
    def n_joints(self) -> int:
        """Number of joints J (root + bones)."""
        return len(self.joint_names)

    def _set_constants(self) -> None:
        """Fill the constant buffers from the float64 ASF values on the dtype/device of ``lengths``."""
        dtype, device = self.lengths.dtype, self.lengths.device
        u = self._angle_unit
        scale = [self.metres_per_unit if n.split(".")[1].startswith("t") else u for n in self.channel_names]
        self.channel_to_si = torch.tensor(scale, dtype=dtype, device=device)
        dirs = torch.tensor([b.direction for b in self.asf.bones], dtype=torch.float64)
        norms = dirs.norm(dim=-1, keepdim=True)
        # a zero direction (a degenerate bone) keeps a nominal axis; its length then carries no offset
        dirs = torch.where(norms > 0, dirs / norms.clamp_min(1e-300), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        self.directions = dirs.to(dtype=dtype, device=device)
        self._set_level_constants()

    def _set_level_constants(self) -> None:
        """Constants of the bone-level forward kinematics (:meth:`forward_kinematics`), float64 ASF values
        on the dtype/device of ``lengths``.

        Joint ``j`` (the root, then the bones in ASF order) rotates by ``A_j = C_j · R_j1 · R_j2 · R_j3 · C_jᵀ``
        (the root: ``O · R_1 · R_2 · R_3``, O its ``orientation``), its DOF rotations listed outermost
        first in three slots; a slot a joint lacks reads the angle 0 (an exact identity), and a bone
        without DOFs keeps ``C = I`` so that its ``A`` is exactly the identity.
        """
        asf, dtype, device = self.asf, self.lengths.dtype, self.lengths.device
        u = self._angle_unit
        chan_index = {n: i for i, n in enumerate(self.channel_names)}
        n_c = len(self.channel_names)
        J = len(self.joint_names)
        pre = torch.eye(3, dtype=torch.float64).repeat(J, 1, 1)
        post = torch.eye(3, dtype=torch.float64).repeat(J, 1, 1)
        slot_channel = torch.full((J, 3), n_c, dtype=torch.long)  # n_c: the appended zero angle
        slot_axis = torch.zeros(J, 3, dtype=torch.long)
        root_order = [c.lower() for c in asf.root.order]
        pre[0] = euler_matrix({k: v * u for k, v in zip("xyz", asf.root.orientation)}, asf.root.axis)
        for k, c in enumerate([c for c in root_order if c.startswith("r")][::-1]):  # outermost first
            slot_channel[0, k], slot_axis[0, k] = chan_index[f"root.{c}"], "xyz".index(c[1])
        translation = torch.full((3,), n_c, dtype=torch.long)
        for c in root_order:
            if c.startswith("t"):
                translation["xyz".index(c[1])] = chan_index[f"root.{c}"]
        for j, b in enumerate(asf.bones, start=1):
            dofs = list(b.dof)[::-1]  # application order reversed: outermost rotation first
            if dofs:
                pre[j] = euler_matrix({k: v * u for k, v in zip("xyz", b.axis)}, b.axis_order)
                post[j] = pre[j].transpose(0, 1)
            for k, d in enumerate(dofs):
                slot_channel[j, k], slot_axis[j, k] = chan_index[f"{b.name}.{d}"], "xyz".index(d[1])
        # R(θ) about axis a = P0_a + cos θ · Pc_a + sin θ · Ps_a (entries 0, ±1: exact cos and sin)
        eye = torch.eye(3, dtype=torch.float64)
        outer = torch.stack([torch.outer(eye[a], eye[a]) for a in range(3)])
        skew = torch.stack([torch.linalg.cross(eye[a].expand(3, 3), eye, dim=-1).transpose(0, 1) for a in range(3)])
        # joints in breadth-first order: each depth of the tree is a block of rows after its parents
        depth = [0] * J
        for j in range(1, J):
            depth[j] = depth[self.parents[j]] + 1
        order = sorted(range(J), key=lambda j: (depth[j], j))
        row = {j: i for i, j in enumerate(order)}
        blocks, start = [], 1
        for d in range(1, max(depth) + 1):
            n = sum(1 for j in range(J) if depth[j] == d)
            blocks.append((start, start + n))
            start += n
        bfs = torch.tensor(order, dtype=torch.long)
        dirs = torch.cat([torch.zeros(1, 3, dtype=dtype, device=device), self.directions])
        f = {"dtype": dtype, "device": device}
        self._fk = {
            "pre": pre[bfs].to(**f), "post": post[bfs].to(**f), "slot_channel": slot_channel[bfs].to(device),
            "p0": outer[slot_axis[bfs]].to(**f), "pc": (eye - outer)[slot_axis[bfs]].to(**f),
            "ps": skew[slot_axis[bfs]].to(**f), "directions": dirs[bfs.to(device)],
            "length_index": torch.tensor([j - 1 for j in order[1:]], dtype=torch.long, device=device),
            "translation": translation.to(device),
            "position": torch.tensor([v * self.metres_per_unit for v in asf.root.position], **f),
            "parent_row": torch.tensor([-1] + [row[self.parents[j]] for j in order[1:]], dtype=torch.long, device=device),
            "blocks": blocks, "unorder": torch.argsort(bfs).to(device),
        }

    def _build_chain(self) -> None:
        """(Re)build the pytorch-kinematics chain on the dtype/device of the buffers."""
        import pytorch_kinematics as pk  # the whole package, on the chain's first use only
        import pytorch_kinematics.transforms as pkt

        asf, dtype, device = self.asf, self.lengths.dtype, self.lengths.device
        s = self.metres_per_unit
        u = self._angle_unit

        def tf(rot=None, pos=None) -> pkt.Transform3d:
            r = None if rot is None else rot.to(dtype=dtype, device=device)
            p = None if pos is None else torch.as_tensor(pos, dtype=dtype, device=device)
            return pkt.Transform3d(rot=r, pos=p, dtype=dtype, device=device)

        def frame(name: str, joint_type: str, axis, offset=None) -> pk.Frame:
            joint = pk.Joint(name=name, offset=offset, joint_type=joint_type, axis=axis, dtype=dtype, device=device)
            return pk.Frame(name=name, link=pk.Link(name=name), joint=joint)  # children=None → []

        sources: dict[str, tuple[str, int]] = {}  # pk joint name -> ("channel"|"length", index)
        chan_index = {n: i for i, n in enumerate(self.channel_names)}
        end_frame: dict[str, str] = {}

        world = frame("world", "fixed", None, tf(pos=[v * s for v in asf.root.position]))
        tip = world
        root_order = [c.lower() for c in asf.root.order]
        for c in root_order:  # translations first (they commute)
            if c.startswith("t"):
                f = frame(f"root.{c}", "prismatic", _AXES[c[1]])
                sources[f.name] = ("channel", chan_index[f"root.{c}"])
                tip.add_child(f)
                tip = f
        orient = euler_matrix({k: v * u for k, v in zip("xyz", asf.root.orientation)}, asf.root.axis)
        rot_channels = [c for c in root_order if c.startswith("r")][::-1]  # outermost first
        if not rot_channels:
            f = frame("root.orientation", "fixed", None, tf(rot=orient))
            tip.add_child(f)
            tip = f
        for i, c in enumerate(rot_channels):
            f = frame(f"root.{c}", "revolute", _AXES[c[1]], tf(rot=orient) if i == 0 else None)
            sources[f.name] = ("channel", chan_index[f"root.{c}"])
            tip.add_child(f)
            tip = f
        end_frame["root"] = tip.name
        frames = {"root": tip}

        # bones in an order where each parent comes before its children
        parent_of = asf.parents()
        pending = list(asf.bones)
        placed = {"root"}
        ordered = []
        while pending:
            for b in list(pending):
                if parent_of[b.name] in placed:
                    ordered.append(b)
                    placed.add(b.name)
                    pending.remove(b)
        bone_index = {b.name: i for i, b in enumerate(asf.bones)}
        for b in ordered:
            tip = frames[parent_of[b.name]]
            C = euler_matrix({k: v * u for k, v in zip("xyz", b.axis)}, b.axis_order)
            dofs = list(b.dof)[::-1]  # application order reversed: outermost rotation first
            for i, d in enumerate(dofs):
                f = frame(f"{b.name}.{d}", "revolute", _AXES[d[1]], tf(rot=C) if i == 0 else None)
                sources[f.name] = ("channel", chan_index[f"{b.name}.{d}"])
                tip.add_child(f)
                tip = f
            # C⁻¹ then the translation length · direction (a prismatic joint valued by the length)
            offset = tf(rot=C.transpose(0, 1)) if dofs else None
            f = frame(f"{b.name}.length", "prismatic", self.directions[bone_index[b.name]].detach().cpu(), offset)
            sources[f.name] = ("length", bone_index[b.name])
            tip.add_child(f)
            frames[b.name] = f
            end_frame[b.name] = f.name

        self._chain = pk.Chain(world, dtype=dtype, device=device)
        names = self._chain.get_joint_parameter_names()
        n_c = self.n_channels
        perm = [sources[n][1] + (n_c if sources[n][0] == "length" else 0) for n in names]
        self._perm = torch.tensor(perm, dtype=torch.long, device=device)
        idx = self._chain.frame_to_idx
        self._joint_frames = torch.tensor([idx[end_frame[j]] for j in self.joint_names], dtype=torch.long, device=device)

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        # pk.Chain is not an nn.Module: rebuild it (on its next use), and the constant buffers, from
        # the float64 ASF values on the new dtype/device (converting them would carry float32
        # rounding into float64). ``lengths`` is state like any parameter and follows the usual conversion.
        self._set_constants()
        self._chain = None
        return out

    # ---------------------------------------------------------------------------------------- FK

    def forward_kinematics(
        self, poses: torch.Tensor, units: str = "amc", lengths: torch.Tensor | None = None, method: str = "levels",
        backend: str = "auto",
    ) -> FKResult:
        """Joint positions and global rotations of a batch of poses.

        Args:
            poses: AMC channels, ``units="amc"`` (degrees, ASF lengths) or ``"si"`` (radians, metres).
            units: ``"amc"`` or ``"si"``.
            lengths: optional bone lengths in metres overriding the buffer (differentiable), (S,)
                or (..., S) broadcastable with the batch.
            method: ``"levels"`` (default): one batched step per depth of the bone tree (10 for CMU);
                ``"chain"``: the pytorch-kinematics chain, one step per depth of its frames (35 for
                CMU: a frame per DOF), the reference the tests compare with.
            backend: of ``"levels"``: ``"torch"`` (vectorised, differentiable, any device),
                ``"compiled"`` (the numba kernel of :mod:`motionbase.body._fk_cpu`: CPU, float32 or
                float64, no autograd of either mode; the same numbers bit for bit) or ``"auto"``
                (compiled where it applies, else torch; the only one ``"chain"`` takes).

        Shapes:
            poses: (C,), (B, C) or (B, T, C) — any leading dims.
            returns FKResult with joints (..., J, 3) and rotations (..., J, 3, 3).

        Raises:
            ShapeError, DTypeError, DeviceError: poses (or lengths) of the wrong shape, dtype or device.
            ValueError: an unknown ``units``, ``method`` or ``backend``, or a backend given to ``"chain"``.
            DeviceError, DTypeError, ConfigError: ``backend="compiled"`` on a tensor off the CPU, of
                another dtype than float32/float64, that autograd tracks, or without numba.
        """
        if method not in ("levels", "chain"):
            raise ValueError(f"method must be 'levels' or 'chain', got {method!r}")
        if backend not in ("auto", "torch", "compiled"):
            raise ValueError(f"backend must be 'auto', 'torch' or 'compiled', got {backend!r}")
        if method == "chain" and backend != "auto":
            raise ValueError(f"backend {backend!r} is of method='levels'; the chain has one path")
        lead, x = self._si_rows(poses, units)
        L = self.lengths if lengths is None else check_tensor(lengths, "lengths", trailing=(len(self.asf.bones),))
        L = L.to(self.lengths.dtype).expand(*lead, L.shape[-1]).reshape(-1, L.shape[-1])
        if method == "chain":
            if self._chain is None:
                self._build_chain()
            th = torch.cat([x, L], dim=-1)[:, self._perm]
            T = self._chain.forward_kinematics_tensor(th)  # (frames, B, 4, 4)
            Tj = T[self._joint_frames].transpose(0, 1)  # (B, J, 4, 4)
            joints, rots = Tj[..., :3, 3], Tj[..., :3, :3]
        else:
            joints, rots = self._levels_fk(x, L, backend=backend)
        return FKResult(joints=joints.reshape(*lead, self.n_joints, 3),
                        rotations=rots.reshape(*lead, self.n_joints, 3, 3))

    def _si_rows(self, poses: torch.Tensor, units: str) -> tuple[torch.Size, torch.Tensor]:
        """Checked poses as rows of SI channels: their leading shape, and x (B, C) in the skeleton's
        dtype, radians and metres.

        Raises:
            ShapeError, DTypeError: poses that are not floating (..., C). ValueError: units not
                ``"amc"`` or ``"si"``. DeviceError: poses on another device than the skeleton.
        """
        check_tensor(poses, "poses", trailing=(self.n_channels,))
        check_floating(poses, "poses")
        if units not in ("amc", "si"):
            raise ValueError(f"units must be 'amc' or 'si', got {units!r}")
        x = poses.reshape(-1, self.n_channels).to(self.lengths.dtype)
        if x.device != self.lengths.device:
            raise DeviceError(f"poses are on {x.device} but the skeleton is on {self.lengths.device}; call skel.to(device)")
        if units == "amc":
            x = x * self.channel_to_si
        return poses.shape[:-1], x

    def _levels_fk(self, x: torch.Tensor, lengths: torch.Tensor, constants: dict | None = None,
                   backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
        """Joints (B, J, 3) and global rotations (B, J, 3, 3) of SI channels x (B, C) and lengths (B, S),
        one batched step per depth of the bone tree (the module docstring's equations), the joints in
        breadth-first order inside. ``constants``: this skeleton's, or those of
        :func:`joints_of_skeletons` (the per-skeleton ones, :data:`PER_SKELETON_CONSTANTS`, one per row);
        ``backend``: that of :meth:`forward_kinematics`."""
        k = self._fk if constants is None else constants
        B, J = x.shape[0], self.n_joints
        x0 = torch.cat([x, x.new_zeros(B, 1)], dim=-1)  # the last column: the zero angle of an unused slot
        theta = x0[:, k["slot_channel"]]  # (B, J, 3)
        why = _fk_cpu.why_not(x, lengths) if backend != "torch" else None
        if backend == "compiled" and why is not None:
            raise why
        if backend != "torch" and why is None:
            # the same arithmetic compiled, bit for bit (motionbase.body._fk_cpu)
            T = _fk_cpu.levels_fk_cpu(x0, theta, lengths, k)
            return T[..., 3], T[..., :3]
        c, s = torch.cos(theta)[..., None, None], torch.sin(theta)[..., None, None]
        # R(θ) = P0 + cos θ · Pc + sin θ · Ps, per slot
        R = k["p0"] + c * k["pc"] + s * k["ps"]  # (B, J, 3, 3, 3)
        # local rotation A = C · R1 · R2 · R3 · C⁻¹
        A = k["pre"] @ R[:, :, 0] @ R[:, :, 1] @ R[:, :, 2] @ k["post"]  # (B, J, 3, 3)
        # local transform [A | A · length · direction]: the bone's end in its parent's end frame
        offset = torch.cat([x.new_zeros(B, 1), lengths[:, k["length_index"]]], dim=1)[..., None] * k["directions"]
        local = torch.cat([A, A @ offset.unsqueeze(-1)], dim=-1).transpose(0, 1)  # (J, B, 3, 4)
        bottom = x.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(J, B, 1, 4)
        local = torch.cat([local, bottom], dim=-2)  # (J, B, 4, 4)
        T = torch.empty(J, B, 3, 4, dtype=x.dtype, device=x.device)  # [G | end] of every joint
        T[0, :, :, :3] = A[:, 0]
        T[0, :, :, 3] = k["position"] + x0[:, k["translation"]]
        for a, b in k["blocks"]:
            # [G | end] = [G_parent | end_parent] · [[A, A · length · direction], [0, 1]]
            T[a:b] = T[k["parent_row"][a:b]] @ local[a:b]
        T = T[k["unorder"]].transpose(0, 1)  # (B, J, 3, 4), the joints in skeleton order
        return T[..., 3], T[..., :3]

    def forward(self, poses: torch.Tensor, units: str = "amc") -> torch.Tensor:
        """Joint positions in metres, world frame.

        Shapes:
            poses: (..., C) AMC channels → returns (..., J, 3).
        """
        return self.forward_kinematics(poses, units=units).joints

    # -------------------------------------------------------------------------------- utilities

    def joint_index(self, names: Sequence[str]) -> torch.Tensor:
        """Indices of joints by name (KeyError names the unknown joint)."""
        idx = {n: i for i, n in enumerate(self.joint_names)}
        try:
            return torch.tensor([idx[n] for n in names], dtype=torch.long)
        except KeyError as e:
            raise KeyError(f"unknown joint {e.args[0]!r}; joints are {list(self.joint_names)}") from None

    def scaled(self, factor: float) -> "Skeleton":
        """A copy whose bone lengths are multiplied by ``factor`` (a taller or shorter body)."""
        import copy

        other = copy.deepcopy(self)
        with torch.no_grad():
            other.lengths.mul_(factor)
        return other

    def extra_repr(self) -> str:
        return f"name={self.asf.name!r}, joints={self.n_joints}, channels={self.n_channels}"


#: The bone-level FK constants that differ between skeletons of one topology (the bones' axes, their
#: directions and the root's position): one per row when skeletons share a batch.
PER_SKELETON_CONSTANTS = ("pre", "post", "directions", "position")


def _topology(skel: Skeleton) -> tuple:
    """What skeletons must share for their bodies to go through the bone-level FK in one batch: the
    channels, joints, tree, every bone's DOFs and the root's order (so every index constant), dtype
    and device."""
    asf = skel.asf
    return (tuple(skel.channel_names), tuple(skel.joint_names), skel.parents, tuple(tuple(b.dof) for b in asf.bones),
            tuple(asf.root.order), skel.lengths.dtype, skel.lengths.device)


def joints_of_skeletons(skeletons: Sequence[Skeleton], poses: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """:meth:`Skeleton.forward` (joint positions, metres, world frame) of several skeletons, each on its
    own AMC poses, in one batch of the bone-level forward kinematics.

    Skeletons of one topology (the same channels, bones, tree and DOFs: CMU subjects' ASF files)
    share a batch, each row with its own skeleton's bone lengths, axes, directions and root
    position; the others go on their own. Every skeleton's joints equal its own ``forward``'s bit for
    bit (the kinematics work row by row).

    Raises:
        ShapeError: lists of different lengths, or poses that are not (..., C) of their skeleton.
        DTypeError, DeviceError: what :meth:`Skeleton.forward_kinematics` raises.

    Shapes:
        poses: K of (..., C_k) AMC channels -> K of (..., J_k, 3).
    """
    skeletons, poses = list(skeletons), list(poses)
    if len(skeletons) != len(poses) or not skeletons:
        raise ShapeError(f"joints_of_skeletons: {len(skeletons)} skeletons and {len(poses)} poses; one of each "
                         "per skeleton, at least one")
    if len(skeletons) == 1:
        return [skeletons[0](poses[0])]
    out: list = [None] * len(skeletons)
    groups: dict = {}
    keys: dict[int, tuple] = {}  # each distinct skeleton's topology once (a bank lists one per body)
    for i, skel in enumerate(skeletons):
        if id(skel) not in keys:
            keys[id(skel)] = _topology(skel)
        groups.setdefault(keys[id(skel)], []).append(i)
    for group in groups.values():
        if len(group) == 1:
            out[group[0]] = skeletons[group[0]](poses[group[0]])
            continue
        xs, Ls, leads = [], [], []
        for i in group:
            lead, x = skeletons[i]._si_rows(poses[i], "amc")
            xs.append(x)
            leads.append(lead)
        # consecutive entries of one skeleton share its rows' constants: expanded once a run
        runs: list[tuple[Skeleton, int]] = []
        for i, x in zip(group, xs):
            if runs and runs[-1][0] is skeletons[i]:
                runs[-1] = (skeletons[i], runs[-1][1] + x.shape[0])
            else:
                runs.append((skeletons[i], x.shape[0]))
        first = skeletons[group[0]]
        k = dict(first._fk)
        for name in PER_SKELETON_CONSTANTS:
            k[name] = torch.cat([skel._fk[name].expand(n, *skel._fk[name].shape) for skel, n in runs])
        lengths = torch.cat([skel.lengths.expand(n, skel.lengths.shape[-1]) for skel, n in runs])
        joints, _ = first._levels_fk(torch.cat(xs), lengths, k)
        start = 0
        for i, x, lead in zip(group, xs, leads):
            out[i] = joints[start:start + x.shape[0]].reshape(*lead, first.n_joints, 3)
            start += x.shape[0]
    return out
