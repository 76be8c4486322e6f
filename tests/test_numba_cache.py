"""numba's on-disk cache is stamped with every file compiled code can see: editing one invalidates
every cc_rl kernel (numba alone checks only the kernel's own file, and cc_rl's kernels call across
files); editing any other file keeps the cache."""

from __future__ import annotations

import ast
import os
import shutil

from cc_rl import _numba_cache, scenarios
from cc_rl.envs import core
from cc_rl.experiments import sb3_vec_env
from cc_rl.reference import obstacles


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
        assert loc.get_source_stamp() == ("cc_rl package", _numba_cache.package_stamp(), _numba_cache.POISON_BUILD)
        assert ("poison" in loc.get_disambiguator()) == bool(_numba_cache.POISON_MODE)


def _closure_read_with_ast(root):
    """The modules with compiled code and their top-level imports, transitively, with their packages:
    what :func:`cc_rl._numba_cache.stamped_files` finds with a regular expression, read with ``ast``
    (an import in a top-level ``if`` or ``try`` counts; one in a function or class, or under ``if TYPE_CHECKING``, does not)."""
    paths = {}
    for d, _, files in os.walk(root):
        for f in files:
            if f.endswith(".py") and "__pycache__" not in d:
                rel = os.path.relpath(os.path.join(d, f), os.path.dirname(root))[:-3].split(os.sep)
                paths[".".join(rel[:-1] if rel[-1] == "__init__" else rel)] = os.path.join(d, f)
    deps = {}
    for mod, path in paths.items():
        found = set()
        for node in ast.parse(open(path).read()).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
                continue  # never runs: what a type checker reads, no kernel sees
            for sub in ast.walk(node):
                if isinstance(sub, ast.Import):
                    found.update(a.name for a in sub.names)
                elif isinstance(sub, ast.ImportFrom):
                    assert sub.level == 0, f"{mod}: a relative import (the stamp's scan reads absolute ones)"
                    found.add(sub.module)
                    found.update(f"{sub.module}.{a.name}" for a in sub.names if f"{sub.module}.{a.name}" in paths)
        deps[mod] = found
    todo = [m for m, d in deps.items() if any(x.split(".")[0] == "numba" or x == "cc_rl._nb.jit" for x in d)]
    seen = set()
    while todo:
        m = todo.pop()
        if m in paths and m not in seen:
            seen.add(m)
            todo += [".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 1)] + sorted(deps[m])
    return sorted(paths[m] for m in seen)


def test_the_stamp_covers_exactly_what_compiled_code_can_see():
    files = _numba_cache.stamped_files()
    assert files == _closure_read_with_ast(_numba_cache.PACKAGE_DIR)
    rel = {os.path.relpath(p, _numba_cache.PACKAGE_DIR) for p in files}
    assert {"envs/core.py", "reference/obstacles.py", "scenarios/schema.py", "_nb/layouts.py", "config.py", "__init__.py"} <= rel
    assert not rel & {"experiments/train.py", "experiments/evaluate/command.py", "policies/registry.py", "policies/tuner.py"}
    assert not rel & {"experiments/dagger.py", "experiments/run.py", "experiments/sweep/spec.py"}


def test_stamp_changes_with_what_compiled_code_can_see_and_only_with_content(tmp_path):
    root = tmp_path / "cc_rl"
    shutil.copytree(_numba_cache.PACKAGE_DIR, root, ignore=shutil.ignore_patterns("__pycache__"))
    base = _numba_cache.package_stamp(str(root))
    assert base == _numba_cache.package_stamp(str(root))
    for rel in ("reference/obstacles.py", "envs/core.py", "scenarios/schema.py"):  # a callee, a caller, constants a kernel reads
        p = root / rel
        text = p.read_text()
        p.write_text(text + "\n# edited\n")
        assert _numba_cache.package_stamp(str(root)) != base, rel
        p.write_text(text)  # same content again (new mtime): the same stamp
        assert _numba_cache.package_stamp(str(root)) == base, rel
    for rel in ("experiments/evaluate/command.py", "policies/registry.py", "experiments/train.py"):  # no kernel can see them
        p = root / rel
        p.write_text(p.read_text() + "\n# edited\n")
        assert _numba_cache.package_stamp(str(root)) == base, rel
    (root / "extra.py").write_text("X = 1\n")  # imported by nothing compiled
    assert _numba_cache.package_stamp(str(root)) == base
    (root / "kernels.py").write_text("from cc_rl._nb.jit import jit_kernel\n")  # new compiled code
    assert _numba_cache.package_stamp(str(root)) != base
    (root / "kernels.py").write_text("from cc_rl._nb.jit import jit_kernel\nfrom cc_rl import extra\n")
    with_extra = _numba_cache.package_stamp(str(root))
    (root / "extra.py").write_text("X = 2\n")  # now seen by compiled code
    assert _numba_cache.package_stamp(str(root)) != with_extra


def test_functions_outside_the_package_are_left_to_numba(tmp_path):
    src = tmp_path / "user_mod.py"
    src.write_text("def f(x):\n    return x\n")
    ns: dict = {}
    exec(compile(src.read_text(), str(src), "exec"), ns)
    assert _numba_cache.PackageStampLocator.from_function(ns["f"], str(src)) is None


def test_borrowing_kernels_count_no_references_and_return_no_arrays():
    """cc_rl._nb.jit.jit_borrowing compiles without numba's reference counting (an atomic pair per
    array argument and call): such a kernel must never hand back an array its caller would release.
    Each is called here on a two-segment arm's buffers and its compiled return type read."""
    import importlib
    import pkgutil
    import sys

    import numpy as np
    from numba import types

    import cc_rl
    from cc_rl._nb import chain, geometry
    from cc_rl._nb.jit import jit

    S, P = 2, 3
    q, d = np.array([[0.1, 0.102, 0.099], [0.098, 0.1, 0.103]]), np.full(S, 0.01)
    seg, xi = np.array([1, 0, 1]), np.array([1.0, 0.5, 0.5])
    Rb, tb, dR, de = np.zeros((S + 1, 3, 3)), np.zeros((S + 1, 3)), np.zeros((S, 3, 3, 3)), np.zeros((S, 3, 3))
    pos, J, rep, u = np.zeros((P, 3)), np.zeros((P, 3, 3 * S)), np.zeros(3 * S), np.zeros(3 * S)
    calls = {
        "base_poses": (q, d, Rb, tb),
        "_in_base": (Rb, tb, 1, 0.0, 0.0, 0.01),
        "_point_into": (q, seg, xi, d, Rb, tb, 0, pos),
        "chain_points_into": (q, 5, d, np.zeros((S * 4 + 1, 3))),
        "pose_tip": (q, d, Rb, tb),
        "chain_tip": (q, d, Rb, tb),
        "chain_positions": (q, seg, xi, d, Rb, tb, pos),
        "end_jacobians": (q, d, dR, de),
        "_jacobian_into": (q, seg, xi, d, Rb, tb, dR, de, 0, pos, J),
        "chain_jacobians_into": (q, seg, xi, d, P, Rb, tb, dR, de, pos, J),
        "_dls_into": (J, 0, 3 * S, 1e-4, 0.1, 0.0, 0.0, u, False),
        "chain_field": (q, np.zeros(3), np.full((1, 3), 0.05), np.ones(1, bool), seg, xi, d, np.ones(4), np.ones(3 * S), Rb, tb)
        + (dR, de, pos, J, rep, u),
        "body_clearance_at": (0.1, 0.102, 0.099, 0.01, 1.0, 11, np.full(9, 0.03), 3, np.full(2, 0.01), 0, np.ones(3), 1, 2, 0.005)
        + (np.zeros((4, 11)),),
        "chain_ekf_update_into": (q.reshape(-1).copy(), np.eye(3 * S) * 1e-6, np.full((S, 3), 0.05), np.ones(S, bool), np.arange(S))
        + (np.full(S, 1e-6), d, np.full(3 * S, 0.05), np.full(3 * S, 0.15), chain.ekf_scratch(S, S)),
        "polyline_dist2_point": (np.zeros((1, 3, 3)), 0, 0.1, 0.0, 0.0),
        "_polyline_check_nb": (np.zeros((1, 3, 3)), 0, np.array([0.0, 0.0, 0.0, 0.01]), 0.1, 0.0, 0.0, 0.02, 1e-10),
        "true_points": (np.full((1, 3), 0.1), np.linspace(0.0, 1.0, 3), 0.01, 1.0, np.zeros((1, 3, 3))),
        "chord_distances2": (np.arange(4.0), np.ones(4), np.zeros(4), 3, 0.5, 0.2, 0.1, np.zeros(3)),
        "chord_closest2": (np.arange(4.0), np.ones(4), np.zeros(4), 3, 0.5, 0.2, 0.1, np.zeros(3)),
    }
    for info in pkgutil.walk_packages(cc_rl.__path__, "cc_rl."):  # every kernel of the package, wherever it lives
        if not info.name.endswith(".__main__"):  # (a command, run on import)
            importlib.import_module(info.name)
    borrowing = {
        f.__name__: f
        for m in list(sys.modules.values())
        if getattr(m, "__name__", "").startswith("cc_rl.")
        for f in vars(m).values()
        if getattr(f, "targetoptions", {}).get("_nrt") is False and getattr(f, "__module__", None) == m.__name__
    }
    assert set(borrowing) == set(calls)
    assert {f.__module__ for f in borrowing.values()} == {
        chain.__name__, geometry.__name__, "cc_rl._nb.kinematics", "cc_rl.reference.obstacles", "cc_rl.scenarios.compiled"
    }  # fmt: skip
    for name, f in borrowing.items():
        f(*calls[name])
    # the F-layout signature the multi-segment step compiles (a body through its rows' transpose); an update missing a tracker
    chain.chain_points_into(q, 5, d, np.zeros((3, S * 4 + 1)).T)
    args = list(calls["chain_ekf_update_into"])
    args[3] = np.array([True, False])
    chain.chain_ekf_update_into(*args)
    for name, f in borrowing.items():
        for sig in f.nopython_signatures:
            ret = sig.return_type
            inner = ret.types if isinstance(ret, types.BaseTuple) else (ret,)
            assert not any(isinstance(t, types.Array) for t in inner), f"{name} returns an array: {ret}"
    # the option does what it says: the same kernel compiled with and without it
    ir = {}
    for nrt in (True, False):
        k = jit(python_errors=True, cache=False, _nrt=nrt)(chain.chain_positions.py_func)
        k(q, seg, xi, d, Rb, tb, pos)
        ir[nrt] = next(iter(k.inspect_llvm().values()))
    assert "NRT_incref" in ir[True] and "NRT_incref" not in ir[False]
