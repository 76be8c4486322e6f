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

import numpy as np

from cc_rl._nb.jit import jit_kernel_py
from cc_rl._nb.kinematics import jacobian_tuple, position_point, segment_end, segment_end_jacobian
from cc_rl.multi_segment.kinematics import Distances, tendon_distances


@jit_kernel_py
def chain_jacobians(q, seg, xi, d, pos, J):
    """Points ``(seg[p], xi[p])`` of the arm ``q`` (S, 3) with tendon distances ``d`` (S,) into ``pos``
    (P, 3) and their Jacobians against all ``3 S`` tendon lengths into ``J`` (P, 3, 3 S) (module
    docstring); both fully written."""
    S = q.shape[0]
    Rb = np.zeros((S + 1, 3, 3))  # each segment's base pose: zeros then the identity at the base, the rest set below
    tb = np.zeros((S + 1, 3))
    dR = np.zeros((S, 3, 3, 3))
    de = np.zeros((S, 3, 3))
    for r in range(3):
        Rb[0, r, r] = 1.0
    for i in range(S):
        E = segment_end(q[i, 0], q[i, 1], q[i, 2], d[i])
        for r in range(3):
            tb[i + 1, r] = tb[i, r] + Rb[i, r, 0] * E[9] + Rb[i, r, 1] * E[10] + Rb[i, r, 2] * E[11]
            for c in range(3):
                Rb[i + 1, r, c] = Rb[i, r, 0] * E[c] + Rb[i, r, 1] * E[3 + c] + Rb[i, r, 2] * E[6 + c]
        segment_end_jacobian(q[i, 0], q[i, 1], q[i, 2], d[i], dR[i], de[i])
    for p in range(seg.shape[0]):
        j = seg[p]
        l1, l2, l3 = q[j, 0], q[j, 1], q[j, 2]
        x, y, z = position_point(l1, l2, l3, xi[p], d[j], 1.0)
        for r in range(3):
            pos[p, r] = tb[j, r] + Rb[j, r, 0] * x + Rb[j, r, 1] * y + Rb[j, r, 2] * z
        for r in range(3):
            for c in range(3 * S):
                J[p, r, c] = 0.0
        Jl = jacobian_tuple(l1, l2, l3, xi[p], d[j])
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


@jit_kernel_py
def chain_jacobians_batch(q, seg, xi, d, pos, J):
    """:func:`chain_jacobians` of each arm ``q[n]`` (N, S, 3) into ``pos[n]`` (N, P, 3) and ``J[n]``
    (N, P, 3, 3 S): the same operations, arm by arm, in one call."""
    for n in range(q.shape[0]):
        chain_jacobians(q[n], seg, xi, d, pos[n], J[n])
