"""The tracker end to end on rendered held-out walks: accuracy, blank frames, determinism."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.errors import ConfigError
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


def _counting_initialisations(tr: Tracker, frame: list, boost_frame: int | None = None) -> list:
    """Record the frame (``frame[0]``) of every initialisation the tracker runs; the one on frame
    ``boost_frame`` has its cost cut so that it is adopted (its track's level stays in reach: 0.7×)."""
    from dataclasses import replace

    ran, initialise = [], tr.initialise

    def counted(*args, **kwargs):
        ran.append(frame[0])
        init = initialise(*args, **kwargs)
        return replace(init, cost=init.cost * 0.7) if frame[0] == boost_frame else init

    tr.initialise = counted
    return ran


@pytest.mark.parametrize("every", [4, 6])
def test_proposals_run_every_so_many_frames_after_each_initialisation(walk_model, side_walk, every):
    """The initialisation runs at the start and then, as a proposal, on the frames t where
    t − t_init is a multiple of propose_every, t_init the last initialisation adopted before t. A
    proposal forced on frame 5 (off the schedule's grid) is made to look better than the track, so
    it is adopted and the schedule starts again from it."""
    masks = side_walk.masks[:24]
    # the canvas's weak perspective (the default camera is a pinhole one), on whose costs the boost is set
    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20), propose_every=every,
                                             propose_ratio=1.0, perspective=False))
    frame = [0]
    ran = _counting_initialisations(tr, frame, boost_frame=5)
    state, g = tr.initial_state(), torch.Generator().manual_seed(2)
    for frame[0] in range(len(masks)):
        state, out = tr.step(state, tr.observe(masks[frame[0]]), g, propose=True if frame[0] == 5 else None)
        assert out.valid and not out.lost
    adopted = [i["frame"] for i in state.inits]
    assert adopted[:2] == [0, 5] and [i["reason"] for i in state.inits] == ["start"] + ["proposal"] * (len(adopted) - 1)
    expected = [0] + [t for t in range(1, len(masks))
                      if t == 5 or (t - max(a for a in adopted if a < t)) % every == 0]
    assert ran == expected
    assert [f for f in ran if f > 5][0] == 5 + every  # the grid moved to the adopted frame


def test_a_frame_proposes_when_told(walk_model, side_walk):
    """step(propose=True) runs the proposal on a tracked frame whatever the schedule, False skips
    it, None keeps the schedule (every 5 frames here)."""
    masks = side_walk.masks[:16]
    told = {3: True, 5: False, 7: True, 8: True, 12: None}
    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20), propose_every=5,
                                             propose_ratio=0.01))  # never adopted: the schedule stays put
    frame = [0]
    ran = _counting_initialisations(tr, frame)
    state, g = tr.initial_state(), torch.Generator().manual_seed(3)
    for frame[0] in range(len(masks)):
        state, out = tr.step(state, tr.observe(masks[frame[0]]), g, propose=told.get(frame[0], None))
    assert ran == [0, 3, 7, 8, 10, 15] and len(state.inits) == 1
    with pytest.raises(ConfigError, match="propose must be None, True or False, got 'yes'"):
        tr.step(state, tr.observe(masks[0]), g, propose="yes")


def _tensors(obj, prefix=""):
    """(name, tensor) of every tensor field of a dataclass, nested dataclasses included."""
    import dataclasses

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, torch.Tensor):
            yield prefix + f.name, v
        elif dataclasses.is_dataclass(v):
            yield from _tensors(v, prefix + f.name + ".")


def test_what_the_tracker_hands_on_is_not_an_inference_tensor(walk_model, side_walk):
    """Each frame's work runs under torch.inference_mode; the frames, the initialisation and the
    result it hands on hold normal tensors (they may be changed in place and used with autograd)."""
    tr = _tracker(walk_model, 30)
    g = torch.Generator().manual_seed(1)
    state, frames = tr.initial_state(), []
    for m in side_walk.masks[:4]:
        state, fr = tr.step(state, tr.observe(m), g, keep_cloud=True)
        frames.append(fr)
    named = [(f"frame {fr.frame} {n}", t) for fr in frames for n, t in _tensors(fr)]
    assert any(n.endswith("alt_base") for n, _ in named) and any(".log_weights" in n for n, _ in named)
    assert [n for n, t in named if t.is_inference()] == []
    frames[-1].base.add_(0.0)  # an in-place change is allowed
    init = tr.initialise(tr.observe(side_walk.masks[0]).query, torch.Generator().manual_seed(0))
    assert [n for n, t in _tensors(init) if t.is_inference()] == []
    res = tr.result(frames, state, 1.0, None)
    assert [n for n, t in _tensors(res) if t.is_inference()] == []
    w = torch.ones_like(res.base, requires_grad=True)
    (res.base * w).sum().backward()  # an inference tensor cannot be saved for backward
    assert torch.equal(w.grad, res.base)
    next(fr for fr in frames if fr.alt_base is not None).alt_base.mul_(1.0)


def test_a_caller_in_inference_mode_gets_the_same_track(walk_model, side_walk):
    a = _tracker(walk_model, 30).track(side_walk.masks[:6], torch.Generator().manual_seed(3))
    with torch.inference_mode():
        b = _tracker(walk_model, 30).track(side_walk.masks[:6], torch.Generator().manual_seed(3))
    assert torch.equal(a.base, b.base) and torch.equal(a.heading, b.heading) and torch.equal(a.joints, b.joints)
    assert torch.equal(a.cost, b.cost)
