"""The compact base space: a PCA of pose vectors (paper Sec. 3.2, eq. 1).

A pose vector ``X(t)`` (the ``D`` joint angles of the body model) is written as

    X(t) = X_m + x(t) · Θ_p                                            (paper eq. 1)

with ``X_m`` the mean pose of the training frames, ``Θ_p`` (p, D) the first ``p`` principal
directions (rows) and ``x(t)`` the ``p``-dimensional base-space coordinate. The module works on generic
``(T, D)`` tensors; it knows nothing of skeletons or mocap files.

Besides :class:`BaseSpace` this file holds a few private helpers shared by the other modules of
``motionbase.space`` (sequence-list validation, generator handling, loading buffers whose fitted
size is only known after ``fit``).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import torch
from torch import nn

from motionbase._validation import check_floating, check_same_device, check_tensor
from motionbase.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    InputError,
    MotionbaseError,
    ShapeError,
)

__all__ = ["BaseSpace", "NotFittedError"]

#: dtypes the fitting routines accept (torch.linalg has no half-precision SVD / lstsq).
LINALG_DTYPES = (torch.float32, torch.float64)

#: slack, in units of the dtype's machine epsilon, when comparing a cumulative variance ratio with
#: the requested fraction (so ``variance=1.0`` is reached despite rounding of the cumulative sum).
_RATIO_SLACK_EPS = 64.0


class NotFittedError(MotionbaseError, RuntimeError):
    """A model was used before ``fit`` (or ``load_state_dict``) gave it its parameters."""


# --------------------------------------------------------------------------------------------
# private helpers shared by motionbase.space
# --------------------------------------------------------------------------------------------


def as_sequences(
    X: torch.Tensor | Sequence[torch.Tensor],
    name: str,
    dim: int | None = None,
    min_frames: int = 1,
    dtypes: Iterable[torch.dtype] | None = LINALG_DTYPES,
) -> list[torch.Tensor]:
    """Validate one ``(T, D)`` tensor or a non-empty list of ``(T_i, D)`` tensors; return a list.

    All tensors must be floating point, finite, of one dtype and device and of one width ``D``
    (``dim`` when given) and have at least ``min_frames`` rows.

    Raises:
        ShapeError, DTypeError, DeviceError, InputError: with the offending index and shape.
    """
    if isinstance(X, torch.Tensor):
        seqs, names = [X], [name]
    elif isinstance(X, (list, tuple)):
        if len(X) == 0:
            raise ShapeError(f"{name} must be a (T, D) tensor or a non-empty list of them, got an empty list")
        seqs, names = list(X), [f"{name}[{i}]" for i in range(len(X))]
    else:
        raise DTypeError(
            f"{name} must be a torch.Tensor or a list of tensors, got {type(X).__name__}"
        )
    want = dim
    for s, n in zip(seqs, names):
        check_tensor(s, n, shape=("T", "D" if want is None else want))
        check_floating(s, n)
        if dtypes is not None and s.dtype not in tuple(dtypes):
            raise DTypeError(f"{n} must be float32 or float64, got {s.dtype}")
        if s.shape[0] < min_frames:
            raise ShapeError(
                f"{n} needs at least {min_frames} frames, got shape {tuple(s.shape)}"
            )
        if want is None:
            want = s.shape[1]
        if s.dtype != seqs[0].dtype:
            raise DTypeError(f"{n} has dtype {s.dtype} but {names[0]} has {seqs[0].dtype}")
        check_same_device((names[0], seqs[0]), (n, s))
        if not bool(torch.isfinite(s).all()):
            raise InputError(f"{n} contains NaN or infinite values")
    return seqs


def check_like(x: torch.Tensor, name: str, ref: torch.Tensor, what: str) -> None:
    """Raise unless ``x`` has the dtype and device of the model buffer ``ref``."""
    check_floating(x, name)
    if x.dtype != ref.dtype:
        raise DTypeError(
            f"{name} has dtype {x.dtype} but the {what} is {ref.dtype}; convert one of them "
            f"(e.g. model.to({x.dtype}))"
        )
    if x.device != ref.device:
        raise DeviceError(
            f"{name} is on {x.device} but the {what} is on {ref.device}; move them to one device"
        )


def check_generator(generator: object, name: str = "generator") -> torch.Generator:
    """Raise :class:`DTypeError` unless ``generator`` is a ``torch.Generator``."""
    if not isinstance(generator, torch.Generator):
        raise DTypeError(
            f"{name} must be a torch.Generator (motionbase never uses the global RNG), "
            f"got {type(generator).__name__}"
        )
    return generator


def check_int(value: object, name: str, minimum: int) -> int:
    """Raise :class:`ConfigError` unless ``value`` is an ``int`` (not bool) ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value}")
    return value


class ResizeOnLoad(nn.Module):
    """Base class: buffers listed in ``_resizable`` take the size found in a loaded state dict.

    A model such as :class:`BaseSpace` only knows its buffer sizes after ``fit``; a freshly built
    instance has empty buffers. Loading a state dict first resizes those buffers to the stored
    shapes (keeping their device; an empty buffer takes the stored dtype, a non-empty one keeps its
    own, as ``nn.Module`` does), then lets ``nn.Module`` copy the values as usual.
    """

    _resizable: tuple[str, ...] = ()

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        for name in self._resizable:
            key = prefix + name
            stored = state_dict.get(key)
            current = self._buffers.get(name)
            if isinstance(stored, torch.Tensor) and current is not None and stored.shape != current.shape:
                # an empty (never fitted) buffer has no meaningful dtype yet: adopt the stored one
                dtype = stored.dtype if current.numel() == 0 else current.dtype
                self._buffers[name] = torch.zeros(stored.shape, dtype=dtype, device=current.device)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )


# --------------------------------------------------------------------------------------------
# BaseSpace
# --------------------------------------------------------------------------------------------


def _svd_flip_rows(vh: torch.Tensor) -> torch.Tensor:
    """Deterministic signs (scikit-learn's ``svd_flip`` with ``u_based_decision=False``).

    Each row of ``vh`` is multiplied by the sign of its largest-magnitude entry, so that entry is
    positive.

    Shapes:
        vh: (k, D) -> (k, D)
    """
    idx = vh.abs().argmax(dim=1, keepdim=True)
    signs = torch.sign(torch.gather(vh, 1, idx))
    signs = torch.where(signs == 0, torch.ones_like(signs), signs)
    return vh * signs


class BaseSpace(ResizeOnLoad):
    """PCA base space of pose vectors (paper eq. 1): ``X = X_m + x Θ_p``, ``x = (X − X_m) Θ_pᵀ``.

    Build it with exactly one of ``n_components`` (the base-space dimension ``p``; the paper uses 5)
    or ``variance`` (a fraction in (0, 1]: the smallest ``p`` whose cumulative explained-variance
    ratio reaches it), then call :meth:`fit`. ``forward`` is :meth:`project`.

    Fitted buffers (saved in the state dict):
        mean: (D,) the mean pose ``X_m``.
        basis: (p, D) ``Θ_p``, orthonormal rows, deterministic signs (the largest-magnitude entry
            of each row is positive).
        explained_variance: (k,) variance along each of the ``k = min(T, D)`` principal
            directions (``S² / (T − 1)``), not only the kept ``p``.
        explained_variance_ratio: (k,) the same divided by the total variance.

    State dicts: a freshly built ``BaseSpace()`` (any arguments) has empty buffers; its
    ``load_state_dict`` resizes them to the stored sizes (and, being empty, takes the stored
    dtype), so a fitted space round-trips through ``state_dict`` / ``load_state_dict`` without
    refitting. The loaded sizes win over the constructor's ``n_components`` (which only matters to
    ``fit``).

    Args:
        n_components: base-space dimension ``p`` (>= 1).
        variance: fraction of the total variance to keep, in (0, 1].

    Raises:
        ConfigError: neither or both arguments given, or a value out of range.

    Shapes:
        project: (..., D) -> (..., p)
        reconstruct: (..., p) -> (..., D)
    """

    _resizable = ("mean", "basis", "explained_variance", "explained_variance_ratio")

    mean: torch.Tensor
    basis: torch.Tensor
    explained_variance: torch.Tensor
    explained_variance_ratio: torch.Tensor

    def __init__(self, n_components: int | None = None, variance: float | None = None):
        super().__init__()
        if (n_components is None) == (variance is None):
            raise ConfigError(
                "BaseSpace needs exactly one of n_components (an int p) or variance (a fraction "
                f"in (0, 1]), got n_components={n_components!r}, variance={variance!r}"
            )
        if n_components is not None:
            check_int(n_components, "n_components", 1)
        else:
            if isinstance(variance, bool) or not isinstance(variance, (int, float)):
                raise ConfigError(f"variance must be a float in (0, 1], got {variance!r}")
            if not 0.0 < float(variance) <= 1.0:
                raise ConfigError(f"variance must be a fraction in (0, 1], got {variance}")
            variance = float(variance)
        self.requested_components = n_components
        self.variance = variance
        self.register_buffer("mean", torch.zeros(0))
        self.register_buffer("basis", torch.zeros(0, 0))
        self.register_buffer("explained_variance", torch.zeros(0))
        self.register_buffer("explained_variance_ratio", torch.zeros(0))

    # ---------------------------------------------------------------- fitted attributes
    @property
    def is_fitted(self) -> bool:
        """Whether the space has a basis (from :meth:`fit` or ``load_state_dict``)."""
        return self.basis.numel() > 0

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                "this BaseSpace is not fitted yet; call fit(X) or load_state_dict(...) first"
            )

    @property
    def n_components(self) -> int:
        """The base-space dimension ``p`` (fitted value; before fitting, the requested one)."""
        if self.is_fitted:
            return int(self.basis.shape[0])
        if self.requested_components is not None:
            return self.requested_components
        raise NotFittedError(
            f"n_components is chosen by fit() for variance={self.variance}; call fit(X) first"
        )

    @property
    def dim(self) -> int:
        """The pose dimension ``D`` the space was fitted on."""
        self._require_fitted()
        return int(self.mean.shape[0])

    @property
    def cumulative_variance_ratio(self) -> torch.Tensor:
        """Cumulative explained-variance ratio, shape (k,); ``100 ×`` its first 5 is paper Table 1."""
        self._require_fitted()
        return torch.cumsum(self.explained_variance_ratio, dim=0)

    # ---------------------------------------------------------------- fit
    def fit(self, X: torch.Tensor | Sequence[torch.Tensor]) -> "BaseSpace":
        """Fit mean and basis on pose vectors; several trials/subjects in a list are pooled.

        Args:
            X: (T, D) tensor or list of (T_i, D) tensors, float32/float64, finite.

        Returns:
            self, with buffers in X's dtype and on X's device.

        Raises:
            ShapeError: not (T, D), widths differ, or fewer than 2 frames in total.
            ConfigError: ``p > min(T, D)``.
            InputError: non-finite values, or all frames identical (zero variance).

        Shapes:
            X: (T, D) or [(T_i, D), ...]
        """
        seqs = as_sequences(X, "X")
        data = torch.cat(seqs, dim=0) if len(seqs) > 1 else seqs[0]
        T, D = data.shape
        if T < 2:
            raise ShapeError(f"fit needs at least 2 frames in total, got X of shape {tuple(data.shape)}")
        k = min(T, D)
        if self.requested_components is not None and self.requested_components > k:
            raise ConfigError(
                f"n_components p={self.requested_components} exceeds min(T, D) = min({T}, {D}) = {k}: "
                f"a {T}-frame, {D}-D data set has at most {k} principal directions"
            )
        mean = data.mean(dim=0)
        centred = data - mean
        _, s, vh = torch.linalg.svd(centred, full_matrices=False)
        vh = _svd_flip_rows(vh)
        # variance along each principal direction: S² / (T − 1)
        var = s.square() / (T - 1)
        total = var.sum()
        if not bool(total > 0):
            raise InputError(f"X has zero variance (all {T} frames are identical); no base space exists")
        ratio = var / total
        if self.requested_components is not None:
            p = self.requested_components
        else:
            cum = torch.cumsum(ratio, dim=0)
            slack = _RATIO_SLACK_EPS * torch.finfo(data.dtype).eps
            # smallest p with cum[p - 1] >= variance: count the entries still below it, plus one
            below = torch.searchsorted(cum, torch.tensor([self.variance - slack], dtype=cum.dtype, device=cum.device))
            p = min(int(below.item()) + 1, k)
        self.mean = mean.contiguous()
        self.basis = vh[:p].contiguous()
        self.explained_variance = var.contiguous()
        self.explained_variance_ratio = ratio.contiguous()
        return self

    # ---------------------------------------------------------------- maps
    def project(self, X: torch.Tensor) -> torch.Tensor:
        """Base-space coordinates ``x = (X − X_m) Θ_pᵀ`` (inverse of paper eq. 1).

        Args:
            X: pose vectors (..., D), in the space's dtype and on its device.

        Shapes:
            X: (..., D) -> (..., p)
        """
        self._require_fitted()
        check_tensor(X, "X", trailing=(self.dim,))
        check_like(X, "X", self.basis, "base space")
        # x = (X − X_m) Θ_pᵀ
        return (X - self.mean) @ self.basis.transpose(0, 1)

    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Pose vectors from base-space coordinates, paper eq. 1.

        Args:
            x: base-space coordinates (..., p).

        Shapes:
            x: (..., p) -> (..., D)
        """
        self._require_fitted()
        check_tensor(x, "x", trailing=(self.n_components,))
        check_like(x, "x", self.basis, "base space")
        # X = X_m + x Θ_p                                                   (paper eq. 1)
        return self.mean + x @ self.basis

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`project`.

        Shapes:
            X: (..., D) -> (..., p)
        """
        return self.project(X)

    def extra_repr(self) -> str:
        if self.is_fitted:
            return f"dim={self.dim}, n_components={self.n_components}"
        if self.requested_components is not None:
            return f"n_components={self.requested_components}, not fitted"
        return f"variance={self.variance}, not fitted"
