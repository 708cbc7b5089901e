"""Tests of the soft convolution-curve renderer (motionbase.render.silhouette)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad

from motionbase.errors import ConfigError, DeviceError, DTypeError, InputError, ShapeError
from motionbase.render.silhouette import (
    DEFAULT_TAU,
    DEFAULT_THRESHOLD,
    SHORT_SEGMENT_BETA,
    FieldWithGrad,
    SilhouetteLoss,
    SilhouetteRender,
    SilhouetteSettings,
    SoftSilhouetteRenderer,
    convolution_kernel,
    render_silhouette,
    segment_field,
    soft_iou_loss,
)

F64 = torch.float64


# --------------------------------------------------------------------------------------------------
# Independent references (numpy / scipy / math only)
# --------------------------------------------------------------------------------------------------
def ref_sigma(rho: float, threshold: float = DEFAULT_THRESHOLD) -> float:
    """σ = ρ / √(2 ln(1/T))."""
    return rho / math.sqrt(2.0 * math.log(1.0 / threshold))


def ref_weight(length: float, sigma: float) -> float:
    """w = L / (√(2π) σ erf(L / (2√2 σ))), with its limit 1 at L = 0."""
    if length == 0.0:
        return 1.0
    return length / (math.sqrt(2.0 * math.pi) * sigma * math.erf(length / (2.0 * math.sqrt(2.0) * sigma)))


def ref_segment_quad(u, a, b, sigma, weight) -> float:
    """w ∫_0^1 exp(−|u − a − t(b − a)|²/2σ²) dt by adaptive quadrature."""
    u, a, b = (np.asarray(x, dtype=np.float64) for x in (u, a, b))

    def k(t: float) -> float:
        p = a + t * (b - a)
        return math.exp(-float(np.sum((u - p) ** 2)) / (2.0 * sigma * sigma))

    val, _ = quad(k, 0.0, 1.0, epsabs=1e-13, epsrel=1e-12, limit=200, points=[0.5])
    return weight * val


def ref_field_trapezoid(u, segs, sigmas, weights, nodes: int = 4001) -> float:
    """Σ_s w_s ∫_0^1 k dt with a dense trapezoid rule (per point, numpy)."""
    t = np.linspace(0.0, 1.0, nodes)
    total = 0.0
    for (a, b), sg, w in zip(segs, sigmas, weights):
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        k = np.exp(-np.sum((u[None, :] - p) ** 2, axis=1) / (2.0 * sg * sg))
        total += w * np.trapezoid(k, t) if hasattr(np, "trapezoid") else w * np.trapz(k, t)
    return total


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def _random_segments(gen: torch.Generator, n: int, s: int, scale: float = 10.0, dtype=F64):
    a = torch.rand(n, s, 2, generator=gen, dtype=dtype) * scale
    b = a + torch.randn(n, s, 2, generator=gen, dtype=dtype) * scale * 0.4
    rad = torch.rand(n, s, generator=gen, dtype=dtype) * 1.5 + 0.8
    return a, b, rad


# --------------------------------------------------------------------------------------------------
# Kernel parameters
# --------------------------------------------------------------------------------------------------
def test_kernel_parameters_match_formulas():
    a = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [3.0, 2.0], [0.0, 0.0]]], dtype=F64)
    b = torch.tensor([[[12.0, 5.0], [1.0, 1.0], [3.05, 2.02], [0.3, -0.2]]], dtype=F64)
    rad = torch.tensor([2.0, 1.0, 1.5, 3.0], dtype=F64)
    for thr in (0.5, 0.3, 0.8):
        kern = convolution_kernel(a, b, rad, threshold=thr)
        for s in range(4):
            sg = ref_sigma(rad[s].item(), thr)
            length = float(torch.linalg.norm(b[0, s] - a[0, s]))
            assert kern.sigma[0, s].item() == pytest.approx(sg, rel=1e-13)
            assert kern.weight[0, s].item() == pytest.approx(ref_weight(length, sg), rel=1e-11)
    assert kern.sigma.shape == (1, 4) and kern.weight.shape == (1, 4)


def test_kernel_weight_continuous_across_branch_switch():
    sigma = ref_sigma(2.0)
    # β = L/(√2σ) just below and above the switch
    lengths = [SHORT_SEGMENT_BETA * math.sqrt(2.0) * sigma * f for f in (0.999999, 1.000001, 0.5, 1e-6)]
    a = torch.zeros(1, len(lengths), 2, dtype=F64)
    b = torch.stack([torch.tensor([x, 0.0], dtype=F64) for x in lengths])[None]
    kern = convolution_kernel(a, b, torch.full((len(lengths),), 2.0, dtype=F64))
    for s, length in enumerate(lengths):
        assert kern.weight[0, s].item() == pytest.approx(ref_weight(length, sigma), rel=1e-12)


# --------------------------------------------------------------------------------------------------
# Closed-form field
# --------------------------------------------------------------------------------------------------
def _quadrature_cases():
    a = torch.tensor([[[0.0, 0.0], [2.0, 1.0], [5.0, 5.0], [4.0, 4.0], [1.0, 7.0], [-3.0, 2.0]]], dtype=F64)
    # long, medium, short (β < 0.1), zero-length, just above and just below the Taylor switch
    sw = SHORT_SEGMENT_BETA * math.sqrt(2.0) * ref_sigma(1.0)
    b = torch.tensor(
        [[[15.0, 4.0], [3.0, -1.5], [5.05, 4.98], [4.0, 4.0], [1.0 + 1.0001 * sw, 7.0], [-3.0, 2.0 + 0.9999 * sw]]],
        dtype=F64,
    )
    rad = torch.tensor([2.0, 1.2, 0.7, 1.6, 1.0, 1.0], dtype=F64)
    return a, b, rad


def test_segment_field_matches_quadrature():
    a, b, rad = _quadrature_cases()
    kern = convolution_kernel(a, b, rad)
    gen = torch.Generator().manual_seed(1)
    s_count = a.shape[1]
    for s in range(s_count):
        pa, pb = a[0, s], b[0, s]
        sg = kern.sigma[0, s].item()
        # random points around the segment, points on it, and points near both endpoints
        pts = [pa + (pb - pa) * torch.rand((), generator=gen, dtype=F64) for _ in range(6)]
        pts += [pa + 0.05 * sg * torch.randn(2, generator=gen, dtype=F64) for _ in range(4)]
        pts += [pb + 0.05 * sg * torch.randn(2, generator=gen, dtype=F64) for _ in range(4)]
        pts += [0.5 * (pa + pb) + 3.0 * sg * torch.randn(2, generator=gen, dtype=F64) for _ in range(16)]
        pts += [pa, pb, 0.5 * (pa + pb)]
        points = torch.stack(pts)[None]
        got = segment_field(points, a[:, s:s + 1], b[:, s:s + 1], kern.sigma[:, s:s + 1], kern.weight[:, s:s + 1])
        ref = [ref_segment_quad(p.numpy(), pa.numpy(), pb.numpy(), sg, kern.weight[0, s].item()) for p in points[0]]
        np.testing.assert_allclose(got[0].numpy(), np.array(ref), atol=1e-9, rtol=0)


def test_segment_field_sums_segments_and_is_orientation_free():
    gen = torch.Generator().manual_seed(2)
    a, b, rad = _random_segments(gen, 2, 4)
    kern = convolution_kernel(a, b, rad)
    pts = torch.rand(2, 30, 2, generator=gen, dtype=F64) * 12
    total = segment_field(pts, a, b, kern.sigma, kern.weight)
    parts = sum(segment_field(pts, a[:, s:s + 1], b[:, s:s + 1], kern.sigma[:, s:s + 1], kern.weight[:, s:s + 1])
                for s in range(4))
    torch.testing.assert_close(total, parts, rtol=1e-12, atol=1e-14)
    # swapping a and b does not change the field; translating everything does not either
    torch.testing.assert_close(segment_field(pts, b, a, kern.sigma, kern.weight), total, rtol=1e-12, atol=1e-14)
    shift = torch.tensor([3.5, -7.25], dtype=F64)
    torch.testing.assert_close(
        segment_field(pts + shift, a + shift, b + shift, kern.sigma, kern.weight), total, rtol=1e-10, atol=1e-12
    )


def test_iso_level_at_radius_from_middle_of_segments():
    # long segment: F = T at perpendicular distance ρ along the whole middle part
    rho = 3.0
    a = torch.tensor([[[0.0, 0.0]]], dtype=F64)
    b = torch.tensor([[[200.0, 0.0]]], dtype=F64)
    kern = convolution_kernel(a, b, torch.tensor([rho], dtype=F64))
    xs = torch.linspace(30.0, 170.0, 15, dtype=F64)
    pts = torch.stack([torch.cat([xs, xs]), torch.cat([torch.full_like(xs, rho), torch.full_like(xs, -rho)])], -1)[None]
    fg = segment_field(pts, a, b, kern.sigma, kern.weight, return_grad=True)
    torch.testing.assert_close(fg.value, torch.full_like(fg.value, DEFAULT_THRESHOLD), atol=1e-12, rtol=0)
    # the outward gradient there is |∂F/∂h| = 2 T ln(1/T) / ρ
    slope = 2 * DEFAULT_THRESHOLD * math.log(1 / DEFAULT_THRESHOLD) / rho
    torch.testing.assert_close(fg.grad[0, :, 1].abs(), torch.full_like(xs.repeat(2), slope), atol=1e-12, rtol=0)
    # any length (long, short, zero): F = T at distance ρ on the perpendicular through the midpoint
    for length in (50.0, 4.0, 1.0, 0.1, 1e-3, 0.0):
        for thr in (0.5, 0.2):
            a1 = torch.tensor([[[10.0, 10.0]]], dtype=F64)
            b1 = torch.tensor([[[10.0 + length * 0.6, 10.0 + length * 0.8]]], dtype=F64)
            k1 = convolution_kernel(a1, b1, torch.tensor([rho], dtype=F64), threshold=thr)
            mid = 0.5 * (a1 + b1)
            normal = torch.tensor([-0.8, 0.6], dtype=F64)
            pts1 = torch.stack([mid[0, 0] + rho * normal, mid[0, 0] - rho * normal])[None]
            val = segment_field(pts1, a1, b1, k1.sigma, k1.weight)
            torch.testing.assert_close(val, torch.full_like(val, thr), atol=1e-10, rtol=0)


def test_zero_length_segment_is_a_disc_with_finite_gradients():
    rho = 2.0
    a = torch.tensor([[[4.0, 5.0]]], dtype=F64, requires_grad=True)
    b = torch.tensor([[[4.0, 5.0]]], dtype=F64, requires_grad=True)
    rad = torch.tensor([rho], dtype=F64, requires_grad=True)
    kern = convolution_kernel(a, b, rad)
    pts = torch.tensor([[[4.0, 5.0], [6.0, 5.0], [4.0 + rho * 0.6, 5.0 - rho * 0.8], [9.0, 1.0]]], dtype=F64,
                       requires_grad=True)
    fg = segment_field(pts, a, b, kern.sigma, kern.weight, return_grad=True)
    r2 = ((pts.detach() - a.detach()) ** 2).sum(-1)
    sg = ref_sigma(rho)
    torch.testing.assert_close(fg.value, torch.exp(-r2 / (2 * sg * sg)), atol=1e-14, rtol=0)
    assert fg.value[0, 1].item() == pytest.approx(DEFAULT_THRESHOLD, abs=1e-14)
    assert torch.isfinite(fg.grad).all()
    grads = torch.autograd.grad((fg.value.sum() + fg.grad.sum()), (a, b, rad, pts), retain_graph=True)
    for g in grads:
        assert torch.isfinite(g).all()
    # translating the disc moves the field: dF/da + dF/db = −dF/du
    ga, gb, _, gu = torch.autograd.grad(fg.value.sum(), (a, b, rad, pts))
    torch.testing.assert_close(ga + gb, -gu.sum(1, keepdim=True), atol=1e-12, rtol=0)
    # the field is continuous in the length at 0
    for eps in (1e-12, 1e-8, 1e-4):
        b2 = (b.detach() + torch.tensor([eps, 0.0], dtype=F64))
        k2 = convolution_kernel(a.detach(), b2, rad.detach())
        v2 = segment_field(pts.detach(), a.detach(), b2, k2.sigma, k2.weight)
        torch.testing.assert_close(v2, fg.value.detach(), atol=10 * eps, rtol=0)


def test_analytic_gradient_matches_autograd(device, dtype):
    gen = torch.Generator().manual_seed(3)
    a, b, rad = _random_segments(gen, 3, 5)
    b[:, 1] = a[:, 1]  # a zero-length segment
    b[:, 2] = a[:, 2] + 0.01  # a short one (Taylor branch)
    a, b, rad = (x.to(device=device, dtype=dtype) for x in (a, b, rad))
    pts = (torch.rand(3, 40, 2, generator=gen, dtype=F64) * 12).to(device=device, dtype=dtype).requires_grad_(True)
    kern = convolution_kernel(a, b, rad)
    fg = segment_field(pts, a, b, kern.sigma, kern.weight, return_grad=True)
    assert isinstance(fg, FieldWithGrad)
    assert fg.value.shape == (3, 40) and fg.grad.shape == (3, 40, 2)
    assert fg.value.dtype == dtype and fg.value.device.type == device.type
    (auto,) = torch.autograd.grad(fg.value.sum(), pts)
    tol = 1e-12 if dtype == F64 else 2e-6
    torch.testing.assert_close(fg.grad, auto, atol=tol, rtol=1e-5 if dtype != F64 else 1e-10)


def test_segment_field_gradcheck():
    gen = torch.Generator().manual_seed(4)
    a, b, _ = _random_segments(gen, 2, 3)
    b[:, 1] = a[:, 1] + 0.02  # short segment
    sigma = torch.rand(2, 3, generator=gen, dtype=F64) + 1.0
    weight = torch.rand(2, 3, generator=gen, dtype=F64) + 0.5
    pts = torch.rand(2, 5, 2, generator=gen, dtype=F64) * 10
    inputs = tuple(x.clone().requires_grad_(True) for x in (pts, a, b, sigma, weight))

    def fn(p, a_, b_, s_, w_):
        out = segment_field(p, a_, b_, s_, w_, return_grad=True)
        return out.value, out.grad

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6)


def test_segment_field_float32_close_to_float64(device):
    gen = torch.Generator().manual_seed(5)
    a, b, rad = _random_segments(gen, 2, 6, scale=100.0)
    b[:, 0] = a[:, 0] + 0.05
    pts = torch.rand(2, 200, 2, generator=gen, dtype=F64) * 100
    k64 = convolution_kernel(a, b, rad)
    ref = segment_field(pts, a, b, k64.sigma, k64.weight)
    a32, b32, r32, p32 = (x.to(device=device, dtype=torch.float32) for x in (a, b, rad, pts))
    k32 = convolution_kernel(a32, b32, r32)
    got = segment_field(p32, a32, b32, k32.sigma, k32.weight)
    torch.testing.assert_close(got.double().cpu(), ref, atol=2e-5, rtol=0)


# --------------------------------------------------------------------------------------------------
# Dense renderer
# --------------------------------------------------------------------------------------------------
def _small_scene():
    a = torch.tensor([[[1.5, 2.0], [6.0, 3.0], [4.0, 8.0]]], dtype=F64)
    b = torch.tensor([[[8.0, 4.5], [6.02, 3.01], [4.0, 8.0]]], dtype=F64)  # long, short, zero-length
    rad = torch.tensor([1.6, 1.3, 1.9], dtype=F64)
    return a, b, rad


def test_render_matches_naive_per_pixel_loop():
    a, b, rad = _small_scene()
    h, w = 12, 10
    tau = 0.1
    out = render_silhouette(a, b, rad, (h, w), tau=tau, return_field=True)
    assert isinstance(out, SilhouetteRender)
    assert out.silhouette.shape == (1, h, w) and out.field.shape == (1, h, w)
    segs = [(a[0, s].numpy(), b[0, s].numpy()) for s in range(3)]
    sigmas = [ref_sigma(rad[s].item()) for s in range(3)]
    weights = [ref_weight(float(np.linalg.norm(sb - sa)), sg) for (sa, sb), sg in zip(segs, sigmas)]
    for i in range(h):
        for j in range(w):
            # pixel (row i, column j) is the point (x = j, y = i)
            f = ref_field_trapezoid(np.array([j, i], dtype=np.float64), segs, sigmas, weights)
            assert out.field[0, i, j].item() == pytest.approx(f, abs=1e-6)
            assert out.silhouette[0, i, j].item() == pytest.approx(_sigmoid((f - DEFAULT_THRESHOLD) / tau), abs=1e-5)


def test_render_chunked_equals_unchunked():
    gen = torch.Generator().manual_seed(6)
    a, b, rad = _random_segments(gen, 5, 4, scale=14.0)
    b[:, 0] = a[:, 0]
    full = render_silhouette(a, b, rad, (15, 13), chunk_size=100)
    for cs, rows in ((1, None), (2, 4), (3, 1), (5, 15), (7, 100)):
        torch.testing.assert_close(render_silhouette(a, b, rad, (15, 13), chunk_size=cs, row_chunk_size=rows), full,
                                   atol=1e-14, rtol=0)


def test_render_batched_equals_per_item():
    gen = torch.Generator().manual_seed(7)
    a, b, rad = _random_segments(gen, 4, 3, scale=12.0)
    b[2, 1] = a[2, 1]  # a short segment in one item only
    batched = render_silhouette(a, b, rad, (11, 9), chunk_size=3)
    for i in range(4):
        single = render_silhouette(a[i:i + 1], b[i:i + 1], rad[i], (11, 9))
        torch.testing.assert_close(batched[i:i + 1], single, atol=1e-14, rtol=0)
    # (S,) radius is shared by all particles
    shared = render_silhouette(a, b, rad[0], (11, 9))
    torch.testing.assert_close(shared, render_silhouette(a, b, rad[0].expand(4, 3).clone(), (11, 9)))


def test_render_iso_contour_and_pixel_convention():
    # horizontal limb along y = 6 from x = 2 to x = 30 with radius 3: inside |y − 6| < 3 in the middle
    a = torch.tensor([[[2.0, 6.0]]], dtype=F64)
    b = torch.tensor([[[30.0, 6.0]]], dtype=F64)
    out = render_silhouette(a, b, torch.tensor([3.0], dtype=F64), (13, 33), return_field=True)
    col = out.field[0, :, 16]
    assert col[3].item() == pytest.approx(DEFAULT_THRESHOLD, abs=1e-9)  # row 3 = distance 3 above
    assert col[9].item() == pytest.approx(DEFAULT_THRESHOLD, abs=1e-9)  # row 9 = distance 3 below
    sil = out.silhouette[0, :, 16]
    assert (sil[4:9] > 0.5).all() and (sil[:3] < 0.5).all() and (sil[10:] < 0.5).all()
    assert out.silhouette[0, 6, 0].item() < 0.5 and out.silhouette[0, 6, 16].item() > 0.99


def test_render_device_dtype(device, dtype):
    a, b, rad = _small_scene()
    ref = render_silhouette(a, b, rad, (12, 10))
    a2, b2, r2 = (x.to(device=device, dtype=dtype) for x in (a, b, rad))
    out = render_silhouette(a2, b2, r2, (12, 10))
    assert out.dtype == dtype and out.device.type == device.type and out.shape == (1, 12, 10)
    torch.testing.assert_close(out.double().cpu(), ref, atol=1e-5 if dtype == torch.float32 else 1e-12, rtol=0)


def test_render_gradcheck():
    a = torch.tensor([[[1.2, 1.5], [3.3, 2.1]], [[0.7, 2.2], [2.5, 2.5]]], dtype=F64)
    b = torch.tensor([[[4.1, 2.6], [3.31, 2.12]], [[4.5, 0.9], [2.5, 2.5]]], dtype=F64)
    rad = torch.tensor([[1.1, 0.9], [1.3, 1.0]], dtype=F64)
    inputs = tuple(x.clone().requires_grad_(True) for x in (a, b, rad))

    def fn(a_, b_, r_):
        return render_silhouette(a_, b_, r_, (5, 6), tau=0.2, chunk_size=1, row_chunk_size=2)

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6)


def test_render_empty_batch_and_no_segments():
    a = torch.zeros(0, 2, 2, dtype=F64)
    assert render_silhouette(a, a.clone(), torch.ones(2, dtype=F64), (4, 3)).shape == (0, 4, 3)
    empty = torch.zeros(2, 0, 2, dtype=F64)
    sil = render_silhouette(empty, empty.clone(), torch.ones(0, dtype=F64), (4, 3))
    torch.testing.assert_close(sil, torch.full((2, 4, 3), _sigmoid(-DEFAULT_THRESHOLD / DEFAULT_TAU), dtype=F64))


# --------------------------------------------------------------------------------------------------
# Module wrapper and settings
# --------------------------------------------------------------------------------------------------
def test_renderer_module_settings_and_overrides():
    a, b, rad = _small_scene()
    renderer = SoftSilhouetteRenderer(SilhouetteSettings(tau=0.2, chunk_size=1))
    torch.testing.assert_close(renderer(a, b, rad, (12, 10)), render_silhouette(a, b, rad, (12, 10), tau=0.2))
    over = renderer(a, b, rad, (12, 10), threshold=0.3, tau=0.07)
    torch.testing.assert_close(over, render_silhouette(a, b, rad, (12, 10), threshold=0.3, tau=0.07))
    assert renderer.settings.tau == 0.2  # overrides do not stick
    out = renderer(a, b, rad, (12, 10), return_field=True)
    assert isinstance(out, SilhouetteRender)
    assert "tau=0.2" in repr(renderer)
    with pytest.raises(ConfigError, match=r"unknown setting\(s\) \['sigma'\]"):
        renderer(a, b, rad, (12, 10), sigma=2.0)
    with pytest.raises(ConfigError, match="tau must be a positive number"):
        renderer(a, b, rad, (12, 10), tau=-1.0)
    assert SoftSilhouetteRenderer().settings == SilhouetteSettings()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"threshold": 1.0}, r"threshold must lie in \(0, 1\), got 1.0"),
        ({"threshold": "x"}, "threshold must be a number"),
        ({"tau": 0.0}, "tau must be a positive number, got 0.0"),
        ({"chunk_size": 0}, "chunk_size must be a positive integer, got 0"),
        ({"chunk_size": 2.5}, "chunk_size must be a positive integer"),
        ({"row_chunk_size": -3}, "row_chunk_size must be a positive integer, got -3"),
    ],
)
def test_settings_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SilhouetteSettings(**kwargs)
    a, b, rad = _small_scene()
    with pytest.raises(ConfigError, match=match):
        render_silhouette(a, b, rad, (4, 4), **kwargs)


def test_input_errors():
    a, b, rad = _small_scene()
    with pytest.raises(ShapeError, match=r"a must have shape \(N, S, 2\), got \(3, 2\)"):
        render_silhouette(a[0], b, rad, (4, 4))
    with pytest.raises(ShapeError, match=r"a and b must have the same shape .* got \(1, 3, 2\) and \(1, 2, 2\)"):
        render_silhouette(a, b[:, :2], rad, (4, 4))
    with pytest.raises(ShapeError, match=r"radius must have shape \(3,\) or \(1, 3\), got \(2,\)"):
        render_silhouette(a, b, rad[:2], (4, 4))
    with pytest.raises(DTypeError, match="a must be a torch.Tensor, got list"):
        render_silhouette([[0.0, 0.0]], b, rad, (4, 4))
    with pytest.raises(DTypeError, match="a must be a floating-point tensor, got torch.int64"):
        render_silhouette(a.long(), b.long(), rad, (4, 4))
    with pytest.raises(DTypeError, match="b has dtype torch.float32 but a has torch.float64"):
        render_silhouette(a, b.float(), rad, (4, 4))
    with pytest.raises(DTypeError, match="radius has dtype torch.float32 but a has torch.float64"):
        render_silhouette(a, b, rad.float(), (4, 4))
    with pytest.raises(InputError, match="radius must be positive everywhere, got minimum 0"):
        render_silhouette(a, b, torch.tensor([1.0, 0.0, 1.0], dtype=F64), (4, 4))
    with pytest.raises(ConfigError, match=r"image_size must be a pair of positive ints \(H, W\), got \(4, 0\)"):
        render_silhouette(a, b, rad, (4, 0))
    with pytest.raises(ConfigError, match="image_size must be a pair"):
        render_silhouette(a, b, rad, 16)
    kern = convolution_kernel(a, b, rad)
    pts = torch.zeros(1, 4, 2, dtype=F64)
    with pytest.raises(ShapeError, match=r"points must have shape \(1, P, 2\), got \(2, 4, 2\)"):
        segment_field(pts.expand(2, 4, 2), a, b, kern.sigma, kern.weight)
    with pytest.raises(DTypeError, match="points has dtype torch.float32"):
        segment_field(pts.float(), a, b, kern.sigma, kern.weight)
    with pytest.raises(ShapeError, match=r"weight must have shape \(3,\) or \(1, 3\), got \(1, 2\)"):
        segment_field(pts, a, b, kern.sigma, kern.weight[:, :2])
    with pytest.raises(InputError, match="sigma must be positive everywhere"):
        segment_field(pts, a, b, -kern.sigma, kern.weight)
    with pytest.raises(ConfigError, match=r"threshold must lie in \(0, 1\), got 0"):
        convolution_kernel(a, b, rad, threshold=0)
    if torch.cuda.is_available():
        with pytest.raises(DeviceError, match="b is on cuda"):
            render_silhouette(a, b.cuda(), rad, (4, 4))


# --------------------------------------------------------------------------------------------------
# Soft IoU loss
# --------------------------------------------------------------------------------------------------
def _ref_iou_loss(p: np.ndarray, t: np.ndarray, eps: float) -> np.ndarray:
    out = []
    for pi, ti in zip(p, t):
        inter = sum(float(x) * float(y) for x, y in zip(pi.ravel(), ti.ravel()))
        union = sum(float(x) + float(y) - float(x) * float(y) for x, y in zip(pi.ravel(), ti.ravel()))
        out.append(1.0 - (inter + eps) / (union + eps))
    return np.array(out)


def test_soft_iou_loss_matches_reference(device, dtype):
    gen = torch.Generator().manual_seed(8)
    pred = torch.rand(3, 6, 5, generator=gen, dtype=F64)
    target = torch.rand(3, 6, 5, generator=gen, dtype=F64) > 0.5
    ref = _ref_iou_loss(pred.numpy(), target.numpy().astype(np.float64), 1.0)
    p, t = pred.to(device=device, dtype=dtype), target.to(device)
    tol = 1e-12 if dtype == F64 else 1e-6
    none = soft_iou_loss(p, t, reduction="none")
    assert none.shape == (3,) and none.dtype == dtype
    np.testing.assert_allclose(none.double().cpu().numpy(), ref, atol=tol)
    assert soft_iou_loss(p, t).item() == pytest.approx(ref.mean(), abs=tol)
    assert soft_iou_loss(p, t, reduction="sum").item() == pytest.approx(ref.sum(), abs=tol)
    assert SilhouetteLoss(reduction="sum")(p, t).item() == pytest.approx(ref.sum(), abs=tol)
    # a shared (H, W) target is broadcast over the batch
    shared = soft_iou_loss(p, t[0], reduction="none")
    ref_shared = _ref_iou_loss(pred.numpy(), np.broadcast_to(target[0].numpy(), (3, 6, 5)).astype(np.float64), 1.0)
    np.testing.assert_allclose(shared.double().cpu().numpy(), ref_shared, atol=tol)


def test_soft_iou_loss_extremes_and_gradcheck():
    mask = torch.zeros(2, 4, 4, dtype=F64)
    mask[:, 1:3, 1:3] = 1.0
    assert soft_iou_loss(mask, mask, eps=0.0).item() == 0.0
    assert soft_iou_loss(mask, 1.0 - mask, eps=0.0).item() == 1.0
    empty = torch.zeros(2, 4, 4, dtype=F64)
    assert soft_iou_loss(empty, empty).item() == 0.0
    pred = torch.rand(2, 4, 4, dtype=F64, generator=torch.Generator().manual_seed(9)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: soft_iou_loss(p, mask, reduction="none"), (pred,))
    # the loss drives a rendered limb towards a target mask
    a, b, rad = _small_scene()
    target = render_silhouette(a, b, rad, (12, 10)) > 0.5
    shifted = (a + 1.0).requires_grad_(True)
    loss = SilhouetteLoss()(render_silhouette(shifted, b + 1.0, rad, (12, 10), tau=0.2), target)
    loss.backward()
    assert torch.isfinite(shifted.grad).all() and shifted.grad.abs().sum() > 0


def test_soft_iou_loss_errors():
    p = torch.rand(2, 4, 4)
    with pytest.raises(ShapeError, match=r"target must have shape \(2, 4, 4\) or \(4, 4\) like pred, got \(3, 4, 4\)"):
        soft_iou_loss(p, torch.rand(3, 4, 4))
    with pytest.raises(ShapeError, match=r"pred must have shape \(N, H, W\), got \(4, 4\)"):
        soft_iou_loss(p[0], p[0])
    with pytest.raises(DTypeError, match="pred must be a floating-point tensor"):
        soft_iou_loss(p > 0.5, p)
    with pytest.raises(ConfigError, match=r"reduction must be one of \('mean', 'sum', 'none'\), got 'max'"):
        soft_iou_loss(p, p, reduction="max")
    with pytest.raises(ConfigError, match="eps must be a non-negative number, got -1"):
        soft_iou_loss(p, p, eps=-1)
    with pytest.raises(ConfigError, match="reduction must be one of"):
        SilhouetteLoss(reduction="avg")
    with pytest.raises(ConfigError, match="eps must be a non-negative number"):
        SilhouetteLoss(eps=-0.5)
