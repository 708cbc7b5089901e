"""Accuracy metrics on hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest
import pytorch_kinematics.transforms as pkt
import torch

from motionbase.errors import ShapeError
from motionbase.eval.metrics import depth_ambiguous_heading_error, heading_error, joint_angle_error, mirror_rate, mpjpe, pa_mpjpe, procrustes_align


def test_mpjpe_hand_case():
    gt = torch.zeros(2, 3, 3, dtype=torch.float64)
    pred = gt.clone()
    pred[0, 0, 0] = 3.0  # one joint 3 m off in frame 0
    pred[1, :, 2] = 1.0  # every joint 1 m off in frame 1
    torch.testing.assert_close(mpjpe(pred, gt), torch.tensor([1.0, 1.0], dtype=torch.float64))


def test_procrustes_of_a_scaled_rotated_copy_is_zero():
    g = torch.Generator().manual_seed(0)
    gt = torch.randn(4, 15, 3, generator=g, dtype=torch.float64)
    R = pkt.euler_angles_to_matrix(torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64), "XYZ")
    pred = 1.7 * gt @ R.T + torch.tensor([0.5, -2.0, 1.0], dtype=torch.float64)
    assert mpjpe(pred, gt).min() > 0.1
    assert pa_mpjpe(pred, gt).max() < 1e-10
    torch.testing.assert_close(procrustes_align(pred, gt), gt, atol=1e-10, rtol=0)


def test_procrustes_does_not_reflect():
    gt = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=torch.float64)
    mirrored = gt * torch.tensor([-1.0, 1, 1], dtype=torch.float64)
    assert pa_mpjpe(mirrored, gt) > 0.05  # a reflection is not a rotation


def test_procrustes_matches_numpy_umeyama():
    g = torch.Generator().manual_seed(1)
    X = torch.randn(10, 3, generator=g, dtype=torch.float64)
    Y = torch.randn(10, 3, generator=g, dtype=torch.float64)
    x, y = X.numpy() - X.numpy().mean(0), Y.numpy() - Y.numpy().mean(0)
    U, S, Vt = np.linalg.svd(y.T @ x)
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (x**2).sum()
    want = s * x @ R.T + Y.numpy().mean(0)
    np.testing.assert_allclose(procrustes_align(X, Y).numpy(), want, atol=1e-12)


def test_angles_wrap_at_180():
    pred = torch.tensor([[179.0, -170.0, 10.0]], dtype=torch.float64)
    gt = torch.tensor([[-179.0, 170.0, 10.0]], dtype=torch.float64)
    torch.testing.assert_close(joint_angle_error(pred, gt), torch.tensor([(2 + 20 + 0) / 3], dtype=torch.float64))
    torch.testing.assert_close(joint_angle_error(pred, gt, dofs=[2]), torch.tensor([0.0], dtype=torch.float64))
    r = joint_angle_error(torch.deg2rad(pred), torch.deg2rad(gt), degrees=False)
    assert float(r) == pytest.approx(math.radians(22 / 3))


def test_heading_error_and_mirror_rate():
    pred = torch.tensor([0.1, math.pi - 0.05, -3.1, 1.0], dtype=torch.float64)
    gt = torch.tensor([-0.1, -math.pi + 0.05, 0.0, 1.0], dtype=torch.float64)
    e = heading_error(pred, gt)
    torch.testing.assert_close(e, torch.tensor([0.2, 0.1, 3.1, 0.0], dtype=torch.float64), atol=1e-12, rtol=0)
    assert mirror_rate(pred, gt) == pytest.approx(0.25)


def test_errors():
    with pytest.raises(ShapeError, match="same shape"):
        mpjpe(torch.zeros(2, 3, 3), torch.zeros(2, 4, 3))
    with pytest.raises(ShapeError, match=r"pred must have shape \(\.\.\., \*, 3\)"):
        mpjpe(torch.zeros(2, 3, 2), torch.zeros(2, 3, 2))
    with pytest.raises(ShapeError, match="same shape"):
        heading_error(torch.zeros(2), torch.zeros(3))


def test_depth_mirror_and_ambiguous_mpjpe():
    from motionbase.eval.metrics import EVAL_JOINTS, depth_ambiguous_mpjpe, depth_mirror, left_right_swap

    swap = left_right_swap(EVAL_JOINTS)
    names = list(EVAL_JOINTS)
    assert names[swap[names.index("lfemur")]] == "rfemur" and names[swap[names.index("head")]] == "head"
    assert names[swap[names.index("lowerback")]] == "lowerback"
    assert sorted(swap) == list(range(len(names)))
    g = torch.Generator().manual_seed(2)
    gt = torch.randn(3, len(names), 3, generator=g, dtype=torch.float64)
    m = depth_mirror(gt, swap)
    # reflecting twice gives the pose back; a reflected pose keeps the image-plane coordinates of the
    # swapped joints
    torch.testing.assert_close(depth_mirror(m, swap), gt)
    torch.testing.assert_close(m[..., 0], gt[..., swap, 0])
    torch.testing.assert_close(m[..., 2], -gt[..., swap, 2])
    # the mirrored truth is "right" under the ambiguous metric, not under the plain one
    assert depth_ambiguous_mpjpe(m, gt, swap).abs().max() < 1e-12
    assert (mpjpe(m, gt) > 0).all()
    e = depth_ambiguous_mpjpe(gt + 0.1, gt, swap)
    assert e.max() <= mpjpe(gt + 0.1, gt).max() + 1e-12


def test_depth_ambiguous_heading_error():
    gt = torch.tensor([math.radians(45.0), 0.0, math.radians(90.0), math.radians(170.0)], dtype=torch.float64)
    pred = torch.tensor([math.radians(135.0), math.radians(170.0), math.radians(80.0), math.radians(-170.0)],
                        dtype=torch.float64)
    # 135° is the mirror of 45°; 170° is 10° from the mirror (180°) of 0°; 80° is 10° from 90° (its own
    # mirror); −170° is 20° from 170° across ±180° and 180° from its mirror 10°
    want = torch.tensor([0.0, 10.0, 10.0, 20.0], dtype=torch.float64)
    torch.testing.assert_close(torch.rad2deg(depth_ambiguous_heading_error(pred, gt)), want, atol=1e-9, rtol=0)
    with pytest.raises(ShapeError, match="same shape"):
        depth_ambiguous_heading_error(torch.zeros(2), torch.zeros(3))


def _side_walk_joints(T=40):
    """A stick walker in the camera frame (OpenCV axes), seen from the side: facing +x, the feet
    swinging along x in antiphase; the hips along the camera's z."""
    from motionbase.eval.metrics import EVAL_JOINTS

    names = list(EVAL_JOINTS)
    J = len(names)
    t = torch.arange(T, dtype=torch.float64)
    phase = 2 * math.pi * t / 25.0
    joints = torch.zeros(T, J, 3, dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    joints += 0.05 * torch.randn(1, J, 3, generator=g, dtype=torch.float64)
    pos = {n: i for i, n in enumerate(names)}
    for side, sign in (("l", 1.0), ("r", -1.0)):
        joints[:, pos[side + "femur"], 2] = 0.1 * sign  # hips across the line of sight
        joints[:, pos[side + "foot"], 0] = 0.3 * sign * torch.sin(phase)
        joints[:, pos[side + "foot"], 1] = 0.9
    return joints, names


def test_one_reading_per_clip_forgives_a_clip_read_mirrored_but_not_a_flip():
    from motionbase.eval.metrics import depth_mirror, left_right_swap, one_reading_mpjpe

    gt, names = _side_walk_joints()
    swap = left_right_swap(names)
    assert one_reading_mpjpe(gt, gt, swap) == 0.0
    mirrored = depth_mirror(gt, swap)
    assert float(mpjpe(mirrored, gt).mean()) > 0.05
    assert one_reading_mpjpe(mirrored, gt, swap) < 1e-12
    flipped = torch.cat([gt[:20], mirrored[20:]])
    strict = float(mpjpe(flipped, gt).mean())
    one = one_reading_mpjpe(flipped, gt, swap)
    # numpy reference: the lower of the two whole-clip means
    a = np.linalg.norm(flipped.numpy() - gt.numpy(), axis=-1).mean()
    b = np.linalg.norm(flipped.numpy() - mirrored.numpy(), axis=-1).mean()
    assert math.isclose(one, min(a, b), rel_tol=1e-12)
    assert 0 < one <= strict


def test_phase_against_counts_the_frames_whose_legs_swing_the_other_way():
    from motionbase.eval.metrics import PHASE_MIN_SPEED, depth_mirror, left_right_swap, phase_against_share

    gt, names = _side_walk_joints()
    assert phase_against_share(gt, gt, names) == 0.0
    # in a side view the depth mirror is the exchange of the legs: every counted frame is against
    assert phase_against_share(depth_mirror(gt, left_right_swap(names)), gt, names) == 1.0
    # a swing that reverses at its fastest, at the legs' crossing of frame 25 (the estimate plays the
    # clip backwards from there): every frame after it is against
    back = torch.cat([gt[:26], torch.flip(gt[11:25], [0])])
    share = phase_against_share(back, gt, names)
    # reference: a loop over the frames
    pos = {n: i for i, n in enumerate(names)}
    s_gt = (gt[:, pos["lfoot"], 0] - gt[:, pos["rfoot"], 0]).numpy()
    s_pr = (back[:, pos["lfoot"], 0] - back[:, pos["rfoot"], 0]).numpy()
    dg, dp = np.diff(s_gt), np.diff(s_pr)
    counted = np.abs(dg) >= PHASE_MIN_SPEED * np.abs(dg).max()
    want = float(((dg * dp < 0) & counted).sum()) / float(counted.sum())
    assert math.isclose(share, want, rel_tol=1e-12) and 0.2 < share < 0.8


def test_phase_against_errors():
    from motionbase.eval.metrics import EVAL_JOINTS, leg_phase, phase_against_share

    gt, names = _side_walk_joints()
    with pytest.raises(ShapeError, match="same shape"):
        phase_against_share(gt[:, :3], gt, names)
    with pytest.raises(ShapeError, match="lfoot and rfoot"):
        leg_phase(gt[:, :2], torch.zeros(gt.shape[0], 3, dtype=torch.float64), ["lfemur", "rfemur"])
    assert math.isnan(phase_against_share(gt[:1], gt[:1], list(EVAL_JOINTS)))
