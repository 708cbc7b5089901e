"""AR(2) dynamics (paper eq. 6) against numpy least squares and naive roll-out loops."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.space import AR2Dynamics, FineTuneReport, NotFittedError
from motionbase.space.dynamics import NOISE_REG

P = 3


def _stable_ar2(p: int = P, seed: int = 0, radius: float = 0.95):
    """Random M1, M2 whose companion matrix [[M1, M2], [I, 0]] has spectral radius <= radius."""
    rng = np.random.default_rng(seed)
    M1 = rng.standard_normal((p, p)) * 0.6
    M2 = rng.standard_normal((p, p)) * 0.3
    while True:
        comp = np.block([[M1, M2], [np.eye(p), np.zeros((p, p))]])
        if np.abs(np.linalg.eigvals(comp)).max() <= radius:
            return torch.tensor(M1), torch.tensor(M2)
        M1, M2 = 0.9 * M1, 0.81 * M2


def _simulate(M1, M2, T, seed, noise=0.1, x0=None, x1=None):
    """x_t = M1 x_{t−1} + M2 x_{t−2} + v_t with a seeded generator (float64)."""
    g = torch.Generator().manual_seed(seed)
    p = M1.shape[0]
    xs = [torch.zeros(p, dtype=torch.float64) if x0 is None else x0,
          torch.randn(p, generator=g, dtype=torch.float64) if x1 is None else x1]
    for _ in range(T - 2):
        xs.append(M1 @ xs[-1] + M2 @ xs[-2] + noise * torch.randn(p, generator=g, dtype=torch.float64))
    return torch.stack(xs)


def _np_pairs(seqs):
    Z = np.concatenate([np.hstack([s[1:-1], s[:-2]]) for s in seqs])
    Y = np.concatenate([s[2:] for s in seqs])
    return Z, Y


def _np_fit(seqs):
    """Least squares on per-sequence pairs with numpy.linalg.lstsq; returns M1, M2, raw residual cov."""
    Z, Y = _np_pairs(seqs)
    W, *_ = np.linalg.lstsq(Z, Y, rcond=None)
    p = Y.shape[1]
    R = Y - Z @ W
    return W[:p].T, W[p:].T, R.T @ R / (len(Z) - 2 * p)


def test_least_squares_matches_numpy(device, dtype):
    M1, M2 = _stable_ar2(seed=1)
    seqs = [_simulate(M1, M2, 80, seed=2), _simulate(M1, M2, 60, seed=3)]
    model = AR2Dynamics(P).fit([s.to(device=device, dtype=dtype) for s in seqs])
    assert model.M1.dtype == dtype and model.M1.device.type == device.type
    assert isinstance(model.M1, torch.nn.Parameter)
    r1, r2, Q = _np_fit([s.numpy() for s in seqs])
    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else dict(rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(model.M1.detach().cpu().double().numpy(), r1, **tol)
    np.testing.assert_allclose(model.M2.detach().cpu().double().numpy(), r2, **tol)
    allx = np.concatenate([s.numpy() for s in seqs])
    floor = NOISE_REG * allx.var(axis=0).mean() + np.finfo(np.float32 if dtype == torch.float32 else np.float64).eps
    Q_ref = Q + (NOISE_REG * np.trace(Q) / P + floor) * np.eye(P)
    np.testing.assert_allclose(model.noise_cov.cpu().double().numpy(), Q_ref, **tol)


def test_pairs_never_cross_sequence_boundaries():
    M1, M2 = _stable_ar2(seed=4)
    a = _simulate(M1, M2, 40, seed=5)
    b = _simulate(M1, M2, 40, seed=6) + 25.0  # the join a[-1] -> b[0] is a big jump
    split = AR2Dynamics(P).fit([a, b])
    joined = AR2Dynamics(P).fit(torch.cat([a, b]))
    r1, r2, _ = _np_fit([a.numpy(), b.numpy()])
    np.testing.assert_allclose(split.M1.detach().numpy(), r1, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(split.M2.detach().numpy(), r2, rtol=1e-9, atol=1e-10)
    assert float((split.M1 - joined.M1).detach().abs().max()) > 1e-2


def test_single_tensor_equals_one_element_list():
    M1, M2 = _stable_ar2(seed=7)
    s = _simulate(M1, M2, 50, seed=8)
    a, b = AR2Dynamics(P).fit(s), AR2Dynamics(P).fit([s])
    assert torch.equal(a.M1, b.M1) and torch.equal(a.noise_cov, b.noise_cov)


def test_the_fit_is_reproducible_bit_for_bit():
    """The same sequences fit the same model, call after call (LAPACK's default CPU driver, pivoted
    QR, does not: a model trained twice from one config differed in its last bits)."""
    M1, M2 = _stable_ar2(seed=3)
    seqs = [_simulate(M1, M2, 120, seed=s) for s in (4, 5, 6)]
    fits = [AR2Dynamics(P).fit([x.clone() for x in seqs]) for _ in range(12)]
    assert all(torch.equal(f.M1, fits[0].M1) and torch.equal(f.M2, fits[0].M2)
               and torch.equal(f.noise_cov, fits[0].noise_cov) for f in fits)


def test_predict_rollout_and_prediction_error_against_loops(dtype):
    M1, M2 = _stable_ar2(seed=9)
    seqs = [_simulate(M1, M2, 30, seed=10).to(dtype), _simulate(M1, M2, 25, seed=11).to(dtype)]
    model = AR2Dynamics(P).fit(seqs)
    A, B = model.M1.detach(), model.M2.detach()
    x1, x0 = seqs[0][5], seqs[0][4]
    torch.testing.assert_close(model.predict(x1, x0), A @ x1 + B @ x0)
    batch_prev = seqs[0][1:7].reshape(2, 3, P)
    batch_prev2 = seqs[0][0:6].reshape(2, 3, P)
    out = model(batch_prev, batch_prev2)
    assert out.shape == (2, 3, P)
    loop = torch.stack([torch.stack([A @ u + B @ v for u, v in zip(r1, r2)]) for r1, r2 in zip(batch_prev, batch_prev2)])
    torch.testing.assert_close(out, loop)
    # roll-out
    roll = model.rollout(x0, x1, 4)
    assert roll.shape == (4, P)
    a, b, ref = x0, x1, []
    for _ in range(4):
        c = A @ b + B @ a
        ref.append(c)
        a, b = b, c
    torch.testing.assert_close(roll, torch.stack(ref))
    # k-step error: naive loop over all windows inside each sequence
    for k in (1, 3, 6):
        sq, count = 0.0, 0
        An, Bn = A.double().numpy(), B.double().numpy()
        for s in seqs:
            sn = s.double().numpy()
            for t in range(2, len(sn) - k + 1):
                a, b = sn[t - 2], sn[t - 1]
                for _ in range(k):
                    a, b = b, An @ b + Bn @ a
                sq += float(((b - sn[t + k - 1]) ** 2).sum())
                count += P
        ref_err = np.sqrt(sq / count)
        assert model.prediction_error(seqs, k=k) == pytest.approx(ref_err, rel=1e-4 if dtype == torch.float32 else 1e-10)


def test_sample_uses_generator_and_noise_covariance():
    M1, M2 = _stable_ar2(seed=12)
    model = AR2Dynamics(P).fit(_simulate(M1, M2, 300, seed=13, noise=0.3))
    x1 = torch.ones(P, dtype=torch.float64)
    x0 = torch.zeros(P, dtype=torch.float64)
    torch.manual_seed(0)
    state = torch.get_rng_state()
    n = 40_000
    a = model.sample(x1.expand(n, P), x0.expand(n, P), torch.Generator().manual_seed(1))
    b = model.sample(x1.expand(n, P), x0.expand(n, P), torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and torch.equal(state, torch.get_rng_state())
    mean = model.predict(x1, x0)
    d = (a - mean).detach().numpy()
    Q = model.noise_cov.numpy()
    assert np.all(np.abs(d.mean(0)) < 5 * np.sqrt(np.diag(Q) / n))
    prods = d[:, :, None] * d[:, None, :]
    assert np.all(np.abs(prods.mean(0) - Q) < 5 * prods.std(0) / np.sqrt(n))
    r = model.rollout(x0, x1, 5, generator=torch.Generator().manual_seed(2))
    assert r.shape == (5, P) and torch.equal(r, model.rollout(x0, x1, 5, generator=torch.Generator().manual_seed(2)))


def test_gradcheck_predict():
    M1, M2 = _stable_ar2(seed=14)
    model = AR2Dynamics(P).fit(_simulate(M1, M2, 50, seed=15))
    u = torch.randn(4, P, dtype=torch.float64, requires_grad=True)
    v = torch.randn(4, P, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(model.predict, (u, v))
    # and with respect to the learnable matrices, through the module itself
    m1 = model.M1.detach().clone().requires_grad_(True)
    m2 = model.M2.detach().clone().requires_grad_(True)
    call = lambda a, b: torch.func.functional_call(model, {"M1": a, "M2": b}, (u, v))  # noqa: E731
    assert torch.autograd.gradcheck(call, (m1, m2))
    out = model.predict(u, v).sum()
    out.backward()
    torch.testing.assert_close(model.M1.grad, torch.ones(4, P, dtype=torch.float64).T @ u.detach())


# ------------------------------------------------------------------------------- online (RLS)


def test_rls_lambda_one_continues_the_batch_solution():
    M1, M2 = _stable_ar2(seed=16)
    seq = _simulate(M1, M2, 3000, seed=17)
    model = AR2Dynamics(P).fit(seq[:300]).reset_rls(delta=1e-10)
    innov = model.update(seq[300:], seq[299:-1], seq[298:-2])
    assert innov.shape == (2700, P)
    batch = AR2Dynamics(P).fit(seq)
    torch.testing.assert_close(model.M1.detach(), batch.M1.detach(), atol=1e-7, rtol=0)
    torch.testing.assert_close(model.M2.detach(), batch.M2.detach(), atol=1e-7, rtol=0)
    # ... and the truth is recovered
    assert float((model.M1.detach() - M1).abs().max()) < 0.05
    assert float((model.M2.detach() - M2).abs().max()) < 0.05


def test_rls_cold_start_recovers_truth():
    M1, M2 = _stable_ar2(seed=18)
    seq = _simulate(M1, M2, 3000, seed=19)
    z = torch.zeros(P, P, dtype=torch.float64)
    model = AR2Dynamics(P, z, z, torch.eye(P, dtype=torch.float64)).reset_rls(delta=1e-3)
    model.update(seq[2:], seq[1:-1], seq[:-2])
    assert float((model.M1.detach() - M1).abs().max()) < 0.05
    assert float((model.M2.detach() - M2).abs().max()) < 0.05


def test_rls_forgetting_tracks_a_change_of_dynamics():
    Ma1, Ma2 = _stable_ar2(seed=20)
    Mb1, Mb2 = _stable_ar2(seed=21)
    first = _simulate(Ma1, Ma2, 1500, seed=22)
    second = _simulate(Mb1, Mb2, 1500, seed=23, x0=first[-2], x1=first[-1])
    after = torch.cat([first[-2:], second[2:]])  # the continuation, sharing the last two frames
    errs = {}
    for lam in (1.0, 0.99):
        model = AR2Dynamics(P).fit(first).reset_rls(delta=1e-8, forgetting=lam)
        model.update(after[2:], after[1:-1], after[:-2])
        W = torch.cat([model.M1.detach(), model.M2.detach()], 1)
        errs[lam] = float((W - torch.cat([Mb1, Mb2], 1)).abs().max())
    assert errs[0.99] < 0.1
    assert errs[0.99] < 0.5 * errs[1.0]


def test_update_one_at_a_time_equals_block():
    M1, M2 = _stable_ar2(seed=24)
    seq = _simulate(M1, M2, 120, seed=25)
    a = AR2Dynamics(P).fit(seq[:60]).reset_rls()
    b = AR2Dynamics(P).fit(seq[:60]).reset_rls()
    a.update(seq[60:], seq[59:-1], seq[58:-2])
    for t in range(60, 120):
        e = b.update(seq[t], seq[t - 1], seq[t - 2])
        assert e.shape == (P,)
    torch.testing.assert_close(a.M1, b.M1, atol=1e-12, rtol=0)
    torch.testing.assert_close(a.rls_P, b.rls_P, atol=1e-9, rtol=1e-9)


# -------------------------------------------------------------------------------- fine-tuning


def test_fine_tune_never_worsens_validation_one_step_error():
    M1, M2 = _stable_ar2(seed=26)
    train = [_simulate(M1, M2, 60, seed=27), _simulate(M1, M2, 60, seed=28)]
    model = AR2Dynamics(P).fit(train)
    ls1, ls2 = model.M1.detach().clone(), model.M2.detach().clone()
    rep = model.fine_tune(train, k=5, steps=30, lr=1e-2)  # validation = training sequences
    assert isinstance(rep, FineTuneReport)
    assert rep.one_step_after <= rep.one_step_before + 1e-12
    assert rep.one_step_after == pytest.approx(model.prediction_error(train, 1), rel=1e-12)
    # least squares minimises the one-step error on these very sequences: any step worsens it
    assert not rep.accepted and rep.best_step == 0
    assert torch.equal(model.M1.detach(), ls1) and torch.equal(model.M2.detach(), ls2)
    assert model.M1.grad is None and model.M1.requires_grad


def test_fine_tune_accepts_an_improvement_and_reports_it():
    M1, M2 = _stable_ar2(seed=29)
    train = [_simulate(M1, M2, 80, seed=30), _simulate(M1, M2, 80, seed=31)]
    val = [_simulate(M1, M2, 80, seed=32)]
    g = torch.Generator().manual_seed(0)
    off1 = M1 + 0.15 * torch.randn(P, P, generator=g, dtype=torch.float64)
    off2 = M2 + 0.15 * torch.randn(P, P, generator=g, dtype=torch.float64)
    model = AR2Dynamics(P, off1, off2, torch.eye(P, dtype=torch.float64))
    before = model.prediction_error(val, 1), model.prediction_error(val, 5)
    rep = model.fine_tune(train, k=5, steps=150, lr=1e-2, val_sequences=val)
    assert rep.accepted and rep.best_step > 0
    assert rep.one_step_before == pytest.approx(before[0]) and rep.k_step_before == pytest.approx(before[1])
    assert rep.one_step_after <= rep.one_step_before
    assert rep.k_step_after < 0.9 * rep.k_step_before
    # it gets as good as the true dynamics on the held-out sequence
    truth = AR2Dynamics(P, M1, M2, torch.eye(P, dtype=torch.float64))
    assert rep.k_step_after < 1.05 * truth.prediction_error(val, 5)
    assert rep.k_step_after == pytest.approx(model.prediction_error(val, 5), rel=1e-12)
    # Q was re-estimated from the new one-step residuals (no longer the identity)
    assert float((model.noise_cov - torch.eye(P, dtype=torch.float64)).abs().max()) > 0.5


def test_fine_tune_rejects_when_validation_gets_worse():
    # validation data from different dynamics: every step towards the training data hurts it
    M1, M2 = _stable_ar2(seed=33)
    N1, N2 = _stable_ar2(seed=34)
    train = [_simulate(M1, M2, 80, seed=35)]
    val = [_simulate(N1, N2, 80, seed=36)]
    model = AR2Dynamics(P, N1.clone(), N2.clone(), torch.eye(P, dtype=torch.float64))
    rep = model.fine_tune(train, k=3, steps=20, lr=5e-2, val_sequences=val)
    assert rep.one_step_after <= rep.one_step_before + 1e-12
    assert not rep.accepted and rep.best_step == 0
    assert rep.k_step_after == rep.k_step_before
    assert torch.equal(model.M1.detach(), N1) and torch.equal(model.noise_cov, torch.eye(P, dtype=torch.float64))


# -------------------------------------------------------------------------- state and errors


def test_state_dict_round_trip_with_rls_state():
    M1, M2 = _stable_ar2(seed=37)
    seq = _simulate(M1, M2, 100, seed=38)
    model = AR2Dynamics(P).fit(seq).reset_rls()
    model.update(seq[50:60], seq[49:59], seq[48:58])
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    fresh = AR2Dynamics(P)
    assert not fresh.is_fitted
    fresh.load_state_dict(torch.load(buf))
    assert fresh.is_fitted and fresh.M1.dtype == torch.float64 and fresh.rls_P.dtype == torch.float64
    torch.testing.assert_close(fresh.predict(seq[1], seq[0]), model.predict(seq[1], seq[0]))
    torch.testing.assert_close(fresh.rls_P, model.rls_P)
    e1 = fresh.update(seq[70], seq[69], seq[68])
    e2 = model.update(seq[70], seq[69], seq[68])
    torch.testing.assert_close(e1, e2)


def test_fit_errors():
    M1, M2 = _stable_ar2(seed=39)
    s = _simulate(M1, M2, 40, seed=40)
    with pytest.raises(ShapeError, match=r"sequences\[1\] needs at least 3 frames, got shape \(2, 3\)"):
        AR2Dynamics(P).fit([s, s[:2]])
    with pytest.raises(ShapeError, match=r"sequences must have shape \(T, 5\), got \(40, 3\)"):
        AR2Dynamics(5).fit(s)
    with pytest.raises(ShapeError, match=r"more than 2p = 6 regression pairs, got 5"):
        AR2Dynamics(P).fit(s[:7])
    bad = s.clone()
    bad[3, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        AR2Dynamics(P).fit(bad)
    with pytest.raises(ConfigError, match="reg must be a float >= 0"):
        AR2Dynamics(P).fit(s, reg=-1.0)


def test_use_errors():
    M1, M2 = _stable_ar2(seed=41)
    s = _simulate(M1, M2, 40, seed=42)
    with pytest.raises(NotFittedError, match="not fitted"):
        AR2Dynamics(P).predict(s[1].float(), s[0].float())
    model = AR2Dynamics(P).fit(s)
    with pytest.raises(ShapeError, match=r"x_prev must have shape \(\.\.\., 3\), got \(2,\)"):
        model.predict(s[1, :2], s[0])
    with pytest.raises(ShapeError, match="do not broadcast"):
        model.predict(s[:4], s[:3])
    with pytest.raises(DTypeError, match="float32 but the AR\\(2\\) model is torch.float64"):
        model.predict(s[1].float(), s[0].float())
    with pytest.raises(NotFittedError, match="reset_rls"):
        model.update(s[2], s[1], s[0])
    model.reset_rls()
    with pytest.raises(ShapeError, match="must have one shape"):
        model.update(s[2:5], s[1:3], s[0:3])
    with pytest.raises(ShapeError, match=r"\(p,\) or \(n, p\)"):
        model.update(s[:4].reshape(2, 2, 3), s[:4].reshape(2, 2, 3), s[:4].reshape(2, 2, 3))
    with pytest.raises(ShapeError, match="at least 12 frames"):
        model.prediction_error(s[:8], k=10)
    with pytest.raises(ConfigError, match="k must be >= 1"):
        model.prediction_error(s, k=0)
    with pytest.raises(ConfigError, match="steps must be >= 1"):
        model.rollout(s[0], s[1], 0)
    with pytest.raises(DTypeError, match="torch.Generator"):
        model.sample(s[1], s[0], 3)
    with pytest.raises(ConfigError, match=r"forgetting must be a float in \(0, 1\]"):
        model.reset_rls(forgetting=0.0)
    with pytest.raises(ConfigError, match="delta must be a float > 0"):
        model.reset_rls(delta=0.0)
    with pytest.raises(ConfigError, match="lr must be a float > 0"):
        model.fine_tune(s, lr=-1.0)


def test_constructor_errors():
    eye = torch.eye(P, dtype=torch.float64)
    with pytest.raises(ConfigError, match="dim must be >= 1"):
        AR2Dynamics(0)
    with pytest.raises(ConfigError, match="all of M1, M2 and noise_cov"):
        AR2Dynamics(P, eye, eye)
    with pytest.raises(ShapeError, match=r"M2 must have shape \(3, 3\), got \(2, 2\)"):
        AR2Dynamics(P, eye, eye[:2, :2], eye)
    with pytest.raises(InputError, match="positive definite"):
        AR2Dynamics(P, eye, eye, -eye)
    with pytest.raises(DTypeError, match="noise_cov has dtype torch.float32"):
        AR2Dynamics(P, eye, eye, eye.float())
    with pytest.raises(ConfigError, match=r"forgetting must be a float in \(0, 1\]"):
        AR2Dynamics(P, forgetting=1.5)


# ------------------------------------------------- the transition's mean and density (filter, smoother, refinement)


def test_transition_density_against_torch_distributions(dtype):
    from motionbase.space import noise_log_density, transition_mean

    M1, M2 = _stable_ar2(seed=12)
    model = AR2Dynamics(P).fit([_simulate(M1, M2, 80, seed=13), _simulate(M1, M2, 60, seed=14)]).to(dtype=dtype)
    g = torch.Generator().manual_seed(15)
    x1, x2, xt = (torch.randn(4, 6, P, generator=g, dtype=torch.float64).to(dtype) for _ in range(3))
    # the stacked mean is the model's mean prediction, for one [M1 M2] or one per sequence
    M = torch.cat([model.M1, model.M2], dim=1).detach()
    torch.testing.assert_close(transition_mean(M, x1, x2), model.predict(x1, x2))
    torch.testing.assert_close(transition_mean(M.expand(4, P, 2 * P), x1, x2), model.predict(x1, x2))
    # up to the constant, log N(x_t; M1 x1 + M2 x2, s² Q) of torch.distributions
    for scale in (1.0, 0.5):
        ref = torch.distributions.MultivariateNormal(model.predict(x1, x2).double(),
                                                     scale_tril=model.noise_tril(scale).double())
        const = ref.log_prob(ref.loc)  # log N(μ; μ, Σ): the normaliser
        torch.testing.assert_close(model.log_density(xt, x1, x2, scale).double(), ref.log_prob(xt.double()) - const,
                                   rtol=1e-4 if dtype == torch.float32 else 1e-10, atol=1e-3 if dtype == torch.float32 else 1e-9)
    # the residual's form, batched = per item
    L = model.noise_tril()
    v = xt - model.predict(x1, x2)
    each = torch.stack([torch.stack([noise_log_density(v[i, j], L) for j in range(6)]) for i in range(4)])
    torch.testing.assert_close(noise_log_density(v, L), each)
    assert model.noise_tril(0.5).equal(0.5 * model.noise_scale_tril.detach())


def test_transition_density_gradcheck():
    from motionbase.space import noise_log_density

    M1, M2 = _stable_ar2(seed=16)
    model = AR2Dynamics(P).fit(_simulate(M1, M2, 80, seed=17))
    v = torch.randn(5, P, dtype=torch.float64, generator=torch.Generator().manual_seed(18), requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: noise_log_density(v, model.noise_tril()), (v,))


def test_log_density_refuses_what_does_not_broadcast():
    M1, M2 = _stable_ar2(seed=19)
    model = AR2Dynamics(P).fit(_simulate(M1, M2, 40, seed=20))
    with pytest.raises(ShapeError, match="x_t"):
        model.log_density(torch.zeros(3, P, dtype=torch.float64), torch.zeros(2, P, dtype=torch.float64),
                          torch.zeros(2, P, dtype=torch.float64))
    with pytest.raises(NotFittedError):
        AR2Dynamics(P).log_density(torch.zeros(P), torch.zeros(P), torch.zeros(P))
