"""The silhouette's two readings in the tracker: the estimate, the other reading and its
probability per frame; the depth mirror's jump proposals; readings off."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.body.mirror import depth_mirror_heading
from motionbase.eval.metrics import EVAL_JOINTS, depth_mirror, left_right_swap, mpjpe
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import AMBIGUOUS_LOG_ODDS, Tracker, TrackerSettings
from motionbase.vision.synthetic import render_sequence

T = 16


@pytest.fixture(scope="module")
def side(walk_model, heldout_walk):
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:T], math.pi / 2, 25, image_size=(200, 200))


def _tracker(model, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=60), **kw))


@pytest.mark.parametrize("which", ["paper", "mirror"])
def test_every_weighed_frame_has_its_other_reading(walk_model, walk_mirror_model, side, which):
    model = walk_model if which == "paper" else walk_mirror_model
    tr = _tracker(model)
    assert (tr._mirror is None) == (which == "paper")
    r = tr.track(side.masks, torch.Generator().manual_seed(0))
    p, J = model.n_components, model.skeleton.n_joints
    assert r.alt_base.shape == (T, p) and r.alt_heading.shape == (T,) and r.alt_joints.shape == (T, J, 3)
    weighed = torch.isfinite(r.reading_prob)
    # the first frame is the initialisation's (no readings weighed); every tracked frame after it is
    assert not bool(weighed[0]) and bool(weighed[1:].all())
    assert bool(((r.reading_prob[weighed] >= 0.5) & (r.reading_prob[weighed] <= 1.0)).all())  # the estimate is the better
    assert torch.equal(r.ambiguous, r.reading_evidence < AMBIGUOUS_LOG_ODDS)
    if which == "mirror":
        # with the mirror every weighed frame has another reading; the joints are its pose's
        assert bool(torch.isfinite(r.alt_base[weighed]).all())
        want = model.joints(r.alt_base[weighed].to(model.dtype), r.alt_heading[weighed].to(model.dtype))
        from motionbase.render.camera import upright_rotation

        R = upright_rotation(0.0, dtype=want.dtype)
        want = (want - want[:, :1]) @ R.T
        assert torch.allclose(r.alt_joints[weighed].to(want), want, atol=1e-5)


def test_the_mirror_reading_casts_the_same_silhouette(walk_mirror_model, side):
    """The depth mirror of the estimate, as a reading, is the estimate's body reflected through the
    image plane (up to the skeleton's own left/right differences, a few centimetres)."""
    model = walk_mirror_model
    r = _tracker(model).track(side.masks, torch.Generator().manual_seed(1))
    bm = model.base_mirror()
    x = r.base[1:].to(model.dtype)
    h = r.heading[1:].to(model.dtype)
    twin = model.joints(bm(x), depth_mirror_heading(h))
    own = model.joints(x, h)
    from motionbase.render.camera import upright_rotation

    R = upright_rotation(0.0, dtype=own.dtype)
    cam = lambda j: (j - j[:, :1]) @ R.T  # noqa: E731
    idx = model.skeleton.joint_index(EVAL_JOINTS)
    err = mpjpe(cam(twin)[:, idx], depth_mirror(cam(own)[:, idx], left_right_swap(EVAL_JOINTS)))
    assert float(err.max()) < 0.05


def test_readings_off_keeps_the_filters_estimate(walk_model, side):
    r = _tracker(walk_model, readings=False).track(side.masks, torch.Generator().manual_seed(0))
    assert bool(torch.isnan(r.alt_base).all()) and bool(torch.isnan(r.reading_prob).all())
    assert not bool(r.ambiguous.any())
    # the paper's weighted mean, read as it is, is another estimate than the mode
    m = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=60, estimate="mean"), readings=False))
    mean = m.track(side.masks, torch.Generator().manual_seed(0))
    assert not torch.equal(mean.base, r.base)


def test_mirror_jumps_map_the_chosen_particles_to_their_mirrors(walk_mirror_model):
    model = walk_mirror_model
    tr = _tracker(model, mirror_jump=1.0)
    N, p = 60, model.n_components
    g = torch.Generator().manual_seed(3)
    st = tr.filter.init(torch.randn(1, p, generator=g, dtype=torch.float64).to(model.dtype),
                        torch.tensor([0.4], dtype=model.dtype), generator=g)
    sight = 0.1
    every = tr._mirror_jumps(st, torch.Generator().manual_seed(0), sight)
    bm = model.base_mirror()
    assert torch.allclose(every.x_prev, bm(st.x_prev)) and torch.allclose(every.x_prev2, bm(st.x_prev2))
    assert torch.allclose(every.heading, depth_mirror_heading(st.heading, sight))
    assert torch.equal(every.log_weights, st.log_weights)
    # none with 0, and the share drawn from the sequence's generator otherwise
    none = _tracker(model, mirror_jump=0.0)._mirror_jumps(st, torch.Generator().manual_seed(0), sight)
    assert none is st
    some = _tracker(model, mirror_jump=0.3)._mirror_jumps(st, torch.Generator().manual_seed(0), sight)
    jumped = ~torch.isclose(some.x_prev, st.x_prev).all(-1)[0]
    u = torch.rand(N, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(jumped, u < 0.3)
    # a model without the exact mirror never jumps
    assert _tracker(walk_mirror_model, readings=False)._mirror is None


def test_decoding_the_readings_swaps_them_where_the_path_takes_the_other(walk_model, side):
    tr = _tracker(walk_model)
    r = tr.track(side.masks, torch.Generator().manual_seed(2))
    d = tr.decode_readings(r)
    assert d.passes == ("filter", "readings")
    took = (d.base != r.base).any(-1)
    assert torch.equal(d.base[took], r.alt_base[took]) and torch.equal(d.alt_base[took], r.base[took])
    assert torch.equal(d.base[~took], r.base[~took])
    assert torch.allclose(d.reading_prob[took], 1 - r.reading_prob[took])
    assert torch.equal(d.alt_joints[took], r.joints[took].to(d.alt_joints))
    assert torch.isfinite(d.joints).all() and d.joints.shape == r.joints.shape
    # without other readings nothing changes
    off = _tracker(walk_model, readings=False).track(side.masks, torch.Generator().manual_seed(2))
    assert _tracker(walk_model, readings=False).decode_readings(off) is off
