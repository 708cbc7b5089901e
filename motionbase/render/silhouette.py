"""Soft convolution-curve silhouettes of projected body segments (paper Sec. 3.1, Fig. 1c).

The 2D body model is the iso-curve ``F = T`` of a scalar field obtained by convolving the projected
skeleton with a Gaussian kernel:

    F(u) = Σ_s w_s ∫_0^1 k(|u − (a_s + t (b_s − a_s))| / σ_s) dt,        k(r) = exp(−r²/2).

The segment integral has a closed form through ``erf``. Write ``d = b − a``, ``L = |d|``,
``e = d / L``, ``n = e`` turned by +90°, ``c = (a + b)/2`` and, for a point ``u``,
``m = (u − c)·e / (√2 σ)``, ``h = (u − c)·n`` and ``β = L / (√2 σ)``; then

    ∫_0^1 k dt = √π / (2β) · exp(−h²/2σ²) · [erf(m + β/2) − erf(m − β/2)].

Kernel parameters (see :func:`convolution_kernel`). ``σ_s = ρ_s / √(2 ln(1/T))`` and

    w_s = L_s / (√(2π) σ_s erf(β_s / 2)),

i.e. the arclength-normalised kernel ``L/(√(2π)σ)`` of a long segment divided by the plateau value
``erf(β/2)`` that the field reaches on the perpendicular through the segment's midpoint. With it,
``F_s = exp(−h²/2σ²)`` exactly on that perpendicular for *every* length, so the iso-curve crosses it
at distance ``ρ_s``; for a long segment this holds along its whole middle part (``w → L/(√(2π)σ)``),
and a zero-length segment becomes the disc of radius ``ρ_s`` (``w → 1``). Plain arclength
normalisation would make short segments (a head or a hand whose length is close to its radius,
a limb foreshortened towards the camera) fade below ``T`` and vanish from the silhouette.

Short segments (``β < SHORT_SEGMENT_BETA``) use a Taylor expansion in ``β`` around the midpoint, so
the field and its gradients stay finite and accurate down to ``L = 0``.

Coordinates are pixels ``(x, y)``: x to the right (column), y down (row). Pixel ``(row i, col j)``
is the point ``(x = j, y = i)`` (OpenCV convention: pixel centres at integer coordinates).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Literal, overload

import torch
from torch import nn

from motionbase._validation import check_floating, check_same_device, check_tensor
from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError

__all__ = [
    "DEFAULT_THRESHOLD",
    "DEFAULT_TAU",
    "DEFAULT_CUTOFF",
    "FIELD_TAIL_BOUND",
    "cutoff_error_bound",
    "DEFAULT_CHUNK_SIZE",
    "RENDER_BACKENDS",
    "SHORT_SEGMENT_BETA",
    "ConvolutionKernel",
    "FieldWithGrad",
    "SilhouetteRender",
    "SilhouetteSettings",
    "convolution_kernel",
    "segment_field",
    "render_silhouette",
    "soft_iou_loss",
    "SoftSilhouetteRenderer",
    "SilhouetteLoss",
]

#: Iso-level ``T`` of the convolution field that defines the body outline.
DEFAULT_THRESHOLD = 0.5
#: Temperature of the soft silhouette ``sigmoid((F − T)/τ)``, in field units. At the outline of a
#: long segment ``|∂F/∂h| = 2 T ln(1/T) / ρ`` (0.69/ρ for T = 0.5), so the 0.27→0.73 transition of the
#: sigmoid is about ``2τ/|∂F/∂h|`` = 0.14 ρ pixels wide.
DEFAULT_TAU = 0.05
#: Implementations of the bounded field of :func:`render_silhouette`: ``"torch"`` (any device),
#: ``"compiled"`` (the numba kernels of :mod:`motionbase.render._silhouette_cpu`: CPU float32/float64,
#: with a cutoff) and ``"auto"`` (compiled where it applies, else torch).
RENDER_BACKENDS = ("torch", "compiled", "auto")
#: Particles rendered together: each temporary holds at most ``chunk_size · S · H · W`` elements.
DEFAULT_CHUNK_SIZE = 8
#: Segments with ``β = L/(√2 σ)`` below this use the Taylor branch of the segment integral (the
#: closed form loses ``eps/β`` to cancellation; the Taylor remainder is ``O(β⁶)`` ≈ 1e-9 here).
SHORT_SEGMENT_BETA = 0.1
#: Smoothing constant of the soft IoU, in pixels² (two empty masks have IoU 1, loss 0).
DEFAULT_IOU_EPS = 1.0
#: A segment's field is evaluated only at pixels within ``cutoff · σ_s`` of its bounding box (in x
#: and in y); beyond, it is below ``FIELD_TAIL_BOUND · exp(−cutoff²/2)`` (:func:`cutoff_error_bound`).
#: At 5.5 and 28 segments the field is within 9.6e-6 of the exact one everywhere (9.57e-6), the soft
#: silhouette (τ = 0.05) within 4.8e-5.
DEFAULT_CUTOFF = 5.5
#: ``max_β min(w(β), 1 / erf(β/2)) = 1 / erf(√π / 2)``: the largest weight of a segment's field tail
#: (module docstring of :func:`cutoff_error_bound`).
FIELD_TAIL_BOUND = 1.0 / math.erf(0.5 * math.sqrt(math.pi))
#: Segment–pixel pairs evaluated together by the bounded renderer (bounds its temporaries).
PAIR_CHUNK = 1 << 18

_SQRT2 = math.sqrt(2.0)
_SQRT_PI = math.sqrt(math.pi)


# --------------------------------------------------------------------------------------------------
# Output containers
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConvolutionKernel:
    """Per-segment Gaussian kernel of the convolution field.

    Shapes:
        sigma: (N, S) kernel width σ_s in pixels.
        weight: (N, S) kernel weight w_s (dimensionless).
    """

    sigma: torch.Tensor
    weight: torch.Tensor


@dataclass(frozen=True)
class FieldWithGrad:
    """Convolution field and its analytic gradient at a set of points.

    Shapes:
        value: (N, P) field F(u).
        grad: (N, P, 2) gradient ∇F(u) = (∂F/∂x, ∂F/∂y), per pixel.
    """

    value: torch.Tensor
    grad: torch.Tensor


@dataclass(frozen=True)
class SilhouetteRender:
    """Dense render of the convolution-curve model.

    Shapes:
        silhouette: (N, H, W) soft silhouette sigmoid((F − T)/τ) in (0, 1).
        field: (N, H, W) convolution field F at the pixel centres.
    """

    silhouette: torch.Tensor
    field: torch.Tensor


@dataclass(frozen=True)
class SilhouetteSettings:
    """Settings of :class:`SoftSilhouetteRenderer` (any field can be overridden per call).

    Attributes:
        threshold: iso-level T in (0, 1) of the outline.
        tau: sigmoid temperature τ > 0 (field units).
        chunk_size: particles rendered together (memory bound: ``chunk_size·S·rows·W`` elements
            per temporary of an exact render; the segment–pixel pairs of ``chunk_size`` bodies with a
            cut-off).
        row_chunk_size: pixel rows rendered together (``None``: the whole image; exact renders only).
        cutoff: evaluate each segment only within ``cutoff · σ`` of it (:func:`cutoff_error_bound`);
            ``None``: every segment at every pixel (exact).
        backend: ``"torch"``, ``"compiled"`` or ``"auto"`` (:func:`render_silhouette`).
    """

    threshold: float = DEFAULT_THRESHOLD
    tau: float = DEFAULT_TAU
    chunk_size: int = DEFAULT_CHUNK_SIZE
    row_chunk_size: int | None = None
    cutoff: float | None = DEFAULT_CUTOFF
    backend: str = "torch"

    def __post_init__(self) -> None:
        _check_threshold(self.threshold)
        _check_tau(self.tau)
        _check_chunk(self.chunk_size, "chunk_size")
        if self.row_chunk_size is not None:
            _check_chunk(self.row_chunk_size, "row_chunk_size")
        _check_cutoff(self.cutoff)
        if self.backend not in RENDER_BACKENDS:
            raise ConfigError(f"backend must be one of {RENDER_BACKENDS}, got {self.backend!r}")


# --------------------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------------------
def _check_threshold(threshold: float) -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)):
        raise ConfigError(f"threshold must be a number in (0, 1), got {threshold!r}")
    if not 0.0 < float(threshold) < 1.0:
        raise ConfigError(f"threshold must lie in (0, 1), got {threshold}")
    return float(threshold)


def _check_tau(tau: float) -> float:
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not float(tau) > 0.0:
        raise ConfigError(f"tau must be a positive number, got {tau!r}")
    return float(tau)


def _check_cutoff(cutoff: float | None) -> float | None:
    if cutoff is None:
        return None
    if isinstance(cutoff, bool) or not isinstance(cutoff, (int, float)) or not 0 < cutoff < math.inf:
        raise ConfigError(f"cutoff must be a positive number of kernel widths, or None, got {cutoff!r}")
    return float(cutoff)


def _check_chunk(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    return value


def _check_image_size(image_size: object) -> tuple[int, int]:
    ok = (
        isinstance(image_size, (tuple, list))
        and len(image_size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in image_size)
    )
    if not ok:
        raise ConfigError(f"image_size must be a pair of positive ints (H, W), got {image_size!r}")
    return int(image_size[0]), int(image_size[1])


def _check_per_segment(x: object, name: str, n: int, s: int, ref: torch.Tensor) -> torch.Tensor:
    """Accept a per-segment tensor of shape (S,) or (N, S); return it broadcast to (N, S)."""
    x = check_tensor(x, name)
    if not (x.shape == (s,) or x.shape == (n, s)):
        raise ShapeError(f"{name} must have shape ({s},) or ({n}, {s}), got {tuple(x.shape)}")
    check_floating(x, name)
    check_same_device(("a", ref), (name, x))
    if x.dtype != ref.dtype:
        raise DTypeError(f"{name} has dtype {x.dtype} but a has {ref.dtype}; use one dtype")
    return x.expand(n, s)


def _check_segments(a: object, b: object) -> tuple[torch.Tensor, torch.Tensor]:
    a = check_tensor(a, "a", shape=("N", "S", 2))
    b = check_tensor(b, "b", shape=("N", "S", 2))
    if a.shape != b.shape:
        raise ShapeError(f"a and b must have the same shape (N, S, 2), got {tuple(a.shape)} and {tuple(b.shape)}")
    check_floating(a, "a")
    check_floating(b, "b")
    check_same_device(("a", a), ("b", b))
    if a.dtype != b.dtype:
        raise DTypeError(f"b has dtype {b.dtype} but a has {a.dtype}; use one dtype")
    return a, b


def _check_positive(x: torch.Tensor, name: str) -> None:
    if x.numel() and not bool((x > 0).all()):
        raise InputError(f"{name} must be positive everywhere, got minimum {x.min().item():.6g}")


# --------------------------------------------------------------------------------------------------
# Kernel parameters
# --------------------------------------------------------------------------------------------------
def convolution_kernel(
    a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, threshold: float = DEFAULT_THRESHOLD
) -> ConvolutionKernel:
    """Kernel width and weight that put the iso-curve ``F = T`` at distance ρ_s from each segment.

    Args:
        a: segment start points in pixels.
        b: segment end points in pixels.
        radius: half-width ρ_s > 0 of each limb's outline in pixels.
        threshold: iso-level T in (0, 1).

    Returns:
        ConvolutionKernel with σ_s = ρ_s / √(2 ln(1/T)) and
        w_s = L_s / (√(2π) σ_s erf(β_s/2)), β_s = L_s / (√2 σ_s) (→ 1 as L_s → 0).

    Shapes:
        a, b: (N, S, 2).
        radius: (S,) or (N, S).
        output sigma, weight: (N, S).

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes, non-float or mixed dtypes/devices.
        InputError: a non-positive radius.
        ConfigError: threshold outside (0, 1).
    """
    a, b = _check_segments(a, b)
    n, s, _ = a.shape
    radius = _check_per_segment(radius, "radius", n, s, a)
    _check_positive(radius, "radius")
    threshold = _check_threshold(threshold)
    return _kernel(a, b, radius, threshold)


def _kernel(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, threshold: float) -> ConvolutionKernel:
    # σ = ρ / √(2 ln(1/T))   (exp(−ρ²/2σ²) = T)
    sigma = radius / math.sqrt(2.0 * math.log(1.0 / threshold))
    d = b - a
    # β² = L² / (2σ²)
    beta2 = (d * d).sum(-1) / (2.0 * sigma * sigma)
    short = beta2 < SHORT_SEGMENT_BETA**2
    beta = torch.sqrt(torch.where(short, torch.ones_like(beta2), beta2))
    # w = β / (√π erf(β/2))  ( = L / (√(2π) σ erf(β/2)) )
    w_long = beta / (_SQRT_PI * torch.erf(0.5 * beta))
    # w ≈ 1 / (1 − β²/12 + β⁴/160 − β⁶/2688)   (Taylor of erf(β/2); remainder β⁸/55296)
    w_short = 1.0 / (1.0 - beta2 / 12.0 + beta2 * beta2 / 160.0 - beta2 * beta2 * beta2 / 2688.0)
    weight = torch.where(short, w_short, w_long)
    return ConvolutionKernel(sigma=sigma, weight=weight)


# --------------------------------------------------------------------------------------------------
# Closed-form field
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _SegmentTerms:
    """Per-segment constants of the closed form, shaped (..., S) to broadcast against points."""

    cx: torch.Tensor  # midpoint c = (a + b)/2
    cy: torch.Tensor
    dx: torch.Tensor  # d = b − a
    dy: torch.Tensor
    ex: torch.Tensor  # unit direction e (finite garbage on short segments, never used there)
    ey: torch.Tensor
    kx: torch.Tensor  # e / (√2σ)
    ky: torch.Tensor
    inv_s2sigma: torch.Tensor  # 1 / (√2σ)
    inv_2sigma2: torch.Tensor  # 1 / (2σ²)
    half_beta: torch.Tensor  # β/2 (safe on short segments)
    coef: torch.Tensor  # w √π / (2β): F_s = coef · g · D on long segments
    weight: torch.Tensor
    length: torch.Tensor  # L (safe on short segments)
    beta2: torch.Tensor  # β² (exact everywhere)
    short: torch.Tensor  # bool (..., S)


def _segment_terms(a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor, weight: torch.Tensor) -> _SegmentTerms:
    d = b - a
    c = 0.5 * (a + b)
    len2 = (d * d).sum(-1)
    inv_2sigma2 = 0.5 / (sigma * sigma)
    # β² = L² / (2σ²)
    beta2 = len2 * inv_2sigma2
    short = beta2 < SHORT_SEGMENT_BETA**2
    # safe length: the sqrt (and 1/L) are never evaluated at L = 0
    length = torch.sqrt(torch.where(short, torch.ones_like(len2), len2))
    e = d / length[..., None]
    inv_s2sigma = 1.0 / (_SQRT2 * sigma)
    k = e * inv_s2sigma[..., None]
    beta = length * inv_s2sigma
    # K = w √π / (2β)
    coef = weight * _SQRT_PI / (2.0 * beta)
    return _SegmentTerms(
        cx=c[..., 0], cy=c[..., 1], dx=d[..., 0], dy=d[..., 1], ex=e[..., 0], ey=e[..., 1],
        kx=k[..., 0], ky=k[..., 1], inv_s2sigma=inv_s2sigma, inv_2sigma2=inv_2sigma2,
        half_beta=0.5 * beta, coef=coef, weight=weight, length=length, beta2=beta2, short=short,
    )


def _unsqueeze_terms(t: _SegmentTerms, dims: int) -> _SegmentTerms:
    """Insert ``dims`` singleton axes before the segment axis (to broadcast against point axes)."""
    def f(x: torch.Tensor) -> torch.Tensor:
        return x.reshape(x.shape[:-1] + (1,) * dims + x.shape[-1:])
    return _SegmentTerms(**{k.name: f(getattr(t, k.name)) for k in dataclasses.fields(t)})


def _select_columns(t: _SegmentTerms, cols: torch.Tensor) -> _SegmentTerms:
    return _SegmentTerms(**{k.name: getattr(t, k.name).index_select(-1, cols) for k in dataclasses.fields(t)})


def _field_long(vx: torch.Tensor, vy: torch.Tensor, t: _SegmentTerms, want_grad: bool):
    """Closed form on (vx, vy) = u − c; returns per-segment terms (..., S).

    Without the gradient only ``t.kx, t.ky, t.half_beta, t.coef`` are read (any object with them)."""
    # m = (u − c)·e / (√2σ) ,  ĥ = (u − c)·n / (√2σ) with n = (−e_y, e_x)
    m = vx * t.kx + vy * t.ky
    hh = vy * t.kx - vx * t.ky
    # g = exp(−h²/2σ²)
    g = torch.exp(-hh * hh)
    am = m.abs()
    # D = erf(m + β/2) − erf(m − β/2) = erfc(|m| − β/2) − erfc(|m| + β/2)   (D is even in m)
    dd = torch.erfc(am - t.half_beta) - torch.erfc(am + t.half_beta)
    # F_s = w √π/(2β) · g · D
    f = t.coef * g * dd
    if not want_grad:
        return f, None, None
    # ∂F_s/∂s = w g (exp(−(m + β/2)²) − exp(−(m − β/2)²)) / L
    ds = t.weight * g * (torch.exp(-(m + t.half_beta) ** 2) - torch.exp(-(m - t.half_beta) ** 2)) / t.length
    # ∂F_s/∂h = −(h/σ²) F_s = −(√2 ĥ / σ) F_s = −2 ĥ F_s / (√2 σ)
    dh = -2.0 * hh * t.inv_s2sigma * f
    # ∇F_s = ∂F/∂s e + ∂F/∂h n
    gx = ds * t.ex - dh * t.ey
    gy = ds * t.ey + dh * t.ex
    return f, gx, gy


def _field_short(vx: torch.Tensor, vy: torch.Tensor, t: _SegmentTerms, want_grad: bool):
    """Taylor branch in β (exact at L = 0, remainder O(β⁶)); per-segment terms (..., S).

    Without the gradient only ``t.dx, t.dy, t.inv_2sigma2, t.beta2, t.weight`` are read."""
    # E = exp(−|u − c|²/2σ²)
    e_ = torch.exp(-(vx * vx + vy * vy) * t.inv_2sigma2)
    # q = m β = (u − c)·d / (2σ²)
    q = (vx * t.dx + vy * t.dy) * t.inv_2sigma2
    q2 = q * q
    b2 = t.beta2
    # P = 1 + (4q² − 2β²)/24 + (16q⁴ − 48q²β² + 12β⁴)/1920
    p = 1.0 + (4.0 * q2 - 2.0 * b2) / 24.0 + (16.0 * q2 * q2 - 48.0 * q2 * b2 + 12.0 * b2 * b2) / 1920.0
    # F_s = w E P
    f = t.weight * e_ * p
    if not want_grad:
        return f, None, None
    # ∂P/∂q = q/3 + q³/30 − q β²/20
    dp = q / 3.0 + q2 * q / 30.0 - q * b2 / 20.0
    # ∇F_s = w E (−(u − c)/σ² P + ∂P/∂q · d/(2σ²))
    we = t.weight * e_
    gx = we * (-2.0 * vx * t.inv_2sigma2 * p + dp * t.dx * t.inv_2sigma2)
    gy = we * (-2.0 * vy * t.inv_2sigma2 * p + dp * t.dy * t.inv_2sigma2)
    return f, gx, gy


def _field(px: torch.Tensor, py: torch.Tensor, t: _SegmentTerms, want_grad: bool):
    """Field (and gradient) at points (px, py) broadcastable against the terms' shape (..., S).

    The sum over segments is taken over the last axis; returns ``(F, Fx, Fy)`` without it.
    """
    f, gx, gy = _field_long(px - t.cx, py - t.cy, t, want_grad)
    any_short = t.short.flatten(0, -2).any(0) if t.short.ndim > 1 else t.short
    if not bool(any_short.any()):
        return f.sum(-1), (gx.sum(-1) if want_grad else None), (gy.sum(-1) if want_grad else None)
    zero = torch.zeros((), dtype=f.dtype, device=f.device)
    # keep the closed form on long segments only (short entries are finite garbage)
    total = torch.where(t.short, zero, f).sum(-1)
    tgx = torch.where(t.short, zero, gx).sum(-1) if want_grad else None
    tgy = torch.where(t.short, zero, gy).sum(-1) if want_grad else None
    # the Taylor branch, evaluated only on the segment columns that have a short entry
    ts = _select_columns(t, any_short.nonzero().squeeze(1))
    fs, sgx, sgy = _field_short(px - ts.cx, py - ts.cy, ts, want_grad)
    total = total + torch.where(ts.short, fs, zero).sum(-1)
    if want_grad:
        tgx = tgx + torch.where(ts.short, sgx, zero).sum(-1)
        tgy = tgy + torch.where(ts.short, sgy, zero).sum(-1)
    return total, tgx, tgy


@overload
def segment_field(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor,
                  weight: torch.Tensor, return_grad: Literal[False] = ...) -> torch.Tensor: ...
@overload
def segment_field(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor,
                  weight: torch.Tensor, return_grad: Literal[True]) -> FieldWithGrad: ...
def segment_field(points, a, b, sigma, weight, return_grad=False):
    """Closed-form convolution field ``F(u) = Σ_s w_s ∫_0^1 exp(−|u − a_s − t d_s|²/2σ_s²) dt``.

    Args:
        points: query points u in pixels (x, y).
        a: segment start points in pixels.
        b: segment end points in pixels.
        sigma: kernel width σ_s > 0 in pixels (e.g. from :func:`convolution_kernel`).
        weight: kernel weight w_s.
        return_grad: also return the analytic gradient ∇F (differentiable itself).

    Returns:
        The field F (N, P), or a :class:`FieldWithGrad` with ``value`` (N, P) and ``grad`` (N, P, 2)
        when ``return_grad``.

    Shapes:
        points: (N, P, 2).
        a, b: (N, S, 2).
        sigma, weight: (S,) or (N, S).
        output: (N, P) [and (N, P, 2)].

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes, non-float or mixed dtypes/devices.
        InputError: a non-positive sigma.
    """
    a, b = _check_segments(a, b)
    n, s, _ = a.shape
    points = check_tensor(points, "points", shape=(n, "P", 2))
    check_floating(points, "points")
    check_same_device(("a", a), ("points", points))
    if points.dtype != a.dtype:
        raise DTypeError(f"points has dtype {points.dtype} but a has {a.dtype}; use one dtype")
    sigma = _check_per_segment(sigma, "sigma", n, s, a)
    weight = _check_per_segment(weight, "weight", n, s, a)
    _check_positive(sigma, "sigma")
    t = _unsqueeze_terms(_segment_terms(a, b, sigma, weight), 1)  # (N, 1, S)
    f, gx, gy = _field(points[..., 0:1], points[..., 1:2], t, bool(return_grad))
    if not return_grad:
        return f
    return FieldWithGrad(value=f, grad=torch.stack((gx, gy), dim=-1))


# --------------------------------------------------------------------------------------------------
# Dense soft silhouette
# --------------------------------------------------------------------------------------------------
@overload
def render_silhouette(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, image_size: tuple[int, int],
                      threshold: float = ..., tau: float = ..., chunk_size: int = ...,
                      row_chunk_size: int | None = ..., return_field: Literal[False] = ...,
                      cutoff: float | None = ..., backend: str = ...) -> torch.Tensor: ...
@overload
def render_silhouette(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, image_size: tuple[int, int],
                      threshold: float = ..., tau: float = ..., chunk_size: int = ...,
                      row_chunk_size: int | None = ..., *, return_field: Literal[True],
                      cutoff: float | None = ..., backend: str = ...) -> SilhouetteRender: ...
def render_silhouette(
    a,
    b,
    radius,
    image_size,
    threshold=DEFAULT_THRESHOLD,
    tau=DEFAULT_TAU,
    chunk_size=DEFAULT_CHUNK_SIZE,
    row_chunk_size=None,
    return_field=False,
    cutoff=DEFAULT_CUTOFF,
    backend="torch",
):
    """Soft silhouette ``sigmoid((F − T)/τ)`` of the convolution curves at every pixel centre.

    Differentiable w.r.t. ``a``, ``b`` and ``radius`` (autograd through the closed form).

    With a ``cutoff`` (the default) each segment's field is evaluated only on the pixels of its
    bounding box grown by ``cutoff · σ_s`` and summed into the image (``index_add``), so the work is
    that of the body's neighbourhood, not of ``S`` whole images; the field is then low by at most
    :func:`cutoff_error_bound` anywhere (never high: only positive terms are left out), the soft
    silhouette by at most that over ``4τ``, and the hard mask ``F > T`` differs from the exact one
    only where ``F`` lies within that bound above ``T``. ``cutoff=None`` evaluates every segment at
    every pixel (exact), chunked over particles (``chunk_size``) and pixel rows (``row_chunk_size``):
    every temporary holds at most ``chunk_size · S · row_chunk_size · W`` elements. Under autograd the
    tensors saved for backward are kept for all chunks; use ``torch.no_grad()`` for pure rendering.

    ``backend="compiled"`` (or ``"auto"``, where it applies: numba, CPU float32/float64 tensors and a
    ``cutoff``) sums the bounded field with the kernels of :mod:`motionbase.render._silhouette_cpu`,
    all particles at once, and differentiates it with their analytic backward (once; no double
    backward): faster under autograd (docs/benchmarks/speed.md, "The offline passes' cost against the filter"), and within the cutoff's
    error bound of the torch path (it sums in float64, and also leaves out a box's pixels farther
    than ``cutoff · σ`` from the segment itself). The default stays ``"torch"``, so the synthetic sequences rendered with it stay bit for
    bit those the benchmarks measured; the refinement asks for ``"auto"``.

    Args:
        a: segment start points in pixels (x right, y down; pixel (i, j) is the point (j, i)).
        b: segment end points in pixels.
        radius: half-width ρ_s > 0 of each limb's outline in pixels.
        image_size: (H, W).
        threshold: iso-level T in (0, 1).
        tau: sigmoid temperature τ > 0 (field units).
        chunk_size: particles per chunk.
        row_chunk_size: pixel rows per chunk of an exact render (``None``: all rows).
        return_field: also return the field F.
        cutoff: kernel widths σ around each segment within which it is evaluated; ``None``: exact.
        backend: ``"torch"``, ``"compiled"`` or ``"auto"`` (see above).

    Returns:
        The soft silhouette (N, H, W), or a :class:`SilhouetteRender` (silhouette and field) when
        ``return_field``.

    Shapes:
        a, b: (N, S, 2).
        radius: (S,) or (N, S).
        output: (N, H, W).

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes, non-float or mixed dtypes/devices.
        InputError: a non-positive radius, or non-finite coordinates or radii.
        ConfigError: bad threshold, tau, chunk sizes, cutoff, image_size or backend, or the
            compiled backend where it does not apply.
    """
    h, w = _check_image_size(image_size)
    threshold = _check_threshold(threshold)
    tau = _check_tau(tau)
    chunk_size = _check_chunk(chunk_size, "chunk_size")
    rows = h if row_chunk_size is None else _check_chunk(row_chunk_size, "row_chunk_size")
    cutoff = _check_cutoff(cutoff)
    kern = convolution_kernel(a, b, radius, threshold)
    for name, x in (("a", a), ("b", b), ("radius", radius)):
        if not bool(torch.isfinite(x.detach()).all()):
            raise InputError(f"render_silhouette: {name} holds NaN or infinite values")
    n = a.shape[0]
    t_all = _segment_terms(a, b, kern.sigma, kern.weight)  # (N, S)
    if _use_compiled_field(backend, cutoff, a):
        field = _bounded_field_compiled(a, b, kern.sigma, t_all, h, w, cutoff)
    elif cutoff is not None:
        # chunked over particles, so the index of segment–pixel pairs stays bounded too
        fields = []
        for i0 in range(0, n, chunk_size):
            idx = slice(i0, min(i0 + chunk_size, n))
            t = _SegmentTerms(**{k.name: getattr(t_all, k.name)[idx] for k in dataclasses.fields(t_all)})
            fields.append(_bounded_field(a[idx], b[idx], kern.sigma[idx], t, h, w, cutoff))
        field = torch.cat(fields, dim=0) if fields else a.new_zeros((0, h, w))
    else:
        xs = torch.arange(w, dtype=a.dtype, device=a.device).reshape(1, 1, w, 1)
        ys = torch.arange(h, dtype=a.dtype, device=a.device).reshape(1, h, 1, 1)
        fields = []
        for i0 in range(0, n, chunk_size):
            idx = slice(i0, min(i0 + chunk_size, n))
            t = _SegmentTerms(**{k.name: getattr(t_all, k.name)[idx] for k in dataclasses.fields(t_all)})
            t = _unsqueeze_terms(t, 2)  # (n, 1, 1, S)
            strips = [_field(xs, ys[:, r0:r0 + rows], t, False)[0] for r0 in range(0, h, rows)]
            fields.append(torch.cat(strips, dim=1) if len(strips) > 1 else strips[0])
        field = torch.cat(fields, dim=0) if fields else a.new_zeros((0, h, w))
    # silhouette = sigmoid((F − T)/τ)
    sil = torch.sigmoid((field - threshold) / tau)
    if return_field:
        return SilhouetteRender(silhouette=sil, field=field)
    return sil


def cutoff_error_bound(n_segments: int, cutoff: float = DEFAULT_CUTOFF) -> float:
    """How far below the exact field a render with ``cutoff`` can be, anywhere: ``S · C · exp(−k²/2)``.

    A pixel outside a segment's box grown by ``k σ`` lies farther than ``r = k σ`` from the segment,
    where its field is ``F_s(u) = w ∫_0^1 exp(−|u − p(t)|²/2σ²) dt``. Every point of the segment is at
    least ``r`` away, so ``F_s ≤ w exp(−r²/2σ²)``; and the Gaussian's integral along the segment's
    line is at most ``√(2π) σ``, so ``F_s ≤ w √(2π) σ / L · exp(−r²/2σ²) = exp(−r²/2σ²) / erf(β/2)``.
    The smaller of the two weights, ``w = β / (√π erf(β/2))`` rising from 1 and ``1/erf(β/2)``
    falling, is largest where they meet, at ``β = √π``: ``C = 1 / erf(√π/2) ≈ 1.266``
    (:data:`FIELD_TAIL_BOUND`). Summed over the ``S`` segments a pixel may miss: ``S · C · e^{−k²/2}``.
    The soft silhouette moves by at most ``1/(4τ)`` times that.

    Raises:
        ConfigError: a bad count or cutoff.
    """
    if isinstance(n_segments, bool) or not isinstance(n_segments, int) or n_segments < 0:
        raise ConfigError(f"n_segments must be an int >= 0, got {n_segments!r}")
    k = _check_cutoff(cutoff)
    if k is None:
        return 0.0
    # |F − F̂| ≤ S · C · exp(−k²/2)
    return n_segments * FIELD_TAIL_BOUND * math.exp(-0.5 * k * k)


def _use_compiled_field(backend: object, cutoff: float | None, a: torch.Tensor) -> bool:
    """Whether ``backend`` selects the compiled field for this render (ConfigError if it cannot)."""
    if backend not in RENDER_BACKENDS:
        raise ConfigError(f"backend must be one of {RENDER_BACKENDS}, got {backend!r}")
    if backend == "torch":
        return False
    from motionbase.render import _silhouette_cpu

    applies = (_silhouette_cpu.AVAILABLE and cutoff is not None and a.device.type == "cpu"
               and a.dtype in (torch.float32, torch.float64))
    if backend == "compiled" and not applies:
        raise ConfigError("the compiled backend needs numba, float32/float64 CPU tensors and a cutoff")
    return applies


def _boxes(a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor, h: int, w: int, cutoff: float,
           idx: torch.dtype = torch.int64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each segment's pixel box, grown by ``cutoff · σ`` and clipped to the image: its top-left
    pixel ``(x0, y0)`` and its width and height (0 when it lies outside).

    Shapes:
        a, b: (N, S, 2); sigma: (N, S) → four (N, S) tensors of ``idx``.
    """
    with torch.no_grad():
        reach = (cutoff * sigma).unsqueeze(-1)
        lo = (torch.minimum(a, b) - reach).ceil()
        hi = (torch.maximum(a, b) + reach).floor()
        x0 = lo[..., 0].clamp(0, w).to(idx)
        y0 = lo[..., 1].clamp(0, h).to(idx)
        bw = (hi[..., 0].clamp(-1, w - 1).to(idx) - x0 + 1).clamp_min(0)
        bh = (hi[..., 1].clamp(-1, h - 1).to(idx) - y0 + 1).clamp_min(0)
    return x0, y0, bw, bh


def _bounded_field_compiled(a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor, t_all: _SegmentTerms, h: int,
                            w: int, cutoff: float) -> torch.Tensor:
    """:func:`_bounded_field` by the compiled kernels of :mod:`motionbase.render._silhouette_cpu` (the
    same boxes and terms; summed in float64; its own analytic backward)."""
    from motionbase.render import _silhouette_cpu

    boxes = torch.stack(_boxes(a, b, sigma, h, w, cutoff), dim=-1)
    terms = torch.stack([getattr(t_all, k) for k in _silhouette_cpu.TERMS], dim=-1)
    return _silhouette_cpu.bounded_field_cpu(terms, t_all.short, boxes, h, w, cutoff)


def _bounded_field(a: torch.Tensor, b: torch.Tensor, sigma: torch.Tensor, t_all: _SegmentTerms, h: int, w: int,
                   cutoff: float) -> torch.Tensor:
    """The field summed from every segment's pixels within ``cutoff · σ`` of its box (N, H, W).

    Segments are taken in groups of at most :data:`PAIR_CHUNK` segment–pixel pairs (a box bigger
    than that is a group of its own); within a group every segment's constants are repeated once per
    pixel of its box (``repeat_interleave``, no per-pair gathers) and the pairs' fields summed into
    the image with ``index_add``.
    """
    n, s = sigma.shape
    idx = torch.int32 if n * h * w < 2**31 else torch.int64
    x0, y0, bw, bh = _boxes(a, b, sigma, h, w, cutoff, idx)
    with torch.no_grad():
        area = (bw * bh).flatten().long()  # (N·S,) pixels of each segment's box
        # pixel index of each box's top-left corner, and the segments' integer constants side by side
        corner = (torch.arange(n, dtype=idx, device=a.device)[:, None] * (h * w) + y0 * w + x0).flatten()
        ints = torch.stack([corner, bw.flatten(), x0.flatten(), y0.flatten(), t_all.short.flatten().to(idx)], -1)
        ends = torch.cumsum(area, 0)
    names = ("cx", "cy", "kx", "ky", "half_beta", "coef")
    floats = torch.stack([getattr(t_all, k).reshape(n * s) for k in names], -1)
    short_names = ("dx", "dy", "inv_2sigma2", "beta2", "weight")
    out = a.new_zeros(n * h * w)
    k0, done = 0, 0
    while k0 < n * s:
        # the next group: segments whose pairs fit in PAIR_CHUNK (at least one)
        k1 = max(k0 + 1, int(torch.searchsorted(ends, done + PAIR_CHUNK, right=True)))
        counts = area[k0:k1]
        P = int(counts.sum())
        if P:
            with torch.no_grad():
                I = torch.repeat_interleave(ints[k0:k1], counts, dim=0)  # (P, 5)
                first = torch.repeat_interleave(ends[k0:k1] - counts - done, counts)
                local = (torch.arange(P, device=a.device) - first).to(idx)
                row = local // I[:, 1]
                col = local - row * I[:, 1]
                pixel = (I[:, 0] + row * w + col).long()
                short = I[:, 4].nonzero().flatten()
            F = torch.repeat_interleave(floats[k0:k1], counts, dim=0)  # (P, 6)
            t = SimpleNamespace(**{k: F[:, i] for i, k in enumerate(names)})
            vx = (I[:, 2] + col).to(a.dtype) - t.cx
            vy = (I[:, 3] + row).to(a.dtype) - t.cy
            f, _, _ = _field_long(vx, vy, t, False)
            if short.numel():
                seg = torch.repeat_interleave(torch.arange(k0, k1, device=a.device), counts)[short]
                ts = SimpleNamespace(**{k: getattr(t_all, k).reshape(n * s).index_select(0, seg) for k in short_names})
                fs, _, _ = _field_short(vx[short], vy[short], ts, False)
                f = f.index_put((short,), fs)
            # F(u) = Σ_s F_s(u) over the segments whose box holds u
            out = out.index_add(0, pixel, f)
        done += P
        k0 = k1
    return out.reshape(n, h, w)


class SoftSilhouetteRenderer(nn.Module):
    """Thin module around :func:`render_silhouette` (PyTorch3D style settings + per-call overrides).

    Args:
        settings: default :class:`SilhouetteSettings`.

    Shapes:
        a, b: (N, S, 2) segment endpoints in pixels.
        radius: (S,) or (N, S) limb half-widths in pixels.
        output: (N, H, W) soft silhouette (or :class:`SilhouetteRender` with ``return_field=True``).

    Example:
        >>> renderer = SoftSilhouetteRenderer(SilhouetteSettings(tau=0.1))
        >>> sil = renderer(a, b, radius, image_size=(128, 128), threshold=0.4)  # doctest: +SKIP
    """

    def __init__(self, settings: SilhouetteSettings | None = None) -> None:
        super().__init__()
        self.settings = settings if settings is not None else SilhouetteSettings()

    def forward(self, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, image_size: tuple[int, int],
                return_field: bool = False, **overrides: object):
        settings = _replace_settings(self.settings, overrides)
        return render_silhouette(
            a, b, radius, image_size, threshold=settings.threshold, tau=settings.tau,
            chunk_size=settings.chunk_size, row_chunk_size=settings.row_chunk_size, return_field=return_field,
            cutoff=settings.cutoff, backend=settings.backend,
        )

    def extra_repr(self) -> str:
        return repr(self.settings)


def _replace_settings(settings, overrides: dict):
    names = {f.name for f in dataclasses.fields(settings)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown setting(s) {unknown}; expected some of {sorted(names)}")
    return dataclasses.replace(settings, **overrides) if overrides else settings


# --------------------------------------------------------------------------------------------------
# Silhouette loss
# --------------------------------------------------------------------------------------------------
_REDUCTIONS = ("mean", "sum", "none")


def soft_iou_loss(
    pred: torch.Tensor, target: torch.Tensor, eps: float = DEFAULT_IOU_EPS, reduction: str = "mean"
) -> torch.Tensor:
    """``1 − soft IoU`` between soft silhouettes and target masks.

    ``IoU = (Σ p t + ε) / (Σ (p + t − p t) + ε)`` per item, sums over pixels.

    Args:
        pred: soft silhouettes in [0, 1] (e.g. :func:`render_silhouette`).
        target: masks (bool or float in [0, 1]).
        eps: smoothing ε ≥ 0 in pixels² (ε > 0 makes two empty masks agree: loss 0).
        reduction: "mean", "sum" or "none".

    Shapes:
        pred: (N, H, W).
        target: (N, H, W) or (H, W) (shared by all items).
        output: () for "mean"/"sum", (N,) for "none".

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes, non-float pred, mixed devices.
        ConfigError: unknown reduction or negative eps.
    """
    pred = check_tensor(pred, "pred", shape=("N", "H", "W"))
    check_floating(pred, "pred")
    target = check_tensor(target, "target")
    if target.shape != pred.shape and target.shape != pred.shape[1:]:
        raise ShapeError(
            f"target must have shape {tuple(pred.shape)} or {tuple(pred.shape[1:])} like pred, got {tuple(target.shape)}"
        )
    check_same_device(("pred", pred), ("target", target))
    if reduction not in _REDUCTIONS:
        raise ConfigError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or eps < 0:
        raise ConfigError(f"eps must be a non-negative number, got {eps!r}")
    tgt = target.to(pred.dtype).expand_as(pred)
    inter = (pred * tgt).sum((-2, -1))
    union = (pred + tgt - pred * tgt).sum((-2, -1))
    # loss = 1 − (Σ p t + ε) / (Σ (p + t − p t) + ε)
    loss = 1.0 - (inter + eps) / (union + eps)
    if reduction == "mean":
        return loss.mean()
    if reduction == "sum":
        return loss.sum()
    return loss


class SilhouetteLoss(nn.Module):
    """Module form of :func:`soft_iou_loss` (``1 − soft IoU``).

    Args:
        eps: smoothing ε ≥ 0 in pixels².
        reduction: "mean", "sum" or "none".

    Shapes:
        pred: (N, H, W) soft silhouette in [0, 1].
        target: (N, H, W) or (H, W) mask.
        output: () or (N,).
    """

    def __init__(self, eps: float = DEFAULT_IOU_EPS, reduction: str = "mean") -> None:
        super().__init__()
        if reduction not in _REDUCTIONS:
            raise ConfigError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or eps < 0:
            raise ConfigError(f"eps must be a non-negative number, got {eps!r}")
        self.eps = float(eps)
        self.reduction = reduction

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return soft_iou_loss(pred, target, eps=self.eps, reduction=self.reduction)

    def extra_repr(self) -> str:
        return f"eps={self.eps}, reduction={self.reduction!r}"
