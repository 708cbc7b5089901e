"""The depth mirror told by the frames' edges: in the particles' weights, a track started from the
mirror, the clip-level choice between the two (motionbase.track.depth_order)."""
from __future__ import annotations


import math
from types import SimpleNamespace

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
    with pytest.raises(ShapeError, match="1 start_mirrored flags, 2 frame sequences, 1 mirror_at frames, 1 checkpoints, 1 stops and 1 "
                                           "start_exchanged flags"):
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


#: stand-ins for the first track and the one tracked again (their cameras are all
#: choose_depth_order reads of them here)
def _stand_in(cost):
    return SimpleNamespace(camera=None, root=None, valid=torch.ones(6, dtype=torch.bool), n_frames=len(cost),
                           heading=torch.zeros(6, dtype=torch.float64), cost=torch.tensor(cost, dtype=torch.float64))


FIRST, AGAIN = _stand_in([5.0] * 6), _stand_in([6.0] * 6)
#: a stand-in for the frames (depth_order_of, which reads them, is replaced in these tests)
FRAMES = "frames"


def _stand_in_tracker(monkeypatch, model, turns):
    """A tracker whose six frames' observations, lines of sight (0) and mirror turns (``turns``)
    are stand-ins, and which has no run of frames to weigh."""
    tr = _tracker(model)
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 6)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: turns)
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: pytest.fail("no run to weigh"))
    return tr


def _tracking_again(calls, track, stops=None):
    """A ``track_again`` that records its calls in ``calls`` (and the ``stop`` it was given in
    ``stops``) and returns ``track``."""
    def track_again(mirrored, stop=None):
        calls.append(mirrored)
        if stops is not None:
            stops.append(stop)
        return track, ["records"]
    return track_again


def _order(margin, body=2.0):
    m = torch.tensor(margin, dtype=torch.float64)
    b = torch.full_like(m, body)
    return D.DepthOrder(b, b + m, m, 0.0)


@pytest.mark.parametrize("first, again, again_body, kept, tracked", [
    ([0.3] * 6, None, None, "first", False),            # the frames favour the track: kept, nothing tracked again
    ([-0.2] * 6, [0.25] * 6, 1.8, "mirrored", True),    # the mirror favoured, the mirror-started track clearly so,
                                                        # and nearer the edges than the first
    ([-0.2] * 6, [0.05] * 6, 1.8, "first", True),       # the mirror-started track not clearly favoured: the first kept
    ([-0.2] * 6, [0.25] * 6, 2.1, "first", True),       # clearly favoured over its own mirrors, but farther from
                                                        # the edges than the first track: the first kept
    ([-0.2] * 3, None, None, "first", False),           # too few frames to decide
])
def test_choose_depth_order(monkeypatch, walk_model, first, again, again_body, kept, tracked):
    orders = iter([_order(first)] + ([_order(again, again_body)] if again is not None else []))
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: next(orders))
    calls = []

    def track_again(mirrored, stop=None):
        calls.append(mirrored)
        assert stop == "stop back at"  # every mirror-started track is stopped once back at the first's reading
        return AGAIN, ["records"]

    monkeypatch.setattr(D, "back_at_the_first", lambda tracker, result, sights: "stop back at")
    tr = _tracker(walk_model)
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * len(first))
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(len(first), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: pytest.fail("no run to weigh"))
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, track_again)
    assert choice.kept == kept and (choice.mirrored is not None) == tracked and calls == ([True] if tracked else [])
    assert choice.result is (AGAIN if kept == "mirrored" else FIRST)
    assert choice.records == (["records"] if kept == "mirrored" else None)


@pytest.mark.parametrize("facing, frames, again, tracked, kept, decided_by", [
    ((2.8, 0.3), None, None, True, "mirrored", "travel"),      # faces away from its travel; the mirror-started faces it
    ((2.8, 2.9), None, None, True, "first", None),             # both face away: nothing decides
    ((0.2, None), None, None, False, "first", None),           # faces its travel: nothing tracked again
    ((1.5, 0.1), None, None, True, "mirrored", "travel"),      # 86° off: a walk seen at 45° on its mirror,
                                                               # which turns it by a quarter turn
    ((0.9, None), None, None, False, "first", None),           # 52° off: within AGAINST_TRAVEL
    ((1.5, 1.2), None, None, True, "first", None),             # both beyond it: nothing decides
    ((0.2, 2.8), FRAMES, [0.25] * 6, True, "first", "travel"),  # the edges want the mirror-started track, which
                                                               # faces away from the travel: the travel decides
    ((0.2, 0.3), FRAMES, [0.25] * 6, True, "mirrored", "edges"),  # both face the travel: the edges decide
])
def test_choose_depth_order_by_the_clips_travel(monkeypatch, walk_model, facing, frames, again, tracked, kept,
                                                decided_by):
    orders = iter([_order([-0.2] * 6)] + [_order(again, 1.8)] if frames is not None else [])
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: next(orders))
    travel = SimpleNamespace(heading=torch.tensor(0.5), sigma=torch.tensor(0.05), speed=torch.tensor(0.3))
    monkeypatch.setattr(D, "clip_travel", lambda tracker, result: travel)
    monkeypatch.setattr(D, "facing_off_travel",
                        lambda tracker, result, tv: (facing[0] if result is FIRST else facing[1]) if tv is travel else
                        pytest.fail("another travel"))
    monkeypatch.setattr(D, "back_at_the_first", lambda tracker, result, sights: ("stop back at", result))
    calls, stops = [], []
    # seen from the front: the mirror turns the body by a half turn (the costs' verdict is not asked)
    tr = _stand_in_tracker(monkeypatch, walk_model, torch.full((6,), math.pi, dtype=torch.float64))
    choice = D.choose_depth_order(tr, FIRST, None, frames, _tracking_again(calls, AGAIN, stops))
    assert calls == ([True] if tracked else []) and choice.tracked_again == tracked
    assert stops == [("stop back at", FIRST)] * len(calls)
    assert choice.kept == kept and choice.decided_by == decided_by and choice.travel is travel
    assert choice.result is (AGAIN if kept == "mirrored" else FIRST)
    assert (choice.first is None) == (frames is None)
    assert choice.facing_off_travel[0] == facing[0]
    assert (choice.facing_off_travel[1] == facing[1]) if tracked else math.isnan(choice.facing_off_travel[1])


@pytest.mark.parametrize("turn, frames, again_cost, travel_known, dists, tracked, kept, decided_by", [
    (0.2, None, [4.0] * 6, True, (0.04, 0.2), True, "mirrored", "costs"),  # from the side, the mirror-started track
                                                                           # (the first's other reading) costs less
    (0.2, None, [6.0] * 6, True, (0.04, 0.2), True, "first", None),   # ... costs more: the first kept
    (0.2, None, [4.0] * 6, True, (0.2, 0.04), True, "first", None),   # costs less, but went back to the first's reading
    (0.2, None, [4.0] * 6, True, (0.2, math.nan), True, "first", None),  # nothing to compare: the first kept
    (0.2, None, [4.0] * 6, False, None, False, "first", None),        # no travel (on the spot, weak perspective): nothing
    (1.5, None, [4.0] * 6, True, None, False, "first", None),         # seen 45° from side-on: the travel's views
    (0.2, FRAMES, [4.0] * 6, True, None, True, "first", None),        # frames: the edges decide, not the costs
])
def test_choose_depth_order_from_the_side_by_the_costs(monkeypatch, walk_model, turn, frames, again_cost, travel_known,
                                                       dists, tracked, kept, decided_by):
    again = _stand_in(again_cost)
    again.cost[2] = math.nan  # a frame without a cost on one track is left out of both sums
    first = _stand_in([5.0, 5.0, 100.0, 5.0, 5.0, 5.0])
    orders = iter([_order([-0.2] * 6), _order([0.05] * 6, 1.8)])  # with frames: the mirror-started not clearly favoured
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: next(orders))
    travel = SimpleNamespace(heading=torch.tensor(0.5), sigma=torch.tensor(0.05), speed=torch.tensor(0.3))
    monkeypatch.setattr(D, "clip_travel", lambda tracker, result: travel if travel_known else None)
    monkeypatch.setattr(D, "facing_off_travel", lambda tracker, result, tv: 0.1 if tv is not None else math.nan)
    monkeypatch.setattr(D, "mirror_distances", lambda tracker, a, b, sights, stop=None: dists if dists is not None
                        else pytest.fail("not asked where the costs do not decide"))
    monkeypatch.setattr(D, "back_at_the_first", lambda tracker, result, sights: ("stop back at", result))
    calls, stops = [], []
    tr = _stand_in_tracker(monkeypatch, walk_model, torch.tensor([turn] * 5 + [3.0], dtype=torch.float64))
    choice = D.choose_depth_order(tr, first, None, frames, _tracking_again(calls, again, stops))
    assert calls == ([True] if tracked else []) and choice.tracked_again == tracked
    # tracked again with a stop back at the first's reading, under every rule
    assert stops == [("stop back at", first)] * len(calls)
    assert choice.stopped_at is None  # (every stand-in ran to the end)
    assert choice.kept == kept and choice.decided_by == decided_by
    assert choice.result is (again if kept == "mirrored" else first)
    if tracked:
        assert choice.costs == pytest.approx((25.0, 5 * again_cost[0]))
    else:
        assert all(math.isnan(c) for c in choice.costs)
    if dists is not None:
        assert choice.mirror_distances == dists or math.isnan(dists[1])
    else:
        assert all(math.isnan(c) for c in choice.mirror_distances)


@pytest.mark.parametrize("rule", ["costs", "edges", "travel"])
def test_a_mirror_started_track_stopped_back_at_the_first_keeps_the_first(monkeypatch, walk_model, rule):
    """A second track that stopped early (back at the first's reading) keeps the first, its costs,
    distances and edges over the frames it ran, whatever they say: seen from the side on masks
    (cheaper), with frames (its edges clearly favoured), or facing the travel the first faces away from."""
    first = _stand_in([5.0] * 6)
    again = _stand_in([1.0] * 4)  # cheaper, but stopped after 4 frames
    again.valid, again.heading = again.valid[:4], again.heading[:4]
    travel = SimpleNamespace(heading=torch.tensor(0.5), sigma=torch.tensor(0.05), speed=torch.tensor(0.3))
    monkeypatch.setattr(D, "clip_travel", lambda tracker, result: travel)
    monkeypatch.setattr(D, "facing_off_travel",
                        lambda tracker, result, tv: 2.8 if rule == "travel" and result is first else 0.1)
    asked, scored = [], []
    monkeypatch.setattr(D, "mirror_distances", lambda tracker, a, b, sights, stop=None: asked.append(stop) or (0.1, 0.2))
    monkeypatch.setattr(D, "back_at_the_first", lambda tracker, result, sights: "stop")
    orders = iter([_order([-0.2] * 6), _order([0.25] * 4, 1.8)])  # the stopped track's edges clearly favoured

    def depth_order_of(model, result, masks, frames):
        scored.append(len(frames))
        return next(orders)

    monkeypatch.setattr(D, "depth_order_of", depth_order_of)
    # seen from the side (the costs' and the edges' cases), or from the front (the travel's)
    turn = math.pi if rule == "travel" else 0.2
    tr = _stand_in_tracker(monkeypatch, walk_model, torch.full((6,), turn, dtype=torch.float64))
    frames = FRAMES if rule == "edges" else None
    choice = D.choose_depth_order(tr, first, torch.zeros(6, 4, 4) if frames else None, frames,
                                  _tracking_again([], again))
    assert choice.tracked_again and choice.stopped_at == 4
    assert choice.kept == "first" and choice.result is first and choice.decided_by is None
    assert choice.costs == pytest.approx((20.0, 4.0))  # over the 4 frames both tracked
    assert asked == ([4] if rule == "costs" else [])
    if rule == "edges":  # the stopped track's edges over its 4 frames, no evidence after them
        assert scored == [6, 4] and choice.mirrored.margin.shape == (6,)
        assert torch.isnan(choice.mirrored.margin[4:]).all() and choice.mirrored.n_frames == 4
    else:
        assert choice.mirrored is None


def test_back_at_the_first_stops_after_frames_in_a_row_near_the_first(walk_model, shaded):
    """The stop counts the tracked frames in a row whose estimate is within ratio of the first's own
    against the first's mirror; the first track itself stops at the count, its mirror never."""
    tr = _tracker(walk_model)
    first = tr.track(shaded.masks[:12], torch.Generator().manual_seed(0), camera=shaded.camera)
    sights = torch.zeros(12, dtype=torch.float64)
    mirrored = tr.mirror_frames(first, torch.ones(12, dtype=torch.bool), sights)
    frames = [SimpleNamespace(frame=t, valid=bool(first.valid[t]), base=first.base[t], heading=first.heading[t])
              for t in range(12)]
    stop = D.back_at_the_first(tr, first, sights, frames=4)
    assert [stop(f) for f in frames[:5]] == [False, False, False, True, True]
    other = D.back_at_the_first(tr, first, sights, frames=1)
    flipped = [SimpleNamespace(frame=t, valid=True, base=mirrored.base[t], heading=mirrored.heading[t]) for t in range(12)]
    assert not any(other(f) for f in flipped)
    # a frame the first did not track neither counts nor breaks the run
    again = D.back_at_the_first(tr, first, sights, frames=2)
    assert not again(frames[0]) and not again(SimpleNamespace(frame=1, valid=False, base=None, heading=None))
    assert again(frames[2])
    for bad, match in (({"frames": 0}, "frames must be an int of at least 1"), ({"ratio": 0.0}, r"ratio must be in \(0, 1\]")):
        with pytest.raises(ConfigError, match=match):
            D.back_at_the_first(tr, first, sights, **bad)


def test_a_stopped_track_is_the_whole_tracks_first_frames(walk_model, shaded):
    tr = _tracker(walk_model)
    masks, cam = shaded.masks[:12], shaded.camera
    whole = tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_mirrored=True)
    seen = []
    part = tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_mirrored=True,
                    stop=lambda fr: seen.append(fr.frame) or fr.frame == 6)
    assert seen == list(range(7)) and part.n_frames == 7
    for k in ("base", "heading", "cost", "valid", "root"):
        assert _same(getattr(part, k), getattr(whole, k)[:7]), k
    # (the world path's ground is fitted over the frames tracked: the poses' height, and so the
    # root-relative joints' last bits, may differ)
    torch.testing.assert_close(part.joints, whole.joints[:7], atol=1e-12, rtol=0)
    never = tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_mirrored=True, stop=lambda fr: False)
    assert all(_same(getattr(never, k), getattr(whole, k)) for k in ("base", "heading", "cost"))
    # in a batch, the one that stops leaves it; the other is what it is alone; kept observations and
    # checkpoints end with the stopped track
    plain = tr.track(masks, torch.Generator().manual_seed(6), camera=cam)
    a, b = tr.track_batch([masks, masks], [torch.Generator().manual_seed(5), torch.Generator().manual_seed(6)],
                          [cam, cam], start_mirrored=[True, False], keep_observations=True, keep_checkpoints=True,
                          stop=[lambda fr: fr.frame == 4, None])
    assert a.n_frames == 5 and len(a.observations) == 5 and len(a.checkpoints) == 5 and b.n_frames == 12
    assert _same(a.base, whole.base[:5]) and all(_same(getattr(b, k), getattr(plain, k)) for k in ("base", "heading"))
    # from a checkpoint: the stop reads the frames tracked from there on, the numbers the whole track's
    kept = tr.track(masks, torch.Generator().manual_seed(5), camera=cam, start_mirrored=True, keep_checkpoints=True)
    asked = []
    resumed = tr.track(masks, None, camera=cam, resume=kept.checkpoint(3), stop=lambda fr: asked.append(fr.frame) or fr.frame == 8)
    assert asked == [3, 4, 5, 6, 7, 8] and resumed.n_frames == 9 and _same(resumed.base, whole.base[:9])
    with pytest.raises(ConfigError, match="sequence 0's stop must be None or a function of a TrackedFrame, got int"):
        tr.track(masks, stop=3)


def test_mirror_distances_of_a_track_and_its_own_mirror(walk_model, shaded):
    """A track against its own depth mirror (mirror_frames of every frame): 0 from its mirror, and
    from itself the mean joint distance between the two, as a loop over frames and joints gives it."""
    tr = _tracker(walk_model)
    res = tr.track(shaded.masks[:4], torch.Generator().manual_seed(2), camera=shaded.camera, keep_observations=True)
    sights = tr.sights_of(res.observations, res.camera)
    mirror = tr.mirror_frames(res, torch.ones(4, dtype=torch.bool), sights)
    to_mirror, to_itself = D.mirror_distances(tr, res, mirror, sights)
    assert to_mirror == pytest.approx(0.0, abs=1e-9)
    a, b = res.joints.double(), mirror.joints.double()
    want = sum(float((b[t, j] - a[t, j]).norm()) for t in range(4) for j in range(a.shape[1])) / (4 * a.shape[1])
    assert to_itself == pytest.approx(want, rel=1e-9) and to_itself > 0.02
    # over frames 1-2 only
    _, part = D.mirror_distances(tr, res, mirror, sights, 1, 3)
    want = sum(float((b[t, j] - a[t, j]).norm()) for t in (1, 2) for j in range(a.shape[1])) / (2 * a.shape[1])
    assert part == pytest.approx(want, rel=1e-9)
    assert all(math.isnan(v) for v in D.mirror_distances(tr, res, mirror, sights, 4))  # no frame in the span
    with pytest.raises(ShapeError, match="tracks of 4 and 3 frames"):
        D.mirror_distances(tr, res, SimpleNamespace(n_frames=3), sights)


@pytest.mark.parametrize("turns, seen, where", [
    # the side: the median of all six 3.0 (torch's lower median); without frames 2, 3: 0.1, 3.0, 3.0, 0.3 → 0.3
    ([0.1, 3.0, 3.0, 3.0, 3.0, 0.3], D.seen_from_the_side, slice(2, 4)),
    # the front: (lower) median 2.0 < π − 60° (2.094); without frames 0, 5: 3.0, 3.0, 2.0, 2.2 → 2.2
    ([0.1, 3.0, 3.0, 2.0, 2.2, 0.3], D.seen_from_the_front, [0, 5]),
])
def test_seen_from_the_side_or_the_front_by_the_median_mirror_turn_over_tracked_frames(monkeypatch, walk_model, turns,
                                                                                      seen, where):
    tr = _tracker(walk_model)
    turns = torch.tensor(turns, dtype=torch.float64)
    sights = torch.full((6,), 0.05, dtype=torch.float64)
    monkeypatch.setattr(tr, "mirror_turn", lambda result, s: turns if s is sights else pytest.fail("other sights"))
    track = _stand_in([1.0] * 6)
    assert not seen(tr, track, sights)
    track.valid[where] = False
    assert seen(tr, track, sights)
    assert not (D.seen_from_the_side(tr, track, sights) and D.seen_from_the_front(tr, track, sights))
    track.heading[:] = math.nan
    assert not seen(tr, track, sights)  # nothing tracked


def test_summed_costs_over_the_frames_where_both_have_one():
    import numpy as np

    a = _stand_in([1.0, 2.0, math.nan, 4.0, math.inf, 6.0])
    b = _stand_in([0.5, math.nan, 3.0, 4.5, 1.0, 2.0])
    ca, cb = a.cost.numpy(), b.cost.numpy()
    both = np.isfinite(ca) & np.isfinite(cb)
    assert D.summed_costs(a, b) == pytest.approx((ca[both].sum(), cb[both].sum()))
    later = both & (np.arange(6) >= 3)  # from frame 3 on
    assert D.summed_costs(a, b, 3) == pytest.approx((ca[later].sum(), cb[later].sum()))
    nothing = _stand_in([math.nan] * 6)
    assert all(math.isnan(v) for v in D.summed_costs(a, nothing))
    with pytest.raises(ShapeError, match="tracks of 6 and 3 frames"):
        D.summed_costs(a, SimpleNamespace(cost=torch.ones(3)))


def _path(T=40, speed=0.25, direction=0.7, noise=0.01, seed=0):
    """A root walking at ``speed`` m/s towards ``direction`` (as a body heading: atan2(v_X, −v_Z))
    at 25 fps, with noise; facing its travel."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T, dtype=torch.float64) / 25.0
    v = torch.tensor([math.sin(direction), 0.0, -math.cos(direction)], dtype=torch.float64) * speed
    root = torch.tensor([0.0, 0.9, 5.0], dtype=torch.float64) + t[:, None] * v
    root = root + noise * torch.randn(T, 3, generator=g, dtype=torch.float64)
    return SimpleNamespace(root=root, valid=torch.ones(T, dtype=torch.bool), root_measured=torch.ones(T, dtype=torch.bool),
                           heading=torch.full((T,), direction, dtype=torch.float64),
                           camera=SimpleNamespace(perspective=True))


def test_clip_travel_fits_every_measured_root_of_the_clip(walk_model):
    from motionbase.track.trajectory import travel_direction

    tr = _tracker(walk_model)
    assert tr.uses_travel and walk_model.locomotion.travels
    r = _path()
    r.root_measured[10:15] = False
    r.valid[30] = False
    r.root[10:15] = 99.0  # not measured: not read
    r.root[30] = -99.0    # not tracked: not read
    tv = D.clip_travel(tr, r)
    keep = torch.ones(40, dtype=torch.bool)
    keep[10:15] = False
    keep[30] = False
    ref = travel_direction(torch.arange(40, dtype=torch.float64)[keep] / 25.0, r.root[keep], 5, 0.0, math.radians(15.0))
    assert float(tv.heading) == pytest.approx(float(ref.heading)) and float(tv.sigma) == pytest.approx(float(ref.sigma))
    assert float(tv.heading) == pytest.approx(0.7, abs=0.05) and float(tv.speed) == pytest.approx(0.25, abs=0.02)
    # slower than the filter's 0.4 m/s: the clip's direction is still read
    assert float(tv.speed) < tr.settings.travel_min_speed
    # silent: too uncertain, too few roots, no root, or a tracker that does not use the travel
    assert D.clip_travel(tr, _path(speed=0.0, noise=0.05)) is None
    # on the spot under weak perspective: the depth fixed, the image's X noise alone; the direction's
    # standard error is 0 there (v_Z = σ_Z = 0), the speed is not significant
    spot = _path(speed=0.0, noise=0.01)
    spot.root[:, 2] = 5.0
    assert D.clip_travel(tr, spot) is None
    across = _path(speed=0.3, direction=math.pi / 2, noise=0.01)  # walking across it: read
    across.root[:, 2] = 5.0
    assert float(D.clip_travel(tr, across).heading) == pytest.approx(math.pi / 2, abs=1e-9)
    few = _path()
    few.root_measured[12:] = False  # less than half the filter's travel window (1 s): 12 of 25 frames
    assert tr.travel_frames == 25 and D.clip_travel(tr, few) is None
    few.root_measured[12] = True  # 13, a run crossing the frame: read
    assert D.clip_travel(tr, few) is not None
    weak = _path()
    weak.camera = SimpleNamespace(perspective=False)  # a weak-perspective camera measures no depth
    assert D.clip_travel(tr, weak) is None
    assert D.clip_travel(tr, SimpleNamespace(root=None, camera=None)) is None
    assert D.clip_travel(_tracker(walk_model, travel=False), _path()) is None


def test_facing_off_travel_is_the_median_wrapped_difference(walk_model):
    import numpy as np

    tr = _tracker(walk_model)
    r = _path()
    g = torch.Generator().manual_seed(1)
    r.heading = (torch.rand(40, generator=g, dtype=torch.float64) * 4 - 2) * math.pi  # any headings, unwrapped
    r.valid[5] = False
    r.heading[6] = math.nan
    travel = SimpleNamespace(heading=torch.tensor(2.9, dtype=torch.float64))
    off = walk_model.locomotion.offset
    h = r.heading.numpy()[[k for k in range(40) if k not in (5, 6)]]
    d = np.angle(np.exp(1j * (h - 2.9 - off)))  # numpy's wrap, for reference
    # (torch's median of an even count is the lower of the two middle values)
    assert D.facing_off_travel(tr, r, travel) == pytest.approx(float(np.sort(np.abs(d))[(len(d) - 1) // 2]), abs=1e-9)
    assert math.isnan(D.facing_off_travel(tr, r, None))
    r.valid[:] = False
    assert math.isnan(D.facing_off_travel(tr, r, travel))


def test_fits_the_edges_better_sums_the_frames_where_both_give_evidence():
    nan = math.nan
    a = D.DepthOrder(torch.tensor([1.0, nan, 2.0, 9.0], dtype=torch.float64), torch.zeros(4), torch.zeros(4), 0.0)
    b = D.DepthOrder(torch.tensor([1.5, 0.1, 1.6, nan], dtype=torch.float64), torch.zeros(4), torch.zeros(4), 0.0)
    # frames 0 and 2 only: a 3.0, b 3.1 (a loop over the frames, for reference)
    sa = sum(x for x, y in zip(a.body.tolist(), b.body.tolist()) if not math.isnan(x) and not math.isnan(y))
    sb = sum(y for x, y in zip(a.body.tolist(), b.body.tolist()) if not math.isnan(x) and not math.isnan(y))
    assert (sa, sb) == pytest.approx((3.0, 3.1))
    assert D.fits_the_edges_better(a, b) and not D.fits_the_edges_better(b, a)
    assert not D.fits_the_edges_better(a, a)  # equal is not better
    none = D.DepthOrder(torch.full((4,), nan, dtype=torch.float64), torch.zeros(4), torch.zeros(4), 0.0)
    assert not D.fits_the_edges_better(a, none) and not D.fits_the_edges_better(none, a)
    short = D.DepthOrder(torch.zeros(3, dtype=torch.float64), torch.zeros(3), torch.zeros(3), 0.0)
    assert D.edge_distances(a, b) == pytest.approx((1.5, 1.55))
    assert all(math.isnan(v) for v in D.edge_distances(a, none))
    with pytest.raises(ShapeError, match=r"edge_distances: tracks of \(3,\) and \(4,\) frames"):
        D.fits_the_edges_better(short, a)


def _segments_brute_force(margin, gain, min_frames, allowed=None, per_frame=0.0, accept=None):
    """mirror_segments by exhaustive search: every run [a, b) of allowed frames tried, the most
    negative sum of margin + per_frame over its frames with evidence kept (ties: the earliest
    start, then the shortest run) and extended over the neighbouring frames of negative margin,
    its margins negated, again."""
    m = [0.0 if math.isnan(v) else v for v in margin]
    ev = [not math.isnan(v) for v in margin]
    ok = list(allowed or [True] * len(m))
    runs = []
    while True:
        best = (0.0, 0, 0)
        for a in range(len(m)):
            for b in range(a + 1, len(m) + 1):
                if not all(ok[a:b]):
                    continue
                s = sum(m[k] + per_frame for k in range(a, b) if ev[k])
                if s < best[0] - 1e-12:
                    best = (s, a, b)
        s, a, b = best
        if not s <= -gain or sum(ev[a:b]) < min_frames:
            return runs
        while a > 0 and ok[a - 1] and ev[a - 1] and m[a - 1] < 0:
            a -= 1
        while b < len(m) and ok[b] and ev[b] and m[b] < 0:
            b += 1
        if accept is not None and not accept(a, b):
            ok[a:b] = [False] * (b - a)
            continue
        runs.append((a, b))
        m[a:b] = [-v for v in m[a:b]]


def test_mirror_segments_equals_an_exhaustive_search():
    g = torch.Generator().manual_seed(0)
    for trial in range(60):
        T = int(torch.randint(1, 40, (1,), generator=g))
        m = (torch.randn(T, generator=g, dtype=torch.float64) * 0.4 - 0.1 * (trial % 3)).tolist()
        for t in torch.randint(0, T, (T // 5,), generator=g).tolist():
            m[t] = math.nan
        m = [round(v, 3) if not math.isnan(v) else v for v in m]
        mt = torch.tensor(m, dtype=torch.float64)
        assert D.mirror_segments(mt, 1.0, 3, per_frame=0.0) == _segments_brute_force(m, 1.0, 3), m
        allowed = (torch.rand(T, generator=g) > 0.15).tolist()
        got = D.mirror_segments(mt, 1.0, 3, torch.tensor(allowed), per_frame=0.2)
        assert got == _segments_brute_force(m, 1.0, 3, allowed, 0.2), (m, allowed)
        refuse = lambda a, b: (a + b) % 3 != 0  # noqa: E731
        got = D.mirror_segments(mt, 1.0, 3, torch.tensor(allowed), per_frame=0.2, accept=refuse)
        assert got == _segments_brute_force(m, 1.0, 3, allowed, 0.2, refuse), (m, allowed)
    # the reduced eval's and the demo's cases: a flip's run taken (16_32 at 90° walking through),
    # a correct track's runs of noise not (−2.0 px over 8 frames, −3.8 px over 18: demo seed 5)
    flip = [0.1] * 29 + [0.1, -0.4, -0.8, -0.6, -0.6, -0.6, -0.5, -0.4, -0.2, -0.04, -0.4]
    assert D.mirror_segments(torch.tensor(flip)) == [(30, 40)]
    noise = [0.3] * 18 + [-0.3, -0.2, -0.2, -0.0, -0.3, -0.5, -0.4, -0.1] + [0.3] * 14
    assert D.mirror_segments(torch.tensor(noise)) == []
    long_noise = [0.3] * 27 + [-0.41, -0.45, 0.08, -0.0, -0.13, -0.14, 0.09, -0.22, 0.11, -0.26, -0.06, -0.28, -0.25,
                               -0.2, -0.47, -0.25, -0.28] + [0.3] * 10
    assert D.mirror_segments(torch.tensor(long_noise)) == []
    assert D.mirror_segments(torch.tensor(long_noise), per_frame=0.0, gain=3.0) != []  # (the sum alone would)
    # too few frames with evidence in the run
    assert D.mirror_segments(torch.tensor([-2.0, math.nan, math.nan, -2.0, 0.5])) == []
    with pytest.raises(ConfigError, match="gain must be a positive"):
        D.mirror_segments(torch.tensor([0.0]), 0.0)
    with pytest.raises(ConfigError, match="min_frames must be an int"):
        D.mirror_segments(torch.tensor([0.0]), 1.0, 0)
    # a refused run is not taken and no later run holds its frames; the next one is
    two = [0.2] * 5 + [-1.0] * 6 + [0.6] * 5 + [-0.8] * 6
    assert D.mirror_segments(torch.tensor(two)) == [(5, 11), (16, 22)]
    asked = []
    got = D.mirror_segments(torch.tensor(two), accept=lambda a, b: asked.append((a, b)) or a != 5)
    assert got == [(16, 22)] and asked == [(5, 11), (16, 22)]
    with pytest.raises(ConfigError, match="per_frame must be a non-negative"):
        D.mirror_segments(torch.tensor([0.0]), per_frame=-0.1)
    with pytest.raises(ShapeError, match=r"margin must be a \(T,\) tensor, got \(2, 2\)"):
        D.mirror_segments(torch.zeros(2, 2))
    with pytest.raises(ShapeError, match="2 margins and 3 allowed flags"):
        D.mirror_segments(torch.tensor([0.0, 0.0]), allowed=torch.ones(3, dtype=torch.bool))


def test_mirror_costs_are_the_silhouette_costs_of_the_estimates_and_their_mirrors(walk_model, shaded):
    tr = _tracker(walk_model)
    res = tr.track(shaded.masks[:5], torch.Generator().manual_seed(0), camera=shaded.camera)
    obs = [tr.observe(m) for m in shaded.masks[:5]]
    est, mir = tr.mirror_costs(res, obs)
    mirrored = tr.mirror_frames(res, torch.ones(5, dtype=torch.bool))
    for t in range(5):
        q = tr.observe(shaded.masks[t]).query  # weak perspective: no place, the line of sight 0
        want = tr.likelihood.cost(torch.stack([res.base[t], mirrored.base[t]]),
                                  torch.stack([res.heading[t], mirrored.heading[t]]), q)
        assert float(est[t]) == pytest.approx(float(want[0])) and float(mir[t]) == pytest.approx(float(want[1]))
    # the tracked estimate's own cost is the one the filter gave it
    torch.testing.assert_close(est, res.cost.double(), atol=1e-4, rtol=1e-4)
    with pytest.raises(ShapeError, match="a track of 5 frames against 4 observations"):
        tr.mirror_costs(res, obs[:4])


def test_mirror_turn_is_how_far_the_depth_mirror_turns_the_body(walk_model, shaded):
    """|π − 2 (h + α)| wrapped: 0 from the side, π from the front, what mirror_frames' heading turns."""
    tr = _tracker(walk_model)
    res = tr.track(shaded.masks[:4], torch.Generator().manual_seed(0), camera=shaded.camera)
    turn = tr.mirror_turn(res)
    out = tr.mirror_frames(res, torch.ones(4, dtype=torch.bool))
    d = torch.remainder(out.heading.double() - res.heading.double() + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(turn, d.abs(), atol=1e-5, rtol=0)
    assert bool((turn < math.radians(30)).all())  # the demo's side view
    from dataclasses import replace as dc_replace

    front = dc_replace(res, heading=torch.zeros(4, dtype=res.heading.dtype))
    torch.testing.assert_close(tr.mirror_turn(front), torch.full((4,), math.pi, dtype=torch.float64))


def test_choose_depth_order_mirrors_a_run_the_edges_say_flipped(monkeypatch, walk_model):
    """A track that changed branch mid-clip: its run of negative margins takes the depth mirrors
    (Tracker.mirror_frames), without tracking again where the clip's mean margin is positive."""
    first = [0.4] * 20 + [-0.5] * 10
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: _order(first))
    tr = _tracker(walk_model)
    taken = []
    monkeypatch.setattr(tr, "mirror_frames", lambda result, take, sights: taken.append(take) or "mirrored frames")
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    turn = torch.zeros(30, dtype=torch.float64)  # seen from the side: the mirror turns the body by 0
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: turn)
    est, mir = torch.full((30,), 8.0, dtype=torch.float64), torch.full((30,), 7.5, dtype=torch.float64)
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: (est, mir))
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, lambda m: pytest.fail("tracked again"))
    assert choice.kept == "first" and choice.segments == ((20, 30),) and choice.frames_mirrored == 10
    assert choice.result == "mirrored frames"
    torch.testing.assert_close(taken[0], torch.arange(30) >= 20)
    # runs that overlap: the second would turn the first's frames 8-13 back; weighed against what
    # they are now (mirrors), not against the estimates
    over = [1.5] * 10 + [-3.0] * 5 + [1.0] * 6 + [-3.0] * 5 + [1.5] * 10  # (the clip's mean margin positive)
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: _order(over))
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 36)
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(36, dtype=torch.float64))
    e36, m36 = torch.full((36,), 8.0, dtype=torch.float64), torch.full((36,), 7.5, dtype=torch.float64)
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: (e36, m36))
    assert D.mirror_segments(torch.tensor(over)) == [(10, 26), (15, 21)]
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, lambda m: pytest.fail("tracked again"))
    assert choice.segments == ((10, 26),) and choice.frames_mirrored == 16  # turning 15-20 back fits worse
    m36[15:21] = 8.5  # the mirrors of 15-20 fit the silhouettes worse: turned back
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, lambda m: pytest.fail("tracked again"))
    assert choice.segments == ((10, 15), (21, 26)) and choice.frames_mirrored == 10
    k = torch.arange(36)
    torch.testing.assert_close(taken[-1], ((k >= 10) & (k < 15)) | ((k >= 21) & (k < 26)))
    monkeypatch.setattr(D, "depth_order_of", lambda *a, **k: _order(first))
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: turn)
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: (est, mir))
    # mirrors that fit the silhouettes worse over the run are not taken
    mir[20:30] = 8.5
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, lambda m: pytest.fail("tracked again"))
    assert choice.segments == () and choice.result is FIRST
    mir[20:30] = 7.5
    # seen from the front on frames 24-26 the run stops before them (what is left does not earn it)
    turn[24:27] = math.pi
    choice = D.choose_depth_order(tr, FIRST, None, FRAMES, lambda m: pytest.fail("tracked again"))
    assert choice.segments == () and choice.result is FIRST and choice.frames_mirrored == 0


def test_mirror_frames_takes_each_frames_depth_mirror(walk_model, shaded):
    from motionbase.eval.metrics import EVAL_JOINTS, depth_mirror, left_right_swap

    tr = _tracker(walk_model)
    res = tr.track(shaded.masks, torch.Generator().manual_seed(0), camera=shaded.camera, frames=shaded.frames)
    take = torch.zeros(16, dtype=torch.bool)
    take[4:9] = True
    out = tr.mirror_frames(res, take)
    keep = ~take
    for name in ("base", "heading", "joints", "root"):
        torch.testing.assert_close(getattr(out, name)[keep], getattr(res, name)[keep])
    torch.testing.assert_close(out.base[take], walk_model.base_mirror()(res.base[take]))
    # weak perspective: α = 0, h' = π − h, on the branch nearest the estimate's
    d = out.heading[take] - res.heading[take]
    assert bool((d.abs() <= math.pi + 1e-6).all())
    torch.testing.assert_close(torch.remainder(out.heading[take] + res.heading[take] - math.pi + 1, 2 * math.pi) - 1,
                               torch.zeros(5, dtype=out.heading.dtype), atol=1e-5, rtol=0)
    # the mirrored body is the estimate's reflection with left and right exchanged, to within the
    # projection of the exchange onto a base space trained without mirrors (residual 0.5 here)
    idx = walk_model.skeleton.joint_index(EVAL_JOINTS)
    want = depth_mirror(res.joints[take][:, idx], left_right_swap(EVAL_JOINTS))
    err = float((out.joints[take][:, idx] - want).norm(dim=-1).mean())
    assert err < 0.06 and err < 0.85 * float((res.joints[take][:, idx] - want).norm(dim=-1).mean())
    # the mirrored frames keep no other reading (the readings' decoding leaves them); the others theirs
    for name in ("alt_base", "alt_heading", "alt_joints", "reading_prob", "reading_evidence"):
        assert bool(getattr(out, name)[take].isnan().all()), name
        torch.testing.assert_close(getattr(out, name)[keep], getattr(res, name)[keep], equal_nan=True)
    assert bool(torch.isfinite(res.alt_base[take]).any())  # (there was one to drop)
    assert torch.equal(tr.decode_readings(out).base[take], out.base[take])
    assert tr.mirror_frames(res, torch.zeros(16, dtype=torch.bool)) is res
    # a pinhole camera: across the line of sight to each frame's root, π − h − 2α
    from dataclasses import replace as dc_replace

    from motionbase.render.camera import ImageCamera

    cam = ImageCamera.for_input(shaded.camera.image_size)
    pin = dc_replace(res, camera=cam)
    assert pin.camera.perspective
    off = torch.roll(torch.as_tensor(shaded.masks), 70, dims=-1)  # the person off the optical axis
    sights = tr.sights_of([tr.observe(m) for m in off], cam)
    # α = atan((u − c_x) / f) of each silhouette's box centre, by hand
    for t in (0, 9):
        ys, xs = torch.nonzero(off[t] != 0, as_tuple=True)
        u = 0.5 * (float(xs.min()) + float(xs.max()))
        assert float(sights[t]) == pytest.approx(math.atan((u - cam.principal_point[0]) / cam.focal), abs=1e-9)
    assert float(sights.abs().min()) > 0.2
    outp = tr.mirror_frames(pin, take, sights)
    want_h = math.pi - res.heading[take].double() - 2 * sights[take]
    torch.testing.assert_close(torch.remainder(outp.heading[take].double() - want_h + 1, 2 * math.pi) - 1,
                               torch.zeros(5, dtype=torch.float64), atol=1e-5, rtol=0)
    torch.testing.assert_close(outp.mirrored, take) and torch.testing.assert_close(outp.mirrored_sights, sights)
    with pytest.raises(ShapeError, match=r"sights must be a \(16,\) tensor, got \(3,\)"):
        tr.mirror_frames(pin, take, sights[:3])
    with pytest.raises(ShapeError, match=r"take must be a \(16,\) bool tensor, got \(15,\)"):
        tr.mirror_frames(res, torch.zeros(15, dtype=torch.bool))
    with pytest.raises(ShapeError, match="got list"):
        tr.mirror_frames(res, [True] * 16)


# ------------------------------------------------------------------ branch re-tracks (mirror_at)


def test_mirrored_state_turns_every_particle_and_estimate(walk_model, shaded):
    tr = _tracker(walk_model)
    state = tr.initial_state()
    assert tr.mirrored_state(state) is state  # no filter yet: as it is
    g = torch.Generator().manual_seed(2)
    for t in range(4):
        state, _ = tr.step(state, tr.observe(shaded.masks[t]), g, shaded.camera)
    out = tr.mirrored_state(state, sight=0.2)
    bm = walk_model.base_mirror()
    f, m = state.filter, out.filter
    for name in ("x_prev", "x_prev2", "est_prev", "est_prev2"):
        torch.testing.assert_close(getattr(m, name), bm(getattr(f, name)))
    # h' = π − h − 2α, wrapped
    want = torch.remainder(math.pi - f.heading.double() - 0.4 + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(m.heading.double(), want, atol=1e-5, rtol=0)
    for name in ("log_weights", "M", "P"):  # the weights and the learnt dynamics as they were
        assert torch.equal(getattr(m, name), getattr(f, name))
    torch.testing.assert_close(out.x, bm(state.x))
    torch.testing.assert_close(out.x_prev, bm(state.x_prev))
    assert math.remainder(float(out.heading) - (math.pi - float(state.heading) - 0.4), 2 * math.pi) == pytest.approx(0, abs=1e-5)
    assert (out.frame, out.level, out.temperature, out.inits) == (state.frame, state.level, state.temperature, state.inits)


def test_mirror_at_tracks_the_same_up_to_the_frame_then_from_its_mirror(walk_model, shaded):
    """track(mirror_at=a) against a loop of step(): frames before a the same bit for bit, and at a
    the step from the mirrored state."""
    tr = _tracker(walk_model)
    a = 6
    got = tr.track(shaded.masks[:10], torch.Generator().manual_seed(4), camera=shaded.camera, mirror_at=a)
    plain = tr.track(shaded.masks[:10], torch.Generator().manual_seed(4), camera=shaded.camera)
    assert torch.equal(got.base[:a], plain.base[:a]) and torch.equal(got.heading[:a], plain.heading[:a])
    assert not torch.equal(got.base[a:], plain.base[a:])
    g = torch.Generator().manual_seed(4)
    state, bases = tr.initial_state(), []
    for t in range(10):
        obs = tr.observe(shaded.masks[t])
        if t == a:
            state = tr.mirrored_state(state, tr.line_of_sight(obs, shaded.camera))
        state, fr = tr.step(state, obs, g, shaded.camera)
        bases.append(fr.base)
    torch.testing.assert_close(got.base, torch.stack(bases), atol=0, rtol=0)
    # two turns; a turn before the first frame (no filter yet) leaves the track as it is
    two = tr.track(shaded.masks[:10], torch.Generator().manual_seed(4), camera=shaded.camera, mirror_at=(a, 8))
    assert torch.equal(two.base[:8], got.base[:8]) and not torch.equal(two.base[8:], got.base[8:])
    zero = tr.track(shaded.masks[:10], torch.Generator().manual_seed(4), camera=shaded.camera, mirror_at=0)
    assert torch.equal(zero.base, plain.base)
    import numpy as np  # (a numpy index is a frame index too)

    again = tr.track(shaded.masks[:10], torch.Generator().manual_seed(4), camera=shaded.camera, mirror_at=[np.int64(a)])
    assert torch.equal(again.base, got.base)


@pytest.mark.parametrize("bad", [-1, 10, 2.5, True, (3, 11), "3"])
def test_mirror_at_outside_the_sequence_is_refused(walk_model, shaded, bad):
    tr = _tracker(walk_model)
    with pytest.raises(ConfigError, match=r"sequence 0's mirror_at must be None, a frame index in \[0, 10\)"):
        tr.track(shaded.masks[:10], mirror_at=bad)
    with pytest.raises(ShapeError, match="2 mirror_at frames"):
        tr.track_batch([shaded.masks[:10]], mirror_at=[None, None])


def _same(a, b) -> bool:
    """Equal bit for bit, NaN where NaN (blank frames' costs, frames without another reading)."""
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and bool(((a == b) | (torch.isnan(a) & torch.isnan(b))).all())


_FIELDS = ("base", "heading", "joints", "cost", "best_cost", "ess", "valid", "reinit", "root", "alt_base",
           "reading_prob", "reading_evidence")


def test_resume_from_a_checkpoint_equals_the_track_from_its_start(walk_model, shaded):
    """track(resume=checkpoint(a), mirror_at=a) gives, bit for bit, the track with mirror_at=a from
    frame 0, tracking only the frames from a on; resumed tracks keep checkpoints of their whole clip."""
    tr = _tracker(walk_model)
    masks, frames, cam = shaded.masks[:12], shaded.frames[:12], shaded.camera
    first = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, keep_checkpoints=True,
                     keep_observations=True)
    cps = first.checkpoints
    assert len(cps) == 12 and len(cps.states) == len(cps.generator_states) == 13 and len(cps.observations) == 12
    assert [s.frame for s in cps.states] == list(range(13)) and cps.camera is first.camera
    plain = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames)
    assert plain.checkpoints is None and all(_same(getattr(plain, k), getattr(first, k)) for k in _FIELDS)
    for a in (1, 5, 11):
        whole = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, mirror_at=a,
                         keep_observations=True)
        seen = []
        got = tr.track(masks, torch.Generator().manual_seed(99), camera=cam, frames=frames, mirror_at=a,
                       resume=first.checkpoint(a), keep_observations=True, keep_checkpoints=True,
                       on_frame=lambda t, rec: seen.append(t))
        assert seen == list(range(a, 12))  # only the frames tracked here
        for k in _FIELDS:
            assert _same(getattr(got, k), getattr(whole, k)), (a, k)
        assert [o.bbox for o in got.observations] == [o.bbox for o in whole.observations]
        assert len(got.checkpoints) == 12 and got.checkpoints.states[:a] == cps.states[:a]
        # a resumed track's own checkpoints: its earlier turn is in the history from there on
        if a == 5:
            nested = tr.track(masks, None, camera=cam, frames=frames, mirror_at=8, resume=got.checkpoint(8))
            both = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, mirror_at=(5, 8))
            assert all(_same(getattr(nested, k), getattr(both, k)) for k in _FIELDS)
    # the last checkpoint: nothing left to track, the earlier track as it was (its seconds too)
    end = tr.track(masks, None, camera=cam, frames=frames, resume=first.checkpoint(12), keep_checkpoints=True)
    assert all(_same(getattr(end, k), getattr(first, k)) for k in _FIELDS)
    assert cps.seconds == first.seconds > 0 and end.seconds == pytest.approx(first.seconds, abs=0.01)  # (+ an empty loop)
    assert end.checkpoints.seconds == end.seconds
    # a resumed track's seconds: its own loop and the earlier track's for the frames before, pro rata
    half = tr.track(masks, None, camera=cam, frames=frames, resume=first.checkpoint(6))
    assert half.seconds > first.seconds * 6 / 12
    # without observations kept in the checkpoints, the frames before it are observed again
    bare = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, keep_checkpoints=True)
    again = tr.track(masks, None, camera=cam, frames=frames, resume=bare.checkpoint(4), keep_observations=True)
    assert [o.bbox for o in again.observations] == [o.bbox for o in first.observations]


def test_a_try_stopped_after_its_run_and_tracked_on_from_there_equals_it_tracked_whole(walk_model, shaded):
    """What branch_tracks does with a try that holds the other reading: tracked through the run
    (stopped there, D._through), then on from its own checkpoint; the same track bit for bit, and
    the records of the two calls those of the whole."""
    tr = _tracker(walk_model)
    masks, frames, cam = shaded.masks[:12], shaded.frames[:12], shaded.camera
    kept = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, keep_checkpoints=True,
                    keep_observations=True)
    whole_records, part_records = [], []
    whole = tr.track(masks, None, camera=cam, frames=frames, mirror_at=4, resume=kept.checkpoint(4),
                     keep_checkpoints=True, keep_observations=True, on_frame=lambda t, r: whole_records.append(r))
    part = tr.track(masks, None, camera=cam, frames=frames, mirror_at=4, resume=kept.checkpoint(4),
                    keep_checkpoints=True, keep_observations=True, stop=D._through(8),
                    on_frame=lambda t, r: part_records.append(r))
    assert part.n_frames == 8
    on = tr.track(masks, None, camera=cam, frames=frames, mirror_at=4, resume=part.checkpoint(8),
                  keep_checkpoints=True, keep_observations=True, on_frame=lambda t, r: part_records.append(r))
    for k in _FIELDS:
        assert _same(getattr(on, k), getattr(whole, k)), k
    def same_record(a, b):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k]
                                            for k in a)

    assert len(part_records) == len(whole_records) == 8  # frames 4 … 11, once each
    assert all(same_record(a, b) for a, b in zip(part_records, whole_records))


def test_a_resumed_sequence_in_a_batch_equals_it_alone(walk_model, shaded):
    tr = _tracker(walk_model)
    masks, cam = shaded.masks[:10], shaded.camera
    first = tr.track(masks, torch.Generator().manual_seed(1), camera=cam, keep_checkpoints=True)
    alone = tr.track(masks, None, camera=cam, mirror_at=6, resume=first.checkpoint(6))
    fresh = tr.track(masks[:7], torch.Generator().manual_seed(2), camera=cam)
    got = tr.track_batch([masks, masks[:7]], [torch.Generator(), torch.Generator().manual_seed(2)], [cam, cam],
                         mirror_at=[6, None], resume=[first.checkpoint(6), None])
    assert all(_same(getattr(got[0], k), getattr(alone, k)) for k in _FIELDS)
    assert all(_same(getattr(got[1], k), getattr(fresh, k)) for k in _FIELDS)


def test_bad_checkpoints_are_refused(walk_model, shaded):
    tr = _tracker(walk_model)
    masks = shaded.masks[:6]
    plain = tr.track(masks, torch.Generator().manual_seed(1), camera=shaded.camera)
    with pytest.raises(ConfigError, match="kept no checkpoints: track it with keep_checkpoints=True"):
        plain.checkpoint(2)
    kept = tr.track(masks, torch.Generator().manual_seed(1), camera=shaded.camera, keep_checkpoints=True)
    for bad in (-1, 7, 2.0, True, "2"):
        with pytest.raises(ConfigError, match=r"checkpoint: frame must be an index in \[0, 6\]"):
            kept.checkpoint(bad)
    with pytest.raises(ConfigError, match="sequence 0's resume must be None or a TrackCheckpoint"):
        tr.track(masks, resume=3)
    with pytest.raises(ShapeError, match="sequence 0 has 5 frames but its checkpoint is of a track of 6"):
        tr.track(masks[:5], resume=kept.checkpoint(2))
    with pytest.raises(ShapeError, match="2 checkpoints, 1 stops and 1 start_exchanged flags"):
        tr.track_batch([masks], resume=[None, None])


def test_depth_order_of_a_resumed_track_takes_the_kept_tracks_scores_before_the_checkpoint(monkeypatch, walk_model,
                                                                                          shaded):
    """like=(kept, its order): the frames a resumed track shares with the kept track are not scored
    again, and the order equals the one scored frame by frame."""
    tr = _tracker(walk_model)
    masks, frames, cam = shaded.masks[:12], shaded.frames[:12], shaded.camera
    kept = tr.track(masks, torch.Generator().manual_seed(3), camera=cam, frames=frames, keep_checkpoints=True)
    again = tr.track(masks, None, camera=cam, frames=frames, mirror_at=7, resume=kept.checkpoint(7))
    order = D.depth_order_of(walk_model, kept, masks, frames)
    scored = []
    evidence = D.depth_order_evidence
    monkeypatch.setattr(D, "depth_order_evidence", lambda *a, **k: scored.append(1) or evidence(*a, **k))
    fresh = D.depth_order_of(walk_model, again, masks, frames)
    n_fresh = len(scored)
    reused = D.depth_order_of(walk_model, again, masks, frames, like=(kept, order))
    assert n_fresh == 12 and len(scored) - n_fresh == 5  # frames 7 … 11
    for k in ("body", "mirror", "margin"):
        assert _same(getattr(reused, k), getattr(fresh, k)), k
    # a track that shares no frame (another seed) is scored whole; one of another length is refused
    other = tr.track(masks, torch.Generator().manual_seed(4), camera=cam, frames=frames)
    scored.clear()
    D.depth_order_of(walk_model, other, masks, frames, like=(kept, order))
    assert len(scored) == 12
    short = tr.track(masks[:11], None, camera=cam, frames=frames[:11])
    with pytest.raises(ShapeError, match="a track of 12 frames against a like track of 11"):
        D.depth_order_of(walk_model, kept, masks, frames, like=(short, order))
    with pytest.raises(ShapeError, match="a track of 12 frames against a like order of 11"):
        D.depth_order_of(walk_model, kept, masks, frames, like=(kept, D.DepthOrder(order.body[:11], order.mirror[:11],
                                                                                   order.margin[:11], 0.0)))


def test_branch_tracks_resume_from_the_kept_tracks_checkpoint(monkeypatch, walk_model):
    """A kept track with checkpoints: each branch re-track is handed its checkpoint at the turn."""
    tr = _tracker(walk_model)
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(30, dtype=torch.float64))
    asked = []
    first = _track_stand_in([5.0] * 30)
    first.checkpoints = "the first's"
    first.checkpoint = lambda frame: asked.append(frame) or ("checkpoint", frame)
    good, good_order = _track_stand_in([5.0] * 20 + [4.0] * 10), _order([0.4] * 30, body=1.0)
    likes = []
    monkeypatch.setattr(D, "depth_order_of", lambda model, result, masks, frames, **kw: likes.append(kw) or good_order)
    _distances_of_the_stand_ins(monkeypatch, [])
    starts = []
    kept_order = _order([0.4] * 20 + [-0.5] * 10)
    out = D.branch_tracks(tr, first, kept_order, None, FRAMES,
                          lambda flips, start, stop=None: starts.append((flips, start)) or (good, None))
    assert starts == [((20,), ("checkpoint", 20))] and asked == [20] and out[0] is good
    # the continuation scored with the kept track's scores for the frames they share
    assert len(likes) == 1 and likes[0]["like"][0] is first and likes[0]["like"][1] is kept_order


def _track_stand_in(cost, other_reading=True):
    """A track of len(cost) frames; as a continuation, ``other_reading``: its estimates nearer the
    kept track's mirrors than the kept track's own (what the mirror_distances stand-in returns)."""
    T = len(cost)
    return SimpleNamespace(camera=None, root=None, valid=torch.ones(T, dtype=torch.bool), n_frames=T,
                           heading=torch.zeros(T, dtype=torch.float64), cost=torch.tensor(cost, dtype=torch.float64),
                           distances=(0.03, 0.15) if other_reading else (0.18, 0.03), checkpoints=None)


def _distances_of_the_stand_ins(monkeypatch, spans):
    def distances(tracker, first, again, sights, start=0, stop=None):
        spans.append((start, stop))
        return again.distances
    monkeypatch.setattr(D, "mirror_distances", distances)


def test_continues_better_needs_the_edges_and_the_silhouettes_from_the_frame_on():
    track, again = _track_stand_in([5.0] * 10), _track_stand_in([9.0] * 4 + [4.9] * 6)
    near, far = _order([0.0] * 10, body=2.0), _order([0.0] * 10, body=1.5)
    assert D.continues_better(track, near, again, far, 4)  # from frame 4: nearer the edges, cheaper
    assert not D.continues_better(track, near, again, far, 0)  # over the whole clip it costs more
    assert not D.continues_better(track, far, again, near, 4)  # farther from the edges
    body = torch.full((10,), 1.5, dtype=torch.float64)
    body[4:] = float("nan")
    assert not D.continues_better(track, near, again, D.DepthOrder(body, body, body * 0, 0.0), 4)  # no evidence
    # by a numpy-free hand count: edges mean over the frames where both have evidence, costs summed
    body = torch.tensor([1.0] * 5 + [float("nan")] + [3.0] * 4, dtype=torch.float64)
    odd = D.DepthOrder(body, body, body * 0, 0.0)
    other = _order([0.0] * 10, body=2.6)  # frames 4, 6-9: 1.0, 3.0 × 4 → 2.6 mean for the one, 2.6 for the other
    assert not D.continues_better(track, odd, again, other, 4)  # equal: not better
    assert D.continues_better(track, odd, again, _order([0.0] * 10, body=2.59), 4)
    with pytest.raises(ShapeError, match="tracks of 10 and 9 frames"):
        D.continues_better(track, near, _track_stand_in([1.0] * 9), _order([0.0] * 9), 0)


def test_branch_tracks_takes_a_run_by_tracking_again_from_its_mirror(monkeypatch, walk_model):
    """The run of negative margins is tried by tracking again turned at its first frame; the
    continuation is kept where it fits better, and its own runs sought again."""
    tr = _tracker(walk_model)
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(30, dtype=torch.float64))
    first = _track_stand_in([5.0] * 30)
    flipped = _order([0.4] * 20 + [-0.5] * 10)
    good, good_order = _track_stand_in([5.0] * 20 + [4.0] * 10), _order([0.4] * 30, body=1.0)
    orders = {id(good): good_order}
    monkeypatch.setattr(D, "depth_order_of", lambda model, result, masks, frames, **kw: orders[id(result)])
    spans = []
    _distances_of_the_stand_ins(monkeypatch, spans)
    calls = []

    def track_from(flips, start, stop=None):
        calls.append(flips)
        assert start is None  # (the stand-ins keep no checkpoints)
        return good, ["records"]

    result, order, records, runs, turned, tries = D.branch_tracks(tr, first, flipped, None, FRAMES, track_from)
    assert calls == [(20,)] and result is good and order is good_order and records == ["records"]
    assert runs == ((20, 30),) and turned == (20,) and tries == 1 and spans == [(20, 30)]
    # a continuation that costs more on the silhouettes is refused; the run is not tried again
    dear = _track_stand_in([5.0] * 20 + [6.0] * 10)
    orders[id(dear)] = good_order
    calls.clear()
    out = D.branch_tracks(tr, first, flipped, None, FRAMES, lambda flips, start, stop=None: calls.append(flips) or (dear, None))
    assert out[0] is first and out[1] is flipped and out[2] is None and out[3] == () and out[4] == () and out[5] == 1
    # one that fits better but stays nearer the kept track than its mirrors (not the other reading): refused
    between = _track_stand_in([5.0] * 20 + [4.0] * 10, other_reading=False)
    orders[id(between)] = good_order
    out = D.branch_tracks(tr, first, flipped, None, FRAMES, lambda flips, start, stop=None: (between, None))
    assert out[0] is first and out[3] == () and out[5] == 1
    # two runs: the second tried with the first's turn before it kept; max_tracks bounds the tries
    two = _order([-0.5] * 8 + [0.4] * 12 + [-0.5] * 10)
    half, half_order = _track_stand_in([5.0] * 20 + [4.0] * 10), _order([-0.5] * 8 + [0.4] * 22, body=1.0)
    both, both_order = _track_stand_in([4.0] * 30), _order([0.4] * 30, body=0.5)
    orders.update({id(half): half_order, id(both): both_order})
    calls.clear()

    def turned_at(flips, start, stop=None):
        calls.append(flips)
        return (half if flips == (20,) else both), None

    out = D.branch_tracks(tr, first, two, None, FRAMES, turned_at)
    assert calls == [(20,), (1,)]  # (before frame 0 no filter runs: the run's turn is at frame 1)
    assert out[0] is both and out[3] == ((20, 30), (0, 8)) and out[4] == (1,) and out[5] == 2
    calls.clear()
    out = D.branch_tracks(tr, first, two, None, FRAMES, turned_at, max_tracks=1)
    assert calls == [(20,)] and out[0] is half and out[5] == 1
    assert D.branch_tracks(tr, first, two, None, FRAMES, turned_at, max_tracks=0)[0] is first
    # a fainter run (the mirrors better by 0.2 px a frame: below SEGMENT_MARGIN, above BRANCH_TRY_MARGIN)
    # is tried once no clear run is left
    faint = _order([0.4] * 15 + [-0.2] * 15)
    assert D.mirror_segments(faint.margin) == [] and D.mirror_segments(faint.margin, per_frame=D.BRANCH_TRY_MARGIN)
    calls.clear()
    out = D.branch_tracks(tr, first, faint, None, FRAMES, track_from)
    assert calls == [(15,)] and out[0] is good and out[3] == ((15, 30),)
    with pytest.raises(ConfigError, match="max_tracks must be an int of at least 0"):
        D.branch_tracks(tr, first, two, None, FRAMES, turned_at, max_tracks=-1)


def test_a_branch_try_is_tracked_on_past_its_run_only_where_it_holds_the_other_reading(monkeypatch, walk_model):
    """A try is tracked through its run's frames first (a stop after the run's last); one that went
    back to the kept track's reading there is refused without tracking on, one that holds the other
    reading is tracked on from its own checkpoint at the run's end."""
    tr = _tracker(walk_model)
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(30, dtype=torch.float64))
    spans = []
    _distances_of_the_stand_ins(monkeypatch, spans)
    first = _track_stand_in([5.0] * 30)
    flipped = _order([0.4] * 10 + [-0.5] * 10 + [0.4] * 10)  # the run [10, 20)
    whole, whole_order = _track_stand_in([5.0] * 10 + [4.0] * 20), _order([0.4] * 30, body=1.0)
    monkeypatch.setattr(D, "depth_order_of", lambda model, result, masks, frames, **kw: whole_order)
    for holds in (False, True):
        calls, spans[:] = [], []
        part = _track_stand_in([5.0] * 10 + [4.0] * 10, other_reading=holds)  # the try through frame 19
        part.checkpoints = "the try's"
        part.checkpoint = lambda frame: ("the try at", frame)

        def track_from(flips, start, stop=None):
            calls.append((flips, start, stop))
            if stop is None:
                return whole, ["all"]
            ends = [t for t in range(30) if stop(SimpleNamespace(frame=t))]
            assert ends[0] == 19  # stopped once frame 19, the run's last, is tracked
            return part, ["through the run"]

        out = D.branch_tracks(tr, first, flipped, None, FRAMES, track_from)
        assert spans == [(10, 20)]  # the run's frames weighed, over the frames the try tracked
        if holds:  # tracked on from where it stopped, and kept (it fits better)
            assert [c[1] for c in calls] == [None, ("the try at", 20)] and calls[1][2] is None
            assert out[0] is whole and out[2] == ["all"] and out[3] == ((10, 20),) and out[5] == 1
        else:  # refused there: not tracked on
            assert len(calls) == 1 and out[0] is first and out[3] == () and out[5] == 1


def test_choose_depth_order_with_track_branch_tracks_a_flipped_run_again(monkeypatch, walk_model):
    """Given track_branch, the run is taken by tracking again (no frame replaced by its mirror),
    from the kept track's own start."""
    first = [0.4] * 20 + [-0.5] * 10
    fitted, fitted_order = _track_stand_in([5.0] * 20 + [4.0] * 10), _order([0.4] * 30, body=1.0)
    monkeypatch.setattr(D, "depth_order_of",
                        lambda model, result, masks, frames, **kw: fitted_order if result is fitted else _order(first))
    tr = _tracker(walk_model)
    monkeypatch.setattr(tr, "mirror_frames", lambda *a: pytest.fail("frames mirrored"))
    monkeypatch.setattr(tr, "observations_of", lambda result, masks: [None] * 30)
    monkeypatch.setattr(tr, "sights_of", lambda obs, camera: torch.zeros(len(obs), dtype=torch.float64))
    monkeypatch.setattr(tr, "mirror_turn", lambda result, sights: torch.zeros(30, dtype=torch.float64))
    calls = []
    _distances_of_the_stand_ins(monkeypatch, [])
    start = _track_stand_in([5.0] * 30)
    choice = D.choose_depth_order(tr, start, None, FRAMES, lambda m: pytest.fail("tracked again"),
                                  lambda mirrored, flips, start, stop=None: calls.append((mirrored, flips)) or (fitted, ["r"]))
    assert calls == [(False, (20,))] and choice.result is fitted and choice.kept == "first"
    assert choice.branch_runs == ((20, 30),) and choice.turned_at == (20,) and choice.branch_tracks == 1
    assert choice.segments == () and choice.frames_mirrored == 0 and choice.records == ["r"]
    # a continuation that fits no better: the run weighed as without track_branch, by its frames' mirrors
    dear = _track_stand_in([5.0] * 20 + [6.0] * 10)
    monkeypatch.setattr(D, "depth_order_of",
                        lambda model, result, masks, frames, **kw: fitted_order if result is dear else _order(first))
    taken = []
    monkeypatch.setattr(tr, "mirror_frames", lambda result, take, sights: taken.append(take) or "mirrored frames")
    est, mir = torch.full((30,), 8.0, dtype=torch.float64), torch.full((30,), 7.5, dtype=torch.float64)
    monkeypatch.setattr(tr, "mirror_costs", lambda result, obs: (est, mir))
    choice = D.choose_depth_order(tr, start, None, FRAMES, lambda m: pytest.fail("tracked again"),
                                  lambda mirrored, flips, start, stop=None: (dear, ["r"]))
    assert choice.branch_runs == () and choice.turned_at == () and choice.branch_tracks == 1
    assert choice.segments == ((20, 30),) and choice.frames_mirrored == 10 and choice.result == "mirrored frames"
    assert choice.records is None
