"""One observation per frame: everything the tracker reads from a silhouette mask, measured once.

:func:`observe` finds the outline of the mask's person (the blob of largest enclosed area,
:func:`motionbase.vision.contour.largest_contour`) once, and derives from it every measurement the
tracker uses: the likelihood's query (``r`` contour points and their shape contexts), the blob's
area, bounding box, image height, foot point (bottom centre) and centroid, and the image borders
the outline runs along. The likelihood, the root's path through the scene
(:mod:`motionbase.track.trajectory`) and the direction of travel all read this one record.
:func:`bottom_profile` gives the mask's lowest row in each column, where the feet touch down
(:attr:`~motionbase.track.tracker.TrackerSettings.feet_weight` reads it).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np
import torch

from motionbase.errors import ConfigError
from motionbase.track.likelihood import Query
from motionbase.vision.contour import DEFAULT_MIN_AREA, MaskLike, binary_uint8, check_min_area, largest_contour_unchecked, outline_points_unchecked

__all__ = ["Observation", "observe", "bottom_profile", "CLIP_SIDES", "CLIPPED_MIN_POINTS"]

#: Image borders a silhouette can be clipped by.
CLIP_SIDES = ("left", "right", "top", "bottom")
#: A silhouette is clipped by a border when at least this many of its ``r`` contour points lie
#: within ``border`` pixels of it.
CLIPPED_MIN_POINTS = 2


@dataclass(frozen=True)
class Observation:
    """What one frame's mask shows of the person.

    Pixel coordinates are ``(x, y)`` with x right, y down and pixel centres at integers (docs/design.md §3).
    Every field but ``image_size`` and ``pixel_area`` is ``None`` (``clipped_sides`` empty) when the
    frame holds no silhouette of at least ``min_area``.

    Attributes:
        image_size: ``(H, W)`` of the mask.
        query: the likelihood's query: ``points`` (r, 2), ``descriptors`` (r, K), ``area`` () (the
            mask's non-zero pixel count).
        area: area enclosed by the person's outline, pixels² (0 when blank).
        pixel_area: non-zero pixels of the whole mask.
        bbox: ``(x_min, y_min, x_max, y_max)`` of the outline's pixel centres.
        centroid: ``(x, y)``, the area centroid of the outline polygon.
        clipped_sides: the borders (of :data:`CLIP_SIDES`) along which at least
            :data:`CLIPPED_MIN_POINTS` contour points lie within ``border`` pixels.
        clipped: whether one of them is among the sides that clip (``clip_sides`` of :func:`observe`).
        edges: the frame's own edges inside the silhouette (:func:`~motionbase.vision.edges.edge_map`)
            where the frame itself was given (:meth:`~motionbase.track.tracker.Tracker.observe_frame`),
            else None.
        bottom: (W,) float64, the mask's lowest row in each column, NaN where the column is empty
            (:func:`bottom_profile`), where the tracker weighs the feet's heights
            (:attr:`~motionbase.track.tracker.TrackerSettings.feet_weight`), else None.
    """

    image_size: tuple[int, int]
    query: Optional[Query]
    area: float
    pixel_area: float
    bbox: Optional[tuple[float, float, float, float]]
    centroid: Optional[tuple[float, float]]
    clipped_sides: tuple[str, ...]
    clipped: bool
    edges: Optional[object] = None
    bottom: Optional[torch.Tensor] = None

    @property
    def present(self) -> bool:
        """The frame holds a silhouette of at least ``min_area``."""
        return self.query is not None

    @property
    def touches_border(self) -> bool:
        """The outline reaches the first or last row or column of the image (the person is cut)."""
        if self.bbox is None:
            return False
        H, W = self.image_size
        x0, y0, x1, y1 = self.bbox
        return x0 <= 0 or y0 <= 0 or x1 >= W - 1 or y1 >= H - 1

    @property
    def height(self) -> Optional[int]:
        """Rows spanned by the person, or ``None`` when blank or cut by the top or bottom row."""
        if self.bbox is None:
            return None
        _, y0, _, y1 = self.bbox
        if y0 <= 0 or y1 >= self.image_size[0] - 1:
            return None
        return int(round(y1 - y0)) + 1

    @property
    def foot(self) -> Optional[tuple[float, float]]:
        """``(x, y)`` bottom centre of the bounding box: where the person stands on the ground."""
        if self.bbox is None:
            return None
        x0, _, x1, y1 = self.bbox
        return 0.5 * (x0 + x1), y1


def observe(mask: MaskLike, likelihood, min_area: float = DEFAULT_MIN_AREA, border: float = 1.0,
            clip_sides: Sequence[str] = ("left", "right"), bottom: bool = False) -> Observation:
    """Measure one frame's silhouette (module docstring).

    Args:
        mask: the frame's silhouette, non-zero = person.
        likelihood: the :class:`~motionbase.track.likelihood.ShapeContextLikelihood` whose query
            this is (its ``n_points``, dtype and device).
        min_area: smallest enclosed area (pixels²) that counts as a person.
        border: distance (pixels) from the border within which a contour point touches it.
        clip_sides: the borders that make a silhouette ``clipped``.
        bottom: measure the silhouette's bottom too (:attr:`Observation.bottom`, :func:`bottom_profile`).

    Shapes:
        mask: (H, W) → Observation (query points (r, 2), descriptors (r, K)).

    Raises:
        ShapeError: not (H, W). DTypeError: neither a tensor nor a numeric or boolean array.
        ConfigError: a bad ``min_area``, ``border`` or side.
    """
    check_min_area(min_area)
    if isinstance(border, bool) or not isinstance(border, (int, float)) or not 0 <= border < np.inf:
        raise ConfigError(f"border must be a finite number >= 0, got {border!r}")
    if isinstance(clip_sides, str) or not set(clip_sides) <= set(CLIP_SIDES):
        raise ConfigError(f"clip_sides must be a tuple of {CLIP_SIDES}, got {clip_sides!r}")
    binary = binary_uint8(mask)
    H, W = binary.shape
    pixel_area = float(binary.sum())
    curve, area = largest_contour_unchecked(binary)
    if curve is None or area < min_area:
        return Observation((H, W), None, float(area), pixel_area, None, None, (), False)
    model = likelihood.model
    points = torch.as_tensor(outline_points_unchecked(curve, likelihood.settings.n_points), dtype=model.dtype)
    query = likelihood.encode_points(points.to(model.device), pixel_area)
    x, y = points[:, 0], points[:, 1]
    near = {"left": x <= border, "right": x >= W - 1 - border, "top": y <= border, "bottom": y >= H - 1 - border}
    sides = tuple(s for s in CLIP_SIDES if int(near[s].sum()) >= CLIPPED_MIN_POINTS)
    m = cv2.moments(curve.astype(np.float32))
    centroid = (m["m10"] / m["m00"], m["m01"] / m["m00"]) if m["m00"] > 0 else (float(curve[:, 0].mean()), float(curve[:, 1].mean()))
    bbox = (float(curve[:, 0].min()), float(curve[:, 1].min()), float(curve[:, 0].max()), float(curve[:, 1].max()))
    return Observation((H, W), query, float(area), pixel_area, bbox, centroid, sides,
                       any(s in sides for s in clip_sides), bottom=_bottom_rows(binary != 0) if bottom else None)


def bottom_profile(mask: MaskLike) -> torch.Tensor:
    """The mask's lowest non-zero row in each column (pixel centres, y down), NaN where a column is
    empty: the bottom of the silhouette, where each foot touches down.

    Shapes:
        mask: (H, W) → (W,) float64.

    Raises:
        ShapeError: not (H, W). DTypeError: neither a tensor nor a numeric or boolean array.
    """
    return _bottom_rows(binary_uint8(mask) != 0)


def _bottom_rows(binary: np.ndarray) -> torch.Tensor:
    """:func:`bottom_profile` of a boolean (H, W) array."""
    H = binary.shape[0]
    # the last non-zero row of each column: H − 1 − (the first one of the column read upwards)
    last = H - 1 - np.argmax(binary[::-1], axis=0)
    return torch.from_numpy(np.where(binary.any(axis=0), last, np.nan).astype(np.float64))
