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
or leaves its own for normal runs. The float poison itself is not compiled in: each buffer reads the
variable when it is made (``getenv``, resolved by name when the code is loaded), so one poisoned
build, compiled once into one cache, runs with every poison (the test compiles it once, not per poison).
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
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def _poison_now(typingctx):
        """``atof(getenv(POISON_ENV))`` at run time ('nan', 'inf' and '-inf' are what ``atof`` reads as
        those floats), NaN if the variable is gone: read per buffer, so not part of the cached code."""

        def codegen(context, builder, signature, args):
            mod = builder.module
            i8p = ir.IntType(8).as_pointer()
            getenv = cgutils.get_or_insert_function(mod, ir.FunctionType(i8p, [i8p]), "getenv")
            atof = cgutils.get_or_insert_function(mod, ir.FunctionType(ir.DoubleType(), [i8p]), "atof")
            value = builder.call(getenv, [context.insert_const_string(mod, POISON_ENV)])
            out = cgutils.alloca_once_value(builder, context.get_constant(types.float64, float("nan")))
            with builder.if_then(cgutils.is_not_null(builder, value)):
                builder.store(builder.call(atof, [value]), out)
            return builder.load(out)

        return types.float64(), codegen

    @jit(python_errors=True, inline="always")
    def empty(shape):
        """A float64 buffer filled with the poison ``POISON_ENV`` names now."""
        return np.full(shape, _poison_now())  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context

    @jit(python_errors=True, inline="always")
    def empty_int(shape):
        """An int64 buffer filled with :data:`POISON_INT`."""
        return np.full(shape, POISON_INT, dtype=np.int64)

    @jit(python_errors=True, inline="always")
    def empty_bool(shape):
        """A bool buffer filled with True."""
        return np.full(shape, True, dtype=np.bool_)
