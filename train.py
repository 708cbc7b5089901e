#!/usr/bin/env python
"""Train a motion model: ``python train.py configs/walking.yaml [key=value ...]`` (see motionbase.cli.train)."""
import sys

from motionbase.cli import command

if __name__ == "__main__":
    sys.exit(command("motionbase.cli.train"))
