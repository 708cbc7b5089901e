"""k-means motion phases (paper Sec. 3.3) against a naive pure-Python Lloyd's algorithm."""
from __future__ import annotations

import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.space import KMeans, KMeansResult, NotFittedError, kmeans


def _blobs(n_per: int = 30, p: int = 5, std: float = 0.1, seed: int = 0, dtype=torch.float64):
    """Four well separated blobs (centres 10 apart), shuffled; returns X and the true labels."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor(
        [[10.0 * (i == j) for j in range(p)] for i in range(4)], dtype=dtype
    ) * torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=dtype)[:, None]
    X = torch.cat([c + std * torch.randn(n_per, p, generator=g, dtype=dtype) for c in centres])
    truth = torch.arange(4).repeat_interleave(n_per)
    perm = torch.randperm(X.shape[0], generator=g)
    return X[perm], truth[perm]


def _cloud(T: int = 150, p: int = 3, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(T, p, generator=g, dtype=torch.float64) * torch.tensor([3.0, 1.0, 0.5], dtype=torch.float64)


def _naive_lloyd(points: list[list[float]], centers: list[list[float]], max_iter: int = 1000):
    """Textbook Lloyd's algorithm on Python lists; stops when the assignment no longer changes."""
    labels = None
    for _ in range(max_iter):
        new_labels = []
        for x in points:
            d = [sum((a - b) ** 2 for a, b in zip(x, c)) for c in centers]
            new_labels.append(min(range(len(centers)), key=lambda i: (d[i], i)))
        if new_labels == labels:
            break
        labels = new_labels
        for i in range(len(centers)):
            members = [x for x, l in zip(points, labels) if l == i]
            assert members, "reference run hit an empty cluster; pick other data"
            centers[i] = [sum(col) / len(members) for col in zip(*members)]
    inertia = sum(
        sum((a - b) ** 2 for a, b in zip(x, centers[l])) for x, l in zip(points, labels)
    )
    return centers, labels, inertia


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inertia_not_above_naive_lloyd_from_same_init(seed):
    X = _cloud(seed=seed)
    g = torch.Generator().manual_seed(100 + seed)
    init = X[torch.randperm(X.shape[0], generator=g)[:4]].clone()
    res = kmeans(X, k=4, init_centers=init, tol=0.0)
    ref_c, ref_l, ref_inertia = _naive_lloyd(X.tolist(), init.tolist())
    assert res.inertia <= ref_inertia * (1 + 1e-12) + 1e-12
    assert res.labels.tolist() == ref_l
    torch.testing.assert_close(res.centers, torch.tensor(ref_c, dtype=X.dtype), atol=1e-12, rtol=0)
    assert res.converged


def test_restarts_keep_the_best_run():
    X = _cloud(T=200, seed=3)
    # the ten restarts of one call are the ten single runs drawn one after another from the same generator
    g = torch.Generator().manual_seed(5)
    singles = [kmeans(X, k=6, n_init=1, generator=g).inertia for _ in range(10)]
    many = kmeans(X, k=6, n_init=10, generator=torch.Generator().manual_seed(5))
    assert min(singles) < singles[0]  # the data make the restarts matter
    assert many.inertia == min(singles)


def test_same_generator_seed_gives_identical_result():
    X = _cloud(T=200, seed=4)
    a = kmeans(X, k=4, generator=torch.Generator().manual_seed(11))
    b = kmeans(X, k=4, generator=torch.Generator().manual_seed(11))
    assert torch.equal(a.centers, b.centers) and torch.equal(a.labels, b.labels)
    assert a.inertia == b.inertia and a.n_iter == b.n_iter
    # no generator: reproducible too (a fixed default seed, not the global RNG)
    assert torch.equal(kmeans(X, k=4).centers, kmeans(X, k=4).centers)


def test_global_rng_untouched():
    X = _cloud()
    torch.manual_seed(1234)
    state = torch.get_rng_state()
    kmeans(X, k=4, generator=torch.Generator().manual_seed(0))
    kmeans(X, k=4)
    assert torch.equal(state, torch.get_rng_state())


def test_well_separated_blobs_recovered_exactly(device, dtype):
    X, truth = _blobs(dtype=dtype)
    X = X.to(device)
    res = kmeans(X, k=4, generator=torch.Generator().manual_seed(0))
    assert isinstance(res, KMeansResult)
    assert res.centers.shape == (4, 5) and res.labels.shape == (X.shape[0],)
    assert res.labels.dtype == torch.int64 and res.labels.device.type == device.type
    labels = res.labels.cpu()
    # the partitions coincide: each found cluster is exactly one true blob
    mapping = {}
    for l, t in zip(labels.tolist(), truth.tolist()):
        assert mapping.setdefault(l, t) == t
    assert sorted(mapping.values()) == [0, 1, 2, 3]
    for l, t in mapping.items():
        blob_mean = X.cpu()[truth == t].mean(0)
        torch.testing.assert_close(res.centers.cpu()[l], blob_mean)
    inertia = sum(float((X.cpu()[truth == t] - X.cpu()[truth == t].mean(0)).square().sum()) for t in range(4))
    assert res.inertia == pytest.approx(inertia, rel=1e-4 if dtype == torch.float32 else 1e-10)


def test_centres_are_cluster_means_and_key_frames_are_training_frames():
    X = _cloud(T=180, seed=5)
    res = kmeans(X, k=4, generator=torch.Generator().manual_seed(2))
    for i in range(4):
        torch.testing.assert_close(res.centers[i], X[res.labels == i].mean(0), atol=1e-12, rtol=0)
    assert res.key_frame_indices.shape == (4,) and res.key_frames.shape == (4, 3)
    for i in range(4):
        j = int(res.key_frame_indices[i])
        assert torch.equal(res.key_frames[i], X[j])
        # brute force: no training frame is closer to centre i
        dists = [float((X[t] - res.centers[i]).square().sum()) for t in range(X.shape[0])]
        assert dists[j] == min(dists)
    # the reported inertia is the one of the reported labels
    ref = sum(float((X[t] - res.centers[res.labels[t]]).square().sum()) for t in range(X.shape[0]))
    assert res.inertia == pytest.approx(ref, rel=1e-12)


def test_empty_cluster_reseeded_at_farthest_point():
    X = _cloud(T=60, seed=6)
    init = torch.cat([X[:3].clone(), torch.full((1, 3), 1e6, dtype=X.dtype)])
    one = kmeans(X, k=4, init_centers=init, max_iter=1)
    # after one iteration the empty 4th cluster sits on the frame farthest from its nearest centre
    d = torch.stack([(X - c).square().sum(-1) for c in init[:3]], dim=1).min(dim=1).values
    assert torch.equal(one.centers[3], X[int(d.argmax())])
    full = kmeans(X, k=4, init_centers=init)
    assert sorted(set(full.labels.tolist())) == [0, 1, 2, 3]
    again = kmeans(X, k=4, init_centers=init)
    assert torch.equal(full.centers, again.centers)


def test_duplicate_points_fewer_distinct_than_k():
    X = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    res = kmeans(X, k=3, generator=torch.Generator().manual_seed(0), max_iter=20)
    assert res.inertia == 0.0
    assert torch.isfinite(res.centers).all()


def test_k_equals_one_is_the_mean():
    X = _cloud(T=40, seed=7)
    res = kmeans(X, k=1)
    torch.testing.assert_close(res.centers[0], X.mean(0))
    assert res.labels.eq(0).all()


# ------------------------------------------------------------------------------------- module


def test_module_fit_predict_and_state_dict(dtype):
    X, _ = _blobs(dtype=dtype)
    km = KMeans(k=4)
    assert km.fit(X, generator=torch.Generator().manual_seed(0)) is km
    assert torch.equal(km.predict(X), km.result.labels)
    batched = km(X[:60].reshape(3, 20, 5))
    assert batched.shape == (3, 20)
    loop = torch.stack(
        [torch.stack([((x - km.centers) ** 2).sum(-1).argmin() for x in row]) for row in X[:60].reshape(3, 20, 5)]
    )
    assert torch.equal(batched, loop)
    fresh = KMeans(k=4)
    fresh.load_state_dict(km.state_dict())
    assert torch.equal(fresh.predict(X), km.predict(X))
    assert torch.equal(fresh.key_frame_indices, km.key_frame_indices)
    assert fresh.centers.dtype == dtype


def test_module_errors():
    with pytest.raises(NotFittedError, match="not fitted"):
        KMeans().predict(torch.zeros(3, 5))
    km = KMeans(k=2).fit(_cloud(T=20))
    with pytest.raises(ShapeError, match=r"X must have shape \(\.\.\., 3\), got \(4, 2\)"):
        km.predict(torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(DTypeError, match="float32 but the k-means model is torch.float64"):
        km.predict(torch.zeros(4, 3))
    with pytest.raises(ConfigError, match="k must be >= 1"):
        KMeans(k=0)


def test_function_errors():
    X = _cloud(T=10)
    with pytest.raises(ConfigError, match="k must be >= 1, got 0"):
        kmeans(X, k=0)
    with pytest.raises(ConfigError, match=r"k=11 clusters need at least 11 frames, got X of shape \(10, 3\)"):
        kmeans(X, k=11)
    with pytest.raises(ConfigError, match="n_init must be >= 1"):
        kmeans(X, n_init=0)
    with pytest.raises(ConfigError, match="max_iter must be >= 1"):
        kmeans(X, max_iter=0)
    with pytest.raises(ConfigError, match="tol must be a float >= 0"):
        kmeans(X, tol=-1.0)
    with pytest.raises(ConfigError, match="k must be an int"):
        kmeans(X, k=2.0)
    bad = X.clone()
    bad[2, 1] = float("inf")
    with pytest.raises(InputError, match="NaN or infinite"):
        kmeans(bad)
    with pytest.raises(ShapeError, match=r"X must have shape \(T, D\), got \(10,\)"):
        kmeans(X[:, 0])
    with pytest.raises(DTypeError, match="floating-point"):
        kmeans(torch.ones(10, 2, dtype=torch.int64))
    with pytest.raises(ShapeError, match=r"init_centers must have shape \(4, 3\), got \(3, 3\)"):
        kmeans(X, k=4, init_centers=X[:3])
    with pytest.raises(InputError, match="init_centers contains NaN"):
        kmeans(X, k=2, init_centers=torch.full((2, 3), float("nan"), dtype=X.dtype))
    with pytest.raises(DTypeError, match="torch.Generator"):
        kmeans(X, generator=0)
