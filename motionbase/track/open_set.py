"""None of these: each activity's usual level, measured on its own unseen motion.

A bank names the activity of highest total log-evidence (:attr:`~motionbase.track.bank_tracker.BankResult.main`)
whatever the sequence shows; a motion the bank holds no model of (Weizmann's skipping, say) is
named after whichever model fits it least badly. What tells the two apart is how far the named
activity leads the others: its *relative lead* (:func:`~motionbase.track.bank_tracker.relative_lead`),
``(E_main − E_second) / |E_main|`` of the total log-evidence. The lead is relative because every
activity's cost rises together on a noisier silhouette (a real mask's costs run 7–12 where a
rendered one's run 4–9), while their ratio changes much less; an absolute level of evidence
calibrated on renderings would call every real sequence unknown.

Each activity's *usual level* is the lowest lead at which the bank named it right on motion of its
kind it did not train on: the held-out tail of each of its first training trials (the frames
:mod:`motionbase.training` keeps out of the base space, ``data.heldout_fraction``), rendered on
the spot under weak perspective with the trial's own skeleton in another build (bone lengths × 0.94,
widths × 0.85) from the front and the side, and tracked by the whole bank. A sequence whose named
activity leads by less than every lead that activity needed on its own motion is reported as none
of the bank's (:attr:`~motionbase.track.bank_tracker.BankResult.verdict`), with the closest one
named. An activity never named right on its own motion gets level 0: it is never reported as
unknown (a level of its own could not be measured).

The level is the lowest of ``n`` right-named leads, so on motion like the calibration's a new
sequence named right falls below it with probability ``1 / (n + 1)`` (the leads exchangeable): with
two right-named tracks a third of the right answers would be called unknown, with eleven one in
twelve. Hence four trials in three views by default (up to twelve tracks an activity); the table
(:meth:`UsualLevels.table`) gives each activity's ``n`` and that share.

The levels are stored in the bank's checkpoint (:attr:`~motionbase.bank.MotionBank.levels`,
``python train.py configs/actions.yaml --levels``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import torch

from motionbase.errors import ConfigError

__all__ = ["LevelSettings", "LevelTrack", "UsualLevels", "calibrate_levels", "calibration_clips"]


@dataclass(frozen=True)
class LevelSettings:
    """How the usual levels are measured.

    Attributes:
        trials: the first this many training trials of each activity lend their held-out tails.
        frames: the most frames of each tail (at the bank's rate).
        min_frames: tails shorter than this are left out (CMU's runs of subject 16 are 28–40 frames
            long at 25 fps, their tails 6–8).
        headings: the views, degrees of body yaw (0: facing the camera, 90: from the side).
        height, build: the rendered body's bone-length scale and width factor (another body than
            the models'; the held-out CMU benchmark's slim-short build).
        particles: the bank's particles in all (split between the activities as it tracks).
        seed: the first track's generator seed; track ``i`` uses ``seed + i``.
    """

    trials: int = 4
    frames: int = 40
    min_frames: int = 6
    headings: tuple[float, ...] = (0.0, 45.0, 90.0)
    height: float = 0.94
    build: float = 0.85
    particles: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("trials", "frames", "min_frames", "particles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"LevelSettings.{name} must be an int >= 1, got {v!r}")
        if self.min_frames > self.frames:
            raise ConfigError(f"LevelSettings.min_frames ({self.min_frames}) must not exceed frames ({self.frames})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"LevelSettings.seed must be an int >= 0, got {self.seed!r}")
        if not isinstance(self.headings, tuple) or not self.headings or not all(
                isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) for h in self.headings):
            raise ConfigError(f"LevelSettings.headings must be a non-empty tuple of finite degrees, got {self.headings!r}")
        for name in ("height", "build"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
                raise ConfigError(f"LevelSettings.{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class LevelTrack:
    """One calibration track: an activity's held-out motion, one view, tracked by the whole bank.

    Attributes:
        activity: the activity whose motion it is.
        clip: the training trial (as its config gives it) and the tail's frames, ``"16_15 [112:140]"``.
        heading: the view, degrees.
        named: the activity the bank named.
        lead: the named activity's relative lead over the runner-up.
        lead_of_truth: ``activity``'s own lead over the best other (negative where another won).
        frames: the tail's length.
    """

    activity: str
    clip: str
    heading: float
    named: str
    lead: float
    lead_of_truth: float
    frames: int

    @property
    def right(self) -> bool:
        return self.named == self.activity


@dataclass(frozen=True)
class UsualLevels:
    """Each activity's usual level and the tracks it was read from.

    Attributes:
        names: the bank's activities, in order (K).
        levels: (K) the lowest lead of each activity's right-named tracks (0 where none was right).
        tracks: every calibration track.
        settings: how they were measured.
    """

    names: tuple[str, ...]
    levels: tuple[float, ...]
    tracks: tuple[LevelTrack, ...]
    settings: LevelSettings = field(default_factory=LevelSettings)

    def as_dict(self) -> dict[str, float]:
        """``{activity: level}`` (:class:`~motionbase.bank.MotionBank`'s ``levels``)."""
        return dict(zip(self.names, self.levels))

    def table(self) -> str:
        """The tracks and the levels as Markdown."""
        rows = ["| activity | clip | heading ° | named | lead | lead of the truth |", "|---|---|---:|---|---:|---:|"]
        rows += [f"| {t.activity} | {t.clip} | {t.heading:g} | {t.named} | {t.lead:.3f} | {t.lead_of_truth:+.3f} |"
                 for t in self.tracks]
        rows += ["", "| activity | right | level | right answers below it, 1/(n + 1) |", "|---|---:|---:|---:|"]
        for n, v in zip(self.names, self.levels):
            mine = [t for t in self.tracks if t.activity == n]
            right = sum(t.right for t in mine)
            share = f"{1 / (right + 1):.2f}" if right else "– (never unknown)"
            rows.append(f"| {n} | {right} of {len(mine)} | {v:.3f} | {share} |")
        return "\n".join(rows)


def calibration_clips(model, settings: LevelSettings = LevelSettings(),
                      fps: Optional[float] = None) -> list[tuple[str, object, torch.Tensor]]:
    """The held-out tails of a model's first training trials: ``(label, trial, poses)`` each,
    ``poses`` (F, C) AMC rows at ``fps`` (default the model's rate), ``F ≤ settings.frames``.

    The tail is what :func:`motionbase.training.train` keeps out of the base space (the last
    ``data.heldout_fraction`` of the trial's frames at the model's rate; at another ``fps``, the
    same seconds); a tail shorter than ``settings.min_frames`` is left out. The label gives the
    tail's frames at the model's rate.

    Raises:
        ConfigError: a model whose config names no training trials (one not trained by train.py).
    """
    from motionbase.training import _split, load_trial

    data = (model.config or {}).get("data") or {}
    trials = data.get("trials")
    if not trials:
        raise ConfigError("a model without training trials in its config (data.trials) cannot be calibrated; "
                          "train it with train.py")
    fraction = float(data.get("heldout_fraction", 0.2))
    out = []
    rate = float(model.fps if fps is None else fps)
    for spec in list(trials)[: settings.trials]:
        tr = load_trial(spec, data.get("root"), model.fps, download=bool(data.get("download", True)))
        T = int(tr.motion.poses.shape[0])
        k = _split(T, fraction)
        label = f"{spec} [{k}:{min(T, k + settings.frames)}]"
        if rate != model.fps:  # the same seconds of the trial at the other rate
            tr = load_trial(spec, data.get("root"), rate, download=bool(data.get("download", True)))
            T, k = int(tr.motion.poses.shape[0]), int(round(k * rate / model.fps))
        stop = min(T, k + settings.frames)
        if stop - k < settings.min_frames:
            continue
        out.append((label, tr, tr.motion.poses[k:stop]))
    return out


def calibrate_levels(bank, settings: LevelSettings = LevelSettings(), tracker_settings=None,
                     progress: bool = False, activities: Optional[Sequence[str]] = None) -> UsualLevels:
    """Measure each activity's usual level (module docstring): every calibration clip
    (:func:`calibration_clips`) of every activity, in each view, tracked by the whole bank.

    Args:
        bank: a :class:`~motionbase.bank.MotionBank` of two or more activities.
        settings: the clips, views, body and particles.
        tracker_settings: the trackers' settings (default :class:`~motionbase.track.tracker.TrackerSettings`
            with ``settings.particles``).
        progress: a progress bar over the tracks.
        activities: the activities whose motion is tracked (default all); the others get level 0.

    Raises:
        ConfigError: a bank of one activity (nothing to lead), or a model without training trials.
        ActivityError: a name in ``activities`` that the bank does not hold.
    """
    from tqdm.auto import tqdm

    from motionbase.bank import as_bank
    from motionbase.track.bank_tracker import BankTracker, relative_lead
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import TrackerSettings
    from motionbase.vision.synthetic import render_in_build

    bank = as_bank(bank)
    if len(bank) < 2:
        raise ConfigError("usual levels need a bank of at least two activities (a lead over another)")
    chosen = list(bank.names) if activities is None else list(activities)
    for n in chosen:
        bank.index(n)  # ActivityError for a name not in the bank
    ts = tracker_settings or TrackerSettings(filter=FilterSettings(n_particles=settings.particles))
    bt = BankTracker(bank, ts)
    jobs = [(n, label, tr, poses, h) for n in chosen
            for label, tr, poses in calibration_clips(bank[n], settings, bt.fps) for h in settings.headings]
    tracks = []
    for i, (n, label, tr, poses, h) in enumerate(tqdm(jobs, desc="usual levels", unit="track", disable=not progress)):
        seq = render_in_build(tr.asf, poses.to(bank.dtype), math.radians(h), bt.fps, settings.height, settings.build)
        res = bt.track(seq.masks, torch.Generator().manual_seed(settings.seed + i), camera=seq.camera)
        main, _, lead = relative_lead(res.log_evidence)
        k = bank.index(n)
        total = res.log_evidence.to(torch.float64).sum(dim=0)
        best_other = max(float(total[j]) for j in range(len(bank)) if j != k)
        own = float(total[k])
        # the truth's lead over the best other, (E_k − max_{j≠k} E_j) / |E_k|
        lead_truth = (own - best_other) / abs(own) if own != 0 else (math.inf if own > best_other else math.nan)
        tracks.append(LevelTrack(activity=n, clip=label, heading=float(h), named=bank.names[main], lead=float(lead),
                                 lead_of_truth=float(lead_truth), frames=int(poses.shape[0])))
    levels = []
    for n in bank.names:
        right = [t.lead for t in tracks if t.activity == n and t.right and math.isfinite(t.lead)]
        levels.append(min(right) if right else 0.0)
    return UsualLevels(names=tuple(bank.names), levels=tuple(levels), tracks=tuple(tracks), settings=settings)
