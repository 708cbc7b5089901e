"""Cameras: pinhole and weak-perspective projection of world points to pixels.

Conventions (docs/design.md §3):

- World frame: CMU's, **Y up** (metres).
- Camera frame: OpenCV's, x right, **y down**, z forward (along the optical axis).
- Extrinsics map world to camera: ``X_c = R X_w + t``; the camera centre is ``C = -R^T t``.
- Pixels ``(u, v)``: u right, v down, pixel centres at integer coordinates (kornia's and OpenCV's
  convention), so the centre of a ``(H, W)`` image is ``((W - 1) / 2, (H - 1) / 2)``.
- Image sizes are ``(H, W)`` (height first, as torch images).
- Batching: camera parameters may carry leading batch dimensions (``N`` cameras, e.g. one per
  heading); they broadcast against the leading dimensions of the points ``(..., J, 3)`` as in
  ``torch.matmul``: one body seen by ``N`` cameras, ``N`` bodies by one camera, or ``N`` bodies by
  ``N`` cameras pairwise.
- Camera parameters are cast to the points' dtype at projection time (so a float32 camera projects
  float64 points in float64); they must be on the points' device.

Upright cameras (:func:`upright_camera`): the optical axis is horizontal and the image v axis points
along world -Y (world up is image up). The camera with ``heading = theta`` sits at
``(d sin theta, h, d cos theta)`` looking at the point ``(0, h, 0)`` of the world's vertical axis:
heading 0 is on the +Z axis looking along -Z, so it sees a CMU subject facing +Z **from the front**
(image right = world +X, i.e. the subject's left hand appears on the image right, as in a face-to-face
view); heading ``+pi/2`` is on the +X axis and sees that subject's left side. Rotating the world by
``Ry(theta)`` (right-handed about +Y) and the camera heading by ``theta`` leaves the image unchanged,
so a body turned by yaw ``phi`` looks, from heading 0, like the unturned body from heading ``-phi``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import torch
from torch import nn

from motionbase._validation import broadcast_shapes, check_floating, check_same_device, check_tensor
from motionbase.body.rotations import axis_and_angle_to_matrix_33
from motionbase.errors import ConfigError, ShapeError

__all__ = [
    "DEFAULT_VERTICAL_FOV",
    "DEFAULT_HORIZONTAL_FOV",
    "default_focal",
    "focal_from_fov",
    "ImageCamera",
    "CameraPose",
    "look_at",
    "pinhole_intrinsics",
    "world_to_camera",
    "project_pinhole",
    "project_weak_perspective",
    "PinholeCamera",
    "WeakPerspectiveCamera",
    "upright_rotation",
    "upright_camera",
    "side_camera",
    "project_segments",
    "perspective_segments",
]

#: Vertical field of view (radians) of the pinhole camera that a weak-perspective
#: :func:`upright_camera` (``focal=None``) approximates: at 5 m it frames 4.1 m of height.
DEFAULT_VERTICAL_FOV = math.radians(45.0)
#: Horizontal field of view (radians) assumed for real footage when neither its focal length nor its
#: field of view is given: the middle of what webcams and phones film at 1x (about 55–70°).
DEFAULT_HORIZONTAL_FOV = math.radians(60.0)
#: Kinds of :class:`ImageCamera` by where the focal length came from.
IMAGE_CAMERA_SOURCES = ("focal", "fov", "default", "synthetic")
#: Smallest depth (metres) used when scaling a segment's radius by f / z.
MIN_DEPTH = 1e-6
#: Tolerance of the orthonormality check of rotation matrices.
ROTATION_TOLERANCE = 1e-4
#: World up of CMU data (Y).
WORLD_UP = (0.0, 1.0, 0.0)

_Number = Union[int, float]


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------


def _lead(*named: tuple[str, torch.Size]) -> torch.Size:
    try:
        return broadcast_shapes(*(s for _, s in named))
    except ShapeError:
        desc = ", ".join(f"{n} {tuple(s)}" for n, s in named)
        raise ShapeError(f"leading (batch) dimensions do not broadcast: {desc}") from None


def _check_points(points: object) -> torch.Tensor:
    points = check_tensor(points, "points", min_ndim=2, trailing=(None, 3))
    return check_floating(points, "points")


def _check_rotation(R: object, name: str = "R") -> torch.Tensor:
    R = check_tensor(R, name, min_ndim=2, trailing=(3, 3))
    check_floating(R, name)
    with torch.no_grad():
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        ortho = (R.transpose(-1, -2) @ R - eye).abs().amax() if R.numel() else R.new_zeros(())
        det = torch.linalg.det(R) if R.numel() else R.new_ones(1)
        if ortho > ROTATION_TOLERANCE or (det - 1).abs().amax() > ROTATION_TOLERANCE:
            raise ConfigError(
                f"{name} must hold rotation matrices (orthonormal, det +1): max |R^T R - I| = "
                f"{float(ortho):.3g}, det in [{float(det.min()):.4g}, {float(det.max()):.4g}]"
            )
    return R


def _check_intrinsics(K: object) -> torch.Tensor:
    K = check_tensor(K, "K", min_ndim=2, trailing=(3, 3))
    check_floating(K, "K")
    with torch.no_grad():
        zero_ok = bool((K[..., 0, 1] == 0).all() and (K[..., 1, 0] == 0).all())
        last = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
        last_ok = bool((K[..., 2, :] == last).all())
        if not zero_ok:
            raise ConfigError(
                "K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]: K[..., 0, 1] (skew, which kornia's "
                "projection ignores) and K[..., 1, 0] must be 0"
            )
        if not last_ok:
            raise ConfigError(
                "K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]: its last row must be (0, 0, 1)"
            )
        if not bool((K[..., 0, 0] > 0).all() and (K[..., 1, 1] > 0).all()):
            raise ConfigError("K must have positive focal lengths fx = K[..., 0, 0], fy = K[..., 1, 1]")
    return K


def _check_image_size(image_size: Optional[Sequence[int]]) -> Optional[tuple[int, int]]:
    if image_size is None:
        return None
    if (
        len(tuple(image_size)) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in image_size)
    ):
        raise ConfigError(f"image_size must be (H, W) with two positive integers, got {image_size!r}")
    return (int(image_size[0]), int(image_size[1]))


def _positive(name: str, x: _Number) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not (0.0 < x < math.inf):
        raise ConfigError(f"{name} must be a positive finite number, got {x!r}")
    return float(x)


# ------------------------------------------------------------------------------------------------
# functional core
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraPose:
    """World-to-camera extrinsics ``X_c = R X_w + t`` (OpenCV camera frame).

    Shapes:
        - R: ``(..., 3, 3)``
        - t: ``(..., 3)``
    """

    R: torch.Tensor
    t: torch.Tensor

    @property
    def center(self) -> torch.Tensor:
        """Camera centre in world coordinates, ``C = -R^T t``, ``(..., 3)``."""
        return -(self.R.transpose(-1, -2) @ self.t.unsqueeze(-1)).squeeze(-1)


def look_at(
    eye: torch.Tensor,
    target: torch.Tensor,
    up: Optional[torch.Tensor] = None,
) -> CameraPose:
    """Extrinsics of a camera at ``eye`` whose optical axis points at ``target``.

    OpenCV axes: ``z = (target - eye) / |target - eye|``, ``x = z × up / |z × up|`` (image right),
    ``y = z × x`` (image down, so ``up`` appears as image up). ``R`` has rows ``x, y, z`` and
    ``t = -R eye``.

    Args:
        eye: camera centres (world).
        target: points looked at (world).
        up: world up, default +Y (CMU).

    Shapes:
        - eye, target, up: ``(..., 3)`` (broadcast)
        - output: :class:`CameraPose` with ``R (..., 3, 3)``, ``t (..., 3)``

    Raises:
        ShapeError: last dimension not 3 or non-broadcasting shapes.
        ConfigError: ``eye == target`` or the viewing direction is parallel to ``up``.
    """
    eye = check_floating(check_tensor(eye, "eye", trailing=(3,)), "eye")
    target = check_floating(check_tensor(target, "target", trailing=(3,)), "target")
    check_same_device(("eye", eye), ("target", target))
    if up is None:
        up = torch.tensor(WORLD_UP, dtype=eye.dtype, device=eye.device)
    up = check_tensor(up, "up", trailing=(3,)).to(eye.dtype)
    check_same_device(("eye", eye), ("up", up))
    lead = _lead(("eye", eye.shape[:-1]), ("target", target.shape[:-1]), ("up", up.shape[:-1]))
    eye, target, up = (x.expand(*lead, 3) for x in (eye, target, up))
    forward = target - eye
    f_norm = torch.linalg.vector_norm(forward, dim=-1, keepdim=True)
    right = torch.linalg.cross(forward, up, dim=-1)
    r_norm = torch.linalg.vector_norm(right, dim=-1, keepdim=True)
    scale = f_norm * torch.linalg.vector_norm(up, dim=-1, keepdim=True)
    if bool((f_norm == 0).any()):
        raise ConfigError("look_at: eye and target coincide, the viewing direction is undefined")
    if bool((r_norm <= 1e-9 * scale).any()):
        raise ConfigError("look_at: the viewing direction is parallel to up; choose another up vector")
    z = forward / f_norm
    x = right / r_norm
    y = torch.linalg.cross(z, x, dim=-1)
    R = torch.stack([x, y, z], dim=-2)
    # t = -R eye
    t = -(R @ eye.unsqueeze(-1)).squeeze(-1)
    return CameraPose(R=R, t=t)


def default_focal(image_height: int) -> float:
    """Focal length (pixels) of the :data:`DEFAULT_VERTICAL_FOV` pinhole camera for images ``image_height`` tall.

    ``f = (H / 2) / tan(fov / 2)``.

    Raises:
        ConfigError: a non-positive height.
    """
    if isinstance(image_height, bool) or not isinstance(image_height, (int, float)) or not image_height > 0:
        raise ConfigError(f"image_height must be a positive number, got {image_height!r}")
    # f = (H / 2) / tan(fov / 2)
    return 0.5 * float(image_height) / math.tan(0.5 * DEFAULT_VERTICAL_FOV)


def focal_from_fov(image_width: int, fov: float) -> float:
    """Focal length (pixels) of a pinhole camera whose image ``image_width`` pixels wide spans ``fov`` radians.

    ``f = (W / 2) / tan(fov / 2)``.

    Raises:
        ConfigError: a non-positive width, or ``fov`` outside (0, π).
    """
    if isinstance(image_width, bool) or not isinstance(image_width, (int, float)) or not image_width > 0:
        raise ConfigError(f"image_width must be a positive number, got {image_width!r}")
    if isinstance(fov, bool) or not isinstance(fov, (int, float)) or not 0 < fov < math.pi:
        raise ConfigError(f"fov must be an angle in (0, π) radians, got {fov!r}")
    # f = (W / 2) / tan(fov / 2)
    return 0.5 * float(image_width) / math.tan(0.5 * fov)


@dataclass(frozen=True)
class ImageCamera:
    """The camera that filmed an input sequence, as the tracker needs it to place the person in 3D.

    A pinhole camera with square pixels, no skew, the principal point at the image centre
    ``((W − 1) / 2, (H − 1) / 2)`` and a horizontal, upright optical axis (docs/design.md §3), so that the
    ground is the plane ``y = camera height`` of the camera frame (OpenCV axes: x right, y down, z
    forward). ``perspective=False`` is a weak-perspective camera (synthetic renders on the spot):
    every point is seen at depth ``depth`` with ``focal / depth`` pixels per metre, so image size
    says nothing about distance.

    Attributes:
        image_size: ``(H, W)`` pixels.
        focal: focal length, pixels.
        source: where ``focal`` came from: ``"focal"`` (given), ``"fov"`` (from a given field of
            view), ``"default"`` (:data:`DEFAULT_HORIZONTAL_FOV`), ``"synthetic"`` (the renderer's).
        perspective: pinhole (True) or weak perspective (False).
        depth: the weak-perspective camera's depth, metres (None for a pinhole camera).

    Raises:
        ConfigError: a bad image size, focal length, source or depth.
    """

    image_size: tuple[int, int]
    focal: float
    source: str = "focal"
    perspective: bool = True
    depth: Optional[float] = None

    def __post_init__(self) -> None:
        size = _check_image_size(self.image_size)
        if size is None:
            raise ConfigError("image_size must be (H, W) with two positive integers, got None")
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "focal", _positive("focal", self.focal))
        if self.source not in IMAGE_CAMERA_SOURCES:
            raise ConfigError(f"source must be one of {IMAGE_CAMERA_SOURCES}, got {self.source!r}")
        if not isinstance(self.perspective, bool):
            raise ConfigError(f"perspective must be a bool, got {self.perspective!r}")
        if self.perspective:
            if self.depth is not None:
                raise ConfigError("a pinhole ImageCamera takes no depth (it is measured)")
        else:
            object.__setattr__(self, "depth", _positive("depth", self.depth))

    @classmethod
    def for_input(cls, image_size: Sequence[int], focal: Optional[float] = None,
                  fov_deg: Optional[float] = None) -> "ImageCamera":
        """The camera of real footage: ``focal`` (pixels), else the horizontal ``fov_deg``, else the default.

        Raises:
            ConfigError: both ``focal`` and ``fov_deg`` given, or either out of range.
        """
        size = _check_image_size(image_size)
        if size is None:
            raise ConfigError("image_size must be (H, W) with two positive integers, got None")
        if focal is not None and fov_deg is not None:
            raise ConfigError("give the focal length or the field of view, not both")
        if focal is not None:
            return cls(size, _positive("focal", focal), "focal")
        if fov_deg is not None:
            if isinstance(fov_deg, bool) or not isinstance(fov_deg, (int, float)) or not 0 < fov_deg < 180:
                raise ConfigError(f"the field of view must be in (0, 180) degrees, got {fov_deg!r}")
            return cls(size, focal_from_fov(size[1], math.radians(fov_deg)), "fov")
        return cls(size, focal_from_fov(size[1], DEFAULT_HORIZONTAL_FOV), "default")

    @property
    def principal_point(self) -> tuple[float, float]:
        """``(cx, cy)``: the image centre."""
        h, w = self.image_size
        return (w - 1) / 2.0, (h - 1) / 2.0

    def pixels(self, points: torch.Tensor) -> torch.Tensor:
        """Pixels ``(x, y)`` of camera-frame points (weak perspective: every point at ``depth``).

        Shapes:
            points: (..., 3) metres, OpenCV axes → (..., 2).
        """
        cx, cy = self.principal_point
        z = points[..., 2] if self.perspective else torch.full_like(points[..., 2], float(self.depth))
        # u = f X / Z + c_x,  v = f Y / Z + c_y
        return torch.stack([self.focal * points[..., 0] / z + cx, self.focal * points[..., 1] / z + cy], -1)

    @property
    def horizontal_fov(self) -> float:
        """Horizontal field of view, radians."""
        return 2.0 * math.atan(0.5 * self.image_size[1] / self.focal)

    def to_dict(self) -> dict:
        """A JSON-ready description (``summary.json``)."""
        cx, cy = self.principal_point
        return {"model": "pinhole" if self.perspective else "weak-perspective", "image_size": list(self.image_size),
                "focal_px": self.focal, "principal_point": [cx, cy],
                "horizontal_fov_deg": math.degrees(self.horizontal_fov), "source": self.source,
                **({} if self.perspective else {"depth_m": self.depth})}


def pinhole_intrinsics(
    focal: Union[_Number, torch.Tensor],
    image_size: Sequence[int],
    principal_point: Optional[Sequence[float]] = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: Optional[Union[torch.device, str]] = None,
) -> torch.Tensor:
    """Intrinsics ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` (square pixels, no skew).

    ``principal_point`` defaults to the image centre ``((W - 1) / 2, (H - 1) / 2)``.

    Shapes:
        - focal: scalar or ``(...)`` tensor (pixels)
        - output: ``(3, 3)`` or ``(..., 3, 3)``
    """
    h, w = _check_image_size(image_size)  # type: ignore[misc]
    f = torch.as_tensor(focal, dtype=dtype, device=device)
    if not bool((f > 0).all()) or not bool(torch.isfinite(f).all()):
        raise ConfigError(f"focal must be positive and finite, got {focal!r}")
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if principal_point is None else principal_point
    K = torch.zeros(f.shape + (3, 3), dtype=dtype, device=device)
    K[..., 0, 0] = f
    K[..., 1, 1] = f
    K[..., 0, 2] = float(cx)
    K[..., 1, 2] = float(cy)
    K[..., 2, 2] = 1.0
    return K


def world_to_camera(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rigid transform of world points into the camera frame, ``X_c = R X_w + t``.

    Shapes:
        - points: ``(..., J, 3)``
        - R: ``(*C, 3, 3)``; t: ``(*C, 3)`` (``*C`` broadcasts with ``...``)
        - output: ``(broadcast(..., *C), J, 3)``
    """
    points = _check_points(points)
    R = check_tensor(R, "R", min_ndim=2, trailing=(3, 3))
    t = check_tensor(t, "t", min_ndim=1, trailing=(3,))
    check_same_device(("points", points), ("R", R), ("t", t))
    _lead(("points", points.shape[:-2]), ("R", R.shape[:-2]), ("t", t.shape[:-1]))
    R, t = R.to(points.dtype), t.to(points.dtype)
    # X_c = R X_w + t   (row vectors: X_w R^T + t)
    return points @ R.transpose(-1, -2) + t.unsqueeze(-2)


def project_pinhole(
    points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> torch.Tensor:
    """Pinhole projection of world points to pixels: ``u = K (R X_w + t) / z_c``.

    Points must lie in front of the camera (``z_c > 0``); kornia's projection mirrors points behind
    it and returns ``fx x + cx`` undivided at ``|z_c| <= 1e-8``, without flagging either.

    Shapes:
        - points: ``(..., J, 3)``
        - K: ``(*Ck, 3, 3)``; R: ``(*C, 3, 3)``; t: ``(*C, 3)`` (all leading dims broadcast)
        - output: ``(broadcast(..., *C, *Ck), J, 2)``
    """
    K = check_tensor(K, "K", min_ndim=2, trailing=(3, 3))
    X_c = world_to_camera(points, R, t)
    check_same_device(("points", points), ("K", K))
    lead = _lead(("points/R/t", X_c.shape[:-2]), ("K", K.shape[:-2]))
    J = X_c.shape[-2]
    X_c = X_c.expand(*lead, J, 3)
    # fully broadcast K, with a singleton joint dim, so kornia pairs camera b with points[b]
    K_b = K.to(X_c.dtype).expand(*lead, 3, 3).unsqueeze(-3)
    from kornia.geometry.camera.perspective import project_points  # kornia's package takes 0.2 s to import

    # u = fx x / z + cx,  v = fy y / z + cy
    return project_points(X_c, K_b)


def project_weak_perspective(
    points: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """Weak-perspective (scaled orthographic) projection ``u = s (R X_w)_{xy} + t``.

    Shapes:
        - points: ``(..., J, 3)``
        - scale: ``(*C,)`` (``()`` for one camera); translation: ``(*C, 2)``; R: ``(*C, 3, 3)``
        - output: ``(broadcast(..., *C), J, 2)``
    """
    points = _check_points(points)
    scale = check_tensor(scale, "scale")
    translation = check_tensor(translation, "translation", min_ndim=1, trailing=(2,))
    R = check_tensor(R, "R", min_ndim=2, trailing=(3, 3))
    check_same_device(("points", points), ("scale", scale), ("translation", translation), ("R", R))
    _lead(("points", points.shape[:-2]), ("scale", scale.shape), ("translation", translation.shape[:-1]),
          ("R", R.shape[:-2]))
    dt = points.dtype
    rotated = points @ R.to(dt).transpose(-1, -2)
    # u = s (R X)_{xy} + t
    return scale.to(dt)[..., None, None] * rotated[..., :2] + translation.to(dt).unsqueeze(-2)


# ------------------------------------------------------------------------------------------------
# modules
# ------------------------------------------------------------------------------------------------


class PinholeCamera(nn.Module):
    """Pinhole camera: intrinsics ``K`` and world-to-camera extrinsics ``R, t`` as buffers.

    Args:
        K: intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (pixels; no skew).
        R: world-to-camera rotation(s).
        t: world-to-camera translation(s), ``X_c = R X_w + t``.
        image_size: optional ``(H, W)`` of the images this camera produces.

    Shapes:
        - K: ``(3, 3)`` or ``(*C, 3, 3)``; R: ``(3, 3)`` or ``(*C, 3, 3)``; t: ``(3,)`` or ``(*C, 3)``
        - project: ``(..., J, 3)`` → ``(broadcast(..., *C), J, 2)``
        - to_camera: ``(..., J, 3)`` → ``(broadcast(..., *C), J, 3)``

    Raises:
        ShapeError: wrong shapes or non-broadcasting batch dims.
        ConfigError: ``R`` not a rotation, ``K`` with skew or non-positive focal length.
    """

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor

    def __init__(
        self,
        K: torch.Tensor,
        R: torch.Tensor,
        t: torch.Tensor,
        image_size: Optional[Sequence[int]] = None,
    ) -> None:
        super().__init__()
        K = _check_intrinsics(K)
        R = _check_rotation(R)
        t = check_floating(check_tensor(t, "t", min_ndim=1, trailing=(3,)), "t")
        check_same_device(("K", K), ("R", R), ("t", t))
        _lead(("K", K.shape[:-2]), ("R", R.shape[:-2]), ("t", t.shape[:-1]))
        self.register_buffer("K", K.clone())
        self.register_buffer("R", R.clone())
        self.register_buffer("t", t.clone())
        self.image_size = _check_image_size(image_size)

    @classmethod
    def from_pose(
        cls, K: torch.Tensor, pose: CameraPose, image_size: Optional[Sequence[int]] = None
    ) -> "PinholeCamera":
        """Build from intrinsics and a :class:`CameraPose`."""
        return cls(K, pose.R, pose.t, image_size)

    @property
    def pose(self) -> CameraPose:
        """The extrinsics as a :class:`CameraPose`."""
        return CameraPose(R=self.R, t=self.t)

    @property
    def batch_shape(self) -> torch.Size:
        """Broadcast leading dimensions of ``K``, ``R`` and ``t``."""
        return _lead(("K", self.K.shape[:-2]), ("R", self.R.shape[:-2]), ("t", self.t.shape[:-1]))

    def to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """World points to the camera frame, ``X_c = R X_w + t`` (Shapes: see the class)."""
        return world_to_camera(points, self.R, self.t)

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points to pixels (Shapes: see the class)."""
        return project_pinhole(points, self.K, self.R, self.t)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.project(points)

    def extra_repr(self) -> str:
        return f"batch_shape={tuple(self.batch_shape)}, image_size={self.image_size}"


class WeakPerspectiveCamera(nn.Module):
    """Weak-perspective camera ``u = s (R X_w)_{xy} + t`` with buffers ``scale, translation, R``.

    ``R`` rotates world into the (OpenCV) camera frame; ``scale`` is in pixels per metre and
    ``translation`` in pixels (it includes the principal point).

    Shapes:
        - scale: ``()`` or ``(*C,)``; translation: ``(2,)`` or ``(*C, 2)``; R: ``(3, 3)`` or ``(*C, 3, 3)``
        - project: ``(..., J, 3)`` → ``(broadcast(..., *C), J, 2)``
        - to_camera: ``(..., J, 3)`` → ``(broadcast(..., *C), J, 3)`` (``R X_w``; depth up to an offset)
    """

    scale: torch.Tensor
    translation: torch.Tensor
    R: torch.Tensor

    def __init__(
        self,
        scale: Union[_Number, torch.Tensor],
        translation: torch.Tensor,
        R: torch.Tensor,
        image_size: Optional[Sequence[int]] = None,
    ) -> None:
        super().__init__()
        R = _check_rotation(R)
        translation = check_floating(
            check_tensor(translation, "translation", min_ndim=1, trailing=(2,)), "translation"
        )
        scale = torch.as_tensor(scale, dtype=R.dtype, device=R.device)
        if not bool((scale > 0).all()) or not bool(torch.isfinite(scale).all()):
            raise ConfigError("scale must be positive and finite")
        check_same_device(("R", R), ("translation", translation), ("scale", scale))
        _lead(("scale", scale.shape), ("translation", translation.shape[:-1]), ("R", R.shape[:-2]))
        self.register_buffer("scale", scale.clone())
        self.register_buffer("translation", translation.clone())
        self.register_buffer("R", R.clone())
        self.image_size = _check_image_size(image_size)

    @property
    def batch_shape(self) -> torch.Size:
        """Broadcast leading dimensions of ``scale``, ``translation`` and ``R``."""
        return _lead(("scale", self.scale.shape), ("translation", self.translation.shape[:-1]),
                     ("R", self.R.shape[:-2]))

    def to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """World points rotated into the camera axes, ``R X_w`` (Shapes: see the class)."""
        return world_to_camera(points, self.R, torch.zeros(3, dtype=self.R.dtype, device=self.R.device))

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points to pixels (Shapes: see the class)."""
        return project_weak_perspective(points, self.scale, self.translation, self.R)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.project(points)

    def extra_repr(self) -> str:
        return f"batch_shape={tuple(self.batch_shape)}, image_size={self.image_size}"


# ------------------------------------------------------------------------------------------------
# upright cameras
# ------------------------------------------------------------------------------------------------


def upright_rotation(
    heading: Union[_Number, torch.Tensor],
    *,
    dtype: Optional[torch.dtype] = None,
    device: Optional[Union[torch.device, str]] = None,
) -> torch.Tensor:
    """World-to-camera rotation of the upright camera at azimuth ``heading`` (module docstring).

    ``R(theta) = R_0 Ry(theta)^T`` with ``R_0 = diag(1, -1, -1)`` (heading 0: camera x = world +X,
    camera y = world -Y, camera z = world -Z) and ``Ry`` the right-handed rotation about +Y.

    ``dtype``/``device`` default to those of a tensor ``heading``, else the default dtype and CPU.

    Shapes:
        - heading: scalar or ``(*C,)`` tensor (radians)
        - output: ``(3, 3)`` or ``(*C, 3, 3)``
    """
    if isinstance(heading, torch.Tensor):
        theta = heading.to(device=device if device is not None else heading.device)
        if dtype is not None or not theta.is_floating_point():
            theta = theta.to(dtype or torch.get_default_dtype())
    else:
        theta = torch.as_tensor(float(heading), dtype=dtype or torch.get_default_dtype(), device=device)
    axis = torch.zeros(theta.shape + (3,), dtype=theta.dtype, device=theta.device)
    axis[..., 1] = 1.0
    ry = axis_and_angle_to_matrix_33(axis, theta)  # Ry(theta), pytorch-kinematics' Rodrigues formula
    r0 = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=theta.dtype, device=theta.device))
    # R(theta) = R_0 Ry(theta)^T
    return r0 @ ry.transpose(-1, -2)


def upright_camera(
    heading: Union[_Number, torch.Tensor],
    distance: _Number,
    height: _Number,
    image_size: Sequence[int],
    focal: Optional[_Number] = None,
    *,
    scale: Optional[_Number] = None,
    dtype: Optional[torch.dtype] = None,
    device: Optional[Union[torch.device, str]] = None,
) -> Union[PinholeCamera, WeakPerspectiveCamera]:
    """A horizontal, upright camera looking at the world's vertical axis from azimuth ``heading``.

    The camera centre is ``(d sin theta, h, d cos theta)`` and it looks at ``(0, h, 0)`` (see the
    module docstring: heading 0 sees a subject facing +Z from the front, ``+pi/2`` from its left).
    The principal point is the image centre, so ``(0, h, 0)`` projects to it.

    Args:
        heading: azimuth(s) in radians (rotation about world +Y); a tensor ``(*C,)`` gives a batch.
        distance: horizontal distance ``d`` from the vertical axis (metres).
        height: height ``h`` of the optical centre and of the horizontal optical axis (metres).
        image_size: ``(H, W)``.
        focal: focal length in pixels → :class:`PinholeCamera`. ``None`` → the
            :class:`WeakPerspectiveCamera` that equals that pinhole camera on the vertical plane
            through the axis facing the camera (depth ``d``): ``s = f / d`` and
            ``t = s (t_c)_{xy} + (cx, cy)``, with ``f`` the focal of :data:`DEFAULT_VERTICAL_FOV`
            unless ``scale`` (pixels per metre) is given.
        scale: weak-perspective scale (only with ``focal=None``).
        dtype, device: of the camera buffers; default those of a tensor ``heading``, else the
            default dtype and CPU.

    Shapes:
        - heading: ``()`` or ``(*C,)``
        - output camera parameters: ``R (*C, 3, 3)``, ``t (*C, 3)`` (pinhole) or
          ``scale (*C,)``, ``translation (*C, 2)`` (weak perspective)

    Raises:
        ConfigError: non-positive distance, focal, scale or image size; ``focal`` with ``scale``.
    """
    d = _positive("distance", distance)
    if isinstance(height, bool) or not isinstance(height, (int, float)) or not math.isfinite(height):
        raise ConfigError(f"height must be a finite number, got {height!r}")
    size = _check_image_size(image_size)
    if size is None:
        raise ConfigError("image_size must be (H, W) with two positive integers, got None")
    h_img, w_img = size
    R = upright_rotation(heading, dtype=dtype, device=device)
    batch = R.shape[:-2]
    # t = -R C = (0, h, d) for every heading (R(theta) C(theta) = R_0 (0, h, d))
    t = torch.tensor([0.0, float(height), d], dtype=R.dtype, device=R.device).expand(*batch, 3).clone()
    cx, cy = (w_img - 1) / 2.0, (h_img - 1) / 2.0
    if focal is not None:
        if scale is not None:
            raise ConfigError("give either focal (pinhole) or scale (weak perspective), not both")
        f = _positive("focal", focal)
        K = pinhole_intrinsics(f, size, dtype=R.dtype, device=R.device)
        return PinholeCamera(K, R, t, image_size=size)
    if scale is None:
        s = default_focal(h_img) / d
    else:
        s = _positive("scale", scale)
    centre = torch.tensor([cx, cy], dtype=R.dtype, device=R.device)
    # u = s (R X + t_c)_{xy} + c  =  s (R X)_{xy} + (s (t_c)_{xy} + c)
    translation = s * t[..., :2] + centre
    return WeakPerspectiveCamera(torch.full(batch, s, dtype=R.dtype, device=R.device), translation, R, size)


def side_camera(
    distance: _Number,
    height: _Number,
    image_size: Sequence[int],
    focal: Optional[_Number] = None,
    side: str = "left",
    **kwargs,
) -> Union[PinholeCamera, WeakPerspectiveCamera]:
    """Upright camera seeing a subject that faces +Z from its ``"left"`` (heading ``+pi/2``, camera
    on +X) or ``"right"`` side (heading ``-pi/2``, camera on -X). Other arguments as
    :func:`upright_camera`.

    Shapes:
        - output: an unbatched camera (``R (3, 3)``)
    """
    headings = {"left": math.pi / 2.0, "right": -math.pi / 2.0}
    if side not in headings:
        raise ConfigError(f"side must be 'left' or 'right', got {side!r}")
    return upright_camera(headings[side], distance, height, image_size, focal, **kwargs)


def project_segments(
    joints: torch.Tensor,
    start: torch.Tensor,
    end: torch.Tensor,
    radius: torch.Tensor,
    camera: Union[PinholeCamera, WeakPerspectiveCamera],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Body segments in pixels for one (unbatched) camera: endpoints and radii.

    A segment's radius is ``ρ · s`` under weak perspective and ``ρ · f / z`` for a pinhole camera,
    with ``z`` the depth of the segment's midpoint.

    Shapes:
        joints: (N, J, 3) metres (world); start, end: (S,) joint indices; radius: (S,) metres
        → a, b: (N, S, 2), radius_px: (N, S).
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    if camera.batch_shape != torch.Size([]):
        raise ShapeError(f"project_segments needs one camera, got a batch of shape {tuple(camera.batch_shape)}")
    uv = camera.project(joints)
    a, b = uv[..., start, :], uv[..., end, :]
    rho = radius.to(joints.dtype)
    if isinstance(camera, WeakPerspectiveCamera):
        # ρ_px = ρ · s
        r_px = rho * camera.scale.to(joints.dtype)
    else:
        cam = camera.to_camera(joints)
        z = 0.5 * (cam[..., start, 2] + cam[..., end, 2])
        # ρ_px = ρ · f / z
        r_px = rho * camera.K[1, 1].to(joints.dtype) / z.clamp_min(MIN_DEPTH)
    return a, b, r_px.expand(a.shape[:-1]).contiguous()


def perspective_segments(
    joints: torch.Tensor,
    start: torch.Tensor,
    end: torch.Tensor,
    radius: torch.Tensor,
    camera: WeakPerspectiveCamera,
    at: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Body segments in pixels as a pinhole camera sees each body at its place, drawn at a
    weak-perspective camera's scale about the root.

    With ``(x, y, z) = R X`` a body's root-relative joints in the weak camera's axes, a pinhole
    camera that sees its root at distance ``D`` along the line of sight and ``Y`` below the
    optical axis images them at ``f (x, y + Y) / (D + z)``; at the weak camera's scale at the root
    (``f = s D``) and about the root's image:

        k = D / (D + z),   u = s k x + t_x,   v = s (k (y + Y) − Y) + t_y,   ρ_px = ρ s D / (D + z_mid)

    (``z_mid`` the depth of the segment's midpoint), so the near limbs are larger and, below the
    optical axis, lower. ``D = inf`` is the weak camera's own projection, ``u = s (x, y) + t``,
    ``ρ_px = ρ s``, bit for bit (``Y`` unused).

    Shapes:
        joints: (N, J, 3) metres (root-relative world); start, end: (S,) joint indices; radius: (S,) or (N, S)
        metres; at: (N, 2) or (2,) ``(D, Y)`` metres → a, b: (N, S, 2), radius_px: (N, S).

    Raises:
        ShapeError: ``at`` of another shape, or a camera batch. ConfigError: a distance that is
            not positive, or a height that is not finite where the distance is.
    """
    check_tensor(joints, "joints", trailing=(None, 3))
    if joints.ndim != 3:
        raise ShapeError(f"joints must have shape (N, J, 3), got {tuple(joints.shape)}")
    if camera.batch_shape != torch.Size([]):
        raise ShapeError(f"perspective_segments needs one camera, got a batch of shape {tuple(camera.batch_shape)}")
    N = joints.shape[0]
    check_tensor(at, "at", trailing=(2,))
    if at.shape not in ((2,), (N, 2)):
        raise ShapeError(f"at must have shape (2,) or ({N}, 2), got {tuple(at.shape)}")
    dt = joints.dtype
    at = at.to(dt).expand(N, 2)
    D, Y = at[:, 0], at[:, 1]
    weak = torch.isinf(D) & (D > 0)
    if not bool(((D > 0) & ~torch.isnan(D)).all()):
        raise ConfigError("at: a body's distance D must be positive (inf: weak perspective)")
    if not bool((torch.isfinite(Y) | weak).all()):
        raise ConfigError("at: a body's height Y below the optical axis must be finite")
    one = torch.ones((), dtype=dt, device=joints.device)
    Dj = torch.where(weak, one, D)[:, None]  # (N, 1), finite where used
    Yj = torch.where(weak, torch.zeros_like(Y), Y)[:, None]
    rotated = joints @ camera.R.to(dt).transpose(-1, -2)
    # k = D / (D + z)
    k = torch.where(weak[:, None], one, Dj / (Dj + rotated[..., 2]).clamp_min(MIN_DEPTH))
    s, t = camera.scale.to(dt), camera.translation.to(dt)
    # u = s k x + t_x,  v = s (k (y + Y) − Y) + t_y
    uv = torch.stack([s * (k * rotated[..., 0]) + t[0], s * (k * (rotated[..., 1] + Yj) - Yj) + t[1]], -1)
    z_mid = 0.5 * (rotated[..., start, 2] + rotated[..., end, 2])
    k_mid = torch.where(weak[:, None], one, Dj / (Dj + z_mid).clamp_min(MIN_DEPTH))
    # ρ_px = ρ s D / (D + z_mid)
    r_px = radius.to(dt) * s * k_mid
    return uv[..., start, :], uv[..., end, :], r_px.expand(N, start.shape[0]).contiguous()
