"""Resampling schemes against naive per-row loops, unbiasedness and variance, ESS and normalisation."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.track.resampling import (
    RESAMPLERS,
    Resampler,
    effective_sample_size,
    get_resampler,
    multinomial,
    normalise_log_weights,
    residual,
    stratified,
    systematic,
)

SCHEMES = sorted(RESAMPLERS)
#: uniforms drawn per row by each scheme (documented in the module)
DRAWS = {"systematic": 1, "stratified": None, "multinomial": None, "residual": None}


def _k(name: str, n: int) -> int:
    return DRAWS[name] or n


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ------------------------------------------------------------------ naive references
def _first_above(cdf: np.ndarray, u: float) -> int:
    """min{i : cdf_i > u} by a linear scan (last index if none)."""
    for i, c in enumerate(cdf):
        if c > u:
            return i
    return len(cdf) - 1


def _ref_row(name: str, w: np.ndarray, U: np.ndarray) -> list[int]:
    """One row of a scheme, written with Python loops from the textbook definitions."""
    n = len(w)
    w = w / w.sum()
    cdf = np.cumsum(w)
    cdf = cdf / cdf[-1]
    if name == "systematic":
        return [_first_above(cdf, (U[0] + i) / n) for i in range(n)]
    if name == "stratified":
        return [_first_above(cdf, (U[i] + i) / n) for i in range(n)]
    if name == "multinomial":
        return [_first_above(cdf, U[i]) for i in range(n)]
    out = []
    for i in range(n):
        out += [i] * int(math.floor(n * w[i]))
    r = n - len(out)
    resid = np.array([n * w[i] - math.floor(n * w[i]) for i in range(n)])
    rc = np.cumsum(resid)
    rc = rc / rc[-1] if rc[-1] > 0 else rc
    out += [_first_above(rc, U[j]) for j in range(r)]
    return out


def _random_log_weights(rows: int, n: int, seed: int, zeros: int = 1) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    w = rng.gamma(0.7, size=(rows, n))
    w[:, :zeros] = 0.0  # some particles of weight 0 in every row
    with np.errstate(divide="ignore"):
        lw = np.log(w) - np.log(w.sum(1, keepdims=True))
    return torch.tensor(lw)


@pytest.mark.parametrize("name", SCHEMES)
def test_matches_naive_loop_with_one_generator_per_row(name):
    lw = _random_log_weights(4, 13, seed=1)
    gens = [_gen(10 + r) for r in range(4)]
    got = RESAMPLERS[name](lw, gens)
    assert got.dtype == torch.int64 and got.shape == (4, 13)
    for r in range(4):
        U = torch.rand(_k(name, 13), generator=_gen(10 + r), dtype=torch.float64).numpy()
        assert got[r].tolist() == _ref_row(name, lw[r].exp().numpy(), U), r


@pytest.mark.parametrize("name", SCHEMES)
def test_matches_naive_loop_with_one_generator(name):
    lw = _random_log_weights(3, 9, seed=2)
    got = RESAMPLERS[name](lw, _gen(5))
    U = torch.rand(3, _k(name, 9), generator=_gen(5), dtype=torch.float64).numpy()
    for r in range(3):
        assert got[r].tolist() == _ref_row(name, lw[r].exp().numpy(), U[r]), r


def _counts(ancestors: torch.Tensor, n: int) -> torch.Tensor:
    """Copies of every particle per row. Shapes: (D, N) -> (D, N) float64."""
    ones = torch.ones_like(ancestors, dtype=torch.float64)
    return torch.zeros(ancestors.shape[0], n, dtype=torch.float64).scatter_add_(1, ancestors, ones)


N_UNBIASED = 10
DRAWS_UNBIASED = 20000


@pytest.fixture(scope="module")
def count_stats():
    """Mean and variance of the copy counts of every particle over many draws of each scheme."""
    lw = _random_log_weights(1, N_UNBIASED, seed=3, zeros=2)[0]
    rows = lw.expand(DRAWS_UNBIASED, N_UNBIASED).contiguous()  # a batch of identical rows
    stats = {}
    for name in SCHEMES:
        anc = RESAMPLERS[name](rows, _gen(7))
        assert int(anc.min()) >= 0 and int(anc.max()) < N_UNBIASED
        c = _counts(anc, N_UNBIASED)
        assert torch.all(c.sum(1) == N_UNBIASED)
        stats[name] = (c.mean(0), c.var(0), c)
    return lw.exp(), stats


@pytest.mark.parametrize("name", SCHEMES)
def test_unbiased(count_stats, name):
    w, stats = count_stats
    mean, var, _ = stats[name]
    expected = N_UNBIASED * w
    se = torch.sqrt(var / DRAWS_UNBIASED)
    # within 5 standard errors (a floor of one count in D for schemes with zero variance somewhere)
    assert torch.all((mean - expected).abs() <= 5 * se + 1.0 / DRAWS_UNBIASED), (mean, expected)
    # particles of weight zero are never chosen
    assert torch.all(mean[w == 0] == 0)


def test_multinomial_variance_is_binomial(count_stats):
    w, stats = count_stats
    var = stats["multinomial"][1]
    expected = N_UNBIASED * w * (1 - w)
    assert torch.allclose(var, expected, rtol=0.1, atol=1e-3)


@pytest.mark.parametrize("name", ["systematic", "stratified", "residual"])
def test_lower_variance_than_multinomial(count_stats, name):
    _, stats = count_stats
    assert stats[name][1].sum() < 0.7 * stats["multinomial"][1].sum()


def test_systematic_and_residual_counts_bracket_n_w(count_stats):
    w, stats = count_stats
    nw = N_UNBIASED * w
    c = stats["systematic"][2]
    assert torch.all((c >= torch.floor(nw) - 1e-9) & (c <= torch.ceil(nw) + 1e-9))
    assert torch.all(stats["residual"][2] >= torch.floor(nw) - 1e-9)


@pytest.mark.parametrize("name", SCHEMES)
def test_deterministic_given_generator(name):
    lw = _random_log_weights(5, 40, seed=4)
    a = RESAMPLERS[name](lw, _gen(11))
    b = RESAMPLERS[name](lw, _gen(11))
    assert torch.equal(a, b)
    outs = {tuple(RESAMPLERS[name](lw, _gen(s)).flatten().tolist()) for s in range(5)}
    assert len(outs) > 1  # the generator is actually used


@pytest.mark.parametrize("name", SCHEMES)
def test_batched_equals_per_row_with_per_row_generators(name):
    lw = _random_log_weights(6, 17, seed=5).reshape(2, 3, 17)
    got = RESAMPLERS[name](lw, [_gen(100 + r) for r in range(6)])
    assert got.shape == (2, 3, 17)
    flat = lw.reshape(6, 17)
    for r in range(6):
        single = RESAMPLERS[name](flat[r], [_gen(100 + r)])
        assert torch.equal(got.reshape(6, 17)[r], single)
        # unbatched (N,) input with one generator draws the same numbers
        assert torch.equal(single, RESAMPLERS[name](flat[r], _gen(100 + r)))


@pytest.mark.parametrize("name", SCHEMES)
def test_identical_rows_give_valid_ancestors(name):
    lw = _random_log_weights(1, 25, seed=6).expand(8, 25)
    anc = RESAMPLERS[name](lw, _gen(0))
    assert anc.shape == (8, 25) and anc.dtype == torch.int64
    assert int(anc.min()) >= 0 and int(anc.max()) < 25
    assert not torch.isin(anc, torch.tensor([0])).any()  # weight-0 particle never chosen


@pytest.mark.parametrize("name", SCHEMES)
def test_degenerate_rows(name):
    lw = torch.tensor([
        [-math.inf] * 6,
        [math.nan] * 6,
        [math.nan, -math.inf, 0.0, -math.inf, math.nan, -math.inf],  # one valid particle
        [0.0, math.inf, 1.0, math.inf, -math.inf, 2.0],  # +inf entries share the mass
    ], dtype=torch.float64)
    anc = RESAMPLERS[name](lw, _gen(1))
    assert int(anc.min()) >= 0 and int(anc.max()) < 6
    assert torch.all(anc[2] == 2)
    assert set(anc[3].tolist()) <= {1, 3}


@pytest.mark.parametrize("name", SCHEMES)
def test_one_particle_and_one_hot(name):
    assert RESAMPLERS[name](torch.zeros(3, 1), _gen(0)).tolist() == [[0], [0], [0]]
    lw = torch.full((2, 7), -math.inf)
    lw[0, 4] = 0.0
    lw[1, 0] = 0.0
    anc = RESAMPLERS[name](lw, _gen(0))
    assert torch.all(anc[0] == 4) and torch.all(anc[1] == 0)


@pytest.mark.parametrize("name", SCHEMES)
def test_unnormalised_input_is_normalised(name):
    lw = _random_log_weights(3, 11, seed=8)
    assert torch.equal(RESAMPLERS[name](lw, _gen(3)), RESAMPLERS[name](lw + 123.4, _gen(3)))


@pytest.mark.parametrize("name", SCHEMES)
def test_device_dtype(name, device, dtype):
    lw = _random_log_weights(4, 30, seed=9).to(device=device, dtype=dtype)
    anc = RESAMPLERS[name](lw, _gen(2))  # a CPU generator works for tensors on any device
    assert anc.device.type == device.type and anc.dtype == torch.int64
    assert int(anc.min()) >= 0 and int(anc.max()) < 30
    if device.type == "cpu" and dtype == torch.float64:
        assert torch.equal(anc.cpu(), RESAMPLERS[name](lw.cpu(), _gen(2)))


# ------------------------------------------------------------------ ESS and normalisation
def test_effective_sample_size():
    n = 12
    assert torch.allclose(effective_sample_size(torch.zeros(3, n, dtype=torch.float64)),
                          torch.full((3,), float(n), dtype=torch.float64))
    one_hot = torch.full((n,), -math.inf, dtype=torch.float64)
    one_hot[5] = 0.0
    assert float(effective_sample_size(one_hot)) == pytest.approx(1.0)
    lw = _random_log_weights(5, n, seed=10)
    w = lw.exp().numpy()
    ref = 1.0 / (w ** 2).sum(1)
    assert np.allclose(effective_sample_size(lw).numpy(), ref, rtol=1e-12)
    # unnormalised and extreme log-weights (exp would overflow)
    assert np.allclose(effective_sample_size(lw * 1.0 + 800.0).numpy(), ref, rtol=1e-10)
    assert torch.allclose(effective_sample_size(torch.full((2, 4), -math.inf)), torch.full((2,), 4.0))
    assert torch.allclose(effective_sample_size(torch.full((4,), math.nan)), torch.tensor(4.0))
    assert effective_sample_size(torch.zeros(2, 3, 5)).shape == (2, 3)


def test_normalise_log_weights(device, dtype):
    lw = (_random_log_weights(3, 8, seed=11) * 3.0 + 50.0).to(device=device, dtype=dtype)
    out = normalise_log_weights(lw)
    ref = lw.double().cpu().numpy()
    ref = ref - np.log(np.exp(ref - ref.max(1, keepdims=True)).sum(1, keepdims=True)) - ref.max(1, keepdims=True)
    assert out.dtype == dtype and out.device.type == device.type
    finite = np.isfinite(ref)
    tol = 1e-4 if dtype == torch.float32 else 1e-12
    assert np.allclose(out.double().cpu().numpy()[finite], ref[finite], atol=tol)
    assert torch.all(torch.isneginf(out.cpu()[torch.from_numpy(~finite)]))
    bad = torch.tensor([[-math.inf] * 4, [math.nan] * 4, [math.nan, 0.0, 0.0, -math.inf],
                        [math.inf, 0.0, math.inf, math.nan]], dtype=dtype, device=device)
    out = normalise_log_weights(bad).cpu().double()
    assert not torch.isnan(out).any()
    assert torch.allclose(out[0], torch.full((4,), -math.log(4), dtype=torch.float64))
    assert torch.allclose(out[1], torch.full((4,), -math.log(4), dtype=torch.float64))
    assert torch.allclose(out[2].exp(), torch.tensor([0.0, 0.5, 0.5, 0.0], dtype=torch.float64))
    assert torch.allclose(out[3].exp(), torch.tensor([0.5, 0.0, 0.5, 0.0], dtype=torch.float64))
    assert torch.allclose(torch.logsumexp(out, -1), torch.zeros(4, dtype=torch.float64), atol=1e-6)


def test_normalise_gradcheck():
    lw = torch.randn(3, 5, generator=_gen(0), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(normalise_log_weights, (lw,))
    lw2 = torch.tensor([[-math.inf, 0.3, 1.0], [-math.inf] * 3], dtype=torch.float64, requires_grad=True)
    normalise_log_weights(lw2).sum().backward()
    assert torch.isfinite(lw2.grad).all()


# ------------------------------------------------------------------ registry and errors
def test_registry_and_module():
    assert set(RESAMPLERS) == {"systematic", "stratified", "multinomial", "residual"}
    assert get_resampler("systematic") is systematic
    assert get_resampler("stratified") is stratified
    assert get_resampler("multinomial") is multinomial
    assert get_resampler("residual") is residual
    lw = _random_log_weights(2, 6, seed=12)
    mod = Resampler("residual")
    assert torch.equal(mod(lw, _gen(4)), residual(lw, _gen(4)))
    assert "residual" in repr(mod)


def test_errors():
    valid = r"valid names are multinomial, residual, stratified, systematic"
    with pytest.raises(ConfigError, match=r"unknown resampler 'bogus'; " + valid):
        get_resampler("bogus")
    with pytest.raises(ConfigError, match="unknown resampler 3"):
        get_resampler(3)
    with pytest.raises(ConfigError, match="unknown resampler"):
        Resampler("nope")
    lw = torch.zeros(2, 5)
    with pytest.raises(DTypeError, match="log_weights must be a floating-point tensor, got torch.int64"):
        systematic(torch.zeros(2, 5, dtype=torch.int64), _gen(0))
    with pytest.raises(DTypeError, match="log_weights must be a torch.Tensor, got list"):
        stratified([0.0, 0.0], _gen(0))
    with pytest.raises(ShapeError, match=r"at least 1 dimensions, got shape \(\)"):
        multinomial(torch.tensor(0.0), _gen(0))
    with pytest.raises(ShapeError, match=r"at least one particle.*\(2, 0\)"):
        residual(torch.zeros(2, 0), _gen(0))
    with pytest.raises(DTypeError, match="generator must be a torch.Generator or a sequence.*got int"):
        systematic(lw, 0)
    with pytest.raises(DTypeError, match="got NoneType"):
        systematic(lw, None)
    with pytest.raises(ShapeError, match=r"got 3 generators for a batch of shape \(2,\) \(2 rows\)"):
        multinomial(lw, [_gen(0), _gen(1), _gen(2)])
    with pytest.raises(DTypeError, match=r"generator\[1\] must be a torch.Generator, got int"):
        residual(lw, [_gen(0), 1])
    with pytest.raises(DTypeError, match="log_weights must be a floating-point"):
        effective_sample_size(torch.zeros(3, dtype=torch.int32))
    with pytest.raises(ShapeError, match="at least one particle"):
        normalise_log_weights(torch.zeros(0))
