"""Tracking with a bank of activities: which activity is seen on each frame, and the track in its base space.

Every activity of a :class:`~motionbase.bank.MotionBank` is tracked by its own
:class:`~motionbase.track.tracker.Tracker` (its own base space, prior, AR(2) dynamics and share of
the particles), all against the same observations. The activity is a hidden Markov chain over the
frames: it stays with probability ``1 − s`` per frame and moves to each other activity with
``s / (K − 1)``, ``s = 1 − exp(−switch_rate / fps)``; frame t's evidence for activity k is its
estimate's matching cost, ``log p(O_t | k) = −C_k,t / λ_a`` (eq. 3's cost, the same query for every
activity). The forward pass gives the online probability of each activity, forward–backward the
offline one (:func:`activity_posterior`).

A person who travels through the scene says more: walkers go at about 1.1 m/s, runners at 2.8, a
boxer shuffles about on the spot, and the silhouettes' outline barely tells these apart from the
front. With ``speed_evidence`` (the default) each frame's evidence also weighs the person's ground
speed ``v_t`` (:func:`~motionbase.track.trajectory.travel_speed` of the activities' tracked root
paths over a centred window of ``speed_window`` seconds; the median over the activities) under each
activity's speed learnt from its training mocap (``m_k``, :attr:`LocomotionStats.speed`), log-normal
with spread ``σ_v``::

    log p(v_t | k) = −(log v_t − log m_k)² / (2 σ_v²) / W

counted once per window of ``W`` frames (every frame's speed reads the same window's path). A
frame slower than ``min_speed`` tells nothing (a camera that follows the person, a treadmill and a
boxer all look still), nor does one whose path was not measured, nor any frame under a
weak-perspective camera (its depth is the camera's, so only the sideways part of a walk would be
seen), nor a window of fewer than 5 frames (an input at 2.5 frames/s or less, with the 1 s
window): mocap rendered on the spot and a panning camera are weighed by the costs alone
(:func:`speed_log_evidence`), as long as their path stays below ``min_speed`` (a body the bank
cannot pose, e.g. bending, can read a false speed from its size). Where the user knows the camera
and the ground stand still (``still_camera``), a slow person tells too, against the activities that
travel: every measured frame weighs ``−(log(v_t + v₀) − log(m_k + v₀))² / (2 σ_v²) / W`` with
``v₀ = min_speed`` (a travelling speed then weighs a little less sharply). Blank frames, which have
no costs, still have the speed. The online probabilities then read half a window ahead; the
interacting step (below) weighs by the costs alone.

With ``interact`` the filters exchange particles after every frame as the chain expects the
activity to move (an interacting multiple-model particle filter): activity k's filter takes the
share ``A_jk μ_j / Σ_i A_ik μ_i`` of its particles from activity j's, their poses carried across base
spaces through the joint angles (``project_k(reconstruct_j(x))``), so an activity that becomes the
right one starts from the pose the others tracked. It is off by default: it was measured worse
than side by side at naming the activity, of whole clips and of where a walk turns into a run: the
improbable activities, fed the probable one's poses, fit nearly as well, which blurs the evidence
(docs/benchmarks/recognition.md, "Side by side or interacting"). Either way the
activities step in lockstep, one tracker each (``N / K`` particles by default), through
:func:`~motionbase.track.tracker.step_models`: every activity's particles, and then their
estimates, are outlined and matched in one batch of the contour, histogram and χ² kernels (the
activities share their tracker settings, so their contour settings), their filters predict
and update in one batch (each activity's AR(2) dynamics, noise and RLS state on its own rows), and
their bodies go through one batch of the forward kinematics (each row with its own skeleton's
bones), each activity's numbers equal to its tracker's own step bit for bit. What stays per
activity is what its own model defines: the base space that turns particles into poses, the body
geometry they are projected with, and the initialisations.

A bank searches about as often as one model. Each tracker would also run the initialisation as a
proposal every ``propose_every`` frames (``TrackerSettings``), K searches where one model runs one,
and these were most of a bank's extra cost. With ``share_proposals`` (the default) the bank runs one
proposal on every ``propose_every``-th frame and gives it to one activity by smooth weighted
round-robin on the activities' online probabilities by the costs (:func:`proposal_turn`): the
activity the bank believes in is searched about as often as one model's track, the others while
they are probable (an activity the chain has all but ruled out is not searched again until it
becomes probable; ``proposal_floor`` gives each a share whatever its probability). A lost track's
re-initialisation, and a track's return to the direction of travel, stay each activity's own.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.track.particle_filter import wrap_angle
from motionbase.track.tracker import ObservationWindow, Tracker, TrackerSettings, TrackResult, step_models
from motionbase.track.trajectory import (
    DEFAULT_MIN_SPEED,
    DEFAULT_TRAVEL_WINDOW,
    MIN_SPEED_WINDOW_FRAMES,
    speed_window_frames,
    travel_speed,
)

__all__ = ["BankSettings", "BankResult", "BankTracker", "UNKNOWN", "activity_posterior", "activity_segments",
           "proposal_turn", "relative_lead", "speed_log_evidence"]


@dataclass(frozen=True)
class BankSettings:
    """How a bank decides which activity it sees.

    Attributes:
        switch_rate: expected changes of activity per second (the chain's prior; 0 never switches).
        temperature: λ_a of ``log p(O_t | k) = −C_k,t / λ_a`` (cost units).
        split_particles: give each activity ``N / K`` of the tracker's N particles (at least
            ``min_particles``), so that a bank costs about what one model does; otherwise N each.
        min_particles: the fewest particles an activity gets when they are split.
        share_proposals: the bank runs one proposal (``TrackerSettings.propose_every``) on every
            frame ``t`` that is a multiple of ``propose_every`` (one model counts from its last
            initialisation), and gives it to an activity by its weight (:func:`proposal_turn`), so
            that a bank searches about as often as one model; otherwise every activity proposes on
            its own schedule (K times the searches).
        proposal_floor: ε, the part of the shared proposals spread evenly over the activities: an
            activity's weight is ``(1 − ε) μ_k + ε / K`` of its online probability μ_k by the costs
            so far, so each proposes on about ε / K or more of the proposal frames (over a run)
            however improbable it is; read only with ``share_proposals``. At 0 (the default) an
            activity the chain has all but ruled out is not searched again until it becomes
            probable; a positive floor was measured worse: searching the improbable activities
            made them fit better, and the bank named the wrong one at the end of a walk-to-run
            clip (docs/benchmarks/recognition.md, "One model's proposals, shared by the activities").
        interact: after every frame, move particles between the activities' filters as the chain
            expects them to move (the interacting multiple-model step, module docstring), their poses
            carried across base spaces through the joint angles.
        speed_evidence: weigh the person's speed of travel too (module docstring); used when every
            activity's model has locomotion statistics.
        speed_sigma: σ_v, the spread of log speed about an activity's own: between people (a walk
            at 0.8–1.5 m/s) and of a path measured from the body's size (about 10 %).
        speed_window: seconds of path each frame's speed is fitted over (W = its frames).
        min_speed: m/s below which a frame's speed tells nothing (and, with ``still_camera``, ``v₀``).
        still_camera: the camera stands still and so does the ground under the person (no camera
            that follows, no treadmill, no clip rendered on the spot): a slow person is evidence
            too, against the activities that travel, and a fast one weighs a little less sharply
            (every speed is taken as ``v + v₀``, :func:`speed_log_evidence`). Needs
            ``speed_evidence``. Off by default: where the camera or the ground moves with the
            person, a walker measures 0 m/s.
    """

    switch_rate: float = 0.2
    temperature: float = 1.0
    split_particles: bool = True
    min_particles: int = 32
    share_proposals: bool = True
    proposal_floor: float = 0.0
    interact: bool = False
    speed_evidence: bool = True
    speed_sigma: float = 0.3
    speed_window: float = DEFAULT_TRAVEL_WINDOW
    min_speed: float = DEFAULT_MIN_SPEED
    still_camera: bool = False

    def __post_init__(self) -> None:
        r, lam = self.switch_rate, self.temperature
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r < 0:
            raise ConfigError(f"switch_rate must be a finite number >= 0, got {r!r}")
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam <= 0:
            raise ConfigError(f"temperature must be a finite number > 0, got {lam!r}")
        eps = self.proposal_floor
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not 0 <= eps <= 1:
            raise ConfigError(f"proposal_floor must be a number in [0, 1], got {eps!r}")
        if isinstance(self.min_particles, bool) or not isinstance(self.min_particles, int) or self.min_particles < 1:
            raise ConfigError(f"min_particles must be an int >= 1, got {self.min_particles!r}")
        for name in ("split_particles", "share_proposals", "interact", "speed_evidence", "still_camera"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be True or False, got {getattr(self, name)!r}")
        for name, lo_open in (("speed_sigma", True), ("speed_window", True), ("min_speed", False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 \
                    or (lo_open and v == 0):
                raise ConfigError(f"{name} must be a finite number {'>' if lo_open else '>='} 0, got {v!r}")
        if self.still_camera and self.min_speed == 0:
            raise ConfigError("still_camera weighs every speed against min_speed as its v₀: min_speed must be > 0")
        if self.still_camera and not self.speed_evidence:
            raise ConfigError("still_camera weighs the speed of travel: it needs speed_evidence")


#: The slowest an activity's own speed is taken to be (m/s): log m_k stays finite for one learnt standing still.
MIN_ACTIVITY_SPEED = 0.05


def speed_log_evidence(speed: torch.Tensor, activity_speed: torch.Tensor, sigma: float, min_speed: float,
                       frames_per_window: float, still: bool = False) -> torch.Tensor:
    """log p(v_t | k) of the person's speed under each activity's (module docstring), 0 where it tells nothing.

    ``log p(v_t | k) = −(log v_t − log m_k)² / (2 σ²) / W`` on frames with a finite speed of at least
    ``min_speed``; the terms common to every activity (``−log v_t − log σ − ½ log 2π``) are left
    out, as they cancel in the activities' probabilities. ``m_k`` is held at
    :data:`MIN_ACTIVITY_SPEED` or above. ``still`` (a still camera over still ground,
    :attr:`BankSettings.still_camera`): every frame with a finite speed weighs
    ``−(log(v_t + v₀) − log(m_k + v₀))² / (2 σ²) / W`` with ``v₀ = min_speed``, so a person on
    the spot is evidence against an activity that travels (and the log stays finite at 0).

    Shapes:
        speed: (T,) m/s (NaN: not measured), activity_speed: (K,) m/s → (T, K) float64.

    Raises:
        ShapeError: not a (T,) speed and a (K,) set of activity speeds. ConfigError: sigma or W not
            > 0, or min_speed not >= 0.
    """
    if speed.ndim != 1 or activity_speed.ndim != 1:
        raise ShapeError(f"speed must have shape (T,) and activity_speed (K,), got {tuple(speed.shape)} and "
                         f"{tuple(activity_speed.shape)}")
    for name, v in (("sigma", sigma), ("frames_per_window", frames_per_window)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ConfigError(f"{name} must be a positive finite number, got {v!r}")
    if isinstance(min_speed, bool) or not isinstance(min_speed, (int, float)) or not 0 <= min_speed < math.inf:
        raise ConfigError(f"min_speed must be a finite number >= 0, got {min_speed!r}")
    if not isinstance(still, bool):
        raise ConfigError(f"still must be True or False, got {still!r}")
    if still and not min_speed > 0:
        raise ConfigError(f"a still camera's speed evidence needs min_speed > 0 (its v₀), got {min_speed!r}")
    v = speed.to(torch.float64)
    m = activity_speed.to(torch.float64).clamp_min(MIN_ACTIVITY_SPEED)
    if still:
        usable = torch.isfinite(v)[:, None]
        # z = (log(v + v₀) − log(m_k + v₀)) / σ,  v₀ = min_speed
        z = (torch.log(torch.nan_to_num(v).clamp_min(0.0) + min_speed)[:, None]
             - torch.log(m + min_speed)[None, :]) / sigma
    else:
        usable = (torch.isfinite(v) & (v >= min_speed) & (v > 0))[:, None]
        # z = (log v − log m_k) / σ
        z = (torch.log(v.clamp_min(1e-300))[:, None] - torch.log(m)[None, :]) / sigma
    # log p(v | k) = −z² / 2 / W
    return torch.where(usable, -0.5 * z * z / frames_per_window, torch.zeros_like(z))


def log_transitions(K: int, switch: float) -> torch.Tensor:
    """log A (K, K) of the activity chain: ``log(1 − s)`` on the diagonal, ``log(s / (K − 1))`` elsewhere."""
    stay = math.log1p(-switch) if switch < 1 else -math.inf
    move = math.log(switch / (K - 1)) if switch > 0 and K > 1 else -math.inf
    logA = torch.full((K, K), move, dtype=torch.float64)
    return logA.fill_diagonal_(stay)


def forward_step(prev: Optional[torch.Tensor], log_evidence: torch.Tensor, logA: torch.Tensor) -> torch.Tensor:
    """One step of the forward pass: log α_t (K,) from log α_{t−1} (``None`` before the first frame:
    the uniform start, no transition) and the frame's log-evidence (K,)."""
    K = logA.shape[0]
    # α_t(k) ∝ p(O_t | k) Σ_j α_{t−1}(j) A_jk
    pred = torch.full((K,), -math.log(K), dtype=torch.float64) if prev is None \
        else torch.logsumexp(prev[:, None] + logA, dim=0)
    a = pred + log_evidence.to(torch.float64)
    return a - torch.logsumexp(a, dim=0)


def activity_posterior(log_evidence: torch.Tensor, switch: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward (filtered) and forward–backward (smoothed) probabilities of a K-state chain.

    The chain stays with probability ``1 − switch`` and moves to each other state with
    ``switch / (K − 1)``; it starts uniform.

    Shapes:
        log_evidence: (T, K) log p(O_t | k) (0 on a frame without evidence) → filtered (T, K),
        smoothed (T, K), each row summing to 1.
    """
    if log_evidence.ndim != 2:
        raise ShapeError(f"log_evidence must have shape (T, K), got {tuple(log_evidence.shape)}")
    T, K = log_evidence.shape
    e = log_evidence.to(torch.float64)
    if K == 1:
        ones = torch.ones(T, 1, dtype=torch.float64)
        return ones, ones.clone()
    logA = log_transitions(K, switch)
    alpha = torch.empty(T, K, dtype=torch.float64)
    prev = None
    for t in range(T):
        prev = forward_step(prev, e[t], logA)
        alpha[t] = prev
    beta = torch.zeros(T, K, dtype=torch.float64)
    for t in range(T - 2, -1, -1):
        # β_t(j) = Σ_k A_jk p(O_{t+1} | k) β_{t+1}(k)
        b = torch.logsumexp(logA + (e[t + 1] + beta[t + 1])[None, :], dim=1)
        beta[t] = b - torch.logsumexp(b, dim=0)
    post = alpha + beta
    post = post - torch.logsumexp(post, dim=1, keepdim=True)
    return alpha.exp(), post.exp()


def proposal_turn(credit: torch.Tensor, prob: torch.Tensor) -> tuple[int, torch.Tensor]:
    """Which activity proposes at a bank's proposal frame (``BankSettings.share_proposals``), by
    smooth weighted round-robin on the activities' probabilities: every activity's credit grows by
    its probability, the one with the most credit (the first of a tie) proposes and gives up their
    sum. Over many frames each activity proposes in proportion to its probability, interleaved;
    equal probabilities take turns.

    Raises:
        ShapeError: ``credit`` and ``prob`` not tensors of one shape (K,), K ≥ 1.

    Shapes:
        credit: (K,) (zeros before the first), prob: (K,) → (k, the credit after (K,)).
    """
    if not (isinstance(credit, torch.Tensor) and isinstance(prob, torch.Tensor)) or credit.ndim != 1 \
            or prob.shape != credit.shape or credit.numel() == 0:
        shapes = [tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__ for x in (credit, prob)]
        raise ShapeError(f"credit and prob must both have shape (K,), got {shapes[0]} and {shapes[1]}")
    # c_j ← c_j + μ_j;  k = argmax_j c_j;  c_k ← c_k − Σ_j μ_j
    c = credit + prob
    k = int(c.argmax())
    c[k] -= prob.sum()
    return k, c


#: :attr:`BankResult.verdict` of a sequence that shows none of the bank's activities.
UNKNOWN = "unknown"


def relative_lead(log_evidence: torch.Tensor) -> tuple[int, int, float]:
    """The activity of highest total log-evidence, the runner-up, and the first's relative lead.

    With ``E_k = Σ_t log p(O_t | k)``: ``main = argmax_k E_k`` (the first of a tie, as
    :attr:`BankResult.main`), ``second = argmax_{k ≠ main} E_k`` and
    ``lead = (E_main − E_second) / |E_main|``, the share of the named activity's own evidence by
    which it beats the best other. Relative, not absolute: every activity's cost rises together on
    a noisier silhouette (a real mask against a rendered one), their ratio much less. A bank of one
    has no runner-up (``second = −1``, ``lead = inf``); ``E_main = 0`` gives ``inf`` when the
    runner-up is below it and NaN when both are 0 (no evidence).

    Shapes:
        log_evidence: (T, K) → (int, int, float).

    Raises:
        ShapeError: not a (T, K) tensor with K ≥ 1.
    """
    if not isinstance(log_evidence, torch.Tensor) or log_evidence.ndim != 2 or log_evidence.shape[1] < 1:
        shape = tuple(log_evidence.shape) if isinstance(log_evidence, torch.Tensor) else type(log_evidence).__name__
        raise ShapeError(f"log_evidence must have shape (T, K) with K >= 1, got {shape}")
    total = log_evidence.to(torch.float64).sum(dim=0)
    main = int(total.argmax())
    if total.numel() == 1:
        return main, -1, math.inf
    others = total.clone()
    others[main] = -math.inf
    second = int(others.argmax())
    # lead = (E_main − E_second) / |E_main|
    diff, scale = float(total[main] - total[second]), abs(float(total[main]))
    if scale == 0:
        return main, second, math.inf if diff > 0 else math.nan
    return main, second, diff / scale


def activity_segments(activity: Sequence[int], names: Sequence[str], fps: float) -> list[dict]:
    """Runs of one activity: ``[{"start": frame, "end": frame (exclusive), "activity": name,
    "seconds": …}]`` in order."""
    out: list[dict] = []
    for t, k in enumerate(activity):
        if out and out[-1]["activity"] == names[k] and out[-1]["end"] == t:
            out[-1]["end"] = t + 1
        else:
            out.append({"start": t, "end": t + 1, "activity": names[k]})
    for s in out:
        s["seconds"] = round((s["end"] - s["start"]) / fps, 4)
    return out


@dataclass(frozen=True)
class BankResult:
    """What a bank found on a sequence.

    Attributes:
        names: the activities, in the bank's order (K).
        results: each activity's own track (its :class:`TrackResult`, in its base space).
        log_evidence: (T, K) ``−C_k,t / λ_a`` (0 where a frame had no cost), plus the speed's
            ``log p(v_t | k)`` where it was weighed.
        filtered: (T, K) online probability of each activity (the forward pass; with the speed
            weighed, each frame's speed reads half a window ahead).
        prob: (T, K) offline probability (forward–backward).
        activity: (T,) index of the most probable activity per frame (of ``prob``).
        seconds: wall-clock time of all the activities' tracking loops.
        fps: the input's frame rate.
        moved: particles moved between activities by the interacting step, over the sequence.
        proposers: with ``share_proposals``, the activity given each proposal frame's proposal, as
            ``(frame, index)`` pairs (it ran if that activity's track was tracked there, not lost,
            and not sent back to the direction of travel's headings instead).
        speed: (T,) the person's ground speed, m/s (NaN where not measured), when the speed was weighed.
        speed_log_evidence: (T, K) its ``log p(v_t | k)`` (:func:`speed_log_evidence`), then.
        levels: each activity's usual level (:attr:`~motionbase.bank.MotionBank.levels`), K, or
            None where the bank has none (then :attr:`verdict` always names an activity).
    """

    names: tuple[str, ...]
    results: tuple[TrackResult, ...]
    log_evidence: torch.Tensor
    filtered: torch.Tensor
    prob: torch.Tensor
    activity: torch.Tensor
    seconds: float
    fps: float
    moved: int = 0
    proposers: tuple = ()
    speed: Optional[torch.Tensor] = None
    speed_log_evidence: Optional[torch.Tensor] = None
    levels: Optional[tuple[float, ...]] = None

    @property
    def n_frames(self) -> int:
        return int(self.prob.shape[0])

    @property
    def main(self) -> int:
        """Index of the activity the whole sequence shows: the highest total log-evidence
        ``Σ_t log p(O_t | k)`` (the costs', and the speed's where it was weighed), the sequence's
        likelihood with activity k held throughout (equal priors; the first of a tie).

        The per-frame probabilities (``prob``) let the activity change; where two activities fit
        about equally well and the evidence swings between them, the mean of ``prob`` follows
        whichever wins the longer runs, while the total counts every frame's evidence once; it was
        measured to name the activity right at least as often as the mean (docs/benchmarks/recognition.md,
        "The sequence's activity"). On a sequence without evidence (:attr:`recognised` False) it
        is 0."""
        return int(self.log_evidence.sum(dim=0).argmax())

    @property
    def main_name(self) -> str:
        """The name of :attr:`main`: the closest activity, also where :attr:`verdict` says none fits."""
        return self.names[self.main]

    @property
    def lead(self) -> float:
        """The main activity's relative lead over the runner-up (:func:`relative_lead`)."""
        return relative_lead(self.log_evidence)[2]

    @property
    def runner_up(self) -> Optional[str]:
        """The activity of the second highest total log-evidence (None in a bank of one)."""
        k = relative_lead(self.log_evidence)[1]
        return None if k < 0 else self.names[k]

    @property
    def level(self) -> Optional[float]:
        """The main activity's usual level (None without levels)."""
        return None if self.levels is None else self.levels[self.main]

    @property
    def unknown(self) -> bool:
        """Whether the sequence shows none of the bank's activities: it was weighed
        (:attr:`recognised`), the bank has levels, and the main activity leads the runner-up by
        less than its usual level (``lead < level``). The levels are the lowest leads at which each
        activity was named right on its own unseen motion (:func:`motionbase.track.open_set.calibrate_levels`),
        so an activity named with a smaller lead than it ever needed is read as a motion the bank
        does not hold; :attr:`main_name` stays the closest."""
        if self.levels is None or not self.recognised:
            return False
        lead = self.lead
        return not (lead >= self.levels[self.main])  # a NaN lead (no evidence) counts as unknown

    @property
    def verdict(self) -> str:
        """:data:`UNKNOWN` where :attr:`unknown`, else :attr:`main_name`."""
        return UNKNOWN if self.unknown else self.main_name

    def activity_names(self) -> list[str]:
        """(T,) the most probable activity's name per frame."""
        return [self.names[int(k)] for k in self.activity]

    def segments(self) -> list[dict]:
        """The runs of one activity (:func:`activity_segments`)."""
        return activity_segments(self.activity.tolist(), self.names, self.fps)

    @property
    def median_speed(self) -> Optional[float]:
        """The person's median measured speed over the sequence (m/s); None when the speed was not
        weighed or never measured."""
        if self.speed is None:
            return None
        ok = self.speed[torch.isfinite(self.speed)]
        return float(ok.median()) if ok.numel() else None

    @property
    def evidence_frames(self) -> int:
        """Frames on which every activity's track had a cost (the person was seen and matched by each)."""
        if not self.results:
            return 0
        return int(torch.isfinite(torch.stack([r.cost for r in self.results], dim=1)).all(dim=1).sum())

    @property
    def recognised(self) -> bool:
        """Whether the activities' costs were weighed on any frame (:attr:`evidence_frames` > 0: the
        speed of travel is measured from the same tracks). Without one (no frame showed the person)
        :attr:`main` and :attr:`activity` are the bank's first activity by default, not a reading
        of the input."""
        return self.evidence_frames > 0

    @property
    def speed_frames(self) -> int:
        """Frames on which the speed was weighed (it told something)."""
        if self.speed_log_evidence is None:
            return 0
        return int((self.speed_log_evidence != 0).any(dim=1).sum())

    def mean_costs(self) -> dict[str, float]:
        """Each activity's mean matching cost over the frames it has one."""
        out = {}
        for n, r in zip(self.names, self.results):
            c = r.cost[torch.isfinite(r.cost)]
            out[n] = float(c.mean()) if c.numel() else float("nan")
        return out


class BankTracker:
    """Track a sequence with every activity of a bank and tell which one it shows (module docstring).

    Args:
        bank: a :class:`~motionbase.bank.MotionBank` (or a single model: a bank of one).
        settings: the trackers' settings (``filter.n_particles`` is the bank's total when
            ``bank_settings.split_particles``).
        bank_settings: the activity chain.
        fps: the input's frame rate (default: the first activity's model rate); each activity's
            dynamics are refit for it (a model that cannot retime its dynamics keeps its own rate).

    Raises:
        ConfigError: a ``switch_rate`` above ``fps · ln K`` (K activities), where the chain's prior
            would rather change activity on every frame than keep it.
    """

    def __init__(self, bank, settings: TrackerSettings = TrackerSettings(),
                 bank_settings: BankSettings = BankSettings(), fps: float | None = None):
        from motionbase.bank import as_bank

        self.bank = as_bank(bank)
        self.settings = settings
        self.bank_settings = bank_settings
        K = len(self.bank)
        n = settings.filter.n_particles
        if bank_settings.split_particles and K > 1:
            n = max(bank_settings.min_particles, n // K)
        per = replace(settings, filter=replace(settings.filter, n_particles=n))
        rate = float(self.bank.models[0].fps if fps is None else fps)

        def dynamics_rate(m) -> float:
            # a model that keeps no training motion to refit its dynamics tracks at its own rate
            return rate if abs(rate - m.fps) <= 1e-9 * m.fps or m.can_retime else m.fps

        top = rate * math.log(K) if K > 1 else math.inf
        if bank_settings.switch_rate > top:
            # s = 1 − exp(−r / fps) ≤ (K − 1) / K ⇔ r ≤ fps · ln K: staying at least as likely as each move
            raise ConfigError(f"switch_rate {bank_settings.switch_rate:g} per second is above {top:.3g}, fps · ln K at "
                              f"{rate:g} fps with {K} activities: the chain would rather change activity on every "
                              "frame than keep it")
        self.trackers = [Tracker(m, per, rate, dynamics_rate(m)) for _, m in self.bank]
        self.fps = rate
        #: indices of the activities whose dynamics run at their model's own rate, not the input's
        #: (a model at another rate that keeps no training motion to refit them)
        self.unretimed: tuple[int, ...] = tuple(k for k, (_, m) in enumerate(self.bank)
                                                if abs(dynamics_rate(m) - rate) > 1e-9 * rate)

    @property
    def names(self) -> tuple[str, ...]:
        return self.bank.names

    @property
    def uses_speed(self) -> bool:
        """Whether the speed of travel is weighed: the setting, for a bank of several activities
        whose models all have locomotion statistics (their own speed), at a frame rate that puts at
        least :data:`MIN_SPEED_WINDOW_FRAMES` frames in the speed's window."""
        return (self.bank_settings.speed_evidence and len(self.trackers) > 1
                and all(m.locomotion is not None for m in self.bank.models)
                and speed_window_frames(self.bank_settings.speed_window, self.fps) >= MIN_SPEED_WINDOW_FRAMES)

    @property
    def switch_probability(self) -> float:
        """s, the probability per frame of leaving the current activity."""
        return 1.0 - math.exp(-self.bank_settings.switch_rate / self.fps)

    def track(self, masks, generator: torch.Generator | None = None, progress: bool = False,
              camera=None) -> BankResult:
        """Track ``masks`` (T, H, W) with every activity, frame by frame, and weigh them (module docstring).

        Each frame is observed once for all activities; each activity's tracker steps on it with its
        own generator (seeded from ``generator`` in turn; a bank of one uses ``generator`` itself and
        tracks exactly as its model's :class:`Tracker`), then the chain's forward step weighs them and,
        with ``interact``, particles move between them (:meth:`interact`). With ``share_proposals``,
        on every ``propose_every``-th frame one activity proposes (:meth:`proposals_at`), the others not.
        """
        from tqdm.auto import tqdm

        from motionbase.render.camera import ImageCamera

        g = generator if generator is not None else torch.Generator().manual_seed(0)
        trs = self.trackers
        K = len(trs)
        gens = [g] if K == 1 else [torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=g)))
                                   for _ in range(K)]
        mix_gen = torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=g))) if K > 1 else None
        window = ObservationWindow(trs[0].observe, masks, trs[0].travel_frames)  # one observation for all
        states = [tr.initial_state() for tr in trs]
        frames: list[list] = [[] for _ in trs]
        log_mu, credit = None, torch.zeros(K, dtype=torch.float64)
        moved, proposers = 0, []
        interacting = self.bank_settings.interact and K > 1 and self.switch_probability > 0
        t0 = time.perf_counter()
        for t in tqdm(range(len(masks)), desc="track (bank)", unit="frame", disable=not progress, leave=False):
            obs = window.at(t)
            if camera is None:
                camera = ImageCamera.for_input(obs.image_size)
            proposals, credit = self.proposals_at(t, log_mu, credit)
            if proposals is not None and True in proposals:
                proposers.append((t, proposals.index(True)))
            for k, (state, fr) in enumerate(step_models(trs, states, obs, gens, camera, window.ahead(t),
                                                        proposals=proposals)):
                states[k] = state
                frames[k].append(fr)
            window.release(t)
            if interacting or proposals is not None:  # the activities' online probabilities after this frame
                log_mu = self.online_step(log_mu, [f[-1].cost for f in frames])
            if interacting:  # decide what moves
                states, n = self.interact(states, log_mu.exp(), mix_gen)
                moved += n
        seconds = time.perf_counter() - t0
        results = tuple(tr.result(fr, st, seconds / K, camera) for tr, fr, st in zip(trs, frames, states))
        return replace(self.weigh(results), moved=moved, proposers=tuple(proposers))

    @property
    def shares_proposals(self) -> bool:
        """Whether the activities share one model's proposals (``share_proposals``, several
        activities, ``propose_every`` > 0)."""
        return self.bank_settings.share_proposals and len(self.trackers) > 1 and self.settings.propose_every > 0

    def proposals_at(self, t: int, log_mu: Optional[torch.Tensor], credit: torch.Tensor
                     ) -> tuple[Optional[list], torch.Tensor]:
        """Each activity's ``propose`` on frame ``t`` (:meth:`Tracker.step`) and the turn's credit
        after it: ``None`` (each its own schedule) unless :attr:`shares_proposals`; then all
        ``False`` but, on every ``propose_every``-th frame after the first, the one
        :func:`proposal_turn` gives the proposal by the weights ``(1 − ε) μ + ε / K`` of the online
        probabilities ``μ = exp(log_mu)`` (K,) after frame t − 1 (equal before any), ε the
        ``proposal_floor``. The turn is spent if that activity's track does not propose there
        (:meth:`Tracker.step`'s ``propose``)."""
        if not self.shares_proposals:
            return None, credit
        K = len(self.trackers)
        out = [False] * K
        if t > 0 and t % self.settings.propose_every == 0:
            eps = float(self.bank_settings.proposal_floor)
            mu = torch.full((K,), 1.0 / K, dtype=torch.float64) if log_mu is None else log_mu.exp()
            # w_k = (1 − ε) μ_k + ε / K
            k, credit = proposal_turn(credit, (1 - eps) * mu + eps / K)
            out[k] = True
        return out, credit

    def online_step(self, log_mu: Optional[torch.Tensor], costs: Sequence[float]) -> torch.Tensor:
        """The chain's forward step on one frame by its costs alone: log μ_t (K,) from log μ_{t−1}
        (``None`` before the first frame) and each activity's estimate cost on frame t (K floats;
        NaN where it has none)."""
        c = torch.tensor([float(v) for v in costs], dtype=torch.float64)
        return forward_step(log_mu, self.log_evidence(c), log_transitions(len(self.trackers), self.switch_probability))

    def log_evidence(self, costs: torch.Tensor) -> torch.Tensor:
        """log p(O_t | k) = −C_k,t / λ_a of the activities' costs on each frame; a frame where an
        activity has no cost tells nothing (0 for every activity).

        Shapes:
            costs: (..., K) → (..., K) float64.
        """
        c = costs.to(torch.float64)
        usable = torch.isfinite(c).all(dim=-1, keepdim=True)
        return torch.where(usable, -c / self.bank_settings.temperature, torch.zeros_like(c))

    def carry(self, x: torch.Tensor, source: int, target: int) -> torch.Tensor:
        """Base coordinates (..., p_source) of one activity as the other's (..., p_target), through
        the joint angles: ``project_target(reconstruct_source(x))`` (:meth:`carry_with_heading`'s
        coordinates, without the heading the target may split off).

        Shapes:
            x: (..., p_source) → (..., p_target).
        """
        return self.carry_with_heading(x, source, target)[0]

    def carry_with_heading(self, x: torch.Tensor, source: int, target: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Base coordinates of one activity as the other's, and the heading the target's state splits
        off the pose: the body ``reconstruct_source(x)`` at heading 0 is ``(project_target(·), Δh)``
        in the target's space, so a particle at heading ``h`` in the source is one at ``h + Δh`` in
        the target. ``Δh`` is the yaw a ``"raw"`` model keeps inside its root rotation, carried into
        a ``"canonical"`` one; 0 from a canonical model, and always 0 into a raw one.

        Shapes:
            x: (..., p_source) → (..., p_target) and Δh (...,) radians.
        """
        src, dst = self.bank.models[source], self.bank.models[target]
        with torch.no_grad():
            poses = src.base_to_amc(x.to(src.dtype))
            y, dh = dst.amc_to_base(poses)
            return y.to(x.dtype), dh.to(x.dtype)

    def _splits_yaw(self, source: int, target: int) -> bool:
        """Whether a pose carried from ``source`` into ``target`` gives up a yaw to the heading (a raw
        model's pose into a canonical model)."""
        return self.bank.models[source].state == "raw" and self.bank.models[target].state == "canonical"

    def interact(self, states: list, mu: torch.Tensor, generator: torch.Generator) -> tuple[list, int]:
        """The interacting step after a frame: activity k's filter takes, for each other activity j, the
        share ``A_jk μ_j / Σ_i A_ik μ_i`` of its particles from j's cloud (drawn by weight, x_{t−1} and
        x_{t−2} carried into k's base space, the heading kept, plus the yaw of x_{t−1} a raw model's
        pose gives up to a canonical one: :meth:`carry_with_heading`), in place of as many of its own
        (chosen at random); those get the mean weight ``1/N``. Activities that are not tracking (at
        a start, lost) neither give nor take. Returns the new states and how many particles moved.

        Shapes:
            mu: (K,) the activities' probabilities after this frame.
        """
        K = len(states)
        A = log_transitions(K, self.switch_probability).exp()
        ok = [st.filter is not None and not st.need_init for st in states]
        c = A.transpose(0, 1) @ mu  # c_k = Σ_j A_jk μ_j
        out, moved = list(states), 0
        for k in range(K):
            src = [j for j in range(K) if j != k and ok[j]]
            if not ok[k] or not src or not c[k] > 0:
                continue
            f = states[k].filter
            N = f.n_particles
            # μ_{j|k} = A_jk μ_j / c_k: the share of k's particles that comes from j
            share = torch.stack([A[j, k] * mu[j] for j in src]) / c[k]
            n_in = int(round(float(share.sum()) * N))
            if n_in == 0:
                continue
            which = torch.multinomial(share / share.sum(), n_in, replacement=True, generator=generator)
            slots = torch.randperm(N, generator=generator)[:n_in]
            x1, x2, hd, lw = f.x_prev.clone(), f.x_prev2.clone(), f.heading.clone(), f.log_weights.clone()
            for i, j in enumerate(src):
                rows = slots[which == i]
                if rows.numel() == 0:
                    continue
                fj = states[j].filter
                # drawn on the CPU generator (as every draw of the project), then moved to the particles
                pick = torch.multinomial(fj.log_weights[0].exp().cpu(), rows.numel(), replacement=True,
                                         generator=generator).to(fj.x_prev.device)
                rows = rows.to(x1.device)
                y1, dh = self.carry_with_heading(fj.x_prev[0, pick], j, k)
                x1[0, rows] = y1.to(x1)
                x2[0, rows] = self.carry(fj.x_prev2[0, pick], j, k).to(x2)
                # h_k = h_j + Δh (the yaw a raw model's pose holds, split off by a canonical one; else 0)
                hd[0, rows] = wrap_angle(fj.heading[0, pick] + dh.to(fj.heading)).to(hd) if self._splits_yaw(j, k) \
                    else fj.heading[0, pick].to(hd)
                lw[0, rows] = -math.log(N)
            lw = lw - torch.logsumexp(lw, dim=-1, keepdim=True)
            moved += n_in
            out[k] = replace(states[k], filter=replace(f, x_prev=x1, x_prev2=x2, heading=hd, log_weights=lw))
        return out, moved

    def weigh(self, results: Sequence[TrackResult]) -> BankResult:
        """The activity probabilities of the activities' tracks of one sequence (one per activity)."""
        if len(results) != len(self.trackers):
            raise ConfigError(f"need one track per activity ({len(self.trackers)}), got {len(results)}")
        log_e = self.log_evidence(torch.stack([r.cost for r in results], dim=1))  # (T, K)
        speed = speed_e = None
        if self.uses_speed:
            bs = self.bank_settings
            speed = self.person_speed(results)
            m = torch.tensor([mdl.locomotion.speed for mdl in self.bank.models], dtype=torch.float64)
            speed_e = speed_log_evidence(speed, m, bs.speed_sigma, bs.min_speed,
                                         speed_window_frames(bs.speed_window, self.fps), bs.still_camera)
            log_e = log_e + speed_e
        filtered, prob = activity_posterior(log_e, self.switch_probability)
        return BankResult(names=self.names, results=tuple(results), log_evidence=log_e, filtered=filtered,
                          prob=prob, activity=prob.argmax(dim=1), seconds=float(sum(r.seconds for r in results)),
                          fps=self.fps, speed=speed, speed_log_evidence=speed_e, levels=self.bank.levels)

    def person_speed(self, results: Sequence[TrackResult]) -> torch.Tensor:
        """The person's ground speed per frame (m/s): the median over the activities' tracks (the
        mean of the middle two for an even count) of
        :func:`~motionbase.track.trajectory.travel_speed` of their root paths (each placed with its
        own bodies), NaN where none was measured. A track without a path, or seen by a
        weak-perspective camera (no depth measured), has no speed.

        Shapes:
            returns (T,) float64.
        """
        T = results[0].n_frames if results else 0
        nan = torch.full((T,), float("nan"), dtype=torch.float64)

        def speed_of(r: TrackResult) -> torch.Tensor:
            if r.root is None or r.root_measured is None or (r.camera is not None and not r.camera.perspective):
                return nan
            return travel_speed(r.root, r.root_measured, self.fps, self.bank_settings.speed_window)

        rows = [speed_of(r) for r in results]
        return torch.nanquantile(torch.stack(rows), 0.5, dim=0) if rows and T > 0 else nan

    def result_for(self, res: BankResult, name: Optional[str] = None) -> TrackResult:
        """One activity's track (default: the one the sequence shows, :attr:`BankResult.main`).

        Raises:
            ActivityError: no activity ``name`` in the bank.
        """
        k = res.main if name is None else self.bank.index(name)
        return res.results[k]
