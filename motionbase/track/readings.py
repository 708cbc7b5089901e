"""The silhouette's two readings decided over the whole sequence: a Viterbi path through each
frame's estimate and its other reading under the learnt dynamics.

On each frame the tracker keeps two readings of the silhouette (:meth:`Tracker.readings_of`):
the estimate ``a_t`` and the other ``b_t``, with the estimate's probability ``π_t`` from the
silhouette and the cloud. Frame by frame the heavier wins; over the whole sequence the path
``c_t ∈ {a, b}`` is the one the AR(2) dynamics and the readings' probabilities make most probable:

    log P(c) = Σ_t log π_t(c_t) + Σ_t log N(x_{c_t} ; M1 x_{c_{t−1}} + M2 x_{c_{t−2}}, (κ L)(κ L)ᵀ)
               − Σ_t ½ (wrap(h_{c_t} − h_{c_{t−1}}) / (κ σ_h))²

so a reading that is lighter on a few frames but continues the motion (a swing that goes on,
where the heavier one reverses) is taken there. ``L`` is the dynamics' noise factor, ``σ_h`` the
heading's random walk and ``κ`` widens both (the estimates are noisier than one frame's process
noise). Frames without another reading (blank frames, (re)starts) keep the estimate; each segment
between (re)initialisations is decoded on its own (second-order Viterbi over the pairs
``(c_{t−1}, c_t)``, 4 states, exact).
"""
from __future__ import annotations

import math
from typing import Sequence

import torch

from motionbase._validation import check_tensor
from motionbase.body.pose import wrap_angle
from motionbase.errors import ConfigError, ShapeError
from motionbase.space.dynamics import noise_log_density

__all__ = ["decode_readings", "path_log_probability", "DEFAULT_DECODE_WIDTH"]

#: ``κ``: the width of the dynamics' and the heading's terms, in units of their noise.
DEFAULT_DECODE_WIDTH = 2.0
#: The probability floor of a reading (a frame's π of 0 or 1 must not forbid a path outright).
PROB_FLOOR = 1e-6


def _terms(x: torch.Tensor, h: torch.Tensor, prob: torch.Tensor, M1, M2, L, heading_noise: float, width: float):
    """Per-frame emission (T, 2), first-order heading terms (T−1, 2, 2) and second-order AR(2)
    terms (T−2, 2, 2, 2) ``[c_{t−2}, c_{t−1}, c_t]`` of one segment."""
    T = x.shape[0]
    p = prob.clamp(PROB_FLOOR, 1 - PROB_FLOOR)
    emit = torch.stack([torch.log(p), torch.log1p(-p)], -1)  # (T, 2)
    emit = torch.where(torch.isfinite(x).all(-1), emit, torch.full_like(emit, -math.inf))
    emit[:, 0] = torch.where(torch.isfinite(emit[:, 0]), emit[:, 0], torch.zeros_like(emit[:, 0]))
    xs = torch.nan_to_num(x)
    Lw = L * width
    if T >= 2:
        dh = wrap_angle(h[1:, None, :] - h[:-1, :, None])  # (T−1, prev, cur)
        head = -0.5 * (torch.nan_to_num(dh) / (width * heading_noise)) ** 2 if heading_noise > 0 else torch.zeros_like(dh)
    else:
        head = x.new_zeros(0, 2, 2)
    if T >= 3:
        # mean[t, i, j] = M1 x_{t−1, j} + M2 x_{t−2, i}
        mean = (xs[1:-1] @ M1.T)[:, None, :, :] + (xs[:-2] @ M2.T)[:, :, None, :]  # (T−2, i, j, p)
        diff = xs[2:, None, None, :, :] - mean[:, :, :, None, :]  # (T−2, i, j, k, p)
        ar = noise_log_density(diff, Lw)  # (T−2, i, j, k)
    else:
        ar = x.new_zeros(0, 2, 2, 2)
    return emit, head, ar


def _check(base, heading, alt_base, alt_heading, prob):
    check_tensor(base, "base", min_ndim=2)
    T, p = base.shape
    check_tensor(heading, "heading", shape=(T,))
    check_tensor(alt_base, "alt_base", shape=(T, p))
    check_tensor(alt_heading, "alt_heading", shape=(T,))
    check_tensor(prob, "prob", shape=(T,))
    return T, p


def _stack(base, heading, alt_base, alt_heading, prob):
    x = torch.stack([base, alt_base], 1).to(torch.float64)  # (T, 2, p)
    h = torch.stack([heading, alt_heading], 1).to(torch.float64)
    pr = torch.where(torch.isfinite(prob), prob.to(torch.float64), torch.ones_like(prob, dtype=torch.float64))
    return x, h, pr


def decode_readings(base: torch.Tensor, heading: torch.Tensor, alt_base: torch.Tensor, alt_heading: torch.Tensor,
                    prob: torch.Tensor, M1: torch.Tensor, M2: torch.Tensor, noise_tril: torch.Tensor,
                    heading_noise: float, spans: Sequence[tuple[int, int]] | None = None,
                    width: float = DEFAULT_DECODE_WIDTH) -> torch.Tensor:
    """Which frames take the other reading on the most probable path (module docstring).

    Args:
        base, heading: each frame's estimate.
        alt_base, alt_heading: its other reading (NaN where there is none).
        prob: the estimate's probability against it (NaN where none was weighed: treated as 1).
        M1, M2, noise_tril: the AR(2) dynamics and the Cholesky factor of their noise.
        heading_noise: the heading's random walk per frame, radians (0: no heading term).
        spans: ``[start, stop)`` segments decoded on their own (default the whole sequence).
        width: ``κ`` (> 0).

    Shapes:
        base, alt_base: (T, p); heading, alt_heading, prob: (T,); M1, M2, noise_tril: (p, p) → (T,) bool.

    Raises:
        ShapeError: inconsistent shapes. ConfigError: a width that is not > 0.
    """
    T, p = _check(base, heading, alt_base, alt_heading, prob)
    if isinstance(width, bool) or not isinstance(width, (int, float)) or not 0 < width < math.inf:
        raise ConfigError(f"width must be a positive finite number, got {width!r}")
    for n, m in (("M1", M1), ("M2", M2), ("noise_tril", noise_tril)):
        check_tensor(m, n, shape=(p, p))
    M1, M2, L = (m.detach().to(torch.float64).cpu() for m in (M1, M2, noise_tril))
    x, h, pr = _stack(base.detach().cpu(), heading.detach().cpu(), alt_base.detach().cpu(), alt_heading.detach().cpu(),
                      prob.detach().cpu())
    out = torch.zeros(T, dtype=torch.bool)
    for a, b in (spans if spans is not None else [(0, T)]):
        if not 0 <= a < b <= T:
            raise ShapeError(f"span [{a}, {b}) is not inside the {T} frames")
        out[a:b] = _viterbi(*_terms(x[a:b], h[a:b], pr[a:b], M1, M2, L, heading_noise, width))
    return out


def _viterbi(emit: torch.Tensor, head: torch.Tensor, ar: torch.Tensor) -> torch.Tensor:
    """The best path of one segment. Shapes: emit (T, 2), head (T−1, 2, 2), ar (T−2, 2, 2, 2) → (T,) bool."""
    T = emit.shape[0]
    if T == 1:
        return emit[0].argmax()[None].bool()
    # S[i, j]: the best log-probability of a path ending (c_{t−1}, c_t) = (i, j)
    S = emit[0][:, None] + emit[1][None, :] + head[0]
    back = []
    for t in range(2, T):
        tot = S[:, :, None] + ar[t - 2] + head[t - 1][None, :, :] + emit[t][None, None, :]  # (i, j, k)
        back.append(tot.argmax(0))
        S = tot.max(0).values
    j, k = divmod(int(S.argmax()), 2)
    path = [k, j]
    for t in range(T - 3, -1, -1):
        path.append(int(back[t][path[-1], path[-2]]))
    return torch.tensor(path[::-1], dtype=torch.bool)


def path_log_probability(choice: torch.Tensor, base, heading, alt_base, alt_heading, prob, M1, M2, noise_tril,
                         heading_noise: float, width: float = DEFAULT_DECODE_WIDTH) -> float:
    """``log P(c)`` of the module docstring for one path over the whole sequence (the decoder's
    objective, for checking it).

    Shapes:
        choice: (T,) bool, the rest as :func:`decode_readings` → float.
    """
    T, p = _check(base, heading, alt_base, alt_heading, prob)
    check_tensor(choice, "choice", shape=(T,))
    M1, M2, L = (m.detach().to(torch.float64).cpu() for m in (M1, M2, noise_tril))
    emit, head, ar = _terms(*_stack(base, heading, alt_base, alt_heading, prob), M1, M2, L, heading_noise, width)
    c = choice.long().tolist()
    total = sum(float(emit[t, c[t]]) for t in range(T))
    total += sum(float(head[t - 1, c[t - 1], c[t]]) for t in range(1, T))
    total += sum(float(ar[t - 2, c[t - 2], c[t - 1], c[t]]) for t in range(2, T))
    return total
