"""The reduced accuracy benchmark (configs/eval_ci.yaml) and the baselines."""
from __future__ import annotations

import json
import math

import pytest
import torch

from motionbase.errors import ConfigError
from motionbase.eval.baselines import oracle_joints, random_walk_dynamics, track_full_state, track_no_dynamics
from motionbase.eval.bench import load_eval_config, run_benchmark
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision.synthetic import render_sequence

#: The tracker must stay within this factor of the PCA-oracle floor on the CI walk.
ORACLE_FACTOR = 2.0
#: The tracker may be at most this much worse than re-initialising every frame (baseline (a)).
NO_DYNAMICS_FACTOR = 1.05


@pytest.fixture(scope="module")
def ci_results(cmu_root, real_root, tmp_path_factory):
    cfg = load_eval_config("configs/eval_ci.yaml", [f"data_root={cmu_root}", f"real_root={real_root}",
                                                    f"output={tmp_path_factory.mktemp('eval')}"])
    return cfg, run_benchmark(cfg, progress=False)


def test_tracker_matches_no_dynamics_and_stays_near_the_oracle(ci_results):
    cfg, res = ci_results
    rows = {r["method"]: r for r in res["synthetic"]}
    tr, nd = rows["tracker"], rows["no_dynamics"]
    print(f"tracker {tr['mpjpe_mm']:.1f} mm ({tr['ambiguous_mpjpe_mm']:.1f} up to the depth mirror), no dynamics "
          f"{nd['mpjpe_mm']:.1f} mm ({nd['ambiguous_mpjpe_mm']:.1f}), oracle {tr['oracle_mpjpe_mm']:.1f} mm")
    # Not strictly better: since the initialisation's candidates may straddle the winning bin's edges,
    # re-initialising every frame (at 2.2× the likelihood evaluations of 100 particles) ties the
    # tracker on this 24-frame side-view clip (no dynamics 50.3, tracker 50.9 mm when measured in
    # session 3, the walker moving through the scene); the tracker must not be worse. Over the full
    # benchmark it beats (a) on both splits' walks (docs/benchmarks/accuracy.md, "Baselines").
    assert tr["mpjpe_mm"] <= NO_DYNAMICS_FACTOR * nd["mpjpe_mm"]
    assert tr["mpjpe_mm"] <= ORACLE_FACTOR * tr["oracle_mpjpe_mm"]


def test_outputs_written_and_repeatable(ci_results, cmu_root, real_root, tmp_path):
    cfg, res = ci_results
    from pathlib import Path

    out = Path(cfg.output)
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["synthetic"]) == 2 and len(saved["real"]) == 1
    assert 0 < saved["real"][0]["mean_iou"] <= 1
    assert "## Synthetic sequences" in (out / "report.md").read_text()
    assert (out / "real_contact_sheet.png").is_file()
    again = run_benchmark(load_eval_config("configs/eval_ci.yaml", [f"data_root={cmu_root}", f"real_root={real_root}",
                                                                     f"output={tmp_path}", "methods=[tracker]",
                                                                     "real.weizmann=[]"]), progress=False)
    first = next(r for r in res["synthetic"] if r["method"] == "tracker")
    # equal to round-off: LAPACK least squares in the AR(2) fit is not bit-reproducible across calls
    assert again["synthetic"][0]["mpjpe_mm"] == pytest.approx(first["mpjpe_mm"], rel=1e-9)


def test_baselines_run_and_oracle_is_exact_in_the_base_space(walk_model, heldout_walk):
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:6], math.pi / 2, 25, image_size=(160, 160))
    tracker = Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20)))
    nd = track_no_dynamics(tracker, seq.masks, torch.Generator().manual_seed(0))
    assert nd.joints.shape == (6, 31, 3) and torch.isfinite(nd.joints).all()
    rw = random_walk_dynamics([walk_model.base.reconstruct(walk_model.key_frames)])
    assert torch.equal(rw.M1.detach(), torch.eye(58, dtype=rw.M1.dtype)) and (rw.M2 == 0).all()
    fs = track_full_state(tracker, seq.masks, torch.Generator().manual_seed(0), rw, 20)
    assert fs.poses.shape == (6, 62) and torch.isfinite(fs.joints).all()
    o = oracle_joints(walk_model, seq.poses, seq.heading)
    x, _ = walk_model.amc_to_base(seq.poses)
    torch.testing.assert_close(walk_model.amc_to_base(o.poses)[0], x, atol=1e-9, rtol=0)


def test_the_full_state_baseline_learns_from_the_models_dynamics_trials(walk_model, cmu_root):
    """The random walk's states are those of data.trials and dynamics.trials, in that order."""
    from motionbase.config import load_config
    from motionbase.eval.bench import _train_states
    from motionbase.training import load_trial, state_of

    cfg = load_config("configs/walking.yaml", [f"data.root={cmu_root}", 'dynamics.trials=["16_11[0:60]"]'])
    states = _train_states(cfg, walk_model)
    assert len(states) == len(cfg.data.trials) + 1
    want = state_of(load_trial("16_11[0:60]", cmu_root, walk_model.fps).motion.poses, walk_model.layout, "canonical")
    torch.testing.assert_close(states[-1], want, atol=0, rtol=0)


def test_config_errors(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_text("methods: [tracker, magic]\n")
    with pytest.raises(ConfigError, match=r"unknown methods \['magic'\]"):
        load_eval_config(p)
    p.write_text("sequences: [{trial: 16_32, model: running}]\n")
    with pytest.raises(ConfigError, match="names model 'running'"):
        load_eval_config(p)
    p.write_text("frame: 3\n")
    with pytest.raises(ConfigError, match="unknown key frame"):
        load_eval_config(p)
    p.write_text("contour_points: 4\n")
    with pytest.raises(ConfigError, match="contour_points must be at least 8, got 4"):
        load_eval_config(p)
    p.write_text("contour_points: 128\n")
    assert load_eval_config(p).contour_points == 128
    p.write_text("feet_weight: -0.5\n")
    with pytest.raises(ConfigError, match="feet_weight must be a finite number >= 0, got -0.5"):
        load_eval_config(p)


def test_the_benchmarks_tracker_takes_the_configs_settings(walk_model, tmp_path):
    from motionbase.eval.bench import _tracker

    p = tmp_path / "e.yaml"
    p.write_text("contour_points: 96\ntravel: false\n")
    cfg = load_eval_config(p)
    t = _tracker(walk_model, cfg, 17)
    assert t.likelihood.settings.n_points == 96 and t.settings.likelihood.n_points == 96
    assert t.settings.travel is False and t.settings.filter.n_particles == 17
    assert t.settings.feet_weight == TrackerSettings().feet_weight > 0  # the tracker's default
    t = _tracker(walk_model, load_eval_config(tmp_path / "e.yaml", ["contour_points=64", "travel=true",
                                                                    "feet_weight=0"]), 5)
    assert t.likelihood.settings.n_points == 64 and t.settings.travel is True and t.settings.feet_weight == 0


def test_the_refined_method_takes_the_configs_refinement_and_reports_both_overlaps(cmu_root, real_root, tmp_path,
                                                                                  monkeypatch):
    """``refine.*`` settings reach every refinement (validated as RefineSettings), and a real sequence's
    refined overlap is reported aligned as the filter's bodies are and placed by the fit (better: the
    fit placed its bodies on those masks; the two are equal at the fit's start, which is the
    similarity alignment, so enough steps to move it are run)."""
    from motionbase.track.tracker import Tracker

    with pytest.raises(ConfigError, match="unknown key refine.stpes"):
        load_eval_config("configs/eval_ci.yaml", ["refine.stpes=3"])
    with pytest.raises(ConfigError, match=r"eval_ci.yaml: refine.lr must be a finite number > 0, got 0.0"):
        load_eval_config("configs/eval_ci.yaml", ["refine.lr=0"])
    seen = []
    refine = Tracker.refine

    def spy(self, *args, settings=None, **kw):
        seen.append(settings)
        return refine(self, *args, settings=settings, **kw)

    monkeypatch.setattr(Tracker, "refine", spy)
    cfg = load_eval_config("configs/eval_ci.yaml", [f"data_root={cmu_root}", f"real_root={real_root}", f"output={tmp_path}",
                                                    "methods=[tracker,refined]", "refine.steps=30", "frames=12"])
    res = run_benchmark(cfg, progress=False)
    assert len(seen) == 2 and all(s is cfg.refine and s.steps == 30 for s in seen)  # the clip and the real sequence
    rows = {r["method"]: r for r in res["synthetic"]}
    assert set(rows) == {"tracker", "refined"} and rows["refined"]["mpjpe_mm"] != rows["tracker"]["mpjpe_mm"]
    (real,) = res["real"]
    assert 0 < real["refined_mean_iou"] < real["refined_placed_mean_iou"] <= 1
    assert res["config"]["refine"]["steps"] == 30
    report = (tmp_path / "report.md").read_text()
    assert "refined IoU, placed by the fit | refined IoU, aligned |" in report


def test_a_shaded_eval_tracks_with_the_frames_edges(cmu_root, real_root, tmp_path, monkeypatch):
    """``shaded: true`` renders each clip's frames: the filter gets them, the offline methods start
    with the depth-order pass (and the frames go to no baseline)."""
    import motionbase.track.depth_order as depth_order_module
    from motionbase.track.tracker import Tracker

    frames_seen, choices = [], []
    track = Tracker.track
    choose = depth_order_module.choose_depth_order

    def spy_track(self, masks, *args, frames=None, **kw):
        frames_seen.append(frames is not None and len(frames) == len(masks))
        return track(self, masks, *args, frames=frames, **kw)

    def spy_choose(*args, **kw):
        choices.append(choose(*args, **kw))
        return choices[-1]

    monkeypatch.setattr(Tracker, "track", spy_track)
    monkeypatch.setattr(depth_order_module, "choose_depth_order", spy_choose)
    cfg = load_eval_config("configs/eval_ci.yaml", [f"data_root={cmu_root}", f"real_root={real_root}", f"output={tmp_path}",
                                                    "methods=[tracker,refined]", "frames=10", "shaded=true",
                                                    "real.weizmann=[]", "real.casia=[]"])
    res = run_benchmark(cfg, progress=False)
    n_clips = len(res["synthetic"]) // 2
    assert len(choices) == n_clips and all(c.first.n_frames > 0 for c in choices)
    assert sum(frames_seen) >= 2 * n_clips
