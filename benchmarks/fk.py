"""Forward-kinematics throughput (poses/s) at several batch sizes: the bone-level FK (default; its
compiled kernel, which the CPU takes without autograd, and its torch path) and the
pytorch-kinematics chain, against the numpy reference loop.

    python benchmarks/fk.py [--subject 16] [--repeats 5]

Prints a Markdown table for docs/benchmarks/speed.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import best_of, machine  # noqa: E402

from motionbase.mocap import load_amc, load_asf  # noqa: E402
from motionbase.mocap.cmu import data_root  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="16")
    ap.add_argument("--trial", default="16_15")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    root = data_root()
    asf = root / "subjects" / args.subject / f"{args.subject}.asf"
    amc = root / "subjects" / args.subject / f"{args.trial}.amc"
    skel = load_asf(asf)
    poses = load_amc(amc, skel).poses

    from tests._ref.numpy_fk import fk_frame, read_amc_frames, read_asf_minimal

    frames = read_amc_frames(amc, 50)
    parsed = read_asf_minimal(asf)
    t_ref = best_of(lambda: [fk_frame(parsed, f) for f in frames], 3) / len(frames)

    print(f"machine: {machine()}")
    print(f"numpy per-pose reference loop: {1 / t_ref:,.0f} poses/s\n")
    print("| B | levels compiled float32 poses/s | compiled float64 | levels torch float32 | torch float64 "
          "| chain float32 | chain float64 | compiled / torch (float32) | compiled / chain (float32) "
          "| compiled float32 / numpy loop |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for B in (1, 100, 1000, 10000):
        idx = torch.arange(B) % poses.shape[0]
        row = {}
        for name, method, backend in (("compiled", "levels", "compiled"), ("torch", "levels", "torch"), ("chain", "chain", "auto")):
            for dt in (torch.float32, torch.float64):
                s = skel.to(dt)
                x = poses[idx].to(dt)
                with torch.no_grad():
                    t = best_of(lambda: s.forward_kinematics(x, method=method, backend=backend), args.repeats)
                row[name, dt] = B / t
        c32, c64 = row["compiled", torch.float32], row["compiled", torch.float64]
        t32, t64 = row["torch", torch.float32], row["torch", torch.float64]
        ch32, ch64 = row["chain", torch.float32], row["chain", torch.float64]
        print(f"| {B} | {c32:,.0f} | {c64:,.0f} | {t32:,.0f} | {t64:,.0f} | {ch32:,.0f} | {ch64:,.0f} | "
              f"{c32 / t32:.2f}× | {c32 / ch32:.2f}× | {c32 * t_ref:,.1f}× |")


if __name__ == "__main__":
    main()
