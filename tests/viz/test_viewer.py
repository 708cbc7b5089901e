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

from motionbase.errors import ConfigError, ShapeError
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


def _figure_of(html: str) -> list:
    """The data, layout and frames a viewer page draws (plotly's typed arrays read as lists)."""
    import base64

    def plain(o):
        if isinstance(o, dict) and set(o) == {"dtype", "bdata"}:
            a = np.frombuffer(base64.b64decode(o["bdata"]), dtype=np.dtype(o["dtype"])).tolist()
            return [None if isinstance(v, float) and not np.isfinite(v) else v for v in a]
        if isinstance(o, dict):
            return {k: plain(v) for k, v in o.items()}
        return [plain(v) for v in o] if isinstance(o, list) else o

    dec = json.JSONDecoder()
    rest = html[re.search(r'Plotly\.newPlot\(\s*"motionbase-viewer",', html).end():].lstrip()
    data, k = dec.raw_decode(rest)
    layout, _ = dec.raw_decode(rest[k:].lstrip(", \n\t"))
    frames, _ = dec.raw_decode(rest[re.search(r"addFrames\('motionbase-viewer',\s*", rest).end():])
    return plain([data, layout, frames])


def _plotly_page(J, parents, fps, cost, root, title, truth, alternative):
    """The viewer's figure built with plotly's graph objects and written by plotly.io (the reference)."""
    import plotly.graph_objects as go
    import plotly.io as pio
    from plotly.subplots import make_subplots

    from motionbase.viz.viewer import ALTERNATIVE_COLOUR, TRUTH_COLOUR, _bones, _plotly_xyz

    T = J.shape[0]
    c = cost.numpy()
    pts = np.concatenate([J.reshape(-1, 3)] + ([truth.reshape(-1, 3)] if truth is not None else []))
    lo, hi = pts.min(0), pts.max(0)
    half = max(float(np.max(hi[[0, 2]] - lo[[0, 2]])) / 2 + 0.5, 1.0)
    cx, cz = float(lo[0] + hi[0]) / 2, float(lo[2] + hi[2]) / 2
    ticks = np.arange(-np.ceil(half / 0.5), np.ceil(half / 0.5) + 1) * 0.5
    g = [[], [], []]
    for t in ticks:
        for a, b in (((cx + t, 0.0, cz - half), (cx + t, 0.0, cz + half)), ((cx - half, 0.0, cz + t), (cx + half, 0.0, cz + t))):
            for axis, v in zip(g, _plotly_xyz(np.array([a, b]))):
                axis += [float(v[0]), float(v[1]), None]

    def bones(t, data, colour, name):
        xs, ys, zs = _bones(data[t], parents) if np.isfinite(data[t]).all() else ([], [], [])
        return dict(type="scatter3d", x=xs, y=ys, z=zs, mode="lines+markers", name=name,
                    line=dict(color=colour, width=6), marker=dict(size=2, color=colour))

    fig = make_subplots(rows=2, cols=1, row_heights=[0.8, 0.2], vertical_spacing=0.04,
                        specs=[[{"type": "scene"}], [{"type": "xy"}]])
    fig.add_trace(go.Scatter3d(x=g[0], y=g[1], z=g[2], mode="lines", line=dict(color="#8c8c8c", width=2),
                               name="ground", hoverinfo="skip", showlegend=False), row=1, col=1)
    px, py, _ = _plotly_xyz(root)
    fig.add_trace(go.Scatter3d(x=px, y=py, z=np.zeros(T), mode="lines", line=dict(color="#7f7f7f", width=3),
                               name="path", hoverinfo="skip"), row=1, col=1)
    fig.add_trace(go.Scatter3d(**bones(0, J, SKELETON_COLOUR, "tracked")), row=1, col=1)
    fig.add_trace(go.Scatter3d(**bones(0, truth, TRUTH_COLOUR, "truth")), row=1, col=1)
    fig.add_trace(go.Scatter3d(**bones(0, alternative, ALTERNATIVE_COLOUR, "other reading"), visible="legendonly"),
                  row=1, col=1)
    fig.add_trace(go.Scatter(x=np.arange(T), y=c, mode="lines", line=dict(color="#555555"), name="cost",
                             showlegend=False), row=2, col=1)
    fig.add_trace(go.Scatter(x=[0], y=[c[0]], mode="markers", marker=dict(color=SKELETON_COLOUR, size=9),
                             name="frame", showlegend=False), row=2, col=1)
    frames = [dict(data=[bones(t, J, SKELETON_COLOUR, "tracked"), bones(t, truth, TRUTH_COLOUR, "truth"),
                         bones(t, alternative, ALTERNATIVE_COLOUR, "other reading"),
                         dict(type="scatter", x=[t], y=[None if not np.isfinite(c[t]) else float(c[t])])],
                   traces=[2, 3, 4, 6], name=str(t)) for t in range(T)]
    animate = {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {"duration": 0}}
    fig.update_layout(
        title=title, height=800, margin=dict(l=10, r=10, t=40, b=110), paper_bgcolor="white",
        scene=dict(aspectmode="data", xaxis_title="X (m)", yaxis_title="\u2212Z (m)", zaxis_title="Y up (m)",
                   camera=dict(eye=dict(x=1.6, y=-1.6, z=0.9))),
        updatemenus=[dict(type="buttons", direction="left", showactive=False, x=0.0, y=-0.08, xanchor="left",
                          yanchor="top", buttons=[
            dict(label="play", method="animate", args=[None, {"frame": {"duration": 1000.0 / fps, "redraw": True},
                                                             "fromcurrent": True, "transition": {"duration": 0}}]),
            dict(label="pause", method="animate", args=[[None], {"frame": {"duration": 0, "redraw": False},
                                                                "mode": "immediate", "transition": {"duration": 0}}])])],
        sliders=[dict(active=0, x=0.14, y=-0.06, len=0.86, yanchor="top", currentvalue=dict(prefix="frame "),
                      steps=[dict(label=str(t), method="animate", args=[[str(t)], animate]) for t in range(T)])])
    fig.update_xaxes(title_text="frame", row=2, col=1)
    fig.update_yaxes(title_text="cost", row=2, col=1)
    page = fig.to_dict()
    page["frames"] = frames
    return pio.to_html(page, validate=False, include_plotlyjs=False, full_html=True, div_id="motionbase-viewer")


def test_the_page_draws_the_figure_plotlys_graph_objects_make():
    # the page is written from plain dicts: the same figure as plotly's own objects, validated by plotly
    g = torch.Generator().manual_seed(0)
    parents = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8]
    J = torch.randn(9, 10, 3, generator=g, dtype=torch.float64)
    cost = torch.randn(9, generator=g, dtype=torch.float64)
    cost[3] = float("nan")  # a frame without a cost: a gap in the curve
    truth, alternative = J + 0.1, J.flip(-1).clone()
    alternative[2] = float("nan")  # no other reading on frame 2: an empty trace
    root = J[:, 1] + 0.2
    html = viewer_html(J, parents, 30.0, cost=cost, root=root, title="a <b>walk</b>", truth=truth,
                       alternative=alternative)
    reference = _plotly_page(J.numpy(), parents, 30.0, cost, root.numpy(), "a <b>walk</b>", truth.numpy(),
                             alternative.numpy())
    assert _figure_of(html) == _figure_of(reference)
    assert "<b>walk" not in html  # markup in the title is escaped inside the script
    assert viewer_html(J, parents, 30.0).count("plotly.js v") >= 1


def test_viewer_errors():
    with pytest.raises(ShapeError, match="joints"):
        viewer_html(torch.zeros(3, 4, 3), [-1, 0, 1], 25.0)
    with pytest.raises(ShapeError, match="at least one frame"):
        viewer_html(torch.zeros(0, 3, 3), [-1, 0, 1], 25.0)
    with pytest.raises(ShapeError, match="cost"):
        viewer_html(torch.zeros(2, 3, 3), [-1, 0, 1], 25.0, cost=torch.zeros(3))
    for fps in (0.0, -25.0, float("nan"), float("inf"), "25", True):
        with pytest.raises(ConfigError, match="fps must be a positive number"):
            viewer_html(torch.zeros(2, 3, 3), [-1, 0, 1], fps)
    assert "plotly" in viewer_html(torch.zeros(2, 3, 3), [-1, 0, 1], np.float32(25.0))  # a numpy number reads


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
