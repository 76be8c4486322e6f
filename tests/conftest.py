"""What the whole suite shares: the repository root, a runner for the repository's commands in a
fresh process, and the ``slow`` marker (``pytest -m "not slow"`` is the quick loop; CI runs all)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Callable

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run_command(*args: str, timeout: float = 600, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """``python ARGS...`` (a script of the repository, e.g. ``train.py``, or ``-m module``) in a fresh
    process from ``cwd``, its output captured as text. The timeout is a hang guard: a cold numba
    cache on a loaded machine takes minutes."""
    first = str(ROOT / args[0]) if args and args[0].endswith(".py") else args[0]
    return subprocess.run([sys.executable, first, *args[1:]], capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture
def cli() -> Callable[..., subprocess.CompletedProcess]:
    """:func:`run_command`: ``cli("train.py", "--algo", "sac", ...)``."""
    return run_command


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: takes more than ~20 s on a 2-core machine (deselect with -m 'not slow')")
