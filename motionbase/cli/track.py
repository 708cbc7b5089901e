"""``python track.py``: recover 3D motion from a silhouette sequence."""
from __future__ import annotations

import argparse
from typing import Sequence

from motionbase.cli._common import run_cli

DESCRIPTION = (
    "Track 3D human motion in a monocular silhouette sequence (masks, video or a rendered CMU trial) "
    "with a trained motion model and a particle filter."
)


def _main(argv: Sequence[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="track.py", description=DESCRIPTION)
    parser.parse_args(argv)
    print(f"track.py: {DESCRIPTION}")
    print("track.py: tracking is not available in this version of motionbase yet.")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "track.py")
