"""What train.py and evaluate.py share: one-line errors for bad input, exit code 2, no traceback."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Callable, List, Optional, Sequence


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def run_cli(parser: argparse.ArgumentParser, run: Callable[[argparse.Namespace, List[str]], int], argv: Optional[Sequence[str]] = None) -> int:
    """Parse ``argv`` (default: the command line) and call ``run(args, argv)``; a :class:`UserError`
    becomes ``error: <message>`` on stderr and exit code 2."""
    args = parser.parse_args(argv)
    try:
        return run(args, list(sys.argv[1:] if argv is None else argv))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def check_writable(folder: Path) -> None:
    """Create ``folder`` if needed and check that a file can be written in it; UserError otherwise.
    Called before the work, so that nothing is lost to a read-only or uncreatable folder at the end."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write_test_{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UserError(f"output folder {folder} is not writable: {e.strerror or type(e).__name__}") from None
