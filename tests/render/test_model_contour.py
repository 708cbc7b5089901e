"""Tests of the image-free model contour (motionbase.render.contour)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.render.contour import (
    DEFAULT_KEEP_MARGIN_PX,
    DEFAULT_NEWTON_STEPS,
    ContourPoints,
    ContourSettings,
    ModelContour,
    OutlineSamples,
    model_contour_points,
    union_outline_samples,
)
from motionbase.render.silhouette import DEFAULT_THRESHOLD, convolution_kernel, render_silhouette, segment_field

F64 = torch.float64


# --------------------------------------------------------------------------------------------------
# Helpers and independent references
# --------------------------------------------------------------------------------------------------
def field_and_grad(points, a, b, rad, threshold=DEFAULT_THRESHOLD):
    kern = convolution_kernel(a, b, rad, threshold)
    return segment_field(points, a, b, kern.sigma, kern.weight, return_grad=True)


def iso_distance(points, a, b, rad, threshold=DEFAULT_THRESHOLD):
    """First-order distance |F − T| / |∇F| of each point to the iso-curve F = T (pixels)."""
    fg = field_and_grad(points, a, b, rad, threshold)
    return (fg.value - threshold).abs() / fg.grad.norm(dim=-1)


def np_point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    den = float(d @ d)
    t = 0.0 if den == 0.0 else min(1.0, max(0.0, float((p - a) @ d) / den))
    return float(np.linalg.norm(p - (a + t * d)))


def np_capsule_outline_point(a: np.ndarray, b: np.ndarray, rho: float, ell: float) -> np.ndarray:
    """Walk the capsule outline: side +n, cap around b, side −n, cap around a."""
    d = b - a
    length = float(np.linalg.norm(d))
    e = d / length if length > 1e-6 else np.array([1.0, 0.0])
    n = np.array([-e[1], e[0]])
    if ell < length:
        return a + rho * n + ell * e
    ell -= length
    if ell < math.pi * rho:
        phi = ell / rho
        return b + rho * (math.cos(phi) * n + math.sin(phi) * e)
    ell -= math.pi * rho
    if ell < length:
        return b - rho * n - ell * e
    ell -= length
    phi = ell / rho
    return a - rho * (math.cos(phi) * n + math.sin(phi) * e)


def dense_iso_crossings(field: np.ndarray, threshold: float) -> np.ndarray:
    """Sub-pixel points where F − T changes sign along grid edges (linear interpolation)."""
    g = field - threshold
    pts = []
    h, w = g.shape
    for i in range(h):
        for j in range(w):
            if j + 1 < w and g[i, j] * g[i, j + 1] < 0:
                t = g[i, j] / (g[i, j] - g[i, j + 1])
                pts.append((j + t, i))
            if i + 1 < h and g[i, j] * g[i + 1, j] < 0:
                t = g[i, j] / (g[i, j] - g[i + 1, j])
                pts.append((j, i + t))
    return np.array(pts)


def bent_limb():
    """Two connected segments (an arm bent at the elbow) plus a crossing one."""
    a = torch.tensor([[[10.0, 12.0], [34.0, 14.0], [20.0, 4.0]]], dtype=F64)
    b = torch.tensor([[[34.0, 14.0], [44.0, 34.0], [24.0, 30.0]]], dtype=F64)
    rad = torch.tensor([4.0, 3.5, 2.5], dtype=F64)
    return a, b, rad


# --------------------------------------------------------------------------------------------------
# Outline samples and keep test
# --------------------------------------------------------------------------------------------------
def test_outline_samples_match_naive_loop():
    a, b, rad = bent_limb()
    b[0, 2] = a[0, 2]  # make the crossing segment a disc
    m = 24
    out = union_outline_samples(a, b, rad, samples_per_segment=m)
    assert isinstance(out, OutlineSamples)
    s = a.shape[1]
    assert out.points.shape == (1, s * m, 2) and out.kept.shape == (1, s * m) and out.param.shape == (s * m,)
    an, bn, rn = a[0].numpy(), b[0].numpy(), rad.numpy()
    for k in range(s * m):
        seg, j = divmod(k, m)
        length = float(np.linalg.norm(bn[seg] - an[seg]))
        perim = 2 * length + 2 * math.pi * rn[seg]
        ell = (j + 0.5) / m * perim
        np.testing.assert_allclose(out.points[0, k].numpy(), np_capsule_outline_point(an[seg], bn[seg], rn[seg], ell),
                                   atol=1e-12)
        assert out.weights[0, k].item() == pytest.approx(perim / m, rel=1e-13)
        kept = True
        for other in range(s):
            if other == seg:
                continue
            dist = np_point_segment_distance(out.points[0, k].numpy(), an[other], bn[other])
            limit = rn[other] + DEFAULT_KEEP_MARGIN_PX if other < seg else rn[other] - DEFAULT_KEEP_MARGIN_PX
            kept &= dist >= limit
        assert bool(out.kept[0, k]) == kept, k
    assert 0 < int(out.kept.sum()) < s * m


def test_shared_outline_is_kept_once():
    # an L of two segments sharing the corner: the union outline length is known in closed form
    rho, l1, l2 = 2.0, 20.0, 16.0
    a = torch.tensor([[[0.0, 0.0], [l1, 0.0]]], dtype=F64)
    b = torch.tensor([[[l1, 0.0], [l1, l2]]], dtype=F64)
    m = 400
    out = model_contour_points(a, b, torch.tensor([rho, rho], dtype=F64), samples_per_segment=m, newton_steps=0)
    # outer sides l1 + l2, inner sides (l1 − ρ) + (l2 − ρ), two free caps πρ each, outer corner arc πρ/2
    expected = 2 * l1 + 2 * l2 - 2 * rho + 2.5 * math.pi * rho
    spacing = (2 * l1 + 2 * math.pi * rho) / m
    assert out.outline_length.item() == pytest.approx(expected, abs=3 * spacing)
    # two identical capsules: the outline is kept by the first one only
    same = union_outline_samples(a[:, :1].expand(1, 2, 2), b[:, :1].expand(1, 2, 2), torch.tensor([rho, rho], dtype=F64),
                                 samples_per_segment=16)
    assert same.kept[0, :16].all() and not same.kept[0, 16:].any()


# --------------------------------------------------------------------------------------------------
# Contour points
# --------------------------------------------------------------------------------------------------
def test_single_long_segment_points_on_iso_curve_at_radius():
    rho = 3.0
    a = torch.tensor([[[5.0, 20.0]]], dtype=F64)
    b = torch.tensor([[[105.0, 40.0]]], dtype=F64)
    rad = torch.tensor([rho], dtype=F64)
    out = model_contour_points(a, b, rad, r=80, newton_steps=6)
    assert isinstance(out, ContourPoints)
    assert out.points.shape == (1, 80, 2) and out.valid.all() and (out.segment == 0).all()
    dist = iso_distance(out.points, a, b, rad)
    assert dist.max().item() < 1e-4
    fg = field_and_grad(out.points, a, b, rad)
    torch.testing.assert_close(fg.value, torch.full_like(fg.value, DEFAULT_THRESHOLD), atol=1e-8, rtol=0)
    # in the middle part of the segment the outline is at distance ρ from the axis
    d = (b - a)[0, 0]
    t = ((out.points[0] - a[0, 0]) @ d) / (d @ d)
    mid = (t > 0.25) & (t < 0.75)  # ≥ 25 px = 9σ from the ends, where the ends no longer matter
    assert mid.sum() > 30
    axis_dist = torch.stack([torch.tensor(np_point_segment_distance(p.numpy(), a[0, 0].numpy(), b[0, 0].numpy()))
                             for p in out.points[0, mid]])
    torch.testing.assert_close(axis_dist, torch.full_like(axis_dist, rho), atol=1e-8, rtol=0)
    # the default two Newton steps land within a small fraction of a pixel (worst at the free tips,
    # where the capsule overshoots the iso-curve by up to ρ)
    default = model_contour_points(a, b, rad, r=80)
    assert DEFAULT_NEWTON_STEPS == 2
    assert iso_distance(default.points, a, b, rad).max().item() < 0.1 * rho


def test_overlapping_segments_points_outside_other_capsules_and_on_iso_curve():
    # two long limbs crossing in their middles (an X) and a third overlapping one end
    a = torch.tensor([[[0.0, 0.0], [0.0, 40.0], [38.0, 38.0]]], dtype=F64)
    b = torch.tensor([[[60.0, 40.0], [60.0, 0.0], [50.0, 60.0]]], dtype=F64)
    rad = torch.tensor([4.0, 3.0, 3.5], dtype=F64)
    m, r = 64, 96
    out = model_contour_points(a, b, rad, r=r, samples_per_segment=m, newton_steps=6)
    an, bn, rn = a[0].numpy(), b[0].numpy(), rad.numpy()
    perim = [2 * np.linalg.norm(bn[s] - an[s]) + 2 * math.pi * rn[s] for s in range(3)]
    for j in range(r):
        seg = int(out.segment[0, j])
        p0 = out.initial[0, j].numpy()
        # the initial point is on its own capsule outline ...
        assert np_point_segment_distance(p0, an[seg], bn[seg]) == pytest.approx(rn[seg], abs=1e-9)
        # ... and outside every other capsule, up to the margin and half a sample's arc
        for other in range(3):
            if other != seg:
                slack = DEFAULT_KEEP_MARGIN_PX + 0.5 * perim[seg] / m
                assert np_point_segment_distance(p0, an[other], bn[other]) >= rn[other] - slack
    assert iso_distance(out.points, a, b, rad).max().item() < 1e-4
    # refined points never lie inside the middle part of any capsule (where F > T): more than 4σ from
    # both ends of a segment its own field alone is ≥ T·(1 − 3e-5) at distance ρ − 1e-3
    sigma = convolution_kernel(a, b, rad).sigma[0].numpy()
    checked = 0
    for p in out.points[0].numpy():
        for s in range(3):
            d = bn[s] - an[s]
            length = float(np.linalg.norm(d))
            along = float((p - an[s]) @ d) / length
            if 4 * sigma[s] < along < length - 4 * sigma[s]:
                checked += 1
                assert np_point_segment_distance(p, an[s], bn[s]) > rn[s] - 1e-3
    assert checked > 30


def test_contour_agrees_with_dense_render_iso_contour():
    a, b, rad = bent_limb()
    h, w = 46, 54
    field = render_silhouette(a, b, rad, (h, w), return_field=True).field[0].numpy()
    ref = dense_iso_crossings(field, DEFAULT_THRESHOLD)  # sub-pixel iso points of the dense image
    out = model_contour_points(a, b, rad, r=400, samples_per_segment=96, newton_steps=4)
    pts = out.points[0].numpy()
    dists = np.linalg.norm(ref[:, None, :] - pts[None, :, :], axis=-1)  # (crossings, r)
    spacing = out.outline_length.item() / 400
    # every returned point is close to the dense iso-contour (crossings lie ≤ 1 px apart) ...
    assert dists.min(0).max() < 0.75
    # ... and every dense iso-contour point is close to a returned point (Hausdorff-like)
    assert dists.min(1).max() < 0.5 * spacing + 0.75
    # the dense field, bilinearly interpolated at the returned points, is T there
    x, y = pts[:, 0], pts[:, 1]
    j0, i0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - j0, y - i0
    interp = ((1 - fy) * ((1 - fx) * field[i0, j0] + fx * field[i0, j0 + 1])
              + fy * ((1 - fx) * field[i0 + 1, j0] + fx * field[i0 + 1, j0 + 1]))
    slope = 2 * DEFAULT_THRESHOLD * math.log(1 / DEFAULT_THRESHOLD) / rad.max().item()  # |∇F| at the outline
    assert np.abs(interp - DEFAULT_THRESHOLD).max() < 0.2 * slope  # i.e. within ~0.2 px (bilinear error ~0.1)
    assert iso_distance(out.points, a, b, rad).max().item() < 1e-4


def test_zero_length_segment_gives_evenly_spaced_circle():
    rho = 5.0
    c = torch.tensor([[[20.0, 15.0]]], dtype=F64)
    r = 64
    out = model_contour_points(c, c.clone(), torch.tensor([rho], dtype=F64), r=r, samples_per_segment=4)
    rel = out.points[0] - c[0, 0]
    torch.testing.assert_close(rel.norm(dim=-1), torch.full((r,), rho, dtype=F64), atol=1e-12, rtol=0)
    ang = torch.atan2(rel[:, 1], rel[:, 0])
    # consecutive points turn by the same angle 2π/r (one consistent orientation)
    step = torch.remainder(ang[1:] - ang[:-1], 2 * math.pi)
    step = torch.minimum(step, 2 * math.pi - step)
    torch.testing.assert_close(step, torch.full((r - 1,), 2 * math.pi / r, dtype=F64), atol=1e-12, rtol=0)
    turn = torch.remainder(ang[1:] - ang[:-1], 2 * math.pi)
    assert (turn < math.pi).all() or (turn > math.pi).all()
    assert out.num_kept.item() == 4 and out.points.unique(dim=1).shape[1] == r


def test_fewer_kept_samples_than_points_spread_evenly():
    # a long segment with only 8 samples for 50 points: points are distinct and evenly spaced in arc
    a = torch.tensor([[[0.0, 0.0]]], dtype=F64)
    b = torch.tensor([[[40.0, 0.0]]], dtype=F64)
    rho = 2.0
    out = model_contour_points(a, b, torch.tensor([rho], dtype=F64), r=50, samples_per_segment=8, newton_steps=0)
    perim = 80.0 + 2 * math.pi * rho
    assert out.outline_length.item() == pytest.approx(perim)
    p = out.initial[0]
    # points on the straight sides are P/r apart
    on_side = (p[:, 0] > 0) & (p[:, 0] < 40)
    side_pts = p[on_side & (p[:, 1] > 0)]
    gaps = side_pts[1:, 0] - side_pts[:-1, 0]
    torch.testing.assert_close(gaps, torch.full_like(gaps, perim / 50), atol=1e-12, rtol=0)
    assert out.points.unique(dim=1).shape[1] == 50


def test_no_kept_samples_falls_back_and_flags_invalid():
    # one sample per capsule (at half its perimeter: b − ρn), each inside the other capsule
    a = torch.tensor([[[-10.0, 0.0], [10.0, -3.0]]], dtype=F64)
    b = torch.tensor([[[10.0, 0.0], [10.0, -0.5]]], dtype=F64)
    rad = torch.tensor([1.0, 0.5], dtype=F64)
    smp = union_outline_samples(a, b, rad, samples_per_segment=1)
    torch.testing.assert_close(smp.points[0], torch.tensor([[10.0, -1.0], [10.5, -0.5]], dtype=F64))
    assert not smp.kept.any()
    out = model_contour_points(a, b, rad, r=6, samples_per_segment=1)
    assert out.num_kept.item() == 0 and not out.valid.any()
    assert out.outline_length.item() == 0.0 and torch.isfinite(out.points).all()
    good = model_contour_points(a, b, rad, r=6, samples_per_segment=16)
    assert good.valid.all() and good.num_kept.item() > 0


def test_points_are_ordered_by_segment():
    a, b, rad = bent_limb()
    out = model_contour_points(a, b, rad, r=64)
    seg = out.segment[0]
    assert (seg[1:] >= seg[:-1]).all() and set(seg.tolist()) == {0, 1, 2}


def test_newton_step_is_clamped():
    a, b, rad = bent_limb()
    out = model_contour_points(a, b, rad, r=32, newton_steps=3, max_step=0.1)
    moved = (out.points - out.initial).norm(dim=-1)
    assert moved.max().item() <= 3 * 0.1 + 1e-12
    assert moved.max().item() > 0.1  # some points really needed the steps


def test_batched_equals_per_item():
    gen = torch.Generator().manual_seed(11)
    a = torch.rand(4, 5, 2, generator=gen, dtype=F64) * 40
    b = a + torch.randn(4, 5, 2, generator=gen, dtype=F64) * 10
    b[1, 2] = a[1, 2]  # a zero-length segment in one item
    rad = torch.rand(4, 5, generator=gen, dtype=F64) * 2 + 1.5
    batched = model_contour_points(a, b, rad, r=40)
    for i in range(4):
        single = model_contour_points(a[i:i + 1], b[i:i + 1], rad[i], r=40)
        for name in ("points", "initial", "segment", "valid", "outline_length", "num_kept"):
            torch.testing.assert_close(getattr(batched, name)[i:i + 1], getattr(single, name), atol=1e-12, rtol=0)


def test_device_dtype(device, dtype):
    a, b, rad = bent_limb()
    ref = model_contour_points(a, b, rad, r=48, newton_steps=4)
    a2, b2, r2 = (x.to(device=device, dtype=dtype) for x in (a, b, rad))
    out = model_contour_points(a2, b2, r2, r=48, newton_steps=4)
    assert out.points.dtype == dtype and out.points.device.type == device.type
    assert out.segment.dtype == torch.long and out.valid.dtype == torch.bool
    torch.testing.assert_close(out.points.double().cpu(), ref.points, atol=1e-3 if dtype == torch.float32 else 1e-12,
                               rtol=0)
    # float32 points are as close to the iso-curve as float32 allows
    assert iso_distance(out.points.double().cpu(), a, b, rad).max().item() < 1e-3


def test_gradcheck_wrt_segments():
    a = torch.tensor([[[2.0, 3.0], [9.0, 5.0]]], dtype=F64)
    b = torch.tensor([[[9.0, 5.0], [12.0, 11.0]]], dtype=F64)
    rad = torch.tensor([[1.5, 1.2]], dtype=F64)
    ref = model_contour_points(a, b, rad, r=10, samples_per_segment=12)
    inputs = tuple(x.clone().requires_grad_(True) for x in (a, b, rad))

    def fn(a_, b_, r_):
        out = model_contour_points(a_, b_, r_, r=10, samples_per_segment=12)
        # the discrete selection must not change under gradcheck's perturbations
        if not torch.equal(out.segment, ref.segment):
            raise AssertionError("selection changed under perturbation")
        return out.points

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5)


def test_gradients_finite_with_degenerate_segment():
    a = torch.tensor([[[2.0, 3.0], [9.0, 5.0], [9.0, 5.0]]], dtype=F64, requires_grad=True)
    b = torch.tensor([[[9.0, 5.0], [12.0, 11.0], [9.0, 5.0]]], dtype=F64, requires_grad=True)
    rad = torch.tensor([1.5, 1.2, 2.0], dtype=F64, requires_grad=True)
    out = model_contour_points(a, b, rad, r=32)
    out.points.pow(2).sum().backward()
    for g in (a.grad, b.grad, rad.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0


# --------------------------------------------------------------------------------------------------
# Module wrapper, settings and errors
# --------------------------------------------------------------------------------------------------
def test_module_settings_and_overrides():
    a, b, rad = bent_limb()
    mod = ModelContour(ContourSettings(r=20, newton_steps=3))
    out = mod(a, b, rad)
    ref = model_contour_points(a, b, rad, r=20, newton_steps=3)
    torch.testing.assert_close(out.points, ref.points)
    over = mod(a, b, rad, r=12, threshold=0.4)
    assert over.points.shape == (1, 12, 2)
    assert iso_distance(over.points, a, b, rad, threshold=0.4).max().item() < 1e-3
    assert mod.settings.r == 20 and "r=20" in repr(mod)
    with pytest.raises(ConfigError, match=r"unknown setting\(s\) \['points'\]"):
        mod(a, b, rad, points=3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"r": 0}, "r must be an integer >= 1, got 0"),
        ({"samples_per_segment": 2.0}, "samples_per_segment must be an integer >= 1, got 2.0"),
        ({"newton_steps": -1}, "newton_steps must be an integer >= 0, got -1"),
        ({"threshold": 1.5}, r"threshold must lie in \(0, 1\), got 1.5"),
        ({"max_step": 0.0}, "max_step must be a positive number, got 0.0"),
        ({"margin": -1e-3}, "margin must be a non-negative number, got -0.001"),
    ],
)
def test_settings_errors(kwargs, match):
    a, b, rad = bent_limb()
    with pytest.raises(ConfigError, match=match):
        model_contour_points(a, b, rad, **kwargs)
    with pytest.raises(ConfigError, match=match):
        ContourSettings(**kwargs)


def test_input_errors():
    a, b, rad = bent_limb()
    with pytest.raises(ShapeError, match=r"a must have shape \(N, S, 2\), got \(1, 3, 3\)"):
        model_contour_points(torch.zeros(1, 3, 3, dtype=F64), b, rad)
    with pytest.raises(ShapeError, match=r"a and b need at least one segment, got shape \(1, 0, 2\)"):
        model_contour_points(a[:, :0], b[:, :0], rad[:0])
    with pytest.raises(ShapeError, match=r"radius must have shape \(3,\) or \(1, 3\), got \(2, 3\)"):
        model_contour_points(a, b, rad.expand(2, 3))
    with pytest.raises(DTypeError, match="radius has dtype torch.float32 but a has torch.float64"):
        model_contour_points(a, b, rad.float())
    with pytest.raises(InputError, match="radius must be positive everywhere, got minimum -1"):
        model_contour_points(a, b, torch.tensor([1.0, -1.0, 2.0], dtype=F64))
    with pytest.raises(ShapeError, match=r"b must have shape \(N, S, 2\)"):
        union_outline_samples(a, b[0], rad)
    with pytest.raises(ConfigError, match="samples_per_segment must be an integer >= 1"):
        union_outline_samples(a, b, rad, samples_per_segment=0)


# --------------------------------------------------------------------------------------------------
# Compiled CPU backend (numba) against the torch path
# --------------------------------------------------------------------------------------------------
# A 2D stick figure: (start joint, end joint, radius px) per segment, joints shared like a body's
_FIGURE_SEGMENTS = [
    (0, 1, 9.0), (1, 2, 8.0), (2, 3, 4.0), (3, 4, 6.5),  # pelvis → chest → neck → head top
    (2, 5, 4.0), (5, 6, 3.5), (6, 7, 3.0), (7, 8, 3.0),  # right arm (hand: a short segment)
    (2, 9, 4.0), (9, 10, 3.5), (10, 11, 3.0), (11, 11, 3.2),  # left arm (hand: a disc)
    (0, 12, 6.0), (12, 13, 5.0), (13, 14, 4.0),  # right leg
    (0, 15, 6.0), (15, 16, 5.0), (16, 17, 4.0),  # left leg
]
_FIGURE_JOINTS = [
    (0, 0), (0, -22), (0, -42), (0, -48), (0, -62),
    (-8, -40), (-12, -20), (-14, -2), (-14.3, -2.1),
    (8, -40), (12, -20), (14, -2),
    (-5, 2), (-7, 28), (-8, 52), (5, 2), (7, 28), (8, 52),
]


def stick_figures(n: int, dtype: torch.dtype, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """n randomly articulated, rotated and placed stick figures (a, b (n, S, 2), radius (n, S))."""
    gen = torch.Generator().manual_seed(seed)
    joints = torch.tensor(_FIGURE_JOINTS, dtype=F64).expand(n, -1, -1).clone()
    joints = joints + torch.randn(joints.shape, generator=gen, dtype=F64) * 4.0  # articulation
    ang = torch.rand(n, generator=gen, dtype=F64) * 2 * math.pi
    rot = torch.stack([torch.stack([ang.cos(), -ang.sin()], -1), torch.stack([ang.sin(), ang.cos()], -1)], -2)
    joints = joints @ rot.transpose(-1, -2) + 60.0 + torch.rand(n, 1, 2, generator=gen, dtype=F64) * 20
    start = torch.tensor([s for s, _, _ in _FIGURE_SEGMENTS])
    end = torch.tensor([e for _, e, _ in _FIGURE_SEGMENTS])
    scale = 0.8 + 0.4 * torch.rand(n, 1, generator=gen, dtype=F64)
    rad = torch.tensor([r for _, _, r in _FIGURE_SEGMENTS], dtype=F64) * scale
    a, b = joints[:, start], joints[:, end]
    b[:, 11] = a[:, 11]  # keep the disc exactly degenerate after the articulation noise
    b[:, 7] = a[:, 7] + 0.2  # and the short segment short (β < SHORT_SEGMENT_BETA: Taylor branch)
    return a.to(dtype), b.to(dtype), rad.to(dtype)


def _assert_same_contour(fast: ContourPoints, ref: ContourPoints, dtype: torch.dtype, inputs=None, kw=None) -> None:
    """The compiled result equals the torch one: the same discrete selection, and points equal to
    1e-9 px in float64; in float32 (libm vs torch cos/sin/erf/exp, erfc from the exponentials, the
    field summed in float64) nearly all points agree to two ulps of ~100 px coordinates, and the rest are no farther from the
    float64 result than the torch path's own float32 points (ill-conditioned points near junctions).
    How many agree that closely depends on the CPU's float32 transcendentals (98 % and more on the
    machines of sessions 1–4, 92–97 % on an AMD EPYC in session 5): the bound against the float64
    truth is the test; the share is only a sanity check."""
    for name in ("segment", "valid", "num_kept"):
        assert torch.equal(getattr(fast, name), getattr(ref, name)), name
    assert fast.points.dtype == ref.points.dtype == dtype and fast.segment.dtype == torch.long
    torch.testing.assert_close(fast.outline_length, ref.outline_length, atol=0, rtol=4 * torch.finfo(dtype).eps)
    if dtype == torch.float64:
        torch.testing.assert_close(fast.initial, ref.initial, atol=1e-12, rtol=0)
        torch.testing.assert_close(fast.points, ref.points, atol=1e-9, rtol=0)
        return
    torch.testing.assert_close(fast.initial, ref.initial, atol=1e-4, rtol=0)  # ~13 ulps at 100 px (8 seen on an AMD EPYC)
    close = (fast.points - ref.points).abs().amax(-1) <= 2e-5
    assert close.double().mean() > 0.9
    a, b, rad = (x.double() for x in inputs)
    truth = model_contour_points(a, b, rad, backend="torch", **kw).points
    err_fast = (fast.points.double() - truth).abs().max().item()
    err_torch = (ref.points.double() - truth).abs().max().item()
    assert err_fast <= 1.5 * err_torch + 2e-5, (err_fast, err_torch)


@pytest.mark.parametrize("newton_steps", [0, 2, 4])
def test_compiled_contour_equals_torch_on_stick_figures(dtype, newton_steps):
    a, b, rad = stick_figures(24, dtype, seed=newton_steps)
    kw = dict(r=64, samples_per_segment=12, newton_steps=newton_steps)
    fast = model_contour_points(a, b, rad, backend="compiled", **kw)
    ref = model_contour_points(a, b, rad, backend="torch", **kw)
    _assert_same_contour(fast, ref, dtype, (a, b, rad), kw)
    assert 0 < int(fast.num_kept.min()) and int(fast.num_kept.max()) < 18 * 12  # shared joints dropped samples
    if newton_steps == 0:
        assert torch.equal(fast.points, fast.initial)


def test_compiled_contour_equals_torch_on_random_segments(dtype):
    gen = torch.Generator().manual_seed(5)
    a = torch.rand(16, 7, 2, generator=gen, dtype=F64) * 50
    b = a + torch.randn(16, 7, 2, generator=gen, dtype=F64) * 12
    b[3, 1] = a[3, 1]  # a disc
    b[5, 2] = a[5, 2] + 1e-3  # a short segment (Taylor branch of the field)
    rad = torch.rand(16, 7, generator=gen, dtype=F64) * 3 + 1.0
    a, b, rad = a.to(dtype), b.to(dtype), rad.to(dtype)
    for kw in (dict(r=40), dict(r=200, samples_per_segment=5), dict(r=16, samples_per_segment=3, max_step=0.2),
               dict(r=24, threshold=0.3, margin=0.0)):
        fast = model_contour_points(a, b, rad, backend="compiled", **kw)
        ref = model_contour_points(a, b, rad, backend="torch", **kw)
        _assert_same_contour(fast, ref, dtype, (a, b, rad), kw)


def test_compiled_contour_no_kept_samples_and_shared_radius():
    # the fallback of test_no_kept_samples_falls_back_and_flags_invalid, and radius given as (S,)
    a = torch.tensor([[[-10.0, 0.0], [10.0, -3.0]]], dtype=F64).expand(3, 2, 2)
    b = torch.tensor([[[10.0, 0.0], [10.0, -0.5]]], dtype=F64).expand(3, 2, 2)
    rad = torch.tensor([1.0, 0.5], dtype=F64)
    fast = model_contour_points(a, b, rad, r=6, samples_per_segment=1, backend="compiled")
    ref = model_contour_points(a, b, rad, r=6, samples_per_segment=1, backend="torch")
    _assert_same_contour(fast, ref, F64)
    assert not fast.valid.any() and (fast.outline_length == 0).all()


def test_erfcx_table_against_libm():
    # the float32 field's erfcx polynomials against exp(x²)·erfc(x) in float64 (libm), a dense grid
    from motionbase.render import _contour_cpu as cc

    x = np.linspace(0.0, cc.ERFCX_TOP, 200_001)[:-1]
    k = (x / cc.ERFCX_STEP).astype(np.int64)
    d = x - (k + 0.5) * cc.ERFCX_STEP
    p = np.zeros_like(x)
    for i in range(cc.ERFCX_TABLE.shape[1]):
        p = p * d + cc.ERFCX_TABLE[k, i]
    ref = np.array([math.exp(v * v) * math.erfc(v) for v in x])
    assert cc.ERFCX_TABLE.shape == (84, 7)
    assert np.abs(p / ref - 1).max() < cc.ERFCX_MAX_ERROR


def test_erfc_from_exp_within_an_ulp_of_the_rounded_erfc():
    # float32 erfc from exp(−x·x) against erfc in float64 (libm), rounded to float32: within one ulp
    # everywhere (libm's own erfcf is within three here), and 0 / 2 / NaN at the ends
    from motionbase.render import _contour_cpu as cc

    if not cc.AVAILABLE:
        pytest.skip("numba is not installed")
    numba = cc.numba

    @numba.njit
    def ours(xs, table):
        out = np.empty_like(xs)
        cast = np.empty(1, dtype=xs.dtype)
        for i in range(xs.shape[0]):
            x = xs[i]
            out[i] = cc.erfc_from_exp(x, math.exp(-(x * x)), table, cast)
        return out

    xs = np.linspace(-6.0, 11.0, 100_001).astype(np.float32)
    got = ours(xs, cc.ERFCX_TABLE)
    ref = np.array([math.erfc(float(v)) for v in xs]).astype(np.float32)
    ulps = np.abs(got.view(np.int32).astype(np.int64) - ref.view(np.int32).astype(np.int64))
    assert ulps.max() <= 1
    assert (ulps == 0).mean() > 0.8
    ends = ours(np.array([np.nan, np.inf, -np.inf, 0.0, cc.ERFCX_TOP, 20.0], dtype=np.float32), cc.ERFCX_TABLE)
    assert np.isnan(ends[0]) and ends[1] == 0 and ends[2] == 2 and ends[3] == 1 and ends[4] == 0 and ends[5] == 0


def test_compiled_outline_samples_equal_torch(dtype):
    a, b, rad = stick_figures(8, dtype, seed=3)
    for margin in (DEFAULT_KEEP_MARGIN_PX, 0.0, 0.5):
        fast = union_outline_samples(a, b, rad, samples_per_segment=16, margin=margin, backend="compiled")
        ref = union_outline_samples(a, b, rad, samples_per_segment=16, margin=margin, backend="torch")
        assert torch.equal(fast.param, ref.param)
        if margin == 0.0 and dtype == torch.float32:
            # without a margin a sample on another capsule's boundary is a tie that float32 rounding
            # breaks either way (4 of 2,304 samples on an AMD EPYC): the margin exists for that
            assert float((fast.kept != ref.kept).double().mean()) < 0.01
        else:
            assert torch.equal(fast.kept, ref.kept)
        torch.testing.assert_close(fast.points, ref.points, atol=4e-5 if dtype == torch.float32 else 1e-12, rtol=0)
        torch.testing.assert_close(fast.weights, ref.weights, atol=0, rtol=2 * torch.finfo(dtype).eps)


def test_backend_auto_dispatch(monkeypatch):
    from motionbase.render import _contour_cpu

    calls = []
    real = _contour_cpu.contour_points_cpu
    monkeypatch.setattr(_contour_cpu, "contour_points_cpu", lambda *args: calls.append(1) or real(*args))
    a, b, rad = bent_limb()
    out = model_contour_points(a, b, rad)  # nothing requires grad: compiled
    assert len(calls) == 1 and out.points.grad_fn is None
    a_req = a.clone().requires_grad_(True)
    out = model_contour_points(a_req, b, rad)  # gradient needed: torch (differentiable)
    assert len(calls) == 1 and out.points.requires_grad
    with torch.no_grad():
        model_contour_points(a_req, b, rad)  # autograd off: compiled
    assert len(calls) == 2
    model_contour_points(a, b, rad, backend="torch")
    assert len(calls) == 2


def test_backend_errors():
    a, b, rad = bent_limb()
    with pytest.raises(ConfigError, match=r"backend must be one of \('auto', 'torch', 'compiled'\), got 'cuda'"):
        model_contour_points(a, b, rad, backend="cuda")
    with pytest.raises(ConfigError, match="backend must be one of"):
        union_outline_samples(a, b, rad, backend="numba")
    with pytest.raises(ConfigError, match="compiled backend needs numba, float32/float64 CPU tensors and no autograd"):
        model_contour_points(a.clone().requires_grad_(True), b, rad, backend="compiled")
    with pytest.raises(ConfigError, match="the compiled backend needs"):
        union_outline_samples(a.half(), b.half(), rad.half(), backend="compiled")
