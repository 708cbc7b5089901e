"""The overlay video's frames: the person cropped from the input with the model over it, and a 3D panel.

A camera's view cannot show errors in depth, so every frame of ``overlay.mp4`` has, beside the
input cropped around the person (upscaled to a readable size, the model's outline and skeleton over
it, the frame index, the cost and the lost / re-initialised / clipped flags), a panel with two
orthographic views of the recovered body in the camera frame (metres):

* **top** (above the scene, the camera at the bottom edge looking up the panel): X across, depth Z up
  the panel; the root's path so far, the skeleton, and an arrow where the body faces;
* **side** (90° from the camera, from its right): depth Z across (away from the camera to the
  right), height up; the ground line and the skeleton.

Both views keep one scale and one window for the whole sequence (:func:`panel_bounds`), on a grid
of :data:`GRID_STEP`. A ground truth (a rendered ``--trial``) is drawn in a second colour.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

from motionbase.errors import ShapeError

__all__ = ["PanelBounds", "panel_bounds", "top_view_pixel", "side_view_pixel", "scene_panel", "crop_window",
           "annotate", "side_by_side", "GRID_STEP", "TRACKED_BGR", "TRUTH_BGR", "PATH_BGR", "READABLE_HEIGHT"]

#: Grid spacing of the panel's views, metres.
GRID_STEP = 0.5
#: Colours (BGR): the tracked body, the ground truth, the root's path.
TRACKED_BGR = (40, 40, 230)
TRUTH_BGR = (230, 140, 30)
PATH_BGR = (60, 200, 60)
#: Crops of small inputs are upscaled to at least this many rows.
READABLE_HEIGHT = 360


@dataclass(frozen=True)
class PanelBounds:
    """The windows of the two views (camera frame, metres): one square-pixel scale for both.

    Attributes:
        x: (min, max) across the top view. z: (min, max) of depth (both views).
        y: (min, max) of the camera frame's y (down) in the side view.
    """

    x: tuple[float, float]
    z: tuple[float, float]
    y: tuple[float, float]


def panel_bounds(points: np.ndarray, ground_y: Optional[float] = None, margin: float = 0.5) -> PanelBounds:
    """Windows that hold every point (the joints of all frames, tracked and true) with ``margin`` metres.

    ``ground_y``: the ground's y in the camera frame (it is drawn, so it is kept in view).

    Shapes:
        points: (..., 3) camera frame → PanelBounds.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(-1)]
    if p.shape[0] == 0:
        p = np.array([[0.0, 0.0, 5.0]])
    lo, hi = p.min(0) - margin, p.max(0) + margin
    if ground_y is not None and math.isfinite(ground_y):
        hi[1] = max(hi[1], ground_y + 0.1)
    return PanelBounds(x=(float(lo[0]), float(hi[0])), z=(float(lo[2]), float(hi[2])), y=(float(lo[1]), float(hi[1])))


def _scale(b: PanelBounds, width: int, height: int) -> float:
    """Pixels per metre that fit both views (each ``height`` rows) into the panel."""
    return min(width / max(b.x[1] - b.x[0], 1e-6), width / max(b.z[1] - b.z[0], 1e-6),
               height / max(b.z[1] - b.z[0], 1e-6), height / max(b.y[1] - b.y[0], 1e-6))


def top_view_pixel(p: np.ndarray, b: PanelBounds, width: int, height: int) -> np.ndarray:
    """Pixel (column, row) of camera-frame points in the top view (depth grows up the view).

    Shapes:
        p: (..., 3) → (..., 2) float pixels.
    """
    s = _scale(b, width, height)
    p = np.asarray(p, dtype=float)
    cx = width / 2 - s * (b.x[0] + b.x[1]) / 2
    u = cx + s * p[..., 0]
    v = height / 2 + s * ((b.z[0] + b.z[1]) / 2 - p[..., 2])
    return np.stack([u, v], -1)


def side_view_pixel(p: np.ndarray, b: PanelBounds, width: int, height: int) -> np.ndarray:
    """Pixel (column, row) of camera-frame points in the side view (depth to the right, up is up).

    Shapes:
        p: (..., 3) → (..., 2) float pixels.
    """
    s = _scale(b, width, height)
    p = np.asarray(p, dtype=float)
    u = width / 2 + s * (p[..., 2] - (b.z[0] + b.z[1]) / 2)
    v = height / 2 + s * (p[..., 1] - (b.y[0] + b.y[1]) / 2)
    return np.stack([u, v], -1)


def _grid(img: np.ndarray, origin: np.ndarray, s: float) -> None:
    h, w = img.shape[:2]
    step = GRID_STEP * s
    if step < 4:
        return
    for k in range(-int(w / step) - 2, int(w / step) + 3):
        x = int(round(origin[0] + k * step))
        if 0 <= x < w:
            cv2.line(img, (x, 0), (x, h - 1), (55, 55, 55), 1)
    for k in range(-int(h / step) - 2, int(h / step) + 3):
        y = int(round(origin[1] + k * step))
        if 0 <= y < h:
            cv2.line(img, (0, y), (w - 1, y), (55, 55, 55), 1)


def _skeleton(img: np.ndarray, pix: np.ndarray, parents: Sequence[int], colour, thickness: int = 2) -> None:
    if not np.isfinite(pix).all():
        return
    q = np.round(pix).astype(int)
    for c, p in enumerate(parents):
        if p >= 0:
            cv2.line(img, tuple(q[p]), tuple(q[c]), colour, thickness, cv2.LINE_AA)


def scene_panel(joints: np.ndarray, parents: Sequence[int], path: np.ndarray, heading: float, bounds: PanelBounds,
                size: tuple[int, int], ground_y: Optional[float] = None, truth: Optional[np.ndarray] = None,
                truth_path: Optional[np.ndarray] = None) -> np.ndarray:
    """The panel of one frame: the top view over the side view (module docstring).

    Args:
        joints: the body's joints in the camera frame (absolute, metres).
        parents: each joint's parent (−1 for the root).
        path: the root's positions so far (camera frame); NaN rows are left out.
        heading: the body's heading (0 faces the camera, π/2 walks to the image right).
        bounds: the sequence's :func:`panel_bounds`.
        size: (H, W) of the whole panel; each view is H/2 rows.
        ground_y: the ground's y in the camera frame (the camera's height), drawn in the side view.
        truth, truth_path: the true joints and root path, in :data:`TRUTH_BGR`.

    Shapes:
        joints: (J, 3); path: (t, 3); truth: (J, 3) → (H, W, 3) uint8 BGR.
    """
    H, W = size
    h = H // 2
    if np.asarray(joints).shape[-1] != 3:
        raise ShapeError(f"joints must be (J, 3), got {np.asarray(joints).shape}")
    top = np.full((h, W, 3), 25, np.uint8)
    side = np.full((H - h, W, 3), 25, np.uint8)
    s = _scale(bounds, W, h)
    _grid(top, top_view_pixel(np.zeros(3), bounds, W, h), s)
    _grid(side, side_view_pixel(np.zeros(3), bounds, W, H - h), s)
    cam = top_view_pixel(np.zeros(3), bounds, W, h)
    if 0 <= cam[0] < W and 0 <= cam[1] < h:
        cv2.drawMarker(top, tuple(np.round(cam).astype(int)), (200, 200, 200), cv2.MARKER_TRIANGLE_UP, 10, 2)
    if ground_y is not None and math.isfinite(ground_y):
        g = int(round(side_view_pixel(np.array([0.0, ground_y, 0.0]), bounds, W, H - h)[1]))
        cv2.line(side, (0, g), (W - 1, g), (120, 120, 120), 2)
    for pts, colour in ((truth_path, TRUTH_BGR), (path, PATH_BGR)):
        if pts is None:
            continue
        pts = np.asarray(pts, float)
        pts = pts[np.isfinite(pts).all(-1)]
        if pts.shape[0] >= 2:
            q = np.round(top_view_pixel(pts, bounds, W, h)).astype(np.int32)
            cv2.polylines(top, [q.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
    if truth is not None:
        _skeleton(top, top_view_pixel(truth, bounds, W, h), parents, TRUTH_BGR)
        _skeleton(side, side_view_pixel(truth, bounds, W, H - h), parents, TRUTH_BGR)
    j = np.asarray(joints, float)
    _skeleton(top, top_view_pixel(j, bounds, W, h), parents, TRACKED_BGR)
    _skeleton(side, side_view_pixel(j, bounds, W, H - h), parents, TRACKED_BGR)
    if np.isfinite(j[0]).all() and math.isfinite(heading):
        # facing direction in the camera frame: (sin h, 0, −cos h)
        tip = j[0] + 0.5 * np.array([math.sin(heading), 0.0, -math.cos(heading)])
        a, b = top_view_pixel(np.stack([j[0], tip]), bounds, W, h)
        cv2.arrowedLine(top, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), TRACKED_BGR, 2,
                        cv2.LINE_AA, tipLength=0.3)
    for img, label in ((top, "top"), (side, "side")):
        cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (210, 210, 210), 1, cv2.LINE_AA)
    return np.concatenate([top, side], axis=0)


def crop_window(boxes: Sequence[Optional[tuple[float, float, float, float]]], image_size: tuple[int, int],
                margin: float = 0.3) -> tuple[tuple[int, int], list[tuple[int, int]]]:
    """A crop of one size for the whole sequence, around the person on each frame.

    The size is the largest silhouette box grown by ``margin`` of its size on each side (at most
    the image); each frame's crop is centred on its box (the previous one where there is none) and
    kept inside the image.

    Shapes:
        boxes: T × (x_min, y_min, x_max, y_max) or None → ((h, w), T × (x0, y0) top-left corners).
    """
    H, W = image_size
    known = [b for b in boxes if b is not None]
    if not known:
        return (H, W), [(0, 0)] * len(boxes)
    bw = max(b[2] - b[0] + 1 for b in known)
    bh = max(b[3] - b[1] + 1 for b in known)
    w = int(min(W, math.ceil(bw * (1 + 2 * margin)) + 8))
    h = int(min(H, math.ceil(bh * (1 + 2 * margin)) + 8))
    corners, centre = [], (0.5 * (known[0][0] + known[0][2]), 0.5 * (known[0][1] + known[0][3]))
    for b in boxes:
        if b is not None:
            centre = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))
        x0 = int(round(min(max(centre[0] - w / 2, 0), W - w)))
        y0 = int(round(min(max(centre[1] - h / 2, 0), H - h)))
        corners.append((x0, y0))
    return (h, w), corners


def annotate(img: np.ndarray, lines: Sequence[str], flags: Sequence[tuple[str, tuple[int, int, int]]] = ()) -> np.ndarray:
    """Text in the top-left corner (white on a dark band) and coloured flags below it, in place."""
    y = 4
    for text in lines:
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        cv2.rectangle(img, (2, y), (8 + tw, y + th + 8), (0, 0, 0), -1)
        cv2.putText(img, text, (5, y + th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        y += th + 10
    x = 4
    for text, colour in flags:
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 2)
        cv2.rectangle(img, (x, y), (x + tw + 8, y + th + 8), colour, -1)
        cv2.putText(img, text, (x + 4, y + th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        x += tw + 14
    return img


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The two images next to each other, the shorter padded at the bottom (BGR uint8)."""
    h = max(left.shape[0], right.shape[0])
    pad = lambda im: cv2.copyMakeBorder(im, 0, h - im.shape[0], 0, 0, cv2.BORDER_CONSTANT)  # noqa: E731
    return np.concatenate([pad(left), pad(right)], axis=1)
