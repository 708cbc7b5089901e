"""``python -m motionbase.batch --model M --out OUT INPUT…``: track many inputs (see :mod:`motionbase.batch`)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

from motionbase.batch import DEFAULT_BATCH_SIZE, ENGINES, read_input_list, run_batch
from motionbase.cli.track import add_tracking_options, tracking_argv
from motionbase.cli._common import EXIT_ERROR, OneLineParser, run_cli
from motionbase.errors import ConfigError

__all__ = ["main"]


def _parser() -> OneLineParser:
    p = OneLineParser(prog="python -m motionbase.batch",
                      description="Track many silhouette sequences (mask folders or videos) with one model: one "
                                  "output folder per input as track.py writes it, and OUT/batch.json. Resumable: "
                                  "run it again to finish an interrupted batch.")
    p.add_argument("inputs", nargs="*", type=Path, metavar="INPUT", help="mask folders or video files")
    p.add_argument("--model", type=Path, required=True, help="trained model or bank of activities")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--list", type=Path, metavar="FILE", help="a file of inputs, one a line (also read)")
    p.add_argument("--engine", default="local", choices=ENGINES,
                   help="local: a process pool on this machine (default); dask or ray: a cluster's workers")
    p.add_argument("--address", help="the cluster's scheduler (dask: tcp://host:port, ray: host:port); default: "
                                     "start one on this machine for the batch")
    p.add_argument("--workers", type=int, help="parallel workers of the pool or local cluster (default: the cores)")
    p.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE,
                   help=f"inputs a worker tracks in one batch of the filter (default {DEFAULT_BATCH_SIZE})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_tracking_options(p.add_argument_group("tracking (as track.py's)"))
    return p


def _main(argv: Sequence[str] | None) -> int:
    args = _parser().parse_args(argv)
    track_options = tracking_argv(args)
    inputs = list(args.inputs) + (read_input_list(args.list) if args.list else [])
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    res = run_batch(args.model, inputs, args.out, track_options, args.engine, args.address, args.workers,
                    args.batch_size, progress=not args.no_progress and sys.stderr.isatty())
    total = res.done + res.skipped + res.failed
    print(f"batch: {res.done} tracked, {res.skipped} already done, {res.failed} failed of {total} inputs in "
          f"{res.seconds:.1f} s; record in {res.record}")
    if res.failed:
        print(f"python -m motionbase.batch: error: {res.failed} of {total} inputs failed (their errors in "
              f"{res.record})", file=sys.stderr)
        return EXIT_ERROR
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "python -m motionbase.batch")


if __name__ == "__main__":
    sys.exit(main())
