"""python track.py: outputs, inputs (trial, mask folder) and user errors."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from motionbase.cli.track import main as track_main
from tests._ref.checkpoints import version_1_checkpoint
from motionbase.mocap import load_amc, load_asf


def test_trial_outputs(walk_model_path, cmu_root, tmp_path, capsys):
    out = tmp_path / "trial"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:8", "--particles", "30",
                     "--data", str(cmu_root), "--out", str(out), "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "tracked 8 frames" in printed and "MPJPE" in printed
    z = np.load(out / "poses.npz")
    assert z["joints"].shape == (8, 31, 3) and z["poses"].shape == (8, 62) and z["heading"].shape == (8,)
    assert z["base"].shape == (8, 5) and z["cost"].shape == (8,)
    assert list(z["joint_names"])[0] == "root" and len(z["channel_names"]) == 62
    skel = load_asf(out / "skeleton.asf")
    motion = load_amc(out / "motion.amc", skel)
    np.testing.assert_allclose(motion.poses.numpy(), z["poses"], atol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 8 and summary["particles"] == 30 and summary["reinits"] == 0
    assert set(summary["metrics"]) >= {"mpjpe_mm", "pa_mpjpe_mm", "oracle_mpjpe_mm", "heading_error_deg",
                                       "one_reading_mpjpe_mm", "best_reading_mpjpe_mm", "phase_against_share"}
    mt = summary["metrics"]
    assert mt["best_reading_mpjpe_mm"] <= mt["one_reading_mpjpe_mm"] <= mt["mpjpe_mm"] + 1e-9
    assert "one reading per clip" in printed and "an oracle figure" in printed
    # the other reading of every weighed frame, and where the silhouette did not tell them apart
    assert z["alt_joints"].shape == (8, 31, 3) and z["reading_prob"].shape == (8,) and z["ambiguous"].dtype == bool
    rd = summary["readings"]
    assert rd["weighed_frames"] == int(np.isfinite(z["reading_prob"]).sum()) == 7  # all but the start
    assert rd["ambiguous_frames"] == [int(t) for t in np.flatnonzero(z["ambiguous"])]
    assert rd["ambiguous_share"] == pytest.approx(len(rd["ambiguous_frames"]) / 7)
    # on the spot under weak perspective: nothing in the silhouettes tells the clip from its depth mirror
    assert rd["depth_mirror_cue"] is None and "nothing in the silhouettes says which" in printed
    assert summary["legs_told"] is None and "which leg is forward" not in printed  # seen from the side
    viewer = (out / summary["viewer"]).read_text()
    assert "other reading" in viewer and '"truth"' in viewer
    assert 0 < summary["mean_iou"] <= 1
    assert (out / summary["overlay"]).exists()
    # honest rates: the loop's and the whole command's (from this call, in-process)
    assert summary["wall_seconds"] >= summary["seconds"] > 0
    assert summary["fps_end_to_end"] == pytest.approx(8 / summary["wall_seconds"])
    assert summary["fps_end_to_end"] <= summary["fps_achieved"]
    assert "fps end to end" in printed
    # where the time went: every stage, each within the whole, the loop's the tracker's own
    tm = summary["timings"]
    assert set(tm) == {"start_s", "model_s", "input_s", "warmup_s", "first_frame_s", "loop_s", "readings_s", "refine_s",
                       "files_s", "iou_s", "overlay_s", "viewer_s"}
    assert all(0 <= v <= summary["wall_seconds"] for v in tm.values())
    assert tm["loop_s"] == pytest.approx(summary["seconds"], abs=1e-4)
    assert tm["start_s"] <= tm["first_frame_s"]
    assert sum(v for k, v in tm.items() if k != "first_frame_s") <= summary["wall_seconds"] + 1e-3


def test_a_track_facing_away_from_its_travel_is_tracked_again_from_its_mirror(walk_model_path, cmu_root, tmp_path,
                                                                             capsys, monkeypatch):
    """The depth-order pass on masks alone: where the clip's direction of travel is read and the
    first track faces away from it, the clip is tracked again from the mirror and the track that
    faces the travel kept; summary.json and the last lines say so, and the outputs are its."""
    from types import SimpleNamespace

    from motionbase.track import depth_order as D

    travel = SimpleNamespace(heading=torch.tensor(0.3, dtype=torch.float64), sigma=torch.tensor(0.02, dtype=torch.float64),
                             speed=torch.tensor(0.2, dtype=torch.float64))
    monkeypatch.setattr(D, "clip_travel", lambda tracker, result: travel)
    seen = []
    monkeypatch.setattr(D, "facing_off_travel", lambda tracker, result, tv: seen.append(result) or (2.5 if len(seen) == 1 else 0.1))
    out = tmp_path / "travel"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                     "--no-shaded", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-viewer",
                     "--no-overlay"])
    assert rc == 0 and len(seen) == 2 and seen[0] is not seen[1]
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    do = summary["depth_order"]
    assert "depth_order" in summary["passes"] and do["tracked_again"] and do["kept"] == "mirrored"
    assert do["decided_by"] == "travel" and do["frames_with_evidence"] == 0 and do["edge_distance_px"] is None
    tv = do["travel"]
    assert tv["heading_deg"] == pytest.approx(math.degrees(0.3), abs=0.01) and tv["speed_mps"] == pytest.approx(0.2)
    assert tv["first_facing_off_deg"] == pytest.approx(math.degrees(2.5))
    assert tv["mirrored_facing_off_deg"] == pytest.approx(math.degrees(0.1))
    assert "kept the track started from the depth mirror, the one that faces where it goes" in printed
    z = np.load(out / "poses.npz")
    motion = load_amc(out / "motion.amc", load_asf(out / "skeleton.asf"))
    np.testing.assert_allclose(motion.poses.numpy(), z["poses"], atol=1e-9)  # the outputs are of the track kept


@pytest.mark.parametrize("sums, dists, kept", [
    ((10.0, 8.0), (0.03, 0.15), "mirrored"),
    ((8.0, 10.0), (0.03, 0.15), "first"),
    ((10.0, 8.0), (0.15, 0.03), "first"),  # cost less, but went back to the first's reading
])
def test_masks_seen_from_the_side_keep_the_track_whose_silhouettes_cost_less(walk_model_path, cmu_root, tmp_path, capsys,
                                                                             monkeypatch, sums, dists, kept):
    """The depth-order pass on masks seen from the side, with a direction of travel: the clip is
    tracked again from the mirror and the track whose estimates cost less in all kept;
    summary.json and the last lines say so, and the outputs are the kept track's."""
    from types import SimpleNamespace

    from motionbase.track import depth_order as D

    travel = SimpleNamespace(heading=torch.tensor(1.6, dtype=torch.float64), sigma=torch.tensor(0.02, dtype=torch.float64),
                             speed=torch.tensor(0.9, dtype=torch.float64))
    monkeypatch.setattr(D, "clip_travel", lambda tracker, result: travel)
    monkeypatch.setattr(D, "facing_off_travel", lambda tracker, result, tv: 0.05)
    monkeypatch.setattr(D, "seen_from_the_side", lambda tracker, result, sights: True)
    tracks = []
    monkeypatch.setattr(D, "summed_costs", lambda a, b, stop=None: tracks.extend([a, b]) or sums)
    monkeypatch.setattr(D, "mirror_distances", lambda tracker, a, b, sights, stop=None: dists)
    out = tmp_path / "side"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                     "--no-shaded", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-viewer",
                     "--no-overlay", "--no-refine"])
    assert rc == 0 and len(tracks) == 2 and tracks[0] is not tracks[1]
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    do = summary["depth_order"]
    assert do["tracked_again"] and do["kept"] == kept and do["decided_by"] == ("costs" if kept == "mirrored" else None)
    # the outputs are of the track kept: its start is the mirrored one where the mirror-started track is kept
    assert any(i.get("mirrored") for i in summary["initialisations"]) == (kept == "mirrored")
    assert do["costs"] == {"first": sums[0], "mirrored": sums[1]}
    assert do["stopped_after"] is None  # (12 frames: fewer than the 25 a stop needs)
    assert do["mirror_distance_mm"] == {"to_its_mirror": pytest.approx(1000 * dists[0]),
                                        "to_itself": pytest.approx(1000 * dists[1])}
    if kept == "mirrored":
        assert "kept the track started from the depth mirror, whose silhouettes cost less in all" in printed
    elif sums[0] < sums[1]:
        assert "kept the first track, whose silhouettes cost less in all" in printed
    else:
        assert ("kept the first track: the one started from the depth mirror cost less (8.0 against 10.0) but went "
                "back to the first's reading (its estimates 30 mm from the first's, 150 mm from their mirrors)") in printed


def test_a_shaded_trial_decides_the_depth_mirror_by_its_frames(walk_model_path, cmu_root, tmp_path, capsys):
    """--shaded renders the trial's frames too: their edges weigh the particles, the depth-order pass
    scores the track against its mirror, and summary.json and the last lines say so."""
    out = tmp_path / "shaded"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                     "--shaded", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-viewer"])
    assert rc == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    do = summary["depth_order"]
    assert "depth_order" in summary["passes"] and do["frames_with_evidence"] == 12
    assert do["kept"] in ("first", "mirrored") and do["tracked_again"] == (do["mean_margin_px"] < 0)
    assert 0 <= do["frames_mirrored"] <= sum(b - a for a, b in do["mirrored_segments"])
    assert all(0 <= a < b <= 12 for a, b in do["mirrored_segments"])
    if do["tracked_again"]:  # the second track replaces the first only where it lies nearer the edges
        d = do["edge_distance_px"]
        assert set(d) == {"first", "mirrored"} and all(0 <= v <= 6.0 for v in d.values())
        assert do["kept"] == ("mirrored" if do["mirrored_mean_margin_px"] >= 0.1 and d["mirrored"] < d["first"] else "first")
    else:
        assert do["edge_distance_px"] is None and do["kept"] == "first"
    assert summary["readings"]["depth_mirror_cue"] == "edges" and "told the body from its depth mirror" in printed
    assert "nothing in the silhouettes says which" not in printed
    assert (out / summary["overlay"]).exists()
    z = np.load(out / "poses.npz")
    motion = load_amc(out / "motion.amc", load_asf(out / "skeleton.asf"))
    np.testing.assert_allclose(motion.poses.numpy(), z["poses"], atol=1e-9)  # the outputs are of the track kept
    # --no-edges: the frames are only drawn on
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                     "--shaded", "--no-edges", "--data", str(cmu_root), "--out", str(tmp_path / "plain"),
                     "--no-progress", "--no-viewer", "--no-overlay"])
    assert rc == 0
    plain = json.loads((tmp_path / "plain" / "summary.json").read_text())
    assert plain["depth_order"] is None and plain["readings"]["depth_mirror_cue"] is None
    # without the refinement the frames' depth order still runs (it is no refinement)
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                     "--shaded", "--no-refine", "--data", str(cmu_root), "--out", str(tmp_path / "norefine"),
                     "--no-progress", "--no-viewer", "--no-overlay"])
    assert rc == 0
    nr = json.loads((tmp_path / "norefine" / "summary.json").read_text())
    assert nr["depth_order"]["frames_with_evidence"] == 12 and nr["passes"] == ["filter", "depth_order"]


def test_process_seconds_counts_from_the_process_start():
    import subprocess
    import sys

    from motionbase.cli._common import process_seconds

    a = process_seconds()
    assert a > 0 and process_seconds() >= a
    code = "import time; time.sleep(0.3); from motionbase.cli._common import process_seconds; print(process_seconds())"
    child = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert 0.3 <= child < a + 30  # a fresh process: its own start, its sleep and imports included


def test_trial_walking_through_the_scene(walk_model_path, cmu_root, tmp_path):
    out = tmp_path / "walk"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "40:64", "--heading", "45",
                     "--walk-through", "--particles", "30", "--data", str(cmu_root), "--out", str(out), "--no-progress",
                     "--no-overlay"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 24 and summary["metrics"]["heading_error_deg"] < 30
    # the walker walks towards the camera's right: the body faces that way, not away (the depth mirror, 135°)
    z = np.load(out / "poses.npz")
    assert math.cos(float(z["heading"].mean())) > 0 and summary["travel_frames"] > 0
    # the root's path: measured on every frame, where the truth is, and in the exported motion
    assert z["root"].shape == (24, 3) and z["root_measured"].all() and z["root_world"].shape == (24, 3)
    m = summary["metrics"]
    assert m["root_error_m"] < 0.5 and m["path_direction_error_deg"] < 10 and m["moved_m"] > 0.5
    assert summary["camera"]["model"] == "pinhole" and summary["camera"]["source"] == "synthetic"
    assert summary["readings"]["depth_mirror_cue"] == "perspective"  # a pinhole camera's near limbs tell, weakly
    p = summary["path"]
    assert p["measured_frames"] == 24 and p["distance_m"] == pytest.approx(m["moved_m"], rel=0.3)
    assert 0.7 < p["camera_height_m"] < 1.2 and p["speed_mps"] > 0.5
    motion = load_amc(out / "motion.amc", load_asf(out / "skeleton.asf"))
    np.testing.assert_allclose(motion.poses.numpy(), z["poses"], atol=1e-9)
    tx = motion.poses[:, :3].numpy() * load_asf(out / "skeleton.asf").metres_per_unit
    np.testing.assert_allclose(tx, z["root_world"], atol=1e-5)
    assert np.linalg.norm(tx[-1, [0, 2]] - tx[0, [0, 2]]) > 0.5  # the exported walk moves through the scene


def test_a_walk_seen_from_the_front_on_masks_says_its_legs_are_not_told_apart(walk_model_path, cmu_root, tmp_path,
                                                                             capsys):
    out = tmp_path / "front"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "40:52", "--heading", "0",
                     "--walk-through", "--particles", "30", "--data", str(cmu_root), "--out", str(out), "--no-progress",
                     "--no-overlay", "--no-viewer", "--no-refine"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["legs_told"] is False
    printed = capsys.readouterr().out
    assert "seen from the front or behind on masks: which leg is forward is not told apart" in printed
    # tracked again with the legs exchanged, the track the costs and the feet favour kept
    lo = summary["legs_order"]
    assert "legs_order" in summary["passes"] and lo["kept"] in ("first", "exchanged") and lo["seconds"] > 0
    ev = lo["evidence"]
    assert (ev["exchanged"] > ev["first"]) == (lo["kept"] == "exchanged")
    assert "tracked again with the legs exchanged; kept the " in printed
    # resumed after every frame: judged again over the whole input, the same
    assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "40:52", "--heading", "0",
                       "--walk-through", "--particles", "30", "--data", str(cmu_root), "--out", str(out),
                       "--no-progress", "--no-overlay", "--no-viewer", "--no-refine", "--resume"]) == 0
    assert json.loads((out / "summary.json").read_text())["legs_told"] is False
    # the feet's heights weigh the frontal particles, unless --no-feet
    assert summary["feet_weight"] == 1.0
    plain = tmp_path / "nofeet"
    assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "40:52", "--heading", "0",
                       "--walk-through", "--particles", "30", "--data", str(cmu_root), "--out", str(plain),
                       "--no-progress", "--no-overlay", "--no-viewer", "--no-refine", "--no-feet"]) == 0
    assert json.loads((plain / "summary.json").read_text())["feet_weight"] == 0.0
    assert json.loads((plain / "summary.json").read_text())["legs_order"] is None  # (the feet weigh the exchange)
    assert not np.array_equal(np.load(out / "poses.npz")["joints"], np.load(plain / "poses.npz")["joints"])


def test_dynamics_at_the_inputs_rate(walk_model_path, cmu_root, tmp_path, capsys):
    out = tmp_path / "fast"
    rc = track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--fps", "30",
                     "--particles", "20", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-overlay"])
    captured = capsys.readouterr()
    assert rc == 0 and "Warning" not in captured.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input_fps"] == 30 and summary["dynamics_fps"] == 30 and summary["model_fps"] == 25


def test_the_camera_of_a_mask_folder(walk_model_path, real_root, tmp_path):
    from motionbase.render.camera import focal_from_fov
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "lyova_walk")[:6]
    save_mask_folder(masks, tmp_path / "masks")
    for extra, source, focal in (([], "default", focal_from_fov(180, math.radians(60))),
                                 (["--fov", "70"], "fov", focal_from_fov(180, math.radians(70))),
                                 (["--focal", "250"], "focal", 250.0)):
        out = tmp_path / source
        rc = track_main(["--model", str(walk_model_path), "--masks", str(tmp_path / "masks"), "--particles", "10",
                         "--out", str(out), "--no-progress", "--no-overlay", *extra])
        assert rc == 0
        cam = json.loads((out / "summary.json").read_text())["camera"]
        assert cam["source"] == source and cam["focal_px"] == pytest.approx(focal) and cam["image_size"] == [144, 180]
        assert cam["principal_point"] == [89.5, 71.5]


def test_weizmann_masks_end_to_end(walk_model_path, real_root, tmp_path):
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_walk")[:10]
    save_mask_folder(masks, tmp_path / "masks")
    out = tmp_path / "out"
    rc = track_main(["--model", str(walk_model_path), "--masks", str(tmp_path / "masks"), "--particles", "30",
                     "--out", str(out), "--no-progress", "--no-overlay"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 10 and summary["mean_iou"] > 0.3
    assert np.isfinite(np.load(out / "poses.npz")["joints"]).all()


@pytest.mark.parametrize(
    "args,match",
    [
        (["--masks", "/nonexistent/masks"], "does not exist"),
        (["--trial", "16_32", "--frames", "5:5"], "selects no frame"),
        (["--trial", "16_32", "--particles", "0"], "--particles must be at least 1"),
        (["--trial", "1632"], "1632"),
        (["--masks", "/tmp", "--walk-through"], "--walk-through renders a CMU trial"),
        (["--masks", "/tmp", "--shaded"], "--shaded is about a rendered CMU trial"),
        (["--masks", "/tmp", "--no-shaded"], "--no-shaded is about a rendered CMU trial"),
        (["--trial", "16_32", "--device", "nodevice"], "--device 'nodevice' is not available"),
        (["--masks", "/tmp", "--fps", "-3"], "argument --fps: must be a finite number > 0, got '-3'"),
        (["--masks", "/tmp", "--fps", "nan"], "argument --fps: must be a finite number > 0"),
        (["--masks", "/tmp", "--fps", "abc"], "argument --fps: must be a number, got 'abc'"),
        (["--masks", "/tmp", "--focal", "0"], "argument --focal: must be a finite number > 0"),
        (["--masks", "/tmp", "--fov", "200"], "argument --fov: must be a horizontal field of view below 180"),
        (["--masks", "/tmp", "--fov", "60", "--focal", "300"], "not allowed with argument"),
        (["--trial", "16_32", "--focal", "300"], "a rendered trial carries its own"),
        (["--trial", "16_32", "--bogus"], "unrecognized arguments: --bogus"),
        (["--masks", "/tmp", "--fps", "5000"], "argument --fps: must be at most 1000"),
        (["--trial", "16_32", "--heading", "nan"], "argument --heading: must be a finite number"),
        pytest.param(["--trial", "16_32", "--device", "cuda"], "--device 'cuda' is not available",
                     marks=pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")),
    ],
)
def test_user_errors_exit_nonzero_with_one_line(walk_model_path, cmu_root, tmp_path, capsys, args, match):
    rc = track_main(["--model", str(walk_model_path), "--data", str(cmu_root), "--out", str(tmp_path), "--no-progress",
                     *args])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("track.py: error: ") and match in lines[0]


def test_missing_model_and_bad_video(walk_model_path, tmp_path, capsys):
    assert track_main(["--model", str(tmp_path / "none.pt"), "--trial", "16_32"]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"\x00" * 1000)
    assert track_main(["--model", str(walk_model_path), "--video", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.avi" in err[0]


def test_demo_trains_the_model_when_missing(cmu_root, tmp_path, monkeypatch, capsys):
    """``python track.py`` with no input, from a folder outside the repository: trains runs/walking
    from the demo's config shipped in the package, then runs the demo."""
    import motionbase.cli.track as cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MOTIONBASE_DATA", str(cmu_root))
    monkeypatch.setattr(cli, "DEMO_FRAMES", "0:5")
    assert cli.main(["--particles", "20", "--no-progress", "--no-overlay"]) == 0
    captured = capsys.readouterr()
    assert f"training it from {cli.DEMO_CONFIG} first" in captured.err
    assert cli.DEMO_CONFIG.parts[-3:] == ("motionbase", "configs", "walking.yaml")
    assert (tmp_path / "runs/walking/model.pt").is_file() and (tmp_path / "runs/walking/report.md").is_file()
    summary = json.loads((tmp_path / "runs/demo/summary.json").read_text())
    assert summary["input"] == "16_32_h90" and summary["frames"] == 5 and "metrics" in summary
    # the demo's input is a video's: the shaded body's frames with its silhouettes, whose edges
    # decide the depth mirror
    assert summary["readings"]["depth_mirror_cue"] == "edges" and "depth_order" in summary["passes"]


def test_the_demo_is_shaded_unless_told_otherwise():
    """``--shaded`` defaults to on for the demo and off for ``--trial``; ``--no-shaded`` and
    ``--shaded`` override it either way."""
    import motionbase.cli.track as cli

    def shaded(argv):
        args = cli.parser().parse_args(argv)
        demo = args.masks is None and args.video is None and args.trial is None
        return cli.options_from_args(args, demo=demo).shaded

    assert shaded([]) is True and shaded(["--no-shaded"]) is False
    assert shaded(["--trial", "16_32"]) is False and shaded(["--trial", "16_32", "--shaded"]) is True
    assert shaded(["--trial", "16_32", "--no-shaded"]) is False
    assert shaded(["--masks", "/tmp"]) is False


def test_the_demos_config_is_the_repositorys():
    """The package's config is the repository's ``configs/walking.yaml`` (one file, linked), so the
    installed commands train the same demo model as ``python train.py configs/walking.yaml``."""
    from pathlib import Path

    from motionbase.cli.track import DEMO_CONFIG

    repo = Path(__file__).resolve().parents[2]
    assert DEMO_CONFIG.read_bytes() == (repo / "configs" / "walking.yaml").read_bytes()


@pytest.mark.parametrize("command", ["motionbase-track", "motionbase-train", "motionbase-batch"])
def test_installed_commands_answer_help_outside_the_repository(command, tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).parent / command
    exe = str(exe) if exe.is_file() else shutil.which(command)
    assert exe, f"{command} is not installed beside {sys.executable} (pip install -e .)"
    done = subprocess.run([exe, "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout


def test_dtype_option_loads_the_model_in_that_precision(walk_model_path):
    from motionbase.cli.track import _load_or_train_model, parser

    assert parser().parse_args([]).dtype == "float32"
    assert _load_or_train_model(walk_model_path, "cpu", False).dtype == torch.float32
    assert _load_or_train_model(walk_model_path, "cpu", False, "float64").dtype == torch.float64


def test_an_old_checkpoint_tracks_at_its_own_rate_with_a_note(walk_model_path, cmu_root, tmp_path, capsys):
    old = version_1_checkpoint(walk_model_path, tmp_path / "v1.pt")
    out = tmp_path / "out"
    rc = track_main(["--model", str(old), "--trial", "16_32", "--frames", "0:6", "--fps", "30", "--particles", "10",
                     "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-overlay"])
    err = capsys.readouterr().err
    assert rc == 0
    notes = [ln for ln in err.splitlines() if ln.startswith("track.py: note:")]
    assert len(notes) == 1 and "retrain it with train.py" in notes[0] and "Warning" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input_fps"] == 30 and summary["dynamics_fps"] == 25 and summary["travel_frames"] == 0


def test_a_command_freezes_the_heap_before_it_exits_and_a_call_from_python_does_not():
    """Run as a command (argv None) the CLI freezes the heap so the interpreter's teardown does not
    collect torch's, numba's and plotly's objects (0.9–1.6 s measured); called with arguments from
    Python (a test, a notebook) it leaves the caller's collector alone."""
    import subprocess
    import sys

    code = ("import gc; from motionbase.cli._common import run_cli; "
            "run_cli(lambda a: 0, [], 'p'); print(gc.get_freeze_count()); "
            "run_cli(lambda a: 0, None, 'p'); print(gc.get_freeze_count())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert int(out[0]) == 0 and int(out[1]) > 0


def test_offline_passes_rewrite_every_output_from_the_refined_trajectory(walk_model_path, cmu_root, tmp_path, capsys):
    """A file runs the filter and the refinement by default, --smooth adds the smoother before it,
    and every output is the last pass's trajectory; --no-refine and --online leave the filter's."""
    common = ["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:8", "--particles", "30",
              "--data", str(cmu_root), "--no-progress", "--no-overlay", "--no-viewer"]
    out = tmp_path / "refined"
    assert track_main([*common, "--out", str(out), "--smooth"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passes"] == ["filter", "readings", "smoother", "refine"]
    assert summary["readings"]["weighed_frames"] == 7 and summary["timings"]["readings_s"] >= 0
    assert summary["decode"]["frames_taking_the_other_reading"] >= 0
    assert summary["smoother"]["seconds"] > 0 and summary["smoother"]["mean_spread_mm"] > 0
    r = summary["refine"]
    assert r["loss_after"] <= r["loss_before"] and 0 < r["steps"] <= 40 and r["seconds"] > 0
    assert set(r["terms_before"]) == {"silhouette", "dynamics", "heading", "width"} and summary["timings"]["refine_s"] > 0
    z = np.load(out / "poses.npz")
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    np.testing.assert_allclose(np.array([rec["base"] for rec in records]), z["base"], atol=1e-6)
    assert z["spread"].shape == (8,) and np.isfinite(z["spread"]).all() and (z["spread"] > 0).all()
    # where the fit put the body: every frame placed, each segment's width as fitted (the default: per
    # segment group, left and right tied), the same in every record and in the summary
    S = len(records[0]["image"]) - 4
    assert z["image_scale"].shape == (8,) and z["image_shift"].shape == (8, 2) and z["body_width"].shape == (S,) and S > 1
    assert (z["body_width"] > 0).all() and not np.allclose(z["body_width"], 1.0)
    assert all(rec["image"][4:] == records[0]["image"][4:] for rec in records)
    np.testing.assert_allclose(list(r["width"].values()), z["body_width"], atol=1e-4)
    assert list(r["width"]) == list(z["body_segments"]) and len(z["body_segments"]) == S
    assert (z["image_scale"] > 0).all() and np.isfinite(z["image_shift"]).all() and np.isfinite(z["image_sight"]).all()
    skel = load_asf(out / "skeleton.asf")
    np.testing.assert_allclose(load_amc(out / "motion.amc", skel).poses.numpy(), z["poses"], atol=1e-9)
    runs = {}
    for name, extra in (("default", []), ("online", ["--online"]), ("no-refine", ["--no-refine"]),
                        ("smooth-only", ["--smooth", "--no-refine"])):
        assert track_main([*common, "--out", str(tmp_path / name), *extra]) == 0
        runs[name] = (json.loads((tmp_path / name / "summary.json").read_text()), np.load(tmp_path / name / "poses.npz"))
    assert runs["default"][0]["passes"] == ["filter", "readings", "refine"] and np.isnan(runs["default"][1]["spread"]).all()
    assert "image_scale" in runs["default"][1] and "image_scale" not in runs["online"][1]
    # a finished refined run resumed: nothing to track, the outputs rewritten with the body where the fit put it
    assert track_main([*common, "--out", str(tmp_path / "default"), "--resume"]) == 0
    again = json.loads((tmp_path / "default" / "summary.json").read_text())
    z2 = np.load(tmp_path / "default" / "poses.npz")
    for k in ("base", "image_scale", "image_shift", "image_sight", "body_width"):
        np.testing.assert_array_equal(z2[k], runs["default"][1][k])
    assert again["mean_iou"] == pytest.approx(runs["default"][0]["mean_iou"], abs=1e-12)
    # a run written before the widths were fitted per segment (one width in each record) resumes with it
    old = tmp_path / "old-widths"
    shutil.copytree(tmp_path / "default", old)
    lines = [json.loads(line) for line in (old / "frames.jsonl").read_text().splitlines()]
    for rec in lines:
        rec["image"] = rec["image"][:4] + [1.25]
    (old / "frames.jsonl").write_text("".join(json.dumps(rec) + "\n" for rec in lines))
    assert track_main([*common, "--out", str(old), "--resume"]) == 0
    z3 = np.load(old / "poses.npz")
    assert z3["body_width"].shape == () and float(z3["body_width"]) == 1.25 and "body_segments" not in z3
    old_iou = json.loads((old / "summary.json").read_text())["mean_iou"]
    assert math.isfinite(old_iou) and old_iou != pytest.approx(again["mean_iou"], abs=1e-6)  # 1.25 is what it drew
    # a placement record of the wrong length is refused with its file and line, not drawn
    for rec in lines:
        rec["image"] = rec["image"][:3]
    (old / "frames.jsonl").write_text("".join(json.dumps(rec) + "\n" for rec in lines))
    capsys.readouterr()
    assert track_main([*common, "--out", str(old), "--resume"]) != 0
    err = capsys.readouterr().err
    assert "frames.jsonl:1: a placement ('image') of scale, shift x and y, line of sight and 1 or" in err
    assert "Traceback" not in err
    assert runs["online"][0]["passes"] == runs["no-refine"][0]["passes"] == ["filter"]
    assert runs["online"][0]["refine"] is None and runs["online"][0]["smoother"] is None
    assert runs["smooth-only"][0]["passes"] == ["filter", "readings", "smoother"] and runs["smooth-only"][0]["refine"] is None
    # same seed: the filter's estimates without a pass, other ones after it, the same root path throughout
    np.testing.assert_array_equal(runs["online"][1]["base"], runs["no-refine"][1]["base"])
    assert not np.allclose(runs["online"][1]["base"], runs["default"][1]["base"])
    assert np.allclose(runs["online"][1]["root"], runs["default"][1]["root"], equal_nan=True)


def test_offline_passes_skip_an_input_without_a_tracked_frame_and_carry_blank_frames(walk_model_path, real_root, tmp_path):
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_walk")[:8].clone()
    blank = torch.zeros_like(masks)
    save_mask_folder(blank[:5], tmp_path / "blank")
    out = tmp_path / "blank-out"
    assert track_main(["--model", str(walk_model_path), "--masks", str(tmp_path / "blank"), "--particles", "10",
                       "--out", str(out), "--no-progress", "--no-overlay", "--no-viewer"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["passes"] == ["filter"] and s["blank_frames"] == 5 and s["refine"] is None
    masks[[0, 1, 5]] = False  # blank before the first silhouette and in the middle
    save_mask_folder(masks, tmp_path / "mixed")
    out = tmp_path / "mixed-out"
    assert track_main(["--model", str(walk_model_path), "--masks", str(tmp_path / "mixed"), "--particles", "20",
                       "--out", str(out), "--no-progress", "--no-overlay", "--no-viewer", "--smooth"]) == 0
    s = json.loads((out / "summary.json").read_text())
    z = np.load(out / "poses.npz")
    assert s["passes"] == ["filter", "readings", "smoother", "refine"]
    assert s["refine"]["loss_after"] <= s["refine"]["loss_before"]
    assert np.isnan(z["spread"][:2]).all() and np.isfinite(z["spread"][2:]).all() and np.isfinite(z["joints"]).all()


def test_a_bank_from_several_models_names_the_activity(walk_run_bank, real_root, tmp_path, capsys):
    from motionbase.bank import save_bank
    from motionbase.model import save_model
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_run")[:16]
    save_mask_folder(masks, tmp_path / "masks")
    paths = [save_model(m, tmp_path / f"{n}.pt") for n, m in walk_run_bank]
    out = tmp_path / "out"
    rc = track_main(["--model", str(paths[0]), "--model", str(paths[1]), "--masks", str(tmp_path / "masks"),
                     "--particles", "60", "--out", str(out), "--no-progress", "--no-viewer", "--no-refine", "--no-speed"])
    assert rc == 0
    assert "track.py: activity " in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["activities"] == ["walk-test", "run-test"] and summary["activity"] in summary["activities"]
    assert summary["activity_particles_each"] == 32 and summary["segments"][0]["start"] == 0
    assert summary["segments"][-1]["end"] == 16 and "activity_s" in summary["timings"]
    assert summary["activity_speed_evidence"] is False and summary["activity_speed_frames"] == 0  # --no-speed
    assert summary["activity_still_camera"] is False
    # a still camera's speed without the speed: one line, not a traceback
    rc = track_main(["--model", str(paths[0]), "--model", str(paths[1]), "--masks", str(tmp_path / "masks"),
                     "--no-speed", "--still-camera", "--out", str(tmp_path / "none"), "--no-progress"])
    assert rc != 0 and "error: --still-camera weighs the person's speed of travel" in capsys.readouterr().err
    # one model's proposals, shared: frame 10's went to one of the activities
    assert [f for f, _ in summary["activity_proposals"]] == [10]
    assert summary["activity_proposals"][0][1] in summary["activities"]
    A = np.load(out / "poses.npz")
    assert A["activity"].shape == (16,) and A["activity_prob"].shape == (16, 2)
    np.testing.assert_allclose(A["activity_prob"].sum(axis=1), 1.0, atol=1e-9)
    assert list(A["activity_names"]) == ["walk-test", "run-test"] and (out / "overlay.mp4").is_file()
    # daria runs: the running model is the most probable and made the estimates
    assert summary["activity"] == "run-test" and summary["activity_mean_prob"]["run-test"] > 0.5
    assert summary["activity_mean_cost"]["run-test"] < summary["activity_mean_cost"]["walk-test"]
    # a bank file tracks the same way; a resumed run with a bank, and two models of one name, are refused
    bank = save_bank(walk_run_bank, tmp_path / "bank.pt")
    rc = track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), "--particles", "40",
                     "--out", str(tmp_path / "out2"), "--no-progress", "--no-viewer", "--no-overlay", "--online"])
    out2 = tmp_path / "out2"
    first = json.loads((out2 / "summary.json").read_text())
    assert rc == 0 and first["activities"] == ["walking", "running"] and first["activity_read_back"] is False
    # a bank without usual levels: the verdict is the activity, its lead over the other is reported
    assert first["activity_verdict"] == first["activity"] and first["activity_level"] is None
    assert first["activity_lead"] > 0 and {first["activity_runner_up"], first["activity"]} == {"walking", "running"}
    # daria runs through the view: the speed of travel was weighed, at about a runner's
    assert first["activity_speed_evidence"] is True and 1.5 < first["activity_speed_mps"] < 4.0
    assert f"moving at {first['activity_speed_mps']:.2f} m/s" in capsys.readouterr().err
    assert 0 < first["activity_speed_frames"] <= 16
    A2 = np.load(out2 / "poses.npz")
    # interrupted after 10 frames and resumed: the activity is read back, not recognised again, and
    # the same model tracks on after the finished frames
    lines = (out2 / "frames.jsonl").read_text().splitlines()
    (out2 / "frames.jsonl").write_text("\n".join(lines[:10]) + "\n")
    capsys.readouterr()
    bank_args = ["--model", str(bank), "--masks", str(tmp_path / "masks"), "--particles", "40", "--out", str(out2),
                 "--no-progress", "--no-viewer", "--no-overlay", "--online"]
    assert track_main([*bank_args, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "read back from activity.json" in err and "resuming after 10 finished frames" in err
    again = json.loads((out2 / "summary.json").read_text())
    assert again["frames"] == 16 and again["resumed_after"] == 10 and again["activity_read_back"] is True
    for k in ("activity", "segments", "activity_mean_prob", "activity_mean_cost", "activity_particles_each",
              "activity_speed_evidence", "activity_speed_mps", "activity_speed_frames", "activity_proposals"):
        assert again[k] == first[k], k
    B2 = np.load(out2 / "poses.npz")
    np.testing.assert_array_equal(B2["activity"], A2["activity"])
    np.testing.assert_array_equal(B2["activity_prob"], A2["activity_prob"])
    np.testing.assert_array_equal(B2["base"][:10], A2["base"][:10])
    # a record from another bank, of another input (its length, or its masks), or broken: refused in one line
    record = json.loads((out2 / "activity.json").read_text())
    save_mask_folder(masks[:12], tmp_path / "short")
    save_mask_folder(masks.flip(-1), tmp_path / "mirrored")
    for edit, extra, match in (({"names": ["a", "b"]}, [], "the activity was read by a bank of ['a', 'b']"),
                               ({}, ["--masks", str(tmp_path / "short")], "another input (16 frames; this one has 12)"),
                               ({}, ["--masks", str(tmp_path / "mirrored")], "this one has 16, other masks"),
                               ({"mean_prob": {}}, [], "not an activity record this program wrote"),
                               ({"speed_mps": "fast"}, [], "its speed of travel is not that of a record"),
                               ({"speed_frames": 99}, [], "its speed of travel is not that of a record"),
                               ({"proposals": [[10, "boxing"]]}, [], "its proposals are not [frame, activity] pairs"),
                               ({"proposals": [[99, "walking"]]}, [], "its proposals are not [frame, activity] pairs"),
                               ({"proposals": "all"}, [], "its proposals are not [frame, activity] pairs"),
                               ({"proposals": [[True, "walking"]]}, [], "its proposals are not [frame, activity] pairs"),
                               ({"proposals": [[10]]}, [], "its proposals are not [frame, activity] pairs"),
                               ({"verdict": "boxing"}, [], "its verdict, lead, runner-up or level are not those"),
                               ({"lead": "far"}, [], "its verdict, lead, runner-up or level are not those"),
                               ({"level": float("nan")}, [], "its verdict, lead, runner-up or level are not those"),
                               ({"runner_up": "boxing"}, [], "its verdict, lead, runner-up or level are not those"),
                               (None, [], "not an activity record this program wrote")):
        (out2 / "activity.json").write_text("{" if edit is None else json.dumps({**record, **edit}))
        rc = track_main([*bank_args, "--resume", *extra])
        err = capsys.readouterr().err
        assert rc == 2 and match in err and len(err.strip().splitlines()) == 1, err
    # a record from before the speed of travel was weighed still resumes
    # (or the proposals were shared)
    (out2 / "activity.json").write_text(json.dumps({k: v for k, v in record.items()
                                                    if k not in ("speed_evidence", "speed_mps", "speed_frames",
                                                                 "proposals", "verdict", "lead", "runner_up",
                                                                 "level")}))
    assert track_main([*bank_args, "--resume"]) == 0
    old = json.loads((out2 / "summary.json").read_text())
    assert old["activity_speed_evidence"] is False and old["activity_speed_mps"] is None
    assert old["activity_speed_frames"] == 0 and old["activity_proposals"] is None
    assert old["activity"] == first["activity"] and old["activity_verdict"] == first["activity"]
    assert old["activity_lead"] is None and old["activity_level"] is None
    # one model cannot resume a bank's run; frames without a record are not a bank's to resume
    (out2 / "activity.json").write_text(json.dumps(record))
    one_args = ["--model", str(paths[1]), "--masks", str(tmp_path / "masks"), "--particles", "40", "--no-progress",
                "--no-viewer", "--no-overlay", "--online"]
    rc = track_main([*one_args, "--out", str(out2), "--resume"])
    err = capsys.readouterr().err
    assert rc == 2 and "was tracked with a bank of activities (activity.json)" in err, err
    (out2 / "activity.json").unlink()
    rc = track_main([*bank_args, "--resume"])
    err = capsys.readouterr().err
    assert rc == 2 and "holds tracked frames but no activity.json" in err, err
    # a fresh run with one model in a bank's folder drops the bank's record
    (out2 / "activity.json").write_text(json.dumps(record))
    assert track_main([*one_args, "--out", str(out2)]) == 0 and not (out2 / "activity.json").exists()
    for args, match in ((["--model", str(paths[0]), "--model", str(paths[0])], "two models named 'walk-test'"),):
        rc = track_main([*args, "--masks", str(tmp_path / "masks"), "--out", str(tmp_path / "o3"), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and match in err and len(err.strip().splitlines()) == 1, err


def test_a_bank_with_usual_levels_says_when_none_of_its_activities_fits(walk_run_bank, real_root, tmp_path, capsys):
    """Levels no lead reaches (5: the named activity's evidence would have to beat the other's by five
    times its own): the verdict is unknown, the closest activity still named and tracked; levels of 0
    name it as before."""
    from motionbase.bank import save_bank, with_levels
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    save_mask_folder(load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_run")[:12], tmp_path / "m")
    runs = {}
    for name, level in (("high", 5.0), ("zero", 0.0)):
        bank = save_bank(with_levels(walk_run_bank, {"walking": level, "running": level}), tmp_path / f"{name}.pt")
        rc = track_main(["--model", str(bank), "--masks", str(tmp_path / "m"), "--particles", "40", "--out",
                         str(tmp_path / name), "--no-progress", "--no-viewer", "--no-overlay", "--no-refine", "--online"])
        assert rc == 0
        runs[name] = (json.loads((tmp_path / name / "summary.json").read_text()), capsys.readouterr().err)
    (high, err), (zero, err0) = runs["high"], runs["zero"]
    assert high["activity_verdict"] == "unknown" and high["activity_level"] == 5.0
    assert high["activity"] == zero["activity"] == zero["activity_verdict"]  # the closest, named either way
    assert 0 <= high["activity_lead"] < 5 and high["activity_lead"] == zero["activity_lead"]
    assert (f"track.py: activity unknown: none of the bank's fits (the closest, {high['activity']}, leads "
            f"{high['activity_runner_up']} by {high['activity_lead']:.3f} of its evidence, below its usual 5.000); "
            f"tracking with {high['activity']}'s model") in err
    assert "activity unknown" not in err0 and f"track.py: activity {zero['activity']} (mean probability" in err0
    np.testing.assert_array_equal(np.load(tmp_path / "high" / "poses.npz")["base"],
                                  np.load(tmp_path / "zero" / "poses.npz")["base"])  # the levels change no pose


def test_a_bank_of_one_names_its_activity_and_tracks_bit_for_bit_as_its_model(walk_model, walk_model_path, real_root,
                                                                               tmp_path, capsys):
    from motionbase.bank import MotionBank, save_bank
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_walk")[:8]
    save_mask_folder(masks, tmp_path / "masks")
    common = ["--masks", str(tmp_path / "masks"), "--particles", "20", "--no-progress", "--no-viewer", "--no-overlay",
              "--online"]
    bank = save_bank(MotionBank({"walking": walk_model}), tmp_path / "one.pt")
    for name, model in (("bank", bank), ("model", walk_model_path)):
        assert track_main(["--model", str(model), *common, "--out", str(tmp_path / name)]) == 0
    assert "track.py: activity walking (mean probability 1.00; 1 segment(s))" in capsys.readouterr().err
    s = json.loads((tmp_path / "bank" / "summary.json").read_text())
    assert s["activity"] == "walking" and s["activities"] == ["walking"]
    assert s["segments"] == [{"start": 0, "end": 8, "activity": "walking", "seconds": 0.32}]
    assert s["activity_mean_prob"] == {"walking": 1.0} and s["activity_mean_cost"] == {"walking": None}
    A, B = np.load(tmp_path / "bank" / "poses.npz"), np.load(tmp_path / "model" / "poses.npz")
    assert list(A["activity"]) == ["walking"] * 8 and A["activity_prob"].shape == (8, 1)
    np.testing.assert_array_equal(A["activity_prob"], 1.0)
    np.testing.assert_array_equal(A["activity_prob_online"], 1.0)
    np.testing.assert_array_equal(A["base"], B["base"])  # tracked once, as the model alone
    np.testing.assert_array_equal(A["heading"], B["heading"])
    assert "activity" not in B and "activity" not in json.loads((tmp_path / "model" / "summary.json").read_text())
    # a run of the model alone (as a bank of one ran before it named its activity) resumes with the bank
    lines = (tmp_path / "model" / "frames.jsonl").read_text().splitlines()
    (tmp_path / "model" / "frames.jsonl").write_text("\n".join(lines[:5]) + "\n")
    assert track_main(["--model", str(bank), *common, "--out", str(tmp_path / "model"), "--resume"]) == 0
    assert "resuming after 5 finished frames" in capsys.readouterr().err
    assert json.loads((tmp_path / "model" / "summary.json").read_text())["activity"] == "walking"
    # and a bank of one's run resumes with its model alone (the same model: its frames are checked)
    lines = (tmp_path / "bank" / "frames.jsonl").read_text().splitlines()
    (tmp_path / "bank" / "frames.jsonl").write_text("\n".join(lines[:5]) + "\n")
    assert track_main(["--model", str(walk_model_path), *common, "--out", str(tmp_path / "bank"), "--resume"]) == 0
    assert "resuming after 5 finished frames" in capsys.readouterr().err
    np.testing.assert_array_equal(np.load(tmp_path / "bank" / "poses.npz")["base"][:5], A["base"][:5])
    # the bank's options with one model: said to do nothing, and the run goes on
    for model, what in ((walk_model_path, "one model"), (bank, "a bank of one activity")):
        assert track_main(["--model", str(model), *common, "--out", str(tmp_path / "o"), "--interact",
                           "--switch-rate", "1"]) == 0
        err = capsys.readouterr().err
        assert f"note: --switch-rate, --interact are for a bank of several activities; with {what} they do nothing" in err
    # one NAME=PATH alone: a bank of one named activity; a file whose name holds '=' is a path
    assert track_main(["--model", f"stroll={walk_model_path}", *common, "--out", str(tmp_path / "named")]) == 0
    assert json.loads((tmp_path / "named" / "summary.json").read_text())["activity"] == "stroll"
    odd = tmp_path / "a=b.pt"
    shutil.copy(walk_model_path, odd)
    assert track_main(["--model", str(odd), *common, "--out", str(tmp_path / "odd")]) == 0
    assert "activity" not in json.loads((tmp_path / "odd" / "summary.json").read_text())


def test_bank_options_names_an_input_without_a_person_and_unretimed_activities(walk_model_path, walk_run_bank,
                                                                              real_root, cmu_root, tmp_path, capsys):
    from motionbase.bank import save_bank
    from motionbase.cli.track import BANK_SWITCH_RATE, parser
    from motionbase.track.bank_tracker import BankSettings
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    assert BANK_SWITCH_RATE == BankSettings().switch_rate and parser().parse_args([]).switch_rate == BANK_SWITCH_RATE
    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_run")[:12]
    save_mask_folder(masks, tmp_path / "masks")
    common = ["--particles", "40", "--no-progress", "--no-viewer", "--no-overlay", "--online"]
    bank = save_bank(walk_run_bank, tmp_path / "bank.pt")
    # the chain's switch rate and the interacting step from the command line, written with the activity
    out = tmp_path / "interact"
    assert track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, "--out", str(out),
                       "--switch-rate", "2", "--interact"]) == 0
    capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert s["activity_switch_rate"] == 2.0 and s["activity_interact"] is True and s["activity_moved"] > 0
    A = np.load(out / "poses.npz")
    assert A["activity_prob_online"].shape == (12, 2)
    np.testing.assert_allclose(A["activity_prob_online"].sum(axis=1), 1.0, atol=1e-9)
    record = json.loads((out / "activity.json").read_text())
    np.testing.assert_array_equal(np.asarray(record["activity_prob_online"]), A["activity_prob_online"])
    assert record["switch_rate"] == 2.0 and record["interact"] is True
    for bad in (["--switch-rate", "-1"], ["--switch-rate", "often"], ["--switch-rate", "inf"]):
        rc = track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, *bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "--switch-rate" in err[0], err
    # a record's switch rate, interaction and online probabilities are checked when read back
    lines = (out / "frames.jsonl").read_text().splitlines()
    (out / "frames.jsonl").write_text("\n".join(lines[:6]) + "\n")
    for edit in ({"switch_rate": -1}, {"switch_rate": True}, {"interact": "yes"}, {"moved": -3},
                 {"activity_prob_online": [[1.0]]}, {"recognised": "no"}, {"recognised": False},
                 {"activity": ["boxing"] * 12}, {"activity": [""] * 12},
                 {"segments": [{"start": 0, "end": 12, "activity": "boxing", "seconds": 0.48}]}):
        (out / "activity.json").write_text(json.dumps({**record, **edit}))
        rc = track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, "--out", str(out),
                         "--resume"])
        err = capsys.readouterr().err
        assert rc == 2 and "not an activity record this program wrote" in err and len(err.strip().splitlines()) == 1
    # a reading of several segments lists them on the activity's line
    two = [{"start": 0, "end": 6, "activity": "running", "seconds": 0.24},
           {"start": 6, "end": 12, "activity": "walking", "seconds": 0.24}]
    (out / "activity.json").write_text(json.dumps({**record, "segments": two}))
    assert track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, "--out", str(out),
                       "--resume"]) == 0
    assert "2 segment(s): running 0–6, walking 6–12" in capsys.readouterr().err
    np.testing.assert_array_equal(np.load(out / "poses.npz")["activity_prob_online"],
                                  np.asarray(record["activity_prob_online"]))  # read back, written again
    many = [{"start": t, "end": t + 1, "activity": "running", "seconds": 0.04} for t in range(7)]
    (out / "activity.json").write_text(json.dumps({**record, "segments": many}))
    assert track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, "--out", str(out),
                       "--resume"]) == 0
    err = capsys.readouterr().err
    assert "7 segment(s)" in err and "running 0–1" not in err
    # a switch rate at which the chain would rather change activity every frame: refused in one line
    rc = track_main(["--model", str(bank), "--masks", str(tmp_path / "masks"), *common, "--switch-rate", "18"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "switch_rate 18 per second is above 17.3" in err[0], err
    # no frame shows the person: no activity is named (not the bank's first by default), no segment
    save_mask_folder(torch.zeros_like(masks[:6]), tmp_path / "blank")
    out = tmp_path / "blank-out"
    drawn = [a for a in common if a != "--no-overlay"]
    assert track_main(["--model", str(bank), "--masks", str(tmp_path / "blank"), *drawn, "--out", str(out)]) == 0
    assert (out / "overlay.mp4").is_file() or any(out.glob("overlay*"))
    assert "no activity: no frame showed the person" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["activity"] is None and s["segments"] == [] and s["activities"] == ["walking", "running"]
    assert list(np.load(out / "poses.npz")["activity"]) == [""] * 6
    # several models: named on the command line, else two of one config's name are refused with the way out
    rc = track_main(["--model", str(walk_model_path), "--model", str(walk_model_path), "--masks",
                     str(tmp_path / "masks"), *common, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "two models named 'walk-test'" in err and "--model NAME=PATH" in err
    rc = track_main(["--model", f"kept={bank}", "--masks", str(tmp_path / "masks"), *common, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "a name is for one model" in err and "['walking', 'running']" in err
    # an old model that cannot refit its dynamics for the input's rate: said of it while the bank weighs it
    version_1_checkpoint(walk_model_path, tmp_path / "v1.pt")
    out = tmp_path / "named"
    rc = track_main(["--model", f"old={tmp_path / 'v1.pt'}", "--model", f"new={walk_model_path}", "--trial", "16_32",
                     "--frames", "0:6", "--fps", "30", "--data", str(cmu_root), *common, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    notes = [ln for ln in err.splitlines() if ln.startswith("track.py: note:")]
    assert len(notes) == 1 and "activity 'old'" in notes[0] and "weighed, and tracks if chosen, with its 25 fps" in notes[0]
    assert json.loads((out / "summary.json").read_text())["activities"] == ["old", "new"]


def test_several_inputs_with_a_bank_each_get_their_own_activity_and_a_model_is_named_by_its_folder(
        walk_model, run_model, real_root, tmp_path, capsys):
    import copy

    from motionbase.model import save_model
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    for name in ("daria_walk", "daria_run"):
        save_mask_folder(load_weizmann_masks(real_root / "weizmann/original_masks.mat", name)[:14], tmp_path / name)
    unnamed = copy.deepcopy(walk_model)
    unnamed.config = {**unnamed.config, "name": "walk test"}  # not an activity name: the folder names it
    paths = [save_model(unnamed, tmp_path / "strider" / "model.pt"), save_model(run_model, tmp_path / "run.pt")]
    out = tmp_path / "out"
    assert track_main(["--model", str(paths[0]), "--model", str(paths[1]), "--masks", str(tmp_path / "daria_walk"),
                       str(tmp_path / "daria_run"), "--particles", "60", "--out", str(out), "--no-progress",
                       "--no-viewer", "--no-overlay", "--online", "--no-speed"]) == 0
    err = capsys.readouterr().err
    assert "daria_walk: activity strider" in err and "daria_run: activity run-test" in err, err
    for name, activity in (("daria_walk", "strider"), ("daria_run", "run-test")):
        s = json.loads((out / name / "summary.json").read_text())
        assert s["activities"] == ["strider", "run-test"] and s["activity"] == activity
        assert json.loads((out / name / "activity.json").read_text())["main"] == activity


def test_an_ambiguous_clip_is_said_so(walk_model_path, cmu_root, tmp_path, capsys, monkeypatch):
    import motionbase.run as run

    monkeypatch.setattr(run, "AMBIGUOUS_SHARE", 0.0)  # every clip counts as ambiguous
    out = tmp_path / "trial"
    assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:5", "--particles", "20",
                       "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-refine", "--no-overlay",
                       "--no-viewer"]) == 0
    printed = capsys.readouterr().out
    assert "the silhouette has two readings on" in printed and "alt_joints" in printed
    assert json.loads((out / "summary.json").read_text())["readings"]["ambiguous"] is True


def test_readings_summary_by_hand():
    from motionbase.run import _readings_summary

    A = {"ambiguous": np.array([False, True, True, False, True]),
         "reading_evidence": np.array([np.nan, 0.1, 0.2, 3.0, 0.5]),
         "reading_prob": np.array([np.nan, 0.9, 0.6, 1.0, 0.7])}
    rd = _readings_summary(A, perspective=True)
    assert rd == {"weighed_frames": 4, "ambiguous_frames": [1, 2, 4], "ambiguous_share": 0.75, "ambiguous": True,
                  "mean_prob": pytest.approx(0.8), "depth_mirror_cue": "perspective"}
    assert _readings_summary(A, perspective=False)["depth_mirror_cue"] is None
    assert _readings_summary({}, perspective=True) is None


def test_a_run_of_mirrored_frames_reaches_the_outputs(walk_model_path, walk_model, cmu_root, tmp_path, monkeypatch):
    """Where the depth-order pass mirrors a run of frames, poses.npz, frames.jsonl and summary.json
    carry it, with --no-refine and with --smooth (whose particles are the filter's: the run is
    mirrored again after smoothing). The pass is made to take frames 3-7 of the same track."""
    from dataclasses import replace as dc_replace

    from motionbase.track import depth_order as D

    real = D.choose_depth_order

    def forced(tracker, result, masks, frames, again, branch=None):  # (the frames replaced, not tracked again)
        choice = real(tracker, result, masks, frames, again)
        take = torch.zeros(result.n_frames, dtype=torch.bool)
        take[3:8] = True
        sights = tracker.sights_of(tracker.observations_of(choice.result, masks), choice.result.camera)
        return dc_replace(choice, result=tracker.mirror_frames(choice.result, take, sights), segments=((3, 8),),
                          frames_mirrored=5)

    def run(out, *extra):
        assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                           "--shaded", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-viewer",
                           "--no-overlay", "--no-refine", *extra]) == 0
        return np.load(out / "poses.npz"), json.loads((out / "summary.json").read_text())

    for extra in ((), ("--smooth",)):
        plain, _ = run(tmp_path / ("plain" + "".join(extra)), *extra)
        with monkeypatch.context() as mp:
            mp.setattr(D, "choose_depth_order", forced)
            z, summary = run(tmp_path / ("forced" + "".join(extra)), *extra)
        assert summary["depth_order"]["mirrored_segments"] == [[3, 8]]
        assert summary["depth_order"]["frames_mirrored"] == 5
        keep = np.r_[0:3, 8:12]
        np.testing.assert_array_equal(z["base"][keep], plain["base"][keep])
        want = walk_model.base_mirror()(torch.as_tensor(plain["base"][3:8]).to(walk_model.dtype)).double().numpy()
        np.testing.assert_allclose(z["base"][3:8], want, atol=1e-5)
        assert np.isnan(z["alt_base"][3:8]).all() and np.isnan(z["reading_prob"][3:8]).all()
        records = [json.loads(ln) for ln in (tmp_path / ("forced" + "".join(extra)) / "frames.jsonl").read_text()
                   .splitlines()]
        assert all("alt_base" not in records[t] for t in range(3, 8))


def test_a_branch_re_track_reaches_the_outputs(walk_model_path, cmu_root, tmp_path, monkeypatch, capsys):
    """Where the depth-order pass keeps a track turned to its depth mirror at a frame, poses.npz,
    frames.jsonl and summary.json are that track's, and the last line says where it was turned. The
    pass is made to keep the track turned at frame 5 (the branch re-track the pass itself runs)."""
    from dataclasses import replace as dc_replace

    from motionbase.track import depth_order as D

    real = D.choose_depth_order
    seen = {}

    def forced(tracker, result, masks, frames, again, branch=None):
        choice = real(tracker, result, masks, frames, again)
        turned, records = branch(False, (5,))
        seen["turned"] = turned
        return dc_replace(choice, result=turned, records=records, segments=(), frames_mirrored=0,
                          branch_runs=((5, 12),), turned_at=(5,), branch_tracks=1)

    def run(out):
        assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:12", "--particles", "30",
                           "--shaded", "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-viewer",
                           "--no-overlay", "--no-refine"]) == 0
        return np.load(out / "poses.npz"), json.loads((out / "summary.json").read_text())

    plain, _ = run(tmp_path / "plain")
    capsys.readouterr()
    with monkeypatch.context() as mp:
        mp.setattr(D, "choose_depth_order", forced)
        z, summary = run(tmp_path / "turned")
    printed = capsys.readouterr().out
    do = summary["depth_order"]
    assert do["turned_at"] == [5] and do["branch_runs"] == [[5, 12]] and do["branch_tracks"] == 1
    assert do["mirrored_segments"] == [] and do["frames_mirrored"] == 0
    np.testing.assert_array_equal(z["base"][:5], plain["base"][:5])  # the same draws up to the turn
    assert not np.allclose(z["base"][5:], plain["base"][5:])
    records = [json.loads(ln) for ln in (tmp_path / "turned" / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 12
    np.testing.assert_allclose(np.array([r["base"] for r in records]), seen["turned"].base.double().numpy(), atol=1e-6)
    assert "tracked again from the depth mirror at frame 5, where it had changed branch" in printed
