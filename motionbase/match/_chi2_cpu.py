"""A compiled CPU kernel for the eq. 3 matching cost, exploiting the sparsity of shape contexts.

For non-negative histograms ``g``, ``h``,

    χ²(g, h) = ½ [ Σ_{k: g_k > 0} (g_k − h_k)² / (g_k + h_k) + Σ_{k: g_k = 0} h_k ],

since a bin where ``g_k = 0`` contributes ``h_k²/h_k = h_k`` (or 0/0 := 0). A shape context of r
points has at most r − 1 occupied bins out of K, so the kernel divides only on the occupied bins
of each query histogram and merely adds the candidate's values on the others (which keeps the cost
of a shape against itself exactly 0), and fuses the min over
candidate points and the sum over query points: no (N, r, m, K) temporary exists. Parallel over
candidates with numba. Used by :func:`motionbase.match.shape_context.matching_cost` for CPU tensors
without autograd; the torch path stays the reference (the tests compare them).
"""
from __future__ import annotations

import numpy as np
import torch

try:  # numba is a declared dependency; the torch path remains if it cannot be imported
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "matching_cost_cpu"]

#: χ² of a query point against a candidate with no real point (the largest χ² of normalised histograms).
_CHI2_MAX = 1.0


if AVAILABLE:

    @numba.njit(parallel=True, cache=True, nogil=True)
    def _kernel(q, q_idx, q_nnz, q_w, cand, cand_ok, out):  # pragma: no cover - compiled
        n, m, n_bins = cand.shape
        r = q.shape[0]
        for i in numba.prange(n):
            best = np.full(r, np.inf)
            for u in range(m):
                if not cand_ok[i, u]:
                    continue
                for j in range(r):
                    acc = 0.0
                    nz = q_nnz[j]
                    for t in range(nz):  # occupied query bins: (g − h)² / (g + h)
                        k = q_idx[j, t]
                        g = q[j, k]
                        d = g - cand[i, u, k]
                        acc += d * d / (g + cand[i, u, k])
                    for t in range(nz, n_bins):  # empty query bins: h
                        acc += cand[i, u, q_idx[j, t]]
                    # χ² = ½ [Σ_{g>0} (g − h)²/(g + h) + Σ_{g=0} h]
                    chi = 0.5 * acc
                    if chi < best[j]:
                        best[j] = chi
            total = 0.0
            for j in range(r):
                b = best[j]
                if b == np.inf:
                    b = _CHI2_MAX
                total += q_w[j] * b
            out[i] = total


def matching_cost_cpu(q: torch.Tensor, qm: torch.Tensor, cand: torch.Tensor, cm: torch.Tensor) -> torch.Tensor:
    """Eq. 3 cost of one query against n candidates with the compiled kernel.

    Shapes:
        q: (r, K), qm: (r,) bool, cand: (n, m, K), cm: (n, m) bool → (n,).
    """
    qn = q.detach().contiguous().numpy()
    cn = cand.detach().contiguous().numpy()
    occupied = qn > 0
    nnz = occupied.sum(axis=1).astype(np.int64)
    # per query point: its occupied bins first, then the empty ones
    idx = np.argsort(~occupied, axis=1, kind="stable").astype(np.int64)
    out = np.empty(cn.shape[0], dtype=qn.dtype)
    _kernel(qn, idx, nnz, qm.numpy().astype(qn.dtype), cn, cm.contiguous().numpy(), out)
    return torch.from_numpy(out)
