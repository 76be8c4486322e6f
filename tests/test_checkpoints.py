"""cc_rl.experiments.checkpoints: what a killed writer leaves behind is cleaned, and nothing grows without bound."""

import subprocess
import sys

from cc_rl.experiments import checkpoints


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temporary_files_of_dead_writers_are_removed_and_a_live_writers_kept(tmp_path):
    dead = _dead_pid()
    left = tmp_path / f".tmp{dead}_best_model.zip"  # a validation killed while saving its best model
    live = tmp_path / ".tmp1_evaluations.json"  # pid 1 runs: its write may be in progress
    done = tmp_path / "best_model.zip"
    for f in (left, live, done):
        f.write_text("x")
    assert checkpoints.clean_stale(tmp_path) == [left]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, done.name])


def test_checkpoints_set_aside_are_pruned_to_the_newest_kept_sets(tmp_path):
    for n in (100, 200, 300, 400, 500):
        checkpoints.model_path(tmp_path, n).write_text("zip")
        checkpoints.vecnormalize_path(tmp_path, n).write_text("pkl")
    dest = checkpoints.set_aside(tmp_path, [300, 400, 500], keep=2)
    assert [n for n, _ in checkpoints.checkpoints(dest)] == [500, 400]
    assert not checkpoints.vecnormalize_path(dest, 300).exists()  # its companion went with it
    assert [n for n, _ in checkpoints.checkpoints(tmp_path)] == [200, 100]  # the kept sets stay where they were
    checkpoints.model_path(tmp_path, 600).write_text("zip")  # a later resume passes over another one
    checkpoints.set_aside(tmp_path, [600], keep=2)
    assert [n for n, _ in checkpoints.checkpoints(dest)] == [600, 500]
