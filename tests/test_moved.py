"""The modules that moved into the layered packages keep their old import paths (cc_rl/_moved.py):
the same module object, a DeprecationWarning from code, ``python -m`` with the old name, and the
published model zips that pickled ``cc_rl.lagrangian.DualAscent``."""

from __future__ import annotations

import base64
import importlib
import importlib.util
import json
import pickle
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import pytest

import cc_rl  # noqa: F401 (installs the finder)
from cc_rl._moved import MOVED, new_name

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("old", sorted(MOVED))
def test_every_old_name_is_the_new_module_itself(old):
    new = importlib.import_module(f"{MOVED[old]}.{old}")
    sys.modules.pop(f"cc_rl.{old}", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(f"cc_rl.{old}")
    assert mod is new and mod.__spec__.name == new.__name__  # its own spec kept (runpy and find_spec read it)
    assert [str(w.message) for w in caught if w.category is DeprecationWarning] == [
        f"cc_rl.{old} moved to {new.__name__}; the old name goes in cc_rl 3.0"
    ]


def test_a_submodule_of_a_moved_package_maps_to_its_new_home_and_other_names_do_not():
    assert new_name("cc_rl.sweep.spec") == "cc_rl.experiments.sweep.spec"
    assert new_name("cc_rl.policies") is None and new_name("cc_rl.envs.core") is None and new_name("numpy.linalg") is None
    import cc_rl.experiments.sweep.spec as spec

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from cc_rl.sweep import spec as old_spec  # type: ignore[import-not-found]
    assert old_spec is spec


def test_an_unknown_old_looking_name_is_still_an_import_error():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("cc_rl.sweep.no_such_module")
    assert importlib.util.find_spec("cc_rl.no_such_module") is None


def test_a_published_constrained_model_unpickles_its_dual_ascent_from_the_old_path():
    from cc_rl.experiments.lagrangian import DualAscent

    pickled = []
    for path in sorted((ROOT / "baselines").glob("models-*/*/model.zip")):
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        if "lagrange" in data:
            pickled.append(base64.b64decode(data["lagrange"][":serialized:"]))
    assert len(pickled) >= 6, "the published constrained models are part of the checkout"
    raw = pickled[0]
    assert b"cc_rl.lagrangian" in raw  # pickled before the move
    assert all(isinstance(pickle.loads(r), DualAscent) for r in pickled)


@pytest.mark.parametrize("old, usage", [("cc_rl.learnability", "usage:"), ("cc_rl.sweep", "usage:")])
def test_the_old_command_names_still_run_with_python_dash_m(old, usage):
    r = subprocess.run([sys.executable, "-m", old, "--help"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    assert usage in r.stdout
    assert "DeprecationWarning" not in r.stderr


def test_the_policies_public_names_are_listed_once_and_the_2_3_re_exports_still_answer():
    import cc_rl.policies as policies
    from cc_rl import config, seeds

    assert sorted(policies.__all__) == sorted(policies._HOMES)  # the literal list documentation tools read
    for name in policies.__all__:
        assert getattr(policies, name) is getattr(importlib.import_module(f"cc_rl.policies.{policies._HOMES[name]}"), name)
    with pytest.warns(DeprecationWarning, match="cc_rl.policies.eval_seeds is cc_rl.seeds.eval_seeds"):
        assert policies.eval_seeds is seeds.eval_seeds
    with pytest.warns(DeprecationWarning, match="load_tuned_planner"):
        assert policies.load_tuned_planner is config.load_tuned_planner
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = policies.nope


@pytest.mark.parametrize("old", ["cc_rl.sweep", "cc_rl.evaluate"])
def test_running_an_old_package_name_does_not_warn_even_when_warnings_are_errors(old):
    r = subprocess.run(
        [sys.executable, "-W", "error::DeprecationWarning", "-m", old, "--help"], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout


def test_the_moved_modules_still_find_the_checkout_from_any_working_directory(tmp_path):
    """The evaluator reads baselines/ and the trainer records the git commit relative to their own files,
    which moved one folder down: run from elsewhere, they must still name the checkout, not cc_rl/."""
    code = "from cc_rl.experiments.evaluate import specs; from cc_rl.experiments import train; print(specs.ROOT); print(train.ROOT)"
    env = {**__import__("os").environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == [str(ROOT), str(ROOT)]
