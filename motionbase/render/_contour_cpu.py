"""Compiled CPU kernels of the image-free model contour (:mod:`motionbase.render.contour`).

The same four steps as the torch path — capsule-outline samples, the "outside every other capsule"
keep test, even respacing by kept arc length, Newton steps onto ``F = T`` — fused per particle and
run in parallel over particles with numba, without the (N, S·M, S) and (N, r, S) temporaries. The
keep test runs one segment against the contiguous samples of all lower (then all higher) segments,
a loop LLVM vectorises; the straight capsule sides need no cos/sin.

The kernels repeat the torch path's arithmetic operation by operation, in the input dtype (Python
scalars enter as that dtype, as torch casts them; ``cumsum`` accumulates in float64 like torch's
CPU kernel; ``1/x · s`` where torch evaluates ``s / x`` as a reciprocal times ``s``), so the
samples, the keep mask and the selection agree with it to the last bit except where an elementary
function differs by an ulp (cos, sin, erf, erfc, exp from libm here; SLEEF, torch's own
approximations and a vectorised sqrt that is not always correctly rounded there). The field of the
Newton steps is summed over segments in float64 (torch sums in the dtype). Two shortcuts leave
the rounded result unchanged:

- a segment whose every term at the point is below ``exp(−cutoff)`` times its coefficient is left
  out: ``F_s ≤ 2 K_s exp(−ĥ² − max(|m| − β/2, 0)²)`` for the closed form (and its gradient is
  bounded likewise), ``F_s ≤ w_s exp(−|u − c|²/2σ²)·P`` for the Taylor branch;
- ``erfc(|m| + β/2)`` next to ``erfc(|m| − β/2)`` (and the smaller Gaussian of ∂F/∂s next to the
  larger) is dropped when their ratio is below a quarter ulp, where the difference rounds to the
  larger term anyway (``erfc(x) e^{x²}`` decreases for ``x ≥ 0``, so the ratio is at most
  ``exp(−4|m|β/2)``, or ``exp(−(|m| + β/2)²)`` when ``|m| < β/2``).

In float32 the field's ``erfc`` comes from the exponentials the gradient needs anyway:
``erfc(a) = exp(−a²) · erfcx(a)`` for ``a ≥ 0`` (``2 − erfc(−a)`` below), ``exp(−a²)`` the float32
exponential of ``∂F/∂s`` (corrected in float64 for the rounding of ``a²``) and ``erfcx`` a
piecewise Taylor polynomial in float64 (:data:`ERFCX_TABLE`, relative error below
:data:`ERFCX_MAX_ERROR`); rounded to float32 it is within an ulp of the correctly rounded ``erfc``
(libm's ``erfcf``: three), at a fraction of its cost. float64 keeps libm's ``erfc``.

Used by :func:`motionbase.render.contour.model_contour_points` and
:func:`~motionbase.render.contour.union_outline_samples` for CPU tensors without autograd; the torch
path stays the reference and the differentiable path (the tests compare them).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from motionbase._numba import AVAILABLE, numba  # the torch path remains where numba cannot be imported

__all__ = ["AVAILABLE", "ERFCX_MAX_ERROR", "ERFCX_STEP", "ERFCX_TABLE", "ERFCX_TOP", "FIELD_CUTOFF",
           "FIELD_CUTOFF_F32", "TAIL_CUTOFF", "TAIL_CUTOFF_F32", "erfc_from_exp", "outline_samples_cpu",
           "contour_points_cpu"]

#: Segments whose squared normalised distance ``ĥ² + max(|m| − β/2, 0)²`` (long) or
#: ``|u − c|²/2σ²`` (short) from a point exceeds this are left out of the field at that point:
#: their terms are below ``2 K exp(−40) ≈ 1e-17 K`` (float64).
FIELD_CUTOFF = 40.0
#: The same for float32: ``2 K exp(−24) ≈ 8e-11 K``, far below the float32 rounding of F ≈ T.
FIELD_CUTOFF_F32 = 24.0
#: ``erfc(|m| + β/2)`` is dropped next to ``erfc(|m| − β/2)`` (and likewise the smaller Gaussian of
#: ∂F/∂s) when the log of their ratio is below −TAIL: ``exp(−38.5) < 2⁻⁵⁵``, so the difference
#: rounds to the larger term exactly as the full expression does (float64).
TAIL_CUTOFF = 38.5
#: The same for float32: ``exp(−18.5) < 2⁻²⁶``.
TAIL_CUTOFF_F32 = 18.5

#: Width of the intervals of :data:`ERFCX_TABLE` on ``[0, ERFCX_TOP)``.
ERFCX_STEP = 0.125
#: Arguments at and above this have ``erfc`` below float32's smallest number (``erfcf`` is 0 from
#: 10.06 on): the float32 field takes 0 there.
ERFCX_TOP = 10.5
#: Degree of the Taylor polynomial of each interval (the kernel's Horner scheme is unrolled for it).
_ERFCX_DEGREE = 6
#: Largest relative error of the polynomials against ``erfcx`` (measured in the tests: 2.8e-10).
ERFCX_MAX_ERROR = 1e-9


def _erfcx_table(step: float = ERFCX_STEP, top: float = ERFCX_TOP, degree: int = _ERFCX_DEGREE) -> np.ndarray:
    """Taylor coefficients of ``erfcx(x) = exp(x²) erfc(x)`` about each interval's midpoint ``x₀``,
    highest power first: ``erfcx' = 2x erfcx − 2/√π`` gives ``a₁ = 2x₀a₀ − 2/√π`` and
    ``a_{n+1} = (2x₀aₙ + 2a_{n−1}) / (n + 1)``; ``a₀`` from libm in float64.

    Shapes:
        → (⌈top/step⌉, degree + 1) float64.
    """
    two_over_sqrt_pi = 2.0 / math.sqrt(math.pi)
    rows = []
    for k in range(int(math.ceil(top / step))):
        x0 = (k + 0.5) * step
        a = [math.exp(x0 * x0) * math.erfc(x0)]
        a.append(2.0 * x0 * a[0] - two_over_sqrt_pi)
        for n in range(1, degree):
            # a_{n+1} = (2 x₀ a_n + 2 a_{n−1}) / (n + 1)
            a.append((2.0 * x0 * a[n] + 2.0 * a[n - 1]) / (n + 1))
        rows.append(a[::-1])
    return np.array(rows, dtype=np.float64)


#: (84, 7) Taylor coefficients of ``erfcx`` on intervals of :data:`ERFCX_STEP` (:func:`_erfcx_table`).
ERFCX_TABLE = _erfcx_table()

# Indices into the constant vector: every Python scalar of the torch path, cast to the dtype as torch
# casts a scalar operand (a float literal inside a numba kernel would promote float32 to float64).
(_DEG2, _TWO_PI, _PI, _MARGIN, _M, _SIGMA_DIV, _SHORT_B2, _SQRT_PI, _SQRT2, _T, _G2_EPS, _MAX_STEP, _MAX2,
 _CUTOFF, _HALF, _TWO, _THREE, _FOUR, _TWELVE, _SIXTEEN, _TWENTY, _TWENTY4, _THIRTY, _FORTY8, _C160,
 _C1920, _C2688, _ZERO, _ONE, _TAIL, _N_CONST) = range(31)


def _constants(dtype: np.dtype, m: int, margin: float, threshold: float, max_step: float) -> np.ndarray:
    from motionbase.render.contour import DEGENERATE_LENGTH_PX, GRAD_NORM2_EPS
    from motionbase.render.silhouette import SHORT_SEGMENT_BETA

    values = [0.0] * _N_CONST
    values[_DEG2] = DEGENERATE_LENGTH_PX**2
    values[_TWO_PI] = 2.0 * math.pi
    values[_PI] = math.pi
    values[_MARGIN] = margin
    values[_M] = float(m)
    values[_SIGMA_DIV] = math.sqrt(2.0 * math.log(1.0 / threshold))
    values[_SHORT_B2] = SHORT_SEGMENT_BETA**2
    values[_SQRT_PI] = math.sqrt(math.pi)
    values[_SQRT2] = math.sqrt(2.0)
    values[_T] = threshold
    values[_G2_EPS] = GRAD_NORM2_EPS
    values[_MAX_STEP] = max_step
    values[_MAX2] = max_step * max_step
    f32 = np.dtype(dtype) == np.float32
    values[_CUTOFF] = FIELD_CUTOFF_F32 if f32 else FIELD_CUTOFF
    values[_TAIL] = TAIL_CUTOFF_F32 if f32 else TAIL_CUTOFF
    for i, v in ((_HALF, 0.5), (_TWO, 2.0), (_THREE, 3.0), (_FOUR, 4.0), (_TWELVE, 12.0), (_SIXTEEN, 16.0),
                 (_TWENTY, 20.0), (_TWENTY4, 24.0), (_THIRTY, 30.0), (_FORTY8, 48.0), (_C160, 160.0),
                 (_C1920, 1920.0), (_C2688, 2688.0), (_ZERO, 0.0), (_ONE, 1.0)):
        values[i] = v
    return np.array(values, dtype=dtype)


if AVAILABLE:
    # IEEE division (no ZeroDivisionError checks) and no reassociation: the arithmetic of the torch path
    _njit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _pjit = numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")

    @_njit
    def _axis(ax, ay, bx, by, c, zero, one):  # pragma: no cover - compiled
        """Length L and unit direction e of a → b; e = +x below the degenerate length."""
        dx, dy = bx - ax, by - ay
        len2 = dx * dx + dy * dy
        if len2 > c[_DEG2]:
            s = math.sqrt(len2)
            return s, dx / s, dy / s
        return zero, one, zero

    @_njit
    def _capsule_point(ax, ay, length, ex, ey, rho, ell, c, zero, cos_pi, sin_pi):  # pragma: no cover - compiled
        """Point at arc length ell along the capsule outline (see contour._capsule_point).

        cos_pi, sin_pi: cos and sin of the dtype's π (the straight sides need no trigonometry).
        """
        nx, ny = -ey, ex
        half = c[_PI] * rho
        two_l = c[_TWO] * length
        if ell < length:  # ψ = 0
            lam, cos_r, sin_r = ell, rho * c[_ONE], rho * zero
        elif ell < length + half:
            psi = (ell - length) / rho
            lam, cos_r, sin_r = length, rho * math.cos(psi), rho * math.sin(psi)
        elif ell < two_l + half:  # ψ = π
            lam, cos_r, sin_r = two_l + half - ell, rho * cos_pi, rho * sin_pi
        else:
            psi = c[_PI] + (ell - two_l - half) / rho
            lam, cos_r, sin_r = zero, rho * math.cos(psi), rho * math.sin(psi)
        t = lam + sin_r
        # p = a + λ e + ρ (cos ψ n + sin ψ e)
        return ax + t * ex + cos_r * nx, ay + t * ey + cos_r * ny

    @_njit
    def _samples_one(p, a, b, rad, m, frac, c, pts, wts, kept, seg_len, seg_ex, seg_ey, seg_perim,
                     sx, sy, inside):  # pragma: no cover - compiled
        """Samples, weights and keep mask of particle p; fills the per-segment capsule geometry.

        sx, sy, inside: scratch of S·M elements.
        """
        s_count = a.shape[1]
        zero, one = c[_ZERO], c[_ONE]
        cos_pi, sin_pi = math.cos(c[_PI]), math.sin(c[_PI])
        for s in range(s_count):
            ax, ay, bx, by, rho = a[p, s, 0], a[p, s, 1], b[p, s, 0], b[p, s, 1], rad[p, s]
            length, ex, ey = _axis(ax, ay, bx, by, c, zero, one)
            # P = 2L + 2πρ
            perim = c[_TWO] * length + c[_TWO_PI] * rho
            seg_len[s], seg_ex[s], seg_ey[s], seg_perim[s] = length, ex, ey, perim
            w = perim / c[_M]
            for k in range(m):
                x, y = _capsule_point(ax, ay, length, ex, ey, rho, perim * frac[k], c, zero, cos_pi, sin_pi)
                pts[p, s * m + k, 0], pts[p, s * m + k, 1] = x, y
                wts[p, s * m + k] = w
        # keep test: |p − seg_j| ≥ ρ_j + margin (j < own) or ρ_j − margin (j > own), j ≠ own;
        # one segment j against the contiguous samples of all lower, then all higher segments
        sm = s_count * m
        for kk in range(sm):
            sx[kk], sy[kk] = pts[p, kk, 0], pts[p, kk, 1]
            inside[kk] = False
        for j in range(s_count):
            ax, ay = a[p, j, 0], a[p, j, 1]
            dx, dy = b[p, j, 0] - ax, b[p, j, 1] - ay
            len2 = dx * dx + dy * dy
            den = len2 if len2 > 0 else one
            lim_low = rad[p, j] + c[_MARGIN]
            lim_low = lim_low * lim_low
            lim_high = max(rad[p, j] - c[_MARGIN], zero)
            lim_high = lim_high * lim_high
            for half_range in range(2):
                lo, hi, lim2 = (0, j * m, lim_high) if half_range == 0 else ((j + 1) * m, sm, lim_low)
                for kk in range(lo, hi):
                    wx, wy = sx[kk] - ax, sy[kk] - ay
                    # t* = clamp((p − a)·d / |d|², 0, 1)
                    t = (wx * dx + wy * dy) / den
                    t = min(max(t, zero), one)
                    qx, qy = wx - t * dx, wy - t * dy
                    inside[kk] |= qx * qx + qy * qy < lim2
        for kk in range(sm):
            kept[p, kk] = not inside[kk]

    @_njit
    def erfc_from_exp(x, e, table, cast):  # pragma: no cover - compiled
        """``erfc(x)`` in the dtype of ``x`` from ``e = exp(−(x·x))`` as the dtype computes it.

        ``erfc(|x|) = exp(−x²) · erfcx(|x|)`` in float64: ``exp(−x²) = e · exp(−δ)`` with ``δ`` the
        rounding error of ``x·x`` (exact in float64 for a float32 ``x``), ``erfcx`` the Taylor
        polynomial of ``|x|``'s interval (``table``, :data:`ERFCX_TABLE`); ``2 − erfc(|x|)`` for
        ``x < 0``; 0 from :data:`ERFCX_TOP` on; NaN stays NaN. ``cast``: one element of the dtype
        (the rounding).
        """
        a = abs(x)
        a64 = np.float64(a)
        if a64 < ERFCX_TOP:
            sq = a * a
            # δ = x² − fl(x²)
            delta = a64 * a64 - np.float64(sq)
            k = int(a64 * (1.0 / ERFCX_STEP))
            d = a64 - (k + 0.5) * ERFCX_STEP
            # erfcx(a) ≈ Σ_n a_n (a − x₀)ⁿ, Horner's scheme unrolled (degree 6)
            p = ((((((table[k, 0] * d + table[k, 1]) * d + table[k, 2]) * d + table[k, 3]) * d + table[k, 4]) * d
                  + table[k, 5]) * d + table[k, 6])
            # erfc(a) = e · (1 − δ) · erfcx(a)   (exp(−δ) = 1 − δ to |δ|² < 1e-10)
            r = np.float64(e) * (1.0 - delta) * p
        elif a64 >= ERFCX_TOP:
            r = 0.0
        else:
            r = a64  # NaN
        if x < 0:
            r = 2.0 - r
        cast[0] = r
        return cast[0]

    @_njit
    def _field_at(ux, uy, t_cx, t_cy, t_dx, t_dy, t_ex, t_ey, t_kx, t_ky, t_inv_s2s, t_inv_2s2, t_hb,
                  t_coef, t_w, t_len, t_b2, t_short, c, fast_erfc, table, cast):  # pragma: no cover - compiled
        """F, ∂F/∂x, ∂F/∂y at one point (float64 sums of the per-segment terms in the dtype).

        fast_erfc: ``erfc`` from the exponentials (:func:`erfc_from_exp`, float32) instead of libm's.
        """
        f_tot, gx_tot, gy_tot = 0.0, 0.0, 0.0
        cut, tail = c[_CUTOFF], c[_TAIL]
        for s in range(t_cx.shape[0]):
            vx, vy = ux - t_cx[s], uy - t_cy[s]
            if t_short[s]:
                # E = exp(−|u − c|²/2σ²)
                r2 = (vx * vx + vy * vy) * t_inv_2s2[s]
                if r2 > cut:
                    continue
                e_ = math.exp(-r2)
                inv = t_inv_2s2[s]
                # q = (u − c)·d / (2σ²)
                q = (vx * t_dx[s] + vy * t_dy[s]) * inv
                q2 = q * q
                b2 = t_b2[s]
                # P = 1 + (4q² − 2β²)/24 + (16q⁴ − 48q²β² + 12β⁴)/1920
                pp = (c[_ONE] + (c[_FOUR] * q2 - c[_TWO] * b2) / c[_TWENTY4]
                      + (c[_SIXTEEN] * q2 * q2 - c[_FORTY8] * q2 * b2 + c[_TWELVE] * b2 * b2) / c[_C1920])
                f = t_w[s] * e_ * pp
                # ∂P/∂q = q/3 + q³/30 − q β²/20
                dp = q / c[_THREE] + q2 * q / c[_THIRTY] - q * b2 / c[_TWENTY]
                we = t_w[s] * e_
                gx = we * (-c[_TWO] * vx * inv * pp + dp * t_dx[s] * inv)
                gy = we * (-c[_TWO] * vy * inv * pp + dp * t_dy[s] * inv)
            else:
                # m = (u − c)·e / (√2σ),  ĥ = (u − c)·n / (√2σ)
                mm = vx * t_kx[s] + vy * t_ky[s]
                hh = vy * t_kx[s] - vx * t_ky[s]
                am = abs(mm)
                hb = t_hb[s]
                lo, hi = am - hb, am + hb
                over = lo if lo > 0 else lo - lo
                if hh * hh + over * over > cut:
                    continue
                g = math.exp(-hh * hh)
                # log of erfc(|m| + β/2) / erfc(|m| − β/2) is at most −4|m|β/2 (|m| ≥ β/2) or
                # −(|m| + β/2)² (|m| < β/2): past TAIL the far terms vanish in the rounding
                ratio = (am + am) * (hb + hb) if lo >= 0 else hi * hi
                far = (am + am) * (hb + hb) > tail  # exp(−(|m| + β/2)²) vanishes next to the other
                # exp(−(|m| ∓ β/2)²): m ∓ β/2 is ±(|m| ∓ β/2) exactly, so these are ∂F/∂s's exponentials
                e_lo = math.exp(-(lo * lo))
                # (exp(−(|m| + β/2)²) only where D or ∂F/∂s reads it)
                e_hi = math.exp(-(hi * hi)) if not far or not ratio > tail else e_lo - e_lo
                # D = erfc(|m| − β/2) − erfc(|m| + β/2)
                if fast_erfc:
                    dd = erfc_from_exp(lo, e_lo, table, cast)
                    if not ratio > tail:
                        dd = dd - erfc_from_exp(hi, e_hi, table, cast)
                elif ratio > tail:
                    dd = math.erfc(lo)
                else:
                    dd = math.erfc(lo) - math.erfc(hi)
                # F_s = w √π/(2β) · g · D
                f = t_coef[s] * g * dd
                # ∂F_s/∂s = w g (exp(−(m + β/2)²) − exp(−(m − β/2)²)) / L
                if far:
                    de = -e_lo if mm >= 0 else e_lo
                else:
                    de = e_hi - e_lo if mm >= 0 else e_lo - e_hi
                ds = t_w[s] * g * de / t_len[s]
                # ∂F_s/∂h = −2 ĥ F_s / (√2 σ)
                dh = -c[_TWO] * hh * t_inv_s2s[s] * f
                gx = ds * t_ex[s] - dh * t_ey[s]
                gy = ds * t_ey[s] + dh * t_ex[s]
            f_tot += f
            gx_tot += gx
            gy_tot += gy
        return f_tot, gx_tot, gy_tot

    @_njit
    def _samples_only(p, a, b, rad, m, frac, c, pts, wts, kept):  # pragma: no cover - compiled
        s_count = a.shape[1]
        geo = np.empty((4, s_count), dtype=a.dtype)
        scr = np.empty((2, s_count * m), dtype=a.dtype)
        inside = np.empty(s_count * m, dtype=np.bool_)
        _samples_one(p, a, b, rad, m, frac, c, pts, wts, kept, geo[0], geo[1], geo[2], geo[3], scr[0], scr[1], inside)

    @_pjit
    def _samples_kernel(a, b, rad, m, frac, c, pts, wts, kept):  # pragma: no cover - compiled
        for p in numba.prange(a.shape[0]):
            _samples_only(p, a, b, rad, m, frac, c, pts, wts, kept)

    @_njit
    def _contour_one(p, a, b, rad, m, frac, tfrac, idx_f, newton_steps, c, fast_erfc, table,
                     pts, wts, kept, cum, out_pts, out_init, out_seg, out_ok, out_len, out_nkept):  # pragma: no cover
        """All four steps for particle p (outputs written at index p)."""
        s_count = a.shape[1]
        sm = s_count * m
        r = tfrac.shape[0]
        geo = np.empty((4, s_count), dtype=a.dtype)
        seg_len, seg_ex, seg_ey, seg_perim = geo[0], geo[1], geo[2], geo[3]
        scr = np.empty((2, sm), dtype=a.dtype)
        inside = np.empty(sm, dtype=np.bool_)
        _samples_one(p, a, b, rad, m, frac, c, pts, wts, kept, seg_len, seg_ex, seg_ey, seg_perim,
                     scr[0], scr[1], inside)
        cos_pi, sin_pi = math.cos(c[_PI]), math.sin(c[_PI])
        zero, one = c[_ZERO], c[_ONE]
        n_kept = 0
        for kk in range(sm):
            if kept[p, kk]:
                n_kept += 1
        has_kept = n_kept > 0
        # cumulative (kept) arc length; a particle with nothing kept uses all samples
        acc = 0.0
        for kk in range(sm):
            if kept[p, kk] or not has_kept:
                acc += wts[p, kk]
            cum[p, kk] = acc
        total = cum[p, sm - 1]
        out_ok[p] = has_kept
        out_len[p] = total if has_kept else zero
        out_nkept[p] = n_kept
        k = 0
        for j in range(r):
            # target at cumulative arc length (j + ½)/r · total
            tgt = tfrac[j] * total
            while k < sm - 1 and cum[p, k] < tgt:
                k += 1
            wk = wts[p, k] if (kept[p, k] or not has_kept) else zero
            prev = cum[p, k] - wk
            # f = (τ_j − C_{k−1}) / w_k
            f = (tgt - prev) / (wk if wk > 0 else one)
            f = min(max(f, zero), one)
            s = k // m
            local = k - s * m
            # ℓ = (k_local + f)/M · P_s
            ell = (idx_f[local] + f) / c[_M] * seg_perim[s]
            x, y = _capsule_point(a[p, s, 0], a[p, s, 1], seg_len[s], seg_ex[s], seg_ey[s], rad[p, s], ell, c, zero,
                                  cos_pi, sin_pi)
            out_init[p, j, 0], out_init[p, j, 1] = x, y
            out_pts[p, j, 0], out_pts[p, j, 1] = x, y
            out_seg[p, j] = s
        if newton_steps == 0:
            return
        # per-segment constants of the closed form (silhouette._kernel and _segment_terms)
        t = np.empty((15, s_count), dtype=a.dtype)
        t_short = np.empty(s_count, dtype=np.bool_)
        for s in range(s_count):
            sigma = rad[p, s] / c[_SIGMA_DIV]
            dx, dy = b[p, s, 0] - a[p, s, 0], b[p, s, 1] - a[p, s, 1]
            len2 = dx * dx + dy * dy
            # β² = L² / (2σ²)   (convolution_kernel)
            kb2 = len2 / (c[_TWO] * sigma * sigma)
            if kb2 < c[_SHORT_B2]:
                # w ≈ 1 / (1 − β²/12 + β⁴/160 − β⁶/2688)
                weight = one / (one - kb2 / c[_TWELVE] + kb2 * kb2 / c[_C160] - kb2 * kb2 * kb2 / c[_C2688])
            else:
                beta = math.sqrt(kb2)
                # w = β / (√π erf(β/2))
                weight = beta / (c[_SQRT_PI] * math.erf(beta * c[_HALF]))
            inv_2s2 = (one / (sigma * sigma)) * c[_HALF]
            b2 = len2 * inv_2s2
            short = b2 < c[_SHORT_B2]
            length = math.sqrt(one if short else len2)
            inv_s2s = one / (c[_SQRT2] * sigma)
            ex, ey = dx / length, dy / length
            beta = length * inv_s2s
            t[0, s] = (a[p, s, 0] + b[p, s, 0]) * c[_HALF]
            t[1, s] = (a[p, s, 1] + b[p, s, 1]) * c[_HALF]
            t[2, s], t[3, s], t[4, s], t[5, s] = dx, dy, ex, ey
            t[6, s], t[7, s] = ex * inv_s2s, ey * inv_s2s
            t[8, s], t[9, s] = inv_s2s, inv_2s2
            t[10, s] = beta * c[_HALF]
            # K = w √π / (2β)
            t[11, s] = weight * c[_SQRT_PI] / (c[_TWO] * beta)
            t[12, s], t[13, s], t[14, s] = weight, length, b2
            t_short[s] = short
        thr = c[_T]
        rnd = np.empty(3, dtype=a.dtype)
        cast = np.empty(1, dtype=a.dtype)
        for j in range(r):
            ux, uy = out_pts[p, j, 0], out_pts[p, j, 1]
            for _ in range(newton_steps):
                f64, gx64, gy64 = _field_at(ux, uy, t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8],
                                            t[9], t[10], t[11], t[12], t[13], t[14], t_short, c, fast_erfc,
                                            table, cast)
                rnd[0], rnd[1], rnd[2] = f64, gx64, gy64  # the sums, rounded to the dtype
                f, gx, gy = rnd[0], rnd[1], rnd[2]
                g2 = gx * gx + gy * gy
                # u ← u − (F(u) − T) ∇F / |∇F|²
                scale = (f - thr) / (g2 if g2 > c[_G2_EPS] else c[_G2_EPS])
                sx, sy = scale * gx, scale * gy
                s2 = sx * sx + sy * sy
                # |step| ≤ max_step
                shrink = (one / math.sqrt(s2)) * c[_MAX_STEP] if s2 > c[_MAX2] else one
                ux, uy = ux - shrink * sx, uy - shrink * sy
            out_pts[p, j, 0], out_pts[p, j, 1] = ux, uy


    @_pjit
    def _contour_kernel(a, b, rad, m, frac, tfrac, idx_f, newton_steps, c, fast_erfc, table,
                        pts, wts, kept, cum, out_pts, out_init, out_seg, out_ok, out_len,
                        out_nkept):  # pragma: no cover - compiled
        for p in numba.prange(a.shape[0]):
            _contour_one(p, a, b, rad, m, frac, tfrac, idx_f, newton_steps, c, fast_erfc, table,
                         pts, wts, kept, cum, out_pts, out_init, out_seg, out_ok, out_len, out_nkept)

def _arrays(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(x.detach().contiguous().numpy() for x in (a, b, radius))


def _fractions(count: int, like: torch.Tensor) -> np.ndarray:
    """(k + ½)/count for k < count, computed by torch as the torch path does."""
    return ((torch.arange(count, dtype=like.dtype) + 0.5) / count).numpy()


def outline_samples_cpu(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, m: int,
                        margin: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Capsule-outline samples and keep mask (contour._outline_samples) with the compiled kernel.

    Shapes:
        a, b: (N, S, 2); radius: (N, S) → points (N, S·M, 2), weights (N, S·M), kept (N, S·M),
        param (S·M,).
    """
    an, bn, rn = _arrays(a, b, radius)
    n, s, _ = an.shape
    frac = _fractions(m, a)
    c = _constants(an.dtype, m, margin, 0.5, 1.0)
    pts = np.empty((n, s * m, 2), dtype=an.dtype)
    wts = np.empty((n, s * m), dtype=an.dtype)
    kept = np.empty((n, s * m), dtype=np.bool_)
    _samples_kernel(an, bn, rn, m, frac, c, pts, wts, kept)
    return torch.from_numpy(pts), torch.from_numpy(wts), torch.from_numpy(kept), torch.from_numpy(np.tile(frac, s))


def contour_points_cpu(a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, r: int, m: int, newton_steps: int,
                       threshold: float, max_step: float, margin: float) -> dict[str, torch.Tensor]:
    """All fields of :class:`~motionbase.render.contour.ContourPoints` with the compiled kernel.

    Shapes:
        a, b: (N, S, 2); radius: (N, S) → points, initial (N, r, 2), segment (N, r), valid (N,)
        (per particle), outline_length (N,), num_kept (N,).
    """
    an, bn, rn = _arrays(a, b, radius)
    n, s, _ = an.shape
    dt = an.dtype
    c = _constants(dt, m, margin, threshold, max_step)
    pts = np.empty((n, s * m, 2), dtype=dt)
    wts = np.empty((n, s * m), dtype=dt)
    kept = np.empty((n, s * m), dtype=np.bool_)
    cum = np.empty((n, s * m), dtype=dt)
    out_pts = np.empty((n, r, 2), dtype=dt)
    out_init = np.empty((n, r, 2), dtype=dt)
    out_seg = np.empty((n, r), dtype=np.int64)
    out_ok = np.empty(n, dtype=np.bool_)
    out_len = np.empty(n, dtype=dt)
    out_nkept = np.empty(n, dtype=np.int64)
    _contour_kernel(an, bn, rn, m, _fractions(m, a), _fractions(r, a), np.arange(m, dtype=dt), newton_steps, c,
                    bool(dt == np.float32), ERFCX_TABLE,
                    pts, wts, kept, cum, out_pts, out_init, out_seg, out_ok, out_len, out_nkept)
    return {
        "points": torch.from_numpy(out_pts), "initial": torch.from_numpy(out_init),
        "segment": torch.from_numpy(out_seg), "valid": torch.from_numpy(out_ok),
        "outline_length": torch.from_numpy(out_len), "num_kept": torch.from_numpy(out_nkept),
    }
