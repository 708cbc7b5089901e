"""The feet's heights seen from the front (TrackerSettings.feet_weight): the silhouette's bottom,
each particle's term against a by-hand reference, where it applies, and that it points to the
leg that is in front."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.track.observation import bottom_profile
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import FEET_FULL_TURN, FEET_NO_TURN, Tracker, TrackerSettings
from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence


def test_the_bottom_profile_is_each_columns_lowest_row():
    g = np.random.default_rng(4)
    mask = g.random((23, 17)) < 0.2
    mask[:, 3] = False  # an empty column
    mask[22, 5] = True  # the last row
    got = bottom_profile(torch.from_numpy(mask))
    want = []
    for c in range(mask.shape[1]):  # a naive loop: the largest row index set in the column
        rows = [r for r in range(mask.shape[0]) if mask[r, c]]
        want.append(float(max(rows)) if rows else math.nan)
    assert got.dtype == torch.float64 and got.shape == (17,)
    torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64), equal_nan=True)
    torch.testing.assert_close(bottom_profile(mask.astype(np.uint8) * 255), got, equal_nan=True)
    assert bool(torch.isnan(bottom_profile(np.zeros((4, 6)))).all())
    with pytest.raises(ShapeError, match=r"mask must have shape \(H, W\)"):
        bottom_profile(torch.zeros(2, 3, 4))
    with pytest.raises(DTypeError, match="numpy array or a torch.Tensor"):
        bottom_profile([[0, 1]])


@pytest.fixture(scope="module")
def frontal(walk_model, heldout_walk):
    """16_32 walking straight at a pinhole camera, through the scene."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:70], 0.0, 25, focal=DEFAULT_FOCAL,
                           root_motion=True)


def _tracker(model, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=30), **kw))


def _by_hand(tr, model, obs, camera, x, h, sight, beta, sigma):
    """The term particle by particle, in numpy: project each foot's joints, read the bottom under them."""
    root = np.array(tr._root_floats(obs, tr._nominal, camera))
    R = tr.likelihood.camera.R.to(x).numpy().astype(np.float64)
    P = model.joints(x, h).detach().numpy().astype(np.float64) @ R.T + root
    names = list(model.skeleton.joint_names)
    feet = [[names.index("lfoot"), names.index("ltoes")], [names.index("rfoot"), names.index("rtoes")]]
    H, W = camera.image_size
    f = camera.focal
    bottom = obs.bottom.numpy()
    out = np.zeros(x.shape[0])
    for i in range(x.shape[0]):
        a = math.acos(min(1.0, abs(math.cos(float(h[i]) + sight))))
        g = min(1.0, max(0.0, (FEET_NO_TURN - a) / (FEET_NO_TURN - FEET_FULL_TURN)))
        if g == 0:
            continue
        low, under = [], []
        for joints in feet:
            us = [f * P[i, j, 0] / P[i, j, 2] + (W - 1) / 2 for j in joints]
            vs = [f * P[i, j, 1] / P[i, j, 2] + (H - 1) / 2 for j in joints]
            col = round(sum(us) / len(us))
            seen = [bottom[c] for c in range(col - 2, col + 3) if 0 <= c < W and not math.isnan(bottom[c])]
            low.append(max(vs))
            under.append(max(seen) if seen else math.nan)
        d = (under[0] - under[1]) - (low[0] - low[1])
        if math.isfinite(d):
            out[i] = -beta * g * d * d / (2 * sigma ** 2)
    return torch.from_numpy(out)


def test_the_feet_term_equals_a_by_hand_reference(walk_model, frontal):
    tr = _tracker(walk_model, feet_weight=2.0, feet_sigma=1.5)
    obs = tr.observe(frontal.masks[12])
    assert obs.bottom is not None and obs.bottom.shape == (frontal.masks.shape[2],)
    g = torch.Generator().manual_seed(0)
    x = walk_model.prior.sample(40, g)
    # headings from straight on to the side, so that the weight's ramp and its zero are both met
    h = torch.linspace(-0.9, 0.9, 40, dtype=walk_model.dtype)
    for sight in (0.0, 0.1):
        got = tr._feet_log_likelihood(obs, frontal.camera, sight, x, h)
        want = _by_hand(tr, walk_model, obs, frontal.camera, x, h, sight, 2.0, 1.5)
        assert got.dtype == torch.float64 and got.shape == (40,)
        torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
        assert (got < 0).sum() > 10 and bool((got[h.abs() > FEET_NO_TURN + 0.15] == 0).all())


def test_the_feet_term_is_zero_where_it_does_not_apply(walk_model, frontal, heldout_walk):
    tr = _tracker(walk_model)
    obs = tr.observe(frontal.masks[12])
    x = walk_model.prior.sample(20, torch.Generator().manual_seed(1))
    side = torch.full((20,), math.pi / 2, dtype=walk_model.dtype)
    assert bool((tr._feet_log_likelihood(obs, frontal.camera, 0.0, x, side) == 0).all())
    # under weak perspective (a clip rendered on the spot) nothing is weighed
    weak = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:3], 0.0, 25)
    front = torch.zeros(20, dtype=walk_model.dtype)
    assert bool((tr._feet_log_likelihood(tr.observe(weak.masks[1]), weak.camera, 0.0, x, front) == 0).all())
    # a blank frame carries no bottom; with the weight off, none is read
    assert tr.observe(torch.zeros(60, 60)).bottom is None
    assert _tracker(walk_model, feet_weight=0.0).observe(frontal.masks[12]).bottom is None


def test_the_feet_heights_point_to_the_leg_in_front(walk_model, frontal):
    """The true pose (projected into the base space) against its left/right exchange at the same
    heading: where the feet are apart in depth, the term prefers the truth on most frames."""
    tr = _tracker(walk_model)
    x_true, _ = walk_model.amc_to_base(frontal.poses.to(walk_model.dtype))
    exchange = walk_model.base_mirror()
    h = frontal.heading.to(walk_model.dtype)
    names = list(walk_model.skeleton.joint_names)
    depth = frontal.joints_camera[:, names.index("lfoot"), 2] - frontal.joints_camera[:, names.index("rfoot"), 2]
    right = told = 0
    for t in range(frontal.masks.shape[0]):
        if abs(float(depth[t])) < 0.25:
            continue
        obs = tr.observe(frontal.masks[t])
        both = torch.stack([x_true[t], exchange(x_true[t])])
        a, b = tr._feet_log_likelihood(obs, frontal.camera, 0.0, both, h[t].expand(2)).tolist()
        told += 1
        right += a > b
    assert told >= 10 and right >= 0.8 * told


def test_tracking_with_and_without_the_feet_term(walk_model, frontal):
    off = _tracker(walk_model, feet_weight=0.0)
    on = _tracker(walk_model)
    a = off.track(frontal.masks, torch.Generator().manual_seed(2), camera=frontal.camera)
    b = on.track(frontal.masks, torch.Generator().manual_seed(2), camera=frontal.camera, keep_observations=True)
    assert not torch.equal(a.base, b.base)  # the feet weighed the particles
    assert all(o.bottom is not None for o in b.observations if o.present)
    # seen from the side the term weighs nothing: the same track bit for bit
    side = render_sequence(walk_model.skeleton, frontal.poses[:12], math.pi / 2, 25, focal=DEFAULT_FOCAL)
    c = off.track(side.masks, torch.Generator().manual_seed(2), camera=side.camera)
    d = on.track(side.masks, torch.Generator().manual_seed(2), camera=side.camera)
    assert torch.equal(c.base, d.base) and torch.equal(c.heading, d.heading)


@pytest.mark.parametrize("kw, match", [({"feet_weight": -1.0}, "feet_weight"), ({"feet_weight": math.nan}, "feet_weight"),
                                       ({"feet_sigma": 0.0}, "feet_sigma"), ({"feet_sigma": True}, "feet_sigma")])
def test_bad_feet_settings_are_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        TrackerSettings(**kw)
