"""What a model keeps beyond the paper's: how its activity travels, and the motion that retimes its dynamics."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from motionbase.config import config_from_dict
from motionbase.errors import CheckpointError, ConfigError, ShapeError
from motionbase.model import RetimeData, _checksum, load_model, save_model
from motionbase.space import AR2Dynamics, resample_sequence
from tests._ref.checkpoints import version_1_checkpoint
from motionbase.training import state_of, load_trial, train


def test_resample_sequence_against_numpy_interp():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(49, 3, generator=g, dtype=torch.float64)
    for fps, new in ((120.0, 25.0), (120.0, 50.0), (25.0, 30.0)):
        got = resample_sequence(x, fps, new)
        t_new = np.arange(0, (49 - 1) / fps + 1e-12, 1 / new)
        for c in range(3):
            np.testing.assert_allclose(got[:, c].numpy(), np.interp(t_new, np.arange(49) / fps, x[:, c].numpy()),
                                       atol=1e-12)
    assert torch.equal(resample_sequence(x, 120.0, 30.0), x[::4])  # an integer ratio subsamples
    for bad in (0, -1, math.inf, True):
        with pytest.raises(ConfigError, match="fps"):
            resample_sequence(x, bad, 25)
    with pytest.raises(ShapeError, match="x"):
        resample_sequence(x[0], 120, 25)


def test_resample_sequence_is_motions_own_resampling(cmu_root):
    """Resampling base coordinates equals resampling the poses and projecting, up to the (non-linear)
    canonical split of the interpolated Euler angles."""
    from motionbase.body.pose import PoseLayout
    from motionbase.body.skeleton import Skeleton

    tr = load_trial("16_15", str(cmu_root), 120.0)
    layout = PoseLayout.from_skeleton(Skeleton(tr.asf))
    src = state_of(tr.motion.poses, layout, "canonical")
    at25 = state_of(tr.motion.resample(25.0).poses, layout, "canonical")
    torch.testing.assert_close(resample_sequence(src, 120.0, 25.0), at25, atol=2e-3, rtol=0)


def test_the_model_keeps_its_training_motion_and_locomotion(walk_model, cmu_root):
    rt = walk_model.retime
    assert rt is not None and rt.fps == 120.0 and len(rt.sequences) == 5
    assert all(x.shape[1] == 5 and x.dtype == torch.float64 for x in rt.sequences)
    # the training part (80 %) of each trial at its recording rate, as the 25 fps fit used it
    for x, t in zip(rt.sequences, ("16_15", "16_16", "16_21", "16_22", "16_31")):
        n = load_trial(t, str(cmu_root), 120.0).motion.n_frames
        assert x.shape[0] == pytest.approx(0.8 * n, abs=6)
    assert walk_model.can_retime and walk_model.locomotion.travels


def test_boxing_does_not_travel(cmu_root):
    cfg = config_from_dict({"name": "box", "data": {"trials": ["14_02[0:1500]", "17_10[0:1500]"], "root": str(cmu_root),
                                                     "download": False},
                            "model": {"n_components": 5, "n_clusters": 4, "fps": 25}, "output": {"figures": False}})
    res = train(cfg, progress=False)
    loc = res.model.locomotion
    assert loc is not None and not loc.travels and res.report["locomotion"]["travels"] is False


def test_dynamics_at_another_rate(walk_model, cmu_root):
    assert walk_model.dynamics_at(25) is walk_model.dynamics and walk_model.dynamics_at(25.0 + 1e-12) is walk_model.dynamics
    d30 = walk_model.dynamics_at(30)
    assert d30 is walk_model.dynamics_at(30.0)  # fit once
    assert d30.M1.dtype == walk_model.dtype and d30.is_fitted
    # the same as fitting on the training trials loaded at 30 fps (their first 80 %)
    seqs = []
    for t in ("16_15", "16_16", "16_21", "16_22", "16_31"):
        tr = load_trial(t, str(cmu_root), 30.0)
        s = state_of(tr.motion.poses, walk_model.layout, "canonical")
        seqs.append(walk_model.base.project(s[: int(round(0.8 * s.shape[0]))]))
    direct = AR2Dynamics(5).fit(seqs)
    # on a held-out walk at 30 and 50 fps the retimed model predicts as well as one fit on trials
    # loaded at that rate, and better than the 25 fps one applied unchanged
    for fps in (30, 50):
        held = walk_model.base.project(state_of(load_trial("16_32", str(cmu_root), fps).motion.poses,
                                                 walk_model.layout, "canonical"))
        retimed = walk_model.dynamics_at(fps).prediction_error(held, k=10)
        unchanged = walk_model.dynamics.prediction_error(held, k=10)
        assert retimed < unchanged, (fps, retimed, unchanged)
        if fps == 30:
            assert retimed == pytest.approx(direct.prediction_error(held, k=10), rel=0.05)
    for bad in (0, -3, math.nan, math.inf, "30", True):
        with pytest.raises(ConfigError, match="frame rate"):
            walk_model.dynamics_at(bad)
    single = copy.deepcopy(walk_model).to(torch.float32)  # a copy: a dtype round trip would round the shared model
    assert single.dynamics_at(30).M1.dtype == torch.float32  # refit on the new dtype


def test_retime_data_is_validated():
    x = torch.zeros(10, 5, dtype=torch.float64)
    assert RetimeData(120, (x,)).fps == 120.0
    for bad, match in (((0, (x,)), "fps"), ((120, ()), "at least one"), ((120, (x[0],)), r"\(T, p\)"),
                       ((120, (x, torch.zeros(4, 3))), "columns"), ((120, (torch.full((4, 5), math.nan),)), "NaN")):
        with pytest.raises(ConfigError, match=match):
            RetimeData(*bad)


def test_checkpoint_v2_round_trip_and_v1_still_loads(walk_model, tmp_path):
    p = save_model(walk_model, tmp_path / "m.pt")
    again = load_model(p)
    assert again.locomotion == walk_model.locomotion
    assert all(torch.equal(a, b) for a, b in zip(again.retime.sequences, walk_model.retime.sequences))
    assert again.retime.fps == walk_model.retime.fps
    torch.testing.assert_close(again.dynamics_at(30).M1, walk_model.dynamics_at(30).M1)
    # a version-1 checkpoint (before this session): no statistics, no retiming data, its own checksum
    old = load_model(version_1_checkpoint(p, tmp_path / "v1.pt"))
    assert old.locomotion is None and old.retime is None and not old.can_retime
    assert old.dynamics_at(25) is old.dynamics
    with pytest.raises(ConfigError, match="retrain it"):
        old.dynamics_at(30)
    # an altered statistic or retiming sample is caught by the checksum
    for change in ("locomotion", "retime"):
        payload = torch.load(p, weights_only=True)
        if change == "locomotion":
            payload["locomotion"]["spread"] *= 2
        else:
            payload["retime"]["sequences"][0][0, 0] += 1e-9
        torch.save(payload, tmp_path / f"{change}.pt")
        with pytest.raises(CheckpointError, match="checksum mismatch"):
            load_model(tmp_path / f"{change}.pt")
    # contents that do not fit are typed errors, not crashes
    for change, match in (("locomotion", "locomotion statistics"), ("retime", "retime")):
        payload = torch.load(p, weights_only=True)
        if change == "locomotion":
            payload["locomotion"] = {"travels": "yes"}
        else:
            payload["retime"] = {"fps": 120.0, "sequences": [torch.zeros(4, 3, dtype=torch.float64)]}
        payload["checksum"] = _checksum(payload)
        torch.save(payload, tmp_path / f"bad-{change}.pt")
        with pytest.raises(CheckpointError, match=match):
            load_model(tmp_path / f"bad-{change}.pt")
