"""numba's on-disk cache for cc_rl, stamped with the whole package's source.

numba keeps a cached kernel while ITS OWN file is unchanged, but cc_rl's kernels call across files
(``sb3_vec_env`` -> ``envs/core`` -> ``scenarios`` -> ``obstacles``): after an edit or an upgrade that
changes only a callee's file, the caller's cache would still hold the old callee, and run it without
a word. :class:`PackageStampLocator` keeps numba's choice of cache directory but stamps every cc_rl
function with the hash of all of the package's ``.py`` files, so any change recompiles them all
(~4 s once). :mod:`cc_rl._nb.jit`, whose decorators every compiled function of cc_rl uses, calls
:func:`install` when it is imported, before any kernel is compiled.
"""

from __future__ import annotations

import functools
import hashlib
import os
import warnings
from typing import Any, Optional, Tuple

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


@functools.lru_cache(maxsize=8)
def _hash(root: str, sources: Tuple[Tuple[str, float, int], ...]) -> str:
    h = hashlib.sha256()
    for p, _, _ in sources:  # (mtime, size) only key the memo: the stamp is the content
        h.update(os.path.relpath(p, root).encode())
        with open(p, "rb") as f:
            h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def package_stamp(root: str = PACKAGE_DIR) -> str:
    """SHA-256 over the relative paths and contents of every ``.py`` file under ``root``."""
    return _hash(root, _sources(root))


#: The environment variable of the poisoned debug build (:mod:`cc_rl._nb.alloc`), read once at import.
POISON_ENV = "CC_RL_POISON_EMPTY"
POISONS = ("nan", "inf", "-inf")
_mode = os.environ.get(POISON_ENV, "").strip().lower()
if _mode and _mode not in POISONS:
    raise ValueError(f"{POISON_ENV}={os.environ[POISON_ENV]!r}: expected one of {', '.join(map(repr, POISONS))} or unset")
#: '' (the normal build) or the poison every compiled scratch buffer starts with.
POISON_MODE: str = _mode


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
        return ("cc_rl package", package_stamp(), POISON_MODE)

    def get_disambiguator(self) -> str:
        # a poisoned build (cc_rl._nb.alloc) caches in files of its own: it never evicts the normal build's
        return self._inner.get_disambiguator() + (f"-poison{POISON_MODE}" if POISON_MODE else "")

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
