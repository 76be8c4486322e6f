"""The true body's clearance of a block of arms at once, one arm per SIMD lane.

:func:`cc_rl._nb.geometry.body_clearance_at` walks one arm's backbone points by 32 dependent complex
multiplications (each waits for the one before: the walk is latency-bound, most of that function's
time) and then the chords of each sphere. The step kernel has thousands of independent arms, so
:func:`block_clearance` does the same for :data:`LANES` arms side by side, each arm in a lane of
``<LANES x double>`` vectors: a step of the walk costs what one arm's costs, for all of them.

numba does not vectorise such code by itself: its SLP vectoriser is off, and LLVM unrolls a loop over
8 lanes completely before the loop vectoriser would see it. So this module writes the vectors out,
as LLVM IR. Every operation is the scalar code's IEEE operation (``fmul``, ``fadd``, ``fsub``,
``fdiv``, ``llvm.sqrt``, ordered comparisons and selects; no fast-math flags, no fused products),
in its order, so each lane's floats are :func:`~cc_rl._nb.geometry.body_clearance_at`'s bit for bit
on every CPU (LLVM splits the vectors into what the CPU has); ``tests/test_lanes.py`` holds it to that.

The block lives in a float64 scratch ``lanes`` of :func:`block_len` entries, rows of :data:`LANES`
values (lane ``l`` of row ``r`` at ``r * LANES + l``). The caller writes, per lane, what
:func:`~cc_rl._nb.geometry.arc_steps` gives (rows :data:`L_CH` ... :data:`L_STRAIGHT`) and each
obstacle slot's centre, radius and present flag (:func:`set_obstacle`); :func:`block_clearance`
writes the points and, in row :data:`L_CLEAR`, each lane's clearance (m). A lane without a present
obstacle reads :data:`~cc_rl._nb.geometry.CLEARANCE_NO_OBSTACLE`, as the scalar form returns.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir
from numba import config, types
from numba.core import cgutils
from numba.extending import intrinsic

from cc_rl._nb.geometry import CLEARANCE_NO_OBSTACLE, arc_steps, chord_distances2, first_min, half_angle_step
from cc_rl._nb.jit import jit

__all__ = ["LANES", "block_len", "set_arm", "set_obstacle", "set_idle", "block_clearance", "lane_by_lane"]

#: Arms per block: one ``<8 x double>`` (a zmm register with AVX-512, two ymm with AVX2).
LANES = 8
# rows of the scratch, each LANES wide: arc_steps's (cos h, sin h, u, v, 2/k, 2/k^2, S, straight)
L_CH, L_SH, L_U, L_V, L_IK, L_IK2, L_S, L_STRAIGHT = range(8)
L_CLEAR = 8  # the result: each lane's clearance (m)
L_OBSTACLES = 9  # then per obstacle slot: centre x, y, z (m), radius (m), present (1.0 / 0.0)
N_OBSTACLE_ROWS = 5


@jit(inline="always")
def block_len(K, n_body):
    """The scratch's length (entries) for ``K`` obstacle slots and ``n_body`` backbone points: the rows
    above, then the points (the x, y, z rows of point ``m`` at row ``L_OBSTACLES + 5 K + 3 m``)."""
    return (L_OBSTACLES + N_OBSTACLE_ROWS * K + 3 * n_body) * LANES


@jit(inline="always")
def set_arm(lanes, lane, l1, l2, l3, d, scale, n_body):
    """Put the arm of tendon lengths ``(l1, l2, l3)`` (m), tendon distance ``d`` and arc length
    ``scale * mean(q)`` in ``lane``: :func:`~cc_rl._nb.geometry.arc_steps` for ``n_body`` points."""
    u, v, S, straight, ch, sh, ik, ik2 = arc_steps(l1, l2, l3, d, scale, n_body)
    lanes[L_CH * LANES + lane], lanes[L_SH * LANES + lane] = ch, sh
    lanes[L_U * LANES + lane], lanes[L_V * LANES + lane] = u, v
    lanes[L_IK * LANES + lane], lanes[L_IK2 * LANES + lane] = ik, ik2
    lanes[L_S * LANES + lane] = S
    lanes[L_STRAIGHT * LANES + lane] = 1.0 if straight else 0.0


@jit(inline="always")
def set_obstacle(lanes, lane, j, x, y, z, radius, present):
    """Put obstacle slot ``j`` of ``lane``: centre ``(x, y, z)`` (m), ``radius`` (m) and the present
    flag as the scalar form reads it (a float, present if ``> 0.5``: stored as given, so that the
    block tests it as that form does)."""
    r = (L_OBSTACLES + N_OBSTACLE_ROWS * j) * LANES + lane
    lanes[r], lanes[r + LANES], lanes[r + 2 * LANES] = x, y, z
    lanes[r + 3 * LANES] = radius
    lanes[r + 4 * LANES] = present


@jit(inline="always")
def set_idle(lanes, lane, K):
    """Fill ``lane`` with an arm of zero length and no obstacle (a block's unused lanes: every entry
    the block reads is written); its clearance reads :data:`CLEARANCE_NO_OBSTACLE`."""
    for r in range(L_CH, L_STRAIGHT + 1):
        lanes[r * LANES + lane] = 0.0
    lanes[L_CH * LANES + lane] = 1.0
    lanes[L_STRAIGHT * LANES + lane] = 1.0
    for j in range(K):
        set_obstacle(lanes, lane, j, 0.0, 0.0, 0.0, 0.0, 0.0)


@intrinsic
def _block_clearance(typingctx: Any, lanes: Any, n_body: Any, K: Any, body_r: Any) -> Any:
    if not (isinstance(lanes, types.Array) and lanes.dtype == types.float64 and lanes.ndim == 1 and lanes.layout == "C"):
        return None  # the code below reads rows of a contiguous float64 buffer: numba names the mismatch
    sig = types.void(lanes, types.intp, types.intp, types.float64)

    def codegen(context: Any, builder: ir.IRBuilder, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        n, nk, body_r = args[1], args[2], args[3]
        f64, i64 = ir.DoubleType(), ir.IntType(64)
        vt = ir.VectorType(f64, LANES)

        def const(x: float) -> ir.Constant:
            return ir.Constant(vt, [x] * LANES)

        def at(row: ir.Value) -> ir.Value:
            return builder.bitcast(builder.gep(ary.data, [builder.mul(row, ir.Constant(i64, LANES))]), vt.as_pointer())

        def row(r: int | ir.Value) -> ir.Value:
            return r if isinstance(r, ir.Value) else ir.Constant(i64, r)

        def load(r: int | ir.Value) -> ir.Value:
            return builder.load(at(row(r)), align=8)

        def store(r: int | ir.Value, v: ir.Value) -> None:
            builder.store(v, at(row(r)), align=8)

        def add(r: ir.Value, k: int) -> ir.Value:
            return builder.add(r, ir.Constant(i64, k))

        def broadcast(x: ir.Value) -> ir.Value:
            v = builder.insert_element(ir.Constant(vt, ir.Undefined), x, ir.Constant(ir.IntType(32), 0))
            return builder.shuffle_vector(v, ir.Constant(vt, ir.Undefined), ir.Constant(ir.VectorType(ir.IntType(32), LANES), [0] * LANES))

        fmul, fadd, fsub, fdiv, sel = builder.fmul, builder.fadd, builder.fsub, builder.fdiv, builder.select

        def lt(a: ir.Value, b: ir.Value) -> ir.Value:
            return builder.fcmp_ordered("<", a, b)

        mask = ir.VectorType(ir.IntType(1), LANES)
        sqrt = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]), f"llvm.sqrt.v{LANES}f64")
        any_of = ir.FunctionType(ir.IntType(1), [mask])
        reduce_or = cgutils.get_or_insert_function(builder.module, any_of, f"llvm.vector.reduce.or.v{LANES}i1")
        zero, one = const(0.0), const(1.0)
        p0 = builder.add(ir.Constant(i64, L_OBSTACLES), builder.mul(nk, ir.Constant(i64, N_OBSTACLE_ROWS)))  # point 0's x row

        # the points: the base at the origin, then geometry.half_angle_step's walk (or S xi if straight)
        ch, sh, u, v, ik, ik2, S = (load(r) for r in (L_CH, L_SH, L_U, L_V, L_IK, L_IK2, L_S))
        straight = builder.fcmp_ordered(">", load(L_STRAIGHT), const(0.5))
        for c in range(3):
            store(add(p0, c), zero)
        cm_slot, sm_slot = cgutils.alloca_once_value(builder, one), cgutils.alloca_once_value(builder, zero)
        n1 = builder.sub(n, ir.Constant(i64, 1))
        inv = fdiv(ir.Constant(f64, 1.0), builder.sitofp(n1, f64))
        with cgutils.for_range(builder, n1) as loop:
            m = add(loop.index, 1)
            cm, sm = builder.load(cm_slot), builder.load(sm_slot)
            c_new = fsub(fmul(cm, ch), fmul(sm, sh))
            sm = fadd(fmul(sm, ch), fmul(cm, sh))
            builder.store(c_new, cm_slot)
            builder.store(sm, sm_slot)
            lat = fmul(fmul(sm, sm), ik2)
            at_m = builder.add(p0, builder.mul(m, ir.Constant(i64, 3)))
            store(at_m, sel(straight, zero, fmul(u, lat)))
            store(add(at_m, 1), sel(straight, zero, fmul(v, lat)))
            store(add(at_m, 2), sel(straight, fmul(S, broadcast(fmul(builder.sitofp(m, f64), inv))), fmul(fmul(sm, c_new), ik)))

        # each present sphere: the smallest squared chord distance (geometry.chord_distances2, then
        # first_min: a smaller value wins, NaN never), then min over spheres of its surface clearance
        best_slot = cgutils.alloca_once_value(builder, const(float("inf")))
        any_slot = cgutils.alloca_once_value(builder, ir.Constant(mask, [0] * LANES))
        d2_slot = cgutils.alloca_once_value(builder, const(float("inf")))
        body_rv = broadcast(body_r)
        with cgutils.for_range(builder, nk) as obstacle:
            o = builder.add(ir.Constant(i64, L_OBSTACLES), builder.mul(obstacle.index, ir.Constant(i64, N_OBSTACLE_ROWS)))
            px, py, pz, radius = load(o), load(add(o, 1)), load(add(o, 2)), load(add(o, 3))
            present = builder.fcmp_ordered(">", load(add(o, 4)), const(0.5))
            with builder.if_then(builder.call(reduce_or, [present])):  # a slot no lane has changes nothing: skipped
                builder.store(const(float("inf")), d2_slot)
                with cgutils.for_range(builder, n1) as chord:
                    a = builder.add(p0, builder.mul(chord.index, ir.Constant(i64, 3)))
                    ax, ay, az = load(a), load(add(a, 1)), load(add(a, 2))
                    ex, ey, ez = fsub(load(add(a, 3)), ax), fsub(load(add(a, 4)), ay), fsub(load(add(a, 5)), az)
                    wx, wy, wz = fsub(px, ax), fsub(py, ay), fsub(pz, az)
                    dot = fadd(fadd(fmul(wx, ex), fmul(wy, ey)), fmul(wz, ez))
                    ee = fadd(fadd(fmul(ex, ex), fmul(ey, ey)), fmul(ez, ez))
                    t = fdiv(dot, ee)
                    t = sel(builder.fcmp_ordered("<=", dot, zero), zero, sel(builder.fcmp_ordered(">=", dot, ee), one, t))
                    dx, dy, dz = fsub(wx, fmul(t, ex)), fsub(wy, fmul(t, ey)), fsub(wz, fmul(t, ez))
                    d2 = fadd(fadd(fmul(dx, dx), fmul(dy, dy)), fmul(dz, dz))
                    best_d2 = builder.load(d2_slot)
                    builder.store(sel(lt(d2, best_d2), d2, best_d2), d2_slot)
                clearance = fsub(fsub(builder.call(sqrt, [builder.load(d2_slot)]), radius), body_rv)
                best = builder.load(best_slot)
                builder.store(sel(builder.and_(present, lt(clearance, best)), clearance, best), best_slot)
                builder.store(builder.or_(builder.load(any_slot), present), any_slot)
        store(L_CLEAR, sel(builder.load(any_slot), builder.load(best_slot), const(CLEARANCE_NO_OBSTACLE)))
        return context.get_dummy_value()

    return sig, codegen


def lane_by_lane(lanes: Any, n_body: int, K: int, body_r: float) -> None:
    """:func:`block_clearance` one lane at a time in Python, by the one-arm form's functions (the
    kernels' path under ``NUMBA_DISABLE_JIT=1``, where the vector code does not exist; and a second
    implementation for the tests)."""
    xs, ys, zs, d2 = np.zeros((4, n_body))
    inv = 1.0 / (n_body - 1)
    for lane in range(LANES):
        ch, sh, u, v, ik, ik2, S, straight = (lanes[r * LANES + lane] for r in range(L_CH, L_STRAIGHT + 1))
        cm, sm = 1.0, 0.0
        xs[0], ys[0], zs[0] = 0.0, 0.0, 0.0
        for m in range(1, n_body):
            if straight > 0.5:
                xs[m], ys[m], zs[m] = 0.0, 0.0, S * (m * inv)
            else:
                cm, sm, xs[m], ys[m], zs[m] = half_angle_step(cm, sm, ch, sh, u, v, ik, ik2)
        best, anything = math.inf, False
        for j in range(K):
            r = (L_OBSTACLES + N_OBSTACLE_ROWS * j) * LANES + lane
            if lanes[r + 4 * LANES] > 0.5:
                anything = True
                chord_distances2(xs, ys, zs, n_body - 1, lanes[r], lanes[r + LANES], lanes[r + 2 * LANES], d2)
                best = min(best, math.sqrt(first_min(d2, n_body - 1)[1]) - lanes[r + 3 * LANES] - body_r)
        lanes[L_CLEAR * LANES + lane] = best if anything else CLEARANCE_NO_OBSTACLE


if getattr(config, "DISABLE_JIT", False):  # NUMBA_DISABLE_JIT=1: the kernels run as Python, no LLVM to write vectors for
    _block_clearance = lane_by_lane  # type: ignore[assignment]  # noqa: F811


@jit(inline="always")
def block_clearance(lanes, n_body, K, body_r):
    """Each lane's true-body clearance (m), written to row :data:`L_CLEAR` of ``lanes`` (a float64
    scratch of :func:`block_len` ``(K, n_body)`` entries whose rows :data:`L_CH` ... :data:`L_STRAIGHT`
    and obstacle rows the caller wrote, see the module): min over present spheres of the distance from
    the centre to the polyline of ``n_body >= 2`` backbone points, minus the radius, minus ``body_r``;
    :func:`~cc_rl._nb.geometry.body_clearance_at`'s floats, lane by lane."""
    _block_clearance(lanes, n_body, K, body_r)  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context
