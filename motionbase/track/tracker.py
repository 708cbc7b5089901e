"""The tracker of the paper (Sec. 5): auto-initialisation, then an AR(2)-driven particle filter.

For every frame the silhouette is measured once (:func:`~motionbase.track.observation.observe`):
its contour points and shape contexts are the query; particles (heading + base coordinates) are
predicted by the per-sequence AR(2) model (corrected online by RLS), weighted by
``log p(O | x) = −C / λ`` (λ set from the initialisation's costs) and resampled when their
effective sample size drops. A blank frame (no usable silhouette) or a frame where even the best
particle's cost is far above its running level marks the track lost; the filter keeps predicting
without NaNs. When a silhouette is back after a gap, the predicted particles are weighed against it
first and the initialisation runs again only if they lost the person (their best cost far above the
running level). A single frame far above the level is an outlier (an occluder, a bad mask) and is
predicted through; ``lost_patience`` such frames in a row re-initialise. Every ``propose_every``
frames the initialisation also runs as a proposal and takes over when it fits clearly better (a
sudden turn that raised the cost too little to be flagged).

Beyond the paper, the tracker follows the person through the scene (:mod:`~motionbase.track.trajectory`):
on every frame it places the root in the camera frame from the silhouette's box and the tracked
body's own size, and over the last ``travel_window`` seconds of that path it reads the direction of
travel. A walker faces where they go, so for a model whose training motion travels
(:attr:`~motionbase.model.MotionModel.locomotion`) the direction of travel

* restricts the headings the initialisation searches to a window around it,
* adds the heading term ``κ (cos(h − h_travel − offset) − 1)`` to the particles' log-weights,
* and re-initialises (reason ``"travel"``) a track whose heading has left that window (a track on
  the depth mirror ``π − h``, which no silhouette tells apart, or facing backwards).

It falls silent on its own when the path is too short, too slow or too uncertain (a person standing
or walking on the spot, a camera that follows them, clipped or missing silhouettes). At a (re)start
before a window of path exists it is read ahead from the next frames' silhouettes when the whole
sequence is given. The dynamics run at the input's frame rate (``Tracker(fps=…)``, see
:meth:`~motionbase.model.MotionModel.dynamics_at`).

The per-frame work is :meth:`Tracker.step` on an explicit :class:`TrackerState`; :meth:`Tracker.track`
is the loop over a sequence. :meth:`Tracker.step_batch` and :meth:`Tracker.track_batch` do the same
for several sequences at once, their particles weighed in one batch, each sequence's result equal
bit for bit to its own run. With ``travel=False`` the tracker is the one without any of this
(results equal, bit for bit, those of the loop it replaced with its depth-motion cue off).

A silhouette whose outline runs along the image border (the person partly out of the frame) is
*clipped*: its shape contexts describe a cut body, so by default it is treated like a blank frame
(predicted through, flagged) rather than matched or used to initialise.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import time
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Callable, Optional, Sequence, Union

import torch

from motionbase.body.mirror import depth_mirror_heading
from motionbase.body.pose import unwrap_angles
from motionbase.body.skeleton import joints_of_skeletons
from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera, upright_rotation
from motionbase.space.dynamics import noise_log_density
from motionbase.track.init import InitResult, InitSettings, auto_initialise
from motionbase.track.likelihood import (
    LikelihoodSettings,
    Query,
    ShapeContextLikelihood,
    cost_of_segment_sets,
    segment_sets,
    segments_of_joint_sets,
)
from motionbase.track.observation import CLIP_SIDES, Observation, observe
from motionbase.track.readings import DEFAULT_DECODE_WIDTH
from motionbase.track.particle_filter import (
    FilterSettings,
    FilterState,
    FilterStep,
    ParticleFilter,
    predict_filters,
    update_filters,
    wrap_angle,
)
from motionbase.track.smoother import ParticleCloud, SmootherSettings, backward_simulate, segments
from motionbase.track.trajectory import (
    BodyExtent,
    TravelEstimate,
    body_extent,
    camera_height,
    camera_to_world,
    fill_path,
    root_from_box,
    root_of_box,
    travel_direction,
    travel_log_prior,
)

if TYPE_CHECKING:
    from motionbase.track.refine import RefineResult, RefineSettings

__all__ = ["TrackerSettings", "TrackerState", "TrackedFrame", "TrackCheckpoint", "TrackCheckpoints", "TrackResult",
           "Tracker", "root_relative_joints", "step_models", "unwrap_heading"]

#: Smoothing of the running cost level (exponential moving average weight of a new frame).
COST_LEVEL_RATE = 0.1
#: Frames between two re-initialisations of a track whose heading left the direction of travel's
#: window (when one is refused, because its cost was too high, the next try waits this long).
TRAVEL_RETRY_FRAMES = 10
#: The direction of travel needs path points on at least this fraction of the window's frames.
TRAVEL_MIN_FRACTION = 0.5
#: ... and never fewer than this many.
TRAVEL_MIN_POINTS = 5
#: Half-width of the heading window around the direction of travel, in its standard deviations
#: (``sqrt(σ_travel² + spread²)``), ...
TRAVEL_WINDOW_SIGMAS = 3.0
#: ... but at least this (radians): the gait's own yaw sway and the lag of a 1 s window in a turn.
TRAVEL_MIN_HALF_WIDTH = math.radians(20.0)
#: ... and at most a quarter turn (wider says nothing a silhouette does not).
TRAVEL_MAX_HALF_WIDTH = math.pi / 2
#: The smoother's heading random walk when the filter's is 0 (radians per frame; a density needs one).
MIN_SMOOTHER_HEADING_NOISE = 1e-6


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


def _number(v: object, name: str, lo: float, hi: float = math.inf, lo_open: bool = True) -> None:
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise ConfigError(f"TrackerSettings.{name} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")


#: :attr:`TrackerSettings.reading_continuity`: 0, the motion so far left out of the choice (a
#: continuity term was measured to choose worse than the weights alone: docs/benchmarks/accuracy.md, "The
#: silhouette's two readings").
DEFAULT_READING_CONTINUITY = 0.0
#: :attr:`TrackerSettings.mirror_jump`: the share of particles that jump to their depth mirror per frame.
DEFAULT_MIRROR_JUMP = 0.1
#: ``β`` of :attr:`TrackerSettings.edge_weight`, per pixel of the occluding outlines' mean distance to
#: the frame's edges.
DEFAULT_EDGE_WEIGHT = 1.0
#: ``β`` of :attr:`TrackerSettings.feet_weight`: the log-likelihood of a particle whose feet's
#: height difference misses the silhouette's by ``feet_sigma``, seen straight from the front, is ``−β/2``.
DEFAULT_FEET_WEIGHT = 1.0
#: ``σ`` of :attr:`TrackerSettings.feet_sigma`, pixels.
DEFAULT_FEET_SIGMA = 1.5
#: The feet's heights weigh fully on a particle seen within this of straight from the front or
#: behind (its heading as seen, ``h + α``, from the optical axis), radians ...
FEET_FULL_TURN = math.radians(15.0)
#: ... and not at all beyond this; in between, linearly (from the side the silhouette's bottom
#: shows the feet one behind the other, and the costs and the readings decide there).
FEET_NO_TURN = math.radians(30.0)
#: The silhouette's bottom under a foot is its lowest row within this many columns of the foot's.
FEET_COLUMNS = 2
#: The joints whose lowest image point is each foot's (CMU names; another skeleton has no feet term).
FEET_JOINTS = (("lfoot", "ltoes"), ("rfoot", "rtoes"))
#: A reading's evidence (log-odds of the silhouette and the cloud, motion left out) below this
#: does not tell it from the other: the frame is ambiguous (log 3: odds of three to one).
AMBIGUOUS_LOG_ODDS = math.log(3.0)
#: A base space whose mirror residual is at most this has the exact left/right exchange.
MIRROR_RESIDUAL_TOLERANCE = 1e-6


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of :class:`Tracker`.

    Attributes:
        filter: particle-filter settings (particles, resampling, noise, RLS); ``heading_noise`` is
            per frame at the model's frame rate (rescaled for inputs at another rate).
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
        travel: use the direction of travel (module docstring) when the model's activity travels.
        travel_window: seconds of path the direction of travel is read from.
        travel_min_speed: ground speed (m/s) below which the direction is not used.
        travel_max_sigma: standard error (radians) of the direction above which it is not used.
        travel_accept: the re-initialisation in the direction of travel's window replaces a track
            that left it when its cost is at most this × the estimate's (the depth mirror's
            silhouette is the same, so only a failed initialisation costs more).
        travel_lookahead: at a (re)start before a window of path exists, read the direction of
            travel from the next frames' silhouettes (``track`` is given the whole sequence).
        line_of_sight: score the particles as the camera sees them. A person off the optical axis
            is seen along the line of sight, at azimuth ``α = atan((u − c_x) / f)`` from the axis
            (``u`` the silhouette box's centre column), so a body at heading ``h`` (relative to the
            axis, the tracked state) shows the silhouette of heading ``h + α`` on the likelihood's
            centred canvas; particles, initialisations and estimates are scored there. ``α = 0``
            under weak perspective. Across a 60° field of view it reaches ±30°.
        perspective: under a pinhole camera, draw the bodies with its perspective at the person's
            place (:meth:`Tracker.place`: the root's distance along the line of sight and height
            below the optical axis, from the silhouette's box): the near limbs larger and, below
            the axis, lower, which is what tells a body from its depth mirror (in a side view the
            legs exchanged, from the front the body facing away); from the front, which leg is in
            front is weighed by ``feet_weight``. Off (and under weak perspective): the canvas's weak
            perspective, the paper's.
        readings: choose each frame's estimate among the silhouette's readings
            (:meth:`Tracker.readings_of`): the cloud's dominant mode and its strongest other mode
            and, for a model whose base space has the left/right mirror
            (:meth:`~motionbase.model.MotionModel.base_mirror`), the depth mirror of each; the one
            the silhouette, the cloud's weight and the motion so far make most probable. Off: the
            filter's estimate (:attr:`FilterSettings.estimate`).
        reading_continuity: ``κ``, the width of the continuity term in units of the dynamics'
            noise: a reading ``r`` scores ``log w_r − C_r / λ − ½ ‖L⁻¹ (x_r − x̂) / κ‖²
            − ½ (Δh / (κ σ_h))²`` with ``x̂ = M1 x_{t−1} + M2 x_{t−2}`` the dynamics' prediction
            from the last two estimates (>= 0; 0, the default, leaves the motion so far out: the
            estimate is then the heavier reading).
        mirror_jump: the probability per frame that a particle jumps to its depth mirror
            (:meth:`Tracker._mirror_jumps`; in [0, 1]; only for a model with the exact mirror).
        edge_weight: ``β`` (per pixel), where the frames themselves are known (``track(frames=…)``:
            a video, a rendered trial with ``shaded``): each particle's log-likelihood gains
            ``−β (D_i − median D)``, ``D_i`` the mean distance (pixels, truncated) from its
            occluding outlines inside the silhouette (a near limb crossing a far one,
            :func:`~motionbase.vision.edges.occluding_samples`) to the frame's edges there
            (:func:`~motionbase.vision.edges.edge_map`): what tells a body from its depth mirror
            and which leg is in front, where the silhouette cannot. 0: the silhouettes alone.
        feet_weight: ``β``, under a pinhole camera: each particle seen from the front or behind
            (within :data:`FEET_NO_TURN`) gains ``−β g ((m_L − m_R) − (y_L − y_R))² / 2σ²``, with
            ``y_L``, ``y_R`` the image rows of its feet's lowest points (the body drawn at the root
            the silhouette's box places, :meth:`Tracker._feet_log_likelihood`), ``m_L``, ``m_R`` the
            silhouette's bottom under each foot's column (:func:`~motionbase.track.observation.bottom_profile`)
            and ``g`` 1 within :data:`FEET_FULL_TURN`, falling to 0 at :data:`FEET_NO_TURN`. Seen
            from the front the legs swing in depth, which the outline hardly shows, but the camera
            sees the near foot lower and the lifted one higher, so the feet's heights tell which
            leg is in front. 0: off.
        feet_sigma: ``σ`` (pixels) of ``feet_weight``.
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
    travel: bool = True
    travel_window: float = 1.0
    travel_min_speed: float = 0.4
    travel_max_sigma: float = math.radians(15.0)
    travel_accept: float = 1.5
    travel_lookahead: bool = True
    line_of_sight: bool = True
    perspective: bool = True
    readings: bool = True
    reading_continuity: float = DEFAULT_READING_CONTINUITY
    mirror_jump: float = DEFAULT_MIRROR_JUMP
    edge_weight: float = DEFAULT_EDGE_WEIGHT
    feet_weight: float = DEFAULT_FEET_WEIGHT
    feet_sigma: float = DEFAULT_FEET_SIGMA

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
        for name in ("skip_clipped", "travel", "travel_lookahead", "line_of_sight", "perspective", "readings"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"TrackerSettings.{name} must be a bool, got {getattr(self, name)!r}")
        _number(self.travel_window, "travel_window", 0.0, 60.0)
        _number(self.travel_min_speed, "travel_min_speed", 0.0, 100.0, lo_open=False)
        _number(self.travel_max_sigma, "travel_max_sigma", 0.0, math.pi)
        _number(self.travel_accept, "travel_accept", 0.0)
        _number(self.reading_continuity, "reading_continuity", 0.0, lo_open=False)
        _number(self.mirror_jump, "mirror_jump", 0.0, 1.0, lo_open=False)
        _number(self.edge_weight, "edge_weight", 0.0, 1e3, lo_open=False)
        _number(self.feet_weight, "feet_weight", 0.0, 1e3, lo_open=False)
        _number(self.feet_sigma, "feet_sigma", 0.0, 1e3)


@dataclass(frozen=True)
class TrackerState:
    """Everything the tracker carries from one frame to the next (:meth:`Tracker.step`).

    Attributes:
        frame: index of the next frame.
        filter: the particle filter's state (one sequence), ``None`` before the first initialisation.
        temperature: λ of the likelihood (of the last initialisation).
        level: running level of the best particle's cost.
        need_init: no track yet, or the last frames lost it on their cost.
        gap: blank (or clipped) frames in a row.
        n_lost: frames in a row lost on their cost.
        x, heading: the last estimate.
        extent: the last estimate's body extent (places the root), ``None`` before the first.
        path: ``(frame, (X, Y, Z))`` root positions of the last ``travel_window`` seconds (camera
            frame, metres) that the direction of travel is read from.
        start_travel: the direction of travel read ahead at the last (re)start, and the frame up to
            which it stands in for the path's own.
        last_travel_try: frame of the last re-initialisation tried because the track left the
            direction of travel.
        inits: every initialisation so far: ``{"frame", "reason", "bin", "cost", "temperature",
            "evaluations"}``.
        x_prev: the estimate before the last (``None`` right after an initialisation): with ``x``
            it predicts the next, which the choice among the readings is continuous with.
        start_mirrored: the first initialisation is taken as its depth mirror
            (:meth:`Tracker.mirrored_start`): the track starts on the silhouette's other reading.
        start_exchanged: the first initialisation (after its depth mirror, with ``start_mirrored``)
            is taken with its legs exchanged at its heading (:meth:`Tracker.exchanged_start`): seen
            from the front or behind, the masks' other reading of which leg is in front.

    Shapes:
        x, x_prev: (p,); heading: ().
    """

    frame: int
    filter: Optional[FilterState]
    temperature: Optional[float]
    level: Optional[float]
    need_init: bool
    gap: int
    n_lost: int
    x: torch.Tensor
    heading: torch.Tensor
    extent: Optional[BodyExtent] = None
    path: tuple = ()
    start_travel: Optional[tuple] = None
    last_travel_try: float = -math.inf
    inits: tuple = ()
    x_prev: Optional[torch.Tensor] = None
    start_mirrored: bool = False
    start_exchanged: bool = False


@dataclass(frozen=True)
class TrackedFrame:
    """What :meth:`Tracker.step` found on one frame.

    Attributes:
        frame: its index.
        base: base coordinates of the estimate; heading: its heading (radians, in [−π, π]).
        cost: matching cost of the estimate (NaN on blank frames); best_cost: the lowest particle cost.
        ess: effective sample size after weighting.
        valid: the frame had a usable silhouette; lost: flagged lost; reinit: initialised here;
            clipped: the silhouette touched a clipping border.
        root: the root's position in the camera frame, metres (NaN where not measured: no usable
            silhouette, or one cut by the image border).
        down: how far the estimate's body reaches below its root, metres (to the ground).
        travel: the direction of travel used on this frame (``None``: silent).
        cloud: the filter's particles after this frame (kept when asked for: the smoother's input).
        alt_base, alt_heading: the other reading of the silhouette (:meth:`Tracker.readings_of`;
            ``None`` where none was weighed: blank frames, (re)starts, ``readings`` off).
        reading_prob: the estimate's probability against the other reading (silhouette, cloud and
            the motion so far; NaN where none was weighed).
        reading_evidence: the log-odds of the estimate against the other reading from the
            silhouette and the cloud alone (the motion left out); below
            :data:`AMBIGUOUS_LOG_ODDS` the silhouette did not tell them apart.

    Shapes:
        base, alt_base: (p,); heading, alt_heading: (); root: (3,).
    """

    frame: int
    base: torch.Tensor
    heading: torch.Tensor
    cost: float
    best_cost: float
    ess: float
    valid: bool
    lost: bool
    reinit: bool
    clipped: bool
    root: torch.Tensor
    down: float
    travel: Optional[TravelEstimate] = None
    cloud: Optional[ParticleCloud] = field(default=None, repr=False)
    alt_base: Optional[torch.Tensor] = None
    alt_heading: Optional[torch.Tensor] = None
    reading_prob: float = float("nan")
    reading_evidence: float = float("nan")

    @property
    def root_measured(self) -> bool:
        return bool(torch.isfinite(self.root).all())

    def record(self) -> dict:
        """The frame as the plain values :class:`~motionbase.track.stream.TrackStream` writes."""
        tr = self.travel
        return {"base": self.base, "heading": self.heading, "cost": self.cost, "valid": self.valid,
                "lost": self.lost, "reinit": self.reinit, "clipped": self.clipped,
                "root": [float(v) for v in self.root.tolist()] if self.root_measured else None,
                "down": self.down if math.isfinite(self.down) else None,
                "travel": float(tr.heading) if tr is not None else None,
                "alt_base": [float(v) for v in self.alt_base.tolist()] if self.alt_base is not None else None,
                "alt_heading": float(self.alt_heading) if self.alt_heading is not None else None,
                "reading_prob": self.reading_prob if math.isfinite(self.reading_prob) else None,
                "reading_evidence": self.reading_evidence if math.isfinite(self.reading_evidence) else None}


@dataclass(frozen=True)
class TrackCheckpoints:
    """Where a track stood before each of its frames (``track(keep_checkpoints=True)``): enough to
    track on from any of them (:meth:`TrackResult.checkpoint`, ``track(resume=...)``) with the same
    numbers as the track had, without tracking the frames before it again.

    Attributes:
        frames: the :class:`TrackedFrame` of every frame.
        states: the :class:`TrackerState` before each frame (before any ``mirror_at`` turn there),
            and after the last: T + 1 of them.
        generator_states: the generator's state at the same T + 1 points (``torch.Generator.get_state``).
        observations: the observations the filter read (with ``keep_observations``; else None).
        camera: the camera the track ran under.
        seconds: the track's loop seconds over its T frames (a resumed track counts, pro rata, the
            earlier track's for the frames before its checkpoint).
    """

    frames: tuple = field(repr=False)
    states: tuple = field(repr=False)
    generator_states: tuple = field(repr=False)
    observations: Optional[tuple] = field(default=None, repr=False)
    camera: Optional[ImageCamera] = None
    seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class TrackCheckpoint:
    """A track before its frame ``frame`` (:meth:`TrackResult.checkpoint`): what ``track(resume=...)``
    starts from. ``source`` holds the frames before it and where the track stood on each."""

    frame: int
    source: TrackCheckpoints = field(repr=False)


@dataclass(frozen=True)
class TrackResult:
    """Per-frame output of :meth:`Tracker.track`.

    Attributes:
        base: (T, p) base coordinates (weighted mean of the particles).
        heading: (T,) body yaw relative to the camera, radians (unwrapped over time).
        poses: (T, C) AMC channels in degrees with the heading in the root rotation and the root's
            translation in the world frame of the exported motion (Y up, ground at 0, ASF units;
            0 when the path was never measured).
        joints: (T, J, 3) root-relative joints in metres in the camera frame (OpenCV axes).
        joints_world: (T, J, 3) root-relative joints in the world frame (Y up).
        root: (T, 3) the root in the camera frame, metres; frames where it was not measured are
            filled by interpolation (all NaN when none was measured).
        root_measured: (T,) the root was measured on this frame.
        root_world: (T, 3) the root in the world frame (Y up, ground at 0), metres.
        travel: (T,) the direction of travel used on each frame, radians (NaN: silent).
        cost: (T,) matching cost of the estimate (NaN on blank frames).
        best_cost: (T,) the lowest particle cost of the frame (NaN on blank frames).
        ess: (T,) effective sample size after weighting.
        valid: (T,) frame had a usable silhouette (not blank, not clipped when clipped ones are skipped).
        lost: (T,) frame flagged lost (blank, clipped, or cost far above its running level).
        clipped: (T,) the silhouette touched the image border.
        reinit: (T,) the initialisation ran at this frame.
        temperature: λ of the likelihood (of the last initialisation).
        seconds: wall-clock time of the tracking loop.
        camera: the input's camera.
        camera_height: the camera's height above the ground, metres (None when never measured).
        dynamics_fps: the frame rate the dynamics ran at.
        clouds: per frame the filter's particles (``track(keep_clouds=True)``; None before the
            first initialisation), the smoother's input.
        spread: (T,) after :meth:`Tracker.smooth`, the standard deviation of the joints' positions
            over the smoothed draws, mm (mean over joints; NaN where not smoothed).
        passes: the passes that made these estimates (``"filter"``, ``"smoother"``, ``"refine"``).
        observations: per frame the :class:`~motionbase.track.observation.Observation` the filter
            read (``track(keep_observations=True)``), which :meth:`Tracker.refine` and the outputs
            then read instead of measuring every mask again.
        mirrored: (T,) bool, the frames :meth:`Tracker.mirror_frames` replaced by their depth
            mirrors (None: none was), with ``mirrored_sights`` (T,) the lines of sight it mirrored
            them across.
        alt_base, alt_heading: (T, p), (T,) the other reading of each frame's silhouette
            (:meth:`Tracker.readings_of`; NaN where none was weighed).
        alt_joints: (T, J, 3) its root-relative joints in the camera frame (NaN likewise).
        reading_prob: (T,) the estimate's probability against the other reading (NaN likewise).
        reading_evidence: (T,) the log-odds of the estimate against the other from the silhouette
            and the cloud alone (NaN likewise; +inf where the cloud had one mode and the model no mirror).
        checkpoints: where the filter stood before each frame (``track(keep_checkpoints=True)``;
            None otherwise): the track as the filter ran it, which the passes that replace
            estimates afterwards (:meth:`Tracker.mirror_frames`, :meth:`Tracker.decode_readings`)
            leave as it was.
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
    root: Optional[torch.Tensor] = None
    root_measured: Optional[torch.Tensor] = None
    root_world: Optional[torch.Tensor] = None
    travel: Optional[torch.Tensor] = None
    camera: Optional[ImageCamera] = None
    camera_height: Optional[float] = None
    dynamics_fps: Optional[float] = None
    clouds: Optional[list] = field(default=None, repr=False)
    spread: Optional[torch.Tensor] = None
    passes: tuple = ("filter",)
    observations: Optional[list] = field(default=None, repr=False)
    mirrored: Optional[torch.Tensor] = None
    mirrored_sights: Optional[torch.Tensor] = None
    alt_base: Optional[torch.Tensor] = None
    alt_heading: Optional[torch.Tensor] = None
    alt_joints: Optional[torch.Tensor] = None
    reading_prob: Optional[torch.Tensor] = None
    reading_evidence: Optional[torch.Tensor] = None
    checkpoints: Optional[TrackCheckpoints] = field(default=None, repr=False)

    @property
    def ambiguous(self) -> torch.Tensor:
        """(T,) frames whose silhouette (and cloud) did not tell the estimate from the other
        reading (:attr:`reading_evidence` below :data:`AMBIGUOUS_LOG_ODDS`)."""
        if self.reading_evidence is None:
            return torch.zeros(self.n_frames, dtype=torch.bool)
        return self.reading_evidence < AMBIGUOUS_LOG_ODDS

    @property
    def n_frames(self) -> int:
        return int(self.base.shape[0])

    def checkpoint(self, frame: int) -> TrackCheckpoint:
        """The track before frame ``frame`` (``0 ≤ frame ≤ T``), to track on from with
        ``track(resume=...)``.

        Raises:
            ConfigError: the track kept no checkpoints (``keep_checkpoints``), or ``frame`` is not
                an index in ``[0, T]``.
        """
        if self.checkpoints is None:
            raise ConfigError("this track kept no checkpoints: track it with keep_checkpoints=True")
        n = len(self.checkpoints)
        if not _is_frame_index(frame, n + 1):
            raise ConfigError(f"checkpoint: frame must be an index in [0, {n}], got {frame!r}")
        return TrackCheckpoint(int(frame), self.checkpoints)

    @property
    def fps(self) -> float:
        """Frames tracked per second of wall-clock time."""
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")


Lookahead = Union[Sequence[Observation], Callable[[], Sequence[Observation]]]


class _Record:
    """A private mutable record whose fields a frame's work sets several at a time (its subclasses'
    slots refuse a name they do not have)."""

    __slots__ = ()

    def update(self, **changes) -> None:
        for name, value in changes.items():
            setattr(self, name, value)


@dataclass(slots=True)
class _Progress(_Record):
    """A sequence's :class:`TrackerState` as one frame's work updates it (private, mutable; the
    state's fields but the frame and the initialisations)."""

    filter: Optional[FilterState]
    temperature: Optional[float]
    level: Optional[float]
    need_init: bool
    gap: int
    n_lost: int
    x: Optional[torch.Tensor]
    heading: Optional[torch.Tensor]
    extent: Optional[object]
    path: tuple
    start_travel: Optional[tuple]
    last_travel_try: int
    x_prev: Optional[torch.Tensor]
    start_mirrored: bool
    start_exchanged: bool

    @classmethod
    def of(cls, state: "TrackerState") -> "_Progress":
        return cls(**{f.name: getattr(state, f.name) for f in fields(cls)})


@dataclass(slots=True)
class _FrameOut(_Record):
    """What one frame's work found (private, mutable): the estimate's cost, the best particle's,
    the ESS, whether it (re)initialised, the other reading, and the estimate's render where the
    readings made it (used once, by the estimates' costs)."""

    cost: float = float("nan")
    best: float = float("nan")
    ess: float = float("nan")
    reinit: bool = False
    alt_base: Optional[torch.Tensor] = None
    alt_heading: Optional[torch.Tensor] = None
    reading_prob: float = float("nan")
    reading_evidence: float = float("nan")
    estimate_joints: Optional[torch.Tensor] = None
    estimate_cost: Optional[float] = None


@dataclass
class _FrameWork:
    """One sequence's frame while :meth:`Tracker.step_batch` (or :func:`step_models`) works on it
    (private, mutable).

    ``st``: the state being updated; ``out``: what the frame found; ``tracking``: the filter
    predicts and weighs on this frame (neither blank nor a (re)start); ``at``: the person's place
    the bodies are drawn at (:meth:`Tracker.place`; None: weak perspective); ``through``: a blank
    frame whose filter is predicted through it together with the others' (:func:`_predict_through`).
    """

    t: int
    obs: Observation
    generator: torch.Generator
    camera: ImageCamera
    st: _Progress
    inits: list
    usable: bool
    sight: float
    travel: Optional[TravelEstimate]
    at: Optional[torch.Tensor] = None
    lost: bool = False
    tracking: bool = False
    propose: Optional[bool] = None
    through: bool = False
    out: _FrameOut = field(default_factory=_FrameOut)


def _check_checkpoint(cp, length: int, k: int) -> None:
    """A sequence's ``resume``: None or a :class:`TrackCheckpoint` of a track of its length, or of
    its first frames (a track ended by ``stop``).

    Raises:
        ConfigError: anything else. ShapeError: a checkpoint of a track of more frames.
    """
    if cp is None:
        return
    if not isinstance(cp, TrackCheckpoint):
        raise ConfigError(f"track_batch: sequence {k}'s resume must be None or a TrackCheckpoint "
                          f"(TrackResult.checkpoint), got {type(cp).__name__}")
    if len(cp.source) > length:
        raise ShapeError(f"track_batch: sequence {k} has {length} frames but its checkpoint is of a track of "
                         f"{len(cp.source)}")


def _without_edges(obs: Observation) -> Observation:
    """An observation as a result keeps it: a frame's edges are read once, by the filter."""
    return obs if obs.edges is None else replace(obs, edges=None)


def _is_frame_index(v, stop: int) -> bool:
    """``v`` an integer (a numpy one too, not a bool) in ``[0, stop)``."""
    return not isinstance(v, bool) and isinstance(v, numbers.Integral) and 0 <= v < stop


def _frame_set(at, length: int, k: int) -> frozenset:
    """A sequence's ``mirror_at`` (None, a frame index or several) as a set of frame indices.

    Raises:
        ConfigError: anything else, or an index outside ``[0, length)``.
    """
    if at is None:
        items: tuple = ()
    elif isinstance(at, (list, tuple, set, frozenset, range)):
        items = tuple(at)
    else:
        items = (at,)
    for a in items:
        if not _is_frame_index(a, length):
            raise ConfigError(f"track_batch: sequence {k}'s mirror_at must be None, a frame index in [0, {length}) "
                              f"or a sequence of them, got {at!r}")
    return frozenset(int(a) for a in items)


class Tracker:
    """Track a silhouette sequence with a trained :class:`~motionbase.model.MotionModel`.

    Args:
        model: the trained model (on the device and dtype to track with).
        settings: tracker settings.
        fps: the input's frame rate (default the model's): the direction of travel's window is
            counted in its frames and its times.
        dynamics_fps: the rate the dynamics run at (default ``fps``;
            :meth:`~motionbase.model.MotionModel.dynamics_at`). Another than ``fps`` only for a model
            that cannot retime its dynamics (``dynamics_fps = model.fps``).

    Raises:
        ConfigError: a rate that is not a positive finite number, or a dynamics rate other than the
            model's for a model that cannot retime its dynamics.
    """

    def __init__(self, model, settings: TrackerSettings = TrackerSettings(), fps: float | None = None,
                 dynamics_fps: float | None = None):
        self.model = model
        self.settings = settings
        for name, v in (("fps", fps), ("dynamics_fps", dynamics_fps)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf):
                raise ConfigError(f"the frame rate {name} must be a positive finite number, got {v!r}")
        self.fps = float(model.fps if fps is None else fps)
        self._dynamics_fps = float(self.fps if dynamics_fps is None else dynamics_fps)
        dynamics = model.dynamics_at(self._dynamics_fps)
        fs = settings.filter
        if dynamics is not model.dynamics:
            # a random walk's per-frame step scales with the square root of the frame interval
            fs = replace(fs, heading_noise=fs.heading_noise * math.sqrt(model.fps / self._dynamics_fps))
        self.likelihood = ShapeContextLikelihood(model, settings.likelihood)
        self.filter = ParticleFilter(dynamics, fs)
        loc = getattr(model, "locomotion", None)
        #: whether the direction of travel is used: the setting, for a model whose activity travels
        self.uses_travel = bool(settings.travel and loc is not None and loc.travels)
        self.travel_frames = max(2, int(round(settings.travel_window * self.fps)))
        #: the left/right exchange in base coordinates, where the model has it exactly (else None)
        self._mirror = _exact_mirror(model) if settings.readings else None
        g = model.geometry
        self._segments = (g.start, g.end, g.radius)
        self._nominal = self._nominal_extent()
        #: each foot's joint indices (:data:`FEET_JOINTS`), None for a skeleton without them
        names = list(model.skeleton.joint_names)
        self._feet = (tuple(tuple(names.index(n) for n in foot) for foot in FEET_JOINTS)
                      if all(n in names for foot in FEET_JOINTS for n in foot) else None)

    @property
    def dynamics_fps(self) -> float:
        """The frame rate the dynamics run at."""
        return self._dynamics_fps

    @property
    def feet_joints(self) -> Optional[tuple]:
        """Each foot's joint indices in the model's skeleton (:data:`FEET_JOINTS`: left, then
        right), or None for a skeleton without them (the feet term then weighs nothing)."""
        return self._feet

    # ----------------------------------------------------------------------------------- pieces

    def observe(self, mask) -> Observation:
        """The frame's :class:`~motionbase.track.observation.Observation` under these settings (with
        the silhouette's bottom where :attr:`TrackerSettings.feet_weight` is on)."""
        s = self.settings
        return observe(mask, self.likelihood, s.min_area, s.border, s.clip_sides,
                       bottom=s.feet_weight > 0 and self._feet is not None)

    def observe_frame(self, mask, frame=None) -> Observation:
        """:meth:`observe`, with the frame's edges inside the silhouette
        (:func:`~motionbase.vision.edges.edge_map`) when the ``frame`` itself is given (8-bit grey
        (H, W) or RGB (H, W, 3)) and :attr:`TrackerSettings.edge_weight` is on."""
        obs = self.observe(mask)
        if frame is None or not self.settings.edge_weight > 0 or not obs.present:
            return obs
        from motionbase.vision.edges import edge_map

        return replace(obs, edges=edge_map(frame, torch.as_tensor(mask) != 0))

    def observations_of(self, result: Optional["TrackResult"], masks) -> list[Observation]:
        """Each frame's observation of ``masks``: those ``result`` kept
        (``track(keep_observations=True)``) when it kept one per mask, else measured again.

        Shapes:
            masks: (T, H, W) → T observations.
        """
        kept = result.observations if result is not None else None
        if kept is not None and len(kept) == len(masks):
            return list(kept)
        return [self.observe(masks[t]) for t in range(len(masks))]

    def query(self, mask) -> Optional[Query]:
        """The frame's query, or ``None`` when it has no usable silhouette."""
        return self.observe(mask).query

    def initialise(self, query: Query, generator: torch.Generator, hemisphere: int | None = None,
                   window: tuple[float, float] | None = None, sight: float = 0.0,
                   at: Optional[torch.Tensor] = None) -> InitResult:
        """Paper Sec. 5.1 on one frame.

        ``hemisphere``: search only the headings facing (``+1``) or turned from (``−1``) the camera;
        ``window``: only those within ``(centre, half_width)`` radians; ``sight``: the line of
        sight's azimuth α (:meth:`line_of_sight`): headings are scored as ``h + α``, the result's
        heading is relative to the optical axis; ``at``: the person's place the candidates are
        drawn at (:meth:`place`; None: weak perspective).

        Shapes:
            query: one frame's query, at: (2,) → InitResult with x (p,), heading ().

        Raises:
            ConfigError: a bad ``hemisphere`` or ``window``, or both.
        """
        lk = self.likelihood

        def cost(x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
            with torch.inference_mode():  # as the loop's weighing (_weigh_groups); the costs handed on are normal
                c = lk.cost(x, _turn(h, sight), query, at)
            return _copy(c)

        return auto_initialise(self.model.prior, cost, generator, self.settings.init, hemisphere, window)

    def line_of_sight(self, obs: Observation, camera: ImageCamera) -> float:
        """Azimuth α (radians) of the line of sight to the person from the optical axis, ``atan((u − c_x) / f)``.

        ``u`` is the centre column of the silhouette's box; 0 without a silhouette, under weak
        perspective, or with ``line_of_sight`` off.
        """
        if not self.settings.line_of_sight or not camera.perspective or obs.bbox is None:
            return 0.0
        x0, _, x1, _ = obs.bbox
        # α = atan((u − c_x) / f)
        return math.atan((0.5 * (x0 + x1) - camera.principal_point[0]) / camera.focal)

    def place(self, obs: Observation, camera: ImageCamera) -> Optional[torch.Tensor]:
        """Where a pinhole camera sees the person on one frame, as the bodies are drawn there
        (:attr:`TrackerSettings.perspective`, :meth:`ShapeContextLikelihood.segments_of_joints`):
        ``(D, Y)``, the root's distance along the line of sight ``√(X² + Z²)`` and its height
        below the optical axis ``Y`` (metres, camera frame), the root placed from the silhouette's
        box with the body's nominal size (:meth:`root`). The frame's silhouette alone decides it,
        not the estimate, so that the place does not feed back into the poses that are weighed
        there (a pose's own extent moves ``D`` by a few per cent, which barely changes
        ``k = D / (D + z)``). None under weak perspective, with ``perspective`` off, or where the
        box cannot place the root.

        Shapes:
            → (2,) in the model's dtype.
        """
        if not self.settings.perspective or not camera.perspective or obs.bbox is None:
            return None
        X, Y, Z = self._root_floats(obs, self._nominal, camera)
        if not (math.isfinite(X) and math.isfinite(Y) and math.isfinite(Z)) or not Z > 0:
            return None
        # D = √(X² + Z²)
        return torch.tensor([math.hypot(X, Z), Y], dtype=self.model.dtype, device=self.model.device)

    def extent(self, x: torch.Tensor, heading: torch.Tensor) -> BodyExtent:
        """Body extents of estimates in the tracking camera's axes.

        Shapes:
            x: (N, p), heading: (N,) → BodyExtent of (N,).
        """
        return self._extent_of_joints(self.model.joints(x, heading))

    def _extent_of_joints(self, joints: torch.Tensor) -> BodyExtent:
        R = self.likelihood.camera.R.to(joints)
        start, end, radius = self._segments
        return body_extent(joints @ R.transpose(-1, -2), start, end, radius.to(joints))

    def _nominal_extent(self) -> BodyExtent:
        """The key frames' mean vertical extent, the root placed at the box's centre: the body's size
        before any pose is known (the direction of travel does not depend on it)."""
        with torch.no_grad():
            e = self.extent(self.model.key_frames, torch.zeros(self.model.key_frames.shape[0],
                                                                dtype=self.model.dtype, device=self.model.device))
        z = torch.zeros((), dtype=torch.float64)
        return BodyExtent(e.up.mean().double(), e.down.mean().double(), z, z)

    def root(self, obs: Observation, extent: BodyExtent, camera: ImageCamera) -> torch.Tensor:
        """The root's position in the camera frame on one frame (NaN when the silhouette cannot place it).

        Shapes:
            → (3,) metres.
        """
        return torch.tensor(self._root_floats(obs, extent, camera), dtype=torch.float64)

    def _root_floats(self, obs: Observation, extent: BodyExtent, camera: ImageCamera) -> tuple[float, float, float]:
        """:meth:`root` as three floats (NaN when the silhouette cannot place it): :func:`root_of_box`,
        bit for bit :func:`root_from_box`, which runs where a zero extent or scale would divide by zero."""
        if not obs.present or obs.touches_border or (obs.clipped and self.settings.skip_clipped):
            return (math.nan,) * 3
        e = tuple(float(v) for v in (extent.up, extent.down, extent.left, extent.right))
        try:
            return root_of_box(obs.bbox, *e, camera)
        except ZeroDivisionError:
            box = torch.tensor(obs.bbox, dtype=torch.float64)
            return tuple(root_from_box(box, BodyExtent(*(torch.tensor(v, dtype=torch.float64) for v in e)),
                                       camera).tolist())

    def travel_of(self, path: Sequence[tuple[int, Sequence[float]]], frame: int) -> Optional[TravelEstimate]:
        """The direction of travel from path points of the ``travel_window`` before ``frame`` (``None``: silent).

        ``path``: ``(frame, (X, Y, Z))`` root positions in the camera frame.
        """
        if not self.uses_travel:
            return None
        pts = [(k, p) for k, p in path if frame - self.travel_frames <= k < frame]
        need = max(TRAVEL_MIN_POINTS, math.ceil(TRAVEL_MIN_FRACTION * self.travel_frames))
        if len(pts) < need:
            return None
        s = self.settings
        t = torch.tensor([k / self.fps for k, _ in pts], dtype=torch.float64)
        xyz = torch.tensor([list(p) for _, p in pts], dtype=torch.float64)
        est = travel_direction(t, xyz, TRAVEL_MIN_POINTS, s.travel_min_speed, s.travel_max_sigma)
        return est if bool(est.active) else None

    def lookahead_travel(self, observations: Sequence[Observation], start: int, camera: ImageCamera
                         ) -> Optional[TravelEstimate]:
        """The direction of travel read from the silhouettes of frames ``start, start + 1, …`` with the
        body's nominal size (no pose is known yet); ``None`` when silent."""
        if not self.uses_travel:
            return None
        path = []
        for k, obs in enumerate(observations[: self.travel_frames]):
            r = self.root(obs, self._nominal, camera)
            if bool(torch.isfinite(r).all()):
                path.append((start + k, tuple(r.tolist())))
        return self.travel_of(path, start + self.travel_frames)

    def travel_window_of(self, travel: Optional[TravelEstimate]) -> Optional[tuple[float, float]]:
        """``(centre, half_width)`` of the headings the direction of travel allows (``None``: all)."""
        if travel is None:
            return None
        loc = self.model.locomotion
        sd = math.sqrt(float(travel.sigma) ** 2 + loc.spread ** 2)
        half = min(TRAVEL_MAX_HALF_WIDTH, max(TRAVEL_MIN_HALF_WIDTH, TRAVEL_WINDOW_SIGMAS * sd))
        return float(travel.heading) + loc.offset, half

    # ------------------------------------------------------------------------------------ step

    def initial_state(self, start_mirrored: bool = False, start_exchanged: bool = False) -> TrackerState:
        """The state before the first frame; ``start_mirrored``: the first initialisation is taken
        as its depth mirror (:meth:`mirrored_start`); ``start_exchanged``: then with its legs
        exchanged (:meth:`exchanged_start`)."""
        m = self.model
        return TrackerState(frame=0, filter=None, temperature=None, level=None, need_init=True, gap=0, n_lost=0,
                            x=torch.zeros(m.n_components, dtype=m.dtype, device=m.device),
                            heading=torch.zeros((), dtype=m.dtype, device=m.device),
                            start_mirrored=bool(start_mirrored), start_exchanged=bool(start_exchanged))

    def step(self, state: TrackerState, obs: Observation, generator: torch.Generator,
             camera: Optional[ImageCamera] = None, lookahead: Lookahead = (),
             keep_cloud: bool = False, propose: Optional[bool] = None) -> tuple[TrackerState, TrackedFrame]:
        """Track one frame: the state after it and what was found on it.

        Args:
            state: the state before this frame (:meth:`initial_state` for the first).
            obs: this frame's observation (:meth:`observe`).
            generator: the only source of randomness.
            camera: the input's camera (default :meth:`ImageCamera.for_input` of the frame's size).
            lookahead: the next frames' observations (or a function returning them, called only
                when needed): the direction of travel is read from them at a (re)start.
            keep_cloud: return the filter's particles after this frame in the frame (for the smoother).
            propose: whether the initialisation runs as a proposal on this frame: ``None`` follows
                ``settings.propose_every`` (every that many frames after the last initialisation),
                ``True`` runs it, ``False`` does not (a bank that shares one model's proposals
                between its activities decides so). A frame that is not tracked (blank, a (re)start)
                or is lost proposes nothing, nor does one whose track is sent back to the direction
                of travel's headings (that search runs instead).

        Raises:
            ShapeError: an observation of another image size than the camera's.
            ConfigError: ``propose`` not None, True or False.
        """
        return self.step_batch([state], [obs], [generator], [camera], [lookahead], keep_cloud, [propose])[0]

    def step_batch(self, states: Sequence[TrackerState], observations: Sequence[Observation],
                   generators: Sequence[torch.Generator], cameras: Sequence[Optional[ImageCamera]] | None = None,
                   lookaheads: Sequence[Lookahead] | None = None, keep_cloud: bool = False,
                   proposals: Sequence[Optional[bool]] | None = None) -> list[tuple[TrackerState, TrackedFrame]]:
        """:meth:`step` on one frame of each of several sequences, the particles of all of them in one batch.

        Every sequence has its own state, observation, generator, camera, look-ahead and ``propose``
        (``proposals``, default all ``None``), and gets
        exactly what :meth:`step` would give it alone (bit for bit): its random numbers come from its
        own generator in the same order, and the batched work (the particles' costs, the filter's
        update, the estimates' costs) is done row by row. Initialisations and blank frames run per
        sequence.

        The frame's work runs under :func:`torch.inference_mode`: the same kernels and numbers as
        under ``no_grad``, without autograd's records and version counters on its thousands of
        small operations. The :class:`TrackedFrame` holds normal tensors (copied out of it); the
        tensors of the :class:`TrackerState` (the particles, the estimates) are inference tensors,
        which the next step reads (clone one to change it in place or to use it with autograd).

        Raises:
            ShapeError: lists of different lengths, or an observation of another image size than
                its camera's.
            ConfigError: a ``proposals`` flag not None, True or False.
        """
        n = len(states)
        cameras = [None] * n if cameras is None else list(cameras)
        lookaheads = [()] * n if lookaheads is None else list(lookaheads)
        proposals = [None] * n if proposals is None else list(proposals)
        if not (len(observations) == len(generators) == len(cameras) == len(lookaheads) == len(proposals) == n):
            raise ShapeError(f"step_batch: {n} states, {len(observations)} observations, {len(generators)} generators, "
                             f"{len(cameras)} cameras, {len(lookaheads)} look-aheads and {len(proposals)} proposal "
                             "flags; one of each per sequence")
        _check_proposals(proposals)
        with torch.inference_mode():  # the frame's work without autograd's records (see _weigh_groups)
            together = _own_generators(generators)
            work = [self._begin(*args, together=together)
                    for args in zip(states, observations, generators, cameras, lookaheads, proposals)]
            _predict_through([(self, w) for w in work if w.through])
            tracking = [w for w in work if w.tracking]
            if tracking:
                self._weigh(tracking)
            done = [self._finish(w, keep_cloud) for w in work]
        return [(state, _copy_frame(frame)) for state, frame in done]

    # one sequence's frame in three parts: _begin (what the frame is; blank frames and (re)starts
    # done here), _weigh (predict, weigh and update the tracking sequences together), _finish
    # (proposals, the root's place on the path, the new state)

    def _begin(self, state: TrackerState, obs: Observation, generator: torch.Generator,
               camera: Optional[ImageCamera], lookahead: Lookahead, propose: Optional[bool] = None,
               together: bool = False) -> "_FrameWork":
        """What the frame is; blank frames and (re)starts done here. ``together``: a blank frame's
        filter is left to :func:`_predict_through` (with the other sequences' of the frame, when every
        sequence draws from a generator of its own), else predicted through here."""
        s = self.settings
        pf = self.filter
        camera = camera or ImageCamera.for_input(obs.image_size)
        if tuple(camera.image_size) != tuple(obs.image_size):
            raise ShapeError(f"the observation is {obs.image_size} pixels but the camera's images are {camera.image_size}")
        t = state.frame
        st = _Progress.of(state)
        w = _FrameWork(t=t, obs=obs, generator=generator, camera=camera, st=st, inits=list(state.inits),
                       usable=obs.present and not (obs.clipped and s.skip_clipped), sight=self.line_of_sight(obs, camera),
                       travel=self.travel_of(st.path, t), propose=propose)
        if w.usable:
            w.at = self.place(obs, camera)
        if w.travel is None and st.start_travel is not None and t < st.start_travel[1]:
            w.travel = st.start_travel[0]
        if not w.usable:
            # blank or clipped: predict only (an all −inf likelihood keeps the prior weights), flag it
            w.lost = True
            if st.filter is not None:
                if together:
                    w.through = True
                else:
                    _predict_through([(self, w)])
            st.gap += 1
        elif st.need_init or st.gap > s.max_gap:
            travel = w.travel
            if travel is None and s.travel_lookahead and self.uses_travel:
                ahead = lookahead() if callable(lookahead) else lookahead
                travel = self.lookahead_travel([obs, *ahead], t, camera)
                st.start_travel = (travel, t + self.travel_frames) if travel is not None else None
                w.travel = travel
            init = self.initialise(obs.query, generator, None, self.travel_window_of(travel), w.sight, w.at)
            mirrored = st.start_mirrored and not w.inits
            if mirrored:
                init = self.mirrored_start(init, obs.query, w.sight, w.at)
            exchanged = st.start_exchanged and not w.inits
            if exchanged:
                init = self.exchanged_start(init, obs.query, w.sight, w.at)
            self._adopt(w, init, "lost" if w.inits else "start", mirrored, exchanged)
            w.lost = False
        else:
            w.tracking = True
        return w

    def _blank_loglik(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return torch.full(x.shape[:2], -math.inf, dtype=self.model.dtype, device=self.model.device)

    def mirrored_start(self, init: InitResult, query: Query, sight: float = 0.0,
                       at: Optional[torch.Tensor] = None) -> InitResult:
        """An initialisation's depth mirror: its pose's left/right exchange
        (:meth:`~motionbase.model.MotionModel.base_mirror`, projected onto the base space where the
        model was not trained with its mirror) at the mirrored heading ``π − h − 2α``
        (:func:`~motionbase.body.mirror.depth_mirror_heading`), with its own cost on the frame; the
        search's shortlist and candidates are the initialisation's.

        Shapes:
            init.x: (p,), init.heading: () → the same.
        """
        x = self.model.base_mirror()(init.x)
        h = depth_mirror_heading(init.heading, sight)
        c = self.likelihood.cost(x[None].to(self.model.dtype), _turn(h[None].to(self.model.dtype), sight), query, at)[0]
        return replace(init, x=x, heading=h, cost=c)

    def exchanged_start(self, init: InitResult, query: Query, sight: float = 0.0,
                        at: Optional[torch.Tensor] = None) -> InitResult:
        """An initialisation with its legs exchanged: its pose's left/right exchange
        (:meth:`~motionbase.model.MotionModel.base_mirror`, projected onto the base space where the
        model was not trained with its mirror) at the same heading, with its own cost on the frame;
        the search's shortlist and candidates are the initialisation's. Seen from the front or
        behind, the exchange moves the other leg forward and casts nearly the same silhouette (the
        masks' other reading; the feet's heights, :attr:`TrackerSettings.feet_weight`, weigh it).

        Shapes:
            init.x: (p,), init.heading: () → the same.
        """
        x = self.model.base_mirror()(init.x)
        c = self.likelihood.cost(x[None].to(self.model.dtype), _turn(init.heading[None].to(self.model.dtype), sight),
                                 query, at)[0]
        return replace(init, x=x, cost=c)

    def _adopt(self, w: "_FrameWork", init: InitResult, reason: str, mirrored: bool = False,
               exchanged: bool = False) -> None:
        """Start the filter (again) from an initialisation (``mirrored``: its depth mirror,
        ``exchanged``: its legs exchanged, each said in the record)."""
        model, pf = self.model, self.filter
        w.inits.append({"frame": w.t, "reason": reason, "bin": init.bin, "cost": float(init.cost),
                        "temperature": init.temperature, "evaluations": init.n_evaluations,
                        **({"mirrored": True} if mirrored else {}), **({"exchanged": True} if exchanged else {})})
        x0, h0 = init.x.to(model.device, model.dtype), init.heading.to(model.device, model.dtype)
        w.st.update(temperature=init.temperature, filter=pf.init(x0.unsqueeze(0), h0.reshape(1), generator=w.generator),
                    level=float(init.cost), need_init=False, n_lost=0, x=x0, heading=h0, x_prev=None)
        w.out.update(cost=float(init.cost), best=float(init.shortlist_cost.min()), reinit=True,
                     ess=float(pf.settings.n_particles))

    def _weigh(self, work: Sequence["_FrameWork"]) -> None:
        """Predict, weigh and update the filters of sequences that are tracking, in one batch."""
        _weigh_groups([(self, work)], torch.stack([w.obs.query.descriptors for w in work]))

    @staticmethod
    def _seen(work: Sequence["_FrameWork"], pred: FilterState) -> torch.Tensor:
        """The predicted particles' headings as seen (B, N): the line of sight added."""
        return torch.stack([_turn(pred.heading[i], w.sight) for i, w in enumerate(work)])

    def _log_likelihoods(self, work: Sequence["_FrameWork"], pred: FilterState, c: torch.Tensor) -> torch.Tensor:
        """The predicted particles' log-likelihoods (B, N) from their costs ``c`` (B, N): an outlier
        frame's are all −inf (predicted through; flagged in its work), the direction of travel's
        heading term added."""
        s, model, lk = self.settings, self.model, self.likelihood
        lls = []
        for i, w in enumerate(work):
            st = w.st
            w.out.best = float(c[i].min())
            w.lost = bool(w.out.best > s.lost_factor * st.level)
            if w.lost:
                # an outlier frame (occlusion, a bad mask, or the track lost): predict
                # through it instead of weighing; re-initialise after lost_patience in a row
                st.n_lost += 1
                st.need_init = st.n_lost >= s.lost_patience
                lls.append(self._blank_loglik(pred.x_prev[i : i + 1], None))
            else:
                ll = lk.log_likelihood(c[i], st.temperature).unsqueeze(0)
                if w.travel is not None:
                    # log w += κ (cos(h − h_travel − offset) − 1)
                    ll = ll + travel_log_prior(pred.heading[i : i + 1], float(w.travel.heading),
                                               float(w.travel.sigma), model.locomotion).to(ll)
                if w.obs.edges is not None and s.edge_weight > 0:
                    ll = ll + self._edge_log_likelihood(w, pred.x_prev[i], pred.heading[i]).to(ll)[None]
                if w.obs.bottom is not None and s.feet_weight > 0:
                    ll = ll + self._feet_log_likelihood(w.obs, w.camera, w.sight, pred.x_prev[i],
                                                        pred.heading[i]).to(ll)[None]
                lls.append(ll)
        return torch.cat(lls)

    def _edge_log_likelihood(self, w: "_FrameWork", x: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """``−β (D_i − median D)`` of the particles (:attr:`TrackerSettings.edge_weight`): each drawn
        in the frame's camera at the root its silhouette's box places with the body's nominal size,
        its occluding outlines' mean distance to the frame's edges ``D_i`` (0 where the particle or
        the frame has too few).

        Shapes:
            x: (N, p), heading: (N,) → (N,) float64.
        """
        from motionbase.vision.edges import chamfer_of_samples, occluding_samples

        N = x.shape[0]
        zero = torch.zeros(N, dtype=torch.float64)
        root = self._root_floats(w.obs, self._nominal, w.camera)
        if not all(math.isfinite(v) for v in root):
            return zero
        R = self.likelihood.camera.R.to(x)
        joints = self.model.joints(x, heading) @ R.transpose(0, 1) + torch.tensor(root, dtype=x.dtype, device=x.device)
        start, end, radius = self._segments
        pts, edge = occluding_samples(joints, start, end, radius.to(x.dtype), w.camera)
        d = chamfer_of_samples(pts, edge, w.obs.edges)
        ok = torch.isfinite(d)
        if not bool(ok.any()):
            return zero
        # log w += −β (D_i − median D)
        return torch.where(ok, -self.settings.edge_weight * (d - d[ok].median()), zero)

    def _feet_log_likelihood(self, obs: Observation, camera: ImageCamera, sight: float, x: torch.Tensor,
                             heading: torch.Tensor) -> torch.Tensor:
        """``−β g ((m_L − m_R) − (y_L − y_R))² / 2σ²`` of the particles
        (:attr:`TrackerSettings.feet_weight`): each drawn in the frame's pinhole camera at the root
        its silhouette's box places with the body's nominal size, ``y_L``, ``y_R`` the lowest image
        rows of its feet's joints (:data:`FEET_JOINTS`), ``m_L``, ``m_R`` the silhouette's bottom
        within :data:`FEET_COLUMNS` of each foot's mean column, ``g`` the weight of its heading as
        seen (1 within :data:`FEET_FULL_TURN` of straight from the front or behind, 0 beyond
        :data:`FEET_NO_TURN`). 0 for a particle seen from the side, a foot off the silhouette's
        columns or behind the camera, a root the box cannot place, and under weak perspective.

        Shapes:
            x: (N, p), heading: (N,) → (N,) float64.
        """
        N = x.shape[0]
        out = torch.zeros(N, dtype=torch.float64)
        bottom = obs.bottom
        if self._feet is None or bottom is None or not camera.perspective:
            return out
        # the heading as seen, from the optical axis's line: 0 straight from the front or behind
        off = torch.arccos(torch.cos(heading.double().cpu() + sight).abs().clamp(max=1.0))
        g = ((FEET_NO_TURN - off) / (FEET_NO_TURN - FEET_FULL_TURN)).clamp(0.0, 1.0)
        near = g > 0
        if not bool(near.any()):
            return out
        root = self._root_floats(obs, self._nominal, camera)
        if not all(math.isfinite(v) for v in root):
            return out
        R = self.likelihood.camera.R.to(x)
        idx = near.nonzero().flatten().to(x.device)
        with torch.no_grad():
            P = ((self.model.joints(x[idx], heading[idx]) @ R.transpose(0, 1)).double().cpu()
                 + torch.tensor(root, dtype=torch.float64))
        W = camera.image_size[1]
        P[..., 2] = torch.where(P[..., 2] > 0, P[..., 2], torch.full_like(P[..., 2], math.nan))  # (behind: no pixel)
        uv = camera.pixels(P)
        u, v = uv[..., 0], uv[..., 1]
        reach = torch.arange(-FEET_COLUMNS, FEET_COLUMNS + 1)
        low, under = [], []
        for joints in self._feet:
            col = u[:, joints].mean(1)
            low.append(v[:, joints].max(1).values)
            c = torch.nan_to_num(col, nan=-1e9).round().clamp(-1e6, 1e6).long()[:, None] + reach
            b = bottom[c.clamp(0, W - 1)]
            b = torch.where((c >= 0) & (c < W) & ~torch.isnan(b), b, torch.full_like(b, -math.inf)).max(1).values
            under.append(torch.where(torch.isfinite(b) & torch.isfinite(col), b, torch.full_like(b, math.nan)))
        d = (under[0] - under[1]) - (low[0] - low[1])
        s = self.settings
        # log w += −β g ((m_L − m_R) − (y_L − y_R))² / 2σ²
        term = -s.feet_weight * g[near] * d * d / (2.0 * s.feet_sigma ** 2)
        out[near] = torch.where(torch.isfinite(term), term, torch.zeros_like(term))
        return out

    def _updated(self, work: Sequence["_FrameWork"], step: FilterStep, readings: Optional[list["Reading"]]) -> None:
        """The filters' step into their sequences' states, each estimate chosen among the readings
        (``readings``: those of :func:`_readings_of_groups`, or None where the readings are off)."""
        for i, w in enumerate(work):
            if readings is None:
                x, h = step.estimate[i], step.estimate_heading[i]
            else:
                r = readings[i]
                x, h = r.x, r.heading
                w.out.update(alt_base=r.alt_x, alt_heading=r.alt_heading, reading_prob=r.prob,
                             reading_evidence=r.evidence, estimate_joints=r.joints, estimate_cost=r.cost)
            w.st.update(filter=self._mirror_jumps(step.state[i], w.generator, w.sight), x=x, heading=h,
                        x_prev=w.st.x)
            w.out.ess = float(step.ess[i])

    def _mirror_jumps(self, state: FilterState, generator: torch.Generator, sight: float) -> FilterState:
        """Jump proposals along the depth mirror: each particle becomes its mirror
        ``(x M + c, π − h − 2α)`` (its last two states and its heading) with probability
        :attr:`TrackerSettings.mirror_jump`, so that both readings of the silhouette keep
        particles wherever the silhouette cannot tell them apart (an orthographic camera casts the
        same silhouette for both, and their weights stay; where perspective tells, the next
        weighing does). One ``rand(N)`` from the sequence's generator per frame."""
        rho = self.settings.mirror_jump
        bm = self._mirror
        if bm is None or rho <= 0:
            return state
        N = state.x_prev.shape[1]
        u = torch.rand(N, generator=generator, dtype=torch.float64)
        jump = (u < rho).to(state.x_prev.device)[None, :]
        return replace(state, x_prev=torch.where(jump[..., None], bm(state.x_prev), state.x_prev),
                       x_prev2=torch.where(jump[..., None], bm(state.x_prev2), state.x_prev2),
                       heading=torch.where(jump, depth_mirror_heading(state.heading, sight), state.heading))

    def mirrored_state(self, state: TrackerState, sight: float = 0.0) -> TrackerState:
        """The state turned to its depth mirror: every particle's last two states and the filter's
        last two estimates through the left/right exchange ``x M + c``
        (:meth:`~motionbase.model.MotionModel.base_mirror`, projected onto the base space where the
        model was not trained with its mirror, as :meth:`mirrored_start` takes it), every heading to
        ``π − h − 2α`` (:func:`~motionbase.body.mirror.depth_mirror_heading`), the weights, the
        learnt dynamics and the rest as they were; the tracker's last two estimates likewise.
        ``sight``: ``α``, the line of sight the mirror is taken about (:meth:`line_of_sight`; 0
        under weak perspective). A state without a filter (before the first initialisation) is
        returned as it is.
        """
        f = state.filter
        if f is None:
            return state
        bm = self.model.base_mirror()
        with torch.inference_mode():  # (the state's tensors are the frame's inference tensors)
            filt = replace(f, x_prev=bm(f.x_prev), x_prev2=bm(f.x_prev2), heading=depth_mirror_heading(f.heading, sight),
                           est_prev=bm(f.est_prev), est_prev2=bm(f.est_prev2))
            return replace(state, filter=filt, x=bm(state.x), heading=depth_mirror_heading(state.heading, sight),
                           x_prev=bm(state.x_prev) if state.x_prev is not None else None)

    def readings_of(self, work: Sequence["_FrameWork"], step: FilterStep) -> list["Reading"]:
        """Each tracking sequence's reading of its silhouette: the frame's estimate and the other.

        The candidates are the cloud's dominant mode and its strongest other mode
        (:class:`~motionbase.track.particle_filter.FilterStep`) and, where the model has the exact
        left/right mirror, the depth mirror of each, ``(x M + c, π − h − 2α)``
        (:mod:`motionbase.body.mirror`), which under an orthographic camera casts the same
        silhouette. Each scores

            S_r = log w_r − (C_r − C_src(r)) / λ − ½ ‖L⁻¹ (x_r − x̂) / κ‖² − ½ (wrap(h_r − h_{t−1}) / (κ σ_h))²

        (``w_r`` the weight of its mode, ``C`` the rendered cost: a mirror differs from its mode
        only where perspective or the body's asymmetry tells; ``x̂ = M1 x_{t−1} + M2 x_{t−2}``);
        the best is the estimate. The other reading is the best candidate of the other branch (the
        mirrors against the modes), or the other mode for a model without the mirror.
        """
        desc = torch.stack([w.obs.query.descriptors for w in work])
        return _readings_of_groups([self], [work], [step], desc, [_places(work)])[0]

    def _reading_candidates(self, work: Sequence["_FrameWork"], step: FilterStep) -> list[tuple]:
        """Each sequence's candidate readings (:meth:`readings_of`): ``(xs, hs, log weights, branch, n)``,
        the ``n`` modes first, then their depth mirrors where the model has the mirror."""
        bm = self._mirror
        cands = []
        for i, w in enumerate(work):
            xs = [step.estimate[i]]
            hs = [step.estimate_heading[i]]
            lw = [math.log(max(float(step.estimate_weight[i]), 1e-12))]
            if bool(torch.isfinite(step.alt[i]).all()) and float(step.alt_weight[i]) > 0:
                xs.append(step.alt[i])
                hs.append(step.alt_heading[i])
                lw.append(math.log(float(step.alt_weight[i])))
            n = len(xs)
            branch = [0] * n
            if bm is not None:
                for k in range(n):
                    xs.append(bm(xs[k]))
                    hs.append(depth_mirror_heading(hs[k], w.sight))
                    lw.append(lw[k])
                branch += [1] * n
            cands.append((xs, hs, lw, branch, n))
        return cands

    @property
    def _reading_width(self) -> int:
        """Candidates rendered per sequence: a fixed width, so a sequence's numbers do not depend on its batch."""
        return 4 if self._mirror is not None else 2

    def _choose_readings(self, work: Sequence["_FrameWork"], cands: list[tuple], joints: torch.Tensor,
                         costs: torch.Tensor) -> list["Reading"]:
        """Each sequence's reading from its candidates' rendered ``costs`` (B, K) and ``joints``
        (B · K, J, 3) (:meth:`readings_of`)."""
        bm, dyn = self._mirror, self.filter.dynamics
        kappa = self.settings.reading_continuity
        L = self.filter.noise_tril()
        if not bool((L.diagonal() > 0).all()):
            L = dyn.noise_tril()
        sigma_h = self.filter.settings.heading_noise
        K = self._reading_width
        out = []
        for i, ((xs, hs, lw, branch, n), w) in enumerate(zip(cands, work)):
            lam = w.st.temperature
            c = [float(v) for v in costs[i, : len(xs)]]
            # evidence: log w_r − (C_r − C_src(r)) / λ
            ev = [lw[k] - (c[k] - c[k % n]) / lam for k in range(len(xs))]
            total = list(ev)
            x1, x2, h1 = w.st.x, w.st.x_prev, w.st.heading
            if kappa > 0 and x1 is not None:
                with torch.no_grad():
                    pred = dyn.predict(x1, x2) if x2 is not None else x1
                    # −½ ‖L⁻¹ (x_r − x̂) / κ‖²
                    cont = noise_log_density(torch.stack(xs) - pred, L * kappa)
                    if sigma_h > 0:
                        dh = wrap_angle(torch.stack(hs) - h1)
                        cont = cont - 0.5 * (dh / (kappa * sigma_h)) ** 2
                total = [e + float(v) for e, v in zip(ev, cont)]
            best = max(range(len(xs)), key=lambda k: total[k])
            others = [k for k in range(len(xs)) if (branch[k] != branch[best] if bm is not None else k != best)]
            if others:
                o = max(others, key=lambda k: total[k])
                prob = 1.0 / (1.0 + math.exp(min(700.0, total[o] - total[best])))
                out.append(Reading(x=xs[best], heading=hs[best], alt_x=xs[o], alt_heading=hs[o], prob=prob,
                                   evidence=ev[best] - ev[o], cost=c[best], joints=joints[i * K + best]))
            else:
                out.append(Reading(x=xs[best], heading=hs[best], alt_x=None, alt_heading=None, prob=1.0,
                                   evidence=math.inf, cost=c[best], joints=joints[i * K + best]))
        return out

    def _set_estimates(self, work: Sequence["_FrameWork"], joints: torch.Tensor, costs: torch.Tensor) -> None:
        """Each estimate's cost and the extent of its body as seen (B, J, 3) into its frame."""
        extents = self._extent_of_joints(joints)
        for i, w in enumerate(work):
            w.out.cost, w.st.extent = float(costs[i]), extents[i]

    def _joints_seen(self, xs: Sequence[torch.Tensor], headings: Sequence[torch.Tensor],
                     sights: Sequence[float]) -> torch.Tensor:
        """World joints (B, J, 3) of bodies (B of (p,), B of ()) turned by the line of sight."""
        return torch.cat(_joints_as_seen([self.model] * len(xs), xs, headings, sights))

    def _finish(self, w: "_FrameWork", keep_cloud: bool) -> tuple[TrackerState, TrackedFrame]:
        s = self.settings
        st, out, t, q, sight = w.st, w.out, w.t, w.obs.query, w.sight
        if w.tracking and not w.lost:
            st.n_lost = 0
            st.level = (1 - COST_LEVEL_RATE) * st.level + COST_LEVEL_RATE * out.best
            every = s.propose_every
            window = self.travel_window_of(w.travel)
            off = window is not None and abs(math.remainder(float(st.heading) - window[0], 2 * math.pi)) > window[1]
            if off and t - st.last_travel_try >= TRAVEL_RETRY_FRAMES:
                # the track faces another way than the person goes: its depth mirror, or backwards
                st.last_travel_try = t
                proposal = self.initialise(q, w.generator, None, window, sight, w.at)
                if float(proposal.cost) <= s.travel_accept * out.cost:
                    self._adopt(w, proposal, "travel")
            elif (every and (t - w.inits[-1]["frame"]) % every == 0) if w.propose is None else w.propose:
                proposal = self.initialise(q, w.generator, None, window, sight, w.at)
                if float(proposal.cost) < s.propose_ratio * out.cost:
                    self._adopt(w, proposal, "proposal")
        if w.usable:
            if out.reinit:  # the new start's body as seen (its cost is the initialisation's)
                st.extent = self._extent_of_joints(self._joints_seen([st.x], [st.heading], [sight]))[0]
            st.gap = 0

        nan3 = torch.full((3,), float("nan"), dtype=torch.float64)
        root = self.root(w.obs, st.extent, w.camera) if (w.usable and st.extent is not None) else nan3
        path = st.path
        if bool(torch.isfinite(root).all()):
            path = path + ((t, tuple(root.tolist())),)
        path = tuple((k, p) for k, p in path if k > t - self.travel_frames)
        down = float(st.extent.down) if st.extent is not None else float("nan")
        new = TrackerState(frame=t + 1, filter=st.filter, temperature=st.temperature, level=st.level,
                           need_init=st.need_init, gap=st.gap, n_lost=st.n_lost, x=st.x,
                           heading=st.heading, extent=st.extent, path=path, start_travel=st.start_travel,
                           last_travel_try=st.last_travel_try, inits=tuple(w.inits), x_prev=st.x_prev,
                           start_mirrored=st.start_mirrored, start_exchanged=st.start_exchanged)
        frame = TrackedFrame(frame=t, base=st.x.detach().clone(), heading=st.heading.detach().clone(),
                             cost=out.cost, best_cost=out.best, ess=out.ess, valid=w.usable, lost=w.lost,
                             reinit=out.reinit, clipped=w.obs.clipped, root=root, down=down, travel=w.travel,
                             cloud=ParticleCloud.from_state(st.filter) if keep_cloud and st.filter is not None
                             else None, alt_base=out.alt_base, alt_heading=out.alt_heading,
                             reading_prob=out.reading_prob,
                             reading_evidence=out.reading_evidence)
        return new, frame

    # ------------------------------------------------------------------------------------ track

    def track(
        self,
        masks,
        generator: torch.Generator | None = None,
        progress: bool = False,
        on_frame: Callable[[int, dict], None] | None = None,
        camera: ImageCamera | None = None,
        keep_clouds: bool = False,
        keep_observations: bool = False,
        start_mirrored: bool = False,
        frames=None,
        mirror_at: int | Sequence[int] | None = None,
        keep_checkpoints: bool = False,
        resume: TrackCheckpoint | None = None,
        stop: Callable[[TrackedFrame], bool] | None = None,
        start_exchanged: bool = False,
    ) -> TrackResult:
        """Track a sequence of binary masks.

        Args:
            masks: (T, H, W) masks (tensor or numpy; non-zero = person) or a sequence of (H, W) masks.
            generator: the only source of randomness (default: seeded with 0).
            progress: show a progress bar.
            on_frame: called after every frame with its index and :meth:`TrackedFrame.record` (used
                to stream results to disk).
            camera: the camera that filmed the masks (default :meth:`ImageCamera.for_input` of
                their size: the default field of view).
            keep_clouds: keep every frame's particles in the result (``clouds``), for :meth:`smooth`
                (``T · N · (2p + 1)`` numbers).
            keep_observations: keep every frame's observation in the result (``observations``;
                ``r · (K + 2)`` numbers a frame), for :meth:`refine`.
            start_mirrored: take the first initialisation as its depth mirror (:meth:`mirrored_start`):
                the track of the silhouette's other reading (:func:`~motionbase.track.depth_order.choose_depth_order`).
            start_exchanged: take the first initialisation (after its depth mirror, with
                ``start_mirrored``) with its legs exchanged (:meth:`exchanged_start`): seen from the
                front, the masks' other reading of which leg is in front
                (:func:`~motionbase.track.depth_order.choose_legs_order`).
            frames: the frames themselves, (T, H, W) 8-bit grey or (T, H, W, 3) RGB (a video's, a
                shaded render's): their edges inside the silhouette weigh the particles too
                (:attr:`TrackerSettings.edge_weight`).
            mirror_at: a frame, or several: before each the tracked state is turned to its depth
                mirror (:meth:`mirrored_state`): the same track up to it (the same draws), then the
                silhouette's other reading (:func:`~motionbase.track.depth_order.choose_depth_order`'s
                branch re-tracks); a frame where no filter runs yet (the first) is left as it is.
            keep_checkpoints: keep where the track stood before every frame in the result
                (:attr:`TrackResult.checkpoints`; a :class:`TrackerState` and the generator's state
                a frame), so that it can be tracked on from any frame (``resume``).
            resume: a checkpoint of an earlier track of the same masks, frames and camera by this
                tracker (:meth:`TrackResult.checkpoint`), or of their first frames (a track ended
                there by ``stop``): the track goes on from its frame with its
                state and its generator's state (which ``generator``, or the default one, is set
                to), and equals, bit for bit, the track from frame 0 that runs as the earlier one up
                to the checkpoint and as this call asks from there on. Its frames before the
                checkpoint are the earlier track's (``on_frame`` is called for the frames tracked
                here only; ``start_mirrored`` and the ``mirror_at`` frames before it belong to that
                history and are not applied again). Those frames keep what the earlier track kept:
                their particle clouds where it kept them (resume with the same ``keep_clouds``),
                and their observations, which are measured again only where it kept none. The
                result's ``seconds`` counts this loop and, pro rata, the earlier track's seconds
                for the frames before the checkpoint, so that its frame rate is a whole track's.
            stop: called with each frame this call tracks but the sequence's last (after
                ``on_frame``); True ends the track there, the result then holding the frames up to
                and including that one. The filter's numbers are the whole track's first frames'
                (it reads no frame after the one it steps but the direction of travel's look-ahead,
                read from ``masks``); what is fitted over the whole path afterwards may differ: the
                world path's ground (the poses' height, the camera height), a trailing run of
                unmeasured roots, the final state's temperature.
        """
        each = None if on_frame is None else (lambda i, t, rec: on_frame(t, rec))
        return self.track_batch([masks], [generator] if generator is not None else None, [camera], progress, each,
                                keep_clouds, keep_observations, [start_mirrored], [frames], [mirror_at],
                                keep_checkpoints, [resume], [stop], [start_exchanged])[0]

    def track_batch(
        self,
        sequences: Sequence,
        generators: Sequence[torch.Generator] | None = None,
        cameras: Sequence[ImageCamera | None] | None = None,
        progress: bool = False,
        on_frame: Callable[[int, int, dict], None] | None = None,
        keep_clouds: bool = False,
        keep_observations: bool = False,
        start_mirrored: Sequence[bool] | None = None,
        frames: Sequence | None = None,
        mirror_at: Sequence[int | Sequence[int] | None] | None = None,
        keep_checkpoints: bool = False,
        resume: Sequence[TrackCheckpoint | None] | None = None,
        stop: Sequence[Callable[[TrackedFrame], bool] | None] | None = None,
        start_exchanged: Sequence[bool] | None = None,
    ) -> list[TrackResult]:
        """Track several sequences together, one frame of each a step (:meth:`step_batch`).

        The sequences may differ in length and image size; a sequence that has ended drops out of
        the batch. Each result equals, bit for bit, :meth:`track` of its sequence alone with its
        generator and camera. A result's ``seconds`` is its share of the loop's wall clock, by its
        number of frames tracked here (with ``resume``, plus the earlier track's for the frames
        before the checkpoint, pro rata).

        Args:
            sequences: each a sequence of masks as :meth:`track` takes.
            generators: one per sequence (default: each seeded with 0).
            cameras: one per sequence (``None``: :meth:`ImageCamera.for_input` of its size).
            progress: a progress bar over all the frames.
            on_frame: called after every frame with the sequence's index, the frame's index and
                :meth:`TrackedFrame.record`.
            keep_clouds, keep_observations: as in :meth:`track`.
            start_mirrored, frames, mirror_at, resume, stop, start_exchanged: per sequence, as in
                :meth:`track` (default none; a sequence that stops leaves the batch).
            keep_checkpoints: as in :meth:`track`, for every sequence.

        Raises:
            ShapeError: lists of generators, cameras, ``start_mirrored`` or ``start_exchanged`` flags, frame sequences,
                ``mirror_at`` frames or checkpoints of another length than the sequences', a
                sequence's frames of another count or size than its masks, or a checkpoint of a
                track of more frames than its sequence (one of fewer is of a track ended by
                ``stop``: the caller sees that it is of the same masks).
            ConfigError: a ``mirror_at`` not None, a frame index of its sequence or a sequence of
                them; a ``resume`` not None or a :class:`TrackCheckpoint`.
        """
        from tqdm.auto import tqdm

        n = len(sequences)
        gens = [torch.Generator().manual_seed(0) for _ in range(n)] if generators is None else list(generators)
        cams = [None] * n if cameras is None else list(cameras)
        mirrored = [False] * n if start_mirrored is None else [bool(v) for v in start_mirrored]
        exchanged = [False] * n if start_exchanged is None else [bool(v) for v in start_exchanged]
        images = [None] * n if frames is None else list(frames)
        turn_at = [()] * n if mirror_at is None else list(mirror_at)
        starts_from = [None] * n if resume is None else list(resume)
        stops = [None] * n if stop is None else list(stop)
        if (len(gens) != n or len(cams) != n or len(mirrored) != n or len(images) != n or len(turn_at) != n
                or len(starts_from) != n or len(stops) != n or len(exchanged) != n):
            raise ShapeError(f"track_batch: {n} sequences, {len(gens)} generators, {len(cams)} cameras, "
                             f"{len(mirrored)} start_mirrored flags, {len(images)} frame sequences, {len(turn_at)} "
                             f"mirror_at frames, {len(starts_from)} checkpoints, {len(stops)} stops and "
                             f"{len(exchanged)} start_exchanged flags; one of each per sequence")
        for k, st in enumerate(stops):
            if st is not None and not callable(st):
                raise ConfigError(f"track_batch: sequence {k}'s stop must be None or a function of a TrackedFrame, "
                                  f"got {type(st).__name__}")
        turn_at = [_frame_set(a, len(m), k) for k, (m, a) in enumerate(zip(sequences, turn_at))]
        for k, (m, cp) in enumerate(zip(sequences, starts_from)):
            _check_checkpoint(cp, len(m), k)
        for k, (m, f) in enumerate(zip(sequences, images)):
            if f is not None and (len(f) != len(m) or (len(m) and tuple(f[0].shape[:2]) != tuple(m[0].shape[-2:]))):
                raise ShapeError(f"track_batch: sequence {k} has {len(m)} masks of {tuple(m[0].shape[-2:])} but "
                                 f"{len(f)} frames of {tuple(f[0].shape[:2])}")
        lengths = [len(m) for m in sequences]
        windows = [ObservationWindow(self.observe, m, self.travel_frames) if f is None else
                   ObservationWindow(lambda pair: self.observe_frame(*pair), _Pairs(m, f), self.travel_frames)
                   for m, f in zip(sequences, images)]
        states = [self.initial_state(mirrored[i], exchanged[i]) for i in range(n)]
        frames: list[list[TrackedFrame]] = [[] for _ in range(n)]
        seen: list[list] = [[] for _ in range(n)]
        kept_states: list[list] = [[] for _ in range(n)]
        kept_gens: list[list] = [[] for _ in range(n)]
        starts = [0] * n
        for i, cp in enumerate(starts_from):
            if cp is None:
                continue
            # the earlier track up to the checkpoint: its frames, state and draws
            a, src = cp.frame, cp.source
            starts[i] = a
            states[i] = src.states[a]
            gens[i].set_state(src.generator_states[a])
            frames[i] = list(src.frames[:a])
            if cams[i] is None:
                cams[i] = src.camera
            if keep_observations:
                seen[i] = (list(src.observations[:a]) if src.observations is not None
                           else [_without_edges(windows[i].at(k)) for k in range(a)])
                windows[i].release(a - 1)
            if keep_checkpoints:
                kept_states[i], kept_gens[i] = list(src.states[:a]), list(src.generator_states[:a])
        t0 = time.perf_counter()
        with tqdm(total=sum(lengths) - sum(starts), desc="track", unit="frame", disable=not progress,
                  leave=False) as bar:
            for t in range(min(starts, default=0), max(lengths, default=0)):
                if t >= max(lengths):  # (every sequence stopped)
                    break
                active = [i for i in range(n) if starts[i] <= t < lengths[i]]
                obs = [windows[i].at(t) for i in active]
                if keep_observations:  # (a frame's edges are read once, by the filter: not kept)
                    for i, o in zip(active, obs):
                        seen[i].append(_without_edges(o))
                if keep_checkpoints:  # where each stood before the frame
                    for i in active:
                        kept_states[i].append(states[i])
                        kept_gens[i].append(gens[i].get_state())
                for i, o in zip(active, obs):
                    if cams[i] is None:
                        cams[i] = ImageCamera.for_input(o.image_size)
                    if t in turn_at[i] and states[i].filter is not None:  # the other reading from here on
                        states[i] = self.mirrored_state(states[i], self.line_of_sight(o, cams[i]) if o.present else 0.0)
                done = self.step_batch([states[i] for i in active], obs, [gens[i] for i in active],
                                       [cams[i] for i in active], [windows[i].ahead(t) for i in active], keep_clouds)
                for i, (state, fr) in zip(active, done):
                    states[i] = state
                    windows[i].release(t)
                    frames[i].append(fr)
                    if on_frame is not None:
                        on_frame(i, t, fr.record())
                    if stops[i] is not None and t + 1 < lengths[i] and stops[i](fr):
                        bar.update(lengths[i] - t - 1)
                        lengths[i] = t + 1  # (the sequence leaves the batch: its result ends here)
                bar.update(len(active))
        seconds = time.perf_counter() - t0
        total = max(1, sum(lengths) - sum(starts))
        # each sequence's share of the loop by its frames tracked here; a resumed one adds the
        # earlier track's seconds for the frames before its checkpoint, pro rata
        own = [seconds * ((lengths[i] - starts[i]) / total if n > 1 else 1.0) for i in range(n)]
        own = [v + (cp.source.seconds * cp.frame / max(1, len(cp.source)) if cp is not None else 0.0)
               for v, cp in zip(own, starts_from)]
        checkpoints: list = [None] * n
        if keep_checkpoints:
            for i in range(n):
                checkpoints[i] = TrackCheckpoints(
                    frames=tuple(frames[i]), states=tuple(kept_states[i]) + (states[i],),
                    generator_states=tuple(kept_gens[i]) + (gens[i].get_state(),),
                    observations=tuple(seen[i]) if keep_observations else None, camera=cams[i], seconds=own[i])
        return [replace(self.result(frames[i], states[i], own[i], cams[i]),
                        observations=seen[i] if keep_observations else None, checkpoints=checkpoints[i])
                for i in range(n)]

    def result(self, frames: Sequence[TrackedFrame], state: TrackerState, seconds: float,
               camera: ImageCamera | None) -> TrackResult:
        """The :class:`TrackResult` of tracked frames (the path filled, placed in the world frame)."""
        model = self.model
        dtype = model.dtype
        p = model.n_components
        base = torch.stack([f.base for f in frames]) if frames else torch.zeros(0, p, dtype=dtype)
        heading = torch.stack([f.heading for f in frames]) if frames else torch.zeros(0, dtype=dtype)
        heading = unwrap_heading(heading)
        raw = torch.stack([f.root for f in frames]) if frames else torch.zeros(0, 3, dtype=torch.float64)
        measured = torch.isfinite(raw).all(-1)
        down = torch.tensor([f.down for f in frames], dtype=torch.float64)
        cam_h = camera_height(raw, down, measured)
        root = fill_path(raw, measured)
        world = camera_to_world(root, cam_h) if cam_h is not None else torch.full_like(root, float("nan"))
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading, world)
        joints_world, joints_cam = root_relative_joints(model, poses)
        f = lambda k, dt=torch.float64: torch.tensor([getattr(fr, k) for fr in frames], dtype=dt)  # noqa: E731
        travel = torch.tensor([float(fr.travel.heading) if fr.travel is not None else float("nan") for fr in frames],
                              dtype=torch.float64)
        lam = state.temperature
        alt_base, alt_heading, alt_joints = self._alternatives(frames, base, heading)
        return TrackResult(
            base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
            cost=f("cost"), best_cost=f("best_cost"), ess=f("ess"), valid=f("valid", torch.bool),
            lost=f("lost", torch.bool), reinit=f("reinit", torch.bool), clipped=f("clipped", torch.bool),
            temperature=float(lam) if lam is not None else float("nan"), seconds=seconds, inits=list(state.inits),
            root=root, root_measured=measured, root_world=world, travel=travel, camera=camera,
            camera_height=cam_h, dynamics_fps=self._dynamics_fps,
            clouds=[fr.cloud for fr in frames] if any(fr.cloud is not None for fr in frames) else None,
            alt_base=alt_base, alt_heading=alt_heading, alt_joints=alt_joints,
            reading_prob=f("reading_prob"), reading_evidence=f("reading_evidence"),
        )

    def _alternatives(self, frames: Sequence[TrackedFrame], base: torch.Tensor, heading: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The frames' other readings (T, p), (T,) and their camera-frame joints (T, J, 3), NaN
        where none was weighed; the heading on the branch nearest the estimate's (unwrapped)."""
        model = self.model
        T, p = base.shape
        have = torch.tensor([fr.alt_base is not None for fr in frames], dtype=torch.bool)
        alt = torch.full((T, p), float("nan"), dtype=base.dtype, device=base.device)
        alt_h = torch.full((T,), float("nan"), dtype=heading.dtype, device=heading.device)
        J = model.skeleton.n_joints
        joints = torch.full((T, J, 3), float("nan"), dtype=base.dtype, device=base.device)
        if not bool(have.any()):
            return alt, alt_h, joints
        idx = have.nonzero()[:, 0]
        xa = torch.stack([frames[k].alt_base for k in idx.tolist()]).to(base)
        ha = torch.stack([frames[k].alt_heading.reshape(()) for k in idx.tolist()]).to(heading)
        # the branch of 2π nearest the estimate's unwrapped heading
        ha = heading[idx] + torch.remainder(ha - heading[idx] + math.pi, 2 * math.pi) - math.pi
        alt[idx], alt_h[idx] = xa, ha
        with torch.no_grad():
            poses = _continuous_poses(model, xa, ha)
        _, cam = root_relative_joints(model, poses)
        joints[idx] = cam.to(joints)
        return alt, alt_h, joints

    # ---------------------------------------------------------------------------------- smooth

    def smooth(self, result: TrackResult, generator: torch.Generator | None = None,
               settings: SmootherSettings = SmootherSettings()) -> TrackResult:
        """The result of :meth:`track` (run with ``keep_clouds=True``) smoothed over the whole sequence.

        Each segment between (re-)initialisations is smoothed on its own by forward filtering,
        backward simulation (:mod:`motionbase.track.smoother`): ``n_draws`` trajectories are drawn
        from the smoothing distribution, the estimates become their mean (base coordinates) and
        circular mean (heading), and ``spread`` the joints' standard deviation over the draws (mm).
        Frames before the first initialisation keep the filter's estimates. The root's path is the
        filter's (it was placed with the filtered bodies). Frames that took their depth mirrors
        (``result.mirrored``, :meth:`mirror_frames`) take the mirrors of their smoothed estimates.

        Raises:
            ConfigError: a result without particle clouds.
        """
        if result.clouds is None:
            raise ConfigError("smoothing needs the filter's particles: track(..., keep_clouds=True)")
        g = generator if generator is not None else torch.Generator().manual_seed(0)
        model = self.model
        base, heading = result.base.clone(), result.heading.clone()
        spread = torch.full((result.n_frames,), float("nan"), dtype=torch.float64)
        noise = self.filter.noise_tril()
        sigma_h = max(self.filter.settings.heading_noise, MIN_SMOOTHER_HEADING_NOISE)
        R = upright_rotation(0.0, dtype=model.dtype, device=model.device)
        for a, b in segments(result.reinit.tolist(), [c is not None for c in result.clouds]):
            draws = backward_simulate(result.clouds[a:b], noise, sigma_h, g, settings)
            base[a:b] = draws.mean.to(base)
            h = draws.heading_mean.to(heading)
            # on the filter's branch of the unwrapped heading
            heading[a:b] = heading[a:b] + wrap_angle(h - heading[a:b])
            with torch.no_grad():
                D, L = draws.x.shape[:2]
                j = model.joints(draws.x.reshape(D * L, -1).to(model.dtype), draws.heading.reshape(D * L).to(model.dtype))
                j = ((j - j[:, :1]) @ R.T).reshape(D, L, -1, 3)
            # spread_t = mean over joints of sqrt(Σ_axes var over the draws), mm
            spread[a:b] = 1000 * j.var(0, unbiased=False).sum(-1).sqrt().mean(-1).double().cpu()
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading, result.root_world)
        joints_world, joints_cam = root_relative_joints(model, poses)
        out = replace(result, base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
                      spread=spread, passes=tuple(result.passes) + ("smoother",))
        if result.mirrored is not None and bool(result.mirrored.any()):
            # the particles are the filter's: the frames that took their depth mirrors take them again
            out = self.mirror_frames(replace(out, mirrored=None), result.mirrored, result.mirrored_sights)
        return out

    # ------------------------------------------------------------------------------- readings

    def decode_readings(self, result: TrackResult, width: float = DEFAULT_DECODE_WIDTH) -> TrackResult:
        """The result with each frame's reading decided over the whole sequence
        (:func:`~motionbase.track.readings.decode_readings`: the path through the estimates and
        their other readings that the dynamics and the readings' probabilities make most probable,
        each segment between (re)initialisations on its own). Where the path takes the other
        reading, it and the estimate change places (``alt_*``, ``reading_prob`` → 1 − p,
        ``reading_evidence`` → −e). A result without other readings is returned as it is.
        """
        if result.alt_base is None or not bool(torch.isfinite(result.alt_base).any()):
            return result
        from motionbase.track.readings import decode_readings

        dyn = self.filter.dynamics
        present = torch.isfinite(result.base).all(-1).tolist()
        spans = segments(result.reinit.tolist(), present)
        take = decode_readings(result.base, result.heading, result.alt_base, result.alt_heading, result.reading_prob,
                               dyn.M1.detach(), dyn.M2.detach(), dyn.noise_tril(),
                               self.filter.settings.heading_noise, spans, width)
        if not bool(take.any()):
            return replace(result, passes=tuple(result.passes) + ("readings",))
        t = take.to(result.base.device)
        base = torch.where(t[:, None], result.alt_base.to(result.base), result.base)
        heading = torch.where(t, result.alt_heading.to(result.heading), result.heading)
        alt_base = torch.where(t[:, None], result.base, result.alt_base)
        alt_heading = torch.where(t, result.heading, result.alt_heading)
        model = self.model
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading, result.root_world)
        joints_world, joints_cam = root_relative_joints(model, poses)
        alt_joints = torch.where(t[:, None, None], result.joints.to(result.alt_joints), result.alt_joints)
        prob = torch.where(take, 1 - result.reading_prob, result.reading_prob)
        evidence = torch.where(take, -result.reading_evidence, result.reading_evidence)
        return replace(result, base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
                       alt_base=alt_base, alt_heading=alt_heading, alt_joints=alt_joints, reading_prob=prob,
                       reading_evidence=evidence, passes=tuple(result.passes) + ("readings",))

    def sights_of(self, observations: Sequence[Observation], camera: ImageCamera | None) -> torch.Tensor:
        """Each frame's line of sight ``α`` (:meth:`line_of_sight`, as the filter turns the bodies it
        weighs there; 0 under weak perspective and where nothing was seen).

        Shapes:
            observations: T of them → (T,) float64 radians.
        """
        sights = []
        for obs in observations:
            cam = camera or ImageCamera.for_input(obs.image_size)
            sights.append(self.line_of_sight(obs, cam) if obs.present else 0.0)
        return torch.tensor(sights, dtype=torch.float64)

    @staticmethod
    def _check_sights(result: TrackResult, sights: Optional[torch.Tensor], name: str) -> torch.Tensor:
        T = result.n_frames
        if sights is None:
            return torch.zeros(T, dtype=torch.float64)
        if not isinstance(sights, torch.Tensor) or tuple(sights.shape) != (T,):
            raise ShapeError(f"{name}: sights must be a ({T},) tensor, got "
                             f"{tuple(sights.shape) if isinstance(sights, torch.Tensor) else type(sights).__name__}")
        return sights.detach().double().cpu()

    def mirror_turn(self, result: TrackResult, sights: Optional[torch.Tensor] = None) -> torch.Tensor:
        """How far each frame's depth mirror turns the body, ``|π − 2 (h + α)|`` wrapped to
        [0, π] (radians): 0 seen from the side (the mirror is the legs' exchange), π from the front
        or behind (the mirror faces the other way).

        Shapes:
            sights: (T,) each frame's line of sight α (:meth:`sights_of`; None: 0) → (T,) float64.

        Raises:
            ShapeError: ``sights`` not (T,).
        """
        h = result.heading.detach().double().cpu() + self._check_sights(result, sights, "mirror_turn")
        # |wrap(π − 2 (h + α))|
        return wrap_angle(math.pi - 2 * h).abs()

    def mirror_costs(self, result: TrackResult, observations: Sequence[Observation]
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each frame's silhouette cost (eq. 3) of the result's estimate and of its depth mirror
        (:meth:`mirror_frames`), weighed as the filter weighs a particle on that frame (the body
        turned by the frame's line of sight, drawn at its place).

        Shapes:
            observations: T of them (:meth:`observations_of`) → two (T,) float64, NaN where the
            frame was not tracked or nothing was seen.

        Raises:
            ShapeError: another number of observations than frames.
        """
        T = result.n_frames
        if len(observations) != T:
            raise ShapeError(f"mirror_costs: a track of {T} frames against {len(observations)} observations")
        est = torch.full((T,), float("nan"), dtype=torch.float64)
        mir = est.clone()
        if T == 0:
            return est, mir
        sights = self.sights_of(observations, result.camera)
        mirrored = self.mirror_frames(result, torch.ones(T, dtype=torch.bool), sights)
        dt, dev = self.model.dtype, self.model.device
        for t, obs in enumerate(observations):
            if not bool(result.valid[t]) or obs.query is None:
                continue
            camera = result.camera or ImageCamera.for_input(obs.image_size)
            x = torch.stack([result.base[t], mirrored.base[t]]).to(dev, dt)
            h = torch.stack([result.heading[t], mirrored.heading[t]]).to(dev, dt)
            with torch.inference_mode():
                c = self.likelihood.cost(x, _turn(h, float(sights[t])), obs.query, self.place(obs, camera))
            est[t], mir[t] = float(c[0]), float(c[1])
        return est, mir

    def feet_terms(self, result: TrackResult, observations: Sequence[Observation]) -> torch.Tensor:
        """Each frame's feet term of the result's estimate (:meth:`_feet_log_likelihood`, weighed
        as the filter weighs a particle on that frame: the frame's line of sight, the root its
        silhouette's box places): ``−β g ((m_L − m_R) − (y_L − y_R))² / 2σ²``, 0 where the term does
        not apply (seen from the side, weak perspective, the term off, observations read without
        the silhouette's bottom).

        Shapes:
            observations: T of them (:meth:`observations_of`) → (T,) float64, 0 where the frame
            was not tracked or nothing was seen.

        Raises:
            ShapeError: another number of observations than frames.
        """
        T = result.n_frames
        if len(observations) != T:
            raise ShapeError(f"feet_terms: a track of {T} frames against {len(observations)} observations")
        out = torch.zeros(T, dtype=torch.float64)
        if T == 0 or self._feet is None or self.settings.feet_weight <= 0:
            return out
        sights = self.sights_of(observations, result.camera)
        dt, dev = self.model.dtype, self.model.device
        for t, obs in enumerate(observations):
            if not bool(result.valid[t]) or not obs.present or not bool(torch.isfinite(result.base[t]).all()):
                continue
            camera = result.camera or ImageCamera.for_input(obs.image_size)
            x, h = result.base[t][None].to(dev, dt), result.heading[t].reshape(1).to(dev, dt)
            out[t] = self._feet_log_likelihood(obs, camera, float(sights[t]), x, h)[0]
        return out

    def mirror_frames(self, result: TrackResult, take: torch.Tensor,
                      sights: Optional[torch.Tensor] = None) -> TrackResult:
        """The result with the frames ``take`` replaced by their depth mirrors: each pose's
        left/right exchange (:meth:`~motionbase.model.MotionModel.base_mirror`) at the mirrored
        heading ``π − h − 2α`` (:func:`~motionbase.body.mirror.depth_mirror_heading`; ``α`` the
        frame's line of sight, :meth:`sights_of`), on the branch of 2π nearest the estimate's.
        Those frames keep no other reading (NaN ``alt_*``, ``reading_prob`` and
        ``reading_evidence``): what chose the mirror is the caller's evidence
        (:func:`~motionbase.track.depth_order.choose_depth_order`'s), which :meth:`decode_readings`
        does not weigh, so it leaves them as they are. ``mirrored`` records them (toggled: a frame
        mirrored twice is back), so that :meth:`smooth`, which rebuilds the estimates from the
        filter's particles, mirrors them again.

        Shapes:
            take: (T,) bool; sights: (T,) α (None: 0, weak perspective) → the result with the same
            shapes.

        Raises:
            ShapeError: ``take`` not a (T,) bool tensor, ``sights`` not (T,).
        """
        T = result.n_frames
        if not isinstance(take, torch.Tensor) or take.dtype != torch.bool or tuple(take.shape) != (T,):
            raise ShapeError(f"mirror_frames: take must be a ({T},) bool tensor, got "
                             f"{tuple(take.shape) if isinstance(take, torch.Tensor) else type(take).__name__}"
                             f"{' ' + str(take.dtype) if isinstance(take, torch.Tensor) else ''}")
        sight = self._check_sights(result, sights, "mirror_frames")
        if not bool(take.any()):
            return result
        model = self.model
        t = take.to(result.base.device)
        base_m = model.base_mirror()(result.base)
        h = result.heading
        hm = depth_mirror_heading(h, sight.to(h))
        # on the branch of 2π nearest the estimate's unwrapped heading
        hm = h + torch.remainder(hm - h + math.pi, 2 * math.pi) - math.pi
        base = torch.where(t[:, None], base_m.to(result.base), result.base)
        heading = torch.where(t, hm, h)
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading, result.root_world)
        joints_world, joints_cam = root_relative_joints(model, poses)
        readings = {}
        for name in ("alt_base", "alt_heading", "alt_joints", "reading_prob", "reading_evidence"):
            v = getattr(result, name)
            if v is not None:
                mask = t.reshape(T, *([1] * (v.dim() - 1))).to(v.device)
                readings[name] = torch.where(mask, torch.full_like(v, float("nan")), v)
        before = result.mirrored if result.mirrored is not None else torch.zeros(T, dtype=torch.bool)
        return replace(result, base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
                       mirrored=before.cpu() ^ take.cpu(), mirrored_sights=sight, **readings)

    # ---------------------------------------------------------------------------------- refine

    def refine(self, result: TrackResult, masks, camera: ImageCamera | None = None,
               settings: "RefineSettings | None" = None, progress: bool = False) -> tuple[TrackResult, "RefineResult"]:
        """The result of :meth:`track` (or :meth:`smooth`) fitted to its masks by gradient descent
        through the soft renderer (:func:`motionbase.track.refine.refine_trajectory`), with the AR(2)
        dynamics at the input's rate as the regulariser.

        Returns the refined result (base, heading, poses and joints replaced; the root's path kept)
        and the fit's record (loss and IoU before and after, steps, time). A result tracked with
        ``keep_observations=True`` brings each frame's observation (its contour points, shape
        contexts and line of sight), which is then used instead of observing ``masks`` again; the
        masks must be the ones it was tracked on (they are still what the fit overlaps).

        Shapes:
            masks: (T, H, W) as given to :meth:`track`.
        """
        from motionbase.track.refine import RefineSettings, refine_trajectory

        st = settings if settings is not None else RefineSettings()
        if st.heading_noise is None:  # the heading walk the filter tracked with
            st = replace(st, heading_noise=self.filter.settings.heading_noise)
        T = result.n_frames
        if len(masks) != T:
            raise ShapeError(f"refine: {len(masks)} masks for a result of {T} frames")
        obs = self.observations_of(result, masks)
        camera = camera or result.camera or ImageCamera.for_input(obs[0].image_size)
        sight = torch.tensor([self.line_of_sight(o, camera) for o in obs], dtype=self.model.dtype)
        queries = [o.query if o.present else None for o in obs]
        valid = result.valid & torch.tensor([o.present for o in obs])
        fit = refine_trajectory(self.likelihood, self.model.dynamics_at(self._dynamics_fps), result.base,
                                result.heading, masks, valid, queries, sight, st, progress)
        model = self.model
        base = fit.base.to(result.base)
        # on the filter's branch of the unwrapped heading
        heading = result.heading + wrap_angle(fit.heading.to(result.heading) - result.heading)
        with torch.no_grad():
            poses = _continuous_poses(model, base, heading, result.root_world)
        joints_world, joints_cam = root_relative_joints(model, poses)
        return (replace(result, base=base, heading=heading, poses=poses, joints=joints_cam, joints_world=joints_world,
                        passes=tuple(result.passes) + ("refine",)), fit)


def _places(work: Sequence["_FrameWork"]) -> Optional[torch.Tensor]:
    """The sequences' places (B, 2) the bodies are drawn at (:meth:`Tracker.place`; a sequence
    without one at ``(inf, 0)``, weak perspective), or None when none has one."""
    have = [w.at for w in work if w.at is not None]
    if not have:
        return None
    weak = torch.tensor([math.inf, 0.0], dtype=have[0].dtype, device=have[0].device)
    return torch.stack([w.at if w.at is not None else weak for w in work])


def _render_groups(trackers: Sequence["Tracker"], widths: Sequence[int], counts: Sequence[int], bodies: tuple,
                   descriptors: torch.Tensor, places: Sequence[Optional[torch.Tensor]]
                   ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Bodies of several groups (group g: ``counts[g]`` sequences of tracker g, ``widths[g]`` bodies
    each) turned by their lines of sight, through one batch of the kinematics (:func:`_joints_as_seen`)
    and one of the contour, histogram and χ² kernels
    (:func:`~motionbase.track.likelihood.cost_of_segment_sets`), each body against its sequence's query
    and drawn at its place (``places``: G of (counts, 2) or None, :func:`_places`; the groups that
    draw alike in one call, :func:`~motionbase.track.likelihood.segments_of_joint_sets`).

    ``bodies``: ``(models, xs, headings, sights)``, flat, group by group and sequence by sequence.

    Shapes:
        xs: Σ counts · widths of (p_g,); headings: of (); descriptors: (B, r, bins) with B = each
        group's count → joints: G of (counts · widths, J, 3); costs: G of (counts, widths).
    """
    with torch.no_grad():
        each = _joints_as_seen(*bodies)
        joints, start = [], 0
        for n, k in zip(counts, widths):
            joints.append(torch.cat(each[start : start + n * k]))
            start += n * k
        lks = [tr.likelihood for tr in trackers]
        bodies_of = [j.reshape(n, k, *j.shape[1:]) for j, n, k in zip(joints, counts, widths)]
        costs = cost_of_segment_sets(lks, segments_of_joint_sets(lks, bodies_of, places), descriptors)
    return joints, costs


def _readings_of_groups(trackers: Sequence["Tracker"], works: Sequence[Sequence["_FrameWork"]],
                        steps: Sequence[FilterStep], descriptors: torch.Tensor,
                        places: Sequence[Optional[torch.Tensor]]) -> list[list["Reading"]]:
    """:meth:`Tracker.readings_of` of several groups (one tracker's sequences each: a bank's
    activities on one frame, or one tracker's batch), every candidate of all of them through one
    batch of the kinematics and one of the contour, histogram and χ² kernels
    (:func:`_joints_as_seen`, :func:`~motionbase.track.likelihood.cost_of_segment_sets`); each
    sequence's readings are those of its tracker alone, bit for bit (the kinematics and the costs
    work row by row). ``places``: each group's :func:`_places`.

    Shapes:
        descriptors: (B, r, bins) with B the sequences of each group.
    """
    cands = [tr._reading_candidates(ws, step) for tr, ws, step in zip(trackers, works, steps)]
    models, flat_x, flat_h, flat_a = [], [], [], []
    for tr, ws, cs in zip(trackers, works, cands):
        K = tr._reading_width
        for (xs, hs, _, _, _), w in zip(cs, ws):
            pad = K - len(xs)
            flat_x += xs + [xs[0]] * pad
            flat_h += hs + [hs[0]] * pad
            flat_a += [w.sight] * K
            models += [tr.model] * K
    joints, costs = _render_groups(trackers, [tr._reading_width for tr in trackers], [len(ws) for ws in works],
                                   (models, flat_x, flat_h, flat_a), descriptors, places)
    return [tr._choose_readings(ws, cs, j, c) for tr, ws, cs, j, c in zip(trackers, works, cands, joints, costs)]


def _own_generators(generators: Sequence) -> bool:
    """Whether every sequence of a frame draws from a generator of its own (then the blank frames'
    filters can be predicted through together without changing any sequence's draws)."""
    ids = [id(g) for g in generators]
    return len(set(ids)) == len(ids)


def _predict_through(pairs: Sequence[tuple["Tracker", "_FrameWork"]]) -> None:
    """Blank or clipped frames: each filter predicts through the frame (an all −inf likelihood keeps
    its prior weights), the filters of all of them in one batch
    (:func:`~motionbase.track.particle_filter.predict_filters`,
    :func:`~motionbase.track.particle_filter.update_filters`: each filter's step equal to its own
    ``step``'s bit for bit, its generator drawn from in the same order)."""
    if not pairs:
        return
    filters = [tr.filter for tr, _ in pairs]
    generators = [w.generator for _, w in pairs]
    preds = predict_filters(filters, [w.st.filter for _, w in pairs], generators)
    lls = [tr._blank_loglik(pred.x_prev, pred.heading) for (tr, _), pred in zip(pairs, preds)]
    for (_, w), step in zip(pairs, update_filters(filters, preds, lls, generators)):
        w.st.update(filter=step.state, x=step.estimate[0], heading=step.estimate_heading[0], x_prev=w.st.x)
        w.out.ess = float(step.ess[0])


def _weigh_groups(groups: Sequence[tuple["Tracker", Sequence["_FrameWork"]]], descriptors: torch.Tensor) -> None:
    """One frame's weigh step of the sequences that are tracking, in one batch: several sequences of
    one tracker (:meth:`Tracker.step_batch`), or one sequence seen by several trackers
    (:func:`step_models`: a bank's activities), the ``i``-th sequence of every group matched against
    ``descriptors[i]``.

    Every group's filter predicts its particles (:func:`~motionbase.track.particle_filter.predict_filters`),
    the particles of all of them are outlined and matched together
    (:func:`~motionbase.track.likelihood.segment_sets`,
    :func:`~motionbase.track.likelihood.cost_of_segment_sets`), weighed (outlier frames predicted
    through, the direction of travel's heading term) and the filters update
    (:func:`~motionbase.track.particle_filter.update_filters`); each estimate is chosen among its
    readings, and its cost and extent are set from the readings' render of it or, where they made
    none, from one batch of the estimates. Each sequence gets what it gets alone, bit for bit.

    It runs inside the frame's :func:`torch.inference_mode` (:meth:`Tracker.step_batch`,
    :func:`step_models`, its only callers).

    Shapes:
        descriptors: (B, r, K) with B the sequences of each group.
    """
    trackers = [tr for tr, _ in groups]
    works = [list(ws) for _, ws in groups]
    filters = [tr.filter for tr in trackers]
    lks = [tr.likelihood for tr in trackers]
    generators = [[w.generator for w in ws] for ws in works]
    preds = predict_filters(filters, [FilterState.cat([w.st.filter for w in ws]) for ws in works], generators)
    seen = [Tracker._seen(ws, pred) for ws, pred in zip(works, preds)]
    places = [_places(ws) for ws in works]  # the particles', the readings' and the estimates' place
    costs = cost_of_segment_sets(lks, segment_sets(lks, [pred.x_prev for pred in preds], seen, places), descriptors)
    lls = [tr._log_likelihoods(ws, pred, c) for tr, ws, pred, c in zip(trackers, works, preds, costs)]
    steps = update_filters(filters, preds, lls, generators)
    # the readings of the groups whose tracker keeps them, all in one batch
    keep = [g for g, tr in enumerate(trackers) if tr.settings.readings]
    readings = dict(zip(keep, _readings_of_groups([trackers[g] for g in keep], [works[g] for g in keep],
                                                  [steps[g] for g in keep], descriptors,
                                                  [places[g] for g in keep]))) if keep else {}
    for g, (tr, ws, step) in enumerate(zip(trackers, works, steps)):
        tr._updated(ws, step, readings.get(g))
    # the estimates: rendered and scored by the readings where they ran, else here, all in one batch
    with torch.no_grad():
        todo = [g for g, ws in enumerate(works) if any(w.out.estimate_joints is None for w in ws)]
        found = {}
        if todo:
            items = [(g, w) for g in todo for w in works[g]]
            joints, rendered = _render_groups(
                [trackers[g] for g in todo], [1] * len(todo), [len(works[g]) for g in todo],
                ([trackers[g].model for g, _ in items], [w.st.x for _, w in items], [w.st.heading for _, w in items],
                 [w.sight for _, w in items]), descriptors, [places[g] for g in todo])
            found = {g: (j, c[:, 0]) for g, j, c in zip(todo, joints, rendered)}
    for g, (tr, ws) in enumerate(zip(trackers, works)):
        if g in found:
            j, c = found[g]
        else:
            j = torch.stack([w.out.estimate_joints for w in ws])
            c = torch.tensor([w.out.estimate_cost for w in ws], dtype=j.dtype)
        for w in ws:  # used once: not kept past the frame
            w.out.estimate_joints = w.out.estimate_cost = None
        tr._set_estimates(ws, j, c)


def step_models(trackers: Sequence[Tracker], states: Sequence[TrackerState], obs: Observation,
                generators: Sequence[torch.Generator], camera: Optional[ImageCamera] = None,
                lookahead: Lookahead = (), keep_cloud: bool = False,
                proposals: Sequence[Optional[bool]] | None = None) -> list[tuple[TrackerState, TrackedFrame]]:
    """:meth:`Tracker.step` of several trackers, each with its own model (a bank's activities), on the
    same frame: the particles of all of them, and then their estimates, are outlined and matched
    in one batch (:func:`~motionbase.track.likelihood.cost_of_segment_sets`), and their filters
    predict and update in one batch (:func:`~motionbase.track.particle_filter.predict_filters`,
    :func:`~motionbase.track.particle_filter.update_filters`: each filter's own dynamics, noise and
    RLS bound on its own rows; those of the same particle count, base-space dimension and filter
    settings but the heading noise in one batch, the others on their own).

    Each tracker's bodies take their poses from its own base space and go through the kinematics
    of its own skeleton, the bodies of all the trackers whose skeletons share a topology in one
    batch (:func:`~motionbase.track.likelihood.segment_sets`,
    :func:`~motionbase.body.skeleton.joints_of_skeletons`), and are projected with its own body
    geometry. Each tracker draws
    from its own generator in the order :meth:`Tracker.step` does, so each gets exactly what its own
    step would give it, bit for bit (given a generator of its own: trackers sharing one draw in
    another order than steps one after another would). Trackers with other contour settings are
    outlined in batches of their own. Initialisations and blank frames run per tracker.
    ``proposals``: each tracker's ``propose`` (:meth:`Tracker.step`; default all ``None``, each its
    own schedule).

    Raises:
        ShapeError: lists of different lengths, or an observation of another image size than the camera's.
        ConfigError: a ``proposals`` flag not None, True or False.
    """
    trackers, states, generators = list(trackers), list(states), list(generators)
    proposals = [None] * len(trackers) if proposals is None else list(proposals)
    if not (len(trackers) == len(states) == len(generators) == len(proposals)) or not trackers:
        raise ShapeError(f"step_models: {len(trackers)} trackers, {len(states)} states, {len(generators)} "
                         f"generators and {len(proposals)} proposal flags; one of each per tracker, at least one")
    _check_proposals(proposals)
    with torch.inference_mode():  # as Tracker.step_batch
        together = _own_generators(generators)
        work = [tr._begin(st, obs, g, camera, lookahead, p, together)
                for tr, st, g, p in zip(trackers, states, generators, proposals)]
        _predict_through([(tr, w) for tr, w in zip(trackers, work) if w.through])
        live = [k for k, w in enumerate(work) if w.tracking]
        if live:
            _weigh_groups([(trackers[k], [work[k]]) for k in live], obs.query.descriptors[None])
        done = [tr._finish(w, keep_cloud) for tr, w in zip(trackers, work)]
    return [(state, _copy_frame(frame)) for state, frame in done]


@dataclass(frozen=True)
class Reading:
    """One frame's chosen reading of the silhouette and the other (:meth:`Tracker.readings_of`).

    ``cost`` is the estimate's matching cost and ``joints`` its world joints as seen.

    Shapes:
        x, alt_x: (p,) (alt_x None where there is no other); heading, alt_heading: (); joints: (J, 3).
    """

    x: torch.Tensor
    heading: torch.Tensor
    alt_x: Optional[torch.Tensor]
    alt_heading: Optional[torch.Tensor]
    prob: float
    evidence: float
    cost: float
    joints: torch.Tensor


def _exact_mirror(model):
    """The model's :class:`~motionbase.body.mirror.BaseMirror` where it is exact (a model trained
    with ``model.mirror``), else None (a raw model, an asymmetric skeleton, a space learnt without
    the mirrors: the exchange would leave the space)."""
    try:
        bm = model.base_mirror()
    except (ConfigError, ShapeError, AttributeError):
        return None
    return bm if bm.residual <= MIRROR_RESIDUAL_TOLERANCE else None


def _check_proposals(proposals: Sequence) -> None:
    """ConfigError unless every flag is None, True or False (checked before any sequence's frame starts)."""
    for p in proposals:
        if p is not None and not isinstance(p, bool):
            raise ConfigError(f"propose must be None, True or False, got {p!r}")


class _Pairs:
    """A sequence's masks and frames, frame by frame: ``(mask, frame)`` (:meth:`Tracker.observe_frame`)."""

    def __init__(self, masks, frames):
        self._masks, self._frames = masks, frames

    def __len__(self) -> int:
        return len(self._masks)

    def __getitem__(self, t: int):
        return self._masks[t], self._frames[t]


class ObservationWindow:
    """Each frame's observation of a sequence, made once and kept while a look-ahead may still read it.

    Args:
        observe: mask → :class:`Observation` (:meth:`Tracker.observe`).
        masks: the sequence, (T, H, W) or a sequence of (H, W).
        span: frames a look-ahead reads, the frame itself included (:attr:`Tracker.travel_frames`).
    """

    def __init__(self, observe: Callable[[object], Observation], masks, span: int):
        self._observe, self._masks, self._span = observe, masks, int(span)
        self._cache: dict[int, Observation] = {}

    def at(self, k: int) -> Observation:
        """The observation of frame ``k``."""
        if k not in self._cache:
            self._cache[k] = self._observe(self._masks[k])
        return self._cache[k]

    def ahead(self, t: int) -> Callable[[], list[Observation]]:
        """The look-ahead of frame ``t`` (frames ``t + 1 … t + span − 1``), read only when called."""
        return lambda: [self.at(k) for k in range(t + 1, min(len(self._masks), t + self._span))]

    def release(self, t: int) -> None:
        """Forget frames up to ``t`` (done with)."""
        for k in [k for k in self._cache if k <= t]:
            del self._cache[k]


def _joints_as_seen(models: Sequence, xs: Sequence[torch.Tensor], headings: Sequence[torch.Tensor],
                    sights: Sequence[float]) -> list[torch.Tensor]:
    """World joints (1, J, 3) of single bodies (each (p,) and () with its own model) turned by their
    lines of sight: each body through its model's base space on its own (the base space's matrix
    product takes another BLAS path for one row than for several, and a sequence must not depend on
    its batch), the bodies through one batch of the kinematics
    (:func:`~motionbase.model.poses_of_models`, :func:`~motionbase.body.skeleton.joints_of_skeletons`)."""
    from motionbase.model import poses_of_models

    with torch.no_grad():
        poses = poses_of_models(models, [x.unsqueeze(0) for x in xs],
                                [_turn(h, a).reshape(1) for h, a in zip(headings, sights)])
        return joints_of_skeletons([m.skeleton for m in models], poses)


def _copy(t: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
    """A tensor made under :func:`torch.inference_mode` copied into a normal one (what a
    :class:`TrackedFrame` hands on may be changed in place or used with autograd); others as they are."""
    return t.clone() if isinstance(t, torch.Tensor) and t.is_inference() else t


def _copy_frame(obj):
    """:func:`_copy` of every tensor of a dataclass (a :class:`TrackedFrame`), nested ones (its
    direction of travel, its particle cloud) included; run outside :func:`torch.inference_mode`."""
    changes = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        w = _copy_frame(v) if dataclasses.is_dataclass(v) and not isinstance(v, type) else _copy(v)
        if w is not v:
            changes[f.name] = w
    return replace(obj, **changes) if changes else obj


def _turn(heading: torch.Tensor, sight: float) -> torch.Tensor:
    """``heading + sight`` (the heading as seen along the line of sight); unchanged, not even added to, at 0."""
    return heading + sight if sight else heading


def _continuous_poses(model, base: torch.Tensor, heading: torch.Tensor,
                      root_world: torch.Tensor | None = None) -> torch.Tensor:
    """AMC poses of the estimates with the root Euler angles continuous over time and, where the
    world path is known, its root translation (ASF units)."""
    from motionbase.model import state_to_continuous_amc

    if base.shape[0] == 0:
        return torch.zeros(0, model.layout.n_channels, dtype=base.dtype, device=base.device)
    # each frame through the base space on its own (one row takes another BLAS path than several,
    # and a frame's pose must not depend on the sequence's length); the root's rotations in one
    # batch, its Euler branch following the frame before
    s = torch.cat([model.base.reconstruct(base[t : t + 1]) for t in range(base.shape[0])])
    poses = state_to_continuous_amc(s, heading, model.layout, model.state)
    if root_world is not None and bool(torch.isfinite(root_world).all()):
        poses[:, list(model.layout.translation)] = (root_world / model.skeleton.metres_per_unit).to(poses)
    return poses
