"""Several sequences tracked in one batch: each equals its own run, bit for bit."""
from __future__ import annotations

import copy
import math

import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera
from motionbase.track.particle_filter import FilterSettings, FilterState
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence

FIELDS = ("base", "heading", "poses", "joints", "cost", "best_cost", "ess", "valid", "lost", "reinit", "clipped",
          "root", "root_measured", "root_world", "travel")


@pytest.fixture(scope="module")
def model64(walk_model):
    return walk_model


@pytest.fixture(scope="module", params=["float32", "float64"])
def model(request, walk_model):
    # a copy: casting the shared model there and back would round its float64 buffers for later tests
    return walk_model if request.param == "float64" else copy.deepcopy(walk_model).to(torch.float32)


@pytest.fixture(scope="module")
def inputs(walk_model, heldout_walk):
    """Four sequences that take every branch of a step: a side walk with a gap (blank frames, the
    filter predicting through), a walk through a pinhole view at 30° (the direction of travel, read
    ahead at the start, and the line of sight), a short one of another image size, and one whose
    silhouette is replaced by a box for three frames (lost, re-initialised)."""
    poses = heldout_walk.motion.poses
    side = render_sequence(walk_model.skeleton, poses[:14], math.pi / 2, 25, image_size=(200, 200))
    gap = side.masks.clone()
    gap[5:7] = False
    through = render_sequence(walk_model.skeleton, poses[20:36], math.radians(30), 25, image_size=(240, 320),
                              focal=DEFAULT_FOCAL, root_motion=True)
    small = render_sequence(walk_model.skeleton, poses[40:47], math.radians(200), 25, image_size=(160, 120))
    boxed = side.masks.clone()
    boxed[6:9] = False
    boxed[6:9, 40:160, 70:130] = True
    return [(gap, side.camera), (through.masks, through.camera), (small.masks, small.camera), (boxed, side.camera)]


def _tracker(model, **kw):
    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=24), lost_patience=2, **kw))


def _equal(a, b) -> bool:
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        if x.shape != y.shape or not torch.equal(torch.nan_to_num(x.double(), 7.0), torch.nan_to_num(y.double(), 7.0)):
            return False
    return a.inits == b.inits and a.temperature == b.temperature and a.camera_height == b.camera_height


def test_a_batch_equals_separate_runs_bit_for_bit(model, inputs):
    tr = _tracker(model)
    seeds = [11, 12, 13, 14]
    alone = [tr.track(m, torch.Generator().manual_seed(s), camera=c) for (m, c), s in zip(inputs, seeds)]
    calls = []
    together = tr.track_batch([m for m, _ in inputs], [torch.Generator().manual_seed(s) for s in seeds],
                              [c for _, c in inputs], on_frame=lambda i, t, rec: calls.append((i, t)))
    # every branch was taken: a gap, the direction of travel, a re-initialisation after a loss
    assert not bool(alone[0].valid[5:7].any()) and bool(torch.isfinite(alone[1].travel).any())
    assert any(i["reason"] == "lost" for i in alone[3].inits)
    for a, b in zip(alone, together):
        assert _equal(a, b)
    lengths = [len(m) for m, _ in inputs]
    assert sorted(calls) == sorted((i, t) for i, n in enumerate(lengths) for t in range(n))
    assert [r.n_frames for r in together] == lengths
    # each result's seconds is its share of the loop, by frames
    shares = [r.seconds / sum(x.seconds for x in together) for r in together]
    assert shares == pytest.approx([n / sum(lengths) for n in lengths])


def test_blank_frames_of_several_sequences_are_predicted_through_together(model64, inputs, monkeypatch):
    """Sequences blank on the same frames have their filters predicted through in one batch, each as
    its own run bit for bit; with a generator shared between sequences each goes on its own, in the
    order of its step (a batch would draw in another order)."""
    import motionbase.track.tracker as tracker_module

    sizes = []
    real = tracker_module._predict_through
    monkeypatch.setattr(tracker_module, "_predict_through", lambda pairs: (sizes.append(len(pairs)), real(pairs))[1])
    tr = _tracker(model64)
    (gap, camera), seeds = inputs[0], [21, 22, 23]
    alone = [tr.track(gap, torch.Generator().manual_seed(s), camera=camera) for s in seeds]
    assert set(sizes) == {0, 1}
    sizes.clear()
    together = tr.track_batch([gap] * 3, [torch.Generator().manual_seed(s) for s in seeds], [camera] * 3)
    assert 3 in sizes and not bool(alone[0].valid[5:7].any())
    for a, b in zip(alone, together):
        assert _equal(a, b)
    sizes.clear()
    shared = torch.Generator().manual_seed(5)
    tr.track_batch([gap] * 2, [shared, shared], [camera] * 2)
    assert max(sizes) == 1


def test_the_clouds_kept_in_a_batch_are_each_runs(model64, inputs):
    tr = _tracker(model64)
    (m0, c0), (m1, c1) = inputs[0], inputs[2]
    alone = tr.track(m1, torch.Generator().manual_seed(2), camera=c1, keep_clouds=True)
    _, together = tr.track_batch([m0, m1], [torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)],
                                 [c0, c1], keep_clouds=True)
    assert len(together.clouds) == len(alone.clouds)
    for a, b in zip(alone.clouds, together.clouds):
        assert torch.equal(a.x, b.x) and torch.equal(a.heading, b.heading) and torch.equal(a.log_weights, b.log_weights)


def test_an_empty_sequence_in_a_batch(model64, inputs):
    tr = _tracker(model64)
    m, c = inputs[2]
    empty, res = tr.track_batch([m[:0], m], [torch.Generator().manual_seed(0), torch.Generator().manual_seed(5)],
                                [None, c])
    assert empty.n_frames == 0 and empty.base.shape == (0, model64.n_components)
    assert _equal(res, tr.track(m, torch.Generator().manual_seed(5), camera=c))
    assert tr.track_batch([]) == []


def test_bad_batches_are_refused(model64, inputs):
    tr = _tracker(model64)
    m, c = inputs[2]
    with pytest.raises(ShapeError, match="2 sequences, 1 generators, 2 cameras"):
        tr.track_batch([m, m], [torch.Generator()])
    with pytest.raises(ShapeError, match="one of each per sequence"):
        tr.track_batch([m], cameras=[c, c])
    obs = tr.observe(m[0])
    with pytest.raises(ShapeError, match="1 states, 2 observations"):
        tr.step_batch([tr.initial_state()], [obs, obs], [torch.Generator()])
    with pytest.raises(ShapeError, match="1 look-aheads and 2 proposal flags"):
        tr.step_batch([tr.initial_state()], [obs], [torch.Generator()], proposals=[None, None])
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ConfigError, match="propose must be None, True or False, got 'no'"):
        tr.step_batch([tr.initial_state()] * 2, [obs, obs], [g, torch.Generator()], proposals=[None, "no"])
    assert torch.equal(g.get_state(), torch.Generator().manual_seed(0).get_state())  # refused before any draw
    wrong = ImageCamera.for_input((99, 99))
    with pytest.raises(ShapeError, match=r"the observation is \(160, 120\) pixels but the camera's images are \(99, 99\)"):
        tr.step_batch([tr.initial_state()], [obs], [torch.Generator()], [wrong])


def test_filter_states_concatenate_and_split(model64):
    pf = _tracker(model64).filter
    g = torch.Generator().manual_seed(0)
    p = model64.n_components
    a = pf.init(torch.randn(2, p, generator=g, dtype=model64.dtype), torch.zeros(2, dtype=model64.dtype), generator=g)
    b = pf.init(torch.randn(1, p, generator=g, dtype=model64.dtype), torch.ones(1, dtype=model64.dtype), generator=g)
    ab = FilterState.cat([a, b])
    assert ab.n_sequences == 3 and FilterState.cat([a]) is a
    for name in ("x_prev", "x_prev2", "heading", "log_weights", "M", "P", "est_prev", "est_prev2"):
        assert torch.equal(getattr(ab[0:2], name), getattr(a, name)) and torch.equal(getattr(ab[2], name), getattr(b, name))
    with pytest.raises(ShapeError, match="at least one state"):
        FilterState.cat([])
    other = _tracker(model64).filter
    small = replace_n(other, 5).init(torch.zeros(1, p, dtype=model64.dtype), torch.zeros(1, dtype=model64.dtype),
                                     generator=g)
    with pytest.raises(ShapeError, match=r"different \(N, p\)"):
        FilterState.cat([a, small])


def replace_n(pf, n):
    from motionbase.track.particle_filter import ParticleFilter

    return ParticleFilter(pf.dynamics, FilterSettings(n_particles=n))


def test_batched_costs_equal_a_loop_over_sequences(model, inputs):
    lk = _tracker(model).likelihood
    lk = lk.with_settings(chunk_size=3)  # several chunks per sequence
    g = torch.Generator().manual_seed(3)
    B, N, p = 3, 5, model.n_components
    x = (0.5 * torch.randn(B, N, p, generator=g, dtype=torch.float64)).to(model.dtype)
    h = (torch.rand(B, N, generator=g, dtype=torch.float64) * 6 - 3).to(model.dtype)
    queries = [lk.encode_mask(inputs[k][0][2]) for k in (0, 1, 2)]
    desc = torch.stack([q.descriptors for q in queries])
    batched = lk.cost_batch(x, h, desc)
    loop = torch.stack([lk.cost(x[b], h[b], queries[b]) for b in range(B)])
    assert torch.equal(batched, loop)
    joints = model.joints(x.reshape(B * N, p), h.reshape(B * N)).reshape(B, N, -1, 3)
    jb = lk.cost_of_joints_batch(joints, desc)
    jl = torch.stack([lk.cost_of_joints(joints[b], queries[b]) for b in range(B)])
    torch.testing.assert_close(jb, jl, rtol=0, atol=0)
    torch.testing.assert_close(jb, batched, rtol=1e-5, atol=1e-5)
    with pytest.raises(ShapeError, match=r"x must have shape \(B, N, 5\)|x must have shape \(B, N, "):
        lk.cost_batch(x[0], h[0], desc)
    with pytest.raises(ShapeError, match=r"heading must have shape \(3, 5\)"):
        lk.cost_batch(x, h[:, :2], desc)
    with pytest.raises(ShapeError, match=r"descriptors must have shape \(3, r, K\)"):
        lk.cost_batch(x, h, desc[:2])
    with pytest.raises(ShapeError, match=r"joints must have shape \(B, N, J, 3\)"):
        lk.cost_of_joints_batch(joints[0], desc)
    with pytest.raises(ShapeError, match=r"descriptors must have shape \(3, r, K\)"):
        lk.cost_of_joints_batch(joints, desc[0])


# --------------------------------------------------------------------- several models, one frame


def _model_trackers(walk, run):
    """Three trackers on the same frames: walking and running (other base spaces and dynamics) at
    the same particle count (their filters in one batch; 17 · p odd, so the running rows start off
    a 16-byte boundary), and walking again at another count with other contour settings (its own
    batch of the kernels and its own filter step)."""
    from motionbase.track.likelihood import LikelihoodSettings

    return [Tracker(walk, TrackerSettings(filter=FilterSettings(n_particles=17), lost_patience=2)),
            Tracker(run, TrackerSettings(filter=FilterSettings(n_particles=17), lost_patience=2)),
            Tracker(walk, TrackerSettings(filter=FilterSettings(n_particles=9), lost_patience=2,
                                          likelihood=LikelihoodSettings(newton_steps=1)))]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_bodies_drawn_at_places_in_one_call_equal_each_chunk_drawn_alone(walk_model, run_model, dtype, monkeypatch):
    """segment_sets draws the chunks of likelihoods that project alike (one canvas, one segment list)
    at their places through one perspective_segments call, each chunk with its own model's radii;
    every chunk's segments equal those of its own call, bit for bit."""
    import motionbase.track.likelihood as L
    from motionbase.track.likelihood import LikelihoodSettings, ShapeContextLikelihood, segment_sets

    walk, run = (walk_model, run_model) if dtype == "float64" else \
        (copy.deepcopy(walk_model).to(torch.float32), copy.deepcopy(run_model).to(torch.float32))
    slim = copy.deepcopy(run)
    slim.geometry = slim.geometry.with_build(0.8)  # other radii, the same projection
    lks = [ShapeContextLikelihood(walk, LikelihoodSettings(chunk_size=4)), ShapeContextLikelihood(slim),
           ShapeContextLikelihood(walk, LikelihoodSettings(chunk_size=3))]
    assert len({lk.projection_key for lk in lks}) == 1 and not torch.equal(lks[0].model.geometry.radius,
                                                                           lks[1].model.geometry.radius)
    g = torch.Generator().manual_seed(5)
    xs = [(0.7 * torch.randn(2, n, 5, generator=g, dtype=torch.float64)).to(walk.dtype) for n in (10, 7, 5)]
    hs = [(torch.rand(2, x.shape[1], generator=g, dtype=torch.float64) * 6 - 3).to(walk.dtype) for x in xs]
    ats = [torch.stack([3 + 4 * torch.rand(2, generator=g, dtype=torch.float64),
                        torch.rand(2, generator=g, dtype=torch.float64) - 0.5], -1).to(walk.dtype) for _ in xs]
    calls = []
    real = L.perspective_segments
    monkeypatch.setattr(L, "perspective_segments", lambda *a: calls.append(a[0].shape[0]) or real(*a))
    got = segment_sets(lks, xs, hs, ats)
    chunks = sum(2 * math.ceil(x.shape[1] / lk.settings.chunk_size) for lk, x in zip(lks, xs))
    assert len(calls) < chunks  # drawn together, not chunk by chunk
    for lk, x, h, at, seg in zip(lks, xs, hs, ats, got):
        cs = lk.settings.chunk_size
        for b in range(2):
            for i in range(0, x.shape[1], cs):
                alone = segment_sets([lk], [x[b : b + 1, i : i + cs]], [h[b : b + 1, i : i + cs]], [at[b : b + 1]])[0]
                for part, want in zip(seg, alone):
                    assert torch.equal(part[b, i : i + cs], want[0])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_segments_of_joint_sets_equal_each_sets_own_call(walk_model, run_model, dtype, monkeypatch):
    """segments_of_joint_sets (the readings' and estimates' bodies of a bank's activities) draws the
    consecutive sets that project alike at their places in one perspective_segments call, each with
    its own model's radii; every set's segments equal its own segments_of_joints_batch bit for bit,
    a set without places (weak perspective) included."""
    import motionbase.track.likelihood as L
    from motionbase.track.likelihood import LikelihoodSettings, ShapeContextLikelihood, segments_of_joint_sets

    walk, run = (walk_model, run_model) if dtype == "float64" else \
        (copy.deepcopy(walk_model).to(torch.float32), copy.deepcopy(run_model).to(torch.float32))
    slim = copy.deepcopy(run)
    slim.geometry = slim.geometry.with_build(0.8)  # other radii, the same projection
    lks = [ShapeContextLikelihood(walk), ShapeContextLikelihood(slim),
           ShapeContextLikelihood(walk, LikelihoodSettings(chunk_size=3)), ShapeContextLikelihood(run)]
    g = torch.Generator().manual_seed(7)
    bodies, ats = [], []
    for lk, (B, N) in zip(lks, ((2, 3), (1, 4), (2, 2), (2, 3))):
        x = (0.7 * torch.randn(B * N, 5, generator=g, dtype=torch.float64)).to(walk.dtype)
        h = (torch.rand(B * N, generator=g, dtype=torch.float64) * 6 - 3).to(walk.dtype)
        bodies.append(lk.model.joints(x, h).reshape(B, N, -1, 3))
        ats.append(torch.stack([3 + 4 * torch.rand(B, generator=g, dtype=torch.float64),
                                torch.rand(B, generator=g, dtype=torch.float64) - 0.5], -1).to(walk.dtype))
    ats[3] = None  # weak perspective: its own call
    calls = []
    real = L.perspective_segments
    monkeypatch.setattr(L, "perspective_segments", lambda *a: calls.append(a[0].shape[0]) or real(*a))
    got = segments_of_joint_sets(lks, bodies, ats)
    assert calls == [6 + 4 + 4]  # the three sets drawn at places, in one call
    monkeypatch.setattr(L, "perspective_segments", real)
    for lk, j, at, seg in zip(lks, bodies, ats, got):
        for part, want in zip(seg, lk.segments_of_joints_batch(j, at)):
            assert part.shape == want.shape and torch.equal(part, want)
    with pytest.raises(ShapeError, match="segments_of_joint_sets: 2 likelihoods, 1 body sets and 2 places"):
        segments_of_joint_sets(lks[:2], bodies[:1], ats[:2])
    with pytest.raises(ShapeError, match=r"model 1's joints must have shape \(B, N, J, 3\)"):
        segments_of_joint_sets(lks[:2], [bodies[0], bodies[1][0]], ats[:2])
    with pytest.raises(ShapeError, match="model 0's places must have shape"):
        segments_of_joint_sets(lks[:2], bodies[:2], [ats[0][:1], ats[1]])


def test_segment_sets_equal_each_models_own_segments(walk_model, run_model, dtype):
    """segment_sets (every model's particle chunks through one batch of the kinematics) equals each
    likelihood's own segments_batch bit for bit, in chunks of other sizes and with a model without
    particles."""
    from motionbase.track.likelihood import LikelihoodSettings, ShapeContextLikelihood, segment_sets

    walk, run = (walk_model, run_model) if dtype == "float64" else \
        (copy.deepcopy(walk_model).to(torch.float32), copy.deepcopy(run_model).to(torch.float32))
    lks = [ShapeContextLikelihood(walk, LikelihoodSettings(chunk_size=4)), ShapeContextLikelihood(run),
           ShapeContextLikelihood(walk, LikelihoodSettings(chunk_size=3)), ShapeContextLikelihood(run)]
    g = torch.Generator().manual_seed(11)
    xs = [(0.7 * torch.randn(2, n, 5, generator=g, dtype=torch.float64)).to(walk.dtype) for n in (10, 7, 5, 0)]
    hs = [(torch.rand(2, x.shape[1], generator=g, dtype=torch.float64) * 6 - 3).to(walk.dtype) for x in xs]
    got = segment_sets(lks, xs, hs)
    for lk, x, h, seg in zip(lks, xs, hs, got):
        for a, b in zip(seg, lk.segments_batch(x, h)):
            assert a.shape == b.shape and torch.equal(a, b)
    assert got[3][0].shape == (2, 0, walk.geometry.start.shape[0], 2)
    # chunks of at most 4 rows: the kinematics in passes of at most 4 rows, the same segments
    small = [lks[0], ShapeContextLikelihood(run, LikelihoodSettings(chunk_size=3))]
    for lk, x, h, seg in zip(small, xs, hs, segment_sets(small, xs[:2], hs[:2])):
        assert all(torch.equal(a, b) for a, b in zip(seg, lk.segments_batch(x, h)))
    # no particles at all
    for seg in segment_sets(lks[:2], [xs[3], xs[3]], [hs[3], hs[3]]):
        assert seg[0].shape == (2, 0, walk.geometry.start.shape[0], 2) and seg[2].shape == (2, 0, seg[0].shape[2])
    with pytest.raises(ShapeError, match="segment_sets: 2 likelihoods, 1 particle sets, 2 heading sets and 2 places"):
        segment_sets(lks[:2], xs[:1], hs[:2])
    with pytest.raises(ShapeError, match=r"x must have shape \(B, N, 5\)"):
        segment_sets(lks[:2], [xs[0], xs[1][0]], hs[:2])
    with pytest.raises(ShapeError, match=r"heading must have shape \(2, 7\)"):
        segment_sets(lks[:2], xs[:2], [hs[0], hs[1][:, :3]])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_several_models_on_one_frame_equal_their_own_steps(walk_model, run_model, inputs, dtype):
    """step_models (a bank's step: every model's particles and estimates outlined and matched in one
    batch) gives each tracker exactly what its own step gives: estimates, costs, particles, states."""
    from motionbase.track.likelihood import cost_of_models, cost_of_segment_sets
    from motionbase.track.tracker import ObservationWindow, step_models

    walk, run = (walk_model, run_model) if dtype == "float64" else \
        (copy.deepcopy(walk_model).to(torch.float32), copy.deepcopy(run_model).to(torch.float32))
    assert not torch.equal(walk.dynamics.M1, run.dynamics.M1)  # other models: other base spaces and dynamics
    masks, camera = inputs[3]  # a box for three frames: lost, re-initialised; blank frames below
    masks = masks.clone()
    masks[11] = False
    together, apart = _model_trackers(walk, run), _model_trackers(walk, run)
    assert together[0].likelihood.contour_key == together[1].likelihood.contour_key != together[2].likelihood.contour_key
    window = ObservationWindow(together[0].observe, masks, together[0].travel_frames)
    g1 = [torch.Generator().manual_seed(k) for k in range(3)]
    g2 = [torch.Generator().manual_seed(k) for k in range(3)]
    s1 = [tr.initial_state() for tr in together]
    s2 = [tr.initial_state() for tr in apart]
    for t in range(masks.shape[0]):
        obs = window.at(t)
        # each tracker's proposal: its own schedule, run, or skipped, by frame
        props = [None if t % 4 == 0 else (t + k) % 3 == 0 for k in range(3)]
        done = step_models(together, s1, obs, g1, camera, window.ahead(t), keep_cloud=True, proposals=props)
        for k, tr in enumerate(apart):
            st, fr = tr.step(s2[k], obs, g2[k], camera, window.ahead(t), keep_cloud=True, propose=props[k])
            got_st, got_fr = done[k]
            assert torch.equal(got_fr.base, fr.base) and torch.equal(got_fr.heading, fr.heading), (t, k)
            for f in ("cost", "best_cost", "ess"):
                assert math.isnan(getattr(fr, f)) and math.isnan(getattr(got_fr, f)) or getattr(got_fr, f) == getattr(fr, f)
            assert (got_fr.lost, got_fr.reinit, got_fr.valid) == (fr.lost, fr.reinit, fr.valid)
            assert torch.equal(torch.nan_to_num(got_fr.root, 7.0), torch.nan_to_num(fr.root, 7.0))
            if fr.cloud is not None:
                assert torch.equal(got_fr.cloud.x, fr.cloud.x) and torch.equal(got_fr.cloud.log_weights, fr.cloud.log_weights)
            assert got_st.inits == st.inits and got_st.n_lost == st.n_lost
            s2[k] = st
        s1 = [d[0] for d in done]
        window.release(t)
    assert any(i["reason"] == "lost" for i in s1[0].inits)  # the boxed frames re-initialised
    # the costs of several models' particles against one query: each model's own cost_batch
    q = together[0].observe(masks[2]).query
    g = torch.Generator().manual_seed(5)
    xs = [(0.5 * torch.randn(2, n, m.n_components, generator=g, dtype=torch.float64)).to(m.dtype)
          for n, m in ((6, walk), (4, run), (3, walk))]
    hs = [(torch.rand(2, x.shape[1], generator=g, dtype=torch.float64) * 6 - 3).to(x.dtype) for x in xs]
    desc = torch.stack([q.descriptors, together[0].observe(masks[4]).query.descriptors])
    got = cost_of_models([tr.likelihood for tr in together], xs, hs, desc)
    for tr, x, h, c in zip(together, xs, hs, got):
        assert torch.equal(c, tr.likelihood.cost_batch(x, h, desc))
    empty = cost_of_models([together[0].likelihood], [xs[0][:, :0]], [hs[0][:, :0]], desc)  # no particles
    assert empty[0].shape == (2, 0)
    a, b, r = together[0].likelihood.segments_batch(xs[0], hs[0])
    with pytest.raises(ShapeError, match=r"model 0's segments must be a, b \(B, N, S, 2\) and radius \(B, N, S\) "
                                         r"with B = 2 \(the queries\)"):
        cost_of_segment_sets([together[0].likelihood], [(a[0], b[0], r[0])], desc)
    with pytest.raises(ShapeError, match=r"descriptors must have shape \(B, r, K\)"):
        cost_of_segment_sets([together[0].likelihood], [(a, b, r)], desc[0])
    with pytest.raises(ShapeError, match=r"cost_of_models: 3 likelihoods, 2 particle sets and 3 heading sets"):
        cost_of_models([tr.likelihood for tr in together], xs[:2], hs, desc)
    with pytest.raises(ShapeError, match=r"model 1's particles must have shape \(B, N, p\) with B = 2"):
        cost_of_models([tr.likelihood for tr in together], [xs[0], xs[1][0], xs[2]], hs, desc)
    with pytest.raises(ShapeError, match=r"step_models: 3 trackers, 2 states, 3 generators and 3 proposal flags"):
        step_models(together, s1[:2], together[0].observe(masks[0]), g1, camera)
    with pytest.raises(ShapeError, match=r"step_models: 3 trackers, 3 states, 3 generators and 1 proposal flags"):
        step_models(together, s1, together[0].observe(masks[0]), g1, camera, proposals=[True])
    with pytest.raises(ConfigError, match=r"propose must be None, True or False, got 1"):
        step_models(together, s1, together[0].observe(masks[0]), g1, camera, proposals=[None, 1, None])
