"""Compiled potential-field planner (docs/model.md §5); the reference is :func:`cc_rl.reference.planner.planner_action`."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from cc_rl._nb.alloc import empty
from cc_rl._nb.jit import jit_kernel
from cc_rl._nb.kinematics import jacobian_tuple, point_and_jacobian, position_point
from cc_rl._nb.layouts import N_PARAMS, P_C, P_D, P_DAMP, P_ETA, P_RHO0, P_VMAX, P_WHOLE, PARAMS, pack_into
from cc_rl._nb.linalg import dls_apply

#: The slots of the packed params that :func:`planner_point` reads (the arm's tendon distance and speed
#: limit, the planner's gains): their sources are :data:`cc_rl._nb.layouts.PARAMS`'.
FIELD_PARAMS = ("D", "VMAX", "C", "ETA", "RHO0", "DAMP", "WHOLE", "NPSP")


@functools.lru_cache(maxsize=32)
def field_params(arm: Any, planner: Any) -> np.ndarray:
    """The packed params of :func:`field_actions` (N_PARAMS,), the slots it does not read zero (one
    read-only array per arm and planner)."""
    prm = pack_into(np.zeros(N_PARAMS), PARAMS, {"arm": arm, "planner": planner}, names=FIELD_PARAMS)
    prm.flags.writeable = False
    return prm


@functools.lru_cache(maxsize=32)
def _psp_xi(planner: Any) -> np.ndarray:
    xi = np.asarray(planner.psp_xi, dtype=np.float64)
    xi.flags.writeable = False
    return xi


def compiled_normalized_action(
    q_hat: np.ndarray, goal: np.ndarray, obstacle_pos: np.ndarray, obstacle_present: np.ndarray, planner: Any, arm: Any
) -> np.ndarray:
    """:func:`cc_rl.reference.planner.normalized_action` of a batch, compiled: the same float32 actions (R, 3)
    from ``q_hat``/``goal`` (R, 3) m, ``obstacle_pos`` (R, K, 3) m and ``obstacle_present`` (R, K) bool,
    checked as the reference checks them. The float64 commands differ from numpy's in the last bits
    (~1e-14 of the speed limit) and round to the same float32 (tests/test_planner.py: every action of
    600,000 random rows)."""
    from cc_rl.reference.planner import check_estimate, field_inputs

    if _ready(q_hat, goal, obstacle_pos, obstacle_present):
        q, pos, present = q_hat, obstacle_pos, obstacle_present  # what the checks below would pass as they are
    else:
        if np.ndim(q_hat) != 2 or np.shape(q_hat)[1] != 3:
            raise ValueError(f"q_hat must have shape (R, 3), got shape {np.shape(q_hat)}")
        q = check_estimate(q_hat)
        _, goal, pos, present = field_inputs(goal, obstacle_pos, obstacle_present, q.shape[:-1])
    R, K = q.shape[0], pos.shape[-2]
    out = np.zeros((R, 3))
    field_actions(
        np.ascontiguousarray(q),
        np.ascontiguousarray(goal, dtype=np.float64),
        np.ascontiguousarray(pos, dtype=np.float64).reshape(R, 3 * K),
        np.ascontiguousarray(present),
        field_params(arm, planner),
        _psp_xi(planner),
        out,
    )
    return out.astype(np.float32)


def _ready(q: Any, goal: Any, pos: Any, present: Any) -> bool:
    """True when the inputs of :func:`compiled_normalized_action` are already what its checks would
    make of them (float64 arrays of one batch R, finite, positive tendon lengths; ``present`` bool
    (R, K)): a decoded observation, on every planner and MPC decision. Anything else takes the checks,
    which name the problem."""
    return bool(
        type(q) is np.ndarray
        and type(goal) is np.ndarray
        and type(pos) is np.ndarray
        and type(present) is np.ndarray
        and q.dtype == np.float64
        and goal.dtype == np.float64
        and pos.dtype == np.float64
        and present.dtype == np.bool_
        and q.ndim == 2
        and q.shape[1] == 3
        and goal.shape == q.shape
        and pos.ndim == 3
        and pos.shape[0] == q.shape[0]
        and pos.shape[2] == 3
        and present.shape == pos.shape[:2]
        and np.isfinite(q).all()
        and (q > 0.0).all()
        and np.isfinite(goal).all()
        and np.isfinite(pos).all()
    )


@jit_kernel
def planner_point(x, goal, opos, present, K, prm, psp_xi, out):
    """The potential-field command ``u`` (m/s), written into ``out`` (3,); mirrors planner.planner_action.

    ``x`` (3,) EKF estimate, ``goal`` (3,), ``opos`` (3K,) tracked centres, ``present`` (K,) 0/1; ``prm`` the
    packed params (:mod:`cc_rl._nb.layouts`), ``psp_xi`` the planner's PSP coordinates.
    """
    out[0], out[1], out[2] = planner_u(x[0], x[1], x[2], goal[0], goal[1], goal[2], opos, 0, present, 0, K, prm, psp_xi)


@jit_kernel
def planner_u(l1, l2, l3, gx, gy, gz, opos, o0, present, p0, K, prm, psp_xi):
    """:func:`planner_point` on scalars: the estimate ``(l1, l2, l3)`` and goal ``(gx, gy, gz)`` (m),
    obstacle ``j``'s tracked centre at ``opos[o0 + 3j]`` and flag at ``present[p0 + j]``; returns ``u``
    (m/s). Offsets instead of slices: the step kernel calls it for every arm, and each array view
    costs an atomic reference count."""
    d = prm[P_D]
    c = prm[P_C]
    eta = prm[P_ETA]
    rho0 = prm[P_RHO0]
    lam = prm[P_DAMP]
    lam2 = lam * lam
    vmax = prm[P_VMAX]
    whole = prm[P_WHOLE] > 0.5
    n_psp = psp_xi.shape[0] if whole else 1
    px, py, pz, Jtip = point_and_jacobian(l1, l2, l3, 1.0, d)  # position_point's and jacobian_tuple's floats
    vax = -c * (px - gx)
    vay = -c * (py - gy)
    vaz = -c * (pz - gz)
    u0, u1, u2 = dls_apply(Jtip, lam2, vax, vay, vaz)
    for j in range(K):
        if present[p0 + j] < 0.5:
            continue
        ox, oy, oz = opos[o0 + 3 * j], opos[o0 + 3 * j + 1], opos[o0 + 3 * j + 2]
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
    return u0, u1, u2


@jit_kernel
def field_actions(q, goal, opos, present, prm, psp_xi, out):
    """The field's commands of R arms as env actions, ``clip(u / v_max, -1, 1)``, written into ``out``
    (R, 3): :func:`cc_rl.reference.planner.normalized_action` before its float32 cast. ``q``/``goal`` (R, 3),
    ``opos`` (R, 3K) the tracked centres, ``present`` (R, K) bool; ``prm`` from :func:`field_params`."""
    R, K = q.shape[0], present.shape[1]
    vmax = prm[P_VMAX]
    u = empty(3)
    pres = empty(max(K, 1))
    for r in range(R):
        for k in range(K):
            pres[k] = 1.0 if present[r, k] else 0.0
        planner_point(q[r], goal[r], opos[r], pres, K, prm, psp_xi, u)
        for j in range(3):
            out[r, j] = min(max(u[j] / vmax, -1.0), 1.0)
