"""The cloud's modes against a naive numpy reference; a bimodal cloud's estimate is one reading,
never the legs-together mean; batching; the heading's wrap; errors."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.track.modes import ModeSettings, cloud_modes
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import TrackerSettings


def _reference(x, h, lw, scale, s: ModeSettings):
    """Kernel density and mean shift with plain loops (numpy, float64)."""
    x, h, lw, scale = (np.asarray(a, dtype=np.float64) for a in (x, h, lw, scale))
    w = np.exp(lw - lw.max())
    w /= w.sum()
    sb = scale * s.bandwidth
    N = len(w)

    def d2(a_z, a_h, b_z, b_h):
        return sum((a_z[k] - b_z[k]) ** 2 for k in range(len(a_z))) \
            + ((math.cos(a_h) - math.cos(b_h)) ** 2 + (math.sin(a_h) - math.sin(b_h)) ** 2) / s.heading_bandwidth ** 2

    z = x / sb

    def search(weights, allowed):
        dens = [sum(weights[j] * math.exp(-0.5 * d2(z[i], h[i], z[j], h[j])) for j in range(N)) if allowed[i] else -1
                for i in range(N)]
        k = int(np.argmax(dens))
        m = z[k].copy()
        mc, ms = math.cos(h[k]), math.sin(h[k])
        mh = h[k]
        for _ in range(s.steps):
            kw = np.array([weights[j] * math.exp(-0.5 * (np.sum((z[j] - m) ** 2)
                                                          + ((math.cos(h[j]) - mc) ** 2 + (math.sin(h[j]) - ms) ** 2)
                                                          / s.heading_bandwidth ** 2)) for j in range(N)])
            kw /= kw.sum()
            m = (kw[:, None] * z).sum(0)
            mc, ms = float((kw * np.cos(h)).sum()), float((kw * np.sin(h)).sum())
            mh = math.atan2(ms, mc)
        return m, mh, (mc, ms)

    m1, h1, (c1, s1) = search(w, [True] * N)
    inside = np.array([np.sum((z[j] - m1) ** 2)
                       + ((math.cos(h[j]) - c1) ** 2 + (math.sin(h[j]) - s1) ** 2) / s.heading_bandwidth ** 2
                       <= s.basin ** 2 for j in range(N)])
    w1 = w[inside].sum()
    rest = ~inside & (w > 0)
    if not rest.any():
        return m1 * sb, h1, w1, None, None, 0.0
    wr = np.where(rest, w, 0.0)
    wr /= wr.sum()
    m2, h2, _ = search(wr, list(rest))
    out = [m1 * sb, h1, w1, m2 * sb, h2, 1 - w1]
    if out[5] > out[2]:
        out = out[3:] + out[:3]
    return tuple(out)


def _bimodal(n=60, share=0.7, gap=3.0, seed=0, p=3):
    g = np.random.default_rng(seed)
    k = int(n * share)
    a = g.normal(0.0, 0.3, (k, p))
    b = g.normal(0.0, 0.3, (n - k, p))
    b[:, 0] += gap
    x = np.concatenate([a, b])
    h = np.concatenate([g.normal(1.5, 0.05, k), g.normal(1.6, 0.05, n - k)])
    lw = np.full(n, -math.log(n))
    return x, h, lw


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_the_numpy_reference(seed):
    x, h, lw = _bimodal(n=40, seed=seed)
    lw = lw + np.random.default_rng(seed + 10).normal(0, 0.3, lw.shape)
    lw = lw - np.log(np.exp(lw).sum())
    scale = np.array([0.25, 0.3, 0.2])
    s = ModeSettings()
    got = cloud_modes(torch.tensor(x)[None], torch.tensor(h)[None], torch.tensor(lw)[None], torch.tensor(scale), s)
    m1, h1, w1, m2, h2, w2 = _reference(x, h, lw, scale, s)
    assert np.allclose(got.x[0].numpy(), m1, atol=1e-9)
    assert math.isclose(float(got.heading[0]), h1, abs_tol=1e-9)
    assert math.isclose(float(got.weight[0]), w1, abs_tol=1e-9)
    assert m2 is not None
    assert np.allclose(got.alt_x[0].numpy(), m2, atol=1e-9)
    assert math.isclose(float(got.alt_heading[0]), h2, abs_tol=1e-9)
    assert math.isclose(float(got.alt_weight[0]), w2, abs_tol=1e-9)


def test_a_bimodal_cloud_gives_one_reading_not_the_mean(dtype):
    x, h, lw = _bimodal(n=80, share=0.6, gap=3.0)
    t = lambda a: torch.tensor(a, dtype=dtype)[None]  # noqa: E731
    m = cloud_modes(t(x), t(h), t(lw), torch.full((3,), 0.3, dtype=dtype))
    assert m.x.dtype == dtype
    # the heavier blob is the estimate, the other the alternative, each with its share
    assert abs(float(m.x[0, 0]) - 0.0) < 0.3 and abs(float(m.alt_x[0, 0]) - 3.0) < 0.3
    assert math.isclose(float(m.weight[0]), 0.6, abs_tol=0.05)
    assert math.isclose(float(m.weight[0] + m.alt_weight[0]), 1.0, abs_tol=1e-6)
    # the weighted mean sits between them, where no particle is
    mean = float((torch.softmax(t(lw), -1)[0] * t(x)[0, :, 0]).sum())
    assert 0.8 < mean < 2.2


def test_a_unimodal_cloud_has_no_alternative_and_its_mode_is_near_its_mean(dtype):
    g = np.random.default_rng(3)
    x = g.normal(0.0, 0.1, (50, 4))
    h = g.normal(0.0, 0.02, 50)
    lw = np.full(50, -math.log(50))
    t = lambda a: torch.tensor(a, dtype=dtype)[None]  # noqa: E731
    m = cloud_modes(t(x), t(h), t(lw), torch.full((4,), 0.1, dtype=dtype))
    assert bool(torch.isnan(m.alt_x).all()) and bool(torch.isnan(m.alt_heading).all())
    assert float(m.alt_weight[0]) == 0.0 and math.isclose(float(m.weight[0]), 1.0, abs_tol=1e-6)
    assert np.allclose(m.x[0].numpy(), x.mean(0), atol=0.05)


def test_the_heading_wraps():
    g = np.random.default_rng(4)
    h = np.remainder(math.pi + g.normal(0.0, 0.05, 40) + math.pi, 2 * math.pi) - math.pi  # around ±π
    x = g.normal(0.0, 0.1, (40, 2))
    m = cloud_modes(torch.tensor(x)[None], torch.tensor(h)[None], torch.full((1, 40), -math.log(40.0), dtype=torch.float64),
                    torch.full((2,), 0.1, dtype=torch.float64))
    assert abs(abs(float(m.heading[0])) - math.pi) < 0.05
    assert -math.pi <= float(m.heading[0]) < math.pi


def test_batched_is_the_per_sequence_loop():
    xs, hs, lws = zip(*[_bimodal(n=50, share=s, seed=k) for k, s in enumerate((0.7, 0.55, 0.9, 1.0))])
    X, H, LW = (torch.tensor(np.stack(a)) for a in (xs, hs, lws))
    scale = torch.tensor([[0.3, 0.2, 0.25]] * 4, dtype=torch.float64)
    batch = cloud_modes(X, H, LW, scale)
    for b in range(4):
        one = cloud_modes(X[b : b + 1], H[b : b + 1], LW[b : b + 1], scale[b])
        for f in ("x", "heading", "weight", "alt_x", "alt_heading", "alt_weight"):
            assert torch.equal(getattr(batch, f)[b : b + 1], getattr(one, f)) or (
                torch.isnan(getattr(one, f)).all() and torch.isnan(getattr(batch, f)[b : b + 1]).all()), (b, f)


@pytest.mark.parametrize("kw, msg", [
    ({"bandwidth": 0.0}, "bandwidth must be a finite number > 0"),
    ({"heading_bandwidth": float("nan")}, "heading_bandwidth must be a finite number > 0"),
    ({"basin": -1.0}, "basin must be a finite number > 0"),
    ({"steps": -1}, "steps must be an int >= 0"),
    ({"steps": 1.5}, "steps must be an int >= 0"),
    ({"seeds": 0}, "seeds must be an int >= 1"),
])
def test_settings_errors(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        ModeSettings(**kw)


def test_shape_errors():
    x = torch.zeros(2, 5, 3, dtype=torch.float64)
    h = torch.zeros(2, 5, dtype=torch.float64)
    with pytest.raises(ShapeError, match="heading"):
        cloud_modes(x, h[:, :4], h, torch.ones(3, dtype=torch.float64))
    with pytest.raises(ShapeError, match="log_weights"):
        cloud_modes(x, h, h[:1], torch.ones(3, dtype=torch.float64))
    with pytest.raises(ShapeError, match="scale must be"):
        cloud_modes(x, h, h, torch.ones(4, dtype=torch.float64))


def test_filter_and_tracker_settings_refuse_bad_values():
    with pytest.raises(ConfigError, match="estimate must be one of"):
        FilterSettings(estimate="median")
    with pytest.raises(ConfigError, match="modes must be a ModeSettings"):
        FilterSettings(modes={"bandwidth": 3})
    with pytest.raises(ConfigError, match="reading_continuity"):
        TrackerSettings(reading_continuity=-1.0)
    with pytest.raises(ConfigError, match="mirror_jump"):
        TrackerSettings(mirror_jump=1.5)
    with pytest.raises(ConfigError, match="readings must be a bool"):
        TrackerSettings(readings=1)


def test_a_large_cloud_is_searched_from_its_heaviest_particles():
    """A cloud larger than ``seeds`` is searched from its heaviest particles in bounded memory, and
    finds the same two modes as the whole search of a subsample's size."""
    x, h, lw = _bimodal(n=6000, share=0.65, gap=3.0, seed=7)
    t = lambda a: torch.tensor(a)[None]  # noqa: E731
    scale = torch.full((3,), 0.3, dtype=torch.float64)
    few = cloud_modes(t(x), t(h), t(lw), scale, ModeSettings(seeds=64))
    many = cloud_modes(t(x), t(h), t(lw), scale, ModeSettings(seeds=6000))
    assert abs(float(few.x[0, 0])) < 0.3 and abs(float(few.alt_x[0, 0]) - 3.0) < 0.3
    assert torch.allclose(few.x, many.x, atol=0.05) and torch.allclose(few.alt_x, many.alt_x, atol=0.05)
    assert math.isclose(float(few.weight[0]), float(many.weight[0]), abs_tol=0.02)
