"""``tanh`` as glibc computes it on x86-64, operation for operation, in a form the compiler vectorises.

glibc's ``tanh`` is fdlibm's (``s_tanh.c``); it calls ``expm1``, which glibc builds twice and picks
at load time by the CPU: with fused multiply-adds (``__expm1_fma``, on x86-64 CPUs with FMA and AVX2)
or without (SSE2). The two differ in the last bit for some inputs, so a network evaluated with libm's
``tanh`` gives CPU-dependent actions, and a call per activation keeps a layer's outputs one at a time.

:func:`tanh` is the FMA build's operations written out (fdlibm's algorithm; the products glibc's
compiler fused are :func:`fma` here, LLVM's ``llvm.fma``, which is exact everywhere, in hardware or
in software), with its branches as selects, so that a loop of them compiles to SIMD code. It equals
libm's ``tanh`` bit for bit wherever libm runs the FMA build (``tests/test_fdlibm.py`` holds it to it
on a million inputs and at every branch's edges, and to recorded vectors of that build on any host),
and it gives those same bits on every CPU (on one without FMA, ``llvm.fma`` is a call to libm's exact
``fma`` and the loop is not vectorised: expected to be slower than libm's tanh there, not measured).

The algorithms are fdlibm's ``s_tanh.c`` and ``s_expm1.c``, as glibc 2.36 ships them in
``sysdeps/ieee754/dbl-64/`` (its ``s_expm1.c`` notes "Modified by Naohiko Shimizu/Tokai University,
Japan 1997/08/25, for performance improvement on pipelined processors", and groups the rational
approximation in three terms); the order of operations and the fused products were read from the x86-64 machine
code of glibc's FMA build. fdlibm's notice, which its licence asks to preserve (also in
``LICENSES/fdlibm.txt``)::

    Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.

    Developed at SunPro, a Sun Microsystems, Inc. business.
    Permission to use, copy, modify, and distribute this
    software is freely granted, provided that this notice
    is preserved.
"""

from __future__ import annotations

import math
from typing import Callable, cast

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from cc_rl._nb.jit import jit

__all__ = ["fma", "expm1", "tanh"]


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``; float64 arguments)."""

    def codegen(context, builder, signature, args):
        f64 = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(f64, [f64, f64, f64]), "llvm.fma.f64")
        return builder.call(fn, args)

    return types.float64(types.float64, types.float64, types.float64), codegen


@intrinsic
def _fdiv(typingctx, a, b):
    """``a / b`` (float64) as the IEEE division alone: no zero check even under Python's error model
    (whose check is a branch that keeps a loop from SIMD code; these denominators are never zero)."""

    def codegen(context, builder, signature, args):
        return builder.fdiv(args[0], args[1])

    return types.float64(types.float64, types.float64), codegen


@intrinsic
def _add_exponent_bits(typingctx, y, k):
    """``y`` with the int64 ``k`` added to its exponent field (glibc's ``SET_HIGH_WORD(y, high + (k << 20))``)."""

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        bits = builder.add(builder.bitcast(args[0], i64), builder.shl(args[1], ir.Constant(i64, 52)))
        return builder.bitcast(bits, ir.DoubleType())

    return types.float64(types.float64, types.int64), codegen


# the intrinsics as the plain functions they are in jit code (mypy sees numba's typing signature otherwise)
fma = cast(Callable[[float, float, float], float], _fma)
_div = cast(Callable[[float, float], float], _fdiv)
_add_exponent = cast(Callable[[float, int], float], _add_exponent_bits)

# s_expm1.c's constants (their bits as glibc's machine code holds them)
_LN2_HI = 6.93147180369123816490e-01  # 0x3fe62e42 fee00000
_LN2_LO = 1.90821492927058770002e-10  # 0x3dea39ef 35793c76
_INVLN2 = 1.44269504088896338700e00  # 0x3ff71547 652b82fe
_Q1 = -3.33333333333331316428e-02  # BFA11111 111110F4
_Q2 = 1.58730158725481460165e-03  # 3F5A01A0 19FE5585
_Q3 = -7.93650757867487942473e-05  # BF14CE19 9EAADBB7
_Q4 = 4.00821782732936239552e-06  # 3ED0CFCA 86E65239
_Q5 = -2.01099218183624371326e-07  # BE8AFDB7 6E09C32D
# s_expm1.c's thresholds on the high word of |x|, as the smallest |x| each admits
_HALF_LN2 = 0.3465735912322998  # high word > 0x3fd62e42: 0x3fd62e43 00000000, |x| > 0.5 ln2
_THREE_HALVES_LN2 = 1.0397205352783203  # high word >= 0x3ff0a2b2: 0x3ff0a2b2 00000000, |x| >= 1.5 ln2
_TINY = 2.0**-54  # high word < 0x3c900000: |x| < 2^-54
_MINUS_ONE_BELOW = -38.81622314453125  # high word >= 0x4043687a: 0x4043687a 00000000, x <= -56 ln2: -1
_OVERFLOW_ABOVE = 7.09782712893383973096e02  # o_threshold (0x40862E42 FEFA39EF): above it, inf


@jit(inline="always")
def expm1(x):
    """``exp(x) - 1`` as glibc's ``__expm1_fma`` computes it: the same floats for every float64 (NaN
    to a NaN). Every branch of the C code is evaluated and the result selected, so a loop of calls has
    no branches."""
    neg = x < 0.0
    ax = -x if neg else x
    # argument reduction x = k ln2 + r, r = hi - lo, with c the rounding of that subtraction
    general = ax >= _THREE_HALVES_LN2
    reduced = ax >= _HALF_LN2
    # k clamped before the conversion, so that no lane converts an out-of-range float (LLVM's poison)
    k = int(min(max(x * _INVLN2 + (-0.5 if neg else 0.5), -2048.0), 2048.0)) if general else ((-1 if neg else 1) if reduced else 0)
    kf = float(k)
    hi = fma(-kf, _LN2_HI, x) if general else (x + _LN2_HI if neg else x - _LN2_HI)
    lo = kf * _LN2_LO if general else (-_LN2_LO if neg else _LN2_LO)
    r = hi - lo if reduced else x
    c = (hi - r) - lo
    # r in [-0.5 ln2, 0.5 ln2]: the rational approximation
    hfx = 0.5 * r
    hxs = r * hfx
    R1 = fma(hxs, _Q1, 1.0)
    h2 = hxs * hxs
    R2 = fma(hxs, _Q3, _Q2)
    h4 = h2 * h2
    R3 = fma(hxs, _Q5, _Q4)
    r1 = fma(h4, R3, fma(h2, R2, R1))
    t = fma(-r1, hfx, 3.0)
    e = hxs * _div(r1 - t, fma(-r, t, 6.0))
    # the C code's returns, by k
    at0 = r - fma(e, r, -hxs)
    e = fma(e - c, r, -c) - hxs
    at_m1 = fma(0.5, r - e, -0.5)
    at_1 = -2.0 * (e - (r + 0.5)) if r < -0.25 else fma(r - e, 2.0, 1.0)
    # 2^k applied as glibc does, by adding k to the exponent field (exact, also at k = 1024 where
    # 2^k is not a float: y < 1 there); 2^-k for the k (2 to 56) whose branches read it
    kk = min(max(k, -1024), 1024)
    twomk = _add_exponent(1.0, -min(max(k, 1), 56))
    far = _add_exponent(1.0 - (e - r), kk) - 1.0  # k <= -2 or k > 56
    near = _add_exponent((1.0 - twomk) - (e - r), kk)  # 2 <= k < 20
    mid = _add_exponent((r - (e + twomk)) + 1.0, kk)  # 20 <= k <= 56
    y = at0 if k == 0 else (at_m1 if k == -1 else (at_1 if k == 1 else (far if (k <= -2 or k > 56) else (near if k < 20 else mid))))
    if ax < _TINY:
        y = x
    if x <= _MINUS_ONE_BELOW:
        y = -1.0
    if x > _OVERFLOW_ABOVE:
        y = math.inf
    if x != x:
        y = x + x
    return y


@jit(inline="always")
def tanh(x):
    """``tanh(x)`` as glibc's (fdlibm's ``s_tanh.c`` on :func:`expm1`): the same floats for every
    float64, NaN included (to a NaN); branch-free like :func:`expm1`."""
    ax = abs(x)
    big = ax >= 1.0
    t = expm1(ax + ax if big else -2.0 * ax)
    z = 1.0 - _div(2.0, t + 2.0) if big else _div(-t, t + 2.0)
    if ax >= 22.0:
        z = 1.0  # 1 - 1e-300, rounded
    y = -z if x < 0.0 else z
    if ax < 2.0**-55:
        y = x * (1.0 + x)  # also +-0 -> +-0
    if x != x:
        y = x + x
    return y
