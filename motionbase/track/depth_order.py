"""The depth mirror decided over the clip: by the direction of travel, and by the image inside the silhouette.

A body and its depth mirror (its reflection through the image plane; from the side the legs
exchanged) cast the same silhouette under weak perspective, so a filter weighing silhouettes
takes one of the two by chance at its first initialisation and keeps it (docs/benchmarks/accuracy.md,
"The demo across seeds"). Where the frames themselves are known (a video, a rendered trial with
``--shaded``) their edges inside the silhouette tell the two apart: the near limb's outline shows
where it passes in front of the far one (:mod:`motionbase.vision.edges`).

:func:`depth_order_of` scores every frame of a track: the :func:`~motionbase.vision.edges.chamfer`
of its estimate's occluding edges and of its depth mirror's against the frame's edges, and their
difference, the *margin* (pixels; positive: the track's own depth order fits the frame better).
One frame's margin is weak evidence (the estimate's limbs are not exactly where the image's
are); the mean over the clip is not. :func:`choose_depth_order` tracks the clip again from the
depth mirror of its first initialisation where the mean margin is negative (the mirror fits
better), and keeps that track only where its own mean margin is clearly positive (at least
:data:`KEEP_MARGIN`) and its estimates lie nearer the frames' edges than the first track's
(:func:`fits_the_edges_better`): a track is given up only for one whose depth order the frames
favour and that fits them better.

Seen from the front or behind, the depth mirror of a walk is a walk facing the other way, going
backwards, which the silhouettes cannot tell from it either. The clip's direction of travel
can: :func:`choose_depth_order` tracks the clip again from the mirror where the first track faces
away from where the clip goes (:func:`clip_travel`, :func:`facing_off_travel`), with masks alone
too, and where exactly one of the two tracks faces the travel, it decides. There the masks' other
reading is the legs' exchange at the same heading (the outline hardly shows which leg is in
front): :func:`choose_legs_order` tracks the clip again from the first initialisation with its legs
exchanged and keeps the track whose estimates the filter's own weighing, the silhouette costs and
the feet's heights under the pinhole camera, favours over the clip (:func:`legs_evidence`).

A track can also change branch mid-clip: at a leg crossing the cloud follows the other reading and
keeps it to the end, with a run of negative margins from there on. :func:`mirror_segments` finds
the run of frames whose mirrors fit the edges best; where they earn it (better by more than
:data:`SEGMENT_MARGIN` pixels a frame and by :data:`SEGMENT_GAIN` in all beyond that, over at
least :data:`MIN_EVIDENCE_FRAMES` frames with evidence) those frames take their depth mirrors
(:meth:`~motionbase.track.tracker.Tracker.mirror_frames`), and the next run is sought, until none
earns it, and where they fit the silhouettes no worse than the estimates (their summed cost,
eq. 3, no higher: under weak perspective an exact mirror casts the same silhouette, and the real
videos' edges, which clothing and shadows cross, favour mirrors that fit worse). A correct track's runs of noise do not (on the reduced eval's shaded clips and the demo's seeds, −2.0 px over
8 frames, −3.8 px over 18), a flip's mirrors do (−4.5 px over 10, −0.45 px a frame). Only frames
seen within 30° of side-on take part (:data:`MAX_SEGMENT_TURN`), where the mirror is the legs'
exchange.

Replacing a run's frames by their mirrors compares an unfitted pose with a fitted one: the
mirror of an estimate the filter fitted to its silhouette costs more than the estimate even where
it is the right reading, so the silhouettes' guard refuses right runs too (the demo's seed 1 in
some installs: frames 29–72 on the exchanged legs, their mirrors nearer the edges by 0.34 px a
frame and dearer on the silhouettes by 0.6 a frame). Given ``track_branch``, :func:`choose_depth_order`
instead tracks the clip again with the filter's state turned to its depth mirror at the run's
first frame (:meth:`~motionbase.track.tracker.Tracker.mirrored_state`, ``track(mirror_at=…)``:
the same draws up to there; the clear runs first, then fainter ones, :data:`BRANCH_TRY_MARGIN`),
so that the other reading is fitted by the filter too, and keeps
that continuation where it fits both the edges and the silhouettes better from there to the end
(:func:`branch_tracks`, :func:`continues_better`). Where the filter does not hold the other
reading (at a leg crossing both readings are near, and the cloud can go back within a frame) or
its continuation fits no better, the run is weighed as before, by its frames' mirrors.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from motionbase.body.pose import wrap_angle
from motionbase.errors import ShapeError
from motionbase.vision.edges import (DEFAULT_ERODE, DEFAULT_MIN_GAP, DEFAULT_TRUNCATION, depth_order_evidence,
                                     edge_map)

__all__ = ["DepthOrder", "DepthOrderChoice", "depth_order_of", "choose_depth_order", "mirror_segments",
           "edge_distances", "fits_the_edges_better", "clip_travel", "facing_off_travel", "AGAINST_TRAVEL",
           "seen_from_the_side", "seen_from_the_front", "summed_costs", "mirror_distances",
           "TRAVEL_SIGNIFICANCE",
           "MIN_EVIDENCE_FRAMES", "KEEP_MARGIN", "SEGMENT_MARGIN", "SEGMENT_GAIN",
           "MAX_SEGMENT_TURN", "MAX_BRANCH_TRACKS", "BRANCH_TRY_MARGIN", "branch_tracks", "continues_better",
           "RETURN_SECONDS", "RETURN_RATIO", "back_at_the_first"]

#: Fewer frames with evidence than this: the clip's depth order is not decided (the track is kept).
MIN_EVIDENCE_FRAMES = 5
#: The mean margin (pixels) a mirror-started track needs to replace the first: its own depth order
#: clearly favoured by the frames (on the shaded demo such tracks reach 0.20–0.33 px; on real
#: Weizmann videos, whose edges say little, tracks stay within ±0.12 px).
KEEP_MARGIN = 0.1
#: How much better (pixels, each frame of a run on average) the depth mirrors of a run of frames
#: must fit the edges than the track's estimates there before they replace them
#: (:func:`mirror_segments`) ...
SEGMENT_MARGIN = 0.25
#: ... and by how much beyond that over the run (pixels): the run's summed ``margin + SEGMENT_MARGIN``
#: at most ``−SEGMENT_GAIN``.
SEGMENT_GAIN = 1.0
#: Runs of frames take their depth mirrors only where the mirror turns the body by at most this
#: (radians; the view within 30° of side-on): there the mirror is the legs' exchange, which a leg
#: crossing can hand the cloud, and the limbs' crossings show in the frames. Seen from the front
#: or behind the mirror faces the other way (a half turn no walk makes between two frames), and
#: the edges say little (on the reduced eval's shaded frontal and back views, runs of −3 px over
#: tracks within 1.2–1.8× the oracle, whose mirrors reach 3.5–4×).
MAX_SEGMENT_TURN = math.radians(60.0)
#: The mirror-started track is stopped once its tracked frames lie back at the first track's
#: reading this long in a row (seconds; :func:`back_at_the_first`; under every rule of
#: :func:`choose_depth_order`): a track that went back cannot be the first's other reading, and
#: tracking it to the end only confirmed it (Weizmann's walks and runs: 9 of 20 went back, their estimates 12–22 mm from the
#: first's and 157–209 mm from its mirrors over the whole clip). Two leg crossings of a walk.
RETURN_SECONDS = 1.0
#: ... where a frame's estimate is at most this share of its distance from the first's depth
#: mirror away from the first's own estimate (mean joint distances).
RETURN_RATIO = 0.5
#: At most this many tracks of the clip again, each from a run's first frame turned to its depth
#: mirror (:func:`branch_tracks`): a flip at a leg crossing and one back, and a third try where
#: one was refused.
MAX_BRANCH_TRACKS = 3
#: Where no run earns :data:`SEGMENT_MARGIN`, :func:`branch_tracks` tries the runs whose mirrors fit
#: the edges better by more than this (pixels a frame, and by :data:`SEGMENT_GAIN` beyond): the
#: continuation's own fit, not the run's margins, decides them (the demo walking through, seeds 1
#: and 6: no run at 0.25, runs at 0.1 whose continuations are kept).
BRANCH_TRY_MARGIN = 0.1
#: A track faces away from the clip's direction of travel when its median facing is more than this
#: off it (radians; a walk's facing keeps within a few degrees of its travel, the walking model's
#: spread 4.6°). The depth mirror turns the body by ``|π − 2(h + α)|``, so a track on the wrong
#: reading faces that far off: more than this where the view is more than 30° from side-on, the
#: views :data:`MAX_SEGMENT_TURN` leaves to the travel (:func:`choose_depth_order`). At a quarter
#: turn, a walk seen at 45° (its mirror 90° off) went undecided.
AGAINST_TRAVEL = math.radians(60.0)
#: The clip's ground speed counts as travel only at this many standard errors or more (a z-score):
#: below, the body stays where it is within the noise of its measured roots (:func:`clip_travel`).
TRAVEL_SIGNIFICANCE = 3.0


@dataclass(frozen=True)
class DepthOrder:
    """A track's frames scored against their depth mirrors by the frames' edges.

    Attributes:
        body, mirror: (T,) the :func:`~motionbase.vision.edges.chamfer` of each frame's estimate and
            of its depth mirror, pixels (NaN where the frame gave no evidence: no estimate placed,
            too few edges).
        margin: (T,) ``mirror − body`` (NaN likewise).
        seconds: the time it took.
    """

    body: torch.Tensor
    mirror: torch.Tensor
    margin: torch.Tensor
    seconds: float

    @property
    def n_frames(self) -> int:
        """Frames with evidence."""
        return int(torch.isfinite(self.margin).sum())

    @property
    def mean_margin(self) -> float:
        """The mean margin over the frames with evidence, pixels (NaN with none)."""
        ok = torch.isfinite(self.margin)
        return float(self.margin[ok].mean()) if bool(ok.any()) else math.nan

    @property
    def decided(self) -> bool:
        """At least :data:`MIN_EVIDENCE_FRAMES` frames gave evidence."""
        return self.n_frames >= MIN_EVIDENCE_FRAMES


@dataclass(frozen=True)
class DepthOrderChoice:
    """What :func:`choose_depth_order` did.

    Attributes:
        result: the track kept.
        first: the first track's :class:`DepthOrder` (None without frames); mirrored: the
            mirror-started track's (None when it was not tracked or without frames).
        kept: ``"first"`` or ``"mirrored"``.
        records: the kept track's per-frame records
            (:meth:`~motionbase.track.tracker.TrackedFrame.record`) where it is not the first
            (mirror-started or branch re-tracked; None when the first is kept), before any
            segment was mirrored.
        seconds: the whole pass's time (scoring and tracking again).
        segments: the runs of frames ``(a, b)`` (frames a … b − 1) of the kept track that took
            their depth mirrors (:func:`mirror_segments`), in order.
        frames_mirrored: the frames of the kept track replaced by their depth mirrors.
        travel: the clip's direction of travel (:func:`clip_travel`; None where it says nothing).
        facing_off_travel: the first track's and the mirror-started track's
            :func:`facing_off_travel`, radians (NaN where there is no travel or no second track).
        decided_by: what gave the mirror-started track its verdict, ``"travel"``, ``"edges"`` or
            ``"costs"`` (None where it was not tracked, or nothing decided and the first was kept).
        tracked_again: whether the clip was tracked again from the depth mirror.
        costs: the first and the mirror-started track's estimates' silhouette costs (eq. 3)
            summed over the frames where both have one (:func:`summed_costs`; NaN where the clip was
            not tracked again).
        mirror_distances: seen from the side on masks, the mirror-started track's estimates'
            mean joint distance from the first's depth mirrors and from the first's own, metres
            (:func:`mirror_distances`; NaN else).
        branch_runs: with ``track_branch``, the runs ``(a, b)`` taken by tracking the clip again
            from their first frame's depth mirror (:func:`branch_tracks`); turned_at: the frames
            before which the kept track's state was turned to its mirror; branch_tracks: how many
            such tracks were run. ``segments`` are the runs taken after them by replacing frames.
        stopped_at: the frames the mirror-started track ran before it was stopped back at the
            first's reading (:func:`back_at_the_first`; ``costs``, ``mirror_distances`` and
            ``mirrored``'s edges then over those frames, ``mirrored`` NaN after them); None where it
            ran to the end.
    """

    result: object
    first: Optional[DepthOrder]
    mirrored: Optional[DepthOrder]
    kept: str
    records: Optional[list]
    seconds: float
    segments: tuple = ()
    frames_mirrored: int = 0
    travel: object = None
    facing_off_travel: tuple = (math.nan, math.nan)
    decided_by: Optional[str] = None
    tracked_again: bool = False
    costs: tuple = (math.nan, math.nan)
    mirror_distances: tuple = (math.nan, math.nan)
    branch_runs: tuple = ()
    turned_at: tuple = ()
    branch_tracks: int = 0
    stopped_at: Optional[int] = None


@dataclass(frozen=True)
class LegsOrderChoice:
    """What :func:`choose_legs_order` did.

    Attributes:
        result: the track kept.
        kept: ``"first"`` or ``"exchanged"`` (the track started with its legs exchanged).
        records: the kept track's per-frame records where it is the exchanged one (as the
            ``track_again`` callable returned them), else None.
        seconds: the pass's time (tracking again and weighing).
        tracked_again: whether the clip was tracked again with its legs exchanged (seen from the
            front or behind on masks under a pinhole camera, the feet term on).
        evidence: the first and the exchanged track's :func:`legs_evidence` over the frames both
            tracked (NaN where the clip was not tracked again).
    """

    result: object
    kept: str
    records: Optional[list]
    seconds: float
    tracked_again: bool = False
    evidence: tuple = (math.nan, math.nan)


def depth_order_of(model, result, masks, frames, min_gap: float = DEFAULT_MIN_GAP,
                   truncation: float = DEFAULT_TRUNCATION, erode: int = DEFAULT_ERODE,
                   like: Optional[tuple] = None) -> DepthOrder:
    """Each frame of a track against its depth mirror, by the frame's edges inside its silhouette.

    The estimate is drawn where the track put it: its root-relative joints in the camera frame at
    its root (``result.joints + result.root``), with ``model``'s body, through ``result.camera``.

    Args:
        model: the :class:`~motionbase.model.MotionModel` that tracked (its body's capsules).
        result: a :class:`~motionbase.track.tracker.TrackResult` with its camera.
        masks: (T, H, W) the silhouettes it tracked; frames: (T, H, W) grey or (T, H, W, 3) RGB, 8-bit.
        like: ``(track, order)``, another track of the same masks and frames (the same camera)
            and its :class:`DepthOrder`, scored by this function with the same model and
            settings: the frames where this track's estimate is that track's (the same validity,
            joints and root: a track resumed from its checkpoint, before the checkpoint) take its
            scores instead of being scored again.

    Raises:
        ShapeError: masks or frames of another length than the track, or of other sizes; a
            ``like`` track or order of another length.
    """
    clock = time.perf_counter()
    T = result.n_frames
    if len(masks) != T or len(frames) != T:
        raise ShapeError(f"depth_order: a track of {T} frames against {len(masks)} masks and {len(frames)} frames")
    g = model.geometry
    segments = (g.start, g.end, g.radius.to(torch.float64))
    nan = torch.full((T,), math.nan, dtype=torch.float64)
    body, mirror = nan.clone(), nan.clone()
    root = result.root if result.root is not None else torch.full((T, 3), math.nan, dtype=torch.float64)
    if like is not None and len(like[1].margin) != T:
        raise ShapeError(f"depth_order: a track of {T} frames against a like order of {len(like[1].margin)}")
    known = _same_estimates(result, like[0]) if like is not None else torch.zeros(T, dtype=torch.bool)
    for t in range(T):
        if bool(known[t]):
            body[t], mirror[t] = like[1].body[t], like[1].mirror[t]
            continue
        if not bool(result.valid[t]) or not bool(torch.isfinite(root[t]).all()):
            continue
        mask = torch.as_tensor(masks[t]) != 0
        em = edge_map(frames[t], mask, erode)
        joints = result.joints[t].to(torch.float64) + root[t].to(torch.float64)
        ev = depth_order_evidence(joints, segments, result.camera, em, None, min_gap, truncation)
        body[t], mirror[t] = ev.body, ev.mirror
    return DepthOrder(body, mirror, mirror - body, time.perf_counter() - clock)


def _same_estimates(result, other) -> torch.Tensor:
    """(T,) bool: the frames where two tracks' estimates are the same (validity, joints and root
    equal elementwise, NaN to NaN; the same dtypes and the same camera object)."""
    T = result.n_frames
    if other.n_frames != T:
        raise ShapeError(f"depth_order: a track of {T} frames against a like track of {other.n_frames}")
    none = torch.zeros(T, dtype=torch.bool)
    if other.camera is not result.camera or (result.root is None) != (other.root is None):
        return none

    def equal(x, y):  # (T, ...) → (T,)
        if x.dtype != y.dtype or x.shape != y.shape:
            return none
        same = (x == y) | (torch.isnan(x) & torch.isnan(y)) if x.is_floating_point() else x == y
        return same.flatten(1).all(-1) if same.dim() > 1 else same

    same = equal(result.valid, other.valid) & equal(result.joints, other.joints)
    return same & equal(result.root, other.root) if result.root is not None else same


def mirror_segments(margin: torch.Tensor, gain: float = SEGMENT_GAIN, min_frames: int = MIN_EVIDENCE_FRAMES,
                    allowed: Optional[torch.Tensor] = None, per_frame: float = SEGMENT_MARGIN,
                    accept: Optional[Callable[[int, int], bool]] = None) -> list[tuple[int, int]]:
    """The runs of frames whose depth mirrors earn their place, by the track's margins.

    The run ``[a, b)`` with the most negative sum of ``margin + per_frame`` (frames without
    evidence count 0; no run holds a frame not ``allowed``) is taken when that sum is at most
    ``−gain`` over at least ``min_frames`` frames with evidence: the mirrors fit the edges better
    by more than ``per_frame`` pixels a frame on average, and by ``gain`` beyond that. The run is
    extended over the allowed neighbouring frames whose margins are negative too; its margins
    then change sign (its frames are the mirrors now) and the next run is sought, until none
    qualifies. A run that ``accept(a, b)`` refuses is not taken, and no later run holds its
    frames. Each taken run raises the clip's summed margin by more than ``gain``, so it ends. A
    frame in two runs is mirrored twice, that is back (its margin's sign says which it is).

    Shapes:
        margin: (T,) pixels, NaN where no evidence; allowed: (T,) bool or None (all) → runs
        ``(a, b)`` in the order found.

    Raises:
        ConfigError: ``gain`` not positive, ``per_frame`` negative or ``min_frames`` below 1.
        ShapeError: ``margin`` not (T,), or ``allowed`` of another length.
    """
    from motionbase.errors import ConfigError

    if not (isinstance(gain, (int, float)) and math.isfinite(gain) and gain > 0):
        raise ConfigError(f"mirror_segments: gain must be a positive number of pixels, got {gain!r}")
    if not (isinstance(per_frame, (int, float)) and math.isfinite(per_frame) and per_frame >= 0):
        raise ConfigError(f"mirror_segments: per_frame must be a non-negative number of pixels, got {per_frame!r}")
    if not isinstance(min_frames, int) or min_frames < 1:
        raise ConfigError(f"mirror_segments: min_frames must be an int of at least 1, got {min_frames!r}")
    if not isinstance(margin, torch.Tensor) or margin.dim() != 1:
        raise ShapeError(f"mirror_segments: margin must be a (T,) tensor, got "
                         f"{tuple(margin.shape) if isinstance(margin, torch.Tensor) else type(margin).__name__}")
    m = [float(v) if math.isfinite(float(v)) else 0.0 for v in margin.tolist()]
    evidence = [math.isfinite(float(v)) for v in margin.tolist()]
    ok = [True] * len(m) if allowed is None else [bool(v) for v in allowed.tolist()]
    if len(ok) != len(m):
        raise ShapeError(f"mirror_segments: {len(m)} margins and {len(ok)} allowed flags")
    runs: list[tuple[int, int]] = []
    while True:
        # the most negative contiguous sum (Kadane's scan), ties to the earliest and shortest run
        best, best_a, best_b = 0.0, 0, 0
        run, a = 0.0, 0
        for t, v in enumerate(m):
            if not ok[t]:  # no run crosses a frame not allowed
                run, a = 0.0, t + 1
                continue
            if run > 0.0:
                run, a = 0.0, t
            run += v + per_frame if evidence[t] else 0.0
            if run < best:
                best, best_a, best_b = run, a, t + 1
        if not best <= -gain or sum(evidence[best_a:best_b]) < min_frames:
            return runs
        # extended over the neighbouring frames whose mirrors fit better too (negative margins)
        while best_a > 0 and ok[best_a - 1] and evidence[best_a - 1] and m[best_a - 1] < 0:
            best_a -= 1
        while best_b < len(m) and ok[best_b] and evidence[best_b] and m[best_b] < 0:
            best_b += 1
        if accept is not None and not accept(best_a, best_b):
            ok[best_a:best_b] = [False] * (best_b - best_a)
            continue
        runs.append((best_a, best_b))
        for t in range(best_a, best_b):
            m[t] = -m[t]


def clip_travel(tracker, result):
    """The direction of travel over the whole clip, as a body heading: the Theil–Sen fit of
    :func:`~motionbase.track.trajectory.travel_direction` to every frame's measured root.

    None where it says nothing: the tracker does not use the direction of travel (its model's
    facing does not follow its travel, or :attr:`~motionbase.track.tracker.TrackerSettings.travel`
    is off), the camera is not a pinhole camera (a weak-perspective one measures no depth, and
    there the depth mirror of a body seen across the image keeps its heading), fewer roots were
    measured than half the filter's travel window holds (half a second, a step: a run that
    crosses the frame is seen whole for little more than a second, the CMU run 09_01 at 90° on 23
    frames at 25 frames/s; the significance and the standard error below guard the direction
    against the silhouette's sway), the ground speed is not significant (below
    :data:`TRAVEL_SIGNIFICANCE` times its standard error, ``SE(|v|)² = (v_X² σ_X² + v_Z² σ_Z²) / |v|²``:
    a body on the spot, whose direction is noise; under a weak-perspective camera the depth is
    fixed, ``σ_Z = 0``, and the direction's own standard error says nothing there), or the
    direction's standard error is above
    :attr:`~motionbase.track.tracker.TrackerSettings.travel_max_sigma`. No speed is asked of it
    beyond that: the filter reads one-second windows and needs 0.4 m/s there, where over the
    clip's seconds a slow walk's direction is known (the start of CMU 16_32, 0.08–0.28 m/s, to
    within 1–6°).

    Shapes:
        result: a :class:`~motionbase.track.tracker.TrackResult` of T frames →
        :class:`~motionbase.track.trajectory.TravelEstimate` of () or None.
    """
    from motionbase.track.tracker import TRAVEL_MIN_POINTS
    from motionbase.track.trajectory import _slope_and_se, travel_direction

    if not tracker.uses_travel or result.root is None or not getattr(result.camera, "perspective", False):
        return None
    root = result.root.to(torch.float64)
    ok = torch.isfinite(root).all(-1) & result.valid.to(torch.bool)
    if result.root_measured is not None:
        ok &= result.root_measured.to(torch.bool)
    if int(ok.sum()) < max(TRAVEL_MIN_POINTS, (tracker.travel_frames + 1) // 2):
        return None
    t = torch.arange(root.shape[0], dtype=torch.float64)[ok] / tracker.fps
    est = travel_direction(t, root[ok], TRAVEL_MIN_POINTS, 0.0, tracker.settings.travel_max_sigma)
    (vx, sx), (vz, sz) = _slope_and_se(t, root[ok][:, 0]), _slope_and_se(t, root[ok][:, 2])
    # SE(|v|)² = (v_X² σ_X² + v_Z² σ_Z²) / |v|²
    se = torch.sqrt((vx * sx).pow(2) + (vz * sz).pow(2)) / est.speed.clamp_min(1e-300)
    moving = bool(est.speed > TRAVEL_SIGNIFICANCE * se)
    return est if bool(est.active) and moving else None


def facing_off_travel(tracker, result, travel) -> float:
    """How far a track faces from the clip's direction of travel: the median over its tracked
    frames of ``|h_t − h_travel − offset|`` wrapped to [0, π] (``offset``: the model's learnt facing
    minus travel, :class:`~motionbase.track.trajectory.LocomotionStats`), radians; NaN without a
    direction of travel or a tracked frame.

    Shapes:
        result: T frames, travel: a :class:`~motionbase.track.trajectory.TravelEstimate` of () → float.
    """
    if travel is None:
        return math.nan
    h = result.heading.to(torch.float64)
    ok = result.valid.to(torch.bool) & torch.isfinite(h)
    if not bool(ok.any()):
        return math.nan
    # |h_t − h_travel − offset|, wrapped to [0, π]
    return float(wrap_angle(h[ok] - float(travel.heading) - tracker.model.locomotion.offset).abs().median())


def seen_from_the_side(tracker, result, sights: torch.Tensor) -> bool:
    """Whether the track is seen within 30° of side-on: the median over its tracked frames of how
    far the depth mirror turns the body (:meth:`~motionbase.track.tracker.Tracker.mirror_turn`) at
    most :data:`MAX_SEGMENT_TURN`. There the mirror is the legs' exchange, and the body keeps its
    facing: the direction of travel cannot tell the two apart.

    Shapes:
        result: a :class:`~motionbase.track.tracker.TrackResult` of T frames; sights: (T,) its
        frames' lines of sight (:meth:`~motionbase.track.tracker.Tracker.sights_of`) → bool.
    """
    return _median_mirror_turn(tracker, result, sights) <= MAX_SEGMENT_TURN  # (NaN, nothing tracked: False)


def _median_mirror_turn(tracker, result, sights: torch.Tensor) -> float:
    """The median over a track's tracked frames of how far the depth mirror turns the body
    (:meth:`~motionbase.track.tracker.Tracker.mirror_turn`), radians; NaN where none was tracked."""
    ok = result.valid.to(torch.bool) & torch.isfinite(result.heading)
    if not bool(ok.any()):
        return math.nan
    return float(tracker.mirror_turn(result, sights)[ok].median())


def seen_from_the_front(tracker, result, sights: torch.Tensor) -> bool:
    """Whether the track is seen within 30° of straight from the front or behind: the median over
    its tracked frames of how far the depth mirror turns the body
    (:meth:`~motionbase.track.tracker.Tracker.mirror_turn`) at least ``π −``
    :data:`MAX_SEGMENT_TURN`. There the depth mirror faces the other way (the direction of travel
    tells it), but on masks the outline does not tell which leg is forward (the feet's heights
    weigh it, weakly, :attr:`~motionbase.track.tracker.TrackerSettings.feet_weight`): a pose with
    the legs in another phase fits the masks as well as the true pose's projection into the base
    space, or better (docs/benchmarks/accuracy.md, "Seen from the front on masks").

    Shapes:
        result: a :class:`~motionbase.track.tracker.TrackResult` of T frames; sights: (T,) its
        frames' lines of sight (:meth:`~motionbase.track.tracker.Tracker.sights_of`) → bool.
    """
    return _median_mirror_turn(tracker, result, sights) >= math.pi - MAX_SEGMENT_TURN  # (NaN: False)


def summed_costs(a, b, start: int = 0, stop: Optional[int] = None) -> tuple[float, float]:
    """Two tracks' estimates' silhouette costs (eq. 3, ``TrackResult.cost``) summed over the frames
    ``start … stop − 1`` (default to the end) where both have a finite one; NaN where there is none.
    With ``stop``, ``b`` may be a track stopped there (``Tracker.track(stop=…)``: ``stop`` frames).

    Shapes:
        a, b: :class:`~motionbase.track.tracker.TrackResult` of the same T frames → two floats.
    """
    ca, cb = a.cost.to(torch.float64), b.cost.to(torch.float64)
    if ca.shape != cb.shape and not (stop is not None and cb.shape[0] == stop <= ca.shape[0]):
        raise ShapeError(f"summed_costs: tracks of {ca.shape[0]} and {cb.shape[0]} frames")
    ca, cb = ca[start:stop], cb[start:stop]
    ok = torch.isfinite(ca) & torch.isfinite(cb)
    if not bool(ok.any()):
        return math.nan, math.nan
    return float(ca[ok].sum()), float(cb[ok].sum())


def mirror_distances(tracker, first, again, sights: torch.Tensor, start: int = 0,
                     stop: Optional[int] = None) -> tuple[float, float]:
    """How far the mirror-started track's estimates lie from the first track's depth mirrors
    (:meth:`~motionbase.track.tracker.Tracker.mirror_frames` of every frame) and from the first's
    own estimates: the mean joint distance over the frames both tracked (of ``start … stop − 1``,
    default all), metres (NaN where none). The nearer tells whether the second track is the
    first's other reading, or went back to the same one (or to neither).

    Shapes:
        first, again: :class:`~motionbase.track.tracker.TrackResult` of the same T frames (``again``
        of ``stop`` frames where it was stopped there, ``Tracker.track(stop=…)``);
        sights: (T,) the frames' lines of sight (:meth:`~motionbase.track.tracker.Tracker.sights_of`)
        → two floats.
    """
    n = again.n_frames
    if first.n_frames != n and not (stop is not None and n == stop <= first.n_frames):
        raise ShapeError(f"mirror_distances: tracks of {first.n_frames} and {n} frames")
    mirrored = tracker.mirror_frames(first, torch.ones(first.n_frames, dtype=torch.bool), sights)
    b = again.joints.to(torch.float64)
    to_mirror = (b - mirrored.joints[:n].to(b)).norm(dim=-1).mean(-1)
    to_itself = (b - first.joints[:n].to(b)).norm(dim=-1).mean(-1)
    ok = (first.valid[:n].to(torch.bool) & again.valid.to(torch.bool) & torch.isfinite(to_mirror)
          & torch.isfinite(to_itself))
    span = torch.zeros_like(ok)
    span[start:stop] = True
    ok = ok & span
    if not bool(ok.any()):
        return math.nan, math.nan
    return float(to_mirror[ok].mean()), float(to_itself[ok].mean())


def back_at_the_first(tracker, first, sights: torch.Tensor, frames: Optional[int] = None,
                      ratio: float = RETURN_RATIO) -> Callable:
    """A ``stop`` for the mirror-started track (``Tracker.track(stop=…)``): True once ``frames``
    (default :data:`RETURN_SECONDS` at the input's rate, the tracker's ``fps``, at least 1) of
    its tracked frames in a row each lie back at the first track's reading, the estimate's mean
    joint distance from the first's own estimate at most ``ratio`` times its distance from the
    first's depth mirror (:meth:`~motionbase.track.tracker.Tracker.mirror_frames`; the distances
    of :func:`mirror_distances`). Frames that either track did not track neither count nor break
    the run.

    Shapes:
        first: a :class:`~motionbase.track.tracker.TrackResult` of T frames; sights: (T,) its
        frames' lines of sight → a function of a :class:`~motionbase.track.tracker.TrackedFrame`.

    Raises:
        ConfigError: ``frames`` not an int of at least 1, ``ratio`` not in (0, 1].
    """
    from motionbase.errors import ConfigError
    from motionbase.track.tracker import _continuous_poses, root_relative_joints

    if frames is None:
        frames = max(1, round(RETURN_SECONDS * tracker.fps))
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ConfigError(f"back_at_the_first: frames must be an int of at least 1, got {frames!r}")
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not 0 < ratio <= 1:
        raise ConfigError(f"back_at_the_first: ratio must be in (0, 1], got {ratio!r}")
    model = tracker.model
    mirrored = tracker.mirror_frames(first, torch.ones(first.n_frames, dtype=torch.bool), sights).joints.double()
    own, valid = first.joints.double(), first.valid.to(torch.bool)
    run = [0]

    def stop(fr) -> bool:
        t = fr.frame
        if not fr.valid or t >= own.shape[0] or not bool(valid[t]):
            return False
        with torch.no_grad():
            joints = root_relative_joints(model, _continuous_poses(model, fr.base[None], fr.heading[None]))[1][0]
        j = joints.double()
        to_itself = float((j - own[t]).norm(dim=-1).mean())
        to_mirror = float((j - mirrored[t]).norm(dim=-1).mean())
        # |x − first| ≤ ratio · |x − mirror(first)| on `frames` tracked frames in a row
        run[0] = run[0] + 1 if to_itself <= ratio * to_mirror else 0
        return run[0] >= frames

    return stop


def choose_depth_order(tracker, result, masks, frames, track_again: Callable[..., tuple],
                       track_branch: Optional[Callable[..., tuple]] = None) -> DepthOrderChoice:
    """The track, or the one started from its depth mirror, whichever the clip's direction of
    travel or, where that does not tell them apart, the frames' edges favour.

    **Travel.** Where the clip's direction of travel is known (:func:`clip_travel`) and the first
    track faces away from it (:func:`facing_off_travel` above :data:`AGAINST_TRAVEL`: a walker
    going backwards), ``track_again(True)`` tracks the clip from the depth mirror of the first
    initialisation (:meth:`~motionbase.track.tracker.Tracker.mirrored_start`), and that track is
    kept if it faces the travel. Where exactly one of the two tracks faces the travel, the travel
    decides; the edges are not asked to overrule it.

    **Costs** (masks alone, a direction of travel known, the track seen from the side:
    :func:`seen_from_the_side`). There the depth mirror is the legs' exchange, and the body and its
    mirror face the same way, so the travel cannot decide; under the pinhole camera the near leg is
    drawn larger and lower, which the silhouette cost weighs a little on each frame. The clip is
    tracked again from the mirror and the track whose estimates cost less in all
    (:func:`summed_costs`) is kept, where the second is the first's other reading: its estimates
    nearer the first's depth mirrors than the first's own (:func:`mirror_distances`). A second
    track that went back to the first's reading, or to neither (a run the model follows poorly),
    is no evidence about the mirror, and the first is kept.

    **Edges** (with ``frames``). The first track is scored (:func:`depth_order_of`). Where its
    mean margin is negative (the mirrors of its estimates fit the edges better) on at least
    :data:`MIN_EVIDENCE_FRAMES` frames, the clip is tracked again as above (once), and that track
    is kept if its own mean margin is at least :data:`KEEP_MARGIN` and it fits the edges better
    than the first (:func:`fits_the_edges_better`). Else the first is kept. Then the runs of the
    kept track's frames whose depth mirrors fit the edges clearly better (:func:`mirror_segments`)
    take them (:meth:`~motionbase.track.tracker.Tracker.mirror_frames`) where those mirrors fit
    the silhouettes no worse (:meth:`~motionbase.track.tracker.Tracker.mirror_costs`).

    Under every rule a mirror-started track back at the first's reading for :data:`RETURN_SECONDS`
    in a row (:func:`back_at_the_first`) is the first's reading again, no evidence about the
    mirror: it is stopped there (its costs, distances and edges weighed over the frames it
    tracked), and the first is kept.

    Args:
        tracker: the :class:`~motionbase.track.tracker.Tracker`.
        result: its first track; masks: as :func:`depth_order_of` takes them; frames: likewise,
            or None (masks alone: the travel only, no runs of frames).
        track_again: ``(start_mirrored, stop=None) → (TrackResult, records)``: the clip tracked
            again (the same generator seed), with its per-frame records, ended where ``stop`` (a
            ``Tracker.track(stop=…)`` function: :func:`back_at_the_first`) says.
        track_branch: ``(start_mirrored, frames, resume, stop=None) → (TrackResult, records)``: the clip
            tracked again (the same seed) with the state turned to its depth mirror before each of
            ``frames`` (``Tracker.track(mirror_at=…)``), from ``resume`` on where that is not None
            (a :class:`~motionbase.track.tracker.TrackCheckpoint` of the kept track, taken where the
            kept track was tracked with ``keep_checkpoints``: ``Tracker.track(resume=…)``, the same
            numbers without tracking the frames before it again; its records then the kept track's
            up to there and the new ones after). Given, and with ``frames``, a run of
            frames whose mirrors fit the edges clearly better is first tried by tracking the clip
            again from its first frame's mirror (:func:`branch_tracks`: the filter's own fit of
            the other reading); the runs that refuses (the filter went back to the first reading,
            or its continuation fit no better) are then weighed as without it, by replacing their
            frames. Without frames it is not called.
    """
    clock = time.perf_counter()
    travel = clip_travel(tracker, result)
    facing = [facing_off_travel(tracker, result, travel), math.nan]
    first = depth_order_of(tracker.model, result, masks, frames) if frames is not None else None
    mirrored, kept, records, order, decided_by, tracked = None, "first", None, first, None, False
    against = facing[0] > AGAINST_TRAVEL
    # the first track's lines of sight (the masks' observations, the same for every track): once
    observations = tracker.observations_of(result, masks)
    sights = tracker.sights_of(observations, result.camera)
    side = frames is None and travel is not None and not against and seen_from_the_side(tracker, result, sights)
    sums = dists = (math.nan, math.nan)
    stopped_at = None
    if against or side or (first is not None and first.decided and first.mean_margin < 0):
        # a second track back at the first's reading for RETURN_SECONDS is the first's reading again,
        # no evidence about the mirror under any rule: stopped there, and never kept
        again, again_records = track_again(True, stop=back_at_the_first(tracker, result, sights))
        tracked = True
        n = again.n_frames
        stopped_at = n if n < result.n_frames else None
        sums = summed_costs(result, again, stop=stopped_at)
        if side:
            dists = mirror_distances(tracker, result, again, sights, stop=stopped_at)
        facing[1] = facing_off_travel(tracker, again, travel)
        mirrored = None
        if frames is not None and stopped_at is None:
            mirrored = depth_order_of(tracker.model, again, masks, frames)
        elif frames is not None:  # (a stopped track's scored over its frames: NaN, no evidence, after them)
            mirrored = _padded(depth_order_of(tracker.model, again, masks[:n], frames[:n]), result.n_frames)
        faces = [f <= AGAINST_TRAVEL for f in facing]  # (NaN: neither)
        if stopped_at is not None:  # back at the first's reading: the first is kept
            pass
        elif travel is not None and faces[0] != faces[1]:  # exactly one faces where the clip goes
            decided_by = "travel"
            if faces[1]:
                result, kept, records, order = again, "mirrored", again_records, mirrored
        elif (mirrored is not None and mirrored.decided and mirrored.mean_margin >= KEEP_MARGIN
              and fits_the_edges_better(mirrored, first)):
            decided_by = "edges"
            result, kept, records, order = again, "mirrored", again_records, mirrored
        elif side and sums[1] < sums[0] and dists[0] < dists[1]:  # the first's other reading
            decided_by = "costs"
            result, kept, records = again, "mirrored", again_records
    segments, n_mirrored, branch_runs, turned, branch_tries = (), 0, (), (), 0
    if order is not None and track_branch is not None:  # the runs the filter holds on the other reading, first
        again_from = (lambda at, start, stop=None: track_branch(kept == "mirrored", at, start, stop=stop))
        result, order, branch_records, branch_runs, turned, branch_tries = branch_tracks(
            tracker, result, order, masks, frames, again_from, sights=sights)
        if branch_records is not None:
            records = branch_records
    if order is not None:
        T = len(order.margin)
        take = torch.zeros(T, dtype=torch.bool)
        costs: list = []

        def fits_the_silhouettes(a: int, b: int) -> bool:
            # the run's frames turned over: Σ cost after ≤ Σ cost now, eq. 3 on each frame
            if not costs:
                costs.extend(tracker.mirror_costs(result, observations))
            est, mir, now = costs[0][a:b], costs[1][a:b], take[a:b]
            ok = torch.isfinite(est) & torch.isfinite(mir)
            after, before = torch.where(now, est, mir)[ok], torch.where(now, mir, est)[ok]
            if not bool(ok.any()) or float(after.sum()) > float(before.sum()):
                return False
            take[a:b] = ~now  # (a frame in two runs is mirrored twice: back)
            return True

        mirror_segments(order.margin, allowed=tracker.mirror_turn(result, sights) <= MAX_SEGMENT_TURN,
                        accept=fits_the_silhouettes)
        segments = _runs(take)
        n_mirrored = int(take.sum())
        if segments:
            result = tracker.mirror_frames(result, take, sights)
    return DepthOrderChoice(result, first, mirrored, kept, records, time.perf_counter() - clock, segments,
                            n_mirrored, travel, tuple(facing), decided_by, tracked, sums, dists, branch_runs,
                            turned, branch_tries, stopped_at)


def legs_evidence(tracker, a, b, observations, temperature: float) -> tuple[float, float]:
    """Two tracks' estimates' log-likelihoods as the filter weighs a particle, summed over the
    frames where both have a silhouette cost: ``Σ_t (−C_t / λ + F_t)``, ``C_t`` the estimate's cost
    (eq. 3, ``TrackResult.cost``), ``λ`` one temperature for both (the first track's), ``F_t`` its
    feet term (:meth:`~motionbase.track.tracker.Tracker.feet_terms`). NaN where no frame has both.

    Shapes:
        a, b: :class:`~motionbase.track.tracker.TrackResult` of the same T frames; observations:
        T of them (:meth:`~motionbase.track.tracker.Tracker.observations_of`) → two floats.

    Raises:
        ShapeError: tracks of different lengths, or observations of another number.
        ConfigError: a temperature that is not a positive finite number.
    """
    from motionbase.errors import ConfigError

    if a.n_frames != b.n_frames:
        raise ShapeError(f"legs_evidence: tracks of {a.n_frames} and {b.n_frames} frames")
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not (
            math.isfinite(temperature) and temperature > 0):
        raise ConfigError(f"legs_evidence: temperature must be a positive number, got {temperature!r}")
    ca, cb = a.cost.to(torch.float64), b.cost.to(torch.float64)
    ok = torch.isfinite(ca) & torch.isfinite(cb)
    if not bool(ok.any()):
        return math.nan, math.nan
    fa, fb = tracker.feet_terms(a, observations), tracker.feet_terms(b, observations)
    # Σ_t (−C_t / λ + F_t) over the frames both tracked
    return (float((-ca[ok] / temperature + fa[ok]).sum()), float((-cb[ok] / temperature + fb[ok]).sum()))


def choose_legs_order(tracker, result, masks, frames, track_again: Callable[..., tuple],
                      mirrored: bool = False) -> LegsOrderChoice:
    """The track, or the one started with its legs exchanged, whichever the silhouettes and the
    feet's heights favour over the clip: the legs' exchange seen from the front or behind on masks.

    Seen within 30° of straight from the front or behind (:func:`seen_from_the_front`) the outline
    hardly shows which leg is in front, and a filter that took one by chance at its first
    initialisation keeps it through most of the clip; the depth mirror there faces the other way
    (the travel's to decide, :func:`choose_depth_order`), so the other reading is the legs'
    exchange at the same heading. Under a pinhole camera the near foot is drawn lower and the
    lifted foot higher, which the feet term weighs on each frame
    (:attr:`~motionbase.track.tracker.TrackerSettings.feet_weight`). On such a clip tracked from
    masks (no frames; the edges then are the frames' own evidence), ``track_again(mirrored,
    True)`` tracks it again from the first initialisation with its legs exchanged
    (:meth:`~motionbase.track.tracker.Tracker.exchanged_start`, after its depth mirror where
    ``mirrored``: the kept track of :func:`choose_depth_order` started from it), and the track
    whose estimates the filter's own weighing favours in all (:func:`legs_evidence`: the
    silhouette costs at one temperature and the feet terms) is kept; the first on a tie.
    Elsewhere (seen from the side, weak perspective, the feet term off or a skeleton without
    feet, nothing tracked) the result is returned as it is, not tracked again.

    Args:
        tracker: the :class:`~motionbase.track.tracker.Tracker`.
        result: its track (after :func:`choose_depth_order`, where that ran).
        masks: the masks it tracked (as :func:`depth_order_of` takes them); frames: the frames
            themselves, or None (masks alone: the only case weighed here).
        track_again: ``(start_mirrored, start_exchanged) → (TrackResult, records)``: the clip
            tracked again (the same generator seed), with its per-frame records.
        mirrored: the track started from its first initialisation's depth mirror.
    """
    clock = time.perf_counter()
    camera = result.camera
    applies = (frames is None and tracker.settings.feet_weight > 0 and tracker.feet_joints is not None
               and result.n_frames > 0
               and bool(result.valid.any()) and camera is not None and getattr(camera, "perspective", False)
               and result.temperature is not None and math.isfinite(float(result.temperature))
               and float(result.temperature) > 0)
    if applies:
        observations = tracker.observations_of(result, masks)
        applies = seen_from_the_front(tracker, result, tracker.sights_of(observations, camera))
    if not applies:
        return LegsOrderChoice(result, "first", None, time.perf_counter() - clock)
    again, records = track_again(bool(mirrored), True)
    evidence = legs_evidence(tracker, result, again, observations, float(result.temperature))
    if evidence[1] > evidence[0]:  # (NaN: the first)
        return LegsOrderChoice(again, "exchanged", records, time.perf_counter() - clock, True, evidence)
    return LegsOrderChoice(result, "first", None, time.perf_counter() - clock, True, evidence)


def branch_tracks(tracker, result, order: DepthOrder, masks, frames, track_from: Callable[[tuple, object], tuple],
                  max_tracks: int = MAX_BRANCH_TRACKS, sights: Optional[torch.Tensor] = None):
    """The runs of a track's frames whose depth mirrors fit the edges clearly better, each taken
    by tracking the clip again with the filter's state turned to its mirror at the run's first
    frame, where that continuation fits both the edges and the silhouettes better.

    A track that changed branch at a leg crossing keeps the other reading from there on. The
    mirror of each estimate is not fitted to its frame (its silhouette costs more than the
    estimate's, which the filter fitted, even where it is the right reading); the filter started
    again on the other reading fits it, so the two continuations compare like with like. The run
    with the most negative margins (:func:`mirror_segments`, frames seen within 30° of side-on)
    ``[a, b)`` is tried by ``track_from(flips, resume)``, ``flips`` the kept track's own earlier
    turns before ``a`` and then ``a`` (the same draws up to ``a``), ``resume`` the kept track's
    checkpoint at ``a`` where it kept them (:meth:`~motionbase.track.tracker.TrackResult.checkpoint`:
    the same track without its frames before ``a`` tracked again; None otherwise), and its continuation is kept where
    it holds the other reading over the run (its estimates nearer the kept track's depth mirrors
    than the kept track's own, :func:`mirror_distances`: a continuation can also settle between
    the two readings, fitting the frames better and the body worse) and, over frames ``a …`` to
    the end, its own estimates lie nearer the frames' edges (:func:`edge_distances`) and their
    silhouette costs sum no higher (:func:`continues_better`) than the kept track's. Then the
    kept track's runs are sought again, a refused run's frames left out, up to ``max_tracks``
    tries in all: the runs that earn :data:`SEGMENT_MARGIN` first, then those that earn
    :data:`BRANCH_TRY_MARGIN`.

    Args:
        tracker: the :class:`~motionbase.track.tracker.Tracker`; result: the kept track, with
            ``order`` its :func:`depth_order_of`; masks, frames: as :func:`depth_order_of` takes them.
        track_from: ``(frames, resume, stop=None) → (TrackResult, records)``: the clip tracked
            again with the state turned to its depth mirror before each of ``frames``, from the
            checkpoint ``resume`` on where it is not None, ended where ``stop`` (a
            ``Tracker.track(stop=…)`` function) says. A try is first tracked through its run's
            frames only, and on from its own checkpoint there (where it kept them) only where it
            holds the other reading over the run: one that does not is refused whatever follows.
        max_tracks: how many tries it may make (at least 0; a try that holds the other reading
            over its run is tracked in two calls of ``track_from``, through the run and on).
        sights: (T,) the frames' lines of sight
            (:meth:`~motionbase.track.tracker.Tracker.sights_of`; None: read from the masks'
            observations).

    Returns:
        ``(result, order, records, runs, turned, tries)``: the track kept and its
        :class:`DepthOrder`, its per-frame records (None where the given track is kept), the runs
        ``(a, b)`` that were taken, the frames where the kept track's state was turned, and the
        number of tries made.

    Raises:
        ConfigError: ``max_tracks`` not a non-negative int.
    """
    from motionbase.errors import ConfigError

    if isinstance(max_tracks, bool) or not isinstance(max_tracks, int) or max_tracks < 0:
        raise ConfigError(f"branch_tracks: max_tracks must be an int of at least 0, got {max_tracks!r}")
    T = len(order.margin)
    if sights is None:
        sights = tracker.sights_of(tracker.observations_of(result, masks), result.camera)
    refused = torch.zeros(T, dtype=torch.bool)
    records, runs, turned, tries = None, [], (), 0
    for per_frame in (SEGMENT_MARGIN, BRANCH_TRY_MARGIN):  # the clear runs first, then the fainter
        while tries < max_tracks:
            side = tracker.mirror_turn(result, sights) <= MAX_SEGMENT_TURN
            found = mirror_segments(order.margin, allowed=side & ~refused, per_frame=per_frame)
            if not found:
                break
            a, b = found[0]
            at = max(a, 1)  # (before frame 0 no filter runs: the first initialisation is the clip's choice)
            flips = tuple(f for f in turned if f < at) + (at,)
            tries += 1
            # first through the run's frames only: a continuation that does not hold the other reading
            # there is refused whatever follows, and is not tracked on
            again, again_records = track_from(flips, result.checkpoint(at) if result.checkpoints is not None else None,
                                              stop=_through(b))
            # over the run, the continuation the kept track's other reading: nearer its mirrors than itself
            to_mirror, to_itself = mirror_distances(tracker, result, again, sights, at, b)
            holds = to_mirror < to_itself
            if holds and again.n_frames < T:  # on to the end, from where it stopped (the same numbers)
                again, again_records = track_from(flips, again.checkpoint(again.n_frames)
                                                  if again.checkpoints is not None else None)
            # (the frames before the turn, where it resumed from the checkpoint, are the kept track's)
            other = depth_order_of(tracker.model, again, masks, frames, like=(result, order)) if holds else None
            if holds and continues_better(result, order, again, other, at):
                result, order, records, turned = again, other, again_records, flips
                runs.append((a, b))
            else:
                refused[a:b] = True
    return result, order, records, tuple(runs), turned, tries


def continues_better(track, track_order: DepthOrder, again, again_order: DepthOrder, start: int) -> bool:
    """Whether ``again`` fits frames ``start …`` to the end better than ``track``: its own
    estimates nearer the frames' edges (the mean :func:`~motionbase.vision.edges.chamfer` over the
    frames where both give evidence) and its estimates' silhouette costs (eq. 3) summed no higher
    over the frames where both have one. False where either has no such frame.

    Shapes:
        two :class:`~motionbase.track.tracker.TrackResult` of the same T frames with their
        :class:`DepthOrder`; start in [0, T) → bool.

    Raises:
        ShapeError: tracks of different lengths.
    """
    if track.n_frames != again.n_frames or track_order.body.shape != again_order.body.shape:
        raise ShapeError(f"continues_better: tracks of {track.n_frames} and {again.n_frames} frames")
    mine, theirs = edge_distances(_from(track_order, start), _from(again_order, start))
    cost_mine, cost_theirs = summed_costs(track, again, start)
    if not all(math.isfinite(v) for v in (mine, theirs, cost_mine, cost_theirs)):
        return False
    # mean D(again) < mean D(track) and Σ C(again) ≤ Σ C(track), over frames t ≥ start
    return theirs < mine and cost_theirs <= cost_mine


def _through(end: int) -> Callable:
    """A ``Tracker.track(stop=…)`` that ends a track once it has tracked frames ``… end − 1``."""
    return lambda fr: fr.frame >= end - 1


def _from(order: DepthOrder, start: int) -> DepthOrder:
    """A :class:`DepthOrder`'s frames from ``start`` on."""
    return DepthOrder(order.body[start:], order.mirror[start:], order.margin[start:], order.seconds)


def _padded(order: DepthOrder, T: int) -> DepthOrder:
    """``order`` over T frames, the frames after its own NaN (no evidence)."""
    n = order.margin.shape[0]
    if n >= T:
        return order
    pad = lambda v: torch.cat([v, v.new_full((T - n,), math.nan)])  # noqa: E731
    return DepthOrder(pad(order.body), pad(order.mirror), pad(order.margin), order.seconds)


def edge_distances(track: DepthOrder, other: DepthOrder) -> tuple[float, float]:
    """Two tracks' mean :func:`~motionbase.vision.edges.chamfer` (pixels, each track's own
    estimates against the frames' edges) over the frames where both give evidence; NaN, NaN where
    none does.

    Shapes:
        two :class:`DepthOrder` of the same T frames → (float, float).

    Raises:
        ShapeError: the two of different lengths.
    """
    if track.body.shape != other.body.shape:
        raise ShapeError(f"edge_distances: tracks of {tuple(track.body.shape)} and {tuple(other.body.shape)} frames")
    both = torch.isfinite(track.body) & torch.isfinite(other.body)
    if not bool(both.any()):
        return math.nan, math.nan
    return float(track.body[both].mean()), float(other.body[both].mean())


def fits_the_edges_better(track: DepthOrder, other: DepthOrder) -> bool:
    """Whether ``track``'s own estimates lie nearer the frames' edges than ``other``'s: its mean
    :func:`~motionbase.vision.edges.chamfer` lower over the frames where both give evidence
    (:func:`edge_distances`; False where no frame has both).

    A mirror-started track is compared with its own mirrors by its margins, and with the first
    track by this: the two tracks need not be each other's mirrors (seen from behind the first can
    be turned 30–40° off the line of sight and the second come round to face the camera), and
    then a track whose own mirrors fit worse than it can still fit worse than the first.

    Shapes:
        two :class:`DepthOrder` of the same T frames → bool.

    Raises:
        ShapeError: the two of different lengths.
    """
    mine, theirs = edge_distances(track, other)
    # mean_t D_t(track) < mean_t D_t(other), over the frames t where both are defined
    return mine < theirs


def _runs(take: torch.Tensor) -> tuple[tuple[int, int], ...]:
    """The maximal runs ``(a, b)`` of True in a (T,) bool tensor."""
    runs, start = [], None
    for t, v in enumerate(take.tolist() + [False]):
        if v and start is None:
            start = t
        elif not v and start is not None:
            runs.append((start, t))
            start = None
    return tuple(runs)
