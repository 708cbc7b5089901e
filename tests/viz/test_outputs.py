"""The outputs' one render per frame: batched alignment equals the per-frame alignment, the batched
render equals one render per model, the IoU equals a numpy reference, and the overlay drawn from the
input-resolution render outlines the same body as one rendered at the overlay's size."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from motionbase.errors import InputError, ShapeError
from motionbase.render.silhouette import render_silhouette
from motionbase.track.tracker import Tracker
from motionbase.viz.overlay import (
    Placement, align_model, align_models, mask_iou, model_overlap, model_silhouettes, overlay_frame, silhouette_iou)
from motionbase.vision.synthetic import render_sequence


@pytest.fixture(scope="module")
def clip(walk_model, heldout_walk):
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:6], math.radians(60), 25, image_size=(120, 100))
    tracker = Tracker(walk_model)
    res = tracker.track(seq.masks, torch.Generator().manual_seed(0))
    return tracker, res, seq.masks


def test_batched_alignment_equals_one_frame_at_a_time(clip):
    tracker, res, masks = clip
    masks = masks.clone()
    masks[2] = False  # a blank frame: None in both
    valid = res.valid.clone()
    valid[4] = False  # a frame not to align
    batched = align_models(tracker.likelihood, res.base, res.heading, masks, valid)
    for t in range(len(masks)):
        one = align_model(tracker.likelihood, res.base[t], res.heading[t], masks[t]) if bool(valid[t]) else None
        if one is None:
            assert batched[t] is None, t
            continue
        for f in ("a", "b", "radius", "joints"):
            torch.testing.assert_close(getattr(batched[t], f), getattr(one, f), rtol=1e-9, atol=1e-9)
    assert batched[2] is None and batched[4] is None and sum(a is not None for a in batched) == len(masks) - 2
    with pytest.raises(ShapeError, match="T masks"):
        align_models(tracker.likelihood, res.base, res.heading, masks[:3])
    with pytest.raises(ShapeError, match="valid flags"):
        align_models(tracker.likelihood, res.base, res.heading, masks, valid[:2])


def test_one_batched_render_equals_a_render_per_model_and_the_iou_a_numpy_count(clip):
    tracker, res, masks = clip
    aligned = align_models(tracker.likelihood, res.base, res.heading, masks)
    aligned[1] = None
    sils = model_silhouettes(aligned, tuple(masks.shape[-2:]))
    assert sils.shape == (len(masks), *masks.shape[-2:])
    assert float(sils[1].abs().max()) == 0.0
    for t, al in enumerate(aligned):
        if al is None:
            continue
        one = render_silhouette(al.a[None], al.b[None], al.radius[None], tuple(masks.shape[-2:]))[0]
        torch.testing.assert_close(sils[t], one, rtol=0, atol=1e-12)
        s, m = (sils[t] > 0.5).numpy(), masks[t].numpy()
        ref = (s & m).sum() / (s | m).sum()  # IoU, counted in numpy
        assert mask_iou(sils[t] > 0.5, masks[t]) == pytest.approx(ref, abs=1e-15)
        assert silhouette_iou(al, masks[t]) == pytest.approx(ref, abs=1e-15)
        assert ref > 0.5  # the tracked body lies on the person
    assert model_silhouettes([None, None], (5, 7)).shape == (2, 5, 7)
    assert mask_iou(np.zeros((3, 3)), np.zeros((3, 3))) == 0.0
    with pytest.raises(ShapeError, match="one size"):
        mask_iou(np.zeros((3, 3)), np.zeros((3, 4)))


@pytest.mark.parametrize("scale", [1, 3])
def test_the_overlay_from_the_input_render_outlines_the_same_body(clip, scale):
    """Upscaling the input-resolution soft silhouette and thresholding it, against rendering the
    model at the overlay's size: every pixel drawn red (tint or outline) by one lies within one input
    pixel (``scale`` overlay pixels) of a red pixel of the other."""
    tracker, res, masks = clip
    aligned = align_models(tracker.likelihood, res.base, res.heading, masks)
    sils = model_silhouettes(aligned, tuple(masks.shape[-2:]))
    red = lambda img: (img[..., 2].astype(int) - img[..., 1].astype(int)) > 60  # noqa: E731 - tint or outline
    for t in (0, 3, 5):
        fast = overlay_frame(masks[t], aligned[t], tracker.model.skeleton.parents, scale, silhouette=sils[t])
        exact = overlay_frame(masks[t], aligned[t], tracker.model.skeleton.parents, scale)
        assert fast.shape == exact.shape == (masks.shape[1] * scale, masks.shape[2] * scale, 3)
        a, b = red(fast), red(exact)
        far = [cv2.distanceTransform((~y).astype(np.uint8), cv2.DIST_L2, 5)[x & ~y] for x, y in ((a, b), (b, a))]
        worst = max(float(d.max()) if d.size else 0.0 for d in far)
        print(f"scale {scale}, frame {t}: {(a ^ b).sum() / (a | b).sum():.4f} of the red pixels differ, "
              f"at most {worst:.2f} px from the other's")
        assert worst <= scale + 1e-6 and (a & b).sum() > 0.9 * (a | b).sum()
    al = aligned[0]
    with pytest.raises(ShapeError, match="background's size"):
        overlay_frame(masks[0], al, tracker.model.skeleton.parents, 2, silhouette=sils[0][:10])


def test_a_refined_trajectory_is_placed_where_the_fit_put_it(clip):
    """The refinement's placement: the model's canvas segments times the fitted scale plus the fitted
    shift, the radii times scale and width (one for the body, or each segment's), on the frames the fit
    placed; the others aligned by the similarity as without a placement. The fit's placement overlaps
    the masks at least as well as the similarity puts the same refined bodies (it was fitted to them)."""
    tracker, res, masks = clip
    refined, fit = tracker.refine(res, masks)
    T = len(masks)
    place = Placement.of_fit(fit)
    assert place.scale.shape == (T,) and place.shift.shape == (T, 2) and torch.equal(place.width, fit.width.double())
    scale, shift = place.scale.clone(), place.shift.clone()
    scale[3] = float("nan")  # a frame the fit did not place
    partial = Placement(scale=scale, shift=shift, width=1.3)
    seen = refined.heading + fit.sight  # the body as the camera sees it, as the fit placed it
    got = align_models(tracker.likelihood, refined.base, seen, masks, placement=partial)
    free = align_models(tracker.likelihood, refined.base, seen, masks)
    a, b, rad = tracker.likelihood.segments(refined.base, seen)
    for t in range(T):
        if t == 3:
            for f in ("a", "b", "radius", "joints"):
                assert torch.equal(getattr(got[t], f), getattr(free[t], f))
            continue
        torch.testing.assert_close(got[t].a, a[t] * scale[t] + shift[t], rtol=0, atol=1e-12)
        torch.testing.assert_close(got[t].b, b[t] * scale[t] + shift[t], rtol=0, atol=1e-12)
        torch.testing.assert_close(got[t].radius, rad[t] * scale[t] * 1.3, rtol=0, atol=1e-12)
    # each segment's own factor: the radii times it, segment by segment
    S = rad.shape[-1]
    w = torch.linspace(0.6, 1.8, S, dtype=torch.float64)
    per = align_models(tracker.likelihood, refined.base, seen, masks,
                       placement=Placement(scale=scale, shift=shift, width=w))
    for t in range(T):
        if t != 3:
            torch.testing.assert_close(per[t].radius, rad[t] * scale[t] * w.to(rad), rtol=0, atol=1e-12)
    assert torch.equal(per[3].radius, free[3].radius)
    _, _, placed = model_overlap(tracker.likelihood, refined.base, seen, masks, placement=place)
    _, _, aligned = model_overlap(tracker.likelihood, refined.base, seen, masks)
    assert np.mean(placed) >= np.mean(aligned) - 0.01 and np.mean(placed) > 0.6
    longer = Placement(scale=torch.cat([place.scale, place.scale[:4]]), shift=torch.cat([place.shift, place.shift[:4]]))
    with pytest.raises(ShapeError, match=r"a placement of 6 frames needs scale \(6,\) and shift \(6, 2\), got \(10,\)"):
        align_models(tracker.likelihood, refined.base, seen, masks, placement=longer)
    with pytest.raises(ShapeError, match=r"a Placement needs scale \(T,\) and shift \(T, 2\), got \(6,\) and \(6,\)"):
        Placement(scale=place.scale, shift=place.scale)
    for bad in (0.0, float("nan"), True):
        with pytest.raises(InputError, match="a Placement's width must be a finite number > 0"):
            Placement(scale=place.scale, shift=place.shift, width=bad)
    with pytest.raises(InputError, match=r"a Placement's widths must be finite numbers > 0, got \[1.0, 0.0\]"):
        Placement(scale=place.scale, shift=place.shift, width=torch.tensor([1.0, 0.0]))
    with pytest.raises(ShapeError, match=r"a Placement's width must be a float or one factor per segment \(S,\), "
                                         r"got shape \(2, 2\)"):
        Placement(scale=place.scale, shift=place.shift, width=torch.ones(2, 2))
    # a 0-d tensor (a run's body_width written before the widths were per segment) is the float
    assert Placement(scale=place.scale, shift=place.shift, width=torch.tensor(1.2)).width == pytest.approx(1.2)
    with pytest.raises(ShapeError, match=f"a Placement of 3 segment widths for a body of {S} segments"):
        align_models(tracker.likelihood, refined.base, seen, masks,
                     placement=Placement(scale=scale, shift=shift, width=torch.ones(3)))
