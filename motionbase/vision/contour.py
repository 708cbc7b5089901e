"""Contour points of an image silhouette: the query shape of the shape-context matching.

:func:`mask_contour_points` takes a binary mask (any nonzero pixel is the person), finds the
external contours with OpenCV (``cv2.findContours``, ``RETR_EXTERNAL``, ``CHAIN_APPROX_NONE``: every
boundary pixel, holes ignored), keeps the one of largest enclosed area and resamples it evenly by
arc length, as a closed curve, to exactly ``r`` points.

Conventions:

- Points are pixel coordinates ``(x, y)`` (x right = column, y down = row), with pixel centres at
  integer coordinates (OpenCV's and kornia's convention, also that of
  :mod:`motionbase.render.camera`).
- Deterministic order: the first point is the topmost contour pixel (smallest ``y``; leftmost
  among those), and the points go round **clockwise on screen** (from the start, first to the
  right along the top of the shape).
- The area of a contour is the area enclosed by the polygon through its boundary pixel centres
  (``cv2.contourArea``): about the pixel count minus half the perimeter, 0 for a one-pixel-wide line.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Union

import cv2
import numpy as np
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError

__all__ = [
    "DEFAULT_NUM_POINTS",
    "DEFAULT_MIN_AREA",
    "EmptySilhouetteError",
    "ContourBatch",
    "mask_contour_points",
    "mask_contour_points_batch",
    "largest_contour",
    "outline_points",
]

#: Default number of contour points ``r``.
DEFAULT_NUM_POINTS = 64
#: Smallest usable silhouette area in pixels^2 (the enclosed area of an 8 x 8 pixel blob is 49):
#: below it a mask is treated as holding no person.
DEFAULT_MIN_AREA = 50.0

MaskLike = Union[np.ndarray, torch.Tensor]


class EmptySilhouetteError(InputError):
    """The mask holds no silhouette (no nonzero pixel, or only blobs smaller than ``min_area``).

    Attributes:
        area: enclosed area (pixels^2) of the largest contour found, 0 when there is none.
        min_area: the threshold it fell below.
    """

    def __init__(self, message: str, area: float, min_area: float) -> None:
        super().__init__(message)
        self.area = float(area)
        self.min_area = float(min_area)


@dataclass(frozen=True)
class ContourBatch:
    """Contour points of a sequence of masks.

    Attributes:
        points: ``(T, r, 2)`` pixel coordinates ``(x, y)``; all zeros where ``valid`` is False.
        valid: ``(T,)`` bool, False for frames without a usable silhouette.
        area: ``(T,)`` enclosed area (pixels^2) of the largest contour, 0 when none.
    """

    points: torch.Tensor
    valid: torch.Tensor
    area: torch.Tensor


def _check_r(r: int) -> None:
    if isinstance(r, bool) or not isinstance(r, int) or r < 2:
        raise ConfigError(f"r must be an integer >= 2, got {r!r}")


def check_min_area(min_area: float) -> None:
    if isinstance(min_area, bool) or not isinstance(min_area, (int, float)) or not (0.0 <= min_area < np.inf):
        raise ConfigError(f"min_area must be a non-negative finite number, got {min_area!r}")


def _check_dtype(dtype: torch.dtype) -> None:
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise DTypeError(f"dtype must be a floating-point torch.dtype, got {dtype!r}")


def binary_uint8(mask: MaskLike, name: str = "mask") -> np.ndarray:
    """``mask != 0`` as a contiguous uint8 (H, W) array (computed before any narrowing cast)."""
    if isinstance(mask, torch.Tensor):
        if mask.ndim != 2:
            raise ShapeError(f"{name} must have shape (H, W), got {tuple(mask.shape)}")
        return np.ascontiguousarray((mask.detach() != 0).to(torch.uint8).cpu().numpy())
    if isinstance(mask, np.ndarray):
        if mask.ndim != 2:
            raise ShapeError(f"{name} must have shape (H, W), got {mask.shape}")
        if not (mask.dtype == np.bool_ or np.issubdtype(mask.dtype, np.number)):
            raise DTypeError(f"{name} must have a boolean or numeric dtype, got {mask.dtype}")
        return np.ascontiguousarray(mask != 0).astype(np.uint8)
    raise DTypeError(f"{name} must be a numpy array or a torch.Tensor, got {type(mask).__name__}")


def _shoelace(curve: np.ndarray) -> float:
    """Signed area of a closed polygon; positive when it runs clockwise on screen (y down)."""
    x, y = curve[:, 0], curve[:, 1]
    # A = 1/2 sum_i (x_i y_{i+1} - x_{i+1} y_i)
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _resample_closed(curve: np.ndarray, r: int) -> np.ndarray:
    """``r`` points evenly spaced by arc length along a closed polyline, the first at ``curve[0]``."""
    closed = np.concatenate([curve, curve[:1]], axis=0)
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    # s_i = sum_{k < i} |P_{k+1} - P_k|
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    # s_k = k L / r, k = 0 .. r - 1
    targets = np.arange(r, dtype=np.float64) * (total / r)
    return np.stack([np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])], axis=1)


def largest_contour(mask: MaskLike) -> tuple[Optional[np.ndarray], float]:
    """The external contour of the mask's blob of largest enclosed area (ties: longest), the blob the tracker matches.

    Shapes:
        mask: (H, W) tensor or array, non-zero = person → (contour (n, 2) float64 pixel (x, y), or
        None for a blank mask; its enclosed area in pixels², 0 for a blank mask).

    Raises:
        ShapeError: not (H, W).
        DTypeError: neither a tensor nor a numeric or boolean array.
    """
    return largest_contour_unchecked(binary_uint8(mask))


def largest_contour_unchecked(binary: np.ndarray) -> tuple[Optional[np.ndarray], float]:
    """:func:`largest_contour` of a contiguous uint8 (H, W) array, unchecked."""
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None, 0.0
    best = max(contours, key=lambda c: (cv2.contourArea(c), len(c)))
    return best[:, 0, :].astype(np.float64), float(cv2.contourArea(best))


def outline_points(curve: np.ndarray, r: int) -> np.ndarray:
    """``r`` points evenly spaced by arc length along a closed outline, in the module's order.

    The order is the one of :func:`mask_contour_points` (module docstring): clockwise on screen,
    starting at the topmost (then leftmost) point of ``curve``.

    Shapes:
        curve: (n, 2) pixel (x, y), as :func:`largest_contour` returns it → (r, 2) float64.

    Raises:
        ConfigError: ``r < 2``.
        ShapeError: ``curve`` is not an (n, 2) array with n ≥ 1.
    """
    _check_r(r)
    curve = np.asarray(curve, dtype=np.float64)
    if curve.ndim != 2 or curve.shape[1] != 2 or curve.shape[0] < 1:
        raise ShapeError(f"curve must have shape (n, 2) with n >= 1, got {curve.shape}")
    return outline_points_unchecked(curve, r)


def outline_points_unchecked(curve: np.ndarray, r: int) -> np.ndarray:
    """:func:`outline_points`, unchecked."""
    if _shoelace(curve) < 0:  # OpenCV's external contours run counter-clockwise on screen
        curve = curve[::-1]
    start = np.lexsort((curve[:, 0], curve[:, 1]))[0]  # smallest y, then smallest x
    return _resample_closed(np.roll(curve, -start, axis=0), r)


def _contour_points_np(binary: np.ndarray, r: int, min_area: float) -> tuple[Optional[np.ndarray], float]:
    curve, area = largest_contour_unchecked(binary)
    if curve is None or area < min_area:
        return None, area
    return outline_points_unchecked(curve, r), area


def mask_contour_points(
    mask: MaskLike,
    r: int = DEFAULT_NUM_POINTS,
    min_area: float = DEFAULT_MIN_AREA,
    *,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``r`` points evenly spaced along the outline of the largest blob of a binary mask.

    See the module docstring for the point order and the coordinate convention.

    Args:
        mask: silhouette; any nonzero pixel belongs to the person (bool, uint8, uint16, float...).
        r: number of points.
        min_area: smallest enclosed area (pixels^2) accepted for the largest blob.
        dtype: floating dtype of the result.

    Returns:
        the points, on the device of a torch ``mask`` (CPU for numpy).

    Shapes:
        - mask: ``(H, W)``
        - output: ``(r, 2)`` as ``(x, y)``

    Raises:
        EmptySilhouetteError: no nonzero pixel, or the largest blob's area is below ``min_area``
            (the message gives the area; the error carries ``area`` and ``min_area``).
        ShapeError: ``mask`` is not 2-D.
        DTypeError: ``mask`` is not a numpy array / tensor of a numeric or bool dtype.
        ConfigError: ``r < 2`` or a negative ``min_area``.
    """
    _check_r(r)
    check_min_area(min_area)
    _check_dtype(dtype)
    binary = binary_uint8(mask)
    points, area = _contour_points_np(binary, r, min_area)
    if points is None:
        if area == 0.0 and not binary.any():
            msg = f"no silhouette: the mask of shape {binary.shape} has no nonzero pixel (area 0 px^2)"
        else:
            msg = (f"no silhouette: the largest blob of the mask of shape {binary.shape} has area "
                   f"{area:g} px^2 < min_area={min_area:g}")
        raise EmptySilhouetteError(msg, area, min_area)
    device = mask.device if isinstance(mask, torch.Tensor) else None
    return torch.as_tensor(points, dtype=dtype, device=device)


def mask_contour_points_batch(
    masks: Union[MaskLike, Sequence[MaskLike]],
    r: int = DEFAULT_NUM_POINTS,
    min_area: float = DEFAULT_MIN_AREA,
    *,
    dtype: torch.dtype = torch.float32,
) -> ContourBatch:
    """:func:`mask_contour_points` over a sequence of masks, flagging blank frames instead of raising.

    Frames without a usable silhouette get ``valid = False`` and zero points, so a tracker can skip
    them.

    Shapes:
        - masks: ``(T, H, W)`` array/tensor, or a sequence of ``T`` masks ``(H, W)`` (sizes may differ)
        - output: :class:`ContourBatch` with ``points (T, r, 2)``, ``valid (T,)``, ``area (T,)``
    """
    _check_r(r)
    check_min_area(min_area)
    _check_dtype(dtype)
    if isinstance(masks, (np.ndarray, torch.Tensor)):
        if masks.ndim != 3:
            raise ShapeError(f"masks must have shape (T, H, W), got {tuple(masks.shape)}")
        frames = [masks[i] for i in range(masks.shape[0])]
    elif isinstance(masks, (list, tuple)):
        frames = list(masks)
    else:
        raise DTypeError(
            f"masks must be a (T, H, W) array/tensor or a sequence of masks, got {type(masks).__name__}"
        )
    device = masks.device if isinstance(masks, torch.Tensor) else None
    points = np.zeros((len(frames), r, 2), dtype=np.float64)
    valid = np.zeros(len(frames), dtype=bool)
    area = np.zeros(len(frames), dtype=np.float64)
    for i, frame in enumerate(frames):
        pts, area[i] = _contour_points_np(binary_uint8(frame, f"masks[{i}]"), r, min_area)
        if pts is not None:
            points[i], valid[i] = pts, True
    return ContourBatch(
        points=torch.as_tensor(points, dtype=dtype, device=device),
        valid=torch.as_tensor(valid, device=device),
        area=torch.as_tensor(area, dtype=dtype, device=device),
    )
