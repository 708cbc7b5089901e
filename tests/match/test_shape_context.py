"""Tests of motionbase.match.shape_context against naive Python references written here."""
from __future__ import annotations

import math

import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.match import (
    CHI2_MAX,
    ShapeContext,
    ShapeContextCost,
    ShapeContextLoss,
    chi2_cost_matrix,
    matching_cost,
    radial_bin_edges,
    shape_context_cost,
    shape_context_loss,
    soft_shape_context,
)
from motionbase.match.shape_context import shape_context

F64 = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _points(*shape: int, seed: int = 0, dtype=F64) -> torch.Tensor:
    return (torch.rand(*shape, 2, generator=_gen(seed), dtype=F64) * 100.0).to(dtype)


# ------------------------------------------------------------------------------------------------
# naive references (pure Python loops)
# ------------------------------------------------------------------------------------------------


def naive_shape_context(points, mask=None, n_r=5, n_a=12, r_in=1 / 8, r_out=2.0):
    """Triple loop over (centre, neighbour, bin) on Python floats."""
    pts = points.tolist()
    r = len(pts)
    valid = [bool(mask[i]) if mask is not None else True for i in range(r)]
    dists = [
        math.hypot(pts[j][0] - pts[i][0], pts[j][1] - pts[i][1])
        for i in range(r) for j in range(r) if i != j and valid[i] and valid[j]
    ]
    alpha = sum(dists) / len(dists)
    if n_r == 1:
        edges = [r_out]
    else:
        edges = [r_in * (r_out / r_in) ** (m / (n_r - 1)) for m in range(n_r)]
    out = [[0.0] * (n_r * n_a) for _ in range(r)]
    for i in range(r):
        if not valid[i]:
            continue
        for j in range(r):
            if j == i or not valid[j]:
                continue
            dx, dy = pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]
            d = math.hypot(dx, dy) / alpha
            if d >= r_out:
                continue
            rb = 0
            while rb < n_r and d >= edges[rb]:
                rb += 1
            theta = math.atan2(dy, dx) % (2 * math.pi)
            ab = min(int(theta / (2 * math.pi / n_a)), n_a - 1)
            for k in range(n_r * n_a):
                if k == rb * n_a + ab:
                    out[i][k] += 1.0
        total = sum(out[i])
        if total > 0:
            out[i] = [v / total for v in out[i]]
    return torch.tensor(out, dtype=F64)


def naive_chi2(g, h):
    s = 0.0
    for gk, hk in zip(g, h):
        if gk + hk > 0:
            s += (gk - hk) ** 2 / (gk + hk)
    return 0.5 * s


def naive_matching_cost(sc_q, sc_c, qmask=None, cmask=None):
    """O(N r^2 K) loop: sum over query points of the best chi2 over candidate points."""
    q = sc_q.tolist()
    out = []
    for n, cand in enumerate(sc_c.tolist()):
        total = 0.0
        for j, g in enumerate(q):
            if qmask is not None and not qmask[j]:
                continue
            best = CHI2_MAX
            for u, h in enumerate(cand):
                if cmask is not None and not cmask[n, u]:
                    continue
                best = min(best, naive_chi2(g, h))
            total += best
        out.append(total)
    return torch.tensor(out, dtype=F64)


def _segment(a, b, n):
    t = torch.linspace(0.0, 1.0, n, dtype=F64)[:, None]
    return torch.tensor(a, dtype=F64) * (1 - t) + torch.tensor(b, dtype=F64) * t


def stick_figure(arm_angle_deg: float) -> torch.Tensor:
    """Points on a stick figure (image coordinates, y down); the right arm turns about the shoulder."""
    shoulder = torch.tensor([0.0, 30.0], dtype=F64)
    fixed = [
        _segment((0, 0), (0, 100), 21),  # head + trunk
        _segment((0, 100), (-20, 180), 16),  # legs
        _segment((0, 100), (20, 180), 16),
        _segment((0, 30), (-30, 80), 11),  # left arm
    ]
    a = math.radians(arm_angle_deg)
    rot = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=F64)
    arm = (_segment((0, 30), (30, 80), 11)[1:] - shoulder) @ rot.T + shoulder
    return torch.cat(fixed + [arm])


# ------------------------------------------------------------------------------------------------
# descriptors
# ------------------------------------------------------------------------------------------------


def test_radial_bin_edges_default():
    edges = radial_bin_edges()
    torch.testing.assert_close(edges, torch.tensor([1 / 8, 1 / 4, 1 / 2, 1.0, 2.0], dtype=F64))
    assert radial_bin_edges(1, 0.1, 3.0).tolist() == [3.0]


@pytest.mark.parametrize("bins", [(5, 12, 1 / 8, 2.0), (3, 8, 0.2, 1.5), (1, 4, 0.1, 1.0)])
def test_shape_context_matches_naive_loop(bins):
    n_r, n_a, r_in, r_out = bins
    pts = _points(3, 11, seed=1)
    sc = shape_context(pts, n_r, n_a, r_in, r_out)
    assert sc.shape == (3, 11, n_r * n_a)
    for b in range(3):
        ref = naive_shape_context(pts[b], None, n_r, n_a, r_in, r_out)
        torch.testing.assert_close(sc[b], ref, rtol=0, atol=1e-12)


def test_shape_context_with_padding_mask_matches_naive_loop():
    pts = _points(2, 4, 10, seed=2)
    mask = torch.rand(2, 4, 10, generator=_gen(3)) > 0.3
    mask[..., :3] = True  # at least 3 real points per set
    pts = torch.where(mask[..., None], pts, torch.full_like(pts, 1e6))  # garbage in the padding
    sc = shape_context(pts, mask=mask)
    for a in range(2):
        for b in range(4):
            ref = naive_shape_context(pts[a, b], mask[a, b])
            torch.testing.assert_close(sc[a, b], ref, rtol=0, atol=1e-12)
    assert torch.all(sc[~mask] == 0)


def test_padded_set_equals_truncated_set():
    pts = _points(12, seed=4)
    mask = torch.zeros(12, dtype=torch.bool)
    mask[:8] = True
    torch.testing.assert_close(shape_context(pts, mask=mask)[:8], shape_context(pts[:8]))


def test_histograms_normalised(device, dtype):
    pts = _points(4, 16, seed=5, dtype=dtype).to(device)
    sc = shape_context(pts)
    assert sc.dtype == dtype and sc.device.type == device.type
    sums = sc.sum(-1)
    # a point whose neighbours are all beyond r_outer has an empty histogram, every other sums to 1
    assert torch.all(((sums - 1).abs() < 1e-5) | (sums == 0))
    assert ((sums - 1).abs() < 1e-5).float().mean() > 0.9
    assert torch.all(sc >= 0)


def test_far_outlier_has_empty_histogram_and_is_dropped():
    pts = torch.cat([_points(10, seed=6), torch.tensor([[1e5, 1e5]], dtype=F64)])
    sc = shape_context(pts)
    assert sc[-1].sum() == 0  # everything beyond 2 mean distances from the outlier
    torch.testing.assert_close(sc[:-1].sum(-1), torch.ones(10, dtype=F64))


def test_angle_convention_image_coordinates():
    # three points: centre, one to the right (+x), one below (+y, image down)
    pts = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=F64)
    sc = shape_context(pts, n_radial=1, n_angular=4, r_inner=0.1, r_outer=10.0)
    # the right neighbour is in angle bin 0, the one below in bin 1 (clockwise on screen)
    torch.testing.assert_close(sc[0], torch.tensor([0.5, 0.5, 0.0, 0.0], dtype=F64))


def test_shape_context_batched_equals_per_item():
    pts = _points(3, 2, 9, seed=7)
    sc = shape_context(pts)
    for a in range(3):
        for b in range(2):
            torch.testing.assert_close(sc[a, b], shape_context(pts[a, b]))


def test_module_matches_function():
    pts = _points(2, 9, seed=8)
    m = ShapeContext(4, 6, 0.2, 3.0)
    assert m.n_bins == 24 and "n_radial=4" in repr(m)
    torch.testing.assert_close(m(pts), shape_context(pts, 4, 6, 0.2, 3.0))


# ------------------------------------------------------------------------------------------------
# chi2 and the matching cost of eq. 3
# ------------------------------------------------------------------------------------------------


def _sparse_histograms(*shape, k=12, seed=0):
    h = torch.rand(*shape, k, generator=_gen(seed), dtype=F64)
    h = h * (torch.rand(*shape, k, generator=_gen(seed + 100)) > 0.5)  # many empty bins (0/0)
    h[..., 0] += 0.01
    return h / h.sum(-1, keepdim=True)


def test_chi2_cost_matrix_matches_naive_loop(device):
    a = _sparse_histograms(2, 5, seed=1)
    b = _sparse_histograms(2, 4, seed=2)
    c = chi2_cost_matrix(a.to(device), b.to(device)).cpu()
    assert c.shape == (2, 5, 4)
    for n in range(2):
        for i in range(5):
            for u in range(4):
                assert c[n, i, u].item() == pytest.approx(naive_chi2(a[n, i].tolist(), b[n, u].tolist()), abs=1e-14)


def test_autograd_path_equals_fast_path():
    q = _sparse_histograms(6, seed=21)
    c = _sparse_histograms(3, 5, seed=22)
    qg = q.clone().requires_grad_(True)
    torch.testing.assert_close(chi2_cost_matrix(qg, c[0]), chi2_cost_matrix(q, c[0]))
    cost = matching_cost(qg, c, chunk_size=2)
    torch.testing.assert_close(cost, matching_cost(q, c))
    cost.sum().backward()
    assert torch.isfinite(qg.grad).all() and qg.grad.abs().sum() > 0
    with torch.no_grad():
        torch.testing.assert_close(matching_cost(qg, c), matching_cost(q, c))


def test_chi2_zero_over_zero_and_bounds():
    z = torch.zeros(1, 4, dtype=F64)
    e = torch.tensor([[1.0, 0, 0, 0]], dtype=F64)
    f = torch.tensor([[0, 0, 0.5, 0.5]], dtype=F64)
    assert chi2_cost_matrix(z, z).item() == 0.0
    assert chi2_cost_matrix(e, e).item() == 0.0
    assert chi2_cost_matrix(e, f).item() == pytest.approx(CHI2_MAX)  # disjoint supports
    assert chi2_cost_matrix(e, z).item() == pytest.approx(0.5)


def test_matching_cost_matches_naive_loop():
    q = _sparse_histograms(6, seed=3)
    c = _sparse_histograms(5, 7, seed=4)
    torch.testing.assert_close(matching_cost(q, c), naive_matching_cost(q, c), rtol=0, atol=1e-12)


def test_matching_cost_masks_match_naive_loop():
    q = _sparse_histograms(6, seed=5)
    c = _sparse_histograms(5, 7, seed=6)
    qmask = torch.tensor([True, False, True, True, False, True])
    cmask = torch.rand(5, 7, generator=_gen(7)) > 0.4
    cmask[3] = False  # a candidate without any real point
    got = matching_cost(q, c, query_mask=qmask, candidate_mask=cmask)
    torch.testing.assert_close(got, naive_matching_cost(q, c, qmask, cmask), rtol=0, atol=1e-12)
    assert got[3].item() == pytest.approx(qmask.sum().item() * CHI2_MAX)


@pytest.mark.parametrize("chunk", [1, 3, 7, 1000, None])
def test_chunked_equals_unchunked(chunk):
    q = _sparse_histograms(2, 6, seed=8)
    c = _sparse_histograms(2, 5, 7, seed=9)
    cmask = torch.rand(2, 5, 7, generator=_gen(10)) > 0.3
    full = matching_cost(q, c, chunk_size=None, candidate_mask=cmask)
    torch.testing.assert_close(matching_cost(q, c, chunk_size=chunk, candidate_mask=cmask), full)


def test_matching_cost_batched_equals_per_item():
    q = _sparse_histograms(3, 6, seed=11)
    c = _sparse_histograms(3, 4, 5, seed=12)
    got = matching_cost(q, c, chunk_size=5)
    assert got.shape == (3, 4)
    for b in range(3):
        torch.testing.assert_close(got[b], matching_cost(q[b], c[b]))
    # one query broadcast against a batch of candidate sets
    got = matching_cost(q[0], c)
    for b in range(3):
        torch.testing.assert_close(got[b], matching_cost(q[0], c[b]))


def test_self_cost_is_zero(device, dtype):
    pts = _points(20, seed=13, dtype=dtype).to(device)
    cost = shape_context_cost(pts, pts[None])
    assert cost.shape == (1,) and cost.dtype == dtype and cost.device.type == device.type
    assert cost.item() == 0.0


def test_cost_invariant_to_translation_and_scale():
    # jittered, so that no pair sits exactly on a bin edge where rounding could move it
    q = stick_figure(0.0) + 0.5 * torch.randn(74, 2, generator=_gen(14), dtype=F64)
    c = stick_figure(25.0) + 0.5 * torch.randn(74, 2, generator=_gen(15), dtype=F64)
    base = shape_context_cost(q, c[None]).item()
    assert base > 0
    moves = [(3.7, (12.5, -40.25)), (0.31, (-7.0, 3.0)), (1.0, (1000.0, 2000.0))]
    for s, t in moves:
        t = torch.tensor(t, dtype=F64)
        assert shape_context_cost(q * s + t, c[None]).item() == pytest.approx(base, abs=1e-6)
        assert shape_context_cost(q, (c * s + t)[None]).item() == pytest.approx(base, abs=1e-6)
    torch.testing.assert_close(shape_context(q * 3.7 + 5.0), shape_context(q))


def test_cost_not_rotation_invariant():
    q = stick_figure(0.0)
    quarter = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=F64)
    assert shape_context_cost(q, (q @ quarter.T)[None]).item() > 1.0


def test_cost_rises_with_limb_rotation():
    q = stick_figure(0.0)
    angles = [0.0, 10.0, 20.0, 40.0, 80.0]
    cands = torch.stack([stick_figure(a) for a in angles])
    hard = shape_context_cost(q, cands)
    assert hard[0] == 0
    assert torch.all(hard[1:] > hard[:-1]), hard
    soft = ShapeContextLoss(reduction="none")(q, cands)
    assert soft[0].abs() < 1e-12
    assert torch.all(soft[1:] > soft[:-1]), soft


def test_shape_context_cost_module_and_padding():
    q = stick_figure(0.0)
    c = torch.stack([stick_figure(15.0), stick_figure(50.0)])
    pad = torch.cat([c, torch.full((2, 5, 2), -3.0, dtype=F64)], dim=1)
    cmask = torch.ones(2, c.shape[1] + 5, dtype=torch.bool)
    cmask[:, -5:] = False
    module = ShapeContextCost(chunk_size=1)
    torch.testing.assert_close(module(q, pad, candidate_mask=cmask), shape_context_cost(q, c))


# ------------------------------------------------------------------------------------------------
# the differentiable loss
# ------------------------------------------------------------------------------------------------


def test_soft_descriptor_tends_to_hard():
    pts = _points(2, 10, seed=15)
    soft = soft_shape_context(pts, radial_width=1e-7, angular_width=1e-5)
    torch.testing.assert_close(soft, shape_context(pts), rtol=0, atol=1e-6)


def test_soft_descriptor_masked_and_normalised():
    pts = _points(12, seed=16)
    mask = torch.ones(12, dtype=torch.bool)
    mask[9:] = False
    soft = soft_shape_context(pts, mask=mask)
    torch.testing.assert_close(soft[:9], soft_shape_context(pts[:9]))
    assert torch.all(soft[9:] == 0)
    torch.testing.assert_close(soft[:9].sum(-1), torch.ones(9, dtype=F64))


@pytest.mark.parametrize("temperature", [None, 0.05])
def test_loss_gradcheck_wrt_candidate_points(temperature):
    q = _points(6, seed=17)
    c = _points(5, seed=18).requires_grad_(True)
    loss = ShapeContextLoss(n_radial=3, n_angular=4, softmin_temperature=temperature, reduction="sum")
    assert torch.autograd.gradcheck(lambda x: loss(q, x), (c,), eps=1e-6, atol=1e-5)


def test_loss_gradcheck_with_mask_and_batch():
    q = _points(6, seed=19)
    c = _points(2, 5, seed=20).requires_grad_(True)
    cmask = torch.tensor([[True, True, True, False, True], [True, True, True, True, True]])
    loss = ShapeContextLoss(n_radial=3, n_angular=4, reduction="none")
    assert torch.autograd.gradcheck(lambda x: loss(q, x, candidate_mask=cmask), (c,), eps=1e-6, atol=1e-5)
    out = loss(q, c.detach(), candidate_mask=cmask)
    assert out.shape == (2,)
    for b in range(2):
        torch.testing.assert_close(out[b], loss(q, c.detach()[b][cmask[b]]))


def test_loss_reductions_and_softmin_bound(device, dtype):
    q = stick_figure(0.0).to(device, dtype)
    c = torch.stack([stick_figure(a) for a in (5.0, 30.0, 60.0)]).to(device, dtype)
    none = shape_context_loss(q, c, reduction="none")
    assert none.shape == (3,) and none.dtype == dtype and none.device.type == device.type
    torch.testing.assert_close(shape_context_loss(q, c), none.mean())
    torch.testing.assert_close(shape_context_loss(q, c, reduction="sum"), none.sum())
    soft = shape_context_loss(q, c, softmin_temperature=0.01, reduction="none")
    assert torch.all(soft <= none + 1e-5)  # the soft minimum is a lower bound


@pytest.mark.parametrize("temperature", [None, 0.05])
def test_loss_gradient_step_decreases_cost(temperature):
    # the stick figure has coincident points (shared joints): the gradient must stay usable there
    q = stick_figure(0.0)
    c = stick_figure(40.0).clone().requires_grad_(True)
    loss = ShapeContextLoss(softmin_temperature=temperature)
    before = loss(q, c)
    before.backward()
    g = c.grad
    assert torch.isfinite(g).all() and 0 < g.norm() < 10.0
    with torch.no_grad():
        for step in (0.5, 0.1):  # pixels of total displacement
            after = loss(q, c - step * g / g.norm())
            # a descent step: the cost falls by at least a third of the first-order prediction
            assert before - after > step * g.norm() / 3


# ------------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------------


def test_errors_shape_context():
    with pytest.raises(ShapeError, match=r"points must have shape \(\.\.\., \*, 2\), got \(5, 3\)"):
        shape_context(torch.zeros(5, 3))
    with pytest.raises(ShapeError, match=r"at least 2 points .* got shape \(4, 1, 2\)"):
        shape_context(torch.zeros(4, 1, 2))
    with pytest.raises(ShapeError, match=r"at least 2 dimensions"):
        shape_context(torch.zeros(2))
    with pytest.raises(DTypeError, match="floating-point.*torch.int64"):
        shape_context(torch.zeros(5, 2, dtype=torch.long))
    with pytest.raises(DTypeError, match="must be a torch.Tensor, got list"):
        shape_context([[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ShapeError, match=r"mask must have shape \(3, 5\).*got \(3, 4\)"):
        shape_context(torch.zeros(3, 5, 2), mask=torch.ones(3, 4, dtype=torch.bool))
    with pytest.raises(DTypeError, match="mask must be a bool tensor, got torch.float32"):
        shape_context(torch.zeros(5, 2), mask=torch.ones(5))
    with pytest.raises(ConfigError, match="n_radial must be an integer >= 1, got 0"):
        shape_context(torch.zeros(5, 2), n_radial=0)
    with pytest.raises(ConfigError, match="0 < r_inner < r_outer"):
        shape_context(torch.zeros(5, 2), r_inner=2.0, r_outer=1.0)
    with pytest.raises(ConfigError, match="n_angular"):
        ShapeContext(n_angular=2.5)


def test_errors_cost():
    with pytest.raises(ShapeError, match=r"same number of bins K.*\(4, 60\).*\(4, 48\)"):
        chi2_cost_matrix(torch.zeros(4, 60), torch.zeros(4, 48))
    with pytest.raises(ShapeError, match="do not broadcast"):
        chi2_cost_matrix(torch.zeros(2, 4, 6), torch.zeros(3, 4, 6))
    with pytest.raises(ShapeError, match=r"same number of bins K.*\(5, 60\).*\(3, 4, 12\)"):
        matching_cost(torch.zeros(5, 60), torch.zeros(3, 4, 12))
    with pytest.raises(ShapeError, match=r"sc_candidates must have at least 3 dimensions, got shape \(4, 60\)"):
        matching_cost(torch.zeros(5, 60), torch.zeros(4, 60))
    with pytest.raises(ShapeError, match=r"candidate_mask must have shape \(3, 4\), got \(3,\)"):
        matching_cost(torch.zeros(5, 6), torch.zeros(3, 4, 6), candidate_mask=torch.ones(3, dtype=torch.bool))
    with pytest.raises(DTypeError, match="query_mask must be a bool tensor"):
        matching_cost(torch.zeros(5, 6), torch.zeros(3, 4, 6), query_mask=torch.ones(5))
    with pytest.raises(ConfigError, match="chunk_size must be a positive integer or None, got 0"):
        matching_cost(torch.zeros(5, 6), torch.zeros(3, 4, 6), chunk_size=0)
    with pytest.raises(ShapeError, match="do not broadcast"):
        matching_cost(torch.zeros(2, 5, 6), torch.zeros(3, 4, 4, 6))
    with pytest.raises(ShapeError, match=r"candidate_points must have shape \(\.\.\., \*, 2\), got \(3, 4, 3\)"):
        shape_context_cost(torch.zeros(5, 2), torch.zeros(3, 4, 3))
    with pytest.raises(ShapeError, match=r"at least 2 points"):
        shape_context_cost(torch.rand(5, 2), torch.rand(3, 1, 2))


def test_errors_loss():
    with pytest.raises(ConfigError, match="reduction must be one of"):
        ShapeContextLoss(reduction="max")
    with pytest.raises(ConfigError, match="softmin_temperature must be a positive finite number, got -1"):
        shape_context_loss(torch.rand(4, 2), torch.rand(4, 2), softmin_temperature=-1.0)
    with pytest.raises(ConfigError, match="radial_width"):
        soft_shape_context(torch.rand(4, 2), radial_width=0.0)
    with pytest.raises(ShapeError, match=r"candidate_points must have shape \(\.\.\., \*, 2\)"):
        shape_context_loss(torch.rand(4, 2), torch.rand(4, 3))
    with pytest.raises(ShapeError, match="do not broadcast"):
        shape_context_loss(torch.rand(2, 4, 2), torch.rand(3, 4, 2))


# ------------------------------------------------------------------------------ compiled CPU kernel


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
def test_compiled_backend_equals_torch_and_naive(dt):
    from motionbase.match import _chi2_cpu

    assert _chi2_cpu.AVAILABLE
    g = torch.Generator().manual_seed(3)
    q = torch.rand(24, 2, generator=g, dtype=torch.float64) * 50
    c = torch.rand(9, 20, 2, generator=g, dtype=torch.float64) * 50
    sq, sc = shape_context(q.to(dt)), shape_context(c.to(dt))
    qm = torch.rand(24, generator=g) > 0.2
    cm = torch.rand(9, 20, generator=g) > 0.3
    cm[4] = False  # a candidate without real points
    fast = matching_cost(sq, sc, query_mask=qm, candidate_mask=cm, backend="compiled")
    ref = matching_cost(sq, sc, query_mask=qm, candidate_mask=cm, backend="torch")
    tol = 1e-5 if dt == torch.float32 else 1e-12
    torch.testing.assert_close(fast, ref, atol=tol, rtol=tol)
    # and against the plain triple loop of eq. 3
    S, C = sq.double(), sc.double()
    for i in range(9):
        want = 0.0
        for j in range(24):
            if not qm[j]:
                continue
            best = None
            for u in range(20):
                if not cm[i, u]:
                    continue
                num = (S[j] - C[i, u]) ** 2
                den = S[j] + C[i, u]
                chi = 0.5 * float(torch.where(den > 0, num / den.clamp_min(1e-300), 0.0).sum())
                best = chi if best is None else min(best, chi)
            want += 1.0 if best is None else best
        assert float(fast[i]) == pytest.approx(want, abs=10 * tol)


def test_compiled_backend_self_cost_zero_and_errors():
    g = torch.Generator().manual_seed(4)
    pts = torch.rand(3, 30, 2, generator=g, dtype=torch.float64)
    sc = shape_context(pts)
    cost = matching_cost(sc[1], sc, backend="compiled")
    assert cost[1].item() == pytest.approx(0.0, abs=1e-12) and (cost[[0, 2]] > 0).all()
    with pytest.raises(ConfigError, match="backend must be"):
        matching_cost(sc[1], sc, backend="cuda")
    with pytest.raises(ConfigError, match="needs numba, CPU tensors and no autograd"):
        matching_cost(sc[1], sc.clone().requires_grad_(True), backend="compiled")


# ------------------------------------------------------------------------------ compiled histograms


def _both(points, **kw):
    return shape_context(points, backend="compiled", **kw), shape_context(points, backend="torch", **kw)


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
def test_compiled_shape_context_equals_torch(dt):
    from motionbase.match import _histogram_cpu

    assert _histogram_cpu.AVAILABLE
    # real-valued sets, batched with two leading dims, with padding
    pts = _points(2, 3, 40, seed=11, dtype=dt)
    mask = torch.rand(2, 3, 40, generator=_gen(12)) > 0.25
    mask[1, 2] = False  # a set without any real point
    mask[0, 1, 1:] = False  # a set with one real point (no pair)
    fast, ref = _both(pts, mask=mask)
    assert fast.shape == ref.shape == (2, 3, 40, 60) and fast.dtype == dt
    assert torch.equal(fast, ref)
    # integer coordinates: axis-aligned, diagonal and coincident pairs (the exact-atan2 path)
    grid = torch.randint(0, 12, (16, 48, 2), generator=_gen(13)).to(dt)
    fast, ref = _both(grid)
    assert torch.equal(fast, ref)
    # other bin layouts: odd angular counts, one radial bin, more than 64 bins (two words)
    for kw in (dict(n_radial=3, n_angular=7), dict(n_radial=1, n_angular=5), dict(n_radial=7, n_angular=16),
               dict(r_inner=0.05, r_outer=5.0)):
        fast, ref = _both(pts[0], **kw)
        assert torch.equal(fast, ref), kw
    # and against the naive loop
    fast = shape_context(pts[0, 0].double(), mask=mask[0, 0], backend="compiled")
    torch.testing.assert_close(fast, naive_shape_context(pts[0, 0].double(), mask[0, 0]), atol=1e-12, rtol=0)


def test_compiled_shape_context_directions_at_bin_edges():
    # neighbours in directions 1e-9 rad and 1e-4 rad to either side of every angular edge: the guard
    # band sends them through atan2 exactly as the torch path bins them
    # (float32: only directions an ulp of atan2 cannot move across an edge, i.e. 1e-4 rad off it)
    n_a = 12
    edges = torch.arange(n_a, dtype=F64) * (2 * math.pi / n_a)
    offsets = {torch.float64: (1e-9, -1e-9, 1e-4, -1e-4), torch.float32: (1e-4, -1e-4)}
    for dt, offs in offsets.items():
        ang = torch.cat([edges + o for o in offs])
        for radius in (1.0, 37.5):
            ring = torch.cat([torch.zeros(1, 2, dtype=F64), radius * torch.stack([ang.cos(), ang.sin()], -1)])
            fast, ref = _both(ring.to(dt).unsqueeze(0))
            assert torch.equal(fast, ref), (radius, dt)
    # exactly axis-aligned and opposite pairs, signed zeros included
    pts = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-0.0, -0.0], [1.0, 1.0]],
                       dtype=F64)
    for dt in (torch.float64, torch.float32):
        fast, ref = _both(pts.to(dt))
        assert torch.equal(fast, ref), dt


def test_compiled_angle_approximation_within_guard():
    from motionbase.match import _histogram_cpu as H

    gen = _gen(14)
    d = torch.randn(20000, 2, generator=gen, dtype=F64)
    d = torch.cat([d, torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 1.0], [-1.0, 1e-300]])])
    exact = torch.remainder(torch.atan2(d[:, 1], d[:, 0]), 2 * math.pi) * (12 / (2 * math.pi))
    approx = torch.tensor([H._angle_coord(float(x), float(y), 12) for x, y in d.tolist()], dtype=F64)
    err = (approx - exact).abs()
    err = torch.minimum(err, 12 - err)  # the wrap at 0 = 12
    assert err.max().item() < H.ATAN_MAX_ERROR * 12 / (2 * math.pi) < H.BIN_GUARD / 10


def test_shape_context_backend_errors():
    pts = _points(10)
    with pytest.raises(ConfigError, match=r"backend must be one of \('auto', 'torch', 'compiled'\), got 'gpu'"):
        shape_context(pts, backend="gpu")
    with pytest.raises(ConfigError, match="compiled shape-context backend needs numba and float32/float64 CPU tensors"):
        shape_context(pts.half(), backend="compiled")
    # auto = compiled on the CPU: the same result as either backend, and never a gradient
    assert torch.equal(shape_context(pts), shape_context(pts, backend="compiled"))
    assert not shape_context(pts.clone().requires_grad_(True)).requires_grad


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
def test_compiled_matching_cost_on_contour_like_sets(dt):
    """Many similar candidates (where the lower-bound skip is active) and K > 64 bins (two words)."""
    t = torch.linspace(0, 2 * math.pi, 65, dtype=F64)[:-1]
    base = torch.stack([40 * t.cos() + 6 * (3 * t).sin(), 60 * t.sin()], -1)
    q = base + torch.randn(base.shape, generator=_gen(15), dtype=F64) * 0.5
    noise = torch.linspace(0.1, 8.0, 48, dtype=F64)[:, None, None]
    cands = base + torch.randn(48, 64, 2, generator=_gen(16), dtype=F64) * noise
    cm = torch.rand(48, 64, generator=_gen(17)) > 0.1
    qm = torch.rand(64, generator=_gen(18)) > 0.1
    tol = 1e-5 if dt == torch.float32 else 1e-12
    for kw in (dict(), dict(n_radial=7, n_angular=12)):
        sq = shape_context(q.to(dt), mask=qm, **kw)
        sc = shape_context(cands.to(dt), mask=cm, **kw)
        fast = matching_cost(sq, sc, query_mask=qm, candidate_mask=cm, backend="compiled")
        ref = matching_cost(sq, sc, query_mask=qm, candidate_mask=cm, backend="torch")
        torch.testing.assert_close(fast, ref, atol=tol, rtol=tol)
        assert (fast[1:] >= fast[:1]).float().mean() > 0.9  # noisier candidates cost more
    # the same query among the candidates costs exactly 0
    sc = shape_context(torch.cat([cands[:5], q[None]]).to(dt))
    cost = matching_cost(shape_context(q.to(dt)), sc, backend="compiled")
    assert cost[5].item() == 0.0 and (cost[:5] > 0).all()
