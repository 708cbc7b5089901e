"""The compiled CPU kernels of :func:`motionbase.vision.edges.occluding_samples`' cover test and
of :func:`motionbase.vision.edges.raster_bodies`' z-buffer.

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

__all__ = ["AVAILABLE", "occluding_edge_cpu", "raster_cpu", "warm_up"]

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


if AVAILABLE:
    from motionbase.match._histogram_cpu import _fma

    @numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
    def _raster_kernel(a, d, len2, za, dz, r_px, rho, px_per_m, box, xs, ys, c, label, depth, facing):  # pragma: no cover
        """The z-buffer of raster_bodies: every pixel of each body's box against every capsule,
        in the input dtype, operation by operation as the torch path (``xs``, ``ys``: the pixels'
        coordinates and ``c``: 0, 1, inf, all in the dtype)."""
        n, s_count = len2.shape
        zero, one, inf = c[0], c[1], c[2]
        for i in range(n):
            x0, y0, x1, y1 = box[i, 0], box[i, 1], box[i, 2], box[i, 3]
            for y in numba.prange(y0, y1 + 1):
                py = ys[y]
                for x in range(x0, x1 + 1):
                    px = xs[x]
                    best = inf
                    arg = 0
                    best_front = zero
                    for s in range(s_count):
                        ax, ay, dx, dy = a[i, s, 0], a[i, s, 1], d[i, s, 0], d[i, s, 1]
                        # t* = clamp((p − a)·d / |d|², 0, 1)
                        t = ((px - ax) * dx + (py - ay) * dy) / len2[i, s]
                        t = min(max(t, zero), one)
                        ex, ey = px - (ax + t * dx), py - (ay + t * dy)
                        # |p − q| as torch.linalg.vector_norm forms it: √(fma(e_y, e_y, e_x²))
                        dist = np.sqrt(_fma(ey, ey, ex * ex))
                        # z(t) − √(ρ² − (d / px_per_m)²), where the pixel is inside the capsule's image
                        dm = dist / px_per_m[i, s]
                        front = np.sqrt(max(rho[i, s] * rho[i, s] - dm * dm, zero))
                        z = za[i, s] + t * dz[i, s] - front if dist < r_px[i, s] else inf
                        if z < best:  # (the first of equal depths, as torch's min)
                            best, arg, best_front = z, s, front
                    if best < inf:
                        label[i, y, x] = arg
                        depth[i, y, x] = best
                        # cos of the normal to the line of sight: √(1 − (d/ρ)²) of the winning capsule
                        facing[i, y, x] = best_front / rho[i, arg]
                    else:
                        label[i, y, x] = -1
                        depth[i, y, x] = best
                        facing[i, y, x] = zero


def raster_cpu(a: torch.Tensor, d: torch.Tensor, len2: torch.Tensor, za: torch.Tensor, dz: torch.Tensor,
               r_px: torch.Tensor, rho: torch.Tensor, px_per_m: torch.Tensor, box: torch.Tensor,
               image_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The z-buffer of :func:`~motionbase.vision.edges.raster_bodies` with the compiled kernel.

    Shapes:
        a, d: (B, S, 2) pixels; len2, za, dz, r_px, rho, px_per_m: (B, S); box: (B, 4) int64
        ``x0, y0, x1, y1`` (inclusive; empty where ``x1 < x0``) → label (B, H, W) int64, depth
        and facing (B, H, W) in the dtype.
    """
    B = a.shape[0]
    H, W = image_size
    arr = [x.detach().contiguous().numpy() for x in (a, d, len2, za, dz, r_px, rho, px_per_m)]
    dt = arr[0].dtype
    label = np.full((B, H, W), -1, dtype=np.int64)
    depth = np.full((B, H, W), np.inf, dtype=dt)
    facing = np.zeros((B, H, W), dtype=dt)
    consts = np.array([0.0, 1.0, np.inf], dtype=dt)
    _raster_kernel(*arr, box.detach().contiguous().numpy().astype(np.int64), np.arange(W, dtype=dt),
                   np.arange(H, dtype=dt), consts, label, depth, facing)
    return torch.from_numpy(label), torch.from_numpy(depth), torch.from_numpy(facing)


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
    """Compile (or load from numba's cache) the cover test's kernel for ``dtype`` and the z-buffer's
    for float64 (the depth order's) on tiny inputs, so that a tracking loop does not pay for them
    on its first weighed frame."""
    if not AVAILABLE:
        return
    o = torch.ones(1, 1, dtype=torch.float64)
    raster_cpu(torch.zeros(1, 1, 2, dtype=torch.float64), torch.ones(1, 1, 2, dtype=torch.float64), o, o, o, o, o, o,
               torch.zeros(1, 4, dtype=torch.int64), (1, 1))
    z = torch.zeros
    occluding_edge_cpu(z(1, 1, 2, dtype=dtype), z(1, 1, dtype=dtype), torch.zeros(1, dtype=torch.long),
                       z(1, 1, 2, dtype=dtype), z(1, 1, 2, dtype=dtype), torch.ones(1, 1, dtype=dtype),
                       z(1, 1, dtype=dtype), z(1, 1, dtype=dtype), torch.ones(1, 1, dtype=dtype),
                       torch.ones(1, 1, dtype=dtype), torch.ones(1, 1, dtype=dtype), 0.05)
