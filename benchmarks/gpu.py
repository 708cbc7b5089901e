"""The tracker on a GPU against the CPU, in one process: the same numbers where they can be, the
time each takes.

    python benchmarks/gpu.py [--device cuda] [--model runs/walking/model.pt] [--data DIR]
                             [--particles 200 1000 10000] [--sequences 8] [--frames 75] [--json FILE]

Three sections, each timed on the CPU and on ``--device`` in the same run (a device's time is taken
between two ``torch.cuda.synchronize`` calls):

1. **The likelihood.** N poses drawn from the demo clip's base coordinates (CMU 16_32 seen from the
   side, float32), their eq. 3 costs against one frame's silhouette on the CPU (its compiled
   kernels) and on the device (the torch paths, which the suite compares with the kernels): the
   largest absolute and relative differences, and evaluations/s at each N.
2. **One track.** ``python track.py --no-shaded --no-overlay --no-viewer`` (the demo's clip, 200
   particles, seed 0) with ``--device cpu`` and with the device, as a user runs it: the MPJPE each
   prints (against the truth and the PCA-oracle floor), the loop's frames/s, and how far the two
   tracks' joints lie apart. The random draws are the same on both (the tracker draws from CPU
   generators), the likelihood's float rounding is not (the device runs the torch paths), so the
   tracks part after some frames: equal accuracy, not equal numbers, is what this checks.
3. **Many sequences.** ``Tracker.track_batch`` of ``--sequences`` copies of the clip (each its own
   seed) at 200 particles: frames/s in all, on each device.

Prints Markdown tables (for docs/benchmarks/speed.md, "GPU"); ``--json`` writes the numbers too. A
section that fails on the device is reported with its error, and the others still run: the first
run on a new device is also its first test. ``--device cpu`` runs every section against the CPU
itself (a check of the script: every difference is then zero).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parents[1]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device, repeats: int = 3) -> tuple[float, object]:
    """Best wall-clock seconds of ``fn()`` over ``repeats`` runs after one untimed run (the device
    synchronised around each), and the last run's result."""
    out = fn()
    best = math.inf
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        out = fn()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _clip(model, frames: int, data: Path | None = None):
    from motionbase.training import load_trial
    from motionbase.vision.synthetic import render_sequence

    trial = load_trial("16_32", data, model.fps)
    return render_sequence(model.skeleton, trial.motion.poses[:frames].to(model.dtype).cpu(), math.pi / 2, model.fps)


def likelihood_section(model_path: str, device: torch.device, particles: list[int],
                       data: Path | None = None) -> list[dict]:
    """Costs of the same poses on the CPU (compiled, torch path) and on ``device``; evaluations/s."""
    from motionbase.model import load_model
    from motionbase.track.likelihood import ShapeContextLikelihood

    cpu = load_model(model_path, dtype=torch.float32)
    dev = load_model(model_path, device=device, dtype=torch.float32)
    seq = _clip(cpu, 64, data)
    lk_cpu, lk_dev = ShapeContextLikelihood(cpu), ShapeContextLikelihood(dev)
    q_cpu, q_dev = lk_cpu.encode_mask(seq.masks[0]), lk_dev.encode_mask(seq.masks[0])
    x, _ = cpu.amc_to_base(seq.poses)
    rows = []
    g = torch.Generator().manual_seed(0)
    for n in particles:
        idx = torch.randint(0, x.shape[0], (n,), generator=g)
        # the same poses on both, a little apart so that no two particles are alike
        xx = x[idx] + 0.05 * torch.randn(n, x.shape[1], generator=g, dtype=x.dtype)
        hh = seq.heading[idx].to(torch.float32)
        with torch.no_grad():
            t_cpu, c_cpu = timed(lambda: lk_cpu.cost(xx, hh, q_cpu), torch.device("cpu"))
            xd, hd = xx.to(device), hh.to(device)
            t_dev, c_dev = timed(lambda: lk_dev.cost(xd, hd, q_dev), device)
        c_dev = c_dev.cpu()
        rows.append({"particles": n, "cpu_s": t_cpu, "device_s": t_dev,
                     "cpu_per_s": n / t_cpu, "device_per_s": n / t_dev,
                     "max_abs_vs_cpu": float((c_dev - c_cpu).abs().max()),
                     "max_rel_vs_cpu": float(((c_dev - c_cpu).abs() / c_cpu.abs().clamp_min(1e-12)).max()),
                     "mean_cost": float(c_cpu.mean())})
    return rows


def track_section(device: torch.device, out: Path, data: Path | None = None) -> dict:
    """``track.py`` on the demo's clip (rendered masks) with --device cpu and with ``device``."""
    res = {}
    for key, name in (("cpu", "cpu"), ("device", str(device))):
        folder = out / key
        cmd = [sys.executable, "track.py", "--no-shaded", "--no-overlay", "--no-viewer", "--no-progress",
               "--device", name, "--out", str(folder)] + (["--data", str(data)] if data is not None else [])
        p = subprocess.run(cmd, cwd=HERE, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"track.py --device {name} failed: {p.stderr.strip()[-600:]}")
        s = json.loads((folder / "summary.json").read_text())
        res[key] = {"device": name, "mpjpe_mm": s["metrics"]["mpjpe_mm"], "oracle_mm": s["metrics"]["oracle_mpjpe_mm"],
                    "loop_fps": s["fps_achieved"], "wall_s": s["wall_seconds"]}
    a = np.load(out / "cpu" / "poses.npz")["joints"]
    b = np.load(out / "device" / "poses.npz")["joints"]
    apart = np.linalg.norm(a - b, axis=-1).mean(-1) * 1000  # mm, per frame
    res["joints_apart_mm"] = {"first_frame_over_1mm": int(np.argmax(apart > 1.0)) if (apart > 1.0).any() else None,
                              "median": float(np.median(apart)), "max": float(apart.max())}
    return res


def batch_section(model_path: str, device: torch.device, sequences: int, frames: int,
                  data: Path | None = None) -> dict:
    """``Tracker.track_batch`` of ``sequences`` copies of the clip at 200 particles on the CPU and
    on ``device``: frames/s in all."""
    from motionbase.model import load_model
    from motionbase.track.tracker import Tracker, TrackerSettings

    res = {}
    for key, dev in (("cpu", torch.device("cpu")), ("device", device)):
        model = load_model(model_path, device=dev, dtype=torch.float32)
        seq = _clip(model, frames, data)
        tracker = Tracker(model, TrackerSettings())

        def run():
            return tracker.track_batch([seq.masks] * sequences,
                                       [torch.Generator().manual_seed(k) for k in range(sequences)],
                                       [seq.camera] * sequences)

        t, _ = timed(run, dev, repeats=1)
        res[key] = {"device": str(dev), "seconds": t, "frames_per_s": sequences * frames / t}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--particles", type=int, nargs="+", default=[200, 1000, 10000])
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--frames", type=int, default=75)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=None, help="the CMU data folder (default: $MOTIONBASE_DATA)")
    args = ap.parse_args(argv)
    from motionbase.errors import ConfigError
    from motionbase.run import check_device

    try:
        check_device(args.device)
    except ConfigError as e:
        print(f"gpu.py: {e}", file=sys.stderr)
        return 2
    device = torch.device(args.device)
    model_path = str(HERE / args.model) if not Path(args.model).is_absolute() else args.model
    if not Path(model_path).is_file():
        print(f"gpu.py: {model_path} not found: train it first (python train.py configs/walking.yaml)", file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else str(device)
    print(f"machine: {machine()}; device: {name}\n")
    record: dict = {"machine": machine(), "device": name}

    def section(key, fn):
        try:
            record[key] = fn()
        except Exception as e:  # noqa: BLE001 - a device's failure is a result of this check
            record[key] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}
            print(f"{key}: FAILED on {name}: {type(e).__name__}: {e}\n")
        return record[key]

    lk = section("likelihood", lambda: likelihood_section(model_path, device, args.particles, args.data))
    if isinstance(lk, list):
        print("| N | CPU (compiled) evaluations/s | device evaluations/s | device / CPU | max |Δcost| | max relative |")
        print("|---:|---:|---:|---:|---:|---:|")
        for r in lk:
            print(f"| {r['particles']:,} | {r['cpu_per_s']:,.0f} | {r['device_per_s']:,.0f} | "
                  f"{r['device_per_s'] / r['cpu_per_s']:.2f} | {r['max_abs_vs_cpu']:.2e} | {r['max_rel_vs_cpu']:.2e} |")
        print(f"\n(mean cost {lk[0]['mean_cost']:.3f}; float32)\n")
    with tempfile.TemporaryDirectory() as tmp:
        tr = section("track", lambda: track_section(device, Path(tmp), args.data))
    if "error" not in tr:
        print("| `track.py --no-shaded` on | MPJPE mm | PCA-oracle floor mm | loop frames/s | wall-clock s |")
        print("|---|---:|---:|---:|---:|")
        for k, v in tr.items():
            if k != "joints_apart_mm":
                print(f"| {v['device']} | {v['mpjpe_mm']:.1f} | {v['oracle_mm']:.1f} | {v['loop_fps']:.1f} | {v['wall_s']:.1f} |")
        ja = tr["joints_apart_mm"]
        print(f"\nThe two tracks' joints apart: median {ja['median']:.2f} mm, max {ja['max']:.1f} mm; first frame "
              f"more than 1 mm apart: {ja['first_frame_over_1mm']}\n")
    bt = section("batch", lambda: batch_section(model_path, device, args.sequences, args.frames, args.data))
    if "error" not in bt:
        print(f"| {args.sequences} sequences × {args.frames} frames, 200 particles, one batch | seconds | frames/s in all |")
        print("|---|---:|---:|")
        for v in bt.values():
            print(f"| {v['device']} | {v['seconds']:.2f} | {v['frames_per_s']:.1f} |")
    if args.json is not None:
        args.json.write_text(json.dumps(record, indent=2))
    failed = [k for k in ("likelihood", "track", "batch") if isinstance(record[k], dict) and "error" in record[k]]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
