"""Compiled distances: point to segment, and the body clearance of an arm to spheres."""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.jit import jit, jit_borrowing, jit_kernel
from cc_rl._nb.kinematics import SQRT3

#: ``clearance_m`` reported when no obstacle is present (a finite "far away" value, in m).
CLEARANCE_NO_OBSTACLE = 1.0


@jit_kernel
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


@jit_kernel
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


@jit(inline="always")
def half_angle_step(cm, sm, ch, sh, u, v, ik, ik2):
    """One point further along a bent constant-curvature arc, in :func:`body_clearance`'s form: the
    half angle's ``(cos, sin)`` ``(cm, sm)`` advanced by ``(ch, sh)`` (complex multiplication), then the
    point ``((u, v) sm^2 ik2, sm cm ik)`` with ``ik = 2 / k``, ``ik2 = 2 / k^2``. Returns the new
    ``(cm, sm, x, y, z)``; inlined, so its callers keep their floats and registers."""
    c_new = cm * ch - sm * sh
    sm = sm * ch + cm * sh
    lat = sm * sm * ik2
    return c_new, sm, u * lat, v * lat, sm * c_new * ik


@jit(inline="always")
def arc_steps(l1, l2, l3, d, scale, n):
    """What :func:`half_angle_step` needs to walk ``n`` equally spaced backbone points (``xi = j / (n - 1)``)
    of the arm with tendon distance ``d`` and arc length ``S = scale * mean(q)``: ``(u, v, S, straight,
    cos h, sin h, ik, ik2)`` with bending vector ``(u, v)``, curvature ``k``, half-angle step
    ``h = k S / (2 (n - 1))``, ``ik = 2 / k``, ``ik2 = 2 / k^2``; a straight arm (``k^2 <= 1e-30``) has its
    points at ``(0, 0, S xi)``. Inlined, so its callers keep their floats."""
    lp = l1 + l2 + l3
    u = SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    S = (scale * lp) / 3.0  # arc length
    k2 = u * u + v * v
    straight = not (k2 > 1e-30)
    h = 0.0
    ik = 0.0
    ik2 = 0.0
    if not straight:
        k = math.sqrt(k2)
        h = 0.5 * k * S / (n - 1)
        ik = 2.0 / k
        ik2 = 2.0 / k2
    return u, v, S, straight, math.cos(h), math.sin(h), ik, ik2


@jit_borrowing
def body_clearance(l1, l2, l3, d, scale, n_body, opos, radius, present, K, body_r):
    """Min over present obstacles of (polyline distance to centre - radius - body_r), m: the obstacles'
    centres ``opos`` (3K,), radii ``radius`` (K,) and flags ``present`` (K,); see :func:`body_clearance_at`
    (which the step and the MPC call, on offsets into their buffers). The whole-array form, for tests."""
    return body_clearance_at(l1, l2, l3, d, scale, n_body, opos, 0, radius, 0, present, 0, K, body_r)


@jit_borrowing
def body_clearance_at(l1, l2, l3, d, scale, n_body, opos, o0, radius, r0, present, p0, K, body_r):
    """Min over present obstacles of (polyline distance to centre - radius - body_r), m.

    Obstacle ``j``'s centre is ``opos[o0 + 3j : o0 + 3j + 3]``, its radius ``radius[r0 + j]`` and its flag
    ``present[p0 + j]``: offsets into 1-D buffers instead of slices, because the step kernel calls this
    for every arm and every array view costs an atomic reference count.

    The polyline joins ``n_body`` backbone points at ``xi = j / (n_body - 1)`` of the arm with tendon
    distance ``d`` and arc length ``scale * mean(q)``. :data:`CLEARANCE_NO_OBSTACLE` if none present.

    Its own fast form of the backbone points, kept on purpose (every step evaluates it, and the
    recorded episodes depend on its rounding): the same points as
    :func:`cc_rl._nb.kinematics.position_point` to a few 1e-15 m (that function's series error near
    its switch at ``w = 1e-2``; these are within ~2e-16 m of the exact points), but NOT the same float
    operations, so it cannot call it without changing results. The form: with bending vector
    ``(u, v)``, curvature ``k = |(u, v)|`` and half bend angle ``phi_j = k L_j / 2`` at point j,
    ``p_j = (u, v) 2 sin^2(phi_j) / k^2, 2 sin(phi_j) cos(phi_j) / k``; ``phi_j = j phi_1``, so the
    sines/cosines follow by complex multiplication (one sin/cos per call, not per point). Distances
    are compared squared, one sqrt per obstacle (sqrt is monotone: the same minimum).
    """
    n_pres = 0
    for j in range(K):
        if present[p0 + j] > 0.5:
            n_pres += 1
    if n_pres == 0:
        return CLEARANCE_NO_OBSTACLE
    u, v, S, straight, ch, sh, ik, ik2 = arc_steps(l1, l2, l3, d, scale, n_body)
    inv = 1.0 / (n_body - 1)
    best = np.inf
    for g in range(0, K, 4):  # obstacles in groups of 4: each group walks the polyline once
        f0 = present[p0 + g] > 0.5
        f1 = g + 1 < K and present[p0 + g + 1] > 0.5
        f2 = g + 2 < K and present[p0 + g + 2] > 0.5
        f3 = g + 3 < K and present[p0 + g + 3] > 0.5
        if not (f0 or f1 or f2 or f3):
            continue
        o0x, o0y, o0z = (opos[o0 + 3 * g], opos[o0 + 3 * g + 1], opos[o0 + 3 * g + 2]) if f0 else (0.0, 0.0, 0.0)
        o1x, o1y, o1z = (opos[o0 + 3 * g + 3], opos[o0 + 3 * g + 4], opos[o0 + 3 * g + 5]) if f1 else (0.0, 0.0, 0.0)
        o2x, o2y, o2z = (opos[o0 + 3 * g + 6], opos[o0 + 3 * g + 7], opos[o0 + 3 * g + 8]) if f2 else (0.0, 0.0, 0.0)
        o3x, o3y, o3z = (opos[o0 + 3 * g + 9], opos[o0 + 3 * g + 10], opos[o0 + 3 * g + 11]) if f3 else (0.0, 0.0, 0.0)
        d0 = d1 = d2 = d3 = np.inf
        cm, sm = 1.0, 0.0
        ax, ay, az = 0.0, 0.0, 0.0  # xi = 0 is the base, at the origin
        for m in range(1, n_body):
            if straight:
                bx, by, bz = 0.0, 0.0, S * (m * inv)
            else:
                cm, sm, bx, by, bz = half_angle_step(cm, sm, ch, sh, u, v, ik, ik2)
            if f0:
                e = segment_distance2(ax, ay, az, bx, by, bz, o0x, o0y, o0z)
                if e < d0:
                    d0 = e
            if f1:
                e = segment_distance2(ax, ay, az, bx, by, bz, o1x, o1y, o1z)
                if e < d1:
                    d1 = e
            if f2:
                e = segment_distance2(ax, ay, az, bx, by, bz, o2x, o2y, o2z)
                if e < d2:
                    d2 = e
            if f3:
                e = segment_distance2(ax, ay, az, bx, by, bz, o3x, o3y, o3z)
                if e < d3:
                    d3 = e
            ax, ay, az = bx, by, bz
        if f0:
            best = min(best, math.sqrt(d0) - radius[r0 + g] - body_r)
        if f1:
            best = min(best, math.sqrt(d1) - radius[r0 + g + 1] - body_r)
        if f2:
            best = min(best, math.sqrt(d2) - radius[r0 + g + 2] - body_r)
        if f3:
            best = min(best, math.sqrt(d3) - radius[r0 + g + 3] - body_r)
    return best
