"""The depth mirror told by the frames' edges: in the particles' weights, a track started from the
mirror, the clip-level choice between the two (motionbase.track.depth_order)."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.body.mirror import depth_mirror_heading
from motionbase.errors import ConfigError, ShapeError
from motionbase.track import depth_order as D
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision import edges as E
from motionbase.vision.synthetic import render_sequence


@pytest.fixture(scope="module")
def shaded(walk_model, heldout_walk):
    """16_32 from the side, on the spot, weak perspective, with the shaded body's frames."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:16], math.pi / 2, 25, shaded=True)


def _tracker(model, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=30), **kw))


FIELDS = ("base", "heading", "cost", "ess", "valid", "reinit", "root")


def test_frames_with_no_edge_weight_track_as_the_masks_alone(walk_model, shaded):
    off = _tracker(walk_model, edge_weight=0.0)
    a = off.track(shaded.masks, torch.Generator().manual_seed(3), camera=shaded.camera)
    b = off.track(shaded.masks, torch.Generator().manual_seed(3), camera=shaded.camera, frames=shaded.frames,
                  keep_observations=True)
    for f in FIELDS:
        assert torch.equal(torch.nan_to_num(getattr(a, f)), torch.nan_to_num(getattr(b, f))), f
    assert off.observe_frame(shaded.masks[0], shaded.frames[0]).edges is None  # no weight, no edges read
    on = _tracker(walk_model)
    assert on.observe_frame(shaded.masks[0], shaded.frames[0]).edges.n_edges > 0
    c = on.track(shaded.masks, torch.Generator().manual_seed(3), camera=shaded.camera, frames=shaded.frames,
                 keep_observations=True)
    assert all(o.edges is None for o in c.observations)  # read by the filter, not kept (H·W a frame)
    assert not torch.equal(a.base, c.base)  # the edges weighed the particles
    assert torch.equal(c.observations[4].query.descriptors, b.observations[4].query.descriptors)


def test_the_edge_term_is_minus_beta_times_the_chamfer_above_its_median(walk_model, shaded):
    tr = _tracker(walk_model, edge_weight=1.5)
    obs = tr.observe_frame(shaded.masks[5], shaded.frames[5])
    g = torch.Generator().manual_seed(0)
    x = walk_model.prior.sample(40, g)
    h = torch.full((40,), math.pi / 2, dtype=walk_model.dtype) + 0.2 * torch.randn(40, generator=g, dtype=walk_model.dtype)

    class W:  # the frame's work as _log_likelihoods hands it over
        pass

    w = W()
    w.obs, w.camera = obs, shaded.camera
    got = tr._edge_log_likelihood(w, x, h)
    # by hand: each body at the root its box places, its occluding samples' chamfer against the edges
    root = torch.tensor(tr._root_floats(obs, tr._nominal, shaded.camera), dtype=x.dtype)
    R = tr.likelihood.camera.R.to(x)
    joints = walk_model.joints(x, h) @ R.T + root
    g_ = walk_model.geometry
    d = E.chamfer_of_samples(*E.occluding_samples(joints, g_.start, g_.end, g_.radius, shaded.camera), obs.edges)
    ok = torch.isfinite(d)
    want = torch.where(ok, -1.5 * (d - d[ok].median()), torch.zeros_like(d))
    torch.testing.assert_close(got, want)
    assert ok.sum() > 10 and got.abs().max() > 0


def test_a_mirrored_start_takes_the_initialisations_depth_mirror(walk_model, shaded):
    tr = _tracker(walk_model)
    plain = tr.track(shaded.masks[:3], torch.Generator().manual_seed(1), camera=shaded.camera)
    mirrored = tr.track(shaded.masks[:3], torch.Generator().manual_seed(1), camera=shaded.camera, start_mirrored=True)
    assert "mirrored" not in plain.inits[0] and mirrored.inits[0]["mirrored"] is True
    assert mirrored.inits[0]["bin"] == plain.inits[0]["bin"]
    # frame 0 is the initialisation itself: the mirror of the plain start (the line of sight 0 here)
    x0 = walk_model.base_mirror()(plain.base[0])
    torch.testing.assert_close(mirrored.base[0], x0)
    torch.testing.assert_close(mirrored.heading[0] % (2 * math.pi),
                               depth_mirror_heading(plain.heading[0]) % (2 * math.pi), atol=1e-6, rtol=0)
    init = tr.initialise(tr.observe(shaded.masks[0]).query, torch.Generator().manual_seed(1))
    m = tr.mirrored_start(init, tr.observe(shaded.masks[0]).query)
    want = tr.likelihood.cost(m.x[None], m.heading[None], tr.observe(shaded.masks[0]).query)[0]
    assert float(m.cost) == pytest.approx(float(want)) and torch.equal(m.shortlist_x, init.shortlist_x)
    # off the optical axis: the mirror across the line of sight, π − h − 2α, scored as seen (h + α)
    q = tr.observe(shaded.masks[0]).query
    m = tr.mirrored_start(init, q, sight=0.3)
    want_h = math.remainder(math.pi - float(init.heading) - 0.6, 2 * math.pi)
    assert math.remainder(float(m.heading) - want_h, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    want = tr.likelihood.cost(m.x[None], m.heading[None] + 0.3, q)[0]
    assert float(m.cost) == pytest.approx(float(want))


def test_frames_of_another_length_or_size_are_refused(walk_model, shaded):
    tr = _tracker(walk_model)
    with pytest.raises(ShapeError, match="sequence 0 has 16 masks"):
        tr.track(shaded.masks, frames=shaded.frames[:5])
    with pytest.raises(ShapeError, match="frames of"):
        tr.track(shaded.masks, frames=shaded.frames[:, :100])
    with pytest.raises(ShapeError, match="1 start_mirrored flags and 2 frame sequences"):
        tr.track_batch([shaded.masks], frames=[shaded.frames, shaded.frames])
    empty = tr.track(shaded.masks[:0], frames=shaded.frames[:0])  # an empty sequence with its (no) frames
    assert empty.n_frames == 0
    with pytest.raises(ConfigError, match="edge_weight"):
        TrackerSettings(edge_weight=-1.0)


def test_depth_order_scores_each_frame_against_its_mirror(walk_model, shaded):
    tr = _tracker(walk_model)
    res = tr.track(shaded.masks, torch.Generator().manual_seed(0), camera=shaded.camera, frames=shaded.frames)
    do = D.depth_order_of(walk_model, res, shaded.masks, shaded.frames)
    assert do.n_frames == 16 and do.decided and math.isfinite(do.mean_margin)
    torch.testing.assert_close(do.margin, do.mirror - do.body)
    # frame by frame, what depth_order_evidence gives for the estimate placed at its root
    g = walk_model.geometry
    for t in (0, 7, 15):
        em = E.edge_map(shaded.frames[t], shaded.masks[t])
        ev = E.depth_order_evidence(res.joints[t].double() + res.root[t].double(), (g.start, g.end, g.radius.double()),
                                    shaded.camera, em)
        assert float(do.body[t]) == pytest.approx(ev.body) and float(do.mirror[t]) == pytest.approx(ev.mirror)
    with pytest.raises(ShapeError, match="a track of 16 frames against 15 masks"):
        D.depth_order_of(walk_model, res, shaded.masks[:15], shaded.frames)


def _order(margin):
    m = torch.tensor(margin, dtype=torch.float64)
    return D.DepthOrder(torch.zeros_like(m), m, m, 0.0)


@pytest.mark.parametrize("first, again, kept, tracked", [
    ([0.3] * 6, None, "first", False),            # the frames favour the track: kept, nothing tracked again
    ([-0.2] * 6, [0.25] * 6, "mirrored", True),   # the mirror favoured, the mirror-started track clearly so
    ([-0.2] * 6, [0.05] * 6, "first", True),      # the mirror-started track not clearly favoured: the first kept
    ([-0.2] * 3, None, "first", False),           # too few frames to decide
])
def test_choose_depth_order(monkeypatch, walk_model, first, again, kept, tracked):
    orders = iter([_order(first)] + ([_order(again)] if again is not None else []))
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: next(orders))
    calls = []

    def track_again(mirrored):
        calls.append(mirrored)
        return "again", ["records"]

    tr = _tracker(walk_model)
    choice = D.choose_depth_order(tr, "first track", None, None, track_again)
    assert choice.kept == kept and (choice.mirrored is not None) == tracked and calls == ([True] if tracked else [])
    assert choice.result == ("again" if kept == "mirrored" else "first track")
    assert choice.records == (["records"] if kept == "mirrored" else None)
