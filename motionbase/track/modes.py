"""The modes of a particle cloud: an estimate that is one reading of the silhouette, never the mean of two.

A silhouette often has two readings (which leg is in front in a side view, the depth mirror), and
a particle cloud that keeps both is bimodal. Its weighted mean then lies between the modes: at a
leg crossing in a side view it is a body with its legs together, a pose neither reading has. The
estimate here is the cloud's dominant mode instead, found by mean shift on a Gaussian kernel
density of the weighted particles, and the strongest other mode is kept as the alternative:

    K_ij = exp(−½ (|(x_i − x_j) / (b σ)|² + 2 (1 − cos(h_i − h_j)) / b_h²))
    seed = argmax_i Σ_j w_j K_ij                         (the densest of the heaviest particles)
    m ← Σ_j w_j K(m, j) x_j / Σ_j w_j K(m, j)            (mean shift, a few steps)

``σ`` is the per-dimension scale of the base coordinates (the AR(2) noise's standard deviations:
the distance one frame's noise moves a particle), ``b`` and ``b_h`` the bandwidths. The mode's
*basin* is the particles within ``basin`` bandwidths of it; its weight is theirs. The alternative
is the same search over the particles outside the basin (weight: theirs; NaN coordinates and
weight 0 when every particle is in the basin). A unimodal cloud's mode is near its mean (the
mode of a Gaussian is its mean); a bimodal one's is one of the two readings.

Each sequence of a batch is worked on by itself (its numbers do not depend on the batch).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from motionbase._validation import check_tensor
from motionbase.body.pose import wrap_angle
from motionbase.errors import ConfigError, ShapeError

__all__ = ["ModeSettings", "CloudModes", "cloud_modes", "DEFAULT_MODE_BANDWIDTH", "DEFAULT_HEADING_BANDWIDTH"]

#: Kernel bandwidth in units of the per-dimension noise scale σ.
DEFAULT_MODE_BANDWIDTH = 3.0
#: Kernel bandwidth of the heading, radians.
DEFAULT_HEADING_BANDWIDTH = 0.15
#: A particle within this many bandwidths of a mode is in its basin.
DEFAULT_BASIN = 2.5
#: Mean-shift steps from the densest particle.
DEFAULT_MEAN_SHIFT_STEPS = 3
#: The density is evaluated at this many of the heaviest particles (all of a smaller cloud).
DEFAULT_MODE_SEEDS = 64
#: Particles per chunk of the density's sum.
CHUNK = 1024


@dataclass(frozen=True)
class ModeSettings:
    """How :func:`cloud_modes` finds the modes.

    Attributes:
        bandwidth: kernel width ``b`` in units of the per-dimension scale σ (> 0).
        heading_bandwidth: kernel width ``b_h`` of the heading, radians (> 0).
        basin: a particle within this many kernel widths of a mode is in its basin (> 0).
        steps: mean-shift steps from the densest particle (>= 0).
        seeds: the density is evaluated at this many of the heaviest particles, the densest of
            them starting the mean shift (>= 1; a cloud of at most this many is searched whole).
    """

    bandwidth: float = DEFAULT_MODE_BANDWIDTH
    heading_bandwidth: float = DEFAULT_HEADING_BANDWIDTH
    basin: float = DEFAULT_BASIN
    steps: int = DEFAULT_MEAN_SHIFT_STEPS
    seeds: int = DEFAULT_MODE_SEEDS

    def __post_init__(self) -> None:
        for name in ("bandwidth", "heading_bandwidth", "basin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"ModeSettings.{name} must be a finite number > 0, got {v!r}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ConfigError(f"ModeSettings.steps must be an int >= 0, got {self.steps!r}")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ConfigError(f"ModeSettings.seeds must be an int >= 1, got {self.seeds!r}")


@dataclass(frozen=True)
class CloudModes:
    """The dominant mode of each sequence's cloud and the strongest other one.

    Attributes:
        x, heading: the dominant mode's base coordinates and heading (in [−π, π)).
        weight: the weight of its basin (in (0, 1]).
        alt_x, alt_heading: the other mode (NaN where the whole cloud is in the first's basin).
        alt_weight: the weight outside the first basin (0 where there is none).

    Shapes:
        x, alt_x: (B, p); heading, weight, alt_heading, alt_weight: (B,).
    """

    x: torch.Tensor
    heading: torch.Tensor
    weight: torch.Tensor
    alt_x: torch.Tensor
    alt_heading: torch.Tensor
    alt_weight: torch.Tensor


def _embed(z: torch.Tensor, h: torch.Tensor, bh: float) -> torch.Tensor:
    """Particles as points whose squared distances are the kernel's exponent: ``z`` (scaled by
    ``b σ``) and the heading on a circle of radius ``1 / b_h`` (``2 (1 − cos Δh) / b_h²``, which is
    ``(Δh / b_h)²`` for small ``Δh`` and stays periodic).

    Shapes:
        z: (N, p), h: (N,) → (N, p + 2).
    """
    return torch.cat([z, torch.stack([torch.cos(h), torch.sin(h)], -1) / bh], -1)


def _density(e: torch.Tensor, w: torch.Tensor, allowed: torch.Tensor, seeds: int) -> torch.Tensor:
    """The kernel density ``Σ_j w_j K_ij`` at the ``seeds`` heaviest allowed particles of each cloud
    (every allowed one when there are no more), −1 elsewhere; the sum is taken over chunks of the
    cloud, so memory stays ``O(seeds · CHUNK)`` whatever its size.

    Shapes:
        e: (B, N, q), w: (B, N), allowed: (B, N) bool → (B, N).
    """
    B, N, q = e.shape
    M = min(N, seeds)
    key = torch.where(allowed, w, torch.full_like(w, -1.0))
    cand = torch.arange(N, device=e.device).expand(B, N) if M == N else key.topk(M, dim=-1).indices
    ec = torch.gather(e, 1, cand[:, :, None].expand(B, M, q))
    dens = torch.zeros(B, M, dtype=e.dtype, device=e.device)
    for j in range(0, N, CHUNK):
        # K_ij = exp(−½ |e_i − e_j|²); density_i = Σ_j w_j K_ij
        k = torch.exp(-0.5 * ((ec[:, :, None, :] - e[:, None, j : j + CHUNK, :]) ** 2).sum(-1))
        dens = dens + (k * w[:, None, j : j + CHUNK]).sum(-1)
    ok = torch.gather(allowed, 1, cand)
    out = torch.full_like(w, -1.0)
    return out.scatter(1, cand, torch.where(ok, dens, torch.full_like(dens, -1.0)))


def _mode(e: torch.Tensor, h: torch.Tensor, w: torch.Tensor, density: torch.Tensor, steps: int
          ) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean shift from the densest particle of each weighted cloud (elementwise work and sums over
    the last dimension only, so a cloud's numbers do not depend on the others in the batch).

    Shapes:
        e: (B, N, q) embedded particles, h: (B, N), w: (B, N), density: (B, N) → embedded modes
        (B, q), headings (B,).
    """
    k = density.argmax(-1)
    em = torch.gather(e, 1, k[:, None, None].expand(-1, 1, e.shape[-1]))[:, 0]
    hm = torch.gather(h, 1, k[:, None])[:, 0]
    for _ in range(steps):
        # m ← Σ w K(m, j) x_j / Σ w K(m, j)
        kw = w * torch.exp(-0.5 * ((e - em[:, None, :]) ** 2).sum(-1))
        kw = kw / kw.sum(-1, keepdim=True)
        em = (kw[:, :, None] * e).transpose(1, 2).sum(-1)
        # the heading: the kernel's circular weighted mean
        hm = torch.atan2((kw * torch.sin(h)).sum(-1), (kw * torch.cos(h)).sum(-1))
    return em, hm


def cloud_modes(x: torch.Tensor, heading: torch.Tensor, log_weights: torch.Tensor, scale: torch.Tensor,
                settings: ModeSettings = ModeSettings()) -> CloudModes:
    """The dominant mode and the strongest other mode of weighted particle clouds.

    Args:
        x: the particles' base coordinates.
        heading: their headings, radians.
        log_weights: normalised log-weights.
        scale: σ, each dimension's scale, per sequence (or one (p,) for all).
        settings: bandwidths, basin and mean-shift steps.

    Shapes:
        x: (B, N, p), heading: (B, N), log_weights: (B, N), scale: (B, p) or (p,) → CloudModes of B.

    Raises:
        ShapeError: mismatched shapes.
    """
    check_tensor(x, "x", min_ndim=3)
    B, N, p = x.shape
    check_tensor(heading, "heading", shape=(B, N))
    check_tensor(log_weights, "log_weights", shape=(B, N))
    if scale.shape not in ((p,), (B, p)):
        raise ShapeError(f"scale must be ({p},) or ({B}, {p}), got {tuple(scale.shape)}")
    scale = scale.to(x).expand(B, p)
    basin2 = settings.basin ** 2
    with torch.no_grad():
        w = torch.softmax(log_weights, -1)
        sb = scale * settings.bandwidth
        e = _embed(x / sb[:, None, :], heading, settings.heading_bandwidth)
        em, hm = _mode(e, heading, w, _density(e, w, torch.ones_like(w, dtype=torch.bool), settings.seeds),
                       settings.steps)
        inside = ((e - em[:, None, :]) ** 2).sum(-1) <= basin2
        w_in = (w * inside).sum(-1)
        rest = ~inside & (w > 0)
        has = rest.any(-1)
        # the other mode: the same search over the particles outside the first basin
        wr = w * rest
        wr = wr / torch.where(has, wr.sum(-1), torch.ones_like(w_in))[:, None]
        dens = _density(e, wr, rest, settings.seeds)
        ea, ha = _mode(e, heading, torch.where(has[:, None], wr, w), dens, settings.steps)
        x1, h1, w1 = em[:, :p] * sb, wrap_angle(hm), w_in
        x2 = torch.where(has[:, None], ea[:, :p] * sb, torch.full_like(x1, math.nan))
        h2 = torch.where(has, wrap_angle(ha), torch.full_like(h1, math.nan))
        w2 = torch.where(has, 1 - w_in, torch.zeros_like(w_in))
        # the dominant mode is the heavier of the two
        swap = has & (w2 > w1)
        out = {"x": torch.where(swap[:, None], x2, x1), "heading": torch.where(swap, h2, h1),
               "weight": torch.where(swap, w2, w1), "alt_x": torch.where(swap[:, None], x1, x2),
               "alt_heading": torch.where(swap, h1, h2), "alt_weight": torch.where(swap, w1, w2)}
    return CloudModes(**out)
