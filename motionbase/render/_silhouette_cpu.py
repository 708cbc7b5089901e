"""Compiled CPU kernels of the bounded convolution field (:func:`motionbase.render.silhouette.render_silhouette`
with a ``cutoff``), forward and backward.

The torch path (``silhouette._bounded_field``) repeats every segment's constants once per pixel of
its box, evaluates the closed form (or the Taylor branch of short segments) on those pairs and sums
them into the image with ``index_add``; under autograd every one of those pair-sized tensors is
kept and walked back. Here each particle's image is summed in one pass over its segments' boxes
(in float64, in parallel over particles), and the backward pass is the analytic derivative of each
pair's term with respect to the segment's constants, weighted by the image's gradient at the pixel
and summed per segment: no pair-sized temporaries at all.

The terms are those of ``silhouette._segment_terms``, in this order: ``cx, cy, kx, ky, β/2, K`` (the
closed form ``F_s = K · exp(−ĥ²) · (erfc(|m| − β/2) − erfc(|m| + β/2))``, with
``m = (u − c)·k``, ``ĥ = (u − c)·k⊥``, ``k = e / (√2σ)``) and ``dx, dy, 1/(2σ²), β², w`` (the Taylor
branch ``F_s = w E P`` of :func:`silhouette._field_short`). A long segment's gradient reaches only its
closed-form terms, a short one's only its Taylor terms, as in the torch path (where the other
branch's values are overwritten). A box's corner pixels farther than ``cutoff · σ`` from the
segment itself are left out as well (``ĥ² + max(|m| − β/2, 0)² > cutoff²/2``, or ``|u − c|²/2σ²``
beyond it for a short segment): the same distance the box's edge is drawn at, so the field keeps
the error bound of :func:`~motionbase.render.silhouette.cutoff_error_bound`. Otherwise the field
agrees with the torch path to rounding (it sums in float64; the tests compare the two, and the
gradients with a float64 gradcheck).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from motionbase._numba import AVAILABLE, numba  # the torch path remains where numba cannot be imported

__all__ = ["AVAILABLE", "TERMS", "bounded_field_cpu", "warm_up"]

#: The per-segment terms the kernels read, in their column order.
TERMS = ("cx", "cy", "kx", "ky", "half_beta", "coef", "dx", "dy", "inv_2sigma2", "beta2", "weight")

if AVAILABLE:
    _njit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _pjit = numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")

    @_njit
    def _box_inside(boxes, n, s, h, w):  # pragma: no cover - compiled
        """Whether segment s of particle n has a non-empty box inside the (h, w) image."""
        x0, y0, bw, bh = boxes[n, s, 0], boxes[n, s, 1], boxes[n, s, 2], boxes[n, s, 3]
        return bw > 0 and bh > 0 and x0 >= 0 and y0 >= 0 and x0 + bw <= w and y0 + bh <= h

    @_njit
    def _taylor_p(q2, b2):  # pragma: no cover - compiled
        """P = 1 + (4q² − 2β²)/24 + (16q⁴ − 48q²β² + 12β⁴)/1920 (silhouette._field_short)."""
        return 1.0 + (4.0 * q2 - 2.0 * b2) / 24.0 + (16.0 * q2 * q2 - 48.0 * q2 * b2 + 12.0 * b2 * b2) / 1920.0

    @_pjit
    def _field_kernel(terms, short, boxes, h, w, lim, out):  # pragma: no cover - compiled
        """out[n, y·W + x] = Σ_s F_s(x, y) over the pixels of each segment's box within ``lim`` (float64)."""
        n_count, s_count = short.shape
        for n in numba.prange(n_count):
            for s in range(s_count):
                if not _box_inside(boxes, n, s, h, w):
                    continue  # empty, or not inside the image: never written out of bounds
                x0, y0, bw, bh = boxes[n, s, 0], boxes[n, s, 1], boxes[n, s, 2], boxes[n, s, 3]
                t = terms[n, s]
                cx, cy = t[0], t[1]
                for r in range(bh):
                    py = y0 + r
                    vy = py - cy
                    row = py * w
                    for c in range(bw):
                        px = x0 + c
                        vx = px - cx
                        if short[n, s]:
                            # F_s = w E P (silhouette._field_short)
                            i2 = t[8]
                            r2 = (vx * vx + vy * vy) * i2
                            if r2 > lim:  # farther than cutoff · σ from the (point-like) segment
                                continue
                            e_ = math.exp(-r2)
                            q = (vx * t[6] + vy * t[7]) * i2
                            f = t[10] * e_ * _taylor_p(q * q, t[9])
                        else:
                            # F_s = K exp(−ĥ²) (erfc(|m| − β/2) − erfc(|m| + β/2))
                            m = vx * t[2] + vy * t[3]
                            hh = vy * t[2] - vx * t[3]
                            am = abs(m)
                            over = max(am - t[4], 0.0)
                            if hh * hh + over * over > lim:  # |u − segment|² / 2σ² beyond cutoff² / 2
                                continue
                            f = t[5] * math.exp(-hh * hh) * (math.erfc(am - t[4]) - math.erfc(am + t[4]))
                        out[n, row + px] += f

    @_pjit
    def _field_grad_kernel(terms, short, boxes, h, w, lim, gout, gterms):  # pragma: no cover - compiled
        """gterms[n, s, j] = Σ over the segment's pixels of ∂F_s/∂term_j · gout (float64)."""
        n_count, s_count = short.shape
        c2 = 2.0 / math.sqrt(math.pi)
        for n in numba.prange(n_count):
            for s in range(s_count):
                if not _box_inside(boxes, n, s, h, w):
                    continue  # empty, or not inside the image: never written out of bounds
                x0, y0, bw, bh = boxes[n, s, 0], boxes[n, s, 1], boxes[n, s, 2], boxes[n, s, 3]
                t = terms[n, s]
                cx, cy = t[0], t[1]
                g_cx = g_cy = g_kx = g_ky = g_hb = g_k = 0.0
                g_dx = g_dy = g_i2 = g_b2 = g_w = 0.0
                is_short = short[n, s]
                for r in range(bh):
                    py = y0 + r
                    vy = py - cy
                    row = py * w
                    for c in range(bw):
                        px = x0 + c
                        g = gout[n, row + px]
                        if g == 0.0:
                            continue
                        vx = px - cx
                        if is_short:
                            i2, dx, dy, b2, wt = t[8], t[6], t[7], t[9], t[10]
                            r2 = vx * vx + vy * vy
                            if r2 * i2 > lim:
                                continue
                            e_ = math.exp(-r2 * i2)
                            dot = vx * dx + vy * dy
                            q = dot * i2
                            q2 = q * q
                            p = _taylor_p(q2, b2)
                            # ∂P/∂q = q/3 + q³/30 − q β²/20 ;  ∂P/∂β² = −1/12 − q²/40 + β²/80
                            pq = q / 3.0 + q2 * q / 30.0 - q * b2 / 20.0
                            pb = -1.0 / 12.0 - q2 / 40.0 + b2 / 80.0
                            we = wt * e_ * g
                            # F = w E P, E = exp(−|v|² i₂), q = (v·d) i₂, v = u − c
                            g_cx += we * (2.0 * vx * i2 * p - pq * dx * i2)
                            g_cy += we * (2.0 * vy * i2 * p - pq * dy * i2)
                            g_dx += we * pq * vx * i2
                            g_dy += we * pq * vy * i2
                            g_i2 += we * (-r2 * p + pq * dot)
                            g_b2 += we * pb
                            g_w += e_ * p * g
                        else:
                            kx, ky, hb, k = t[2], t[3], t[4], t[5]
                            m = vx * kx + vy * ky
                            hh = vy * kx - vx * ky
                            am = abs(m)
                            lo, hi = am - hb, am + hb
                            over = max(lo, 0.0)
                            if hh * hh + over * over > lim:
                                continue
                            ex = math.exp(-hh * hh)
                            dd = math.erfc(lo) - math.erfc(hi)
                            e_lo, e_hi = math.exp(-lo * lo), math.exp(-hi * hi)
                            kg = k * ex * g
                            # ∂F/∂m = K e^{−ĥ²} sign(m) · −(2/√π)(e^{−(|m|−β/2)²} − e^{−(|m|+β/2)²})
                            sgn = 1.0 if m > 0 else (-1.0 if m < 0 else 0.0)
                            fm = -kg * sgn * c2 * (e_lo - e_hi)
                            # ∂F/∂ĥ = −2 ĥ F
                            fh = -2.0 * hh * kg * dd
                            # m = v·k, ĥ = v_y k_x − v_x k_y, v = u − c
                            g_cx += -fm * kx + fh * ky
                            g_cy += -fm * ky - fh * kx
                            g_kx += fm * vx + fh * vy
                            g_ky += fm * vy - fh * vx
                            # ∂F/∂(β/2) = K e^{−ĥ²} (2/√π)(e^{−(|m|−β/2)²} + e^{−(|m|+β/2)²})
                            g_hb += kg * c2 * (e_lo + e_hi)
                            g_k += ex * dd * g
                gt = gterms[n, s]
                gt[0], gt[1], gt[2], gt[3], gt[4], gt[5] = g_cx, g_cy, g_kx, g_ky, g_hb, g_k
                gt[6], gt[7], gt[8], gt[9], gt[10] = g_dx, g_dy, g_i2, g_b2, g_w


class _BoundedField(torch.autograd.Function):
    """Terms (N, S, 11) → field (N, H, W), with the analytic backward of :func:`_field_grad_kernel`."""

    @staticmethod
    def forward(ctx, terms: torch.Tensor, short: torch.Tensor, boxes: torch.Tensor, h: int, w: int,
                cutoff: float) -> torch.Tensor:
        n = terms.shape[0]
        t64 = terms.detach().to(torch.float64).contiguous().numpy()
        sh, bx = short.contiguous().numpy(), boxes.contiguous().numpy()
        out = np.zeros((n, h * w), dtype=np.float64)
        lim = 0.5 * cutoff * cutoff
        if n:
            _field_kernel(t64, sh, bx, h, w, lim, out)
        ctx.save_for_backward(terms, short, boxes)
        ctx.size, ctx.lim = (h, w), lim
        return torch.from_numpy(out).to(terms.dtype).reshape(n, h, w)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        terms, short, boxes = ctx.saved_tensors
        h, w = ctx.size
        n = terms.shape[0]
        g = grad.detach().to(torch.float64).reshape(n, h * w).contiguous().numpy()
        out = np.zeros(tuple(terms.shape), dtype=np.float64)
        if n:
            _field_grad_kernel(terms.detach().to(torch.float64).contiguous().numpy(), short.contiguous().numpy(),
                               boxes.contiguous().numpy(), h, w, ctx.lim, g, out)
        return torch.from_numpy(out).to(terms.dtype), None, None, None, None, None


def bounded_field_cpu(terms: torch.Tensor, short: torch.Tensor, boxes: torch.Tensor, h: int, w: int,
                      cutoff: float) -> torch.Tensor:
    """The field of every particle's segments summed over their boxes, differentiable in ``terms``;
    a box's pixels farther than ``cutoff · σ`` from the segment itself are left out too.

    Shapes:
        terms: (N, S, 11) in the order of :data:`TERMS`; short: (N, S) bool; boxes: (N, S, 4) int64
        ``(x0, y0, width, height)`` of each segment's pixel box → (N, H, W) in the terms' dtype.
    """
    return _BoundedField.apply(terms, short, boxes, int(h), int(w), float(cutoff))


def warm_up() -> None:
    """Build (or load from numba's disk cache) both kernels on a one-segment scene, so that their
    first compilation (seconds, once per install) is not paid inside a timed fit."""
    if not AVAILABLE:
        return
    terms = torch.zeros(1, 1, len(TERMS), dtype=torch.float64, requires_grad=True)
    boxes = torch.tensor([[[0, 0, 2, 2]]], dtype=torch.int64)
    bounded_field_cpu(terms, torch.zeros(1, 1, dtype=torch.bool), boxes, 2, 2, 1.0).sum().backward()
