"""A trained motion model: skeleton, body geometry, base space, key frames, prior and dynamics.

:class:`MotionModel` bundles everything the tracker needs in one ``nn.Module`` that moves with
``.to(device, dtype)``; :func:`save_model` writes it as a checkpoint with its resolved config and
:func:`load_model` reads it back on any device.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from torch import nn

from motionbase._validation import check_tensor
from motionbase.body import rotations
from motionbase.body.geometry import BodyGeometry
from motionbase.body.pose import (
    PoseLayout,
    nearest_branch,
    root_angle_branches,
    root_angles_from_matrix,
    amc_to_canonical,
    amc_to_state,
    root_rotation,
)
from motionbase.body.skeleton import Skeleton
from motionbase.errors import CheckpointError, ConfigError, ShapeError
from motionbase.mocap.asf import format_asf, parse_asf
from motionbase.space import AR2Dynamics, BaseSpace, MixturePrior, resample_sequence
from motionbase.track.trajectory import LocomotionStats

__all__ = ["MotionModel", "RetimeData", "save_model", "load_model", "model_payload", "model_from_payload",
           "model_fingerprint", "poses_of_models", "CHECKPOINT_VERSION", "STATE_KINDS", "BANK_FORMAT"]

#: Version of the checkpoint layout written; version 1 (no locomotion statistics, no motion to
#: retime the dynamics with) still loads, any other is an error.
CHECKPOINT_VERSION = 2
_READABLE_VERSIONS = (1, 2)
#: The pose vectors a base space can be fit on (docs/design.md §3).
STATE_KINDS = ("canonical", "raw")
_FORMAT = "motionbase.MotionModel"
#: Format tag of a checkpoint that holds a bank of named models (:mod:`motionbase.bank`).
BANK_FORMAT = "motionbase.MotionBank"


def yaw_matrix(heading: torch.Tensor) -> torch.Tensor:
    """Rotation about world +Y by ``heading`` radians.

    Shapes:
        heading: (...,) → (..., 3, 3).
    """
    z = torch.zeros_like(heading)
    return rotations.euler_angles_to_matrix(torch.stack([z, heading, z], dim=-1), "XYZ")


@dataclass(frozen=True)
class RetimeData:
    """The training motion in base coordinates at its recording rate: what refits the dynamics for
    any frame rate (:meth:`MotionModel.dynamics_at`).

    Attributes:
        fps: the recording rate (CMU: 120).
        sequences: the training part of every trial, float64 on the CPU.

    Shapes:
        sequences: [(T_i, p)].

    Raises:
        ConfigError: a bad rate, or sequences that are not finite (T_i, p) float tensors.
    """

    fps: float
    sequences: tuple

    def __post_init__(self) -> None:
        if isinstance(self.fps, bool) or not isinstance(self.fps, (int, float)) or not 0 < self.fps < math.inf:
            raise ConfigError(f"RetimeData.fps must be a positive finite number, got {self.fps!r}")
        seqs = tuple(self.sequences)
        if not seqs:
            raise ConfigError("RetimeData needs at least one sequence")
        p = None
        for i, x in enumerate(seqs):
            if not isinstance(x, torch.Tensor) or x.ndim != 2 or not x.is_floating_point() or x.shape[0] < 1:
                raise ConfigError(f"RetimeData.sequences[{i}] must be a (T, p) float tensor, got "
                                  f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")
            if p is not None and x.shape[1] != p:
                raise ConfigError(f"RetimeData.sequences[{i}] has {x.shape[1]} columns, the first has {p}")
            if not bool(torch.isfinite(x).all()):
                raise ConfigError(f"RetimeData.sequences[{i}] contains NaN or infinite values")
            p = x.shape[1]
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "sequences", tuple(x.detach().to("cpu", torch.float64) for x in seqs))

    @property
    def frames(self) -> int:
        """Frames in all sequences."""
        return int(sum(x.shape[0] for x in self.sequences))


class MotionModel(nn.Module):
    """Everything learnt about one motion type.

    Args:
        skeleton: the body's skeleton (its bone lengths set the body's proportions).
        geometry: segment radii for rendering.
        base: the fitted base space over the ``state`` vectors.
        prior: the mixture prior over base coordinates (paper eq. 4).
        dynamics: AR(2) dynamics in base coordinates (paper eq. 6).
        key_frames: (c, p) cluster centres in base coordinates (the motion phases).
        key_frame_poses: (c, C) AMC poses of the training frames nearest the centres.
        fps: the frame rate the dynamics were learnt at.
        state: ``"canonical"`` (heading-free, tracking) or ``"raw"`` (paper's 59-D vector).
        config: the resolved training config (a plain mapping), kept in the checkpoint.
        locomotion: how the activity moves through the scene (learnt from the training mocap;
            ``None`` for checkpoints written before it was learnt): the direction-of-travel term.
        retime: the training motion at its recording rate, to refit the dynamics for another frame
            rate (``None``: only ``fps`` is available).

    Shapes:
        base_to_amc: x (..., p), heading (...,) → (..., C) AMC channels (root at the origin).
        joints: x (..., p), heading (...,) → (..., J, 3) root-relative joints in metres.
        amc_to_base: poses (..., C) → x (..., p), heading (...,).
    """

    def __init__(
        self,
        skeleton: Skeleton,
        geometry: BodyGeometry,
        base: BaseSpace,
        prior: MixturePrior,
        dynamics: AR2Dynamics,
        key_frames: torch.Tensor,
        key_frame_poses: torch.Tensor,
        fps: float,
        state: str = "canonical",
        config: dict | None = None,
        locomotion: Optional[LocomotionStats] = None,
        retime: Optional[RetimeData] = None,
    ):
        super().__init__()
        if state not in STATE_KINDS:
            raise ValueError(f"state must be one of {STATE_KINDS}, got {state!r}")
        self.skeleton = skeleton
        self.geometry = geometry
        self.base = base
        self.prior = prior
        self.dynamics = dynamics
        self.register_buffer("key_frames", key_frames)
        self.register_buffer("key_frame_poses", key_frame_poses)
        self.fps = float(fps)
        self.state = state
        self.config = dict(config or {})
        if locomotion is not None and not isinstance(locomotion, LocomotionStats):
            raise ConfigError(f"locomotion must be a LocomotionStats, got {type(locomotion).__name__}")
        if retime is not None:
            if not isinstance(retime, RetimeData):
                raise ConfigError(f"retime must be a RetimeData, got {type(retime).__name__}")
            if base.is_fitted and retime.sequences[0].shape[1] != base.n_components:
                raise ShapeError(f"retime sequences have {retime.sequences[0].shape[1]} columns, the base space "
                                 f"has p = {base.n_components}")
        self.locomotion = locomotion
        self.retime = retime
        self._retimed: dict[float, AR2Dynamics] = {}
        self.layout = PoseLayout.from_skeleton(skeleton)
        want = self.layout.canonical_dim if state == "canonical" else self.layout.state_dim
        if base.is_fitted and base.dim != want:
            raise ShapeError(f"a {state} base space must have dimension {want}, got {base.dim}")

    # ---------------------------------------------------------------------------------- helpers

    @property
    def n_components(self) -> int:
        """Base-space dimension p."""
        return self.base.n_components

    @property
    def dtype(self) -> torch.dtype:
        return self.skeleton.lengths.dtype

    @property
    def device(self) -> torch.device:
        return self.skeleton.lengths.device

    def state_vectors(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's state vectors of AMC poses and their headings.

        For ``"canonical"`` models the heading is split off; for ``"raw"`` models it stays inside
        the root rotation and the returned heading is 0.

        Shapes:
            poses: (..., C) → state (..., D), heading (...,).
        """
        if self.state == "canonical":
            cp = amc_to_canonical(poses, self.layout)
            return cp.state, cp.heading
        s = amc_to_state(poses, self.layout)
        return s, torch.zeros(s.shape[:-1], dtype=s.dtype, device=s.device)

    def amc_to_base(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Base coordinates and heading of AMC poses (the root translation is dropped)."""
        s, h = self.state_vectors(poses.to(self.dtype))
        return self.base.project(s), h

    def base_to_amc(self, x: torch.Tensor, heading: torch.Tensor | None = None, reference: torch.Tensor | None = None) -> torch.Tensor:
        """AMC channels (degrees; root translation 0) of base coordinates turned by ``heading``.

        ``reference``: AMC poses whose root Euler branch the result should follow (e.g. the previous
        frame), see :func:`~motionbase.body.pose.canonical_to_amc`.
        """
        check_tensor(x, "x", trailing=(self.n_components,))
        s = self.base.reconstruct(x)
        if heading is None:
            heading = torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device)
        if heading.shape != x.shape[:-1]:
            raise ShapeError(f"heading must have shape {tuple(x.shape[:-1])}, got {tuple(heading.shape)}")
        return _state_to_amc(s, heading, self.layout, self.state, reference)

    def base_mirror(self):
        """The left/right exchange of the body in base coordinates
        (:class:`~motionbase.body.mirror.BaseMirror`: exact when the model was trained with
        ``model.mirror``, else projected back onto the space, with its residual).

        Raises:
            ConfigError: a ``"raw"`` model (its heading is inside the state; the exchange needs the
                heading-canonical state).
            ShapeError: the skeleton has no left/right mirror.
        """
        from motionbase.body.mirror import base_mirror, channel_mirror

        if self.state != "canonical":
            raise ConfigError("the left/right mirror of the base space needs a canonical model, this one is "
                              f"{self.state!r}")
        return base_mirror(self.base.mean, self.base.basis, channel_mirror(self.skeleton, "canonical"))

    def joints(self, x: torch.Tensor, heading: torch.Tensor | None = None) -> torch.Tensor:
        """Root-relative joint positions (metres, world frame) of base coordinates."""
        return self.skeleton(self.base_to_amc(x, heading))

    @property
    def can_retime(self) -> bool:
        """Whether :meth:`dynamics_at` can refit the dynamics for another frame rate."""
        return self.retime is not None

    def dynamics_at(self, fps: float) -> AR2Dynamics:
        """The AR(2) dynamics for input at ``fps`` frames per second.

        At the model's own rate these are its dynamics, unchanged. At another rate they are refit
        by least squares (as in training, without fine-tuning) on the training motion resampled
        to ``fps`` from its recording rate, on the model's device and dtype; each rate is fit once
        and kept.

        Raises:
            ConfigError: ``fps`` not a positive finite number, or another rate for a model without
                :attr:`retime` data (a checkpoint from before it was kept: retrain it).
        """
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < math.inf:
            raise ConfigError(f"the frame rate must be a positive finite number, got {fps!r}")
        if abs(fps - self.fps) <= 1e-9 * self.fps:
            return self.dynamics
        if self.retime is None:
            raise ConfigError(f"the model's dynamics were learnt at {self.fps:g} fps and its checkpoint keeps no "
                              f"training motion to refit them at {fps:g} fps; retrain it with train.py")
        key = round(float(fps), 9)
        if key not in self._retimed:
            seqs = [resample_sequence(x, self.retime.fps, float(fps)) for x in self.retime.sequences]
            seqs = [x for x in seqs if x.shape[0] >= 3]
            if not seqs:
                raise ConfigError(f"the training motion is too short to fit AR(2) dynamics at {fps:g} fps")
            dyn = AR2Dynamics(self.n_components, forgetting=self.dynamics.forgetting).fit(seqs)
            self._retimed[key] = dyn.to(device=self.device, dtype=self.dtype)
        return self._retimed[key]

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self._retimed = {}  # refit on the new device / dtype when next asked for
        return out

    def extra_repr(self) -> str:
        return f"state={self.state!r}, p={self.n_components}, clusters={self.key_frames.shape[0]}, fps={self.fps}"


# ------------------------------------------------------------------------------------ checkpoints


_CHECKSUM_KEYS = ("asf", "state", "fps", "n_components", "n_clusters", "segment_names", "config")


def _state_to_amc(s: torch.Tensor, heading: torch.Tensor, layout: PoseLayout, state: str,
                  reference: torch.Tensor | None = None) -> torch.Tensor:
    """AMC channels (degrees; root translation 0) of state vectors ``s`` turned by ``heading``: what
    :meth:`MotionModel.base_to_amc` does after the base space's reconstruction, row by row.

    Shapes:
        s: (..., D), heading: (...), reference: (..., C) or None → (..., C).
    """
    L = layout
    G, dofs = _root_matrix_and_dofs(s, heading, L, state)
    ref = None
    if reference is not None:
        ref = reference[..., list(L.rotation)].to(device=s.device, dtype=s.dtype)  # the stream's is on the CPU
        ref = torch.deg2rad(ref) if L.degrees else ref
    ang = root_angles_from_matrix(G, L, ref)
    out = s.new_zeros(*s.shape[:-1], L.n_channels)
    out[..., list(L.rotation)] = L._from_rad(ang)
    out[..., list(L.dofs)] = L._from_rad(dofs)
    return out


def _root_matrix_and_dofs(s: torch.Tensor, heading: torch.Tensor, layout: PoseLayout,
                          state: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The root's rotation G (..., 3, 3) turned by ``heading`` and the joint DOFs (..., D') (radians)
    of state vectors ``s`` (..., D)."""
    if state == "canonical":
        # G = Ry(heading) · Rx(tilt_x) · Rz(tilt_z)
        yxz = torch.cat([heading.unsqueeze(-1), s[..., :2]], dim=-1)
        return rotations.euler_angles_to_matrix(yxz, "YXZ"), s[..., 2:]
    # G = Ry(heading) · G_raw
    return yaw_matrix(heading) @ root_rotation(s[..., :3], layout), s[..., 3:]


def state_to_continuous_amc(s: torch.Tensor, heading: torch.Tensor, layout: PoseLayout, state: str) -> torch.Tensor:
    """AMC channels of a sequence of state vectors, each row's root Euler branch following the row
    before it: :func:`_state_to_amc` of row t with row t − 1's output as its reference (row 0 with
    none), the rotations of all the rows in one batch and only the choice of branch row by row.

    Shapes:
        s: (T, D), heading: (T,) → (T, C).
    """
    L = layout
    G, dofs = _root_matrix_and_dofs(s, heading, L, state)
    a, b = root_angle_branches(G, L)
    out = s.new_zeros(s.shape[0], L.n_channels)
    out[:, list(L.dofs)] = L._from_rad(dofs)
    rows, previous = [], None
    for t in range(s.shape[0]):
        # the branch nearest the previous row's angles, as that row's channels hold them
        ang = a[t] if previous is None else nearest_branch(a[t], b[t], L._to_rad(previous))
        previous = L._from_rad(ang)
        rows.append(previous)
    out[:, list(L.rotation)] = torch.stack(rows)
    return out


def _layout_key(m: "MotionModel") -> tuple:
    """What models must share for their state vectors to become AMC poses in one batch."""
    L = m.layout
    return (L.channel_names, L.translation, L.rotation, L.dofs, L.root_order,
            L.orientation.detach().cpu().numpy().tobytes(), L.degrees, L.metres_per_unit, m.state, m.dtype, m.device)


def poses_of_models(models: Sequence["MotionModel"], xs: Sequence[torch.Tensor],
                    headings: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """:meth:`MotionModel.base_to_amc` of several models (a bank's activities), each on its own base
    coordinates: each model's base space reconstructs its own state vectors, and the rest (the root's
    rotation from the heading, its Euler angles, the channels) runs in one batch for the models of
    one pose layout and state kind. Each model's poses equal its own ``base_to_amc``'s bit for bit
    (their gradients, to rounding).

    Raises:
        ShapeError: lists of different lengths, or empty; coordinates that are not (..., p) of their
            model, or headings of another shape than their coordinates' leading dimensions.

    Shapes:
        xs: K of (..., p_k), headings: K of (...) → K of (..., C_k).
    """
    models, xs, headings = list(models), list(xs), list(headings)
    if not (len(models) == len(xs) == len(headings)) or not models:
        raise ShapeError(f"poses_of_models: {len(models)} models, {len(xs)} coordinate sets and {len(headings)} "
                         "heading sets; one of each per model, at least one")
    if len(models) == 1:
        return [models[0].base_to_amc(xs[0], headings[0])]
    states = []
    for m, x, h in zip(models, xs, headings):
        check_tensor(x, "x", trailing=(m.n_components,))
        if h.shape != x.shape[:-1]:
            raise ShapeError(f"heading must have shape {tuple(x.shape[:-1])}, got {tuple(h.shape)}")
        states.append(m.base.reconstruct(x))
    groups: dict[tuple, list[int]] = {}
    keys: dict[int, tuple] = {}  # each distinct model's key once (a bank lists each model once per body)
    for i, m in enumerate(models):
        if id(m) not in keys:
            keys[id(m)] = _layout_key(m)
        groups.setdefault(keys[id(m)], []).append(i)
    out: list = [None] * len(models)
    for group in groups.values():
        m = models[group[0]]
        D = states[group[0]].shape[-1]
        flat = _state_to_amc(torch.cat([states[i].reshape(-1, D) for i in group]),
                             torch.cat([headings[i].reshape(-1) for i in group]), m.layout, m.state)
        start = 0
        for i in group:
            n = headings[i].numel()
            out[i] = flat[start:start + n].reshape(*headings[i].shape, flat.shape[-1])
            start += n
    return out


def _hash_tensor(h, name: str, t: torch.Tensor) -> None:
    h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
    h.update(t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())


def model_fingerprint(model: "MotionModel") -> str:
    """SHA-256 of what a model tracks with, the same whichever dtype or device it was loaded on.

    Over the skeleton's ASF text (bone axes, directions and lengths), the frame rate, the state kind,
    the locomotion statistics, the retiming data's rate, and every tensor of the state dict by name
    and shape, its floating values rounded to float32 (a float32 load of a float64 checkpoint gives
    the same fingerprint). ``track.py --resume`` compares it with the one of the model that tracked
    a run's frames, so that they are not continued by another.
    """
    h = hashlib.sha256()
    loc, retime = getattr(model, "locomotion", None), getattr(model, "retime", None)
    meta = {"asf": format_asf(model.skeleton.asf), "channels": model.layout.n_channels, "state": model.state,
            "fps": float(model.fps), "n_components": int(model.n_components),
            "locomotion": loc.to_dict() if loc is not None else None,
            "retime_fps": float(retime.fps) if retime is not None else None}
    h.update(json.dumps(meta, sort_keys=True).encode())
    sd = model.state_dict()
    for name in sorted(sd):
        t = sd[name].detach().cpu()
        _hash_tensor(h, name, t.to(torch.float32) if t.is_floating_point() else t)
    return h.hexdigest()


def _checksum(payload: dict[str, Any]) -> str:
    """SHA-256 over a checkpoint's fields and every tensor's name, dtype, shape and bytes.

    Version 2 adds the locomotion statistics and the retiming data (version 1 checksums stay valid).
    """
    h = hashlib.sha256()
    meta = {k: payload.get(k) for k in _CHECKSUM_KEYS}
    v2 = payload.get("version") == 2
    if v2:
        retime = payload.get("retime")
        meta["locomotion"] = payload.get("locomotion")
        meta["retime_fps"] = retime.get("fps") if isinstance(retime, dict) else repr(retime)
    h.update(json.dumps(meta, sort_keys=True, default=repr).encode())
    for name in sorted(payload["state_dict"]):
        _hash_tensor(h, name, payload["state_dict"][name])
    if v2 and isinstance(payload.get("retime"), dict):
        for i, t in enumerate(payload["retime"].get("sequences") or []):
            _hash_tensor(h, f"retime.{i}", t)
    return h.hexdigest()


def save_model(model: MotionModel, path: str | Path) -> Path:
    """Write ``model`` as a checkpoint: state dict, skeleton ASF text, sizes, the config and a checksum.

    The file is written to a temporary name and renamed, so an interrupted save leaves no
    half-written checkpoint behind. The SHA-256 ``checksum`` over every field and tensor lets
    :func:`load_model` tell a file altered on disk (whose bytes still parse) from the saved one.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_payload(model_payload(model), p)
    return p


def write_payload(payload: dict, p: Path) -> None:
    """``torch.save`` to a temporary name, then rename (no half-written file is ever left at ``p``)."""
    tmp = p.with_name(p.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(p)


def model_payload(model: MotionModel) -> dict[str, Any]:
    """The checkpoint record of one model (what :func:`save_model` writes), its checksum included."""
    payload = {
        "format": _FORMAT,
        "version": CHECKPOINT_VERSION,
        "asf": format_asf(model.skeleton.asf),
        "state": model.state,
        "fps": model.fps,
        "n_components": model.n_components,
        "n_clusters": int(model.key_frames.shape[0]),
        "segment_names": list(model.geometry.segment_names),
        "config": model.config,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "locomotion": model.locomotion.to_dict() if model.locomotion is not None else None,
        "retime": ({"fps": model.retime.fps, "sequences": list(model.retime.sequences)}
                   if model.retime is not None else None),
    }
    payload["checksum"] = _checksum(payload)
    return payload


def _read_payload(p: Path) -> dict[str, Any]:
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {p}")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)  # no code runs from a pickle
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, io.UnsupportedOperation) as e:
        raise CheckpointError(f"{p}: not a readable motionbase checkpoint (corrupted or truncated: {e})") from None
    except Exception as e:  # unpickling garbage can raise nearly anything
        raise CheckpointError(f"{p}: not a readable motionbase checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("format") not in (_FORMAT, BANK_FORMAT):
        raise CheckpointError(f"{p}: not a motionbase model checkpoint")
    if payload.get("format") == BANK_FORMAT:
        return payload  # its version is checked by the bank's reader
    if payload.get("version") not in _READABLE_VERSIONS:
        raise CheckpointError(
            f"{p}: checkpoint version {payload.get('version')!r} is not supported by this motionbase "
            f"(reads versions {', '.join(map(str, _READABLE_VERSIONS))}); retrain the model with train.py"
        )
    return payload


def _extras(p: Path, payload: dict) -> tuple[Optional[LocomotionStats], Optional[RetimeData]]:
    """A version-2 checkpoint's locomotion statistics and retiming data (``None`` when absent)."""
    loc = payload.get("locomotion")
    ret = payload.get("retime")
    try:
        locomotion = LocomotionStats.from_dict(loc) if loc is not None else None
    except ConfigError as e:
        raise CheckpointError(f"{p}: {e}") from None
    retime = None
    if ret is not None:
        if not isinstance(ret, dict) or not isinstance(ret.get("sequences"), (list, tuple)):
            raise CheckpointError(f"{p}: retime must hold a frame rate and a list of sequences")
        try:
            retime = RetimeData(ret.get("fps"), tuple(ret["sequences"]))
        except ConfigError as e:
            raise CheckpointError(f"{p}: {e}") from None
        if retime.sequences[0].shape[1] != payload.get("n_components"):
            raise CheckpointError(f"{p}: retime sequences have {retime.sequences[0].shape[1]} columns, "
                                  f"expected p = {payload.get('n_components')}")
    return locomotion, retime


def _check_contents(p: Path, sd: dict, payload: dict, n_channels: int) -> None:
    """Shapes and values of a checkpoint's tensors, before any module is built from them.

    The modules take their sizes from the state dict, so without this a checkpoint with a tensor of
    the wrong shape, or NaN in it, would load and fail later far from the file.
    """
    fps = payload.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
        raise CheckpointError(f"{p}: fps must be a finite number > 0, got {fps!r}")
    for name in ("n_components", "n_clusters"):
        v = payload.get(name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise CheckpointError(f"{p}: {name} must be an int >= 1, got {v!r}")
    for k, v in sd.items():
        if not isinstance(v, torch.Tensor):
            raise CheckpointError(f"{p}: state_dict[{k!r}] is a {type(v).__name__}, not a tensor")
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise CheckpointError(f"{p}: state_dict[{k!r}] contains NaN or infinite values")
    pd, c = payload["n_components"], payload["n_clusters"]
    D = sd["base.mean"].shape[0] if isinstance(sd.get("base.mean"), torch.Tensor) and sd["base.mean"].ndim == 1 else None
    expected = {
        "key_frames": (c, pd), "key_frame_poses": (c, n_channels), "base.mean": (D,), "base.basis": (pd, D),
        "prior.weights": (c,),
        "prior.means": (c, pd), "prior.covariances": (c, pd, pd),
    }
    # the variances of k = min(T, D) principal directions (fewer than D when trained on T < D frames)
    k_var = sd["base.explained_variance"].shape[0] if isinstance(sd.get("base.explained_variance"), torch.Tensor) \
        and sd["base.explained_variance"].ndim == 1 and D is not None and pd <= sd["base.explained_variance"].shape[0] <= D \
        else D
    expected.update({"base.explained_variance": (k_var,), "base.explained_variance_ratio": (k_var,)})
    for k, shape in expected.items():
        if k not in sd:
            raise CheckpointError(f"{p}: state_dict has no {k!r}")
        if D is None or tuple(sd[k].shape) != shape:
            raise CheckpointError(f"{p}: state_dict[{k!r}] has shape {tuple(sd[k].shape)}, expected {shape} "
                                  f"(p={pd}, clusters={c}, channels={n_channels}, state dim={D})")


def load_model(path: str | Path, device: torch.device | str = "cpu", dtype: torch.dtype | None = None):
    """Load a checkpoint written by :func:`save_model` (a :class:`MotionModel`) or by
    :func:`motionbase.bank.save_bank` (a :class:`~motionbase.bank.MotionBank`) onto ``device`` (and
    ``dtype``, default as saved).

    Raises:
        CheckpointError: missing, corrupted or truncated file, a checksum mismatch, another format,
            or another version.
    """
    p = Path(path)
    payload = _read_payload(p)
    if payload.get("format") == BANK_FORMAT:
        from motionbase.bank import bank_from_payload

        return bank_from_payload(p, payload, device, dtype)
    return model_from_payload(p, payload, device, dtype)


def model_from_payload(p: Path, payload: dict, device: torch.device | str = "cpu",
                       dtype: torch.dtype | None = None) -> MotionModel:
    """The model of one checkpoint record (:func:`model_payload`); ``p`` names it in errors."""
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT or payload.get("version") not in _READABLE_VERSIONS:
        raise CheckpointError(f"{p}: not a motionbase model record of a readable version")
    if "checksum" in payload:  # checkpoints written before the checksum existed load without it
        try:
            ok = payload["checksum"] == _checksum(payload)
        except Exception as e:
            raise CheckpointError(f"{p}: checkpoint content does not fit this motionbase ({type(e).__name__}: {e})") from None
        if not ok:
            raise CheckpointError(f"{p}: checksum mismatch: the file was altered or corrupted after it was saved; "
                                  "retrain the model with train.py")
    try:
        skeleton = Skeleton(parse_asf(payload["asf"], f"{p} (skeleton)"))
        sd = payload["state_dict"]
        keep = set(payload["segment_names"])
        excluded = [n for n in skeleton.joint_names[1:] if n not in keep]
        geometry = BodyGeometry.from_skeleton(skeleton, exclude=excluded)
        p_dim = int(payload["n_components"])
        locomotion, retime = _extras(p, payload)
        model = MotionModel(
            skeleton=skeleton,
            geometry=geometry,
            base=BaseSpace(n_components=p_dim),
            prior=MixturePrior(),
            dynamics=AR2Dynamics(p_dim),
            key_frames=torch.zeros_like(sd["key_frames"]),
            key_frame_poses=torch.zeros_like(sd["key_frame_poses"]),
            fps=float(payload["fps"]),
            state=payload["state"],
            config=payload.get("config") or {},
            locomotion=locomotion,
            retime=retime,
        )
        _check_contents(p, sd, payload, len(skeleton.channel_names))
        model.load_state_dict(sd)
    except CheckpointError:
        raise
    except Exception as e:
        raise CheckpointError(f"{p}: checkpoint content does not fit this motionbase ({type(e).__name__}: {e})") from None
    try:
        model.to(device=device)
    except (RuntimeError, AssertionError, ValueError) as e:
        from motionbase.errors import DeviceError

        raise DeviceError(f"cannot load {p} onto device {device!r}: {e}") from None
    if dtype is not None:
        model.to(dtype=dtype)
    return model
