"""A compiled CPU kernel of the bone-level forward kinematics (:meth:`Skeleton._levels_fk`).

The torch path spends most of a frame's kinematics in the dispatch of some forty small operations
(3 × 3 and 3 × 4 products of a few hundred bodies, one block per depth of the bone tree); the
kernel walks the tree per body, in parallel over bodies with numba, without the (B, J, 3, 3, 3)
temporaries.

It repeats the torch path's arithmetic operation by operation, in the input dtype: the slot
rotations ``R = (P0 + cos θ · Pc) + sin θ · Ps``, the left-to-right products
``(((C · R1) · R2) · R3) · C⁻¹``, the offset ``A · (l · direction)`` and ``[G | end] = [G_p | end_p]
· [[A, A · offset], [0, 1]]``, every entry of a product summed from zero in the order of its
contraction index (as torch's CPU kernel for products this small does, with no fused
multiply-add). ``cos θ`` and ``sin θ`` come from torch (its vectorised functions and libm's differ
by an ulp at times), so the joints and rotations equal the torch path's bit for bit; the tests
compare them.

Used by :meth:`~motionbase.body.skeleton.Skeleton.forward_kinematics` for CPU tensors without
autograd; the torch path stays the reference and the differentiable path.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from motionbase._numba import AVAILABLE, numba  # the torch path remains where numba cannot be imported
from motionbase.errors import ConfigError, DeviceError, DTypeError, ShapeError

__all__ = ["AVAILABLE", "levels_fk_cpu", "why_not"]


def _tracked(t: torch.Tensor) -> bool:
    """Whether autograd of either mode, or a torch.func transform, tracks ``t``."""
    if torch.is_grad_enabled() and t.requires_grad:
        return True
    if torch._C._functorch.is_functorch_wrapped_tensor(t):
        return True
    return torch.autograd.forward_ad.unpack_dual(t).tangent is not None


def why_not(x: torch.Tensor, lengths: torch.Tensor) -> Optional[Exception]:
    """None where the kernel applies to SI channels ``x`` and ``lengths``, else the error that says why.

    Shapes:
        x: (B, C), lengths: (B, S).
    """
    if not AVAILABLE:
        return ConfigError("the compiled forward kinematics needs numba, which cannot be imported")
    if x.device.type != "cpu":
        return DeviceError(f"the compiled forward kinematics runs on the CPU; the poses are on {x.device}")
    if x.dtype not in (torch.float32, torch.float64):
        return DTypeError(f"the compiled forward kinematics takes float32 or float64, got {x.dtype}")
    if _tracked(x) or _tracked(lengths):
        return ConfigError("the compiled forward kinematics has no gradient: autograd tracks the poses or the "
                           "lengths (use backend='torch')")
    return None

if AVAILABLE:
    _njit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _pjit = numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")

    @_njit
    def _product3(a, b, out, zero):  # pragma: no cover - compiled
        """out = a · b of 3 × 3 matrices, each entry summed from zero over k = 0, 1, 2."""
        for i in range(3):
            for j in range(3):
                acc = zero
                for k in range(3):
                    acc += a[i, k] * b[k, j]
                out[i, j] = acc

    @_njit
    def _body(n, cos, sin, x0, lengths, pre, post, p0, pc, ps, directions, length_index, translation,
              position, parent_row, unorder, out):  # pragma: no cover - compiled
        """[G | end] of every joint of body n into out[n] (skeleton order)."""
        J = p0.shape[0]
        dt = out.dtype
        zero = dt.type(0.0)
        one = dt.type(1.0)
        rp = n if pre.shape[0] > 1 else n - n  # per-body constants (joints_of_skeletons) or shared ones
        rd = n if directions.shape[0] > 1 else n - n
        rq = n if position.shape[0] > 1 else n - n
        T = np.empty((J, 3, 4), dtype=dt)  # breadth-first rows
        R = np.empty((3, 3), dtype=dt)
        M = np.empty((3, 3), dtype=dt)
        M2 = np.empty((3, 3), dtype=dt)
        A = np.empty((3, 3), dtype=dt)
        L = np.empty((3, 4), dtype=dt)
        off = np.empty(3, dtype=dt)
        for j in range(J):
            # local rotation A = C · R1 · R2 · R3 · C⁻¹,  R(θ) = P0 + cos θ · Pc + sin θ · Ps
            for slot in range(3):
                c, s = cos[n, j, slot], sin[n, j, slot]
                for u in range(3):
                    for v in range(3):
                        R[u, v] = (p0[j, slot, u, v] + c * pc[j, slot, u, v]) + s * ps[j, slot, u, v]
                if slot == 0:
                    _product3(pre[rp, j], R, M, zero)
                else:
                    _product3(M, R, M2, zero)
                    M[:, :] = M2
            _product3(M, post[rp, j], A, zero)
            if j == 0:
                for u in range(3):
                    for v in range(3):
                        T[0, u, v] = A[u, v]
                    T[0, u, 3] = position[rq, u] + x0[n, translation[u]]
                continue
            # offset = length · direction, and A · offset
            ln = lengths[n, length_index[j - 1]]
            for u in range(3):
                off[u] = ln * directions[rd, j, u]
            for u in range(3):
                acc = zero
                for k in range(3):
                    acc += A[u, k] * off[k]
                for v in range(3):
                    L[u, v] = A[u, v]
                L[u, 3] = acc
            # [G | end] = [G_parent | end_parent] · [[A, A · offset], [0, 0, 0, 1]]
            pr = parent_row[j]
            for u in range(3):
                for v in range(4):
                    acc = zero
                    for k in range(3):
                        acc += T[pr, u, k] * L[k, v]
                    acc += T[pr, u, 3] * (one if v == 3 else zero)
                    T[j, u, v] = acc
        for j in range(J):
            out[n, j] = T[unorder[j]]

    @_pjit
    def _kernel(cos, sin, x0, lengths, pre, post, p0, pc, ps, directions, length_index, translation,
                position, parent_row, unorder, out):  # pragma: no cover - compiled
        for n in numba.prange(out.shape[0]):
            _body(n, cos, sin, x0, lengths, pre, post, p0, pc, ps, directions, length_index, translation,
                  position, parent_row, unorder, out)


def levels_fk_cpu(x0: torch.Tensor, theta: torch.Tensor, lengths: torch.Tensor, k: dict) -> torch.Tensor:
    """``[G | end]`` of every joint (B, J, 3, 4), skeleton order, with the compiled kernel.

    Shapes:
        x0: (B, C + 1) SI channels with a zero column last; theta: (B, J, 3) the slot angles
        (breadth-first rows); lengths: (B, S); k: the skeleton's constants (``pre``, ``post``
        (J, 3, 3) or one per body (B, J, 3, 3); ``directions`` (J, 3) or (B, J, 3); ``position`` (3,)
        or (B, 3); the rest shared) → (B, J, 3, 4).
    """
    def arr(t: torch.Tensor) -> np.ndarray:
        return t.detach().contiguous().numpy()

    B, J = theta.shape[:2]
    pre, post, dirs, pos = k["pre"], k["post"], k["directions"], k["position"]
    pre = pre if pre.ndim == 4 else pre[None]
    post = post if post.ndim == 4 else post[None]
    dirs = dirs if dirs.ndim == 3 else dirs[None]
    pos = pos if pos.ndim == 2 else pos[None]
    for name, c in (("pre", pre), ("post", post), ("directions", dirs), ("position", pos)):
        if c.shape[0] not in (1, B):  # the kernel reads row b, or row 0 of a shared constant
            raise ShapeError(f"constant {name} has {c.shape[0]} rows; one shared, or one per body ({B})")
    out = np.empty((B, J, 3, 4), dtype=arr(x0).dtype)
    _kernel(arr(torch.cos(theta)), arr(torch.sin(theta)), arr(x0), arr(lengths), arr(pre), arr(post), arr(k["p0"]),
            arr(k["pc"]), arr(k["ps"]), arr(dirs), arr(k["length_index"]), arr(k["translation"]), arr(pos),
            arr(k["parent_row"]), arr(k["unorder"]), out)
    return torch.from_numpy(out)
