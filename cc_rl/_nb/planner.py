"""Compiled potential-field planner (docs/model.md §5); the reference is :func:`cc_rl.planner.planner_action`."""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.jit import jit_kernel
from cc_rl._nb.kinematics import jacobian_tuple, position_point
from cc_rl._nb.layouts import P_C, P_D, P_DAMP, P_ETA, P_RHO0, P_VMAX, P_WHOLE
from cc_rl._nb.linalg import dls_apply


@jit_kernel
def planner_point(x, goal, opos, present, K, prm, psp_xi, out):
    """The potential-field command ``u`` (m/s), written into ``out`` (3,); mirrors planner.planner_action.

    ``x`` (3,) EKF estimate, ``goal`` (3,), ``opos`` (3K,) tracked centres, ``present`` (K,) 0/1; ``prm`` the
    packed params (:mod:`cc_rl._nb.layouts`), ``psp_xi`` the planner's PSP coordinates.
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
