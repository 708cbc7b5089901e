"""Synthetic silhouettes with known 3D ground truth: a CMU trial rendered from a chosen heading.

The trial is turned so that its mean walking direction is world +Z, and it is seen by a horizontal,
upright camera at azimuth ``−heading``: ``heading`` is then the body's yaw relative to the camera
(0 = facing the camera, π/2 = walking to the image right). By default its horizontal root motion is
removed (the person stays in view; the vertical bob is kept). With ``root_motion=True`` the person
walks through the scene as recorded, turned with the trial and centred so that the middle frame's
root is on the camera's axis; seen by a pinhole camera (``focal``) a walker facing the camera then
grows in the image and one facing away shrinks, the cue that tells a heading from its depth mirror
``π − heading``, and the direction of travel says where the body faces
(:mod:`motionbase.track.trajectory`). The masks are the convolution-curve
silhouettes of :mod:`motionbase.render.silhouette` thresholded at the iso-level, with the body's own
geometry (which need not be the tracker's: pass another build or a rescaled skeleton).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from motionbase._validation import check_tensor
from motionbase.body.geometry import BodyGeometry
from motionbase.body.pose import PoseLayout, amc_to_canonical, canonical_to_amc, unwrap_angles
from motionbase.body.skeleton import Skeleton
from motionbase.errors import ConfigError, InputError
from motionbase.render.camera import ImageCamera, default_focal, project_segments, upright_camera
from motionbase.render.silhouette import render_silhouette

__all__ = ["SyntheticSequence", "render_sequence", "part_albedo", "PART_ALBEDO", "render_in_build", "shift_mask", "cut_by_border", "DEFAULT_IMAGE_SIZE", "DEFAULT_FOCAL", "DEFAULT_DISTANCE", "DEFAULT_CAMERA_HEIGHT"]

#: (H, W) of synthetic frames.
DEFAULT_IMAGE_SIZE = (240, 240)
#: Focal length (pixels) of the pinhole camera for DEFAULT_IMAGE_SIZE frames (the default field of view).
DEFAULT_FOCAL = default_focal(DEFAULT_IMAGE_SIZE[0])
#: Camera distance from the person's vertical axis, metres.
DEFAULT_DISTANCE = 5.0
#: Height of the camera's optical axis, metres (about the pelvis of an adult).
DEFAULT_CAMERA_HEIGHT = 0.95


@dataclass(frozen=True)
class SyntheticSequence:
    """Rendered masks and their ground truth.

    Attributes:
        masks: (T, H, W) bool silhouettes.
        poses: (T, C) AMC poses as rendered (turned; horizontal translation removed unless rendered
            with ``root_motion``).
        heading: (T,) true body yaw relative to the camera, radians (unwrapped).
        joints_world: (T, J, 3) joints in the world frame, metres.
        joints_camera: (T, J, 3) joints in the OpenCV camera frame, metres.
        root_relative_camera: (T, J, 3) joints minus the root, camera frame.
        fps: frame rate of the sequence.
        camera: the camera that saw it (its focal length; weak perspective at ``distance`` when
            rendered without one).
        frames: (T, H, W) uint8 grey frames of the shaded body (``render_sequence(shaded=True)``),
            else None.
    """

    masks: torch.Tensor
    poses: torch.Tensor
    heading: torch.Tensor
    joints_world: torch.Tensor
    joints_camera: torch.Tensor
    root_relative_camera: torch.Tensor
    fps: float
    camera: ImageCamera | None = None
    frames: torch.Tensor | None = None


#: The grey albedo of a rendered body's parts (:func:`part_albedo`): dark trousers, a lighter top,
#: skin; a segment is the first part whose name fragment its name holds.
PART_ALBEDO = (("hipjoint", 0.30), ("femur", 0.30), ("tibia", 0.30), ("foot", 0.25), ("toes", 0.25),
               ("head", 0.85), ("neck", 0.80), ("hand", 0.85), ("wrist", 0.85), ("", 0.65))


def part_albedo(segment_names) -> torch.Tensor:
    """Each segment's grey albedo in [0, 1] from :data:`PART_ALBEDO`.

    Shapes:
        segment_names: S names → (S,) float64.
    """
    return torch.tensor([next(v for frag, v in PART_ALBEDO if frag in name) for name in segment_names],
                        dtype=torch.float64)


def _circular_mean(h: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(h).mean(), torch.cos(h).mean())


def render_sequence(
    skeleton: Skeleton,
    poses: torch.Tensor,
    heading: float,
    fps: float,
    geometry: BodyGeometry | None = None,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
    distance: float = DEFAULT_DISTANCE,
    camera_height: float = DEFAULT_CAMERA_HEIGHT,
    focal: float | None = None,
    threshold: float = 0.5,
    chunk_size: int = 8,
    root_motion: bool = False,
    shaded: bool = False,
) -> SyntheticSequence:
    """Render AMC poses of ``skeleton`` as silhouettes seen at body yaw ``heading`` (radians).

    ``root_motion`` keeps the horizontal root translation (turned with the trial, the middle frame's
    root on the camera axis) instead of removing it; ``focal`` (pixels) gives a pinhole camera, else
    weak perspective. ``shaded`` also draws grey frames of the body (``frames``): its capsules in
    depth order (:func:`~motionbase.vision.edges.raster_bodies`), each part's albedo
    (:func:`part_albedo`) darker towards its rim, on a mid-grey background, so that a near limb's
    outline shows where it crosses a far one, as in a video.

    Shapes:
        poses: (T, C) AMC channels → SyntheticSequence with masks (T, H, W).
    """
    layout = PoseLayout.from_skeleton(skeleton)
    geometry = geometry or BodyGeometry.from_skeleton(skeleton)
    poses = poses.to(skeleton.lengths.dtype)
    cp = amc_to_canonical(poses, layout)
    h = unwrap_angles(cp.heading, 0)
    # turn the trial so that its mean heading is 0 (facing +Z), keep the vertical root motion
    h0 = _circular_mean(h)
    h_rel = h - h0
    trans = cp.translation.clone()
    if root_motion:
        # turn the horizontal path by −h0 about Y with the body: Ry(−h0) (x, z) = (x cos h0 − z sin h0, x sin h0 + z cos h0)
        c, s_ = torch.cos(h0), torch.sin(h0)
        x, z = trans[:, 0].clone(), trans[:, 2].clone()
        trans[:, 0], trans[:, 2] = c * x - s_ * z, s_ * x + c * z
        trans[:, [0, 2]] -= trans[trans.shape[0] // 2, [0, 2]].clone()
    else:
        trans[:, 0] = 0.0
        trans[:, 2] = 0.0
    turned = canonical_to_amc(h_rel, cp.state, layout, trans)
    # world: the camera at azimuth −heading sees the body at yaw (h_rel + heading) relative to it
    cam = upright_camera(-float(heading), distance, camera_height, image_size, focal, dtype=poses.dtype)
    with torch.no_grad():
        joints = skeleton(turned)
        cam_pts = cam.to_camera(joints)
        g = geometry.to(poses.dtype)
        a, b, rad = project_segments(joints, g.start, g.end, g.radius, cam)
        masks = []
        for i in range(0, a.shape[0], chunk_size):
            soft = render_silhouette(a[i : i + chunk_size], b[i : i + chunk_size], rad[i : i + chunk_size],
                                     image_size, threshold=threshold)
            masks.append(soft > 0.5)
    frames = None
    if shaded:
        from motionbase.vision.edges import raster_bodies, shaded_frames

        # the weak-perspective camera's axes carry no translation: the body at (0, height, distance)
        cam_frame = cam_pts if focal is not None else cam_pts + torch.tensor([0.0, camera_height, distance]).to(cam_pts)
        albedo = part_albedo(g.segment_names)
        image_camera = ImageCamera(tuple(image_size), float(focal) if focal is not None else default_focal(image_size[0]),
                                   "synthetic", perspective=focal is not None,
                                   depth=None if focal is not None else float(distance))
        # (the torch path's raster: its shades round to 8 bits, where the compiled kernel's last-ulp
        # difference in a depth or a facing could move a grey level and so every track of the frames)
        frames = torch.cat([shaded_frames(raster_bodies(cam_frame[i : i + chunk_size], g.start, g.end, g.radius,
                                                        image_camera, backend="torch"), albedo)
                            for i in range(0, cam_frame.shape[0], chunk_size)])
    heading_true = unwrap_angles(h_rel + float(heading), 0)
    heading_true = heading_true - 2 * math.pi * torch.round(heading_true.mean() / (2 * math.pi))
    return SyntheticSequence(
        masks=torch.cat(masks),
        poses=turned,
        heading=heading_true,
        joints_world=joints,
        joints_camera=cam_pts,
        root_relative_camera=cam_pts - cam_pts[:, :1],
        fps=float(fps),
        camera=(ImageCamera(tuple(image_size), float(focal), "synthetic") if focal is not None else
                ImageCamera(tuple(image_size), default_focal(image_size[0]), "synthetic", perspective=False,
                            depth=float(distance))),
        frames=frames,
    )


def render_in_build(asf, poses: torch.Tensor, heading: float, fps: float, height: float = 1.0, build: float = 1.0,
                    focal: float | None = None, root_motion: bool = False, shaded: bool = False) -> SyntheticSequence:
    """:func:`render_sequence` of another body than a model's: the ASF skeleton's bones scaled by
    ``height`` and its segments' widths by ``build`` (the body geometry's default parts), as the
    eval and the usual levels render held-out motion.

    Shapes:
        poses: (T, C) AMC channels of ``asf`` → SyntheticSequence with masks (T, H, W).
    """
    from motionbase.config import BodyConfig

    skel = Skeleton(asf)
    if height != 1.0:
        skel = skel.scaled(height)
    geom = BodyGeometry.from_skeleton(skel, build=build, exclude=BodyConfig().exclude)
    return render_sequence(skel, poses, heading, fps, geometry=geom, focal=focal, root_motion=root_motion, shaded=shaded)


def shift_mask(mask: torch.Tensor, dx: int) -> torch.Tensor:
    """The mask moved ``dx`` pixels right (negative: left), empty where it came from.

    Shapes:
        mask: (H, W) → (H, W).
    """
    check_tensor(mask, "mask", shape=("H", "W"))
    out = torch.zeros_like(mask)
    W = mask.shape[-1]
    if abs(dx) >= W:
        return out
    if dx >= 0:
        out[:, dx:] = mask[:, : W - dx]
    else:
        out[:, : W + dx] = mask[:, -dx:]
    return out


def cut_by_border(mask: torch.Tensor, fraction: float, side: str = "right") -> torch.Tensor:
    """The mask moved sideways so that the image's ``side`` border (``"left"`` or ``"right"``) cuts
    off ``fraction`` of the person's width: a person leaving or entering the frame.

    Raises:
        InputError: an empty mask. ConfigError: another side.

    Shapes:
        mask: (H, W) → (H, W).
    """
    check_tensor(mask, "mask", shape=("H", "W"))
    if side not in ("left", "right"):
        raise ConfigError(f"side must be 'left' or 'right', got {side!r}")
    cols = mask.any(0).nonzero().flatten()
    if cols.numel() == 0:
        raise InputError("cut_by_border needs a mask with a person in it, got an empty mask")
    lo, hi = int(cols.min()), int(cols.max())
    if side == "right":
        return shift_mask(mask, mask.shape[-1] - 1 - hi + round(fraction * (hi - lo)))
    return shift_mask(mask, -lo - round(fraction * (hi - lo)))
