"""Tracking with a bank: the activity chain against a numpy reference, a bank of one, recognition."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from motionbase.bank import as_bank
from motionbase.errors import ActivityError, ConfigError, ShapeError
from motionbase.track.bank_tracker import (
    MIN_ACTIVITY_SPEED,
    BankResult,
    BankSettings,
    BankTracker,
    activity_posterior,
    activity_segments,
    forward_step,
    log_transitions,
    proposal_turn,
    speed_log_evidence,
)
from motionbase.render.camera import ImageCamera
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.track.trajectory import MIN_SPEED_WINDOW_FRAMES
from motionbase.vision.synthetic import render_sequence


def _numpy_forward_backward(e: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward–backward in probabilities with an explicit transition matrix (the test's reference)."""
    T, K = e.shape
    A = np.full((K, K), s / (K - 1))
    np.fill_diagonal(A, 1 - s)
    lik = np.exp(e - e.max(axis=1, keepdims=True))
    alpha = np.zeros((T, K))
    for t in range(T):
        a = (np.full(K, 1 / K) if t == 0 else alpha[t - 1] @ A) * lik[t]
        alpha[t] = a / a.sum()
    beta = np.ones((T, K))
    for t in range(T - 2, -1, -1):
        b = A @ (lik[t + 1] * beta[t + 1])
        beta[t] = b / b.sum()
    post = alpha * beta
    return alpha, post / post.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("K", [2, 3, 5])
def test_activity_posterior_matches_a_numpy_reference(K):
    g = torch.Generator().manual_seed(K)
    e = 3 * torch.randn(40, K, generator=g, dtype=torch.float64)
    for s in (0.02, 0.3):
        filt, post = activity_posterior(e, s)
        rf, rp = _numpy_forward_backward(e.numpy(), s)
        np.testing.assert_allclose(filt.numpy(), rf, atol=1e-12)
        np.testing.assert_allclose(post.numpy(), rp, atol=1e-12)


def test_switch_zero_never_switches_and_one_activity_is_certain():
    g = torch.Generator().manual_seed(0)
    e = torch.randn(30, 3, generator=g, dtype=torch.float64)
    e[:15, 0] += 2.0  # activity 0 looks better early, activity 2 later and overall
    e[15:, 2] += 3.0
    _, post = activity_posterior(e, 0.0)
    best = int(e.sum(dim=0).argmax())
    assert post.argmax(dim=1).tolist() == [best] * 30
    torch.testing.assert_close(post, post[:1].expand(30, 3))
    _, post = activity_posterior(e, 0.05)
    assert post[:10].argmax(dim=1).tolist() == [0] * 10 and post[-10:].argmax(dim=1).tolist() == [2] * 10
    f1, p1 = activity_posterior(e[:, :1], 0.3)
    assert (f1 == 1).all() and (p1 == 1).all()
    with pytest.raises(ShapeError, match=r"log_evidence must have shape \(T, K\), got \(30,\)"):
        activity_posterior(e[:, 0], 0.1)


def test_segments():
    segs = activity_segments([0, 0, 1, 1, 1, 0], ["walking", "running"], 25.0)
    assert segs == [{"start": 0, "end": 2, "activity": "walking", "seconds": 0.08},
                    {"start": 2, "end": 5, "activity": "running", "seconds": 0.12},
                    {"start": 5, "end": 6, "activity": "walking", "seconds": 0.04}]
    assert activity_segments([], ["walking"], 25.0) == []


def test_a_bank_of_one_tracks_bit_for_bit_as_its_model(walk_model, heldout_walk):
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:60], math.radians(90), 25,
                          image_size=(160, 160))
    settings = TrackerSettings(filter=FilterSettings(n_particles=30))
    bank = BankTracker(as_bank(walk_model), settings)
    assert bank.trackers[0].filter.settings.n_particles == 30  # one activity: no split
    got = bank.track(seq.masks, torch.Generator().manual_seed(4), camera=seq.camera)
    ref = Tracker(walk_model, settings).track(seq.masks, torch.Generator().manual_seed(4), camera=seq.camera)
    r = got.results[0]
    assert torch.equal(r.base, ref.base) and torch.equal(r.heading, ref.heading)
    assert torch.equal(torch.nan_to_num(r.cost, nan=-1.0), torch.nan_to_num(ref.cost, nan=-1.0))
    assert (got.prob == 1).all() and got.main_name == "walk-test" and got.segments()[0]["end"] == 20
    assert bank.result_for(got) is r


def test_the_bank_tells_a_walk_from_a_run(walk_run_bank, heldout_walk, cmu_root):
    """Held-out clips of the bank's subject rendered from the side: 16_32 walks, 16_55 runs."""
    from motionbase.training import load_trial

    run = load_trial("16_55", str(cmu_root), 25)
    bt = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=80)))
    assert [t.filter.settings.n_particles for t in bt.trackers] == [40, 40]
    for clip, truth in ((heldout_walk, "walking"), (run, "running")):
        seq = render_sequence(walk_run_bank.models[0].skeleton, clip.motion.poses[10:40], math.radians(70), 25,
                              image_size=(160, 160))
        res = bt.track(seq.masks, torch.Generator().manual_seed(1), camera=seq.camera)
        costs = res.mean_costs()
        print(truth, costs, res.prob.mean(dim=0).tolist())
        assert res.main_name == truth and costs[truth] == min(costs.values())
        assert float(res.prob[:, res.names.index(truth)].mean()) > 0.8
        T = seq.masks.shape[0]
        assert res.prob.shape == (T, 2) and torch.allclose(res.prob.sum(dim=1), torch.ones(T, dtype=torch.float64))
        # each frame runs under torch.inference_mode; what the bank hands on holds normal tensors
        inference = [f"{k}.{f}" for k, r in enumerate(res.results) for f, v in vars(r).items()
                     if isinstance(v, torch.Tensor) and v.is_inference()]
        inference += [f for f, v in vars(res).items() if isinstance(v, torch.Tensor) and v.is_inference()]
        assert inference == []


def test_bank_settings_and_weigh_errors(walk_run_bank):
    for kw, match in (({"switch_rate": -1}, "switch_rate must be a finite number >= 0"),
                      ({"switch_rate": math.nan}, "switch_rate"),
                      ({"temperature": 0}, "temperature must be a finite number > 0"),
                      ({"min_particles": 0}, "min_particles must be an int >= 1"),
                      ({"interact": "no"}, "interact must be True or False, got 'no'"),
                      ({"split_particles": 1}, "split_particles must be True or False"),
                      ({"share_proposals": "yes"}, "share_proposals must be True or False, got 'yes'"),
                      ({"proposal_floor": 1.5}, r"proposal_floor must be a number in \[0, 1\], got 1.5"),
                      ({"proposal_floor": True}, "proposal_floor must be a number in"),
                      ({"speed_evidence": None}, "speed_evidence must be True or False"),
                      ({"speed_sigma": 0}, "speed_sigma must be a finite number > 0, got 0"),
                      ({"speed_window": -1.0}, "speed_window must be a finite number > 0"),
                      ({"min_speed": math.inf}, "min_speed must be a finite number >= 0"),
                      ({"still_camera": 1}, "still_camera must be True or False, got 1"),
                      ({"still_camera": True, "min_speed": 0.0}, "min_speed must be > 0"),
                      ({"still_camera": True, "speed_evidence": False}, "still_camera weighs the speed of travel: "
                                                                        "it needs speed_evidence")):
        with pytest.raises(ConfigError, match=match):
            BankSettings(**kw)
    # r ≤ fps · ln K: staying at least as likely as each move (25 ln 2 = 17.33 per second)
    with pytest.raises(ConfigError, match=r"switch_rate 18 per second is above 17.3, fps · ln K at 25 fps with 2"):
        BankTracker(walk_run_bank, bank_settings=BankSettings(switch_rate=18.0))
    assert BankTracker(walk_run_bank, bank_settings=BankSettings(switch_rate=17.0)).switch_probability < 0.5
    BankTracker(as_bank(walk_run_bank.models[0]), bank_settings=BankSettings(switch_rate=100.0))  # one: no chain
    bt = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=10)))
    assert [t.filter.settings.n_particles for t in bt.trackers] == [32, 32]  # at least min_particles each
    assert bt.switch_probability == pytest.approx(1 - math.exp(-0.2 / 25))
    with pytest.raises(ConfigError, match=r"need one track per activity \(2\), got 1"):
        bt.weigh([None])
    for call in (lambda: bt.result_for(None, "boxing"), lambda: walk_run_bank["boxing"]):
        with pytest.raises(ActivityError, match=r"no activity 'boxing' in the bank; it holds \['walking', 'running'\]"):
            call()
    with pytest.raises(KeyError):  # a KeyError too, for code that catches one
        walk_run_bank["boxing"]
    assert str(ActivityError("no activity 'x'")) == "no activity 'x'"  # the message as given, not quoted


def test_an_empty_sequence_and_one_without_a_person_name_no_activity(walk_run_bank):
    bt = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=40)))
    assert bt.uses_speed  # the speed of travel is weighed: its median over no frame must not fail
    empty = bt.track(torch.zeros(0, 120, 120))
    assert empty.prob.shape == (0, 2) and empty.segments() == [] and not empty.recognised
    assert empty.evidence_frames == 0 and empty.speed.shape == (0,)
    blank = bt.track(torch.zeros(6, 120, 120))
    assert blank.evidence_frames == 0 and not blank.recognised and blank.main == 0  # the first by default
    torch.testing.assert_close(blank.prob, torch.full((6, 2), 0.5, dtype=torch.float64))


def test_activities_that_cannot_refit_their_dynamics_are_listed(walk_run_bank):
    import copy

    from motionbase.bank import MotionBank

    walk, run = walk_run_bank.models
    old = copy.deepcopy(run)
    old.retime = None
    bank = MotionBank({"walking": walk, "old": old})
    assert BankTracker(bank, fps=30.0).unretimed == (1,)
    assert BankTracker(bank, fps=25.0).unretimed == ()  # at the models' own rate
    assert BankTracker(walk_run_bank, fps=30.0).unretimed == ()


@pytest.fixture(scope="module")
def raw_walk_model(cmu_root):
    """A walking model whose state keeps the root's yaw (``state: raw``), trained once per module."""
    from motionbase.config import config_from_dict
    from motionbase.training import train

    cfg = config_from_dict({
        "name": "walk-raw",
        "data": {"trials": ["16_15", "16_16", "16_21", "16_22", "16_31"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 25, "state": "raw"},
        "output": {"figures": False},
    })
    return train(cfg, progress=False).model


def test_a_pose_carried_from_a_raw_into_a_canonical_model_keeps_its_yaw(raw_walk_model, walk_run_bank):
    """A raw model holds the root's yaw in its state; the canonical one splits it off as the
    heading, which the carry hands back (and the interacting step adds to the particle's)."""
    from motionbase.bank import MotionBank

    walk, run = walk_run_bank.models
    bt = BankTracker(MotionBank({"raw": raw_walk_model, "walking": walk, "running": run}))
    x = raw_walk_model.prior.sample(200, generator=torch.Generator().manual_seed(0))  # walks, each its own yaw
    y, dh = bt.carry_with_heading(x, 0, 1)
    assert y.shape == (200, walk.n_components) and dh.shape == (200,)
    assert float(dh.abs().max()) > 0.1  # up to 7°: the raw space's yaws are not 0
    target = raw_walk_model.joints(x)  # root-relative joints in the world frame: the yaw shows
    kept = (walk.joints(y, dh) - target).norm(dim=-1).mean(dim=-1)
    dropped = (walk.joints(y) - target).norm(dim=-1).mean(dim=-1)
    # the same body, within the canonical space's reconstruction error (0.5 mm measured); dropping
    # the yaw turns it away (8 mm on average, up to 28 mm)
    assert float(kept.mean()) < 0.002 and float(dropped.mean()) > 5 * float(kept.mean())
    torch.testing.assert_close(bt.carry(x, 0, 1), y)
    # from a canonical model there is no yaw to hand over, and a raw model takes it into its state
    _, dh_cc = bt.carry_with_heading(walk.key_frames, 1, 2)
    _, dh_cr = bt.carry_with_heading(walk.key_frames, 1, 0)
    assert float(dh_cc.abs().max()) < 1e-5 and bool((dh_cr == 0).all())
    assert bt._splits_yaw(0, 1) and not bt._splits_yaw(1, 0) and not bt._splits_yaw(1, 2)


def test_the_interacting_step_turns_a_raw_models_particles_by_the_yaw_it_gives_up(raw_walk_model, walk_run_bank,
                                                                                  heldout_walk, monkeypatch):
    from motionbase.bank import MotionBank

    walk = walk_run_bank.models[0]
    seq = render_sequence(walk.skeleton, heldout_walk.motion.poses[40:50], math.radians(90), 25, image_size=(160, 160))
    bt = BankTracker(MotionBank({"raw": raw_walk_model, "walking": walk}),
                     TrackerSettings(filter=FilterSettings(n_particles=64)), BankSettings(interact=True, switch_rate=5.0))

    def run():
        return bt.track(seq.masks, torch.Generator().manual_seed(4), camera=seq.camera)

    plain = run()
    assert plain.moved > 0 and all(bool(torch.isfinite(r.heading).all()) for r in plain.results)
    carry = BankTracker.carry_with_heading
    monkeypatch.setattr(BankTracker, "carry_with_heading", lambda self, x, j, k: (carry(self, x, j, k)[0],
                                                                                  carry(self, x, j, k)[1] + 0.5))
    turned = run()
    # the yaw reaches the headings of the particles a raw model hands to a canonical one, and no other
    assert not torch.equal(turned.results[1].heading, plain.results[1].heading)
    n = int(torch.nonzero(turned.results[1].heading != plain.results[1].heading)[0])  # the first frame it shows
    torch.testing.assert_close(turned.results[0].heading[: n + 1], plain.results[0].heading[: n + 1])


def _swrr_reference(probs: list[list[float]]) -> list[int]:
    """Smooth weighted round-robin in plain Python: add each weight, pick the largest (first of a
    tie), take the total off it."""
    credit, out = [0.0] * len(probs[0]), []
    for p in probs:
        credit = [c + w for c, w in zip(credit, p)]
        k = max(range(len(p)), key=lambda j: (credit[j], -j))
        credit[k] -= float(torch.tensor(p, dtype=torch.float64).sum())  # the total as torch sums it
        out.append(k)
    return out


def test_proposal_turns_follow_the_probabilities():
    def turns(probs):
        credit, out = torch.zeros(len(probs[0]), dtype=torch.float64), []
        for p in probs:
            k, credit = proposal_turn(credit, torch.tensor(p, dtype=torch.float64))
            out.append(k)
        return out

    assert turns([[0.5, 0.5]] * 6) == [0, 1, 0, 1, 0, 1]  # equal probabilities take turns
    third = turns([[1 / 3] * 3] * 30)
    assert all(sorted(third[i : i + 3]) == [0, 1, 2] for i in range(0, 30, 3))  # each once in every three
    got = turns([[0.5, 0.3, 0.2]] * 10)
    assert [got.count(k) for k in range(3)] == [5, 3, 2] and got == _swrr_reference([[0.5, 0.3, 0.2]] * 10)
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(3 * torch.randn(200, 4, generator=g, dtype=torch.float64), dim=1).tolist()
    assert turns(probs) == _swrr_reference(probs)
    assert turns([[1.0, 0.0]] * 4) == [0, 0, 0, 0]
    credit = torch.zeros(2, dtype=torch.float64)
    k, after = proposal_turn(credit, torch.tensor([0.25, 0.75], dtype=torch.float64))
    assert k == 1 and after.tolist() == [0.25, -0.25] and credit.tolist() == [0.0, 0.0]  # the credit given is kept
    with pytest.raises(ShapeError, match=r"credit and prob must both have shape \(K,\), got \(2,\) and \(1,\)"):
        proposal_turn(credit, torch.tensor([1.0], dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"credit and prob must both have shape \(K,\), got \(1, 2\) and \(2,\)"):
        proposal_turn(credit[None], torch.tensor([0.5, 0.5], dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"got \(0,\) and \(0,\)"):
        proposal_turn(credit[:0], credit[:0])
    with pytest.raises(ShapeError, match=r"got \(2,\) and list"):
        proposal_turn(credit, [0.5, 0.5])


def test_the_activities_share_one_models_proposals(walk_run_bank, heldout_walk, monkeypatch):
    """share_proposals: every propose_every-th frame one activity proposes, the one the online
    probabilities (by the costs) give the turn to; the others do not. Off, each keeps its own schedule."""
    import motionbase.track.bank_tracker as bank_module

    seq = render_sequence(walk_run_bank.models[0].skeleton, heldout_walk.motion.poses[40:66], math.radians(80), 25,
                          image_size=(160, 160))
    settings = TrackerSettings(filter=FilterSettings(n_particles=40), propose_every=5)
    frame, step = [None], bank_module.step_models

    def stepped(trackers, states, *args, **kwargs):  # the frame being stepped
        frame[0] = states[0].frame
        return step(trackers, states, *args, **kwargs)

    monkeypatch.setattr(bank_module, "step_models", stepped)

    def tracked(bs):
        bt = BankTracker(walk_run_bank, settings, bs)
        ran = {k: [] for k in range(2)}
        for k, tr in enumerate(bt.trackers):
            def counted(*args, _k=k, _initialise=tr.initialise, **kwargs):
                ran[_k].append(frame[0])
                return _initialise(*args, **kwargs)

            tr.initialise = counted
        return bt, bt.track(seq.masks, torch.Generator().manual_seed(3), camera=seq.camera), ran

    bt, res, ran = tracked(BankSettings())
    assert bt.shares_proposals
    assert [f for f, _ in res.proposers] == [5, 10, 15, 20, 25]
    assert not any(r.lost.any() for r in res.results)
    for k in range(2):
        assert ran[k] == [0] + [f for f, j in res.proposers if j == k]
    # the turns are the online chain's by the costs, frame by frame
    logA = log_transitions(2, bt.switch_probability)
    log_mu, credit, want = None, torch.zeros(2, dtype=torch.float64), []
    for t in range(seq.masks.shape[0]):
        if t and t % 5 == 0:
            mu = torch.full((2,), 0.5, dtype=torch.float64) if log_mu is None else log_mu.exp()
            k, credit = proposal_turn(credit, mu)
            want.append((t, k))
        costs = torch.tensor([float(r.cost[t]) for r in res.results], dtype=torch.float64)
        log_mu = forward_step(log_mu, bt.log_evidence(costs), logA)
    assert list(res.proposers) == want
    # a floor of 1: the proposals spread evenly whatever the probabilities, in turn; of 0.3: the
    # turns by the weights 0.7 μ + 0.3 / 2
    bt, res, ran = tracked(BankSettings(proposal_floor=1.0))
    assert [k for _, k in res.proposers] == [0, 1, 0, 1, 0]
    assert all(ran[k] == [0] + [f for f, j in res.proposers if j == k] for k in range(2))
    bt, res, ran = tracked(BankSettings(proposal_floor=0.3))
    log_mu, credit, want = None, torch.zeros(2, dtype=torch.float64), []
    for t in range(seq.masks.shape[0]):
        if t and t % 5 == 0:
            k, credit = proposal_turn(credit, 0.7 * log_mu.exp() + 0.3 / 2)
            want.append((t, k))
        costs = torch.tensor([float(r.cost[t]) for r in res.results], dtype=torch.float64)
        log_mu = forward_step(log_mu, bt.log_evidence(costs), logA)
    assert list(res.proposers) == want and {k for _, k in want} == {0, 1}
    bt, res, ran = tracked(BankSettings(share_proposals=False))
    assert not bt.shares_proposals and res.proposers == ()
    assert all(ran[k][:1] == [0] and {5, 10, 15, 20, 25} <= set(ran[k]) for k in range(2))
    assert not BankTracker(walk_run_bank, replace(settings, propose_every=0)).shares_proposals
    assert not BankTracker(as_bank(walk_run_bank.models[0]), settings).shares_proposals


def test_a_pose_carried_across_base_spaces_round_trips_within_their_error(walk_run_bank):
    """walking → running → walking: the joint angles come back within the running space's
    reconstruction error of the pose (projecting back onto walking's space cannot add to it)."""
    bt = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=40)))
    walk, run = walk_run_bank.models
    g = torch.Generator().manual_seed(3)
    x = walk.prior.sample(50, generator=g)
    back = bt.carry(bt.carry(x, 0, 1), 1, 0)
    s = walk.base.reconstruct(x)
    err_run = (run.base.reconstruct(run.base.project(s)) - s).norm(dim=-1)
    err_back = (walk.base.reconstruct(back) - s).norm(dim=-1)
    assert bool((err_back <= err_run + 1e-9).all()) and float(err_run.mean()) > 1e-3
    torch.testing.assert_close(bt.carry(x, 0, 0), x, atol=1e-9, rtol=0)
    assert bt.carry(x[:3], 0, 1).shape == (3, run.n_components)


def test_no_switching_moves_no_particle_and_equals_the_bank_of_filters(walk_run_bank, heldout_walk):
    seq = render_sequence(walk_run_bank.models[0].skeleton, heldout_walk.motion.poses[40:56], math.radians(90), 25,
                          image_size=(160, 160))
    settings = TrackerSettings(filter=FilterSettings(n_particles=64))
    runs = {}
    # each activity its own proposals: shared ones follow the chain, whose switch rate differs here
    for name, bs in (("still", BankSettings(switch_rate=0.0, interact=True, share_proposals=False)),
                     ("apart", BankSettings(interact=False, share_proposals=False)),
                     ("mixing", BankSettings(interact=True))):
        runs[name] = BankTracker(walk_run_bank, settings, bs).track(seq.masks, torch.Generator().manual_seed(2),
                                                                     camera=seq.camera)
    assert runs["still"].moved == 0 and runs["apart"].moved == 0 and runs["mixing"].moved > 0
    for a, b in zip(runs["still"].results, runs["apart"].results):  # no particle moved: the same draws
        assert torch.equal(a.base, b.base) and torch.equal(a.heading, b.heading)
    assert runs["still"].activity.unique().numel() == 1  # switching probability 0: one activity throughout
    m = runs["mixing"]
    assert m.main_name == "walking" and torch.allclose(m.prob.sum(dim=1), torch.ones(16, dtype=torch.float64))
    # the same result for the same generator
    again = BankTracker(walk_run_bank, settings, BankSettings(interact=True)).track(
        seq.masks, torch.Generator().manual_seed(2), camera=seq.camera)
    assert again.moved == m.moved and all(torch.equal(a.base, b.base) for a, b in zip(again.results, m.results))


def test_speed_log_evidence_against_the_formula():
    v = torch.tensor([1.2, 3.0, 0.1, math.nan, 0.4, 0.0], dtype=torch.float64)
    m = torch.tensor([1.1, 2.8, 0.0], dtype=torch.float64)
    got = speed_log_evidence(v, m, 0.3, 0.4, 25)
    want = np.zeros((6, 3))
    for t, vt in enumerate(v.tolist()):
        for k, mk in enumerate(m.tolist()):
            if math.isfinite(vt) and vt >= 0.4:
                want[t, k] = -((math.log(vt) - math.log(max(mk, MIN_ACTIVITY_SPEED))) ** 2) / (2 * 0.3**2) / 25
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=0)
    assert got.dtype == torch.float64 and (got[[2, 3, 5]] == 0).all()  # too slow, unmeasured, still: nothing
    assert int(got[0].argmax()) == 0 and int(got[1].argmax()) == 1  # a walker's speed, a runner's
    with pytest.raises(ShapeError, match=r"speed must have shape \(T,\) and activity_speed \(K,\)"):
        speed_log_evidence(v[:, None], m, 0.3, 0.4, 25)
    with pytest.raises(ShapeError, match=r"activity_speed \(K,\), got \(6,\) and \(1, 3\)"):
        speed_log_evidence(v, m[None], 0.3, 0.4, 25)
    for args, match in (((0.0, 0.4, 25), "sigma must be a positive finite number"),
                        ((0.3, 0.4, 0), "frames_per_window must be a positive finite number"),
                        ((0.3, math.nan, 25), "min_speed must be a finite number >= 0")):
        with pytest.raises(ConfigError, match=match):
            speed_log_evidence(v, m, *args)


def test_a_still_cameras_speed_evidence_against_the_formula():
    """still=True: every measured speed weighs, v₀ = min_speed added to the person's and the activity's."""
    v = torch.tensor([1.2, 3.0, 0.1, math.nan, 0.4, 0.0], dtype=torch.float64)
    m = torch.tensor([1.1, 2.8, 0.0], dtype=torch.float64)
    got = speed_log_evidence(v, m, 0.3, 0.4, 25, still=True)
    want = np.zeros((6, 3))
    for t, vt in enumerate(v.tolist()):
        for k, mk in enumerate(m.tolist()):
            if math.isfinite(vt):
                want[t, k] = -((math.log(vt + 0.4) - math.log(max(mk, MIN_ACTIVITY_SPEED) + 0.4)) ** 2) / (2 * 0.3**2) / 25
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=0)
    assert (got[3] == 0).all() and int(got[2].argmax()) == 2 and int(got[5].argmax()) == 2  # on the spot: the still one
    assert torch.equal(got[[0, 1]].argmax(1), torch.tensor([0, 1]))
    with pytest.raises(ConfigError, match="still must be True or False"):
        speed_log_evidence(v, m, 0.3, 0.4, 25, still="yes")
    with pytest.raises(ConfigError, match=r"needs min_speed > 0 \(its v₀\), got 0"):
        speed_log_evidence(v, m, 0.3, 0, 25, still=True)


def test_the_speed_of_travel_tells_a_tie_apart(walk_run_bank, heldout_walk):
    """Two activities with the same costs on every frame: a path at a runner's speed makes running
    the more probable, one at a walker's walking, one standing still (or not measured) neither."""
    walk, run = walk_run_bank.models
    assert walk.locomotion.speed < 2.0 < run.locomotion.speed
    seq = render_sequence(walk.skeleton, heldout_walk.motion.poses[40:70], math.radians(90), 25,
                          image_size=(120, 120))
    bt = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=64)))
    assert bt.uses_speed
    tracked = bt.track(seq.masks, torch.Generator().manual_seed(0), camera=seq.camera).results
    T = seq.masks.shape[0]
    cost = torch.full((T,), 5.0, dtype=torch.float64)
    t = torch.arange(T, dtype=torch.float64) / 25

    pinhole = ImageCamera.for_input((120, 120))

    def path(speed, measured=True):
        root = torch.stack([speed * t, torch.zeros(T, dtype=torch.float64), torch.full((T,), 5.0)], 1)
        return [replace(r, cost=cost, root=root, root_measured=torch.full((T,), measured), camera=pinhole)
                for r in tracked]

    fast, slow, still = bt.weigh(path(3.0)), bt.weigh(path(1.1)), bt.weigh(path(0.0))
    assert fast.main_name == "running" and slow.main_name == "walking"
    # the evidence is the costs' plus the speed's, at one window's weight
    m = torch.tensor([walk.locomotion.speed, run.locomotion.speed], dtype=torch.float64)
    bs = bt.bank_settings
    want = bt.log_evidence(torch.stack([cost, cost], 1)) + speed_log_evidence(fast.speed, m, bs.speed_sigma, bs.min_speed, 25)
    torch.testing.assert_close(fast.log_evidence, want, atol=0, rtol=0)
    assert int((fast.speed_log_evidence != 0).any(dim=1).sum()) == int(torch.isfinite(fast.speed).sum()) > 0
    assert fast.speed_frames == int(torch.isfinite(fast.speed).sum()) and fast.median_speed == pytest.approx(3.0)
    assert still.speed_frames == 0 and still.median_speed == pytest.approx(0.0)
    torch.testing.assert_close(fast.speed, torch.full((T,), 3.0, dtype=torch.float64))
    assert fast.speed_log_evidence.shape == (T, 2) and (still.speed_log_evidence == 0).all()
    torch.testing.assert_close(still.prob, torch.full((T, 2), 0.5, dtype=torch.float64))
    unmeasured = bt.weigh(path(3.0, measured=False))
    assert torch.isnan(unmeasured.speed).all() and (unmeasured.prob == 0.5).all()
    # a still camera: the person on the spot is evidence too, for the slower activity, on every measured frame
    held = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=64)),
                       BankSettings(still_camera=True))
    on_spot = held.weigh(path(0.0))
    assert on_spot.main_name == "walking" and on_spot.speed_frames == int(torch.isfinite(on_spot.speed).sum()) > 0
    want = held.log_evidence(torch.stack([cost, cost], 1)) + speed_log_evidence(on_spot.speed, m, bs.speed_sigma,
                                                                                  bs.min_speed, 25, still=True)
    torch.testing.assert_close(on_spot.log_evidence, want, atol=0, rtol=0)
    assert held.weigh(path(3.0)).main_name == "running" and (held.weigh(path(3.0, measured=False)).prob == 0.5).all()
    # the setting off: the costs alone, no speed read
    off = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=64)),
                      BankSettings(speed_evidence=False))
    res = off.weigh(path(3.0))
    assert not off.uses_speed and res.speed is None and res.speed_log_evidence is None
    torch.testing.assert_close(res.prob, torch.full((T, 2), 0.5, dtype=torch.float64))
    # the person's speed is the median over the activities' paths (of two: their mean); a track
    # without a path, or under a weak-perspective camera, has none
    mixed = path(3.0)[:1] + path(1.0)[1:]
    assert float(bt.person_speed(mixed)[15]) == pytest.approx(2.0)
    weak = replace(mixed[1], camera=replace(pinhole, perspective=False, depth=5.0))
    assert float(bt.person_speed([mixed[0], weak])[15]) == pytest.approx(3.0)
    assert float(bt.person_speed([mixed[0], replace(mixed[1], root=None)])[15]) == pytest.approx(3.0)
    # a clip shorter than half a window has no speed anywhere
    short = [replace(r, cost=cost[:10], root=r.root[:10], root_measured=r.root_measured[:10]) for r in path(3.0)]
    assert torch.isnan(bt.person_speed(short)).all()
    # a model without locomotion statistics: the costs alone
    bare = BankTracker(type(walk_run_bank)({"walking": walk, "running": _without_locomotion(run)}),
                       TrackerSettings(filter=FilterSettings(n_particles=64)))
    assert not bare.uses_speed
    # a bank of one weighs nothing; a 0.1 s window at 25 frames/s holds 3 frames: too few to weigh
    assert not BankTracker(as_bank(walk), TrackerSettings(filter=FilterSettings(n_particles=32))).uses_speed
    narrow = BankTracker(walk_run_bank, TrackerSettings(filter=FilterSettings(n_particles=64)),
                         BankSettings(speed_window=0.1))
    assert MIN_SPEED_WINDOW_FRAMES == 5 and not narrow.uses_speed and narrow.weigh(path(3.0)).speed is None


def _without_locomotion(model):
    import copy

    other = copy.copy(model)
    other.locomotion = None
    return other


def test_the_sequence_s_activity_is_the_one_with_the_highest_total_evidence():
    """``BankResult.main``: the activity with the highest Σ_t log p(O_t | k), not the highest mean of the
    per-frame probabilities. Activity 0 wins 30 frames by 0.3 each, activity 1 wins 10 by 1.5 each
    (in total 1 by 6): the chain, which may switch, gives 0 the longer run and the higher mean; the
    sequence as a whole is better explained by 1. With switching off the two agree (the posterior
    is then the softmax of the totals on every frame)."""
    e = torch.zeros(40, 2, dtype=torch.float64)
    e[:30, 1] = -0.3
    e[30:, 0] = -1.5

    def result(switch):
        filtered, prob = activity_posterior(e, switch)
        return BankResult(names=("a", "b"), results=(), log_evidence=e, filtered=filtered, prob=prob,
                          activity=prob.argmax(dim=1), seconds=0.0, fps=25.0)

    r = result(1 - math.exp(-0.2 / 25))
    assert int(r.prob.mean(dim=0).argmax()) == 0  # the mean of the probabilities says a ...
    assert r.main == 1 and r.main_name == "b"  # ... the whole sequence says b
    assert [s["activity"] for s in r.segments()] == ["a", "b"]
    still = result(0.0)
    torch.testing.assert_close(still.prob[0], torch.softmax(e.sum(0), 0))
    assert still.main == int(still.prob.mean(dim=0).argmax()) == 1
    # a tie goes to the first
    tie = BankResult(names=("a", "b"), results=(), log_evidence=torch.zeros(5, 2, dtype=torch.float64),
                     filtered=torch.full((5, 2), 0.5), prob=torch.full((5, 2), 0.5),
                     activity=torch.zeros(5, dtype=torch.long), seconds=0.0, fps=25.0)
    assert tie.main == 0
