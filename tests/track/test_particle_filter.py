"""Particle filter against a numpy Kalman filter, per-sequence independence, RLS and guards, errors."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DeviceError, DTypeError, InputError, ShapeError
from motionbase.space import AR2Dynamics, NotFittedError
from motionbase.track.particle_filter import (
    DEFAULT_MAX_SPECTRAL_RADIUS,
    FilterRun,
    FilterSettings,
    FilterState,
    FilterStep,
    ParticleFilter,
    _clamp_radius,
    circular_mean,
    predict_filters,
    update_filters,
    wrap_angle,
)
from motionbase.track.resampling import RESAMPLERS

F64 = torch.float64

# a stable, rotating AR(2) model (companion spectral radius 0.82)
M1 = np.array([[1.1, 0.25], [-0.25, 0.9]])
M2 = np.array([[-0.45, 0.0], [0.05, -0.3]])
Q = np.array([[0.04, 0.01], [0.01, 0.03]])


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _companion(m1: np.ndarray, m2: np.ndarray) -> np.ndarray:
    p = m1.shape[0]
    return np.block([[m1, m2], [np.eye(p), np.zeros((p, p))]])


def _radius(m1: np.ndarray, m2: np.ndarray) -> float:
    return float(np.abs(np.linalg.eigvals(_companion(m1, m2))).max())


def _dynamics(m1=M1, m2=M2, q=Q, device="cpu", dtype=F64) -> AR2Dynamics:
    t = lambda a: torch.tensor(a, dtype=dtype, device=device)  # noqa: E731
    return AR2Dynamics(m1.shape[0], t(m1), t(m2), t(q))


def _gauss_ll(y: torch.Tensor, r: float):
    """log N(y_t; x, r I) per particle; y (B, T, p). Returns f(t, x, heading)."""
    def f(t, x, h):
        return -0.5 * ((x - y[:, t, None, :]) ** 2).sum(-1) / r - 0.5 * x.shape[-1] * math.log(2 * math.pi * r)
    return f


# ------------------------------------------------------------------ Kalman reference
def _kalman(m1, m2, q, r, mu, S0, ys):
    """Exact filter on s_t = [x_t, x_{t−1}]: posterior means, marginal variances and log evidence."""
    p = m1.shape[0]
    F = _companion(m1, m2)
    G = np.zeros((2 * p, 2 * p))
    G[:p, :p] = q
    H = np.hstack([np.eye(p), np.zeros((p, p))])
    m, P = mu.copy(), S0.copy()
    means, vars_, logev = [], [], []
    for y in ys:
        m = F @ m
        P = F @ P @ F.T + G
        S = H @ P @ H.T + r
        e = y - H @ m
        logev.append(-0.5 * (e @ np.linalg.solve(S, e) + np.log(np.linalg.det(2 * np.pi * S))))
        K = P @ H.T @ np.linalg.inv(S)
        m = m + K @ e
        P = (np.eye(2 * p) - K @ H) @ P
        means.append(m[:p].copy())
        vars_.append(np.diag(P)[:p].copy())
    return np.array(means), np.array(vars_), np.array(logev)


def test_matches_kalman_filter():
    """Linear-Gaussian AR(2) with y_t = x_t + e_t: PF mean and evidence vs the exact Kalman filter.

    Tolerance: 5 Monte-Carlo standard errors ``sqrt(var_t / ESS*_t)``, with ``var_t`` the Kalman
    posterior variance and ``ESS*_t`` the smallest ESS up to frame t (an error made at a frame of low
    ESS is carried into the following frames); over 24 seeds the largest normalised error seen was
    3.0 (mean) and 3.5 (log evidence).
    """
    assert _radius(M1, M2) < 0.9
    T, N, B, r = 25, 20000, 2, 0.1
    R = r * np.eye(2)
    mu = np.array([0.5, -0.3, 0.4, -0.2])  # [x_1, x_0]
    S0 = 0.02 * np.eye(4) + 0.01 * np.ones((4, 4))
    rng = np.random.default_rng(0)
    ys, refs = [], []
    for b in range(B):
        s = rng.multivariate_normal(mu, S0)
        xs = [s[2:], s[:2]]
        y = []
        for _ in range(T):
            xs.append(M1 @ xs[-1] + M2 @ xs[-2] + rng.multivariate_normal(np.zeros(2), Q))
            y.append(xs[-1] + rng.multivariate_normal(np.zeros(2), R))
        ys.append(np.array(y))
        refs.append(_kalman(M1, M2, Q, R, mu, S0, ys[-1]))
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, rls=False, heading_noise=0.0))
    g = _gen(1)
    s0 = torch.tensor(mu) + torch.randn(B, N, 4, generator=g, dtype=F64) @ torch.linalg.cholesky(torch.tensor(S0)).T
    state = pf.init(s0[..., 2:], torch.zeros(B, N, dtype=F64), x1=s0[..., :2])
    out = pf.run(state, _gauss_ll(torch.tensor(np.stack(ys)), r), T, g)
    assert isinstance(out, FilterRun) and out.mean.shape == (B, T, 2)
    for b, (km, kv, kl) in enumerate(refs):
        ess = np.minimum.accumulate(out.ess[b].numpy())
        se = np.sqrt(kv / ess[:, None])
        err = np.abs(out.mean[b].numpy() - km)
        assert np.all(err <= 5 * se), (b, (err / se).max())
        lerr = np.abs(out.log_evidence[b].numpy() - kl)
        assert np.all(lerr <= 5 / np.sqrt(ess)), (b, (lerr * np.sqrt(ess)).max())
    assert out.resampled.any() and not out.lost.any()
    # headings without noise stay where they were
    assert torch.all(out.heading_mean == 0) and torch.all(out.state.heading == 0)
    # rls=False: the AR(2) matrices never change
    M = torch.cat([torch.tensor(M1), torch.tensor(M2)], 1)
    assert torch.equal(out.state.M, M.expand(B, 2, 4))


# ------------------------------------------------------------------ batched == separate
@pytest.mark.parametrize("resampler", sorted(RESAMPLERS))
def test_batched_equals_separate_runs_with_per_sequence_generators(resampler):
    B, N, T = 3, 64, 12
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, resampler=resampler, heading_noise=0.05))
    y = torch.randn(B, T, 2, generator=_gen(3), dtype=F64)
    x0 = torch.randn(B, 2, generator=_gen(4), dtype=F64)
    h0 = torch.tensor([0.1, 3.1, -3.0], dtype=F64)
    f = _gauss_ll(y, 0.05)
    batched = pf.run(pf.init(x0, h0, generator=[_gen(10 + b) for b in range(B)]), f, T,
                     [_gen(20 + b) for b in range(B)])
    assert batched.resampled.any() and not batched.resampled.all()  # both paths are exercised
    for b in range(B):
        fb = _gauss_ll(y[b:b + 1], 0.05)
        single = pf.run(pf.init(x0[b:b + 1], h0[b:b + 1], generator=[_gen(10 + b)]), fb, T, [_gen(20 + b)])
        for name in ("mean", "heading_mean", "best", "best_heading", "ess", "resampled", "log_evidence", "lost"):
            assert torch.equal(getattr(batched, name)[b:b + 1], getattr(single, name)), (b, name)
        for name in FilterState.__dataclass_fields__:
            assert torch.equal(getattr(batched.state[b], name), getattr(single.state, name)), (b, name)


# ------------------------------------------------------------------ several filters in one batch
def _other_filters(N: int, dtype=F64, device="cpu", p: int = 2, **settings) -> list[ParticleFilter]:
    """Three filters of other dynamics, noise, heading noise and RLS bound (a bank's activities), in
    ``p`` dimensions (2: the module's model and two others; otherwise block-diagonal copies of it)."""
    def grow(a: np.ndarray) -> np.ndarray:  # the 2-D matrix repeated along the diagonal, cut to p
        return np.kron(np.eye((p + 1) // 2), a)[:p, :p]

    dyn = [_dynamics(grow(M1), grow(M2), grow(Q), dtype=dtype, device=device),
           _dynamics(grow(M1) * 0.9, grow(M2) * 0.5, grow(Q) * 3.0, dtype=dtype, device=device),
           _dynamics(np.eye(p) * 0.6, np.zeros((p, p)), grow(np.diag([0.2, 0.01])), dtype=dtype, device=device)]
    dyn[1].normal_matrix.copy_(torch.eye(2 * p, dtype=dtype) * 30.0)  # another RLS P_0, so another anti-windup bound
    return [ParticleFilter(d, FilterSettings(n_particles=N, heading_noise=hn, **settings))
            for d, hn in zip(dyn, (0.02, 0.11, 0.0))]


@pytest.mark.parametrize("rls,N,p", [(True, 48, 2), (False, 48, 2), (True, 37, 5)])
def test_filters_in_one_batch_equal_their_own_steps(rls, N, p, device, dtype):
    # N = 37, p = 5: an odd N·p puts the later filters' rows of the joined batch off a 16-byte boundary
    T = 10
    filters = _other_filters(N, dtype, device, p, rls=rls, rls_forgetting=0.9)
    sizes = (1, 2, 1)
    y = torch.randn(4, T, p, generator=_gen(3), dtype=dtype).to(device)
    rows = [slice(0, 1), slice(1, 3), slice(3, 4)]
    states = [pf.init(torch.randn(n, p, generator=_gen(k), dtype=dtype).to(device),
                      torch.full((n,), 0.3 * k, dtype=dtype, device=device),
                      generator=[_gen(10 * k + b) for b in range(n)]) for k, (pf, n) in enumerate(zip(filters, sizes))]
    own = list(states)
    gens = [[_gen(100 + 10 * k + b) for b in range(n)] for k, n in enumerate(sizes)]
    own_gens = [[_gen(100 + 10 * k + b) for b in range(n)] for k, n in enumerate(sizes)]
    resampled = []
    for t in range(T):
        preds = predict_filters(filters, states, gens)
        lls = [-0.5 * ((pr.x_prev - y[r, t, None]) ** 2).sum(-1) / 2.0 for pr, r in zip(preds, rows)]
        steps = update_filters(filters, preds, lls, gens)
        for k, (pf, r) in enumerate(zip(filters, rows)):
            pred = pf.predict(own[k], own_gens[k])
            for name in FilterState.__dataclass_fields__:
                assert torch.equal(getattr(preds[k], name), getattr(pred, name)), (t, k, name)
            ref = pf.update(pred, -0.5 * ((pred.x_prev - y[r, t, None]) ** 2).sum(-1) / 2.0, own_gens[k])
            for name in FilterStep.__dataclass_fields__:
                if name != "state":  # (the alternative mode is NaN where a cloud has one mode)
                    a, b = getattr(steps[k], name), getattr(ref, name)
                    assert a.shape == b.shape and bool(((a == b) | (a.isnan() & b.isnan())).all()), (t, k, name)
            for name in FilterState.__dataclass_fields__:
                assert torch.equal(getattr(steps[k].state, name), getattr(ref.state, name)), (t, k, name)
            own[k] = ref.state
            resampled.extend(ref.resampled.tolist())
        states = [st.state for st in steps]
    assert any(resampled) and not all(resampled)
    if rls:  # the filters' matrices moved, each its own way
        assert not torch.equal(states[0].M[0], states[1].M[0])


def test_filters_that_cannot_share_a_batch_step_one_by_one():
    # another particle count, another setting, or one generator for two sequences: each filter alone
    N = 16
    base = _other_filters(N)
    cases = [
        [base[0], ParticleFilter(_dynamics(), FilterSettings(n_particles=N + 4))],
        [base[0], ParticleFilter(_dynamics(), FilterSettings(n_particles=N, ess_threshold=0.9))],
        [base[0], base[1]],
    ]
    for case_i, filters in enumerate(cases):
        sizes = (1, 2) if case_i == 2 else (1, 1)
        states = [pf.init(torch.zeros(n, 2, dtype=F64), torch.zeros(n, dtype=F64), generator=_gen(k))
                  for k, (pf, n) in enumerate(zip(filters, sizes))]
        gens = [[_gen(7)], _gen(8)] if case_i == 2 else [[_gen(7)], [_gen(8)]]
        ref_gens = [[_gen(7)], _gen(8)] if case_i == 2 else [[_gen(7)], [_gen(8)]]
        preds = predict_filters(filters, states, gens)
        refs = [pf.predict(st, g) for pf, st, g in zip(filters, states, ref_gens)]
        for a, b in zip(preds, refs):
            assert torch.equal(a.x_prev, b.x_prev) and torch.equal(a.heading, b.heading)
        lls = [-(pr.x_prev ** 2).sum(-1) for pr in preds]
        steps = update_filters(filters, preds, lls, gens)
        ref_steps = [pf.update(pr, ll, g) for pf, pr, ll, g in zip(filters, refs, lls, ref_gens)]
        for a, b in zip(steps, ref_steps):
            assert torch.equal(a.mean, b.mean) and torch.equal(a.state.M, b.state.M)


def test_filters_sharing_a_generator_step_one_by_one():
    # one generator for two filters: drawn in the order of one filter after the other, as alone
    filters = _other_filters(16)[:2]
    states = [pf.init(torch.zeros(1, 2, dtype=F64), torch.zeros(1, dtype=F64), generator=_gen(k))
              for k, pf in enumerate(filters)]
    g, g_ref = _gen(9), _gen(9)
    preds = predict_filters(filters, states, [[g], [g]])
    refs = [pf.predict(st, [g_ref]) for pf, st in zip(filters, states)]
    for a, b in zip(preds, refs):
        assert torch.equal(a.x_prev, b.x_prev) and torch.equal(a.heading, b.heading)
    # a filter given the wrong number of generators gets its own predict's error
    two = filters[1].init(torch.zeros(2, 2, dtype=F64), torch.zeros(2, dtype=F64), generator=_gen(3))
    with pytest.raises(ShapeError, match="generators for a batch of shape"):
        predict_filters(filters, [states[0], two], [[_gen(1)], [_gen(2)]])
    with pytest.raises(DTypeError, match="generator must be a torch.Generator"):
        predict_filters(filters, states, [[_gen(1)], None])


def _with_dim_3(state: FilterState) -> FilterState:
    """The state with a base space of 3 dimensions (not the filter's 2)."""
    return dataclasses.replace(state, x_prev=torch.zeros(1, 8, 3, dtype=F64))


def test_filters_in_one_batch_errors():
    filters = _other_filters(8)
    states = [pf.init(torch.zeros(1, 2, dtype=F64), torch.zeros(1, dtype=F64), spread=0, heading_spread=0)
              for pf in filters]
    gens = [[_gen(k)] for k in range(3)]
    with pytest.raises(ShapeError, match="predict_filters: 3 filters, 2 states, 3 generators"):
        predict_filters(filters, states[:2], gens)
    with pytest.raises(ShapeError, match="at least one"):
        predict_filters([], [], [])
    with pytest.raises(ShapeError, match="update_filters: 3 filters, 3 states, 1 log_likelihoods"):
        update_filters(filters, states, [torch.zeros(1, 8, dtype=F64)], gens)
    with pytest.raises(ShapeError, match=r"state.x_prev must have shape \(B, N, 2\)"):
        predict_filters(filters, [states[0], _with_dim_3(states[1]), states[2]], gens)
    with pytest.raises(ShapeError, match="log_likelihood"):
        update_filters(filters, states, [torch.zeros(1, 8, dtype=F64), torch.zeros(1, 7, dtype=F64),
                                         torch.zeros(1, 8, dtype=F64)], gens)




def test_single_generator_is_deterministic():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=50))
    y = torch.randn(2, 8, 2, generator=_gen(0), dtype=F64)
    runs = [pf.run(pf.init(torch.zeros(2, 2, dtype=F64), torch.zeros(2, dtype=F64), generator=_gen(5)),
                   _gauss_ll(y, 0.1), 8, _gen(6)) for _ in range(2)]
    assert torch.equal(runs[0].mean, runs[1].mean) and torch.equal(runs[0].state.M, runs[1].state.M)
    other = pf.run(pf.init(torch.zeros(2, 2, dtype=F64), torch.zeros(2, dtype=F64), generator=_gen(5)),
                   _gauss_ll(y, 0.1), 8, _gen(7))
    assert not torch.equal(runs[0].mean, other.mean)


# ------------------------------------------------------------------ update: weights, ESS, resampling
def _particle_state(pf: ParticleFilter, B: int, N: int, seed: int = 0, heading=None) -> FilterState:
    x0 = torch.randn(B, N, 2, generator=_gen(seed), dtype=F64)
    x1 = torch.randn(B, N, 2, generator=_gen(seed + 1), dtype=F64)
    h = torch.zeros(B, N, dtype=F64) if heading is None else heading
    return pf.init(x0, h, x1=x1)


def test_update_weights_estimates_and_selective_resampling():
    B, N = 3, 50
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, rls=False))
    state = _particle_state(pf, B, N)
    ll = torch.zeros(B, N, dtype=F64)
    ll[0] = torch.linspace(0.0, 100.0, N, dtype=F64)  # degenerate: ESS ≈ 1
    ll[2] = 0.1 * torch.randn(N, generator=_gen(9), dtype=F64)  # mild: no resampling
    out = pf.update(state, ll, _gen(0))
    assert isinstance(out, FilterStep)
    # reference weights, ESS and estimates (numpy, per sequence)
    for b in range(B):
        lw = state.log_weights[b].numpy() + ll[b].numpy()
        w = np.exp(lw - lw.max())
        w /= w.sum()
        assert out.ess[b].item() == pytest.approx(1 / (w ** 2).sum(), rel=1e-10)
        assert np.allclose(out.mean[b].numpy(), w @ state.x_prev[b].numpy(), atol=1e-12)
        assert np.allclose(out.best[b].numpy(), state.x_prev[b, w.argmax()].numpy())
        lse = np.log(np.mean(np.exp(ll[b].numpy() - ll[b].numpy().max()))) + ll[b].numpy().max()
        assert out.log_evidence[b].item() == pytest.approx(lse, rel=1e-10)
    assert out.resampled.tolist() == [True, False, False]
    assert torch.equal(out.resampled, out.ess < 0.5 * N)
    new = out.state
    # the resampled sequence: uniform weights, copies of the old particles (mostly the best one)
    assert torch.allclose(new.log_weights[0], torch.full((N,), -math.log(N), dtype=F64))
    assert (new.x_prev[0] == state.x_prev[0, -1]).all(-1).sum() >= N // 2
    rows = {tuple(r) for r in state.x_prev[0].tolist()}
    assert all(tuple(r) in rows for r in new.x_prev[0].tolist())
    # the others keep their particles and their (reweighted) weights
    for b in (1, 2):
        assert torch.equal(new.x_prev[b], state.x_prev[b]) and torch.equal(new.x_prev2[b], state.x_prev2[b])
        assert torch.allclose(new.log_weights[b], torch.log_softmax(state.log_weights[b] + ll[b], -1))
    assert torch.equal(out.log_likelihood, ll)


@pytest.mark.parametrize("threshold, expected", [(0.0, False), (1.0, True)])
def test_ess_threshold_extremes(threshold, expected):
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=20, ess_threshold=threshold, rls=False))
    state = _particle_state(pf, 2, 20)
    ll = torch.randn(2, 20, generator=_gen(1), dtype=F64)
    assert pf.update(state, ll, _gen(0)).resampled.tolist() == [expected, expected]


def test_resampled_flag_follows_ess_over_a_run():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=40, ess_threshold=0.6))
    y = torch.randn(4, 15, 2, generator=_gen(2), dtype=F64)
    out = pf.run(pf.init(torch.zeros(4, 2, dtype=F64), torch.zeros(4, dtype=F64), generator=_gen(0)),
                 _gauss_ll(y, 0.2), 15, _gen(1))
    assert torch.equal(out.resampled, out.ess < 0.6 * 40)
    assert out.resampled.any() and not out.resampled.all()
    assert torch.all((out.ess >= 1 - 1e-9) & (out.ess <= 40 + 1e-9))


def test_lost_rows_stay_finite_for_many_steps():
    B, N, T = 4, 30, 60
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N))
    y = torch.randn(B, T, 2, generator=_gen(0), dtype=F64) * 0.3
    good = _gauss_ll(y, 0.1)

    def f(t, x, h):
        ll = good(t, x, h)
        ll[0] = -math.inf
        ll[1] = math.nan
        ll[3, ::2] = -math.inf  # half of the particles impossible
        return ll

    state = pf.init(torch.zeros(B, 2, dtype=F64), torch.zeros(B, dtype=F64), generator=_gen(1))
    out = pf.run(state, f, T, _gen(2))
    s = out.state
    for t in (s.x_prev, s.x_prev2, s.heading, s.log_weights, s.M, s.P, out.mean, out.ess):
        assert torch.isfinite(t).all()
    assert torch.allclose(torch.logsumexp(s.log_weights, -1), torch.zeros(B, dtype=F64))
    assert out.lost[:2].all() and not out.lost[2:].any()
    assert torch.isneginf(out.log_evidence[:2]).all() and torch.isfinite(out.log_evidence[2:]).all()
    # lost sequences keep the prior weights (uniform here: never reweighted) and skip the RLS
    assert torch.allclose(s.log_weights[:2], torch.full((2, N), -math.log(N), dtype=F64))
    assert not out.resampled[:2].any()
    assert torch.equal(s.M[:2], state.M[:2]) and torch.equal(s.P[:2], state.P[:2])
    assert not torch.equal(s.M[2], state.M[2])
    # the impossible half of sequence 3 never survives a resampling
    assert out.resampled[3].any()


# ------------------------------------------------------------------ heading
def test_circular_mean_across_pi():
    h = torch.tensor([[math.pi - 0.1, -math.pi + 0.1], [math.pi - 0.1, -math.pi + 0.1]], dtype=F64)
    lw = torch.log(torch.tensor([[0.5, 0.5], [0.75, 0.25]], dtype=F64))
    got = circular_mean(h, lw)
    assert abs(abs(got[0].item()) - math.pi) < 1e-12  # not 0, the arithmetic mean
    w = lw.exp().numpy()
    ref = np.arctan2((w * np.sin(h.numpy())).sum(1), (w * np.cos(h.numpy())).sum(1))
    assert np.allclose(got.numpy(), ref, atol=1e-12)
    assert got[1].item() == pytest.approx(math.pi - math.atan(0.5 * math.tan(0.1)), abs=1e-12)


def test_filter_heading_mean_and_wrap():
    N = 40
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, rls=False, heading_noise=0.0))
    rng = np.random.default_rng(0)
    h = torch.tensor(rng.uniform(-0.2, 0.2, (2, N)), dtype=F64) + math.pi  # straddles ±π once wrapped
    state = _particle_state(pf, 2, N, heading=h)
    assert torch.all((state.heading >= -math.pi) & (state.heading < math.pi))
    ll = torch.randn(2, N, generator=_gen(3), dtype=F64)
    out = pf.update(pf.predict(state, _gen(1)), ll, _gen(2))
    w = torch.softmax(ll, -1).numpy()
    ref = np.arctan2((w * np.sin(h.numpy())).sum(1), (w * np.cos(h.numpy())).sum(1))
    assert np.allclose(np.cos(out.heading_mean.numpy() - ref), 1.0, atol=1e-12)
    assert torch.all(out.heading_mean.abs() > math.pi - 0.2)
    best = ll.argmax(-1)
    assert torch.allclose(out.best_heading, wrap_angle(h[torch.arange(2), best]))


def test_heading_random_walk_statistics():
    N, sigma = 4000, 0.05
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, heading_noise=sigma, init_heading_spread=0.0))
    state = pf.init(torch.zeros(1, 2, dtype=F64), torch.zeros(1, dtype=F64), generator=_gen(0))
    g = _gen(1)
    for _ in range(4):
        state = pf.predict(state, g)
    # four steps of N(0, σ²): std 2σ
    assert state.heading.std().item() == pytest.approx(2 * sigma, rel=0.05)


# ------------------------------------------------------------------ prediction
def test_predict_matches_ar2_mean_and_noise():
    N = 20000
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, process_noise_scale=0.5, heading_noise=0.0))
    state = _particle_state(pf, 2, N)
    pred = pf.predict(state, _gen(0))
    assert torch.equal(pred.x_prev2, state.x_prev)
    mean = state.x_prev @ torch.tensor(M1).T + state.x_prev2 @ torch.tensor(M2).T
    resid = (pred.x_prev - mean).reshape(-1, 2).numpy()
    assert np.allclose(np.cov(resid.T), 0.25 * Q, rtol=0.05, atol=1e-4)
    assert np.abs(resid.mean(0)).max() < 5 * math.sqrt(0.25 * Q.max() / resid.shape[0])
    # the noise is L_Q ε with ε = randn(N, p) per sequence, drawn first
    eps = torch.randn(2, N, 2, generator=_gen(0), dtype=F64)
    L = torch.linalg.cholesky(torch.tensor(Q))
    assert torch.allclose(pred.x_prev, mean + 0.5 * eps @ L.T, atol=1e-12)


def test_init_from_estimates():
    N = 5000
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N, init_spread=2.0, init_heading_spread=0.3))
    x0 = torch.tensor([[0.1, 0.2], [1.0, -1.0]], dtype=F64)
    x1 = x0 + 0.05
    state = pf.init(x0, torch.tensor([0.0, 3.0], dtype=F64), x1=x1, generator=_gen(0))
    assert state.x_prev.shape == (2, N, 2) and state.M.shape == (2, 2, 4) and state.P.shape == (2, 4, 4)
    assert torch.allclose(state.x_prev - state.x_prev2, torch.full_like(state.x_prev, 0.05))  # velocity kept
    d = (state.x_prev2 - x0[:, None]).reshape(-1, 2).numpy()
    assert np.allclose(np.cov(d.T), 4.0 * Q, rtol=0.08, atol=1e-3)
    assert torch.equal(state.est_prev, x1) and torch.equal(state.est_prev2, x0)
    assert circular_mean(state.heading, state.log_weights)[1].item() == pytest.approx(3.0, abs=0.02)
    # zero spread needs no generator; x1 defaults to x0
    still = pf.init(x0, torch.zeros(2, dtype=F64), spread=0.0, heading_spread=0.0)
    assert torch.equal(still.x_prev, x0[:, None].expand(2, N, 2)) and torch.equal(still.x_prev2, still.x_prev)


# ------------------------------------------------------------------ RLS
def _ar2_sequence(m1, m2, T, noise, seed):
    rng = np.random.default_rng(seed)
    xs = [np.zeros(m1.shape[0]), rng.normal(size=m1.shape[0]) * noise]
    for _ in range(T - 2):
        xs.append(m1 @ xs[-1] + m2 @ xs[-2] + rng.normal(size=m1.shape[0]) * noise)
    return np.array(xs)


def _rls_reference(W0, A0, seq, lam):
    """Closed form of RLS with forgetting from (W0, P0 = A0⁻¹) over the triples of seq:
    W = (λ^n W0 A0 + Σ λ^{n−i} y_i z_iᵀ)(λ^n A0 + Σ λ^{n−i} z_i z_iᵀ)⁻¹."""
    Z = np.hstack([seq[1:-1], seq[:-2]])
    Y = seq[2:]
    n = len(Y)
    f = lam ** np.arange(n - 1, -1, -1)
    A = lam ** n * A0 + (Z * f[:, None]).T @ Z
    Bm = lam ** n * W0 @ A0 + (Y * f[:, None]).T @ Z
    return Bm @ np.linalg.inv(A), np.linalg.inv(A)


@pytest.mark.parametrize("fitted, lam, delta", [(True, 1.0, 1e-6), (False, 0.97, 0.01)],
                         ids=["fitted-lambda1", "cold-start-forgetting"])
def test_rls_matches_closed_form_and_dynamics_update(fitted, lam, delta):
    """RLS vs the weighted least-squares closed form and vs AR2Dynamics.update, per sequence.

    The guards are set out of the way: no spectral-radius clamp (``max_spectral_radius`` huge;
    early cold-start iterates are unstable) and an anti-windup cap ``tr P_0`` that the excitation
    keeps P under (with a fitted start and λ < 1 the cap becomes active by design, so the closed
    form is checked with λ = 1 there and with forgetting from a cold start).
    """
    p = 2
    train = torch.tensor(_ar2_sequence(M1, M2, 60, 0.2, seed=0))
    make = (lambda: AR2Dynamics(p).fit(train)) if fitted else (lambda: _dynamics(0.8 * M1, 0.5 * M2))  # noqa: E731
    dyn = make()
    pf = ParticleFilter(dyn, FilterSettings(n_particles=4, rls_forgetting=lam, rls_delta=delta,
                                            max_spectral_radius=1e6))
    G = dyn.normal_matrix.numpy()
    assert bool(np.any(G != 0)) == fitted
    A0 = G + delta * np.eye(2 * p)
    assert np.allclose(pf.rls_initial_P().numpy(), np.linalg.inv(A0))
    m1b, m2b = 0.9 * M1[::-1, ::-1].copy(), M2.T.copy()
    seqs = [_ar2_sequence(M1, M2, 40, 0.2, seed=1), _ar2_sequence(m1b, m2b, 40, 0.2, seed=2)]
    X = torch.tensor(np.stack(seqs))  # (B, T, p)
    state = pf.init(X[:, 0], torch.zeros(2, dtype=F64), x1=X[:, 1], spread=0.0, heading_spread=0.0)
    no = torch.zeros(2, dtype=torch.bool)
    cap = np.trace(np.linalg.inv(A0))
    for t in range(2, X.shape[1]):
        state = pf.correct_dynamics(state, X[:, t], no)
        assert torch.all(state.P.diagonal(dim1=1, dim2=2).sum(-1) < cap)  # anti-windup inactive
    W0 = torch.cat([dyn.M1, dyn.M2], 1).detach().numpy()
    for b in range(2):
        W, Pn = _rls_reference(W0, A0, seqs[b], lam)
        assert np.allclose(state.M[b].numpy(), W, atol=1e-8), b
        assert np.allclose(state.P[b].numpy(), Pn, atol=1e-8, rtol=1e-8), b
        # the same corrections by AR2Dynamics.update (one model, triples in order)
        ref = make().reset_rls(delta, forgetting=lam)
        Xb = X[b]
        ref.update(Xb[2:], Xb[1:-1], Xb[:-2])
        assert torch.allclose(state.M[b], torch.cat([ref.M1, ref.M2], 1).detach(), atol=1e-9)
        assert torch.allclose(state.P[b], ref.rls_P, atol=1e-9)
    assert torch.equal(state.est_prev, X[:, -1]) and torch.equal(state.est_prev2, X[:, -2])
    # the dynamics module itself is never modified by the filter
    assert np.array_equal(torch.cat([dyn.M1, dyn.M2], 1).detach().numpy(), W0)


@pytest.mark.parametrize("fitted", [False, True], ids=["cold-start", "fitted"])
def test_rls_moves_toward_true_dynamics(fitted):
    """Track a sequence of a different AR(2) model with a near-perfect likelihood (σ = 0.01)."""
    Mt1, Mt2 = np.array([[1.6, 0.1], [-0.1, 1.5]]), np.array([[-0.8, 0.0], [0.0, -0.75]])
    Md1, Md2 = 1.2 * np.eye(2), -0.5 * np.eye(2)
    truth = torch.tensor(_ar2_sequence(Mt1, Mt2, 202, 0.1, seed=0))
    if fitted:
        dyn = AR2Dynamics(2).fit(torch.tensor(_ar2_sequence(Md1, Md2, 302, 0.1, seed=1)))
        dyn.noise_cov.mul_(4.0)  # wide enough for the particles to follow the other model
    else:
        dyn = _dynamics(Md1, Md2, 0.04 * np.eye(2))
    W_true = np.hstack([Mt1, Mt2])
    W_start = torch.cat([dyn.M1, dyn.M2], 1).detach().numpy()
    results = {}
    for rls in (True, False):
        pf = ParticleFilter(dyn, FilterSettings(n_particles=300, heading_noise=0.0, rls=rls))
        state = pf.init(truth[None, 0], torch.zeros(1, dtype=F64), x1=truth[None, 1], generator=_gen(0))
        f = lambda t, x, h: -0.5 * ((x - truth[t + 2]) ** 2).sum(-1) / 0.01 ** 2  # noqa: E731
        results[rls] = pf.run(state, f, 200, _gen(1))
    W_end = results[True].state.M[0].numpy()
    assert np.linalg.norm(W_end - W_true) < 0.5 * np.linalg.norm(W_start - W_true)
    assert _radius(W_end[:, :2], W_end[:, 2:]) <= DEFAULT_MAX_SPECTRAL_RADIUS + 1e-9
    assert np.array_equal(results[False].state.M[0].numpy(), W_start)
    assert torch.equal(results[False].state.P, pf.rls_initial_P()[None])
    assert (results[True].mean[0] - truth[2:]).abs().max() < 0.3


def test_spectral_radius_clamp():
    rng = np.random.default_rng(0)
    M = torch.tensor(rng.normal(size=(5, 3, 6)) * 0.9)
    out = _clamp_radius(M, 0.8)
    for b in range(5):
        m1, m2 = M[b, :, :3].numpy(), M[b, :, 3:].numpy()
        rho = _radius(m1, m2)
        got = out[b].numpy()
        if rho <= 0.8:
            assert np.array_equal(got, M[b].numpy())
        else:
            c = 0.8 / rho
            assert np.allclose(got, np.hstack([c * m1, c * c * m2]))
            assert _radius(got[:, :3], got[:, 3:]) == pytest.approx(0.8, rel=1e-9)
            ev, ev_c = np.linalg.eigvals(_companion(m1, m2)), np.linalg.eigvals(_companion(got[:, :3], got[:, 3:]))
            assert np.allclose(np.sort_complex(c * ev), np.sort_complex(ev_c), atol=1e-9)


def test_rls_guards_explosion_and_windup():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=4, rls_forgetting=0.9, max_spectral_radius=0.95))
    # an exploding sequence x_t = 1.1 x_{t−1}: unguarded RLS would learn a radius of 1.1
    seq = torch.tensor([[1.1 ** t, -(1.1 ** t)] for t in range(30)], dtype=F64)
    seq = seq + 0.01 * torch.randn(30, 2, generator=_gen(0), dtype=F64)
    state = pf.init(seq[None, 0], torch.zeros(1, dtype=F64), x1=seq[None, 1], spread=0.0, heading_spread=0.0)
    no = torch.zeros(1, dtype=torch.bool)
    for t in range(2, 30):
        state = pf.correct_dynamics(state, seq[None, t], no)
        W = state.M[0].numpy()
        assert _radius(W[:, :2], W[:, 2:]) <= 0.95 + 1e-9
    # zero estimates excite nothing: forgetting alone would grow P by 1/λ per frame
    cap = pf.rls_initial_P().trace().item()
    zero = torch.zeros(1, 2, dtype=F64)
    state = pf.init(zero, torch.zeros(1, dtype=F64), spread=0.0, heading_spread=0.0)
    for _ in range(300):
        state = pf.correct_dynamics(state, zero, no)
    assert torch.isfinite(state.P).all() and state.P[0].trace().item() <= cap * (1 + 1e-9)
    # lost frames and non-finite estimates are skipped
    before = state
    state = pf.correct_dynamics(state, torch.ones(1, 2, dtype=F64), torch.ones(1, dtype=torch.bool))
    assert torch.equal(state.M, before.M) and torch.equal(state.est_prev, torch.ones(1, 2, dtype=F64))
    state2 = pf.correct_dynamics(state, torch.full((1, 2), math.nan, dtype=F64), no)
    assert torch.equal(state2.M, state.M) and torch.equal(state2.est_prev, state.est_prev)


def test_cold_start_P0():
    pf = ParticleFilter(_dynamics(), FilterSettings(rls_delta=1e-2))
    assert torch.allclose(pf.rls_initial_P(), torch.eye(4, dtype=F64) * 100.0)


# ------------------------------------------------------------------ device / dtype
def test_device_dtype(device, dtype):
    N, B, T = 32, 2, 6
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=N)).to(device=device, dtype=dtype)
    y = torch.randn(B, T, 2, generator=_gen(0), dtype=dtype).to(device)
    state = pf.init(torch.zeros(B, 2, dtype=dtype, device=device), torch.zeros(B, dtype=dtype, device=device),
                    generator=_gen(1))
    out = pf.run(state, [lambda x, h, t=t: -0.5 * ((x - y[:, t, None]) ** 2).sum(-1) / 0.1 for t in range(T)],
                 None, _gen(2))
    for t in (out.mean, out.heading_mean, out.best, out.ess, out.log_evidence, out.state.x_prev,
              out.state.M, out.state.P, out.state.log_weights):
        assert t.dtype == dtype and t.device.type == device.type
        assert torch.isfinite(t).all()
    assert out.resampled.dtype == torch.bool and out.lost.dtype == torch.bool
    assert out.mean.shape == (B, T, 2) and out.ess.shape == (B, T)
    if dtype == F64 and device.type != "cpu":
        # the draws come from the CPU generator: the same run as on the CPU, up to rounding
        pf64 = ParticleFilter(_dynamics(), FilterSettings(n_particles=N))
        y64 = y.cpu()
        ref = pf64.run(pf64.init(torch.zeros(B, 2, dtype=F64), torch.zeros(B, dtype=F64), generator=_gen(1)),
                       [lambda x, h, t=t: -0.5 * ((x - y64[:, t, None]) ** 2).sum(-1) / 0.1 for t in range(T)],
                       None, _gen(2))
        assert torch.allclose(out.mean.cpu(), ref.mean, atol=1e-8)


def test_autograd_likelihood_is_detached():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=8))
    dyn_params = [p.requires_grad for p in pf.dynamics.parameters()]
    assert all(dyn_params)
    scale = torch.tensor(2.0, dtype=F64, requires_grad=True)
    state = pf.init(torch.zeros(1, 2, dtype=F64), torch.zeros(1, dtype=F64), generator=_gen(0))
    out = pf.step(state, lambda x, h: -scale * (x ** 2).sum(-1), _gen(1))
    for t in (out.mean, out.log_likelihood, out.state.x_prev, out.state.M, out.state.log_weights):
        assert not t.requires_grad


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("kwargs, match", [
    ({"n_particles": 0}, r"n_particles must be an int >= 1, got 0"),
    ({"n_particles": 2.5}, r"n_particles must be an int >= 1, got 2.5"),
    ({"n_particles": True}, r"n_particles must be an int >= 1, got True"),
    ({"resampler": "bogus"}, r"unknown resampler 'bogus'; valid names are multinomial, residual"),
    ({"ess_threshold": 1.5}, r"ess_threshold must be a finite number in \[0, 1\], got 1.5"),
    ({"process_noise_scale": -1.0}, r"process_noise_scale must be a finite number in \[0, inf\), got -1.0"),
    ({"heading_noise": math.nan}, r"heading_noise must be a finite number"),
    ({"rls": "yes"}, r"rls must be a bool, got 'yes'"),
    ({"rls_forgetting": 0.0}, r"rls_forgetting must be a finite number in \(0, 1\], got 0.0"),
    ({"rls_delta": 0}, r"rls_delta must be a finite number in \(0, inf\), got 0"),
    ({"max_spectral_radius": -0.1}, r"max_spectral_radius must be"),
    ({"init_spread": -1}, r"init_spread must be"),
    ({"init_heading_spread": "x"}, r"init_heading_spread must be"),
])
def test_settings_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        FilterSettings(**kwargs)


def test_construction_errors():
    with pytest.raises(DTypeError, match="dynamics must be an AR2Dynamics, got str"):
        ParticleFilter("ar2")
    with pytest.raises(DTypeError, match="settings must be a FilterSettings, got dict"):
        ParticleFilter(_dynamics(), {"n_particles": 3})
    with pytest.raises(NotFittedError, match="not fitted"):
        ParticleFilter(AR2Dynamics(2))
    s = FilterSettings()
    with pytest.raises(Exception):
        s.n_particles = 3  # frozen


def test_init_errors():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=10))
    z = torch.zeros(2, 2, dtype=F64)
    h = torch.zeros(2, dtype=F64)
    with pytest.raises(ShapeError, match=r"x0 must have shape \(B, 2\), got \(2, 3\)"):
        pf.init(torch.zeros(2, 3, dtype=F64), h, generator=_gen(0))
    with pytest.raises(ShapeError, match=r"x0 must be an estimate \(B, 2\) or particles \(B, 10, 2\), got \(2,\)"):
        pf.init(torch.zeros(2, dtype=F64), h, generator=_gen(0))
    with pytest.raises(ShapeError, match=r"x0 must have shape \(B, 10, 2\), got \(2, 9, 2\)"):
        pf.init(torch.zeros(2, 9, 2, dtype=F64), torch.zeros(2, 9, dtype=F64))
    with pytest.raises(ShapeError, match=r"heading0 must have shape \(2\), got \(3,\)"):
        pf.init(z, torch.zeros(3, dtype=F64), generator=_gen(0))
    with pytest.raises(ShapeError, match=r"x1 must have shape \(2, 2\), got \(1, 2\)"):
        pf.init(z, h, x1=torch.zeros(1, 2, dtype=F64), generator=_gen(0))
    with pytest.raises(DTypeError, match="x0 has dtype torch.float32 but the AR\\(2\\) model is torch.float64"):
        pf.init(z.float(), h, generator=_gen(0))
    with pytest.raises(InputError, match="x1 contains NaN or infinite values"):
        pf.init(z, h, x1=torch.full((2, 2), math.nan, dtype=F64), generator=_gen(0))
    with pytest.raises(ConfigError, match="needs a generator"):
        pf.init(z, h)
    with pytest.raises(ConfigError, match=r"spread must be a finite number in \[0, inf\), got -1.0"):
        pf.init(z, h, spread=-1.0, generator=_gen(0))
    with pytest.raises(ShapeError, match=r"got 3 generators for a batch of shape \(2,\)"):
        pf.init(z, h, generator=[_gen(0)] * 3)
    with pytest.raises(ShapeError, match="at least one sequence"):
        pf.init(torch.zeros(0, 2, dtype=F64), torch.zeros(0, dtype=F64), generator=_gen(0))


def test_step_errors():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=10))
    state = pf.init(torch.zeros(2, 2, dtype=F64), torch.zeros(2, dtype=F64), generator=_gen(0))
    returned = r"the value returned by log_likelihood_fn must have shape "
    with pytest.raises(ShapeError, match=returned + r"\(2, 10\), got \(2, 11\)"):
        pf.step(state, lambda x, h: torch.zeros(2, 11, dtype=F64), _gen(0))
    with pytest.raises(ShapeError, match=r"must have shape \(2, 10\), got \(2, 10, 1\)"):
        pf.step(state, lambda x, h: torch.zeros(2, 10, 1, dtype=F64), _gen(0))
    with pytest.raises(DTypeError, match="log_likelihood_fn must be a torch.Tensor, got list"):
        pf.step(state, lambda x, h: [0.0] * 10, _gen(0))
    with pytest.raises(DTypeError, match="must be a floating-point tensor, got torch.int64"):
        pf.step(state, lambda x, h: torch.zeros(2, 10, dtype=torch.int64), _gen(0))
    with pytest.raises(DTypeError, match="log_likelihood_fn must be callable, got int"):
        pf.step(state, 3, _gen(0))
    with pytest.raises(ShapeError, match=r"log_likelihood must have shape \(2, 10\), got \(10,\)"):
        pf.update(state, torch.zeros(10, dtype=F64), _gen(0))
    # a float32 log-likelihood is accepted and cast to the state's dtype
    assert pf.update(state, torch.zeros(2, 10), _gen(0)).log_likelihood.dtype == F64
    with pytest.raises(DTypeError, match="generator must be a torch.Generator or a sequence"):
        pf.predict(state, 7)
    with pytest.raises(ShapeError, match=r"got 1 generators for a batch of shape \(2,\)"):
        pf.predict(state, [_gen(0)])
    with pytest.raises(DTypeError, match="state must be a FilterState, got dict"):
        pf.predict({}, _gen(0))
    other = ParticleFilter(_dynamics(np.eye(3), np.zeros((3, 3)), np.eye(3)), FilterSettings(n_particles=10))
    with pytest.raises(ShapeError, match=r"state.x_prev must have shape \(B, N, 3\), got \(2, 10, 2\)"):
        other.predict(state, _gen(0))
    with pytest.raises(DTypeError, match="state.x_prev has dtype torch.float32"):
        pf.predict(FilterState(**{k: v.float() for k, v in vars(state).items()}), _gen(0))
    with pytest.raises(ShapeError, match=r"estimate must have shape \(2, 2\), got \(2,\)"):
        pf.correct_dynamics(state, torch.zeros(2, dtype=F64), torch.zeros(2, dtype=torch.bool))
    with pytest.raises(DTypeError, match="lost must be a bool tensor"):
        pf.correct_dynamics(state, torch.zeros(2, 2, dtype=F64), torch.zeros(2))
    if torch.cuda.is_available():
        with pytest.raises(DeviceError, match="is on cuda"):
            pf.update(state, torch.zeros(2, 10, dtype=F64, device="cuda"), _gen(0))


def test_run_errors():
    pf = ParticleFilter(_dynamics(), FilterSettings(n_particles=10))
    state = pf.init(torch.zeros(1, 2, dtype=F64), torch.zeros(1, dtype=F64), generator=_gen(0))
    ll = lambda t, x, h: torch.zeros(1, 10, dtype=F64)  # noqa: E731
    with pytest.raises(ConfigError, match="steps is required"):
        pf.run(state, ll, None, _gen(0))
    with pytest.raises(ConfigError, match="steps must be an int >= 1, got 0"):
        pf.run(state, ll, 0, _gen(0))
    with pytest.raises(ConfigError, match="steps=3 but only 2 log-likelihood functions"):
        pf.run(state, [lambda x, h: torch.zeros(1, 10, dtype=F64)] * 2, 3, _gen(0))
    with pytest.raises(DTypeError, match=r"log_likelihood\[1\] must be callable, got int"):
        pf.run(state, [lambda x, h: torch.zeros(1, 10, dtype=F64), 1], None, _gen(0))
    with pytest.raises(DTypeError, match="log_likelihood must be a callable f\\(t, x, heading\\) or a sequence"):
        pf.run(state, 5, 3, _gen(0))
    seen = []
    out = pf.run(state, lambda t, x, h: (seen.append(t), torch.zeros(1, 10, dtype=F64))[1], 3, _gen(0))
    assert seen == [0, 1, 2] and out.mean.shape == (1, 3, 2)
    assert torch.equal(pf(state, lambda x, h: torch.zeros(1, 10, dtype=F64), _gen(5)).mean,
                       pf.step(state, lambda x, h: torch.zeros(1, 10, dtype=F64), _gen(5)).mean)


def test_the_dynamics_constants_are_kept_until_the_dynamics_change():
    """The noise's factor, the mode search's σ and the RLS bound are computed once per dynamics and
    recomputed when the dynamics are refit, changed in place or replaced: always equal (bit for bit)
    to a fresh computation."""
    train = torch.tensor(_ar2_sequence(M1, M2, 60, 0.2, seed=0))
    dyn = AR2Dynamics(2).fit(train)
    pf = ParticleFilter(dyn, FilterSettings(n_particles=4, process_noise_scale=0.5))

    def fresh():
        fresh_pf = ParticleFilter(pf.dynamics, pf.settings)
        return fresh_pf.noise_tril(), fresh_pf.mode_scale(), fresh_pf.rls_initial_P().diagonal().sum()

    def kept():
        return pf.noise_tril(), pf.mode_scale(), pf._rls_cap()

    first = kept()
    assert all(a is b for a, b in zip(first, kept()))  # kept, not recomputed
    for a, b in zip(first, fresh()):
        assert torch.equal(a, b)
    torch.testing.assert_close(first[0], 0.5 * torch.linalg.cholesky(dyn.noise_cov), rtol=0, atol=0)
    with torch.no_grad():
        dyn.noise_cov.mul_(4.0)  # changed in place
    now = kept()
    torch.testing.assert_close(now[0], 2 * first[0])
    torch.testing.assert_close(now[1], 2 * first[1])
    dyn.fit(torch.tensor(_ar2_sequence(M1, M2, 80, 0.5, seed=3)))  # refit: a new normal matrix and noise
    for a, b in zip(kept(), fresh()):
        assert torch.equal(a, b)
    assert not torch.equal(kept()[2], first[2]) and not torch.equal(kept()[0], now[0])
    pf.dynamics = _dynamics()  # replaced
    for a, b in zip(kept(), fresh()):
        assert torch.equal(a, b)
