"""The depth mirror decided by the image inside the silhouette: a track against its mirror, over the clip.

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
:data:`KEEP_MARGIN`): a track is given up only for one whose depth order the frames favour.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from motionbase.errors import ShapeError
from motionbase.vision.edges import (DEFAULT_ERODE, DEFAULT_MIN_GAP, DEFAULT_TRUNCATION, depth_order_evidence,
                                     edge_map)

__all__ = ["DepthOrder", "DepthOrderChoice", "depth_order_of", "choose_depth_order", "MIN_EVIDENCE_FRAMES",
           "KEEP_MARGIN"]

#: Fewer frames with evidence than this: the clip's depth order is not decided (the track is kept).
MIN_EVIDENCE_FRAMES = 5
#: The mean margin (pixels) a mirror-started track needs to replace the first: its own depth order
#: clearly favoured by the frames (on the shaded demo such tracks reach 0.20–0.33 px; on real
#: Weizmann videos, whose edges say little, tracks stay within ±0.12 px).
KEEP_MARGIN = 0.1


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
        first: the first track's :class:`DepthOrder`; mirrored: the mirror-started track's (None
            when it was not tracked).
        kept: ``"first"`` or ``"mirrored"``.
        records: the kept mirror-started track's per-frame records
            (:meth:`~motionbase.track.tracker.TrackedFrame.record`; None when the first is kept).
        seconds: the whole pass's time (scoring and tracking again).
    """

    result: object
    first: DepthOrder
    mirrored: Optional[DepthOrder]
    kept: str
    records: Optional[list]
    seconds: float


def depth_order_of(model, result, masks, frames, min_gap: float = DEFAULT_MIN_GAP,
                truncation: float = DEFAULT_TRUNCATION, erode: int = DEFAULT_ERODE) -> DepthOrder:
    """Each frame of a track against its depth mirror, by the frame's edges inside its silhouette.

    The estimate is drawn where the track put it: its root-relative joints in the camera frame at
    its root (``result.joints + result.root``), with ``model``'s body, through ``result.camera``.

    Args:
        model: the :class:`~motionbase.model.MotionModel` that tracked (its body's capsules).
        result: a :class:`~motionbase.track.tracker.TrackResult` with its camera.
        masks: (T, H, W) the silhouettes it tracked; frames: (T, H, W) grey or (T, H, W, 3) RGB, 8-bit.

    Raises:
        ShapeError: masks or frames of another length than the track, or of other sizes.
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
    for t in range(T):
        if not bool(result.valid[t]) or not bool(torch.isfinite(root[t]).all()):
            continue
        mask = torch.as_tensor(masks[t]) != 0
        em = edge_map(frames[t], mask, erode)
        joints = result.joints[t].to(torch.float64) + root[t].to(torch.float64)
        ev = depth_order_evidence(joints, segments, result.camera, em, None, min_gap, truncation)
        body[t], mirror[t] = ev.body, ev.mirror
    return DepthOrder(body, mirror, mirror - body, time.perf_counter() - clock)


def choose_depth_order(tracker, result, masks, frames, track_again: Callable[[bool], tuple]) -> DepthOrderChoice:
    """The track, or the one started from its depth mirror, whichever the frames' edges favour.

    The first track is scored (:func:`depth_order_of`). Where its mean margin is negative (the
    mirrors of its estimates fit the edges better) on at least :data:`MIN_EVIDENCE_FRAMES` frames,
    ``track_again(True)`` tracks the clip from the depth mirror of the first initialisation
    (:meth:`~motionbase.track.tracker.Tracker.mirrored_start`), and that track is kept if its own
    mean margin is at least :data:`KEEP_MARGIN`. Else the first is kept.

    Args:
        tracker: the :class:`~motionbase.track.tracker.Tracker`.
        result: its first track; masks, frames: as :func:`depth_order_of` takes them.
        track_again: ``start_mirrored → (TrackResult, records)``: the clip tracked again (the
            same generator seed), with its per-frame records.
    """
    clock = time.perf_counter()
    first = depth_order_of(tracker.model, result, masks, frames)
    if not first.decided or not first.mean_margin < 0:
        return DepthOrderChoice(result, first, None, "first", None, time.perf_counter() - clock)
    again, records = track_again(True)
    mirrored = depth_order_of(tracker.model, again, masks, frames)
    if mirrored.decided and mirrored.mean_margin >= KEEP_MARGIN:
        return DepthOrderChoice(again, first, mirrored, "mirrored", records, time.perf_counter() - clock)
    return DepthOrderChoice(result, first, mirrored, "first", None, time.perf_counter() - clock)
