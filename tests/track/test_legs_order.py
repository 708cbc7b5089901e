"""The legs' exchange seen from the front, decided over the clip on masks: a track started with its
legs exchanged, each estimate's feet term, the two tracks' evidence and the choice between them
(motionbase.track.depth_order.choose_legs_order)."""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest
import torch

from motionbase.body.mirror import depth_mirror_heading
from motionbase.errors import ConfigError, ShapeError
from motionbase.track import depth_order as D
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings, _turn
from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence


@pytest.fixture(scope="module")
def frontal(walk_model, heldout_walk):
    """16_32 walking straight at a pinhole camera, through the scene."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:64], 0.0, 25, focal=DEFAULT_FOCAL,
                           root_motion=True)


@pytest.fixture(scope="module")
def side(walk_model, heldout_walk):
    """The same walk crossing a pinhole camera's view."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:52], math.pi / 2, 25, focal=DEFAULT_FOCAL,
                           root_motion=True)


def _tracker(model, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=30), **kw))


def test_an_exchanged_start_takes_the_initialisations_legs_exchange(walk_model, frontal):
    tr = _tracker(walk_model)
    masks, cam = frontal.masks[:3], frontal.camera
    plain = tr.track(masks, torch.Generator().manual_seed(1), camera=cam)
    legs = tr.track(masks, torch.Generator().manual_seed(1), camera=cam, start_exchanged=True)
    assert "exchanged" not in plain.inits[0] and legs.inits[0]["exchanged"] is True and "mirrored" not in legs.inits[0]
    assert legs.inits[0]["bin"] == plain.inits[0]["bin"]
    bm = walk_model.base_mirror()
    # frame 0 is the initialisation itself: the plain start's legs exchanged at its heading
    torch.testing.assert_close(legs.base[0], bm(plain.base[0]))
    assert float(legs.heading[0]) == float(plain.heading[0])
    # after the depth mirror: the mirror-started track's start with its legs exchanged
    mirrored = tr.track(masks, torch.Generator().manual_seed(1), camera=cam, start_mirrored=True)
    both = tr.track(masks, torch.Generator().manual_seed(1), camera=cam, start_mirrored=True, start_exchanged=True)
    assert both.inits[0]["mirrored"] is True and both.inits[0]["exchanged"] is True
    torch.testing.assert_close(both.base[0], bm(mirrored.base[0]))
    assert float(both.heading[0]) == float(mirrored.heading[0])
    # the start's own cost on its frame, as seen along the line of sight at the person's place
    obs = tr.observe(masks[0])
    sight = tr.line_of_sight(obs, cam)
    init = tr.initialise(obs.query, torch.Generator().manual_seed(1))
    e = tr.exchanged_start(init, obs.query, sight, tr.place(obs, cam))
    torch.testing.assert_close(e.x, bm(init.x))
    assert torch.equal(e.heading, init.heading) and torch.equal(e.shortlist_x, init.shortlist_x)
    want = tr.likelihood.cost(e.x[None], _turn(e.heading[None], sight), obs.query, tr.place(obs, cam))[0]
    assert float(e.cost) == pytest.approx(float(want))
    # the exchanged start of the mirror is the mirror's legs exchanged
    m = tr.mirrored_start(init, obs.query, sight)
    me = tr.exchanged_start(m, obs.query, sight)
    torch.testing.assert_close(me.x, bm(m.x))
    assert float(me.heading) == pytest.approx(float(depth_mirror_heading(init.heading, sight)))


def test_exchanged_starts_in_a_batch_are_each_sequences_own(walk_model, frontal):
    tr = _tracker(walk_model)
    masks, cam = frontal.masks[:6], frontal.camera
    batch = tr.track_batch([masks, masks], [torch.Generator().manual_seed(2), torch.Generator().manual_seed(2)],
                           [cam, cam], start_exchanged=[True, False])
    alone = [tr.track(masks, torch.Generator().manual_seed(2), camera=cam, start_exchanged=e) for e in (True, False)]
    for b, a in zip(batch, alone):
        assert torch.equal(b.base, a.base) and torch.equal(b.heading, a.heading)
    assert not torch.equal(batch[0].base, batch[1].base)
    with pytest.raises(ShapeError, match="1 stops and 2 start_exchanged flags"):
        tr.track_batch([masks], start_exchanged=[True, False])


def test_the_feet_terms_are_the_filters_term_of_each_estimate(walk_model, frontal, side):
    tr = _tracker(walk_model)
    r = tr.track(frontal.masks, torch.Generator().manual_seed(3), camera=frontal.camera, keep_observations=True)
    obs = r.observations
    got = tr.feet_terms(r, obs)
    sights = tr.sights_of(obs, frontal.camera)
    assert got.dtype == torch.float64 and got.shape == (r.n_frames,)
    for t in range(r.n_frames):  # one frame at a time, as the filter weighs a particle there
        want = tr._feet_log_likelihood(obs[t], frontal.camera, float(sights[t]), r.base[t][None],
                                       r.heading[t].reshape(1))[0]
        assert float(got[t]) == pytest.approx(float(want), abs=1e-9)
    assert (got < 0).sum() >= r.n_frames // 2
    # an untracked frame weighs nothing
    gone = dataclasses.replace(r, valid=torch.zeros_like(r.valid))
    assert bool((tr.feet_terms(gone, obs) == 0).all())
    # seen from the side, or with the term off, it is 0
    s = tr.track(side.masks, torch.Generator().manual_seed(3), camera=side.camera, keep_observations=True)
    assert bool((tr.feet_terms(s, s.observations) == 0).all())
    assert bool((_tracker(walk_model, feet_weight=0.0).feet_terms(r, obs) == 0).all())
    with pytest.raises(ShapeError, match="feet_terms: a track of 24 frames against 3 observations"):
        tr.feet_terms(r, obs[:3])


def _stand_in(costs):
    c = torch.tensor(costs, dtype=torch.float64)
    return SimpleNamespace(cost=c, n_frames=len(costs))


def test_the_legs_evidence_is_the_summed_log_likelihood_of_the_estimates():
    a, b = _stand_in([1.0, 2.0, math.nan, 4.0]), _stand_in([1.5, math.nan, 3.0, 3.0])
    feet = {id(a): torch.tensor([-1.0, -2.0, -3.0, -4.0], dtype=torch.float64),
            id(b): torch.tensor([0.0, -1.0, -1.0, -0.5], dtype=torch.float64)}
    tracker = SimpleNamespace(feet_terms=lambda r, obs: feet[id(r)])
    ea, eb = D.legs_evidence(tracker, a, b, [None] * 4, 0.5)
    # by hand, over frames 0 and 3 (both have a cost): Σ (−C / λ + F)
    assert ea == pytest.approx((-1.0 / 0.5 - 1.0) + (-4.0 / 0.5 - 4.0))
    assert eb == pytest.approx((-1.5 / 0.5 + 0.0) + (-3.0 / 0.5 - 0.5))
    none = _stand_in([math.nan] * 4)
    feet[id(none)] = torch.zeros(4, dtype=torch.float64)
    assert all(math.isnan(v) for v in D.legs_evidence(tracker, a, none, [None] * 4, 0.5))
    with pytest.raises(ShapeError, match="legs_evidence: tracks of 4 and 2 frames"):
        D.legs_evidence(tracker, a, _stand_in([1.0, 2.0]), [None] * 4, 0.5)
    for bad in (0.0, -1.0, math.nan, math.inf, True, "1"):
        with pytest.raises(ConfigError, match="temperature must be a positive number"):
            D.legs_evidence(tracker, a, b, [None] * 4, bad)


def _never(*args):
    pytest.fail("tracked again")


def test_the_legs_order_is_weighed_only_from_the_front_on_masks(walk_model, frontal, side, heldout_walk):
    tr = _tracker(walk_model)
    r = tr.track(side.masks, torch.Generator().manual_seed(4), camera=side.camera)
    c = D.choose_legs_order(tr, r, side.masks, None, _never)  # seen from the side: the depth mirror's rule
    assert c.result is r and c.kept == "first" and not c.tracked_again and c.records is None
    assert all(math.isnan(v) for v in c.evidence)
    f = tr.track(frontal.masks[:8], torch.Generator().manual_seed(4), camera=frontal.camera)
    assert D.choose_legs_order(tr, f, frontal.masks[:8], frontal.masks[:8], _never).result is f  # frames: the edges'
    off = _tracker(walk_model, feet_weight=0.0)
    g = off.track(frontal.masks[:8], torch.Generator().manual_seed(4), camera=frontal.camera)
    assert D.choose_legs_order(off, g, frontal.masks[:8], None, _never).result is g  # the feet term off
    weak = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:8], 0.0, 25)  # weak perspective
    w = tr.track(weak.masks, torch.Generator().manual_seed(4), camera=weak.camera)
    assert D.choose_legs_order(tr, w, weak.masks, None, _never).result is w
    empty = torch.zeros(4, *frontal.masks.shape[1:])
    blank = tr.track(empty, torch.Generator().manual_seed(4), camera=frontal.camera)
    assert D.choose_legs_order(tr, blank, empty, None, _never).result is blank  # nothing tracked


def test_choose_legs_order_keeps_the_track_the_evidence_favours(walk_model, frontal, monkeypatch):
    tr = _tracker(walk_model)
    masks, cam = frontal.masks, frontal.camera
    first = tr.track(masks, torch.Generator().manual_seed(5), camera=cam)
    calls = []

    def again(mirrored, exchanged):
        calls.append((mirrored, exchanged))
        return tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_mirrored=mirrored,
                        start_exchanged=exchanged), ["records"]

    c = D.choose_legs_order(tr, first, masks, None, again)
    assert calls == [(False, True)] and c.tracked_again
    other = tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_exchanged=True)
    want = D.legs_evidence(tr, first, other, tr.observations_of(first, masks), float(first.temperature))
    assert c.evidence == pytest.approx(want)
    assert c.kept == ("exchanged" if want[1] > want[0] else "first")
    # the choice itself, on given evidence
    for evidence, kept in (((1.0, 2.0), "exchanged"), ((2.0, 1.0), "first"), ((1.0, 1.0), "first"),
                           ((math.nan, math.nan), "first")):
        monkeypatch.setattr(D, "legs_evidence", lambda *a, e=evidence: e)
        calls.clear()
        c = D.choose_legs_order(tr, first, masks, None, again, mirrored=True)
        assert calls == [(True, True)] and c.kept == kept and c.seconds >= 0
        assert (c.result is first and c.records is None) if kept == "first" else (c.records == ["records"])
