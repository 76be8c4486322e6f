"""Constant-curvature kinematics of a single tendon-driven segment (docs/model.md §1; paper eqs. 1, 9-11).

Spaces and units
----------------
* Actuator space: tendon lengths ``q = (l1, l2, l3)`` in metres, shape ``(..., 3)``.
* Configuration space: curvature ``kappa`` (1/m), bending-plane angle ``phi`` (rad), arc length ``s`` (m).
* ``xi`` in [0, 1] names a point on the backbone (0 base, 1 tip); it lies at arc length ``xi * s``.
* Tendon ``i`` sits at distance ``d`` (m, default 0.0134) from the backbone at angle
  ``sigma_i`` = 90°, 210°, 330°, so ``l_i = s (1 - kappa d cos(phi - sigma_i))``.

Numerics near the straight arm
------------------------------
The paper writes the Jacobian as ``Jk(kappa, phi, s) · Jq(q)``; at ``l1 = l2 = l3`` that product is
0 · inf (``dp/dphi`` vanishes while ``dphi/dq`` is unbounded). The position itself is analytic in ``q``
there, so this module evaluates everything through the *bending vector*

    u = kappa cos(phi) = sqrt(3) (l2 - l3) / (d l+),    v = kappa sin(phi) = (l2 + l3 - 2 l1) / (d l+),

which is linear in ``q`` up to the common factor ``1/l+``, and through the even functions
``g1(w) = (1 - cos th)/th²`` and ``g2(w) = sin(th)/th`` of ``w = th² = (kappa L)²`` (series below
``w < 1e-2``). With ``L = xi s``::

    p = [u L² g1(w),  v L² g1(w),  L g2(w)]

This equals the paper's formula wherever ``kappa > 0``, is finite and exact at ``kappa = 0``, and its
derivative is the true ``dp/dq`` everywhere. A consequence worth knowing: ``dp/dq`` at the tip keeps
rank 3 at the straight configuration, so the singularity of paper eqs. 9-11 (Proposition 1) is a
property of the configuration-space factorisation, not of the tendon-space model (see
:mod:`cc_rl.reference.estimation`). ``phi`` is reported as 0 for a straight arm, where it is undefined.
"""

from __future__ import annotations

from typing import Tuple, Union

import numpy as np

from cc_rl.config import ArmConfig

ArrayLike = Union[float, np.ndarray]

#: Distance between the backbone and each tendon (m), paper Table I: the default of the one knob,
#: :attr:`cc_rl.config.ArmConfig.tendon_distance_m`.
TENDON_DISTANCE_M: float = ArmConfig.tendon_distance_m
#: Angular positions of the three tendons around the backbone (rad).
TENDON_ANGLES_RAD = np.deg2rad(np.array([90.0, 210.0, 330.0]))
_SQRT3 = float(np.sqrt(3.0))
# Below this value of w = (kappa * arc length)^2 the closed forms lose digits to cancellation.
SERIES_W = 1e-2


# --------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------
def _check_q(q: ArrayLike, name: str = "q") -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3) (tendon lengths l1, l2, l3 in m), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    if np.any(q <= 0.0):
        raise ValueError(f"{name} must hold positive tendon lengths (m), got min {q.min():.6g}")
    return q


def _check_d(d: float) -> float:
    d = float(d)
    if not np.isfinite(d) or d <= 0.0:
        raise ValueError(f"d (tendon distance from the backbone, m) must be finite and > 0, got {d}")
    return d


def _check_xi(xi: ArrayLike) -> np.ndarray:
    xi = np.asarray(xi, dtype=np.float64)
    if not np.all(np.isfinite(xi)):
        raise ValueError("xi contains non-finite values (NaN or inf)")
    if np.any(xi < 0.0) or np.any(xi > 1.0):
        raise ValueError(f"xi must lie in [0, 1] (0 base, 1 tip), got range [{xi.min():.6g}, {xi.max():.6g}]")
    return xi


# --------------------------------------------------------------------------------------------------
# The even functions of w = (kappa L)^2 and their derivatives
# --------------------------------------------------------------------------------------------------
def _g(w: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``g1, g2`` and ``dg1/dw, dg2/dw`` for ``g1 = (1 - cos th)/th²``, ``g2 = sin th / th``, ``w = th²``."""
    th = np.sqrt(w)
    small = w < SERIES_W
    # Closed forms, evaluated with a safe angle where the series takes over.
    ts = np.where(small, 1.0, th)
    sin_t, cos_t = np.sin(ts), np.cos(ts)
    g1 = np.where(small, 0.0, 0.5 * np.sinc(ts / (2.0 * np.pi)) ** 2)
    g2 = np.where(small, 0.0, np.sinc(ts / np.pi))
    dg1 = (ts * sin_t - 2.0 * (1.0 - cos_t)) / (2.0 * ts**4)
    dg2 = (ts * cos_t - sin_t) / (2.0 * ts**3)
    # Taylor series: g1 = sum (-w)^n / (2n+2)!, g2 = sum (-w)^n / (2n+1)!
    g1_s = 0.5 - w / 24.0 + w**2 / 720.0 - w**3 / 40320.0
    g2_s = 1.0 - w / 6.0 + w**2 / 120.0 - w**3 / 5040.0
    dg1_s = -1.0 / 24.0 + w / 360.0 - w**2 / 13440.0 + w**3 / 907200.0
    dg2_s = -1.0 / 6.0 + w / 60.0 - w**2 / 1680.0 + w**3 / 90720.0
    return (
        np.where(small, g1_s, g1),
        np.where(small, g2_s, g2),
        np.where(small, dg1_s, dg1),
        np.where(small, dg2_s, dg2),
    )


def _bending(q: np.ndarray, d: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bending vector ``(u, v)`` (1/m) and ``l+`` (m) of tendon lengths ``q``."""
    l1, l2, l3 = q[..., 0], q[..., 1], q[..., 2]
    lp = l1 + l2 + l3
    u = _SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    return u, v, lp


def _duvL_dq(u: np.ndarray, v: np.ndarray, lp: np.ndarray, xi: np.ndarray, d: float) -> np.ndarray:
    """``d(u, v, L)/dq`` (rows u, v, L = xi l+ / 3; columns l1, l2, l3), shape ``(..., 3, 3)``, for
    ``u, v, lp, xi`` already broadcast to one shape."""
    out = np.empty(u.shape + (3, 3))
    inv = 1.0 / lp
    out[..., 0, :] = (_SQRT3 / d) * inv[..., None] * np.array([0.0, 1.0, -1.0]) - (u * inv)[..., None]
    out[..., 1, :] = (1.0 / d) * inv[..., None] * np.array([-2.0, 1.0, 1.0]) - (v * inv)[..., None]
    out[..., 2, :] = (xi / 3.0)[..., None]
    return out


# --------------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------------
def tendons_to_config(q: ArrayLike, d: float = TENDON_DISTANCE_M) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tendon lengths ``q (..., 3)`` (m) -> ``(kappa (1/m), phi (rad), s (m))``, each of shape ``(...)``.

    ``phi`` is in (-pi, pi] and is 0 for a straight arm (where it is undefined).
    """
    q, d = _check_q(q), _check_d(d)
    u, v, lp = _bending(q, d)
    kappa = np.hypot(u, v)
    phi = np.arctan2(v, u)
    return kappa, phi, lp / 3.0


def config_to_tendons(kappa: ArrayLike, phi: ArrayLike, s: ArrayLike, d: float = TENDON_DISTANCE_M) -> np.ndarray:
    """Configuration ``(kappa (1/m), phi (rad), s (m))`` -> tendon lengths ``(..., 3)`` (m).

    ``l_i = s (1 - kappa d cos(phi - sigma_i))``. Arguments broadcast against each other.
    """
    d = _check_d(d)
    kappa, phi, s = (np.asarray(a, dtype=np.float64) for a in (kappa, phi, s))
    for name, a in (("kappa", kappa), ("phi", phi), ("s", s)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    if np.any(s <= 0.0):
        raise ValueError(f"s (arc length, m) must be > 0, got min {s.min():.6g}")
    cos_term = np.cos(phi[..., None] - TENDON_ANGLES_RAD)
    q = s[..., None] * (1.0 - kappa[..., None] * d * cos_term)
    if np.any(q <= 0.0):
        raise ValueError("configuration gives a non-positive tendon length: |kappa| * d must be < 1")
    return q


def position(q: ArrayLike, xi: ArrayLike = 1.0, d: float = TENDON_DISTANCE_M) -> np.ndarray:
    """Point ``p(q, xi)`` on the backbone (m), shape ``broadcast(q.shape[:-1], xi.shape) + (3,)``.

    To evaluate M points of N arms, pass ``q[:, None, :]`` (N, 1, 3) and ``xi`` of shape (M,).
    """
    q, xi, d = _check_q(q), _check_xi(xi), _check_d(d)
    u, v, lp = _bending(q, d)
    L = xi * lp / 3.0
    g1, g2, _, _ = _g((u * u + v * v) * L * L)
    lat = L * L * g1
    return np.stack(np.broadcast_arrays(u * lat, v * lat, L * g2), axis=-1)


def transform(q: ArrayLike, xi: ArrayLike = 1.0, d: float = TENDON_DISTANCE_M) -> np.ndarray:
    """Pose ``T(q, xi)`` in SE(3) (paper eq. 1), shape ``(..., 4, 4)``.

    Rotation ``R = Rz(phi) Ry(kappa xi s) Rz(-phi)`` of the constant-curvature arc
    (Webster & Jones 2010), written in the bending vector so that it is exact when straight.
    """
    q, xi, d = _check_q(q), _check_xi(xi), _check_d(d)
    u, v, lp = _bending(q, d)
    L = xi * lp / 3.0
    w = (u * u + v * v) * L * L
    g1, g2, _, _ = _g(w)
    u, v, L, g1, g2, w = np.broadcast_arrays(u, v, L, g1, g2, w)
    a = L * L * g1  # (1 - cos th) / kappa^2
    b = L * g2  # sin th / kappa
    T = np.zeros(u.shape + (4, 4))
    T[..., 0, 0] = 1.0 - u * u * a
    T[..., 0, 1] = -u * v * a
    T[..., 0, 2] = u * b
    T[..., 1, 0] = -u * v * a
    T[..., 1, 1] = 1.0 - v * v * a
    T[..., 1, 2] = v * b
    T[..., 2, 0] = -u * b
    T[..., 2, 1] = -v * b
    T[..., 2, 2] = 1.0 - w * g1  # cos th
    T[..., 0, 3] = u * a
    T[..., 1, 3] = v * a
    T[..., 2, 3] = b
    T[..., 3, 3] = 1.0
    return T


def jacobian(q: ArrayLike, xi: ArrayLike = 1.0, d: float = TENDON_DISTANCE_M) -> np.ndarray:
    """Analytic ``J(q, xi) = dp/dq`` (dimensionless, m/m), shape ``(..., 3, 3)``; rows x, y, z.

    Equal to the paper's ``Jk(kappa, phi, xi s) diag(1, 1, xi) Jq(q)`` (eqs. 9-11) wherever the arm
    is bent, and to its finite limit when straight.
    """
    q, xi, d = _check_q(q), _check_xi(xi), _check_d(d)
    u, v, lp = _bending(q, d)
    L = xi * lp / 3.0
    k2 = u * u + v * v
    g1, g2, dg1, dg2 = _g(k2 * L * L)
    u, v, lp, L, k2, g1, g2, dg1, dg2, xi = np.broadcast_arrays(u, v, lp, L, k2, g1, g2, dg1, dg2, xi)
    L2 = L * L
    # dp / d(u, v, L): columns of a (..., 3, 3) matrix.
    dp_duvL = np.empty(u.shape + (3, 3))
    c_uv = 2.0 * L2 * L2 * dg1  # d(L² g1)/du = 2 u L⁴ g1'
    dp_duvL[..., 0, 0] = L2 * g1 + u * u * c_uv
    dp_duvL[..., 1, 0] = u * v * c_uv
    dp_duvL[..., 2, 0] = 2.0 * u * L2 * L * dg2
    dp_duvL[..., 0, 1] = u * v * c_uv
    dp_duvL[..., 1, 1] = L2 * g1 + v * v * c_uv
    dp_duvL[..., 2, 1] = 2.0 * v * L2 * L * dg2
    lat_L = 2.0 * L * g1 + 2.0 * k2 * L2 * L * dg1  # d(L² g1)/dL
    dp_duvL[..., 0, 2] = u * lat_L
    dp_duvL[..., 1, 2] = v * lat_L
    dp_duvL[..., 2, 2] = g2 + 2.0 * k2 * L2 * dg2
    return dp_duvL @ _duvL_dq(u, v, lp, xi, d)


def transform_jacobian(q: ArrayLike, xi: ArrayLike = 1.0, d: float = TENDON_DISTANCE_M) -> np.ndarray:
    """Analytic ``dT(q, xi)/dq`` of :func:`transform`, shape ``(..., 4, 4, 3)``: ``[..., :, :, k]`` is
    the derivative of the pose against tendon length ``l_(k+1)`` (1/m for the rotation, m/m for the
    translation, whose columns are :func:`jacobian`). Finite at the straight arm, as the pose is
    analytic there. A segment of a longer arm needs it: moving its tendons moves and turns every
    segment after it (:mod:`cc_rl.multi_segment.kinematics`)."""
    q, xi, d = _check_q(q), _check_xi(xi), _check_d(d)
    u, v, lp = _bending(q, d)
    L = xi * lp / 3.0
    k2 = u * u + v * v
    w = k2 * L * L
    g1, g2, dg1, dg2 = _g(w)
    u, v, lp, L, k2, w, g1, g2, dg1, dg2, xi = np.broadcast_arrays(u, v, lp, L, k2, w, g1, g2, dg1, dg2, xi)
    L2 = L * L
    a, b = L2 * g1, L * g2  # (1 - cos th) / kappa^2 and sin th / kappa
    # Partials against (u, v, L), stacked on a last axis of 3.
    da = np.stack([2.0 * u * L2 * L2 * dg1, 2.0 * v * L2 * L2 * dg1, 2.0 * L * g1 + 2.0 * k2 * L2 * L * dg1], axis=-1)
    db = np.stack([2.0 * u * L2 * L * dg2, 2.0 * v * L2 * L * dg2, g2 + 2.0 * k2 * L2 * dg2], axis=-1)
    dw = np.stack([2.0 * u * L2, 2.0 * v * L2, 2.0 * k2 * L], axis=-1)
    du = np.zeros(u.shape + (3,))
    du[..., 0] = 1.0
    dv = np.zeros(u.shape + (3,))
    dv[..., 1] = 1.0
    u_, v_, a_, b_ = u[..., None], v[..., None], a[..., None], b[..., None]
    dT = np.zeros(u.shape + (4, 4, 3))
    dT[..., 0, 0, :] = -2.0 * u_ * a_ * du - u_ * u_ * da
    dT[..., 0, 1, :] = -(v_ * du + u_ * dv) * a_ - u_ * v_ * da
    dT[..., 1, 0, :] = dT[..., 0, 1, :]
    dT[..., 0, 2, :] = b_ * du + u_ * db
    dT[..., 1, 1, :] = -2.0 * v_ * a_ * dv - v_ * v_ * da
    dT[..., 1, 2, :] = b_ * dv + v_ * db
    dT[..., 2, 0, :] = -dT[..., 0, 2, :]
    dT[..., 2, 1, :] = -dT[..., 1, 2, :]
    dT[..., 2, 2, :] = -(g1 + w * dg1)[..., None] * dw
    dT[..., 0, 3, :] = a_ * du + u_ * da
    dT[..., 1, 3, :] = a_ * dv + v_ * da
    dT[..., 2, 3, :] = db
    return dT @ _duvL_dq(u, v, lp, xi, d)[..., None, :, :]
