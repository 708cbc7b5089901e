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


@pytest.fixture(scope="module")
def pinhole_walks(walk_model, heldout_walk):
    """The held-out walk on the spot from the front and at 45°, seen by a pinhole camera at 5 m."""
    from motionbase.vision.synthetic import DEFAULT_FOCAL

    return {h: render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:40], math.radians(h), 25,
                               image_size=(200, 200), focal=DEFAULT_FOCAL) for h in (0, 45)}


def _place(seq, t):
    root = seq.joints_camera[t, 0]
    return torch.tensor([math.hypot(float(root[0]), float(root[2])), float(root[1])], dtype=torch.float64)


@pytest.mark.parametrize("heading_deg", [0, 45])
def test_drawn_at_their_place_the_truth_beats_its_depth_mirror(walk_model, pinhole_walks, heading_deg):
    """The depth mirror (the body reflected through the image plane) casts the same weak-perspective
    silhouette, so the canvas's costs of the truth and its mirror are equal; drawn where the
    pinhole camera saw the body, the truth costs less over the clip (the near limbs larger, lower)."""
    seq = pinhole_walks[heading_deg]
    lk = ShapeContextLikelihood(walk_model)
    cam = seq.joints_camera - seq.joints_camera[:, :1]
    mirror = cam * torch.tensor([1.0, 1.0, -1.0], dtype=cam.dtype)
    R = upright_rotation(0.0, dtype=cam.dtype)
    flat, drawn = [], []
    for t in range(seq.masks.shape[0]):
        q = lk.encode_mask(seq.masks[t])
        bodies = torch.stack([cam[t] @ R, mirror[t] @ R])
        flat.append(lk.cost_of_segments_batch(*(v[None] for v in lk.segments_of_joints(bodies)), q.descriptors[None])[0])
        drawn.append(lk.cost_of_segments_batch(*(v[None] for v in lk.segments_of_joints(bodies, _place(seq, t))),
                                               q.descriptors[None])[0])
    flat, drawn = torch.stack(flat), torch.stack(drawn)
    torch.testing.assert_close(flat[:, 0], flat[:, 1], rtol=0, atol=1e-9)
    gap = drawn[:, 1] - drawn[:, 0]
    # the cue is weak frame by frame (the truth is cheaper on about half to 60 % of the frames) and
    # tells in the sum: a mean gap of 0.12 (0°) and 0.09 (45°) a frame, 1.3–1.7 standard errors over 40 frames
    assert float(gap.mean()) > 0.05, f"mirror minus truth {gap.tolist()}"


def test_places_through_cost_batch_and_segment_sets(walk_model, pinhole_walks):
    from motionbase.render.camera import perspective_segments
    from motionbase.track.likelihood import segment_sets

    seq = pinhole_walks[45]
    lk = ShapeContextLikelihood(walk_model)
    x, _ = walk_model.amc_to_base(seq.poses[:6])
    h = seq.heading[:6]
    qs = [lk.encode_mask(seq.masks[t]) for t in (2, 9)]
    at = torch.stack([_place(seq, 2), torch.tensor([7.0, -0.4], dtype=torch.float64)])
    # the composition: the kinematics, perspective_segments, the contour, shape contexts, χ²
    j = walk_model.joints(x, h)
    g = walk_model.geometry
    a, b, r = perspective_segments(j - j[:, :1], g.start, g.end, g.radius, lk.camera, at[0])
    want = matching_cost(qs[0].descriptors, shape_context(lk.contour_of_segments(a, b, r)))
    torch.testing.assert_close(lk.cost(x, h, qs[0], at[0]), want, rtol=0, atol=1e-12)
    # a batch of sequences = each alone; chunking does not change it
    batch = lk.cost_batch(torch.stack([x, x]), torch.stack([h, h]), torch.stack([q.descriptors for q in qs]), at)
    for k in range(2):
        torch.testing.assert_close(batch[k], lk.cost(x, h, qs[k], at[k]), rtol=0, atol=0)
        torch.testing.assert_close(lk.with_settings(chunk_size=4).cost(x, h, qs[k], at[k]), batch[k], rtol=0, atol=1e-12)
    # a place at infinity is the canvas's weak perspective, bit for bit
    inf = torch.tensor([math.inf, 0.0], dtype=torch.float64)
    torch.testing.assert_close(lk.cost(x, h, qs[0], inf), lk.cost(x, h, qs[0]), rtol=0, atol=0)
    # two likelihoods' segment sets, one placed and one not
    other = lk.with_settings(chunk_size=5)
    sets = segment_sets([lk, other], [x[None], x[None, :3]], [h[None], h[None, :3]], [at[:1], None])
    for got, want in zip(sets[0], lk.segments_batch(x[None], h[None], at[:1])):
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    for got, want in zip(sets[1], other.segments_batch(x[None, :3], h[None, :3])):
        torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_place_errors(walk_model, pinhole_walks):
    from motionbase.track.likelihood import segment_sets

    seq = pinhole_walks[0]
    lk = ShapeContextLikelihood(walk_model)
    x, _ = walk_model.amc_to_base(seq.poses[:3])
    h = seq.heading[:3]
    q = lk.encode_mask(seq.masks[0])
    with pytest.raises(ShapeError, match=r"model 0's places must have shape \(2, 2\), got \(1, 2\)"):
        lk.cost_batch(torch.stack([x, x]), torch.stack([h, h]), torch.stack([q.descriptors] * 2),
                      torch.ones(1, 2, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"model 0's places must have shape \(1, 2\)"):
        segment_sets([lk], [x[None]], [h[None]], [torch.ones(2, dtype=torch.float64)])
    with pytest.raises(ShapeError, match="1 places"):
        segment_sets([lk, lk], [x[None]] * 2, [h[None]] * 2, [None])
    with pytest.raises(ConfigError, match="distance D must be positive"):
        lk.cost(x, h, q, torch.tensor([0.0, 0.0], dtype=torch.float64))
    pin = lk.with_settings(focal=300.0)
    with pytest.raises(ConfigError, match="renders with a pinhole camera of focal 300.0"):
        pin.cost(x, h, q, _place(seq, 0))
