"""Compiled backbone point and Jacobian (docs/model.md §1); the numpy reference is :mod:`cc_rl.reference.kinematics`.

Two compiled forms of ``p(q, xi)``, on purpose:

* :func:`position_point` -- the one used by the step, the planner, the EKF and the sampler's
  accept/reject decisions (:func:`true_points`); equal to the reference to rounding (~1e-16 m);
* :func:`position_exact` -- the reference's float operations in its order (libm ``pow``, its
  ``sin(y) / y`` forms), so bit for bit equal to ``kinematics.position``: the sampler STORES its
  values (episode start lines, goals), which must be the numpy reference's exactly.

(:func:`cc_rl._nb.geometry.body_clearance` has a third, faster form of the same points along a
polyline; see there.)
"""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.jit import jit_borrowing_py, jit_kernel, jit_kernel_py
from cc_rl.reference.kinematics import SERIES_W  # below this w = theta^2 the series of g1, g2 (the numpy reference's value)

SQRT3 = math.sqrt(3.0)
_TWO_PI = 2.0 * np.pi


@jit_kernel
def _g(w):
    """g1 = (1 - cos th)/th^2, g2 = sin th/th and their w-derivatives, w = th^2 (as kinematics._g)."""
    if w < SERIES_W:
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


@jit_kernel
def position_point(l1, l2, l3, xi, d, scale):
    """Backbone point ``p(q, xi)`` (m) of an arm with tendon distance ``d`` and arc length
    ``scale * mean(q)``; equals ``kinematics.position(scale * q, xi, d)``."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * (scale * lp) / 3.0
    g1, g2, _, _ = _g((u * u + v * v) * L * L)
    lat = L * L * g1
    return u * lat, v * lat, L * g2


@jit_kernel
def segment_end(l1, l2, l3, d):
    """The pose of a segment's end in its base frame, ``kinematics.transform(q, 1.0, d)``: the rotation's
    rows ``(r00, r01, r02, r10, r11, r12, r20, r21, r22)`` then the translation ``(tx, ty, tz)`` (m)."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = lp / 3.0
    w = (u * u + v * v) * L * L
    g1, g2, _, _ = _g(w)
    a, b = L * L * g1, L * g2
    return (1.0 - u * u * a, -u * v * a, u * b, -u * v * a, 1.0 - v * v * a, v * b, -u * b, -v * b, 1.0 - w * g1, u * a, v * a, b)


@jit_kernel
def segment_end_jacobian(l1, l2, l3, d, dR, de):
    """The derivatives of a segment's end pose against its three tendon lengths: ``dR[r, c, k]``
    (3, 3, 3) of the rotation, ``de[r, k]`` (3, 3) of the translation (m/m); both fully written."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = lp / 3.0
    k2 = u * u + v * v
    L2 = L * L
    w = k2 * L2
    g1, g2, dg1, dg2 = _g(w)
    a, b = L2 * g1, L * g2
    wu, wv, wL = 2.0 * u * L2, 2.0 * v * L2, 2.0 * k2 * L
    au, av, aL = L2 * dg1 * wu, L2 * dg1 * wv, 2.0 * L * g1 + L2 * dg1 * wL
    bu, bv, bL = L * dg2 * wu, L * dg2 * wv, g2 + L * dg2 * wL
    c22 = -(g1 + w * dg1)
    # d/d(u, v, L) of every entry: the rotation (1 - u²a, -uva, ub; -uva, 1 - v²a, vb; -ub, -vb, 1 - w g1)
    # and the translation (u a, v a, b)
    Xu = (
        -2.0 * u * a - u * u * au, -v * a - u * v * au, b + u * bu,
        -v * a - u * v * au, -v * v * au, v * bu,
        -(b + u * bu), -v * bu, c22 * wu,
        a + u * au, v * au, bu,
    )  # fmt: skip
    Xv = (
        -u * u * av, -u * a - u * v * av, u * bv,
        -u * a - u * v * av, -2.0 * v * a - v * v * av, b + v * bv,
        -u * bv, -(b + v * bv), c22 * wv,
        u * av, a + v * av, bv,
    )  # fmt: skip
    XL = (
        -u * u * aL, -u * v * aL, u * bL,
        -u * v * aL, -v * v * aL, v * bL,
        -u * bL, -v * bL, c22 * wL,
        u * aL, v * aL, bL,
    )  # fmt: skip
    inv = 1.0 / lp
    cu, cv = (SQRT3 / d) * inv, (1.0 / d) * inv
    du = (-u * inv, cu - u * inv, -cu - u * inv)
    dv = (-2.0 * cv - v * inv, cv - v * inv, cv - v * inv)
    for k in range(3):
        dLk = 1.0 / 3.0
        for e in range(12):
            val = Xu[e] * du[k] + Xv[e] * dv[k] + XL[e] * dLk
            if e < 9:
                dR[e // 3, e % 3, k] = val
            else:
                de[e - 9, k] = val


@jit_kernel
def jacobian_tuple(l1, l2, l3, xi, d):
    """``J(q, xi) = dp/dq`` as a row-major 9-tuple (kept in registers by callers); mirrors
    ``kinematics.jacobian``."""
    return point_and_jacobian(l1, l2, l3, xi, d)[3]


@jit_kernel
def point_and_jacobian(l1, l2, l3, xi, d):
    """``(px, py, pz, J)``: :func:`position_point` ``(q, xi, d, 1.0)`` and :func:`jacobian_tuple`, with
    their float operations (so the same values), from one evaluation of their trigonometry (the EKF's
    update needs both at the tip)."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * lp / 3.0  # = position_point's xi * (1.0 * lp) / 3.0
    k2 = u * u + v * v
    g1, g2, dg1, dg2 = _g(k2 * L * L)
    L2 = L * L
    lat = L2 * g1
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
    cu = (SQRT3 / d) * inv
    cv = (1.0 / d) * inv
    # rows of d(u, v, L)/dq
    du0, du1, du2 = -u * inv, cu - u * inv, -cu - u * inv
    dv0, dv1, dv2 = -2.0 * cv - v * inv, cv - v * inv, cv - v * inv
    dL = xi / 3.0
    J = (
        a00 * du0 + a01 * dv0 + a02 * dL,
        a00 * du1 + a01 * dv1 + a02 * dL,
        a00 * du2 + a01 * dv2 + a02 * dL,
        a10 * du0 + a11 * dv0 + a12 * dL,
        a10 * du1 + a11 * dv1 + a12 * dL,
        a10 * du2 + a11 * dv2 + a12 * dL,
        a20 * du0 + a21 * dv0 + a22 * dL,
        a20 * du1 + a21 * dv1 + a22 * dL,
        a20 * du2 + a21 * dv2 + a22 * dL,
    )
    return u * lat, v * lat, L * g2, J


@jit_borrowing_py
def true_points(q, xi, d, scale, out):
    """``out[c, m] = kinematics.position(scale * q[c], xi[m], d)`` (m) for configurations ``q`` (C, 3)
    and backbone coordinates ``xi`` (M,), by :func:`position_point` (to ~1e-16 m; the sampler takes
    decisions only from these, see :mod:`cc_rl.scenarios.compiled`)."""
    for c in range(q.shape[0]):
        l1, l2, l3 = q[c, 0] * scale, q[c, 1] * scale, q[c, 2] * scale
        for m in range(xi.shape[0]):
            out[c, m, 0], out[c, m, 1], out[c, m, 2] = position_point(l1, l2, l3, xi[m], d, 1.0)


@jit_kernel_py
def position_exact(l1, l2, l3, xi, d, two, three, out):
    """``kinematics.position((l1, l2, l3), xi, d)`` for one configuration and a scalar xi, with the same
    float operations as its numpy scalar path, so bit for bit; ``two, three`` = 2.0, 3.0 passed at run
    time (numba folds ``pow(w, 2.0)`` into ``w * w``; numpy scalars call libm ``pow``, which differs in ~1e-3 of cases)."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * lp / 3.0
    w = (u * u + v * v) * L * L
    if w < SERIES_W:
        w2, w3 = math.pow(w, two), math.pow(w, three)
        g1 = 0.5 - w / 24.0 + w2 / 720.0 - w3 / 40320.0
        g2 = 1.0 - w / 6.0 + w2 / 120.0 - w3 / 5040.0
    else:
        ts = math.sqrt(w)
        y = np.pi * (ts / _TWO_PI)
        g1 = 0.5 * math.pow(math.sin(y) / y, two)
        y = np.pi * (ts / np.pi)
        g2 = math.sin(y) / y
    lat = L * L * g1
    out[0], out[1], out[2] = u * lat, v * lat, L * g2
