"""numba's on-disk cache for cc_rl, stamped with the source of every file compiled code can depend on.

numba keeps a cached kernel while ITS OWN file is unchanged, but cc_rl's kernels call across files
(``sb3_vec_env`` -> ``envs/core`` -> ``scenarios`` -> ``obstacles``): after an edit or an upgrade that
changes only a callee's file, the caller's cache would still hold the old callee, and run it without
a word. :class:`PackageStampLocator` keeps numba's choice of cache directory but stamps every cc_rl
function with one hash over the files its compiled code can see (:func:`stamped_files`), so any
change there recompiles them all. :mod:`cc_rl._nb.jit`, whose decorators every compiled function of
cc_rl uses, calls :func:`install` when it is imported, before any kernel is compiled.

The files: each module with compiled code (it imports numba or ``cc_rl._nb.jit`` at top level), and
what it imports at top level, transitively, with their packages' ``__init__``. A kernel sees only its
module's globals, which top-level statements bind, so an edit anywhere else (``train``, ``evaluate``,
the policies, the sweep, ...) cannot change a kernel and keeps the cache. The scan reads top-level
``import`` lines with a regular expression (a process pays it once, ~1 ms); ``tests/test_numba_cache.py``
holds it to the same closure read with ``ast``.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import warnings
from pathlib import Path
from typing import Any, List, Optional, Set, Tuple

from numba.core import caching

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def _sources(root: str) -> Tuple[Tuple[str, float, int], ...]:
    out = []
    for d, dirs, files in os.walk(root):
        dirs[:] = sorted(x for x in dirs if x != "__pycache__")
        for f in sorted(files):
            if f.endswith(".py"):
                p = os.path.join(d, f)
                st = os.stat(p)
                out.append((p, st.st_mtime, st.st_size))
    return tuple(out)


#: A top-level (unindented) import: ``from X import names`` (a parenthesised list may span lines) or
#: ``import X, Y``.
_TOP_IMPORT = re.compile(r"^(?:from[ \t]+([\w.]+)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)|import[ \t]+([^\n]*))", re.M)


def _module_name(root: str, path: str) -> str:
    rel = os.path.relpath(path, os.path.dirname(root))[: -len(".py")].split(os.sep)
    return ".".join(rel[:-1] if rel[-1] == "__init__" else rel)


def top_level_imports(text: str, modules: Set[str]) -> Set[str]:
    """The modules a source's top-level ``import`` lines name (``from P import m`` names ``P.m`` when
    that is one of ``modules``, else ``P``)."""
    out: Set[str] = set()
    for src, names, plain in _TOP_IMPORT.findall(text):
        if plain:
            out.update(n.split(" as ")[0].strip() for n in plain.split("#")[0].split(","))
            continue
        out.add(src)
        for n in names.split("#")[0].strip("()").replace("\n", ",").split(","):
            n = n.split("#")[0].split(" as ")[0].strip()
            if n and f"{src}.{n}" in modules:
                out.add(f"{src}.{n}")
    out.discard("")
    return out


def stamped_files(root: str = PACKAGE_DIR) -> List[str]:
    """The files of the package under ``root`` whose source is in the stamp (module docstring), sorted."""
    paths = {_module_name(root, p): p for p, _, _ in _sources(root)}
    texts = {m: Path(p).read_text(encoding="utf-8") for m, p in paths.items()}
    deps = {m: top_level_imports(t, set(paths)) for m, t in texts.items()}
    todo = [m for m, d in deps.items() if any(x == "numba" or x.startswith("numba.") or x.endswith("._nb.jit") for x in d)]
    seen: Set[str] = set()
    while todo:
        m = todo.pop()
        if m in seen or m not in paths:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))] + sorted(deps[m])
    return sorted(paths[m] for m in seen)


@functools.lru_cache(maxsize=8)
def _hash(root: str, sources: Tuple[Tuple[str, float, int], ...]) -> str:
    h = hashlib.sha256()
    for p in stamped_files(root):  # (mtime, size) of every file only key the memo: the stamp is the content
        h.update(os.path.relpath(p, root).encode())
        with open(p, "rb") as f:
            h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def package_stamp(root: str = PACKAGE_DIR) -> str:
    """SHA-256 over the relative paths and contents of the :func:`stamped_files` under ``root``."""
    return _hash(root, _sources(root))


#: The environment variable of the poisoned debug build (:mod:`cc_rl._nb.alloc`), read once at import.
POISON_ENV = "CC_RL_POISON_EMPTY"
POISONS = ("nan", "inf", "-inf")
_mode = os.environ.get(POISON_ENV, "").strip().lower()
if _mode and _mode not in POISONS:
    raise ValueError(f"{POISON_ENV}={os.environ[POISON_ENV]!r}: expected one of {', '.join(map(repr, POISONS))} or unset")
#: '' (the normal build) or the poison every compiled scratch buffer starts with. The poisoned build
#: loads the value from a process global set from it at import (:mod:`cc_rl._nb.alloc`), so one poisoned cache serves every poison.
POISON_MODE: str = _mode
#: What the cache's stamp and file names carry: whether the build is poisoned, not with what.
POISON_BUILD: str = "poison" if _mode else ""


class PackageStampLocator(caching._CacheLocator):
    """numba's own locator for a cc_rl function (same directory), with :func:`package_stamp` as the
    source stamp; functions outside the package are left to numba."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def __getattr__(self, name: str) -> Any:  # anything else numba asks of a locator (e.g. _py_file)
        return getattr(self._inner, name)

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return self._inner.get_cache_path()

    def get_source_stamp(self) -> Any:
        return ("cc_rl package", package_stamp(), POISON_BUILD)

    def get_disambiguator(self) -> str:
        # a poisoned build (cc_rl._nb.alloc) caches in files of its own: it never evicts the normal build's
        return self._inner.get_disambiguator() + (f"-{POISON_BUILD}" if POISON_BUILD else "")

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Optional["PackageStampLocator"]:
        if not os.path.abspath(py_file).startswith(PACKAGE_DIR + os.sep):
            return None
        for other in caching.CacheImpl._locator_classes:
            if other is not cls:
                inner = other.from_function(py_func, py_file)  # type: ignore[attr-defined]  # numba types the list as list[type[object]]
                if inner is not None:
                    return cls(inner)
        return None


def install() -> None:
    """Put :class:`PackageStampLocator` first in numba's locator list (idempotent). The list is numba's
    internal (``CacheImpl._locator_classes``, numba pinned in constraints.txt); should a numba release
    move it, cc_rl warns and keeps numba's per-file stamps."""
    classes = getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None)
    if not isinstance(classes, list):
        warnings.warn(
            "cc_rl: this numba has no CacheImpl._locator_classes; cached kernels are checked "
            "against their own file only (delete __pycache__/*.nbi after editing cc_rl)",
            RuntimeWarning,
            stacklevel=1,
        )
        return
    if PackageStampLocator not in classes:
        classes.insert(0, PackageStampLocator)
