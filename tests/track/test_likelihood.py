"""The shape-context likelihood on rendered CMU walks."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import upright_rotation
from motionbase.match.shape_context import matching_cost, shape_context
from motionbase.track.likelihood import (
    LikelihoodSettings,
    ShapeContextLikelihood,
    temperature_from_costs,
)
from motionbase.vision.contour import EmptySilhouetteError
from motionbase.vision.synthetic import render_sequence

HALF_CYCLE = 13  # frames at 25 fps: a walking cycle of CMU subject 16 lasts about 1.05 s


@pytest.fixture(scope="module")
def side_walk(walk_model, heldout_walk):
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:60], math.pi / 2, 25, image_size=(200, 200))


def _tracker_world(seq):
    """Ground-truth joints in the frame the likelihood renders (its camera at azimuth 0)."""
    R = upright_rotation(0.0, dtype=seq.joints_camera.dtype)
    cam = seq.joints_camera - seq.joints_camera[:, :1]
    return cam @ R  # world = Rᵀ cam


@pytest.mark.parametrize("heading_deg", [90, 45])
def test_true_frame_beats_half_a_cycle_away(walk_model, heldout_walk, heading_deg):
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:60], math.radians(heading_deg), 25,
                          image_size=(200, 200))
    lk = ShapeContextLikelihood(walk_model)
    joints = _tracker_world(seq)
    wins = total = 0
    for t in range(HALF_CYCLE, 60 - HALF_CYCLE):
        q = lk.encode_mask(seq.masks[t])
        c = lk.cost_of_joints(joints[[t, t - HALF_CYCLE, t + HALF_CYCLE]], q)
        wins += int(c[0] < c[1]) + int(c[0] < c[2])
        total += 2
    assert wins / total >= 0.9, f"true pose cheaper in {wins}/{total} comparisons"


def test_rendering_and_likelihood_share_the_camera(walk_model, side_walk):
    """The contour of the true joints lies on the mask's outline up to scale and translation."""
    lk = ShapeContextLikelihood(walk_model)
    q = lk.encode_mask(side_walk.masks[5])
    c_true = lk.cost_of_joints(_tracker_world(side_walk)[5:6], q)
    x, _ = walk_model.amc_to_base(side_walk.poses[5:6])
    c_turned = lk.cost(x, side_walk.heading[5:6] + math.pi / 2, q)
    assert float(c_true) < 0.5 * float(c_turned)


def test_cost_equals_the_composition_and_is_chunked(walk_model, side_walk):
    lk = ShapeContextLikelihood(walk_model)
    x, _ = walk_model.amc_to_base(side_walk.poses[:10])
    h = side_walk.heading[:10]
    q = lk.encode_mask(side_walk.masks[3])
    c = lk.cost(x, h, q)
    ref = matching_cost(q.descriptors, shape_context(lk.contour(x, h)), backend="torch")
    torch.testing.assert_close(c, ref, atol=1e-9, rtol=1e-9)
    small = lk.with_settings(chunk_size=3)
    torch.testing.assert_close(small.cost(x, h, q), c, atol=1e-12, rtol=0)
    assert lk.encode_mask(side_walk.masks[3]).area > 500


def test_contour_points_are_differentiable_in_the_pose(walk_model, side_walk):
    lk = ShapeContextLikelihood(walk_model)
    x, _ = walk_model.amc_to_base(side_walk.poses[:2])
    x = x.clone().requires_grad_(True)
    h = side_walk.heading[:2].clone().requires_grad_(True)
    pts = lk.contour(x, h)
    assert pts.shape == (2, 64, 2)
    pts.pow(2).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0 and torch.isfinite(h.grad).all()


def test_log_likelihood_and_temperature():
    g = torch.Generator().manual_seed(0)
    c = torch.rand(501, generator=g, dtype=torch.float64) * 3 + 2  # odd: torch and numpy medians agree
    lam = temperature_from_costs(c, scale=0.5)
    want = 0.5 * 1.4826 * np.median(np.abs(c.numpy() - np.median(c.numpy())))
    assert lam == pytest.approx(want, rel=1e-12)
    lk_settings = LikelihoodSettings(temperature=2.0)
    assert lk_settings.temperature == 2.0
    with pytest.raises(ValueError, match="at least two finite costs"):
        temperature_from_costs(torch.tensor([1.0, float("nan")]))
    assert temperature_from_costs(torch.full((10,), 3.0)) == pytest.approx(3e-3)  # floor: 1e-3 × median


def test_errors(walk_model, side_walk):
    lk = ShapeContextLikelihood(walk_model)
    q = lk.encode_mask(side_walk.masks[0])
    x = torch.zeros(3, 5, dtype=torch.float64)
    with pytest.raises(ShapeError, match=r"heading must have shape \(3,\)"):
        lk.cost(x, torch.zeros(2, dtype=torch.float64), q)
    with pytest.raises(ShapeError, match=r"x must have shape"):
        lk.cost(torch.zeros(3, 4, dtype=torch.float64), torch.zeros(3, dtype=torch.float64), q)
    with pytest.raises(EmptySilhouetteError, match="no silhouette"):
        lk.encode_mask(torch.zeros(50, 50, dtype=torch.bool))
    with pytest.raises(ConfigError, match="no temperature"):
        lk.log_likelihood(torch.ones(3))
    torch.testing.assert_close(lk.log_likelihood(torch.ones(3), 2.0), -0.5 * torch.ones(3))
    with pytest.raises(ConfigError, match="n_points must be at least 8"):
        LikelihoodSettings(n_points=4)
    with pytest.raises(ConfigError, match="temperature must be positive"):
        LikelihoodSettings(temperature=0.0)


def test_float32_agrees_with_float64(walk_model, side_walk):
    from motionbase.model import load_model, save_model
    import tempfile, os

    with tempfile.TemporaryDirectory() as d:
        m32 = load_model(save_model(walk_model, os.path.join(d, "m.pt")), dtype=torch.float32)
    lk64, lk32 = ShapeContextLikelihood(walk_model), ShapeContextLikelihood(m32)
    x, _ = walk_model.amc_to_base(side_walk.poses[:8])
    h = side_walk.heading[:8]
    c64 = lk64.cost(x, h, lk64.encode_mask(side_walk.masks[0]))
    c32 = lk32.cost(x.float(), h.float(), lk32.encode_mask(side_walk.masks[0]))
    assert (c32.double() - c64).abs().max() < 0.05 * c64.abs().max()
