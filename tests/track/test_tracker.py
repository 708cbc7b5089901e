"""The tracker end to end on rendered held-out walks: accuracy, blank frames, determinism."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.eval.metrics import EVAL_JOINTS, heading_error, mpjpe
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision.synthetic import render_sequence

N_FRAMES = 30


@pytest.fixture(scope="module")
def side_walk(walk_model, heldout_walk):
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:N_FRAMES], math.pi / 2, 25,
                           image_size=(200, 200))


def _tracker(model, n=80):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=n)))


@pytest.fixture(scope="module")
def tracked(walk_model, side_walk):
    return _tracker(walk_model).track(side_walk.masks, torch.Generator().manual_seed(0))


def test_shapes_and_finiteness(tracked, walk_model):
    T, p = N_FRAMES, walk_model.n_components
    assert tracked.base.shape == (T, p) and tracked.heading.shape == (T,)
    assert tracked.poses.shape == (T, 62) and tracked.joints.shape == (T, 31, 3)
    for t in (tracked.base, tracked.heading, tracked.poses, tracked.joints, tracked.cost, tracked.ess):
        assert torch.isfinite(t).all()
    assert tracked.valid.all() and not tracked.lost.any()
    assert tracked.reinit.tolist() == [True] + [False] * (T - 1)
    assert tracked.temperature > 0 and tracked.fps > 0
    torch.testing.assert_close(tracked.joints[:, 0], torch.zeros(T, 3, dtype=tracked.joints.dtype))


def test_accuracy_on_a_held_out_walk(tracked, walk_model, side_walk):
    idx = walk_model.skeleton.joint_index(EVAL_JOINTS)
    err = 1000 * mpjpe(tracked.joints[:, idx], side_walk.root_relative_camera[:, idx]).mean()
    h = math.degrees(float(heading_error(tracked.heading, side_walk.heading).mean()))
    print(f"MPJPE {err:.1f} mm, heading error {h:.1f} deg")
    assert err < 80.0
    assert h < 20.0


def test_joints_follow_the_poses(tracked, walk_model):
    """Output joints are FK of the output poses, turned into the camera frame."""
    j = walk_model.skeleton(tracked.poses)
    j = j - j[:, :1]
    R = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=j.dtype))  # camera at azimuth 0
    torch.testing.assert_close(tracked.joints, j @ R.T, atol=1e-9, rtol=0)
    torch.testing.assert_close(tracked.joints_world, j, atol=1e-9, rtol=0)


def test_same_seed_same_track(walk_model, side_walk):
    a = _tracker(walk_model, 30).track(side_walk.masks[:6], torch.Generator().manual_seed(3))
    b = _tracker(walk_model, 30).track(side_walk.masks[:6], torch.Generator().manual_seed(3))
    assert torch.equal(a.base, b.base) and torch.equal(a.heading, b.heading) and torch.equal(a.poses, b.poses)


def test_a_bystander_blob_is_ignored_and_noise_is_survived(walk_model, side_walk):
    masks = side_walk.masks[:10]
    clean = _tracker(walk_model, 30).track(masks, torch.Generator().manual_seed(4))
    H, W = masks.shape[1:]
    crowd = masks.clone()
    crowd[3:7, H // 2 - 20 : H // 2 + 5, 5:20] = True  # a smaller second person
    with_bystander = _tracker(walk_model, 30).track(crowd, torch.Generator().manual_seed(4))
    assert torch.equal(clean.base, with_bystander.base) and torch.equal(clean.heading, with_bystander.heading)
    g = torch.Generator().manual_seed(5)
    noisy = masks ^ (torch.rand(masks.shape, generator=g) < 0.01)
    res = _tracker(walk_model, 30).track(noisy, torch.Generator().manual_seed(4))
    assert res.valid.all() and torch.isfinite(res.joints).all() and torch.isfinite(res.cost).all()
