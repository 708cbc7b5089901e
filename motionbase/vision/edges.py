"""Occluding edges inside the silhouette: the cue of the image that tells a body from its depth mirror.

A silhouette is the same for a body and its depth mirror (its reflection through the image plane;
from the side, the legs exchanged) under weak perspective, and nearly so under a pinhole camera.
The image inside the silhouette is not: where a near limb passes in front of a far one (a leg in
front of the other, an arm across the torso) the frame shows the near limb's outline as an edge,
and the far limb's outline there is hidden. The mirror puts the other limb in front, so its
occluding outlines lie elsewhere.

- :func:`raster_bodies` draws capsule bodies with depth in the image: for every pixel the nearest
  capsule, its surface's depth and the cosine of its surface normal to the line of sight.
- :func:`occluding_edges` are the pixels of a raster where the nearest capsule changes to one
  farther by at least ``min_gap`` metres: the near side of every depth discontinuity inside the
  silhouette (a knee, where thigh and shin meet at one depth, is none).
- :func:`shaded_frames` shade a raster as a grey image (each part's albedo, darker towards its
  rim): rendered video of a motion-capture trial for tests and benchmarks.
- :func:`edge_map` reads a frame's edges inside its silhouette (OpenCV's Canny, the mask eroded so
  that the outline itself does not count) and their distance transform.
- :func:`chamfer` scores a body's occluding edges against them: the mean distance, in pixels and
  truncated, from each occluding-edge pixel to the nearest image edge; lower fits better.
- :func:`depth_order_evidence` compares a body with its depth mirror on one frame.
- :func:`occluding_samples` and :func:`chamfer_of_samples` do the same for many bodies at once
  without drawing them: points along each capsule's sides that lie over another capsule and in
  front of it, and their mean distance to the frame's edges (the tracker weighs its particles so).

Pixel coordinates are ``(x, y)`` with x right, y down and pixel centres at integers
(docs/design.md §3); camera-frame points are OpenCV axes (x right, y down, z forward), metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera

__all__ = ["BodyRaster", "EdgeMap", "DepthOrderEvidence", "raster_bodies", "occluding_edges", "shaded_frames",
           "edge_map", "chamfer", "depth_mirror_joints", "depth_order_evidence", "occluding_samples",
           "chamfer_of_samples", "DEFAULT_SIDE_SAMPLES", "MIN_OCCLUDING_PIXELS", "MIN_OCCLUDING_POINTS",
           "DEFAULT_MIN_GAP", "DEFAULT_TRUNCATION", "DEFAULT_ERODE", "MIN_EDGE_PIXELS"]

#: Depth step (metres) between neighbouring pixels' surfaces that makes an occluding edge: more than
#: a joint's own (thigh and shin meet at one depth), less than a leg's width (about 0.12 m).
DEFAULT_MIN_GAP = 0.05
#: Distances (pixels) above this count as this in :func:`chamfer`: an edge that far is not the limb's.
DEFAULT_TRUNCATION = 6.0
#: Pixels the silhouette is eroded by before its frame's edges are read: the outline is no cue.
DEFAULT_ERODE = 3
#: Fewer image-edge pixels than this inside a frame's silhouette: no evidence there.
MIN_EDGE_PIXELS = 8
#: Fewer occluding-edge pixels than this in a body's raster: no evidence from it. Seen from the front
#: or behind a walker's limbs barely cross (20–31 such pixels a frame, the median, on CMU 16_32 and
#: 07_01 rendered at 5 m), from the side and at 45° they do (68–103), and there the truth's outlines
#: fit the frame's edges better than its mirror's; from the front, on so few, they did not.
MIN_OCCLUDING_PIXELS = 40
#: The same for :func:`occluding_samples`' points (of 2·S·samples; from the front 1–6 a frame, the
#: median, from the side and at 45° 28–45).
MIN_OCCLUDING_POINTS = 12
#: Points along each side of a capsule in :func:`occluding_samples`.
DEFAULT_SIDE_SAMPLES = 6


@dataclass(frozen=True)
class BodyRaster:
    """Capsule bodies drawn with depth in an image.

    Attributes:
        label: (B, H, W) the nearest capsule's segment index at each pixel (−1: no body).
        depth: (B, H, W) its surface's depth along the camera's z, metres (inf: no body).
        facing: (B, H, W) the cosine between its surface normal and the line of sight (0 at the rim,
            1 on the axis; 0 where no body).
    """

    label: torch.Tensor
    depth: torch.Tensor
    facing: torch.Tensor


@dataclass(frozen=True)
class EdgeMap:
    """A frame's edges inside its silhouette.

    Attributes:
        edges: (H, W) bool, Canny's edge pixels inside the eroded silhouette.
        distance: (H, W) float32, each pixel's distance to the nearest of them, pixels (inf when
            there are none).
        n_edges: how many there are.
    """

    edges: torch.Tensor
    distance: torch.Tensor
    n_edges: int


@dataclass(frozen=True)
class DepthOrderEvidence:
    """A body against its depth mirror on one frame, by the frame's occluding edges.

    Attributes:
        body, mirror: :func:`chamfer` of each (pixels; NaN where it had too few occluding edges).
        log_odds: ``(mirror − body) / scale``, the body's log-odds against its mirror (0 where
            either is NaN): positive when the frame's edges lie nearer the body's occluding outlines.
    """

    body: float
    mirror: float
    log_odds: float


def _project(points: torch.Tensor, camera: ImageCamera) -> torch.Tensor:
    """Pixels ``(x, y)`` of camera-frame points (..., 3): :meth:`ImageCamera.pixels`."""
    return camera.pixels(points)


def raster_bodies(joints: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor,
                  camera: ImageCamera, backend: str = "auto") -> BodyRaster:
    """Capsule bodies drawn with depth in the camera's image (a z-buffer of the capsules).

    Each segment ``s`` is the capsule of radius ``radius[s]`` (metres) around joints
    ``start[s] → end[s]``. A pixel ``p`` lies in its image when its distance to the projected axis
    is below the projected radius ``ρ f / Z`` (``Z`` the axis point's depth; weak perspective: the
    camera's depth); the surface there is ``√(ρ² − d²)`` (``d`` the distance in metres) nearer than
    the axis. The nearest surface wins. ``backend``: ``"auto"`` (the compiled kernel of
    :mod:`motionbase.vision._edges_cpu` for CPU tensors without autograd: the same arithmetic per
    pixel, without the (h, w, S) temporaries; the same labels, and depths and facings within an
    ulp, where torch's vectorised square root is not correctly rounded and libm's is), ``"torch"``
    or ``"compiled"``.

    Shapes:
        joints: (B, J, 3) camera frame, metres; start, end: (S,) joint indices; radius: (S,) or
        (B, S) metres → BodyRaster of (B, H, W).

    Raises:
        ShapeError: joints not (B, J, 3), or segments of different lengths.
        ConfigError: an unknown ``backend``, or ``"compiled"`` where numba cannot be imported.
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    if joints.ndim != 3:
        raise ShapeError(f"joints must have shape (B, J, 3), got {tuple(joints.shape)}")
    _check_segments(start, end, radius, joints.shape[0])
    compiled = _compiled_backend(backend, joints, radius)
    from motionbase.vision import _edges_cpu

    B = joints.shape[0]
    H, W = camera.image_size
    dt = joints.dtype
    rho = radius.to(dt).expand(B, start.shape[0])
    pa, pb = joints[:, start], joints[:, end]                      # (B, S, 3)
    a, b = _project(pa, camera), _project(pb, camera)               # (B, S, 2)
    mid_z = 0.5 * (pa[..., 2] + pb[..., 2]) if camera.perspective else torch.full_like(rho, float(camera.depth))
    px_per_m = camera.focal / mid_z                                 # (B, S)
    r_px = rho * px_per_m
    dev = joints.device
    if compiled and not (torch.isfinite(a).all() and torch.isfinite(b).all() and torch.isfinite(r_px).all()):
        compiled = False  # (a body that does not project: the torch path says so)
    if compiled:
        with torch.no_grad():
            d = b - a
            # the box as the torch path forms it, clamped in the dtype before the integer cast
            # (x0 in [0, W], x1 in [−1, W − 1]: x1 < x0 is an empty box there too)
            lo = (torch.minimum(a, b) - r_px[..., None]).min(1).values.floor()
            hi = (torch.maximum(a, b) + r_px[..., None]).max(1).values.ceil()
            box = torch.stack([lo[:, 0].clamp(0, W), lo[:, 1].clamp(0, H), hi[:, 0].clamp(-1, W - 1),
                               hi[:, 1].clamp(-1, H - 1)], -1).to(torch.int64)
            label, depth, facing = _edges_cpu.raster_cpu(a, d, (d * d).sum(-1).clamp_min(1e-12), pa[..., 2],
                                                         pb[..., 2] - pa[..., 2], r_px, rho, px_per_m, box, (H, W))
        return BodyRaster(label, depth, facing)
    ys = torch.arange(H, dtype=dt, device=dev)
    xs = torch.arange(W, dtype=dt, device=dev)
    label = torch.full((B, H, W), -1, dtype=torch.long, device=dev)
    depth = torch.full((B, H, W), math.inf, dtype=dt, device=dev)
    facing = torch.zeros((B, H, W), dtype=dt, device=dev)
    for i in range(B):
        # only the pixels of the bodies' box
        lo = (torch.minimum(a[i], b[i]) - r_px[i, :, None]).min(0).values.floor()
        hi = (torch.maximum(a[i], b[i]) + r_px[i, :, None]).max(0).values.ceil()
        x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        x1, y1 = int(min(hi[0], W - 1)), int(min(hi[1], H - 1))
        if x1 < x0 or y1 < y0:
            continue
        gx, gy = torch.meshgrid(xs[x0 : x1 + 1], ys[y0 : y1 + 1], indexing="xy")
        p = torch.stack([gx, gy], -1)[:, :, None, :]                # (h, w, 1, 2)
        d = b[i] - a[i]                                             # (S, 2)
        len2 = (d * d).sum(-1).clamp_min(1e-12)
        # t* = clamp((p − a)·d / |d|², 0, 1)
        t = (((p - a[i]) * d).sum(-1) / len2).clamp(0.0, 1.0)       # (h, w, S)
        q = a[i] + t[..., None] * d
        dist = (p - q).norm(dim=-1)                                 # (h, w, S)
        inside = dist < r_px[i]
        # depth of the front surface: z(t) − √(ρ² − (d / px_per_m)²)
        z_axis = pa[i, :, 2] + t * (pb[i, :, 2] - pa[i, :, 2])
        dm = dist / px_per_m[i]
        front = (rho[i] ** 2 - dm * dm).clamp_min(0.0).sqrt()
        z = torch.where(inside, z_axis - front, torch.full_like(z_axis, math.inf))
        zmin, arg = z.min(-1)
        hit = torch.isfinite(zmin)
        label[i, y0 : y1 + 1, x0 : x1 + 1] = torch.where(hit, arg, torch.full_like(arg, -1))
        depth[i, y0 : y1 + 1, x0 : x1 + 1] = zmin
        # cos of the normal to the line of sight: √(1 − (d/ρ)²) of the winning capsule
        c = torch.gather(front / rho[i], -1, arg[..., None])[..., 0]
        facing[i, y0 : y1 + 1, x0 : x1 + 1] = torch.where(hit, c, torch.zeros_like(c))
    return BodyRaster(label, depth, facing)


def _compiled_backend(backend: str, joints: torch.Tensor, *grads: torch.Tensor) -> bool:
    """Whether ``backend`` (``"auto"``, ``"torch"`` or ``"compiled"``) runs the compiled kernels of
    :mod:`motionbase.vision._edges_cpu`: ``"auto"`` for CPU tensors without autograd (``joints``
    and ``grads``).

    Raises:
        ConfigError: an unknown ``backend``, or ``"compiled"`` where numba cannot be imported or
            the joints are not on the CPU.
    """
    if backend not in ("auto", "torch", "compiled"):
        raise ConfigError(f"backend must be 'auto', 'torch' or 'compiled', got {backend!r}")
    from motionbase.vision import _edges_cpu

    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (joints, *grads))
    compiled = backend == "compiled" or (backend == "auto" and _edges_cpu.AVAILABLE and joints.device.type == "cpu"
                                         and not grad)
    if compiled and not _edges_cpu.AVAILABLE:
        raise ConfigError("the compiled backend needs numba, which cannot be imported here")
    if compiled and joints.device.type != "cpu":
        raise ConfigError(f"the compiled backend runs on the CPU, the joints are on {joints.device}")
    return compiled


def _check_segments(start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor, n: int) -> None:
    if (start.shape != end.shape or start.ndim != 1 or radius.ndim not in (1, 2)
            or radius.shape[-1] != start.shape[0] or (radius.ndim == 2 and radius.shape[0] not in (1, n))):
        raise ShapeError(f"start, end must be (S,) and radius (S,) or (N, S) for N = {n} bodies, got "
                         f"{tuple(start.shape)}, {tuple(end.shape)} and {tuple(radius.shape)}")


def occluding_edges(raster: BodyRaster, min_gap: float = DEFAULT_MIN_GAP) -> torch.Tensor:
    """The near side of every depth discontinuity inside the bodies: a pixel whose 4-neighbour is
    another capsule's surface at least ``min_gap`` metres farther.

    Shapes:
        raster: of (B, H, W) → (B, H, W) bool.
    """
    if not min_gap > 0:
        raise ConfigError(f"min_gap must be positive metres, got {min_gap!r}")
    lab, dep = raster.label, raster.depth
    out = torch.zeros_like(lab, dtype=torch.bool)
    for dim in (1, 2):
        n = lab.shape[dim]
        here = lambda x: x.narrow(dim, 0, n - 1)  # noqa: E731
        there = lambda x: x.narrow(dim, 1, n - 1)  # noqa: E731
        both = (here(lab) >= 0) & (there(lab) >= 0) & (here(lab) != there(lab))
        gap = there(dep) - here(dep)
        near_here = both & (gap >= min_gap)        # this pixel occludes its neighbour
        near_there = both & (-gap >= min_gap)
        out.narrow(dim, 0, n - 1).logical_or_(near_here)
        out.narrow(dim, 1, n - 1).logical_or_(near_there)
    return out


def shaded_frames(raster: BodyRaster, albedo: torch.Tensor, background: float = 0.5, ambient: float = 0.35
                  ) -> torch.Tensor:
    """Grey frames of drawn bodies: each segment's ``albedo`` times ``ambient + (1 − ambient)·cos``
    (darker towards the rim), ``background`` elsewhere; 8-bit.

    Shapes:
        raster: of (B, H, W), albedo: (S,) in [0, 1] → (B, H, W) uint8.
    """
    if albedo.ndim != 1:
        raise ShapeError(f"albedo must be (S,), got {tuple(albedo.shape)}")
    lab = raster.label
    if int(lab.max()) >= albedo.shape[0]:
        raise ShapeError(f"albedo has {albedo.shape[0]} segments but the raster draws segment {int(lab.max())}")
    alb = albedo.to(raster.facing.dtype)[lab.clamp_min(0)]
    # I = albedo · (ambient + (1 − ambient) cos θ)
    shade = alb * (ambient + (1.0 - ambient) * raster.facing)
    img = torch.where(lab >= 0, shade, torch.full_like(shade, background))
    return (img.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)


def edge_map(frame, mask, erode: int = DEFAULT_ERODE, low: float = 40.0, high: float = 100.0) -> EdgeMap:
    """A frame's edges inside its silhouette, and their distance transform.

    Canny (OpenCV, thresholds ``low``/``high`` on the 8-bit grey frame) is kept inside the mask
    eroded by ``erode`` pixels, so that the silhouette's outline is not read as a limb's.

    Shapes:
        frame: (H, W) grey or (H, W, 3) RGB, 8-bit (numpy or tensor), mask: (H, W) → EdgeMap of (H, W).

    Raises:
        ShapeError: a frame of another size than the mask, or neither grey nor RGB.
        ConfigError: a negative erosion.
    """
    import cv2

    img = frame.numpy() if isinstance(frame, torch.Tensor) else np.asarray(frame)
    m = mask.numpy() if isinstance(mask, torch.Tensor) else np.asarray(mask)
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ShapeError(f"a frame must be (H, W) grey or (H, W, 3) RGB, got {img.shape}")
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_RGB2GRAY)
    if img.shape[:2] != m.shape[:2] or m.ndim != 2:
        raise ShapeError(f"the frame is {img.shape[:2]} pixels but its mask {m.shape}: one (H, W) for both")
    if erode < 0:
        raise ConfigError(f"erode must be zero or more pixels, got {erode!r}")
    img = img.astype(np.uint8)
    inner = (m != 0).astype(np.uint8)
    if erode:
        inner = cv2.erode(inner, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    e = (cv2.Canny(img, low, high) > 0) & (inner > 0)
    n = int(e.sum())
    if n:
        dist = cv2.distanceTransform((~e).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    else:
        dist = np.full(e.shape, np.inf, dtype=np.float32)
    return EdgeMap(torch.from_numpy(e), torch.from_numpy(dist.astype(np.float32)), n)


def chamfer(edges: torch.Tensor, image: EdgeMap, within: Optional[torch.Tensor] = None,
            truncation: float = DEFAULT_TRUNCATION, min_pixels: int = MIN_OCCLUDING_PIXELS) -> float:
    """Mean distance (pixels, each truncated at ``truncation``) from a body's occluding-edge pixels
    to the frame's nearest edge; NaN with fewer than ``min_pixels`` of them or fewer than
    :data:`MIN_EDGE_PIXELS` of the frame's.

    ``within``: count only the occluding edges inside this mask (the eroded silhouette, where the
    frame's edges were read).

    Shapes:
        edges: (H, W) bool, within: (H, W) bool → float.
    """
    if edges.shape != image.distance.shape:
        raise ShapeError(f"occluding edges {tuple(edges.shape)} against a frame's {tuple(image.distance.shape)}")
    sel = edges if within is None else edges & within
    if int(sel.sum()) < min_pixels or image.n_edges < MIN_EDGE_PIXELS:
        return math.nan
    return float(image.distance[sel].clamp(max=truncation).mean())


def depth_mirror_joints(joints: torch.Tensor, along_sight: bool = True) -> torch.Tensor:
    """Camera-frame joints reflected through the vertical plane through the root across the line of
    sight: ``p ↦ p − 2 ((p − r)·n) n`` with ``n`` the horizontal direction from the camera to the
    root ``r``, ``(X, 0, Z) / ‖(X, 0, Z)‖`` (the silhouette's other reading under a pinhole camera,
    :func:`~motionbase.body.mirror.depth_mirror_heading`'s ``π − h − 2α``); ``along_sight`` False
    (weak perspective, where every line of sight is the optical axis): ``n = (0, 0, 1)``,
    ``z ↦ 2 z_root − z``.

    Shapes:
        joints: (..., J, 3) → (..., J, 3).
    """
    root = joints[..., :1, :]
    if along_sight:
        n = root * torch.tensor([1.0, 0.0, 1.0], dtype=joints.dtype, device=joints.device)
        n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    else:
        n = torch.zeros_like(root)
        n[..., 2] = 1.0
    # p' = p − 2 ((p − r)·n) n
    return joints - 2.0 * ((joints - root) * n).sum(-1, keepdim=True) * n


def depth_order_evidence(joints: torch.Tensor, segments: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
                         camera: ImageCamera, image: EdgeMap, within: Optional[torch.Tensor] = None,
                         min_gap: float = DEFAULT_MIN_GAP, truncation: float = DEFAULT_TRUNCATION,
                         scale: float = 1.0) -> DepthOrderEvidence:
    """One body against its depth mirror (:func:`depth_mirror_joints`, across the line of sight
    under a pinhole camera) by a frame's edges.

    Shapes:
        joints: (J, 3) camera frame, metres; segments: start, end (S,), radius (S,) → evidence.
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    if joints.ndim != 2:
        raise ShapeError(f"joints must have shape (J, 3), got {tuple(joints.shape)}")
    if not scale > 0:
        raise ConfigError(f"scale must be positive, got {scale!r}")
    start, end, radius = segments
    both = torch.stack([joints, depth_mirror_joints(joints, camera.perspective)])
    occ = occluding_edges(raster_bodies(both, start, end, radius, camera), min_gap)
    body, mirror = (chamfer(occ[k], image, within, truncation) for k in range(2))
    lo = (mirror - body) / scale if math.isfinite(body) and math.isfinite(mirror) else 0.0
    return DepthOrderEvidence(body, mirror, lo)


def occluding_samples(joints: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor,
                      camera: ImageCamera, samples: int = DEFAULT_SIDE_SAMPLES,
                      min_gap: float = DEFAULT_MIN_GAP, backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """Points of bodies' occluding outlines inside their silhouettes, without drawing them.

    Each capsule's two sides (its axis offset by the projected radius either way) are sampled at
    ``samples`` points each, at ``(k + ½) / samples`` of the axis. A point is an occluding edge
    when it lies inside another capsule's image and the capsule's rim there (at its axis's depth)
    is nearer, by at least ``min_gap`` metres, than the front surface of every other capsule
    whose image holds it: the point where a near limb's outline crosses a far limb, which
    :func:`occluding_edges` finds in a raster. ``backend``: ``"auto"`` (the compiled kernel of
    :mod:`motionbase.vision._edges_cpu` for CPU tensors without autograd, else torch), ``"torch"``
    or ``"compiled"``.

    Shapes:
        joints: (N, J, 3) camera frame, metres; start, end: (S,); radius: (S,) or (N, S) metres →
        points (N, 2·S·samples, 2) pixels, edge (N, 2·S·samples) bool.
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    if joints.ndim != 3:
        raise ShapeError(f"joints must have shape (N, J, 3), got {tuple(joints.shape)}")
    if samples < 1:
        raise ConfigError(f"samples must be at least 1, got {samples!r}")
    compiled = _compiled_backend(backend, joints)
    from motionbase.vision import _edges_cpu

    _check_segments(start, end, radius, joints.shape[0])
    N, S, dt, dev = joints.shape[0], start.shape[0], joints.dtype, joints.device
    rho = radius.to(dt).expand(N, S)
    pa, pb = joints[:, start], joints[:, end]                                   # (N, S, 3)
    a, b = _project(pa, camera), _project(pb, camera)                           # (N, S, 2)
    mid_z = 0.5 * (pa[..., 2] + pb[..., 2]) if camera.perspective else torch.full_like(rho, float(camera.depth))
    px_per_m = camera.focal / mid_z
    r_px = rho * px_per_m                                                       # (N, S)
    d = b - a
    length = d.norm(dim=-1).clamp_min(1e-9)
    nrm = torch.stack([-d[..., 1], d[..., 0]], -1) / length[..., None]          # unit normal
    u = (torch.arange(samples, dtype=dt, device=dev) + 0.5) / samples           # (k,)
    axis = a[:, :, None] + u[None, None, :, None] * d[:, :, None]               # (N, S, k, 2)
    z_axis = pa[..., 2][:, :, None] + u * (pb[..., 2] - pa[..., 2])[:, :, None]  # (N, S, k)
    side = torch.stack([axis + r_px[..., None, None] * nrm[:, :, None], axis - r_px[..., None, None] * nrm[:, :, None]], 2)
    pts = side.reshape(N, S * 2 * samples, 2)                                   # (N, P, 2)
    z_pt = torch.stack([z_axis, z_axis], 2).reshape(N, S * 2 * samples)
    own = torch.arange(S, device=dev).repeat_interleave(2 * samples)            # (P,)
    if compiled:
        edge = _edges_cpu.occluding_edge_cpu(pts, z_pt, own, a, d, (length * length).to(dt), pa[..., 2],
                                             pb[..., 2] - pa[..., 2], r_px, rho, px_per_m, min_gap)
        return pts, edge
    # each point against every capsule: t* = clamp((p − a)·d / |d|², 0, 1), its distance and front depth
    rel = pts[:, :, None, :] - a[:, None]                                       # (N, P, S, 2)
    t = ((rel * d[:, None]).sum(-1) / (length * length)[:, None]).clamp(0.0, 1.0)
    dist = (rel - t[..., None] * d[:, None]).norm(dim=-1)                       # (N, P, S)
    inside = (dist < r_px[:, None]) & (own[:, None] != torch.arange(S, device=dev)[None, :])[None]
    dm = dist / px_per_m[:, None]
    z_front = pa[..., 2][:, None] + t * (pb[..., 2] - pa[..., 2])[:, None] - (rho[:, None] ** 2 - dm * dm).clamp_min(0).sqrt()
    behind = inside & ~(z_pt[..., None] + min_gap <= z_front)                   # a cover not far enough behind
    edge = inside.any(-1) & ~behind.any(-1)
    return pts, edge


def chamfer_of_samples(points: torch.Tensor, edge: torch.Tensor, image: EdgeMap,
                       truncation: float = DEFAULT_TRUNCATION, min_points: int = MIN_OCCLUDING_POINTS) -> torch.Tensor:
    """:func:`chamfer` of :func:`occluding_samples`: the mean distance (pixels, truncated) from each
    body's occluding-edge points to the frame's nearest edge, read at the nearest pixel; NaN for a
    body with fewer than ``min_points`` of them, or a frame with fewer than :data:`MIN_EDGE_PIXELS` edges.

    Shapes:
        points: (N, P, 2), edge: (N, P) → (N,).
    """
    N = points.shape[0]
    out = torch.full((N,), math.nan, dtype=torch.float64)
    if image.n_edges < MIN_EDGE_PIXELS:
        return out
    H, W = image.distance.shape
    ij = points.to(image.distance.device).round().long()
    edge = edge.to(image.distance.device)
    x = ij[..., 0].clamp(0, W - 1)
    y = ij[..., 1].clamp(0, H - 1)
    dist = image.distance.to(torch.float64)[y, x].clamp(max=truncation)
    n = edge.sum(-1)
    mean = (dist * edge).sum(-1) / n.clamp_min(1)
    return torch.where(n >= min_points, mean, out.to(mean.device))
