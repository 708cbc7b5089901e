"""What the user waits for: ``track.py`` end to end, as a command, on a mask folder, a video and a
rendered trial, with every default output and with ``--no-overlay --no-viewer``.

    python benchmarks/end_to_end.py [--repo DIR ...] [--repeats 2] [--model runs/walking/model.pt]

Each ``--repo`` is a checkout whose ``track.py`` is run (default: this one), so an older commit is
timed in the same run as this one. Every command runs once untimed first (a model trained where
missing, compiled kernels cached on disk), then ``--repeats`` times; the best wall-clock time is
kept. Wall-clock: from before the process starts until it exits, measured here; loop: the
tracker's own seconds from ``summary.json``; where the checkout writes them, the stages of
``summary.json``'s ``timings`` (process start → arguments read, model, input, warm-up, first frame,
files, IoU, overlay, viewer).

Inputs: Weizmann daria_walk's 84 masks written as PNGs to a temporary folder; Weizmann
lyova_walk.avi (background subtraction); CMU 16_32 rendered from the side (the demo, 75 frames).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parents[1]


def _export_masks(real: Path, folder: Path) -> Path:
    from motionbase.vision.masks import load_weizmann_masks

    masks = load_weizmann_masks(real / "weizmann/original_masks.mat", "daria_walk")
    folder.mkdir(parents=True, exist_ok=True)
    for t, m in enumerate(masks.numpy()):
        cv2.imwrite(str(folder / f"{t:04d}.png"), m.astype("uint8") * 255)
    return folder


def _run(repo: Path, argv: list[str], out: Path, env: dict) -> tuple[float, dict]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "track.py", *argv, "--out", str(out), "--no-progress"], cwd=repo, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{repo}: track.py {' '.join(argv)} failed: {p.stderr.strip()[-400:]}")
    return wall, json.loads((out / "summary.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", type=Path, action="append", help="checkout to time (repeatable; default this one)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--real", type=Path, default=HERE.parent / "shared/data/real")
    ap.add_argument("--data", default=os.environ.get("MOTIONBASE_DATA", str(HERE.parent / "shared/data/cmu")))
    args = ap.parse_args()
    repos = [r.resolve() for r in (args.repo or [HERE])]
    print(f"# {machine()}")
    tmp = Path(tempfile.mkdtemp(prefix="e2e-"))
    masks = _export_masks(args.real, tmp / "daria_walk")
    video = args.real / "weizmann/videos/walk/lyova_walk.avi"
    inputs = {"masks (daria_walk, 84)": ["--masks", str(masks)], "video (lyova_walk)": ["--video", str(video)],
              "trial (16_32 demo, 75)": []}
    outputs = {"all outputs": [], "--no-overlay --no-viewer": ["--no-overlay", "--no-viewer"]}
    env = {**os.environ, "MOTIONBASE_DATA": args.data}
    rows = []
    for name, inp in inputs.items():
        for oname, extra in outputs.items():
            for repo in repos:
                out = tmp / f"{repo.name}-{len(rows)}"
                _run(repo, inp + extra, out, env)  # untimed: model, kernels, page cache
                best = None
                for _ in range(args.repeats):
                    wall, s = _run(repo, inp + extra, out, env)
                    if best is None or wall < best[0]:
                        best = (wall, s)
                wall, s = best
                loop = s.get("seconds") or float("nan")
                tm = s.get("timings", {})
                rows.append((name, oname, repo.name, s["frames"], wall, loop, tm))
                stages = ", ".join(f"{k[:-2]} {v:.2f}" for k, v in tm.items())
                print(f"{name} | {oname} | {repo.name} | {s['frames']} frames | wall {wall:.2f} s | loop {loop:.2f} s | "
                      f"wall/loop {wall / loop:.2f} | {stages}", flush=True)
    print("\n| input | outputs | checkout | frames | wall-clock s | loop s | wall / loop | first frame s |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for name, oname, repo, n, wall, loop, tm in rows:
        ff = f"{tm['first_frame_s']:.2f}" if "first_frame_s" in tm else "–"
        print(f"| {name} | {oname} | {repo} | {n} | {wall:.2f} | {loop:.2f} | {wall / loop:.2f} | {ff} |")


if __name__ == "__main__":
    main()
