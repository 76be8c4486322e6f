"""What train.py and evaluate.py share: one-line errors for bad input, exit code 2, no traceback."""

from __future__ import annotations

import argparse
import sys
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
