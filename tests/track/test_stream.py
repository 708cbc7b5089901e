"""Streaming outputs: every finished frame is on disk, and --resume continues after them."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from motionbase.cli.track import main as track_main
from motionbase.errors import ConfigError, InputError
from motionbase.mocap import load_amc, load_asf
from motionbase.track.stream import STREAM_FILE, STREAM_MODEL_FILE, TrackStream


def _frame(model, k):
    return {"base": model.key_frames[k % 4], "heading": 0.1 * k, "cost": 3.0 + k, "valid": True, "lost": False,
            "reinit": k == 0}


def test_every_written_frame_is_readable(walk_model, tmp_path):
    s = TrackStream(tmp_path, walk_model, npz_every=2)
    for k in range(3):
        s.write(_frame(walk_model, k))
        m = load_amc(tmp_path / "motion.amc", walk_model.skeleton)
        assert m.n_frames == k + 1
        assert len((tmp_path / STREAM_FILE).read_text().splitlines()) == k + 1
    assert np.load(tmp_path / "poses.npz")["poses"].shape == (2, 62)  # rewritten at frame 2
    a = s.arrays()
    np.testing.assert_allclose(a["poses"], load_amc(tmp_path / "motion.amc", walk_model.skeleton).poses.numpy(), atol=1e-9)
    assert a["joints"].shape == (3, 31, 3) and a["cost"].tolist() == [3.0, 4.0, 5.0]


def test_the_frames_files_are_fsynced_once_a_second_and_at_the_end(walk_model, tmp_path, monkeypatch):
    import os

    import motionbase.track.stream as stream

    clock = [100.0]
    synced = []
    real_fsync = os.fsync

    def fsync(fd):
        synced.append((os.readlink(f"/proc/self/fd/{fd}").rsplit("/", 1)[-1], clock[0]))
        real_fsync(fd)

    monkeypatch.setattr(stream.os, "fsync", fsync)
    monkeypatch.setattr(stream.time, "monotonic", lambda: clock[0])
    s = TrackStream(tmp_path, walk_model, npz_every=0)
    synced.clear()  # the stamp's own
    for k in range(6):  # frames 0.4 s apart: each file fsynced on the first, then once a second has passed
        s.write(_frame(walk_model, k))
        assert len((tmp_path / STREAM_FILE).read_text().splitlines()) == k + 1  # flushed on every frame
        clock[0] += 0.4
    times = {name: [t for n, t in synced if n == name] for name in (STREAM_FILE, "motion.amc")}
    assert times[STREAM_FILE] == pytest.approx([100.0, 101.2])  # at 0 and 1.2 s (2.0 is 0.8 s after)
    assert times["motion.amc"] == times[STREAM_FILE]
    synced.clear()
    s.finish()
    assert [n for n, _ in synced].count(STREAM_FILE) == 1  # the last frames' records on disk at the end
    monkeypatch.setattr(stream, "SYNC_SECONDS", 0.0)
    synced.clear()
    s.write(_frame(walk_model, 6))
    s.write(_frame(walk_model, 7))
    assert [n for n, _ in synced].count(STREAM_FILE) == 2


def test_poses_npz_is_rewritten_every_few_frames_then_geometrically(walk_model, tmp_path):
    """Every ``npz_every`` frames on a short run; on a long one once the frames have grown by an
    eighth, so the rows written over a run stay O(T) (a fixed interval writes T² / (2 · npz_every))."""
    from motionbase.track.stream import NPZ_GROWTH

    s = TrackStream(tmp_path, walk_model, npz_every=2)
    at = []
    write = s.write_npz
    s.write_npz = lambda: (at.append(s.n_frames), write())[1]
    T = 300
    for k in range(T):
        s.write(_frame(walk_model, k))
    assert at[:8] == [2, 4, 6, 8, 10, 12, 14, 16]  # every npz_every frames while that is the larger step
    gaps = np.diff(at)
    assert (gaps >= 2).all() and all(g <= max(2, n // NPZ_GROWTH) for g, n in zip(gaps, at[:-1]))
    assert T - at[-1] <= max(2, at[-1] // NPZ_GROWTH)  # the last frames wait at most one step
    assert sum(at) <= (NPZ_GROWTH + 2) * T < T * T / 4  # rows written: O(T), not O(T²)
    assert np.load(tmp_path / "poses.npz")["poses"].shape == (at[-1], 62)
    s.finish()
    assert np.load(tmp_path / "poses.npz")["poses"].shape == (T, 62)
    again = TrackStream(tmp_path, walk_model, resume=True, npz_every=2)  # a resumed run goes on from its length
    write_again = again.write_npz
    again.write_npz = lambda: (at.append(again.n_frames), write_again())[1]
    n = len(at)
    for k in range(T, T + 40):
        again.write(_frame(walk_model, k))
    assert at[n] == T + T // NPZ_GROWTH


def test_resume_reads_back_and_drops_a_torn_line(walk_model, tmp_path):
    s = TrackStream(tmp_path, walk_model)
    for k in range(4):
        s.write(_frame(walk_model, k))
    with open(tmp_path / STREAM_FILE, "a") as f:
        f.write('{"frame": 4, "base": [0.1, ')  # interrupted mid-line
    again = TrackStream(tmp_path, walk_model, resume=True)
    assert again.n_frames == 4
    assert load_amc(tmp_path / "motion.amc", walk_model.skeleton).n_frames == 4
    np.testing.assert_allclose(again.arrays()["poses"], s.arrays()["poses"], atol=1e-12)
    # the torn line is gone from the file: frames written after the resume survive the next one
    again.write(_frame(walk_model, 4))
    third = TrackStream(tmp_path, walk_model, resume=True)
    assert third.n_frames == 5 and [r["frame"] for r in third.records] == list(range(5))
    fresh = TrackStream(tmp_path, walk_model, resume=False)
    assert fresh.n_frames == 0


def test_resume_rejects_another_models_frames(walk_model, tmp_path):
    s = TrackStream(tmp_path, walk_model)
    s.write(_frame(walk_model, 0))
    rec = json.loads((tmp_path / STREAM_FILE).read_text())
    rec.update(frame=1, base=rec["base"] + [0.0])
    with open(tmp_path / STREAM_FILE, "a") as f:
        f.write(json.dumps(rec) + "\n")
    p = walk_model.n_components
    with pytest.raises(InputError, match=rf"frames.jsonl:2: base coordinates of {p + 1} dimensions, but this "
                                         rf"model's base space has {p}: the run was tracked with another model"):
        TrackStream(tmp_path, walk_model, resume=True)


def test_resume_refuses_frames_another_model_tracked(walk_model, run_model, walk_model_path, tmp_path):
    """A model of the same base-space size (both 5-D) passed the dimension check before the
    fingerprint was kept; now it is refused, while the same checkpoint in another dtype resumes."""
    import copy

    from motionbase.model import load_model, model_fingerprint

    assert run_model.n_components == walk_model.n_components
    s = TrackStream(tmp_path, walk_model)
    for k in range(3):
        s.write(_frame(walk_model, k))
    stamp = json.loads((tmp_path / STREAM_MODEL_FILE).read_text())
    assert stamp == {"model_fingerprint": model_fingerprint(walk_model), "model_name": "walk-test"}
    with pytest.raises(ConfigError, match=r"its frames were tracked with the model 'walk-test' \(fingerprint "
                                          r"[0-9a-f]{12}\), not with 'run-test' \([0-9a-f]{12}\): resume with that model"):
        TrackStream(tmp_path, run_model, resume=True)
    # one number of the model changed is another model
    nudged = copy.deepcopy(walk_model)
    with torch.no_grad():
        nudged.key_frames[0, 0] += 1e-3
    assert model_fingerprint(nudged) != model_fingerprint(walk_model)
    with pytest.raises(ConfigError, match="its frames were tracked with the model 'walk-test'"):
        TrackStream(tmp_path, nudged, resume=True)
    # the same checkpoint loaded in another dtype is the same model
    f32, f64 = (load_model(walk_model_path, dtype=d) for d in (torch.float32, torch.float64))
    assert model_fingerprint(f32) == model_fingerprint(f64) == model_fingerprint(walk_model)
    assert TrackStream(tmp_path, f32, resume=True).n_frames == 3
    # a fresh run in the folder is another model's to start; a folder with no frames resumes with any
    assert TrackStream(tmp_path, run_model).n_frames == 0
    assert json.loads((tmp_path / STREAM_MODEL_FILE).read_text())["model_name"] == "run-test"
    assert TrackStream(tmp_path, walk_model, resume=True).n_frames == 0
    s = TrackStream(tmp_path, walk_model)
    for k in range(3):
        s.write(_frame(walk_model, k))
    # a folder from before the fingerprint was kept resumes unchecked, and is stamped with its model
    (tmp_path / STREAM_MODEL_FILE).unlink()
    assert TrackStream(tmp_path, walk_model, resume=True).n_frames == 3
    assert json.loads((tmp_path / STREAM_MODEL_FILE).read_text()) == stamp
    with pytest.raises(ConfigError):
        TrackStream(tmp_path, run_model, resume=True)
    # ... but not stamped by a model that its frames then refuse (another base-space size)
    (tmp_path / STREAM_MODEL_FILE).unlink()
    rec = json.loads((tmp_path / STREAM_FILE).read_text().splitlines()[-1])
    with open(tmp_path / STREAM_FILE, "a") as f:
        f.write(json.dumps({**rec, "frame": 3, "base": rec["base"] + [0.0]}) + "\n")
    with pytest.raises(InputError, match="base coordinates of 6 dimensions"):
        TrackStream(tmp_path, walk_model, resume=True)
    assert not (tmp_path / STREAM_MODEL_FILE).exists()
    for text, match in (("{", "JSONDecodeError"), ("[]", "a list, not a mapping"),
                        ('{"model_fingerprint": null}', "model_fingerprint None is not a SHA-256 hex digest"),
                        ('{"model_fingerprint": "abc"}', "is not a SHA-256 hex digest"),
                        (json.dumps({**stamp, "model_name": 5}), "model_name 5 is not a string")):
        (tmp_path / STREAM_MODEL_FILE).write_text(text)
        with pytest.raises(InputError, match=rf"stream.json: not a stream record this program wrote \(.*{match}"):
            TrackStream(tmp_path, walk_model, resume=True)
    (tmp_path / STREAM_MODEL_FILE).unlink()
    (tmp_path / STREAM_MODEL_FILE).mkdir()
    with pytest.raises(InputError, match=r"stream.json: not a stream record this program wrote \(IsADirectoryError"):
        TrackStream(tmp_path, walk_model, resume=True)
    with pytest.raises(InputError, match="stream.json: not a file; give another --out"):
        TrackStream(tmp_path, walk_model)


def test_resume_rejects_a_gap(walk_model, tmp_path):
    s = TrackStream(tmp_path, walk_model)
    s.write(_frame(walk_model, 0))
    with open(tmp_path / STREAM_FILE, "a") as f:
        f.write(json.dumps({"frame": 5, "base": [0] * 5, "heading": 0, "cost": 1, "valid": True, "lost": False,
                            "reinit": False}) + "\n")
    with pytest.raises(InputError, match="frame 1 expected, got 5"):
        TrackStream(tmp_path, walk_model, resume=True)


def test_track_cli_resumes_an_interrupted_run(walk_model_path, run_model, cmu_root, tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:8", "--particles", "20",
              "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-overlay"]
    assert track_main(common) == 0
    lines = (out / STREAM_FILE).read_text().splitlines()
    assert len(lines) == 8
    (out / STREAM_FILE).write_text("\n".join(lines[:5]) + "\n")  # as if killed after frame 5
    assert track_main(common + ["--resume"]) == 0
    assert "resuming after 5 finished frames" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 8 and summary["resumed_after"] == 5
    # the resumed part's initialisation at frame 5 of the input; the restart is not a re-initialisation
    assert summary["initialisations"][0]["frame"] == 5 and summary["reinits"] == 0
    z = np.load(out / "poses.npz")
    assert z["poses"].shape == (8, 62)
    assert load_amc(out / "motion.amc", load_asf(out / "skeleton.asf")).n_frames == 8
    new = [json.loads(x) for x in (out / STREAM_FILE).read_text().splitlines()]
    assert [r["frame"] for r in new] == list(range(8)) and new[5]["reinit"]
    # the overlap of the resumed run (observations measured again for frames 0-4, the loop's kept for
    # 5-7) equals that of the same frames resumed once more (every observation measured again)
    assert track_main(common + ["--resume"]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert again["tracked_frames"] == 0 and again["mean_iou"] == pytest.approx(summary["mean_iou"], abs=1e-12)
    # resumed with another model of the same base-space size: refused in one line, nothing written
    from motionbase.model import save_model

    other = ["--model", str(save_model(run_model, tmp_path / "run.pt")), *common[2:]]
    kept = ("frames.jsonl", "stream.json", "motion.amc", "summary.json", "poses.npz")
    before = {n: (out / n).read_bytes() for n in kept}
    capsys.readouterr()
    assert track_main(other + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "its frames were tracked with the model 'walk-test'" in err and len(err.strip().splitlines()) == 1, err
    assert {n: (out / n).read_bytes() for n in kept} == before


def test_the_root_path_streams_and_is_rewritten_at_the_end(walk_model, tmp_path):
    s = TrackStream(tmp_path, walk_model)
    roots = [None, [0.1, 0.05, 5.0], None, [0.3, 0.0, 4.8], [0.5, 0.1, 4.6]]
    for k, r in enumerate(roots):
        s.write({**_frame(walk_model, k), "root": r, "down": 0.95 if r else None, "travel": 1.0 if k > 2 else None})
    unit = walk_model.skeleton.metres_per_unit
    streamed = load_amc(tmp_path / "motion.amc", walk_model.skeleton).poses[:, :3].numpy() * unit
    # as written: nothing before the first measurement, then the last measured root, placed with the
    # camera height known so far (the median of Y + down)
    np.testing.assert_allclose(streamed[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(streamed[1], [0.1, 1.0 - 0.05, -5.0], atol=1e-6)
    np.testing.assert_allclose(streamed[2], streamed[1], atol=1e-6)
    a = s.arrays()
    assert a["root_measured"].tolist() == [False, True, False, True, True]
    np.testing.assert_allclose(a["root"][0], roots[1])  # held before the first measurement
    np.testing.assert_allclose(a["root"][2], [0.2, 0.025, 4.9])  # interpolated between measurements
    h = float(np.median([0.05 + 0.95, 0.0 + 0.95, 0.1 + 0.95]))
    np.testing.assert_allclose(a["root_world"][:, 1], h - a["root"][:, 1])
    assert np.isnan(a["travel"][:3]).all() and a["travel"][3] == 1.0
    s.finish()
    final = load_amc(tmp_path / "motion.amc", walk_model.skeleton).poses[:, :3].numpy() * unit
    np.testing.assert_allclose(final, a["root_world"], atol=1e-6)
    np.testing.assert_allclose(np.load(tmp_path / "poses.npz")["root_world"], a["root_world"])
    again = TrackStream(tmp_path, walk_model, resume=True)  # resuming recomputes the same path
    np.testing.assert_allclose(again.arrays()["root_world"], a["root_world"])
    np.testing.assert_allclose(load_amc(tmp_path / "motion.amc", walk_model.skeleton).poses[:, :3].numpy() * unit,
                               a["root_world"], atol=1e-6)


def test_replace_frames_equals_a_stream_written_with_those_frames(walk_model, tmp_path):
    """Another track's frames in place of the ones written (the depth-order pass keeps a track started
    from the depth mirror): records, motion.amc and poses.npz as if they had been written so."""
    def other(k):
        f = _frame(walk_model, k + 1)
        f.update(heading=-0.2 * k, root=[0.1 * k, 0.2, 5.0], down=0.9, cost=7.0 - k)
        return f

    a = TrackStream(tmp_path / "a", walk_model, npz_every=0)
    for k in range(4):
        a.write({**_frame(walk_model, k), "root": [0.0, 0.1, 4.0], "down": 1.0})
    a.replace_frames(1, [other(k) for k in range(1, 4)])
    a.finish()
    b = TrackStream(tmp_path / "b", walk_model, npz_every=0)
    b.write({**_frame(walk_model, 0), "root": [0.0, 0.1, 4.0], "down": 1.0})
    for k in range(1, 4):
        b.write(other(k))
    b.finish()
    assert (tmp_path / "a" / STREAM_FILE).read_text() == (tmp_path / "b" / STREAM_FILE).read_text()
    assert (tmp_path / "a" / "motion.amc").read_text() == (tmp_path / "b" / "motion.amc").read_text()
    za, zb = np.load(tmp_path / "a" / "poses.npz"), np.load(tmp_path / "b" / "poses.npz")
    assert set(za.files) == set(zb.files)
    for key in za.files:
        np.testing.assert_array_equal(za[key], zb[key])
    from motionbase.errors import ShapeError

    with pytest.raises(ShapeError, match="replace_frames from frame 1 of 4 needs 3 frames, got 2"):
        a.replace_frames(1, [other(1), other(2)])
    # a stream that rewrites poses.npz as it goes rewrites it with the replaced frames at once
    c = TrackStream(tmp_path / "c", walk_model, npz_every=1)
    for k in range(4):
        c.write({**_frame(walk_model, k), "root": [0.0, 0.1, 4.0], "down": 1.0})
    c.replace_frames(1, [other(k) for k in range(1, 4)])
    np.testing.assert_array_equal(np.load(tmp_path / "c" / "poses.npz")["heading"], zb["heading"])


def test_replace_estimates_drops_a_reading_no_longer_there(walk_model, tmp_path):
    """A frame that took its depth mirror keeps no other reading (Tracker.mirror_frames: NaN): its
    record loses alt_base and alt_heading, valid JSON, and poses.npz gives NaN there; the other
    frames' readings are replaced."""
    s = TrackStream(tmp_path, walk_model, npz_every=0)
    for k in range(3):
        s.write({**_frame(walk_model, k), "alt_base": walk_model.key_frames[(k + 2) % 4], "alt_heading": 1.0 + k,
                 "reading_prob": 0.7, "reading_evidence": 0.8})
    p = walk_model.n_components
    alt = torch.stack([walk_model.key_frames[3], torch.full((p,), float("nan")), walk_model.key_frames[1]]).double()
    nan = float("nan")
    readings = {"alt_base": alt, "alt_heading": torch.tensor([2.0, nan, 3.0]),
                "reading_prob": torch.tensor([0.6, nan, 0.9]), "reading_evidence": torch.tensor([0.4, nan, 2.2])}
    base = torch.stack([walk_model.key_frames[k] for k in (1, 2, 3)])
    s.replace_estimates(0, base, torch.tensor([0.5, 0.6, 0.7]), readings=readings)
    s.finish()
    lines = [json.loads(ln) for ln in (tmp_path / STREAM_FILE).read_text().splitlines()]  # strict JSON
    assert "alt_base" not in lines[1] and "alt_heading" not in lines[1] and lines[1]["reading_prob"] is None
    assert lines[0]["alt_heading"] == 2.0 and lines[2]["reading_prob"] == pytest.approx(0.9)
    assert "NaN" not in (tmp_path / STREAM_FILE).read_text()
    a = s.arrays()
    assert np.isnan(a["alt_base"][1]).all() and np.isfinite(a["alt_base"][[0, 2]]).all()
    np.testing.assert_allclose(a["alt_base"][2], walk_model.key_frames[1].numpy(), atol=1e-6)
