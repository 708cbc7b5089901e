"""Training a model from real CMU walks, the checkpoint round trip and the train CLI."""
from __future__ import annotations

import copy
import json
import math

import pytest
import torch

from motionbase.cli.train import main as train_main
from motionbase.config import config_from_dict
from motionbase.errors import CheckpointError, ConfigError, DataNotFoundError, ShapeError
from motionbase.model import CHECKPOINT_VERSION, _layout_key, load_model, poses_of_models, save_model
from motionbase.training import load_trial, table1_row, train


def small_cfg(cmu_root, **model):
    return config_from_dict({
        "name": "t",
        "data": {"trials": ["16_15", "16_21[0:300]"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 30, **model},
        "output": {"figures": False},
    })


@pytest.fixture(scope="module")
def trained(cmu_root):
    return train(small_cfg(cmu_root), progress=False)


def test_train_produces_a_consistent_model(trained):
    m, rep = trained.model, trained.report
    assert m.n_components == 5 and m.key_frames.shape == (4, 5) and m.fps == 30.0
    assert m.base.dim == 58 and m.state == "canonical"
    assert [t["trial"] for t in rep["trials"]] == ["16_15", "16_21[0:300]"]
    # 471 rows at 120 fps → 118 at 30 fps; 300 rows → 75
    assert [t["frames"] for t in rep["trials"]] == [118, 75]
    assert sum(rep["clusters"]["sizes"]) == rep["model"]["train_frames"]
    for row in [rep["trials"][0]["table1_raw"], rep["model"]["table1_canonical"]]:
        assert len(row) == 5 and all(a <= b for a, b in zip(row, row[1:])) and row[-1] <= 100
    ar = rep["ar2"]["held_out"]
    # AR(2) must predict better than holding the last frame
    assert ar["one_step_rmse"] < ar["constant_one_step_rmse"]
    assert set(rep["timings_s"]) == {"load trials", "base space", "motion phases", "mixture prior", "AR(2) dynamics",
                                     "locomotion", "report"}


def test_table1_row_matches_numpy_pca():
    import numpy as np

    g = torch.Generator().manual_seed(0)
    X = torch.randn(200, 8, generator=g, dtype=torch.float64) @ torch.randn(8, 8, generator=g, dtype=torch.float64)
    ev = np.sort(np.linalg.eigvalsh(np.cov(X.numpy().T)))[::-1]
    want = np.round(100 * np.cumsum(ev)[:5] / ev.sum(), 2)
    np.testing.assert_allclose(table1_row(X), want, atol=0.011)


def test_base_round_trip_reconstructs_the_pose(trained, cmu_root):
    m = trained.model
    poses = load_trial("16_15", str(cmu_root), 30).motion.poses[:10]
    x, h = m.amc_to_base(poses)
    rec = m.base_to_amc(x, h)
    # joints of the reconstruction equal FK of the PCA-projected state (the oracle floor)
    j_rec = m.joints(x, h)
    assert j_rec.shape == (10, 31, 3)
    torch.testing.assert_close(m.skeleton(rec), j_rec)
    truth = poses.clone()
    truth[:, :3] = 0
    err = (m.skeleton(truth) - j_rec).norm(dim=-1).mean()
    assert err < 0.05  # p = 5 keeps the pose within a few centimetres
    # the heading is carried exactly
    _, h2 = m.amc_to_base(rec)
    torch.testing.assert_close(torch.remainder(h2 - h + torch.pi, 2 * torch.pi) - torch.pi, torch.zeros_like(h), atol=1e-9, rtol=0)


def test_checkpoint_round_trip(trained, tmp_path):
    m = trained.model
    p = save_model(m, tmp_path / "m.pt")
    again = load_model(p)
    for (k, v), (k2, v2) in zip(m.state_dict().items(), again.state_dict().items()):
        assert k == k2 and torch.equal(v, v2), k
    x = m.key_frames
    torch.testing.assert_close(again.joints(x), m.joints(x))
    assert again.config == m.config and again.fps == m.fps
    f32 = load_model(p, dtype=torch.float32)
    assert f32.skeleton.lengths.dtype == torch.float32
    assert (f32.joints(x.float()).double() - m.joints(x)).abs().max() < 1e-4


def test_bad_checkpoints(trained, tmp_path):
    p = save_model(trained.model, tmp_path / "m.pt")
    data = p.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupted or truncated"):
        load_model(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable motionbase checkpoint"):
        load_model(tmp_path / "junk.pt")
    payload = torch.load(p, weights_only=False)
    payload["version"] = CHECKPOINT_VERSION + 1
    torch.save(payload, tmp_path / "v.pt")
    with pytest.raises(CheckpointError, match=f"version {CHECKPOINT_VERSION + 1} is not supported"):
        load_model(tmp_path / "v.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a motionbase model checkpoint"):
        load_model(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_model(tmp_path / "none.pt")


def test_checksum_catches_altered_contents(trained, tmp_path):
    """A checkpoint whose contents changed after saving (bytes that still parse) is refused."""
    p = save_model(trained.model, tmp_path / "m.pt")
    saved = torch.load(p, weights_only=True)
    assert len(saved["checksum"]) == 64
    for change in ("tensor", "fps", "asf", "config"):
        payload = torch.load(p, weights_only=True)
        if change == "tensor":
            t = payload["state_dict"]["prior.means"]
            t.view(-1)[0] = torch.nextafter(t.view(-1)[0], torch.tensor(math.inf, dtype=t.dtype))  # one ulp
        elif change == "fps":
            payload["fps"] = payload["fps"] + 1
        elif change == "asf":
            payload["asf"] = payload["asf"].replace("length", "length ", 1)
        else:
            payload["config"] = {**payload["config"], "name": "someone-else"}
        torch.save(payload, tmp_path / f"{change}.pt")
        with pytest.raises(CheckpointError, match="checksum mismatch: the file was altered"):
            load_model(tmp_path / f"{change}.pt")
    legacy = torch.load(p, weights_only=True)
    del legacy["checksum"]  # written before the checksum existed: still loads
    torch.save(legacy, tmp_path / "legacy.pt")
    assert torch.equal(load_model(tmp_path / "legacy.pt").prior.means, trained.model.prior.means)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_loading_onto_a_missing_device_is_a_clear_error(trained, tmp_path):
    from motionbase.errors import DeviceError

    p = save_model(trained.model, tmp_path / "m.pt")
    with pytest.raises(DeviceError, match="cannot load .* onto device 'cuda'"):
        load_model(p, device="cuda")


def test_raw_state_model(cmu_root, trained, walk_model):
    res = train(small_cfg(cmu_root, state="raw"), progress=False)
    assert res.model.base.dim == 59
    x = res.model.key_frames
    assert res.model.joints(x, torch.zeros(4, dtype=x.dtype)).shape == (4, 31, 3)
    # several models' poses in one batch (those of one layout and state kind together): each its own base_to_amc
    models = [trained.model, res.model, walk_model, trained.model]
    assert _layout_key(models[0]) == _layout_key(models[2]) != _layout_key(models[1])
    g = torch.Generator().manual_seed(2)
    xs = [torch.randn(3, n, m.n_components, generator=g, dtype=torch.float64).to(m.dtype)
          for n, m in zip((2, 1, 4, 3), models)]
    hs = [(torch.rand(x.shape[:-1], generator=g, dtype=torch.float64) * 6 - 3).to(x.dtype) for x in xs]
    for m, x, h, q in zip(models, xs, hs, poses_of_models(models, xs, hs)):
        assert q.shape == (*x.shape[:-1], 62) and torch.equal(q, m.base_to_amc(x, h))
    # a track's poses, the root's Euler branch following the frame before: the frame-by-frame loop's
    # bit for bit (the rotations in one batch), for both state kinds, in float64 and float32
    from motionbase.track.tracker import _continuous_poses

    for m in (res.model, trained.model, copy.deepcopy(res.model).to(torch.float32)):
        base = (0.3 * torch.randn(60, m.n_components, generator=g, dtype=torch.float64)).cumsum(0).to(m.dtype)
        heading = (0.4 * torch.randn(60, generator=g, dtype=torch.float64)).cumsum(0).to(m.dtype)  # turns past ±π
        rows = [m.base_to_amc(base[:1], heading[:1])]
        for t in range(1, 60):
            rows.append(m.base_to_amc(base[t : t + 1], heading[t : t + 1], reference=rows[-1]))
        want = torch.cat(rows)
        assert torch.equal(_continuous_poses(m, base, heading), want)
        assert (want[:, list(m.layout.rotation)].diff(dim=0).abs() > 180).sum() == 0  # continuous: no jumps of a turn
    assert _continuous_poses(res.model, base[:0], heading[:0]).shape == (0, 62)
    with pytest.raises(ShapeError, match="poses_of_models: 2 models, 1 coordinate sets and 2 heading sets"):
        poses_of_models(models[:2], xs[:1], hs[:2])
    with pytest.raises(ShapeError, match=r"x must have shape \(\.\.\., 5\)"):
        poses_of_models(models[:2], [xs[0], xs[1][..., :4]], hs[:2])
    with pytest.raises(ShapeError, match=r"heading must have shape \(3, 2\), got \(3, 1\)"):
        poses_of_models(models[:2], xs[:2], [hs[1], hs[1]])


def test_dynamics_trials_join_the_ar2_fit_on_the_same_base_space(cmu_root, trained):
    """dynamics.trials: the base space, motion phases and prior are those of data.trials alone; the
    AR(2) is the least-squares fit (an independent lstsq here) on both sets' training parts in
    that space, and their tails join the held-out errors."""
    from motionbase.training import state_of

    cfg = small_cfg(cmu_root)
    cfg.dynamics.trials = ["16_22[0:300]"]
    more = train(cfg, progress=False)
    m, m0 = more.model, trained.model
    for a, b in ((m.base.mean, m0.base.mean), (m.base.basis, m0.base.basis), (m.key_frames, m0.key_frames)):
        assert torch.equal(a, b)
    assert not torch.equal(m.dynamics.M1, m0.dynamics.M1)
    assert more.report["dynamics_trials"] == ["16_22[0:300]"] and trained.report["dynamics_trials"] == []
    held, held0 = more.report["ar2"]["held_out"], trained.report["ar2"]["held_out"]
    assert held["sequences"] == held0["sequences"] + 1 and held["frames"] == held0["frames"] + 15  # 75 frames, 20 %
    # the in-sample errors are over the sequences the AR(2) was fitted on, the dynamics trial's part included
    fit, fit0 = more.report["ar2"]["train"], trained.report["ar2"]["train"]
    assert fit["sequences"] == fit0["sequences"] + 1 and fit["frames"] == fit0["frames"] + 60
    # the fit: [M1 M2] = argmin ‖Y − Z W‖ over the pairs inside each training part
    coords = []
    for t in ("16_15", "16_21[0:300]", "16_22[0:300]"):
        tr = load_trial(t, cmu_root, 30, False)
        s = state_of(tr.motion.poses, m.layout, "canonical")
        coords.append(m.base.project(s[: s.shape[0] - int(round(0.2 * s.shape[0]))]).double())
    Z = torch.cat([torch.cat([c[1:-1], c[:-2]], 1) for c in coords])
    Y = torch.cat([c[2:] for c in coords])
    W = torch.linalg.lstsq(Z, Y, driver="gelsd").solution
    torch.testing.assert_close(m.dynamics.M1.double(), W[:5].T, atol=1e-9, rtol=0)
    torch.testing.assert_close(m.dynamics.M2.double(), W[5:].T, atol=1e-9, rtol=0)
    assert m.config["dynamics"]["trials"] == ["16_22[0:300]"]


def test_training_errors(cmu_root):
    with pytest.raises(ConfigError, match="n_components = 70 is larger than the state dimension 58"):
        train(small_cfg(cmu_root, n_components=70), progress=False)
    with pytest.raises(ConfigError, match=r"n_clusters = 500 is larger than the \d+ training frames"):
        train(small_cfg(cmu_root, n_clusters=500), progress=False)
    cfg = small_cfg(cmu_root)
    cfg.data.trials = ["01_01"]
    with pytest.raises(DataNotFoundError):
        train(cfg, progress=False)
    cfg.data.trials = ["16_15[0:2]"]
    with pytest.raises(ConfigError, match="keeps 2 of 471 frames"):
        train(cfg, progress=False)


def test_train_cli_writes_everything(cmu_root, tmp_path, capsys):
    out = tmp_path / "run"
    rc = train_main(["configs/walking.yaml", f"data.root={cmu_root}", f"output.dir={out}", "data.trials=[16_15,16_22]",
                     "--no-progress"])
    assert rc == 0
    for f in ["model.pt", "config.yaml", "report.md", "report.json", "manifold.png", "clusters.png", "key_frames.png"]:
        assert (out / f).is_file(), f
    rep = json.loads((out / "report.json").read_text())
    assert [t["trial"] for t in rep["trials"]] == ["16_15", "16_22"]
    assert "Cumulative covariance of the first 5 bases" in (out / "report.md").read_text()
    assert "model written to" in capsys.readouterr().out
    load_model(out / "model.pt")


@pytest.mark.parametrize(
    "args,match",
    [
        (["model.bogus=1"], "unknown key model.bogus"),
        (["model.n_clusters=x"], "model.n_clusters must be int"),
        (["data.trials=[01_01]", "data.download=false"], "subjects/01/01.asf"),
        (["model.n_components=99"], "n_components = 99 is larger"),
        (["model.n_clusters=100000"], "n_clusters = 100000 is larger"),
    ],
)
def test_train_cli_bad_configs_exit_nonzero_with_one_line(cmu_root, tmp_path, capsys, args, match):
    rc = train_main(["configs/walking.yaml", f"data.root={cmu_root}", f"output.dir={tmp_path}", "--no-progress", *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("train.py: error: ") and len(err.strip().splitlines()) == 1
    assert match in err


def test_train_cli_missing_config(capsys, tmp_path):
    assert train_main([str(tmp_path / "nope.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err


def test_one_config_trains_the_same_model_bit_for_bit(cmu_root):
    """Training is reproducible: the same config and seed give the same tensors, to the last bit."""
    cfg = small_cfg(cmu_root)
    a, b = train(cfg, progress=False).model, train(cfg, progress=False).model
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    assert [k for k in sa if isinstance(sa[k], torch.Tensor) and not torch.equal(sa[k], sb[k])] == []
