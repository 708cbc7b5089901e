"""Offline refinement (track.refine): it lowers its own loss, returns no NaN, moves a perturbed
trajectory towards the truth in 3D, every loss term's gradient passes a float64 gradcheck, the
resolution reduction keeps the fit in the masks' pixels, and bad settings and shapes are typed errors."""
from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.track.refine import (RefineProblem, RefineSettings, refine_trajectory, render_fit, trajectory_loss,
                                    width_groups)
from motionbase.track.tracker import Tracker
from motionbase.vision.synthetic import render_sequence

FRAMES = 10


@pytest.fixture(scope="module")
def scene(walk_model, heldout_walk):
    """16_32 rendered by the tracker's own body at 60°, and the truth in base coordinates."""
    poses = heldout_walk.motion.poses[20 : 20 + FRAMES]
    seq = render_sequence(walk_model.skeleton, poses, math.radians(60), 25, image_size=(160, 160))
    with torch.no_grad():
        x, _ = walk_model.amc_to_base(poses.to(walk_model.dtype))
    tracker = Tracker(walk_model)
    obs = [tracker.observe(m) for m in seq.masks]
    return tracker, seq, x, obs


def _joints(model, x, h):
    with torch.no_grad():
        j = model.joints(x.to(model.dtype), h.to(model.dtype))
    return j - j[:, :1]


def test_refinement_moves_a_perturbed_trajectory_towards_the_truth(walk_model, scene):
    tracker, seq, x_true, obs = scene
    g = torch.Generator().manual_seed(0)
    h_true = seq.heading.to(walk_model.dtype)
    x0 = x_true + 0.35 * torch.randn(x_true.shape, generator=g, dtype=torch.float64).to(x_true)
    h0 = h_true + 0.12
    queries = [o.query for o in obs]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    fit = refine_trajectory(tracker.likelihood, walk_model.dynamics, x0, h0, seq.masks, valid, queries,
                            settings=RefineSettings(steps=40, patience=40))
    for t in (fit.base, fit.heading, fit.scale, fit.shift):
        assert torch.isfinite(t).all()
    assert fit.loss_after < fit.loss_before and fit.iou_after > fit.iou_before
    err = lambda x, h: float((_joints(walk_model, x, h) - _joints(walk_model, x_true, h_true)).norm(dim=-1).mean())  # noqa: E731
    before, after = err(x0, h0), err(fit.base, fit.heading)
    print(f"mean joint error {1000 * before:.1f} → {1000 * after:.1f} mm; IoU {fit.iou_before:.3f} → {fit.iou_after:.3f}; "
          f"heading offset {math.degrees(float((fit.heading - h_true).mean())):.1f}° (start 6.9°); {fit.steps} steps")
    assert after < 0.8 * before
    assert fit.factor >= 1 and (fit.scale > 0).all()


def test_the_fit_at_reduced_resolution_reports_full_resolution_similarities(walk_model, scene):
    tracker, seq, x_true, obs = scene
    queries = [o.query for o in obs]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    h = seq.heading.to(walk_model.dtype)
    full = refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries,
                             settings=RefineSettings(steps=0, max_height=0))
    half = refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries,
                             settings=RefineSettings(steps=0, max_height=16))
    assert full.factor == 1 and half.factor > 1
    # the start's similarity (contour centroid and spread) is the same placement in either resolution
    torch.testing.assert_close(half.scale, full.scale, rtol=0.02, atol=0)
    torch.testing.assert_close(half.shift, full.shift, rtol=0, atol=0.6 * half.factor)
    assert half.steps == 0 and torch.equal(half.base, x_true.to(half.base))


def test_frames_without_a_silhouette_are_carried_by_the_dynamics(walk_model, scene):
    tracker, seq, x_true, obs = scene
    masks = seq.masks.clone()
    masks[4] = False
    queries = [o.query if o.present else None for o in [tracker.observe(m) for m in masks]]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    x0 = x_true.clone()
    x0[4] = float("nan")  # no estimate there either
    fit = refine_trajectory(tracker.likelihood, walk_model.dynamics, x0, seq.heading.to(walk_model.dtype), masks,
                            valid, queries, settings=RefineSettings(steps=5))
    assert torch.isfinite(fit.base).all() and torch.isnan(fit.scale[4]) and torch.isfinite(fit.scale[[3, 5]]).all()


@pytest.mark.parametrize("term", ["silhouette", "silhouette per segment", "shape_context", "dynamics", "heading", "prior",
                                  "width"])
def test_every_term_passes_gradcheck_in_float64(walk_model, scene, term):
    """Each term's gradient in float64; the silhouette also with a width factor per segment (the radii
    times each segment's), and the width term on its per-segment log widths (each group counted once)."""
    tracker, seq, x_true, obs = scene
    per_segment = term in ("silhouette per segment", "width")
    term = "silhouette" if term == "silhouette per segment" else term
    assert walk_model.dtype == torch.float64
    T, K = 3, 2
    lk = tracker.likelihood
    crops = (seq.masks[:K, 20:140, 40:120]).to(torch.float64)
    q = torch.stack([obs[t].query.points for t in range(K)]).double() - torch.tensor([40.0, 20.0], dtype=torch.float64)
    pr = RefineProblem(frames=torch.arange(K), crops=crops, area=crops.sum((-1, -2)), alpha=torch.zeros(T, dtype=torch.float64),
                       M1=walk_model.dynamics.M1.detach(), M2=walk_model.dynamics.M2.detach(),
                       noise_tril=torch.linalg.cholesky(walk_model.dynamics.noise_cov), sigma_h=0.05, unit=60.0,
                       query_points=q[:, :16], width_group=width_groups(walk_model.geometry.segment_names)[1])
    weights = {k: 0.0 for k in ("silhouette_weight", "shape_context_weight", "dynamics_weight", "heading_weight", "prior_weight",
                                "width_weight")}
    weights[f"{term}_weight"] = 1.0
    if term != "silhouette" and term != "shape_context":
        weights["silhouette_weight"] = 1e-9  # settings need an image term; its share is nothing here
    st = RefineSettings(**weights)
    x = x_true[:T].clone().requires_grad_(True)
    h = seq.heading[:T].double().clone().requires_grad_(True)
    log_s = torch.full((K,), math.log(0.5), dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        a, b, _ = lk.segments(x_true[:K], seq.heading[:K].double())
        mid = 0.5 * (a + b).mean(1)
    u = ((torch.tensor([40.0, 60.0], dtype=torch.float64) - 0.5 * mid) / 60.0).requires_grad_(True)
    S = walk_model.geometry.start.shape[0]
    log_w = (0.2 * torch.randn(S, generator=torch.Generator().manual_seed(1), dtype=torch.float64) if per_segment
             else torch.zeros((), dtype=torch.float64)).requires_grad_(True)
    fn = lambda *args: trajectory_loss(lk, pr, st, *args)[term]  # noqa: E731
    value = float(fn(x, h, log_s, u, log_w).detach())
    assert math.isfinite(value) and value != 0  # the term is on (the prior's −log p may be negative)
    inputs = (x, h, log_s, u, log_w)
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-3)
    if term == "silhouette":
        assert render_fit(lk, pr, x, h, log_s, u, log_w).shape == crops.shape


def test_settings_and_shapes_are_checked(walk_model, scene):
    tracker, seq, x_true, obs = scene
    for bad, msg in ((dict(steps=-1), "steps"), (dict(lr=0), "lr"), (dict(dynamics_weight=-1), "dynamics_weight"),
                     (dict(max_height=8), "max_height"), (dict(patience=0), "patience"), (dict(width=1), "width"),
                     (dict(silhouette_weight=0, shape_context_weight=0), "nothing looks at the image"),
                     (dict(heading_noise=0.0), "heading_noise"), (dict(margin=-2), "margin"),
                     (dict(placement_lr=0.0), "placement_lr must be a finite number > 0")):
        with pytest.raises(ConfigError, match=msg):
            RefineSettings(**bad)
    queries = [o.query for o in obs]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    h = seq.heading.to(walk_model.dtype)
    with pytest.raises(ShapeError, match="base"):
        refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true[:, :3], h, seq.masks, valid, queries)
    with pytest.raises(ShapeError, match="one query per frame"):
        refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries[:3])
    with pytest.raises(ShapeError, match="sight"):
        refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries, sight=h[:2])
    with pytest.raises(ShapeError, match="no frame has a finite estimate"):
        refine_trajectory(tracker.likelihood, walk_model.dynamics, torch.full_like(x_true, float("nan")), h, seq.masks,
                          valid, queries)


def test_tracker_refine_keeps_the_path_and_records_the_pass(walk_model, scene):
    tracker, seq, x_true, obs = scene
    res = tracker.track(seq.masks, torch.Generator().manual_seed(0))
    ref, fit = tracker.refine(res, seq.masks)
    assert ref.passes == ("filter", "refine") and ref.base.shape == res.base.shape
    assert torch.equal(ref.root, res.root) and torch.isfinite(ref.joints).all()
    assert fit.loss_after <= fit.loss_before
    # the heading stays on the filter's unwrapped branch
    assert float((ref.heading - res.heading).abs().max()) < math.pi
    with pytest.raises(ShapeError, match="masks"):
        tracker.refine(res, seq.masks[:3])


def test_the_observations_the_filter_read_are_kept_and_refined_with(walk_model, scene, monkeypatch):
    """``keep_observations``: each frame's observation as the filter read it (equal to observing the
    mask again); the refinement reads them instead of measuring the masks again, with the same fit."""
    tracker, seq, x_true, obs = scene
    plain = tracker.track(seq.masks, torch.Generator().manual_seed(0))
    kept = tracker.track(seq.masks, torch.Generator().manual_seed(0), keep_observations=True)
    assert plain.observations is None and len(kept.observations) == FRAMES
    torch.testing.assert_close(kept.base, plain.base, rtol=0, atol=0)
    for o, ref in zip(kept.observations, obs):
        assert o.bbox == ref.bbox and torch.equal(o.query.points, ref.query.points)
        assert torch.equal(o.query.descriptors, ref.query.descriptors)
    a, fit_a = tracker.refine(plain, seq.masks)
    calls = []
    real = tracker.observe
    monkeypatch.setattr(tracker, "observe", lambda m: calls.append(1) or real(m))
    b, fit_b = tracker.refine(kept, seq.masks)
    assert calls == [] and b.observations is kept.observations
    assert torch.equal(a.base, b.base) and torch.equal(fit_a.scale, fit_b.scale)


def test_the_placement_takes_its_own_learning_rate(walk_model, scene):
    """``placement_lr``: the image scale and shift move at their own rate; equal to ``lr`` it is the
    single rate (bit for bit), and a rate of its own changes the placement."""
    tracker, seq, x_true, obs = scene
    queries = [o.query for o in obs]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    h = seq.heading.to(walk_model.dtype)
    x0 = x_true + 0.2
    run = lambda **kw: refine_trajectory(tracker.likelihood, walk_model.dynamics, x0, h, seq.masks, valid, queries,  # noqa: E731
                                         settings=RefineSettings(steps=8, **kw))
    one, same, own = run(), run(placement_lr=0.02), run(placement_lr=0.005)
    assert torch.equal(one.base, same.base) and torch.equal(one.scale, same.scale) and torch.equal(one.shift, same.shift)
    assert not torch.equal(one.shift, own.shift) and torch.isfinite(own.shift).all()


def test_adam_equals_torch_optim_adam_bit_for_bit(dtype, device):
    """The refinement's Adam against torch.optim.Adam (the reference): two groups at their own rates,
    a parameter left without a gradient on some steps (not stepped, its own step count), the same
    iterates to the last bit; and no torch._dynamo import on the way (checked in a fresh process)."""
    from motionbase.track.refine import Adam

    g = torch.Generator().manual_seed(0)
    init = [torch.randn(5, 3, generator=g, dtype=torch.float64), torch.randn(7, generator=g, dtype=torch.float64),
            torch.randn((), generator=g, dtype=torch.float64)]
    ours = [torch.nn.Parameter(v.to(device, dtype)) for v in init]
    ref = [torch.nn.Parameter(v.to(device, dtype)) for v in init]
    a = Adam([(ours[:2], 0.02), (ours[2:], 0.005)])
    b = torch.optim.Adam([{"params": ref[:2], "lr": 0.02}, {"params": ref[2:], "lr": 0.005}], foreach=False)
    targets = [torch.randn(v.shape, generator=g, dtype=torch.float64).to(device, dtype) for v in init]
    for k in range(25):
        for opt, ps in ((a, ours), (b, ref)):
            opt.zero_grad()
            used = ps if k % 3 else ps[:2]  # every third step the scalar gets no gradient
            sum(((p - t) ** 4).sum() + torch.sin(p).sum() for p, t in zip(used, targets)).backward()
            opt.step()
        for p, q in zip(ours, ref):
            assert torch.equal(p, q), f"step {k}: {(p - q).abs().max()}"
    assert all(p.grad is not None for p in ours[:2])
    a.zero_grad()
    assert all(p.grad is None for p in ours)


def test_adam_settings_are_checked():
    from motionbase.track.refine import Adam

    p = [torch.nn.Parameter(torch.zeros(2))]
    for kwargs, msg in (({"groups": [(p, 0.0)]}, "learning rate must be a finite number > 0"),
                        ({"groups": [(p, float("nan"))]}, "learning rate must be a finite number > 0"),
                        ({"groups": [(p, True)]}, "learning rate must be a finite number > 0"),
                        ({"groups": [(p, 0.1)], "betas": (1.0, 0.999)}, "betas must be in"),
                        ({"groups": [(p, 0.1)], "eps": -1.0}, "eps must be a finite number >= 0"),
                        ({"groups": [(p, 0.1)], "eps": True}, "eps must be a finite number >= 0"),
                        ({"groups": [(p, 0.1), (p, 0.2)]}, "a parameter appears in more than one place"),
                        ({"groups": [(p + p, 0.1)]}, "a parameter appears in more than one place")):
        with pytest.raises(ConfigError, match=msg):
            Adam(**kwargs)


def test_refining_does_not_import_torch_dynamo(walk_model_path):
    """torch.optim's first use imports torch._dynamo (1–1.6 s); a track and its refinement, in a
    fresh process, must not pay it."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, torch\n"
            "from motionbase.model import load_model\n"
            "from motionbase.track.particle_filter import FilterSettings\n"
            "from motionbase.track.refine import RefineSettings\n"
            "from motionbase.track.tracker import Tracker, TrackerSettings\n"
            f"m = load_model({str(walk_model_path)!r})\n"
            "masks = np.zeros((3, 120, 100), dtype=bool); masks[:, 20:100, 42:58] = True\n"
            "tr = Tracker(m, TrackerSettings(filter=FilterSettings(n_particles=16)))\n"
            "res, fit = tr.refine(tr.track(masks), masks, settings=RefineSettings(steps=3))\n"
            "print(fit.steps, 'torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "False", out.stdout


def test_width_groups_tie_left_and_right():
    """Each l/r pair shares a group (named without the side), every other segment is its own group, in
    order of first appearance; a side letter without a partner on the other side is part of the name."""
    names = ["lfemur", "ltibia", "rfemur", "rtibia", "lowerback", "head", "lhand", "rhand", "rogue"]
    groups, index = width_groups(names)
    assert groups == ("femur", "tibia", "lowerback", "head", "hand", "rogue")
    assert index.tolist() == [0, 1, 0, 1, 2, 3, 4, 4, 5]
    # a pair stays apart from a single segment of its name, and the bare letters l and r are not a pair
    groups, index = width_groups(["lfoot", "foot", "rfoot", "l", "r"])
    assert groups == ("foot", "foot", "l", "r") and index.tolist() == [0, 1, 0, 2, 3]
    # the CMU skeleton: every l/r bone with its partner, the spine and head each alone
    groups, index = width_groups(("lfemur", "rfemur", "lowerback", "head"))
    assert index.tolist() == [0, 0, 1, 2]


def test_the_width_term_is_the_mean_over_groups_of_the_squared_log_widths(walk_model, scene):
    """``w_width · mean_g (log w_g)²`` against a plain loop over the groups, for per-segment log widths
    that share their group's value, and for one body width (a 0-d log width)."""
    tracker, seq, x_true, obs = scene
    names = walk_model.geometry.segment_names
    groups, index = width_groups(names)
    lw_group = torch.linspace(-0.5, 0.7, len(groups), dtype=torch.float64)
    pr = RefineProblem(frames=torch.zeros(0, dtype=torch.long), crops=torch.zeros(0, 1, 1, dtype=torch.float64),
                       area=torch.zeros(0, dtype=torch.float64), alpha=torch.zeros(FRAMES, dtype=torch.float64),
                       M1=walk_model.dynamics.M1.detach(), M2=walk_model.dynamics.M2.detach(),
                       noise_tril=torch.linalg.cholesky(walk_model.dynamics.noise_cov), sigma_h=0.05, unit=1.0,
                       query_points=None, width_group=index)
    st = RefineSettings(width_weight=0.3, dynamics_weight=0, heading_weight=0)
    empty = torch.zeros(0, dtype=torch.float64)
    got = trajectory_loss(tracker.likelihood, pr, st, x_true, seq.heading.double(), empty, empty.reshape(0, 2),
                          lw_group[index])["width"]
    want = 0.3 * sum(float(v) ** 2 for v in lw_group) / len(groups)
    assert float(got) == pytest.approx(want, rel=1e-12)
    body = replace(pr, width_group=torch.zeros(len(names), dtype=torch.long))
    got = trajectory_loss(tracker.likelihood, body, replace(st, width="body"), x_true, seq.heading.double(), empty,
                          empty.reshape(0, 2), torch.tensor(0.4, dtype=torch.float64))["width"]
    assert float(got) == pytest.approx(0.3 * 0.16, rel=1e-12)
    assert "width" not in trajectory_loss(tracker.likelihood, pr, replace(st, width="none"), x_true,
                                          seq.heading.double(), empty, empty.reshape(0, 2), lw_group[index])


def test_the_width_modes_fit_what_they_say(walk_model, scene):
    """``width``: "none" leaves every factor at 1 (and no width term), "body" fits one factor for all
    segments, "segments" one per group with left and right equal; True and False read as "body" and
    "none"; another value is a ConfigError naming the modes."""
    tracker, seq, x_true, obs = scene
    assert RefineSettings().width == "segments" and RefineSettings(width=True).width == "body"
    assert RefineSettings(width=False).width == "none"
    with pytest.raises(ConfigError, match=r"RefineSettings.width must be one of none, body, segments \(or true / false\), "
                                          r"got 'legs'"):
        RefineSettings(width="legs")
    with pytest.raises(ConfigError, match="width_weight"):
        RefineSettings(width_weight=-0.1)
    queries, valid = [o.query for o in obs], torch.ones(FRAMES, dtype=torch.bool)
    h = seq.heading.to(walk_model.dtype)
    names = walk_model.geometry.segment_names
    _, index = width_groups(names)
    fits = {}
    for mode in ("none", "body", "segments"):
        fits[mode] = fit = refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries,
                                             settings=RefineSettings(steps=8, width=mode))
        assert fit.width.shape == (len(names),) and torch.isfinite(fit.width).all() and (fit.width > 0).all()
        assert ("width" in fit.terms_after) == (mode != "none")
    assert torch.equal(fits["none"].width, torch.ones(len(names), dtype=fits["none"].width.dtype))
    assert fits["body"].width.unique().numel() == 1 and not torch.allclose(fits["body"].width, torch.ones(1).double())
    w = fits["segments"].width
    for g in range(int(index.max()) + 1):  # one value per group: left equals right
        assert w[index == g].unique().numel() == 1
    assert w.unique().numel() > 1


def test_per_segment_widths_recover_a_body_of_another_shape(walk_model, heldout_walk):
    """The tracker's own body rendered with thicker legs (femur and tibia × 1.4) and thinner upper arms
    (× 0.7): refined from the true trajectory, the fitted factors move towards those, and the fit
    overlaps the masks better than with the body's own radii (the joints are what they were: the
    3D error stays that of the true start)."""
    import copy

    poses = heldout_walk.motion.poses[20 : 20 + FRAMES]
    names = walk_model.geometry.segment_names
    true_w = torch.tensor([1.4 if n[1:] in ("femur", "tibia") else 0.7 if n[1:] == "humerus" else 1.0 for n in names],
                          dtype=torch.float64)
    geom = copy.deepcopy(walk_model.geometry)
    geom.base_radius.mul_(true_w)
    seq = render_sequence(walk_model.skeleton, poses, math.radians(90), 25, image_size=(200, 200), geometry=geom)
    with torch.no_grad():
        x_true, _ = walk_model.amc_to_base(poses.to(walk_model.dtype))
    tracker = Tracker(walk_model)
    queries = [tracker.observe(m).query for m in seq.masks]
    valid = torch.ones(FRAMES, dtype=torch.bool)
    h = seq.heading.to(walk_model.dtype)
    run = lambda mode: refine_trajectory(tracker.likelihood, walk_model.dynamics, x_true, h, seq.masks, valid, queries,  # noqa: E731
                                         settings=RefineSettings(steps=60, patience=60, width=mode, max_height=0))
    plain, shaped = run("none"), run("segments")
    w = dict(zip(names, shaped.width.tolist()))
    print({k: round(v, 2) for k, v in w.items()}, f"IoU {plain.iou_after:.3f} → {shaped.iou_after:.3f}")
    assert w["lfemur"] > 1.15 and w["ltibia"] > 1.15 and w["lhumerus"] < 0.9
    assert shaped.iou_after > plain.iou_after + 0.01
    err = lambda fit: float((_joints(walk_model, fit.base, fit.heading) - _joints(walk_model, x_true, h)).norm(dim=-1).mean())  # noqa: E731
    assert err(shaped) <= err(plain) + 0.005
