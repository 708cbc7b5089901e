#!/usr/bin/env python
"""Track 3D motion in silhouettes: ``python track.py [--masks DIR | --video FILE | --trial SS_TT]`` (see motionbase.cli.track)."""
import sys

from motionbase.cli import command

if __name__ == "__main__":
    sys.exit(command("motionbase.cli.track"))
