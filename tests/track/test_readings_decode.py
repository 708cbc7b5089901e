"""The readings decided over a sequence: the Viterbi path against every path enumerated, segments,
frames without another reading, errors."""
from __future__ import annotations

import itertools
import math

import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.track.readings import decode_readings, path_log_probability


def _problem(T=7, p=3, seed=0, missing=()):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(p, p, generator=g, dtype=torch.float64) * 0.2
    M1 = torch.eye(p, dtype=torch.float64) * 1.6 + A
    M2 = -torch.eye(p, dtype=torch.float64) * 0.7
    L = torch.linalg.cholesky(torch.eye(p, dtype=torch.float64) * 0.05 + 0.01)
    base = torch.randn(T, p, generator=g, dtype=torch.float64)
    alt = torch.randn(T, p, generator=g, dtype=torch.float64)
    h = torch.randn(T, generator=g, dtype=torch.float64) * 0.2
    ha = torch.randn(T, generator=g, dtype=torch.float64) * 0.2
    prob = 0.5 + 0.5 * torch.rand(T, generator=g, dtype=torch.float64)
    for t in missing:
        alt[t] = float("nan")
        ha[t] = float("nan")
        prob[t] = float("nan")
    return base, h, alt, ha, prob, M1, M2, L


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("missing", [(), (0, 3)])
def test_the_viterbi_path_is_the_best_of_every_path(seed, missing):
    args = _problem(seed=seed, missing=missing)
    T = args[0].shape[0]
    sigma_h = 0.05
    got = decode_readings(*args, sigma_h, width=1.5)
    best, best_lp = None, -math.inf
    for c in itertools.product([False, True], repeat=T):
        if any(c[t] for t in missing):
            continue
        lp = path_log_probability(torch.tensor(c), *args, sigma_h, width=1.5)
        if lp > best_lp:
            best, best_lp = torch.tensor(c), lp
    assert math.isclose(path_log_probability(got, *args, sigma_h, width=1.5), best_lp, rel_tol=1e-12, abs_tol=1e-9)
    assert torch.equal(got, best)
    assert not bool(got[list(missing)].any()) if missing else True


def test_a_reading_that_continues_the_motion_wins_over_a_slightly_heavier_one():
    """A walker's coordinate swings on; on frames 4–6 the heavier reading reverses the swing."""
    T, p = 12, 1
    t = torch.arange(T, dtype=torch.float64)
    true = torch.sin(0.5 * t)[:, None]
    reversed_ = true.clone()
    reversed_[4:] = torch.sin(0.5 * (8 - t[4:]))[:, None]  # the swing going back from frame 4 on
    base = torch.where(torch.arange(T)[:, None] >= 4, reversed_, true)
    alt = torch.where(torch.arange(T)[:, None] >= 4, true, reversed_)
    prob = torch.full((T,), 0.6, dtype=torch.float64)  # the estimate, each frame, a little heavier
    # the AR(2) of a sinusoid: x_t = 2 cos(ω) x_{t−1} − x_{t−2}
    M1 = torch.tensor([[2 * math.cos(0.5)]], dtype=torch.float64)
    M2 = torch.tensor([[-1.0]], dtype=torch.float64)
    L = torch.tensor([[0.05]], dtype=torch.float64)
    h = torch.zeros(T, dtype=torch.float64)
    take = decode_readings(base, h, alt, h, prob, M1, M2, L, 0.0)
    assert not bool(take[:4].any()) and bool(take[5:].all())


def test_segments_are_decoded_on_their_own():
    args = _problem(T=8, seed=2)
    whole = [decode_readings(*[a[:4] if a.ndim and a.shape[0] == 8 else a for a in args], 0.05),
             decode_readings(*[a[4:] if a.ndim and a.shape[0] == 8 else a for a in args], 0.05)]
    split = decode_readings(*args, 0.05, spans=[(0, 4), (4, 8)])
    assert torch.equal(split, torch.cat(whole))


def test_errors():
    args = list(_problem())
    with pytest.raises(ConfigError, match="width must be"):
        decode_readings(*args, 0.05, width=0.0)
    with pytest.raises(ShapeError, match="alt_base"):
        decode_readings(args[0], args[1], args[2][:3], *args[3:], 0.05)
    with pytest.raises(ShapeError, match="span"):
        decode_readings(*args, 0.05, spans=[(3, 99)])
    with pytest.raises(ShapeError, match="M1"):
        decode_readings(*args[:5], args[5][:2], *args[6:], 0.05)
