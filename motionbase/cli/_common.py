"""What every motionbase CLI shares: one readable line and a non-zero exit for a user's mistake.

:func:`run_cli` is the only place that turns exceptions into exit statuses:

- a :class:`~motionbase.errors.MotionbaseError` (bad config, unreadable mask, corrupt checkpoint,
  …) or an ``OSError`` (missing file, no permission, disk full) prints ``PROG: error: MESSAGE`` and
  exits with :data:`EXIT_ERROR`;
- running out of memory prints ``PROG: error: out of memory …`` and exits with :data:`EXIT_ERROR`;
- Ctrl-C prints ``PROG: interrupted`` and exits with 130 (the shell's 128 + SIGINT);
- any other exception is a bug in motionbase, not the user's doing: it prints ``PROG: internal
  error: TYPE at FILE:LINE: MESSAGE`` and exits with :data:`EXIT_INTERNAL`; with the environment variable
  :data:`TRACEBACK_ENV` set to ``1`` it is re-raised instead, traceback and all.

A bad command line (an unknown option, a value of the wrong type) is such a user error too: parsers
built with :class:`OneLineParser` raise a :class:`~motionbase.errors.ConfigError` instead of printing
the usage and exiting, so it reaches the user as one line as well.

The message is always one line: line breaks inside it (a state-dict mismatch lists one key per
line, decoders print several) are joined with ``" | "``.
"""
from __future__ import annotations

import argparse
import gc
import os
import re
import sys
import time
import traceback
from typing import Callable, Sequence

from motionbase.errors import ConfigError, MotionbaseError

__all__ = ["run_cli", "one_line", "error_message", "OneLineParser", "process_seconds", "EXIT_USAGE", "EXIT_ERROR", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "TRACEBACK_ENV"]

#: Exit status for a user error (bad config, missing file, unreadable input).
EXIT_ERROR = 2
#: Exit status argparse uses for bad command lines.
EXIT_USAGE = 2
#: Exit status for an unexpected exception, i.e. a bug (``EX_SOFTWARE`` of BSD's sysexits.h).
EXIT_INTERNAL = 70
#: Exit status after Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130
#: Environment variable: ``1`` re-raises unexpected exceptions with their traceback (for debugging).
TRACEBACK_ENV = "MOTIONBASE_TRACEBACK"

_LINE_BREAK = re.compile(r"\s*[\r\n]+\s*")
_IMPORTED = time.perf_counter()


def process_seconds() -> float:
    """Wall-clock seconds since this process started (its start-up and imports included).

    Read from ``/proc/self/stat`` (the start time in clock ticks after boot) and ``/proc/uptime``;
    where they do not exist, the time since this module was imported.
    """
    try:
        with open("/proc/self/stat") as f:
            start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - _IMPORTED


def one_line(text: str) -> str:
    """``text`` with its line breaks (and the blanks around them) replaced by ``" | "``."""
    return _LINE_BREAK.sub(" | ", str(text).strip())


def error_message(e: BaseException) -> str:
    """One line for an exception: its message for a user's mistake (a
    :class:`~motionbase.errors.MotionbaseError` or an ``OSError``), else ``internal error: TYPE at
    FILE:LINE: MESSAGE``."""
    if isinstance(e, (MotionbaseError, OSError)):
        return one_line(str(e))
    frames = traceback.extract_tb(e.__traceback__)
    where = f" at {os.path.basename(frames[-1].filename)}:{frames[-1].lineno}" if frames else ""
    return f"internal error: {type(e).__name__}{where}: {one_line(str(e))}"


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are a :class:`~motionbase.errors.ConfigError` (one line,
    exit status :data:`EXIT_USAGE` through :func:`run_cli`) rather than the usage text and an exit."""

    def error(self, message: str):
        raise ConfigError(f"{message} (see {self.prog} --help)")


def run_cli(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None, prog: str) -> int:
    """Run ``main(argv)`` and return its exit status; exceptions become one line on stderr.

    See the module docstring for which exception gives which status. Run as a command (``argv``
    ``None``), the process ends right after: see :func:`_before_exit`.
    """
    try:
        return _run(main, argv, prog)
    finally:
        if argv is None:
            _before_exit()


def _before_exit() -> None:
    """Freeze the heap before a command's process exits (:func:`gc.freeze`).

    With torch, numba and plotly loaded the interpreter's teardown spent 0.9–1.6 s collecting their
    objects after every output was written (measured on 2 cores, 2026-12-18; 0.05–0.2 s frozen).
    Frozen objects are not collected again, which costs nothing in a process that is ending; every
    file a command writes is closed before it returns, so nothing waits on a finaliser.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    gc.freeze()


def _run(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None, prog: str) -> int:
    try:
        return main(argv)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (MotionbaseError, OSError) as e:
        print(f"{prog}: error: {one_line(str(e))}", file=sys.stderr)
        return EXIT_ERROR
    except MemoryError:
        print(f"{prog}: error: out of memory (try fewer frames or particles)", file=sys.stderr)
        return EXIT_ERROR
    except Exception as e:  # noqa: BLE001 - the last line of defence of a command-line program
        if os.environ.get(TRACEBACK_ENV) == "1":
            raise
        print(f"{prog}: {error_message(e)} (a bug in motionbase: please report it; set {TRACEBACK_ENV}=1 for the "
              "traceback)", file=sys.stderr)
        return EXIT_INTERNAL
