"""``python -m motionbase.eval CONFIG [key=value ...]``: the accuracy benchmark (see motionbase.eval.bench)."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from motionbase.cli._common import run_cli


def _main(argv: Sequence[str] | None) -> int:
    from motionbase.eval.bench import load_eval_config, run_benchmark

    ap = argparse.ArgumentParser(prog="python -m motionbase.eval", description="Accuracy benchmark of motionbase.")
    ap.add_argument("config", help="YAML, e.g. configs/eval.yaml (configs/eval_ci.yaml: the reduced CI setting)")
    ap.add_argument("overrides", nargs="*", metavar="key=value")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_intermixed_args(argv)
    cfg = load_eval_config(args.config, args.overrides)
    res = run_benchmark(cfg, progress=not args.no_progress and sys.stderr.isatty())
    print(f"motionbase.eval: {len(res['synthetic'])} synthetic runs, {len(res['real'])} real sequences in "
          f"{res['seconds']:.0f} s; report: {cfg.output}/report.md")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "motionbase.eval")


if __name__ == "__main__":
    sys.exit(main())
