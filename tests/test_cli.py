"""cc_rl.cli: what every command shares (one-line errors, whole-or-nothing files)."""

import argparse
import errno

import pytest

from cc_rl.cli import UserError, run_cli, write_atomic


def _parser():
    return argparse.ArgumentParser(prog="x")


def test_a_full_disk_is_one_line_naming_the_file(capsys):
    def run(args, argv):
        raise OSError(errno.ENOSPC, "No space left on device", "runs/x/evaluations.json")

    assert run_cli(_parser(), run, []) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: runs/x/evaluations.json: No space left on device") and len(err.splitlines()) == 1


def test_other_os_errors_and_bugs_keep_their_traceback():
    def run(args, argv):
        raise OSError(errno.EBADF, "Bad file descriptor")

    with pytest.raises(OSError):
        run_cli(_parser(), run, [])


def test_a_user_error_is_one_line(capsys):
    def run(args, argv):
        raise UserError("--episodes must be >= 1")

    assert run_cli(_parser(), run, []) == 2
    assert capsys.readouterr().err == "error: --episodes must be >= 1\n"


def test_a_write_that_fails_leaves_the_old_file_and_no_partial_one(tmp_path):
    target = tmp_path / "results.json"
    target.write_text("old")

    def save(tmp):
        with open(tmp, "w") as f:
            f.write("half")
        raise OSError(errno.ENOSPC, "No space left on device", tmp)

    with pytest.raises(OSError):
        write_atomic(target, save)
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
    write_atomic(target, lambda tmp: open(tmp, "w").write("new"))
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
