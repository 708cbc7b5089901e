"""Automatic initialisation from the mixture prior (paper Sec. 5.1).

1. Global rotation: split the heading range into ``n_bins`` bins (8); in every bin draw
   ``samples_per_gaussian`` (N = 3) samples from each Gaussian of the prior (headings uniform in the
   bin); score all of them against the first frame in one batch; the bin holding the minimum cost
   wins, and every sample's cost is recorded.
2. Pose: take each Gaussian's minimum cost in the winning bin and normalise these to [0, 1] (lower
   cost → more weight: ``ω_i = (m_max − m_i) / (m_max − m_min)``, then ``ω / Σω``); draw
   ``n_candidates`` samples from the re-weighted mixture (eq. 4) in the winning bin (widened by
   ``candidate_margin`` of a bin on each side — our addition, see below); score them; keep
   the ``shortlist`` with the lowest costs; the initial pose is their cost-weighted mean, weights
   ``exp(−(C − C_min)/λ)`` with λ set from the spread of all the costs of this procedure.

Departure from the paper: with the candidates' headings confined to the winning bin, a person whose
heading lies near a bin edge (a walker seen exactly from the side, at 90°, sits on the edge of the
[45°, 90°) and [90°, 135°) bins) is initialised up to half a bin away from the truth, because the
shortlist's mean lies inside the bin. Drawing the candidates' headings from the bin widened by
``candidate_margin`` bins on each side lets the shortlist straddle the edge; ``candidate_margin = 0``
is the paper's procedure.

``hemisphere`` (our addition) confines the search to the bins that reach into the headings facing
the camera (``+1``, cos h > 0) or facing away (``−1``); with ``candidate_margin`` the initial
heading may still lie up to that margin past ±90°, and λ comes from the searched bins' costs only.
``window`` (our addition) confines the search to the headings within ``half_width`` of ``centre``:
the window is split into bins of (about) the settings' bin width, the procedure runs over those
bins, and the candidates' headings stay inside the window. A silhouette cannot tell a heading ``h``
from its depth mirror ``π − h``, but where the person goes can (:mod:`motionbase.track.trajectory`):
the tracker passes the window around the direction of travel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from motionbase.body.pose import wrap_angle
from motionbase.errors import ConfigError, DTypeError
from motionbase.track.likelihood import temperature_from_costs

#: |cos h| below this counts as 0 when choosing a hemisphere's bins.
COS_ZERO = 1e-12

__all__ = ["InitSettings", "InitResult", "auto_initialise", "heading_bins", "heading_bin",
           "normalise_costs_to_weights", "circular_mean"]


@dataclass(frozen=True)
class InitSettings:
    """Counts of the initialisation; defaults are the paper's (8 bins, N = 3) where it gives them.

    Attributes:
        n_bins: heading bins over [−π, π).
        samples_per_gaussian: N, samples drawn from each Gaussian in every bin.
        n_candidates: samples drawn from the re-weighted mixture in the winning bin.
        shortlist: n, the lowest-cost candidates averaged into the initial pose.
        temperature_scale: λ = this × the robust spread of the procedure's costs.
        candidate_margin: the candidates' heading range is the winning bin widened by this fraction
            of a bin on each side (0: the paper's procedure, the winning bin only).
    """

    n_bins: int = 8
    samples_per_gaussian: int = 3
    n_candidates: int = 120
    shortlist: int = 10
    temperature_scale: float = 0.25
    candidate_margin: float = 0.5

    def __post_init__(self) -> None:
        for name in ("n_bins", "samples_per_gaussian", "n_candidates", "shortlist"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")
        if self.shortlist > self.n_candidates:
            raise ConfigError(f"shortlist ({self.shortlist}) cannot exceed n_candidates ({self.n_candidates})")
        if not self.temperature_scale > 0:
            raise ConfigError(f"temperature_scale must be positive, got {self.temperature_scale}")
        m = self.candidate_margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0 <= m <= 1:
            raise ConfigError(f"candidate_margin must be in [0, 1], got {m!r}")


@dataclass(frozen=True)
class InitResult:
    """Outcome of :func:`auto_initialise`.

    Attributes:
        x: (p,) initial base coordinates; heading: () initial heading (radians).
        cost: () cost of the initial pose itself.
        bin: index of the winning heading bin; bin_costs: (n_bins,) minimum cost per bin (with a
            ``window``: of the window's bins).
        gaussian_costs: (c,) each Gaussian's minimum cost in the winning bin.
        weights: (c,) the re-weighted mixture weights.
        shortlist_x: (n, p), shortlist_heading: (n,), shortlist_cost: (n,).
        candidates_x: (n_candidates, p), candidates_heading, candidates_cost: all scored candidates.
        temperature: λ used for the weighted mean (and a sensible λ for the filter).
        n_evaluations: poses scored.
    """

    x: torch.Tensor
    heading: torch.Tensor
    cost: torch.Tensor
    bin: int
    bin_costs: torch.Tensor
    gaussian_costs: torch.Tensor
    weights: torch.Tensor
    shortlist_x: torch.Tensor
    shortlist_heading: torch.Tensor
    shortlist_cost: torch.Tensor
    candidates_x: torch.Tensor
    candidates_heading: torch.Tensor
    candidates_cost: torch.Tensor
    temperature: float
    n_evaluations: int
    bin_edges: torch.Tensor | None = None


def heading_bins(n_bins: int, dtype=torch.float64) -> torch.Tensor:
    """Bin edges over [−π, π).

    Shapes:
        returns (n_bins + 1,).
    """
    return torch.linspace(-math.pi, math.pi, n_bins + 1, dtype=dtype)


def heading_bin(heading: torch.Tensor | float, n_bins: int) -> torch.Tensor:
    """Index of the bin of :func:`heading_bins` that holds each heading (any angle, wrapped to [−π, π)).

    Computed in float64 whatever the caller's dtype (a float32 angle next to an edge is not moved
    across it by the comparison). A heading that lies on an edge to within rounding may fall on
    either side of it.

    Shapes:
        heading: (...,) radians, or a float → (...,) int64 in [0, n_bins).

    Raises:
        ConfigError: ``n_bins`` not a positive integer.
        DTypeError: ``heading`` neither a tensor nor a number.
    """
    if isinstance(n_bins, bool) or not isinstance(n_bins, int) or n_bins < 1:
        raise ConfigError(f"n_bins must be a positive integer, got {n_bins!r}")
    if isinstance(heading, torch.Tensor):
        h = heading.detach().to("cpu", torch.float64)
    elif isinstance(heading, (int, float)) and not isinstance(heading, bool):
        h = torch.tensor(heading, dtype=torch.float64)  # a Python float is float64 already
    else:
        raise DTypeError(f"heading must be a tensor or a number, got {type(heading).__name__}")
    # wrap to [−π, π)
    h = wrap_angle(h)
    b = torch.bucketize(h, heading_bins(n_bins, torch.float64), right=True) - 1
    return b.clamp(0, n_bins - 1)


def normalise_costs_to_weights(costs: torch.Tensor) -> torch.Tensor:
    """Paper Sec. 5.1 step 2(a): costs → weights in [0, 1], lower cost more weight, summing to 1.

    ``ω_i = (m_max − m_i) / (m_max − m_min)`` then ``ω / Σ ω``; equal costs give equal weights.

    Shapes:
        costs: (c,) → (c,).
    """
    lo, hi = costs.min(), costs.max()
    if not bool(torch.isfinite(costs).all()) or float(hi - lo) <= 0:
        finite = torch.isfinite(costs)
        w = finite.to(costs.dtype) if bool(finite.any()) else torch.ones_like(costs)
        return w / w.sum()
    # ω_i = (m_max − m_i) / (m_max − m_min)
    w = (hi - costs) / (hi - lo)
    return w / w.sum()


def _hemisphere_bins(edges: torch.Tensor, hemisphere: int | None) -> torch.Tensor:
    """Indices of the bins searched: all, or those reaching into the hemisphere ``cos h > 0`` (``+1``) or ``cos h < 0`` (``−1``).

    A bin reaches into ``cos h > 0`` when its largest cosine is positive (1 if it holds 0, else that
    of an edge), into ``cos h < 0`` when its smallest is negative; a bin straddling ±90° is searched
    by both, so no heading is left out whatever the number of bins.
    """
    if hemisphere is None:
        return torch.arange(edges.numel() - 1)
    if isinstance(hemisphere, bool) or hemisphere not in (1, -1):
        raise ConfigError(f"hemisphere must be None, +1 or -1, got {hemisphere!r}")
    lo, hi = edges[:-1], edges[1:]
    ends = torch.stack([torch.cos(lo), torch.cos(hi)])
    ends = torch.where(ends.abs() < COS_ZERO, torch.zeros_like(ends), ends)  # cos(±π/2) is 6e-17, not 0
    if hemisphere > 0:
        reach = torch.where((lo <= 0) & (hi >= 0), torch.ones_like(lo), ends.max(0).values) > 0
    else:
        reach = torch.where((lo <= -math.pi) | (hi >= math.pi), -torch.ones_like(lo), ends.min(0).values) < 0
    return torch.nonzero(reach).flatten()


def circular_mean(angles: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted circular mean ``atan2(Σ w sin θ, Σ w cos θ)``.

    Shapes:
        angles: (n,), weights: (n,) → ().
    """
    w = torch.ones_like(angles) if weights is None else weights
    return torch.atan2((w * torch.sin(angles)).sum(), (w * torch.cos(angles)).sum())


def _window_edges(window, n_bins: int, dtype) -> torch.Tensor:
    """Edges of the bins a heading window ``(centre, half_width)`` is split into (about 2π / n_bins wide)."""
    if not isinstance(window, (tuple, list)) or len(window) != 2:
        raise ConfigError(f"window must be (centre, half_width) in radians, got {window!r}")
    centre, half = (float(v) if isinstance(v, (int, float, torch.Tensor)) and not isinstance(v, bool) else v
                    for v in window)
    if not isinstance(centre, float) or not math.isfinite(centre):
        raise ConfigError(f"the window's centre must be a finite angle, got {window[0]!r}")
    if not isinstance(half, float) or not 0 < half <= math.pi:
        raise ConfigError(f"the window's half-width must be in (0, π], got {window[1]!r}")
    n = max(1, round(2 * half * n_bins / (2 * math.pi)))
    return torch.linspace(centre - half, centre + half, n + 1, dtype=torch.float64).to(dtype)


def auto_initialise(
    prior,
    cost_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    generator: torch.Generator,
    settings: InitSettings = InitSettings(),
    hemisphere: int | None = None,
    window: tuple[float, float] | None = None,
) -> InitResult:
    """Find the pose of the first frame from the mixture prior (paper Sec. 5.1).

    Args:
        prior: a :class:`~motionbase.space.MixturePrior` over base coordinates.
        cost_fn: ``cost_fn(x (M, p), heading (M,)) → (M,)`` matching costs against the frame.
        generator: the only source of randomness.
        settings: counts (paper defaults).
        hemisphere: ``+1`` searches only the bins reaching into the headings facing the camera
            (cos h > 0), ``−1`` only those reaching into the headings facing away, ``None`` all of
            them; the bins not searched keep an infinite ``bin_costs``.
        window: ``(centre, half_width)`` radians: search only these headings (module docstring).

    Raises:
        ConfigError: ``hemisphere`` not ``None``, ``+1`` or ``−1``; a bad ``window``, or both.
    """
    s = settings
    c = prior.n_components
    dtype = prior.means.dtype
    if window is not None:
        if hemisphere is not None:
            raise ConfigError("give a hemisphere or a heading window, not both")
        edges = _window_edges(window, s.n_bins, dtype)
        allowed = torch.arange(edges.numel() - 1)
    else:
        edges = heading_bins(s.n_bins, dtype)
        allowed = _hemisphere_bins(edges, hemisphere)
    width = edges[1] - edges[0]

    # ---- step 1: N samples of every Gaussian in every bin, scored in one batch
    xs, hs, comp, bins = [], [], [], []
    for i in range(c):
        xi = prior.sample_component(i, allowed.numel() * s.samples_per_gaussian, generator)  # (bins·N, p)
        u = torch.rand(allowed.numel() * s.samples_per_gaussian, generator=generator, dtype=torch.float64).to(dtype)
        b = allowed.repeat_interleave(s.samples_per_gaussian)
        xs.append(xi)
        hs.append(edges[b] + u * width)
        comp.append(torch.full_like(b, i))
        bins.append(b)
    X1, H1, comp1, bin1 = torch.cat(xs), torch.cat(hs), torch.cat(comp), torch.cat(bins)
    C1 = cost_fn(X1.to(prior.means.device), H1.to(prior.means.device)).detach().to("cpu", dtype)
    X1 = X1.cpu()
    bin_costs = torch.full((edges.numel() - 1,), float("inf"), dtype=dtype).scatter_reduce(0, bin1, C1, reduce="amin")
    win = int(torch.argmin(bin_costs))

    # ---- step 2: re-weighted mixture in the winning bin
    in_win = bin1 == win
    g_costs = torch.full((c,), float("inf"), dtype=dtype).scatter_reduce(0, comp1[in_win], C1[in_win], reduce="amin")
    weights = normalise_costs_to_weights(g_costs)
    mix = prior.with_weights(weights.to(prior.weights.device, prior.weights.dtype))
    X2 = mix.sample(s.n_candidates, generator).cpu()
    # headings uniform in the winning bin widened by the margin on each side
    lo = edges[win] - s.candidate_margin * width
    u2 = torch.rand(s.n_candidates, generator=generator, dtype=torch.float64).to(dtype)
    if window is None:
        H2 = lo + u2 * (1 + 2 * s.candidate_margin) * width
    else:  # the widened bin, inside the window
        lo = torch.maximum(lo, edges[0])
        hi = torch.minimum(edges[win + 1] + s.candidate_margin * width, edges[-1])
        H2 = lo + u2 * (hi - lo)
    C2 = cost_fn(X2.to(prior.means.device), H2.to(prior.means.device)).detach().to("cpu", dtype)
    order = torch.argsort(C2)[: s.shortlist]
    lam = temperature_from_costs(torch.cat([C1, C2]), s.temperature_scale)
    cs = C2[order]
    # w_j ∝ exp(−(C_j − C_min) / λ)
    w = torch.exp(-(cs - cs.min()) / lam)
    w = w / w.sum()
    x0 = (w.unsqueeze(-1) * X2[order]).sum(0)
    h0 = circular_mean(H2[order], w)
    c0 = cost_fn(x0.unsqueeze(0).to(prior.means.device), h0.reshape(1).to(prior.means.device)).detach().cpu()[0]
    return InitResult(
        x=x0, heading=h0, cost=c0, bin=win, bin_costs=bin_costs, gaussian_costs=g_costs, weights=weights,
        shortlist_x=X2[order], shortlist_heading=H2[order], shortlist_cost=cs,
        candidates_x=X2, candidates_heading=H2, candidates_cost=C2, temperature=lam,
        n_evaluations=int(C1.numel() + C2.numel() + 1), bin_edges=edges,
    )
