"""None of these: the relative lead, each activity's usual level, the verdict, and where they are kept."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from motionbase.bank import MotionBank, _bank_checksum, save_bank, with_levels
from motionbase.errors import ActivityError, CheckpointError, ConfigError, ShapeError
from motionbase.model import load_model
from motionbase.track.bank_tracker import UNKNOWN, BankResult, BankTracker, activity_posterior, relative_lead
from motionbase.track.open_set import LevelSettings, calibrate_levels, calibration_clips
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import TrackerSettings


def _lead_numpy(e: np.ndarray) -> tuple[int, int, float]:
    """The reference: totals, the best, the best of the rest, their difference over the best's magnitude."""
    total = e.sum(axis=0)
    order = sorted(range(len(total)), key=lambda k: (-total[k], k))
    a, b = order[0], order[1]
    return a, b, (total[a] - total[b]) / abs(total[a])


@pytest.mark.parametrize("K", [2, 3, 8])
def test_the_relative_lead_matches_a_numpy_reference(K):
    g = torch.Generator().manual_seed(K)
    for _ in range(20):
        e = -torch.rand(30, K, generator=g, dtype=torch.float64) * 10
        main, second, lead = relative_lead(e)
        ref = _lead_numpy(e.numpy())
        assert (main, second) == ref[:2]
        assert lead == pytest.approx(ref[2], rel=1e-12)
        assert lead >= 0


def test_the_relative_lead_of_a_bank_of_one_ties_and_no_evidence():
    assert relative_lead(-torch.ones(4, 1)) == (0, -1, math.inf)
    tie = relative_lead(-torch.ones(4, 3))
    assert tie[:2] == (0, 1) and tie[2] == 0.0  # a tie: the first two, no lead
    main, second, lead = relative_lead(torch.zeros(5, 2))
    assert (main, second) == (0, 1) and math.isnan(lead)
    e = torch.zeros(3, 2)
    e[:, 1] = -1.0
    assert relative_lead(e) == (0, 1, math.inf)  # a perfect fit against a worse one
    for bad in (torch.zeros(3), torch.zeros(3, 0), torch.zeros(2, 2, 2), [[0.0, 1.0]]):
        with pytest.raises(ShapeError, match=r"log_evidence must have shape \(T, K\) with K >= 1"):
            relative_lead(bad)


def _result(e: torch.Tensor, levels=None, seen: bool = True) -> BankResult:
    """A BankResult of given evidence; ``seen``: every activity had a cost on every frame."""
    T, K = e.shape
    cost = torch.ones(T) if seen else torch.full((T,), math.nan)
    filtered, prob = activity_posterior(e, 0.01)
    return BankResult(names=tuple("abcdefgh"[:K]), results=tuple(SimpleNamespace(cost=cost) for _ in range(K)),
                      log_evidence=e, filtered=filtered, prob=prob, activity=prob.argmax(dim=1), seconds=0.0,
                      fps=25.0, levels=levels)


def test_the_verdict_is_unknown_below_the_named_activity_s_level_and_names_the_closest():
    e = torch.zeros(10, 3, dtype=torch.float64)
    e[:, 0], e[:, 1], e[:, 2] = -5.0, -5.5, -9.0  # a leads b by 0.5 / 5 = 0.1
    assert _result(e).verdict == "a" and not _result(e).unknown and _result(e).level is None
    r = _result(e, levels=(0.2, 0.0, 0.0))
    assert r.lead == pytest.approx(0.1) and r.runner_up == "b" and r.level == 0.2
    assert r.unknown and r.verdict == UNKNOWN == "unknown" and r.main_name == "a"  # the closest stays named
    assert _result(e, levels=(0.05, 0.9, 0.9)).verdict == "a"  # only the named activity's level counts
    assert _result(e, levels=(0.1, 0.0, 0.0)).verdict == "a"  # at the level: known
    unseen = _result(e, levels=(0.2, 0.0, 0.0), seen=False)
    assert not unseen.recognised and not unseen.unknown  # nothing weighed: no verdict either way
    nan = _result(torch.zeros(4, 2, dtype=torch.float64), levels=(0.0, 0.0))
    assert math.isnan(nan.lead) and nan.unknown  # weighed but no lead at all: unknown


def test_a_bank_keeps_its_levels_through_its_checkpoint(walk_run_bank, tmp_path):
    bank = with_levels(walk_run_bank, {"running": 0.25, "walking": 0.1})
    assert bank.levels == (0.1, 0.25) and bank.models[0] is walk_run_bank.models[0]  # the bank's order, shared
    assert "levels=[0.1, 0.25]" in repr(bank)
    back = load_model(save_bank(bank, tmp_path / "bank.pt"))
    assert back.levels == (0.1, 0.25) and back.names == bank.names
    plain = tmp_path / "plain.pt"
    save_bank(walk_run_bank, plain)
    payload = torch.load(plain, weights_only=False)
    # a bank without levels is written as before they existed: no key, the same checksum
    assert "levels" not in payload
    assert payload["checksum"] == _bank_checksum(payload["names"], payload["components"])
    assert load_model(plain).levels is None
    # levels altered after saving fail the checksum
    tampered = torch.load(tmp_path / "bank.pt", weights_only=False)
    tampered["levels"]["walking"] = 0.0
    torch.save(tampered, tmp_path / "tampered.pt")
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_model(tmp_path / "tampered.pt")


def test_level_errors(walk_run_bank):
    models = dict(zip(walk_run_bank.names, walk_run_bank.models))
    for levels, match in (({"walking": 0.1}, r"missing \['running'\], unknown \[\]"),
                          ({"walking": 0.1, "running": 0.1, "boxing": 0.1}, r"unknown \['boxing'\]"),
                          ({"walking": -0.1, "running": 0.1}, "the level of activity 'walking' must be a finite number >= 0, got -0.1"),
                          ({"walking": math.nan, "running": 0.1}, "'walking' must be a finite number >= 0, got nan"),
                          ({"walking": True, "running": 0.1}, "got True"),
                          ({"walking": "0.1", "running": 0.1}, "got '0.1'"),
                          ([0.1, 0.1], "levels must map each activity to a number, got list")):
        with pytest.raises(ConfigError, match=match):
            MotionBank(models, levels)
    for kw, match in (({"trials": 0}, "LevelSettings.trials must be an int >= 1, got 0"),
                      ({"frames": 2.5}, "LevelSettings.frames must be an int >= 1"),
                      ({"frames": 5, "min_frames": 6}, r"min_frames \(6\) must not exceed frames \(5\)"),
                      ({"headings": ()}, "headings must be a non-empty tuple"),
                      ({"headings": [0.0]}, "headings must be a non-empty tuple"),
                      ({"headings": (math.inf,)}, "finite degrees"),
                      ({"build": 0}, "LevelSettings.build must be a finite number > 0, got 0"),
                      ({"seed": -1}, "LevelSettings.seed must be an int >= 0")):
        with pytest.raises(ConfigError, match=match):
            LevelSettings(**kw)
    with pytest.raises(ConfigError, match="need a bank of at least two activities"):
        calibrate_levels(MotionBank({"walking": walk_run_bank.models[0]}))
    with pytest.raises(ActivityError, match="no activity 'boxing'"):
        calibrate_levels(walk_run_bank, activities=["boxing"])
    bare = SimpleNamespace(config={}, fps=25.0)
    with pytest.raises(ConfigError, match=r"without training trials in its config \(data.trials\)"):
        calibration_clips(bare)


def test_the_calibration_clips_are_the_training_trials_held_out_tails(walk_model, cmu_root):
    from motionbase.training import load_trial

    clips = calibration_clips(walk_model, LevelSettings(trials=2, frames=25))
    assert [c[0].split(" ")[0] for c in clips] == ["16_15", "16_16"]
    for label, tr, poses in clips:
        full = load_trial(label.split(" ")[0], str(cmu_root), 25).motion.poses
        T = full.shape[0]
        start = T - int(round(0.2 * T))  # the last heldout_fraction (0.2) of the frames, as training keeps out
        assert label.endswith(f"[{start}:{min(T, start + 25)}]")
        torch.testing.assert_close(poses, full[start : start + 25], rtol=0, atol=0)
    assert calibration_clips(walk_model, LevelSettings(trials=1, frames=500, min_frames=500)) == []  # tails too short
    # at another rate: the same seconds of the trial
    label, tr, poses = calibration_clips(walk_model, LevelSettings(trials=1, frames=25), fps=50)[0]
    full = load_trial("16_15", str(cmu_root), 50).motion.poses
    start = int(clips[0][0].split("[")[1].split(":")[0]) * 2  # 25 -> 50 fps
    assert label == clips[0][0] and poses.shape[0] == 25
    torch.testing.assert_close(poses, full[start : start + 25])


def test_the_usual_levels_are_the_lowest_leads_of_the_tracks_named_right(walk_run_bank):
    s = LevelSettings(trials=1, frames=14, headings=(90.0, 30.0), particles=64)
    found = calibrate_levels(walk_run_bank, s)
    assert found.names == walk_run_bank.names and len(found.tracks) == 4
    assert [(t.activity, t.heading) for t in found.tracks] == [("walking", 90.0), ("walking", 30.0),
                                                              ("running", 90.0), ("running", 30.0)]
    for n, level in zip(found.names, found.levels):
        right = [t.lead for t in found.tracks if t.activity == n and t.right]
        assert level == (min(right) if right else 0.0)
    assert [t.frames for t in found.tracks] == [14, 14, 7, 7]  # 16_35's tail: 7 of its 34 frames
    for t in found.tracks:
        assert t.lead >= 0
        if t.right:  # named right, the truth's lead over the best other is the lead itself
            assert t.lead_of_truth == pytest.approx(t.lead)
        else:
            assert t.lead_of_truth < 0
    assert found.as_dict() == dict(zip(found.names, found.levels))
    table = found.table()
    assert "| walking | 16_15 [" in table and "| running | " in table and "| activity | right | level |" in table
    # the same tracks again: the calibration is deterministic (each track its own seeded generator)
    again = calibrate_levels(walk_run_bank, s)
    assert again.levels == found.levels and [t.lead for t in again.tracks] == [t.lead for t in found.tracks]
    # a bank with those levels hands them to every result
    bt = BankTracker(with_levels(walk_run_bank, found.as_dict()), TrackerSettings(filter=FilterSettings(n_particles=40)))
    assert bt.track(torch.zeros(2, 120, 120)).levels == found.levels
    only = calibrate_levels(walk_run_bank, s, activities=["running"])
    assert only.levels[0] == 0.0 and {t.activity for t in only.tracks} == {"running"}

