"""Overlays of tracked poses on the input silhouettes, and their silhouette overlap (IoU).

The likelihood renders the model on its own canvas (shape contexts ignore position and scale), so
to draw it over the image the model is aligned to the silhouette by the similarity that maps its
contour points' centroid and mean pairwise distance onto the silhouette's.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from motionbase.errors import ShapeError
from motionbase.render.silhouette import render_silhouette
from motionbase.vision.contour import EmptySilhouetteError, mask_contour_points

__all__ = ["AlignedModel", "align_model", "shift_aligned", "overlay_frame", "write_video", "silhouette_iou"]


def _mean_pairwise_distance(p: torch.Tensor) -> torch.Tensor:
    d = torch.cdist(p, p)
    n = p.shape[-2]
    return d.sum((-1, -2)) / (n * (n - 1))


@dataclass(frozen=True)
class AlignedModel:
    """The model's segments (and joints) mapped into image pixels.

    Shapes:
        a, b: (S, 2); radius: (S,); joints: (J, 2).
    """

    a: torch.Tensor
    b: torch.Tensor
    radius: torch.Tensor
    joints: torch.Tensor


def align_model(likelihood, x: torch.Tensor, heading: torch.Tensor, mask) -> AlignedModel | None:
    """Map the model at (x, heading) onto the silhouette of ``mask``; ``None`` for a blank mask."""
    try:
        target = mask_contour_points(mask, r=likelihood.settings.n_points, dtype=likelihood.model.dtype)
    except EmptySilhouetteError:
        return None
    with torch.no_grad():
        x1, h1 = x.reshape(1, -1), heading.reshape(1)
        a, b, rad = likelihood.segments(x1, h1)
        pts = likelihood.contour(x1, h1)[0]
        joints = likelihood.camera.project(likelihood.model.joints(x1, h1))[0]
        target = target.to(pts)
        # s = d̄_image / d̄_model,  t = c_image − s c_model
        s = _mean_pairwise_distance(target) / _mean_pairwise_distance(pts).clamp_min(1e-9)
        t = target.mean(0) - s * pts.mean(0)
        return AlignedModel(a=a[0] * s + t, b=b[0] * s + t, radius=rad[0] * s, joints=joints * s + t)


def shift_aligned(aligned: AlignedModel, dx: float, dy: float) -> AlignedModel:
    """The aligned model moved by ``(dx, dy)`` pixels (into a crop's coordinates)."""
    d = torch.tensor([dx, dy], dtype=aligned.a.dtype, device=aligned.a.device)
    return AlignedModel(a=aligned.a + d, b=aligned.b + d, radius=aligned.radius, joints=aligned.joints + d)


def silhouette_iou(aligned: AlignedModel | None, mask) -> float:
    """Intersection over union of the aligned model's silhouette and the mask (0 when blank)."""
    m = np.asarray(mask.cpu() if isinstance(mask, torch.Tensor) else mask) != 0
    if aligned is None:
        return 0.0
    sil = render_silhouette(aligned.a[None], aligned.b[None], aligned.radius[None], m.shape)[0] > 0.5
    s = sil.cpu().numpy()
    union = np.logical_or(s, m).sum()
    return float(np.logical_and(s, m).sum() / union) if union else 0.0


def _background(image) -> np.ndarray:
    """A BGR uint8 canvas: a mask (H, W) in grey on black, an RGB frame (H, W, 3) as it is."""
    a = np.asarray(image.cpu() if isinstance(image, torch.Tensor) else image)
    if a.ndim == 3 and a.shape[2] == 3:
        return np.ascontiguousarray(a[..., ::-1]).astype(np.uint8)  # RGB → BGR
    if a.ndim != 2:
        raise ShapeError(f"the background must be a mask (H, W) or an RGB frame (H, W, 3), got shape {a.shape}")
    return np.dstack([(a != 0).astype(np.uint8) * 110] * 3)


def overlay_frame(background, aligned: AlignedModel | None, parents: Sequence[int], scale: int = 2) -> np.ndarray:
    """BGR image: the background (a mask in grey, or the video's RGB frame) upscaled by ``scale``,
    the model's silhouette tinted and outlined in red, its skeleton in green.

    Shapes:
        background: (H, W) mask or (H, W, 3) uint8 RGB → (scale·H, scale·W, 3) uint8 BGR.
    """
    img = _background(background)
    h, w = img.shape[:2]
    img = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    if aligned is not None:
        with torch.no_grad():
            sil = render_silhouette(aligned.a[None] * scale + (scale - 1) / 2, aligned.b[None] * scale + (scale - 1) / 2,
                                    aligned.radius[None] * scale, (h * scale, w * scale))[0] > 0.5
        sil_u8 = sil.cpu().numpy().astype(np.uint8)
        tint = img.copy()
        tint[sil_u8 > 0] = (0.5 * tint[sil_u8 > 0] + np.array([0, 0, 120])).astype(np.uint8)
        img = tint
        contours, _ = cv2.findContours(sil_u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (40, 40, 255), 1)
        j = (aligned.joints.cpu().numpy() * scale + (scale - 1) / 2).round().astype(int)
        for c, p in enumerate(parents):
            if p >= 0:
                cv2.line(img, tuple(j[p]), tuple(j[c]), (60, 220, 60), 1, cv2.LINE_AA)
    return img


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write BGR frames as an MP4 video; when no encoder is available, as PNG frames in a folder.

    Returns the video file, or the folder of PNG frames.
    """
    path = Path(path)
    if len(frames) == 0:
        raise ValueError("no frames to write")
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    ok = writer.isOpened()
    if ok:
        for f in frames:
            writer.write(f)
        writer.release()
        ok = path.is_file() and path.stat().st_size > 0
    if ok:
        return path
    folder = path.with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame{i:05d}.png"), f)
    return folder
