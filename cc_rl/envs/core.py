"""The ONE simulation step of cc_rl: scalar numba kernels looped over N arms (:class:`BatchSim`).

The single env (:mod:`cc_rl.envs.tendon_arm_avoid`) and the batched VectorEnv both drive a
:class:`BatchSim`; nothing else in the project advances an arm. The maths mirrors the readable numpy
references, and ``tests/test_core.py`` holds every kernel equal to them:

* kinematics (docs/model.md §1) -> :mod:`cc_rl.kinematics` (the stable bending-vector form ``u, v``,
  even functions ``g1, g2`` with a series below ``w < 1e-2``), to 1e-12;
* EKF step (docs/model.md §4, eq. 13) -> :mod:`cc_rl.estimation`, to 1e-9 over whole trajectories;
* potential-field planner (docs/model.md §5) -> :mod:`cc_rl.planner`, to 1e-9.

Kernels are ``@njit(cache=True)`` with fastmath OFF (results match numpy to ~1e-12) and
``error_model="numpy"`` (a division by zero gives inf/nan like numpy instead of raising). Nothing is
compiled at import: numba compiles (or loads its on-disk cache) at the first call, i.e. when the
first :class:`BatchSim` is built.

Step semantics (docs/architecture.md), for each arm ``i`` at step ``t -> t+1``:

1. Action ``a`` (N, 3): finite values are clipped to [-1, 1]. Residual variant
   (``residual_scale`` not None): ``a = clip(base + residual_scale * clip(r, -1, 1), -1, 1)`` where
   ``base`` is the planner on the current observation's quantities (EKF estimate, goal, tracked
   obstacles) divided by the motor limit, computed here in float64.
2. Commanded tendon speeds ``u = a * max_tendon_speed_m_s``; the TRUE arm moves
   ``q <- clip(q + dt u, tendon_min_m, tendon_max_m)`` per tendon (end stops).
3. Obstacles advance to step ``t+1``. Clearance on the TRUE body: ``n_body_points`` backbone points
   at ``xi = linspace(0, 1, n)`` of the true arm form a polyline; for each present obstacle the
   point-to-segment distance from its true centre, minus its radius, minus ``body_radius_m``;
   ``clearance_m`` is the minimum over obstacles, and :data:`CLEARANCE_NO_OBSTACLE` (1.0 m) when no
   obstacle is present. ``collided = clearance_m < 0``.
   The true arm has ``d = spec.true_tendon_distance_m`` and arc length
   ``s = spec.true_length_scale * mean(q)``; since the bending vector is homogeneous of degree 0 in
   ``q`` this is exactly ``kinematics.position(true_length_scale * q, xi, true_tendon_distance_m)``.
4. Tip reading ``y = p_true(q, 1) + tip_noise[t+1]`` unless ``reading_missing[t+1]``; the EKF predicts
   with the COMMANDED ``u`` (it does not know about end stops) and updates with ``y`` when present
   (predict only otherwise).
5. Observation (float32, clipped to :attr:`BatchSim.obs_low`/``obs_high``), reward, flags, info;
   the residual variant computes the next ``base``.

Reward (TaskConfig): ``r = -(w_d min(e / distance_scale_m, 1) + w_g [e >= goal_tolerance_m] +
effort_weight mean(a^2)) - collision_penalty * collided`` with ``e`` the true tip error and ``a`` the
applied action; ``collision_penalty`` is ``(T + 1) c_max`` in ``"penalty"`` mode, 0 in
``"constrained"`` mode. ``is_success`` is evaluated at every step as (no collision so far in the
episode) and (true tip error < goal_tolerance_m); it is meaningful at the episode's last step.
``terminated = collided`` in ``"penalty"`` mode; ``truncated`` = the step count reached
``max_episode_steps`` and not terminated. Stepping an arm past its last step keeps the
last obstacle/noise row (no out-of-bounds read); auto-reset is the caller's job (``load_episode``).
"""

from __future__ import annotations

import functools
import itertools
import math
import mmap
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Dict, Optional, Sequence

import numpy as np
from llvmlite import ir
from numba import njit, typed, types
from numba.core import cgutils
from numba.extending import intrinsic

from cc_rl import _numba_cache
from cc_rl import scenarios as _scenarios
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, SensorConfig, TaskConfig

_numba_cache.install()  # caches stamped with the whole package (see there)

__all__ = ["BatchSim", "obs_layout", "obs_bounds", "CLEARANCE_NO_OBSTACLE", "INFO_KEYS"]

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
_SQRT3 = math.sqrt(3.0)
_SERIES_W = 1e-2

#: ``clearance_m`` reported when no obstacle is present (a finite "far away" value, in m).
CLEARANCE_NO_OBSTACLE = 1.0

# --------------------------------------------------------------------------------------------------
# Packed layouts (module constants are compile-time constants in numba)
# --------------------------------------------------------------------------------------------------
# params (1-D float64)
P_D, P_DT, P_QMIN, P_QMAX, P_VMAX, P_BODY_R = 0, 1, 2, 3, 4, 5
P_Q, P_R = 6, 7
P_C, P_ETA, P_RHO0, P_DAMP, P_WHOLE, P_NPSP = 8, 9, 10, 11, 12, 13
P_TOL, P_TERM, P_DSCALE, P_PEN, P_WE = 14, 15, 16, 17, 18
P_RES, P_RESSCALE, P_T, P_K, P_NBODY, P_P0 = 19, 20, 21, 22, 23, 24
P_QC, P_QH = 25, 26  # centre and half-width of the tendon range (the q_hat scale)
P_WD, P_WG = 27, 28  # distance and goal weights of the step cost
N_PARAMS = 29
# state (N, S) float64
S_Q, S_X, S_P, S_PREV, S_BASE, S_Y, S_YVALID = 0, 3, 6, 15, 18, 21, 24
N_STATE = 25
# info (N, M) float64
I_CLEAR, I_COLL, I_EVER, I_COST, I_SUCC, I_TIPERR, I_ESTQ, I_ESTTIP = 0, 1, 2, 3, 4, 5, 6, 7
I_ACT, I_BASE, I_RESID = 8, 11, 14
N_INFO = 17
# episode static (N, E) float64: goal 3, true d, true length scale, radius K, present K
E_GOAL, E_TRUED, E_TRUES, E_RAD = 0, 3, 4, 5
# episode rows (N, T+1, W) float64, row = step number: true centre 3K, tracked centre 3K,
# tracked velocity 3K, tip noise 3, reading missing 1 (row 0 of the last two is unused)

#: info keys exposed per step (see :meth:`BatchSim.info_dict`).
INFO_KEYS = (
    "cost",
    "is_success",
    "clearance_m",
    "collided",
    "ever_collided",
    "tip_error_m",
    "est_tendon_error_m",
    "est_tip_error_m",
    "action",
)


# --------------------------------------------------------------------------------------------------
# Observation (v1): every entry of order 1 through a FIXED scale (a registered env must be stationary:
# no running statistics). One table, read by obs_layout, obs_bounds, decode_observation and the docs.
# --------------------------------------------------------------------------------------------------
#: Backbone coordinates of the PSPs in the observation (the paper's three, tip first), whatever the
#: base planner uses.
OBS_PSP_XI = (1.0, 2.0 / 3.0, 1.0 / 3.0)
#: Points of the ESTIMATED body polyline behind the per-obstacle clearance features (10 mm chords).
N_EST_BODY_POINTS = 11
POS_SCALE_M = 0.1  # positions (tip reading, PSPs, goal, obstacle centres) / 0.1 m (~ the arm's length)
GOAL_ERROR_SCALE_M = 0.05  # goal - estimated tip
VEL_SCALE_M_S = 0.05  # tracked obstacle velocities
RADIUS_SCALE_M = 0.01  # obstacle radii
CLEARANCE_SCALE_M = 0.05  # estimated body-to-sphere clearance
STD_REF_M = 1e-3  # q_std_log = log10(std / 1 mm)
CLEARANCE_OBS_MAX = 4.0  # clearance feature's upper bound (0.2 m), also its value for an empty slot
#: Entries per obstacle slot: tracked centre 3, tracked velocity 3, radius 1, present 1,
#: estimated clearance 1, unit vector from the closest estimated body point to the centre 3.
OBSTACLE_SLOT = 12

#: (name, width, low, high) of the observation blocks in order; ``per_slot`` blocks repeat per obstacle
#: slot inside ``obstacles``. See the env docstring for meaning and scale of each entry.
_OBS_BLOCKS = (
    ("q_hat", 3, -2.0, 2.0),
    ("q_std_log", 3, -3.0, 3.0),
    ("tip_reading", 3, -5.0, 5.0),
    ("tip_reading_valid", 1, 0.0, 1.0),
    ("psp_hat", 3 * len(OBS_PSP_XI), -5.0, 5.0),
    ("goal", 3, -5.0, 5.0),
    ("goal_error_hat", 3, -5.0, 5.0),
    ("obstacles", None, None, None),
    ("prev_action", 3, -1.0, 1.0),
    ("base_action", 3, -1.0, 1.0),  # residual variant only
)
_SLOT_BOUNDS = (
    (3, -5.0, 5.0),  # centre / POS_SCALE_M
    (3, -20.0, 20.0),  # velocity / VEL_SCALE_M_S (1 m/s)
    (1, 0.0, 50.0),  # radius / RADIUS_SCALE_M (0.5 m)
    (1, 0.0, 1.0),  # present
    (1, -1.0, CLEARANCE_OBS_MAX),  # estimated clearance / CLEARANCE_SCALE_M
    (3, -1.0, 1.0),  # unit vector
)


def obs_layout(max_obstacles: int, residual: bool = False) -> Dict[str, slice]:
    """Slices of the observation vector, in order (``base_action`` only for the residual variant)."""
    out, i = {}, 0
    for name, n, _, _ in _OBS_BLOCKS:
        if name == "base_action" and not residual:
            continue
        n = OBSTACLE_SLOT * max_obstacles if n is None else n
        out[name] = slice(i, i + n)
        i += n
    return out


def obs_bounds(max_obstacles: int, residual: bool = False):
    """Finite ``(low, high)`` float32 bounds of the observation; values are clipped to them."""
    lay = obs_layout(max_obstacles, residual)
    n = max(s.stop for s in lay.values())
    lo, hi = np.zeros(n), np.zeros(n)
    for name, _, blo, bhi in _OBS_BLOCKS:
        if name in lay and blo is not None:
            lo[lay[name]], hi[lay[name]] = blo, bhi
    o = lay["obstacles"].start
    for _ in range(max_obstacles):
        for w, blo, bhi in _SLOT_BOUNDS:
            lo[o : o + w], hi[o : o + w] = blo, bhi
            o += w
    return lo.astype(np.float32), hi.astype(np.float32)


def decode_observation(obs: np.ndarray, arm: ArmConfig, max_obstacles: int, residual: bool = False) -> Dict[str, np.ndarray]:
    """The physical quantities (SI units, float64) a planner reads from observations ``obs`` (n, dim):
    ``q_hat`` (n, 3) m, ``goal`` (n, 3) m, ``obstacle_pos`` (n, K, 3) m, ``obstacle_present`` (n, K)
    bool, ``obstacle_vel`` (n, K, 3) m/s, ``obstacle_radius`` (n, K) m, ``q_std`` (n, 3) m. The same
    float operations as the step kernel's base planner, so a planner on them reproduces its base (to
    ~1e-9: the two planners' 3x3 solves differ in rounding)."""
    o = np.asarray(obs, dtype=np.float64)
    lay = obs_layout(max_obstacles, residual)
    centre, half = 0.5 * (arm.tendon_min_m + arm.tendon_max_m), 0.5 * (arm.tendon_max_m - arm.tendon_min_m)
    slots = o[:, lay["obstacles"]].reshape(len(o), max_obstacles, OBSTACLE_SLOT)
    return {
        "q_hat": o[:, lay["q_hat"]] * half + centre,
        "q_std": STD_REF_M * 10.0 ** o[:, lay["q_std_log"]],
        "goal": o[:, lay["goal"]] * POS_SCALE_M,
        "obstacle_pos": slots[..., 0:3] * POS_SCALE_M,
        "obstacle_vel": slots[..., 3:6] * VEL_SCALE_M_S,
        "obstacle_radius": slots[..., 6] * RADIUS_SCALE_M,
        "obstacle_present": slots[..., 7] > 0.5,
    }


# ==================================================================================================
# Scalar kernels
# ==================================================================================================
@intrinsic
def _prefetch(typingctx, addr):
    """LLVM's prefetch (read, keep in all cache levels) of the byte at address ``addr``."""
    def codegen(context, builder, signature, args):
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]), "llvm.prefetch.p0")
        builder.call(fn, [builder.inttoptr(args[0], i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.void(types.intp), codegen


@njit(**_JIT)
def _g(w):
    """g1 = (1 - cos th)/th^2, g2 = sin th/th and their w-derivatives, w = th^2 (as kinematics._g)."""
    if w < _SERIES_W:
        g1 = 0.5 - w / 24.0 + w**2 / 720.0 - w**3 / 40320.0
        g2 = 1.0 - w / 6.0 + w**2 / 120.0 - w**3 / 5040.0
        dg1 = -1.0 / 24.0 + w / 360.0 - w**2 / 13440.0 + w**3 / 907200.0
        dg2 = -1.0 / 6.0 + w / 60.0 - w**2 / 1680.0 + w**3 / 90720.0
    else:
        th = math.sqrt(w)
        st, ct = math.sin(th), math.cos(th)
        h = 0.5 * th
        sh = math.sin(h) / h
        g1 = 0.5 * sh * sh
        g2 = st / th
        dg1 = (th * st - 2.0 * (1.0 - ct)) / (2.0 * th**4)
        dg2 = (th * ct - st) / (2.0 * th**3)
    return g1, g2, dg1, dg2


@njit(**_JIT)
def position_point(l1, l2, l3, xi, d, scale):
    """Backbone point ``p(q, xi)`` (m) of an arm with tendon distance ``d`` and arc length
    ``scale * mean(q)``; equals ``kinematics.position(scale * q, xi, d)``."""
    lp = l1 + l2 + l3
    u = _SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * (scale * lp) / 3.0
    g1, g2, _, _ = _g((u * u + v * v) * L * L)
    lat = L * L * g1
    return u * lat, v * lat, L * g2


@njit(**_JIT)
def jacobian_tuple(l1, l2, l3, xi, d):
    """``J(q, xi) = dp/dq`` as a row-major 9-tuple (kept in registers by callers); mirrors
    ``kinematics.jacobian``."""
    lp = l1 + l2 + l3
    u = _SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * lp / 3.0
    k2 = u * u + v * v
    g1, g2, dg1, dg2 = _g(k2 * L * L)
    L2 = L * L
    c_uv = 2.0 * L2 * L2 * dg1
    a00 = L2 * g1 + u * u * c_uv
    a10 = u * v * c_uv
    a20 = 2.0 * u * L2 * L * dg2
    a01 = u * v * c_uv
    a11 = L2 * g1 + v * v * c_uv
    a21 = 2.0 * v * L2 * L * dg2
    lat_L = 2.0 * L * g1 + 2.0 * k2 * L2 * L * dg1
    a02 = u * lat_L
    a12 = v * lat_L
    a22 = g2 + 2.0 * k2 * L2 * dg2
    inv = 1.0 / lp
    cu = (_SQRT3 / d) * inv
    cv = (1.0 / d) * inv
    # rows of d(u, v, L)/dq
    du0, du1, du2 = -u * inv, cu - u * inv, -cu - u * inv
    dv0, dv1, dv2 = -2.0 * cv - v * inv, cv - v * inv, cv - v * inv
    dL = xi / 3.0
    return (
        a00 * du0 + a01 * dv0 + a02 * dL, a00 * du1 + a01 * dv1 + a02 * dL, a00 * du2 + a01 * dv2 + a02 * dL,
        a10 * du0 + a11 * dv0 + a12 * dL, a10 * du1 + a11 * dv1 + a12 * dL, a10 * du2 + a11 * dv2 + a12 * dL,
        a20 * du0 + a21 * dv0 + a22 * dL, a20 * du1 + a21 * dv1 + a22 * dL, a20 * du2 + a21 * dv2 + a22 * dL,
    )


@njit(**_JIT)
def solve3(M, b0, b1, b2):
    """Solve ``M x = b`` for a 3x3 ``M`` (row-major 9-tuple) by LU with partial pivoting (as LAPACK
    gesv: the largest pivot, the first one on ties); returns ``x`` as 3 floats."""
    r0, r1, r2 = (M[0], M[1], M[2], b0), (M[3], M[4], M[5], b1), (M[6], M[7], M[8], b2)
    p, best = 0, abs(r0[0])
    if abs(r1[0]) > best:
        p, best = 1, abs(r1[0])
    if abs(r2[0]) > best:
        p = 2
    if p == 1:
        r0, r1 = r1, r0
    elif p == 2:
        r0, r2 = r2, r0
    f = r1[0] / r0[0]
    r1 = (f, r1[1] - f * r0[1], r1[2] - f * r0[2], r1[3] - f * r0[3])
    f = r2[0] / r0[0]
    r2 = (f, r2[1] - f * r0[1], r2[2] - f * r0[2], r2[3] - f * r0[3])
    if abs(r2[1]) > abs(r1[1]):
        r1, r2 = r2, r1
    f = r2[1] / r1[1]
    r2 = (r2[0], f, r2[2] - f * r1[2], r2[3] - f * r1[3])
    x2 = r2[3] / r2[2]
    x1 = (r1[3] - r1[2] * x2) / r1[1]
    x0 = ((r0[3] - r0[1] * x1) - r0[2] * x2) / r0[0]
    return x0, x1, x2


@njit(**_JIT)
def dls_apply(J, lam2, vx, vy, vz):
    """Damped least squares ``J^T (J J^T + lam2 I)^-1 v`` for ``J`` a row-major 9-tuple; 3 floats."""
    M = _mm_t(J, J)
    M = (M[0] + lam2, M[1], M[2], M[3], M[4] + lam2, M[5], M[6], M[7], M[8] + lam2)
    y0, y1, y2 = solve3(M, vx, vy, vz)
    return J[0] * y0 + J[3] * y1 + J[6] * y2, J[1] * y0 + J[4] * y1 + J[7] * y2, J[2] * y0 + J[5] * y1 + J[8] * y2


@njit(**_JIT)
def planner_point(x, goal, opos, present, K, prm, psp_xi, out):
    """The potential-field command ``u`` (m/s), written into ``out`` (3,); mirrors planner.planner_action.

    ``x`` (3,) EKF estimate, ``goal`` (3,), ``opos`` (3K,) tracked centres, ``present`` (K,) 0/1.
    """
    d = prm[P_D]
    c = prm[P_C]
    eta = prm[P_ETA]
    rho0 = prm[P_RHO0]
    lam = prm[P_DAMP]
    lam2 = lam * lam
    vmax = prm[P_VMAX]
    whole = prm[P_WHOLE] > 0.5
    n_psp = psp_xi.shape[0] if whole else 1
    l1, l2, l3 = x[0], x[1], x[2]
    px, py, pz = position_point(l1, l2, l3, 1.0, d, 1.0)
    vax = -c * (px - goal[0])
    vay = -c * (py - goal[1])
    vaz = -c * (pz - goal[2])
    u0, u1, u2 = dls_apply(jacobian_tuple(l1, l2, l3, 1.0, d), lam2, vax, vay, vaz)
    for j in range(K):
        if present[j] < 0.5:
            continue
        ox, oy, oz = opos[3 * j], opos[3 * j + 1], opos[3 * j + 2]
        best = np.inf
        kbest = 0
        bx, by, bz = 0.0, 0.0, 0.0
        for k in range(n_psp):
            xi = psp_xi[k] if whole else 1.0
            qx, qy, qz = position_point(l1, l2, l3, xi, d, 1.0)
            rho = math.sqrt((qx - ox) ** 2 + (qy - oy) ** 2 + (qz - oz) ** 2)
            if rho < best:
                best, kbest = rho, k
                bx, by, bz = qx, qy, qz
        rho = best
        if rho < rho0:
            f = eta * (1.0 / rho - 1.0 / rho0) * (1.0 / rho**2) / rho
            xi = psp_xi[kbest] if whole else 1.0
            r0, r1, r2 = dls_apply(jacobian_tuple(l1, l2, l3, xi, d), lam2, f * (bx - ox), f * (by - oy), f * (bz - oz))
            u0 += r0
            u1 += r1
            u2 += r2
    m = max(abs(u0), abs(u1), abs(u2))
    if m > vmax:
        s = vmax / m
        u0 *= s
        u1 *= s
        u2 *= s
    out[0], out[1], out[2] = u0, u1, u2


# 3x3 products on row-major 9-tuples, each entry summed left to right (a0 b0 + a1 b1) + a2 b2 as the
# loops they replace: local scalars stay in registers (array scratch made every store a possible alias).
@njit(**_JIT)
def _mm(A, B):
    """A @ B."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7], A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7], A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7], A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@njit(**_JIT)
def _t(A):
    """A^T."""
    return A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8]


@njit(**_JIT)
def _mm_t(A, B):
    """A @ B^T (the same sums as _mm: entry (r, c) = (A[r,0] B[c,0] + A[r,1] B[c,1]) + A[r,2] B[c,2])."""
    return _mm(A, _t(B))


@njit(**_JIT)
def inv3_tuple(A):
    """``A^-1`` of a row-major 9-tuple by the adjugate (closed form; used for the EKF's innovation
    covariance ``S = C P C^T + r I``, symmetric positive definite with eigenvalues >= r > 0)."""
    a, b, c, d, e, f, g, h, k = A
    c00 = e * k - f * h
    c01 = f * g - d * k
    c02 = d * h - e * g
    idet = 1.0 / (a * c00 + b * c01 + c * c02)
    return (
        c00 * idet, (c * h - b * k) * idet, (b * f - c * e) * idet,
        c01 * idet, (a * k - c * g) * idet, (c * d - a * f) * idet,
        c02 * idet, (b * g - a * h) * idet, (a * e - b * d) * idet,
    )


@njit(**_JIT)
def ekf_point(x, P, u0, u1, u2, has_y, y0, y1, y2, dt, q, r, d):
    """One EKF step (eq. 13) in place on ``x`` (3,) and ``P`` (3, 3); predict only if not ``has_y``.

    Predict ``x- = x + dt u``, ``P- = P + q I``; update with ``C = J(x-, 1)``:
    ``K = P- C^T (C P- C^T + r I)^-1``, ``x = x- + K (y - p(x-, 1))``, ``P = (I - K C) P-``,
    the last evaluated in the algebraically equal Joseph form ``(I-KC) P- (I-KC)^T + K R K^T`` exactly
    as filterpy (the reference :class:`cc_rl.estimation.PaperEKF`) does, which keeps P symmetric.
    """
    x[0] += dt * u0
    x[1] += dt * u1
    x[2] += dt * u2
    P[0, 0] += q
    P[1, 1] += q
    P[2, 2] += q
    if not has_y:
        return
    l1, l2, l3 = x[0], x[1], x[2]
    hx, hy, hz = position_point(l1, l2, l3, 1.0, d, 1.0)
    C = jacobian_tuple(l1, l2, l3, 1.0, d)
    Pm = (P[0, 0], P[0, 1], P[0, 2], P[1, 0], P[1, 1], P[1, 2], P[2, 0], P[2, 1], P[2, 2])
    PHT = _mm_t(Pm, C)  # P C^T
    S = _mm(C, PHT)
    S = (S[0] + r, S[1], S[2], S[3], S[4] + r, S[5], S[6], S[7], S[8] + r)
    K = _mm(PHT, inv3_tuple(S))
    e0, e1, e2 = y0 - hx, y1 - hy, y2 - hz
    x[0] = l1 + K[0] * e0 + K[1] * e1 + K[2] * e2
    x[1] = l2 + K[3] * e0 + K[4] * e1 + K[5] * e2
    x[2] = l3 + K[6] * e0 + K[7] * e1 + K[8] * e2
    # Joseph form, as filterpy: IKC = I - K C; P = IKC P- IKC^T + r K K^T
    KC = _mm(K, C)
    IKC = (1.0 - KC[0], 0.0 - KC[1], 0.0 - KC[2], 0.0 - KC[3], 1.0 - KC[4], 0.0 - KC[5], 0.0 - KC[6], 0.0 - KC[7], 1.0 - KC[8])
    B = _mm_t(_mm(IKC, Pm), IKC)
    KK = _mm_t(K, K)
    for k in range(9):
        P[k // 3, k % 3] = B[k] + r * KK[k]


@njit(**_JIT)
def segment_distance2(ax, ay, az, bx, by, bz, px, py, pz):
    """Squared distance (m^2) from point p to the segment [a, b]."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    wx, wy, wz = px - ax, py - ay, pz - az
    dot = wx * ex + wy * ey + wz * ez
    if dot <= 0.0:  # closest to a (also a degenerate segment)
        return wx * wx + wy * wy + wz * wz
    ee = ex * ex + ey * ey + ez * ez
    if dot >= ee:  # closest to b
        dx, dy, dz = wx - ex, wy - ey, wz - ez
        return dx * dx + dy * dy + dz * dz
    t = dot / ee  # interior: the only case that needs a division
    dx, dy, dz = wx - t * ex, wy - t * ey, wz - t * ez
    return dx * dx + dy * dy + dz * dz


@njit(**_JIT)
def body_clearance(l1, l2, l3, d, scale, n_body, opos, radius, present, K, body_r):
    """Min over present obstacles of (polyline distance to centre - radius - body_r), m.

    The polyline joins ``n_body`` backbone points at ``xi = j / (n_body - 1)`` of the arm with tendon
    distance ``d`` and arc length ``scale * mean(q)``. :data:`CLEARANCE_NO_OBSTACLE` if none present.

    Fast form (same points as :func:`position_point` to rounding, ~1e-17 m): with bending vector
    ``(u, v)``, curvature ``k = |(u, v)|`` and half bend angle ``phi_j = k L_j / 2`` at point j,
    ``p_j = (u, v) 2 sin^2(phi_j) / k^2, 2 sin(phi_j) cos(phi_j) / k``; ``phi_j = j phi_1``, so the
    sines/cosines follow by complex multiplication (one sin/cos per call, not per point). Distances
    are compared squared, one sqrt per obstacle (sqrt is monotone: the same minimum).
    """
    n_pres = 0
    for j in range(K):
        if present[j] > 0.5:
            n_pres += 1
    if n_pres == 0:
        return CLEARANCE_NO_OBSTACLE
    lp = l1 + l2 + l3
    u = _SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    S = (scale * lp) / 3.0  # arc length
    k2 = u * u + v * v
    straight = not (k2 > 1e-30)
    h = 0.0
    ik = 0.0
    ik2 = 0.0
    if not straight:
        k = math.sqrt(k2)
        h = 0.5 * k * S / (n_body - 1)
        ik = 2.0 / k
        ik2 = 2.0 / k2
    ch, sh = math.cos(h), math.sin(h)
    inv = 1.0 / (n_body - 1)
    best = np.inf
    for g in range(0, K, 4):  # obstacles in groups of 4: each group walks the polyline once
        p0 = present[g] > 0.5
        p1 = g + 1 < K and present[g + 1] > 0.5
        p2 = g + 2 < K and present[g + 2] > 0.5
        p3 = g + 3 < K and present[g + 3] > 0.5
        if not (p0 or p1 or p2 or p3):
            continue
        o0x, o0y, o0z = (opos[3 * g], opos[3 * g + 1], opos[3 * g + 2]) if p0 else (0.0, 0.0, 0.0)
        o1x, o1y, o1z = (opos[3 * g + 3], opos[3 * g + 4], opos[3 * g + 5]) if p1 else (0.0, 0.0, 0.0)
        o2x, o2y, o2z = (opos[3 * g + 6], opos[3 * g + 7], opos[3 * g + 8]) if p2 else (0.0, 0.0, 0.0)
        o3x, o3y, o3z = (opos[3 * g + 9], opos[3 * g + 10], opos[3 * g + 11]) if p3 else (0.0, 0.0, 0.0)
        d0 = d1 = d2 = d3 = np.inf
        cm, sm = 1.0, 0.0
        ax, ay, az = 0.0, 0.0, 0.0  # xi = 0 is the base, at the origin
        for m in range(1, n_body):
            if straight:
                bx, by, bz = 0.0, 0.0, S * (m * inv)
            else:
                c_new = cm * ch - sm * sh
                sm = sm * ch + cm * sh
                cm = c_new
                lat = sm * sm * ik2
                bx, by, bz = u * lat, v * lat, sm * cm * ik
            if p0:
                e = segment_distance2(ax, ay, az, bx, by, bz, o0x, o0y, o0z)
                if e < d0:
                    d0 = e
            if p1:
                e = segment_distance2(ax, ay, az, bx, by, bz, o1x, o1y, o1z)
                if e < d1:
                    d1 = e
            if p2:
                e = segment_distance2(ax, ay, az, bx, by, bz, o2x, o2y, o2z)
                if e < d2:
                    d2 = e
            if p3:
                e = segment_distance2(ax, ay, az, bx, by, bz, o3x, o3y, o3z)
                if e < d3:
                    d3 = e
            ax, ay, az = bx, by, bz
        if p0:
            best = min(best, math.sqrt(d0) - radius[g] - body_r)
        if p1:
            best = min(best, math.sqrt(d1) - radius[g + 1] - body_r)
        if p2:
            best = min(best, math.sqrt(d2) - radius[g + 2] - body_r)
        if p3:
            best = min(best, math.sqrt(d3) - radius[g + 3] - body_r)
    return best


@njit(**_JIT)
def _clip(v, lo, hi):
    if v != v:  # NaN -> 0 (then clipped); never reached in a healthy run
        v = 0.0
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


# ==================================================================================================
# Per-arm step and batch loop
# ==================================================================================================
@njit(**_JIT)
def _measure(i, row, prm, ep, es, st, info, with_est=True):
    """Clearance, collision flags and error metrics of arm ``i`` at episode row ``row`` (the estimate
    errors only ``with_est``: the step computes them after its EKF update). Returns ``(collided,
    true tip x, y, z)``."""
    K = int(prm[P_K])
    q = st[i, S_Q : S_Q + 3]
    td, ts = es[i, E_TRUED], es[i, E_TRUES]
    rad = es[i, E_RAD : E_RAD + K]
    pres = es[i, E_RAD + K : E_RAD + 2 * K]
    clear = body_clearance(q[0], q[1], q[2], td, ts, int(prm[P_NBODY]), ep[i, row, 0 : 3 * K], rad, pres, K, prm[P_BODY_R])
    info[i, I_CLEAR] = clear
    coll = clear < 0.0
    info[i, I_COLL] = 1.0 if coll else 0.0
    info[i, I_COST] = info[i, I_COLL]
    tx, ty, tz = position_point(q[0], q[1], q[2], 1.0, td, ts)
    g = es[i, E_GOAL : E_GOAL + 3]
    info[i, I_TIPERR] = math.sqrt((tx - g[0]) ** 2 + (ty - g[1]) ** 2 + (tz - g[2]) ** 2)
    if not with_est:
        return coll, tx, ty, tz
    x = st[i, S_X : S_X + 3]
    info[i, I_ESTQ] = math.sqrt((x[0] - q[0]) ** 2 + (x[1] - q[1]) ** 2 + (x[2] - q[2]) ** 2)
    hx, hy, hz = position_point(x[0], x[1], x[2], 1.0, prm[P_D], 1.0)
    info[i, I_ESTTIP] = math.sqrt((hx - tx) ** 2 + (hy - ty) ** 2 + (hz - tz) ** 2)
    return coll, tx, ty, tz


@njit(**_JIT)
def segment_closest(ax, ay, az, bx, by, bz, px, py, pz):
    """Squared distance (m^2) from point p to the segment [a, b] and the closest point of the segment."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    wx, wy, wz = px - ax, py - ay, pz - az
    dot = wx * ex + wy * ey + wz * ez
    ee = ex * ex + ey * ey + ez * ez
    t = 0.0
    if dot >= ee:
        t = 1.0
    elif dot > 0.0:
        t = dot / ee
    cx, cy, cz = ax + t * ex, ay + t * ey, az + t * ez
    dx, dy, dz = px - cx, py - cy, pz - cz
    return dx * dx + dy * dy + dz * dz, cx, cy, cz


@njit(**_JIT)
def _obs_put(obs, i, o, v, lo, hi):
    obs[i, o] = _clip(v, lo[o], hi[o])


@njit(**_JIT)
def _observe(i, row, prm, psp_xi, ep, es, st, obs, lo, hi, ubuf, tip_hat):
    """Write obs[i] (and, residual variant, the next base action) from EKF/sensor/tracker state only.

    The layout and scales are those of :func:`obs_layout` (the module's observation table).
    ``ubuf`` is float64 scratch of :func:`new_scratch`'s length (planner output 3, the planner's
    inputs 6 + 4 K, the estimated body 3 N_EST_BODY_POINTS). ``tip_hat``: the estimate's tip
    ``position_point(x, 1.0, d, 1.0)``, which the step has already computed."""
    K = int(prm[P_K])
    d = prm[P_D]
    qc, qh = prm[P_QC], prm[P_QH]
    x = st[i, S_X : S_X + 3]
    for k in range(3):  # q_hat
        _obs_put(obs, i, k, (x[k] - qc) / qh, lo, hi)
    for k in range(3):  # q_std_log
        pk = st[i, S_P + 4 * k]
        sd = math.sqrt(pk) if pk > 1e-12 else 1e-6
        _obs_put(obs, i, 3 + k, math.log10(sd / STD_REF_M), lo, hi)
    for k in range(3):  # tip_reading
        _obs_put(obs, i, 6 + k, st[i, S_Y + k] / POS_SCALE_M, lo, hi)
    _obs_put(obs, i, 9, st[i, S_YVALID], lo, hi)
    o = 10
    for k in range(len(OBS_PSP_XI)):  # psp_hat
        if OBS_PSP_XI[k] == 1.0:
            px, py, pz = tip_hat
        else:
            px, py, pz = position_point(x[0], x[1], x[2], OBS_PSP_XI[k], d, 1.0)
        _obs_put(obs, i, o, px / POS_SCALE_M, lo, hi)
        _obs_put(obs, i, o + 1, py / POS_SCALE_M, lo, hi)
        _obs_put(obs, i, o + 2, pz / POS_SCALE_M, lo, hi)
        o += 3
    for k in range(3):  # goal
        _obs_put(obs, i, o + k, es[i, E_GOAL + k] / POS_SCALE_M, lo, hi)
    o += 3
    for k in range(3):  # goal_error_hat
        _obs_put(obs, i, o + k, (es[i, E_GOAL + k] - tip_hat[k]) / GOAL_ERROR_SCALE_M, lo, hi)
    o += 3
    # the estimated body (nominal model on the EKF estimate), base first, for the clearance features
    nb = N_EST_BODY_POINTS
    body = ubuf[9 + 4 * K : 9 + 4 * K + 3 * nb]
    for m in range(nb):
        bx, by, bz = position_point(x[0], x[1], x[2], m / (nb - 1), d, 1.0)
        body[3 * m], body[3 * m + 1], body[3 * m + 2] = bx, by, bz
    body_r = prm[P_BODY_R]
    for j in range(K):  # obstacle slots
        if es[i, E_RAD + K + j] > 0.5:
            ox, oy, oz = ep[i, row, 3 * K + 3 * j], ep[i, row, 3 * K + 3 * j + 1], ep[i, row, 3 * K + 3 * j + 2]
            for k in range(3):
                _obs_put(obs, i, o + k, ep[i, row, 3 * K + 3 * j + k] / POS_SCALE_M, lo, hi)
                _obs_put(obs, i, o + 3 + k, ep[i, row, 6 * K + 3 * j + k] / VEL_SCALE_M_S, lo, hi)
            rad = es[i, E_RAD + j]
            _obs_put(obs, i, o + 6, rad / RADIUS_SCALE_M, lo, hi)
            obs[i, o + 7] = 1.0
            best, cx, cy, cz = np.inf, 0.0, 0.0, 0.0
            for m in range(nb - 1):
                e2, qx, qy, qz = segment_closest(body[3 * m], body[3 * m + 1], body[3 * m + 2],
                                                 body[3 * m + 3], body[3 * m + 4], body[3 * m + 5], ox, oy, oz)
                if e2 < best:
                    best, cx, cy, cz = e2, qx, qy, qz
            dist = math.sqrt(best)
            _obs_put(obs, i, o + 8, (dist - rad - body_r) / CLEARANCE_SCALE_M, lo, hi)
            inv = 1.0 / dist if dist > 0.0 else 0.0
            _obs_put(obs, i, o + 9, (ox - cx) * inv, lo, hi)
            _obs_put(obs, i, o + 10, (oy - cy) * inv, lo, hi)
            _obs_put(obs, i, o + 11, (oz - cz) * inv, lo, hi)
        else:
            for k in range(OBSTACLE_SLOT):
                obs[i, o + k] = 0.0
            obs[i, o + 8] = CLEARANCE_OBS_MAX
        o += OBSTACLE_SLOT
    for k in range(3):  # prev_action
        _obs_put(obs, i, o + k, st[i, S_PREV + k], lo, hi)
    o += 3
    if prm[P_RES] > 0.5:
        # The base action is the planner on the float32 OBSERVATION decoded to SI units (not on the
        # float64 internals), so that cc_rl.policies' planner fed the same observation reproduces it
        # (decode_observation: the same float operations; the planners' 3x3 solves agree to ~1e-9).
        seen = ubuf[3 : 9 + 4 * K]  # scratch after the 3 planner outputs (no allocation per step)
        g0 = 10 + 3 * len(OBS_PSP_XI)
        s0 = g0 + 6
        for k in range(3):
            seen[k] = np.float64(obs[i, k]) * qh + qc  # q_hat
            seen[3 + k] = np.float64(obs[i, g0 + k]) * POS_SCALE_M  # goal
        for j in range(K):
            for k in range(3):
                seen[6 + 3 * j + k] = np.float64(obs[i, s0 + OBSTACLE_SLOT * j + k]) * POS_SCALE_M  # tracked centre
            seen[6 + 3 * K + j] = obs[i, s0 + OBSTACLE_SLOT * j + 7]  # present flag
        planner_point(
            seen[0:3], seen[3:6], seen[6 : 6 + 3 * K], seen[6 + 3 * K : 6 + 4 * K], K, prm, psp_xi, ubuf,
        )
        vmax = prm[P_VMAX]
        for k in range(3):
            b = ubuf[k] / vmax
            st[i, S_BASE + k] = b
            _obs_put(obs, i, o + k, b, lo, hi)


@njit(**_JIT)
def _init_env(i, prm, psp_xi, ep, es, st, t, obs, lo, hi, info):
    """After load_episode wrote arm i's buffers: first measurements, observation and base action."""
    ubuf = np.zeros(9 + 4 * int(prm[P_K]) + 3 * N_EST_BODY_POINTS)
    t[i] = 0
    coll = _measure(i, 0, prm, ep, es, st, info)[0]
    info[i, I_EVER] = 1.0 if coll else 0.0
    info[i, I_SUCC] = 0.0
    for k in range(9):
        info[i, I_ACT + k] = 0.0
    x = st[i, S_X : S_X + 3]
    _observe(i, 0, prm, psp_xi, ep, es, st, obs, lo, hi, ubuf, position_point(x[0], x[1], x[2], 1.0, prm[P_D], 1.0))
    if prm[P_RES] > 0.5:
        for k in range(3):
            info[i, I_BASE + k] = st[i, S_BASE + k]


@njit(**_JIT)
def _load_nb(i, q0, qh0, goal, rad, pres, opos, ovel, pn, vn, tn, miss, d_true, scale, prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info):
    """Write arm ``i``'s episode (the fields of an EpisodeSpec, ``k <= K`` slots, at least T+1 rows)
    into the buffers and compute its first observation (:meth:`BatchSim.load_episode`)."""
    K, T = int(prm[P_K]), int(prm[P_T])
    k_in = rad.shape[0]
    for j in range(K):
        here = j < k_in and pres[j]
        for r in range(T + 1):
            for c in range(3):
                if here:
                    ep[i, r, 3 * j + c] = opos[r, j, c]
                    ep[i, r, 3 * K + 3 * j + c] = opos[r, j, c] + pn[r, j, c]
                    ep[i, r, 6 * K + 3 * j + c] = ovel[r, j, c] + vn[r, j, c]
                else:
                    ep[i, r, 3 * j + c] = 0.0
                    ep[i, r, 3 * K + 3 * j + c] = 0.0
                    ep[i, r, 6 * K + 3 * j + c] = 0.0
    for c in range(4):
        ep[i, 0, 9 * K + c] = 0.0
    for r in range(T):
        for c in range(3):
            ep[i, r + 1, 9 * K + c] = tn[r, c]
        ep[i, r + 1, 9 * K + 3] = 1.0 if miss[r] else 0.0
    es[i, :] = 0.0
    for c in range(3):
        es[i, E_GOAL + c] = goal[c]
    es[i, E_TRUED], es[i, E_TRUES] = d_true, scale
    for j in range(k_in):
        es[i, E_RAD + j] = rad[j] if pres[j] else 0.0
        es[i, E_RAD + K + j] = 1.0 if pres[j] else 0.0
    st[i, :] = 0.0
    for c in range(3):
        st[i, S_Q + c] = min(max(q0[c], prm[P_QMIN]), prm[P_QMAX])
        st[i, S_X + c] = qh0[c]
        st[i, S_P + 4 * c] = prm[P_P0]
    flags[i, 0], flags[i, 1] = False, False
    reward[i] = 0.0
    _init_env(i, prm, psp_xi, ep, es, st, t, obs, lo, hi, info)


@njit(**_JIT)
def _sample_and_load(rng, i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64,
                     prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info):
    """Draw arm ``i``'s next episode from its generator (:class:`cc_rl.scenarios.EpisodeSampler`) and
    load it, in one compiled call without the GIL. Returns the sampler's status (0 = loaded)."""
    K, T = int(prm[P_K]), int(prm[P_T])
    status, f, pos, vel, tn, miss, pn, vn, _ = _scenarios._sample_nb(
        rng, sp, T, K, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64)
    if status != 0:
        return status
    S = _scenarios
    _load_nb(i, f[S._F_Q0 : S._F_Q0 + 3], f[S._F_QHAT0 : S._F_QHAT0 + 3], f[S._F_GOAL : S._F_GOAL + 3],
             f[S._F_RAD : S._F_RAD + K], f[S._F_RAD + K : S._F_RAD + 2 * K] > 0.5, pos, vel, pn, vn, tn, miss,
             f[S._F_D], f[S._F_S], prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info)
    return 0


@njit(**_JIT)
def _sample_and_load_listed(rngs, i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64,
                            prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info):
    """:func:`_sample_and_load` with arm ``i``'s generator ``rngs[i]`` from a numba typed List (passing
    a numpy Generator to numba costs ~20 us of typing and unboxing per call; a typed List ~1 us)."""
    return _sample_and_load(rngs[i], i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64,
                            prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info)


@njit(**_JIT)
def _first_bad(actions):
    """Index of the first arm whose action is not finite, or -1."""
    for i in range(actions.shape[0]):
        for k in range(3):
            if not math.isfinite(actions[i, k]):
                return i
    return -1


#: ``parallel=None`` uses threads from this many arms on (below it a step is too short to split).
AUTO_PARALLEL_MIN_ENVS = 1024


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _zeros_huge_pages(shape: tuple) -> np.ndarray:
    """float64 zeros, backed where the OS allows by transparent huge pages: the episode buffer is
    ~100 KB per arm and each step reads one row per arm, so 4 KB pages cost a TLB miss per arm per
    step and a page fault per 4 KB on first use (~1 ms per arm on a VM)."""
    n = int(np.prod(shape))
    if n * 8 < (4 << 20) or not hasattr(mmap, "MADV_HUGEPAGE"):
        return np.zeros(shape)
    buf = mmap.mmap(-1, n * 8, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)  # zero-filled
    try:
        buf.madvise(mmap.MADV_HUGEPAGE)
    except OSError:  # THP disabled: ordinary pages
        pass
    return np.frombuffer(buf, dtype=np.float64, count=n).reshape(shape)


_POOL: Optional[ThreadPoolExecutor] = None
_POOL_LOCK = threading.Lock()


def _forget_pool_in_child() -> None:
    """A forked child inherits the pool object but not its threads: start afresh (else it hangs)."""
    global _POOL, _POOL_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def _thread_pool() -> ThreadPoolExecutor:
    """One process-wide pool for the parallel step and resets (created on first use)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=max(1, available_cores() - 1), thread_name_prefix="cc_rl")
        return _POOL


def run_tasks(tasks: Sequence[Callable[[], Any]], n_threads: int) -> None:
    """Run ``tasks`` on ``n_threads`` threads (the caller's and the shared pool's), each thread taking
    the next task as it frees up; compiled work releases the GIL, so they run in parallel. Re-raises
    the first exception of a task."""
    ticket = itertools.count()  # next() is atomic under the GIL: a shared work queue
    n_tasks = len(tasks)

    def work() -> None:
        for j in iter(ticket.__next__, None):
            if j >= n_tasks:
                return
            tasks[j]()

    futs = [_thread_pool().submit(work) for _ in range(min(n_threads, n_tasks) - 1)]
    try:
        work()
    finally:
        for f in futs:
            f.result()


def new_scratch(K: int) -> np.ndarray:
    """Per-thread float64 scratch of the step kernel (see :func:`_step_range`)."""
    return np.zeros(9 + 4 * K + 3 * N_EST_BODY_POINTS)  # _observe's ubuf


@njit(**_JIT)
def _step_all(actions, prm, psp_xi, ep, es, st, t, obs, lo, hi, rew, flags, info, skip, work):
    """Advance all N arms one step (serial; ``work`` = :func:`new_scratch`, reused: no allocation).
    Returns -1, or the index of the first arm whose action is not finite (then nothing at all was
    modified). ``flags`` (N, 2) bool: terminated, truncated."""
    bad = _first_bad(actions)
    if bad >= 0:
        return bad
    _step_range(0, actions.shape[0], actions, prm, psp_xi, ep, es, st, t, obs, lo, hi, rew, flags, info, skip, work)
    return -1


@njit(**_JIT)
def _step_range(a0, a1, actions, prm, psp_xi, ep, es, st, t, obs, lo, hi, rew, flags, info, skip, work):
    """Advance arms ``a0 .. a1-1`` one step (actions already checked finite), except those with
    ``skip[i]`` (``skip`` (N,) bool, or empty: none skipped); ``work`` scratch."""
    ubuf = work
    T = int(prm[P_T])
    K = int(prm[P_K])
    vmax, dt = prm[P_VMAX], prm[P_DT]
    qmin, qmax = prm[P_QMIN], prm[P_QMAX]
    residual = prm[P_RES] > 0.5
    rs = prm[P_RESSCALE]
    ep_addr, W = ep.ctypes.data, ep.shape[2]
    skipping = skip.shape[0] > 0
    for i in range(a0, a1):
        # The episode rows of successive arms lie ~100 KB apart, beyond the hardware prefetcher's
        # reach: ask for arm i+3's row now (a hint, no effect on results; +25 % at N = 4096).
        ip = i + 3
        if ip < a1:
            rp = t[ip] + 1
            addr = ep_addr + ((ip * (T + 1) + (rp if rp <= T else T)) * W) * 8
            for off in range(0, W * 8 + 63, 64):
                _prefetch(addr + min(off, W * 8 - 1))
        if skipping and skip[i]:
            continue
        # 1. action
        msq = 0.0
        for k in range(3):
            ak = min(1.0, max(-1.0, actions[i, k]))
            if residual:
                bk = st[i, S_BASE + k]
                info[i, I_BASE + k] = bk
                info[i, I_RESID + k] = ak
                ak = min(1.0, max(-1.0, bk + rs * ak))
            info[i, I_ACT + k] = ak
            st[i, S_PREV + k] = ak
            msq += ak * ak
        # 2. true arm, end stops
        for k in range(3):
            qk = st[i, S_Q + k] + dt * (info[i, I_ACT + k] * vmax)
            st[i, S_Q + k] = min(qmax, max(qmin, qk))
        # 3. obstacles at t+1, clearance on the true body
        t1 = t[i] + 1
        t[i] = t1
        row = t1 if t1 <= T else T
        coll, tx, ty, tz = _measure(i, row, prm, ep, es, st, info, False)  # also the true tip
        ever = coll or info[i, I_EVER] > 0.5
        info[i, I_EVER] = 1.0 if ever else 0.0
        # 4. tip reading, EKF
        nrow = row if row >= 1 else 1
        missing = ep[i, nrow, 9 * K + 3] > 0.5
        q = st[i, S_Q : S_Q + 3]
        if missing:
            for k in range(4):
                st[i, S_Y + k] = 0.0
        else:
            st[i, S_Y] = tx + ep[i, nrow, 9 * K]
            st[i, S_Y + 1] = ty + ep[i, nrow, 9 * K + 1]
            st[i, S_Y + 2] = tz + ep[i, nrow, 9 * K + 2]
            st[i, S_YVALID] = 1.0
        P = st[i, S_P : S_P + 9].reshape((3, 3))
        ekf_point(
            st[i, S_X : S_X + 3], P,
            info[i, I_ACT] * vmax, info[i, I_ACT + 1] * vmax, info[i, I_ACT + 2] * vmax,
            not missing, st[i, S_Y], st[i, S_Y + 1], st[i, S_Y + 2],
            dt, prm[P_Q], prm[P_R], prm[P_D],
        )
        # estimate errors after the EKF update
        x = st[i, S_X : S_X + 3]
        info[i, I_ESTQ] = math.sqrt((x[0] - q[0]) ** 2 + (x[1] - q[1]) ** 2 + (x[2] - q[2]) ** 2)
        hx, hy, hz = position_point(x[0], x[1], x[2], 1.0, prm[P_D], 1.0)
        info[i, I_ESTTIP] = math.sqrt((hx - tx) ** 2 + (hy - ty) ** 2 + (hz - tz) ** 2)
        # 5. reward, flags, observation, next base
        tip_err = info[i, I_TIPERR]
        cost = prm[P_WD] * min(tip_err / prm[P_DSCALE], 1.0) + prm[P_WE] * (msq / 3.0)
        if not tip_err < prm[P_TOL]:
            cost += prm[P_WG]
        rew[i] = -cost - prm[P_PEN] if coll else -cost
        term = coll and prm[P_TERM] > 0.5
        flags[i, 0] = term
        flags[i, 1] = (t1 >= T) and not term
        info[i, I_SUCC] = 1.0 if ((not ever) and tip_err < prm[P_TOL]) else 0.0
        _observe(i, row, prm, psp_xi, ep, es, st, obs, lo, hi, ubuf, (hx, hy, hz))


# ==================================================================================================
# Python-side holder
# ==================================================================================================
class BatchSim:
    """State of N arms in preallocated arrays, advanced by one numba kernel call per :meth:`step`.

    Observation-side quantities (``obs``, ``q_hat``, ``P``) come only from the EKF, the tip sensor and
    the obstacle tracker. The hidden truth (``true_q``, ``true_obstacle_pos``, true model mismatch) is
    exposed read-only for the oracle baseline and for rendering, never written into ``obs``.

    Attributes (N = ``num_envs``; arrays are live views, updated in place by each step):
        obs (N, obs_dim) float32, reward (N,) float64, terminated / truncated (N,) bool,
        step_count (N,) int64, clearance_m, collided, ever_collided, cost, is_success, tip_error_m,
        est_tendon_error_m, est_tip_error_m (N,) float64 (flags as 0.0/1.0), action, base_action,
        residual_action (N, 3) float64, q_hat (N, 3), P (N, 3, 3), true_q (N, 3) read-only,
        goal (N, 3), obstacle_radius (N, K), obstacle_present (N, K) bool, layout, obs_low, obs_high.

    ``parallel`` (attribute, settable): None (default) = automatic: threads when ``num_envs >=``
    :data:`AUTO_PARALLEL_MIN_ENVS` and more than one core is usable, else serial; True = threads;
    False = serial. Threads split the arms into contiguous chunks, one per usable core, each run by the
    compiled kernel without the GIL on its own rows: bit-identical results whatever the split (the
    batched VectorEnv also shares out its episode draws over them). Measure with
    ``python -m cc_rl.bench``.
    """

    def __init__(
        self,
        num_envs: int,
        arm: ArmConfig,
        sensor: SensorConfig,
        ekf: EKFConfig,
        planner: PlannerConfig,
        task: TaskConfig,
        max_obstacles: int = 3,
        n_body_points: int = 33,
        residual_scale: float | None = None,
        parallel: bool | None = None,
    ) -> None:
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not (isinstance(max_obstacles, (int, np.integer)) and max_obstacles >= 0):
            raise ValueError(f"max_obstacles must be an int >= 0, got {max_obstacles!r}")
        if not (isinstance(n_body_points, (int, np.integer)) and n_body_points >= 2):
            raise ValueError(f"n_body_points must be an int >= 2, got {n_body_points!r}")
        if residual_scale is not None and not (math.isfinite(residual_scale) and residual_scale > 0):
            raise ValueError(f"residual_scale must be None or a finite number > 0, got {residual_scale!r}")
        self.num_envs = N = int(num_envs)
        if parallel is not None and not isinstance(parallel, (bool, np.bool_)):
            raise ValueError(f"parallel must be None, True or False, got {parallel!r}")
        self.parallel = parallel
        self.arm, self.sensor, self.ekf, self.planner, self.task = arm, sensor, ekf, planner, task
        self.max_obstacles = K = int(max_obstacles)
        self.n_body_points = int(n_body_points)
        self.residual_scale = residual_scale
        self.residual = residual_scale is not None
        T = task.max_episode_steps
        self.max_episode_steps = T

        prm = np.zeros(N_PARAMS)
        prm[P_D], prm[P_DT] = arm.tendon_distance_m, arm.dt_s
        prm[P_QMIN], prm[P_QMAX], prm[P_VMAX] = arm.tendon_min_m, arm.tendon_max_m, arm.max_tendon_speed_m_s
        prm[P_BODY_R] = arm.body_radius_m
        prm[P_P0], prm[P_Q], prm[P_R] = ekf.p0_m2, ekf.q_m2, ekf.r_m2
        prm[P_C], prm[P_ETA], prm[P_RHO0] = planner.attraction_gain_1_s, planner.repulsion_gain, planner.influence_distance_m
        prm[P_DAMP], prm[P_WHOLE], prm[P_NPSP] = planner.damping, float(planner.whole_body), planner.n_psp
        prm[P_TOL], prm[P_TERM] = task.goal_tolerance_m, float(task.terminate_on_collision)
        prm[P_DSCALE], prm[P_PEN], prm[P_WE] = task.distance_scale_m, task.collision_penalty, task.effort_weight
        prm[P_WD], prm[P_WG] = task.distance_weight, task.goal_weight
        prm[P_QC], prm[P_QH] = 0.5 * (arm.tendon_min_m + arm.tendon_max_m), 0.5 * (arm.tendon_max_m - arm.tendon_min_m)
        prm[P_RES] = float(self.residual)
        prm[P_RESSCALE] = 0.0 if residual_scale is None else float(residual_scale)
        prm[P_T], prm[P_K], prm[P_NBODY] = T, K, self.n_body_points
        self._prm = prm
        self._psp_xi = np.asarray(planner.psp_xi, dtype=np.float64)

        self.layout = obs_layout(K, self.residual)
        self.obs_low, self.obs_high = obs_bounds(K, self.residual)
        self.obs_dim = int(self.obs_low.shape[0])
        self._lo = self.obs_low.astype(np.float64)
        self._hi = self.obs_high.astype(np.float64)

        self._ep = _zeros_huge_pages((N, T + 1, 9 * K + 4))
        self._es = np.zeros((N, 5 + 2 * K))
        self._es[:, E_TRUED] = arm.tendon_distance_m
        self._es[:, E_TRUES] = 1.0
        self._st = np.zeros((N, N_STATE))
        self._st[:, S_Q : S_Q + 3] = arm.rest_length_m
        self._st[:, S_X : S_X + 3] = arm.rest_length_m
        self._st[:, S_P : S_P + 9] = (ekf.p0_m2 * np.eye(3)).ravel()
        self._t = np.zeros(N, dtype=np.int64)
        self.obs = np.zeros((N, self.obs_dim), dtype=np.float32)
        self.reward = np.zeros(N)
        self._flags = np.zeros((N, 2), dtype=bool)
        self._info = np.zeros((N, N_INFO))
        self._actions = np.zeros((N, 3))
        self._loaded = np.zeros(N, dtype=bool)
        self._work = new_scratch(K)
        self._works = [self._work]  # scratch per chunk of a threaded step
        self._no_skip = np.zeros(0, dtype=bool)

        self._make_views()

    # Views alias the packed buffers; pickling keeps only the buffers and rebuilds the views.
    _VIEW_NAMES = (
        "terminated", "truncated", "step_count", "clearance_m", "collided", "ever_collided", "cost", "is_success",
        "tip_error_m", "est_tendon_error_m", "est_tip_error_m", "action", "base_action", "residual_action", "q_hat",
        "P", "goal", "obstacle_radius", "_true_q", "_pending_base", "_bufs",
    )

    def __getstate__(self) -> Dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEW_NAMES}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def _make_views(self) -> None:
        N, K = self.num_envs, self.max_obstacles
        # The buffers every kernel takes, in its argument order (prm ... info)
        self._bufs = (self._prm, self._psp_xi, self._ep, self._es, self._st, self._t, self.obs, self._lo, self._hi,
                      self.reward, self._flags, self._info)
        self.terminated = self._flags[:, 0]
        self.truncated = self._flags[:, 1]
        self.step_count = self._ro(self._t)
        inf = self._info
        self.clearance_m = self._ro(inf[:, I_CLEAR])
        self.collided = self._ro(inf[:, I_COLL])
        self.ever_collided = self._ro(inf[:, I_EVER])
        self.cost = self._ro(inf[:, I_COST])
        self.is_success = self._ro(inf[:, I_SUCC])
        self.tip_error_m = self._ro(inf[:, I_TIPERR])
        self.est_tendon_error_m = self._ro(inf[:, I_ESTQ])
        self.est_tip_error_m = self._ro(inf[:, I_ESTTIP])
        self.action = self._ro(inf[:, I_ACT : I_ACT + 3])
        self.base_action = self._ro(inf[:, I_BASE : I_BASE + 3])
        self.residual_action = self._ro(inf[:, I_RESID : I_RESID + 3])
        self.q_hat = self._ro(self._st[:, S_X : S_X + 3])
        self.P = self._ro(self._st[:, S_P : S_P + 9].reshape(N, 3, 3))
        self.goal = self._ro(self._es[:, E_GOAL : E_GOAL + 3])
        self.obstacle_radius = self._ro(self._es[:, E_RAD : E_RAD + K])
        self._true_q = self._ro(self._st[:, S_Q : S_Q + 3])
        self._pending_base = self._ro(self._st[:, S_BASE : S_BASE + 3])

    @staticmethod
    def _ro(a: np.ndarray) -> np.ndarray:
        v = a.view()
        v.flags.writeable = False
        return v

    # ------------------------------------------------------------------ hidden truth (read-only)
    @property
    def true_q(self) -> np.ndarray:
        """TRUE tendon lengths (N, 3), m — hidden state, read-only; for the oracle and rendering only."""
        return self._true_q

    @property
    def true_tendon_distance_m(self) -> np.ndarray:
        return self._es[:, E_TRUED].copy()

    @property
    def true_length_scale(self) -> np.ndarray:
        return self._es[:, E_TRUES].copy()

    @property
    def true_obstacle_pos(self) -> np.ndarray:
        """TRUE obstacle centres (N, K, 3) at each arm's current step (m); hidden, a copy."""
        K = self.max_obstacles
        rows = np.minimum(self._t, self.max_episode_steps)
        return self._ep[np.arange(self.num_envs), rows, : 3 * K].reshape(self.num_envs, K, 3).copy()

    @property
    def obstacle_present(self) -> np.ndarray:
        K = self.max_obstacles
        return self._es[:, E_RAD + K : E_RAD + 2 * K] > 0.5

    @property
    def next_base_action(self) -> np.ndarray:
        """Residual variant: the planner's action (in [-1, 1]) for the next step, from the current obs."""
        return self._pending_base

    def true_body_points(self, i: int, n: int | None = None) -> np.ndarray:
        """TRUE backbone points (n, 3) of arm ``i`` (m), for rendering; hidden truth."""
        from cc_rl import kinematics

        n = self.n_body_points if n is None else n
        xi = np.linspace(0.0, 1.0, n)
        q = self._es[i, E_TRUES] * self._st[i, S_Q : S_Q + 3]
        return kinematics.position(q[None, :], xi, self._es[i, E_TRUED])

    # ------------------------------------------------------------------ episodes
    def load_episode(self, i: int, spec: Any) -> None:
        """Write arm ``i``'s episode from an ``EpisodeSpec`` and compute its first observation (and,
        residual variant, its first base action). Tendon lengths are clipped to the arm's limits."""
        N, K, T = self.num_envs, self.max_obstacles, self.max_episode_steps
        if not 0 <= i < N:
            raise IndexError(f"env index {i} out of range [0, {N})")
        f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        q0, x0, goal = f64(spec.q_true0), f64(spec.q_hat0), f64(spec.goal)
        for name, a in (("q_true0", q0), ("q_hat0", x0), ("goal", goal)):
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"EpisodeSpec.{name} must be 3 finite floats, got {a!r}")
        rad = f64(spec.obstacle_radius).reshape(-1)
        pres = np.asarray(spec.obstacle_present, dtype=bool).reshape(-1)
        k = rad.shape[0]
        if k > K or pres.shape[0] != k:
            raise ValueError(f"EpisodeSpec has {k} obstacle slots (present: {pres.shape[0]}), BatchSim holds max_obstacles={K}")
        opos = f64(spec.obstacle_pos)
        if opos.shape[0] < T + 1 or opos.shape[1:] != (k, 3):
            raise ValueError(f"EpisodeSpec.obstacle_pos must have shape ({T + 1}, {k}, 3), got {opos.shape}")
        ovel = f64(spec.obstacle_vel)
        pn = f64(_get(spec, "obstacle_pos_noise", (T + 1, k, 3)))
        vn = f64(_get(spec, "obstacle_vel_noise", (T + 1, k, 3)))
        for name, a in (("obstacle_vel", ovel), ("obstacle_pos_noise", pn), ("obstacle_vel_noise", vn)):
            if a.shape[0] < T + 1 or a.shape[1:] != (k, 3):  # the compiled loader does not check bounds
                raise ValueError(f"EpisodeSpec.{name} must have shape ({T + 1}, {k}, 3), got {a.shape}")
        tn = f64(spec.tip_noise)
        if tn.shape[0] < T or tn.shape[1:] != (3,):
            raise ValueError(f"EpisodeSpec.tip_noise must have shape ({T}, 3), got {tn.shape}")
        miss = np.asarray(_get(spec, "reading_missing", (T,), dtype=bool), dtype=bool).reshape(-1)
        if miss.shape[0] < T:
            raise ValueError(f"EpisodeSpec.reading_missing must have shape ({T},), got {miss.shape}")

        _load_nb(i, q0, x0, goal, rad, pres, opos, ovel, pn, vn, tn, miss, float(getattr(spec, "true_tendon_distance_m", self.arm.tendon_distance_m)),
                 float(getattr(spec, "true_length_scale", 1.0)), *self._bufs)
        self._loaded[i] = True

    def load_sampled(self, i: int, rng: Any, sampler: Any) -> int:
        """Draw arm ``i``'s next episode from ``rng`` with ``sampler`` (a
        :class:`cc_rl.scenarios.EpisodeSampler` for this sim's T and K) and load it in one compiled
        call that releases the GIL. ``rng``: a ``numpy.random.Generator``, or a numba typed List of
        one per arm (its item ``i`` is used; cheaper to pass). Returns 0, or the sampler's nonzero
        status (nothing was loaded: the caller must redraw with ``sampler.sample`` from the rng's
        state before this call)."""
        if not 0 <= i < self.num_envs:
            raise IndexError(f"env index {i} out of range [0, {self.num_envs})")
        if sampler.T != self.max_episode_steps or sampler.K != self.max_obstacles:
            raise ValueError(f"sampler draws T={sampler.T}, K={sampler.K}; this BatchSim holds T={self.max_episode_steps}, K={self.max_obstacles}")
        status = (_sample_and_load_listed if isinstance(rng, typed.List) else _sample_and_load)(
            rng, i, sampler.params, sampler.grid, sampler.grid_bodies, sampler.grid_spheres, sampler.xi_body,
            sampler.xi_avoid, sampler.t, _scenarios._GUARD_M, sampler.native_next64, *self._bufs)
        if status == 0:
            self._loaded[i] = True
        return status

    def step(self, actions: np.ndarray, skip: Optional[np.ndarray] = None) -> None:
        """Advance all arms one step with ``actions`` (N, 3) in [-1, 1] (residuals in the residual
        variant), except arms with ``skip[i]`` (``skip`` (N,) bool; their action is not read and
        their state is untouched). Non-finite actions raise ``ValueError`` and leave every arm
        untouched."""
        a = actions
        if not (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous):
            a = np.ascontiguousarray(a, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if skip is not None:
            skip = np.asarray(skip)
            if skip.shape != (self.num_envs,) or skip.dtype != bool:
                raise ValueError(f"skip must be a bool array of shape ({self.num_envs},), got {skip!r}")
            a = np.where(skip[:, None], 0.0, a)  # a skipped arm's action may be anything, even NaN
        self._advance(a, skip)

    def _advance(self, a: np.ndarray, skip: Optional[np.ndarray] = None, extra: Sequence[Callable[[], Any]] = ()) -> None:
        """:meth:`step` for ``a`` already float64, C-contiguous, (N, 3) (callers owning such a buffer
        skip the conversion checks). ``extra``: more tasks (e.g. resets of skipped arms) run on the
        step's threads once they are free; serially after the step without threads."""
        sk = self._no_skip if skip is None else skip
        n = self.n_threads()
        if n < 2:
            bad = _step_all(a, *self._bufs, sk, self._work)
            if bad >= 0:
                raise ValueError(f"action of env {bad} is not finite: {a[bad].tolist()}")
            for task in extra:
                task()
            return
        bad = _first_bad(a)
        if bad >= 0:
            raise ValueError(f"action of env {bad} is not finite: {a[bad].tolist()}")
        while len(self._works) < n:
            self._works.append(new_scratch(self.max_obstacles))
        N = self.num_envs
        chunks = [functools.partial(self._step_chunk, (k * N) // n, ((k + 1) * N) // n, k, a, sk) for k in range(n)]
        run_tasks(chunks + list(extra), n)  # the long chunks first, the short extras fill in

    def _step_chunk(self, a0: int, a1: int, k: int, actions: np.ndarray, skip: np.ndarray) -> None:
        _step_range(a0, a1, actions, *self._bufs, skip, self._works[k])

    def n_threads(self) -> int:
        """Threads a step uses (see ``parallel`` in the class docstring)."""
        if self.parallel is False or (self.parallel is None and self.num_envs < AUTO_PARALLEL_MIN_ENVS):
            return 1
        return min(self.num_envs, available_cores())

    def info_dict(self, i: int) -> Dict[str, Any]:
        """Per-step info of arm ``i`` with Python types (floats, bools, 3-float numpy arrays for actions)."""
        v = self._info[i].tolist()
        d = {
            "cost": v[I_COST],
            "is_success": v[I_SUCC] > 0.5,
            "clearance_m": v[I_CLEAR],
            "collided": v[I_COLL] > 0.5,
            "ever_collided": v[I_EVER] > 0.5,
            "tip_error_m": v[I_TIPERR],
            "est_tendon_error_m": v[I_ESTQ],
            "est_tip_error_m": v[I_ESTTIP],
            "action": np.array(v[I_ACT : I_ACT + 3]),
        }
        if self.residual:
            d["base_action"] = np.array(v[I_BASE : I_BASE + 3])
            d["residual_action"] = np.array(v[I_RESID : I_RESID + 3])
        return d


def _get(spec: Any, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """Optional EpisodeSpec field (zeros if absent)."""
    a = getattr(spec, name, None)
    if a is None:
        return np.zeros(shape, dtype=dtype)
    return np.asarray(a)
