"""Particle resampling in log space: systematic, stratified, multinomial and residual schemes.

Every scheme maps log-weights ``(..., N)`` (any leading batch dimensions, one particle set per
row) and an explicit ``torch.Generator`` to ancestor indices ``(..., N)`` (int64): particle ``n``
of a row is replaced by particle ``a[..., n]`` of the same row. All are unbiased: the expected
number of copies of particle ``i`` is ``N · w_i``.

    systematic   u_n = (U + n) / N,    one U ~ U[0, 1) per row
    stratified   u_n = (U_n + n) / N,  U_n ~ U[0, 1) iid
    multinomial  u_n = U_n             iid
    residual     floor(N w_i) copies of every i, then R = N − Σ_i floor(N w_i) multinomial draws
                 from the residual weights (N w_i − floor(N w_i)) / R

and ``a_n = min{i : C_i > u_n}`` with ``C`` the cumulative weights (an inverse-CDF look-up, so a
particle of weight 0 is never chosen).

Log-weights are normalised again by every function (:func:`normalise_log_weights`), so they need
not sum to one; NaN entries count as ``−inf`` and a row without any finite weight becomes uniform.

Generator consumption (documented so that results can be reproduced exactly):

* **one generator**: each call draws one block ``torch.rand(*batch, k)`` with ``k = 1``
  (systematic) or ``k = N`` (stratified, multinomial, residual), on the generator's device in
  float64 (then cast to the weights' dtype, so float32 and float64 runs see the same numbers),
  rows in row-major order. Guaranteed: the same generator state gives the same
  output, on every device. Not guaranteed: that a batch equals row-by-row calls that share one
  generator (how torch splits one block of random numbers across elements is its own business).
* **one generator per row** (a sequence of ``prod(batch)`` generators, row-major over the batch
  dimensions): row ``r`` draws ``torch.rand(k)`` from generator ``r`` only. Guaranteed: a batched
  call equals the per-row calls ``f(log_weights[r], generators[r])`` exactly (bit for bit), so
  batched rows are independent of each other.

The residual scheme always draws ``N`` uniforms per row and uses the first ``R`` of them, so its
consumption does not depend on the weights.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import torch

#: Random numbers are drawn in this dtype and cast, so a run's random stream does not depend on the
#: dtype it computes in (float32 and float64 trackers see the same draws).
RANDOM_DTYPE = torch.float64
from torch import nn

from motionbase._validation import check_floating, check_tensor
from motionbase.errors import ConfigError, DTypeError, ShapeError

__all__ = [
    "systematic",
    "stratified",
    "multinomial",
    "residual",
    "RESAMPLERS",
    "get_resampler",
    "effective_sample_size",
    "normalise_log_weights",
    "Resampler",
    "GeneratorArg",
]

#: a single generator for the whole batch, or one generator per (row-major) row.
GeneratorArg = torch.Generator | Sequence[torch.Generator]


# --------------------------------------------------------------------------------------------
# log-weight utilities
# --------------------------------------------------------------------------------------------
def _check_log_weights(log_weights: object, name: str = "log_weights") -> torch.Tensor:
    check_tensor(log_weights, name, min_ndim=1)
    check_floating(log_weights, name)
    if log_weights.shape[-1] < 1:
        raise ShapeError(f"{name} needs at least one particle in its last dimension, got shape "
                         f"{tuple(log_weights.shape)}")
    return log_weights


def normalise_log_weights(log_weights: torch.Tensor) -> torch.Tensor:
    """Normalise log-weights along the last dimension: ``log w_i − log Σ_j exp(log w_j)``.

    Robust to degenerate rows (never returns NaN):

    * NaN entries are treated as ``−inf`` (weight 0);
    * a row whose entries are all ``−inf`` (or NaN) becomes uniform, ``log(1/N)`` everywhere;
    * a row with ``+inf`` entries gives those entries equal weight and the others weight 0.

    Args:
        log_weights: unnormalised log-weights, floating point.

    Returns:
        normalised log-weights: ``logsumexp`` over the last dimension is 0.

    Raises:
        DTypeError: not a floating-point tensor. ShapeError: zero-dimensional or ``N = 0``.

    Shapes:
        log_weights: (..., N) -> (..., N)
    """
    lw = _check_log_weights(log_weights)
    n = lw.shape[-1]
    neg_inf = torch.tensor(-math.inf, dtype=lw.dtype, device=lw.device)
    lw = torch.where(torch.isnan(lw), neg_inf, lw)
    pos_inf = torch.isposinf(lw)
    any_pos_inf = pos_inf.any(dim=-1, keepdim=True)
    # +inf entries share the whole mass: log w = 0 on them, −inf elsewhere
    lw = torch.where(any_pos_inf, torch.where(pos_inf, torch.zeros_like(lw), neg_inf), lw)
    dead = ~(lw > -math.inf).any(dim=-1, keepdim=True)
    # dead rows go through logsumexp as zeros (finite values and gradients), replaced below
    lse = torch.logsumexp(torch.where(dead, torch.zeros_like(lw), lw), dim=-1, keepdim=True)
    # log w̃_i = log w_i − log Σ_j w_j
    normed = lw - lse
    # a row without any finite weight: uniform, log w̃_i = −log N
    return torch.where(dead, torch.full_like(lw, -math.log(n)), normed)


def effective_sample_size(log_weights: torch.Tensor) -> torch.Tensor:
    """Effective sample size ``ESS = 1 / Σ_i w̃_i²`` of (normalised) weights, computed in log space.

    The weights are normalised first (:func:`normalise_log_weights`), so unnormalised input works
    and a row without any finite weight counts as uniform (``ESS = N``). ``1 <= ESS <= N``.

    Shapes:
        log_weights: (..., N) -> (...)
    """
    lw = normalise_log_weights(log_weights)
    # ESS = 1 / Σ w̃_i² = exp(−logsumexp(2 log w̃))
    return torch.exp(-torch.logsumexp(2.0 * lw, dim=-1))


# --------------------------------------------------------------------------------------------
# random numbers
# --------------------------------------------------------------------------------------------
def draw_per_row(
    sampler: Callable[..., torch.Tensor],
    generator: GeneratorArg,
    batch: tuple[int, ...] | torch.Size,
    shape: tuple[int, ...],
    like: torch.Tensor,
) -> torch.Tensor:
    """Random draws ``sampler(*batch, *shape)`` in ``like``'s dtype, moved to ``like``'s device.

    One generator: a single block ``sampler((*batch, *shape))`` on the generator's device. A
    sequence of ``prod(batch)`` generators: row ``r`` (row-major over ``batch``) draws
    ``sampler(shape)`` from generator ``r`` only.

    Raises:
        DTypeError: not a generator / a sequence of generators. ShapeError: wrong number of them.

    Shapes:
        -> (*batch, *shape)
    """
    batch = tuple(batch)
    if isinstance(generator, torch.Generator):
        out = sampler((*batch, *shape), generator=generator, device=generator.device, dtype=RANDOM_DTYPE)
        return out.to(like.device, like.dtype)
    if isinstance(generator, (str, bytes)) or not isinstance(generator, Sequence):
        raise DTypeError(
            "generator must be a torch.Generator or a sequence of torch.Generator (one per row; "
            f"motionbase never uses the global RNG), got {type(generator).__name__}"
        )
    rows = math.prod(batch)
    if len(generator) != rows:
        raise ShapeError(
            f"got {len(generator)} generators for a batch of shape {batch} ({rows} rows); "
            "pass one generator, or one per row"
        )
    draws = []
    for i, g in enumerate(generator):
        if not isinstance(g, torch.Generator):
            raise DTypeError(f"generator[{i}] must be a torch.Generator, got {type(g).__name__}")
        draws.append(sampler(shape, generator=g, device=g.device, dtype=RANDOM_DTYPE).to(like.device, like.dtype))
    if not draws:
        return like.new_empty((*batch, *shape))
    return torch.stack(draws).reshape(*batch, *shape)


def _uniforms(generator: GeneratorArg, batch: torch.Size, k: int, like: torch.Tensor) -> torch.Tensor:
    """``U[0, 1)`` draws (see :func:`draw_per_row`).

    Shapes:
        -> (*batch, k)
    """
    u = draw_per_row(torch.rand, generator, batch, (k,), like)
    # a float64 uniform just below 1 may round up to 1 in the weights' dtype: keep u in [0, 1)
    return u.clamp_(max=1.0 - torch.finfo(like.dtype).eps / 2)


def _weights(log_weights: torch.Tensor) -> torch.Tensor:
    """Normalised weights ``w̃`` (linear scale).

    Shapes:
        (..., N) -> (..., N)
    """
    return normalise_log_weights(log_weights).exp()


def _inverse_cdf(weights: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``a_n = min{i : C_i > u_n · C_N}``, ``C`` the cumulative sum of ``weights`` (zero-safe).

    Shapes:
        weights: (..., N), u: (..., M) in [0, 1) -> (..., M) int64
    """
    n = weights.shape[-1]
    cdf = torch.cumsum(weights, dim=-1)
    total = cdf[..., -1:]
    # C_i / C_N (exactly 1 at the end); an all-zero row gives 0 everywhere and is clamped below
    cdf = cdf / torch.where(total > 0, total, torch.ones_like(total))
    idx = torch.searchsorted(cdf.contiguous(), u.contiguous(), right=True)
    return idx.clamp_(max=n - 1)


# --------------------------------------------------------------------------------------------
# schemes
# --------------------------------------------------------------------------------------------
def systematic(log_weights: torch.Tensor, generator: GeneratorArg) -> torch.Tensor:
    """Systematic resampling: one uniform per row, ``u_n = (U + n) / N``.

    Each particle gets ``floor(N w_i)`` or ``ceil(N w_i)`` copies (the smallest possible count
    variance); draws one ``torch.rand(*batch, 1)`` (see the module notes on generators).

    Args:
        log_weights: log-weights (normalised again here).
        generator: one ``torch.Generator``, or one per row.

    Returns:
        ancestor indices, non-decreasing along each row.

    Shapes:
        log_weights: (..., N) -> (..., N) int64
    """
    lw = _check_log_weights(log_weights)
    n = lw.shape[-1]
    U = _uniforms(generator, lw.shape[:-1], 1, lw)
    offsets = torch.arange(n, dtype=lw.dtype, device=lw.device)
    # u_n = (U + n) / N
    u = (U + offsets) / n
    return _inverse_cdf(_weights(lw), u)


def stratified(log_weights: torch.Tensor, generator: GeneratorArg) -> torch.Tensor:
    """Stratified resampling: one uniform per stratum, ``u_n = (U_n + n) / N``.

    Draws ``torch.rand(*batch, N)``.

    Returns:
        ancestor indices, non-decreasing along each row.

    Shapes:
        log_weights: (..., N) -> (..., N) int64
    """
    lw = _check_log_weights(log_weights)
    n = lw.shape[-1]
    U = _uniforms(generator, lw.shape[:-1], n, lw)
    offsets = torch.arange(n, dtype=lw.dtype, device=lw.device)
    # u_n = (U_n + n) / N
    u = (U + offsets) / n
    return _inverse_cdf(_weights(lw), u)


def multinomial(log_weights: torch.Tensor, generator: GeneratorArg) -> torch.Tensor:
    """Multinomial resampling: ``N`` independent draws from the categorical distribution ``w̃``.

    Draws ``torch.rand(*batch, N)``; ancestors come in draw order (not sorted).

    Shapes:
        log_weights: (..., N) -> (..., N) int64
    """
    lw = _check_log_weights(log_weights)
    n = lw.shape[-1]
    u = _uniforms(generator, lw.shape[:-1], n, lw)
    return _inverse_cdf(_weights(lw), u)


def residual(log_weights: torch.Tensor, generator: GeneratorArg) -> torch.Tensor:
    """Residual resampling: ``floor(N w_i)`` deterministic copies, the rest multinomial.

    The first ``D = Σ_i floor(N w_i)`` ancestors of a row are the deterministic copies (sorted),
    the remaining ``R = N − D`` are multinomial draws from the residual weights. Draws
    ``torch.rand(*batch, N)`` and uses the first ``R`` uniforms of each row.

    Shapes:
        log_weights: (..., N) -> (..., N) int64
    """
    lw = _check_log_weights(log_weights)
    n = lw.shape[-1]
    U = _uniforms(generator, lw.shape[:-1], n, lw)
    w = _weights(lw)
    scaled = n * w
    # floor(N w_i) deterministic copies of particle i
    counts = torch.floor(scaled)
    # residual weights N w_i − floor(N w_i), sampled R = N − Σ floor(N w_i) times
    resid = (scaled - counts).clamp_min(0)
    counts = counts.to(torch.int64)
    ends = torch.cumsum(counts, dim=-1)
    det_total = ends[..., -1:].clamp(max=n)
    positions = torch.arange(n, device=lw.device).expand(*lw.shape[:-1], n).contiguous()
    # deterministic slot n belongs to the particle i with ends_{i−1} <= n < ends_i
    det = torch.searchsorted(ends.contiguous(), positions, right=True).clamp_(max=n - 1)
    # slot D + j takes the j-th residual draw
    rnd = _inverse_cdf(resid, U)
    shifted = torch.gather(rnd, -1, (positions - det_total).clamp_(min=0))
    return torch.where(positions < det_total, det, shifted)


#: resampling schemes by name (the ``resampler`` setting of the particle filter).
RESAMPLERS: dict[str, Callable[[torch.Tensor, GeneratorArg], torch.Tensor]] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}


def get_resampler(name: str) -> Callable[[torch.Tensor, GeneratorArg], torch.Tensor]:
    """The resampling function registered under ``name`` in :data:`RESAMPLERS`.

    Raises:
        ConfigError: unknown name (the message lists the valid ones).
    """
    if not isinstance(name, str) or name not in RESAMPLERS:
        raise ConfigError(
            f"unknown resampler {name!r}; valid names are {', '.join(sorted(RESAMPLERS))}"
        )
    return RESAMPLERS[name]


class Resampler(nn.Module):
    """Thin module over a named resampling scheme (``forward`` = the scheme's function).

    Args:
        name: a key of :data:`RESAMPLERS`.

    Shapes:
        log_weights: (..., N) -> (..., N) int64
    """

    def __init__(self, name: str = "systematic"):
        super().__init__()
        self.fn = get_resampler(name)
        self.name = name

    def forward(self, log_weights: torch.Tensor, generator: GeneratorArg) -> torch.Tensor:
        """Ancestor indices.

        Shapes:
            log_weights: (..., N) -> (..., N) int64
        """
        return self.fn(log_weights, generator)

    def extra_repr(self) -> str:
        return f"name={self.name!r}"
