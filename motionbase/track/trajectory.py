"""Where the person goes: the root's path through the scene and the direction of travel.

The shape-context likelihood is translation- and scale-invariant: it never looks at where the
silhouette is or how large it is. Both say where the person is. The tracked body fixes the scale
(its skeleton has metric bone lengths), so under a pinhole camera with focal length ``f``

    k = h_image / h_body                  pixels per metre at the person's depth
    Z = f / k,   X = (u − c_x) Z / f,   Y = (v − c_y) Z / f                 (camera frame, OpenCV axes)

where ``h_image`` is the silhouette's height in pixels, ``h_body`` the tracked body's vertical
extent in metres (:class:`BodyExtent`, the same pose's), and ``(u, v)`` the root's image position,
placed inside the silhouette's bounding box by the body's own offsets (:func:`root_from_box`).
Under a weak-perspective camera the depth is the camera's and only ``X, Y`` are measured.

A walker faces where they go. Over a window of frames the robust (Theil–Sen) velocity of the root
on the ground plane gives the direction of travel as a body heading (0 = walking towards the
camera, π/2 = to the image right, as the tracker's heading):

    h_travel = atan2(v_X, −v_Z)

with a standard error from the fit's residuals (:func:`travel_direction`). The direction does not
depend on the body's absolute size (a constant scale error scales ``X`` and ``Z`` alike) and only
weakly on the focal length (which scales ``Z`` alone). :func:`locomotion_stats` learns from the
training mocap how closely the body's facing follows that direction and whether the activity
travels at all; :func:`travel_log_prior` turns both into a heading term for the filter.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError
from motionbase.track.particle_filter import wrap_angle

__all__ = [
    "theil_sen_slope",
    "BodyExtent",
    "body_extent",
    "root_from_box",
    "root_of_box",
    "TravelEstimate",
    "travel_direction",
    "LocomotionStats",
    "locomotion_stats",
    "travel_log_prior",
    "fill_path",
    "path_length",
    "travel_speed",
    "speed_window_frames",
    "MIN_SPEED_WINDOW_FRAMES",
    "camera_to_world",
    "camera_height",
    "MAD_TO_SIGMA",
    "DEFAULT_TRAVEL_WINDOW",
    "DEFAULT_MIN_SPEED",
    "TRAVELLING_FRACTION",
    "MAX_FOLLOW_SPREAD",
]

#: Scale of the median absolute deviation that gives the standard deviation of a normal sample.
MAD_TO_SIGMA = 1.4826
#: Seconds of path the direction of travel is fitted to.
DEFAULT_TRAVEL_WINDOW = 1.0
#: Ground speed (m/s) below which a window does not travel (a slow walk is about 0.8 m/s).
DEFAULT_MIN_SPEED = 0.4
#: The fewest measured frames a window's speed is fitted to (:func:`travel_speed`).
MIN_SPEED_WINDOW_FRAMES = 5
#: An activity travels when at least this fraction of its training windows move at ``min_speed``.
TRAVELLING_FRACTION = 0.5
#: Smallest spread (radians) of facing minus travel a model may claim (guards a degenerate fit).
MIN_SPREAD = math.radians(1.0)
#: The facing follows the direction of travel only when their difference spreads by at most this
#: (radians): a boxer shuffles about at walking speed facing anywhere.
MAX_FOLLOW_SPREAD = math.radians(30.0)


def theil_sen_slope(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Median of the pairwise slopes ``(y_j − y_i) / (t_j − t_i)`` over ``i < j`` (Theil–Sen).

    Robust to a minority of bad samples (a frame whose mask lost the feet). Pairs with equal ``t``
    are skipped; NaN when every pair has equal ``t``. An even number of pairs gives the lower median.

    Shapes:
        t, y: (..., n) with n ≥ 2 → (...,).

    Raises:
        ShapeError: ``t`` and ``y`` differ in shape, or ``n < 2``.
        DTypeError: not tensors.
    """
    check_tensor(t, "t")
    check_tensor(y, "y")
    if t.shape != y.shape:
        raise ShapeError(f"t and y must have the same shape, got {tuple(t.shape)} and {tuple(y.shape)}")
    if t.ndim < 1 or t.shape[-1] < 2:
        raise ShapeError(f"need at least 2 samples along the last dimension, got shape {tuple(t.shape)}")
    n = t.shape[-1]
    i, j = torch.triu_indices(n, n, offset=1, device=t.device)
    dt = t[..., j] - t[..., i]
    # s_ij = (y_j − y_i) / (t_j − t_i)
    s = (y[..., j] - y[..., i]) / dt
    s = torch.where(dt != 0, s, torch.full_like(s, float("nan")))
    return torch.nanmedian(s, dim=-1).values


# ------------------------------------------------------------------------------------ the body


@dataclass(frozen=True)
class BodyExtent:
    """How far a posed body reaches from its root along the camera's image axes, metres.

    Measured orthographically in the camera frame (x right, y down): ``up`` above the root,
    ``down`` below it, ``left`` and ``right`` of it, each to the outer edge of the body's capsules.

    Shapes:
        up, down, left, right: (...,).
    """

    up: torch.Tensor
    down: torch.Tensor
    left: torch.Tensor
    right: torch.Tensor

    @property
    def height(self) -> torch.Tensor:
        """Vertical extent ``up + down``, metres."""
        return self.up + self.down

    def __getitem__(self, index) -> "BodyExtent":
        return BodyExtent(self.up[index], self.down[index], self.left[index], self.right[index])


def body_extent(joints: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor) -> BodyExtent:
    """The extent of capsule bodies around their root (the first joint).

    Args:
        joints: joint positions in the camera's axes (x right, y down), metres; the root first.
        start, end: the segments' joint indices. radius: their radii, metres.

    Shapes:
        joints: (..., J, 3); start, end, radius: (S,) → BodyExtent of (...,).

    Raises:
        ShapeError: ``joints`` not (..., J, 3) or the segment tensors of different lengths.
    """
    check_tensor(joints, "joints", min_ndim=2, trailing=(None, 3))
    if not (start.shape == end.shape == radius.shape) or start.ndim != 1:
        raise ShapeError(f"start, end and radius must share one shape (S,), got {tuple(start.shape)}, "
                         f"{tuple(end.shape)}, {tuple(radius.shape)}")
    rel = joints - joints[..., :1, :]
    a, b = rel[..., start, :], rel[..., end, :]
    rho = radius.to(joints)
    lo = torch.minimum(a, b)[..., :2] - rho[:, None]  # (..., S, 2)
    hi = torch.maximum(a, b)[..., :2] + rho[:, None]
    return BodyExtent(up=-lo[..., 1].amin(-1), down=hi[..., 1].amax(-1),
                      left=-lo[..., 0].amin(-1), right=hi[..., 0].amax(-1))


def root_from_box(box: torch.Tensor, extent: BodyExtent, camera) -> torch.Tensor:
    """The root's position in the camera frame from the silhouette's bounding box and the body's extent.

    The box's height fixes the scale ``k`` (pixels per metre), its top edge and centre place the
    root by the body's own offsets, and the camera gives the depth (module docstring)::

        k = (y_max − y_min + 1) / (up + down)
        v_root = y_min − ½ + k · up,   u_root = (x_min + x_max) / 2 + k · (left − right) / 2
        Z = f / k (pinhole) or the camera's depth (weak perspective)

    Args:
        box: ``(x_min, y_min, x_max, y_max)`` of the silhouette's outline pixel centres.
        extent: the body's extent (broadcast against the boxes).
        camera: the :class:`~motionbase.render.camera.ImageCamera` of the input.

    Shapes:
        box: (..., 4) → (..., 3) metres, OpenCV camera axes.

    Raises:
        ShapeError: ``box`` not (..., 4).
    """
    check_tensor(box, "box", trailing=(4,))
    x0, y0, x1, y1 = box.unbind(-1)
    f = camera.focal
    cx, cy = camera.principal_point
    # k = (y_max − y_min + 1) / (up + down)
    k = (y1 - y0 + 1) / extent.height.to(box)
    v = y0 - 0.5 + k * extent.up.to(box)
    u = 0.5 * (x0 + x1) + 0.5 * k * (extent.left - extent.right).to(box)
    # Z = f / k under a pinhole camera; a weak-perspective camera sees everything at its depth
    Z = f / k if camera.perspective else torch.full_like(k, float(camera.depth))
    return torch.stack([(u - cx) * Z / f, (v - cy) * Z / f, Z], dim=-1)


def root_of_box(box: Sequence[float], up: float, down: float, left: float, right: float,
                camera) -> tuple[float, float, float]:
    """:func:`root_from_box` of one box and one extent in Python floats, bit for bit: the same
    IEEE double operations in the same order (``f / k`` as torch evaluates a scalar over a tensor,
    the reciprocal times ``f``), without a tensor per operation (the tracker places one box a
    frame, twice). Raises ``ZeroDivisionError`` where the tensor path would give ±inf or NaN
    (a zero extent or scale); the caller falls back to :func:`root_from_box` there.

    Shapes:
        box: ``(x_min, y_min, x_max, y_max)``; the extent's four floats, metres → ``(X, Y, Z)`` metres.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    f = camera.focal
    cx, cy = camera.principal_point
    # k = (y_max − y_min + 1) / (up + down)
    k = (y1 - y0 + 1) / (up + down)
    v = y0 - 0.5 + k * up
    u = 0.5 * (x0 + x1) + 0.5 * k * (left - right)
    # Z = f / k under a pinhole camera; a weak-perspective camera sees everything at its depth
    Z = (1.0 / k) * f if camera.perspective else float(camera.depth)
    return (u - cx) * Z / f, (v - cy) * Z / f, Z


# ------------------------------------------------------------------------------------- travel


@dataclass(frozen=True)
class TravelEstimate:
    """The direction of travel over a window of the path, as a body heading.

    Attributes:
        heading: ``atan2(v_X, −v_Z)``, radians (0: towards the camera, π/2: to the image right).
        sigma: its standard error, radians (``inf`` when it cannot be told).
        speed: ground speed ``|(v_X, v_Z)|``, m/s.
        n: path points the fit used.
        active: whether the direction is reliable enough to be used (enough points, at least the
            minimum speed, at most the largest standard error).

    Shapes:
        every tensor field: (...,).
    """

    heading: torch.Tensor
    sigma: torch.Tensor
    speed: torch.Tensor
    n: torch.Tensor
    active: torch.Tensor


def _slope_and_se(t: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Theil–Sen slope and its standard error from the residuals' robust spread."""
    slope = theil_sen_slope(t, y)
    resid = y - slope[..., None] * t
    resid = resid - resid.median(-1, keepdim=True).values
    # σ_r = 1.4826 · median |r − median r|
    sigma_r = MAD_TO_SIGMA * resid.abs().median(-1).values
    tc = t - t.mean(-1, keepdim=True)
    # SE(slope) = σ_r / sqrt(Σ (t − t̄)²)
    return slope, sigma_r / tc.pow(2).sum(-1).sqrt()


def travel_direction(times: torch.Tensor, positions: torch.Tensor, min_points: int = 5,
                     min_speed: float = DEFAULT_MIN_SPEED, max_sigma: float = math.radians(15.0)) -> TravelEstimate:
    """Robust direction of travel of a path on the ground plane (the camera's X–Z plane).

    ``v_X, v_Z`` are Theil–Sen slopes of ``X`` and ``Z`` against time with standard errors
    ``σ_X, σ_Z`` from the residuals; the heading's standard error is the delta method's::

        h = atan2(v_X, −v_Z),   σ_h² = (v_Z² σ_X² + v_X² σ_Z²) / |v|⁴

    Args:
        times: seconds. positions: root positions in the camera frame, metres (Y is ignored).
        min_points, min_speed (m/s), max_sigma (radians): when the estimate is ``active``.

    Shapes:
        times: (..., n), positions: (..., n, 3) → TravelEstimate of (...,).

    Raises:
        ShapeError: mismatched shapes. ConfigError: bad thresholds.
    """
    check_tensor(times, "times", min_ndim=1)
    check_tensor(positions, "positions", trailing=(None, 3))
    if positions.shape[:-1] != times.shape:
        raise ShapeError(f"positions must have shape {tuple(times.shape) + (3,)}, got {tuple(positions.shape)}")
    if isinstance(min_points, bool) or not isinstance(min_points, int) or min_points < 3:
        raise ConfigError(f"min_points must be an int >= 3, got {min_points!r}")
    for name, v in (("min_speed", min_speed), ("max_sigma", max_sigma)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
            raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")
    n = times.shape[-1]
    lead = times.shape[:-1]
    t = times.to(positions.dtype)
    if n < 2:
        nan = positions.new_full(lead, float("nan"))
        return TravelEstimate(nan, positions.new_full(lead, math.inf), nan,
                              torch.full(lead, n, dtype=torch.long), torch.zeros(lead, dtype=torch.bool))
    vx, sx = _slope_and_se(t, positions[..., 0])
    vz, sz = _slope_and_se(t, positions[..., 2])
    speed = torch.hypot(vx, vz)
    # h = atan2(v_X, −v_Z)
    heading = torch.atan2(vx, -vz)
    # σ_h² = (v_Z² σ_X² + v_X² σ_Z²) / |v|⁴
    sigma = torch.sqrt(vz.pow(2) * sx.pow(2) + vx.pow(2) * sz.pow(2)) / speed.pow(2).clamp_min(1e-300)
    sigma = torch.where(torch.isfinite(sigma), sigma, torch.full_like(sigma, math.inf))
    active = (n >= min_points) & (speed >= min_speed) & (sigma <= max_sigma) & torch.isfinite(heading)
    return TravelEstimate(heading=heading, sigma=sigma, speed=speed, n=torch.full(lead, n, dtype=torch.long),
                          active=active)


# ---------------------------------------------------------------------------- learnt from mocap


@dataclass(frozen=True)
class LocomotionStats:
    """How an activity moves through the scene, learnt from its training mocap (:func:`locomotion_stats`).

    Attributes:
        travels: at least :data:`TRAVELLING_FRACTION` of the training windows move at
            ``min_speed`` or faster and the facing follows the direction of travel (``spread`` at
            most :data:`MAX_FOLLOW_SPREAD`): the direction of travel says where the body faces.
        moving_fraction: that fraction.
        speed: median ground speed over the windows, m/s.
        offset: circular mean of the facing (the root's heading) minus the direction of travel
            over the moving windows' frames, radians (about 0 for walking forwards).
        spread: robust standard deviation of that difference, radians (the gait's own yaw sway
            included).
        window: seconds the direction of travel is measured over.
        min_speed: m/s, the speed that counts as moving.
        frames: frames the facing was compared on.
    """

    travels: bool
    moving_fraction: float
    speed: float
    offset: float
    spread: float
    window: float
    min_speed: float
    frames: int

    def to_dict(self) -> dict:
        """Plain values (for checkpoints and reports)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LocomotionStats":
        """The inverse of :meth:`to_dict`.

        Raises:
            ConfigError: missing keys or values of the wrong type.
        """
        if not isinstance(d, dict):
            raise ConfigError(f"locomotion statistics must be a mapping, got {type(d).__name__}")
        want = {"travels": bool, "moving_fraction": float, "speed": float, "offset": float, "spread": float,
                "window": float, "min_speed": float, "frames": int}
        missing = sorted(set(want) - set(d))
        if missing:
            raise ConfigError(f"locomotion statistics lack {missing}")
        out = {}
        for k, typ in want.items():
            v = d[k]
            ok = isinstance(v, bool) if typ is bool else (not isinstance(v, bool) and isinstance(v, (int, float)))
            if typ is int:
                ok = ok and isinstance(v, int)
            if not ok or (typ is not bool and not math.isfinite(v)):
                raise ConfigError(f"locomotion statistics: {k} must be a finite {typ.__name__}, got {v!r}")
            out[k] = typ(v)
        if out["spread"] <= 0 or out["window"] <= 0:
            raise ConfigError("locomotion statistics: spread and window must be positive")
        return cls(**out)


def locomotion_stats(headings: Sequence[torch.Tensor], positions: Sequence[torch.Tensor], fps: float,
                     window: float = DEFAULT_TRAVEL_WINDOW, min_speed: float = DEFAULT_MIN_SPEED) -> LocomotionStats:
    """Learn how the facing follows the direction of travel from mocap trials.

    For every frame ``t`` whose centred window of ``window`` seconds lies inside its trial, the
    direction of travel is that of the root's ground displacement across the window,
    ``atan2(Δx, Δz)`` in the world frame (Y up; heading 0 faces +Z), and the facing is the root's
    heading at ``t``. Windows at ``min_speed`` or faster count as moving; ``offset`` and
    ``spread`` describe ``facing − travel`` over their frames.

    Args:
        headings: per trial, the root's heading (yaw about world Y), radians.
        positions: per trial, the root's position in the world frame, metres.
        fps: the trials' frame rate.

    Shapes:
        headings: [(T_i,)], positions: [(T_i, 3)] → LocomotionStats.

    Raises:
        ShapeError: mismatched trials. ConfigError: bad rates, or no trial spans one window.
    """
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < math.inf:
        raise ConfigError(f"fps must be a positive finite number, got {fps!r}")
    if isinstance(window, bool) or not isinstance(window, (int, float)) or not 0 < window < math.inf:
        raise ConfigError(f"window must be a positive number of seconds, got {window!r}")
    if len(headings) != len(positions):
        raise ShapeError(f"{len(headings)} heading sequences but {len(positions)} position sequences")
    half = max(1, int(round(0.5 * window * fps)))
    speeds, diffs = [], []
    for i, (h, p) in enumerate(zip(headings, positions)):
        check_tensor(h, f"headings[{i}]", min_ndim=1)
        check_tensor(p, f"positions[{i}]", shape=(h.shape[0], 3))
        T = h.shape[0]
        if T <= 2 * half:
            continue
        d = (p[2 * half:] - p[: T - 2 * half]).to(torch.float64)
        travel = torch.atan2(d[:, 0], d[:, 2])
        speeds.append(torch.hypot(d[:, 0], d[:, 2]) * fps / (2 * half))
        diffs.append(wrap_angle(h[half: T - half].to(torch.float64) - travel))
    if not speeds:
        raise ConfigError(f"no trial is longer than the {window:g} s travel window at {fps:g} fps")
    speed = torch.cat(speeds)
    diff = torch.cat(diffs)
    moving = speed >= min_speed
    frac = float(moving.to(torch.float64).mean())
    if bool(moving.any()):
        dm = diff[moving]
        offset = torch.atan2(torch.sin(dm).mean(), torch.cos(dm).mean())
        r = wrap_angle(dm - offset)
        spread = max(MIN_SPREAD, float(MAD_TO_SIGMA * (r - r.median()).abs().median()))
        offset = float(offset)
    else:
        offset, spread = 0.0, math.pi
    travels = frac >= TRAVELLING_FRACTION and spread <= MAX_FOLLOW_SPREAD
    return LocomotionStats(travels=travels, moving_fraction=frac, speed=float(speed.median()),
                           offset=offset, spread=spread, window=float(window), min_speed=float(min_speed),
                           frames=int(moving.sum()))


def travel_log_prior(heading: torch.Tensor, travel_heading: float, travel_sigma: float,
                     stats: LocomotionStats) -> torch.Tensor:
    """The heading term of the direction of travel, a von Mises log-density up to a constant.

    ::

        log p(h | travel) = κ (cos(h − h_travel − offset) − 1),   1/κ = σ_travel² + spread²

    Shapes:
        heading: (...) radians → (...).
    """
    kappa = 1.0 / (travel_sigma ** 2 + stats.spread ** 2)
    # log p(h | travel) = κ (cos(h − h_travel − offset) − 1)
    return kappa * (torch.cos(heading - (travel_heading + stats.offset)) - 1.0)


# ------------------------------------------------------------------------------- the whole path


def fill_path(root: torch.Tensor, measured: torch.Tensor) -> torch.Tensor:
    """The path with unmeasured frames filled by linear interpolation (held at the ends).

    All NaN when no frame was measured.

    Shapes:
        root: (T, 3), measured: (T,) bool → (T, 3).
    """
    check_tensor(root, "root", trailing=(3,))
    check_tensor(measured, "measured", shape=(root.shape[0],))
    idx = torch.nonzero(measured).flatten()
    if idx.numel() == 0:
        return torch.full_like(root, float("nan"))
    t = np.arange(root.shape[0], dtype=np.float64)
    known = idx.cpu().numpy().astype(np.float64)
    r = root.detach().cpu().to(torch.float64).numpy()
    # x(t) = x_i + (t − t_i)(x_{i+1} − x_i)/(t_{i+1} − t_i) between measured frames; held outside them
    filled = np.stack([np.interp(t, known, r[idx.cpu().numpy(), k]) for k in range(3)], axis=1)
    out = torch.as_tensor(filled, dtype=root.dtype, device=root.device)
    return torch.where(measured[:, None], root, out)


def path_length(root: torch.Tensor, measured: torch.Tensor, fps: float,
                window: float = DEFAULT_TRAVEL_WINDOW) -> tuple[float, float]:
    """Distance travelled on the ground plane (metres) and the mean ground speed (m/s).

    The measured positions are smoothed by a centred local linear fit over ``window`` seconds
    (per-frame depth from the image height jitters by a few centimetres; a straight path at
    constant speed is kept as it is) before the steps between them are summed; the speed is that
    distance over the time between the first and last measured frames. ``(0, 0)`` with fewer than
    two measured frames.

    Shapes:
        root: (T, 3) camera frame, measured: (T,) bool → (float, float).

    Raises:
        ConfigError: a rate or window that is not a positive finite number.
    """
    check_tensor(root, "root", trailing=(3,))
    check_tensor(measured, "measured", shape=(root.shape[0],))
    for name, v in (("fps", fps), ("window", window)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ConfigError(f"{name} must be a positive finite number, got {v!r}")
    idx = torch.nonzero(measured).flatten()
    if idx.numel() < 2:
        return 0.0, 0.0
    g = root[idx][:, [0, 2]].to(torch.float64)
    t = idx.to(torch.float64) / fps
    dt = t[None, :] - t[:, None]  # (n, n): neighbour j of frame i
    w = (dt.abs() <= 0.5 * window + 1e-12).to(torch.float64)
    # local line x ≈ a_i + b_i (t_j − t_i) by weighted least squares; the smoothed point is a_i
    S0, S1, S2 = w.sum(1), (w * dt).sum(1), (w * dt * dt).sum(1)
    Sx, Sxt = w @ g, (w * dt) @ g
    det = S0 * S2 - S1 * S1
    a = (S2[:, None] * Sx - S1[:, None] * Sxt) / det.clamp_min(1e-300)[:, None]
    smooth = torch.where((det > 1e-12)[:, None], a, Sx / S0[:, None])
    dist = float((smooth[1:] - smooth[:-1]).norm(dim=-1).sum())
    seconds = float(t[-1] - t[0])
    return dist, dist / seconds if seconds > 0 else 0.0


def speed_window_frames(window: float, fps: float) -> int:
    """Frames in :func:`travel_speed`'s centred window of ``window`` seconds: ``2h + 1``, ``h = max(1, round(window · fps / 2))``."""
    return 2 * max(1, int(round(0.5 * window * fps))) + 1


def travel_speed(root: torch.Tensor, measured: torch.Tensor, fps: float, window: float = DEFAULT_TRAVEL_WINDOW,
                 min_fraction: float = 0.5, chunk: int = 1024) -> torch.Tensor:
    """Ground speed (m/s) on every frame: the robust velocity of the measured path over a centred window.

    Frame ``t``'s window holds the frames ``t − h … t + h``, ``h = max(1, round(window · fps / 2))`` (cut
    at the ends of the sequence); ``v_X, v_Z`` are the Theil–Sen slopes of the measured positions'
    ``X`` and ``Z`` against time over it (:func:`theil_sen_slope`: a few bad frames do not move
    them), and the speed is ``|(v_X, v_Z)|``. NaN where fewer than ``max(5, ⌈min_fraction · (2h + 1)⌉)``
    of the window's frames were measured (so everywhere for a window of fewer than 5 frames,
    :data:`MIN_SPEED_WINDOW_FRAMES`).

    Args:
        root: the root in the camera frame, metres (Y is ignored).
        measured: which frames' roots were measured (the others are not read).
        fps: frames per second. window: seconds. min_fraction: in (0, 1].
        chunk: frames whose windows are fitted at once (memory: ``chunk · (2h + 1)²`` numbers).

    Shapes:
        root: (T, 3), measured: (T,) bool → (T,) float64.

    Raises:
        ShapeError: mismatched shapes. ConfigError: a rate, window, fraction or chunk out of range.
    """
    check_tensor(root, "root", trailing=(3,))
    check_tensor(measured, "measured", shape=(root.shape[0],))
    for name, v in (("fps", fps), ("window", window)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ConfigError(f"{name} must be a positive finite number, got {v!r}")
    if isinstance(min_fraction, bool) or not isinstance(min_fraction, (int, float)) or not 0 < min_fraction <= 1:
        raise ConfigError(f"min_fraction must be a number in (0, 1], got {min_fraction!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ConfigError(f"chunk must be an int >= 1, got {chunk!r}")
    T = root.shape[0]
    n = speed_window_frames(window, fps)
    h = n // 2
    out = torch.full((T,), float("nan"), dtype=torch.float64)
    if T == 0:
        return out
    ok = measured.detach().cpu().to(torch.bool)
    g = root.detach().cpu().to(torch.float64)[:, [0, 2]]
    g = torch.where(ok[:, None], g, torch.full_like(g, float("nan")))
    nan = torch.full((h, 2), float("nan"), dtype=torch.float64)
    padded = torch.cat([nan, g, nan])  # (T + 2h, 2): a window past an end reads NaN there
    counts = torch.cat([torch.zeros(h), ok.to(torch.float64), torch.zeros(h)]).unfold(0, n, 1).sum(-1)  # (T,)
    need = max(MIN_SPEED_WINDOW_FRAMES, math.ceil(min_fraction * n))
    t = torch.arange(-h, h + 1, dtype=torch.float64) / fps
    for a in range(0, T, chunk):
        b = min(T, a + chunk)
        win = padded[a : b + 2 * h].unfold(0, n, 1)  # (b − a, 2, n)
        # v_X, v_Z: Theil–Sen slopes over the window (pairs with a NaN end are skipped)
        v = theil_sen_slope(t.expand(b - a, 2, n), win)  # (b − a, 2)
        out[a:b] = torch.hypot(v[:, 0], v[:, 1])
    return torch.where(counts >= need, out, torch.full_like(out, float("nan")))


def camera_to_world(root: torch.Tensor, camera_height: float) -> torch.Tensor:
    """Camera-frame positions in the world frame of the exported motion (Y up, ground at Y = 0).

    The tracking camera is horizontal and upright at azimuth 0 (the tracked heading's reference),
    so its axes are the world's turned by ``diag(1, −1, −1)``; the world origin is the ground point
    below the camera::

        X_w = X_c,   Y_w = camera_height − Y_c,   Z_w = −Z_c

    Shapes:
        root: (..., 3) → (..., 3).
    """
    check_tensor(root, "root", trailing=(3,))
    return torch.stack([root[..., 0], camera_height - root[..., 1], -root[..., 2]], dim=-1)


def camera_height(root: torch.Tensor, down: torch.Tensor, measured: torch.Tensor) -> Optional[float]:
    """Height of the camera above the ground, metres: the median of ``Y_root + down`` over measured frames.

    The body's lowest point (``down`` below its root) stands on the ground, which is the plane
    ``Y = camera height`` of a horizontal camera's frame. ``None`` without a measured frame.

    Shapes:
        root: (T, 3), down: (T,), measured: (T,) → float or None.
    """
    check_tensor(root, "root", trailing=(3,))
    ok = measured & torch.isfinite(down) & torch.isfinite(root[:, 1])
    if not bool(ok.any()):
        return None
    return float((root[ok, 1] + down[ok]).median())
