"""Gaussian mixture prior over the base space (paper Sec. 5.1, eq. 4).

    p(x) = Σ_i ω_i · N(x; x_ci, Σ_i)                                    (paper eq. 4)

with one component per motion phase (k-means cluster, ``c = 4``): ``ω_i = |C_i| / T``, ``x_ci`` the
cluster mean and ``Σ_i`` the cluster covariance. Cluster covariances can be singular (a cluster of
one frame, or frames on a line), so every covariance gets a ridge on its diagonal,

    Σ_i ← Σ_i + (reg · tr(Σ_i) / p + floor) · I,

``reg`` relative (:data:`DEFAULT_REG`) and ``floor`` absolute (``min_var``; by default ``reg`` times
the mean per-dimension variance of all frames, plus the dtype's machine epsilon).

Sampling never touches the global RNG: :meth:`MixturePrior.sample` and
:meth:`MixturePrior.sample_component` (the auto-initialisation draws ``N`` samples from *each*
single Gaussian) take a ``torch.Generator``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from motionbase._validation import check_floating, check_same_device, check_tensor
from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.space.pca import (
    NotFittedError,
    as_sequences,
    check_generator,
    check_int,
    check_like,
    ResizeOnLoad,
)

__all__ = ["MixturePrior", "EMResult", "fit_em", "regularise_covariance", "DEFAULT_REG"]

#: relative ridge added to every covariance: ``reg · tr(Σ) / p`` on the diagonal.
DEFAULT_REG = 1e-6

#: default number of EM iterations and tolerance on the mean per-frame log-likelihood gain.
DEFAULT_EM_ITERS = 100
DEFAULT_EM_TOL = 1e-6

#: tolerance (relative to the largest entry) for a covariance to count as symmetric.
_SYMMETRY_RTOL = 1e-6

_LOG_2PI = math.log(2.0 * math.pi)


def regularise_covariance(cov: torch.Tensor, reg: float, floor: float | torch.Tensor) -> torch.Tensor:
    """Add ``reg · tr(Σ)/p + floor`` to the diagonal of each covariance (never singular if floor > 0).

    Shapes:
        cov: (..., p, p) -> (..., p, p)
    """
    p = cov.shape[-1]
    eye = torch.eye(p, dtype=cov.dtype, device=cov.device)
    # Σ ← Σ + (reg · tr(Σ)/p + floor) · I
    ridge = reg * cov.diagonal(dim1=-2, dim2=-1).sum(-1) / p + floor
    return cov + ridge[..., None, None] * eye


def default_floor(X: torch.Tensor, reg: float, min_var: float | None) -> float:
    """Absolute diagonal floor: ``min_var`` or ``reg ·`` mean per-dimension variance of X ``+ eps``."""
    if min_var is not None:
        return float(min_var)
    scale = float(X.var(dim=0, unbiased=False).mean().item()) if X.shape[0] > 1 else 0.0
    return reg * scale + torch.finfo(X.dtype).eps


def _check_reg(reg: object, min_var: object) -> None:
    if isinstance(reg, bool) or not isinstance(reg, (int, float)) or not reg >= 0:
        raise ConfigError(f"reg must be a float >= 0, got {reg!r}")
    if min_var is not None and (
        isinstance(min_var, bool) or not isinstance(min_var, (int, float)) or not min_var > 0
    ):
        raise ConfigError(f"min_var must be None or a float > 0, got {min_var!r}")


class MixturePrior(ResizeOnLoad):
    """Gaussian mixture ``p(x) = Σ ω_i N(x; x_ci, Σ_i)`` (paper eq. 4); ``forward`` is :meth:`log_prob`.

    Build it from clusters (:meth:`from_clusters`) or from explicit parameters; a prior built with
    no arguments is empty and can be filled with ``load_state_dict`` (the buffers take the stored
    sizes).

    Buffers:
        weights: (c,) ``ω_i``, non-negative, summing to 1 (given weights are normalised).
        means: (c, p) ``x_ci``.
        covariances: (c, p, p) ``Σ_i``, symmetric positive definite.

    Args:
        weights: (c,) non-negative, finite, positive sum.
        means: (c, p).
        covariances: (c, p, p) symmetric positive definite (symmetrised on the way in).

    Raises:
        ShapeError: inconsistent shapes. InputError: non-finite values, negative weights, a
        covariance that is not symmetric positive definite. DTypeError/DeviceError: mixed.

    Shapes:
        log_prob: (..., p) -> (...)
        sample: -> (n, p)
    """

    _resizable = ("weights", "means", "covariances")

    weights: torch.Tensor
    means: torch.Tensor
    covariances: torch.Tensor

    def __init__(
        self,
        weights: torch.Tensor | None = None,
        means: torch.Tensor | None = None,
        covariances: torch.Tensor | None = None,
    ):
        super().__init__()
        given = [a is not None for a in (weights, means, covariances)]
        if any(given) and not all(given):
            raise ConfigError(
                "MixturePrior needs all of weights, means and covariances, or none of them "
                "(an empty prior for load_state_dict)"
            )
        self.register_buffer("weights", torch.zeros(0))
        self.register_buffer("means", torch.zeros(0, 0))
        self.register_buffer("covariances", torch.zeros(0, 0, 0))
        if all(given):
            w, m, s = self._validate(weights, means, covariances)
            self.weights, self.means, self.covariances = w, m, s

    @staticmethod
    def _validate(weights, means, covariances):
        check_tensor(means, "means", shape=("c", "p"))
        c, p = means.shape
        if c < 1 or p < 1:
            raise ShapeError(f"means must be (c, p) with c, p >= 1, got {tuple(means.shape)}")
        check_tensor(weights, "weights", shape=(c,))
        check_tensor(covariances, "covariances", shape=(c, p, p))
        for n, t in (("weights", weights), ("means", means), ("covariances", covariances)):
            check_floating(t, n)
            if t.dtype != means.dtype:
                raise DTypeError(f"{n} has dtype {t.dtype} but means has {means.dtype}")
            if not bool(torch.isfinite(t).all()):
                raise InputError(f"{n} contains NaN or infinite values")
        check_same_device(("means", means), ("weights", weights), ("covariances", covariances))
        if bool((weights < 0).any()):
            raise InputError(f"weights must be non-negative, got {weights.tolist()}")
        total = weights.sum()
        if not bool(total > 0):
            raise InputError("weights must have a positive sum, got all zeros")
        asym = (covariances - covariances.transpose(-1, -2)).abs().amax()
        if bool(asym > _SYMMETRY_RTOL * covariances.abs().amax().clamp_min(1.0)):
            raise InputError(f"covariances must be symmetric, max |Σ − Σᵀ| = {float(asym):.3g}")
        sym = 0.5 * (covariances + covariances.transpose(-1, -2))
        _, info = torch.linalg.cholesky_ex(sym)
        bad = torch.nonzero(info).flatten().tolist()
        if bad:
            raise InputError(f"covariances of components {bad} are not positive definite")
        return (weights / total).clone(), means.clone(), sym.clone()

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_clusters(
        cls,
        X: torch.Tensor,
        labels: torch.Tensor,
        n_components: int | None = None,
        reg: float = DEFAULT_REG,
        min_var: float | None = None,
    ) -> "MixturePrior":
        """Mixture from a hard clustering: ``ω_i = |C_i|/T``, cluster means and covariances.

        Covariances are the maximum-likelihood (``1/|C_i|``) cluster covariances, regularised by
        :func:`regularise_covariance` so that even a one-frame cluster gives a proper Gaussian.

        Args:
            X: (T, p) frames, float32/float64, finite.
            labels: (T,) integer cluster index of each frame, in ``[0, c)``.
            n_components: ``c``; defaults to ``labels.max() + 1``.
            reg: relative ridge (>= 0).
            min_var: absolute diagonal floor (> 0); default ``reg ·`` mean per-dimension variance
                of X plus the dtype's epsilon.

        Raises:
            ShapeError, DTypeError, InputError (a label out of range, an empty cluster),
            ConfigError (bad reg/min_var/n_components).

        Shapes:
            X: (T, p), labels: (T,) -> prior with c components of dimension p
        """
        (X,) = as_sequences(X, "X")
        T, p = X.shape
        check_tensor(labels, "labels", shape=(T,))
        if labels.is_floating_point() or labels.is_complex() or labels.dtype == torch.bool:
            raise DTypeError(f"labels must be an integer tensor, got {labels.dtype}")
        check_same_device(("X", X), ("labels", labels))
        _check_reg(reg, min_var)
        labels = labels.long()
        lo, hi = int(labels.min().item()), int(labels.max().item())
        c = hi + 1 if n_components is None else check_int(n_components, "n_components", 1)
        if lo < 0 or hi >= c:
            raise InputError(f"labels must lie in [0, {c}), got values in [{lo}, {hi}]")
        counts = torch.bincount(labels, minlength=c)
        empty = torch.nonzero(counts == 0).flatten().tolist()
        if empty:
            raise InputError(f"clusters {empty} have no frames; a Gaussian needs at least one")
        n = counts.to(X.dtype)
        # ω_i = |C_i| / T
        weights = n / T
        # x_ci = mean of C_i
        means = torch.zeros(c, p, dtype=X.dtype, device=X.device).index_add_(0, labels, X) / n[:, None]
        diff = X - means[labels]
        # Σ_i = (1/|C_i|) Σ_{t ∈ C_i} (x_t − x_ci)(x_t − x_ci)ᵀ
        scatter = torch.zeros(c, p, p, dtype=X.dtype, device=X.device).index_add_(
            0, labels, diff[:, :, None] * diff[:, None, :]
        )
        covs = regularise_covariance(scatter / n[:, None, None], reg, default_floor(X, reg, min_var))
        return cls(weights, means, covs)

    def with_weights(self, new_weights: torch.Tensor) -> "MixturePrior":
        """A copy with the same Gaussians and new (normalised) weights (paper Sec. 5.1, step 2).

        ``new_weights`` is converted to the prior's dtype and device, then divided by its sum.

        Shapes:
            new_weights: (c,) -> prior
        """
        self._require_fitted()
        check_tensor(new_weights, "new_weights", shape=(self.n_components,))
        check_floating(new_weights, "new_weights")
        return type(self)(new_weights.to(self.weights), self.means, self.covariances)

    # ---------------------------------------------------------------- attributes
    @property
    def is_fitted(self) -> bool:
        """Whether the prior has parameters."""
        return self.weights.numel() > 0

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                "this MixturePrior is empty; build it with from_clusters(...) or load_state_dict(...)"
            )

    @property
    def n_components(self) -> int:
        """Number of mixture components ``c``."""
        self._require_fitted()
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        """Dimension ``p`` of the base space."""
        self._require_fitted()
        return int(self.means.shape[1])

    @property
    def scale_tril(self) -> torch.Tensor:
        """Cholesky factors ``L_i`` with ``Σ_i = L_i L_iᵀ``, shape (c, p, p)."""
        self._require_fitted()
        return torch.linalg.cholesky(self.covariances)

    def distribution(self) -> MixtureSameFamily:
        """The prior as a ``torch.distributions.MixtureSameFamily`` (for its API; sample with
        :meth:`sample`, which uses an explicit generator, rather than with its ``sample``).

        Shapes:
            batch_shape (), event_shape (p,); its log_prob: (..., p) -> (...)
        """
        self._require_fitted()
        return MixtureSameFamily(
            Categorical(probs=self.weights),
            MultivariateNormal(loc=self.means, scale_tril=self.scale_tril),
        )

    # ---------------------------------------------------------------- densities
    def component_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``log N(x; x_ci, Σ_i)`` of every component.

        Shapes:
            x: (..., p) -> (..., c)
        """
        self._require_fitted()
        check_tensor(x, "x", trailing=(self.dim,))
        check_like(x, "x", self.means, "mixture prior")
        L = self.scale_tril
        diff = (x.unsqueeze(-2) - self.means).unsqueeze(-1)  # (..., c, p, 1)
        z = torch.linalg.solve_triangular(L, diff, upper=False).squeeze(-1)
        maha = z.square().sum(-1)
        logdet = 2.0 * torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
        # log N(x; μ, Σ) = −½ [(x − μ)ᵀ Σ⁻¹ (x − μ) + log|Σ| + p log 2π]
        return -0.5 * (maha + logdet + self.dim * _LOG_2PI)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``log p(x)`` of paper eq. 4 (log-sum-exp over the components).

        Shapes:
            x: (..., p) -> (...)
        """
        comp = self.component_log_prob(x)
        # log p(x) = log Σ_i ω_i N(x; x_ci, Σ_i)                              (paper eq. 4)
        return torch.logsumexp(torch.log(self.weights) + comp, dim=-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`log_prob`.

        Shapes:
            x: (..., p) -> (...)
        """
        return self.log_prob(x)

    # ---------------------------------------------------------------- sampling
    def _normals(self, n: int, generator: torch.Generator) -> torch.Tensor:
        gdev = generator.device
        # drawn in float64 whatever the prior's dtype, so float32 and float64 runs see the same draws
        eps = torch.randn(n, self.dim, generator=generator, device=gdev, dtype=torch.float64)
        return eps.to(self.means.device, self.means.dtype)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` draws from the mixture: a component by its weight, then its Gaussian.

        Args:
            n: number of samples (>= 0).
            generator: the only source of randomness.

        Shapes:
            -> (n, p)
        """
        self._require_fitted()
        check_int(n, "n", 0)
        check_generator(generator)
        if n == 0:
            return self.means.new_zeros(0, self.dim)
        w = self.weights.to(device=generator.device, dtype=torch.float64)
        comp = torch.multinomial(w, n, replacement=True, generator=generator).to(self.means.device)
        eps = self._normals(n, generator)
        # x = x_ci + L_i ε,  i ~ Categorical(ω), ε ~ N(0, I)
        return self.means[comp] + (self.scale_tril[comp] @ eps.unsqueeze(-1)).squeeze(-1)

    def sample_component(self, i: int, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` draws from the single Gaussian ``N(x_ci, Σ_i)`` (paper Sec. 5.1, step 1b).

        Shapes:
            -> (n, p)
        """
        self._require_fitted()
        check_int(i, "i", 0)
        if i >= self.n_components:
            raise ConfigError(f"component index i={i} out of range for a {self.n_components}-component prior")
        check_int(n, "n", 0)
        check_generator(generator)
        eps = self._normals(n, generator)
        # x = x_ci + L_i ε
        return self.means[i] + eps @ self.scale_tril[i].transpose(0, 1)

    # ---------------------------------------------------------------- EM
    def em(
        self,
        X: torch.Tensor,
        n_iter: int = DEFAULT_EM_ITERS,
        tol: float = DEFAULT_EM_TOL,
        reg: float = DEFAULT_REG,
        min_var: float | None = None,
    ) -> "MixturePrior":
        """EM refinement on ``X``; returns a new prior (see :func:`fit_em` for the details).

        Shapes:
            X: (T, p) -> prior
        """
        return fit_em(self, X, n_iter=n_iter, tol=tol, reg=reg, min_var=min_var).prior

    def extra_repr(self) -> str:
        if not self.is_fitted:
            return "empty"
        return f"n_components={self.n_components}, dim={self.dim}"


@dataclass(frozen=True)
class EMResult:
    """Outcome of :func:`fit_em`.

    Attributes:
        prior: the refined :class:`MixturePrior`.
        log_likelihood: mean per-frame log-likelihood of X before the first and after every
            accepted iteration (non-decreasing).
        n_iter: accepted iterations.
        converged: the gain fell below ``tol`` (or an iteration would have lowered the likelihood).
    """

    prior: MixturePrior
    log_likelihood: tuple[float, ...]
    n_iter: int
    converged: bool


def fit_em(
    prior: MixturePrior,
    X: torch.Tensor,
    n_iter: int = DEFAULT_EM_ITERS,
    tol: float = DEFAULT_EM_TOL,
    reg: float = DEFAULT_REG,
    min_var: float | None = None,
) -> EMResult:
    """Expectation–maximisation for the mixture of eq. 4, started from ``prior``.

    E-step: responsibilities ``r_ti ∝ ω_i N(x_t; μ_i, Σ_i)``. M-step: ``ω_i = N_i/T``,
    ``μ_i = Σ_t r_ti x_t / N_i``, ``Σ_i = Σ_t r_ti (x_t − μ_i)(x_t − μ_i)ᵀ / N_i`` regularised as
    in :meth:`MixturePrior.from_clusters`. A component whose responsibility mass vanishes keeps its
    Gaussian. Because the ridge makes the M-step only approximately maximising, an iteration that
    would lower the log-likelihood is not accepted and ends the run, so the recorded
    log-likelihood is non-decreasing. Stops when the gain is below ``tol`` or after ``n_iter``.

    Args:
        prior: starting mixture.
        X: (T, p) frames in the prior's dtype and on its device.
        n_iter: maximal iterations (>= 1).
        tol: minimal gain of the mean per-frame log-likelihood (>= 0).
        reg, min_var: covariance regularisation, as for :meth:`MixturePrior.from_clusters`.

    Shapes:
        X: (T, p) -> EMResult
    """
    prior._require_fitted()
    (X,) = as_sequences(X, "X", dim=prior.dim)
    check_like(X, "X", prior.means, "mixture prior")
    check_int(n_iter, "n_iter", 1)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0:
        raise ConfigError(f"tol must be a float >= 0, got {tol!r}")
    _check_reg(reg, min_var)
    T, p = X.shape
    floor = default_floor(X, reg, min_var)
    tiny = torch.finfo(X.dtype).eps * T

    def loglik(pr: MixturePrior) -> float:
        return float(pr.log_prob(X).mean().item())

    current = prior
    history = [loglik(current)]
    converged = False
    accepted = 0
    for _ in range(n_iter):
        # E-step: r_ti = ω_i N(x_t; μ_i, Σ_i) / Σ_j ω_j N(x_t; μ_j, Σ_j)
        log_joint = torch.log(current.weights) + current.component_log_prob(X)
        resp = torch.softmax(log_joint, dim=-1)  # (T, c)
        # M-step
        nk = resp.sum(0)  # (c,)
        alive = nk > tiny
        safe = torch.where(alive, nk, torch.ones_like(nk))
        means = (resp.transpose(0, 1) @ X) / safe[:, None]
        diff = X.unsqueeze(1) - means  # (T, c, p)
        scatter = torch.einsum("tc,tci,tcj->cij", resp, diff, diff) / safe[:, None, None]
        covs = regularise_covariance(scatter, reg, floor)
        means = torch.where(alive[:, None], means, current.means)
        covs = torch.where(alive[:, None, None], covs, current.covariances)
        candidate = MixturePrior(nk / T, means, covs)
        ll = loglik(candidate)
        if ll < history[-1]:
            converged = True
            break
        gain = ll - history[-1]
        current = candidate
        history.append(ll)
        accepted += 1
        if gain < tol:
            converged = True
            break
    return EMResult(prior=current, log_likelihood=tuple(history), n_iter=accepted, converged=converged)
