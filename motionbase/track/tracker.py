"""The tracker of the paper (Sec. 5): auto-initialisation, then an AR(2)-driven particle filter.

For every frame the silhouette's contour points and shape contexts are the query; particles
(heading + base coordinates) are predicted by the per-sequence AR(2) model (corrected online by
RLS), weighted by ``log p(O | x) = −C / λ`` (λ set from the initialisation's costs) and resampled
when their effective sample size drops. A blank frame (no usable silhouette) or a frame where even
the best particle's cost is far above its running level marks the track lost; the filter keeps
predicting without NaNs. When a silhouette is back after a gap, the predicted particles are
weighed against it first and the initialisation runs again only if they lost the person (their best
cost far above the running level). A single frame far above the level is an outlier (an occluder, a
bad mask) and is predicted through; ``lost_patience`` such frames in a row re-initialise. Every
``propose_every`` frames the initialisation also runs as a proposal and takes over when it fits
clearly better (a sudden turn that raised the cost too little to be flagged).

Beyond the paper, the depth-motion cue (:mod:`motionbase.track.motion_cue`) settles the one
ambiguity no silhouette can: a heading ``h`` and its depth mirror ``π − h``. Once the silhouette has
clearly grown or shrunk over ``cue_window`` frames, initialisations search only the headings facing
towards (or away from) the camera, and a track on the wrong side is re-initialised on the right one
(reason ``"motion"``).

A silhouette whose outline runs along the image border (the person partly out of the frame) is
*clipped*: its shape contexts describe a cut body, so by default it is treated like a blank frame
(predicted through, flagged) rather than matched or used to initialise.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import torch

from motionbase.body.pose import unwrap_angles
from motionbase.errors import ConfigError
from motionbase.render.camera import upright_rotation
from motionbase.track.init import InitResult, InitSettings, auto_initialise
from motionbase.track.likelihood import LikelihoodSettings, Query, ShapeContextLikelihood
from motionbase.track.motion_cue import DepthCue, silhouette_height
from motionbase.track.particle_filter import FilterSettings, ParticleFilter
from motionbase.vision.contour import EmptySilhouetteError

__all__ = ["TrackerSettings", "TrackResult", "Tracker", "root_relative_joints", "unwrap_heading"]

#: Smoothing of the running cost level (exponential moving average weight of a new frame).
COST_LEVEL_RATE = 0.1
#: A silhouette is clipped when at least this many of its contour points lie within
#: ``TrackerSettings.border`` pixels of the image border.
CLIPPED_MIN_POINTS = 2
#: Image borders a silhouette can be clipped by.
CLIP_SIDES = ("left", "right", "top", "bottom")
#: Frames between two re-initialisations of a track the depth-motion cue finds on the wrong side
#: (when one is refused, because its cost was too high, the next try waits this long).
CUE_RETRY_FRAMES = 10


def root_relative_joints(model, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Root-relative joints of AMC poses in the world frame and in the tracking camera's frame.

    The tracking camera is the likelihood's: upright at azimuth 0 (OpenCV axes), so the camera
    frame is the world frame turned by ``upright_rotation(0)``.

    Shapes:
        poses: (T, C) → world (T, J, 3), camera (T, J, 3).
    """
    R = upright_rotation(0.0, dtype=model.dtype, device=model.device)
    if poses.shape[0] == 0:
        empty = torch.zeros(0, model.skeleton.n_joints, 3, dtype=model.dtype, device=model.device)
        return empty, empty
    with torch.no_grad():
        j = model.skeleton(poses.to(model.device, model.dtype))
    world = j - j[:, :1]
    return world, world @ R.transpose(0, 1)


def unwrap_heading(heading: torch.Tensor) -> torch.Tensor:
    """A heading sequence without ±π jumps (empty stays empty).

    Shapes:
        heading: (T,) → (T,).
    """
    return unwrap_angles(heading, 0) if heading.numel() else heading


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of :class:`Tracker`.

    Attributes:
        filter: particle-filter settings (particles, resampling, noise, RLS).
        init: automatic-initialisation settings (paper Sec. 5.1).
        likelihood: rendering and matching settings.
        lost_factor: a frame is lost when the best particle's cost exceeds this × the running level.
        lost_patience: frames lost in a row (on their cost) before the initialisation runs again; a
            lost frame in between is predicted through, not weighed.
        min_area: smallest silhouette area (pixels²) treated as a person.
        skip_clipped: treat silhouettes that touch the image border as blank frames.
        border: distance (pixels) from the border within which a contour point counts as touching it.
        clip_sides: the image borders that clip: by default the left and right ones, through which
            people leave a frame. Top and bottom are off by default because silhouettes that touch
            them usually do so for the whole sequence (gait datasets crop silhouettes to the image
            height, a close camera cuts the feet), where skipping would skip everything.
        max_gap: after more than this many blank (or clipped) frames in a row the returning
            silhouette is re-initialised at once; after a shorter gap the predicted particles are
            weighed first and re-initialise only if they lost the person.
        propose_every: every this many frames (0: never) the initialisation also runs on a tracked
            frame as a proposal, and replaces the track when its cost is below ``propose_ratio`` ×
            the estimate's (a sudden turn, or a track that settled on a wrong heading, whose cost
            rose too slowly to be flagged lost).
        propose_ratio: how much better (cost ratio) a proposal must be to replace the track.
        motion_cue: use the depth-motion cue (:mod:`motionbase.track.motion_cue`): once the
            silhouette's image height has grown (shrunk) clearly over ``cue_window`` frames, the
            person faces the camera (faces away), so initialisations search only that hemisphere
            of headings, and a track whose heading lies on the other side (its depth mirror
            ``π − h``, which no silhouette tells apart) is re-initialised in the right one.
        cue_window: silhouette heights the trend is fitted to.
        cue_threshold: change of log image height across the window that calls a trend.
        cue_min_cos: a track is on the wrong side when ``cos h`` has the wrong sign and
            ``|cos h|`` exceeds this (near a side view ``π − h ≈ h`` and nothing is wrong).
        cue_accept: the re-initialisation in the right hemisphere replaces the track when its cost
            is at most this × the estimate's (its silhouette is the same, so only a failed
            initialisation costs more).
        cue_lookahead: when the track (re-)starts before the cue has a trend of its own (the first
            frames), read the trend from the next frames' silhouettes (``track`` is given the whole
            sequence), so that the start is already on the right side.

    The cue's heights are those of the blob the tracker matches (largest enclosed area, at least
    ``min_area`` pixels²); heights older than ``2 · cue_window`` frames are dropped; a track on the
    wrong side is re-initialised at most once every :data:`CUE_RETRY_FRAMES` frames.
    """

    filter: FilterSettings = field(default_factory=FilterSettings)
    init: InitSettings = field(default_factory=InitSettings)
    likelihood: LikelihoodSettings = field(default_factory=LikelihoodSettings)
    lost_factor: float = 2.0
    lost_patience: int = 2
    min_area: float = 50.0
    skip_clipped: bool = True
    border: float = 1.0
    clip_sides: tuple = ("left", "right")
    max_gap: int = 15
    propose_every: int = 10
    propose_ratio: float = 0.75
    motion_cue: bool = True
    cue_window: int = 20
    cue_threshold: float = 0.08
    cue_min_cos: float = 0.35
    cue_accept: float = 1.5
    cue_lookahead: bool = True

    def __post_init__(self) -> None:
        for name in ("lost_factor", "min_area", "border"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"TrackerSettings.{name} must be a finite number >= 0, got {v!r}")
        if self.lost_factor <= 1:
            raise ConfigError(f"TrackerSettings.lost_factor must be > 1, got {self.lost_factor!r}")
        if isinstance(self.lost_patience, bool) or not isinstance(self.lost_patience, int) or self.lost_patience < 1:
            raise ConfigError(f"TrackerSettings.lost_patience must be an int >= 1, got {self.lost_patience!r}")
        for name in ("max_gap", "propose_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"TrackerSettings.{name} must be an int >= 0, got {v!r}")
        r = self.propose_ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 < r <= 1:
            raise ConfigError(f"TrackerSettings.propose_ratio must be in (0, 1], got {r!r}")
        sides = self.clip_sides
        if isinstance(sides, str) or not isinstance(sides, (tuple, list)) or not set(sides) <= set(CLIP_SIDES):
            raise ConfigError(f"TrackerSettings.clip_sides must be a tuple of {CLIP_SIDES}, got {sides!r}")
        for name in ("skip_clipped", "motion_cue", "cue_lookahead"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"TrackerSettings.{name} must be a bool, got {getattr(self, name)!r}")
        w = self.cue_window
        if isinstance(w, bool) or not isinstance(w, int) or w < 2:
            raise ConfigError(f"TrackerSettings.cue_window must be an int >= 2, got {w!r}")
        for name, lo, hi in (("cue_threshold", 0.0, math.inf), ("cue_min_cos", 0.0, 1.0), ("cue_accept", 0.0, math.inf)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo < v <= hi:
                raise ConfigError(f"TrackerSettings.{name} must be a number in ({lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class TrackResult:
    """Per-frame output of :meth:`Tracker.track`.

    Attributes:
        base: (T, p) base coordinates (weighted mean of the particles).
        heading: (T,) body yaw relative to the camera, radians (unwrapped over time).
        poses: (T, C) AMC channels in degrees with the heading in the root rotation (root at 0).
        joints: (T, J, 3) root-relative joints in metres in the camera frame (OpenCV axes).
        joints_world: (T, J, 3) root-relative joints in the world frame (Y up).
        cost: (T,) matching cost of the estimate (NaN on blank frames).
        best_cost: (T,) the lowest particle cost of the frame (NaN on blank frames).
        ess: (T,) effective sample size after weighting.
        valid: (T,) frame had a usable silhouette (not blank, not clipped when clipped ones are skipped).
        lost: (T,) frame flagged lost (blank, clipped, or cost far above its running level).
        clipped: (T,) the silhouette touched the image border.
        reinit: (T,) the initialisation ran at this frame.
        temperature: λ of the likelihood (of the last initialisation).
        seconds: wall-clock time of the tracking loop.
    """

    base: torch.Tensor
    heading: torch.Tensor
    poses: torch.Tensor
    joints: torch.Tensor
    joints_world: torch.Tensor
    cost: torch.Tensor
    best_cost: torch.Tensor
    ess: torch.Tensor
    valid: torch.Tensor
    lost: torch.Tensor
    reinit: torch.Tensor
    clipped: torch.Tensor
    temperature: float
    seconds: float
    inits: list = field(default_factory=list, repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.base.shape[0])

    @property
    def fps(self) -> float:
        """Frames tracked per second of wall-clock time."""
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")


class Tracker:
    """Track a silhouette sequence with a trained :class:`~motionbase.model.MotionModel`.

    Args:
        model: the trained model (on the device and dtype to track with).
        settings: tracker settings.
    """

    def __init__(self, model, settings: TrackerSettings = TrackerSettings()):
        self.model = model
        self.settings = settings
        self.likelihood = ShapeContextLikelihood(model, settings.likelihood)
        self.filter = ParticleFilter(model.dynamics, settings.filter)

    # ----------------------------------------------------------------------------------- pieces

    def query(self, mask) -> Optional[Query]:
        """The frame's query, or ``None`` when it has no usable silhouette."""
        try:
            return self.likelihood.encode_mask(mask, min_area=self.settings.min_area)
        except EmptySilhouetteError:
            return None

    def is_clipped(self, query: Query, image_size: tuple[int, int]) -> bool:
        """Whether the silhouette's outline runs along the image border (person partly out of view).

        Shapes:
            query.points: (r, 2) pixel (x, y); image_size: (H, W).
        """
        H, W = image_size
        x, y = query.points[:, 0], query.points[:, 1]
        b = self.settings.border
        tests = {"left": x <= b, "right": x >= W - 1 - b, "top": y <= b, "bottom": y >= H - 1 - b}
        return any(int(tests[side].sum()) >= CLIPPED_MIN_POINTS for side in self.settings.clip_sides)

    def initialise(self, query: Query, generator: torch.Generator, hemisphere: int | None = None) -> InitResult:
        """Paper Sec. 5.1 on one frame.

        ``hemisphere``: search only the headings facing (``+1``) or turned from (``−1``) the camera.

        Shapes:
            query: one frame's query → InitResult with x (p,), heading ().

        Raises:
            ConfigError: ``hemisphere`` not None, +1 or −1.
        """
        return auto_initialise(
            self.model.prior, lambda x, h: self.likelihood.cost(x, h, query), generator, self.settings.init, hemisphere
        )

    def silhouette_heights(self, masks) -> Callable[[int], Optional[int]]:
        """Frame index → the depth-motion cue's silhouette height of that frame, each frame measured once.

        Shapes:
            masks: (T, H, W) masks (tensor, numpy or a sequence of (H, W) masks) → a function of
            ``t`` giving an int (pixels) or None (see :func:`~motionbase.track.motion_cue.silhouette_height`).
        """
        return functools.cache(lambda t: silhouette_height(masks[t], self.settings.min_area))

    def lookahead_hemisphere(self, masks, start: int, heights: Callable[[int], Optional[int]] | None = None
                             ) -> int | None:
        """The depth-motion cue read from the first ``cue_window`` measurable silhouettes from frame ``start`` on.

        Returns ``+1`` (the person faces the camera), ``−1`` (faces away) or ``None`` (no clear
        trend, or too few measurable frames left). ``heights``: the sequence's
        :meth:`silhouette_heights`, to share its measurements (default: measured here).

        Shapes:
            masks: (T, H, W) masks (tensor, numpy or a sequence of (H, W) masks) → int or None.

        Raises:
            ConfigError: ``start`` not in ``[0, T]``.
        """
        if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start <= len(masks):
            raise ConfigError(f"start must be a frame index in [0, {len(masks)}], got {start!r}")
        heights = heights or self.silhouette_heights(masks)
        cue = DepthCue(self.settings.cue_window, self.settings.cue_threshold)
        last = min(len(masks), start + cue.max_span)
        k = start
        while k < last and cue.n_heights < cue.window:  # the first cue_window measurable frames
            cue.push(k, heights(k))
            k += 1
        return cue.hemisphere(max(k - 1, start))

    # ------------------------------------------------------------------------------------ track

    def track(
        self,
        masks,
        generator: torch.Generator | None = None,
        progress: bool = False,
        on_frame: Callable[[int, dict], None] | None = None,
    ) -> TrackResult:
        """Track a sequence of binary masks.

        Args:
            masks: (T, H, W) masks (tensor or numpy; non-zero = person) or a sequence of (H, W) masks.
            generator: the only source of randomness (default: seeded with 0).
            progress: show a progress bar.
            on_frame: called after every frame with its index and a dict of that frame's outputs
                (used to stream results to disk).
        """
        from tqdm.auto import tqdm

        g = generator if generator is not None else torch.Generator().manual_seed(0)
        model, lk, pf = self.model, self.likelihood, self.filter
        dtype, device = model.dtype, model.device
        T = len(masks)
        p = model.n_components
        out = {k: [] for k in ("base", "heading", "cost", "best_cost", "ess", "valid", "lost", "reinit", "clipped")}
        state = None
        lam = None
        level = None
        need_init = True  # no track yet, or the last frame lost it on its cost
        gap = 0  # blank or clipped frames in a row
        n_lost = 0  # frames in a row lost on their cost
        inits = []
        last_x = torch.zeros(p, dtype=dtype, device=device)
        last_h = torch.zeros((), dtype=dtype, device=device)
        cue = DepthCue(self.settings.cue_window, self.settings.cue_threshold) if self.settings.motion_cue else None
        heights = self.silhouette_heights(masks)  # shared by the cue and its lookahead
        hemisphere = None  # what the depth-motion cue says as of this frame
        last_cue_try = -math.inf
        blank_loglik = lambda x, h: torch.full(x.shape[:2], -math.inf, dtype=dtype, device=device)  # noqa: E731

        def adopt(init: InitResult, t: int, reason: str) -> None:
            """Start the filter (again) from an initialisation."""
            nonlocal state, lam, level, need_init, reinit, n_lost, last_x, last_h, cost, best, ess
            inits.append({"frame": t, "reason": reason, "bin": init.bin, "cost": float(init.cost),
                          "temperature": init.temperature, "evaluations": init.n_evaluations})
            lam = init.temperature
            x0, h0 = init.x.to(device, dtype), init.heading.to(device, dtype)
            state = pf.init(x0.unsqueeze(0), h0.reshape(1), generator=g)
            level = float(init.cost)
            need_init, reinit, n_lost = False, True, 0
            last_x, last_h = x0, h0
            cost, best = float(init.cost), float(init.shortlist_cost.min())
            ess = float(pf.settings.n_particles)

        cost = best = ess = float("nan")
        reinit = False
        t0 = time.perf_counter()
        for t in tqdm(range(T), desc="track", unit="frame", disable=not progress, leave=False):
            mask = masks[t]
            q = self.query(mask)
            clipped = q is not None and self.is_clipped(q, tuple(mask.shape[-2:]))
            usable = q is not None and not (clipped and self.settings.skip_clipped)
            reinit = False
            if cue is not None:
                cue.push(t, heights(t))
                hemisphere = cue.hemisphere(t)
            if not usable:
                # blank or clipped: predict only (an all −inf likelihood keeps the prior weights), flag it
                lost, cost, best = True, float("nan"), float("nan")
                if state is not None:
                    step = pf.step(state, blank_loglik, g)
                    state = step.state
                    last_x, last_h = step.mean[0], step.heading_mean[0]
                    ess = float(step.ess[0])
                else:
                    ess = float("nan")
                gap += 1
            else:
                if need_init or gap > self.settings.max_gap:
                    if cue is not None and hemisphere is None and self.settings.cue_lookahead:
                        hemisphere = self.lookahead_hemisphere(masks, t, heights)
                    init = self.initialise(q, g, hemisphere)
                    adopt(init, t, "lost" if inits else "start")
                    lost = False
                else:
                    pred = pf.predict(state, g)
                    c = lk.cost(pred.x_prev[0], pred.heading[0], q)
                    best = float(c.min())
                    lost = bool(best > self.settings.lost_factor * level)
                    if lost:
                        # an outlier frame (occlusion, a bad mask, or the track lost): predict
                        # through it instead of weighing; re-initialise after lost_patience in a row
                        n_lost += 1
                        need_init = n_lost >= self.settings.lost_patience
                        step = pf.update(pred, blank_loglik(pred.x_prev, pred.heading), g)
                    else:
                        step = pf.update(pred, lk.log_likelihood(c, lam).unsqueeze(0), g)
                    state = step.state
                    last_x, last_h = step.mean[0], step.heading_mean[0]
                    cost = float(lk.cost(last_x.unsqueeze(0), last_h.reshape(1), q)[0])
                    ess = float(step.ess[0])
                    if not lost:
                        n_lost = 0
                        level = (1 - COST_LEVEL_RATE) * level + COST_LEVEL_RATE * best
                        every = self.settings.propose_every
                        wrong_side = hemisphere is not None and (
                            hemisphere * math.cos(float(last_h)) < -self.settings.cue_min_cos)
                        if wrong_side and t - last_cue_try >= CUE_RETRY_FRAMES:
                            # the track faces the other way than the person walks: its depth mirror
                            last_cue_try = t
                            proposal = self.initialise(q, g, hemisphere)
                            if float(proposal.cost) <= self.settings.cue_accept * cost:
                                adopt(proposal, t, "motion")
                        elif every and (t - inits[-1]["frame"]) % every == 0:
                            proposal = self.initialise(q, g, hemisphere)
                            if float(proposal.cost) < self.settings.propose_ratio * cost:
                                adopt(proposal, t, "proposal")
                gap = 0
            out["base"].append(last_x.detach().clone())
            out["heading"].append(last_h.detach().clone())
            out["cost"].append(cost)
            out["best_cost"].append(best)
            out["ess"].append(ess)
            out["valid"].append(usable)
            out["lost"].append(lost)
            out["reinit"].append(reinit)
            out["clipped"].append(clipped)
            if on_frame is not None:
                on_frame(t, {"base": last_x, "heading": last_h, "cost": cost, "valid": usable, "lost": lost,
                             "reinit": reinit, "clipped": clipped})
        seconds = time.perf_counter() - t0
        return self._result(out, lam, seconds, inits)

    def _result(self, out: dict, lam, seconds: float, inits: list) -> TrackResult:
        model = self.model
        dtype = model.dtype
        base = torch.stack(out["base"]) if out["base"] else torch.zeros(0, model.n_components, dtype=dtype)
        heading = torch.stack(out["heading"]) if out["heading"] else torch.zeros(0, dtype=dtype)
        heading = unwrap_heading(heading)
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading)
        joints_world, joints_cam = root_relative_joints(model, poses)
        f = lambda k, dt=torch.float64: torch.tensor(out[k], dtype=dt)  # noqa: E731
        return TrackResult(
            base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
            cost=f("cost"), best_cost=f("best_cost"), ess=f("ess"), valid=f("valid", torch.bool),
            lost=f("lost", torch.bool), reinit=f("reinit", torch.bool), clipped=f("clipped", torch.bool),
            temperature=float(lam) if lam is not None else float("nan"), seconds=seconds, inits=inits,
        )


def _continuous_poses(model, base: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """AMC poses of the estimates with the root Euler angles continuous over time."""
    if base.shape[0] == 0:
        return torch.zeros(0, model.layout.n_channels, dtype=base.dtype, device=base.device)
    rows = [model.base_to_amc(base[:1], heading[:1])]
    for t in range(1, base.shape[0]):
        rows.append(model.base_to_amc(base[t : t + 1], heading[t : t + 1], reference=rows[-1]))
    return torch.cat(rows)
