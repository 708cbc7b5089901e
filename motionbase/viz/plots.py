"""Figures of a trained model (matplotlib, Agg backend; imported only by the CLI and benchmarks).

* :func:`plot_manifold` — trials in the first three base coordinates (paper Fig. 2).
* :func:`plot_clusters` — the k-means motion phases (paper Fig. 3).
* :func:`plot_key_frames` — key-frame poses as 3D stick figures (paper Fig. 4).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

__all__ = ["plot_manifold", "plot_clusters", "plot_key_frames", "plot_lines"]


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _pad3(x: np.ndarray) -> np.ndarray:
    if x.shape[1] >= 3:
        return x[:, :3]
    return np.concatenate([x, np.zeros((x.shape[0], 3 - x.shape[1]))], axis=1)


def plot_manifold(coords: Sequence[torch.Tensor], names: Sequence[str], path: str | Path, title: str = "") -> Path:
    """Each trial's path through the first three base coordinates.

    Shapes:
        coords: list of (T_i, p) tensors.
    """
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for c, n in zip(coords, names):
        x = _pad3(_np(c))
        ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=1, label=n)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_zlabel("x3")
    ax.set_title(title or "manifold in the first three base coordinates")
    if len(names) <= 12:
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_clusters(X: torch.Tensor, labels: torch.Tensor, centers: torch.Tensor, path: str | Path, title: str = "") -> Path:
    """Frames coloured by motion phase, with the cluster centres (key frames) marked.

    Shapes:
        X: (T, p), labels: (T,), centers: (k, p).
    """
    x, lab, c = _pad3(_np(X)), _np(labels), _pad3(_np(centers))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for k in range(c.shape[0]):
        sel = lab == k
        ax.scatter(x[sel, 0], x[sel, 1], x[sel, 2], s=4, label=f"phase {k + 1} ({int(sel.sum())})")
    ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=80, c="k", marker="*", label="key frames")
    ax.set_title(title or "k-means motion phases")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_key_frames(joints: torch.Tensor, parents: Sequence[int], path: str | Path, titles: Sequence[str] = ()) -> Path:
    """Stick figures of poses side by side (world Y up is drawn up).

    Shapes:
        joints: (k, J, 3) metres.
    """
    j = _np(joints)
    k = j.shape[0]
    fig = plt.figure(figsize=(3 * k, 4))
    lim = np.abs(j - j[:, :1]).max()
    for i in range(k):
        ax = fig.add_subplot(1, k, i + 1, projection="3d")
        p = j[i] - j[i, :1]
        for c, par in enumerate(parents):
            if par >= 0:
                # plot (x, z, y) so that world Y is the vertical axis of the figure
                ax.plot([p[par, 0], p[c, 0]], [p[par, 2], p[c, 2]], [p[par, 1], p[c, 1]], "b-", lw=2)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=10, azim=-60)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_title(titles[i] if i < len(titles) else f"key frame {i + 1}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_lines(xs: Sequence, series: dict[str, Sequence[float]], path: str | Path, xlabel: str, ylabel: str,
               title: str = "", logx: bool = False) -> Path:
    """Simple line chart of several named series over the same x values."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, ys in series.items():
        ax.plot(list(xs)[: len(ys)], ys, marker="o", label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
