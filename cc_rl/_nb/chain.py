"""Compiled points and Jacobians of an arm of S segments (docs/model.md §7); the numpy reference is
:mod:`cc_rl.multi_segment.kinematics` (``position``, ``jacobian``), which the tests hold these to (1e-12).

For a point ``(j, xi)``, with ``(R_i, t_i)`` the pose of segment ``i``'s base and ``(E_i, e_i)`` the
pose of its end in that base frame (:func:`cc_rl._nb.kinematics.segment_end`):

``p = t_j + R_j p_j(q_j, xi)``, ``dp/dq_j = R_j J_j(q_j, xi)``, and for ``i < j``
``dp/dq_i = R_i (de_i/dq_i + dE_i/dq_i P_i)`` with ``P_i = R_(i+1)^T (p - t_(i+1))`` the point in segment
``i``'s end frame (the segments after ``i`` do not move with ``q_i``). ``dE_i/dq_i`` and ``de_i/dq_i``
come from :func:`cc_rl._nb.kinematics.segment_end_jacobian`, the chain rule through the bending ``(u, v)`` and the arc
length ``L`` of :func:`segment_end`'s closed form.
"""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.alloc import empty, empty_int
from cc_rl._nb.geometry import arc_steps, half_angle_step
from cc_rl._nb.jit import jit_borrowing, jit_borrowing_py, jit_kernel, jit_kernel_py
from cc_rl._nb.kinematics import jacobian_tuple, position_point, segment_end, segment_end_jacobian
from cc_rl._nb.linalg import solve3
from cc_rl.multi_segment.kinematics import Distances, tendon_distances


@jit_borrowing_py
def base_poses(q, d, Rb, tb):
    """Each segment's base pose of the arm ``q`` (S, 3): rotation ``Rb[i]`` (S + 1, 3, 3) and position
    ``tb[i]`` (S + 1, 3), the identity at the base and ``[S]`` the tip's frame; both fully written."""
    S = q.shape[0]
    for r in range(3):
        tb[0, r] = 0.0
        for c in range(3):
            Rb[0, r, c] = 1.0 if r == c else 0.0
    for i in range(S):
        E = segment_end(q[i, 0], q[i, 1], q[i, 2], d[i])
        for r in range(3):
            tb[i + 1, r] = tb[i, r] + Rb[i, r, 0] * E[9] + Rb[i, r, 1] * E[10] + Rb[i, r, 2] * E[11]
            for c in range(3):
                Rb[i + 1, r, c] = Rb[i, r, 0] * E[c] + Rb[i, r, 1] * E[3 + c] + Rb[i, r, 2] * E[6 + c]


@jit_borrowing_py
def _in_base(Rb, tb, j, x, y, z):
    """The point ``(x, y, z)`` of segment ``j``'s own frame in the arm's base frame."""
    return (
        tb[j, 0] + Rb[j, 0, 0] * x + Rb[j, 0, 1] * y + Rb[j, 0, 2] * z,
        tb[j, 1] + Rb[j, 1, 0] * x + Rb[j, 1, 1] * y + Rb[j, 1, 2] * z,
        tb[j, 2] + Rb[j, 2, 0] * x + Rb[j, 2, 1] * y + Rb[j, 2, 2] * z,
    )


@jit_borrowing_py
def _point_into(q, seg, xi, d, Rb, tb, p, pos):
    j = seg[p]
    x, y, z = position_point(q[j, 0], q[j, 1], q[j, 2], xi[p], d[j], 1.0)
    pos[p, 0], pos[p, 1], pos[p, 2] = _in_base(Rb, tb, j, x, y, z)


@jit_borrowing
def chain_points_into(q, n_points, d, pts):
    """The body polyline of the arm ``q`` (S, 3) with tendon distances ``d`` (S,) into ``pts``
    (S (n_points - 1) + 1, 3): ``n_points`` backbone points per segment at ``xi = m / (n_points - 1)``,
    base first, the joints once (:func:`cc_rl.multi_segment.mpc.body_points` compiled: within a few
    1e-15 m of it, the error of numpy's truncated series for a nearly straight segment; ~1e-16 m of
    the exact points). The MPC's rollouts, the envs' bodies and the sampler's certificate use it. A
    joint is the recurrence's last point of one segment, the next one starts from ``segment_end``'s
    pose: the two agree to the same few 1e-15 m.

    Each segment's points come from one sine and cosine, not one per point, in the form of
    :func:`cc_rl._nb.geometry.body_clearance`: with bending ``(u, v)``, curvature ``k = |(u, v)|`` and
    half bend angle ``phi_m = m phi_1`` at point m, ``p_m = ((u, v) 2 sin^2(phi_m) / k^2,
    2 sin(phi_m) cos(phi_m) / k)``, the angles advanced by complex multiplication; then turned and
    moved by the pose of the segment's base, kept in registers (the product of the segments' end
    transforms before it)."""
    S = q.shape[0]
    steps = n_points - 1
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px, py, pz = 0.0, 0.0, 0.0
    pts[0, 0], pts[0, 1], pts[0, 2] = 0.0, 0.0, 0.0
    i = 1
    for j in range(S):
        l1, l2, l3 = q[j, 0], q[j, 1], q[j, 2]
        u, v, arc, straight, ch, sh, ik, ik2 = arc_steps(l1, l2, l3, d[j], 1.0, n_points)
        cm, sm = 1.0, 0.0
        for m in range(1, n_points):
            if straight:
                x, y, z = 0.0, 0.0, arc * (m / steps)
            else:
                cm, sm, x, y, z = half_angle_step(cm, sm, ch, sh, u, v, ik, ik2)
            pts[i, 0] = r00 * x + r01 * y + r02 * z + px
            pts[i, 1] = r10 * x + r11 * y + r12 * z + py
            pts[i, 2] = r20 * x + r21 * y + r22 * z + pz
            i += 1
        if j + 1 < S:  # the next segment's base: this one's end
            t00, t01, t02, t10, t11, t12, t20, t21, t22, tx, ty, tz = segment_end(l1, l2, l3, d[j])
            px, py, pz = r00 * tx + r01 * ty + r02 * tz + px, r10 * tx + r11 * ty + r12 * tz + py, r20 * tx + r21 * ty + r22 * tz + pz
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                r00 * t00 + r01 * t10 + r02 * t20,
                r00 * t01 + r01 * t11 + r02 * t21,
                r00 * t02 + r01 * t12 + r02 * t22,
                r10 * t00 + r11 * t10 + r12 * t20,
                r10 * t01 + r11 * t11 + r12 * t21,
                r10 * t02 + r11 * t12 + r12 * t22,
                r20 * t00 + r21 * t10 + r22 * t20,
                r20 * t01 + r21 * t11 + r22 * t21,
                r20 * t02 + r21 * t12 + r22 * t22,
            )


#: What :func:`polyline_reach` adds to a polyline's largest point distance (m): far above the rounding
#: of the distances compared against it (~1e-16 m), so a sphere culled by it would have been tested clear.
REACH_ROUNDING_M = 1e-9


@jit_kernel
def polyline_reach(pts, h):
    """The centroid ``(x, y, z)`` of the polyline ``pts[h]`` (P, 3) and a reach (m) that no point of it
    exceeds from there, :data:`REACH_ROUNDING_M` above its largest point distance (every chord lies
    within it): a sphere whose centre is farther than reach + d is more than d from the polyline (the
    certificate's and the MPC's far-sphere culls)."""
    P = pts.shape[1]
    mx, my, mz = 0.0, 0.0, 0.0
    for p in range(P):
        mx, my, mz = mx + pts[h, p, 0], my + pts[h, p, 1], mz + pts[h, p, 2]
    mx, my, mz = mx / P, my / P, mz / P
    reach2 = 0.0
    for p in range(P):
        ex, ey, ez = pts[h, p, 0] - mx, pts[h, p, 1] - my, pts[h, p, 2] - mz
        reach2 = max(reach2, ex * ex + ey * ey + ez * ez)
    return mx, my, mz, math.sqrt(reach2) + REACH_ROUNDING_M


@jit_borrowing
def pose_tip(q, d, Rb, tb):
    """The tip ``(x, y, z)`` (m) of the arm ``q`` (S, 3) from its poses ``Rb``/``tb`` as
    :func:`base_poses` wrote them (a caller that has them, e.g. after :func:`chain_positions`)."""
    j = q.shape[0] - 1
    x, y, z = position_point(q[j, 0], q[j, 1], q[j, 2], 1.0, d[j], 1.0)
    return _in_base(Rb, tb, j, x, y, z)


@jit_kernel
def chain_point(q, j, xi, d):
    """The point ``(j, xi)`` ``(x, y, z)`` (m) of the arm ``q`` (S, 3): :func:`chain_positions` of that
    one point, the same floats, callable from Python (:func:`cc_rl.multi_segment.kinematics.position`
    compiled, to rounding)."""
    S = q.shape[0]
    Rb, tb = empty((S + 1, 3, 3)), empty((S + 1, 3))  # fully written by base_poses
    base_poses(q, d, Rb, tb)
    x, y, z = position_point(q[j, 0], q[j, 1], q[j, 2], xi, d[j], 1.0)
    return _in_base(Rb, tb, j, x, y, z)


@jit_borrowing
def chain_tip(q, d, Rb, tb):
    """The tip ``(x, y, z)`` (m) of the arm ``q`` (S, 3): :func:`chain_positions` of the point
    ``(S - 1, 1)``, the same floats; ``Rb``/``tb`` its pose scratch."""
    base_poses(q, d, Rb, tb)
    return pose_tip(q, d, Rb, tb)


@jit_borrowing_py
def chain_positions(q, seg, xi, d, Rb, tb, pos):
    """The positions of :func:`chain_jacobians` alone, the same floats, into ``pos`` (P, 3); ``Rb``
    (S + 1, 3, 3) and ``tb`` (S + 1, 3) are scratch (:func:`base_poses`), so nothing is allocated."""
    base_poses(q, d, Rb, tb)
    for p in range(seg.shape[0]):
        _point_into(q, seg, xi, d, Rb, tb, p, pos)


@jit_borrowing_py
def end_jacobians(q, d, dR, de):
    """Each segment's end-pose derivatives (:func:`cc_rl._nb.kinematics.segment_end_jacobian`) into
    ``dR`` (S, 3, 3, 3) and ``de`` (S, 3, 3); both fully written."""
    for i in range(q.shape[0]):
        segment_end_jacobian(q[i, 0], q[i, 1], q[i, 2], d[i], dR[i], de[i])


@jit_borrowing_py
def _jacobian_into(q, seg, xi, d, Rb, tb, dR, de, p, pos, J):
    """``J[p]`` (3, 3 S) of the point ``p`` whose position ``pos[p]`` is set (module docstring)."""
    S = q.shape[0]
    j = seg[p]
    for r in range(3):
        for c in range(3 * S):
            J[p, r, c] = 0.0
    Jl = jacobian_tuple(q[j, 0], q[j, 1], q[j, 2], xi[p], d[j])
    for r in range(3):
        for k in range(3):
            J[p, r, 3 * j + k] = Rb[j, r, 0] * Jl[k] + Rb[j, r, 1] * Jl[3 + k] + Rb[j, r, 2] * Jl[6 + k]
    for i in range(j):
        # the point in segment i's end frame: R_(i+1)^T (p - t_(i+1))
        P0, P1, P2 = 0.0, 0.0, 0.0
        for r in range(3):
            dx = pos[p, r] - tb[i + 1, r]
            P0 += Rb[i + 1, r, 0] * dx
            P1 += Rb[i + 1, r, 1] * dx
            P2 += Rb[i + 1, r, 2] * dx
        for k in range(3):
            m0 = de[i, 0, k] + dR[i, 0, 0, k] * P0 + dR[i, 0, 1, k] * P1 + dR[i, 0, 2, k] * P2
            m1 = de[i, 1, k] + dR[i, 1, 0, k] * P0 + dR[i, 1, 1, k] * P1 + dR[i, 1, 2, k] * P2
            m2 = de[i, 2, k] + dR[i, 2, 0, k] * P0 + dR[i, 2, 1, k] * P1 + dR[i, 2, 2, k] * P2
            for r in range(3):
                J[p, r, 3 * i + k] = Rb[i, r, 0] * m0 + Rb[i, r, 1] * m1 + Rb[i, r, 2] * m2


@jit_kernel_py
def chain_jacobians(q, seg, xi, d, pos, J):
    """Points ``(seg[p], xi[p])`` of the arm ``q`` (S, 3) with tendon distances ``d`` (S,) into ``pos``
    (P, 3) and their Jacobians against all ``3 S`` tendon lengths into ``J`` (P, 3, 3 S) (module
    docstring); both fully written."""
    S = q.shape[0]
    Rb, tb = empty((S + 1, 3, 3)), empty((S + 1, 3))  # fully written by base_poses
    dR, de = empty((S, 3, 3, 3)), empty((S, 3, 3))  # fully written by end_jacobians
    chain_jacobians_into(q, seg, xi, d, seg.shape[0], Rb, tb, dR, de, pos, J)


@jit_borrowing_py
def chain_jacobians_into(q, seg, xi, d, n_points, Rb, tb, dR, de, pos, J):
    """:func:`chain_jacobians` of the first ``n_points`` points, on the pose scratch ``Rb``, ``tb``
    (:func:`base_poses`) and ``dR``, ``de`` (:func:`end_jacobians`): the same floats, nothing allocated."""
    base_poses(q, d, Rb, tb)
    end_jacobians(q, d, dR, de)
    for p in range(n_points):
        _point_into(q, seg, xi, d, Rb, tb, p, pos)
        _jacobian_into(q, seg, xi, d, Rb, tb, dR, de, p, pos, J)


def points_jacobians(q: np.ndarray, seg: np.ndarray, xi: np.ndarray, d: Distances) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (P, 3) m, Jacobians (P, 3, 3 S) m/m)`` of the points ``(seg[p], xi[p])`` of the arm
    ``q`` (S, 3) with tendon distance ``d`` (m; one, or one per segment):
    :func:`cc_rl.multi_segment.kinematics.position` and :func:`~cc_rl.multi_segment.kinematics.jacobian` of every point, in
    one compiled call."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    seg = np.ascontiguousarray(seg, dtype=np.int64)
    xi = np.ascontiguousarray(xi, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or q.shape[0] < 1 or not np.all(np.isfinite(q)) or np.any(q <= 0.0):
        raise ValueError(f"q must be finite positive tendon lengths of shape (S, 3), got shape {q.shape}")
    if seg.ndim != 1 or xi.shape != seg.shape or np.any(seg < 0) or np.any(seg >= q.shape[0]) or not np.all(np.isfinite(xi)):
        raise ValueError(
            f"seg and xi must be one segment index in [0, {q.shape[0] - 1}] and one finite xi per point, got {seg.tolist()}, {xi.tolist()}"
        )
    pos = np.empty((len(seg), 3))  # fully written by the kernel
    J = np.empty((len(seg), 3, 3 * q.shape[0]))  # fully written by the kernel
    chain_jacobians(q, seg, xi, tendon_distances(d, q.shape[0]), pos, J)
    return pos, J


@jit_borrowing
def _dls_into(J, p, n, lam2, v0, v1, v2, out, add):
    """``J[p]^T (J[p] J[p]^T + lam2 I)^-1 v`` (n,) for the point ``p``'s Jacobian ``J[p]`` (3, n):
    written into ``out`` (``add`` False) or added to it."""
    a00, a01, a02, a11, a12, a22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for c in range(n):
        j0, j1, j2 = J[p, 0, c], J[p, 1, c], J[p, 2, c]
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0 * j2
        a11 += j1 * j1
        a12 += j1 * j2
        a22 += j2 * j2
    w0, w1, w2 = solve3((a00 + lam2, a01, a02, a01, a11 + lam2, a12, a02, a12, a22 + lam2), v0, v1, v2)
    for c in range(n):
        s = J[p, 0, c] * w0 + J[p, 1, c] * w1 + J[p, 2, c] * w2
        out[c] = out[c] + s if add else s


@jit_borrowing
def chain_field(q, goal, centres, present, seg, xi, d, gains, vmax, Rb, tb, dR, de, pos, J, rep, u):
    """The whole-body potential field of one arm (the operations of
    :func:`cc_rl.multi_segment.planner.planner_action`, equal to it to ~1e-12 relative): its tendon
    speeds (3 S,) m/s into ``u``. ``q`` (S, 3) the estimate, ``goal`` (3,), ``centres`` (K, 3) the
    tracked spheres, ``present`` (K,) bool; the field's points ``(seg, xi)`` (P,) are the tip then the
    PSPs in the field's order; ``gains`` = (attraction 1/s, repulsion gain, influence distance m,
    damping), ``vmax`` (3 S,) each tendon's motor limit (m/s). ``Rb`` (S + 1, 3, 3), ``tb`` (S + 1, 3),
    ``dR`` (S, 3, 3, 3), ``de`` (S, 3, 3), ``pos`` (P, 3), ``J`` (P, 3, 3 S) and ``rep`` (3 S,) are
    scratch: the poses and every point are written first, a Jacobian only where it is read (the tip's,
    and the nearest PSP's of each sphere that repels)."""
    n = J.shape[2]
    c, eta, rho0, lam = gains[0], gains[1], gains[2], gains[3]
    lam2 = lam * lam
    base_poses(q, d, Rb, tb)
    end_jacobians(q, d, dR, de)
    for p in range(seg.shape[0]):
        _point_into(q, seg, xi, d, Rb, tb, p, pos)
    # attraction at the tip (eq. 15) through the damped inverse of its Jacobian
    _jacobian_into(q, seg, xi, d, Rb, tb, dR, de, 0, pos, J)
    _dls_into(J, 0, n, lam2, -c * (pos[0, 0] - goal[0]), -c * (pos[0, 1] - goal[1]), -c * (pos[0, 2] - goal[2]), u, False)
    for i in range(n):
        rep[i] = 0.0
    for k in range(centres.shape[0]):
        if not present[k]:
            continue
        ox, oy, oz = centres[k, 0], centres[k, 1], centres[k, 2]
        best, pb = np.inf, 1
        for p in range(1, pos.shape[0]):  # the PSP nearest the sphere, the first on ties
            dx, dy, dz = pos[p, 0] - ox, pos[p, 1] - oy, pos[p, 2] - oz
            rho = math.sqrt(dx * dx + dy * dy + dz * dz)
            if rho < best:
                best, pb = rho, p
        rho = best
        if rho < rho0:  # repulsion (eq. 16) through the damped inverse of that PSP's Jacobian
            f = eta * (1.0 / rho - 1.0 / rho0) / rho**3
            _jacobian_into(q, seg, xi, d, Rb, tb, dR, de, pb, pos, J)
            _dls_into(J, pb, n, lam2, f * (pos[pb, 0] - ox), f * (pos[pb, 1] - oy), f * (pos[pb, 2] - oz), rep, True)
    # saturation: the whole vector scaled by the largest |u_i| / v_i above 1 (direction preserved)
    factor = np.inf
    for i in range(n):
        u[i] = u[i] + rep[i]
        a = abs(u[i])
        if a > 0.0:
            factor = min(factor, vmax[i] / a)
    if factor < 1.0:
        for i in range(n):
            u[i] = u[i] * factor


@jit_kernel_py
def ekf_scratch(S, m):
    """The scratch of :func:`chain_ekf_update_into` for an arm of ``S`` segments and ``m`` trackers: a
    tuple of arrays. Each call writes what it reads (entries past its seen trackers are never read, so
    nothing leaks from one arm to the next). Made once per batch call, not per arm."""
    n, M = 3 * S, 3 * m
    return (
        empty_int(m), empty(m), empty(M), empty(M), empty((m, 3)), empty((m, 3, n)), empty((n, M)), empty((M, M)),
        empty((n, M)), empty((n, n)), empty((n, n)), empty((S + 1, 3, 3)), empty((S + 1, 3)), empty((S, 3, 3, 3)),
        empty((S, 3, 3)),
    )  # fmt: skip


@jit_kernel
def chain_ekf_update(x, P, readings, seen, tseg, r_m2, d, lo, hi):
    """The EKF's measurement update of an arm of S segments in place, compiled: the operations of
    :meth:`cc_rl.multi_segment.ekf.MultiSegmentEKF.update` (equal to its numpy products to rounding
    with a tracker on every segment end, tested; with fewer, the unobserved directions follow
    rounding). ``x`` (3 S,) and ``P`` (3 S, 3 S) the estimate and its covariance, ``readings`` (m, 3)
    the trackers' readings (m), ``seen`` (m,) bool which arrived, ``tseg`` (m,) the segment whose end
    each tracks, ``r_m2`` (m,) their noise variances; the estimate is then clipped to ``[lo, hi]``
    (3 S,). No reading: nothing changes. The innovation covariance is inverted by its Cholesky
    factor (it is symmetric positive definite: ``H P H^T`` plus the readings' variances).
    :func:`chain_ekf_update_into` with scratch of its own."""
    chain_ekf_update_into(x, P, readings, seen, tseg, r_m2, d, lo, hi, ekf_scratch(x.shape[0] // 3, tseg.shape[0]))


@jit_borrowing
def chain_ekf_update_into(x, P, readings, seen, tseg, r_m2, d, lo, hi, ws):
    """:func:`chain_ekf_update` on the scratch ``ws`` (:func:`ekf_scratch`), allocating nothing (the
    batched step calls it per arm): the same floats."""
    n, m = x.shape[0], tseg.shape[0]
    S = n // 3
    k = 0
    for i in range(m):
        if seen[i]:
            k += 1
    if k == 0:
        return
    seg, ones, r, y, pos, J, PHt, L, K, IKH, T, Rb, tb, dR, de = ws  # per-tracker arrays: their first k (M = 3 k) rows
    j = 0
    for i in range(m):
        if seen[i]:
            seg[j], ones[j] = tseg[i], 1.0
            for c in range(3):
                r[3 * j + c], y[3 * j + c] = r_m2[i], readings[i, c]
            j += 1
    M = 3 * k
    chain_jacobians_into(x.reshape((S, 3)), seg, ones, d, k, Rb, tb, dR, de, pos, J)  # the seen trackers' ends
    H = J.reshape((J.shape[0] * 3, n))  # rows < M
    # PHt = P H^T
    for a in range(n):
        for b in range(M):
            s = 0.0
            for c in range(n):
                s += P[a, c] * H[b, c]
            PHt[a, b] = s
    # L: the Cholesky factor of H P H^T + R, lower triangle (the upper is never read)
    for a in range(M):
        for b in range(a + 1):
            s = 0.0
            for c in range(n):
                s += H[a, c] * PHt[c, b]
            if a == b:
                s += r[a]
            for c in range(b):
                s -= L[a, c] * L[b, c]
            L[a, b] = math.sqrt(s) if a == b else s / L[b, b]
    # K = P H^T (H P H^T + R)^-1: each row solves L L^T K[a]^T = PHt[a]^T
    for a in range(n):
        for b in range(M):
            s = PHt[a, b]
            for c in range(b):
                s -= L[b, c] * K[a, c]
            K[a, b] = s / L[b, b]
        for b in range(M - 1, -1, -1):
            s = K[a, b]
            for c in range(b + 1, M):
                s -= L[c, b] * K[a, c]
            K[a, b] = s / L[b, b]
    for b in range(M):
        y[b] -= pos[b // 3, b % 3]  # the innovation
    for a in range(n):
        s = x[a]
        for b in range(M):
            s += K[a, b] * y[b]
        x[a] = s
        for c in range(n):
            t = 1.0 if a == c else 0.0
            for b in range(M):
                t -= K[a, b] * H[b, c]
            IKH[a, c] = t
    # T = (I - K H) P
    for a in range(n):
        for c in range(n):
            s = 0.0
            for e in range(n):
                s += IKH[a, e] * P[e, c]
            T[a, c] = s
    for a in range(n):  # the Joseph form (I - K H) P (I - K H)^T + K R K^T, symmetric by construction
        for c in range(a + 1):
            s = 0.0
            for e in range(n):
                s += T[a, e] * IKH[c, e]
            for b in range(M):
                s += K[a, b] * r[b] * K[c, b]
            P[a, c] = s
            P[c, a] = s
    for a in range(n):
        x[a] = min(max(x[a], lo[a]), hi[a])
