"""Automatic initialisation (paper Sec. 5.1): each step, then the heading bin on real renderings."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.body.pose import amc_to_canonical
from motionbase.errors import ConfigError, DTypeError
from motionbase.eval.metrics import depth_ambiguous_heading_error
from motionbase.model import yaw_matrix
from motionbase.space import MixturePrior
from motionbase.track.init import (
    InitSettings,
    auto_initialise,
    circular_mean,
    heading_bin,
    heading_bins,
    normalise_costs_to_weights,
)
from motionbase.track.likelihood import ShapeContextLikelihood
from motionbase.vision.synthetic import render_sequence


def test_weights_from_costs():
    w = normalise_costs_to_weights(torch.tensor([2.0, 4.0, 3.0, 6.0], dtype=torch.float64))
    # (6 − m) / (6 − 2) = 1, 0.5, 0.75, 0 → normalised by 2.25
    torch.testing.assert_close(w, torch.tensor([1.0, 0.5, 0.75, 0.0], dtype=torch.float64) / 2.25)
    torch.testing.assert_close(normalise_costs_to_weights(torch.ones(3)), torch.full((3,), 1 / 3))
    w = normalise_costs_to_weights(torch.tensor([1.0, float("inf"), 2.0]))
    assert w[1] == 0 and torch.isclose(w.sum(), torch.tensor(1.0))


def test_bins_and_circular_mean():
    e = heading_bins(8)
    assert e.shape == (9,) and e[0] == -math.pi and torch.isclose(e[-1], torch.tensor(math.pi, dtype=e.dtype))
    a = torch.tensor([math.pi - 0.1, -math.pi + 0.1], dtype=torch.float64)
    assert abs(abs(float(circular_mean(a))) - math.pi) < 1e-9
    assert float(circular_mean(torch.tensor([0.2, 0.4]), torch.tensor([1.0, 0.0]))) == pytest.approx(0.2)


def test_heading_bin_against_a_loop():
    g = torch.Generator().manual_seed(0)
    for n in (1, 3, 8, 12):
        # every half degree off the whole ones (no edge among them), also beyond ±180°: the k-th of n bins of [−180°, 180°)
        deg = torch.arange(-540.0, 540.0, dtype=torch.float64) + 0.5
        want = [math.floor(((d + 180) % 360) * n / 360) for d in deg.tolist()]
        assert heading_bin(torch.deg2rad(deg), n).tolist() == want
        assert heading_bin(torch.deg2rad(deg).float(), n).tolist() == want
        # random angles in both dtypes: the edge below them, by a loop over heading_bins' edges
        edges = heading_bins(n).tolist()
        for dt in (torch.float32, torch.float64):
            h = ((torch.rand(300, generator=g, dtype=torch.float64) - 0.5) * 20).to(dt)
            wrapped = [math.remainder(v, 2 * math.pi) for v in h.double().tolist()]
            want = [max(k for k in range(n) if edges[k] <= (w if w < math.pi else -math.pi)) for w in wrapped]
            assert heading_bin(h, n).tolist() == want
    assert int(heading_bin(math.pi, 8)) == 0 == int(heading_bin(-math.pi, 8))  # −π starts bin 0, π is −π
    assert heading_bin(torch.zeros(2, 3), 4).shape == (2, 3)
    with pytest.raises(ConfigError, match="n_bins must be a positive integer, got 0"):
        heading_bin(0.0, 0)
    with pytest.raises(DTypeError, match="heading must be a tensor or a number, got str"):
        heading_bin("90", 8)


def _toy_prior():
    means = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [3.0, 3.0]], dtype=torch.float64)
    covs = 0.05 * torch.eye(2, dtype=torch.float64).expand(4, 2, 2).clone()
    return MixturePrior(torch.full((4,), 0.25, dtype=torch.float64), means, covs)


def test_procedure_step_by_step_on_a_known_cost():
    prior = _toy_prior()
    target_x = torch.tensor([3.0, 0.0], dtype=torch.float64)
    target_h = 1.0  # inside bin 5 of 8 ([0.785, 1.571))
    calls = []

    def cost(x, h):
        calls.append(x.shape[0])
        dh = torch.remainder(h - target_h + math.pi, 2 * math.pi) - math.pi
        return (x - target_x).norm(dim=-1) + 2 * dh.abs()

    s = InitSettings()
    res = auto_initialise(prior, cost, torch.Generator().manual_seed(0), s)
    # step 1 scores 8 bins × 4 Gaussians × 3 samples in one batch; step 2 the candidates; then the result
    assert calls == [96, s.n_candidates, 1]
    assert res.n_evaluations == 96 + s.n_candidates + 1
    edges = heading_bins(8)
    assert res.bin == 5 and edges[5] <= target_h < edges[6]
    assert int(torch.argmin(res.bin_costs)) == 5
    # the Gaussian at the target gets the largest weight, the farthest one none
    assert int(torch.argmax(res.weights)) == 1 and float(res.weights[2]) == 0.0
    # shortlist = the n cheapest candidates, in order
    order = torch.argsort(res.candidates_cost)[: s.shortlist]
    torch.testing.assert_close(res.shortlist_cost, res.candidates_cost[order])
    assert edges[5] <= res.shortlist_heading.min() and res.shortlist_heading.max() < edges[6]
    # the estimate is the cost-weighted mean of the shortlist
    w = torch.exp(-(res.shortlist_cost - res.shortlist_cost.min()) / res.temperature)
    torch.testing.assert_close(res.x, (w[:, None] * res.shortlist_x).sum(0) / w.sum())
    assert (res.x - target_x).norm() < 0.5 and abs(float(res.heading) - target_h) < 0.4


def test_same_generator_same_result():
    prior = _toy_prior()

    def cost(x, h):
        return x.norm(dim=-1) + h.abs()

    a = auto_initialise(prior, cost, torch.Generator().manual_seed(5))
    b = auto_initialise(prior, cost, torch.Generator().manual_seed(5))
    assert torch.equal(a.x, b.x) and torch.equal(a.heading, b.heading) and a.bin == b.bin


def test_settings_errors():
    with pytest.raises(ConfigError, match="n_bins must be a positive integer"):
        InitSettings(n_bins=0)
    with pytest.raises(ConfigError, match="shortlist .* cannot exceed n_candidates"):
        InitSettings(n_candidates=5, shortlist=6)


def test_heading_bin_found_on_rendered_walks(walk_model, heldout_walk):
    """100 random frames at random headings: the winning bin is the true one, or its depth mirror.

    A silhouette cannot tell a pose from its reflection through the image plane: yaw h with the
    limbs swapped looks the same as yaw π − h (front/back), and for a gait the swapped limbs are the
    same pose half a cycle later, which the prior contains. That mirror is counted as its own class.
    """
    g = torch.Generator().manual_seed(1)
    poses = heldout_walk.motion.poses
    frames = torch.randint(0, poses.shape[0], (100,), generator=g)
    headings = (torch.rand(100, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    lk = ShapeContextLikelihood(walk_model)
    grid = torch.deg2rad(torch.arange(-180.0, 180.0, dtype=torch.float64) + 0.5)  # 360 headings, none on an edge
    right = mirror = near = bound = 0
    final_right = final_mirror = edge_misses = 0
    final_err = []
    for f, h in zip(frames.tolist(), headings.tolist()):
        seq = render_sequence(walk_model.skeleton, poses[f : f + 1], h, 25, image_size=(160, 160))
        q = lk.encode_mask(seq.masks[0])
        res = auto_initialise(walk_model.prior, lambda x, hh: lk.cost(x, hh, q), g)
        true_h = float(seq.heading[0])
        true_bin = int(heading_bin(true_h, 8))
        # the depth mirror: the bin of π − h
        mirror_bin = int(heading_bin(math.pi - true_h, 8))

        def dist(a, b):
            return min((a - b) % 8, (b - a) % 8)

        right += res.bin == true_bin
        mirror += res.bin != true_bin and res.bin == mirror_bin
        # the initial heading itself (its candidates may straddle the winning bin's edges)
        h0 = math.remainder(float(res.heading), 2 * math.pi)
        final_bin = int(heading_bin(h0, 8))
        final_right += final_bin == true_bin
        final_mirror += final_bin != true_bin and final_bin == mirror_bin
        final_err.append(float(depth_ambiguous_heading_error(torch.tensor(h0), torch.tensor(true_h))))
        if final_bin not in (true_bin, mirror_bin) and final_err[-1] <= math.pi / 16:
            edge_misses += 1  # a good heading on the other side of a bin edge
        near += min(dist(res.bin, true_bin), dist(res.bin, mirror_bin)) == 1
        # the likelihood's bound: the true pose itself at the heading of 360 where it costs least
        p = poses[f : f + 1].to(walk_model.dtype)
        own = amc_to_canonical(p, walk_model.layout).heading
        turned = (yaw_matrix(grid.to(p.dtype) - own) @ walk_model.skeleton(p).transpose(-1, -2)).transpose(-1, -2)
        best = grid[torch.argmin(lk.cost_of_joints(turned, q))]
        bound += int(heading_bin(best, 8)) in (true_bin, mirror_bin)
    print(f"heading bin right {right}/100, depth-mirrored {mirror}/100, one bin off {near}/100, "
          f"other {100 - right - mirror - near}/100; the initial heading's bin: right {final_right}/100, "
          f"depth-mirrored {final_mirror}/100, other bins {100 - final_right - final_mirror}/100 of which "
          f"{edge_misses} within 11.25 deg of the truth or its mirror; its error up to the mirror: median "
          f"{math.degrees(sorted(final_err)[50]):.1f} deg, within 22.5 deg {sum(e <= math.pi / 8 for e in final_err)}/100; "
          f"the true pose at its best of 360 headings: right or mirrored bin {bound}/100")
    # measured with this seed: winning bin 40 right, 40 mirrored, 19 one bin off, 1 other; the initial
    # heading within 22.5° of the truth or its mirror in 93 of 100 frames, median 7.8°
    assert sum(e <= math.pi / 8 for e in final_err) >= 85
    assert right >= 35
    assert right + mirror >= 70
    assert right + mirror + near >= 95
    # the initial heading's bin misses both bins only near a bin edge, measured 46 + 41 + 7 of 13
    assert final_right + final_mirror + edge_misses >= 90
    # nearly as often as the likelihood allows: the true pose at its best heading, measured 89 (over
    # 500 frames, benchmarks/init_accuracy.py --single-frame: 86.8 %, the initialisation 85.6 %)
    assert bound >= 85
    assert final_right + final_mirror >= bound - 5
