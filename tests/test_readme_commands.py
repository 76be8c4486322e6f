"""Every cc_rl command the READMEs show is one its parser accepts, as written.

The commands are read from the code blocks and the inline code of README.md, baselines/README.md and
docs/results.md
(``python ...``, ``.venv/bin/python ...``): each is handed to the argument parser of the module it
names, in this process, and stopped right after parsing (nothing trains or writes). Commands that are
cheap to run whole (``--dry-run``, ``--help``) run whole, in a subprocess. A flag renamed, a required
argument the README omits, or a module that moved fails here, not in a newcomer's first hour.
"""

from __future__ import annotations

import argparse
import re
import runpy
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Iterator, List, Tuple

import pytest

ROOT = Path(__file__).resolve().parent.parent
READMES = [ROOT / "README.md", ROOT / "baselines" / "README.md", ROOT / "docs" / "results.md"]
SCRIPTS = {"train.py": "cc_rl.experiments.train", "evaluate.py": "cc_rl.experiments.evaluate"}


def _python_commands(text: str) -> Iterator[List[str]]:
    """The argument lists after ``python`` of every shell line in ``text``'s code blocks and spans."""
    blocks = re.findall(r"```(\w*)\n(.*?)```", text, re.S)
    lines = [ln for lang, body in blocks if lang in ("", "bash", "sh") for ln in body.replace("\\\n", " ").splitlines()]
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    lines += re.findall(r"`((?:\.venv/bin/)?python3? [^`]+)`", prose)
    for line in lines:
        try:
            toks = shlex.split(line, comments=True)
        except ValueError:
            continue  # not shell (a formula, a tree)
        part: List[str] = []
        for t in toks + [";"]:
            if t in ("&&", ";", "|", "||"):
                while part and re.fullmatch(r"[A-Z_]+=.*", part[0]):
                    part.pop(0)  # VAR=value prefixes
                if part and Path(part[0]).name in ("python", "python3"):
                    args = part[1:]
                    if ">" in args:
                        args = args[: args.index(">")]
                    yield args
                part = []
            else:
                part.append(t)


def _cases() -> List[Tuple[str, List[str]]]:
    out = []
    for md in READMES:
        for args in _python_commands(md.read_text()):
            if args[:1] == ["-m"] and not args[1].startswith("cc_rl"):
                continue  # python -m venv / pip
            out.append((md.relative_to(ROOT).as_posix(), args))
    return out


CASES = _cases()


def test_the_readmes_show_cc_rl_commands():
    assert len(CASES) >= 15 and any(a[:1] == ["train.py"] for _, a in CASES)


class _Parsed(BaseException):
    """Raised right after a parser accepted the arguments (a BaseException: no CLI wrapper turns it into an error)."""


@pytest.mark.parametrize("where, args", CASES, ids=[f"{w}: {' '.join(a)[:70]}" for w, a in CASES])
def test_a_readme_command_is_accepted_as_written(where, args, monkeypatch, tmp_path):
    if "--dry-run" in args or "--help" in args or "-h" in args:
        r = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{where}: python {' '.join(args)}\n{r.stderr[-1500:]}"
        return
    if args[0] == "-m":
        module, rest = args[1], args[2:]
    elif args[0] in SCRIPTS:
        module, rest = SCRIPTS[args[0]], args[1:]
    else:
        script = ROOT / args[0]
        assert script.is_file(), f"{where}: python {args[0]}: no such script"
        module, rest = None, args[1:]
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, a=None, namespace=None):
        original(self, a, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "argv", [args[0], *rest])
    with pytest.raises(_Parsed):
        try:
            if module is None:
                runpy.run_path(str(ROOT / args[0]), run_name="__main__")
            else:
                runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as e:
            pytest.fail(f"{where}: python {' '.join(args)} exits {e.code} while parsing its arguments")
