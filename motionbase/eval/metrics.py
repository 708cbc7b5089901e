"""Accuracy metrics of docs/design.md §6 (batched torch functions; results in metres/radians unless named).

* :func:`mpjpe` — mean per-joint position error (root-relative joints).
* :func:`pa_mpjpe` — the same after a per-frame similarity Procrustes alignment.
* :func:`joint_angle_error` — mean absolute joint-angle error over DOFs, angles wrapped.
* :func:`heading_error` — absolute heading difference wrapped to [0, π].
* :func:`mirror_rate` — fraction of frames whose heading error is near π (front/back mirror).
* :func:`path_errors` — the tracked root path against the truth: position error, and the clip's
  direction of travel.
* :func:`crossing_direction` / :func:`faces_crossing` — which way a person crosses the image (from
  the silhouettes' centroids) and on which frames the tracked body faces that way (real footage
  without 3D ground truth).
* :func:`depth_ambiguous_mpjpe` — MPJPE up to the silhouette's depth ambiguity: against the ground
  truth or its reflection through the image plane (with left and right swapped), whichever is closer
  per frame. A silhouette cannot tell these two apart, so this is the error a silhouette tracker can
  be held to; report it next to the plain MPJPE, never instead of it.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError

__all__ = [
    "EVAL_JOINTS",
    "path_errors",
    "crossing_direction",
    "faces_crossing",
    "mpjpe",
    "pa_mpjpe",
    "procrustes_align",
    "joint_angle_error",
    "heading_error",
    "depth_ambiguous_heading_error",
    "mirror_rate",
    "MIRROR_THRESHOLD",
    "depth_mirror",
    "depth_ambiguous_mpjpe",
    "left_right_swap",
]

#: The 15 joints reported (ASF bone end points), docs/design.md §6.
EVAL_JOINTS = ("lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot", "lhumerus", "lradius", "rhumerus",
               "rradius", "head", "thorax", "lclavicle", "rclavicle", "lowerback")
#: A heading error above this (radians, 150°) counts as a front/back mirror.
MIRROR_THRESHOLD = math.radians(150.0)


def _pair(pred: torch.Tensor, gt: torch.Tensor) -> None:
    check_tensor(pred, "pred", trailing=(None, 3))
    check_tensor(gt, "gt", trailing=(None, 3))
    if pred.shape != gt.shape:
        raise ShapeError(f"pred and gt must have the same shape, got {tuple(pred.shape)} and {tuple(gt.shape)}")


def mpjpe(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean over joints of ``‖pred_j − gt_j‖`` (both already root-relative, same frame).

    Shapes:
        pred, gt: (..., J, 3) → (...).
    """
    _pair(pred, gt)
    return (pred - gt).norm(dim=-1).mean(-1)


def procrustes_align(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """``pred`` after the similarity (scale s, rotation R, translation t) best fitting it to ``gt``.

    Umeyama's closed form: with centred X (pred) and Y (gt), ``U Σ Vᵀ = svd(Yᵀ X)``,
    ``R = U D Vᵀ`` (D fixes a reflection), ``s = tr(Σ D) / ‖X‖²``.

    Shapes:
        pred, gt: (..., J, 3) → (..., J, 3).
    """
    _pair(pred, gt)
    mx, my = pred.mean(-2, keepdim=True), gt.mean(-2, keepdim=True)
    X, Y = pred - mx, gt - my
    U, S, Vh = torch.linalg.svd(Y.transpose(-1, -2) @ X)
    d = torch.sign(torch.linalg.det(U @ Vh))
    D = torch.ones_like(S)
    D[..., -1] = d
    R = U @ torch.diag_embed(D) @ Vh
    # s = tr(Σ D) / ‖X‖²
    s = (S * D).sum(-1) / X.pow(2).sum((-1, -2)).clamp_min(1e-30)
    return s[..., None, None] * X @ R.transpose(-1, -2) + my


def pa_mpjpe(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """MPJPE after per-frame similarity Procrustes alignment of ``pred`` to ``gt``.

    Shapes:
        pred, gt: (..., J, 3) → (...).
    """
    return mpjpe(procrustes_align(pred, gt), gt)


def _wrap(d: torch.Tensor, period: float) -> torch.Tensor:
    return torch.remainder(d + period / 2, period) - period / 2


def joint_angle_error(pred: torch.Tensor, gt: torch.Tensor, dofs: Sequence[int] | torch.Tensor | None = None,
                      degrees: bool = True) -> torch.Tensor:
    """Mean absolute angle difference over the chosen channels, wrapped to [−180°, 180°).

    Args:
        pred, gt: angle channels (AMC poses in degrees when ``degrees``; else radians).
        dofs: channel indices to average (default: all).

    Shapes:
        pred, gt: (..., C) → (...).
    """
    check_tensor(pred, "pred", min_ndim=1)
    if pred.shape != gt.shape:
        raise ShapeError(f"pred and gt must have the same shape, got {tuple(pred.shape)} and {tuple(gt.shape)}")
    if dofs is not None:
        idx = torch.as_tensor(dofs, device=pred.device)
        pred, gt = pred[..., idx], gt[..., idx]
    return _wrap(pred - gt, 360.0 if degrees else 2 * math.pi).abs().mean(-1)


def heading_error(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """``|pred − gt|`` wrapped to [0, π] (radians).

    Shapes:
        pred, gt: (...) → (...).
    """
    if pred.shape != gt.shape:
        raise ShapeError(f"pred and gt must have the same shape, got {tuple(pred.shape)} and {tuple(gt.shape)}")
    return _wrap(pred - gt, 2 * math.pi).abs()


def depth_ambiguous_heading_error(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """``min(heading_error(pred, gt), heading_error(pred, π − gt))``: the heading error up to the
    depth mirror (yaw π − h has the same silhouette as h, see :func:`depth_mirror`), radians.

    Shapes:
        pred, gt: (...) → (...).
    """
    return torch.minimum(heading_error(pred, gt), heading_error(pred, math.pi - gt))


def mirror_rate(pred: torch.Tensor, gt: torch.Tensor, threshold: float = MIRROR_THRESHOLD) -> float:
    """Fraction of frames whose heading error exceeds ``threshold`` (near-π: front/back mirrored)."""
    e = heading_error(pred, gt)
    return float((e > threshold).to(torch.float64).mean()) if e.numel() else 0.0


def left_right_swap(names: Sequence[str]) -> list[int]:
    """Index permutation exchanging left and right joints (``lfemur`` ↔ ``rfemur``; others fixed)."""
    pos = {n: i for i, n in enumerate(names)}
    out = []
    for n in names:
        other = ("r" + n[1:]) if n.startswith("l") else ("l" + n[1:]) if n.startswith("r") else n
        out.append(pos.get(other, pos[n]))
    return out


def depth_mirror(joints: torch.Tensor, swap: Sequence[int]) -> torch.Tensor:
    """The pose whose silhouette equals ``joints``': reflected through the image plane (z → −z in the
    camera frame, root-relative) with left and right exchanged (a reflected body is a real body of the
    other handedness).

    Shapes:
        joints: (..., J, 3) root-relative camera frame → (..., J, 3).
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    flip = torch.tensor([1.0, 1.0, -1.0], dtype=joints.dtype, device=joints.device)
    return (joints * flip)[..., list(swap), :]


def depth_ambiguous_mpjpe(pred: torch.Tensor, gt: torch.Tensor, swap: Sequence[int]) -> torch.Tensor:
    """Per frame ``min(MPJPE(pred, gt), MPJPE(pred, depth_mirror(gt)))``.

    Shapes:
        pred, gt: (..., J, 3) → (...).
    """
    return torch.minimum(mpjpe(pred, gt), mpjpe(pred, depth_mirror(gt, swap)))


def one_reading_mpjpe(pred: torch.Tensor, gt: torch.Tensor, swap: Sequence[int]) -> float:
    """MPJPE with one reading per clip: the clip's mean MPJPE against the truth as it is, or against
    its depth mirror throughout, whichever is lower. A clip read in the mirror from start to end is
    forgiven (nothing in an orthographic silhouette tells the two apart); a flip mid-clip is not.

    Shapes:
        pred, gt: (T, J, 3) root-relative camera frame → a float (metres).
    """
    _pair(pred, gt)
    return float(torch.minimum(mpjpe(pred, gt).mean(), mpjpe(pred, depth_mirror(gt, swap)).mean()))


#: :func:`phase_against_share` counts a frame where the truth's legs move by at least this share of
#: their fastest step (slower frames, near the turning points of a swing, carry no direction).
PHASE_MIN_SPEED = 0.2


def leg_phase(joints: torch.Tensor, facing: torch.Tensor, names: Sequence[str]) -> torch.Tensor:
    """The signed gait phase of each frame: how far the left foot is ahead of the right along
    ``facing`` (``(lfoot − rfoot) · f``), metres.

    Shapes:
        joints: (T, J, 3) root-relative, facing: (T, 3) unit vectors in the same frame → (T,).
    """
    check_tensor(joints, "joints", trailing=(len(names), 3))
    pos = {n: i for i, n in enumerate(names)}
    if "lfoot" not in pos or "rfoot" not in pos:
        raise ShapeError(f"the joints must include lfoot and rfoot, got {list(names)}")
    d = joints[..., pos["lfoot"], :] - joints[..., pos["rfoot"], :]
    return (d * facing.to(d)).sum(-1)


def truth_facing(gt: torch.Tensor, names: Sequence[str]) -> torch.Tensor:
    """The truth's horizontal facing direction per frame in the camera frame (OpenCV axes, y
    down): perpendicular to its hip axis ``lfemur − rfemur`` in the ground plane.

    Shapes:
        gt: (T, J, 3) → (T, 3).
    """
    pos = {n: i for i, n in enumerate(names)}
    lr = gt[..., pos["lfemur"], :] - gt[..., pos["rfemur"], :]
    lr = torch.stack([lr[..., 0], torch.zeros_like(lr[..., 0]), lr[..., 2]], -1)
    # f = (lfemur − rfemur) × down (its sign does not matter: the estimate and the truth are read along the same f)
    down = torch.tensor([0.0, 1.0, 0.0], dtype=gt.dtype, device=gt.device).expand_as(lr)
    f = torch.linalg.cross(lr, down)
    return f / f.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def phase_against_share(pred: torch.Tensor, gt: torch.Tensor, names: Sequence[str],
                        min_speed: float = PHASE_MIN_SPEED) -> float:
    """The share of frames where the estimate's gait phase (:func:`leg_phase`, along the truth's
    facing) moves against the truth's: the legs swing the other way (a leg exchange, or a swing
    that reversed). Frames where the truth's phase moves slower than ``min_speed`` of its fastest
    are not counted; NaN when none is left.

    Shapes:
        pred, gt: (T, J, 3) root-relative, the same frame → a float in [0, 1].
    """
    _pair(pred, gt)
    f = truth_facing(gt, names)
    dp = torch.diff(leg_phase(pred, f, names))
    dg = torch.diff(leg_phase(gt, f, names))
    if dg.numel() == 0:
        return float("nan")
    counted = dg.abs() >= min_speed * float(dg.abs().max())
    if not bool(counted.any()):
        return float("nan")
    against = (dp * dg < 0) & counted
    return float(against.sum()) / float(counted.sum())


def crossing_direction(centroid_x: torch.Tensor, min_pixels: float = 10.0) -> int:
    """Which way a person crosses the image: ``+1`` to the right, ``−1`` to the left, ``0`` neither.

    The robust (Theil–Sen) slope of the silhouettes' centroid column over the frames, times the
    clip's length, must move the person by at least ``min_pixels``; NaN entries (frames without a
    silhouette) are left out.

    Shapes:
        centroid_x: (T,) pixels → int.
    """
    from motionbase.track.trajectory import theil_sen_slope

    check_tensor(centroid_x, "centroid_x", shape=("T",))
    x = centroid_x.to(torch.float64)
    ok = torch.isfinite(x)
    if int(ok.sum()) < 2:
        return 0
    t = torch.arange(x.shape[0], dtype=torch.float64)[ok]
    slope = float(theil_sen_slope(t, x[ok]))
    moved = slope * float(t[-1] - t[0])
    return 0 if not abs(moved) >= min_pixels else (1 if moved > 0 else -1)


def faces_crossing(heading: torch.Tensor, direction: int) -> torch.Tensor:
    """Frames whose body faces the way the person crosses the image (``sin h`` has its sign).

    Heading 0 faces the camera and π/2 walks to the image right (the tracker's convention), so a
    person crossing to the right faces it when ``sin h > 0``.

    Shapes:
        heading: (T,) radians → (T,) bool (all False when ``direction`` is 0).
    """
    check_tensor(heading, "heading", shape=("T",))
    if isinstance(direction, bool) or direction not in (-1, 0, 1):
        raise ConfigError(f"direction must be -1, 0 or +1, got {direction!r}")
    return torch.sin(heading) * direction > 0


def path_errors(root: torch.Tensor | None, measured: torch.Tensor | None, truth: torch.Tensor, fps: float) -> dict:
    """The tracked root path against the true one (camera frame, metres).

    Returns ``root_error_m`` (median over the measured frames of the position error),
    ``path_direction_error_deg`` (the clip's direction of travel, the robust velocity over all its
    measured frames, against the truth's), ``moved_m`` (the truth's ground displacement from the
    first to the last frame) and ``true_speed_mps``; the first two are None without a measured root.

    Shapes:
        root: (T, 3) or None, measured: (T,) bool or None, truth: (T, 3) → dict.
    """
    from motionbase.track.trajectory import travel_direction

    check_tensor(truth, "truth", trailing=(3,))
    gt = truth.to(torch.float64)
    t = torch.arange(gt.shape[0], dtype=torch.float64) / fps
    true_dir = travel_direction(t, gt)
    out = {"moved_m": float((gt[-1, [0, 2]] - gt[0, [0, 2]]).norm()), "true_speed_mps": float(true_dir.speed)}
    if root is None or measured is None or int(measured.sum()) < 2:
        return {**out, "root_error_m": None, "path_direction_error_deg": None}
    m = measured.to(torch.bool)
    r = root.to(torch.float64)
    err = (r[m] - gt[m]).norm(dim=-1)
    d = travel_direction(t[m], r[m])
    dir_err = math.degrees(float(heading_error(d.heading.reshape(1), true_dir.heading.reshape(1))[0]))
    return {**out, "root_error_m": float(err.median()), "path_direction_error_deg": dir_err}
