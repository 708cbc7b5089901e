"""motionbase.space: the compact base space and the models that live in it (paper Sec. 3 and 5).

- :class:`BaseSpace` — PCA of pose vectors, ``X = X_m + x Θ_p`` (eq. 1).
- :func:`kmeans` / :class:`KMeans` — motion phases and key frames (Sec. 3.3).
- :class:`MixturePrior` — Gaussian mixture prior ``p(x) = Σ ω_i N(x; x_ci, Σ_i)`` (eq. 4).
- :class:`AR2Dynamics` — ``x_t = M1 x_{t−1} + M2 x_{t−2} + v_t`` (eq. 6) with fine-tuning and RLS.

These modules work on generic ``(T, D)`` / ``(T, p)`` tensors and import nothing from the mocap or
body packages.
"""
from motionbase.space.dynamics import AR2Dynamics, FineTuneReport, noise_log_density, resample_sequence, transition_mean
from motionbase.space.kmeans import KMeans, KMeansResult, kmeans
from motionbase.space.pca import BaseSpace, NotFittedError
from motionbase.space.prior import EMResult, MixturePrior, fit_em, regularise_covariance

__all__ = [
    "BaseSpace",
    "NotFittedError",
    "kmeans",
    "KMeans",
    "KMeansResult",
    "MixturePrior",
    "EMResult",
    "fit_em",
    "regularise_covariance",
    "AR2Dynamics",
    "FineTuneReport",
    "resample_sequence",
    "transition_mean",
    "noise_log_density",
]
