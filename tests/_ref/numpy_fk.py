"""An independent numpy forward kinematics for ASF/AMC, written for the tests (docs/design.md §3).

Per-bone loop with hand-built rotation matrices; shares no code with motionbase.body.skeleton.
"""
from __future__ import annotations

import numpy as np


def rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    if axis in "xX":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis in "yY":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler(values: dict, order: str) -> np.ndarray:
    """R = R_last ... R_first for axes applied in `order`."""
    R = np.eye(3)
    for ax in order:
        R = rot(ax, values[ax.lower()]) @ R
    return R


def read_asf_minimal(path):
    """Tiny independent ASF reader: returns units length, bones dict, hierarchy children, root order."""
    text = open(path, encoding="latin-1").read().replace("\r", "")
    lines = [ln.strip() for ln in text.split("\n")]
    bones, children, order, length_unit = {}, {}, None, 1.0
    i, sec, cur = 0, None, None
    while i < len(lines):
        ln = lines[i]
        i += 1
        if not ln or ln.startswith("#"):
            continue
        if ln.startswith(":"):
            sec = ln.split()[0]
            continue
        t = ln.split()
        if sec == ":units" and t[0] == "length":
            length_unit = float(t[1])
        elif sec == ":root" and t[0] == "order":
            order = [x.lower() for x in t[1:]]
        elif sec == ":bonedata":
            if t[0] == "begin":
                cur = {"dof": []}
            elif t[0] == "end":
                bones[cur["name"]] = cur
            elif t[0] == "name":
                cur["name"] = t[1]
            elif t[0] == "direction":
                cur["direction"] = np.array([float(x) for x in t[1:4]])
            elif t[0] == "length":
                cur["length"] = float(t[1])
            elif t[0] == "axis":
                cur["axis"] = [float(x) for x in t[1:4]]
                cur["axis_order"] = t[4]
            elif t[0] == "dof":
                cur["dof"] = t[1:]
        elif sec == ":hierarchy" and t[0] not in ("begin", "end"):
            children.setdefault(t[0], []).extend(t[1:])
    return length_unit, bones, children, order


def fk_frame(asf, frame: dict) -> dict:
    """Joint positions (metres) of one AMC frame given as {bone: [values]}; 'root' included.

    ``asf`` is a path or the tuple returned by :func:`read_asf_minimal`.
    """
    length_unit, bones, children, order = asf if isinstance(asf, tuple) else read_asf_minimal(asf)
    scale = 0.0254 / length_unit
    rv = dict(zip(order, frame["root"]))
    root_pos = np.array([rv["tx"], rv["ty"], rv["tz"]]) * scale
    root_rot_order = "".join(c[1] for c in order if c.startswith("r"))
    G_root = euler({"x": rv["rx"], "y": rv["ry"], "z": rv["rz"]}, root_rot_order.upper())
    pos = {"root": root_pos}
    G = {"root": G_root}
    stack = ["root"]
    while stack:
        p = stack.pop()
        for c in children.get(p, []):
            b = bones[c]
            C = euler(dict(zip("xyz", b["axis"])), b["axis_order"])
            vals = dict(zip([d[1] for d in b["dof"]], frame.get(c, [])))
            M = np.eye(3)
            for d in b["dof"]:  # listed order applied first
                M = rot(d[1], vals[d[1]]) @ M
            L = C @ M @ C.T
            G[c] = G[p] @ L
            pos[c] = pos[p] + b["length"] * scale * (G[c] @ b["direction"])
            stack.append(c)
    return pos


def read_amc_frames(path, n_frames: int) -> list[dict]:
    """Tiny independent AMC reader: the first n frames as dicts {bone: [floats]}."""
    frames, cur = [], None
    for ln in open(path, encoding="latin-1"):
        s = ln.strip()
        if not s or s[0] in "#:":
            continue
        t = s.split()
        if len(t) == 1 and t[0].isdigit():
            if len(frames) == n_frames:
                break
            cur = {}
            frames.append(cur)
        else:
            cur[t[0]] = [float(x) for x in t[1:]]
    return frames[:n_frames]
