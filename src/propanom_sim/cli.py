"""One command-line convention for every propanom tool.

- :class:`Parser` (argparse): an argument error is one line on stderr, ``PROG: error: ...
  (see --help)``, no usage dump, and exit status 2;
- :func:`run_main` runs a tool's body: a :class:`~propanom_sim.errors.UsageError` (a command
  line that asks for what the tool cannot do) exits 2, bad input (a ValueError, the project's
  errors among them, or an OSError: a file that is missing or will not do) exits 1, Ctrl-C
  130, each with one readable line on stderr and no traceback;
- every ``main`` returns its exit status (an int).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import NoReturn

from propanom_sim.errors import SchedulerError, UsageError

#: Exit statuses.
OK, BAD_INPUT, USAGE, INTERRUPTED = 0, 1, 2, 130
#: What :func:`run_main` reports as bad input (exit 1).
INPUT_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError, SchedulerError)


class Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line in one line (no usage dump), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(USAGE, f"{self.prog}: error: {message} (see --help)\n")


def fail(prog: str, error: BaseException | str) -> None:
    """Say ``error`` on stderr as the tool's one line."""
    text = str(error)
    if isinstance(error, OSError) and error.strerror and error.filename:
        text = f"{error.filename}: {error.strerror}"
    print(f"{prog}: error: {text}", file=sys.stderr)


def run_main(prog: str, body: Callable[[], int | None]) -> int:
    """Run a tool's body; its errors become one line on stderr and the exit status."""
    try:
        return int(body() or 0)
    except UsageError as exc:
        fail(prog, f"{exc} (see --help)")
        return USAGE
    except INPUT_ERRORS as exc:
        fail(prog, exc)
        return BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
