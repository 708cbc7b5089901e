"""``python train.py CONFIG [key=value ...]``: learn a motion model from CMU motion capture."""
from __future__ import annotations

import argparse
from typing import Sequence

from motionbase.cli._common import run_cli

DESCRIPTION = (
    "Learn a motion model (PCA base space, motion phases, mixture prior, AR(2) dynamics) "
    "from CMU motion capture, as configured by a YAML file."
)


def _main(argv: Sequence[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="train.py", description=DESCRIPTION)
    parser.add_argument("config", nargs="?", help="YAML config, e.g. configs/walking.yaml")
    parser.add_argument("overrides", nargs="*", help="key=value overrides")
    args = parser.parse_args(argv)
    print(f"train.py: {DESCRIPTION}")
    print("train.py: training is not available in this version of motionbase yet.")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "train.py")
