"""Uninitialised buffers for compiled code, with a debug mode that poisons them.

Compiled kernels allocate scratch with :func:`empty` (float64), :func:`empty_int` (int64) and
:func:`empty_bool` instead of ``np.empty``; ``tests/test_architecture.py`` holds every compiled module
to that. Normally they are ``np.empty``. With the environment variable ``CC_RL_POISON_EMPTY`` set to
``nan``, ``inf`` or ``-inf`` when cc_rl is imported, every such buffer starts filled with that value
(int64 buffers with ``POISON_INT``, bool buffers with True), so a kernel that reads an entry before
writing it gives different episodes or steps than the normal build: the test suite compares the two.
NaN alone does not catch every such read (``nan >= x`` is False, and a distance test then takes the
safe branch), hence the infinite poisons too.

The mode is read and checked by :mod:`cc_rl._numba_cache` at import; whether the build is poisoned is
part of its cache stamp and file names, so a poisoned build never reuses normal kernels from the cache
or leaves its own for normal runs. The float poison itself is not compiled in: the code loads it from
a process global (``cc_rl_poison_fill``, set from the mode at import and resolved by name when the
code is loaded), so one poisoned build, compiled once into one cache, runs with every poison (the test
compiles it once, not per poison). :func:`fresh_fill` shows what a cached kernel's buffer holds.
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
    import ctypes

    from llvmlite import binding, ir
    from numba import types
    from numba.extending import intrinsic

    #: The float poison, fixed at import (the mode :mod:`cc_rl._numba_cache` checked): a process
    #: global the compiled code reads by its symbol's name, so the cached code does not hold the value.
    _FILL = ctypes.c_double(float(MODE))  # 'nan', 'inf' and '-inf' are float literals
    _FILL_SYMBOL = "cc_rl_poison_fill"
    binding.add_symbol(_FILL_SYMBOL, ctypes.addressof(_FILL))

    @intrinsic
    def _poison(typingctx):
        """The value of the global ``_FILL_SYMBOL`` (an external symbol, resolved when the code is loaded)."""

        def codegen(context, builder, signature, args):
            mod = builder.module
            try:
                fill = mod.get_global(_FILL_SYMBOL)
            except KeyError:
                fill = ir.GlobalVariable(mod, ir.DoubleType(), name=_FILL_SYMBOL)
                fill.linkage = "external"
            return builder.load(fill)

        return types.float64(), codegen

    @jit(python_errors=True, inline="always")
    def empty(shape):
        """A float64 buffer filled with the poison."""
        return np.full(shape, _poison())  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context

    @jit()
    def fresh_fill():
        """What a float64 buffer of a cached kernel starts with: the poison of this process (the test
        runs it from the cache a run with another poison wrote, so a poison compiled in would show)."""
        return empty(1)[0]

    @jit(python_errors=True, inline="always")
    def empty_int(shape):
        """An int64 buffer filled with :data:`POISON_INT`."""
        return np.full(shape, POISON_INT, dtype=np.int64)

    @jit(python_errors=True, inline="always")
    def empty_bool(shape):
        """A bool buffer filled with True."""
        return np.full(shape, True, dtype=np.bool_)
