"""Tracking with a bank of activities: which activity is seen on each frame, and the track in its base space.

Every activity of a :class:`~motionbase.bank.MotionBank` is tracked by its own
:class:`~motionbase.track.tracker.Tracker` (its own base space, prior, AR(2) dynamics and share of
the particles), all against the same observations. The activity is a hidden Markov chain over the
frames: it stays with probability ``1 − s`` per frame and moves to each other activity with
``s / (K − 1)``, ``s = 1 − exp(−switch_rate / fps)``; frame t's evidence for activity k is its
estimate's matching cost, ``log p(O_t | k) = −C_k,t / λ_a`` (eq. 3's cost, the same query for every
activity). The forward pass gives the online probability of each activity, forward–backward the
offline one (:func:`activity_posterior`).

This is a bank of filters run side by side, not yet the interacting multiple-model filter in
which particles carry the activity and move between base spaces: an activity's track does not take
its pose from another's when the activity changes (it follows on its own, re-initialising when it is
lost), and the cost is one tracker per activity (each with ``N / K`` particles by default).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.track.tracker import Tracker, TrackerSettings, TrackResult

__all__ = ["BankSettings", "BankResult", "BankTracker", "activity_posterior", "activity_segments"]


@dataclass(frozen=True)
class BankSettings:
    """How a bank decides which activity it sees.

    Attributes:
        switch_rate: expected changes of activity per second (the chain's prior; 0 never switches).
        temperature: λ_a of ``log p(O_t | k) = −C_k,t / λ_a`` (cost units).
        split_particles: give each activity ``N / K`` of the tracker's N particles (at least
            ``min_particles``), so that a bank costs about what one model does; otherwise N each.
        min_particles: the fewest particles an activity gets when they are split.
    """

    switch_rate: float = 0.2
    temperature: float = 1.0
    split_particles: bool = True
    min_particles: int = 32

    def __post_init__(self) -> None:
        r, lam = self.switch_rate, self.temperature
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r < 0:
            raise ConfigError(f"switch_rate must be a finite number >= 0, got {r!r}")
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam <= 0:
            raise ConfigError(f"temperature must be a finite number > 0, got {lam!r}")
        if isinstance(self.min_particles, bool) or not isinstance(self.min_particles, int) or self.min_particles < 1:
            raise ConfigError(f"min_particles must be an int >= 1, got {self.min_particles!r}")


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
    stay = math.log1p(-switch) if switch < 1 else -math.inf
    move = math.log(switch / (K - 1)) if switch > 0 else -math.inf
    # log A_jk: stay on the diagonal, move elsewhere
    logA = torch.full((K, K), move, dtype=torch.float64)
    logA.fill_diagonal_(stay)
    alpha = torch.empty(T, K, dtype=torch.float64)
    prev = torch.full((K,), -math.log(K), dtype=torch.float64)
    for t in range(T):
        # α_t(k) ∝ p(O_t | k) Σ_j α_{t−1}(j) A_jk   (the first frame: the uniform start, no transition)
        pred = prev if t == 0 else torch.logsumexp(prev[:, None] + logA, dim=0)
        a = pred + e[t]
        prev = a - torch.logsumexp(a, dim=0)
        alpha[t] = prev
    beta = torch.zeros(T, K, dtype=torch.float64)
    for t in range(T - 2, -1, -1):
        # β_t(j) = Σ_k A_jk p(O_{t+1} | k) β_{t+1}(k)
        b = torch.logsumexp(logA + (e[t + 1] + beta[t + 1])[None, :], dim=1)
        beta[t] = b - torch.logsumexp(b, dim=0)
    post = alpha + beta
    post = post - torch.logsumexp(post, dim=1, keepdim=True)
    return alpha.exp(), post.exp()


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
        log_evidence: (T, K) ``−C_k,t / λ_a`` (0 where a frame had no cost).
        filtered: (T, K) online probability of each activity (the forward pass).
        prob: (T, K) offline probability (forward–backward).
        activity: (T,) index of the most probable activity per frame (of ``prob``).
        seconds: wall-clock time of all the activities' tracking loops.
        fps: the input's frame rate.
    """

    names: tuple[str, ...]
    results: tuple[TrackResult, ...]
    log_evidence: torch.Tensor
    filtered: torch.Tensor
    prob: torch.Tensor
    activity: torch.Tensor
    seconds: float
    fps: float

    @property
    def n_frames(self) -> int:
        return int(self.prob.shape[0])

    @property
    def main(self) -> int:
        """Index of the activity most probable over the whole sequence (the highest mean of ``prob``)."""
        return int(self.prob.mean(dim=0).argmax())

    @property
    def main_name(self) -> str:
        return self.names[self.main]

    def activity_names(self) -> list[str]:
        """(T,) the most probable activity's name per frame."""
        return [self.names[int(k)] for k in self.activity]

    def segments(self) -> list[dict]:
        """The runs of one activity (:func:`activity_segments`)."""
        return activity_segments(self.activity.tolist(), self.names, self.fps)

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
        fps: the input's frame rate (default: the first activity's model rate).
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
        self.trackers = [Tracker(m, per, fps) for _, m in self.bank]
        self.fps = self.trackers[0].fps

    @property
    def names(self) -> tuple[str, ...]:
        return self.bank.names

    @property
    def switch_probability(self) -> float:
        """s, the probability per frame of leaving the current activity."""
        return 1.0 - math.exp(-self.bank_settings.switch_rate / self.fps)

    def track(self, masks, generator: torch.Generator | None = None, progress: bool = False,
              camera=None) -> BankResult:
        """Track ``masks`` (T, H, W) with every activity and weigh them (module docstring).

        The activities' trackers draw from generators seeded from ``generator`` in turn, so a bank of
        one tracks exactly as its model's :class:`Tracker` with the same generator.
        """
        g = generator if generator is not None else torch.Generator().manual_seed(0)
        K = len(self.trackers)
        gens = [g] if K == 1 else [torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=g)))
                                   for _ in range(K)]
        results = tuple(tr.track(masks, gk, progress=progress, camera=camera) for tr, gk in zip(self.trackers, gens))
        return self.weigh(results)

    def weigh(self, results: Sequence[TrackResult]) -> BankResult:
        """The activity probabilities of the activities' tracks of one sequence (one per activity)."""
        if len(results) != len(self.trackers):
            raise ConfigError(f"need one track per activity ({len(self.trackers)}), got {len(results)}")
        costs = torch.stack([r.cost.to(torch.float64) for r in results], dim=1)  # (T, K)
        # log p(O_t | k) = −C_k,t / λ_a; a frame where an activity has no cost tells nothing
        usable = torch.isfinite(costs).all(dim=1, keepdim=True)
        log_e = torch.where(usable, -costs / self.bank_settings.temperature, torch.zeros_like(costs))
        filtered, prob = activity_posterior(log_e, self.switch_probability)
        return BankResult(names=self.names, results=tuple(results), log_evidence=log_e, filtered=filtered,
                          prob=prob, activity=prob.argmax(dim=1), seconds=float(sum(r.seconds for r in results)),
                          fps=self.fps)

    def result_for(self, res: BankResult, name: Optional[str] = None) -> TrackResult:
        """One activity's track (default: the most probable over the sequence)."""
        k = res.main if name is None else self.names.index(name)
        return res.results[k]
