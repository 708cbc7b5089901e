"""The tracker as a step function, the direction of travel in it, and the dynamics at the input's rate."""
from __future__ import annotations

import copy
import math
from dataclasses import FrozenInstanceError

import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera, default_focal
from motionbase.track.init import InitSettings, auto_initialise, heading_bins
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings, TrackerState, unwrap_heading
from motionbase.vision.synthetic import cut_by_border, render_sequence
from tests._ref.legacy_tracker import legacy_track

SIZE = (200, 200)
FOCAL = default_focal(SIZE[0])


@pytest.fixture(scope="module")
def walking_at_45(walk_model, heldout_walk):
    """16_32 (its steady part) walked through the scene at 45° (towards the camera's right), seen in perspective."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:80], math.radians(45), 25,
                           image_size=SIZE, focal=FOCAL, root_motion=True)


def _nan_equal(a: torch.Tensor, b: torch.Tensor) -> bool:
    return torch.equal(torch.nan_to_num(a, nan=-7.0), torch.nan_to_num(b, nan=-7.0))


def _faulty(masks: torch.Tensor) -> torch.Tensor:
    out = masks.clone()
    out[8:11] = False  # blank frames
    out[15] = cut_by_border(out[15], 0.3, "right")  # the person half out of view
    out[22:24] = torch.roll(out[22:24], 30, dims=-1)  # a jump the filter must not follow
    return out


@pytest.mark.parametrize("kind", ["on the spot", "walking through", "with faults", "float32"])
def test_travel_off_is_bit_identical_to_the_old_loop(walk_model, heldout_walk, walking_at_45, kind):
    """With the new terms off (the direction of travel, the line of sight, the perspective, the feet's heights), the step function equals the
    loop it replaced (commit c50be6b, its depth-motion cue off) bit for bit: estimates, costs, flags and
    every initialisation."""
    # a copy: casting the shared model there and back would round its float64 buffers for later tests
    model = walk_model if kind != "float32" else copy.deepcopy(walk_model).to(torch.float32)
    if kind == "on the spot":
        masks = render_sequence(model.skeleton, heldout_walk.motion.poses[40:70], math.radians(90), 25,
                                image_size=SIZE).masks
    elif kind == "with faults":
        masks = _faulty(walking_at_45.masks)
    else:
        masks = walking_at_45.masks
    # the old loop's estimate was the weighted mean, read as it is (no choice among the readings)
    tr = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=40, estimate="mean"), travel=False,
                                        line_of_sight=False, propose_every=7, readings=False, perspective=False,
                                        feet_weight=0.0))
    new = tr.track(masks, torch.Generator().manual_seed(5))
    old, inits = legacy_track(tr, masks, torch.Generator().manual_seed(5))
    assert torch.equal(new.base, torch.stack(old["base"]))
    assert torch.equal(new.heading, unwrap_heading(torch.stack(old["heading"])))
    for k, name in (("cost", "cost"), ("best_cost", "best_cost"), ("ess", "ess")):
        assert _nan_equal(getattr(new, name), torch.tensor(old[k], dtype=torch.float64)), name
    for k in ("valid", "lost", "reinit", "clipped"):
        assert new.__getattribute__(k).tolist() == old[k], k
    assert new.inits == inits
    if kind == "with faults":
        assert not bool(new.valid[8:11].any()) and bool(new.clipped[15])


def test_stepping_by_hand_is_track(walk_model, walking_at_45):
    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=30)))
    whole = tr.track(walking_at_45.masks, torch.Generator().manual_seed(2), camera=walking_at_45.camera)
    g = torch.Generator().manual_seed(2)
    state = tr.initial_state()
    obs = [tr.observe(m) for m in walking_at_45.masks]
    frames = []
    for t, o in enumerate(obs):
        assert isinstance(state, TrackerState) and state.frame == t
        state, fr = tr.step(state, o, g, walking_at_45.camera, obs[t + 1 : t + tr.travel_frames])
        frames.append(fr)
    by_hand = tr.result(frames, state, 1.0, walking_at_45.camera)
    assert torch.equal(by_hand.base, whole.base) and torch.equal(by_hand.heading, whole.heading)
    assert _nan_equal(by_hand.root, whole.root) and by_hand.inits == whole.inits
    with pytest.raises(FrozenInstanceError):
        state.frame = 0
    assert len(state.path) <= tr.travel_frames and all(k > 40 - 1 - tr.travel_frames for k, _ in state.path)
    rec = frames[-1].record()
    assert set(rec) >= {"base", "heading", "cost", "valid", "lost", "reinit", "clipped", "root", "down", "travel"}
    with pytest.raises(ShapeError, match="camera's images"):
        tr.step(state, obs[0], g, ImageCamera((100, 100), 100.0))


def test_a_silent_direction_changes_nothing(walk_model, heldout_walk):
    """On the spot under weak perspective the path does not move: the direction of travel stays silent
    and the tracker is bit-identical to the one without it."""
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:70], math.radians(45), 25, image_size=SIZE)
    runs = [Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=30), travel=on)).track(
        seq.masks, torch.Generator().manual_seed(0), camera=seq.camera) for on in (True, False)]
    assert torch.equal(runs[0].heading, runs[1].heading) and torch.equal(runs[0].base, runs[1].base)
    assert runs[0].inits == runs[1].inits
    assert torch.isnan(runs[0].travel).all() and bool(runs[0].root_measured.all())


class _MirroredStart(Tracker):
    """A tracker whose first initialisation is forced onto the depth mirror (facing away)."""

    def initialise(self, query, generator, hemisphere=None, window=None, sight=0.0, at=None):
        if not hasattr(self, "_forced"):
            self._forced = True
            return super().initialise(query, generator, -1, None, sight, at)
        return super().initialise(query, generator, hemisphere, window, sight, at)


def test_the_tracker_leaves_the_depth_mirror(walk_model, walking_at_45):
    truth = walking_at_45.heading
    runs = {}
    for on in (True, False):
        # no proposals: only the direction of travel may move the track (a proposal sometimes does it first)
        tr = _MirroredStart(walk_model, TrackerSettings(filter=FilterSettings(n_particles=40), travel=on,
                                                        travel_lookahead=False, propose_every=0))
        runs[on] = tr.track(walking_at_45.masks, torch.Generator().manual_seed(1), camera=walking_at_45.camera)
    assert math.cos(float(runs[True].heading[0])) < -0.35  # both start on the mirror side
    moved = [i["frame"] for i in runs[True].inits if i["reason"] == "travel"]
    assert moved and moved[0] <= 26  # as soon as a window of path exists
    err = torch.rad2deg((runs[True].heading - truth + math.pi) % (2 * math.pi) - math.pi).abs()
    assert float(err[moved[0] + 1 :].median()) < 10, err
    # without the direction of travel the track stays on the mirror heading π − h
    assert not any(i["reason"] == "travel" for i in runs[False].inits)
    assert float(torch.cos(runs[False].heading[20:]).max()) < 0


def test_lookahead_starts_in_the_direction_of_travel(walk_model, walking_at_45):
    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=40)))
    obs = [tr.observe(m) for m in walking_at_45.masks]
    ahead = tr.lookahead_travel(obs, 0, walking_at_45.camera)
    assert ahead is not None and abs(math.degrees(float(ahead.heading)) - 45) < 8
    assert tr.lookahead_travel(obs[30:], 30, walking_at_45.camera) is None  # fewer than half a window left
    centre, half = tr.travel_window_of(ahead)
    assert half >= math.radians(20) and abs(centre - float(ahead.heading)) < math.radians(3)
    res = tr.track(walking_at_45.masks, torch.Generator().manual_seed(0), camera=walking_at_45.camera)
    assert res.inits[0]["reason"] == "start" and "travel" not in [i["reason"] for i in res.inits]
    err = torch.rad2deg((res.heading - walking_at_45.heading + math.pi) % (2 * math.pi) - math.pi).abs()
    assert float(err.median()) < 8, err
    assert bool(torch.isfinite(res.travel).all())  # every frame heard the direction of travel
    # the root's path in the world frame moves as far as the truth does
    gt = walking_at_45.joints_camera[:, 0]
    moved, tracked = float((gt[-1] - gt[0])[[0, 2]].norm()), float((res.root[-1] - res.root[0])[[0, 2]].norm())
    assert tracked == pytest.approx(moved, rel=0.2)
    assert res.camera_height == pytest.approx(0.95, abs=0.1)
    assert torch.allclose(res.root_world[:, 1] - res.camera_height, -res.root[:, 1])
    trans = res.poses[:, list(walk_model.layout.translation)] * walk_model.skeleton.metres_per_unit
    torch.testing.assert_close(trans, res.root_world.to(trans))


def test_a_model_that_does_not_travel_never_hears_it(walk_model, walking_at_45):
    from dataclasses import replace

    loc = walk_model.locomotion
    try:
        walk_model.locomotion = replace(loc, travels=False)
        tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20)))
        assert not tr.uses_travel
        res = tr.track(walking_at_45.masks[:30], torch.Generator().manual_seed(0), camera=walking_at_45.camera)
        assert torch.isnan(res.travel).all() and bool(res.root_measured.all())
        walk_model.locomotion = None  # a checkpoint from before the statistics were learnt
        assert not Tracker(walk_model).uses_travel
    finally:
        walk_model.locomotion = loc


def test_init_searches_only_the_window(walk_model, walking_at_45):
    from motionbase.track.likelihood import ShapeContextLikelihood

    lk = ShapeContextLikelihood(walk_model)
    q = lk.encode_mask(walking_at_45.masks[0])
    seen = []

    def cost(x, h):
        seen.append(h.clone())
        return lk.cost(x, h, q)

    for centre, half, n_bins in ((0.8, 0.35, 1), (3.0, math.pi / 2, 4), (-3.0, 0.6, 2)):
        seen.clear()
        r = auto_initialise(walk_model.prior, cost, torch.Generator().manual_seed(0), InitSettings(), window=(centre, half))
        assert r.bin_edges.numel() == n_bins + 1 and r.bin_costs.shape == (n_bins,)
        assert float(r.bin_edges[0]) == pytest.approx(centre - half) and float(r.bin_edges[-1]) == pytest.approx(centre + half)
        for h in seen:  # every heading scored, the initial one (a circular mean, wrapped) included
            off = torch.remainder(h - centre + math.pi, 2 * math.pi) - math.pi
            assert bool((off.abs() <= half + 1e-9).all())
        assert abs(math.remainder(float(r.heading) - centre, 2 * math.pi)) <= half + 1e-9
    full = auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator().manual_seed(0),
                           window=(0.0, math.pi))
    plain = auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator().manual_seed(0))
    assert torch.equal(full.bin_edges, heading_bins(8, full.bin_edges.dtype)) and full.bin == plain.bin
    for bad in ((0.0, 0.0), (0.0, 4.0), (math.nan, 1.0), (0.0,), "front", (0.0, True)):
        with pytest.raises(ConfigError, match="window"):
            auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator(), window=bad)
    with pytest.raises(ConfigError, match="not both"):
        auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator(), hemisphere=1,
                        window=(0.0, 1.0))


def test_init_searches_only_the_hemisphere(walk_model, walking_at_45):
    from motionbase.track.likelihood import ShapeContextLikelihood

    lk = ShapeContextLikelihood(walk_model)
    q = lk.encode_mask(walking_at_45.masks[0])
    centres = 0.5 * (heading_bins(8)[1:] + heading_bins(8)[:-1])
    for hemi in (1, -1):
        r = auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator().manual_seed(0),
                            InitSettings(), hemisphere=hemi)
        assert torch.equal(torch.isfinite(r.bin_costs), torch.cos(centres) * hemi > 0)
        assert hemi * math.cos(float(r.heading)) > -math.sin(math.radians(22.5))  # margin: half a bin past ±90°
    for bad in (0, 2, True, "front"):
        with pytest.raises(ConfigError, match="hemisphere"):
            auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator(), hemisphere=bad)


def test_baseline_a_searches_the_direction_of_travel_too(walk_model, walking_at_45):
    from motionbase.eval.baselines import track_no_dynamics

    tr = _MirroredStart(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20)))
    est = track_no_dynamics(tr, walking_at_45.masks[:20], torch.Generator().manual_seed(0), walking_at_45.camera)
    near = torch.rad2deg((est.heading[1:] - math.radians(45) + math.pi) % (2 * math.pi) - math.pi).abs()
    # every frame after the forced first searches the window around the direction of travel
    assert bool((near < 45).all()), near
    assert math.cos(float(est.heading[0])) < 0  # the forced start itself: facing away


def test_baselines_draw_at_the_trackers_place(walk_model, walking_at_45, monkeypatch):
    """Baselines (a) and (b) draw their bodies where the tracker would (Tracker.place), so that they
    differ from it by what they are meant to."""
    import motionbase.track.likelihood as likelihood_module
    from motionbase.eval.baselines import random_walk_dynamics, track_full_state, track_no_dynamics

    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20)))
    cam = walking_at_45.camera
    masks = walking_at_45.masks[:4]
    places = [tr.place(tr.observe(m), cam) for m in masks]
    asked = []
    real = likelihood_module.ShapeContextLikelihood.segments_of_joints

    def recording(self, joints, at=None):
        asked.append(None if at is None else at.reshape(-1, 2)[0].clone())
        return real(self, joints, at)

    monkeypatch.setattr(likelihood_module.ShapeContextLikelihood, "segments_of_joints", recording)
    want = {tuple(p.tolist()) for p in places}
    assert len(want) == 4  # the person moves: each frame has its own place
    track_no_dynamics(tr, masks, torch.Generator().manual_seed(0), cam)
    assert asked and all(a is not None for a in asked) and {tuple(a.tolist()) for a in asked} == want
    asked.clear()
    states = [walk_model.base.reconstruct(walk_model.key_frames)]
    track_full_state(tr, masks, torch.Generator().manual_seed(0), random_walk_dynamics(states), 10, cam)
    assert asked and all(a is not None for a in asked) and {tuple(a.tolist()) for a in asked} == want


# ----------------------------------------------------------------------------- frame rates


def test_the_dynamics_run_at_the_inputs_rate(walk_model):
    same = Tracker(walk_model, fps=25)
    assert same.filter.dynamics is walk_model.dynamics and same.dynamics_fps == 25.0
    fast = Tracker(walk_model, fps=50)
    assert fast.filter.dynamics is walk_model.dynamics_at(50) and fast.dynamics_fps == 50.0
    assert fast.filter.settings.heading_noise == pytest.approx(FilterSettings().heading_noise * math.sqrt(0.5))
    assert fast.travel_frames == 50 and same.travel_frames == 25
    kept = Tracker(walk_model, fps=30, dynamics_fps=25)  # counts 30 fps frames, runs the 25 fps dynamics
    assert kept.filter.dynamics is walk_model.dynamics and kept.travel_frames == 30 and kept.dynamics_fps == 25
    for bad in (True, "30"):
        with pytest.raises(ConfigError, match="frame rate"):
            Tracker(walk_model, fps=bad)
    for bad in (0, -3, math.nan, math.inf):
        with pytest.raises(ConfigError, match="frame rate"):
            Tracker(walk_model, fps=bad)
    keep = walk_model.retime
    try:
        walk_model.retime = None
        walk_model._retimed = {}
        with pytest.raises(ConfigError, match="retrain it"):
            Tracker(walk_model, fps=30)
        assert Tracker(walk_model, fps=25.0).filter.dynamics is walk_model.dynamics
    finally:
        walk_model.retime = keep


def test_line_of_sight(walk_model, walking_at_45, monkeypatch):
    """The azimuth of the line of sight from the silhouette's box: 0 on the axis, atan((u − c_x)/f) off it,
    0 under weak perspective or when switched off; particles are scored at h + α."""
    tr = Tracker(walk_model)
    cam = walking_at_45.camera
    m = torch.zeros(SIZE, dtype=torch.bool)
    m[60:140, 150:170] = True  # centre column 159.5; c_x = 99.5
    obs = tr.observe(m)
    assert tr.line_of_sight(obs, cam) == pytest.approx(math.atan(60 / FOCAL))
    assert tr.line_of_sight(obs, ImageCamera(SIZE, FOCAL, perspective=False, depth=5.0)) == 0.0
    off = Tracker(walk_model, TrackerSettings(line_of_sight=False))
    assert off.line_of_sight(obs, cam) == 0.0 and tr.line_of_sight(tr.observe(torch.zeros(SIZE)), cam) == 0.0
    a = tr.line_of_sight(obs, cam)
    q = obs.query
    x = walk_model.key_frames[:3]
    h = torch.tensor([0.1, 1.0, -2.0], dtype=walk_model.dtype)
    seen = tr.initialise(q, torch.Generator().manual_seed(0), sight=a)
    plain = auto_initialise(walk_model.prior, lambda x_, h_: tr.likelihood.cost(x_, h_ + a, q),
                            torch.Generator().manual_seed(0))
    assert float(seen.heading) == float(plain.heading) and float(seen.cost) == float(plain.cost)
    # step scores its particles at h + α: record the headings their bodies are outlined at
    import motionbase.track.tracker as tracker_module

    asked = []
    real = tracker_module.segment_sets

    def recording(lks, xs, hs, *rest):
        asked.append(hs[0][0].clone())
        return real(lks, xs, hs, *rest)

    monkeypatch.setattr(tracker_module, "segment_sets", recording)
    g = torch.Generator().manual_seed(0)
    state, _ = tr.step(tr.initial_state(), obs, g, cam)
    asked.clear()
    pred = tr.filter.predict(state.filter, torch.Generator().manual_seed(7))
    tr.step(state, obs, torch.Generator().manual_seed(7), cam)
    torch.testing.assert_close(asked[0], pred.heading[0] + a, rtol=0, atol=1e-12)


def test_place_is_the_root_along_the_line_of_sight(walk_model, walking_at_45):
    """(D, Y): the root's distance √(X² + Z²) and height below the axis, placed from the box with the
    body's nominal size; None under weak perspective, with perspective off, or without a silhouette."""
    tr = Tracker(walk_model)
    cam = walking_at_45.camera
    obs = tr.observe(walking_at_45.masks[10])
    at = tr.place(obs, cam)
    X, Y, Z = tr.root(obs, tr._nominal, cam).tolist()  # the nominal extent: the key frames' mean
    assert at.dtype == walk_model.dtype and at.tolist() == pytest.approx([math.hypot(X, Z), Y], rel=1e-6)
    true = walking_at_45.joints_camera[10, 0].tolist()
    assert float(at[0]) == pytest.approx(math.hypot(true[0], true[2]), rel=0.1)
    assert float(at[1]) == pytest.approx(true[1], abs=0.15)
    assert tr.place(obs, ImageCamera(SIZE, FOCAL, perspective=False, depth=5.0)) is None
    assert Tracker(walk_model, TrackerSettings(perspective=False)).place(obs, cam) is None
    assert tr.place(tr.observe(torch.zeros(SIZE, dtype=torch.bool)), cam) is None


def test_bodies_are_drawn_at_the_place(walk_model, heldout_walk, walking_at_45, monkeypatch):
    """Under a pinhole camera the particles, the readings' candidates and the initialisation are drawn
    at the frame's place; under weak perspective nothing changes with the setting, bit for bit."""
    import motionbase.track.likelihood as likelihood_module

    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=30)))
    flat = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=30), perspective=False))
    cam = walking_at_45.camera
    obs = [tr.observe(m) for m in walking_at_45.masks[:6]]
    asked = []
    real = likelihood_module.ShapeContextLikelihood.segments_of_joints

    def recording(self, joints, at=None):
        asked.append(None if at is None else at.clone())
        return real(self, joints, at)

    monkeypatch.setattr(likelihood_module.ShapeContextLikelihood, "segments_of_joints", recording)
    state, _ = tr.step(tr.initial_state(), obs[0], torch.Generator().manual_seed(1), cam, obs[1:])
    want = tr.place(obs[0], cam)
    assert asked and all(a is not None and torch.equal(a, want) for a in asked)  # the initialisation's candidates
    asked.clear()
    want = tr.place(obs[1], cam)
    tr.step(state, obs[1], torch.Generator().manual_seed(1), cam, obs[2:])
    # the particles (one place per chunk), then the readings' candidates (one per body)
    assert len(asked) >= 2 and all(a is not None and torch.equal(a.reshape(-1, 2), want.expand(a.numel() // 2, 2))
                                   for a in asked)
    asked.clear()
    flat.step(flat.initial_state(), obs[0], torch.Generator().manual_seed(1), cam, obs[1:])
    assert asked and all(a is None for a in asked)
    monkeypatch.undo()
    # drawn in perspective, the pinhole clip tracks otherwise; under weak perspective, identically
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    assert not torch.equal(tr.track(walking_at_45.masks[:12], g(), camera=cam).cost,
                           flat.track(walking_at_45.masks[:12], g(), camera=cam).cost)
    spot = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:52], math.radians(90), 25, image_size=SIZE)
    a, b = tr.track(spot.masks, g(), camera=spot.camera), flat.track(spot.masks, g(), camera=spot.camera)
    assert torch.equal(a.base, b.base) and torch.equal(a.heading, b.heading) and torch.equal(a.cost, b.cost)


@pytest.mark.parametrize(
    "field, value, match",
    [("travel", 1, "travel must be a bool"), ("perspective", 1, "perspective must be a bool"), ("line_of_sight", "yes", "line_of_sight must be a bool"), ("travel_lookahead", None, "travel_lookahead must be a bool"),
     ("travel_window", 0, "travel_window"), ("travel_window", math.inf, "travel_window"),
     ("travel_min_speed", -0.1, "travel_min_speed"), ("travel_max_sigma", 0, "travel_max_sigma"),
     ("travel_max_sigma", 4.0, "travel_max_sigma"), ("travel_accept", "big", "travel_accept"),
     ("travel_accept", math.nan, "travel_accept")],
)
def test_travel_settings_are_validated(field, value, match):
    with pytest.raises(ConfigError, match=match):
        TrackerSettings(**{field: value})
