"""Small argument checks shared by all modules (typed errors, never ``assert``)."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from motionbase.errors import DeviceError, DTypeError, ShapeError

__all__ = ["check_tensor", "check_same_device", "check_floating", "broadcast_shapes"]


def broadcast_shapes(*shapes: Sequence[int]) -> torch.Size:
    """The broadcast of ``shapes`` (``torch.broadcast_shapes``' result), computed by numpy.

    ``torch.broadcast_shapes``' first call in a process imports ``torch.fx.experimental.symbolic_shapes``
    and sympy (0.36 s measured), paid by every command that builds a camera; numpy's is free.

    Raises:
        ShapeError: the shapes do not broadcast (the caller names them in its own message).
    """
    try:
        return torch.Size(np.broadcast_shapes(*(tuple(int(n) for n in s) for s in shapes)))
    except ValueError:
        raise ShapeError(f"shapes {', '.join(str(tuple(s)) for s in shapes)} do not broadcast") from None


def check_tensor(
    x: object,
    name: str,
    shape: Sequence[int | str | None] | None = None,
    min_ndim: int | None = None,
    trailing: Sequence[int | None] | None = None,
) -> torch.Tensor:
    """Check that ``x`` is a tensor with the expected shape and return it.

    Args:
        x: the object to check.
        name: argument name used in the error message.
        shape: full expected shape; ``None`` or a string entry (a symbol such as ``"N"``) matches
            any size at that position.
        min_ndim: at least this many dimensions.
        trailing: expected sizes of the last ``len(trailing)`` dimensions (``None`` = any).

    Raises:
        DTypeError: ``x`` is not a tensor.
        ShapeError: the shape does not match; the message gives the actual shape.
    """
    if not isinstance(x, torch.Tensor):
        raise DTypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if shape is not None:
        if x.ndim != len(shape) or any(
            isinstance(s, int) and s != d for s, d in zip(shape, x.shape)
        ):
            want = "(" + ", ".join(str(s) for s in shape) + ")"  # the message is built only when it is raised
            raise ShapeError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if min_ndim is not None and x.ndim < min_ndim:
        raise ShapeError(f"{name} must have at least {min_ndim} dimensions, got shape {tuple(x.shape)}")
    if trailing is not None:
        k = len(trailing)
        if x.ndim < k or any(s is not None and s != d for s, d in zip(trailing, x.shape[x.ndim - k:])):
            want = "(..., " + ", ".join("*" if s is None else str(s) for s in trailing) + ")"
            raise ShapeError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    return x


def check_floating(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`DTypeError` unless ``x`` has a floating-point dtype."""
    if not x.is_floating_point():
        raise DTypeError(f"{name} must be a floating-point tensor, got {x.dtype}")
    return x


def check_same_device(*named: tuple[str, torch.Tensor]) -> None:
    """Raise :class:`DeviceError` unless all the named tensors are on one device."""
    if not named:
        return
    first_name, first = named[0]
    for n, t in named[1:]:
        if t.device != first.device:
            raise DeviceError(
                f"{n} is on {t.device} but {first_name} is on {first.device}; move them to one device"
            )
