"""``python -m motionbase.view RUN_DIR``: write the interactive viewer (``viewer.html``) of a tracking run.

Reads ``poses.npz``, ``skeleton.asf`` and ``summary.json`` from a folder ``track.py`` wrote and
writes ``viewer.html`` beside them (or ``--out FILE``): the recovered 3D skeleton moving through the
scene, playable and turnable in a browser, offline (:mod:`motionbase.viz.viewer`).
"""
from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path
from typing import Sequence

from motionbase.cli._common import OneLineParser, run_cli
from motionbase.errors import DataNotFoundError, InputError

__all__ = ["main", "write_run_viewer", "DEFAULT_FPS"]

#: The play speed of a run whose summary gives no frame rate.
DEFAULT_FPS = 25.0


def write_run_viewer(run: str | Path, out: str | Path | None = None, fps: float | None = None,
                     label: str | None = None, truth=None) -> Path:
    """Write the viewer of the tracking run in folder ``run``; returns the file.

    The other reading of each frame's silhouette (``poses.npz``'s ``alt_joints``), where the run
    kept one, is a ghost switched on from the legend; ``truth`` (T, J, 3), root-relative joints in
    the tracking camera's frame (a rendered trial's), is drawn where the estimate is.

    Raises:
        DataNotFoundError: the folder lacks ``poses.npz`` or ``skeleton.asf``.
        InputError: files that are not a run's.
    """
    import numpy as np
    import torch

    from motionbase.body.skeleton import Skeleton
    from motionbase.mocap.asf import read_asf
    from motionbase.viz.viewer import write_viewer

    run = Path(run)
    for name in ("poses.npz", "skeleton.asf"):
        if not (run / name).is_file():
            raise DataNotFoundError(f"{run / name} not found: is {run} a folder track.py wrote?")
    try:
        z = np.load(run / "poses.npz")
        poses = torch.as_tensor(z["poses"], dtype=torch.float64)
        cost = torch.as_tensor(z["cost"], dtype=torch.float64) if "cost" in z else None
        alt = torch.as_tensor(z["alt_joints"], dtype=torch.float64) if "alt_joints" in z else None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, TypeError) as e:
        raise InputError(f"{run / 'poses.npz'}: not a tracking run's poses ({type(e).__name__}: {e})") from None
    skel = Skeleton(read_asf(run / "skeleton.asf"))
    if poses.ndim != 2 or poses.shape[1] != skel.n_channels:
        raise InputError(f"{run / 'poses.npz'}: poses of shape {tuple(poses.shape)} do not fit {run / 'skeleton.asf'} "
                         f"({skel.n_channels} channels)")
    summary = {}
    if (run / "summary.json").is_file():
        try:
            summary = json.loads((run / "summary.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"{run / 'summary.json'}: not JSON ({e})") from None
        if not isinstance(summary, dict):
            raise InputError(f"{run / 'summary.json'}: not a run's summary (a JSON object)")
    if fps is None:
        fps = summary.get("input_fps", DEFAULT_FPS)
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < float("inf"):
            raise InputError(f"{run / 'summary.json'}: input_fps must be a positive number, got {fps!r}")
    fps = float(fps)
    with torch.no_grad():
        joints = skel(poses)
    from motionbase.render.camera import upright_rotation

    # root-relative joints in the tracking camera's frame → the world frame, at the estimate's root
    R = upright_rotation(0.0, dtype=torch.float64)
    at_root = lambda cam: torch.as_tensor(cam, dtype=torch.float64) @ R + joints[:, :1]  # noqa: E731
    if alt is not None and tuple(alt.shape) != tuple(joints.shape):
        raise InputError(f"{run / 'poses.npz'}: alt_joints of shape {tuple(alt.shape)} do not match the poses' "
                         f"{tuple(joints.shape)}")
    title = f"motionbase: {label or summary.get('input', run.name)} ({joints.shape[0]} frames)"
    return write_viewer(Path(out) if out else run / "viewer.html", joints, list(skel.parents), fps, cost=cost,
                        title=title, alternative=at_root(alt) if alt is not None else None,
                        truth=at_root(truth[: joints.shape[0]]) if truth is not None else None)


def _main(argv: Sequence[str] | None) -> int:
    p = OneLineParser(prog="python -m motionbase.view", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a folder track.py wrote (poses.npz, skeleton.asf, summary.json)")
    p.add_argument("--out", type=Path, help="the HTML file to write (default RUN/viewer.html)")
    args = p.parse_args(argv)
    path = write_run_viewer(args.run, args.out)
    print(f"motionbase.view: wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "motionbase.view")


if __name__ == "__main__":
    sys.exit(main())
