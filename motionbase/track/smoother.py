"""Offline smoothing of a tracked sequence: forward filtering, backward simulation (FFBSi).

The tracker is a filter: frame ``t`` is answered from frames ``0 … t``. A file is known in full, so
each frame can also hear the frames after it. Forward filtering, backward simulation (Godsill,
Doucet & West 2004, "Monte Carlo smoothing for nonlinear time series") draws whole trajectories
from the smoothing distribution out of the filter's own particle clouds: a draw starts from the last
frame's weighted particles and walks back, picking at frame ``t`` one of that frame's particles with
probability proportional to its filtering weight times the density of the draw's future under the
dynamics.

The state is second order. A particle of frame ``t`` is the pair ``(x_t, x_{t−1})`` with heading
``h_t`` and weight ``w_t`` (after the frame's update, the heading term of the direction of travel
included), and the AR(2) model links ``x_t`` to the next two frames. Given a draw's
``x̃_{t+1}, x̃_{t+2}, h̃_{t+1}``, particle ``i`` of frame ``t`` is picked with probability

    ∝ w_t^i · N(x̃_{t+1}; M1 x_t^i + M2 x_{t−1}^i, L Lᵀ) · N(x̃_{t+2}; M1' x̃_{t+1} + M2' x_t^i, L Lᵀ)
            · N(wrap(h̃_{t+1} − h_t^i); 0, σ_h²)

with ``M = [M1 M2]`` the matrices the filter predicted frame ``t+1`` with (``M'`` those of frame
``t+2``; they differ when RLS corrected them), ``L`` the filter's noise factor and ``σ_h`` its heading
noise; the second density is left out at the segment's last two frames. This is the exact backward
kernel of the second-order chain (the pair's ``x_{t−1}`` is drawn and dropped: the next step back
picks its own pair).

A re-initialisation starts the filter afresh, with no transition from the frame before, so the
sequence is smoothed in segments between re-initialisations. Draws are batched (``(D, N)`` weights
per frame) and processed ``draw_chunk`` at a time, so memory is ``O(T · N · p)`` for the clouds and
``O(draw_chunk · N)`` for the kernel.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError
from motionbase.space.dynamics import noise_log_density
from motionbase.track.particle_filter import wrap_angle
from motionbase.track.resampling import normalise_log_weights

__all__ = ["ParticleCloud", "SmootherSettings", "SmoothedDraws", "backward_simulate", "segments"]


@dataclass(frozen=True)
class ParticleCloud:
    """The filter's particles after one frame's update.

    Attributes:
        x: ``x_t`` of every particle. x_prev: ``x_{t−1}``. heading: ``h_t`` (radians).
        log_weights: normalised log-weights.
        M: ``[M1 M2]``, the matrices the filter predicts the next frame with.

    Shapes:
        x, x_prev: (N, p); heading, log_weights: (N,); M: (p, 2p).
    """

    x: torch.Tensor
    x_prev: torch.Tensor
    heading: torch.Tensor
    log_weights: torch.Tensor
    M: torch.Tensor

    @classmethod
    def from_state(cls, state, index: int = 0) -> "ParticleCloud":
        """Sequence ``index`` of a :class:`~motionbase.track.particle_filter.FilterState`."""
        return cls(x=state.x_prev[index].detach(), x_prev=state.x_prev2[index].detach(),
                   heading=state.heading[index].detach(), log_weights=state.log_weights[index].detach(),
                   M=state.M[index].detach())


@dataclass(frozen=True)
class SmootherSettings:
    """Settings of :func:`backward_simulate`.

    Attributes:
        n_draws: D, trajectories drawn from the smoothing distribution.
        draw_chunk: draws processed together (bounds the ``(draw_chunk, N)`` kernel's memory).
    """

    n_draws: int = 64
    draw_chunk: int = 64

    def __post_init__(self) -> None:
        for name in ("n_draws", "draw_chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"SmootherSettings.{name} must be an int >= 1, got {v!r}")


@dataclass(frozen=True)
class SmoothedDraws:
    """Trajectories drawn from the smoothing distribution of one segment.

    Shapes:
        x: (D, T, p); heading: (D, T) radians, unwrapped along T.
    """

    x: torch.Tensor
    heading: torch.Tensor

    @property
    def mean(self) -> torch.Tensor:
        """Per-frame mean over the draws (T, p)."""
        return self.x.mean(0)

    @property
    def heading_mean(self) -> torch.Tensor:
        """Per-frame circular mean of the headings (T,)."""
        return torch.atan2(torch.sin(self.heading).mean(0), torch.cos(self.heading).mean(0))


def segments(reinit: Sequence[bool], present: Sequence[bool]) -> list[tuple[int, int]]:
    """``[start, stop)`` frame ranges smoothed on their own: from each initialisation to the next.

    ``present``: frames that have a particle cloud (none before the first initialisation).

    Shapes:
        reinit, present: (T,) → list of (start, stop).
    """
    out, start = [], None
    for t, (r, p) in enumerate(zip(reinit, present)):
        if r or (p and start is None):
            if start is not None:
                out.append((start, t))
            start = t if p else None
        elif not p and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, len(reinit)))
    return out


def backward_simulate(clouds: Sequence[ParticleCloud], noise_tril: torch.Tensor, heading_noise: float,
                      generator: torch.Generator, settings: SmootherSettings = SmootherSettings()) -> SmoothedDraws:
    """Draw trajectories of one filtered segment from its smoothing distribution (module docstring).

    Args:
        clouds: the filter's particles after each frame of the segment (no re-initialisation inside).
        noise_tril: ``L``, the filter's process-noise factor (``s · chol(Q)``).
        heading_noise: ``σ_h``, the filter's heading random walk per frame (radians; > 0).
        generator: the only source of randomness: ``rand(D)`` for the last frame, then ``rand(D)``
            per frame back, per chunk of draws.
        settings: the number of draws and how many are processed together.

    Shapes:
        clouds: T × ParticleCloud with x (N, p); noise_tril: (p, p) → SmoothedDraws x (D, T, p).

    Raises:
        ShapeError: an empty segment or clouds of different sizes. ConfigError: a bad noise.
    """
    T = len(clouds)
    if T == 0:
        raise ShapeError("backward_simulate needs at least one frame's particles")
    N, p = clouds[0].x.shape
    for k, c in enumerate(clouds):
        check_tensor(c.x, f"clouds[{k}].x", shape=(N, p))
        check_tensor(c.x_prev, f"clouds[{k}].x_prev", shape=(N, p))
        check_tensor(c.heading, f"clouds[{k}].heading", shape=(N,))
        check_tensor(c.log_weights, f"clouds[{k}].log_weights", shape=(N,))
        check_tensor(c.M, f"clouds[{k}].M", shape=(p, 2 * p))
    check_tensor(noise_tril, "noise_tril", shape=(p, p))
    if isinstance(heading_noise, bool) or not isinstance(heading_noise, (int, float)) or not heading_noise > 0:
        raise ConfigError(f"heading_noise must be a positive number, got {heading_noise!r}")
    dtype, device = clouds[0].x.dtype, clouds[0].x.device
    L = noise_tril.to(device, dtype)
    D = settings.n_draws
    xs = torch.empty(D, T, p, dtype=dtype, device=device)
    hs = torch.empty(D, T, dtype=dtype, device=device)
    with torch.no_grad():
        for d0 in range(0, D, settings.draw_chunk):
            d = min(settings.draw_chunk, D - d0)
            # frame T−1: the filter's own weights
            idx = _categorical(normalise_log_weights(clouds[-1].log_weights).expand(d, N), generator)
            xs[d0 : d0 + d, -1] = clouds[-1].x[idx]
            hs[d0 : d0 + d, -1] = clouds[-1].heading[idx]
            for t in range(T - 2, -1, -1):
                c, nxt = clouds[t], xs[d0 : d0 + d, t + 1]
                M1, M2 = c.M[:, :p], c.M[:, p:]
                # x_{t+1} ~ N(M1 x_t + M2 x_{t−1}, L Lᵀ) for every (draw, particle)
                mean1 = c.x @ M1.T + c.x_prev @ M2.T  # (N, p)
                lw = c.log_weights[None, :] + noise_log_density(nxt[:, None, :] - mean1[None, :, :], L)
                if t + 2 < T:
                    Mn = clouds[t + 1].M
                    # x_{t+2} ~ N(M1' x̃_{t+1} + M2' x_t, L Lᵀ)
                    mean2 = (nxt @ Mn[:, :p].T)[:, None, :] + (c.x @ Mn[:, p:].T)[None, :, :]
                    lw = lw + noise_log_density(xs[d0 : d0 + d, t + 2][:, None, :] - mean2, L)
                # h_{t+1} = h_t + σ_h η
                dh = wrap_angle(hs[d0 : d0 + d, t + 1][:, None] - c.heading[None, :])
                lw = lw - 0.5 * (dh / heading_noise) ** 2
                idx = _categorical(normalise_log_weights(lw), generator)
                xs[d0 : d0 + d, t] = c.x[idx]
                # keep the drawn heading on the branch of its successor (an unwrapped trajectory)
                h = c.heading[idx]
                hs[d0 : d0 + d, t] = hs[d0 : d0 + d, t + 1] - wrap_angle(hs[d0 : d0 + d, t + 1] - h)
    return SmoothedDraws(x=xs, heading=hs)


def _categorical(log_w: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One index per row of normalised log-weights ``(D, N)`` by the inverse CDF of ``rand(D)``."""
    w = log_w.exp()
    cdf = torch.cumsum(w, -1)
    u = torch.rand(w.shape[0], generator=generator, dtype=torch.float64).to(w.dtype).to(w.device)
    idx = torch.searchsorted(cdf, (u * cdf[:, -1])[:, None], right=True)[:, 0]
    return idx.clamp(max=w.shape[-1] - 1)
