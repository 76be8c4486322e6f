"""numba's on-disk cache is stamped with the whole package: editing any cc_rl file invalidates every
cc_rl kernel (numba alone checks only the kernel's own file, and cc_rl's kernels call across files)."""

from __future__ import annotations

import shutil

from cc_rl import _numba_cache, obstacles, sb3_vec_env, scenarios
from cc_rl.envs import core


def test_every_cached_kernel_of_the_package_uses_the_package_stamp():
    kernels = [
        f
        for m in (obstacles, scenarios, core, sb3_vec_env)
        for f in vars(m).values()
        if getattr(f, "_cache", None) is not None and type(f._cache).__name__ == "FunctionCache"
    ]
    assert len(kernels) > 20  # the step, the loaders, the sampler, the SB3 collector, ...
    for f in kernels:
        loc = f._cache._impl.locator
        assert isinstance(loc, _numba_cache.PackageStampLocator), f
        # the poisoned debug build (cc_rl._nb.alloc) is part of the stamp and of the cache files' names
        assert loc.get_source_stamp() == ("cc_rl package", _numba_cache.package_stamp(), _numba_cache.POISON_MODE)
        assert ("poison" in loc.get_disambiguator()) == bool(_numba_cache.POISON_MODE)


def test_stamp_changes_with_any_package_file_and_only_with_content(tmp_path):
    root = tmp_path / "cc_rl"
    shutil.copytree(_numba_cache.PACKAGE_DIR, root, ignore=shutil.ignore_patterns("__pycache__"))
    base = _numba_cache.package_stamp(str(root))
    assert base == _numba_cache.package_stamp(str(root))
    for rel in ("obstacles.py", "envs/core.py"):  # a callee, a caller
        p = root / rel
        text = p.read_text()
        p.write_text(text + "\n# edited\n")
        assert _numba_cache.package_stamp(str(root)) != base, rel
        p.write_text(text)  # same content again (new mtime): the same stamp
        assert _numba_cache.package_stamp(str(root)) == base, rel
    (root / "extra.py").write_text("X = 1\n")
    assert _numba_cache.package_stamp(str(root)) != base


def test_functions_outside_the_package_are_left_to_numba(tmp_path):
    src = tmp_path / "user_mod.py"
    src.write_text("def f(x):\n    return x\n")
    ns: dict = {}
    exec(compile(src.read_text(), str(src), "exec"), ns)
    assert _numba_cache.PackageStampLocator.from_function(ns["f"], str(src)) is None
