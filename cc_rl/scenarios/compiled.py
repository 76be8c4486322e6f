"""The compiled episode sampler: :func:`sample_nb` = the reference's draw-until-accepted loop as one numba
kernel, and the compiled accept/reject decisions (also behind :func:`cc_rl.scenarios.avoidance_certificate`)."""

from __future__ import annotations

import math
from typing import Any, Dict, Tuple

import numpy as np

from cc_rl import _pcg64
from cc_rl._nb.alloc import empty, empty_bool, empty_int
from cc_rl._nb.jit import jit_borrowing_py, jit_kernel_py
from cc_rl._nb.kinematics import position_exact, true_points
from cc_rl._nb.layouts import (
    F_D,
    F_GOAL,
    F_Q0,
    F_QGOAL,
    F_QHAT0,
    F_RAD,
    F_S,
    SP_BODY_R,
    SP_BOUNCE,
    SP_BOX_HI,
    SP_BOX_LO,
    SP_D,
    SP_DS0,
    SP_DS1,
    SP_EL0,
    SP_EL1,
    SP_ES_MODE,
    SP_ES_OFF0,
    SP_ES_OFF1,
    SP_GO_FIXED,
    SP_GO_JIT,
    SP_GO_MIN,
    SP_GO_Q,
    SP_GRID_D,
    SP_GRID_S,
    SP_IC_HI,
    SP_IC_LO,
    SP_KEEPOUT_TOP,
    SP_LAM0,
    SP_LAM1,
    SP_LS0,
    SP_LS1,
    SP_MARGIN,
    SP_MISS_P,
    SP_N0,
    SP_N1,
    SP_OFF0,
    SP_OFF1,
    SP_OPOS_STD,
    SP_OVEL_STD,
    SP_QHI,
    SP_QLO,
    SP_R0,
    SP_R1,
    SP_RETRIES,
    SP_SPACING,
    SP_SPD0,
    SP_SPD1,
    SP_ST_FIXED,
    SP_ST_JIT,
    SP_ST_MARGIN,
    SP_ST_Q,
    SP_TC0,
    SP_TC1,
    SP_THREE,
    SP_TIP_STD,
    SP_TWO,
    SP_VSTEP,
    SP_XI0,
    SP_XI1,
)
from cc_rl.config import ArmConfig
from cc_rl.reference.obstacles import polyline_dist2_point
from cc_rl.scenarios.reference import candidate_grid
from cc_rl.scenarios.schema import N_AVOID_POINTS, PARKED_POSITION_M, EpisodeSpec

# How :func:`sample_episode` is fast (it returns exactly what the plain reference code
# :func:`sample_once` + :func:`reject_reason` returns -- same specs bit for bit, same rng use):
# * one compiled kernel, :func:`sample_nb`, draws and judges every attempt; numba's Generator methods
#   are numpy's, so its rng calls (the reference's, in the same order) give the same numbers; the
#   noise, last in each attempt, comes from :mod:`cc_rl._pcg64` (numpy's PCG64 and ziggurat, the same
#   numbers) after the attempt is judged: a rejected attempt's noise is only counted;
# * every STORED value (start line, trajectories, goal) is computed with the reference's float
#   operations in the reference's order (:func:`position_exact` = kinematics.position), so it is
#   bit-identical;
# * the accept/reject DECISIONS (goal distance, initial clearance, base keep-out, avoidability) use
#   compiled kernels (:func:`true_points`, ...) whose distances agree with the numpy reference to
#   ~1e-16 m (ulps of 0.1 m values) but are not guaranteed bit-identical; a decision is taken from them
#   only if every compared value is more than ``GUARD_M`` (1e-10 m) from its threshold, otherwise the
#   whole episode is redrawn by the reference code from the rng's saved state. So decisions are those
#   of the reference code exactly.
GUARD_M = 1e-10


# --------------------------------------------------------------------------------------------------
# Fast path of sample_episode (same results as sample_once + reject_reason; see the note at the top)
# --------------------------------------------------------------------------------------------------
_TWO_PI = 2.0 * np.pi


@jit_kernel_py
def _clearance_check_nb(points, centres, offsets, lo, hi, guard):
    """Decision ``any(dist(points[0], centres[n]) - offsets[n] < lo or > hi)`` for one polyline:
    1 = surely yes, -1 = surely no, 0 = undecided (no sure 'yes' and some value within ``guard`` of
    a bound)."""
    undecided = False
    for n in range(centres.shape[0]):
        c = math.sqrt(polyline_dist2_point(points, 0, centres[n, 0], centres[n, 1], centres[n, 2])) - offsets[n]
        if c < lo - guard or c > hi + guard:
            return 1
        if c < lo + guard or c > hi - guard:
            undecided = True
    return 0 if undecided else -1


@jit_kernel_py
def _spheres_nb(points):
    """Bounding spheres (C, 4) = (centre xyz, radius) of the polylines ``points`` (C, M, 3)."""
    C, M = points.shape[0], points.shape[1]
    out = empty((C, 4))
    for c in range(C):
        ox, oy, oz = 0.0, 0.0, 0.0
        for m in range(M):
            ox += points[c, m, 0]
            oy += points[c, m, 1]
            oz += points[c, m, 2]
        ox, oy, oz = ox / M, oy / M, oz / M
        r2 = 0.0
        for m in range(M):
            dx, dy, dz = points[c, m, 0] - ox, points[c, m, 1] - oy, points[c, m, 2] - oz
            r2 = max(r2, dx * dx + dy * dy + dz * dz)
        out[c, 0], out[c, 1], out[c, 2], out[c, 3] = ox, oy, oz, math.sqrt(r2)
    return out


@jit_kernel_py
def _body_of_nb(q0, d, scale, xi):
    """The true body (1, len(xi), 3) of the one configuration q0 (:func:`true_points`)."""
    body = empty((1, xi.shape[0], 3))
    true_points(q0.reshape(1, 3), xi, d, scale, body)
    return body


@jit_kernel_py
def _initial_check_nb(q0, d, scale, xi, centres, offsets, lo, hi, guard):
    """_clearance_check_nb on the true body of q0 at backbone points xi."""
    return _clearance_check_nb(_body_of_nb(q0, d, scale, xi), centres, offsets, lo, hi, guard)


@jit_kernel_py
def _keepout_check_nb(pos, present, radius, top, body_radius, margin, guard):
    """Does some present obstacle, at some step, have clearance (centre distance to the segment
    (0,0,0)-(0,0,top), minus radius, minus body_radius) < margin? 1 / -1 / 0 as _clearance_check_nb."""
    column = np.zeros((1, 2, 3))
    column[0, 1, 2] = top
    undecided = False
    for k in range(pos.shape[1]):
        if not present[k]:
            continue
        off = radius[k] + body_radius
        for i in range(pos.shape[0]):
            c = math.sqrt(polyline_dist2_point(column, 0, pos[i, k, 0], pos[i, k, 1], pos[i, k, 2])) - off
            if c < margin - guard:
                return 1
            if c < margin + guard:
                undecided = True
    return 0 if undecided else -1


@jit_borrowing_py
def _polyline_check_nb(points, c, sphere, px, py, pz, t, guard):
    """Is centre p at least ``t`` from polyline ``points[c]`` (bounding sphere ``sphere`` = centre xyz,
    radius)? 1 = surely, -1 = surely not, 0 = within ``guard`` of ``t``. A centre at least
    ``t + 2 guard`` outside the bounding sphere is surely clear of every segment."""
    ex, ey, ez = px - sphere[0], py - sphere[1], pz - sphere[2]
    far = sphere[3] + t + 2.0 * guard
    if ex * ex + ey * ey + ez * ez >= far * far:
        return 1
    d2 = polyline_dist2_point(points, c, px, py, pz)
    if t > guard and d2 < (t - guard) * (t - guard):  # (a guard beyond t decides nothing surely)
        return -1
    if d2 < (t + guard) * (t + guard):
        return 0
    return 1


@jit_kernel_py
def _certify_nb(
    obs_pos,
    present,
    radius,
    stride,
    margin_hold,
    margin,
    q0,
    grid,
    d,
    scale,
    xi,
    grid_bodies,
    grid_spheres,
    s_max,
    body_radius,
    vstep,
    guard,
    from_last_blocker=True,
):
    """:func:`certificate_reference` after its stride/margin computation, compiled: returns
    ``(status, c)`` with status 1 = candidate ``c`` (0 = q0, else grid row c - 1) is the first whose
    move-and-hold trajectory is clear, -1 = none is, 0 = undecided (a value within ``guard`` of its
    threshold before the first sure answer: the reference must judge).

    Speed-ups that do not change the answer: held-phase centres farther from the base than any body
    point can reach are dropped; a centre well outside a polyline's bounding sphere is clear; with
    ``from_last_blocker``, a target's held body is checked first against the centre that blocked the
    last target (``False``: in time order, the plain loop the tests compare with)."""
    n, K = obs_pos.shape[0], obs_pos.shape[1]
    cut = s_max + body_radius + margin_hold
    n_idx = (n + stride - 1) // stride
    last_extra = (n_idx - 1) * stride != n - 1
    m_max = (n_idx + 1) * K
    centres = empty((m_max, 3))
    thr = empty(m_max)
    when = empty_int(m_max)
    m = 0
    for j in range(n_idx + 1):
        if j < n_idx:
            i = j * stride
        elif last_extra:
            i = n - 1
        else:
            break
        for k in range(K):
            if present[k]:
                px, py, pz = obs_pos[i, k, 0], obs_pos[i, k, 1], obs_pos[i, k, 2]
                e = math.sqrt(px * px + py * py + pz * pz) - radius[k]
                if e < cut + guard:  # keep what may be near (the cut only saves work; it is no threshold)
                    centres[m, 0], centres[m, 1], centres[m, 2] = px, py, pz
                    thr[m] = radius[k] + body_radius + margin_hold
                    when[m] = i
                    m += 1
    q0 = q0.copy()  # one array layout for the candidate targets below
    body0 = _body_of_nb(q0, d, scale, xi)
    sphere0 = _spheres_nb(body0)
    moving = empty((1, xi.shape[0], 3))
    qt = empty((1, 3))
    # no bounding sphere for the moving body: an infinite radius about any finite centre, so every
    # step is measured (the centre must be set: inf - garbage could read as "far outside")
    msphere = np.zeros(4)
    msphere[3] = np.inf
    C = grid.shape[0] + 1
    first = 0
    for c in range(C):
        if c == 0:
            pts, pc, sph, target = body0, 0, sphere0[0], q0
        else:
            pts, pc, sph, target = grid_bodies, c - 1, grid_spheres[c - 1], grid[c - 1]
        dq_max = 0.0
        for j in range(3):
            dq_max = max(dq_max, abs(target[j] - q0[j]))
        n_arr = int(math.ceil(dq_max / vstep))
        verdict = 1
        # holding the target: the scan starts at the centre that blocked the last target (neighbouring
        # targets are mostly blocked by the same sphere at about the same time); a verdict is the
        # minimum over all centres, so the order changes no verdict
        for i in range(m):
            r = first + i if first + i < m else first + i - m
            if when[r] < n_arr - stride:
                continue
            verdict = min(verdict, _polyline_check_nb(pts, pc, sph, centres[r, 0], centres[r, 1], centres[r, 2], thr[r], guard))
            if verdict == -1:  # -1 (surely blocked) outranks 0 (undecided), which outranks 1 (surely clear)
                first = r if from_last_blocker else 0
                break
        if verdict == -1:
            continue
        for t in range(min(n_arr, n)):  # moving towards it, every step
            lim = vstep * t
            for j in range(3):
                qt[0, j] = q0[j] + min(max(target[j] - q0[j], -lim), lim)
            true_points(qt, xi, d, scale, moving)
            for k in range(K):
                if present[k]:
                    verdict = min(
                        verdict,
                        _polyline_check_nb(
                            moving,
                            0,
                            msphere,
                            obs_pos[t, k, 0],
                            obs_pos[t, k, 1],
                            obs_pos[t, k, 2],
                            radius[k] + body_radius + margin,
                            guard,
                        ),
                    )
                    if verdict == -1:
                        break
            if verdict == -1:
                break
        if verdict == -1:
            continue
        return (1, c) if verdict == 1 else (0, -1)
    return -1, -1


@jit_kernel_py
def _goal_ok_nb(q0, qgs, d, scale, min_dist, guard):
    """Index of the first goal configuration whose true tip is >= min_dist from q0's true tip (0 if
    none, as argmax of an all-False mask), or -1 if undecided within ``guard``."""
    xi = np.ones(1)
    t0 = empty((1, 1, 3))
    true_points(q0.reshape(1, 3), xi, d, scale, t0)
    tips = empty((qgs.shape[0], 1, 3))
    true_points(qgs, xi, d, scale, tips)
    for i in range(qgs.shape[0]):
        dx, dy, dz = tips[i, 0, 0] - t0[0, 0, 0], tips[i, 0, 1] - t0[0, 0, 1], tips[i, 0, 2] - t0[0, 0, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if abs(dist - min_dist) <= guard:
            return -1
        if dist >= min_dist:
            return i
    return 0


_XI_CACHE: Dict[int, np.ndarray] = {}
_BODY_CACHE: Dict[Tuple[float, ...], Tuple[np.ndarray, np.ndarray]] = {}


def xi_grid(n: int) -> np.ndarray:
    if n not in _XI_CACHE:
        _XI_CACHE[n] = np.linspace(0.0, 1.0, n)
    return _XI_CACHE[n]


def candidate_bodies(arm: ArmConfig, d_true: float, scale: float, n_samples: int = 125) -> Tuple[np.ndarray, np.ndarray]:
    """Approximate (decision-only) bodies (C, N_AVOID_POINTS, 3) of the fixed candidate grid and their
    bounding spheres (C, 4), cached
    per (d_true, scale, limits): constant for scenarios without model mismatch."""
    grid = candidate_grid(arm, n_samples)
    key = (d_true, scale, arm.tendon_min_m, arm.tendon_max_m, float(grid.shape[0]))
    b = _BODY_CACHE.get(key)
    if b is None:
        bodies = empty((grid.shape[0], N_AVOID_POINTS, 3))
        true_points(grid, xi_grid(N_AVOID_POINTS), d_true, scale, bodies)
        b = (bodies, _spheres_nb(bodies))
        if len(_BODY_CACHE) >= 16:  # mismatch scenarios draw a new (d_true, scale) every episode
            _BODY_CACHE.clear()
        _BODY_CACHE[key] = b
    return b


UNDECIDED_CERT = object()  # certificate_fast's "the reference must judge"


def _certify_spec(
    spec: EpisodeSpec, arm: ArmConfig, margin_m: float, n_samples: int, spacing_m: float, from_last_blocker: bool = True
) -> Tuple[int, int]:
    """:func:`_certify_nb` on an EpisodeSpec (its own true bodies)."""
    present = np.asarray(spec.obstacle_present, dtype=bool)
    pos = np.ascontiguousarray(spec.obstacle_pos, dtype=np.float64)
    stride, margin_hold = _stride_margin_nb(pos, present, spacing_m, margin_m)
    d, s = spec.true_tendon_distance_m, spec.true_length_scale
    return _certify_nb(
        pos,
        present,
        np.ascontiguousarray(spec.obstacle_radius, dtype=np.float64),
        stride,
        float(margin_hold),
        float(margin_m),
        np.ascontiguousarray(spec.q_true0, dtype=np.float64),
        np.ascontiguousarray(candidate_grid(arm, n_samples)),
        d,
        s,
        xi_grid(N_AVOID_POINTS),
        *candidate_bodies(arm, d, s, n_samples),
        max(arm.tendon_max_m, float(np.max(spec.q_true0))) * s,
        arm.body_radius_m,
        arm.max_tendon_speed_m_s * arm.dt_s,
        GUARD_M,
        from_last_blocker,
    )


def certificate_fast(spec: EpisodeSpec, arm: ArmConfig, margin_m: float, n_samples: int = 125, spacing_m: float = 0.002) -> Any:
    """:func:`avoidance_certificate` from compiled kernels; ``UNDECIDED_CERT`` if undecided."""
    if not np.asarray(spec.obstacle_present, dtype=bool).any():
        return np.array(spec.q_true0, dtype=np.float64)
    status, c = _certify_spec(spec, arm, margin_m, n_samples, spacing_m)
    if status == 0:
        return UNDECIDED_CERT
    if status == -1:
        return None
    return np.array(spec.q_true0, dtype=np.float64) if c == 0 else candidate_grid(arm, n_samples)[c - 1].copy()


# --------------------------------------------------------------------------------------------------
# The compiled sampler: sample_once + reject_reason as one numba kernel
# --------------------------------------------------------------------------------------------------
# numba's np.random.Generator methods (uniform, integers, random, standard_normal) are ports of
# numpy's and advance the same bit generator, so the kernel makes the reference's rng calls in the
# reference's order and gets the same numbers (tests/test_scenarios.py checks the methods and whole
# episodes). Stored values use the reference's operations in its order; sin/cos/sqrt/mod are libm's
# in both. One trap: numba folds ``pow(w, 2.0)`` into ``w * w``, numpy scalars call libm ``pow``
# (they differ in ~1e-3 of cases), so the exponents come from the parameter vector at run time.

#: Rejection reasons, in the order of the kernel's counts.

REASONS = ("bounce_start_outside_box", "initial_clearance", "base_keepout", "not_avoidable")
#: Kernel status: accepted / a value within the guard of its threshold (the reference must judge) /
#: max_retries exhausted / a bouncing sphere larger than its box.
OK, UNDECIDED, EXHAUSTED, BOX_TOO_SMALL = 0, 1, 2, 3
#: The kernel's float output is laid out as :data:`cc_rl._nb.layouts.SAMPLED` (F_* indices).


@jit_kernel_py
def _stride_margin_nb(pos, present, spacing, margin):
    """Stride and raised margin of :func:`certificate_reference` (the same float operations: the
    norm as numpy's ``(x0^2 + x1^2) + x2^2``, ``//`` as numpy's floor_divide)."""
    n = pos.shape[0]
    step = 0.0
    for k in range(pos.shape[1]):
        if present[k]:
            for i in range(n - 1):
                dx, dy, dz = pos[i + 1, k, 0] - pos[i, k, 0], pos[i + 1, k, 1] - pos[i, k, 1], pos[i + 1, k, 2] - pos[i, k, 2]
                step = max(step, math.sqrt(dx * dx + dy * dy + dz * dz))
    stride = max(1, int(spacing // step)) if step > 0 else n
    return stride, (margin + 0.5 * step * stride if stride > 1 else margin)


@jit_kernel_py
def _clip3(a, lo, hi, out):
    for j in range(3):
        out[j] = min(max(a[j], lo), hi)


@jit_kernel_py
def _sign_of(i):
    """``rng.choice([-1.0, 1.0])`` given its draw ``i = rng.integers(0, 2)``."""
    return 1.0 if i == 1 else -1.0


@jit_kernel_py
def _noise_fill(state_addr, buf, T, K, count_only):
    """:func:`cc_rl._pcg64.fill` in the reference's order of one candidate's noise: tip (T, 3)
    normals, T uniforms (missing readings), obstacle position then velocity (T+1, K, 3) normals, into
    ``buf`` (length 3 T + T + 6 (T+1) K; unused when ``count_only``)."""
    n_tip, n_obs = 3 * T, 3 * (T + 1) * K
    _pcg64.fill(state_addr, buf, n_tip, T, count_only)
    _pcg64.fill(state_addr, buf if count_only else buf[n_tip + T :], 2 * n_obs, 0, count_only)


@jit_kernel_py
def _draw_noise(rng, native, state_addr, T, K):
    """One candidate's noise as the reference draws it (see :func:`_noise_fill`); ``native``: by
    :mod:`cc_rl._pcg64` from the PCG64 state at ``state_addr`` (the same numbers)."""
    if not native:
        return rng.standard_normal((T, 3)), rng.random(T), rng.standard_normal((T + 1, K, 3)), rng.standard_normal((T + 1, K, 3))
    n_tip, n_obs = 3 * T, 3 * (T + 1) * K
    buf = empty(n_tip + T + 2 * n_obs)
    _noise_fill(state_addr, buf, T, K, False)
    o = n_tip + T
    return (buf[:n_tip].reshape((T, 3)), buf[n_tip:o], buf[o : o + n_obs].reshape((T + 1, K, 3)), buf[o + n_obs :].reshape((T + 1, K, 3)))


@jit_kernel_py
def _skip_noise(rng, native, state_addr, T, K):
    """Advance ``rng`` past one candidate's noise exactly as :func:`_draw_noise` would (natively: counted,
    not computed)."""
    if native:
        _noise_fill(state_addr, empty(0), T, K, True)
    else:
        _draw_noise(rng, False, state_addr, T, K)


@jit_kernel_py
def sample_nb(rng, sp, T, K, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, t, guard, native_next64):
    """Draw until accepted: the reference's rng calls and values (module note). Returns
    ``(status, f, pos, vel, tip_noise, reading_missing, pos_noise, vel_noise, counts)`` with ``f``
    laid out as _F_*, noises already scaled (absent slots zero), ``counts`` the rejections per
    REASONS. On UNDECIDED the rng is mid-draw: the caller restores it and runs the reference.
    ``native_next64``: :func:`cc_rl._pcg64.native_next64_address` (0 = numba's Generator methods only).

    A candidate's noise follows its obstacles in the stream, as in the reference, but is drawn after
    the decisions, which do not use it: a rejected candidate's is only skipped (the same stream)."""
    state_addr, next64 = _pcg64.bitgen_pointers(rng.bit_generator)  # type: ignore[call-arg, var-annotated]  # numba intrinsic: called in jit code without its typing context
    native = native_next64 != 0 and next64 == native_next64
    lo, hi, two, three = sp[SP_QLO], sp[SP_QHI], sp[SP_TWO], sp[SP_THREE]
    f = np.zeros(F_RAD + 2 * K + 3)
    cert = f[F_RAD + 2 * K : F_RAD + 2 * K + 3]
    q0, qg, qh, ref = f[F_Q0 : F_Q0 + 3], f[F_QGOAL : F_QGOAL + 3], f[F_QHAT0 : F_QHAT0 + 3], empty(3)
    radius, present = np.zeros(K), np.zeros(K, dtype=np.bool_)
    pos, vel = empty((T + 1, K, 3)), empty((T + 1, K, 3))
    counts = np.zeros(4, dtype=np.int64)
    bodies, spheres = grid_bodies, grid_spheres
    start, v = empty(3), empty(3)
    e1, e2, e3 = empty_bool(0), empty((0, 3)), empty((0, K, 3))  # returned on failure
    for _ in range(int(sp[SP_RETRIES])):
        d_true = sp[SP_D] * rng.uniform(sp[SP_DS0], sp[SP_DS1])
        scale = rng.uniform(sp[SP_LS0], sp[SP_LS1])
        if sp[SP_ST_FIXED] > 0.5:
            jit = sp[SP_ST_JIT]
            u = rng.uniform(-jit, jit, 3)
            for j in range(3):
                u[j] = sp[SP_ST_Q + j] + u[j]
        else:
            u = rng.uniform(lo + sp[SP_ST_MARGIN], hi - sp[SP_ST_MARGIN], 3)
        _clip3(u, lo, hi, q0)
        if sp[SP_GO_FIXED] > 0.5:
            jit = sp[SP_GO_JIT]
            u = rng.uniform(-jit, jit, 3)
            for j in range(3):
                u[j] = sp[SP_GO_Q + j] + u[j]
            _clip3(u, lo, hi, qg)
        else:
            qgs = rng.uniform(lo, hi, (64, 3))
            gi = _goal_ok_nb(q0, qgs, d_true, scale, sp[SP_GO_MIN], guard)
            if gi < 0:
                return UNDECIDED, f, pos, vel, e2, e1, e3, e3, counts
            qg[:] = qgs[gi]
        sign = rng.integers(0, 2, 3)
        off = rng.uniform(sp[SP_ES_OFF0], sp[SP_ES_OFF1], 3)
        qr = rng.uniform(lo, hi, 3)
        mode = int(sp[SP_ES_MODE])
        if mode == 0:
            qh[:] = qr
        elif mode == 1:
            qh[:] = q0
        else:
            for j in range(3):
                u[j] = q0[j] + _sign_of(sign[j]) * off[j]
            _clip3(u, lo, hi, qh)

        n_obs = rng.integers(int(sp[SP_N0]), int(sp[SP_N1]) + 1)
        radius[:] = 0.0
        present[:] = False
        pos[:, :, 0], pos[:, :, 1], pos[:, :, 2] = PARKED_POSITION_M[0], PARKED_POSITION_M[1], PARKED_POSITION_M[2]
        vel[:] = 0.0
        bad_bounce = False
        for k in range(K):
            lam, xi = rng.uniform(sp[SP_LAM0], sp[SP_LAM1]), rng.uniform(sp[SP_XI0], sp[SP_XI1])
            psi = rng.uniform(0.0, _TWO_PI)
            elev = rng.uniform(sp[SP_EL0], sp[SP_EL1]) * _sign_of(rng.integers(0, 2))
            side = _sign_of(rng.integers(0, 2))
            offset, speed = rng.uniform(sp[SP_OFF0], sp[SP_OFF1]), rng.uniform(sp[SP_SPD0], sp[SP_SPD1])
            tc, r = rng.uniform(sp[SP_TC0], sp[SP_TC1]), rng.uniform(sp[SP_R0], sp[SP_R1])
            bounce = rng.random() < sp[SP_BOUNCE]
            if k >= n_obs:
                continue
            position_exact(
                ((1.0 - lam) * q0[0] + lam * qg[0]) * scale,
                ((1.0 - lam) * q0[1] + lam * qg[1]) * scale,
                ((1.0 - lam) * q0[2] + lam * qg[2]) * scale,
                xi,
                d_true,
                two,
                three,
                ref,
            )
            ce, cp, sps = math.cos(elev), math.cos(psi), math.sin(psi)
            direction = (ce * cp, ce * sps, math.sin(elev))
            normal = (side * -sps, side * cp, side * 0.0)
            for j in range(3):
                start[j] = (ref[j] + offset * normal[j]) - direction[j] * speed * tc
                v[j] = direction[j] * speed
            if bounce:
                outside = False
                for j in range(3):
                    blo, bhi = sp[SP_BOX_LO + j] + r, sp[SP_BOX_HI + j] - r
                    outside = outside or start[j] < blo or start[j] > bhi
                if outside:
                    bad_bounce = True
                    continue
                for j in range(3):
                    blo, bhi = sp[SP_BOX_LO + j] + r, sp[SP_BOX_HI + j] - r
                    if bhi <= blo:
                        return BOX_TOO_SMALL, f, pos, vel, e2, e1, e3, e3, counts
                    W = bhi - blo
                    for i in range(T + 1):
                        m = np.mod(start[j] - blo + t[i] * v[j], 2.0 * W)
                        pos[i, k, j] = blo + W - abs(m - W)
                        vel[i, k, j] = (1.0 if m < W else -1.0) * v[j]
            else:
                for i in range(T + 1):
                    for j in range(3):
                        pos[i, k, j] = start[j] + t[i] * v[j]
                        vel[i, k, j] = v[j]
            radius[k], present[k] = r, True
        # reject_reason, from compiled decisions (each 1 = surely yes, -1 = surely no, 0 = undecided)
        reason = -1
        n_present = 0
        for k in range(K):
            n_present += present[k]
        if bad_bounce:
            reason = 0
        elif n_present == 0:
            cert[:] = q0
        else:
            centres, offsets = empty((n_present, 3)), empty(n_present)
            m = 0
            for k in range(K):
                if present[k]:
                    centres[m] = pos[0, k]
                    offsets[m] = radius[k] + sp[SP_BODY_R]
                    m += 1
            dec = _initial_check_nb(q0, d_true, scale, xi_body, centres, offsets, sp[SP_IC_LO], sp[SP_IC_HI], guard)
            if dec == 1:
                reason = 1
            elif dec == -1:
                dec = _keepout_check_nb(pos, present, radius, sp[SP_KEEPOUT_TOP], sp[SP_BODY_R], sp[SP_MARGIN], guard)
                if dec == 1:
                    reason = 2
                elif dec == -1:
                    stride, margin = _stride_margin_nb(pos, present, sp[SP_SPACING], sp[SP_MARGIN])
                    if d_true != sp[SP_GRID_D] or scale != sp[SP_GRID_S]:  # mismatch: this draw's own bodies
                        bodies = empty(grid_bodies.shape)
                        true_points(grid, xi_avoid, d_true, scale, bodies)
                        spheres = _spheres_nb(bodies)
                    else:
                        bodies, spheres = grid_bodies, grid_spheres
                    dec, ci = _certify_nb(
                        pos,
                        present,
                        radius,
                        stride,
                        margin,
                        sp[SP_MARGIN],
                        q0,
                        grid,
                        d_true,
                        scale,
                        xi_avoid,
                        bodies,
                        spheres,
                        sp[SP_QHI] * scale,
                        sp[SP_BODY_R],
                        sp[SP_VSTEP],
                        guard,
                    )
                    if dec == -1:
                        reason = 3
                    elif dec == 1 and ci == 0:
                        cert[:] = q0
                    elif dec == 1:
                        cert[:] = grid[ci - 1]
            if dec == 0:
                return UNDECIDED, f, pos, vel, e2, e1, e3, e3, counts
        if reason >= 0:
            counts[reason] += 1
            _skip_noise(rng, native, state_addr, T, K)
            continue

        # accepted: its noise, _finish's scaling and the goal point
        tip_noise, missing_draw, pos_noise, vel_noise = _draw_noise(rng, native, state_addr, T, K)
        tip_noise *= sp[SP_TIP_STD]
        missing = missing_draw < sp[SP_MISS_P]
        for i in range(T + 1):
            for k in range(K):
                for j in range(3):
                    if present[k]:
                        pos_noise[i, k, j] *= sp[SP_OPOS_STD]
                        vel_noise[i, k, j] *= sp[SP_OVEL_STD]
                    else:
                        pos_noise[i, k, j] = 0.0
                        vel_noise[i, k, j] = 0.0
        position_exact(qg[0] * scale, qg[1] * scale, qg[2] * scale, 1.0, d_true, two, three, f[F_GOAL : F_GOAL + 3])
        f[F_D], f[F_S] = d_true, scale
        f[F_RAD : F_RAD + K] = radius
        for k in range(K):
            f[F_RAD + K + k] = 1.0 if present[k] else 0.0
        return OK, f, pos, vel, tip_noise, missing, pos_noise, vel_noise, counts
    return EXHAUSTED, f, pos, vel, e2, e1, e3, e3, counts
