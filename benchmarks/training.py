"""Training time per stage for one trial and for the 5-subject walking model.

    python benchmarks/training.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.config import load_config  # noqa: E402
from motionbase.training import train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    print(f"machine: {machine()}\n")
    runs = [
        ("one trial (16_15)", load_config(ROOT / "configs/walking.yaml", ["data.trials=[16_15]"])),
        ("walking (5 trials of subject 16)", load_config(ROOT / "configs/walking.yaml")),
        ("5 subjects (02, 05, 07, 16, 35)", load_config(ROOT / "configs/walking_5subjects.yaml")),
    ]
    results = []
    for name, cfg in runs:
        train(cfg, progress=False)  # warm-up (imports, caches)
        t0 = time.perf_counter()
        res = train(cfg, progress=False)
        results.append((name, res.report, time.perf_counter() - t0))
    stages = list(results[0][1]["timings_s"])
    print("| model | frames | " + " | ".join(stages) + " | total s |")
    print("|---|---:|" + "---:|" * (len(stages) + 1))
    for name, rep, total in results:
        print(f"| {name} | {rep['model']['frames']} | " + " | ".join(f"{rep['timings_s'][s]:.3f}" for s in stages)
              + f" | {total:.2f} |")


if __name__ == "__main__":
    main()
