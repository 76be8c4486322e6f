"""Compiled EKF step (docs/model.md §4, eq. 13); the reference is :class:`cc_rl.reference.estimation.PaperEKF`."""

from __future__ import annotations

from cc_rl._nb.jit import jit_kernel
from cc_rl._nb.kinematics import point_and_jacobian
from cc_rl._nb.linalg import inv3_tuple, mm, mm_t


@jit_kernel
def ekf_step(x0, x1, x2, P, u0, u1, u2, has_y, y0, y1, y2, dt, q, r, d):
    """One EKF step (eq. 13) on the estimate ``(x0, x1, x2)`` (m) and its covariance ``P`` (a row-major
    9-tuple, m^2); predict only if not ``has_y``. Returns the new ``(x0, x1, x2, P)``.

    Predict ``x- = x + dt u``, ``P- = P + q I``; update with ``C = J(x-, 1)``:
    ``K = P- C^T (C P- C^T + r I)^-1``, ``x = x- + K (y - p(x-, 1))``, ``P = (I - K C) P-``,
    the last evaluated in the algebraically equal Joseph form ``(I-KC) P- (I-KC)^T + K R K^T`` exactly
    as filterpy (the reference :class:`cc_rl.reference.estimation.PaperEKF`) does, which keeps P symmetric.
    Scalars and tuples in, scalars and tuples out: the step kernel keeps them in registers and makes
    no array view (each view costs an atomic reference count).
    """
    l1, l2, l3 = x0 + dt * u0, x1 + dt * u1, x2 + dt * u2
    Pm = (P[0] + q, P[1], P[2], P[3], P[4] + q, P[5], P[6], P[7], P[8] + q)
    if not has_y:
        return l1, l2, l3, Pm
    hx, hy, hz, C = point_and_jacobian(l1, l2, l3, 1.0, d)
    PHT = mm_t(Pm, C)  # P C^T
    S = mm(C, PHT)
    S = (S[0] + r, S[1], S[2], S[3], S[4] + r, S[5], S[6], S[7], S[8] + r)
    K = mm(PHT, inv3_tuple(S))
    e0, e1, e2 = y0 - hx, y1 - hy, y2 - hz
    n0 = l1 + K[0] * e0 + K[1] * e1 + K[2] * e2
    n1 = l2 + K[3] * e0 + K[4] * e1 + K[5] * e2
    n2 = l3 + K[6] * e0 + K[7] * e1 + K[8] * e2
    # Joseph form, as filterpy: IKC = I - K C; P = IKC P- IKC^T + r K K^T
    KC = mm(K, C)
    IKC = (1.0 - KC[0], 0.0 - KC[1], 0.0 - KC[2], 0.0 - KC[3], 1.0 - KC[4], 0.0 - KC[5], 0.0 - KC[6], 0.0 - KC[7], 1.0 - KC[8])
    B = mm_t(mm(IKC, Pm), IKC)
    KK = mm_t(K, K)
    Pn = (
        B[0] + r * KK[0], B[1] + r * KK[1], B[2] + r * KK[2],
        B[3] + r * KK[3], B[4] + r * KK[4], B[5] + r * KK[5],
        B[6] + r * KK[6], B[7] + r * KK[7], B[8] + r * KK[8],
    )  # fmt: skip
    return n0, n1, n2, Pn


@jit_kernel
def ekf_point(x, P, u0, u1, u2, has_y, y0, y1, y2, dt, q, r, d):
    """:func:`ekf_step` in place on ``x`` (3,) and ``P`` (3, 3)."""
    Pt = (P[0, 0], P[0, 1], P[0, 2], P[1, 0], P[1, 1], P[1, 2], P[2, 0], P[2, 1], P[2, 2])
    x[0], x[1], x[2], Pn = ekf_step(x[0], x[1], x[2], Pt, u0, u1, u2, has_y, y0, y1, y2, dt, q, r, d)
    for k in range(9):
        P[k // 3, k % 3] = Pn[k]
