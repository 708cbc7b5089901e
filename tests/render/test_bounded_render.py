"""The dense renderer that evaluates each segment only near it: its error bound, against the exact render."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.errors import ConfigError
from motionbase.render.silhouette import (
    DEFAULT_CUTOFF,
    DEFAULT_TAU,
    DEFAULT_THRESHOLD,
    FIELD_TAIL_BOUND,
    SilhouetteSettings,
    SoftSilhouetteRenderer,
    convolution_kernel,
    cutoff_error_bound,
    render_silhouette,
    segment_field,
)

F64 = torch.float64


def _segments(gen, n, s, size=(60, 80), length=25.0, dtype=F64):
    h, w = size
    a = torch.rand(n, s, 2, generator=gen, dtype=F64) * torch.tensor([w, h], dtype=F64)
    b = a + (torch.rand(n, s, 2, generator=gen, dtype=F64) - 0.5) * 2 * length
    rad = 1.0 + 4.0 * torch.rand(n, s, generator=gen, dtype=F64)
    b[:, 0] = a[:, 0]  # a disc
    b[:, 1] = a[:, 1] + 0.05  # a short segment (the Taylor branch)
    return a.to(dtype), b.to(dtype), rad.to(dtype)


def _distance_to_segment(u, a, b):
    d = b - a
    t = ((u - a) * d).sum(-1) / (d * d).sum(-1).clamp_min(1e-300)
    p = a + t.clamp(0, 1)[..., None] * d
    return (u - p).norm(dim=-1)


def test_a_segments_tail_is_below_the_bound():
    """``F_s(u) ≤ min(w, 1/erf(β/2)) · exp(−r²/2σ²) ≤ C exp(−r²/2σ²)`` at any distance r, for any length."""
    gen = torch.Generator().manual_seed(0)
    for length in (0.0, 0.5, 2.0, 5.0, 20.0, 80.0):
        a = torch.zeros(1, 1, 2, dtype=F64)
        b = torch.tensor([[[length, 0.0]]], dtype=F64)
        rad = torch.tensor([3.0], dtype=F64)
        k = convolution_kernel(a, b, rad)
        u = (torch.rand(1, 4000, 2, generator=gen, dtype=F64) - 0.5) * torch.tensor([2 * length + 60, 60], dtype=F64)
        f = segment_field(u, a, b, k.sigma, k.weight)[0]
        r = _distance_to_segment(u[0], a[0, 0], b[0, 0])
        bound = FIELD_TAIL_BOUND * torch.exp(-r * r / (2 * k.sigma[0, 0] ** 2))
        assert bool((f <= bound * (1 + 1e-9) + 1e-300).all()), (length, float((f / bound).max()))
    assert FIELD_TAIL_BOUND == pytest.approx(1 / math.erf(math.sqrt(math.pi) / 2)) == pytest.approx(1.266, abs=1e-3)


@pytest.mark.parametrize("cutoff", [2.0, 3.0, 4.0, DEFAULT_CUTOFF])
def test_bounded_render_is_within_its_bound_of_the_exact_one(cutoff):
    gen = torch.Generator().manual_seed(1)
    a, b, rad = _segments(gen, 3, 12)
    exact = render_silhouette(a, b, rad, (60, 80), cutoff=None, return_field=True)
    near = render_silhouette(a, b, rad, (60, 80), cutoff=cutoff, return_field=True)
    bound = cutoff_error_bound(12, cutoff)
    diff = exact.field - near.field
    assert float(diff.min()) >= -1e-12  # only positive terms are left out: never above the exact field
    assert float(diff.max()) <= bound
    assert float((exact.silhouette - near.silhouette).abs().max()) <= bound / (4 * DEFAULT_TAU)
    # the hard masks differ only where the exact field lies within the bound above the threshold
    flip = (exact.field > DEFAULT_THRESHOLD) != (near.field > DEFAULT_THRESHOLD)
    band = (exact.field > DEFAULT_THRESHOLD) & (exact.field <= DEFAULT_THRESHOLD + bound)
    assert bool((flip <= band).all())
    if cutoff == DEFAULT_CUTOFF:
        assert not bool(flip.any()) and bound < 2e-5


def test_bounded_render_of_cmu_bodies(walk_model, heldout_walk):
    from motionbase.render.camera import default_focal, project_segments, upright_camera

    g = walk_model.geometry
    joints = walk_model.skeleton(heldout_walk.motion.poses[::9][:6])
    for size in ((144, 180), (240, 320)):
        cam = upright_camera(0.6, 5.0, 0.95, size, default_focal(size[0]), dtype=F64)
        a, b, rad = project_segments(joints, g.start, g.end, g.radius, cam)
        exact = render_silhouette(a, b, rad, size, cutoff=None, return_field=True)
        near = render_silhouette(a, b, rad, size, return_field=True)
        bound = cutoff_error_bound(a.shape[1])
        assert float((exact.field - near.field).abs().max()) <= bound
        assert float((exact.silhouette - near.silhouette).abs().max()) <= 1e-3
        assert torch.equal(exact.field > DEFAULT_THRESHOLD, near.field > DEFAULT_THRESHOLD)
        for i in range(a.shape[0]):  # batched = one at a time
            one = render_silhouette(a[i : i + 1], b[i : i + 1], rad[i], size)
            torch.testing.assert_close(one, near.silhouette[i : i + 1], atol=1e-12, rtol=0)


def test_bounded_render_float32_and_empty():
    gen = torch.Generator().manual_seed(2)
    a, b, rad = _segments(gen, 2, 6)
    ref = render_silhouette(a, b, rad, (60, 80))
    f32 = render_silhouette(a.float(), b.float(), rad.float(), (60, 80))
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), ref, atol=1e-5, rtol=0)
    far = render_silhouette(a - 1000.0, b - 1000.0, rad, (60, 80), return_field=True)  # off the image
    assert float(far.field.abs().max()) == 0.0
    assert render_silhouette(a[:0], b[:0], rad[0], (5, 4)).shape == (0, 5, 4)


def test_bounded_render_gradcheck():
    a = torch.tensor([[[2.2, 2.5], [6.3, 4.1]], [[1.7, 3.2], [5.5, 5.5]]], dtype=F64)
    b = torch.tensor([[[7.1, 3.6], [6.31, 4.12]], [[7.5, 1.9], [5.5, 5.5]]], dtype=F64)
    rad = torch.tensor([[1.1, 0.9], [1.3, 1.0]], dtype=F64)
    inputs = tuple(x.clone().requires_grad_(True) for x in (a, b, rad))

    def fn(a_, b_, r_):  # a cutoff of 2σ cuts inside this 9 × 10 image
        return render_silhouette(a_, b_, r_, (9, 10), tau=0.2, cutoff=2.0)

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6)


def test_the_cutoff_is_a_setting():
    gen = torch.Generator().manual_seed(3)
    a, b, rad = _segments(gen, 1, 4)
    r = SoftSilhouetteRenderer(SilhouetteSettings(cutoff=None))
    torch.testing.assert_close(r(a, b, rad, (60, 80)), render_silhouette(a, b, rad, (60, 80), cutoff=None))
    torch.testing.assert_close(r(a, b, rad, (60, 80), cutoff=3.0), render_silhouette(a, b, rad, (60, 80), cutoff=3.0))
    assert SilhouetteSettings().cutoff == DEFAULT_CUTOFF
    for bad in (0, -1.0, math.nan, math.inf, "5", True):
        with pytest.raises(ConfigError, match="cutoff"):
            SilhouetteSettings(cutoff=bad)
        with pytest.raises(ConfigError, match="cutoff"):
            render_silhouette(a, b, rad, (6, 8), cutoff=bad)
    assert cutoff_error_bound(28) == pytest.approx(9.569e-6, rel=1e-3)  # 28 · 1.2661 · e^(−15.125)
    assert cutoff_error_bound(28, None) == 0.0 and cutoff_error_bound(0) == 0.0
    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match="n_segments"):
            cutoff_error_bound(bad)


# ---- the compiled field (motionbase.render._silhouette_cpu) against the torch path

@pytest.mark.parametrize("dtype", [torch.float32, F64], ids=["float32", "float64"])
def test_the_compiled_field_equals_the_torch_path_within_the_cutoff_bound(dtype):
    """Discs, short (Taylor) and long segments, boxes cut by the border and one off the image: the
    compiled field against the torch path's, within the cutoff's bound (it also leaves out a box's
    pixels farther than cutoff · σ from the segment), and never above it."""
    gen = torch.Generator().manual_seed(4)
    a, b, rad = _segments(gen, 5, 12, dtype=dtype)
    a[4, 5], b[4, 5] = a[4, 5] - 500, b[4, 5] - 500  # off the image
    for cutoff in (3.0, DEFAULT_CUTOFF):
        ref = render_silhouette(a, b, rad, (60, 80), cutoff=cutoff, return_field=True)
        got = render_silhouette(a, b, rad, (60, 80), cutoff=cutoff, return_field=True, backend="compiled")
        assert got.field.dtype == dtype and got.field.shape == ref.field.shape
        diff = ref.field.double() - got.field.double()
        tol = 1e-5 if dtype == torch.float32 else 1e-12
        assert float(diff.max()) <= cutoff_error_bound(12, cutoff) + tol
        assert float(diff.min()) >= -tol
        torch.testing.assert_close(got.silhouette, ref.silhouette, atol=cutoff_error_bound(12, cutoff) / (4 * DEFAULT_TAU) + 10 * tol, rtol=0)
    assert render_silhouette(a[:0], b[:0], rad[0], (5, 4), backend="compiled").shape == (0, 5, 4)


def test_the_compiled_gradients_equal_autograd_through_the_torch_path():
    gen = torch.Generator().manual_seed(5)
    a, b, rad = _segments(gen, 4, 10, size=(40, 50), length=15.0)
    weights = torch.rand(4, 40, 50, generator=gen, dtype=F64)
    grads = []
    for backend in ("torch", "compiled"):
        inputs = [x.clone().requires_grad_(True) for x in (a, b, rad)]
        (render_silhouette(*inputs, (40, 50), backend=backend) * weights).sum().backward()
        grads.append([x.grad for x in inputs])
    for g_torch, g_compiled in zip(*grads):
        # the pixels left out beyond cutoff · σ carry gradients below the bound as well
        torch.testing.assert_close(g_compiled, g_torch, atol=1e-4, rtol=1e-6)
        assert float(g_torch.abs().max()) > 0.1


def test_the_compiled_field_passes_gradcheck():
    a = torch.tensor([[[2.2, 2.5], [6.3, 4.1]], [[1.7, 3.2], [5.5, 5.5]]], dtype=F64)
    b = torch.tensor([[[7.1, 3.6], [6.31, 4.12]], [[7.5, 1.9], [5.5, 5.5]]], dtype=F64)
    rad = torch.tensor([[1.1, 0.9], [1.3, 1.0]], dtype=F64)
    inputs = tuple(x.clone().requires_grad_(True) for x in (a, b, rad))

    def fn(a_, b_, r_):  # a short segment, a disc and two long ones; the cutoff cuts inside the image
        return render_silhouette(a_, b_, r_, (9, 10), tau=0.2, cutoff=2.0, backend="compiled")

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6)


def test_the_render_backend_is_checked_and_auto_takes_the_compiled_field_on_the_cpu(monkeypatch):
    from motionbase.render import _silhouette_cpu

    gen = torch.Generator().manual_seed(6)
    a, b, rad = _segments(gen, 2, 4)
    calls = []
    real = _silhouette_cpu.bounded_field_cpu
    monkeypatch.setattr(_silhouette_cpu, "bounded_field_cpu", lambda *args: calls.append(1) or real(*args))
    render_silhouette(a, b, rad, (60, 80), backend="auto")
    render_silhouette(a, b, rad, (60, 80))  # the default: the torch path
    render_silhouette(a, b, rad, (60, 80), backend="auto", cutoff=None)  # exact: the torch path
    assert calls == [1]
    assert SoftSilhouetteRenderer(SilhouetteSettings(backend="auto"))(a, b, rad, (60, 80)).shape == (2, 60, 80)
    assert calls == [1, 1]
    for bad in ("numba", None, 1):
        with pytest.raises(ConfigError, match="backend must be one of"):
            render_silhouette(a, b, rad, (6, 8), backend=bad)
        with pytest.raises(ConfigError, match="backend must be one of"):
            SilhouetteSettings(backend=bad)
    with pytest.raises(ConfigError, match="the compiled backend needs numba, float32/float64 CPU tensors and a cutoff"):
        render_silhouette(a, b, rad, (6, 8), backend="compiled", cutoff=None)


@pytest.mark.parametrize("backend", ["torch", "compiled"])
def test_non_finite_coordinates_are_an_input_error(backend):
    from motionbase.errors import InputError

    gen = torch.Generator().manual_seed(7)
    a, b, rad = _segments(gen, 2, 4)
    for bad in (math.nan, math.inf):
        a2 = a.clone()
        a2[1, 2, 0] = bad
        with pytest.raises(InputError, match="render_silhouette: a holds NaN or infinite values"):
            render_silhouette(a2, b, rad, (60, 80), backend=backend)
        b2 = b.clone()
        b2[0, 1, 1] = bad
        with pytest.raises(InputError, match="render_silhouette: b holds NaN or infinite values"):
            render_silhouette(a, b2, rad, (60, 80), backend=backend)


def test_the_compiled_kernels_skip_boxes_outside_the_image():
    """The kernels' own guard: a box not inside the image (as a NaN coordinate would give) is never
    written, whatever the caller passes."""
    from motionbase.render import _silhouette_cpu

    terms = torch.zeros(1, 3, len(_silhouette_cpu.TERMS), dtype=F64)
    terms[..., 0:2] = 5.0  # the centre c
    terms[..., 2] = 0.3  # k_x
    terms[..., 4] = 1.0  # β/2
    terms[..., 5] = 1.0  # K
    short = torch.zeros(1, 3, dtype=torch.bool)
    boxes = torch.tensor([[[-(2**62), 0, 4, 4], [3, 3, 4, 4], [6, 6, 5, 5]]], dtype=torch.int64)  # bad, good, past the edge
    field = _silhouette_cpu.bounded_field_cpu(terms, short, boxes, 8, 8, DEFAULT_CUTOFF)
    assert field.shape == (1, 8, 8) and bool(torch.isfinite(field).all())
    assert float(field[0, 3:7, 3:7].abs().sum()) > 0 and float(field[0, :3].abs().sum()) == 0.0
    # the box past the edge would wrap its row 6, columns 8-10 onto row 7, columns 0-2
    assert float(field[0, 7, :3].abs().sum()) == 0.0 and float(field[0, 6:, 7].abs().sum()) == 0.0
