"""A compiled CPU kernel for the eq. 3 matching cost, exploiting the sparsity of shape contexts.

For non-negative histograms ``g``, ``h``, a bin occupied in only one of them contributes that
value (``g²/g = g``), and a bin empty in both contributes 0/0 := 0, so with ``B = {k: g_k > 0,
h_k > 0}``

    χ²(g, h) = ½ [ Σ_{k∈B} (g_k − h_k)²/(g_k + h_k) + (Σ_k g_k − Σ_{k∈B} g_k) + (Σ_k h_k − Σ_{k∈B} h_k) ].

Shape contexts are sparse (a set of r = 64 points occupies only a few of the K = 60 bins of each
histogram), so the kernel keeps each histogram's occupied bins as a bit set (⌈K/64⌉ words) and
visits only the bins of ``B`` (the set bits of ``bits_g & bits_h``), a handful per pair. The sums
run over ascending bins in float64; for identical histograms ``B`` is their whole support, both
differences are exactly 0 and so is the cost of a shape against itself. The min over candidate
points and the sum over query points are fused: no (N, r, m, K) temporary exists. Parallel over
candidates with numba.

Most pairs cannot be the minimum over candidate points: a bin occupied in ``g`` only contributes
``g_k``, so χ² is at least half the sum of the ``|supp g \\ supp h|`` smallest values of ``g`` plus
``|supp h \\ supp g|`` times the smallest value of ``h`` (popcounts of the bit sets). The kernel
visits the candidate points of each query point starting at the best match of the previous query
point (contour neighbours match neighbours) and skips a pair whose bound exceeds the best χ² so
far by more than any rounding, which leaves the minimum — and the cost — unchanged; only a
fraction of the pairs is evaluated.

Used by :func:`motionbase.match.shape_context.matching_cost` for CPU tensors without autograd; the
torch path stays the reference (the tests compare them).
"""
from __future__ import annotations

import numpy as np
import torch

from motionbase._numba import AVAILABLE, numba  # the torch path remains where numba cannot be imported

__all__ = ["AVAILABLE", "matching_cost_cpu"]

#: χ² of a query point against a candidate with no real point (the largest χ² of normalised histograms).
_CHI2_MAX = 1.0
#: A pair is skipped only when its lower bound exceeds the best χ² so far by this much: more than
#: the rounding of a computed χ² (each term is formed in the histograms' dtype, below 2⁻²³ Σ max(g, h)
#: ≈ 2.4e-7 in float32), so skipping never changes the minimum.
_BOUND_SLACK = 1e-6


if AVAILABLE:
    # IEEE division (no ZeroDivisionError checks) and no reassociation: the arithmetic of the torch path
    _njit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _pjit = numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
    from llvmlite import ir
    from numba.core import types as nb_types
    from numba.cpython.unsafe.numbers import trailing_zeros
    from numba.extending import intrinsic

    @intrinsic
    def _popcount(typingctx, x):  # pragma: no cover - compiled
        """Number of set bits of a uint64 (LLVM's llvm.ctpop)."""
        if x != nb_types.uint64:
            return None

        def codegen(context, builder, signature, args):
            ty = args[0].type
            fn = builder.module.declare_intrinsic("llvm.ctpop", [ty], ir.FunctionType(ty, [ty]))
            return builder.call(fn, args)

        return nb_types.uint64(x), codegen

    @_njit
    def _support(row, bits, prefix, buf):  # pragma: no cover - compiled
        """Bit set of the occupied bins of one histogram, its sum (ascending bins, float64) and the
        prefix sums of its occupied values sorted ascending (prefix[p] = sum of the p smallest)."""
        one = np.uint64(1)
        for w in range(bits.shape[0]):
            bits[w] = 0
        acc = 0.0
        cnt = 0
        for k in range(row.shape[0]):
            v = row[k]
            if v > 0:
                bits[k >> 6] |= one << np.uint64(k & 63)
                acc += v
                # insertion into the ascending buffer
                pos = cnt
                while pos > 0 and buf[pos - 1] > v:
                    buf[pos] = buf[pos - 1]
                    pos -= 1
                buf[pos] = v
                cnt += 1
        run = 0.0
        prefix[0] = 0.0
        for p in range(cnt):
            run += buf[p]
            prefix[p + 1] = run
        return acc

    @_njit
    def _supports(q, bits, sums, prefix):  # pragma: no cover - compiled
        buf = np.empty(q.shape[1], dtype=np.float64)
        for j in range(q.shape[0]):
            sums[j] = _support(q[j], bits[j], prefix[j], buf)

    @_njit
    def _cost_one(i, q, q_bits, q_sum, q_prefix, q_w, cand, cand_ok, out):  # pragma: no cover - compiled
        """Eq. 3 cost of candidate i (written to out[i])."""
        n, m, n_bins = cand.shape
        r, n_words = q_bits.shape
        one = np.uint64(1)
        # per candidate point: support bits, sum (ascending bins, float64) and smallest occupied value
        h_bits = np.empty((m, n_words), dtype=np.uint64)
        h_sum = np.empty(m, dtype=np.float64)
        h_min = np.empty(m, dtype=np.float64)
        for u in range(m):
            for w in range(n_words):
                h_bits[u, w] = 0
            acc = 0.0
            lo = np.inf
            for k in range(n_bins):
                v = cand[i, u, k]
                occ = v > 0
                h_bits[u, k >> 6] |= np.uint64(occ) << np.uint64(k & 63)
                acc += v
                vv = v if occ else np.inf
                lo = min(lo, vv)
            h_sum[u] = acc
            h_min[u] = lo if lo < np.inf else 0.0
        total = 0.0
        start = 0
        lower = np.empty(m, dtype=np.float64)
        for j in range(r):
            # lower bounds of χ²(g_j, h_u) for all u: the bins occupied in g only carry at least
            # the sum of that many of g's smallest values, those occupied in h only at least that
            # many times h's smallest value (per 64-bin word: a sum of prefix sums is below the
            # prefix sum of the total count, so the bound stays valid)
            for u in range(m):
                lower[u] = 0.0
            for w in range(n_words):
                qb = q_bits[j, w]
                for u in range(m):
                    hb = h_bits[u, w]
                    lower[u] += q_prefix[j, _popcount(qb & ~hb)] + h_min[u] * np.float64(_popcount(hb & ~qb))
            best = np.inf
            best_u = start
            for t in range(m):
                # start at the previous query point's best match (neighbours match neighbours)
                u = start + t
                if u >= m:
                    u -= m
                if not cand_ok[i, u]:
                    continue
                # χ² ≥ ½ lower: this pair cannot improve the minimum (even after rounding)
                if 0.5 * lower[u] - _BOUND_SLACK >= best:
                    continue
                s_g = 0.0
                s_h = 0.0
                acc = 0.0
                for w in range(n_words):
                    both = q_bits[j, w] & h_bits[u, w]
                    while both != 0:
                        k = w * 64 + np.int64(trailing_zeros(both))
                        both &= both - one
                        g = q[j, k]
                        h = cand[i, u, k]
                        s_g += g
                        s_h += h
                        d = g - h
                        acc += d * d / (g + h)  # bins occupied in both: (g − h)² / (g + h)
                # χ² = ½ [Σ_{g>0,h>0} (g − h)²/(g + h) + Σ_{g>0,h=0} g + Σ_{g=0,h>0} h]
                chi = 0.5 * (acc + (q_sum[j] - s_g) + (h_sum[u] - s_h))
                if chi < best:
                    best = chi
                    best_u = u
            start = best_u
            if best == np.inf:
                best = _CHI2_MAX
            total += q_w[j] * best
        out[i] = total

    @_pjit
    def _kernel(q, q_bits, q_sum, q_prefix, q_w, cand, cand_ok, out):  # pragma: no cover - compiled
        for i in numba.prange(cand.shape[0]):
            _cost_one(i, q, q_bits, q_sum, q_prefix, q_w, cand, cand_ok, out)


def matching_cost_cpu(q: torch.Tensor, qm: torch.Tensor, cand: torch.Tensor, cm: torch.Tensor) -> torch.Tensor:
    """Eq. 3 cost of one query against n candidates with the compiled kernel.

    Shapes:
        q: (r, K), qm: (r,) bool, cand: (n, m, K), cm: (n, m) bool → (n,).
    """
    qn = q.detach().contiguous().numpy()
    cn = cand.detach().contiguous().numpy()
    n_words = max(1, -(-qn.shape[1] // 64))
    bits = np.zeros((qn.shape[0], n_words), dtype=np.uint64)
    sums = np.empty(qn.shape[0], dtype=np.float64)
    prefix = np.zeros((qn.shape[0], qn.shape[1] + 1), dtype=np.float64)
    _supports(qn, bits, sums, prefix)
    out = np.empty(cn.shape[0], dtype=qn.dtype)
    _kernel(qn, bits, sums, prefix, qm.numpy().astype(qn.dtype), cn, cm.contiguous().numpy(), out)
    return torch.from_numpy(out)
