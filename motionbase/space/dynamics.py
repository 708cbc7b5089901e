"""Second-order autoregressive dynamics in the base space (paper Sec. 5.2, eq. 6).

    x_t = M1 x_{t−1} + M2 x_{t−2} + v_t,    v_t ~ N(0, Q)               (paper eq. 6)

No bias term: the base-space coordinates are already centred by the PCA mean. ``M1``, ``M2`` are
learnt by least squares on the regression pairs ``([x_{t−1}, x_{t−2}] → x_t)`` built *inside* each
training sequence (never across the join of two sequences), ``Q`` is the regularised residual
covariance. Two corrections are offered:

* :meth:`AR2Dynamics.fine_tune` — gradient descent (Adam) on the ``k``-step open-loop prediction
  loss, accepting a result only if its one-step error on validation sequences is not worse;
* recursive least squares with forgetting factor ``λ`` (:meth:`AR2Dynamics.reset_rls`,
  :meth:`AR2Dynamics.update`), the paper's "parameters ... corrected in the process of pose
  recovering according to the estimated outcomes".
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from motionbase._validation import broadcast_shapes, check_floating, check_same_device, check_tensor
from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.space.pca import (
    NotFittedError,
    as_sequences,
    check_generator,
    check_int,
    check_like,
    ResizeOnLoad,
)
from motionbase.space.prior import default_floor, regularise_covariance

__all__ = ["AR2Dynamics", "FineTuneReport", "MIN_FRAMES", "resample_sequence", "transition_mean", "noise_log_density"]

#: an AR(2) regression pair needs x_{t−2}, x_{t−1} and x_t.
MIN_FRAMES = 3

#: relative ridge on the noise covariance Q (``reg · tr(Q)/p`` on the diagonal).
NOISE_REG = 1e-6

#: δ of the RLS initialisation ``P_0 = (ZᵀZ + δ I)⁻¹``.
DEFAULT_RLS_DELTA = 1e-6

#: defaults of :meth:`AR2Dynamics.fine_tune`.
DEFAULT_HORIZON = 10
DEFAULT_FINE_TUNE_STEPS = 200
DEFAULT_FINE_TUNE_LR = 1e-3


@dataclass(frozen=True)
class FineTuneReport:
    """Outcome of :meth:`AR2Dynamics.fine_tune`; errors are RMS on the validation sequences.

    Attributes:
        one_step_before, one_step_after: one-step prediction error before / after.
        k_step_before, k_step_after: ``k``-step open-loop error before / after.
        k: horizon of the training loss.
        steps: optimiser steps run.
        accepted: whether a fine-tuned iterate replaced the starting matrices.
        best_step: optimiser step of the kept iterate (0 = the starting matrices).
    """

    one_step_before: float
    one_step_after: float
    k_step_before: float
    k_step_after: float
    k: int
    steps: int
    accepted: bool
    best_step: int


def _pairs(seqs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Regression pairs inside each sequence: ``Z_t = [x_{t−1}, x_{t−2}]``, ``Y_t = x_t``, t >= 2.

    Shapes:
        seqs: [(T_i, p)] -> Z (N, 2p), Y (N, p), N = Σ (T_i − 2)
    """
    Z = torch.cat([torch.cat([s[1:-1], s[:-2]], dim=1) for s in seqs], dim=0)
    Y = torch.cat([s[2:] for s in seqs], dim=0)
    return Z, Y


def _windows(seqs: list[torch.Tensor], k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All windows of ``k + 2`` consecutive frames inside each sequence.

    Sequences shorter than ``k + 2`` frames contribute no window.

    Shapes:
        seqs: [(T_i, p)] -> x_{t−2} (W, p), x_{t−1} (W, p), targets x_t..x_{t+k−1} (W, k, p)
    """
    parts = [s.unfold(0, k + 2, 1).transpose(1, 2) for s in seqs if s.shape[0] >= k + 2]
    if not parts:
        lengths = [int(s.shape[0]) for s in seqs]
        raise ShapeError(
            f"a {k}-step prediction needs a sequence of at least {k + 2} frames, got lengths {lengths}"
        )
    w = torch.cat(parts, dim=0)  # (W, k + 2, p)
    return w[:, 0], w[:, 1], w[:, 2:]


def resample_sequence(x: torch.Tensor, fps: float, new_fps: float) -> torch.Tensor:
    """A sequence sampled at ``fps`` resampled at ``new_fps`` by linear interpolation in time.

    The new samples lie at ``t = 0, 1/new_fps, …`` up to the last sample's time, as
    :meth:`motionbase.mocap.amc.Motion.resample` places them; an integer ratio ``fps / new_fps``
    is plain subsampling.

    Shapes:
        x: (T, p) → (T', p), T' = floor((T − 1) · new_fps / fps) + 1.

    Raises:
        ShapeError: ``x`` not (T, p) with T ≥ 1. ConfigError: a rate that is not positive and finite.
    """
    check_tensor(x, "x", shape=("T", "p"))
    if x.shape[0] < 1:
        raise ShapeError(f"x needs at least one frame, got shape {tuple(x.shape)}")
    for name, v in (("fps", fps), ("new_fps", new_fps)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < float("inf"):
            raise ConfigError(f"{name} must be a positive finite number, got {v!r}")
    ratio = fps / new_fps
    if abs(ratio - round(ratio)) < 1e-9:
        return x[:: int(round(ratio))].clone()
    T = x.shape[0]
    t_new = torch.arange(0, (T - 1) / fps + 1e-12, 1.0 / new_fps, dtype=torch.float64)
    pos = t_new * fps
    i0 = pos.floor().long().clamp(max=T - 1)
    i1 = (i0 + 1).clamp(max=T - 1)
    w = (pos - i0.to(pos.dtype)).unsqueeze(-1).to(x.dtype).to(x.device)
    i0, i1 = i0.to(x.device), i1.to(x.device)
    # x(t) = (1 − w) x_{i0} + w x_{i1}
    return (1 - w) * x[i0] + w * x[i1]


def transition_mean(M: torch.Tensor, x_prev: torch.Tensor, x_prev2: torch.Tensor) -> torch.Tensor:
    """The AR(2) transition mean ``M1 x_{t−1} + M2 x_{t−2}`` with the matrices stacked as
    ``M = [M1 M2]`` (one pair, or one per sequence, as the particle filter keeps them).

    Shapes:
        M: (..., p, 2p); x_prev, x_prev2: (..., N, p) -> (..., N, p)
    """
    # E[x_t] = [M1 M2] [x_{t−1}; x_{t−2}]                                 (paper eq. 6)
    return torch.matmul(torch.cat([x_prev, x_prev2], dim=-1), M.transpose(-1, -2))


def noise_log_density(v: torch.Tensor, noise_tril: torch.Tensor) -> torch.Tensor:
    """``log N(v; 0, L Lᵀ)`` up to its constant, over the last dimension: the AR(2) transition
    density of a residual ``v_t = x_t − M1 x_{t−1} − M2 x_{t−2}`` under the noise factor ``L``.

    Shapes:
        v: (..., p), noise_tril: (p, p) lower triangular -> (...)
    """
    # ‖L⁻¹ v‖² by a triangular solve;  log N(v; 0, L Lᵀ) = −½ ‖L⁻¹ v‖² + const
    z = torch.linalg.solve_triangular(noise_tril, v.reshape(-1, v.shape[-1]).T, upper=False).T
    return -0.5 * z.pow(2).sum(-1).reshape(v.shape[:-1])


def _check_unit_interval(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value <= 1.0:
        raise ConfigError(f"{name} must be a float in (0, 1], got {value!r}")
    return float(value)


def _check_positive(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ConfigError(f"{name} must be a float > 0, got {value!r}")
    return float(value)


class AR2Dynamics(ResizeOnLoad):
    """AR(2) model of paper eq. 6, ``x_t = M1 x_{t−1} + M2 x_{t−2} + v_t``, ``v_t ~ N(0, Q)``.

    Learnables (``nn.Parameter``): ``M1``, ``M2`` (p, p). Buffers: ``noise_cov`` ``Q`` (p, p);
    ``normal_matrix`` (2p, 2p), the ``ZᵀZ`` of the last least-squares fit (RLS starts from it);
    ``rls_P`` (2p, 2p) the RLS inverse-information matrix, empty until :meth:`reset_rls`;
    ``fitted`` (bool). ``forward`` is :meth:`predict`.

    State dicts: ``load_state_dict`` into a fresh ``AR2Dynamics(p)`` restores everything (the
    RLS state included); a never-fitted model first takes the checkpoint's dtype.

    Build with ``AR2Dynamics(p)`` and :meth:`fit`, or with explicit ``M1``, ``M2``, ``noise_cov``.

    Args:
        dim: base-space dimension ``p``.
        M1, M2: optional (p, p) matrices; with ``noise_cov`` they make a ready model.
        noise_cov: optional (p, p) symmetric positive definite ``Q``.
        forgetting: RLS forgetting factor ``λ`` in (0, 1] (1 = ordinary least squares).

    Shapes:
        predict: x_prev (..., p), x_prev2 (..., p) -> (..., p)
        rollout: (..., p), (..., p) -> (..., steps, p)
    """

    _resizable = ("rls_P",)

    noise_cov: torch.Tensor
    normal_matrix: torch.Tensor
    rls_P: torch.Tensor
    fitted: torch.Tensor

    def __init__(
        self,
        dim: int,
        M1: torch.Tensor | None = None,
        M2: torch.Tensor | None = None,
        noise_cov: torch.Tensor | None = None,
        forgetting: float = 1.0,
    ):
        super().__init__()
        p = check_int(dim, "dim", 1)
        self.forgetting = _check_unit_interval(forgetting, "forgetting")
        given = [a is not None for a in (M1, M2, noise_cov)]
        if any(given) and not all(given):
            raise ConfigError("AR2Dynamics needs all of M1, M2 and noise_cov, or none of them")
        if all(given):
            for n, t in (("M1", M1), ("M2", M2), ("noise_cov", noise_cov)):
                check_tensor(t, n, shape=(p, p))
                check_floating(t, n)
                if t.dtype != M1.dtype:
                    raise DTypeError(f"{n} has dtype {t.dtype} but M1 has {M1.dtype}")
                if not bool(torch.isfinite(t).all()):
                    raise InputError(f"{n} contains NaN or infinite values")
            check_same_device(("M1", M1), ("M2", M2), ("noise_cov", noise_cov))
            sym = 0.5 * (noise_cov + noise_cov.transpose(0, 1))
            if int(torch.linalg.cholesky_ex(sym).info) != 0:
                raise InputError("noise_cov must be symmetric positive definite")
            m1, m2, q, fitted = M1.detach().clone(), M2.detach().clone(), sym.detach().clone(), True
        else:
            m1, m2, q, fitted = torch.zeros(p, p), torch.zeros(p, p), torch.zeros(p, p), False
        self.M1 = nn.Parameter(m1)
        self.M2 = nn.Parameter(m2)
        self.register_buffer("noise_cov", q)
        self.register_buffer("normal_matrix", torch.zeros(2 * p, 2 * p, dtype=q.dtype, device=q.device))
        self.register_buffer("rls_P", torch.zeros(0, 0, dtype=q.dtype, device=q.device))
        self.register_buffer("fitted", torch.tensor(fitted, device=q.device))

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        # a never-fitted model has no meaningful dtype yet: adopt the checkpoint's (as the empty
        # buffers of BaseSpace / MixturePrior do), so a float64 model loads as float64
        stored = state_dict.get(prefix + "M1")
        if not self.is_fitted and isinstance(stored, torch.Tensor) and stored.is_floating_point():
            self.to(dtype=stored.dtype)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )

    # ---------------------------------------------------------------- attributes
    @property
    def dim(self) -> int:
        """Base-space dimension ``p``."""
        return int(self.M1.shape[0])

    @property
    def is_fitted(self) -> bool:
        """Whether M1, M2, Q are set (by :meth:`fit`, the constructor or ``load_state_dict``)."""
        return bool(self.fitted)

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                "this AR2Dynamics is not fitted yet; call fit(sequences) or load_state_dict(...) first"
            )

    @property
    def noise_scale_tril(self) -> torch.Tensor:
        """Cholesky factor of ``Q``, shape (p, p)."""
        self._require_fitted()
        return torch.linalg.cholesky(self.noise_cov)

    def _sequences(self, sequences, name: str) -> list[torch.Tensor]:
        seqs = as_sequences(sequences, name, dim=self.dim, min_frames=MIN_FRAMES)
        return seqs

    # ---------------------------------------------------------------- fitting
    def _residual_cov(self, Z: torch.Tensor, Y: torch.Tensor, W: torch.Tensor, floor: float, reg: float) -> torch.Tensor:
        N, two_p = Z.shape
        R = Y - Z @ W
        # Q = Σ_t v_t v_tᵀ / (N − 2p),  v_t = x_t − M1 x_{t−1} − M2 x_{t−2}
        Q = R.transpose(0, 1) @ R / (N - two_p)
        return regularise_covariance(0.5 * (Q + Q.transpose(0, 1)), reg, floor)

    def fit(
        self,
        sequences: torch.Tensor | Sequence[torch.Tensor],
        reg: float = NOISE_REG,
        min_var: float | None = None,
    ) -> "AR2Dynamics":
        """Least-squares M1, M2 and residual covariance Q from training sequences.

        Pairs are built inside each sequence only. The module moves to the data's dtype and device.
        The RLS state is cleared (call :meth:`reset_rls` to start online correction).

        Args:
            sequences: (T, p) tensor or list of (T_i, p) tensors, each with T_i >= 3.
            reg: relative ridge on Q. min_var: absolute diagonal floor of Q (default ``reg ·`` mean
                per-dimension variance of the data ``+ eps``).

        Raises:
            ShapeError: wrong p, a sequence shorter than 3 frames, or not more than ``2p`` pairs.

        Shapes:
            sequences: (T, p) or [(T_i, p)]
        """
        seqs = self._sequences(sequences, "sequences")
        if isinstance(reg, bool) or not isinstance(reg, (int, float)) or not reg >= 0:
            raise ConfigError(f"reg must be a float >= 0, got {reg!r}")
        if min_var is not None:
            _check_positive(min_var, "min_var")
        p = self.dim
        Z, Y = _pairs(seqs)
        N = Z.shape[0]
        if N <= 2 * p:
            raise ShapeError(
                f"fitting a {p}-D AR(2) model needs more than 2p = {2 * p} regression pairs, got {N} "
                f"from sequence lengths {[int(s.shape[0]) for s in seqs]}"
            )
        # [M1 M2]ᵀ = argmin_W ‖Y − Z W‖²,  Z = [x_{t−1}, x_{t−2}],  Y = x_t
        # (on the CPU by SVD, gelsd: LAPACK's default there, pivoted QR, gives other round-off from one
        # call to the next, and so a model trained twice from one config would differ)
        W = torch.linalg.lstsq(Z, Y, driver="gelsd" if Z.device.type == "cpu" else None).solution  # (2p, p)
        floor = default_floor(torch.cat(seqs, dim=0), reg, min_var)
        Q = self._residual_cov(Z, Y, W, floor, reg)
        self.to(device=Z.device, dtype=Z.dtype)
        with torch.no_grad():
            self.M1.copy_(W[:p].transpose(0, 1))
            self.M2.copy_(W[p:].transpose(0, 1))
        self.noise_cov = Q
        self.normal_matrix = Z.transpose(0, 1) @ Z
        self.rls_P = Z.new_zeros(0, 0)
        self.fitted = torch.tensor(True, device=Z.device)
        return self

    # ---------------------------------------------------------------- prediction
    def _check_pair(self, a: torch.Tensor, an: str, b: torch.Tensor, bn: str) -> None:
        self._require_fitted()
        for t, n in ((a, an), (b, bn)):
            check_tensor(t, n, trailing=(self.dim,))
            check_like(t, n, self.noise_cov, "AR(2) model")
        try:
            broadcast_shapes(a.shape, b.shape)
        except ShapeError:
            raise ShapeError(
                f"{an} {tuple(a.shape)} and {bn} {tuple(b.shape)} do not broadcast together"
            ) from None

    def predict(self, x_prev: torch.Tensor, x_prev2: torch.Tensor) -> torch.Tensor:
        """Mean prediction ``M1 x_{t−1} + M2 x_{t−2}``.

        Args:
            x_prev: x_{t−1}. x_prev2: x_{t−2} (broadcastable shapes).

        Shapes:
            x_prev: (..., p), x_prev2: (..., p) -> (..., p)
        """
        self._check_pair(x_prev, "x_prev", x_prev2, "x_prev2")
        # E[x_t] = M1 x_{t−1} + M2 x_{t−2}                                  (paper eq. 6)
        return x_prev @ self.M1.transpose(0, 1) + x_prev2 @ self.M2.transpose(0, 1)

    def forward(self, x_prev: torch.Tensor, x_prev2: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`predict`.

        Shapes:
            x_prev: (..., p), x_prev2: (..., p) -> (..., p)
        """
        return self.predict(x_prev, x_prev2)

    def sample(self, x_prev: torch.Tensor, x_prev2: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A draw of ``x_t`` from eq. 6 (mean prediction plus ``v_t ~ N(0, Q)``).

        Shapes:
            x_prev: (..., p), x_prev2: (..., p) -> (..., p)
        """
        mean = self.predict(x_prev, x_prev2)
        check_generator(generator)
        eps = torch.randn(mean.shape, generator=generator, device=generator.device, dtype=torch.float64).to(mean.dtype)
        # x_t = M1 x_{t−1} + M2 x_{t−2} + v_t,  v_t = L_Q ε               (paper eq. 6)
        return mean + eps.to(mean.device) @ self.noise_scale_tril.transpose(0, 1)

    def noise_tril(self, scale: float = 1.0) -> torch.Tensor:
        """The process noise's factor ``s · chol(Q)`` (detached), for a noise scaled by ``s``.

        Shapes:
            -> (p, p)
        """
        # L = s · chol(Q)
        return scale * self.noise_scale_tril.detach()

    def log_density(self, x_t: torch.Tensor, x_prev: torch.Tensor, x_prev2: torch.Tensor,
                    scale: float = 1.0) -> torch.Tensor:
        """``log p(x_t | x_{t−1}, x_{t−2})`` up to its constant (eq. 6 with the noise scaled by ``s``).

        Shapes:
            x_t, x_prev, x_prev2: (..., p) (broadcastable) -> (...)
        """
        self._check_pair(x_prev, "x_prev", x_prev2, "x_prev2")
        mean = self.predict(x_prev, x_prev2)
        self._check_pair(x_t, "x_t", mean, "the prediction")
        # v_t = x_t − M1 x_{t−1} − M2 x_{t−2} ~ N(0, s² Q)
        return noise_log_density(x_t - mean, self.noise_tril(scale))

    def rollout(
        self,
        x0: torch.Tensor,
        x1: torch.Tensor,
        steps: int,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Open-loop roll-out from ``x0 = x_{t−2}``, ``x1 = x_{t−1}``: the next ``steps`` states.

        Deterministic (mean predictions fed back) without a generator, sampled with one.

        Shapes:
            x0: (..., p), x1: (..., p) -> (..., steps, p)
        """
        check_int(steps, "steps", 1)
        self._check_pair(x1, "x1", x0, "x0")
        out = []
        a, b = x0, x1
        for _ in range(steps):
            c = self.predict(b, a) if generator is None else self.sample(b, a, generator)
            out.append(c)
            a, b = b, c
        return torch.stack(out, dim=-2)

    def _window_rmse(self, windows, horizon_only: bool = True) -> torch.Tensor:
        prev2, prev, targets = windows
        pred = self.rollout(prev2, prev, targets.shape[1])
        err = pred[:, -1] - targets[:, -1] if horizon_only else pred - targets
        return err.square().mean().sqrt()

    def prediction_error(self, sequences: torch.Tensor | Sequence[torch.Tensor], k: int = 1) -> float:
        """RMS error of the ``k``-step open-loop prediction over all windows inside the sequences.

        For every ``t`` with ``x_{t−2}, ..., x_{t+k−1}`` inside one sequence, roll the mean model out
        ``k`` steps from ``(x_{t−2}, x_{t−1})`` and compare the last prediction with ``x_{t+k−1}``:
        ``sqrt(mean over windows and coordinates of (x̂ − x)²)``.

        Shapes:
            sequences: (T, p) or [(T_i, p)] -> float
        """
        self._require_fitted()
        check_int(k, "k", 1)
        seqs = self._sequences(sequences, "sequences")
        with torch.no_grad():
            return float(self._window_rmse(_windows(seqs, k)).item())

    # ---------------------------------------------------------------- fine-tuning
    def fine_tune(
        self,
        sequences: torch.Tensor | Sequence[torch.Tensor],
        k: int = DEFAULT_HORIZON,
        steps: int = DEFAULT_FINE_TUNE_STEPS,
        lr: float = DEFAULT_FINE_TUNE_LR,
        val_sequences: torch.Tensor | Sequence[torch.Tensor] | None = None,
        reg: float = NOISE_REG,
        min_var: float | None = None,
    ) -> FineTuneReport:
        """Adam on the ``k``-step open-loop loss; never worsens the validation one-step error.

        Loss: mean over windows, horizons ``1..k`` and coordinates of the squared roll-out error on
        ``sequences``. After every step the validation errors are measured (on ``val_sequences``,
        default ``sequences``); the kept iterate is the one with the lowest validation ``k``-step
        error among those whose validation one-step error is not above the starting one. If no
        iterate qualifies the starting matrices (e.g. the least-squares solution) are kept. When an
        iterate is accepted, ``Q`` is re-estimated from its one-step residuals on ``sequences``
        (regularised with ``reg`` / ``min_var`` as in :meth:`fit`).

        Shapes:
            sequences, val_sequences: (T, p) or [(T_i, p)]
        """
        self._require_fitted()
        check_int(k, "k", 1)
        check_int(steps, "steps", 1)
        lr = _check_positive(lr, "lr")
        if isinstance(reg, bool) or not isinstance(reg, (int, float)) or not reg >= 0:
            raise ConfigError(f"reg must be a float >= 0, got {reg!r}")
        if min_var is not None:
            _check_positive(min_var, "min_var")
        seqs = self._sequences(sequences, "sequences")
        vals = seqs if val_sequences is None else self._sequences(val_sequences, "val_sequences")
        train_w = _windows(seqs, k)
        val_1, val_k = _windows(vals, 1), _windows(vals, k)
        p = self.dim
        with torch.no_grad():
            one0 = float(self._window_rmse(val_1).item())
            k0 = float(self._window_rmse(val_k).item())
        start = (self.M1.detach().clone(), self.M2.detach().clone())
        best_k, best_state, best_step = k0, start, 0
        flags = (self.M1.requires_grad, self.M2.requires_grad)
        self.M1.requires_grad_(True)
        self.M2.requires_grad_(True)
        opt = torch.optim.Adam([self.M1, self.M2], lr=lr)
        try:
            with torch.enable_grad():
                for step in range(1, steps + 1):
                    opt.zero_grad()
                    loss = self._window_rmse(train_w, horizon_only=False).square()
                    loss.backward()
                    opt.step()
                    with torch.no_grad():
                        e1 = float(self._window_rmse(val_1).item())
                        ek = float(self._window_rmse(val_k).item())
                    if e1 <= one0 and ek < best_k:
                        best_k, best_step = ek, step
                        best_state = (self.M1.detach().clone(), self.M2.detach().clone())
        finally:
            self.M1.requires_grad_(flags[0])
            self.M2.requires_grad_(flags[1])
            self.M1.grad = None
            self.M2.grad = None
        with torch.no_grad():
            self.M1.copy_(best_state[0])
            self.M2.copy_(best_state[1])
            accepted = best_step > 0
            if accepted and sum(int(s.shape[0]) - 2 for s in seqs) > 2 * p:
                Z, Y = _pairs(seqs)
                W = torch.cat([self.M1, self.M2], dim=1).transpose(0, 1)
                floor = default_floor(torch.cat(seqs, dim=0), reg, min_var)
                self.noise_cov = self._residual_cov(Z, Y, W, floor, reg)
            one1 = float(self._window_rmse(val_1).item())
            k1 = float(self._window_rmse(val_k).item())
        return FineTuneReport(
            one_step_before=one0, one_step_after=one1, k_step_before=k0, k_step_after=k1,
            k=k, steps=steps, accepted=accepted, best_step=best_step,
        )

    # ---------------------------------------------------------------- recursive least squares
    def reset_rls(self, delta: float = DEFAULT_RLS_DELTA, forgetting: float | None = None) -> "AR2Dynamics":
        """Start recursive least squares at the current ``[M1 M2]`` with ``P_0 = (ZᵀZ + δ I)⁻¹``.

        ``ZᵀZ`` is the normal matrix of the last :meth:`fit` (zero for a model built from explicit
        matrices, giving the cold start ``P_0 = I / δ``). After a fit, RLS with ``λ = 1`` then
        continues the batch least-squares solution exactly (up to ``δ``).

        Args:
            delta: ridge ``δ > 0``.
            forgetting: new forgetting factor ``λ`` in (0, 1] (keeps the current one when None).

        Shapes:
            rls_P: -> (2p, 2p)
        """
        self._require_fitted()
        delta = _check_positive(delta, "delta")
        if forgetting is not None:
            self.forgetting = _check_unit_interval(forgetting, "forgetting")
        G = self.normal_matrix
        eye = torch.eye(G.shape[0], dtype=G.dtype, device=G.device)
        # P_0 = (ZᵀZ + δ I)⁻¹
        P = torch.cholesky_inverse(torch.linalg.cholesky(G + delta * eye))
        self.rls_P = 0.5 * (P + P.transpose(0, 1))
        return self

    def update(self, x_t: torch.Tensor, x_prev: torch.Tensor, x_prev2: torch.Tensor) -> torch.Tensor:
        """RLS correction of M1, M2 (in place, no autograd) from observed triples, applied in order.

        With ``z = [x_{t−1}, x_{t−2}]``, ``W = [M1 M2]`` and forgetting factor ``λ``:
        ``k = P z / (λ + zᵀ P z)``, ``e = x_t − W z``, ``W ← W + e kᵀ``, ``P ← (P − k zᵀ P) / λ``.

        Args:
            x_t, x_prev, x_prev2: (p,) one triple, or (n, p) ``n`` triples applied one after the
                other (one model, not a batch of independent models).

        Returns:
            the a-priori innovations ``e`` (same shape as ``x_t``).

        Raises:
            NotFittedError: :meth:`reset_rls` was not called. ShapeError: shapes differ or not
            (p,) / (n, p).

        Shapes:
            x_t, x_prev, x_prev2: (p,) or (n, p) -> same
        """
        self._require_fitted()
        if self.rls_P.numel() == 0:
            raise NotFittedError("the RLS state is not initialised; call reset_rls() first")
        p = self.dim
        for t, n in ((x_t, "x_t"), (x_prev, "x_prev"), (x_prev2, "x_prev2")):
            check_tensor(t, n, trailing=(p,))
            if t.ndim > 2:
                raise ShapeError(f"{n} must have shape (p,) or (n, p) with p={p}, got {tuple(t.shape)}")
            check_like(t, n, self.noise_cov, "AR(2) model")
        if not (x_t.shape == x_prev.shape == x_prev2.shape):
            raise ShapeError(
                f"x_t {tuple(x_t.shape)}, x_prev {tuple(x_prev.shape)} and x_prev2 "
                f"{tuple(x_prev2.shape)} must have one shape"
            )
        single = x_t.ndim == 1
        xt, xp, xpp = (t.reshape(-1, p) for t in (x_t, x_prev, x_prev2))
        lam = self.forgetting
        innovations = []
        with torch.no_grad():
            W = torch.cat([self.M1, self.M2], dim=1)  # (p, 2p)
            P = self.rls_P
            for i in range(xt.shape[0]):
                z = torch.cat([xp[i], xpp[i]])
                Pz = P @ z
                # k = P z / (λ + zᵀ P z)
                gain = Pz / (lam + z @ Pz)
                # e = x_t − W z
                e = xt[i] - W @ z
                # W ← W + e kᵀ
                W = W + torch.outer(e, gain)
                # P ← (P − k zᵀ P) / λ
                P = (P - torch.outer(gain, Pz)) / lam
                P = 0.5 * (P + P.transpose(0, 1))
                innovations.append(e)
            self.M1.copy_(W[:, :p])
            self.M2.copy_(W[:, p:])
            self.rls_P = P
        out = torch.stack(innovations)
        return out[0] if single else out

    def extra_repr(self) -> str:
        return f"dim={self.dim}, forgetting={self.forgetting}, fitted={self.is_fitted}"
