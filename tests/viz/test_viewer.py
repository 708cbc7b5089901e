"""The interactive viewer: a self-contained page, rendered by a real browser (headless Chromium), offline."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from motionbase.errors import ShapeError
from motionbase.viz.viewer import SKELETON_COLOUR, viewer_html, write_viewer

#: Chromium flags of a browser with no network: every host unresolvable, every proxy request refused.
OFFLINE = ["--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", "--proxy-server=127.0.0.1:9", "--host-resolver-rules=MAP * ~NOTFOUND",
           "--window-size=1000,850", "--virtual-time-budget=8000", "--enable-logging=stderr", "--v=0"]


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        msg = "headless Chromium is not installed (Debian: apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return exe


def _screenshot(page: Path, frame: int, out: Path, profile: Path) -> tuple[np.ndarray, str]:
    import cv2

    proc = subprocess.run([_chromium(), *OFFLINE, f"--user-data-dir={profile}", f"--screenshot={out}",
                           f"{page.as_uri()}#frame={frame}"], capture_output=True, text=True, timeout=180)
    assert out.is_file(), proc.stderr[-2000:]
    return cv2.imread(str(out))[..., ::-1], proc.stderr  # RGB


@pytest.fixture(scope="module")
def page(walk_model, heldout_walk, tmp_path_factory):
    poses = heldout_walk.motion.poses[40:52].clone()
    poses[:, 2] += torch.linspace(0, 40, 12, dtype=poses.dtype)  # walk along +Z (ASF units)
    joints = walk_model.skeleton(poses)
    cost = torch.linspace(3, 6, 12, dtype=torch.float64)
    path = tmp_path_factory.mktemp("viewer") / "viewer.html"
    write_viewer(path, joints, list(walk_model.skeleton.parents), 25.0, cost=cost, title="a test walk")
    return path


def test_the_page_is_one_self_contained_file(page):
    html = page.read_text()
    assert "a test walk" in html
    assert not re.search(r"<script[^>]+src=[\"']?https?:", html)  # no script from a network
    assert "plotly.js v" in html or "Plotly" in html  # plotly's JavaScript is inside
    frames = re.findall(r'"name":\s*"(\d+)"', html)
    assert {str(t) for t in range(12)} <= set(frames)
    assert '"label":"play"' in html.replace(" ", "") and '"label":"pause"' in html.replace(" ", "")
    assert 1_000_000 < page.stat().st_size < 20_000_000


def test_the_browser_renders_it_offline_and_the_slider_moves_the_skeleton(page, tmp_path):
    first, log0 = _screenshot(page, 0, tmp_path / "a.png", tmp_path / "p0")
    later, log1 = _screenshot(page, 11, tmp_path / "b.png", tmp_path / "p1")
    # the skeleton's colour fills part of the plot area
    red = np.array([int(SKELETON_COLOUR[k : k + 2], 16) for k in (1, 3, 5)])
    scene = (slice(60, 520), slice(100, 900))

    def skeleton_pixels(img):
        return (np.abs(img[scene].astype(int) - red).max(-1) < 40).sum()

    assert skeleton_pixels(first) > 150 and skeleton_pixels(later) > 150
    assert (first[scene] != 255).any(axis=-1).mean() > 0.1  # the scene is drawn, not a blank page
    # frame 11 is drawn elsewhere than frame 0: the walk moved on
    changed = (np.abs(first[scene].astype(int) - later[scene].astype(int)).max(-1) > 30).sum()
    assert changed > 200
    for log in (log0, log1):
        console = [ln for ln in log.splitlines() if "CONSOLE" in ln]
        assert not any("Uncaught" in ln or "Error" in ln for ln in console), console


def test_viewer_errors():
    with pytest.raises(ShapeError, match="joints"):
        viewer_html(torch.zeros(3, 4, 3), [-1, 0, 1], 25.0)
    with pytest.raises(ShapeError, match="at least one frame"):
        viewer_html(torch.zeros(0, 3, 3), [-1, 0, 1], 25.0)
    with pytest.raises(ShapeError, match="cost"):
        viewer_html(torch.zeros(2, 3, 3), [-1, 0, 1], 25.0, cost=torch.zeros(3))


def test_view_command_writes_a_runs_viewer(walk_model_path, cmu_root, tmp_path, capsys):
    from motionbase.cli.track import main as track_main
    from motionbase.view import main as view_main

    out = tmp_path / "run"
    assert track_main(["--model", str(walk_model_path), "--trial", "16_32", "--frames", "0:5", "--particles", "10",
                       "--data", str(cmu_root), "--out", str(out), "--no-progress", "--no-overlay", "--no-viewer"]) == 0
    assert not (out / "viewer.html").exists()
    assert view_main([str(out)]) == 0
    assert (out / "viewer.html").is_file() and "wrote" in capsys.readouterr().out
    assert view_main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses.npz not found" in err[0]
    assert json.loads((out / "summary.json").read_text())["viewer"] is None
    # a folder whose files are not a run's: one line each
    (out / "poses.npz").write_bytes((out / "poses.npz").read_bytes()[:100])
    assert view_main([str(out)]) == 2
    assert "not a tracking run's poses" in capsys.readouterr().err
    for text, match in (("[1, 2]", "a JSON object"), ('{"input_fps": "fast"}', "input_fps"), ("{", "not JSON")):
        run2 = tmp_path / f"r{len(text)}"
        run2.mkdir()
        for f in ("skeleton.asf",):
            (run2 / f).write_bytes((out / f).read_bytes())
        import numpy as _np

        _np.savez(run2 / "poses.npz", poses=_np.zeros((2, 62)), cost=_np.zeros(2))
        (run2 / "summary.json").write_text(text)
        assert view_main([str(run2)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err
