"""Command-line entry points (``train.py`` and ``track.py`` are thin shims over these).

A command's process starts through :func:`command`: its modules are imported with the cyclic
garbage collector paused, and their objects frozen (:func:`gc.freeze`) before the command runs.
torch, numba and the rest create a few hundred thousand objects on import that live as long as
the process; the collector's full passes over them while they were being imported took 0.3 s of
``track.py``'s start-up (four passes of 0.02–0.13 s, measured on 2 cores, 2026-12-25), and frozen
they are not traversed again. Objects made afterwards are collected as usual.
"""
from __future__ import annotations

import gc
import importlib

__all__ = ["command", "track_command", "train_command", "batch_command"]


def command(module: str) -> int:
    """Import ``module`` (its imports with the collector paused, then frozen) and run its ``main()``;
    returns the exit status."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        main = importlib.import_module(module).main
    finally:
        gc.freeze()
        if was_enabled:
            gc.enable()
    return main()


def track_command() -> int:
    """``motionbase-track``: :func:`motionbase.cli.track.main`."""
    return command("motionbase.cli.track")


def train_command() -> int:
    """``motionbase-train``: :func:`motionbase.cli.train.main`."""
    return command("motionbase.cli.train")


def batch_command() -> int:
    """``motionbase-batch``: :func:`motionbase.batch.__main__.main`."""
    return command("motionbase.batch.__main__")
