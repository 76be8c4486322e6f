"""Uninitialised buffers for compiled code, with a debug mode that poisons them.

Compiled kernels allocate scratch with :func:`empty` (float64), :func:`empty_int` (int64) and
:func:`empty_bool` instead of ``np.empty``; ``tests/test_architecture.py`` holds every compiled module
to that. Normally they are ``np.empty``. With the environment variable ``CC_RL_POISON_EMPTY`` set to
``nan``, ``inf`` or ``-inf`` when cc_rl is imported, every such buffer starts filled with that value
(int64 buffers with ``POISON_INT``, bool buffers with True), so a kernel that reads an entry before
writing it gives different episodes or steps than the normal build: the test suite compares the two.
NaN alone does not catch every such read (``nan >= x`` is False, and a distance test then takes the
safe branch), hence the infinite poisons too.

The mode is read and checked by :mod:`cc_rl._numba_cache`, and is part of its cache stamp and file
names, so a poisoned build never reuses normal kernels from the cache or leaves its own for normal runs.
"""

from __future__ import annotations

import numpy as np

from cc_rl import _numba_cache
from cc_rl._nb.jit import jit

#: '' (the normal build) or the poison's name, from the environment variable ``POISON_ENV``.
MODE: str = _numba_cache.POISON_MODE
POISON_ENV = _numba_cache.POISON_ENV
#: What poisoned int64 buffers hold: far outside any index or count, so a read shows.
POISON_INT = -(2**62)


if MODE == "":

    @jit(python_errors=True, inline="always")
    def empty(shape):
        """``np.empty(shape)`` (float64)."""
        return np.empty(shape)

    @jit(python_errors=True, inline="always")
    def empty_int(shape):
        """``np.empty(shape, np.int64)``."""
        return np.empty(shape, dtype=np.int64)

    @jit(python_errors=True, inline="always")
    def empty_bool(shape):
        """``np.empty(shape, np.bool_)``."""
        return np.empty(shape, dtype=np.bool_)

else:
    _FILL = float(MODE)  # 'nan', 'inf' and '-inf' are float literals

    @jit(python_errors=True, inline="always")
    def empty(shape):
        """A float64 buffer filled with the poison."""
        return np.full(shape, _FILL)

    @jit(python_errors=True, inline="always")
    def empty_int(shape):
        """An int64 buffer filled with :data:`POISON_INT`."""
        return np.full(shape, POISON_INT, dtype=np.int64)

    @jit(python_errors=True, inline="always")
    def empty_bool(shape):
        """A bool buffer filled with True."""
        return np.full(shape, True, dtype=np.bool_)
