"""Particle filter in the base space with AR(2) prediction and online RLS correction (paper Sec. 5.2).

    p(x_t | O) ∝ p(O_t | x_t) p(x_t | x_{t−1}, x_{t−2})                     (paper eq. 5)
    x_t = M1 x_{t−1} + M2 x_{t−2} + v_t,  v_t ~ N(0, s² Q)                   (paper eq. 6)

A particle is a heading ``h`` (radians, yaw about world Y; a random walk) and base-space
coordinates ``x ∈ R^p``. ``B`` sequences of ``N`` particles are filtered at once; every sequence
has its own AR(2) matrices ``M = [M1 M2]`` (B, p, 2p), which recursive least squares corrects on
the filter's own estimates after every frame ("these parameters are corrected in the process of
pose recovering according to the estimated outcomes"). The filter knows nothing about images: the
caller supplies the log-likelihood ``log p(O_t | x, h)`` of the particles as a callable (and owns
any temperature on it).

Weights stay in log space. A sequence is resampled (with the scheme named by
:attr:`FilterSettings.resampler`) only when its effective sample size falls below
``ess_threshold · N``; the other sequences keep their particles and weights.

Randomness and reproducibility. Every random draw comes from the ``generator`` argument, either
one ``torch.Generator`` for the whole batch (one block per draw: fully vectorised) or a sequence of
``B`` generators, one per sequence. Per frame a sequence consumes, in this order: ``randn(N, p)``
(process noise), ``randn(N)`` (heading noise), then the resampler's uniforms (``rand(1)`` for
systematic, ``rand(N)`` otherwise), *whether or not* it is resampled, and whatever the settings
(zero noise included). :meth:`ParticleFilter.init` from estimates draws ``randn(N, p)`` then
``randn(N)`` when given a generator. With one generator per sequence, a batched run is therefore
identical to ``B`` separate runs (B = 1) with those generators — sequences do not interact.

RLS guards (so that a bad frame cannot make the predictions diverge):

* no correction for a sequence whose frame is *lost* — no particle had a finite likelihood (all
  ``−inf``/NaN) or the estimate is not finite — nor when the corrected matrices are not finite;
* anti-windup: ``P`` is rescaled so that ``tr P <= tr P_0`` (forgetting inflates ``P`` along
  directions the estimates do not excite);
* the spectral radius ``ρ`` of the corrected companion matrix ``[[M1, M2], [I, 0]]`` is clamped to
  :attr:`FilterSettings.max_spectral_radius`: with ``c = ρ_max / ρ < 1``, ``M1 ← c M1`` and
  ``M2 ← c² M2`` scale every eigenvalue by ``c`` exactly. Only RLS-corrected matrices are
  clamped; the dynamics' own matrices are used as they are.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Sequence

import torch
from torch import nn

from motionbase._validation import check_floating, check_tensor
from motionbase.body.pose import wrap_angle
from motionbase.errors import ConfigError, DeviceError, DTypeError, InputError, ShapeError
from motionbase.space.dynamics import DEFAULT_RLS_DELTA, AR2Dynamics, transition_mean
from motionbase.space.pca import check_like
from motionbase.track.modes import ModeSettings, cloud_modes
from motionbase.track.resampling import (
    GeneratorArg,
    draw_per_row,
    effective_sample_size,
    get_resampler,
    normalise_log_weights,
)

__all__ = [
    "FilterSettings",
    "FilterState",
    "FilterStep",
    "FilterRun",
    "ParticleFilter",
    "circular_mean",
    "DEFAULT_N_PARTICLES",
    "DEFAULT_ESS_THRESHOLD",
    "DEFAULT_HEADING_NOISE",
    "DEFAULT_RLS_FORGETTING",
    "DEFAULT_INIT_SPREAD",
    "DEFAULT_INIT_HEADING_SPREAD",
    "DEFAULT_MAX_SPECTRAL_RADIUS",
    "predict_filters",
    "update_filters",
]

#: particles per sequence.
DEFAULT_N_PARTICLES = 200
#: resample when ESS < threshold · N.
DEFAULT_ESS_THRESHOLD = 0.5
#: std of the heading random walk, radians per frame (a quarter turn in about 3 s at 25 fps).
DEFAULT_HEADING_NOISE = 0.02
#: RLS forgetting factor λ (an effective memory of about 1 / (1 − λ) = 200 frames).
DEFAULT_RLS_FORGETTING = 0.995
#: spread of the particles around an initial estimate, in units of the AR(2) noise (x0 + c L_Q ε).
DEFAULT_INIT_SPREAD = 1.0
#: std of the particles' headings around an initial heading, radians.
DEFAULT_INIT_HEADING_SPREAD = 0.1
#: what a frame's estimate is: "mode", the cloud's dominant mode (:mod:`motionbase.track.modes`), or
#: "mean", the weighted mean (the paper's; it averages across the two readings of a bimodal cloud).
ESTIMATES = ("mode", "mean")
#: bound on the spectral radius of RLS-corrected AR(2) companion matrices (1 = marginally stable,
#: which keeps periodic motions such as walking while bounding the mean predictions).
DEFAULT_MAX_SPECTRAL_RADIUS = 1.0


LogLikelihoodFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
TimedLogLikelihoodFn = Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor]


# --------------------------------------------------------------------------------------------
# settings and state
# --------------------------------------------------------------------------------------------
def _real(value: object, name: str, low: float, high: float = math.inf, low_open: bool = False) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and value <= high
    if not ok:
        lo = "(" if low_open else "["
        hi = "inf)" if math.isinf(high) else f"{high:g}]"
        raise ConfigError(f"{name} must be a finite number in {lo}{low:g}, {hi}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class FilterSettings:
    """Settings of :class:`ParticleFilter` (validated on construction, ``ConfigError`` otherwise).

    Attributes:
        n_particles: ``N`` particles per sequence (>= 1).
        resampler: a key of :data:`motionbase.track.resampling.RESAMPLERS`.
        ess_threshold: resample a sequence when its ESS < ``ess_threshold · N`` (in [0, 1]; 0 never
            resamples).
        process_noise_scale: ``s`` multiplying the Cholesky factor of the AR(2) noise ``Q`` (>= 0).
        heading_noise: std of the heading random walk, radians per frame (>= 0).
        rls: correct each sequence's AR(2) matrices online by recursive least squares.
        rls_forgetting: RLS forgetting factor ``λ`` in (0, 1].
        rls_delta: ridge ``δ > 0`` of ``P_0 = (ZᵀZ + δ I)⁻¹`` (or ``I / δ`` for an unfitted normal
            matrix).
        max_spectral_radius: bound on the spectral radius of RLS-corrected companion matrices (> 0).
        init_spread: default spread of :meth:`ParticleFilter.init` around an estimate, in units of
            ``L_Q`` (>= 0).
        init_heading_spread: default heading spread of :meth:`ParticleFilter.init`, radians (>= 0).
        estimate: ``"mode"`` (default): each frame's estimate, and the RLS regressor, is the cloud's
            dominant mode, the strongest other mode kept as the alternative; ``"mean"``: the
            weighted mean (the paper's), which a bimodal cloud puts between its two readings.
        modes: how the modes are found (:class:`~motionbase.track.modes.ModeSettings`).
    """

    n_particles: int = DEFAULT_N_PARTICLES
    resampler: str = "systematic"
    ess_threshold: float = DEFAULT_ESS_THRESHOLD
    process_noise_scale: float = 1.0
    heading_noise: float = DEFAULT_HEADING_NOISE
    rls: bool = True
    rls_forgetting: float = DEFAULT_RLS_FORGETTING
    rls_delta: float = DEFAULT_RLS_DELTA
    max_spectral_radius: float = DEFAULT_MAX_SPECTRAL_RADIUS
    init_spread: float = DEFAULT_INIT_SPREAD
    init_heading_spread: float = DEFAULT_INIT_HEADING_SPREAD
    estimate: str = "mode"
    modes: ModeSettings = field(default_factory=ModeSettings)

    def __post_init__(self) -> None:
        n = self.n_particles
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"n_particles must be an int >= 1, got {n!r}")
        get_resampler(self.resampler)
        _real(self.ess_threshold, "ess_threshold", 0.0, 1.0)
        _real(self.process_noise_scale, "process_noise_scale", 0.0)
        _real(self.heading_noise, "heading_noise", 0.0)
        if not isinstance(self.rls, bool):
            raise ConfigError(f"rls must be a bool, got {self.rls!r}")
        _real(self.rls_forgetting, "rls_forgetting", 0.0, 1.0, low_open=True)
        _real(self.rls_delta, "rls_delta", 0.0, low_open=True)
        _real(self.max_spectral_radius, "max_spectral_radius", 0.0, low_open=True)
        _real(self.init_spread, "init_spread", 0.0)
        _real(self.init_heading_spread, "init_heading_spread", 0.0)
        if self.estimate not in ESTIMATES:
            raise ConfigError(f"estimate must be one of {ESTIMATES}, got {self.estimate!r}")
        if not isinstance(self.modes, ModeSettings):
            raise ConfigError(f"modes must be a ModeSettings, got {type(self.modes).__name__}")


@dataclass(frozen=True)
class FilterState:
    """Particles, weights and per-sequence AR(2)/RLS state of ``B`` filtered sequences.

    After :meth:`ParticleFilter.predict`, ``x_prev`` holds the proposed ``x_t`` and ``x_prev2`` the
    ``x_{t−1}`` (they shift by one frame); :meth:`ParticleFilter.update` reweights and resamples
    them in place of the old ones.

    Attributes:
        x_prev: x_{t−1} of every particle. x_prev2: x_{t−2}. heading: h_{t−1} in [−π, π).
        log_weights: normalised log-weights (``logsumexp`` over N is 0).
        M: per-sequence ``[M1 M2]``. P: per-sequence RLS inverse-information matrix.
        est_prev, est_prev2: the last two estimates (weighted means), the RLS regressor.

    Shapes:
        x_prev, x_prev2: (B, N, p); heading, log_weights: (B, N); M: (B, p, 2p); P: (B, 2p, 2p);
        est_prev, est_prev2: (B, p)
    """

    x_prev: torch.Tensor
    x_prev2: torch.Tensor
    heading: torch.Tensor
    log_weights: torch.Tensor
    M: torch.Tensor
    P: torch.Tensor
    est_prev: torch.Tensor
    est_prev2: torch.Tensor

    @property
    def n_sequences(self) -> int:
        """``B``."""
        return int(self.x_prev.shape[0])

    @property
    def n_particles(self) -> int:
        """``N``."""
        return int(self.x_prev.shape[1])

    @property
    def dim(self) -> int:
        """``p``."""
        return int(self.x_prev.shape[2])

    def __getitem__(self, index) -> "FilterState":
        """The state of a subset of sequences (``index`` on the first dimension, kept 3-D).

        Shapes:
            -> B' sequences
        """
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return FilterState(**{f: getattr(self, f)[index] for f in _STATE_FIELDS})

    @staticmethod
    def cat(states: Sequence["FilterState"]) -> "FilterState":
        """The states of several batches as one (sequences concatenated in order; one state is returned as it is).

        Raises:
            ShapeError: no states, or states of different particle counts or dimensions.

        Shapes:
            B_1, B_2, … sequences -> B_1 + B_2 + … sequences
        """
        states = list(states)
        if not states:
            raise ShapeError("FilterState.cat needs at least one state")
        if len(states) == 1:
            return states[0]
        shapes = {tuple(st.x_prev.shape[1:]) for st in states}
        if len(shapes) != 1:
            raise ShapeError(f"FilterState.cat: states of different (N, p): {sorted(shapes)}")
        return FilterState(**{f: torch.cat([getattr(st, f) for st in states]) for f in _STATE_FIELDS})


@dataclass(frozen=True)
class FilterStep:
    """Estimates of one filtered frame, and the filter state after it.

    Attributes:
        mean: weighted mean of the particles' ``x`` (after reweighting, before resampling).
        heading_mean: circular weighted mean ``atan2(Σ w sin h, Σ w cos h)``.
        estimate, estimate_heading: the frame's estimate (:attr:`FilterSettings.estimate`): the
            dominant mode of the reweighted cloud, or the weighted mean.
        estimate_weight: the weight of the estimate's mode (1 for the mean).
        alt, alt_heading, alt_weight: the strongest other mode and its weight (NaN and 0 where
            there is none, and for the mean).
        best, best_heading: the maximum-weight particle.
        ess: effective sample size after reweighting (before resampling).
        resampled: which sequences were resampled.
        log_likelihood: the log-likelihood of the particles, as given (in the state's dtype).
        log_evidence: ``log Σ_i w_{t−1,i} p(O_t | x_t,i)``, the increment of the log marginal
            likelihood (``−inf`` for a lost frame).
        lost: frames with no finite likelihood (the prior weights were kept) or a non-finite
            estimate; RLS skips them.
        state: the filter state after this frame.

    Shapes:
        mean, estimate, alt, best: (B, p); heading_mean, estimate_heading, estimate_weight,
        alt_heading, alt_weight, best_heading, ess, resampled, log_evidence, lost: (B,);
        log_likelihood: (B, N)
    """

    mean: torch.Tensor
    heading_mean: torch.Tensor
    estimate: torch.Tensor
    estimate_heading: torch.Tensor
    estimate_weight: torch.Tensor
    alt: torch.Tensor
    alt_heading: torch.Tensor
    alt_weight: torch.Tensor
    best: torch.Tensor
    best_heading: torch.Tensor
    ess: torch.Tensor
    resampled: torch.Tensor
    log_likelihood: torch.Tensor
    log_evidence: torch.Tensor
    lost: torch.Tensor
    state: FilterState = field(repr=False)


#: the fields of the states and steps, in order (``dataclasses.fields`` costs more than the indexing it serves)
_STATE_FIELDS = tuple(f.name for f in fields(FilterState))
_STEP_FIELDS = tuple(f.name for f in fields(FilterStep))


@dataclass(frozen=True)
class FilterRun:
    """Stacked :class:`FilterStep` estimates of :meth:`ParticleFilter.run` (time on dimension 1).

    Shapes:
        mean, best: (B, T, p); heading_mean, best_heading, ess, resampled, log_evidence, lost:
        (B, T)
    """

    mean: torch.Tensor
    heading_mean: torch.Tensor
    best: torch.Tensor
    best_heading: torch.Tensor
    ess: torch.Tensor
    resampled: torch.Tensor
    log_evidence: torch.Tensor
    lost: torch.Tensor
    state: FilterState = field(repr=False)


# --------------------------------------------------------------------------------------------
# functional pieces
# --------------------------------------------------------------------------------------------


def circular_mean(angles: torch.Tensor, log_weights: torch.Tensor) -> torch.Tensor:
    """Weighted circular mean ``atan2(Σ_i w_i sin h_i, Σ_i w_i cos h_i)`` in (−π, π].

    Args:
        angles: radians. log_weights: log-weights (normalised here).

    Shapes:
        angles: (..., N), log_weights: (..., N) -> (...)
    """
    check_tensor(angles, "angles", min_ndim=1)
    check_floating(angles, "angles")
    if angles.shape != log_weights.shape:
        raise ShapeError(
            f"angles {tuple(angles.shape)} and log_weights {tuple(log_weights.shape)} must have one shape"
        )
    w = normalise_log_weights(log_weights).exp()
    # h̄ = atan2(Σ w sin h, Σ w cos h)
    return torch.atan2((w * torch.sin(angles)).sum(-1), (w * torch.cos(angles)).sum(-1))


def _companion_radius(M: torch.Tensor) -> torch.Tensor:
    """Spectral radius of the AR(2) companion matrices ``[[M1, M2], [I, 0]]``.

    Shapes:
        M: (B, p, 2p) -> (B,)
    """
    B, p, _ = M.shape
    C = M.new_zeros(B, 2 * p, 2 * p)
    C[:, :p, :] = M
    C[:, p:, :p] = torch.eye(p, dtype=M.dtype, device=M.device)
    return torch.linalg.eigvals(C).abs().amax(dim=-1).to(M.dtype)


def _clamp_radius(M: torch.Tensor, max_radius: float) -> torch.Tensor:
    """Scale ``M1 ← c M1``, ``M2 ← c² M2`` with ``c = min(1, ρ_max / ρ)`` (eigenvalues scale by c).

    Shapes:
        M: (B, p, 2p) -> (B, p, 2p)
    """
    p = M.shape[1]
    rho = _companion_radius(M)
    # c = min(1, ρ_max / ρ)
    c = torch.where(rho > max_radius, max_radius / rho.clamp_min(torch.finfo(M.dtype).tiny),
                    torch.ones_like(rho))
    c = c[:, None, None]
    return torch.cat([c * M[:, :, :p], c * c * M[:, :, p:]], dim=2)


# --------------------------------------------------------------------------------------------
# the filter
# --------------------------------------------------------------------------------------------
class ParticleFilter(nn.Module):
    """Batched particle filter with AR(2) prediction (eq. 6) and per-sequence RLS correction.

    The dynamics module is kept as a submodule (``.to()`` moves it; the filter takes its dtype and
    device from ``dynamics.noise_cov``) and is never modified: the RLS-corrected matrices live in
    :class:`FilterState`. The filter runs without autograd (particle weights and resampling are
    not differentiable); the likelihood callable may use autograd internally.

    Args:
        dynamics: a fitted :class:`~motionbase.space.AR2Dynamics`.
        settings: :class:`FilterSettings` (defaults when None).

    Raises:
        DTypeError: wrong argument types. NotFittedError: unfitted dynamics.

    Shapes:
        init: x0 (B, p) or (B, N, p), heading0 (B,) or (B, N) -> FilterState
        predict: FilterState -> FilterState
        update: FilterState, log_likelihood (B, N) -> FilterStep
        step / forward: FilterState, f(x (B, N, p), heading (B, N)) -> (B, N) -> FilterStep
        run: FilterState, f(t, x, heading) or [f_t(x, heading)] -> FilterRun (B, T, ...)
    """

    def __init__(self, dynamics: AR2Dynamics, settings: FilterSettings | None = None):
        super().__init__()
        if not isinstance(dynamics, AR2Dynamics):
            raise DTypeError(f"dynamics must be an AR2Dynamics, got {type(dynamics).__name__}")
        if settings is None:
            settings = FilterSettings()
        if not isinstance(settings, FilterSettings):
            raise DTypeError(f"settings must be a FilterSettings, got {type(settings).__name__}")
        dynamics._require_fitted()
        self.dynamics = dynamics
        self.settings = settings
        self._resample = get_resampler(settings.resampler)
        self._derived: dict = {}

    def _cached(self, name: str, sources: tuple, make) -> torch.Tensor:
        """``make()`` computed once while ``sources`` (the dynamics' tensors it reads) are the same
        objects at the same version: the noise's factor, the mode search's σ and the RLS bound are
        constants of a fitted model, recomputed only if the dynamics are refit or changed in place.
        The value is the one ``make()`` gives, bit for bit (it is that value, kept)."""
        key = (self.settings, tuple((id(t), t._version) for t in sources))
        hit = self._derived.get(name)
        if hit is not None and hit[0] == key and all(a is b for a, b in zip(hit[1], sources)):
            return hit[2]
        value = make()
        self._derived[name] = (key, sources, value)  # the sources kept: their ids cannot be reused
        return value

    # ---------------------------------------------------------------- helpers
    @property
    def dim(self) -> int:
        """Base-space dimension ``p``."""
        return self.dynamics.dim

    @property
    def _ref(self) -> torch.Tensor:
        return self.dynamics.noise_cov

    def rls_initial_P(self) -> torch.Tensor:
        """``P_0 = (ZᵀZ + δ I)⁻¹`` from the dynamics' normal matrix, or ``I / δ`` if it is zero.

        Shapes:
            -> (2p, 2p)
        """
        G = self.dynamics.normal_matrix.detach()
        delta = self.settings.rls_delta
        eye = torch.eye(G.shape[0], dtype=G.dtype, device=G.device)
        if not bool((G != 0).any()):
            # P_0 = I / δ (no training information)
            return eye / delta
        # P_0 = (ZᵀZ + δ I)⁻¹
        P = torch.cholesky_inverse(torch.linalg.cholesky(G + delta * eye))
        return 0.5 * (P + P.transpose(0, 1))

    def _check_state(self, state: object) -> FilterState:
        if not isinstance(state, FilterState):
            raise DTypeError(f"state must be a FilterState, got {type(state).__name__}")
        B, N, p = state.x_prev.shape if state.x_prev.ndim == 3 else (None, None, None)
        dim = self.dim
        if B is None or p != dim:
            raise ShapeError(f"state.x_prev must have shape (B, N, {dim}), got {tuple(state.x_prev.shape)}")
        want = {
            "x_prev2": (B, N, p), "heading": (B, N), "log_weights": (B, N), "M": (B, p, 2 * p),
            "P": (B, 2 * p, 2 * p), "est_prev": (B, p), "est_prev2": (B, p),
        }
        for name, shape in want.items():
            check_tensor(getattr(state, name), f"state.{name}", shape=shape)
        ref = self._ref
        for f in _STATE_FIELDS:
            check_like(getattr(state, f), f"state.{f}", ref, "AR(2) model")
        return state

    def noise_tril(self) -> torch.Tensor:
        """The process noise's factor ``s · chol(Q)`` the particles are predicted with
        (:meth:`AR2Dynamics.noise_tril` at :attr:`FilterSettings.process_noise_scale`).

        Shapes:
            -> (p, p)
        """
        d = self.dynamics
        return self._cached("noise_tril", (d.noise_cov,), lambda: d.noise_tril(self.settings.process_noise_scale))

    def mode_scale(self) -> torch.Tensor:
        """σ of the mode search: each dimension's standard deviation of the dynamics' noise,
        ``sqrt(diag Q)`` (the unscaled noise's: a filter without process noise still has modes).

        Shapes:
            -> (p,)
        """
        def make() -> torch.Tensor:
            sigma = self.dynamics.noise_scale_tril.detach().norm(dim=1)
            return torch.where(sigma > 0, sigma, torch.ones_like(sigma))

        return self._cached("mode_scale", (self.dynamics.noise_cov,), make)

    # ---------------------------------------------------------------- init
    def init(
        self,
        x0: torch.Tensor,
        heading0: torch.Tensor,
        x1: torch.Tensor | None = None,
        generator: GeneratorArg | None = None,
        spread: float | None = None,
        heading_spread: float | None = None,
    ) -> FilterState:
        """Initial particles, uniform weights and the dynamics' ``[M1 M2]`` and ``P_0`` per sequence.

        Two forms:

        * estimates ``x0`` (B, p), ``heading0`` (B,): ``N`` particles
          ``x_{t−2} = x0 + d``, ``x_{t−1} = x1 + d`` with ``d = spread · L_Q ε`` (one offset shared
          by both frames, so the velocity ``x1 − x0`` is kept) and ``h = heading0 + heading_spread ·
          η``; needs a generator unless both spreads are 0. RLS history: ``(x1, x0)``.
        * particles ``x0`` (B, N, p), ``heading0`` (B, N), used as they are (N must be
          ``settings.n_particles``). RLS history: the particle means.

        ``x0`` is ``x_{t−2}`` and ``x1`` is ``x_{t−1}`` (default ``x0``: zero velocity).

        Args:
            spread, heading_spread: override ``settings.init_spread`` / ``init_heading_spread``.

        Raises:
            ShapeError, DTypeError, DeviceError: bad tensors. InputError: non-finite values.
            ConfigError: bad spreads, or spreading without a generator.

        Shapes:
            x0, x1: (B, p) or (B, N, p); heading0: (B,) or (B, N) -> FilterState
        """
        s = self.settings
        p, N = self.dim, s.n_particles
        spread = s.init_spread if spread is None else _real(spread, "spread", 0.0)
        heading_spread = (
            s.init_heading_spread if heading_spread is None else _real(heading_spread, "heading_spread", 0.0)
        )
        check_tensor(x0, "x0")
        if x0.ndim == 2:
            particles = False
            check_tensor(x0, "x0", shape=("B", p))
            B = x0.shape[0]
            check_tensor(heading0, "heading0", shape=(B,))
        elif x0.ndim == 3:
            particles = True
            check_tensor(x0, "x0", shape=("B", N, p))
            B = x0.shape[0]
            check_tensor(heading0, "heading0", shape=(B, N))
        else:
            raise ShapeError(
                f"x0 must be an estimate (B, {p}) or particles (B, {N}, {p}), got {tuple(x0.shape)}"
            )
        if B < 1:
            raise ShapeError(f"x0 needs at least one sequence, got shape {tuple(x0.shape)}")
        if x1 is None:
            x1 = x0
        check_tensor(x1, "x1", shape=tuple(x0.shape))
        for name, t in (("x0", x0), ("x1", x1), ("heading0", heading0)):
            check_like(t, name, self._ref, "AR(2) model")
            if not bool(torch.isfinite(t).all()):
                raise InputError(f"{name} contains NaN or infinite values")
        with torch.no_grad():
            x0, x1, heading0 = x0.detach(), x1.detach(), heading0.detach()
            if particles:
                x_prev, x_prev2, heading = x1.clone(), x0.clone(), wrap_angle(heading0)
                est_prev, est_prev2 = x1.mean(dim=1), x0.mean(dim=1)
            else:
                if generator is None:
                    if spread > 0 or heading_spread > 0:
                        raise ConfigError(
                            "init from estimates with a spread needs a generator (or spread=0 and "
                            "heading_spread=0)"
                        )
                    eps = x0.new_zeros(B, N, p)
                    eta = x0.new_zeros(B, N)
                else:
                    eps = draw_per_row(torch.randn, generator, (B,), (N, p), x0)
                    eta = draw_per_row(torch.randn, generator, (B,), (N,), x0)
                # d = c · L_Q ε  (shared by x_{t−2} and x_{t−1})
                d = spread * eps @ self.dynamics.noise_scale_tril.detach().transpose(0, 1)
                x_prev = x1[:, None, :] + d
                x_prev2 = x0[:, None, :] + d
                # h = h_0 + σ η
                heading = wrap_angle(heading0[:, None] + heading_spread * eta)
                est_prev, est_prev2 = x1.clone(), x0.clone()
            M = torch.cat([self.dynamics.M1.detach(), self.dynamics.M2.detach()], dim=1)
            P0 = self.rls_initial_P()
            return FilterState(
                x_prev=x_prev,
                x_prev2=x_prev2,
                heading=heading,
                log_weights=x0.new_full((B, N), -math.log(N)),
                # contiguous copies (a B = 1 clone would keep P₀'s transposed layout; see correct_dynamics)
                M=M.expand(B, p, 2 * p).clone(memory_format=torch.contiguous_format),
                P=P0.expand(B, 2 * p, 2 * p).clone(memory_format=torch.contiguous_format),
                est_prev=est_prev,
                est_prev2=est_prev2,
            )

    # ---------------------------------------------------------------- predict
    def predict(self, state: FilterState, generator: GeneratorArg) -> FilterState:
        """Propagate every particle one frame: AR(2) with the sequence's ``M``, heading random walk.

        ``x_t = M1 x_{t−1} + M2 x_{t−2} + s L_Q ε``, ``h_t = h_{t−1} + σ_h η`` (wrapped to [−π, π));
        draws ``randn(N, p)`` then ``randn(N)`` per sequence (see the module notes).

        Shapes:
            state (B, N, p) -> state with x_prev = x_t, x_prev2 = x_{t−1}
        """
        self._check_state(state)
        B = state.n_sequences
        return self._predict(state, generator, [(B, self.noise_tril(), self.settings.heading_noise)])

    @staticmethod
    def _predict(state: FilterState, generator: GeneratorArg,
                 blocks: Sequence[tuple[int, torch.Tensor, float]]) -> FilterState:
        """:meth:`predict` of a checked state whose rows come in ``blocks`` of ``(rows, s L_Q, σ_h)``,
        each block with its own noise (the filters of :func:`predict_filters`).

        Shapes:
            state (B, N, p), each block's s L_Q (p, p), Σ rows = B -> state (B, N, p)
        """
        B, N, p = state.x_prev.shape
        with torch.no_grad():
            eps = draw_per_row(torch.randn, generator, (B,), (N, p), state.x_prev)
            eta = draw_per_row(torch.randn, generator, (B,), (N,), state.x_prev)
            # x_t = M1 x_{t−1} + M2 x_{t−2} + v_t,  v_t = s L_Q ε            (paper eq. 6)
            # one product per block, from tensors of its own: a block's rows then round as they would
            # alone (float32 products of a view that starts off a 16-byte boundary round otherwise)
            x_t = torch.cat([
                transition_mean(state.M[a:b], state.x_prev[a:b], state.x_prev2[a:b]) + eps[a:b] @ L.transpose(0, 1)
                for (a, b), (_, L, _) in zip(_bounds([n for n, _, _ in blocks]), blocks)]) if len(blocks) > 1 else \
                transition_mean(state.M, state.x_prev, state.x_prev2) + eps @ blocks[0][1].transpose(0, 1)
            # σ_h per row
            sigma_h = blocks[0][2] if len(blocks) == 1 else torch.cat([eta.new_full((n, 1), float(sh))
                                                                      for n, _, sh in blocks])
            # h_t = h_{t−1} + σ_h η
            heading = wrap_angle(state.heading + sigma_h * eta)
        return replace(state, x_prev=x_t, x_prev2=state.x_prev, heading=heading)

    # ---------------------------------------------------------------- update
    def _check_log_likelihood(self, ll: object, state: FilterState, name: str) -> torch.Tensor:
        B, N = state.log_weights.shape
        check_tensor(ll, name, shape=(B, N))
        check_floating(ll, name)
        if ll.device != state.log_weights.device:
            raise DeviceError(
                f"{name} is on {ll.device} but the filter state is on {state.log_weights.device}"
            )
        return ll.detach().to(state.log_weights.dtype)

    def update(
        self,
        state: FilterState,
        log_likelihood: torch.Tensor,
        generator: GeneratorArg,
    ) -> FilterStep:
        """Reweight, estimate, resample where needed, and correct ``M`` by RLS (if enabled).

        ``log w_t ∝ log w_{t−1} + log p(O_t | x_t)``; NaN log-likelihoods count as ``−inf``. A
        sequence in which no particle keeps a finite weight is *lost*: it keeps its prior weights
        (so weights and particles stay finite) and gets ``log_evidence = −inf``. Sequences with
        ``ESS < ess_threshold · N`` are resampled (ancestors from the named scheme, weights reset to
        uniform); the others keep their particles and weights. The estimates use the reweighted,
        not yet resampled particles. The resampler's uniforms are drawn for every sequence.

        Args:
            state: the predicted state (:meth:`predict`).
            log_likelihood: ``log p(O_t | x, h)`` of every particle (any float dtype; cast).
            generator: one generator, or one per sequence (used for resampling).

        Raises:
            ShapeError: log_likelihood is not (B, N). DTypeError, DeviceError.

        Shapes:
            log_likelihood: (B, N) -> FilterStep (mean (B, p), ...)
        """
        self._check_state(state)
        ll = self._check_log_likelihood(log_likelihood, state, "log_likelihood")
        return self._update(state, ll, generator, self._rls_cap() if self.settings.rls else None, self.mode_scale())

    def _update(self, state: FilterState, ll: torch.Tensor, generator: GeneratorArg,
                cap: torch.Tensor | None, scale: torch.Tensor) -> FilterStep:
        """:meth:`update` of a checked state and log-likelihood; ``cap``: ``tr P_0`` of the RLS
        anti-windup, () or one per sequence (B,) (the filters of :func:`update_filters`; None
        without RLS); ``scale``: the mode search's σ, (p,) or one per sequence (B, p); the other
        settings are this filter's."""
        B, N, p = state.x_prev.shape
        with torch.no_grad():
            prior = state.log_weights
            neg_inf = torch.tensor(-math.inf, dtype=ll.dtype, device=ll.device)
            # log w̃_t,i = log w_{t−1,i} + log p(O_t | x_t,i)   (NaN → −inf)
            joint = prior + ll
            joint = torch.where(torch.isnan(joint), neg_inf, joint)
            # log p(O_t | O_{1:t−1}) ≈ log Σ_i w_{t−1,i} p(O_t | x_t,i)
            log_evidence = torch.logsumexp(joint, dim=-1)
            no_mass = torch.isneginf(log_evidence)
            log_w = torch.where(no_mass[:, None], prior, normalise_log_weights(joint))
            ess = effective_sample_size(log_w)
            w = log_w.exp()
            # x̄ = Σ_i w_i x_i
            # (a product and a sum rather than einsum: einsum's batched BLAS path rounds a sequence's
            # mean differently from its B = 1 path, and a sequence must not depend on its batch)
            mean = (w[:, :, None] * state.x_prev).sum(1)
            heading_mean = circular_mean(state.heading, log_w)
            best_idx = log_w.argmax(dim=-1)
            best = torch.gather(state.x_prev, 1, best_idx[:, None, None].expand(B, 1, p))[:, 0]
            best_heading = torch.gather(state.heading, 1, best_idx[:, None])[:, 0]
            if self.settings.estimate == "mode":
                modes = cloud_modes(state.x_prev, state.heading, log_w, scale, self.settings.modes)
                est, est_h, est_w = modes.x, modes.heading, modes.weight
                alt, alt_h, alt_w = modes.alt_x, modes.alt_heading, modes.alt_weight
            else:
                est, est_h, est_w = mean, heading_mean, torch.ones_like(heading_mean)
                alt, alt_h, alt_w = torch.full_like(mean, math.nan), torch.full_like(heading_mean, math.nan), \
                    torch.zeros_like(heading_mean)
            lost = no_mass | ~torch.isfinite(est).all(dim=-1)

            # resample where ESS < threshold · N
            resampled = ess < self.settings.ess_threshold * N
            ancestors = self._resample(log_w, generator)
            keep = torch.arange(N, device=ancestors.device).expand(B, N)
            ancestors = torch.where(resampled[:, None], ancestors, keep)
            idx_p = ancestors[:, :, None].expand(B, N, p)
            new = replace(
                state,
                x_prev=torch.gather(state.x_prev, 1, idx_p),
                x_prev2=torch.gather(state.x_prev2, 1, idx_p),
                heading=torch.gather(state.heading, 1, ancestors),
                log_weights=torch.where(resampled[:, None], torch.full_like(log_w, -math.log(N)), log_w),
            )
            new = self._correct_dynamics(new, est, lost, cap)
        return FilterStep(
            mean=mean, heading_mean=heading_mean, estimate=est, estimate_heading=est_h, estimate_weight=est_w,
            alt=alt, alt_heading=alt_h, alt_weight=alt_w, best=best, best_heading=best_heading, ess=ess,
            resampled=resampled, log_likelihood=ll, log_evidence=log_evidence, lost=lost, state=new,
        )

    # ---------------------------------------------------------------- RLS
    def correct_dynamics(self, state: FilterState, estimate: torch.Tensor, lost: torch.Tensor) -> FilterState:
        """One RLS step per sequence on ``(z = [est_{t−1}, est_{t−2}], y = estimate)``, then shift.

        ``k = P z / (λ + zᵀ P z)``, ``M ← M + (y − M z) kᵀ``, ``P ← (P − k zᵀ P) / λ``, vectorised
        over ``B``, followed by the guards of the module notes (skip ``lost`` / non-finite, anti-
        windup ``tr P <= tr P_0``, spectral-radius clamp). With ``settings.rls = False`` only the
        estimate history shifts. A non-finite estimate leaves the history unchanged.

        Args:
            state: the filter state. estimate: this frame's estimate ``est_t``. lost: sequences
                not to correct.

        Shapes:
            estimate: (B, p), lost: (B,) bool -> FilterState
        """
        self._check_state(state)
        B, p = state.est_prev.shape
        check_tensor(estimate, "estimate", shape=(B, p))
        check_like(estimate, "estimate", self._ref, "AR(2) model")
        check_tensor(lost, "lost", shape=(B,))
        if lost.dtype != torch.bool:
            raise DTypeError(f"lost must be a bool tensor, got {lost.dtype}")
        return self._correct_dynamics(state, estimate, lost, self._rls_cap() if self.settings.rls else None)

    def _rls_cap(self) -> torch.Tensor:
        """``tr P_0``, the anti-windup's bound on ``tr P`` (a () tensor)."""
        return self._cached("rls_cap", (self.dynamics.normal_matrix,), lambda: self.rls_initial_P().diagonal().sum())

    def _correct_dynamics(self, state: FilterState, estimate: torch.Tensor, lost: torch.Tensor,
                          cap: torch.Tensor | None) -> FilterState:
        """:meth:`correct_dynamics` of checked arguments with the anti-windup bound ``cap``, () or (B,)."""
        B, p = state.est_prev.shape
        s = self.settings
        with torch.no_grad():
            finite_est = torch.isfinite(estimate).all(dim=-1)
            M, P = state.M, state.P
            if s.rls:
                lam = s.rls_forgetting
                z = torch.cat([state.est_prev, state.est_prev2], dim=-1)  # (B, 2p)
                # (products and sums, not einsum: a sequence's numbers must not depend on its batch)
                Pz = (P * z[:, None, :]).sum(-1)
                # k = P z / (λ + zᵀ P z)
                gain = Pz / (lam + (z * Pz).sum(-1, keepdim=True))
                # e = y − M z
                innov = estimate - (M * z[:, None, :]).sum(-1)
                # M ← M + e kᵀ
                M_new = M + innov[:, :, None] * gain[:, None, :]
                # P ← (P − k zᵀ P) / λ
                P_new = (P - gain[:, :, None] * Pz[:, None, :]) / lam
                P_new = 0.5 * (P_new + P_new.transpose(1, 2))
                # anti-windup: tr P <= tr P_0
                tr = P_new.diagonal(dim1=1, dim2=2).sum(-1)
                P_new = P_new * torch.where(tr > cap, cap / tr, torch.ones_like(tr))[:, None, None]
                ok = (
                    ~lost & finite_est
                    & torch.isfinite(M_new).flatten(1).all(-1)
                    & torch.isfinite(P_new).flatten(1).all(-1)
                )
                # eigenvalues need finite input: clamp the accepted rows only
                M_new = _clamp_radius(torch.where(ok[:, None, None], M_new, M), s.max_spectral_radius)
                M = torch.where(ok[:, None, None], M_new, M)
                P = torch.where(ok[:, None, None], P_new, P)
            est_prev = torch.where(finite_est[:, None], estimate, state.est_prev)
            est_prev2 = torch.where(finite_est[:, None], state.est_prev, state.est_prev2)
        # contiguous: the symmetrised P comes out transposed in memory, and the kernels round a
        # transposed layout differently, so a sequence would change when batched (copied by cat)
        return replace(state, M=M.contiguous(), P=P.contiguous(), est_prev=est_prev, est_prev2=est_prev2)

    # ---------------------------------------------------------------- step / run
    def step(self, state: FilterState, log_likelihood_fn: LogLikelihoodFn, generator: GeneratorArg) -> FilterStep:
        """predict → ``log_likelihood_fn(x (B, N, p), heading (B, N)) -> (B, N)`` → update (+ RLS).

        Shapes:
            state (B, N, p) -> FilterStep
        """
        if not callable(log_likelihood_fn):
            raise DTypeError(f"log_likelihood_fn must be callable, got {type(log_likelihood_fn).__name__}")
        pred = self.predict(state, generator)
        ll = log_likelihood_fn(pred.x_prev, pred.heading)
        ll = self._check_log_likelihood(ll, pred, "the value returned by log_likelihood_fn")
        return self.update(pred, ll, generator)

    def forward(self, state: FilterState, log_likelihood_fn: LogLikelihoodFn, generator: GeneratorArg) -> FilterStep:
        """Same as :meth:`step`.

        Shapes:
            state (B, N, p) -> FilterStep
        """
        return self.step(state, log_likelihood_fn, generator)

    def run(
        self,
        state: FilterState,
        log_likelihood: TimedLogLikelihoodFn | Sequence[LogLikelihoodFn],
        steps: int | None,
        generator: GeneratorArg,
    ) -> FilterRun:
        """Filter ``steps`` frames: ``log_likelihood(t, x, heading)`` or ``log_likelihood[t](x, heading)``.

        Frame ``t = 0`` is the first frame after the initial state.

        Args:
            log_likelihood: a callable ``f(t, x (B, N, p), heading (B, N)) -> (B, N)``, or a sequence
                of per-frame callables ``f_t(x, heading)``.
            steps: number of frames (required for a callable; for a sequence, default its length).

        Shapes:
            -> FilterRun: mean (B, T, p), heading_mean (B, T), ...
        """
        if callable(log_likelihood):
            if steps is None:
                raise ConfigError("run(f, steps=None): steps is required when log_likelihood is a callable")
            fn = log_likelihood
            frame = lambda t: (lambda x, h: fn(t, x, h))  # noqa: E731
        elif isinstance(log_likelihood, Sequence) and not isinstance(log_likelihood, (str, bytes)):
            fns = list(log_likelihood)
            for i, f in enumerate(fns):
                if not callable(f):
                    raise DTypeError(f"log_likelihood[{i}] must be callable, got {type(f).__name__}")
            if steps is None:
                steps = len(fns)
            if isinstance(steps, int) and not isinstance(steps, bool) and steps > len(fns):
                raise ConfigError(f"steps={steps} but only {len(fns)} log-likelihood functions were given")
            frame = lambda t: fns[t]  # noqa: E731
        else:
            raise DTypeError(
                "log_likelihood must be a callable f(t, x, heading) or a sequence of callables, got "
                f"{type(log_likelihood).__name__}"
            )
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ConfigError(f"steps must be an int >= 1, got {steps!r}")
        outs = []
        for t in range(steps):
            out = self.step(state, frame(t), generator)
            state = out.state
            outs.append(out)
        stack = lambda name: torch.stack([getattr(o, name) for o in outs], dim=1)  # noqa: E731
        return FilterRun(
            mean=stack("mean"), heading_mean=stack("heading_mean"), best=stack("best"),
            best_heading=stack("best_heading"), ess=stack("ess"), resampled=stack("resampled"),
            log_evidence=stack("log_evidence"), lost=stack("lost"), state=state,
        )

    def extra_repr(self) -> str:
        s = self.settings
        return (f"n_particles={s.n_particles}, resampler={s.resampler!r}, "
                f"ess_threshold={s.ess_threshold}, rls={s.rls}")


# --------------------------------------------------------------------------------------------
# several filters in one batch
# --------------------------------------------------------------------------------------------
def _join_key(pf: ParticleFilter, state: FilterState, generator) -> tuple | None:
    """What filters must share to be worked on as one batch (None: this one cannot be joined): the
    class, the particle count and dimension of the filter and of its state, dtype, device, the
    settings apart from the heading noise, and one generator per sequence (a single generator
    draws one block for its whole batch, so only a batch of one keeps its numbers when joined)."""
    if not isinstance(pf, ParticleFilter) or not isinstance(state, FilterState) or state.x_prev.ndim != 3:
        return None
    if isinstance(generator, torch.Generator):
        if state.n_sequences != 1:
            return None
    elif (isinstance(generator, (str, bytes)) or not isinstance(generator, Sequence)
          or len(generator) != state.n_sequences or not all(isinstance(g, torch.Generator) for g in generator)):
        return None
    ref = pf._ref
    return (type(pf), replace(pf.settings, heading_noise=0.0), pf.dim, tuple(state.x_prev.shape[1:]), ref.dtype,
            ref.device)


def _groups(filters: Sequence[ParticleFilter], states: Sequence[FilterState], generators: Sequence) -> list[list[int]]:
    """The filters in batches: those of one join key together (in order), the others alone. A
    generator given to several filters makes every filter go alone: a joined batch draws all its
    process noise before its heading noise, so a shared generator's order would change."""
    ids = [id(g) for g in _generators(generators)]
    if len(set(ids)) != len(ids):
        return [[k] for k in range(len(filters))]
    groups: dict = {}
    out: list[list[int]] = []
    for k, (pf, st, g) in enumerate(zip(filters, states, generators)):
        key = _join_key(pf, st, g)
        if key is None:
            out.append([k])
        elif key in groups:
            groups[key].append(k)
        else:
            groups[key] = [k]
            out.append(groups[key])
    return out


def _generators(generators: Sequence) -> list:
    """The generators of every sequence, in order (a filter's single generator, or anything that is
    not a sequence of them, counts as one)."""
    out = []
    for g in generators:
        out.extend(list(g) if isinstance(g, Sequence) and not isinstance(g, (str, bytes)) else [g])
    return out


def _bounds(sizes: Sequence[int]) -> list[tuple[int, int]]:
    """Row ranges ``[(start, end)]`` of consecutive blocks of ``sizes`` rows."""
    ends = list(itertools.accumulate(sizes))
    return list(zip([0, *ends[:-1]], ends))


def _check_lists(what: str, n: int, **lists) -> None:
    """ShapeError unless every list has ``n >= 1`` items (one per filter)."""
    if n < 1 or any(len(v) != n for v in lists.values()):
        raise ShapeError(f"{what}: " + ", ".join(f"{len(v)} {k}" for k, v in lists.items())
                         + "; one of each per filter, at least one")


def predict_filters(filters: Sequence[ParticleFilter], states: Sequence[FilterState],
                    generators: Sequence[GeneratorArg]) -> list[FilterState]:
    """:meth:`ParticleFilter.predict` of several filters (each its own dynamics, e.g. a bank's
    activities), each on its own state, in one batch.

    Each filter's state comes out exactly as its own ``predict`` gives it (bit for bit): its rows
    draw from their own generators in the same order, and each filter's noise is applied to its own
    rows. Filters are batched with those of the same class, particle count, dimension, dtype, device
    and settings (all but the heading noise); a filter given one generator for several sequences,
    or anything but a generator per sequence, is predicted on its own, and a generator given to
    several filters makes every filter go on its own (a batch draws all its process noise first).

    Raises:
        ShapeError: lists of different lengths, or empty; what :meth:`ParticleFilter.predict` raises
            (ShapeError, DTypeError, DeviceError).

    Shapes:
        states: K of (B_k, N_k, p_k), generators: K of a generator or B_k of them -> K of (B_k, N_k, p_k)
    """
    filters, states, generators = list(filters), list(states), list(generators)
    _check_lists("predict_filters", len(filters), filters=filters, states=states, generators=generators)
    out: list = [None] * len(filters)
    for group in _groups(filters, states, generators):
        if len(group) == 1:
            k = group[0]
            out[k] = filters[k].predict(states[k], generators[k])
            continue
        for k in group:
            filters[k]._check_state(states[k])
        blocks = [(states[k].n_sequences, filters[k].noise_tril(), filters[k].settings.heading_noise) for k in group]
        joined = ParticleFilter._predict(FilterState.cat([states[k] for k in group]),
                                         _generators([generators[k] for k in group]), blocks)
        for k, (a, b) in zip(group, _bounds([n for n, _, _ in blocks])):
            out[k] = joined[a:b]
    return out


def update_filters(filters: Sequence[ParticleFilter], states: Sequence[FilterState],
                   log_likelihoods: Sequence[torch.Tensor], generators: Sequence[GeneratorArg]) -> list[FilterStep]:
    """:meth:`ParticleFilter.update` of several filters, each on its own predicted state and
    log-likelihood, in one batch (each filter's RLS bound its own); each filter's step equals its
    own ``update``'s bit for bit. Filters are batched as in :func:`predict_filters`.

    Raises:
        ShapeError: lists of different lengths, or empty; what :meth:`ParticleFilter.update` raises
            (ShapeError, DTypeError, DeviceError).

    Shapes:
        states: K of (B_k, N_k, p_k), log_likelihoods: K of (B_k, N_k), generators: K of a generator
        or B_k of them -> K FilterSteps of B_k sequences
    """
    filters, states, lls, generators = list(filters), list(states), list(log_likelihoods), list(generators)
    _check_lists("update_filters", len(filters), filters=filters, states=states, log_likelihoods=lls,
                 generators=generators)
    out: list = [None] * len(filters)
    for group in _groups(filters, states, generators):
        if len(group) == 1:
            k = group[0]
            out[k] = filters[k].update(states[k], lls[k], generators[k])
            continue
        checked = []
        for k in group:
            filters[k]._check_state(states[k])
            checked.append(filters[k]._check_log_likelihood(lls[k], states[k], "log_likelihood"))
        sizes = [states[k].n_sequences for k in group]
        first = filters[group[0]]
        cap = (torch.cat([filters[k]._rls_cap().expand(n) for k, n in zip(group, sizes)])
               if first.settings.rls else None)
        scale = torch.cat([filters[k].mode_scale().expand(n, -1) for k, n in zip(group, sizes)])
        step = first._update(FilterState.cat([states[k] for k in group]), torch.cat(checked),
                             _generators([generators[k] for k in group]), cap, scale)
        for k, (a, b) in zip(group, _bounds(sizes)):
            out[k] = replace(step, **{f: getattr(step, f)[a:b] for f in _STEP_FIELDS if f != "state"},
                             state=step.state[a:b])
    return out
