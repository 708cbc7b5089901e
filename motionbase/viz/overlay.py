"""Overlays of tracked poses on the input silhouettes, and their silhouette overlap (IoU).

The likelihood renders the model on its own canvas (shape contexts ignore position and scale), so
to draw it over the image the model is aligned to the silhouette by the similarity that maps its
contour points' centroid and mean pairwise distance onto the silhouette's. A refined trajectory
comes with its own placement (the similarity the refinement fitted per frame and the body's widths
it fitted over the sequence, :class:`Placement`), and is drawn and measured where the fit put it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from motionbase.errors import InputError, ShapeError
from motionbase.render.silhouette import render_silhouette
from motionbase.track.refine import similarity_to
from motionbase.vision.contour import EmptySilhouetteError, mask_contour_points

__all__ = ["AlignedModel", "Placement", "align_model", "align_models", "shift_aligned", "model_silhouettes", "model_overlap",
           "overlay_frame", "write_video", "silhouette_iou", "mask_iou"]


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
    """Map the model at (x, heading) onto the silhouette of ``mask``; ``None`` for a blank mask.

    One frame of :func:`align_models`.

    Shapes:
        x: (D,); heading: () or (1,); mask: (H, W).
    """
    return align_models(likelihood, x.reshape(1, -1), heading.reshape(1), [mask])[0]


@dataclass(frozen=True)
class Placement:
    """Where a fit put the model in each frame's image: ``image = scale · canvas + shift``, the limbs'
    radii times ``scale · width`` (the refinement's similarity and width factors,
    :class:`~motionbase.track.refine.RefineResult`), of the body as the camera sees it (its heading
    plus the line of sight's azimuth, as :func:`align_models` takes it). NaN scale: a frame the fit
    did not place.

    Shapes:
        scale: (T,); shift: (T, 2) image pixels; width: a float (every segment's), or (S,) each
        segment's factor.

    Raises:
        ShapeError: scale and shift of other shapes, or a width tensor of more than one dimension.
        InputError: a width that is not finite and > 0.
    """

    scale: torch.Tensor
    shift: torch.Tensor
    width: float | torch.Tensor = 1.0

    def __post_init__(self) -> None:
        if self.scale.ndim != 1 or tuple(self.shift.shape) != (self.scale.shape[0], 2):
            raise ShapeError(f"a Placement needs scale (T,) and shift (T, 2), got {tuple(self.scale.shape)} and "
                             f"{tuple(self.shift.shape)}")
        w = self.width
        if isinstance(w, (torch.Tensor, np.ndarray)):
            w = torch.as_tensor(w, dtype=torch.float64)
            if w.ndim > 1 or (w.ndim == 1 and w.numel() == 0):
                raise ShapeError(f"a Placement's width must be a float or one factor per segment (S,), got shape "
                                 f"{tuple(w.shape)}")
            if not bool((torch.isfinite(w) & (w > 0)).all()):
                raise InputError(f"a Placement's widths must be finite numbers > 0, got {w.tolist()!r}")
            object.__setattr__(self, "width", float(w) if w.ndim == 0 else w.detach().clone())  # not the caller's
        elif isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0:
            raise InputError(f"a Placement's width must be a finite number > 0, got {w!r}")

    @classmethod
    def of_fit(cls, fit) -> "Placement":
        """The placement of a :class:`~motionbase.track.refine.RefineResult`, frame for frame."""
        return cls(scale=fit.scale, shift=fit.shift, width=fit.width.detach().cpu())

    def segment_widths(self, n_segments: int) -> torch.Tensor:
        """Each segment's width factor (S,) float64: the float repeated, or the tensor itself.

        Raises:
            ShapeError: a width tensor of another length than ``n_segments``.
        """
        if isinstance(self.width, torch.Tensor):
            if self.width.shape[0] != n_segments:
                raise ShapeError(f"a Placement of {self.width.shape[0]} segment widths for a body of {n_segments} "
                                 "segments")
            return self.width
        return torch.full((n_segments,), float(self.width), dtype=torch.float64)


def align_models(likelihood, x: torch.Tensor, heading: torch.Tensor, masks: Sequence,
                 valid: Sequence[bool] | None = None, placement: Placement | None = None) -> list[AlignedModel | None]:
    """Map the model at each frame's (x, heading) onto that frame's silhouette, all frames in one
    batch through the likelihood's segments, contour points and joints.

    Args:
        likelihood: the tracker's :class:`~motionbase.track.likelihood.ShapeContextLikelihood`.
        x: base coordinates per frame.
        heading: heading per frame (radians), as the camera sees the body.
        masks: one silhouette per frame.
        valid: frames to align (default all); the others, and blank masks, give ``None``.
        placement: where a fit put the model (:class:`Placement`); frames it placed are put there,
            the others by the similarity to their silhouette's contour (module docstring).

    Shapes:
        x: (T, D); heading: (T,); masks: T × (H, W) → list of T.

    Raises:
        ShapeError: ``x``, ``heading``, ``masks``, ``valid`` and the placement of different lengths, or
            a placement's segment widths of another count than the body's segments.
    """
    T = x.shape[0]
    if x.ndim != 2 or tuple(heading.shape) != (T,) or len(masks) != T or (valid is not None and len(valid) != T):
        raise ShapeError(f"align_models needs x (T, D), heading (T,) and T masks (and T valid flags), got x "
                         f"{tuple(x.shape)}, heading {tuple(heading.shape)}, {len(masks)} masks"
                         + (f", {len(valid)} valid flags" if valid is not None else ""))
    if placement is not None and (tuple(placement.scale.shape) != (T,) or tuple(placement.shift.shape) != (T, 2)):
        raise ShapeError(f"align_models: a placement of {T} frames needs scale ({T},) and shift ({T}, 2), got "
                         f"{tuple(placement.scale.shape)} and {tuple(placement.shift.shape)}")
    dtype = likelihood.model.dtype
    targets: list[torch.Tensor | None] = []
    for t in range(T):
        if valid is not None and not bool(valid[t]):
            targets.append(None)
            continue
        try:
            targets.append(mask_contour_points(masks[t], r=likelihood.settings.n_points, dtype=dtype))
        except EmptySilhouetteError:
            targets.append(None)
    keep = [t for t in range(T) if targets[t] is not None]
    out: list[AlignedModel | None] = [None] * T
    if not keep:
        return out
    idx = torch.tensor(keep, device=x.device)
    with torch.no_grad():
        xk, hk = x[idx].to(dtype), heading[idx].to(dtype)
        a, b, rad = likelihood.segments(xk, hk)
        pts = likelihood.contour(xk, hk)
        joints = likelihood.camera.project(likelihood.model.joints(xk, hk))
        target = torch.stack([targets[t] for t in keep]).to(pts)
        s, shift = similarity_to(target, pts)  # per frame
        width = torch.ones_like(rad)  # each frame's segments' width factors
        if placement is not None:
            # the fit's own placement where it placed the frame: image = scale · canvas + shift
            ps = placement.scale.to(s.device)[idx.to(s.device)].to(s)
            pt = placement.shift.to(s.device)[idx.to(s.device)].to(shift)
            placed = torch.isfinite(ps) & torch.isfinite(pt).all(-1)
            s, shift = torch.where(placed, ps, s), torch.where(placed[:, None], pt, shift)
            width = torch.where(placed[:, None], placement.segment_widths(rad.shape[-1]).to(rad)[None], width)
        for k, t in enumerate(keep):
            out[t] = AlignedModel(a=a[k] * s[k] + shift[k], b=b[k] * s[k] + shift[k], radius=rad[k] * s[k] * width[k],
                                  joints=joints[k] * s[k] + shift[k])
    return out


def model_silhouettes(aligned: Sequence[AlignedModel | None], image_size: tuple[int, int]) -> torch.Tensor:
    """The soft silhouettes of aligned models, rendered in one batch (zeros where ``None``); the
    outputs' one render per frame, which the IoU (``> 0.5``) and the overlay's outline both read.

    Shapes:
        aligned: T items → (T, H, W) in [0, 1], on the models' device.
    """
    T = len(aligned)
    keep = [t for t in range(T) if aligned[t] is not None]
    if not keep:
        return torch.zeros(T, *image_size)
    ref = aligned[keep[0]].a
    out = torch.zeros(T, *image_size, dtype=ref.dtype, device=ref.device)
    with torch.no_grad():
        sil = render_silhouette(torch.stack([aligned[t].a for t in keep]), torch.stack([aligned[t].b for t in keep]),
                                torch.stack([aligned[t].radius for t in keep]), tuple(image_size))
    out[torch.tensor(keep, device=ref.device)] = sil
    return out


def model_overlap(likelihood, x: torch.Tensor, heading: torch.Tensor, masks, valid: Sequence[bool] | None = None,
                  image_size: tuple[int, int] | None = None,
                  placement: Placement | None = None) -> tuple[list[AlignedModel | None], torch.Tensor, list[float]]:
    """The models of a sequence aligned on its masks (:func:`align_models`, with a fit's
    ``placement`` where given), their soft silhouettes rendered once (:func:`model_silhouettes`) and
    each frame's IoU of the silhouette (``> 0.5``) with its mask (NaN where no model was aligned).

    Shapes:
        x: (T, D); heading: (T,); masks: (T, H, W) → (T aligned, (T, H, W), T floats).
    """
    size = tuple(image_size) if image_size is not None else tuple(masks.shape[-2:])
    aligned = align_models(likelihood, x, heading, masks, valid, placement)
    sils = model_silhouettes(aligned, size)
    ious = [mask_iou(sils[t] > 0.5, masks[t]) if aligned[t] is not None else float("nan") for t in range(len(aligned))]
    return aligned, sils, ious


def shift_aligned(aligned: AlignedModel, dx: float, dy: float) -> AlignedModel:
    """The aligned model moved by ``(dx, dy)`` pixels (into a crop's coordinates)."""
    d = torch.tensor([dx, dy], dtype=aligned.a.dtype, device=aligned.a.device)
    return AlignedModel(a=aligned.a + d, b=aligned.b + d, radius=aligned.radius, joints=aligned.joints + d)


def mask_iou(a, b) -> float:
    """Intersection over union of two masks (non-zero = inside; 0 when both are empty).

    Shapes:
        a, b: (H, W), tensors or arrays.
    """
    x = np.asarray(a.cpu() if isinstance(a, torch.Tensor) else a) != 0
    y = np.asarray(b.cpu() if isinstance(b, torch.Tensor) else b) != 0
    if x.shape != y.shape:
        raise ShapeError(f"mask_iou needs two masks of one size, got {x.shape} and {y.shape}")
    union = np.logical_or(x, y).sum()
    return float(np.logical_and(x, y).sum() / union) if union else 0.0


def silhouette_iou(aligned: AlignedModel | None, mask) -> float:
    """Intersection over union of the aligned model's silhouette and the mask (0 when blank).

    Renders the model; for many frames :func:`model_silhouettes` once and :func:`mask_iou` on each.
    """
    m = np.asarray(mask.cpu() if isinstance(mask, torch.Tensor) else mask) != 0
    if aligned is None:
        return 0.0
    return mask_iou(model_silhouettes([aligned], m.shape)[0] > 0.5, m)


def _background(image) -> np.ndarray:
    """A BGR uint8 canvas: a mask (H, W) in grey on black, an RGB frame (H, W, 3) as it is."""
    a = np.asarray(image.cpu() if isinstance(image, torch.Tensor) else image)
    if a.ndim == 3 and a.shape[2] == 3:
        return np.ascontiguousarray(a[..., ::-1]).astype(np.uint8)  # RGB → BGR
    if a.ndim != 2:
        raise ShapeError(f"the background must be a mask (H, W) or an RGB frame (H, W, 3), got shape {a.shape}")
    return np.dstack([(a != 0).astype(np.uint8) * 110] * 3)


def overlay_frame(background, aligned: AlignedModel | None, parents: Sequence[int], scale: int = 2,
                  silhouette: torch.Tensor | np.ndarray | None = None) -> np.ndarray:
    """BGR image: the background (a mask in grey, or the video's RGB frame) upscaled by ``scale``,
    the model's silhouette tinted and outlined in red, its skeleton in green.

    ``silhouette`` is the aligned model's soft silhouette on the background's own pixels (from
    :func:`model_silhouettes`, cropped like the background): it is upscaled (bilinear, pixel centres
    kept) and thresholded at 0.5 rather than rendered again at the upscaled size, which draws the same
    outline to within a fraction of an input pixel. Without it the model is rendered at that size.

    Shapes:
        background: (H, W) mask or (H, W, 3) uint8 RGB; silhouette: (H, W) → (scale·H, scale·W, 3) uint8 BGR.
    """
    img = _background(background)
    h, w = img.shape[:2]
    img = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    if aligned is not None:
        if silhouette is not None:
            soft = np.asarray(silhouette.cpu() if isinstance(silhouette, torch.Tensor) else silhouette, dtype=np.float32)
            if soft.shape != (h, w):
                raise ShapeError(f"the silhouette must be the background's size {(h, w)}, got {soft.shape}")
            up = cv2.resize(soft, (w * scale, h * scale), interpolation=cv2.INTER_LINEAR) if scale > 1 else soft
            sil_u8 = (up > 0.5).astype(np.uint8)
        else:
            with torch.no_grad():
                sil = render_silhouette(aligned.a[None] * scale + (scale - 1) / 2,
                                        aligned.b[None] * scale + (scale - 1) / 2,
                                        aligned.radius[None] * scale, (h * scale, w * scale))[0] > 0.5
            sil_u8 = sil.cpu().numpy().astype(np.uint8)
        inside = sil_u8 > 0
        img[inside] = (0.5 * img[inside] + np.array([0, 0, 120])).astype(np.uint8)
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
