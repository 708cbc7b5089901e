"""Gaussian mixture prior (paper eq. 4) against explicit numpy Gaussian formulas."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.space import EMResult, MixturePrior, NotFittedError, fit_em, regularise_covariance
from motionbase.space.prior import DEFAULT_REG

P = 3


def _clusters(seed: int = 0, n=(40, 70, 90), spread: float = 4.0):
    """Three anisotropic Gaussian clusters in 3-D; returns X (T, 3) float64 and labels (T,)."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0, 0.0, 0.0], [spread, 0.0, 1.0], [0.0, spread, -1.0]], dtype=torch.float64)
    parts, labels = [], []
    for i, (c, m) in enumerate(zip(centres, n)):
        A = torch.randn(P, P, generator=g, dtype=torch.float64) * 0.6
        parts.append(c + torch.randn(m, P, generator=g, dtype=torch.float64) @ A)
        labels.append(torch.full((m,), i))
    return torch.cat(parts), torch.cat(labels)


def _np_logsumexp(a: np.ndarray, axis: int = -1) -> np.ndarray:
    m = a.max(axis=axis, keepdims=True)
    return (m + np.log(np.exp(a - m).sum(axis=axis, keepdims=True))).squeeze(axis)


def _np_log_prob(x: np.ndarray, w: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log Σ_i w_i N(x; μ_i, Σ_i), one component at a time with np.linalg."""
    p = x.shape[-1]
    comps = []
    for wi, m, S in zip(w, mu, cov):
        d = x - m
        maha = np.einsum("ni,ij,nj->n", d, np.linalg.inv(S), d)
        _, logdet = np.linalg.slogdet(S)
        comps.append(np.log(wi) - 0.5 * (maha + logdet + p * np.log(2 * np.pi)))
    return _np_logsumexp(np.stack(comps, axis=-1))


def _np_params(prior: MixturePrior):
    return tuple(t.detach().cpu().double().numpy() for t in (prior.weights, prior.means, prior.covariances))


def test_from_clusters_parameters_match_numpy():
    X, labels = _clusters()
    prior = MixturePrior.from_clusters(X, labels)
    Xn, ln = X.numpy(), labels.numpy()
    floor = DEFAULT_REG * Xn.var(axis=0).mean() + np.finfo(np.float64).eps
    for i in range(3):
        pts = Xn[ln == i]
        assert prior.weights[i].item() == pytest.approx(len(pts) / len(Xn), rel=1e-14)
        np.testing.assert_allclose(prior.means[i].numpy(), pts.mean(0), rtol=1e-12, atol=1e-14)
        S = np.cov(pts.T, bias=True)
        S_reg = S + (DEFAULT_REG * np.trace(S) / P + floor) * np.eye(P)
        np.testing.assert_allclose(prior.covariances[i].numpy(), S_reg, rtol=1e-12, atol=1e-14)
    assert prior.n_components == 3 and prior.dim == P


def test_log_prob_matches_numpy(device, dtype):
    X, labels = _clusters(seed=1)
    prior = MixturePrior.from_clusters(X.to(device=device, dtype=dtype), labels.to(device))
    g = torch.Generator().manual_seed(3)
    x = (torch.randn(64, P, generator=g, dtype=torch.float64) * 3).to(device=device, dtype=dtype)
    got = prior.log_prob(x)
    assert got.shape == (64,) and got.dtype == dtype
    ref = _np_log_prob(x.cpu().double().numpy(), *_np_params(prior))
    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(got.cpu().double().numpy(), ref, **tol)
    # and agrees with torch.distributions
    torch.testing.assert_close(prior.distribution().log_prob(x), got, **({} if dtype == torch.float64 else dict(rtol=1e-4, atol=1e-4)))


def test_batched_log_prob_equals_loop():
    X, labels = _clusters(seed=2)
    prior = MixturePrior.from_clusters(X, labels)
    x = torch.randn(2, 5, P, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    got = prior(x)
    assert got.shape == (2, 5)
    loop = torch.stack([torch.stack([prior.log_prob(v) for v in row]) for row in x])
    torch.testing.assert_close(got, loop)
    assert prior.component_log_prob(x).shape == (2, 5, 3)


def test_gradcheck_log_prob():
    X, labels = _clusters(seed=3)
    prior = MixturePrior.from_clusters(X, labels)
    x = torch.randn(4, P, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(prior.log_prob, (x,))


def test_singular_clusters_give_finite_log_prob():
    X, labels = _clusters(seed=4)
    # cluster 3: a single frame; cluster 4: frames on a line (rank-1 covariance)
    line = torch.linspace(0, 1, 10, dtype=torch.float64)[:, None] * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64) + 20
    X2 = torch.cat([X, torch.tensor([[-9.0, -9.0, -9.0]], dtype=torch.float64), line])
    l2 = torch.cat([labels, torch.tensor([3]), torch.full((10,), 4)])
    prior = MixturePrior.from_clusters(X2, l2)
    assert bool((torch.linalg.eigvalsh(prior.covariances) > 0).all())
    lp = prior.log_prob(torch.cat([X2, torch.randn(20, P, dtype=torch.float64) * 30]))
    assert bool(torch.isfinite(lp).all())
    ref = _np_log_prob(X2.numpy(), *_np_params(prior))
    np.testing.assert_allclose(prior.log_prob(X2).numpy(), ref, rtol=1e-8)


def test_sample_moments_within_standard_errors():
    X, labels = _clusters(seed=5, spread=3.0)
    prior = MixturePrior.from_clusters(X, labels)
    n = 100_000
    s = prior.sample(n, torch.Generator().manual_seed(0))
    assert s.shape == (n, P) and s.dtype == torch.float64
    w, mu, cov = (t.numpy() for t in (prior.weights, prior.means, prior.covariances))
    mean = (w[:, None] * mu).sum(0)
    second = sum(wi * (S + np.outer(m, m)) for wi, m, S in zip(w, mu, cov))
    full_cov = second - np.outer(mean, mean)
    sn = s.numpy()
    se_mean = np.sqrt(np.diag(full_cov) / n)
    assert np.all(np.abs(sn.mean(0) - mean) < 5 * se_mean)
    d = sn - sn.mean(0)
    prods = d[:, :, None] * d[:, None, :]
    se_cov = prods.std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(prods.mean(0) - full_cov) < 5 * se_cov + 1e-12)


def test_component_frequencies_match_weights():
    X, labels = _clusters(seed=6, spread=40.0)  # far apart: nearest mean identifies the component
    prior = MixturePrior.from_clusters(X, labels)
    n = 40_000
    s = prior.sample(n, torch.Generator().manual_seed(1))
    nearest = torch.cdist(s, prior.means).argmin(1)
    freq = torch.bincount(nearest, minlength=3).double() / n
    se = torch.sqrt(prior.weights * (1 - prior.weights) / n)
    assert bool(((freq - prior.weights).abs() < 5 * se).all())


@pytest.mark.parametrize("i", [0, 2])
def test_sample_component_moments(i):
    X, labels = _clusters(seed=7)
    prior = MixturePrior.from_clusters(X, labels)
    n = 50_000
    s = prior.sample_component(i, n, torch.Generator().manual_seed(2)).numpy()
    assert s.shape == (n, P)
    mu, S = prior.means[i].numpy(), prior.covariances[i].numpy()
    assert np.all(np.abs(s.mean(0) - mu) < 5 * np.sqrt(np.diag(S) / n))
    d = s - s.mean(0)
    prods = d[:, :, None] * d[:, None, :]
    assert np.all(np.abs(prods.mean(0) - S) < 5 * prods.std(0) / np.sqrt(n) + 1e-12)


def test_same_generator_same_samples_and_global_rng_untouched():
    X, labels = _clusters(seed=8)
    prior = MixturePrior.from_clusters(X, labels)
    torch.manual_seed(99)
    state = torch.get_rng_state()
    a = prior.sample(100, torch.Generator().manual_seed(5))
    b = prior.sample(100, torch.Generator().manual_seed(5))
    c = prior.sample(100, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    a1 = prior.sample_component(1, 7, torch.Generator().manual_seed(5))
    assert torch.equal(a1, prior.sample_component(1, 7, torch.Generator().manual_seed(5)))
    assert torch.equal(state, torch.get_rng_state())
    assert prior.sample(0, torch.Generator()).shape == (0, P)


def test_with_weights_reweights_a_copy():
    X, labels = _clusters(seed=9)
    prior = MixturePrior.from_clusters(X, labels)
    old = prior.weights.clone()
    new = prior.with_weights(torch.tensor([2.0, 0.0, 6.0], dtype=torch.float64))
    torch.testing.assert_close(new.weights, torch.tensor([0.25, 0.0, 0.75], dtype=torch.float64))
    assert torch.equal(prior.weights, old)
    assert torch.equal(new.means, prior.means) and torch.equal(new.covariances, prior.covariances)
    x = torch.randn(10, P, dtype=torch.float64)
    w, mu, cov = _np_params(new)
    keep = w > 0  # a zero weight removes the component from the sum
    ref = _np_log_prob(x.numpy(), w[keep], mu[keep], cov[keep])
    np.testing.assert_allclose(new.log_prob(x).numpy(), ref, rtol=1e-10)
    # a zero-weight component is never sampled
    s = new.sample(2000, torch.Generator().manual_seed(0))
    assert bool(torch.isfinite(s).all())


def _np_em_step(X, w, mu, cov, reg, floor):
    """One EM iteration with numpy (responsibilities, weights, means, regularised covariances)."""
    T, p = X.shape
    logj = np.stack(
        [np.log(wi) + _np_log_prob(X, np.array([1.0]), m[None], S[None]) for wi, m, S in zip(w, mu, cov)], axis=1
    )
    r = np.exp(logj - _np_logsumexp(logj)[:, None])
    nk = r.sum(0)
    new_w = nk / T
    new_mu = (r.T @ X) / nk[:, None]
    new_cov = []
    for i in range(len(w)):
        d = X - new_mu[i]
        S = (r[:, i, None] * d).T @ d / nk[i]
        new_cov.append(S + (reg * np.trace(S) / p + floor) * np.eye(p))
    return new_w, new_mu, np.stack(new_cov)


def test_em_step_matches_numpy():
    X, labels = _clusters(seed=10, spread=2.0)
    prior = MixturePrior.from_clusters(X, labels)
    res = fit_em(prior, X, n_iter=1, tol=0.0)
    assert res.n_iter == 1
    floor = DEFAULT_REG * X.numpy().var(axis=0).mean() + np.finfo(np.float64).eps
    w, mu, cov = _np_em_step(X.numpy(), *_np_params(prior), DEFAULT_REG, floor)
    np.testing.assert_allclose(res.prior.weights.numpy(), w, rtol=1e-10)
    np.testing.assert_allclose(res.prior.means.numpy(), mu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.prior.covariances.numpy(), cov, rtol=1e-10, atol=1e-12)


def test_em_log_likelihood_monotone_and_improves():
    X, _ = _clusters(seed=11, spread=2.0)
    # a poor start: a random partition of the frames
    bad = torch.randint(0, 3, (X.shape[0],), generator=torch.Generator().manual_seed(0))
    start = MixturePrior.from_clusters(X, bad)
    res = fit_em(start, X, n_iter=60, tol=0.0)
    assert isinstance(res, EMResult) and res.n_iter >= 5
    ll = np.array(res.log_likelihood)
    assert len(ll) == res.n_iter + 1
    assert np.all(np.diff(ll) >= 0)
    # the recorded values are the true mean log-likelihoods (independent numpy evaluation)
    Xn = X.numpy()
    assert ll[0] == pytest.approx(_np_log_prob(Xn, *_np_params(start)).mean(), rel=1e-10)
    assert ll[-1] == pytest.approx(_np_log_prob(Xn, *_np_params(res.prior)).mean(), rel=1e-10)
    assert ll[-1] > ll[0] + 0.1
    # the method form returns the same prior
    torch.testing.assert_close(start.em(X, n_iter=60, tol=0.0).means, res.prior.means)


def test_state_dict_round_trip_into_empty_prior():
    X, labels = _clusters(seed=12)
    prior = MixturePrior.from_clusters(X, labels)
    buf = io.BytesIO()
    torch.save(prior.state_dict(), buf)
    buf.seek(0)
    empty = MixturePrior()
    assert not empty.is_fitted
    empty.load_state_dict(torch.load(buf))
    x = torch.randn(5, P, dtype=torch.float64)
    torch.testing.assert_close(empty.log_prob(x), prior.log_prob(x), atol=0, rtol=0)


def test_regularise_covariance_formula():
    S = torch.zeros(2, 3, 3, dtype=torch.float64)
    S[0] = torch.diag(torch.tensor([3.0, 0.0, 0.0], dtype=torch.float64))
    out = regularise_covariance(S, 0.5, 0.25)
    torch.testing.assert_close(out[0].diagonal(), torch.tensor([3.0 + 0.5 + 0.25, 0.75, 0.75], dtype=torch.float64))
    torch.testing.assert_close(out[1], 0.25 * torch.eye(3, dtype=torch.float64))


# ------------------------------------------------------------------------------------- errors


def test_construction_errors():
    eye = torch.eye(2, dtype=torch.float64).expand(2, 2, 2).clone()
    mu = torch.zeros(2, 2, dtype=torch.float64)
    w = torch.tensor([0.5, 0.5], dtype=torch.float64)
    with pytest.raises(ConfigError, match="all of weights, means and covariances"):
        MixturePrior(w, mu)
    with pytest.raises(ShapeError, match=r"weights must have shape \(2\), got \(3,\)"):
        MixturePrior(torch.ones(3, dtype=torch.float64), mu, eye)
    with pytest.raises(ShapeError, match=r"covariances must have shape \(2, 2, 2\)"):
        MixturePrior(w, mu, eye[:, :1])
    with pytest.raises(InputError, match="non-negative"):
        MixturePrior(torch.tensor([-0.5, 1.5], dtype=torch.float64), mu, eye)
    with pytest.raises(InputError, match="positive sum"):
        MixturePrior(torch.zeros(2, dtype=torch.float64), mu, eye)
    bad = eye.clone()
    bad[1] = torch.tensor([[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(InputError, match=r"components \[1\] are not positive definite"):
        MixturePrior(w, mu, bad)
    asym = eye.clone()
    asym[0, 0, 1] = 0.5
    with pytest.raises(InputError, match="symmetric"):
        MixturePrior(w, mu, asym)
    with pytest.raises(DTypeError, match="weights has dtype torch.float32"):
        MixturePrior(w.float(), mu, eye)
    with pytest.raises(InputError, match="means contains NaN"):
        MixturePrior(w, torch.full((2, 2), float("nan"), dtype=torch.float64), eye)


def test_from_clusters_errors():
    X, labels = _clusters()
    with pytest.raises(ShapeError, match=r"labels must have shape \(200\), got \(199,\)"):
        MixturePrior.from_clusters(X, labels[:-1])
    with pytest.raises(DTypeError, match="labels must be an integer tensor"):
        MixturePrior.from_clusters(X, labels.double())
    with pytest.raises(InputError, match=r"clusters \[3\] have no frames"):
        MixturePrior.from_clusters(X, labels, n_components=4)
    with pytest.raises(InputError, match=r"labels must lie in \[0, 2\)"):
        MixturePrior.from_clusters(X, labels, n_components=2)
    neg = labels.clone()
    neg[0] = -1
    with pytest.raises(InputError, match=r"labels must lie in \[0, 3\), got values in \[-1, 2\]"):
        MixturePrior.from_clusters(X, neg)
    with pytest.raises(ConfigError, match="reg must be a float >= 0"):
        MixturePrior.from_clusters(X, labels, reg=-1.0)
    with pytest.raises(ConfigError, match="min_var must be None or a float > 0"):
        MixturePrior.from_clusters(X, labels, min_var=0.0)


def test_use_errors():
    X, labels = _clusters()
    prior = MixturePrior.from_clusters(X, labels)
    with pytest.raises(NotFittedError, match="empty"):
        MixturePrior().log_prob(torch.zeros(3))
    with pytest.raises(NotFittedError, match="empty"):
        MixturePrior().sample(3, torch.Generator())
    with pytest.raises(ShapeError, match=r"x must have shape \(\.\.\., 3\), got \(4, 2\)"):
        prior.log_prob(torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(DTypeError, match="float32 but the mixture prior is torch.float64"):
        prior.log_prob(torch.zeros(4, 3))
    with pytest.raises(DTypeError, match="torch.Generator"):
        prior.sample(3, None)
    with pytest.raises(ConfigError, match="n must be >= 0"):
        prior.sample(-1, torch.Generator())
    with pytest.raises(ConfigError, match="component index i=3 out of range for a 3-component prior"):
        prior.sample_component(3, 2, torch.Generator())
    with pytest.raises(ShapeError, match=r"new_weights must have shape \(3\), got \(2,\)"):
        prior.with_weights(torch.ones(2))
    with pytest.raises(InputError, match="positive sum"):
        prior.with_weights(torch.zeros(3))
    with pytest.raises(ShapeError, match=r"X must have shape \(T, 3\)"):
        fit_em(prior, torch.zeros(10, 2, dtype=torch.float64))
    with pytest.raises(ConfigError, match="n_iter must be >= 1"):
        fit_em(prior, X, n_iter=0)
