"""The run layer (motionbase.run): typed options, reading inputs, tracking them as track.py does."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from motionbase.errors import ConfigError
from motionbase.run import RunOptions, load_model_or_bank, read_input, track_inputs


@pytest.mark.parametrize("changes,match", [
    ({"particles": 0}, "particles must be an int >= 1"),
    ({"particles": 2.5}, "particles must be an int >= 1"),
    ({"seed": "0"}, "seed must be an int"),
    ({"dtype": "float16"}, "dtype must be 'float32' or 'float64'"),
    ({"background": "mean"}, "background must be one of"),
    ({"focal": 500.0, "fov": 60.0}, "not both"),
    ({"fps": 0.0}, "fps must be a finite number > 0"),
    ({"fov": float("nan")}, "fov must be a finite number > 0"),
    ({"switch_rate": -1.0}, "switch_rate must be a finite number >= 0"),
    ({"heading_deg": float("inf")}, "heading_deg must be a finite number"),
])
def test_options_refuse_what_cannot_run(changes, match):
    with pytest.raises(ConfigError, match=match):
        RunOptions(**changes)


def test_options_of_the_command_line():
    from motionbase.cli.track import options_from_args, parser

    args = parser().parse_args(["--particles", "50", "--no-overlay", "--no-refine", "--no-speed", "--fov", "65",
                                "--switch-rate", "0.5", "--seed", "3", "--dtype", "float64"])
    o = options_from_args(args)
    assert (o.particles, o.overlay, o.viewer, o.refine, o.speed, o.fov, o.switch_rate, o.seed, o.dtype) == \
        (50, False, True, False, False, 65.0, 0.5, 3, "float64")
    assert options_from_args(parser().parse_args([]), demo=True).frames == "0:75"  # the demo's range
    assert options_from_args(parser().parse_args([])).frames is None
    assert RunOptions() == options_from_args(parser().parse_args([]))  # the defaults agree


def test_read_input_refuses_an_unknown_kind_and_load_needs_a_model(walk_model, tmp_path):
    with pytest.raises(ConfigError, match="input kind must be one of"):
        read_input(RunOptions(), "images", tmp_path, walk_model)
    with pytest.raises(ConfigError, match="no model given"):
        load_model_or_bank([])


def test_the_library_run_is_the_command_line_run(walk_model_path, real_root, tmp_path, capsys):
    """track_inputs from Python writes what track.py writes for the same options, bit for bit."""
    from motionbase.cli.track import main as track_main
    from motionbase.vision import load_weizmann_masks, save_mask_folder

    save_mask_folder(load_weizmann_masks(real_root / "weizmann/original_masks.mat", "ido_walk")[:8], tmp_path / "ido")
    assert track_main(["--model", str(walk_model_path), "--masks", str(tmp_path / "ido"), "--particles", "30",
                       "--out", str(tmp_path / "cli"), "--no-progress", "--no-overlay", "--no-viewer"]) == 0
    options = RunOptions(particles=30, overlay=False, viewer=False)
    model = load_model_or_bank(walk_model_path)
    inp = read_input(options, "masks", tmp_path / "ido", model, out=tmp_path / "lib")
    assert (inp.label, inp.fps, tuple(inp.masks.shape)) == ("ido", 25.0, (8, 144, 180))
    inp.out.mkdir()
    track_inputs(options, model, [inp])
    a, b = np.load(tmp_path / "cli/poses.npz"), np.load(tmp_path / "lib/poses.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k
    sa, sb = (json.loads(Path(p).read_text()) for p in (tmp_path / "cli/summary.json", tmp_path / "lib/summary.json"))
    assert {k for k in sa} == {k for k in sb} and sa["mean_iou"] == sb["mean_iou"] and sa["refine"]["loss_after"] == \
        sb["refine"]["loss_after"]
    assert "start_s" not in sb["timings"] and "start_s" in sa["timings"]  # the command's own stages
