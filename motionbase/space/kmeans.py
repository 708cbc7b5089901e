"""Motion phases: k-means clustering of base-space coordinates (paper Sec. 3.3).

The paper partitions the base-space points ``x(t)`` of a training sequence into ``c = 4`` clusters
``C_1..C_4`` (motion phases); their centres ``x_c1..x_c4`` are the key frames of the motion and the
means of the mixture prior (eq. 4). Here the clustering is plain k-means (Lloyd's algorithm) with
k-means++ seeding from an explicit ``torch.Generator``, several restarts (the lowest inertia wins)
and deterministic re-seeding of empty clusters at the farthest point. The "key frame" of a cluster
is reported as the actual training frame nearest its centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, InputError
from motionbase.space.pca import (
    NotFittedError,
    as_sequences,
    check_generator,
    check_int,
    check_like,
    ResizeOnLoad,
)

__all__ = ["KMeansResult", "kmeans", "KMeans", "DEFAULT_SEED"]

#: seed of the generator used when ``kmeans`` is called without one (results are reproducible).
DEFAULT_SEED = 0


@dataclass(frozen=True)
class KMeansResult:
    """Outcome of :func:`kmeans`.

    Attributes:
        centers: (k, p) cluster centres ``x_ci`` (the mean of each cluster's frames).
        labels: (T,) int64 cluster index of every training frame.
        inertia: sum over frames of the squared distance to the nearest centre.
        n_iter: Lloyd iterations run by the kept restart.
        converged: whether the kept restart met the tolerance before ``max_iter``.
        key_frame_indices: (k,) int64 index of the training frame nearest each centre.
        key_frames: (k, p) those frames, ``X[key_frame_indices]``.
    """

    centers: torch.Tensor
    labels: torch.Tensor
    inertia: float
    n_iter: int
    converged: bool
    key_frame_indices: torch.Tensor
    key_frames: torch.Tensor


def _sq_dist(X: torch.Tensor, centers: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean distances of every point to every centre (exact difference form).

    Shapes:
        X: (..., p), centers: (k, p) -> (..., k)
    """
    return (X.unsqueeze(-2) - centers).square().sum(-1)


def _kmeans_plusplus(X: torch.Tensor, k: int, generator: torch.Generator) -> torch.Tensor:
    """k-means++ seeding (Arthur & Vassilvitskii 2007) drawn from ``generator``.

    The first centre is a uniformly chosen frame; each further one is a frame drawn with
    probability proportional to its squared distance to the nearest chosen centre.

    Shapes:
        X: (T, p) -> (k, p)
    """
    T = X.shape[0]
    gdev = generator.device
    first = int(torch.randint(T, (1,), generator=generator, device=gdev).item())
    chosen = [first]
    d2 = (X - X[first]).square().sum(-1)
    for _ in range(1, k):
        # P(frame j) ∝ D(j)², D = distance to the nearest centre chosen so far
        w = d2.to(device=gdev, dtype=torch.float64)
        if not bool(w.sum() > 0):
            # every frame coincides with a chosen centre: draw uniformly among the others
            w = torch.ones(T, dtype=torch.float64, device=gdev)
            w[chosen] = 0.0
        nxt = int(torch.multinomial(w, 1, generator=generator).item())
        chosen.append(nxt)
        d2 = torch.minimum(d2, (X - X[nxt]).square().sum(-1))
    return X[torch.tensor(chosen, device=X.device)].clone()


def _lloyd(
    X: torch.Tensor, centers: torch.Tensor, max_iter: int, tol_abs: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, bool]:
    """Lloyd iterations from ``centers``; returns (centers, labels, min sq. distances, n_iter, converged).

    Shapes:
        X: (T, p), centers: (k, p)
    """
    k = centers.shape[0]
    converged = False
    n_iter = 0
    for it in range(max_iter):
        d2 = _sq_dist(X, centers)
        labels = d2.argmin(dim=1)
        mind2 = d2.gather(1, labels.unsqueeze(1)).squeeze(1)
        counts = torch.bincount(labels, minlength=k)
        sums = torch.zeros_like(centers).index_add_(0, labels, X)
        # x_ci = mean of the frames assigned to cluster i
        new = sums / counts.clamp_min(1).unsqueeze(1).to(X.dtype)
        empty = counts == 0
        n_empty = int(empty.sum().item())
        if n_empty:
            # re-seed empty clusters at the frames farthest from their nearest centre (stable order)
            far = torch.sort(mind2, descending=True, stable=True).indices[:n_empty]
            new[empty] = X[far]
        shift = float((new - centers).square().sum().item())
        centers = new
        n_iter = it + 1
        if shift <= tol_abs:
            converged = True
            break
    d2 = _sq_dist(X, centers)
    labels = d2.argmin(dim=1)
    mind2 = d2.gather(1, labels.unsqueeze(1)).squeeze(1)
    return centers, labels, mind2, n_iter, converged


def kmeans(
    X: torch.Tensor,
    k: int = 4,
    n_init: int = 10,
    max_iter: int = 300,
    tol: float = 1e-6,
    generator: torch.Generator | None = None,
    init_centers: torch.Tensor | None = None,
) -> KMeansResult:
    """k-means clustering of frames into motion phases (paper Sec. 3.3, ``c = 4``).

    Lloyd's algorithm from ``n_init`` k-means++ seedings (drawn from ``generator``; without one a
    fresh generator seeded with :data:`DEFAULT_SEED` is used, so results are reproducible); the
    restart with the lowest inertia is kept. An iteration stops the run when the total squared
    centre shift is ``<= tol · mean_j Var(X[:, j])`` (scikit-learn's relative tolerance). A cluster
    that becomes empty is re-seeded at the frame farthest from its nearest centre.

    Args:
        X: (T, p) frames (base-space coordinates), floating point, finite.
        k: number of clusters, ``1 <= k <= T``.
        n_init: number of k-means++ restarts (ignored when ``init_centers`` is given).
        max_iter: maximal Lloyd iterations per restart.
        tol: relative tolerance on the centre shift (>= 0).
        generator: source of randomness for the seeding (any device).
        init_centers: (k, p) explicit initial centres; one Lloyd run from them, no seeding.

    Returns:
        :class:`KMeansResult`.

    Raises:
        ShapeError: X not (T, p), init_centers not (k, p).
        ConfigError: k < 1, k > T, n_init < 1, max_iter < 1, tol < 0.
        InputError: X or init_centers contain NaN/inf.
        DTypeError: X not floating point, generator not a torch.Generator.

    Shapes:
        X: (T, p) -> centers (k, p), labels (T,), key_frame_indices (k,), key_frames (k, p)
    """
    (X,) = as_sequences(X, "X", dtypes=None)
    T, p = X.shape
    check_int(k, "k", 1)
    if k > T:
        raise ConfigError(f"k={k} clusters need at least {k} frames, got X of shape {tuple(X.shape)}")
    check_int(n_init, "n_init", 1)
    check_int(max_iter, "max_iter", 1)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0:
        raise ConfigError(f"tol must be a float >= 0, got {tol!r}")
    # absolute tolerance: tol × mean per-dimension variance of X
    tol_abs = float(tol) * float(X.var(dim=0, unbiased=False).mean().item())

    if init_centers is not None:
        check_tensor(init_centers, "init_centers", shape=(k, p))
        check_like(init_centers, "init_centers", X, "data X")
        if not bool(torch.isfinite(init_centers).all()):
            raise InputError("init_centers contains NaN or infinite values")
        starts = [init_centers.clone()]
        gen = None
    else:
        gen = (
            torch.Generator().manual_seed(DEFAULT_SEED)
            if generator is None
            else check_generator(generator)
        )
        starts = None

    best = None
    n_runs = 1 if starts is not None else n_init
    for run in range(n_runs):
        c0 = starts[0] if starts is not None else _kmeans_plusplus(X, k, gen)
        centers, labels, mind2, n_iter, converged = _lloyd(X, c0, max_iter, tol_abs)
        inertia = float(mind2.sum().item())
        if best is None or inertia < best[0]:
            best = (inertia, centers, labels, n_iter, converged)

    inertia, centers, labels, n_iter, converged = best
    key_idx = _sq_dist(X, centers).argmin(dim=0)
    return KMeansResult(
        centers=centers,
        labels=labels,
        inertia=inertia,
        n_iter=n_iter,
        converged=converged,
        key_frame_indices=key_idx,
        key_frames=X[key_idx].clone(),
    )


class KMeans(ResizeOnLoad):
    """Thin module around :func:`kmeans`: ``fit`` stores the centres, ``predict`` assigns phases.

    Fitted buffers (saved in the state dict; a fresh instance's ``load_state_dict`` resizes them):
        centers: (k, p) cluster centres.
        key_frames: (k, p) training frames nearest each centre.
        key_frame_indices: (k,) their indices in the training data.

    The full :class:`KMeansResult` of the last ``fit`` is kept in ``result`` (not saved).

    Args:
        k, n_init, max_iter, tol: as for :func:`kmeans`.

    Shapes:
        fit: X (T, p)
        predict: (..., p) -> (...,) int64
    """

    _resizable = ("centers", "key_frames", "key_frame_indices")

    centers: torch.Tensor
    key_frames: torch.Tensor
    key_frame_indices: torch.Tensor

    def __init__(self, k: int = 4, n_init: int = 10, max_iter: int = 300, tol: float = 1e-6):
        super().__init__()
        self.k = check_int(k, "k", 1)
        self.n_init = check_int(n_init, "n_init", 1)
        self.max_iter = check_int(max_iter, "max_iter", 1)
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0:
            raise ConfigError(f"tol must be a float >= 0, got {tol!r}")
        self.tol = float(tol)
        self.result: KMeansResult | None = None
        self.register_buffer("centers", torch.zeros(0, 0))
        self.register_buffer("key_frames", torch.zeros(0, 0))
        self.register_buffer("key_frame_indices", torch.zeros(0, dtype=torch.long))

    @property
    def is_fitted(self) -> bool:
        """Whether the module has centres (from :meth:`fit` or ``load_state_dict``)."""
        return self.centers.numel() > 0

    def fit(
        self,
        X: torch.Tensor,
        generator: torch.Generator | None = None,
        init_centers: torch.Tensor | None = None,
    ) -> "KMeans":
        """Cluster ``X`` with :func:`kmeans` and store the result; returns self.

        Shapes:
            X: (T, p); init_centers: (k, p)
        """
        res = kmeans(
            X, k=self.k, n_init=self.n_init, max_iter=self.max_iter, tol=self.tol,
            generator=generator, init_centers=init_centers,
        )
        self.result = res
        self.centers = res.centers
        self.key_frames = res.key_frames
        self.key_frame_indices = res.key_frame_indices
        return self

    def predict(self, X: torch.Tensor) -> torch.Tensor:
        """Index of the nearest centre of every frame.

        Shapes:
            X: (..., p) -> (...,) int64
        """
        if not self.is_fitted:
            raise NotFittedError("this KMeans is not fitted yet; call fit(X) or load_state_dict(...) first")
        check_tensor(X, "X", trailing=(self.centers.shape[1],))
        check_like(X, "X", self.centers, "k-means model")
        return _sq_dist(X, self.centers).argmin(dim=-1)

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`predict`.

        Shapes:
            X: (..., p) -> (...,) int64
        """
        return self.predict(X)

    def extra_repr(self) -> str:
        return f"k={self.k}, n_init={self.n_init}, max_iter={self.max_iter}, tol={self.tol}"
