"""Command-line entry points (``train.py`` and ``track.py`` are thin shims over these)."""
