"""An interactive 3D viewer of a tracked motion: one self-contained HTML file (plotly, offline).

:func:`viewer_html` draws the skeleton over a ground grid with the root's path, animated over the
frames with a play/pause button and a frame slider, orbit and zoom (plotly's 3D scene), and the
per-frame matching cost below it with a marker on the current frame. plotly's JavaScript is inlined,
so the file opens in a browser without a network and with no other file beside it. Opening it with
``#frame=K`` after the file name shows frame ``K`` first. The figure is written as plain dicts, the
one plotly's graph objects make (``tests/viz/test_viewer.py`` compares them): building and validating
plotly's objects took most of the viewer's time (0.25–0.3 s of a track.py run's 0.3–0.36 s).

World frame as exported (docs/design.md §3): X right, Y up, Z towards the camera; plotly's scene is Z-up,
so the world's (X, Y, Z) is drawn as plotly's (X, −Z, Y).
"""
from __future__ import annotations

import json
import math
import numbers
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError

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


def _values(a: np.ndarray) -> list:
    """A 1-D array as a list of floats, None where it is not finite (a gap in plotly's lines)."""
    return [float(v) if math.isfinite(v) else None for v in a.tolist()]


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
        ConfigError: ``fps`` not a positive number.
    """
    check_tensor(joints, "joints", shape=("T", len(parents), 3))
    if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not math.isfinite(fps) or fps <= 0:
        raise ConfigError(f"the viewer's fps must be a positive number, got {fps!r}")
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

    # the page is built as plain dicts, the figure plotly's graph objects would make (the tests
    # compare the two): their per-property validation took most of the page's time
    def skeleton(t: int, data: np.ndarray, colour: str, name: str) -> dict:
        xs, ys, zs = _bones(data[t], parents) if np.isfinite(data[t]).all() else ([], [], [])  # none: empty
        return dict(type="scatter3d", x=xs, y=ys, z=zs, mode="lines+markers", name=name,
                    line=dict(color=colour, width=6), marker=dict(size=2, color=colour))

    px, py, _ = _plotly_xyz(R)
    traces = [dict(type="scatter3d", x=gx, y=gy, z=gz, mode="lines", line=dict(color="#8c8c8c", width=2),
                   name="ground", hoverinfo="skip", showlegend=False, scene="scene"),
              dict(type="scatter3d", x=_values(px), y=_values(py), z=[0.0] * T, mode="lines",
                   line=dict(color="#7f7f7f", width=3), name="path", hoverinfo="skip", scene="scene"),
              dict(skeleton(0, J, SKELETON_COLOUR, "tracked"), scene="scene")]
    dynamic = [2]
    if G is not None:
        traces.append(dict(skeleton(0, G, TRUTH_COLOUR, "truth"), scene="scene"))
        dynamic.append(len(traces) - 1)
    if A is not None:
        traces.append(dict(skeleton(0, A, ALTERNATIVE_COLOUR, "other reading"), visible="legendonly", scene="scene"))
        dynamic.append(len(traces) - 1)
    cost_y = _values(c)
    traces.append(dict(type="scatter", x=list(range(T)), y=cost_y, mode="lines", line=dict(color="#555555"),
                       name="cost", showlegend=False, xaxis="x", yaxis="y"))
    traces.append(dict(type="scatter", x=[0], y=[cost_y[0]], mode="markers", marker=dict(color=SKELETON_COLOUR, size=9),
                       name="frame", showlegend=False, xaxis="x", yaxis="y"))
    dynamic.append(len(traces) - 1)
    frames = []
    for t in range(T):
        data = [skeleton(t, J, SKELETON_COLOUR, "tracked")]
        if G is not None:
            data.append(skeleton(t, G, TRUTH_COLOUR, "truth"))
        if A is not None:
            data.append(skeleton(t, A, ALTERNATIVE_COLOUR, "other reading"))
        data.append(dict(type="scatter", x=[t], y=[cost_y[t]]))
        frames.append(dict(data=data, traces=dynamic, name=str(t)))
    step_ms = 1000.0 / float(fps)
    # two rows, 0.8 and 0.2 of the height less a spacing of 0.04: the scene above, the cost below
    layout = dict(
        template=_template(),
        scene=dict(domain=dict(x=[0.0, 1.0], y=[0.232, 1.0]), aspectmode="data",
                   xaxis=dict(title=dict(text="X (m)")), yaxis=dict(title=dict(text="−Z (m)")),
                   zaxis=dict(title=dict(text="Y up (m)")), camera=dict(eye=dict(x=1.6, y=-1.6, z=0.9))),
        xaxis=dict(anchor="y", domain=[0.0, 1.0], title=dict(text="frame")),
        yaxis=dict(anchor="x", domain=[0.0, 0.192], title=dict(text="cost")),
        title=dict(text=title), height=800, margin=dict(l=10, r=10, t=40, b=110), paper_bgcolor="white",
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
    return _page(traces, layout, frames, div_id="motionbase-viewer", height="800px")


#: The page around the figure: plotly.js inlined, then the figure drawn, its frames added and the
#: frame asked for in the address shown (the layout of the pages plotly.io.to_html writes).
_PAGE = """<!doctype html>
<html>
<head>
    <meta charset="utf-8" />
    <style>html, body {{height: 100%;}}</style>
</head>
<body>
    <div style="height:{height}; width:100%;">
        <script>window.PlotlyConfig = {{MathJaxConfig: 'local'}};</script>
        <script>{plotly_js}</script>
        <div id="{div_id}" class="plotly-graph-div" style="height:100%; width:100%;"></div>
        <script>
            window.PLOTLYENV = window.PLOTLYENV || {{}};
            if (document.getElementById("{div_id}")) {{
                Plotly.newPlot("{div_id}", {data}, {layout}, {config}).then(function () {{
                    Plotly.addFrames('{div_id}', {frames});
                }}).then(function () {{
                    {post_script}
                }});
            }}
        </script>
    </div>
</body>
</html>"""


def _template() -> dict:
    """plotly's default template ("plotly"), read from the package's data as plotly reads it."""
    from importlib.resources import files

    return json.loads((files("plotly") / "package_data" / "templates" / "plotly.json").read_text(encoding="utf-8"))


def _script_json(value) -> str:
    """``value`` as JSON that is safe inside a <script> element (``<``, ``>`` and ``/`` escaped, as
    plotly escapes them); NaN is refused (the figure carries None where there is no value)."""
    text = json.dumps(value, allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("/", "\\u002f")


def _page(data: list, layout: dict, frames: list, div_id: str, height: str) -> str:
    """A self-contained page drawing a figure given as plain dicts, with plotly.js (the package's own
    bundle, as ``plotly.offline.get_plotlyjs`` reads it) inside."""
    from importlib.resources import files

    plotly_js = (files("plotly") / "package_data" / "plotly.min.js").read_text(encoding="utf-8")
    return _PAGE.format(height=height, plotly_js=plotly_js, div_id=div_id, data=_script_json(data),
                        layout=_script_json(layout), frames=_script_json(frames),
                        config=json.dumps({"displaylogo": False, "responsive": True}),
                        post_script=_FRAME_SCRIPT.replace("{plot_id}", div_id))


def write_viewer(path: str | Path, *args, **kwargs) -> Path:
    """Write :func:`viewer_html` (same arguments) to ``path``."""
    p = Path(path)
    p.write_text(viewer_html(*args, **kwargs), encoding="utf-8")
    return p

