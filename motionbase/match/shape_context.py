"""Shape contexts (Belongie, Malik & Puzicha 2002) and the matching cost of Zhao & Liu (eq. 3).

The shape context of point ``j`` of a point set is the histogram of the positions of the *other*
points relative to it, in ``n_radial`` log-spaced distance bins times ``n_angular`` angle bins.

Conventions (all functions of this file):

- Points are pixel coordinates ``(x, y)`` in the image frame (x right, **y down**), as returned by
  :func:`motionbase.vision.contour.mask_contour_points` and by the renderer.
- Scale: distances are divided by the mean distance over all ordered pairs ``(i, j)``, ``i != j``,
  of valid points of the same point set (Belongie's reference MATLAB code also averages the zero
  diagonal; excluding it changes only a constant factor ``(r - 1) / r``). Descriptors are therefore
  invariant to translation and scale of the point set.
- Radial bins: ``n_radial`` edges ``e_0 < ... < e_{n-1}`` log-spaced from ``r_inner`` to ``r_outer``
  (in units of the mean distance); bin 0 is ``[0, e_0)``, bin ``k`` is ``[e_{k-1}, e_k)``, and a
  neighbour at ``d >= r_outer`` is dropped — as in Belongie's ``sc_compute.m``, where points closer
  than ``r_inner`` count in the innermost bin. With the defaults the edges are 1/8, 1/4, 1/2, 1, 2.
- Angular bins: absolute angles (no rotation invariance: the pose needs the orientation).
  ``theta = atan2(dy, dx) mod 2 pi`` of the vector from the centre point to the neighbour, in image
  coordinates, so ``theta`` grows *clockwise on screen* (y points down); angle bin ``a`` is
  ``[a, a + 1) * 2 pi / n_angular``: bin 0 starts at the +x direction (pointing right).
- Flat bin index: ``k = radial_bin * n_angular + angular_bin`` (``K = n_radial * n_angular``).
- A point does not count itself; every histogram is normalised to sum 1; a histogram with no
  neighbour inside ``r_outer`` (or a padded point) stays all zeros.
- Padded point sets: ``mask`` (``True`` = real point) removes padded points both as centres (their
  descriptor is zero) and as neighbours.

The matching cost of the paper (eq. 3) is ``C = sum_j min_u chi2(SC_query^j, SC_candidate^u)`` with
``chi2(g, h) = 1/2 sum_k (g_k - h_k)^2 / (g_k + h_k)`` (``0 / 0 := 0``).
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import nn

from motionbase.match import _chi2_cpu, _histogram_cpu
from motionbase._validation import broadcast_shapes, check_floating, check_same_device, check_tensor
from motionbase.errors import ConfigError, DTypeError, ShapeError

__all__ = [
    "DEFAULT_N_RADIAL",
    "DEFAULT_N_ANGULAR",
    "DEFAULT_R_INNER",
    "DEFAULT_R_OUTER",
    "DEFAULT_CHUNK_SIZE",
    "CHI2_MAX",
    "DEFAULT_RADIAL_WIDTH",
    "DEFAULT_ANGULAR_WIDTH",
    "DEFAULT_CHI2_EPS",
    "SOFT_DISTANCE_EPS",
    "radial_bin_edges",
    "shape_context",
    "chi2_cost_matrix",
    "matching_cost",
    "shape_context_cost",
    "soft_shape_context",
    "shape_context_loss",
    "ShapeContext",
    "ShapeContextCost",
    "ShapeContextLoss",
]

#: Radial bins of Belongie et al. 2002.
DEFAULT_N_RADIAL = 5
#: Angular bins of Belongie et al. 2002 (30 degrees each).
DEFAULT_N_ANGULAR = 12
#: Inner radial edge, in units of the mean pairwise distance.
DEFAULT_R_INNER = 1.0 / 8.0
#: Outer radial edge, in units of the mean pairwise distance; farther neighbours are dropped.
DEFAULT_R_OUTER = 2.0
#: Candidates whose chi2 matrices are evaluated at once by :func:`matching_cost` (with r = m = 64
#: and K = 60 a chunk's two float32 temporaries take about 126 MB).
DEFAULT_CHUNK_SIZE = 64
#: Largest chi2 distance between two histograms that each sum to 1 (disjoint supports); used as the
#: cost of a padded candidate point, so a padded point is never a better match than a real one.
CHI2_MAX = 1.0
#: Default soft radial-bin edge width, as a fraction of the log-radial bin width.
DEFAULT_RADIAL_WIDTH = 0.25
#: Default soft angular kernel width (standard deviation), as a fraction of the angular bin width.
DEFAULT_ANGULAR_WIDTH = 0.5
#: Epsilon added to the chi2 denominator of the differentiable loss.
DEFAULT_CHI2_EPS = 1e-10
#: Softening length of the soft descriptor's distances, relative to the mean pairwise distance:
#: ``d = sqrt(|p_j - p_i|^2 + (eps alpha)^2)`` keeps the direction and log-distance of coincident
#: points (outlines of two parts meeting at a joint) finite, with gradients of order ``1 / (eps
#: alpha)``; smaller values make the loss so steep there that a gradient step of a tenth of a pixel
#: already leaves its linear range. Pairs farther apart than a few ``eps alpha`` are unaffected
#: (bin 0 already ends at ``alpha / 8``).
SOFT_DISTANCE_EPS = 1e-2

_REDUCTIONS = ("none", "mean", "sum")
_BACKENDS = ("auto", "torch", "compiled")


# ------------------------------------------------------------------------------------------------
# validation helpers
# ------------------------------------------------------------------------------------------------


def _check_bins(n_radial: int, n_angular: int, r_inner: float, r_outer: float) -> None:
    for name, n in (("n_radial", n_radial), ("n_angular", n_angular)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"{name} must be an integer >= 1, got {n!r}")
    if not (isinstance(r_inner, (int, float)) and isinstance(r_outer, (int, float))):
        raise ConfigError(f"r_inner and r_outer must be numbers, got {r_inner!r} and {r_outer!r}")
    if not (0.0 < r_inner < r_outer) or not math.isfinite(r_outer):
        raise ConfigError(
            f"need 0 < r_inner < r_outer < inf, got r_inner={r_inner!r}, r_outer={r_outer!r}"
        )


def _check_points(
    points: object, name: str, mask: object, mask_name: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a point set ``(..., r, 2)`` and its optional mask; return ``(points, mask)``."""
    points = check_tensor(points, name, min_ndim=2, trailing=(None, 2))
    check_floating(points, name)
    if points.shape[-2] < 2:
        raise ShapeError(
            f"{name} must hold at least 2 points per set (shape (..., r, 2) with r >= 2), "
            f"got shape {tuple(points.shape)}"
        )
    if mask is None:
        return points, torch.ones(points.shape[:-1], dtype=torch.bool, device=points.device)
    mask = check_tensor(mask, mask_name)
    if mask.dtype != torch.bool:
        raise DTypeError(f"{mask_name} must be a bool tensor, got {mask.dtype}")
    if mask.shape != points.shape[:-1]:
        raise ShapeError(
            f"{mask_name} must have shape {tuple(points.shape[:-1])} (the shape of {name} without "
            f"its last dimension), got {tuple(mask.shape)}"
        )
    check_same_device((name, points), (mask_name, mask))
    return points, mask


def _check_descriptors(sc: object, name: str, min_ndim: int) -> torch.Tensor:
    sc = check_tensor(sc, name, min_ndim=min_ndim)
    check_floating(sc, name)
    return sc


def _broadcast(name_a: str, a: tuple[int, ...], name_b: str, b: tuple[int, ...]) -> torch.Size:
    try:
        return broadcast_shapes(a, b)
    except ShapeError:
        raise ShapeError(
            f"leading dimensions of {name_a} {tuple(a)} and {name_b} {tuple(b)} do not broadcast"
        ) from None


def radial_bin_edges(
    n_radial: int = DEFAULT_N_RADIAL,
    r_inner: float = DEFAULT_R_INNER,
    r_outer: float = DEFAULT_R_OUTER,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The radial bin edges ``e_0 .. e_{n-1}``, log-spaced from ``r_inner`` to ``r_outer``.

    Bin 0 is ``[0, e_0)``, bin ``k`` is ``[e_{k-1}, e_k)``; with one bin the only edge is ``r_outer``.

    Shapes:
        - output: ``(n_radial,)``
    """
    _check_bins(n_radial, 1, r_inner, r_outer)
    if n_radial == 1:
        return torch.tensor([float(r_outer)], dtype=dtype, device=device)
    # e_m = r_inner * (r_outer / r_inner) ** (m / (n - 1))
    edges = torch.exp(
        torch.linspace(math.log(r_inner), math.log(r_outer), n_radial, dtype=torch.float64)
    )
    edges[-1] = float(r_outer)
    return edges.to(dtype=dtype, device=device)


def _pairwise(points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Differences ``p_j - p_i`` ``(..., r, r, 2)`` and the valid-pair mask ``(..., r, r)``."""
    r = points.shape[-2]
    diff = points.unsqueeze(-3) - points.unsqueeze(-2)  # [..., i, j] = p_j - p_i
    eye = torch.eye(r, dtype=torch.bool, device=points.device)
    pair_valid = mask.unsqueeze(-1) & mask.unsqueeze(-2) & ~eye
    return diff, pair_valid


def _mean_distance(dist: torch.Tensor, pair_valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``dist`` over the valid pairs, ``(...)``; a set with no pair gets the smallest normal."""
    w = pair_valid.to(dist.dtype)
    n_pairs = w.sum(dim=(-2, -1)).clamp_min(1.0)
    # alpha = (1 / |P|) sum_{(i, j) in P} |p_j - p_i|
    alpha = (dist * w).sum(dim=(-2, -1)) / n_pairs
    return alpha.clamp_min(torch.finfo(dist.dtype).tiny)


# ------------------------------------------------------------------------------------------------
# hard descriptors and the matching cost of eq. 3
# ------------------------------------------------------------------------------------------------


def shape_context(
    points: torch.Tensor,
    n_radial: int = DEFAULT_N_RADIAL,
    n_angular: int = DEFAULT_N_ANGULAR,
    r_inner: float = DEFAULT_R_INNER,
    r_outer: float = DEFAULT_R_OUTER,
    mask: Optional[torch.Tensor] = None,
    backend: str = "auto",
) -> torch.Tensor:
    """Log-polar shape-context histograms of every point of a (batch of) point set(s).

    See the module docstring for the binning conventions. Hard binning: the result does not carry
    gradients to ``points`` (use :func:`soft_shape_context` for that).

    ``backend``: ``"torch"`` (vectorised, any device), ``"compiled"`` (the numba kernel of
    :mod:`motionbase.match._histogram_cpu`: float32/float64 CPU tensors, no (..., r, r) temporaries)
    or ``"auto"`` (compiled where it applies, else torch). The two agree bin for bin except for a
    pair within an ulp of a bin edge (see that module).

    Args:
        points: point sets in pixel coordinates ``(x, y)``.
        n_radial: number of log-spaced distance bins.
        n_angular: number of angle bins.
        r_inner: inner radial edge, in units of the set's mean pairwise distance.
        r_outer: outer radial edge (farther neighbours are dropped), same units.
        mask: ``True`` for real points, ``False`` for padding.

    Returns:
        normalised histograms (each sums to 1, or is all zeros when no neighbour falls inside
        ``r_outer`` or the point is padding), in the dtype and on the device of ``points``.

    Shapes:
        - points: ``(..., r, 2)``, ``r >= 2``
        - mask: ``(..., r)`` bool
        - output: ``(..., r, K)`` with ``K = n_radial * n_angular``

    Raises:
        ShapeError: ``points`` is not ``(..., r, 2)`` with ``r >= 2``, or ``mask`` has another shape.
        DTypeError: ``points`` is not floating point or ``mask`` is not bool.
        ConfigError: invalid bin parameters or backend (or a compiled backend that does not apply).
    """
    _check_bins(n_radial, n_angular, r_inner, r_outer)
    points, mask = _check_points(points, "points", mask, "mask")
    dtype = points.dtype
    points = points.detach()
    if backend not in _BACKENDS:
        raise ConfigError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    applies = _histogram_cpu.AVAILABLE and points.device.type == "cpu" and dtype in (torch.float32, torch.float64)
    if backend == "compiled" and not applies:
        raise ConfigError("the compiled shape-context backend needs numba and float32/float64 CPU tensors")
    if backend != "torch" and applies:
        edges = radial_bin_edges(n_radial, r_inner, r_outer, dtype=dtype)
        lead = points.shape[:-2]
        r = points.shape[-2]
        hist = _histogram_cpu.shape_context_cpu(points.reshape(-1, r, 2), mask.reshape(-1, r), edges, n_angular)
        return hist.reshape(lead + (r, n_radial * n_angular))
    diff, pair_valid = _pairwise(points, mask)
    dist = torch.linalg.vector_norm(diff, dim=-1)  # (..., r, r)
    alpha = _mean_distance(dist, pair_valid)
    edges = radial_bin_edges(n_radial, r_inner, r_outer, dtype=dtype, device=points.device)

    # radial bin: number of edges e_m <= d / alpha (n_radial = beyond r_outer, dropped)
    rad_bin = torch.bucketize((dist / alpha[..., None, None]).contiguous(), edges, right=True)
    # theta = atan2(dy, dx) mod 2 pi, in image coordinates (clockwise on screen)
    theta = torch.remainder(torch.atan2(diff[..., 1], diff[..., 0]), 2.0 * math.pi)
    ang_bin = torch.floor(theta * (n_angular / (2.0 * math.pi))).long().clamp_(0, n_angular - 1)

    counted = pair_valid & (rad_bin < n_radial)
    index = torch.where(counted, rad_bin * n_angular + ang_bin, torch.zeros_like(rad_bin))
    hist = torch.zeros(points.shape[:-1] + (n_radial * n_angular,), dtype=dtype, device=points.device)
    hist.scatter_add_(-1, index, counted.to(dtype))
    # SC_j = h_j / sum_k h_j[k]   (empty histograms stay zero)
    return hist / hist.sum(dim=-1, keepdim=True).clamp_min(1.0)


def _chi2(g: torch.Tensor, h: torch.Tensor, eps: float) -> torch.Tensor:
    """``1/2 sum_k (g_k - h_k)^2 / (g_k + h_k + eps)`` over the last dim, broadcasting, 0/0 := 0."""
    den = g + h + eps
    pos = den > 0
    # chi2(g, h) = 1/2 sum_k (g_k - h_k)^2 / (g_k + h_k)
    term = torch.where(pos, (g - h).square() / torch.where(pos, den, torch.ones_like(den)), 0.0)
    return 0.5 * term.sum(dim=-1)


def _chi2_inplace(g: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """:func:`_chi2` without eps for non-negative histograms, with two temporaries (no autograd).

    For ``g, h >= 0``, ``g + h = 0`` implies ``g - h = 0``, so dividing by ``max(g + h, tiny)``
    gives exactly ``0 / 0 := 0``.
    """
    num = g - h
    num.square_()
    den = g + h
    # chi2(g, h) = 1/2 sum_k (g_k - h_k)^2 / (g_k + h_k)
    num.div_(den.clamp_min_(torch.finfo(den.dtype).tiny))
    return num.sum(dim=-1).mul_(0.5)


def chi2_cost_matrix(sc_a: torch.Tensor, sc_b: torch.Tensor) -> torch.Tensor:
    """All pairwise chi2 distances between two sets of histograms.

    ``C[..., i, u] = 1/2 sum_k (a_ik - b_uk)^2 / (a_ik + b_uk)`` with ``0 / 0 := 0``; histograms
    must be non-negative (not checked). Differentiable when an input requires grad.

    Shapes:
        - sc_a: ``(..., r, K)``
        - sc_b: ``(..., m, K)`` (leading dimensions broadcast with those of ``sc_a``)
        - output: ``(..., r, m)``

    Raises:
        ShapeError: fewer than 2 dimensions, different ``K``, or leading dims that do not broadcast.
        DTypeError: not floating point.
    """
    sc_a = _check_descriptors(sc_a, "sc_a", 2)
    sc_b = _check_descriptors(sc_b, "sc_b", 2)
    check_same_device(("sc_a", sc_a), ("sc_b", sc_b))
    if sc_a.shape[-1] != sc_b.shape[-1]:
        raise ShapeError(
            f"sc_a and sc_b must have the same number of bins K, got sc_a {tuple(sc_a.shape)} "
            f"and sc_b {tuple(sc_b.shape)}"
        )
    _broadcast("sc_a", sc_a.shape[:-2], "sc_b", sc_b.shape[:-2])
    g, h = sc_a.unsqueeze(-2), sc_b.unsqueeze(-3)
    if torch.is_grad_enabled() and (sc_a.requires_grad or sc_b.requires_grad):
        return _chi2(g, h, 0.0)
    return _chi2_inplace(g, h)


def _check_chunk(chunk_size: Optional[int]) -> None:
    if chunk_size is None:
        return
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f"chunk_size must be a positive integer or None, got {chunk_size!r}")


def matching_cost(
    sc_query: torch.Tensor,
    sc_candidates: torch.Tensor,
    chunk_size: Optional[int] = DEFAULT_CHUNK_SIZE,
    query_mask: Optional[torch.Tensor] = None,
    candidate_mask: Optional[torch.Tensor] = None,
    backend: str = "auto",
) -> torch.Tensor:
    """Shape-context matching cost of the paper (eq. 3) of one query against N candidates.

    ``backend``: ``"torch"`` (vectorised, chunked, differentiable, any device), ``"compiled"`` (the
    sparse numba kernel of :mod:`motionbase.match._chi2_cpu`: CPU, no autograd, no temporaries) or
    ``"auto"`` (compiled for CPU tensors without autograd when numba is available, else torch).

    ``C_i = sum_j min_u chi2(SC_query^j, SC_i^u)``: every query point is matched to its best
    candidate point (not a one-to-one assignment). Padded query points (``query_mask`` False) add
    nothing; padded candidate points are never the minimum unless the candidate has no real point,
    in which case each query point costs :data:`CHI2_MAX` (the largest chi2 of normalised histograms).

    Histograms must be non-negative (not checked). Evaluated in chunks of ``chunk_size`` (query, candidate) pairs over the flattened leading
    dimensions and ``N``, so the temporaries hold a few times ``chunk_size * r * m * K`` elements
    (``None``: everything at once).

    Shapes:
        - sc_query: ``(..., r, K)``; e.g. ``(r, K)``, or ``(B, r, K)`` with candidates ``(B, N, m, K)``
        - sc_candidates: ``(..., N, m, K)`` (leading dims broadcast with those of ``sc_query``)
        - query_mask: ``(..., r)`` bool, same leading dims as ``sc_query``
        - candidate_mask: ``(..., N, m)`` bool, same leading dims as ``sc_candidates``
        - output: ``(..., N)``

    Raises:
        ShapeError: wrong ranks, different ``K``, masks of the wrong shape, non-broadcasting dims.
        DTypeError: non-floating descriptors or non-bool masks.
        ConfigError: invalid ``chunk_size``.
    """
    _check_chunk(chunk_size)
    sc_query = _check_descriptors(sc_query, "sc_query", 2)
    sc_candidates = _check_descriptors(sc_candidates, "sc_candidates", 3)
    check_same_device(("sc_query", sc_query), ("sc_candidates", sc_candidates))
    if sc_query.shape[-1] != sc_candidates.shape[-1]:
        raise ShapeError(
            f"sc_query and sc_candidates must have the same number of bins K, got sc_query "
            f"{tuple(sc_query.shape)} and sc_candidates {tuple(sc_candidates.shape)}"
        )
    r, k = sc_query.shape[-2:]
    n, m = sc_candidates.shape[-3:-1]
    if query_mask is None:
        query_mask = torch.ones(sc_query.shape[:-1], dtype=torch.bool, device=sc_query.device)
    if candidate_mask is None:
        candidate_mask = torch.ones(sc_candidates.shape[:-1], dtype=torch.bool, device=sc_query.device)
    for name, msk, want in (
        ("query_mask", query_mask, sc_query.shape[:-1]),
        ("candidate_mask", candidate_mask, sc_candidates.shape[:-1]),
    ):
        msk = check_tensor(msk, name)
        if msk.dtype != torch.bool:
            raise DTypeError(f"{name} must be a bool tensor, got {msk.dtype}")
        if msk.shape != want:
            raise ShapeError(f"{name} must have shape {tuple(want)}, got {tuple(msk.shape)}")
        check_same_device(("sc_query", sc_query), (name, msk))

    lead = _broadcast("sc_query", sc_query.shape[:-2], "sc_candidates", sc_candidates.shape[:-3])
    n_lead = math.prod(lead)
    q = sc_query.expand(*lead, r, k).reshape(n_lead, r, k)
    qm = query_mask.expand(*lead, r).reshape(n_lead, r)
    c = sc_candidates.expand(*lead, n, m, k).reshape(n_lead * n, m, k)
    cm = candidate_mask.expand(*lead, n, m).reshape(n_lead * n, m)
    total = n_lead * n
    needs_grad = torch.is_grad_enabled() and (sc_query.requires_grad or sc_candidates.requires_grad)
    if backend not in ("auto", "torch", "compiled"):
        raise ConfigError(f"backend must be 'auto', 'torch' or 'compiled', got {backend!r}")
    use_compiled = backend == "compiled" or (
        backend == "auto" and _chi2_cpu.AVAILABLE and q.device.type == "cpu" and not needs_grad
    )
    if use_compiled:
        if not _chi2_cpu.AVAILABLE or q.device.type != "cpu" or needs_grad:
            raise ConfigError("the compiled backend needs numba, CPU tensors and no autograd")
        parts = [_chi2_cpu.matching_cost_cpu(q[b], qm[b], c[b * n : (b + 1) * n], cm[b * n : (b + 1) * n])
                 for b in range(n_lead)]
        return torch.stack(parts).reshape(tuple(lead) + (n,)) if parts else sc_candidates.new_zeros(tuple(lead) + (n,))
    step = total if chunk_size is None else chunk_size
    out = []
    for start in range(0, total, max(step, 1)):
        stop = min(start + step, total)
        qi = torch.arange(start, stop, device=q.device) // n
        qc, cc = q[qi].unsqueeze(-2), c[start:stop].unsqueeze(-3)
        chi = _chi2(qc, cc, 0.0) if needs_grad else _chi2_inplace(qc, cc)  # (chunk, r, m)
        chi = chi.masked_fill(~cm[start:stop].unsqueeze(-2), CHI2_MAX)
        # C_i = sum_j min_u chi2(SC_query^j, SC_i^u)
        out.append((chi.amin(dim=-1) * qm[qi].to(chi.dtype)).sum(dim=-1))
    if not out:
        return sc_candidates.new_zeros(tuple(lead) + (n,))
    return torch.cat(out).reshape(tuple(lead) + (n,))


def shape_context_cost(
    query_points: torch.Tensor,
    candidate_points: torch.Tensor,
    query_mask: Optional[torch.Tensor] = None,
    candidate_mask: Optional[torch.Tensor] = None,
    *,
    n_radial: int = DEFAULT_N_RADIAL,
    n_angular: int = DEFAULT_N_ANGULAR,
    r_inner: float = DEFAULT_R_INNER,
    r_outer: float = DEFAULT_R_OUTER,
    chunk_size: Optional[int] = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """Shape contexts of both point sets and the eq.-3 cost, in one call.

    Each set is normalised by its own mean pairwise distance, so the cost is invariant to
    translation and scale of either shape.

    Shapes:
        - query_points: ``(..., r, 2)``
        - candidate_points: ``(..., N, m, 2)``
        - query_mask: ``(..., r)`` bool; candidate_mask: ``(..., N, m)`` bool
        - output: ``(..., N)``
    """
    candidate_points = check_tensor(candidate_points, "candidate_points", min_ndim=3, trailing=(None, 2))
    sc_q = shape_context(query_points, n_radial, n_angular, r_inner, r_outer, mask=query_mask)
    sc_c = shape_context(candidate_points, n_radial, n_angular, r_inner, r_outer, mask=candidate_mask)
    return matching_cost(sc_q, sc_c, chunk_size, query_mask=query_mask, candidate_mask=candidate_mask)


# ------------------------------------------------------------------------------------------------
# soft-binned, differentiable variant
# ------------------------------------------------------------------------------------------------


def _check_width(name: str, w: float) -> None:
    if not isinstance(w, (int, float)) or isinstance(w, bool) or not (0.0 < w < math.inf):
        raise ConfigError(f"{name} must be a positive finite number, got {w!r}")


def soft_shape_context(
    points: torch.Tensor,
    n_radial: int = DEFAULT_N_RADIAL,
    n_angular: int = DEFAULT_N_ANGULAR,
    r_inner: float = DEFAULT_R_INNER,
    r_outer: float = DEFAULT_R_OUTER,
    mask: Optional[torch.Tensor] = None,
    radial_width: float = DEFAULT_RADIAL_WIDTH,
    angular_width: float = DEFAULT_ANGULAR_WIDTH,
) -> torch.Tensor:
    """Differentiable shape contexts: each neighbour is spread softly over the bins.

    Same bins, scale normalisation and layout as :func:`shape_context`, but:

    - radial: with ``l = log(d / alpha)`` (``alpha`` the differentiable mean pairwise distance) and
      log-edges ``lambda_m``, bin ``k`` gets the soft box
      ``sigmoid((l - lambda_{k-1}) / tau) - sigmoid((l - lambda_k) / tau)`` (``lambda_{-1} = -inf``),
      ``tau = radial_width * (log-radial bin width)``; the memberships add up to the soft gate
      ``sigmoid((log r_outer - l) / tau)`` that drops far neighbours;
    - angular: a von Mises kernel, normalised over the (circular) angle bins,
      ``softmax_a(kappa cos(theta - phi_a))`` with bin centres ``phi_a = (a + 1/2) 2 pi / n_angular``
      and ``kappa = 1 / sigma^2``, ``sigma = angular_width * 2 pi / n_angular`` radians;
    - histograms are normalised by their (soft) sum;
    - distances are softened, ``d = sqrt(|p_j - p_i|^2 + (eps alpha)^2)`` with
      ``eps =`` :data:`SOFT_DISTANCE_EPS`, so coincident points (whose direction is undefined) spread
      evenly over the angle bins and have finite gradients.

    As both widths go to 0 this tends to :func:`shape_context` (except for pairs closer than a few
    ``eps alpha``, which the hard version puts in angle bin 0).

    Shapes:
        - points: ``(..., r, 2)``; mask: ``(..., r)`` bool
        - output: ``(..., r, K)``, ``K = n_radial * n_angular``
    """
    _check_bins(n_radial, n_angular, r_inner, r_outer)
    _check_width("radial_width", radial_width)
    _check_width("angular_width", angular_width)
    points, mask = _check_points(points, "points", mask, "mask")
    dtype = points.dtype
    tiny = torch.finfo(dtype).tiny
    diff, pair_valid = _pairwise(points, mask)
    w = pair_valid.to(dtype)
    sq = diff.square().sum(dim=-1)
    # clamped: coincident points add no (infinite) sqrt gradient to the mean distance
    alpha = _mean_distance(sq.clamp_min(tiny).sqrt(), pair_valid)
    # d_ij = sqrt(|p_j - p_i|^2 + (eps alpha)^2)
    dist = torch.sqrt(sq + (SOFT_DISTANCE_EPS * alpha)[..., None, None].square())
    # l_ij = log(d_ij / alpha)
    log_d = torch.log(dist) - torch.log(alpha)[..., None, None]

    log_edges = torch.log(radial_bin_edges(n_radial, r_inner, r_outer, dtype=dtype, device=points.device))
    log_bin_width = math.log(r_outer / r_inner) / max(n_radial - 1, 1)
    tau = radial_width * log_bin_width
    upper = torch.sigmoid((log_d.unsqueeze(-1) - log_edges) / tau)  # (..., r, r, n_radial)
    lower = torch.cat([torch.ones_like(upper[..., :1]), upper[..., :-1]], dim=-1)
    # R_k(l) = sigmoid((l - lambda_{k-1}) / tau) - sigmoid((l - lambda_k) / tau)
    radial = (lower - upper) * w.unsqueeze(-1)

    phi = (torch.arange(n_angular, dtype=dtype, device=points.device) + 0.5) * (2.0 * math.pi / n_angular)
    kappa = 1.0 / (angular_width * 2.0 * math.pi / n_angular) ** 2
    unit = diff / dist.unsqueeze(-1)
    # cos(theta - phi_a) = (dx cos phi_a + dy sin phi_a) / d
    cos = unit[..., :1] * torch.cos(phi) + unit[..., 1:] * torch.sin(phi)
    # A_a(theta) = softmax_a(kappa cos(theta - phi_a))
    angular = torch.softmax(kappa * cos, dim=-1)  # (..., r, r, n_angular)

    # h_i[k, a] = sum_j R_k(l_ij) A_a(theta_ij)
    hist = torch.einsum("...ijk,...ija->...ika", radial, angular).flatten(-2)
    return hist / hist.sum(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).eps)


def shape_context_loss(
    query_points: torch.Tensor,
    candidate_points: torch.Tensor,
    query_mask: Optional[torch.Tensor] = None,
    candidate_mask: Optional[torch.Tensor] = None,
    *,
    n_radial: int = DEFAULT_N_RADIAL,
    n_angular: int = DEFAULT_N_ANGULAR,
    r_inner: float = DEFAULT_R_INNER,
    r_outer: float = DEFAULT_R_OUTER,
    radial_width: float = DEFAULT_RADIAL_WIDTH,
    angular_width: float = DEFAULT_ANGULAR_WIDTH,
    softmin_temperature: Optional[float] = None,
    eps: float = DEFAULT_CHI2_EPS,
    reduction: str = "mean",
) -> torch.Tensor:
    """Differentiable eq.-3 cost between point sets, with soft-binned shape contexts.

    ``C = sum_j min_u chi2_eps(SC_query^j, SC_cand^u)`` with
    ``chi2_eps(g, h) = 1/2 sum_k (g_k - h_k)^2 / (g_k + h_k + eps)`` and the descriptors of
    :func:`soft_shape_context`. ``softmin_temperature=None`` uses the hard minimum over ``u``
    (exactly eq. 3; the gradient flows through the selected candidate point, and a shape's cost
    against itself is 0); a temperature ``t`` uses ``-t logsumexp_u(-chi2 / t)`` (smooth, a lower
    bound of the hard cost that tends to it as ``t -> 0``). Padded points are handled as in
    :func:`matching_cost`. Gradients flow to both point sets.

    Shapes:
        - query_points: ``(..., r, 2)``; candidate_points: ``(..., m, 2)`` (leading dims broadcast;
          e.g. query ``(r, 2)`` against candidates ``(N, m, 2)``)
        - query_mask: ``(..., r)``; candidate_mask: ``(..., m)``
        - output: ``(...)`` for ``reduction="none"``, else a scalar (``"mean"`` or ``"sum"``)
    """
    if reduction not in _REDUCTIONS:
        raise ConfigError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
    if softmin_temperature is not None:
        _check_width("softmin_temperature", softmin_temperature)
    if not isinstance(eps, (int, float)) or not (0.0 <= eps < math.inf):
        raise ConfigError(f"eps must be a non-negative finite number, got {eps!r}")
    query_points, query_mask = _check_points(query_points, "query_points", query_mask, "query_mask")
    candidate_points, candidate_mask = _check_points(
        candidate_points, "candidate_points", candidate_mask, "candidate_mask"
    )
    check_same_device(("query_points", query_points), ("candidate_points", candidate_points))
    _broadcast("query_points", query_points.shape[:-2], "candidate_points", candidate_points.shape[:-2])
    kw = dict(n_radial=n_radial, n_angular=n_angular, r_inner=r_inner, r_outer=r_outer,
              radial_width=radial_width, angular_width=angular_width)
    g = soft_shape_context(query_points, mask=query_mask, **kw)
    h = soft_shape_context(candidate_points, mask=candidate_mask, **kw)
    chi = _chi2(g.unsqueeze(-2), h.unsqueeze(-3), eps)  # (..., r, m)
    cm = candidate_mask.unsqueeze(-2)
    if softmin_temperature is None:
        best = chi.masked_fill(~cm, CHI2_MAX).amin(dim=-1)
    else:
        t = softmin_temperature
        logits = (-chi / t).masked_fill(~cm, -math.inf)
        any_valid = cm.any(dim=-1)
        safe = torch.where(any_valid.unsqueeze(-1), logits, torch.zeros_like(logits))
        # softmin_u chi2 = -t log sum_u exp(-chi2_u / t)
        fallback = torch.full_like(safe[..., 0], CHI2_MAX)
        best = torch.where(any_valid, -t * torch.logsumexp(safe, dim=-1), fallback)
    # C = sum_j min_u chi2(SC_query^j, SC_cand^u)
    cost = (best * query_mask.to(best.dtype)).sum(dim=-1)
    if reduction == "mean":
        return cost.mean()
    if reduction == "sum":
        return cost.sum()
    return cost


# ------------------------------------------------------------------------------------------------
# modules
# ------------------------------------------------------------------------------------------------


class ShapeContext(nn.Module):
    """Module form of :func:`shape_context` (the bin layout is fixed at construction).

    Shapes:
        - points: ``(..., r, 2)``; mask: ``(..., r)`` bool
        - output: ``(..., r, K)``
    """

    def __init__(
        self,
        n_radial: int = DEFAULT_N_RADIAL,
        n_angular: int = DEFAULT_N_ANGULAR,
        r_inner: float = DEFAULT_R_INNER,
        r_outer: float = DEFAULT_R_OUTER,
    ) -> None:
        super().__init__()
        _check_bins(n_radial, n_angular, r_inner, r_outer)
        self.n_radial, self.n_angular = n_radial, n_angular
        self.r_inner, self.r_outer = float(r_inner), float(r_outer)

    @property
    def n_bins(self) -> int:
        """``K = n_radial * n_angular``."""
        return self.n_radial * self.n_angular

    def forward(self, points: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        return shape_context(points, self.n_radial, self.n_angular, self.r_inner, self.r_outer, mask=mask)

    def extra_repr(self) -> str:
        return (f"n_radial={self.n_radial}, n_angular={self.n_angular}, "
                f"r_inner={self.r_inner}, r_outer={self.r_outer}")


class ShapeContextCost(nn.Module):
    """Module form of :func:`shape_context_cost` (eq. 3 of the paper).

    Shapes:
        - query_points: ``(..., r, 2)``; candidate_points: ``(..., N, m, 2)``
        - query_mask: ``(..., r)``; candidate_mask: ``(..., N, m)``
        - output: ``(..., N)``
    """

    def __init__(
        self,
        n_radial: int = DEFAULT_N_RADIAL,
        n_angular: int = DEFAULT_N_ANGULAR,
        r_inner: float = DEFAULT_R_INNER,
        r_outer: float = DEFAULT_R_OUTER,
        chunk_size: Optional[int] = DEFAULT_CHUNK_SIZE,
    ) -> None:
        super().__init__()
        _check_chunk(chunk_size)
        self.descriptor = ShapeContext(n_radial, n_angular, r_inner, r_outer)
        self.chunk_size = chunk_size

    def forward(
        self,
        query_points: torch.Tensor,
        candidate_points: torch.Tensor,
        query_mask: Optional[torch.Tensor] = None,
        candidate_mask: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        d = self.descriptor
        return shape_context_cost(
            query_points, candidate_points, query_mask, candidate_mask,
            n_radial=d.n_radial, n_angular=d.n_angular, r_inner=d.r_inner, r_outer=d.r_outer,
            chunk_size=self.chunk_size,
        )

    def extra_repr(self) -> str:
        return f"chunk_size={self.chunk_size}"


class ShapeContextLoss(nn.Module):
    """Module form of :func:`shape_context_loss` (differentiable, soft-binned eq.-3 cost).

    Shapes:
        - query_points: ``(..., r, 2)``; candidate_points: ``(..., m, 2)`` (leading dims broadcast)
        - query_mask: ``(..., r)``; candidate_mask: ``(..., m)``
        - output: ``(...)`` for ``reduction="none"``, else a scalar
    """

    def __init__(
        self,
        n_radial: int = DEFAULT_N_RADIAL,
        n_angular: int = DEFAULT_N_ANGULAR,
        r_inner: float = DEFAULT_R_INNER,
        r_outer: float = DEFAULT_R_OUTER,
        radial_width: float = DEFAULT_RADIAL_WIDTH,
        angular_width: float = DEFAULT_ANGULAR_WIDTH,
        softmin_temperature: Optional[float] = None,
        eps: float = DEFAULT_CHI2_EPS,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        _check_bins(n_radial, n_angular, r_inner, r_outer)
        _check_width("radial_width", radial_width)
        _check_width("angular_width", angular_width)
        if softmin_temperature is not None:
            _check_width("softmin_temperature", softmin_temperature)
        if reduction not in _REDUCTIONS:
            raise ConfigError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        self.n_radial, self.n_angular = n_radial, n_angular
        self.r_inner, self.r_outer = float(r_inner), float(r_outer)
        self.radial_width, self.angular_width = float(radial_width), float(angular_width)
        self.softmin_temperature = softmin_temperature
        self.eps = eps
        self.reduction = reduction

    def forward(
        self,
        query_points: torch.Tensor,
        candidate_points: torch.Tensor,
        query_mask: Optional[torch.Tensor] = None,
        candidate_mask: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        return shape_context_loss(
            query_points, candidate_points, query_mask, candidate_mask,
            n_radial=self.n_radial, n_angular=self.n_angular, r_inner=self.r_inner,
            r_outer=self.r_outer, radial_width=self.radial_width, angular_width=self.angular_width,
            softmin_temperature=self.softmin_temperature, eps=self.eps, reduction=self.reduction,
        )

    def extra_repr(self) -> str:
        return (f"n_radial={self.n_radial}, n_angular={self.n_angular}, radial_width="
                f"{self.radial_width}, angular_width={self.angular_width}, softmin_temperature="
                f"{self.softmin_temperature}, reduction={self.reduction!r}")
