"""What train.py and evaluate.py share: one-line errors for bad input, exit code 2, no traceback."""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path
from typing import Any, Callable, List, Optional, Sequence, Union


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


#: errnos of a full, over-quota or read-only disk: one line from :func:`run_cli`, not a traceback
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


def run_cli(
    parser: argparse.ArgumentParser, run: Callable[[argparse.Namespace, List[str]], int], argv: Optional[Sequence[str]] = None
) -> int:
    """Parse ``argv`` (default: the command line) and call ``run(args, argv)``; a :class:`UserError`
    becomes ``error: <message>`` on stderr and exit code 2."""
    args = parser.parse_args(argv)
    try:
        return run(args, list(sys.argv[1:] if argv is None else argv))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in DISK_ERRNOS:
            raise  # anything else is a bug to see whole
        where = f"{e.filename}: " if e.filename else ""
        print(
            f"error: {where}{e.strerror or e} (files are written whole or not at all: what was complete before is kept; "
            "free the space and rerun, or --resume a training run)",
            file=sys.stderr,
        )
        return 2


def parse_args_or_error(parser: argparse.ArgumentParser, argv: Sequence[str], what: str, fallback: str) -> argparse.Namespace:
    """``parser.parse_args(argv)`` for a check made on another command's behalf (the sweep's, before any
    run starts): argparse's usage text is kept off stderr, and a refusal is a UserError
    ``"<what>: <argparse's reason>"`` (``fallback`` when it gave none)."""
    import contextlib
    import io

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(list(argv))
    except SystemExit:
        why = err.getvalue().strip().splitlines()
        raise UserError(f"{what}: {why[-1] if why else fallback}") from None


def first_line(e: BaseException) -> str:
    """The first line of ``e``'s message (surrounding blank lines dropped), or its type's name when it has
    none: an error from a library, reported in one line."""
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def write_atomic(path: Path, save: Callable[[str], Any]) -> Path:
    """Write a file whole or not at all: ``save(tmp)`` writes it under a temporary name beside
    ``path`` (``.tmp<pid>_<name>``, the name :func:`cc_rl.experiments.checkpoints.clean_stale` recognises), then
    ``os.replace`` puts it in place. Returns ``path``."""
    path = Path(path)
    tmp = path.with_name(f".tmp{os.getpid()}_{path.name}")
    try:
        save(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a partial file (a full disk, an interrupt) is not left behind
        raise
    return path


def write_text_atomic(path: Union[str, Path], text: str) -> Path:
    """Write ``text`` to ``path`` whole or not at all (:func:`write_atomic`). Returns ``path``."""
    return write_atomic(Path(path), lambda tmp: Path(tmp).write_text(text))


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


class FileLock:
    """An exclusive ``fcntl.flock`` on the file ``path`` (created; it holds this process's pid) until
    :meth:`release` or the end of the process. ``busy``: the message when another process holds it
    (RuntimeError, with that process's pid)."""

    def __init__(self, path: Path, busy: str) -> None:
        import fcntl

        self.path = Path(path)
        self._fh = open(self.path, "a+")
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._fh.seek(0)
            other = self._fh.read().strip() or "?"
            self._fh.close()
            raise RuntimeError(f"{busy} (pid {other})") from None
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(str(os.getpid()))
        self._fh.flush()

    def release(self, remove: bool = True) -> None:
        """Unlock and (``remove``) delete the lock file; idempotent."""
        if self._fh.closed:
            return
        if remove:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        self._fh.close()  # closing releases the flock


def exchange_paths(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False, with
    nothing changed, where the system or file system has no such call."""
    import ctypes

    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0


class StagedOutput:
    """A results folder written whole or not at all.

    Files go to ``<out>.incomplete/`` while the work runs; :meth:`commit` renames that folder to
    ``out`` (the previous ``out`` is moved aside first and deleted after). Until then the staging
    folder holds ``INCOMPLETE.txt``, naming the command, the parts written and the parts missing. A run
    killed at any point therefore leaves ``out`` as it was (the previous complete results, or nothing)
    and a staging folder that says what it lacks; the next run replaces that folder.
    """

    MARKER = "INCOMPLETE.txt"
    #: Files that mark a folder as this tool's results (an existing ``out`` without any is refused).
    OWN = ("episodes.csv", "aggregate.json")

    def __init__(self, out: Path, parts: List[str], command: str) -> None:
        import shutil

        self.out = Path(out).resolve()  # ".", "..", a symlink: the real folder, with a name
        if self.out.exists() and not self.out.is_dir():
            raise UserError(f"output folder {self.out} exists and is not a folder")
        if self.out == self.out.parent:
            raise UserError(f"output folder {self.out} is a filesystem root: give a folder to write the results into")
        if self.out.is_dir() and any(self.out.iterdir()) and not any((self.out / f).is_file() for f in self.OWN):
            raise UserError(
                f"output folder {self.out} holds other files and no results of this tool; it would be replaced "
                "whole: give a new folder or a results folder"
            )
        self.stage = self.out.with_name(self.out.name + ".incomplete")
        check_writable(self.out.parent)  # the renames happen there
        self._lock_output()  # before anything is moved or removed: the staging folder may be another run's
        for old in sorted(self.out.parent.glob(f".{self.out.name}.old-*")):
            if not self.out.exists():  # a run died between its two renames: put the previous results back
                os.rename(old, self.out)
                print(f"restored {self.out} from {old.name} (left by a run that stopped while replacing it)", file=sys.stderr)
            else:  # a run died after replacing them, before deleting the older ones
                shutil.rmtree(old, ignore_errors=True)
        if self.stage.exists():
            print(f"removing {self.stage} (left by an evaluation that did not finish)", file=sys.stderr)
            shutil.rmtree(self.stage)
        check_writable(self.stage)
        self.done: List[str] = []
        self.parts, self.command = list(parts), command
        self._mark()

    def _lock_output(self) -> None:
        """Hold ``.<out>.lock`` beside ``out`` until :meth:`commit` or :meth:`discard`: a second run
        writing the same ``out`` is refused instead of deleting this one's staging folder."""
        try:
            self._lock = FileLock(self.out.with_name(f".{self.out.name}.lock"), f"output folder {self.out} is being written by another run")
        except RuntimeError as e:
            raise UserError(f"{e}; wait for it or give another --out") from None

    def _unlock_output(self) -> None:
        self._lock.release()

    def path(self, name: str) -> Path:
        """Where to write the file ``name`` of the results."""
        return self.stage / name

    def finished(self, part: str) -> None:
        """Record that ``part`` (one of ``parts``) is written."""
        self.done.append(part)
        self._mark()

    def _mark(self) -> None:
        missing = [p for p in self.parts if p not in self.done]
        text = (
            f"This folder is the unfinished output of: {self.command}\n"
            f"written: {', '.join(self.done) or 'nothing yet'}\nmissing: {', '.join(missing) or 'nothing'}\n"
        )
        write_text_atomic(self.stage / self.MARKER, text)

    def discard(self) -> None:
        """Remove the staging folder (the run stopped on bad input: no results, and nothing to finish)."""
        import shutil

        shutil.rmtree(self.stage, ignore_errors=True)
        self._unlock_output()

    def commit(self) -> Path:
        """Replace ``out`` by the finished results; returns ``out``."""
        import shutil

        (self.stage / self.MARKER).unlink()
        if self.out.exists() and exchange_paths(self.stage, self.out):
            # one atomic swap: ``out`` is never missing; the staging name now holds the old results
            # (a kill before they are removed leaves them there, and the next run removes them)
            shutil.rmtree(self.stage)
        else:  # no atomic exchange here: two renames, undone by the next run if a kill falls between
            old = self.out.with_name(f".{self.out.name}.old-{os.getpid()}")
            if self.out.exists():
                os.rename(self.out, old)
            os.rename(self.stage, self.out)
            if old.exists():
                shutil.rmtree(old)
        self._unlock_output()
        return self.out
