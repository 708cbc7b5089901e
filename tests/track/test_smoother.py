"""The particle smoother (FFBSi) against an exact Rauch–Tung–Striebel smoother on a linear-Gaussian AR(2) model."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.space import AR2Dynamics
from motionbase.track.particle_filter import FilterSettings, ParticleFilter
from motionbase.track.smoother import ParticleCloud, SmootherSettings, backward_simulate, segments

F64 = torch.float64
P = 2


def _model():
    M1 = torch.tensor([[1.6, 0.1], [-0.05, 1.5]], dtype=F64)
    M2 = torch.tensor([[-0.8, 0.0], [0.0, -0.7]], dtype=F64)
    Q = torch.tensor([[0.04, 0.01], [0.01, 0.03]], dtype=F64)
    return AR2Dynamics(P, M1=M1, M2=M2, noise_cov=Q)


def _rts(dyn, y, R, mu0, S0):
    """Kalman filter and RTS smoother on z_t = [x_t, x_{t−1}]: smoothed means and variances of x_t, t = 1..T."""
    p = P
    F = torch.zeros(2 * p, 2 * p, dtype=F64)
    F[:p, :p], F[:p, p:], F[p:, :p] = dyn.M1.detach(), dyn.M2.detach(), torch.eye(p, dtype=F64)
    G = torch.zeros(2 * p, 2 * p, dtype=F64)
    G[:p, :p] = dyn.noise_cov
    H = torch.cat([torch.eye(p, dtype=F64), torch.zeros(p, p, dtype=F64)], 1)
    m, S = mu0, S0
    ms, Ss, mp, Sp = [], [], [], []
    for t in range(y.shape[0]):
        m_pred, S_pred = F @ m, F @ S @ F.T + G
        K = S_pred @ H.T @ torch.linalg.inv(H @ S_pred @ H.T + R)
        m = m_pred + K @ (y[t] - H @ m_pred)
        S = (torch.eye(2 * p, dtype=F64) - K @ H) @ S_pred
        ms.append(m), Ss.append(S), mp.append(m_pred), Sp.append(S_pred)
    sm, sS = [ms[-1]], [Ss[-1]]
    for t in range(len(ms) - 2, -1, -1):
        C = Ss[t] @ F.T @ torch.linalg.pinv(Sp[t + 1])
        sm.insert(0, ms[t] + C @ (sm[0] - mp[t + 1]))
        sS.insert(0, Ss[t] + C @ (sS[0] - Sp[t + 1]) @ C.T)
    mean = torch.stack([s[:p] for s in sm])
    var = torch.stack([torch.diagonal(s)[:p] for s in sS])
    return mean, var, torch.stack([m_[:p] for m_ in ms])


def _filter(dyn, y, R, x0, n, seed):
    pf = ParticleFilter(dyn, FilterSettings(n_particles=n, rls=False, heading_noise=0.05, init_spread=1.0,
                                            ess_threshold=0.5))
    g = torch.Generator().manual_seed(seed)
    state = pf.init(x0[None], torch.zeros(1, dtype=F64), generator=g)
    Rinv = torch.linalg.inv(R)
    clouds = []
    for t in range(y.shape[0]):
        def ll(x, h, _y=y[t]):
            d = x - _y
            return -0.5 * torch.einsum("bni,ij,bnj->bn", d, Rinv, d)
        state = pf.step(state, ll, g).state
        clouds.append(ParticleCloud.from_state(state))
    return pf, clouds


@pytest.mark.parametrize("chunk", [300, 64])
def test_ffbsi_matches_rts_within_monte_carlo_error(chunk):
    dyn = _model()
    g = torch.Generator().manual_seed(0)
    T = 25
    R = torch.diag(torch.tensor([0.3, 0.2], dtype=F64))
    x0 = torch.tensor([0.5, -0.3], dtype=F64)
    truth = [x0, x0]
    for _ in range(T):
        truth.append(dyn.M1.detach() @ truth[-1] + dyn.M2.detach() @ truth[-2]
                     + torch.linalg.cholesky(dyn.noise_cov) @ torch.randn(P, generator=g, dtype=F64))
    xs = torch.stack(truth[2:])
    y = xs + torch.randn(T, P, generator=g, dtype=F64) @ torch.linalg.cholesky(R).T
    pf, clouds = _filter(dyn, y, R, x0, 3000, 1)
    draws = backward_simulate(clouds, pf.noise_tril(), pf.settings.heading_noise, torch.Generator().manual_seed(2),
                              SmootherSettings(n_draws=300, draw_chunk=chunk))
    assert draws.x.shape == (300, T, P) and draws.heading.shape == (300, T)
    # the initial particles: x_{-1} = x_{-2} = x0 + d, d ~ N(0, Q)
    mu0 = torch.cat([x0, x0])
    S0 = torch.cat([torch.cat([dyn.noise_cov] * 2, 1)] * 2, 0)
    mean, var, filt = _rts(dyn, y, R, mu0, S0)
    err = (draws.mean - mean).abs() / var.sqrt()
    # 300 correlated draws and 3000 particles: a few hundredths of a standard deviation apart
    assert float(err.mean()) < 0.12 and float(err.max()) < 0.45, err
    # the draws' spread is the smoothing distribution's
    ratio = draws.x.var(0) / var
    assert 0.6 < float(ratio.median()) < 1.5, ratio
    # smoothing beats filtering on the truth
    assert float((mean - xs).pow(2).mean()) < float((filt - xs).pow(2).mean())
    assert float((draws.mean - xs).pow(2).mean()) < float((filt - xs).pow(2).mean())


def test_headings_follow_their_random_walk_and_stay_unwrapped():
    dyn = _model()
    N, T = 50, 12
    g = torch.Generator().manual_seed(3)
    clouds = []
    for t in range(T):
        h = torch.remainder(3.1 + 0.08 * t + 0.02 * torch.randn(N, generator=g, dtype=F64) + math.pi, 2 * math.pi) - math.pi
        clouds.append(ParticleCloud(torch.randn(N, P, generator=g, dtype=F64), torch.randn(N, P, generator=g, dtype=F64),
                                    h, torch.full((N,), -math.log(N), dtype=F64),
                                    torch.cat([dyn.M1.detach(), dyn.M2.detach()], 1)))
    d = backward_simulate(clouds, torch.linalg.cholesky(dyn.noise_cov), 0.05, g, SmootherSettings(n_draws=20))
    steps = d.heading[:, 1:] - d.heading[:, :-1]
    assert float(steps.abs().max()) < 0.5  # crossing ±π without a 2π jump
    # the walk from 3.1 passed π at about frame 0.5 and kept turning 0.08 a frame
    assert float((d.heading[:, -1] - d.heading[:, 0]).mean()) == pytest.approx(0.08 * (T - 1), abs=0.15)


def test_segments_split_at_initialisations():
    assert segments([False, True, False, False, True, False], [False, True, True, True, True, True]) == [(1, 4), (4, 6)]
    assert segments([True, False, False], [True, True, True]) == [(0, 3)]
    assert segments([False, False], [False, False]) == []


def test_errors():
    dyn = _model()
    c = ParticleCloud(torch.zeros(4, P, dtype=F64), torch.zeros(4, P, dtype=F64), torch.zeros(4, dtype=F64),
                      torch.zeros(4, dtype=F64), torch.zeros(P, 2 * P, dtype=F64))
    L = torch.linalg.cholesky(dyn.noise_cov)
    with pytest.raises(ShapeError, match="at least one frame"):
        backward_simulate([], L, 0.1, torch.Generator())
    bad = ParticleCloud(torch.zeros(3, P, dtype=F64), c.x_prev, c.heading, c.log_weights, c.M)
    with pytest.raises(ShapeError, match=r"clouds\[1\].x"):
        backward_simulate([c, bad], L, 0.1, torch.Generator())
    for noise in (0, -1, math.nan, True):
        with pytest.raises(ConfigError, match="heading_noise"):
            backward_simulate([c], L, noise, torch.Generator())
    for bad_settings in ({"n_draws": 0}, {"draw_chunk": 1.5}):
        with pytest.raises(ConfigError, match="SmootherSettings"):
            SmootherSettings(**bad_settings)


def test_the_tracker_smooths_its_own_result(walk_model, heldout_walk):
    import math as _m

    from motionbase.render.camera import default_focal
    from motionbase.track.tracker import Tracker, TrackerSettings
    from motionbase.vision.synthetic import render_sequence

    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:64], _m.radians(60), 25,
                          image_size=(200, 200), focal=default_focal(200), root_motion=True)
    masks = seq.masks.clone()
    masks[:2] = False  # no body before the first initialisation
    tr = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=40)))
    res = tr.track(masks, torch.Generator().manual_seed(0), camera=seq.camera, keep_clouds=True)
    assert res.clouds[0] is None and res.clouds[1] is None and all(c is not None for c in res.clouds[2:])
    assert res.clouds[5].x.shape == (40, 5) and res.passes == ("filter",)
    sm = tr.smooth(res, torch.Generator().manual_seed(1), SmootherSettings(n_draws=16))
    assert sm.passes == ("filter", "smoother") and sm.spread.shape == (24,)
    assert torch.isnan(sm.spread[:2]).all() and bool((sm.spread[2:] >= 0).all()) and bool(torch.isfinite(sm.spread[2:]).all())
    assert torch.equal(sm.base[:2], res.base[:2])  # before the first initialisation: the filter's
    assert float((sm.heading - res.heading).abs().max()) < 0.5  # on the filter's branch, nearby
    assert sm.joints.shape == res.joints.shape and torch.equal(sm.root, res.root)
    again = tr.smooth(res, torch.Generator().manual_seed(1), SmootherSettings(n_draws=16))
    assert torch.equal(again.base, sm.base)  # the generator is the only randomness
    plain = tr.track(masks[:6], torch.Generator().manual_seed(0), camera=seq.camera)
    assert plain.clouds is None
    with pytest.raises(ConfigError, match="keep_clouds=True"):
        tr.smooth(plain)
