"""The compiled CPU kernel of :func:`motionbase.vision.edges.occluding_samples`' cover test.

For every body, every side point against every other capsule: inside its image, and if so, is the
point's rim nearer than that capsule's front surface by ``min_gap``. The torch path forms the
(N, P, S) distances at once; the kernel loops with an early exit, in parallel over bodies. Its
constants are Python floats, so for float32 input numba forms the projection parameter and the
depths in float64 where the torch path stays in float32: a point within rounding of a capsule's
rim or of the depth gap could come out otherwise (none did on the tests' bodies, which compare
the two).
"""
from __future__ import annotations

import numpy as np
import torch

from motionbase._numba import AVAILABLE, numba  # the torch path remains where numba cannot be imported

__all__ = ["AVAILABLE", "occluding_edge_cpu", "warm_up"]

if AVAILABLE:
    @numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
    def _kernel(pts, z_pt, own, a, d, len2, za, dz, r_px, rho, px_per_m, min_gap, out):  # pragma: no cover
        n, p_count = z_pt.shape
        s_count = a.shape[1]
        for i in numba.prange(n):
            for k in range(p_count):
                px, py = pts[i, k, 0], pts[i, k, 1]
                covered = False
                ok = True
                for s in range(s_count):
                    if s == own[k]:
                        continue
                    rx, ry = px - a[i, s, 0], py - a[i, s, 1]
                    t = (rx * d[i, s, 0] + ry * d[i, s, 1]) / len2[i, s]
                    t = min(max(t, 0.0), 1.0)
                    qx, qy = rx - t * d[i, s, 0], ry - t * d[i, s, 1]
                    dist = np.sqrt(qx * qx + qy * qy)
                    if not dist < r_px[i, s]:
                        continue
                    covered = True
                    dm = dist / px_per_m[i, s]
                    front = za[i, s] + t * dz[i, s] - np.sqrt(max(rho[i, s] * rho[i, s] - dm * dm, 0.0))
                    if not z_pt[i, k] + min_gap <= front:
                        ok = False
                        break
                out[i, k] = covered and ok


def occluding_edge_cpu(pts: torch.Tensor, z_pt: torch.Tensor, own: torch.Tensor, a: torch.Tensor, d: torch.Tensor,
                       len2: torch.Tensor, za: torch.Tensor, dz: torch.Tensor, r_px: torch.Tensor, rho: torch.Tensor,
                       px_per_m: torch.Tensor, min_gap: float) -> torch.Tensor:
    """The cover test of :func:`~motionbase.vision.edges.occluding_samples` with the compiled kernel.

    Shapes:
        pts: (N, P, 2), z_pt: (N, P), own: (P,), a, d: (N, S, 2), len2, za, dz, r_px, rho,
        px_per_m: (N, S) → (N, P) bool.
    """
    arr = [x.detach().contiguous().numpy() for x in (pts, z_pt, own, a, d, len2, za, dz, r_px, rho, px_per_m)]
    out = np.empty(z_pt.shape, dtype=np.bool_)
    _kernel(*arr, float(min_gap), out)
    return torch.from_numpy(out)


def warm_up(dtype: torch.dtype = torch.float32) -> None:
    """Compile (or load from numba's cache) the kernel for ``dtype`` on a tiny input, so that a
    tracking loop does not pay for it on its first weighed frame."""
    if not AVAILABLE:
        return
    z = torch.zeros
    occluding_edge_cpu(z(1, 1, 2, dtype=dtype), z(1, 1, dtype=dtype), torch.zeros(1, dtype=torch.long),
                       z(1, 1, 2, dtype=dtype), z(1, 1, 2, dtype=dtype), torch.ones(1, 1, dtype=dtype),
                       z(1, 1, dtype=dtype), z(1, 1, dtype=dtype), torch.ones(1, 1, dtype=dtype),
                       torch.ones(1, 1, dtype=dtype), torch.ones(1, 1, dtype=dtype), 0.05)
