"""BaseSpace (paper eq. 1) against an independent numpy PCA (eigendecomposition of the covariance)."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DeviceError, DTypeError, InputError, MotionbaseError, ShapeError
from motionbase.space import BaseSpace, NotFittedError

T, D = 120, 12


def _data(T: int = T, D: int = D, seed: int = 0) -> np.ndarray:
    """Correlated pose-like data with well separated variances (distinct eigenvalues)."""
    rng = np.random.default_rng(seed)
    scales = 2.0 ** -np.arange(D)  # eigenvalue ratios far from each other
    A = rng.standard_normal((D, D)) * scales[:, None]
    return rng.standard_normal((T, D)) @ A + rng.standard_normal(D)


def _numpy_pca(X: np.ndarray):
    """Reference PCA: eigendecomposition of the sample covariance, signs by the largest |entry|."""
    mean = X.mean(axis=0)
    C = (X - mean).T @ (X - mean) / (X.shape[0] - 1)
    w, V = np.linalg.eigh(C)
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    rows = V.T.copy()
    for i in range(rows.shape[0]):
        j = np.argmax(np.abs(rows[i]))
        if rows[i, j] < 0:
            rows[i] = -rows[i]
    w = np.clip(w, 0.0, None)
    return mean, rows, w, w / w.sum()


def _tol(dtype):
    return dict(rtol=1e-4, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-9, atol=1e-10)


def test_matches_numpy_eigendecomposition(device, dtype):
    Xn = _data()
    X = torch.tensor(Xn, dtype=dtype, device=device)
    bs = BaseSpace(n_components=5).fit(X)
    mean, rows, var, ratio = _numpy_pca(Xn)
    assert bs.mean.dtype == dtype and bs.basis.device.type == device.type
    assert bs.basis.shape == (5, D) and bs.n_components == 5 and bs.dim == D
    np.testing.assert_allclose(bs.explained_variance_ratio.cpu().double().numpy(), ratio, atol=1e-6)
    np.testing.assert_allclose(bs.explained_variance.cpu().double().numpy(), var, rtol=1e-4, atol=1e-6 * var[0])
    np.testing.assert_allclose(bs.mean.cpu().double().numpy(), mean, **_tol(dtype))
    np.testing.assert_allclose(bs.basis.cpu().double().numpy(), rows[:5], **_tol(dtype))
    np.testing.assert_allclose(
        bs.cumulative_variance_ratio.cpu().double().numpy(), np.cumsum(ratio), atol=1e-6
    )


@pytest.mark.parametrize("p", [1, 3, 7, D])
def test_reconstruction_error_equals_numpy(p):
    Xn = _data(seed=1)
    X = torch.tensor(Xn)
    bs = BaseSpace(p).fit(X)
    err = float((bs.reconstruct(bs.project(X)) - X).square().sum())
    mean, rows, var, _ = _numpy_pca(Xn)
    V = rows[:p]
    ref = ((Xn - (mean + (Xn - mean) @ V.T @ V)) ** 2).sum()
    assert err == pytest.approx(ref, rel=1e-8, abs=1e-9)
    # the discarded variance, times T − 1, is the squared reconstruction error
    assert err == pytest.approx(var[p:].sum() * (T - 1), rel=1e-8, abs=1e-9)


def test_basis_orthonormal_and_sign_rule():
    bs = BaseSpace(D).fit(torch.tensor(_data(seed=2)))
    B = bs.basis
    torch.testing.assert_close(B @ B.T, torch.eye(D, dtype=B.dtype), atol=1e-12, rtol=0)
    idx = B.abs().argmax(dim=1)
    assert bool((B[torch.arange(D), idx] > 0).all())


def test_sign_determinism_under_row_permutation():
    X = torch.tensor(_data(seed=3))
    perm = torch.randperm(T, generator=torch.Generator().manual_seed(7))
    a = BaseSpace(6).fit(X)
    b = BaseSpace(6).fit(X[perm])
    c = BaseSpace(6).fit(X * 1.0)
    torch.testing.assert_close(a.basis, b.basis, atol=1e-10, rtol=0)
    torch.testing.assert_close(a.basis, c.basis, atol=0, rtol=0)
    torch.testing.assert_close(a.mean, b.mean, atol=1e-12, rtol=0)


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.9, 0.99, 0.999999, 1.0])
def test_variance_fraction_picks_smallest_p(fraction):
    Xn = _data(seed=4)
    bs = BaseSpace(variance=fraction).fit(torch.tensor(Xn))
    cum = np.cumsum(_numpy_pca(Xn)[3])
    if fraction == 1.0:
        expected = D
    else:
        expected = int(np.argmax(cum >= fraction)) + 1
    assert bs.n_components == expected
    assert cum[expected - 1] >= fraction - 1e-12
    if expected > 1:
        assert cum[expected - 2] < fraction


def test_list_of_trials_is_pooled():
    Xn = _data(seed=5)
    X = torch.tensor(Xn)
    a = BaseSpace(4).fit([X[:30], X[30:90], X[90:]])
    b = BaseSpace(4).fit(X)
    torch.testing.assert_close(a.mean, b.mean)
    torch.testing.assert_close(a.basis, b.basis, atol=1e-10, rtol=0)
    torch.testing.assert_close(a.explained_variance, b.explained_variance)


def test_batched_shapes_equal_per_item_loop(dtype):
    X = torch.tensor(_data(seed=6), dtype=dtype)
    bs = BaseSpace(5).fit(X)
    batch = X[:24].reshape(2, 3, 4, D)
    x = bs(batch)
    assert x.shape == (2, 3, 4, 5)
    flat = batch.reshape(-1, D)
    loop = torch.stack([(flat[i] - bs.mean) @ bs.basis.T for i in range(flat.shape[0])])
    torch.testing.assert_close(x.reshape(-1, 5), loop)
    Xr = bs.reconstruct(x)
    assert Xr.shape == (2, 3, 4, D)
    loop_r = torch.stack([bs.mean + x.reshape(-1, 5)[i] @ bs.basis for i in range(flat.shape[0])])
    torch.testing.assert_close(Xr.reshape(-1, D), loop_r)
    # a single vector works too
    assert bs.project(X[0]).shape == (5,)
    assert bs.reconstruct(x[0, 0, 0]).shape == (D,)


def test_full_rank_round_trip_is_identity():
    X = torch.tensor(_data(seed=7))
    bs = BaseSpace(D).fit(X)
    torch.testing.assert_close(bs.reconstruct(bs.project(X)), X, atol=1e-10, rtol=0)


def test_gradcheck_project_and_reconstruct():
    bs = BaseSpace(4).fit(torch.tensor(_data(seed=8)))
    X = torch.randn(3, D, dtype=torch.float64, requires_grad=True)
    x = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(bs.project, (X,))
    assert torch.autograd.gradcheck(bs.reconstruct, (x,))


@pytest.mark.parametrize("fresh", [lambda: BaseSpace(1), lambda: BaseSpace(variance=0.5)])
def test_state_dict_round_trip_into_fresh_module(fresh):
    X = torch.tensor(_data(seed=9))
    bs = BaseSpace(4).fit(X)
    buf = io.BytesIO()
    torch.save(bs.state_dict(), buf)
    buf.seek(0)
    other = fresh()
    assert not other.is_fitted
    other.load_state_dict(torch.load(buf))
    assert other.n_components == 4 and other.dim == D
    torch.testing.assert_close(other.project(X), bs.project(X), atol=0, rtol=0)
    torch.testing.assert_close(other.cumulative_variance_ratio, bs.cumulative_variance_ratio)


def test_module_to_dtype_moves_buffers():
    X = torch.tensor(_data(seed=10))
    bs = BaseSpace(3).fit(X).to(torch.float32)
    assert bs.basis.dtype == torch.float32
    x = bs.project(X.float())
    assert x.dtype == torch.float32


def test_table1_style_cumulative_percentage():
    X = torch.tensor(_data(seed=11))
    bs = BaseSpace(5).fit(X)
    table = 100 * bs.cumulative_variance_ratio[:5]
    assert bool((table[1:] >= table[:-1]).all()) and float(table[-1]) <= 100.0
    assert bs.cumulative_variance_ratio[-1].item() == pytest.approx(1.0, abs=1e-12)


# ------------------------------------------------------------------------------------- errors


def test_constructor_errors():
    with pytest.raises(ConfigError, match="exactly one"):
        BaseSpace()
    with pytest.raises(ConfigError, match="exactly one"):
        BaseSpace(n_components=3, variance=0.9)
    with pytest.raises(ConfigError, match="n_components must be >= 1"):
        BaseSpace(0)
    with pytest.raises(ConfigError, match="n_components must be an int"):
        BaseSpace(2.5)
    with pytest.raises(ConfigError, match=r"fraction in \(0, 1\]"):
        BaseSpace(variance=1.5)
    with pytest.raises(ConfigError, match=r"fraction in \(0, 1\]"):
        BaseSpace(variance=0.0)


def test_too_many_components():
    X = torch.tensor(_data())
    with pytest.raises(ConfigError, match=r"p=13 exceeds min\(T, D\) = min\(120, 12\)"):
        BaseSpace(13).fit(X)
    with pytest.raises(ConfigError, match=r"p=6 exceeds min\(T, D\) = min\(5, 12\)"):
        BaseSpace(6).fit(X[:5])


def test_not_fitted():
    bs = BaseSpace(3)
    with pytest.raises(NotFittedError, match="not fitted"):
        bs.project(torch.zeros(2, D))
    with pytest.raises(NotFittedError, match="not fitted"):
        bs.reconstruct(torch.zeros(2, 3))
    with pytest.raises(NotFittedError, match="variance=0.9"):
        BaseSpace(variance=0.9).n_components
    assert issubclass(NotFittedError, MotionbaseError) and issubclass(NotFittedError, RuntimeError)
    assert bs.n_components == 3


def test_fit_input_errors():
    X = torch.tensor(_data())
    with pytest.raises(ShapeError, match=r"X must have shape \(T, D\), got \(120,\)"):
        BaseSpace(2).fit(X[:, 0])
    with pytest.raises(DTypeError, match="floating-point"):
        BaseSpace(2).fit(torch.ones(10, 3, dtype=torch.int64))
    with pytest.raises(DTypeError, match="float32 or float64"):
        BaseSpace(2).fit(X.half())
    with pytest.raises(DTypeError, match="torch.Tensor or a list"):
        BaseSpace(2).fit(_data())
    bad = X.clone()
    bad[3, 4] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        BaseSpace(2).fit(bad)
    with pytest.raises(InputError, match="zero variance"):
        BaseSpace(2).fit(torch.ones(10, 4, dtype=torch.float64))
    with pytest.raises(ShapeError, match="at least 2 frames"):
        BaseSpace(1).fit(X[:1])
    with pytest.raises(ShapeError, match=r"X\[1\] must have shape \(T, 12\), got \(5, 11\)"):
        BaseSpace(2).fit([X[:5], X[:5, :11]])
    with pytest.raises(ShapeError, match="empty list"):
        BaseSpace(2).fit([])
    with pytest.raises(DTypeError, match=r"X\[1\] has dtype torch.float32"):
        BaseSpace(2).fit([X[:5], X[5:10].float()])


def test_project_errors():
    X = torch.tensor(_data())
    bs = BaseSpace(3).fit(X)
    with pytest.raises(ShapeError, match=r"X must have shape \(\.\.\., 12\), got \(4, 11\)"):
        bs.project(X[:4, :11])
    with pytest.raises(ShapeError, match=r"x must have shape \(\.\.\., 3\), got \(4, 2\)"):
        bs.reconstruct(torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(DTypeError, match="float32 but the base space is torch.float64"):
        bs.project(X.float())
    with pytest.raises(DTypeError, match="floating-point"):
        bs.project(torch.zeros(2, D, dtype=torch.int32))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_project_device_error():
    bs = BaseSpace(3).fit(torch.tensor(_data()))
    with pytest.raises(DeviceError, match="move them to one device"):
        bs.project(torch.zeros(2, D, dtype=torch.float64, device="cuda"))
