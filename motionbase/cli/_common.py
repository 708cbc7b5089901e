"""What every motionbase CLI shares: one readable line and a non-zero exit for a user's mistake."""
from __future__ import annotations

import sys
from typing import Callable, Sequence

from motionbase.errors import MotionbaseError

__all__ = ["run_cli", "EXIT_USAGE", "EXIT_ERROR"]

#: Exit status for a user error (bad config, missing file, unreadable input).
EXIT_ERROR = 2
#: Exit status argparse uses for bad command lines.
EXIT_USAGE = 2


def run_cli(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None, prog: str) -> int:
    """Run ``main(argv)``; a :class:`MotionbaseError`, missing file or Ctrl-C becomes one line on stderr."""
    try:
        return main(argv)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except (MotionbaseError, FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_ERROR
