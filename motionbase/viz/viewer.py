"""An interactive 3D viewer of a tracked motion: one self-contained HTML file (plotly, offline).

:func:`viewer_html` draws the skeleton over a ground grid with the root's path, animated over the
frames with a play/pause button and a frame slider, orbit and zoom (plotly's 3D scene), and the
per-frame matching cost below it with a marker on the current frame. plotly's JavaScript is inlined,
so the file opens in a browser without a network and with no other file beside it. Opening it with
``#frame=K`` after the file name shows frame ``K`` first.

World frame as exported (docs/design.md §3): X right, Y up, Z towards the camera; plotly's scene is Z-up,
so the world's (X, Y, Z) is drawn as plotly's (X, −Z, Y).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from motionbase._validation import check_tensor
from motionbase.errors import ShapeError

__all__ = ["viewer_html", "write_viewer", "SKELETON_COLOUR", "TRUTH_COLOUR", "ALTERNATIVE_COLOUR"]

#: Colour of the tracked skeleton.
SKELETON_COLOUR = "#d62728"
#: Colour of a ground-truth skeleton drawn beside it.
TRUTH_COLOUR = "#1f77b4"
#: Colour of the other reading of the silhouette, a ghost switched on from the legend.
ALTERNATIVE_COLOUR = "rgba(120, 120, 120, 0.55)"
#: Spacing of the ground grid, metres.
GRID_STEP = 0.5

_FRAME_SCRIPT = """
(function () {
  var gd = document.getElementById('{plot_id}');
  var m = /frame=(\\d+)/.exec(window.location.hash || '');
  if (!m) { return; }
  var go = function () {
    return Plotly.animate(gd, [m[1]], {mode: 'immediate', transition: {duration: 0},
                                       frame: {duration: 0, redraw: true}});
  };
  // an animation interrupted by the page's own first drawing is rejected: ask once more
  go().catch(function () { return go(); }).catch(function (e) { console.warn('frame ' + m[1] + ': ' + e); });
})();
"""


def _plotly_xyz(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World (X, Y up, Z) as plotly's Z-up scene coordinates (X, −Z, Y)."""
    return p[..., 0], -p[..., 2], p[..., 1]


def _bones(joints: np.ndarray, parents: Sequence[int]) -> tuple[list, list, list]:
    """Line segments child–parent of one frame, separated by None (one plotly trace)."""
    x, y, z = _plotly_xyz(joints)
    xs, ys, zs = [], [], []
    for c, p in enumerate(parents):
        if p < 0:
            continue
        xs += [float(x[p]), float(x[c]), None]
        ys += [float(y[p]), float(y[c]), None]
        zs += [float(z[p]), float(z[c]), None]
    return xs, ys, zs


def viewer_html(joints: torch.Tensor, parents: Sequence[int], fps: float, cost: Optional[torch.Tensor] = None,
                root: Optional[torch.Tensor] = None, title: str = "motionbase", truth: Optional[torch.Tensor] = None,
                alternative: Optional[torch.Tensor] = None) -> str:
    """The viewer page of a motion.

    Args:
        joints: joint positions in the world frame (Y up), metres.
        parents: each joint's parent index (−1 for the root).
        fps: frames per second (the play button's speed).
        cost: per-frame matching cost (NaN where none), drawn below the scene.
        root: the root's path in the world frame (default the first joint's positions).
        title: the page's title.
        truth: ground-truth joints in the same frame, drawn in :data:`TRUTH_COLOUR`.
        alternative: the other reading of each frame's silhouette (NaN rows where there is none),
            a ghost in :data:`ALTERNATIVE_COLOUR`, hidden until switched on from the legend.

    Shapes:
        joints: (T, J, 3); cost: (T,); root: (T, 3); truth, alternative: (T, J, 3) → str (HTML).

    Raises:
        ShapeError: inconsistent shapes, or no frame.
    """
    import plotly.graph_objects as go
    import plotly.io as pio
    from plotly.subplots import make_subplots

    check_tensor(joints, "joints", shape=("T", len(parents), 3))
    T = joints.shape[0]
    if T == 0:
        raise ShapeError("the viewer needs at least one frame")
    J = joints.detach().cpu().double().numpy()
    R = J[:, 0] if root is None else check_tensor(root, "root", shape=(T, 3)).detach().cpu().double().numpy()
    G = None if truth is None else check_tensor(truth, "truth", shape=tuple(joints.shape)).detach().cpu().double().numpy()
    A = None if alternative is None else check_tensor(alternative, "alternative",
                                                      shape=tuple(joints.shape)).detach().cpu().double().numpy()
    c = np.full(T, np.nan) if cost is None else check_tensor(cost, "cost", shape=(T,)).detach().cpu().double().numpy()
    pts = np.concatenate([J.reshape(-1, 3)] + ([G.reshape(-1, 3)] if G is not None else []))
    pts = pts[np.isfinite(pts).all(-1)]
    lo, hi = pts.min(0), pts.max(0)
    # a square ground grid covering the motion, on y = 0 (the ground of the exported motion)
    half = max(float(np.max(hi[[0, 2]] - lo[[0, 2]])) / 2 + 0.5, 1.0)
    cx, cz = float(lo[0] + hi[0]) / 2, float(lo[2] + hi[2]) / 2
    ticks = np.arange(-math.ceil(half / GRID_STEP), math.ceil(half / GRID_STEP) + 1) * GRID_STEP
    gx, gy, gz = [], [], []
    for t in ticks:
        for a, b in (((cx + t, 0.0, cz - half), (cx + t, 0.0, cz + half)), ((cx - half, 0.0, cz + t), (cx + half, 0.0, cz + t))):
            xs, ys, zs = _plotly_xyz(np.array([a, b]))
            gx += [float(xs[0]), float(xs[1]), None]
            gy += [float(ys[0]), float(ys[1]), None]
            gz += [float(zs[0]), float(zs[1]), None]
    fig = make_subplots(rows=2, cols=1, row_heights=[0.8, 0.2], vertical_spacing=0.04,
                        specs=[[{"type": "scene"}], [{"type": "xy"}]])
    fig.add_trace(go.Scatter3d(x=gx, y=gy, z=gz, mode="lines", line=dict(color="#8c8c8c", width=2),
                               name="ground", hoverinfo="skip", showlegend=False), row=1, col=1)
    px, py, pz = _plotly_xyz(R)
    fig.add_trace(go.Scatter3d(x=px, y=py, z=np.zeros(T), mode="lines", line=dict(color="#7f7f7f", width=3),
                               name="path", hoverinfo="skip"), row=1, col=1)

    def skeleton(t: int, data: np.ndarray, colour: str, name: str) -> dict:
        # a plain trace dict: the animation frames skip plotly's per-property validation (it took
        # most of the page's time), the figure itself is built and validated by plotly as usual
        if not np.isfinite(data[t]).all():  # no such body on this frame: an empty trace
            return dict(type="scatter3d", x=[], y=[], z=[], mode="lines+markers", name=name,
                        line=dict(color=colour, width=6), marker=dict(size=2, color=colour))
        xs, ys, zs = _bones(data[t], parents)
        return dict(type="scatter3d", x=xs, y=ys, z=zs, mode="lines+markers", name=name,
                    line=dict(color=colour, width=6), marker=dict(size=2, color=colour))

    fig.add_trace(go.Scatter3d(**skeleton(0, J, SKELETON_COLOUR, "tracked")), row=1, col=1)
    dynamic = [2]
    if G is not None:
        fig.add_trace(go.Scatter3d(**skeleton(0, G, TRUTH_COLOUR, "truth")), row=1, col=1)
        dynamic.append(len(fig.data) - 1)
    if A is not None:
        fig.add_trace(go.Scatter3d(**skeleton(0, A, ALTERNATIVE_COLOUR, "other reading"), visible="legendonly"),
                      row=1, col=1)
        dynamic.append(len(fig.data) - 1)
    frames_axis = np.arange(T)
    fig.add_trace(go.Scatter(x=frames_axis, y=c, mode="lines", line=dict(color="#555555"), name="cost",
                             showlegend=False), row=2, col=1)
    fig.add_trace(go.Scatter(x=[0], y=[c[0]], mode="markers", marker=dict(color=SKELETON_COLOUR, size=9),
                             name="frame", showlegend=False), row=2, col=1)
    dynamic.append(len(fig.data) - 1)
    frames = []
    for t in range(T):
        data = [skeleton(t, J, SKELETON_COLOUR, "tracked")]
        if G is not None:
            data.append(skeleton(t, G, TRUTH_COLOUR, "truth"))
        if A is not None:
            data.append(skeleton(t, A, ALTERNATIVE_COLOUR, "other reading"))
        data.append(dict(type="scatter", x=[t], y=[None if not np.isfinite(c[t]) else float(c[t])]))
        frames.append(dict(data=data, traces=dynamic, name=str(t)))
    step_ms = 1000.0 / fps
    fig.update_layout(
        title=title, height=800, margin=dict(l=10, r=10, t=40, b=110), paper_bgcolor="white",
        scene=dict(aspectmode="data", xaxis_title="X (m)", yaxis_title="−Z (m)", zaxis_title="Y up (m)",
                   camera=dict(eye=dict(x=1.6, y=-1.6, z=0.9))),
        updatemenus=[dict(type="buttons", direction="left", showactive=False, x=0.0, y=-0.08, xanchor="left",
                          yanchor="top", buttons=[
            dict(label="play", method="animate",
                 args=[None, {"frame": {"duration": step_ms, "redraw": True}, "fromcurrent": True,
                              "transition": {"duration": 0}}]),
            dict(label="pause", method="animate",
                 args=[[None], {"frame": {"duration": 0, "redraw": False}, "mode": "immediate",
                                "transition": {"duration": 0}}])])],
        sliders=[dict(active=0, x=0.14, y=-0.06, len=0.86, yanchor="top", currentvalue=dict(prefix="frame "), steps=[
            dict(label=str(t), method="animate",
                 args=[[str(t)], {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                                  "transition": {"duration": 0}}]) for t in range(T)])],
    )
    fig.update_xaxes(title_text="frame", row=2, col=1)
    fig.update_yaxes(title_text="cost", row=2, col=1)
    page = fig.to_dict()
    page["frames"] = frames
    return pio.to_html(page, validate=False, include_plotlyjs=True, full_html=True, post_script=_FRAME_SCRIPT,
                       auto_play=False, config={"displaylogo": False}, div_id="motionbase-viewer")


def write_viewer(path: str | Path, *args, **kwargs) -> Path:
    """Write :func:`viewer_html` (same arguments) to ``path``."""
    p = Path(path)
    p.write_text(viewer_html(*args, **kwargs), encoding="utf-8")
    return p

