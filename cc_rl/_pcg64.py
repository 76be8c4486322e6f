"""numpy's PCG64 stepped in compiled code: the episode sampler's noise, the same numbers, faster.

An episode draws ~9,000 noise values per candidate, and rejected candidates draw theirs too (so that
the generator stream, and hence every episode of a seed, stays what it is). Through numba's
``np.random.Generator`` each value costs an indirect call into numpy with the 128-bit state in memory;
here the state is loaded once and stepped in registers by two interleaved LCG lanes (see ``_next``),
then stored back, and a rejected candidate's noise is only counted (the generator advanced exactly as
drawing it would), not computed. ``python -m cc_rl.experiments.bench`` times the whole episode draw.

Bit for bit numpy's algorithms (``numpy/random/src``): PCG64 is the 128-bit LCG with XSL-RR output
(``pcg64_next64``), ``next_double`` = ``(next64 >> 11) * 2**-53``, the normal is numpy's ziggurat
(``random_standard_normal``, numba's port's tables). The state is read through numpy's C struct
(``pcg64_state -> pcg64_random_t {state, inc}`` as two little-endian 128-bit integers), which is
numpy's internal layout: :func:`native_next64_address` checks it against numpy itself once per
process and returns 0 (numba's own path is then used) if anything differs, or for another bit
generator than PCG64.
"""

from __future__ import annotations

import ctypes
import functools
import warnings

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r

from cc_rl._nb.alloc import empty
from cc_rl._nb.jit import jit, jit_kernel_py

_MULT_HI, _MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)  # a = PCG_DEFAULT_MULTIPLIER_128
_MULT2_HI, _MULT2_LO = np.uint64(0x17BCE35BDF69743C), np.uint64(0x529ED9EB20E0AE99)  # a^2 mod 2^128
_MULT_P1_HI, _MULT_P1_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF646)  # a + 1
_U1, _U8, _U9, _U11, _U58, _U63, _U64 = (np.uint64(v) for v in (1, 8, 9, 11, 58, 63, 64))
_MASK8, _MASK52 = np.uint64(0xFF), np.uint64(0x000FFFFFFFFFFFFF)
_TWO_M53 = 1.0 / 9007199254740992.0


@intrinsic
def _mul128_lo_hi(typingctx, ahi, alo, bhi, blo):
    """Low 128 bits of (ahi:alo) * (bhi:blo) as (hi, lo) uint64."""
    sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i128, i64 = ir.IntType(128), ir.IntType(64)

        def wide(h, lo):
            return builder.or_(builder.shl(builder.zext(h, i128), ir.Constant(i128, 64)), builder.zext(lo, i128))

        r = builder.mul(wide(args[0], args[1]), wide(args[2], args[3]))
        hi = builder.trunc(builder.lshr(r, ir.Constant(i128, 64)), i64)
        return context.make_tuple(builder, signature.return_type, (hi, builder.trunc(r, i64)))

    return sig, codegen


@intrinsic
def _load_u64(typingctx, addr):
    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()))

    return types.uint64(types.uintp), codegen


@intrinsic
def _store_u64(typingctx, addr, value):
    def codegen(context, builder, signature, args):
        builder.store(args[1], builder.inttoptr(args[0], ir.IntType(64).as_pointer()))
        return context.get_dummy_value()

    return types.void(types.uintp, types.uint64), codegen


@intrinsic
def bitgen_pointers(typingctx, bitgen):
    """``(state, next_uint64)`` addresses of a numba bit generator (``rng.bit_generator``): numpy's
    ``bitgen.ctypes.state`` and ``bitgen.ctypes.next_uint64``."""
    if not isinstance(bitgen, types.NumPyRandomBitGeneratorType):
        return None
    sig = types.UniTuple(types.uintp, 2)(bitgen)

    def codegen(context, builder, signature, args):
        s = cgutils.create_struct_proxy(bitgen)(context, builder, value=args[0])
        return context.make_tuple(builder, signature.return_type, (s.state, s.fnptr_next_uint64))

    return sig, codegen


@jit(python_errors=True, inline="always")
def _lcg(s_hi, s_lo, m_hi, m_lo, c_hi, c_lo):
    """``m s + c`` mod 2^128."""
    h, lo = _mul128_lo_hi(s_hi, s_lo, m_hi, m_lo)  # type: ignore[call-arg, var-annotated]  # numba intrinsic: called in jit code without its typing context
    lo2 = lo + c_lo
    return h + c_hi + (_U1 if lo2 < lo else np.uint64(0)), lo2


@jit(python_errors=True, inline="always")
def _output(s_hi, s_lo):
    """PCG64's XSL-RR output of a state."""
    x = s_hi ^ s_lo
    rot = s_hi >> _U58
    return (x >> rot) | (x << ((_U64 - rot) & _U63))


# The stream is produced by two interleaved LCGs: lane A holds the states at odd offsets from the
# start, lane B at even ones, and each advances two steps at a time (multiplier a^2, increment
# (a + 1) c), so the two 128-bit multiplications of a pair run side by side instead of one after the
# other. ``g = (A hi, A lo, B hi, B lo, phase)``: phase 0 = A's output is next, 1 = B's, 2 = both
# lanes must advance, then A's.
@jit(python_errors=True, inline="always")
def _next(g, c2_hi, c2_lo):
    a_hi, a_lo, b_hi, b_lo, phase = g
    if phase == 1:
        return (a_hi, a_lo, b_hi, b_lo, 2), _output(b_hi, b_lo)
    if phase == 2:
        a_hi, a_lo = _lcg(a_hi, a_lo, _MULT2_HI, _MULT2_LO, c2_hi, c2_lo)
        b_hi, b_lo = _lcg(b_hi, b_lo, _MULT2_HI, _MULT2_LO, c2_hi, c2_lo)
    return (a_hi, a_lo, b_hi, b_lo, 1), _output(a_hi, a_lo)


@jit_kernel_py
def _normal_slow(g, c2_hi, c2_lo, idx, rabs, x):
    """The ziggurat's rare cases (~1 % of draws) after the first 64 bits ``(idx, rabs, x)`` missed the
    fast test; returns ``(done, x, g)``: not done = numpy draws a fresh 64 bits and starts over."""
    if idx == 0:  # the tail
        while True:
            g, r1 = _next(g, c2_hi, c2_lo)
            xx = -ziggurat_nor_inv_r * np.log1p(-((r1 >> _U11) * _TWO_M53))
            g, r2 = _next(g, c2_hi, c2_lo)
            yy = -np.log1p(-((r2 >> _U11) * _TWO_M53))
            if yy + yy > xx * xx:
                return True, (-(ziggurat_nor_r + xx) if (rabs >> _U8) & _U1 else ziggurat_nor_r + xx), g
    g, r1 = _next(g, c2_hi, c2_lo)
    ok = (fi_double[idx - _U1] - fi_double[idx]) * ((r1 >> _U11) * _TWO_M53) + fi_double[idx] < np.exp(-0.5 * x * x)
    return ok, x, g


@jit(python_errors=True, inline="always")
def _normal(g, c2_hi, c2_lo):
    """numpy's ziggurat: ``(g, x)``."""
    while True:
        g, r = _next(g, c2_hi, c2_lo)
        idx = r & _MASK8
        r = r >> _U8
        rabs = (r >> _U1) & _MASK52
        x = np.int64(rabs) * wi_double[idx]  # rabs < 2^52: as int64 the same value, one instruction
        if r & _U1:
            x = -x
        if rabs < ki_double[idx]:  # ~99 % of draws
            return g, x
        done, x, g = _normal_slow(g, c2_hi, c2_lo, idx, rabs, x)
        if done:
            return g, x


@jit_kernel_py
def fill(state_addr, out, n_normal, n_uniform, count_only):
    """Draw ``n_normal`` standard normals then ``n_uniform`` uniforms in [0, 1) from the PCG64 whose
    ``pcg64_state`` is at ``state_addr``, as ``rng.standard_normal(n_normal)`` then
    ``rng.random(n_uniform)`` would, into ``out[:n_normal + n_uniform]`` (or only advance the
    generator, ``count_only``: then no value is computed in the common case)."""
    if n_normal + n_uniform == 0:
        return
    p = _load_u64(state_addr)  # type: ignore[call-arg, var-annotated]  # numba intrinsic, called without its typing context; pcg64_random_t *
    s_lo, s_hi, i_lo, i_hi = _load_u64(p), _load_u64(p + 8), _load_u64(p + 16), _load_u64(p + 24)
    c2_hi, c2_lo = _lcg(i_hi, i_lo, _MULT_P1_HI, _MULT_P1_LO, np.uint64(0), np.uint64(0))  # (a + 1) c
    a_hi, a_lo = _lcg(s_hi, s_lo, _MULT_HI, _MULT_LO, i_hi, i_lo)
    b_hi, b_lo = _lcg(a_hi, a_lo, _MULT_HI, _MULT_LO, i_hi, i_lo)
    g = (a_hi, a_lo, b_hi, b_lo, 0)
    if count_only:
        for _ in range(n_normal):
            g, _x = _normal(g, c2_hi, c2_lo)
        for _ in range(n_uniform):
            g, _r = _next(g, c2_hi, c2_lo)
    else:
        for k in range(n_normal):
            g, out[k] = _normal(g, c2_hi, c2_lo)
        for k in range(n_uniform):
            g, r = _next(g, c2_hi, c2_lo)
            out[n_normal + k] = (r >> _U11) * _TWO_M53
    # the state of the last output used: lane A's after phase 1, lane B's after phase 2
    if g[4] == 1:
        _store_u64(p, g[1])
        _store_u64(p + 8, g[0])
    else:
        _store_u64(p, g[3])
        _store_u64(p + 8, g[2])


@jit_kernel_py
def _fill_rng(rng, out, n_normal, n_uniform, count_only):
    """:func:`fill` on a numba Generator (its state pointer)."""
    fill(bitgen_pointers(rng.bit_generator)[0], out, n_normal, n_uniform, count_only)  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context


@jit_kernel_py
def _next64_of(rng):
    return bitgen_pointers(rng.bit_generator)[1]  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context


@functools.lru_cache(maxsize=1)
def native_next64_address() -> int:
    """Address of numpy's PCG64 ``next_uint64`` if :func:`fill` reproduces numpy here (checked once
    per process: 200,000 normals and 1,000 uniforms, each drawn and only counted, and the generator
    state after), else 0."""
    try:
        ref = np.random.Generator(np.random.PCG64(20261213))
        fn = int(_next64_of(ref))
        if fn != ctypes.cast(ref.bit_generator.ctypes.next_uint64, ctypes.c_void_p).value:
            raise RuntimeError("numba does not see numpy's PCG64 next_uint64")
        g1, g2 = np.random.Generator(np.random.PCG64(20261213)), np.random.Generator(np.random.PCG64(20261213))
        out = empty(201_000)
        _fill_rng(g1, out, 200_000, 1_000, False)
        _fill_rng(g2, out[:0], 200_000, 1_000, True)
        want = np.concatenate([ref.standard_normal(200_000), ref.random(1_000)])
        same = np.array_equal(out, want) and g1.bit_generator.state == ref.bit_generator.state == g2.bit_generator.state
        if not same:
            raise RuntimeError("numbers or state differ from numpy's")
        return fn
    except Exception as e:  # noqa: BLE001 - any failure means: use numba's own (slower, same) path
        warnings.warn(
            f"cc_rl: compiled PCG64 noise disabled ({e}); episodes are the same, sampling is slower", RuntimeWarning, stacklevel=1
        )
        return 0
