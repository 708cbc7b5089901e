"""Model contour points of the convolution-curve body without a dense image (docs/design.md §4).

For every particle the outline of the projected body is found from its segments alone:

1. the outline of each segment's *capsule* (two straight sides at ±ρ_s and two semicircular end
   caps) is sampled at ``M = samples_per_segment`` points evenly spaced in arc length (each sample
   stands for the arc length ``P_s / M`` of its capsule, ``P_s = 2 L_s + 2π ρ_s``);
2. a sample is kept when it lies outside every *other* segment's capsule, i.e. on the outline of
   the union of capsules (a sample on the boundary of another capsule within ``margin`` pixels is
   kept by exactly one of the two segments: the lower index);
3. ``r`` points are spread evenly along the kept outline: the ``j``-th point sits at cumulative kept
   arc length ``(j + ½)/r`` of the total, found with ``torch.searchsorted`` on the cumulative sum of
   kept weights; inside the sample's arc the position is interpolated along that capsule's outline.
   Fewer than ``r`` kept samples are therefore no problem: several points share one sample's arc
   at distinct, evenly spaced positions;
4. each point is refined onto the iso-curve ``F = T`` of the convolution field with Newton steps
   ``u ← u − (F(u) − T) ∇F / |∇F|²`` (step length clamped to ``max_step`` pixels), evaluating the
   closed-form field and its analytic gradient at those ``r`` points only.

The selection (which sample each point falls in) is piecewise constant; everything else — the arc
fraction, the capsule geometry and the Newton steps — is differentiable in ``a``, ``b`` and
``radius``. After the Newton steps the normal component of a point's derivative is that of the
iso-curve itself; the tangential component (where along the outline the point sits) follows the
capsule parametrisation, which rotates with the segment direction ``e = d/|d|`` and so grows like
``ρ/L`` for a segment that is nearly a point (below ``DEGENERATE_LENGTH_PX`` the direction is fixed
to +x and that component vanishes).

Order of the output: points follow the cumulative arc length, i.e. they are grouped by segment
(increasing index) and, within a segment, run along that capsule's outline from ``a + ρn`` towards
``b + ρn``, around the cap at ``b``, back along ``−n`` and around the cap at ``a``
(``n = e`` turned by +90°). This is deterministic but not one traversal of the union outline;
shape contexts do not need an order.

Coordinates are pixels ``(x, y)``, x right, y down (see :mod:`motionbase.render.silhouette`).

Backends (:data:`BACKENDS`): the torch code of this module is the reference, runs on any device and
is differentiable; for float32/float64 CPU inputs that need no gradient, ``backend="auto"`` runs the
fused numba kernel of :mod:`motionbase.render._contour_cpu` instead (the same samples, keep mask
and selection; points equal to about an ulp of the coordinates).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import nn

from motionbase.errors import ConfigError, ShapeError
from motionbase.render import _contour_cpu
from motionbase.render.silhouette import (
    DEFAULT_THRESHOLD,
    _check_per_segment,
    _check_positive,
    _check_segments,
    _check_threshold,
    _field,
    _kernel,
    _replace_settings,
    _segment_terms,
    _unsqueeze_terms,
)

__all__ = [
    "DEFAULT_NUM_POINTS",
    "DEFAULT_SAMPLES_PER_SEGMENT",
    "DEFAULT_NEWTON_STEPS",
    "DEFAULT_MAX_STEP_PX",
    "DEFAULT_KEEP_MARGIN_PX",
    "BACKENDS",
    "OutlineSamples",
    "ContourPoints",
    "ContourSettings",
    "union_outline_samples",
    "model_contour_points",
    "ModelContour",
]

#: Contour points per particle (the paper's r).
DEFAULT_NUM_POINTS = 64
#: Capsule-outline samples per segment (M); the keep test costs N·(S·M)·S distance evaluations.
DEFAULT_SAMPLES_PER_SEGMENT = 32
#: Newton steps onto F = T.
DEFAULT_NEWTON_STEPS = 2
#: Largest Newton step in pixels (guards steps where |∇F| is small).
DEFAULT_MAX_STEP_PX = 4.0
#: Tolerance in pixels of the "outside every other capsule" test.
DEFAULT_KEEP_MARGIN_PX = 1e-3
#: Below this length (pixels) a segment's direction is taken as +x (its capsule is a disc).
DEGENERATE_LENGTH_PX = 1e-6
#: |∇F|² below this (field²/pixel²) is treated as zero in the Newton step (the clamp takes over).
GRAD_NORM2_EPS = 1e-20
#: Implementations of the contour: ``"torch"`` (vectorised, differentiable, any device),
#: ``"compiled"`` (the fused numba kernels of :mod:`motionbase.render._contour_cpu`: CPU float32/float64,
#: no autograd) and ``"auto"`` (compiled where it applies, else torch).
BACKENDS = ("auto", "torch", "compiled")


@dataclass(frozen=True)
class OutlineSamples:
    """Samples of every segment's capsule outline and the union-outline keep mask.

    Shapes:
        points: (N, S·M, 2) sample positions in pixels (segment-major: sample ``k`` belongs to
            segment ``k // M``).
        weights: (N, S·M) arc length P_s / M each sample stands for (pixels).
        kept: (N, S·M) bool, sample lies outside every other capsule.
        param: (S·M,) position of each sample along its capsule outline as a fraction of P_s.
    """

    points: torch.Tensor
    weights: torch.Tensor
    kept: torch.Tensor
    param: torch.Tensor


@dataclass(frozen=True)
class ContourPoints:
    """Model contour points of each particle.

    Shapes:
        points: (N, r, 2) points on the iso-curve F = T (after Newton refinement), pixels.
        valid: (N, r) bool; False for every point of a particle whose capsule samples were all
            inside other capsules (then the points are spread over all samples instead).
        segment: (N, r) long, index of the segment whose capsule outline seeded each point.
        initial: (N, r, 2) the points before refinement (on the capsule outlines).
        outline_length: (N,) kept outline length of the union of capsules, pixels.
        num_kept: (N,) long, number of kept capsule samples.
    """

    points: torch.Tensor
    valid: torch.Tensor
    segment: torch.Tensor
    initial: torch.Tensor
    outline_length: torch.Tensor
    num_kept: torch.Tensor


@dataclass(frozen=True)
class ContourSettings:
    """Settings of :class:`ModelContour` (any field can be overridden per call).

    Attributes:
        r: contour points per particle.
        samples_per_segment: M, capsule-outline samples per segment.
        newton_steps: Newton steps onto F = T (2 leave at most ~0.1 px at free segment ends, where
            the capsule overshoots the iso-curve by up to ρ; 3 leave ~1e-4 px).
        threshold: iso-level T in (0, 1).
        max_step: largest Newton step in pixels.
        margin: tolerance of the keep test in pixels.
    """

    r: int = DEFAULT_NUM_POINTS
    samples_per_segment: int = DEFAULT_SAMPLES_PER_SEGMENT
    newton_steps: int = DEFAULT_NEWTON_STEPS
    threshold: float = DEFAULT_THRESHOLD
    max_step: float = DEFAULT_MAX_STEP_PX
    margin: float = DEFAULT_KEEP_MARGIN_PX

    def __post_init__(self) -> None:
        check_int(self.r, "r", 1)
        check_int(self.samples_per_segment, "samples_per_segment", 1)
        check_int(self.newton_steps, "newton_steps", 0)
        _check_threshold(self.threshold)
        _check_number(self.max_step, "max_step", strictly_positive=True)
        _check_number(self.margin, "margin", strictly_positive=False)


def check_int(value: object, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _check_number(value: object, name: str, strictly_positive: bool) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float))
    ok = ok and (float(value) > 0 if strictly_positive else float(value) >= 0)
    if not ok:
        kind = "positive" if strictly_positive else "non-negative"
        raise ConfigError(f"{name} must be a {kind} number, got {value!r}")
    return float(value)


def _use_compiled(backend: str, *tensors: torch.Tensor) -> bool:
    """Whether ``backend`` selects the compiled kernels for these inputs (ConfigError if it cannot)."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "torch":
        return False
    applies = (
        _contour_cpu.AVAILABLE
        and all(t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64) for t in tensors)
        and not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
    )
    if backend == "compiled" and not applies:
        raise ConfigError("the compiled backend needs numba, float32/float64 CPU tensors and no autograd")
    return applies


# --------------------------------------------------------------------------------------------------
# Capsule geometry
# --------------------------------------------------------------------------------------------------
def _axis(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Length L (...,) and unit direction e (..., 2); e = +x for degenerate segments."""
    d = b - a
    len2 = (d * d).sum(-1)
    ok = len2 > DEGENERATE_LENGTH_PX**2
    safe = torch.where(ok, len2, torch.ones_like(len2))
    length = torch.where(ok, torch.sqrt(safe), torch.zeros_like(len2))
    e = d / torch.sqrt(safe)[..., None]
    e_default = torch.zeros_like(d)
    e_default[..., 0] = 1.0
    e = torch.where(ok[..., None], e, e_default)
    return length, e


#: Elements per temporary of the vectorised keep test (bounds its memory).
KEEP_TEST_CHUNK = 4_000_000


def _capsule_point(a: torch.Tensor, b: torch.Tensor, rho: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """Point at arc length ``ell`` ∈ [0, P) along a capsule outline, P = 2L + 2πρ.

    The outline point is ``a + λ e + ρ (cos ψ n + sin ψ e)`` with (λ, ψ) piecewise linear in ℓ:
    side at +n (λ = ℓ, ψ = 0), cap at b (λ = L, ψ = (ℓ − L)/ρ), side at −n (λ = 2L + πρ − ℓ,
    ψ = π), cap at a (λ = 0, ψ = π + (ℓ − 2L − πρ)/ρ).

    Shapes: a, b (..., 2); rho, ell (...); output (..., 2).
    """
    length, e = _axis(a, b)
    # n = e turned by +90°
    n = torch.stack((-e[..., 1], e[..., 0]), dim=-1)
    half = math.pi * rho
    zero = torch.zeros_like(ell)
    # piece boundaries: L, L + πρ, 2L + πρ
    on_side1, on_cap_b, on_side2 = ell < length, ell < length + half, ell < 2.0 * length + half
    lam = torch.where(on_side1, ell, torch.where(on_cap_b, length, torch.where(on_side2, 2.0 * length + half - ell, zero)))
    psi = torch.where(
        on_side1, zero,
        torch.where(on_cap_b, (ell - length) / rho,
                    torch.where(on_side2, zero + math.pi, math.pi + (ell - 2.0 * length - half) / rho)),
    )
    # p = a + λ e + ρ (cos ψ n + sin ψ e)
    cos_r, sin_r = (rho * torch.cos(psi))[..., None], (rho * torch.sin(psi))[..., None]
    return a + (lam[..., None] + sin_r) * e + cos_r * n


def _perimeter(a: torch.Tensor, b: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    length, _ = _axis(a, b)
    # P = 2L + 2πρ
    return 2.0 * length + 2.0 * math.pi * rho


def _point_segment_dist2(px: torch.Tensor, py: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance from points (px, py) to segments a → b, broadcasting.

    Shapes: px, py (N, P, 1); a, b (N, 1, S, 2) → (N, P, S).
    """
    ax, ay = a[..., 0], a[..., 1]
    dx, dy = b[..., 0] - ax, b[..., 1] - ay
    len2 = dx * dx + dy * dy
    wx, wy = px - ax, py - ay
    # t* = clamp((p − a)·d / |d|², 0, 1)   (t* = 0 for a point segment)
    t = ((wx * dx + wy * dy) / torch.where(len2 > 0, len2, torch.ones_like(len2))).clamp_(0.0, 1.0)
    qx, qy = wx - t * dx, wy - t * dy
    return qx * qx + qy * qy


def union_outline_samples(
    a: torch.Tensor,
    b: torch.Tensor,
    radius: torch.Tensor,
    samples_per_segment: int = DEFAULT_SAMPLES_PER_SEGMENT,
    margin: float = DEFAULT_KEEP_MARGIN_PX,
    *,
    backend: str = "auto",
) -> OutlineSamples:
    """Sample every segment's capsule outline and mark the samples on the union's outline.

    Sample ``k`` of segment ``s`` sits at arc length ``(k + ½)/M · P_s`` of its capsule outline. It
    is kept when, for every other segment ``s'``, its distance to ``s'`` is at least ``ρ_s' − margin``
    (``s' > s``) or ``ρ_s' + margin`` (``s' < s``), so that outline shared by two capsules is kept once.

    Args:
        a: segment start points in pixels.
        b: segment end points in pixels.
        radius: capsule radius ρ_s > 0 in pixels.
        samples_per_segment: M, samples per capsule outline.
        margin: tolerance of the keep test in pixels.
        backend: one of :data:`BACKENDS`; the compiled kernel gives the same samples (up to an ulp
            of cos/sin) and keep mask, without gradients.

    Shapes:
        a, b: (N, S, 2).
        radius: (S,) or (N, S).
        output: see :class:`OutlineSamples` ((N, S·M, 2) points, (N, S·M) weights and kept).

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes, non-float or mixed dtypes/devices.
        InputError: a non-positive radius.
        ConfigError: bad samples_per_segment, margin or backend (or a compiled backend that does not
            apply: no numba, not CPU float32/float64, or autograd).
    """
    a, b = _check_segments(a, b)
    n, s, _ = a.shape
    radius = _check_per_segment(radius, "radius", n, s, a)
    _check_positive(radius, "radius")
    m = check_int(samples_per_segment, "samples_per_segment", 1)
    margin = _check_number(margin, "margin", strictly_positive=False)
    if _use_compiled(backend, a, b, radius):
        pts, weights, kept, param = _contour_cpu.outline_samples_cpu(a, b, radius, m, margin)
        return OutlineSamples(points=pts, weights=weights, kept=kept, param=param)
    return _outline_samples(a, b, radius, m, margin)


def _outline_samples(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, m: int, margin: float) -> OutlineSamples:
    n, s, _ = a.shape
    perim = _perimeter(a, b, radius)  # (N, S)
    # sample k at arc fraction (k + ½)/M
    frac = (torch.arange(m, dtype=a.dtype, device=a.device) + 0.5) / m
    ell = perim[..., None] * frac  # (N, S, M)
    pts = _capsule_point(a[:, :, None], b[:, :, None], radius[..., None].expand(n, s, m), ell)
    pts = pts.reshape(n, s * m, 2)
    weights = (perim / m)[..., None].expand(n, s, m).reshape(n, s * m)
    seg_of = torch.arange(s, device=a.device).repeat_interleave(m)  # (S·M,)
    with torch.no_grad():
        kept = torch.ones((n, s * m), dtype=torch.bool, device=a.device)
        px, py = pts[..., 0].detach(), pts[..., 1].detach()
        ad, bd, rd = a.detach(), b.detach(), radius.detach()
        # |p − seg_j| must reach ρ_j + margin for lower segments j < s (ties go to the lower index)
        # and ρ_j − margin for higher ones; a sample is never tested against its own segment
        lim_low = (rd + margin) ** 2
        lim_high = (rd - margin).clamp_min(0.0) ** 2
        own = seg_of[:, None] == torch.arange(s, device=a.device)  # (S·M, S): a sample's own segment
        higher = seg_of[:, None] > torch.arange(s, device=a.device)  # tested segment has a lower index
        # all segments at once, in chunks of particles: temporaries of KEEP_TEST_CHUNK·S·M·S elements
        step = max(1, KEEP_TEST_CHUNK // max(s * m * s, 1))
        for i in range(0, n, step):
            sl = slice(i, i + step)
            d2 = _point_segment_dist2(px[sl, :, None], py[sl, :, None], ad[sl, None], bd[sl, None])  # (n', S·M, S)
            limit2 = torch.where(higher, lim_low[sl, None, :], lim_high[sl, None, :])
            inside = (d2 < limit2) & ~own
            kept[sl] = ~inside.any(dim=-1)
    return OutlineSamples(points=pts, weights=weights, kept=kept, param=frac.repeat(s))


# --------------------------------------------------------------------------------------------------
# Contour points
# --------------------------------------------------------------------------------------------------
def model_contour_points(
    a: torch.Tensor,
    b: torch.Tensor,
    radius: torch.Tensor,
    r: int = DEFAULT_NUM_POINTS,
    samples_per_segment: int = DEFAULT_SAMPLES_PER_SEGMENT,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
    threshold: float = DEFAULT_THRESHOLD,
    max_step: float = DEFAULT_MAX_STEP_PX,
    margin: float = DEFAULT_KEEP_MARGIN_PX,
    *,
    backend: str = "auto",
) -> ContourPoints:
    """``r`` points on the convolution-curve outline of each particle, without rendering an image.

    See the module docstring for the four steps (capsule samples, union keep test, even selection
    by arc length, Newton refinement onto ``F = T``) and the order of the points.

    Args:
        a: segment start points in pixels.
        b: segment end points in pixels.
        radius: limb half-width ρ_s > 0 in pixels (as for :func:`render_silhouette`).
        r: number of contour points.
        samples_per_segment: M, capsule-outline samples per segment.
        newton_steps: Newton steps onto the iso-curve (0: points on the capsule outlines).
        threshold: iso-level T in (0, 1).
        max_step: largest Newton step in pixels.
        margin: tolerance of the keep test in pixels.
        backend: one of :data:`BACKENDS`. ``"auto"`` runs the fused compiled kernel for float32/float64
            CPU inputs when no gradient is needed (autograd off, or no input requires grad), else
            the torch path. Both give the same samples, keep mask and selection, and points that
            agree to about an ulp of the coordinates (libm vs torch transcendentals, and the field
            summed in float64 there).

    Returns:
        :class:`ContourPoints`.

    Shapes:
        a, b: (N, S, 2).
        radius: (S,) or (N, S).
        output points: (N, r, 2).

    Raises:
        ShapeError, DTypeError, DeviceError: wrong shapes (including S = 0), non-float or mixed
            dtypes/devices.
        InputError: a non-positive radius.
        ConfigError: bad r, samples_per_segment, newton_steps, threshold, max_step, margin or
            backend (or a compiled backend that does not apply).
    """
    settings = ContourSettings(r, samples_per_segment, newton_steps, threshold, max_step, margin)
    a, b = _check_segments(a, b)
    n, s, _ = a.shape
    if s == 0:
        raise ShapeError(f"a and b need at least one segment, got shape {tuple(a.shape)}")
    radius = _check_per_segment(radius, "radius", n, s, a)
    _check_positive(radius, "radius")
    if _use_compiled(backend, a, b, radius):
        return _contour_compiled(a, b, radius, settings)
    return _contour(a, b, radius, settings)


def _contour_compiled(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, cfg: ContourSettings) -> ContourPoints:
    out = _contour_cpu.contour_points_cpu(a, b, radius, cfg.r, cfg.samples_per_segment, cfg.newton_steps,
                                          cfg.threshold, cfg.max_step, cfg.margin)
    n = a.shape[0]
    return ContourPoints(
        points=out["points"],
        valid=out["valid"][:, None].expand(n, cfg.r).clone(),
        segment=out["segment"],
        initial=out["initial"],
        outline_length=out["outline_length"],
        num_kept=out["num_kept"],
    )


def _contour(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, cfg: ContourSettings) -> ContourPoints:
    n, s, _ = a.shape
    m, r = cfg.samples_per_segment, cfg.r
    samples = _outline_samples(a, b, radius, m, cfg.margin)
    kept_w = samples.weights * samples.kept.to(a.dtype)  # (N, S·M)
    total = kept_w.sum(-1)
    has_kept = total > 0
    # a particle with nothing kept falls back to all samples (and is flagged invalid)
    w = torch.where(has_kept[:, None], kept_w, samples.weights)
    cum = torch.cumsum(w, dim=-1)
    total = cum[:, -1]
    # targets at cumulative arc length (j + ½)/r · total
    tgt = (torch.arange(r, dtype=a.dtype, device=a.device) + 0.5) / r * total[:, None]  # (N, r)
    k = torch.searchsorted(cum.detach().contiguous(), tgt.detach().contiguous()).clamp_max(s * m - 1)
    wk = w.gather(1, k)
    prev = cum.gather(1, k) - wk
    # fraction of the sample's arc: f = (τ_j − C_{k−1}) / w_k
    f = ((tgt - prev) / torch.where(wk > 0, wk, torch.ones_like(wk))).clamp(0.0, 1.0)
    seg = torch.div(k, m, rounding_mode="floor")
    local = k - seg * m
    a_j = a.gather(1, seg[..., None].expand(n, r, 2))
    b_j = b.gather(1, seg[..., None].expand(n, r, 2))
    rho_j = radius.gather(1, seg)
    # arc length on the capsule: ℓ = (k_local + f)/M · P_s
    ell = (local.to(a.dtype) + f) / m * _perimeter(a_j, b_j, rho_j)
    initial = _capsule_point(a_j, b_j, rho_j, ell)
    points = _refine(initial, a, b, radius, cfg)
    return ContourPoints(
        points=points,
        valid=has_kept[:, None].expand(n, r).clone(),
        segment=seg,
        initial=initial,
        outline_length=torch.where(has_kept, total, torch.zeros_like(total)),
        num_kept=samples.kept.sum(-1),
    )


def _refine(u: torch.Tensor, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, cfg: ContourSettings) -> torch.Tensor:
    """Newton steps onto F = T, evaluating the closed-form field at the points only."""
    if cfg.newton_steps == 0:
        return u
    kern = _kernel(a, b, radius, cfg.threshold)
    terms = _unsqueeze_terms(_segment_terms(a, b, kern.sigma, kern.weight), 1)  # (N, 1, S)
    max2 = cfg.max_step * cfg.max_step
    for _ in range(cfg.newton_steps):
        f, gx, gy = _field(u[..., 0:1], u[..., 1:2], terms, True)
        g2 = gx * gx + gy * gy
        # u ← u − (F(u) − T) ∇F / |∇F|²
        scale = (f - cfg.threshold) / torch.where(g2 > GRAD_NORM2_EPS, g2, torch.full_like(g2, GRAD_NORM2_EPS))
        step = torch.stack((scale * gx, scale * gy), dim=-1)
        s2 = (step * step).sum(-1)
        # |step| ≤ max_step
        shrink = torch.where(s2 > max2, cfg.max_step / torch.sqrt(torch.where(s2 > max2, s2, torch.ones_like(s2))),
                             torch.ones_like(s2))
        u = u - shrink[..., None] * step
    return u


class ModelContour(nn.Module):
    """Thin module around :func:`model_contour_points` (settings with per-call overrides).

    Args:
        settings: default :class:`ContourSettings`.

    Shapes:
        a, b: (N, S, 2) segment endpoints in pixels.
        radius: (S,) or (N, S) limb half-widths in pixels.
        output: :class:`ContourPoints` with points (N, r, 2).
    """

    def __init__(self, settings: ContourSettings | None = None) -> None:
        super().__init__()
        self.settings = settings if settings is not None else ContourSettings()

    def forward(self, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, **overrides: object) -> ContourPoints:
        cfg = _replace_settings(self.settings, overrides)
        return model_contour_points(a, b, radius, **dataclasses.asdict(cfg))

    def extra_repr(self) -> str:
        return repr(self.settings)
