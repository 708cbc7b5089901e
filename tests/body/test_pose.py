"""Pose vectors: the paper's 59-D state, the heading-canonical state and angle unwrapping."""
from __future__ import annotations

import math

import numpy as np
import pytest
import pytorch_kinematics.transforms as pkt
import torch

from motionbase.body import (
    PoseLayout,
    amc_to_canonical,
    amc_to_state,
    canonical_to_amc,
    continuous_canonical,
    root_rotation,
    state_to_amc,
    unwrap_angles,
)
from motionbase.errors import ShapeError
from motionbase.mocap import load_amc, load_asf


@pytest.fixture(scope="module")
def walk(cmu_root):
    skel = load_asf(cmu_root / "subjects/16/16.asf")
    motion = load_amc(cmu_root / "subjects/16/16_15.amc", skel)
    return skel, PoseLayout.from_skeleton(skel), motion.poses


def test_layout(walk):
    skel, layout, _ = walk
    assert layout.state_dim == 59 and layout.canonical_dim == 58 and layout.n_channels == 62
    assert layout.translation == (0, 1, 2) and layout.rotation == (3, 4, 5)
    assert layout.root_order == "XYZ"
    assert layout.state_names[:4] == ("root.rx", "root.ry", "root.rz", skel.channel_names[6])
    assert len(layout.canonical_names) == 58


def test_state_round_trip(walk):
    _, layout, poses = walk
    s = amc_to_state(poses, layout)
    assert s.shape == (poses.shape[0], 59)
    np.testing.assert_allclose(s[:, 0].numpy(), np.deg2rad(poses[:, 3].numpy()))
    back = state_to_amc(s, layout, translation=poses[:, :3])
    torch.testing.assert_close(back, poses, atol=1e-12, rtol=0)
    zero_t = state_to_amc(s, layout)
    assert (zero_t[:, :3] == 0).all()


def test_root_rotation_matches_rz_ry_rx(walk):
    _, layout, poses = walk
    a = torch.deg2rad(poses[:7, 3:6])
    R = root_rotation(a, layout)
    for t in range(7):
        rx, ry, rz = a[t].tolist()
        cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
        Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        np.testing.assert_allclose(R[t].numpy(), Rz @ Ry @ Rx, atol=1e-12)


def test_canonical_round_trip_exact(walk):
    skel, layout, poses = walk
    cp = amc_to_canonical(poses, layout)
    assert cp.heading.shape == (poses.shape[0],) and cp.state.shape == (poses.shape[0], 58)
    back = canonical_to_amc(cp.heading, cp.state, layout, cp.translation, reference=poses)
    torch.testing.assert_close(back, poses, atol=1e-10, rtol=0)
    # without a reference the Euler branch may differ but the pose is the same
    principal = canonical_to_amc(cp.heading, cp.state, layout, cp.translation)
    torch.testing.assert_close(skel(principal), skel(poses), atol=1e-10, rtol=0)


def test_canonical_decomposition_definition(walk):
    _, layout, poses = walk
    cp = amc_to_canonical(poses[:20], layout)
    G = root_rotation(torch.deg2rad(poses[:20, 3:6]), layout)
    Ry = pkt.euler_angles_to_matrix(torch.stack([torch.zeros_like(cp.heading), cp.heading, torch.zeros_like(cp.heading)], -1), "XYZ")
    tilt = Ry.transpose(-1, -2) @ G
    # the tilt keeps the body's forward axis (local +Z) in the heading frame's y–z plane
    fwd = tilt[..., :, 2]
    assert fwd[:, 0].abs().max() < 1e-12
    # and the heading is the yaw of the forward axis
    f = G[..., :, 2]
    torch.testing.assert_close(cp.heading, torch.atan2(f[:, 0], f[:, 2]), atol=1e-12, rtol=0)


def test_heading_is_equivariant_to_world_yaw(walk):
    skel, layout, poses = walk
    theta = 0.7
    G = root_rotation(torch.deg2rad(poses[:30, 3:6]), layout)
    Ry = pkt.euler_angles_to_matrix(torch.tensor([0.0, theta, 0.0], dtype=G.dtype), "XYZ")
    rotated = poses[:30].clone()
    conv = "ZYX"
    rotated[:, 3:6] = torch.rad2deg(pkt.matrix_to_euler_angles(Ry @ G, conv).flip(-1))
    a, b = amc_to_canonical(poses[:30], layout), amc_to_canonical(rotated, layout)
    dh = torch.remainder(b.heading - a.heading - theta + math.pi, 2 * math.pi) - math.pi
    assert dh.abs().max() < 1e-10
    torch.testing.assert_close(b.state, a.state, atol=1e-10, rtol=0)


def test_canonical_batched_dims(walk):
    _, layout, poses = walk
    x = poses[:24].reshape(4, 6, 62)
    cp = amc_to_canonical(x, layout)
    assert cp.heading.shape == (4, 6) and cp.state.shape == (4, 6, 58) and cp.translation.shape == (4, 6, 3)
    flat = amc_to_canonical(poses[:24], layout)
    torch.testing.assert_close(cp.state.reshape(24, 58), flat.state)


def test_canonical_gradcheck(walk):
    _, layout, poses = walk
    cp = amc_to_canonical(poses[:3], layout)
    h = cp.heading.clone().requires_grad_(True)
    s = cp.state.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda h, s: canonical_to_amc(h, s, layout), (h, s), eps=1e-6, atol=1e-5)


def test_continuous_heading(walk):
    _, layout, poses = walk
    cp = amc_to_canonical(poses, layout)
    shifted = type(cp)(heading=torch.remainder(cp.heading + 3.0 + math.pi, 2 * math.pi) - math.pi, state=cp.state, translation=cp.translation)
    c = continuous_canonical(shifted)
    assert torch.diff(c.heading).abs().max() < 0.5


def test_unwrap_matches_numpy():
    g = torch.Generator().manual_seed(0)
    x = torch.cumsum(torch.randn(200, 3, generator=g, dtype=torch.float64) * 0.8, 0)
    wrapped = torch.remainder(x + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(unwrap_angles(wrapped, 0).numpy(), np.unwrap(wrapped.numpy(), axis=0), atol=1e-12)
    np.testing.assert_allclose(unwrap_angles(wrapped.T, 1).numpy(), np.unwrap(wrapped.T.numpy(), axis=1), atol=1e-12)


def test_errors(walk):
    _, layout, poses = walk
    with pytest.raises(ShapeError, match=r"poses must have shape \(\.\.\., 62\), got \(3, 59\)"):
        amc_to_canonical(poses[:3, :59], layout)
    with pytest.raises(ShapeError, match=r"state must have shape \(\.\.\., 59\)"):
        state_to_amc(poses[:3, :58], layout)
    with pytest.raises(ShapeError, match=r"heading must have shape \(3,\)"):
        canonical_to_amc(torch.zeros(2, dtype=torch.float64), torch.zeros(3, 58, dtype=torch.float64), layout)
    with pytest.raises(ShapeError, match="translation"):
        state_to_amc(torch.zeros(3, 59, dtype=torch.float64), layout, translation=torch.zeros(3, 2))
