"""A compiled CPU kernel for the hard shape-context histograms of :func:`~motionbase.match.shape_context.shape_context`.

Per point set (in parallel over sets with numba): the pairwise distances ``d_ij = |p_j − p_i|``
(as ``torch.linalg.vector_norm`` computes them, ``sqrt(fma(dy, dy, dx·dx))``), their mean ``α``
over the valid pairs (summed in float64, then rounded: torch sums in the dtype), the radial bin of
``d_ij / α`` against the same edges, the angular bin and the normalised counts — without the
(..., r, r, 2) and (..., r, r) temporaries of the torch path.

Angular bin without ``atan2`` for nearly every pair: the torch path computes
``floor(remainder(atan2(dy, dx), 2π) · n/(2π))``, whose value is the mathematically exact bin
whenever ``y = θ n / (2π)`` is farther than a few float ulps from an integer. The kernel evaluates
``y`` with a polynomial arctangent (error below :data:`ATAN_MAX_ERROR` radians) and takes its floor
when ``y`` is more than :data:`BIN_GUARD` from an integer; otherwise (directions within about 1e-3 of
a bin boundary, axis-aligned and coincident pairs) it repeats the torch formula in the dtype with
libm's ``atan2``. The pair ``(j, i)`` is the same vector negated, ``y + n/2 (mod n)``, so every
unordered pair is binned once for both of its points.

Results equal the torch path's except where the two disagree in the last ulp: ``α`` (summation
order) and libm's vs torch's ``atan2`` in the guard band can move a pair whose ``d/α`` lies within
an ulp of a radial edge, or whose direction lies within an ulp of an angular edge, to the
neighbouring bin (rare in float32, not seen in float64).
"""
from __future__ import annotations

import math

import numpy as np
import torch

try:  # numba is a declared dependency; the torch path remains if it cannot be imported
    import numba
    from llvmlite import ir
    from numba.core import types as nb_types
    from numba.extending import intrinsic

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "ATAN_MAX_ERROR", "BIN_GUARD", "shape_context_cpu"]

#: Largest error (radians) of the polynomial arctangent on [0, 1] (measured in the tests).
ATAN_MAX_ERROR = 2e-5
#: A pair whose angular coordinate ``θ n/(2π)`` lies within this of an integer is binned with atan2.
BIN_GUARD = 1e-3
#: Coefficients of atan(t) ≈ t (c0 + c1 t² + … + c5 t¹⁰) on [0, 1] (minimax, odd polynomial).
_ATAN_COEFFS = (0.99997726, -0.33262347, 0.19354346, -0.11643287, 0.05265332, -0.01172120)

if AVAILABLE:
    # IEEE division (no ZeroDivisionError checks) and no reassociation: the arithmetic of the torch path
    _njit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _pjit = numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")

    @intrinsic
    def _fma(typingctx, x, y, z):  # pragma: no cover - compiled
        """x·y + z with a single rounding (LLVM's llvm.fma)."""
        if not (isinstance(x, nb_types.Float) and x == y and y == z):
            return None

        def codegen(context, builder, signature, args):
            ty = args[0].type
            fn = builder.module.declare_intrinsic("llvm.fma", [ty], ir.FunctionType(ty, [ty, ty, ty]))
            return builder.call(fn, args)

        return x(x, y, z), codegen

    _C0, _C1, _C2, _C3, _C4, _C5 = _ATAN_COEFFS
    _HALF_PI, _PI, _TWO_PI = 0.5 * math.pi, math.pi, 2.0 * math.pi

    @_njit
    def _angle_coord(dx, dy, n_ang):  # pragma: no cover - compiled
        """Approximate θ n/(2π) in [0, n) of the direction (dx, dy), in float64."""
        ax, ay = abs(dx), abs(dy)
        big, small = max(ax, ay), min(ax, ay)
        t = small / big
        t2 = t * t
        # atan(t) ≈ t (c0 + c1 t² + … + c5 t¹⁰)
        a = t * (_C0 + t2 * (_C1 + t2 * (_C2 + t2 * (_C3 + t2 * (_C4 + t2 * _C5)))))
        if ay > ax:
            a = _HALF_PI - a
        if dx < 0:
            a = _PI - a
        if dy < 0:
            a = _TWO_PI - a
        return a * (n_ang / _TWO_PI)

    @_njit
    def _exact_angle_bin(dx, dy, two_pi, scale, n_ang):  # pragma: no cover - compiled
        """The torch formula floor(remainder(atan2(dy, dx), 2π) · n/(2π)) in the dtype, clamped."""
        theta = math.atan2(dy, dx)
        # remainder(θ, 2π): fmod(θ, 2π) = θ for |θ| ≤ π, plus 2π when negative
        if theta < 0:
            theta = theta + two_pi
        k = math.floor(theta * scale)
        return min(max(k, 0), n_ang - 1)

    @_njit
    def _guarded_bin(y, dx, dy, two_pi, scale, n_ang):  # pragma: no cover - compiled
        k = math.floor(y)
        frac = y - k
        if frac < BIN_GUARD or frac > 1.0 - BIN_GUARD:
            return _exact_angle_bin(dx, dy, two_pi, scale, n_ang)
        return min(max(k, 0), n_ang - 1)

    @_njit
    def _histograms_one(b, pts, mask, edges, consts, n_ang, out):  # pragma: no cover - compiled
        """Normalised histograms of point set b (written to out[b])."""
        r = pts.shape[1]
        n_rad = edges.shape[0]
        n_bins = out.shape[2]
        two_pi, scale, tiny = consts[0], consts[1], consts[2]
        half_turn = n_ang / 2.0
        px = np.empty(r, dtype=pts.dtype)
        py = np.empty(r, dtype=pts.dtype)
        dist = np.empty((r, r), dtype=pts.dtype)
        ybuf = np.empty(r, dtype=np.float64)
        for i in range(r):
            px[i], py[i] = pts[b, i, 0], pts[b, i, 1]
        total = 0.0
        n_pairs = 0
        for i in range(r):
            if not mask[b, i]:
                continue
            xi, yi = px[i], py[i]
            row = dist[i]
            for j in range(i + 1, r):
                dx, dy = px[j] - xi, py[j] - yi
                row[j] = math.sqrt(_fma(dy, dy, dx * dx))
            for j in range(i + 1, r):
                if mask[b, j]:
                    total += row[j]
                    n_pairs += 1
        for i in range(r):
            for k in range(n_bins):
                out[b, i, k] = 0.0
        if n_pairs == 0:
            return
        buf = np.empty(2, dtype=pts.dtype)  # the sum and the pair count, rounded to the dtype
        buf[0] = 2.0 * total
        buf[1] = 2 * n_pairs
        alpha = buf[0] / buf[1]
        if alpha < tiny:
            alpha = tiny
        for i in range(r):
            if not mask[b, i]:
                continue
            xi, yi = px[i], py[i]
            for j in range(i + 1, r):  # vectorised: approximate angular coordinates
                ybuf[j] = _angle_coord(np.float64(px[j] - xi), np.float64(py[j] - yi), n_ang)
            row = dist[i]
            for j in range(i + 1, r):
                if not mask[b, j]:
                    continue
                v = row[j] / alpha
                # radial bin: number of edges e_m ≤ d / α (n_rad = beyond r_outer, dropped)
                rad = 0
                for e in range(n_rad):
                    rad += edges[e] <= v
                if rad >= n_rad:
                    continue
                # p_j − p_i and p_i − p_j as torch forms them (the signs of zeros matter to atan2)
                dx, dy = px[j] - xi, py[j] - yi
                rx, ry = xi - px[j], yi - py[j]
                y = ybuf[j]
                if dx == 0 and dy == 0:
                    a_ij = _exact_angle_bin(dx, dy, two_pi, scale, n_ang)
                    a_ji = _exact_angle_bin(rx, ry, two_pi, scale, n_ang)
                else:
                    a_ij = _guarded_bin(y, dx, dy, two_pi, scale, n_ang)
                    # the opposite direction: θ + π, i.e. y + n/2 (mod n)
                    y2 = y + half_turn
                    if y2 >= n_ang:
                        y2 -= n_ang
                    a_ji = _guarded_bin(y2, rx, ry, two_pi, scale, n_ang)
                out[b, i, rad * n_ang + a_ij] += 1.0
                out[b, j, rad * n_ang + a_ji] += 1.0
        # SC_j = h_j / Σ_k h_j[k]   (empty histograms stay zero)
        for i in range(r):
            s = out[b, i, 0] - out[b, i, 0]
            for k in range(n_bins):
                s += out[b, i, k]
            if s > 0:
                for k in range(n_bins):
                    out[b, i, k] = out[b, i, k] / s

    @_pjit
    def _kernel(pts, mask, edges, consts, n_ang, out):  # pragma: no cover - compiled
        for b in numba.prange(pts.shape[0]):
            _histograms_one(b, pts, mask, edges, consts, n_ang, out)


def shape_context_cpu(points: torch.Tensor, mask: torch.Tensor, edges: torch.Tensor, n_angular: int) -> torch.Tensor:
    """Hard shape contexts of point sets with the compiled kernel.

    Shapes:
        points: (B, r, 2) float32/float64; mask: (B, r) bool; edges: (n_radial,) in the dtype of
        points → (B, r, n_radial · n_angular).
    """
    pn = points.detach().contiguous().numpy()
    dt = pn.dtype
    consts = np.array([2.0 * math.pi, n_angular / (2.0 * math.pi), np.finfo(dt).tiny], dtype=dt)
    out = np.empty(pn.shape[:2] + (edges.shape[0] * n_angular,), dtype=dt)
    _kernel(pn, mask.contiguous().numpy(), edges.contiguous().numpy(), consts, n_angular, out)
    return torch.from_numpy(out)
