"""Compiled 3x3 linear algebra on row-major 9-tuples (kept in registers by callers).

Products sum each entry left to right, ``(a0 b0 + a1 b1) + a2 b2``, as the loops they replaced: local
scalars stay in registers (array scratch made every store a possible alias).
"""

from __future__ import annotations

from cc_rl._nb.jit import jit_kernel


@jit_kernel
def mm(A, B):
    """A @ B."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@jit_kernel
def transpose(A):
    """A^T."""
    return A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8]


@jit_kernel
def mm_t(A, B):
    """A @ B^T (the same sums as mm: entry (r, c) = (A[r,0] B[c,0] + A[r,1] B[c,1]) + A[r,2] B[c,2])."""
    return mm(A, transpose(B))


@jit_kernel
def inv3_tuple(A):
    """``A^-1`` of a row-major 9-tuple by the adjugate (closed form; used for the EKF's innovation
    covariance ``S = C P C^T + r I``, symmetric positive definite with eigenvalues >= r > 0)."""
    a, b, c, d, e, f, g, h, k = A
    c00 = e * k - f * h
    c01 = f * g - d * k
    c02 = d * h - e * g
    idet = 1.0 / (a * c00 + b * c01 + c * c02)
    return (
        c00 * idet,
        (c * h - b * k) * idet,
        (b * f - c * e) * idet,
        c01 * idet,
        (a * k - c * g) * idet,
        (c * d - a * f) * idet,
        c02 * idet,
        (b * g - a * h) * idet,
        (a * e - b * d) * idet,
    )


@jit_kernel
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


@jit_kernel
def dls_apply(J, lam2, vx, vy, vz):
    """Damped least squares ``J^T (J J^T + lam2 I)^-1 v`` for ``J`` a row-major 9-tuple; 3 floats."""
    M = mm_t(J, J)
    M = (M[0] + lam2, M[1], M[2], M[3], M[4] + lam2, M[5], M[6], M[7], M[8] + lam2)
    y0, y1, y2 = solve3(M, vx, vy, vz)
    return J[0] * y0 + J[3] * y1 + J[6] * y2, J[1] * y0 + J[4] * y1 + J[7] * y2, J[2] * y0 + J[5] * y1 + J[8] * y2
