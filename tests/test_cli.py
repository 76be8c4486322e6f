"""cc_rl.cli: what every command shares (one-line errors, whole-or-nothing files)."""

import argparse
import errno

import pytest

from cc_rl.cli import UserError, run_cli, write_atomic, write_text_atomic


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
    assert write_text_atomic(str(target), "newer") == target  # the text writer every result file goes through
    assert target.read_text() == "newer" and sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def _staged(out, text):
    from cc_rl.cli import StagedOutput

    st = StagedOutput(out, ["episodes.csv"], "test")
    st.path("episodes.csv").write_text(text)
    st.finished("episodes.csv")
    return st


def test_replacing_results_is_one_atomic_swap_so_a_kill_never_hides_them(tmp_path, monkeypatch):
    """A kill during the commit leaves out/ with either the old or the new results, never missing
    (before: between two renames the old ones sat in .out.old-<pid> until the next run)."""
    import shutil

    from cc_rl import cli

    out = tmp_path / "res"
    _staged(out, "old").commit()

    def killed(path, *a, **k):
        raise KeyboardInterrupt  # the process dies right after the swap

    probe_a, probe_b = tmp_path / "probe-a", tmp_path / "probe-b"
    probe_a.mkdir()
    probe_b.mkdir()
    (probe_a / "a").touch()
    if not cli.exchange_paths(probe_a, probe_b):
        pytest.skip("no renameat2(RENAME_EXCHANGE) on this system")
    assert (probe_b / "a").exists() and not (probe_a / "a").exists()  # swapped
    st = _staged(out, "new")
    monkeypatch.setattr(shutil, "rmtree", killed)
    with pytest.raises(KeyboardInterrupt):
        st.commit()
    monkeypatch.undo()
    st._unlock_output()  # (a dead process's lock goes with it)
    assert (out / "episodes.csv").read_text() == "new"  # in place at once
    assert not list(tmp_path.glob(".res.old-*"))
    _staged(out, "newer").commit()  # the next run removes the old results the kill left behind
    assert (out / "episodes.csv").read_text() == "newer" and not (tmp_path / "res.incomplete").exists()


def test_without_an_atomic_swap_the_two_renames_still_replace_the_results(tmp_path, monkeypatch):
    from cc_rl import cli

    out = tmp_path / "res"
    _staged(out, "old").commit()
    monkeypatch.setattr(cli, "exchange_paths", lambda a, b: False)
    _staged(out, "new").commit()
    assert (out / "episodes.csv").read_text() == "new" and not list(tmp_path.glob(".res.old-*"))
