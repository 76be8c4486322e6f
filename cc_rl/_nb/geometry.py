"""Compiled distances: point to segment, and the body clearance of an arm to spheres."""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.alloc import empty
from cc_rl._nb.jit import jit, jit_borrowing, jit_kernel
from cc_rl._nb.kinematics import SQRT3

#: ``clearance_m`` reported when no obstacle is present (a finite "far away" value, in m).
CLEARANCE_NO_OBSTACLE = 1.0


@jit_kernel
def segment_distance2(ax, ay, az, bx, by, bz, px, py, pz):
    """Squared distance (m^2) from point p to the segment [a, b]: the scalar form that
    :func:`chord_distances2` computes for every chord at once (the tests hold the two equal)."""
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
def chord_distances2(xs, ys, zs, n_chords, px, py, pz, out):
    """Squared distances (m^2) from the point p to the chords ``[x_m, x_(m+1)]`` of the polyline
    ``(xs, ys, zs)``, ``m < n_chords``, into ``out``: :func:`segment_distance2` of each chord, the same
    floats for finite inputs (its three branches as selects: the ``t = 0`` and ``t = 1`` forms give its
    end-point expressions exactly; an infinite coordinate would give NaN there), in a loop without
    branches, which LLVM vectorises. Also the chords' floats of
    :func:`cc_rl.reference.obstacles.polyline_dist2_point` for finite inputs whose squares do not
    overflow (|x| < ~1e154 m), except on a chord shorter than 1e-150 m (its ``max(ee, 1e-300)`` guard):
    no arm of positive tendon lengths has one."""
    for m in range(n_chords):
        ax, ay, az = xs[m], ys[m], zs[m]
        ex, ey, ez = xs[m + 1] - ax, ys[m + 1] - ay, zs[m + 1] - az
        wx, wy, wz = px - ax, py - ay, pz - az
        dot = wx * ex + wy * ey + wz * ez
        ee = ex * ex + ey * ey + ez * ez
        t = dot / ee
        t = 0.0 if dot <= 0.0 else (1.0 if dot >= ee else t)
        dx, dy, dz = wx - t * ex, wy - t * ey, wz - t * ez
        out[m] = dx * dx + dy * dy + dz * dz


@jit_borrowing
def chord_closest2(xs, ys, zs, n_chords, px, py, pz, out):
    """:func:`segment_closest`'s squared distance (m^2) from the point p to each chord of the polyline
    ``(xs, ys, zs)`` into ``out`` (its float form, not :func:`chord_distances2`'s), branch-free like it."""
    for m in range(n_chords):
        ax, ay, az = xs[m], ys[m], zs[m]
        ex, ey, ez = xs[m + 1] - ax, ys[m + 1] - ay, zs[m + 1] - az
        wx, wy, wz = px - ax, py - ay, pz - az
        dot = wx * ex + wy * ey + wz * ez
        ee = ex * ex + ey * ey + ez * ez
        t = dot / ee
        t = 1.0 if dot >= ee else (t if dot > 0.0 else 0.0)
        dx, dy, dz = px - (ax + t * ex), py - (ay + t * ey), pz - (az + t * ez)
        out[m] = dx * dx + dy * dy + dz * dz


@jit(inline="always")
def first_min(a, n):
    """``(index, value)`` of the smallest of ``a[:n]``, the first on ties (NaN never wins)."""
    best, at = np.inf, 0
    for m in range(n):
        if a[m] < best:
            best, at = a[m], m
    return at, best


@jit_kernel
def body_clearance(l1, l2, l3, d, scale, n_body, opos, radius, present, K, body_r):
    """Min over present obstacles of (polyline distance to centre - radius - body_r), m: the obstacles'
    centres ``opos`` (3K,), radii ``radius`` (K,) and flags ``present`` (K,); see :func:`body_clearance_at`
    (which the step and the MPC call, on offsets into their buffers and with their scratch). The
    whole-array form, for tests."""
    pts = empty((4, n_body))  # written before it is read
    return body_clearance_at(l1, l2, l3, d, scale, n_body, opos, 0, radius, 0, present, 0, K, body_r, pts)


@jit_borrowing
def body_clearance_at(l1, l2, l3, d, scale, n_body, opos, o0, radius, r0, present, p0, K, body_r, pts):
    """Min over present obstacles of (polyline distance to centre - radius - body_r), m.

    Obstacle ``j``'s centre is ``opos[o0 + 3j : o0 + 3j + 3]``, its radius ``radius[r0 + j]`` and its flag
    ``present[p0 + j]``: offsets into 1-D buffers instead of slices, because the MPC calls this for
    every rollout step and every array view costs an atomic reference count (the step kernel computes
    the same floats for 8 arms at once: :mod:`cc_rl._nb.lanes`). ``pts`` (4, >= n_body) is
    scratch, written before it is read: the points' x, y and z rows, then the squared distances.

    The polyline joins ``n_body`` backbone points at ``xi = j / (n_body - 1)`` of the arm with tendon
    distance ``d`` and arc length ``scale * mean(q)``. :data:`CLEARANCE_NO_OBSTACLE` if none present.

    Its own fast form of the backbone points, kept on purpose (every step evaluates it, and the
    recorded episodes depend on its rounding): the same points as
    :func:`cc_rl._nb.kinematics.position_point` to a few 1e-15 m (that function's series error near
    its switch at ``w = 1e-2``; these are within ~2e-16 m of the exact points), but NOT the same float
    operations, so it cannot call it without changing results. The form: with bending vector
    ``(u, v)``, curvature ``k = |(u, v)|`` and half bend angle ``phi_j = k L_j / 2`` at point j,
    ``p_j = (u, v) 2 sin^2(phi_j) / k^2, 2 sin(phi_j) cos(phi_j) / k``; ``phi_j = j phi_1``, so the
    sines/cosines follow by complex multiplication (one sin/cos per call, not per point). The points
    are walked once, then each sphere's chord distances are one vectorised loop
    (:func:`chord_distances2`), compared squared, one sqrt per obstacle (sqrt is monotone: the same
    minimum).
    """
    n_pres = 0
    for j in range(K):
        if present[p0 + j] > 0.5:
            n_pres += 1
    if n_pres == 0:
        return CLEARANCE_NO_OBSTACLE
    xs, ys, zs, d2 = pts[0], pts[1], pts[2], pts[3]
    u, v, S, straight, ch, sh, ik, ik2 = arc_steps(l1, l2, l3, d, scale, n_body)
    inv = 1.0 / (n_body - 1)
    cm, sm = 1.0, 0.0
    xs[0], ys[0], zs[0] = 0.0, 0.0, 0.0  # xi = 0 is the base, at the origin
    for m in range(1, n_body):
        if straight:
            xs[m], ys[m], zs[m] = 0.0, 0.0, S * (m * inv)
        else:
            cm, sm, xs[m], ys[m], zs[m] = half_angle_step(cm, sm, ch, sh, u, v, ik, ik2)
    best = np.inf
    for j in range(K):
        if present[p0 + j] > 0.5:
            c = o0 + 3 * j
            chord_distances2(xs, ys, zs, n_body - 1, opos[c], opos[c + 1], opos[c + 2], d2)
            best = min(best, math.sqrt(first_min(d2, n_body - 1)[1]) - radius[r0 + j] - body_r)
    return best
