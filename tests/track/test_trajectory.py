"""The root's path and the direction of travel: each piece against an independent reference."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera, default_focal
from motionbase.track.trajectory import (
    BodyExtent,
    LocomotionStats,
    body_extent,
    camera_height,
    camera_to_world,
    fill_path,
    locomotion_stats,
    path_length,
    root_from_box,
    root_of_box,
    speed_window_frames,
    theil_sen_slope,
    travel_direction,
    travel_log_prior,
    travel_speed,
)
from motionbase.vision.synthetic import render_sequence

SIZE = (200, 200)
FOCAL = default_focal(SIZE[0])


# ------------------------------------------------------------------------------------ Theil–Sen


def _theil_sen_loop(t, y):
    s = [(y[j] - y[i]) / (t[j] - t[i]) for i in range(len(t)) for j in range(i + 1, len(t)) if t[j] != t[i]]
    return float(np.median(s)) if len(s) % 2 else float(sorted(s)[len(s) // 2 - 1])  # torch's lower median


def test_theil_sen_matches_a_pair_loop_and_batches():
    g = torch.Generator().manual_seed(0)
    t = torch.cumsum(torch.rand(4, 9, generator=g, dtype=torch.float64) + 0.1, -1)
    y = torch.randn(4, 9, generator=g, dtype=torch.float64)
    got = theil_sen_slope(t, y)
    for b in range(4):
        assert float(got[b]) == pytest.approx(_theil_sen_loop(t[b].tolist(), y[b].tolist()), abs=1e-12)
        assert float(theil_sen_slope(t[b], y[b])) == float(got[b])


def test_theil_sen_ignores_an_outlier_and_equal_times():
    t = torch.arange(10.0, dtype=torch.float64)
    y = 0.3 * t + 1.0
    y[4] = 50.0
    assert float(theil_sen_slope(t, y)) == pytest.approx(0.3, abs=1e-12)
    t2 = torch.tensor([0.0, 0.0, 1.0, 2.0], dtype=torch.float64)
    assert float(theil_sen_slope(t2, 2 * t2)) == pytest.approx(2.0)
    with pytest.raises(ShapeError, match="same shape"):
        theil_sen_slope(t, y[:3])
    with pytest.raises(ShapeError, match="at least 2"):
        theil_sen_slope(t[:1], y[:1])


# ---------------------------------------------------------------------------------- the body


def test_body_extent_against_a_loop(dtype):
    g = torch.Generator().manual_seed(1)
    joints = torch.randn(3, 6, 3, generator=g, dtype=torch.float64).to(dtype)
    start, end = torch.tensor([0, 1, 2, 0]), torch.tensor([1, 2, 3, 5])
    radius = torch.tensor([0.1, 0.05, 0.2, 0.02])
    e = body_extent(joints, start, end, radius)
    for n in range(3):
        rel = (joints[n] - joints[n, 0]).double()
        ys = [min(rel[a, 1], rel[b, 1]) - r for a, b, r in zip(start, end, radius.double())]
        ye = [max(rel[a, 1], rel[b, 1]) + r for a, b, r in zip(start, end, radius.double())]
        xs = [min(rel[a, 0], rel[b, 0]) - r for a, b, r in zip(start, end, radius.double())]
        xe = [max(rel[a, 0], rel[b, 0]) + r for a, b, r in zip(start, end, radius.double())]
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        assert float(e.up[n]) == pytest.approx(-float(min(ys)), abs=tol)
        assert float(e.down[n]) == pytest.approx(float(max(ye)), abs=tol)
        assert float(e.left[n]) == pytest.approx(-float(min(xs)), abs=tol)
        assert float(e.right[n]) == pytest.approx(float(max(xe)), abs=tol)
        assert float(e.height[n]) == pytest.approx(float(e.up[n] + e.down[n]))
    assert e.up.dtype == dtype and e[1].up.shape == ()
    with pytest.raises(ShapeError, match="joints"):
        body_extent(torch.zeros(4, 2), start, end, radius)
    with pytest.raises(ShapeError, match="one shape"):
        body_extent(joints, start, end[:2], radius)


def _box_of(root, extent, camera):
    """The forward model root_from_box inverts: where a body at ``root`` puts its silhouette's box."""
    X, Y, Z = root
    f = camera.focal
    cx, cy = camera.principal_point
    depth = Z if camera.perspective else camera.depth
    k = f / depth
    u, v = cx + f * X / depth, cy + f * Y / depth
    y0 = v - k * extent.up + 0.5
    y1 = y0 + k * (extent.up + extent.down) - 1
    uc = u + 0.5 * k * (extent.right - extent.left)
    half = 0.5 * k * (extent.left + extent.right) - 0.5
    return [uc - half, y0, uc + half, y1]


@pytest.mark.parametrize("perspective", [True, False])
def test_root_from_box_inverts_the_projection_and_batches(perspective):
    camera = ImageCamera((240, 320), 300.0) if perspective else ImageCamera((240, 320), 300.0, perspective=False,
                                                                            depth=5.0)
    g = torch.Generator().manual_seed(2)
    roots = torch.stack([torch.randn(6, generator=g, dtype=torch.float64) * 0.5,
                         torch.randn(6, generator=g, dtype=torch.float64) * 0.2,
                         4 + torch.rand(6, generator=g, dtype=torch.float64) * 4], -1)
    if not perspective:
        roots[:, 2] = 5.0
    ext = BodyExtent(*(0.3 + torch.rand(4, 6, generator=g, dtype=torch.float64)))
    boxes = torch.tensor([_box_of(roots[i].tolist(), ext[i], camera) for i in range(6)], dtype=torch.float64)
    got = root_from_box(boxes, ext, camera)
    torch.testing.assert_close(got, roots, atol=1e-9, rtol=0)
    for i in range(6):
        torch.testing.assert_close(root_from_box(boxes[i], ext[i], camera), got[i], atol=0, rtol=0)
    with pytest.raises(ShapeError, match="box"):
        root_from_box(torch.zeros(3), ext[0], camera)


@pytest.mark.parametrize("perspective", [True, False])
def test_root_of_box_is_root_from_box_bit_for_bit(perspective):
    """The float path the tracker places its one box a frame with equals the tensor path exactly,
    on integer boxes of three image sizes and float32 extents (as the tracker's bodies give them)."""
    g = torch.Generator().manual_seed(4)
    for H, W in ((144, 180), (480, 640), (1080, 1920)):
        camera = (ImageCamera((H, W), default_focal(H)) if perspective
                  else ImageCamera((H, W), 900.0, perspective=False, depth=5.0))
        n = 4000
        x0 = torch.randint(0, W - 1, (n,), generator=g)
        y0 = torch.randint(0, H - 1, (n,), generator=g)
        x1 = x0 + (torch.rand(n, generator=g) * (W - 1 - x0)).long()
        y1 = y0 + (torch.rand(n, generator=g) * (H - 1 - y0)).long()
        boxes = torch.stack([x0, y0, x1, y1], -1).double()
        ext = (0.05 + 1.2 * torch.rand(4, n, generator=g)).float().double()  # float32 values
        want = root_from_box(boxes, BodyExtent(*ext), camera)
        got = torch.tensor([root_of_box(boxes[i].tolist(), *ext[:, i].tolist(), camera) for i in range(n)],
                           dtype=torch.float64)
        assert torch.equal(got, want)


def test_the_tracker_places_a_zero_extent_as_the_tensor_path_does(walk_model):
    """A zero extent divides by zero: the float path raises, and the tracker's root is the tensor
    path's (inf or NaN), not an error."""
    from motionbase.track.tracker import Tracker

    tr = Tracker(walk_model)
    mask = torch.zeros(SIZE, dtype=torch.bool)
    mask[40:160, 80:120] = True
    obs = tr.observe(mask)
    camera = ImageCamera(SIZE, 300.0)
    zero = BodyExtent(*(torch.zeros((), dtype=torch.float64) for _ in range(4)))
    with pytest.raises(ZeroDivisionError):
        root_of_box(obs.bbox, 0.0, 0.0, 0.0, 0.0, camera)
    want = root_from_box(torch.tensor(obs.bbox, dtype=torch.float64), zero, camera)
    got = tr.root(obs, zero, camera)
    assert torch.equal(torch.isnan(got), torch.isnan(want)) and torch.equal(got[~torch.isnan(got)], want[~torch.isnan(want)])
    assert tr.place(obs, camera) is not None  # its own nominal extent places it


def test_the_rendered_walk_is_placed_where_it_walks(walk_model, heldout_walk):
    """The tracker's own body rendered walking through the scene: the box and the pose's extent (its
    base-space projection) place the root to within 4 % of its depth (perspective: near limbs look
    bigger than far ones) and give the direction of travel to within 3°."""
    from motionbase.track.tracker import Tracker

    tr = Tracker(walk_model)
    poses = heldout_walk.motion.poses[40:80]
    for deg in (0, 45, 90, 180):
        seq = render_sequence(walk_model.skeleton, poses, math.radians(deg), 25, image_size=SIZE, focal=FOCAL,
                              root_motion=True)
        x, _ = walk_model.amc_to_base(seq.poses)
        ext = tr.extent(x, seq.heading.to(walk_model.dtype))
        roots = torch.stack([tr.root(tr.observe(seq.masks[t]), ext[t], seq.camera) for t in range(40)])
        gt = seq.joints_camera[:, 0].double()
        err = (roots - gt).norm(dim=-1)
        assert float(err.median()) < 0.04 * float(gt[:, 2].mean()), (deg, err)
        assert float((roots - gt)[:, 0].abs().median()) < 0.05  # across the image: a few centimetres
        t = torch.arange(40, dtype=torch.float64) / 25
        d = travel_direction(t, roots)
        truth = travel_direction(t, gt)
        assert bool(d.active), d
        assert abs(math.remainder(float(d.heading - truth.heading), 2 * math.pi)) < math.radians(3), (deg, d, truth)
        assert abs(math.remainder(float(truth.heading) - math.radians(deg), 2 * math.pi)) < math.radians(10)


def test_root_motion_follows_the_heading(walk_model, heldout_walk):
    poses = heldout_walk.motion.poses[40:60]
    for deg, axis, sign in ((0, 2, -1), (90, 0, 1), (180, 2, 1), (-90, 0, -1)):
        seq = render_sequence(walk_model.skeleton, poses, math.radians(deg), 25, image_size=SIZE, focal=FOCAL,
                              root_motion=True)
        root = seq.joints_camera[:, 0]
        travel = root[-1] - root[0]
        # facing the camera (0°) walks towards it (−z), 90° to the image right (+x)
        assert sign * float(travel[axis]) > 0.5, (deg, travel)
        assert abs(float(travel[2 - axis])) < 0.25 * abs(float(travel[axis])), (deg, travel)
        assert abs(float(seq.joints_camera[10, 0, 0])) < 1e-9  # the middle frame's root is on the camera's axis
        assert seq.camera.perspective and seq.camera.focal == FOCAL
    centred = render_sequence(walk_model.skeleton, poses, math.radians(45), 25, image_size=SIZE)
    assert not centred.camera.perspective and centred.camera.depth == 5.0


# ------------------------------------------------------------------------------------- travel


def _line(heading, speed, n=25, fps=25.0, noise=0.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(n, dtype=torch.float64) / fps
    v = torch.tensor([math.sin(heading), 0.0, -math.cos(heading)], dtype=torch.float64) * speed
    p = torch.tensor([0.2, 0.1, 5.0], dtype=torch.float64) + t[:, None] * v
    return t, p + noise * torch.randn(n, 3, generator=g, dtype=torch.float64)


def test_travel_direction_of_straight_lines_and_batches():
    heads = [0.0, 0.5, math.pi / 2, 2.5, math.pi, -1.2]
    ts, ps = zip(*[_line(h, 1.3, noise=0.02, seed=k) for k, h in enumerate(heads)])
    batch = travel_direction(torch.stack(ts), torch.stack(ps))
    for k, h in enumerate(heads):
        one = travel_direction(ts[k], ps[k])
        assert float(one.heading) == float(batch.heading[k]) and float(one.sigma) == float(batch.sigma[k])
        assert abs(math.remainder(float(one.heading) - h, 2 * math.pi)) < 4 * float(one.sigma) + 1e-9
        assert float(one.speed) == pytest.approx(1.3, rel=0.05) and bool(one.active) and int(one.n) == 25
    clean = travel_direction(*_line(0.7, 1.0))
    assert float(clean.heading) == pytest.approx(0.7, abs=1e-12) and float(clean.sigma) < 1e-9


def test_travel_sigma_is_calibrated():
    """Over many noisy walks the reported standard error matches the spread of the estimates."""
    est = [travel_direction(*_line(0.3, 1.0, noise=0.05, seed=s)) for s in range(300)]
    h = torch.tensor([float(e.heading) for e in est])
    sig = torch.tensor([float(e.sigma) for e in est])
    spread = float((h - 0.3).pow(2).mean().sqrt())
    assert 0.6 < spread / float(sig.median()) < 1.6, (spread, float(sig.median()))


def test_travel_falls_silent():
    standing = travel_direction(*_line(0.0, 0.0, noise=0.01))
    assert not bool(standing.active) and float(standing.speed) < 0.4
    slow = travel_direction(*_line(1.0, 0.3))
    assert not bool(slow.active)
    assert bool(travel_direction(*_line(1.0, 0.3), min_speed=0.2).active)
    few = travel_direction(*(x[:4] for x in _line(1.0, 1.3)))
    assert not bool(few.active) and int(few.n) == 4
    noisy = travel_direction(*_line(1.0, 0.5, noise=0.3))
    assert not bool(noisy.active) and float(noisy.sigma) > math.radians(15)
    one = travel_direction(torch.zeros(1, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    assert not bool(one.active) and math.isinf(float(one.sigma))
    t, p = _line(1.0, 1.0)
    with pytest.raises(ShapeError, match="positions must have shape"):
        travel_direction(t, p[:5])
    for bad in (2, 2.5, True):
        with pytest.raises(ConfigError, match="min_points"):
            travel_direction(t, p, min_points=bad)
    with pytest.raises(ConfigError, match="min_speed"):
        travel_direction(t, p, min_speed=-1)
    with pytest.raises(ConfigError, match="max_sigma"):
        travel_direction(t, p, max_sigma=math.nan)


def test_travel_log_prior_is_a_von_mises_log_density():
    from scipy.stats import vonmises

    stats = LocomotionStats(True, 1.0, 1.2, 0.05, 0.08, 1.0, 0.4, 100)
    h = torch.linspace(-math.pi, math.pi, 41, dtype=torch.float64)
    got = travel_log_prior(h, 0.4, 0.06, stats)
    kappa = 1 / (0.06 ** 2 + 0.08 ** 2)
    ref = vonmises.logpdf(h.numpy(), kappa, loc=0.45) - vonmises.logpdf(0.45, kappa, loc=0.45)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-8)


# -------------------------------------------------------------------------------- from mocap


def _trial(facing_offset, speed, sway=0.05, n=200, fps=25.0, turn=0.0):
    t = torch.arange(n, dtype=torch.float64) / fps
    travel = 0.4 + turn * t
    step = speed / fps * torch.stack([torch.sin(travel), torch.zeros(n, dtype=torch.float64), torch.cos(travel)], -1)
    pos = torch.cumsum(step, 0)
    heading = travel + facing_offset + sway * torch.sin(2 * math.pi * 1.0 * t)
    return heading, pos


def test_locomotion_stats_of_a_walk_a_stand_and_a_shuffle():
    h, p = _trial(0.1, 1.3)
    s = locomotion_stats([h], [p], 25.0)
    assert s.travels and s.moving_fraction == 1.0
    assert s.offset == pytest.approx(0.1, abs=0.01) and s.speed == pytest.approx(1.3, rel=0.01)
    assert math.radians(1) <= s.spread < 0.06  # the sway of ±0.05 rad, robustly
    assert s.frames == 200 - 2 * 13 + 1 - 1 + 1 or s.frames > 150
    stand = locomotion_stats([h], [p * 0.01], 25.0)
    assert not stand.travels and stand.moving_fraction == 0.0
    g = torch.Generator().manual_seed(0)
    shuffle = locomotion_stats([torch.rand(200, generator=g, dtype=torch.float64) * 6.28], [p], 25.0)
    assert not shuffle.travels and shuffle.moving_fraction == 1.0  # moves, but faces anywhere
    assert LocomotionStats.from_dict(s.to_dict()) == s
    with pytest.raises(ConfigError, match="longer than the 1 s travel window"):
        locomotion_stats([h[:20]], [p[:20]], 25.0)
    with pytest.raises(ShapeError, match="position sequences"):
        locomotion_stats([h], [], 25.0)
    with pytest.raises(ShapeError, match="positions\\[0\\]"):
        locomotion_stats([h], [p[:5]], 25.0)
    for bad in (0, -1, math.inf, True):
        with pytest.raises(ConfigError, match="fps"):
            locomotion_stats([h], [p], bad)
    for d, match in (({**s.to_dict(), "spread": -1.0}, "positive"), ({"travels": True}, "lack"),
                     ({**s.to_dict(), "frames": 1.5}, "frames"), ({**s.to_dict(), "travels": 1}, "travels"), ([], "mapping")):
        with pytest.raises(ConfigError, match=match):
            LocomotionStats.from_dict(d)


def test_the_walking_models_facing_follows_its_travel(walk_model):
    loc = walk_model.locomotion
    assert loc is not None and loc.travels
    assert abs(loc.offset) < math.radians(3) and math.radians(1) < loc.spread < math.radians(8)
    assert 0.8 < loc.speed < 1.8


# ------------------------------------------------------------------------------- whole paths


def test_fill_path_against_numpy_interp():
    g = torch.Generator().manual_seed(3)
    root = torch.randn(12, 3, generator=g, dtype=torch.float64)
    measured = torch.tensor([0, 0, 1, 1, 0, 0, 0, 1, 0, 1, 1, 0], dtype=torch.bool)
    root[~measured] = math.nan
    got = fill_path(root, measured)
    k = measured.nonzero().flatten().numpy()
    for c in range(3):
        np.testing.assert_allclose(got[:, c].numpy(), np.interp(np.arange(12), k, root[k, c].numpy()), atol=1e-12)
    assert torch.isnan(fill_path(root, torch.zeros(12, dtype=torch.bool))).all()


def test_path_length_keeps_a_straight_walk_and_smooths_jitter():
    t, p = _line(0.8, 1.2, n=50)
    measured = torch.ones(50, dtype=torch.bool)
    dist, speed = path_length(p, measured, 25.0)
    assert dist == pytest.approx(1.2 * 49 / 25, rel=1e-9) and speed == pytest.approx(1.2, rel=1e-9)
    _, noisy = _line(0.8, 1.2, n=50, noise=0.03)
    raw = float((noisy[1:, [0, 2]] - noisy[:-1, [0, 2]]).norm(dim=-1).sum())
    d2, _ = path_length(noisy, measured, 25.0)
    assert abs(d2 - dist) < 0.1 * dist < raw - dist  # the raw steps' sum overshoots; the smoothed one does not
    gaps = measured.clone()
    gaps[10:20] = False
    assert path_length(p, gaps, 25.0)[0] == pytest.approx(dist, rel=1e-9)
    assert path_length(p, torch.zeros(50, dtype=torch.bool), 25.0) == (0.0, 0.0)
    with pytest.raises(ConfigError, match="fps"):
        path_length(p, measured, 0)


def _travel_speed_loop(root, measured, fps, window, min_fraction=0.5):
    """Each frame's window read one frame at a time, the slopes by the pair loop (the test's reference)."""
    T = root.shape[0]
    h = max(1, int(round(0.5 * window * fps)))
    need = max(5, math.ceil(min_fraction * (2 * h + 1)))
    out = np.full(T, np.nan)
    for t in range(T):
        ks = [k for k in range(t - h, t + h + 1) if 0 <= k < T and measured[k]]
        if len(ks) >= need:
            tt = [(k - t) / fps for k in ks]
            vx = _theil_sen_loop(tt, [float(root[k, 0]) for k in ks])
            vz = _theil_sen_loop(tt, [float(root[k, 2]) for k in ks])
            out[t] = math.hypot(vx, vz)
    return out


def test_travel_speed_against_a_window_loop():
    g = torch.Generator().manual_seed(5)
    T, fps = 60, 25.0
    t = torch.arange(T, dtype=torch.float64) / fps
    speed = 1.0 + 2.0 * (t / t[-1])  # a walk that speeds up into a run
    x = torch.cumsum(speed, 0) / fps
    root = torch.stack([0.8 * x, 0.1 * torch.randn(T, generator=g, dtype=torch.float64), 5.0 - 0.6 * x], 1)
    root = root + 0.02 * torch.randn(T, 3, generator=g, dtype=torch.float64)
    root[17, 0] += 2.0  # a bad frame: Theil–Sen ignores it
    measured = torch.rand(T, generator=g) > 0.2
    measured[40:52] = False  # a gap longer than half a window
    for window, frac in ((1.0, 0.5), (0.4, 0.9)):
        want = _travel_speed_loop(root, measured, fps, window, frac)
        got = travel_speed(root, measured, fps, window, frac)
        assert got.dtype == torch.float64 and got.shape == (T,)
        np.testing.assert_allclose(got.numpy(), want, atol=1e-12, equal_nan=True)
        torch.testing.assert_close(travel_speed(root, measured, fps, window, frac, chunk=7), got, equal_nan=True,
                                   atol=0, rtol=0)
        assert torch.isnan(got[44:48]).all()  # the gap's middle: too few measured frames
        if window == 1.0:
            assert torch.isfinite(got[20:30]).all()
            torch.testing.assert_close(got[25:35], speed[25:35], atol=0.15, rtol=0)  # about the path's own speed
    assert speed_window_frames(1.0, 25.0) == 25 and speed_window_frames(0.01, 25.0) == 3
    # the speed of a straight walk at 1.3 m/s, the unmeasured frames' garbage not read
    _, line = _line(0.8, 1.3, n=40)
    line[::3] = math.nan
    every = torch.ones(40, dtype=torch.bool)
    every[::3] = False
    torch.testing.assert_close(travel_speed(line, every, 25.0)[10:30], torch.full((20,), 1.3, dtype=torch.float64))
    assert travel_speed(torch.zeros(0, 3), torch.zeros(0, dtype=torch.bool), 25.0).shape == (0,)
    assert torch.isnan(travel_speed(line, torch.zeros(40, dtype=torch.bool), 25.0)).all()
    for kw, match in (({"fps": 0}, "fps must be a positive finite number"),
                      ({"window": math.inf}, "window must be a positive finite number"),
                      ({"min_fraction": 0}, r"min_fraction must be a number in \(0, 1\]"),
                      ({"chunk": 0}, "chunk must be an int >= 1")):
        with pytest.raises(ConfigError, match=match):
            travel_speed(line, every, **{"fps": 25.0, **kw})
    with pytest.raises(ShapeError):
        travel_speed(line, every[:10], 25.0)


def test_world_frame_and_camera_height():
    root = torch.tensor([[0.5, 0.1, 4.0], [0.6, 0.05, 3.9]], dtype=torch.float64)
    w = camera_to_world(root, 1.2)
    torch.testing.assert_close(w, torch.tensor([[0.5, 1.1, -4.0], [0.6, 1.15, -3.9]], dtype=torch.float64))
    down = torch.tensor([0.95, 1.0], dtype=torch.float64)
    measured = torch.tensor([True, True])
    assert camera_height(root, down, measured) == pytest.approx(float(torch.tensor([1.05, 1.05]).median()))
    assert camera_height(root, down, torch.tensor([False, False])) is None
