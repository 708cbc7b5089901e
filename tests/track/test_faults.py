"""Fault scenarios on rendered held-out walks (issue: robustness): blank frames, a person leaving and
re-entering the frame, a sudden 90° turn, float32 vs float64, and determinism.

Errors are the depth-ambiguous MPJPE: a silhouette cannot tell a pose from its reflection through
the image plane (docs/design.md §6), so a track that settles on the reflected pose has not lost the person.
"""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.errors import ConfigError
from motionbase.model import load_model
from motionbase.eval.metrics import EVAL_JOINTS, depth_ambiguous_heading_error, depth_ambiguous_mpjpe, left_right_swap
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision.synthetic import cut_by_border, render_sequence

N_FRAMES = 40
SIZE = (200, 200)
PARTICLES = 40
SEED = 1


@pytest.fixture(scope="module")
def side(walk_model, heldout_walk):
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:N_FRAMES], math.pi / 2, 25, image_size=SIZE)


@pytest.fixture(scope="module")
def front(walk_model, heldout_walk):
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:N_FRAMES], 0.0, 25, image_size=SIZE)


def _tracker(model, n=PARTICLES, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=n), **kw))


def _errors(model, res, gt):
    idx = model.skeleton.joint_index(EVAL_JOINTS)
    swap = left_right_swap([model.skeleton.joint_names[i] for i in idx])
    return 1000 * depth_ambiguous_mpjpe(res.joints[:, idx], gt[:, idx].to(res.joints), swap)


def _frames_to_recover(err: torch.Tensor, ref: torch.Tensor, start: int, factor: float = 1.5) -> int | None:
    """Frames after ``start`` until the error (3-frame mean) is within ``factor`` × the fault-free
    run's error on the same frames: the sequence's own difficulty varies along it (16_32 is harder
    around frames 20–40 for every filter setting), so the fault-free run is the reference."""
    for k in range(start, err.shape[0] - 2):
        if float(err[k : k + 3].mean()) <= factor * float(ref[k : k + 3].mean()):
            return k - start
    return None


@pytest.fixture(scope="module")
def clean_errors(walk_model, side):
    res = _tracker(walk_model).track(side.masks, torch.Generator().manual_seed(SEED))
    return _errors(walk_model, res, side.root_relative_camera)


def test_short_blank_gap_is_predicted_through_and_recovers(walk_model, side, clean_errors):
    masks = side.masks.clone()
    masks[12:20] = False  # 8 frames occluded
    res = _tracker(walk_model).track(masks, torch.Generator().manual_seed(SEED))
    assert res.valid.tolist() == [True] * 12 + [False] * 8 + [True] * 20
    assert res.lost[12:20].all() and not res.clipped.any()
    assert not res.reinit[1:22].any()  # the prediction kept the person
    assert [i["reason"] for i in res.inits if i["reason"] != "proposal"] == ["start"]
    for t in (res.base, res.heading, res.poses, res.joints):
        assert torch.isfinite(t).all()
    assert torch.isnan(res.cost[12:20]).all() and torch.isfinite(res.cost[20:]).all()
    err = _errors(walk_model, res, side.root_relative_camera)
    torch.testing.assert_close(err[:12], clean_errors[:12])  # identical until the fault
    rec = _frames_to_recover(err, clean_errors, 20)
    print(f"recovered after {rec} frames; after the gap {float(err[20:].mean()):.1f} mm, "
          f"fault-free {float(clean_errors[20:].mean()):.1f} mm")
    assert rec is not None and rec <= 15


def test_a_long_gap_reinitialises_when_the_silhouette_returns(walk_model, side):
    masks = side.masks[:20].clone()
    masks[8:12] = False
    res = _tracker(walk_model, 30, max_gap=2).track(masks, torch.Generator().manual_seed(1))
    assert res.reinit.nonzero().flatten().tolist() == [0, 12]
    assert res.lost[8:12].all() and torch.isfinite(res.joints).all()


def test_leaving_and_reentering_the_frame(walk_model, side, clean_errors):
    """The person walks out of the right edge, is gone, and comes back in from the left."""
    masks = side.masks.clone()
    for k, t in enumerate(range(10, 14)):  # leaving: the right border cuts 20 %, 40 %, 60 %, 80 % of the body
        masks[t] = cut_by_border(masks[t], 0.2 * (k + 1), "right")
    masks[14:18] = False  # gone
    for k, t in enumerate(range(18, 22)):  # re-entering from the left: 80 %, 60 %, 40 %, 20 % cut off
        masks[t] = cut_by_border(masks[t], 0.8 - 0.2 * k, "left")
    res = _tracker(walk_model).track(masks, torch.Generator().manual_seed(SEED))
    clipped = res.clipped.nonzero().flatten().tolist()
    # every frame with a cut body is flagged clipped, and none is used to match or initialise
    assert set(clipped) >= {10, 11, 12, 19, 20, 21}
    assert not res.valid[clipped].any() and res.lost[clipped].all()
    assert not res.reinit[1:22].any()
    assert [i["reason"] for i in res.inits if i["reason"] != "proposal"] == ["start"]
    assert torch.isfinite(res.joints).all()
    err = _errors(walk_model, res, side.root_relative_camera)
    back = max(t for t in range(N_FRAMES) if not bool(res.valid[t])) + 1
    rec = _frames_to_recover(err, clean_errors, back)
    print(f"back at {back}: recovered after {rec} frames; afterwards {float(err[back:].mean()):.1f} mm, "
          f"fault-free {float(clean_errors[back:].mean()):.1f} mm")
    assert rec is not None and rec <= 15


def test_clipped_silhouettes_are_used_when_asked(walk_model, side):
    masks = side.masks[:6].clone()
    masks[3] = cut_by_border(masks[3], 0.5)
    skip = _tracker(walk_model, 20).track(masks, torch.Generator().manual_seed(0))
    use = _tracker(walk_model, 20, skip_clipped=False).track(masks, torch.Generator().manual_seed(0))
    assert skip.clipped[3] and use.clipped[3] and skip.clipped.sum() == 1
    assert not skip.valid[3] and use.valid[3] and math.isfinite(float(use.cost[3]))


@pytest.mark.parametrize("first, then", [("front", "side"), ("side", "front")])
def test_a_sudden_90_degree_turn_is_followed(walk_model, front, side, first, then):
    """One view for 15 frames, then a yaw 90° away. Side → front is flagged lost at once; front →
    side fits well enough not to be, and the periodic initialisation proposal catches it (in most
    runs: the cloud's mode may also turn with the person by itself). Headings
    are compared up to the depth mirror π − h, and a frontal view pins the heading only to about
    ±30° (its silhouette barely changes with small turns).

    With 40 particles one run is a coin with a bias, not a verdict: which proposal (frame 20 or 30)
    wins, and how close its heading bin lands, depends on the draws, and on a different CPU the same
    seed draws differently (seed 3 alone: 15° on one machine, 62° on another, for the same code).
    So five seeds, and the claim is about their median.

    The feet's heights are not weighed (``feet_weight=0``): the masks are drawn under weak
    perspective but tracked, with no camera given, as the default pinhole camera's, whose feet
    term expects the near foot lower than the drawing puts it; the proposals are what is tested."""
    views = {"front": front, "side": side}
    a, b = views[first], views[then]
    masks = torch.cat([a.masks[:15], b.masks[15:]])
    to_new, to_old, caught = [], [], []
    for seed in range(5):
        res = _tracker(walk_model, feet_weight=0.0).track(masks, torch.Generator().manual_seed(seed))
        caught.append(int(res.reinit[15:].sum()) >= 1)
        assert torch.isfinite(res.joints).all()
        h = res.heading[25:]
        to_new.append(float(torch.rad2deg(depth_ambiguous_heading_error(h, b.heading[25:].to(h))).mean()))
        to_old.append(float(torch.rad2deg(depth_ambiguous_heading_error(h, a.heading[25:].to(h))).mean()))
    new, old = sorted(to_new)[2], sorted(to_old)[2]
    print(f"{first} → {then}: heading error to the new heading {[round(e, 1) for e in to_new]} (median {new:.1f} deg), "
          f"to the old {[round(e, 1) for e in to_old]} (median {old:.1f})")
    assert new < 45.0 and new < old
    # most runs catch the turn by an initialisation (a track may also follow it without one)
    assert sum(caught) >= 3, caught


def test_float32_and_float64_trackers_agree(walk_model, walk_model_path, side):
    """Random draws are made in float64 whatever the dtype, so both dtypes follow the same path: to
    rounding, except where rounding flips a near-tie (a resampling index, the heavier of two modes)
    and sends one run on another path, which a seed in six may do (on 16_32's side view, seed 7 of
    5–10 drifts to 7 mm by frame 25)."""
    T = 25
    m32 = load_model(walk_model_path, dtype=torch.float32)
    agree = []
    for seed in range(5, 11):
        a = _tracker(walk_model, 30).track(side.masks[:T], torch.Generator().manual_seed(seed))
        b = _tracker(m32, 30).track(side.masks[:T], torch.Generator().manual_seed(seed))
        diff = 1000 * (a.joints - b.joints.to(a.joints)).norm(dim=-1).mean(-1)
        print(f"seed {seed}: float32 vs float64 mean {float(diff.mean()):.3f} mm, max {float(diff.max()):.3f} mm")
        agree.append(float(diff.max()) < 1.0 and float((a.heading - b.heading.to(a.heading)).abs().max()) < 1e-3)
    assert sum(agree) >= 5, agree


def test_same_seed_bit_identical_over_a_fault(walk_model, side):
    masks = side.masks[:16].clone()
    masks[6:9] = False
    runs = [_tracker(walk_model, 20).track(masks, torch.Generator().manual_seed(7)) for _ in range(2)]
    for name in ("base", "heading", "poses", "joints", "cost", "ess"):
        assert torch.equal(getattr(runs[0], name).nan_to_num(), getattr(runs[1], name).nan_to_num()), name


def test_only_the_chosen_borders_clip(walk_model, side):
    """A silhouette cropped to the image height (as gait datasets store them) is not clipped by
    default; it is when the top and bottom borders are asked for."""
    mask = side.masks[5]
    rows = mask.any(1).nonzero().flatten()
    tall = mask[int(rows.min()) : int(rows.max()) + 1]  # touches top and bottom
    default = _tracker(walk_model, 10)
    assert not default.observe(tall).clipped
    assert set(default.observe(tall).clipped_sides) == {"top", "bottom"}
    assert _tracker(walk_model, 10, clip_sides=("top",)).observe(tall).clipped
    assert _tracker(walk_model, 10, clip_sides=("bottom",)).observe(tall).clipped


@pytest.mark.parametrize("kw, msg", [
    ({"lost_factor": 1.0}, "lost_factor must be > 1"),
    ({"min_area": -1.0}, "min_area must be a finite number >= 0"),
    ({"border": float("nan")}, "border must be a finite number"),
    ({"max_gap": 1.5}, "max_gap must be an int >= 0"),
    ({"lost_patience": 0}, "lost_patience must be an int >= 1"),
    ({"propose_every": -1}, "propose_every must be an int >= 0"),
    ({"propose_ratio": 1.5}, "propose_ratio must be in"),
    ({"skip_clipped": "yes"}, "skip_clipped must be a bool"),
    ({"clip_sides": "left"}, "clip_sides must be a tuple of"),
    ({"clip_sides": ("up",)}, "clip_sides must be a tuple of"),
])
def test_bad_tracker_settings(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        TrackerSettings(**kw)


def test_height_aligned_gait_silhouettes_are_tracked(walk_model, real_root):
    """CASIA-B-style silhouettes fill the image height in every frame: none may be skipped."""
    from motionbase.vision.masks import load_gif_masks

    masks = load_gif_masks(real_root / "casia_b_opengait" / "nm.gif")[:5]
    res = _tracker(walk_model, 10).track(masks, torch.Generator().manual_seed(0))
    assert res.valid.all() and not res.clipped.any() and torch.isfinite(res.cost).all()
