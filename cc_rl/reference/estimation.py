"""The paper's Extended Kalman Filter on tendon lengths (eq. 13) and its observability (eqs. 7-12).

Model (docs/model.md §2-4)
---------------------
* State ``x = q`` (tendon lengths, m), input ``u`` (tendon speeds, m/s): ``x+ = x + dt u`` (A = I).
* Measurement: the tip position ``h(x) = kinematics.position(x, 1)`` (m), Jacobian
  ``H = kinematics.jacobian(x, 1)``.
* Table I: ``P0 = p0 I``, ``Q = q I``, ``R = r I`` (:class:`cc_rl.config.EKFConfig`).

:class:`PaperEKF` wraps :class:`filterpy.kalman.ExtendedKalmanFilter`. filterpy's covariance update
is the Joseph form ``(I - K H) P (I - K H)^T + K R K^T``; for the optimal gain used here it equals the
paper's ``(I - K H) P`` exactly in real arithmetic and stays symmetric positive definite in floating
point (tests compare one step against a plain-numpy eq. 13 to 1e-12).

Observability: the straight arm is NOT singular in tendon space
---------------------------------------------------------------
Proposition 1 of the paper says ``O = [C; CA; CA²]`` (rank = rank J) loses rank at the straight
configuration ``l1 = l2 = l3``. That is true only of the configuration-space factor
``Jk = dp/d(kappa, phi, s)`` (eq. 10): at ``kappa = 0`` its ``dp/dphi`` column vanishes (rank 2),
while ``Jq = dk/dq`` (eq. 11) is unbounded there (``dphi/dq ~ 1/ls``). The product — the true
``dp/dq`` — has a finite limit of rank 3, because ``p`` is analytic in ``q`` at the straight arm (see
:mod:`cc_rl.reference.kinematics`: ``p`` is a smooth function of the bending vector ``(kappa cos phi,
kappa sin phi)``, which is linear in ``q`` up to ``1/l+``). So the linearised tendon-space system is
observable at every state, including the straight one. :func:`config_jacobian` exposes ``Jk`` so that
tests and docs can show both facts side by side; tests confirm rank(dp/dq) = 3 at straight by finite
differences independent of the analytic Jacobian.
"""

from __future__ import annotations

from typing import Optional, Union

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from cc_rl.config import ArmConfig, EKFConfig
from cc_rl.reference import kinematics

ArrayLike = Union[float, np.ndarray]

_DEFAULT_ARM = ArmConfig()
# Below this |kappa * s| the closed forms of Jk lose digits to cancellation; use Taylor series.
_JK_SERIES_TH = 1e-3


def _vec3(a: object, name: str) -> np.ndarray:
    """``a`` as a finite float64 array of shape (3,), else ValueError naming ``name``."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape not in ((3,), (3, 1)):
        raise ValueError(f"{name} must have shape (3,), got shape {arr.shape}")
    arr = arr.reshape(3)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


class PaperEKF:
    """Extended Kalman Filter of paper eq. 13 on tendon lengths ``x = q`` (m), shape (3,).

    ``predict(u)`` applies ``x+ = x + dt u``, ``P+ = P + Q``; ``update(y)`` fuses one tip reading
    ``y`` (m, shape (3,)); ``update(None)`` (missing reading) leaves the prediction as the estimate.
    """

    def __init__(
        self,
        x0: ArrayLike,
        ekf: EKFConfig = EKFConfig(),
        dt_s: float = _DEFAULT_ARM.dt_s,
        tendon_distance_m: float = _DEFAULT_ARM.tendon_distance_m,
    ) -> None:
        x0 = _vec3(x0, "x0")
        if np.any(x0 <= 0.0):
            raise ValueError(f"x0 must hold positive tendon lengths (m), got {x0}")
        if not isinstance(ekf, EKFConfig):
            raise ValueError(f"ekf must be an EKFConfig, got {type(ekf).__name__}")
        dt_s = float(dt_s)
        if not np.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s (time step, s) must be finite and > 0, got {dt_s}")
        d = float(tendon_distance_m)
        if not np.isfinite(d) or d <= 0.0:
            raise ValueError(f"tendon_distance_m must be finite and > 0, got {d}")
        self.dt_s = dt_s
        self.tendon_distance_m = d
        self.config = ekf
        f = ExtendedKalmanFilter(dim_x=3, dim_z=3, dim_u=3)
        f.x = x0.reshape(3, 1).copy()
        f.F = np.eye(3)  # A = I
        f.B = dt_s * np.eye(3)  # x+ = x + dt u
        f.P = ekf.p0_m2 * np.eye(3)
        f.Q = ekf.q_m2 * np.eye(3)
        f.R = ekf.r_m2 * np.eye(3)
        self._f = f

    # filterpy hands the state as a (3, 1) column; kinematics wants (3,).
    def _h(self, x: np.ndarray) -> np.ndarray:
        return kinematics.position(x.reshape(3), 1.0, self.tendon_distance_m).reshape(3, 1)

    def _H(self, x: np.ndarray) -> np.ndarray:
        return kinematics.jacobian(x.reshape(3), 1.0, self.tendon_distance_m)

    def predict(self, u: ArrayLike) -> None:
        """Time update with tendon speeds ``u`` (m/s), shape (3,)."""
        u = _vec3(u, "u")
        self._f.predict(u=u.reshape(3, 1))

    def update(self, y: Optional[ArrayLike]) -> None:
        """Measurement update with tip reading ``y`` (m), shape (3,); ``None`` = missing, no update."""
        if y is None:
            return
        y = _vec3(y, "y")
        self._f.update(y.reshape(3, 1), self._H, self._h)

    @property
    def x(self) -> np.ndarray:
        """Estimated tendon lengths (m), shape (3,) (a copy)."""
        return self._f.x.reshape(3).copy()

    @property
    def P(self) -> np.ndarray:
        """Estimate covariance (m²), shape (3, 3) (a copy)."""
        return np.array(self._f.P, dtype=np.float64)


def observability_matrix(q: ArrayLike, d: float = kinematics.TENDON_DISTANCE_M) -> np.ndarray:
    """Observability matrix ``O = [C; C A; C A²]`` (eq. 12), shape (9, 3), with ``A = I``, ``C = J(q, 1)``."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (3,):
        raise ValueError(f"q must have shape (3,), got shape {q.shape}")
    C = kinematics.jacobian(q, 1.0, d)
    A = np.eye(3)
    return np.vstack([C, C @ A, C @ A @ A])


def observability_rank(q: ArrayLike, d: float = kinematics.TENDON_DISTANCE_M, tol: Optional[float] = None) -> int:
    """Numerical rank of :func:`observability_matrix` (``numpy.linalg.matrix_rank`` with ``tol``)."""
    if tol is not None and (not np.isfinite(tol) or tol < 0.0):
        raise ValueError(f"tol must be None or a finite number >= 0, got {tol}")
    return int(np.linalg.matrix_rank(observability_matrix(q, d), tol=tol))


def config_jacobian(kappa: ArrayLike, phi: ArrayLike, s: ArrayLike) -> np.ndarray:
    """The paper's ``Jk = dp/d(kappa, phi, s)`` (eq. 10), shape ``(..., 3, 3)``.

    Columns: ``d/dkappa`` (m²), ``d/dphi`` (m), ``d/ds`` (-); ``s`` is the arc length to the point.
    Near ``kappa = 0`` the ``1/kappa²`` closed forms are replaced by their Taylor series in
    ``th = kappa s`` (exact limit at 0: columns ``[s²/2 cos phi, s²/2 sin phi, 0]``, ``0``, ``e_z``).
    """
    kappa, phi, s = (np.asarray(a, dtype=np.float64) for a in (kappa, phi, s))
    for name, a in (("kappa", kappa), ("phi", phi), ("s", s)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    if np.any(s <= 0.0):
        raise ValueError("s (arc length, m) must be > 0")
    kappa, phi, s = np.broadcast_arrays(kappa, phi, s)
    th = kappa * s
    small = np.abs(th) < _JK_SERIES_TH
    k_safe = np.where(small, 1.0, kappa)
    sin_t, cos_t = np.sin(th), np.cos(th)
    c, sn = np.cos(phi), np.sin(phi)
    # A = (th sin th + cos th - 1)/kappa² = s² (1/2 - th²/8 + th⁴/144 ...)
    A = np.where(small, s**2 * (0.5 - th**2 / 8.0 + th**4 / 144.0), (th * sin_t + cos_t - 1.0) / k_safe**2)
    # (th cos th - sin th)/kappa² = s² (-th/3 + th³/30 ...)
    Bz = np.where(small, s**2 * (-th / 3.0 + th**3 / 30.0), (th * cos_t - sin_t) / k_safe**2)
    # (1 - cos th)/kappa = s (th/2 - th³/24 ...)
    Cphi = np.where(small, s * (th / 2.0 - th**3 / 24.0), (1.0 - cos_t) / k_safe)
    Jk = np.empty(kappa.shape + (3, 3))
    Jk[..., 0, 0], Jk[..., 1, 0], Jk[..., 2, 0] = c * A, sn * A, Bz
    Jk[..., 0, 1], Jk[..., 1, 1], Jk[..., 2, 1] = -sn * Cphi, c * Cphi, 0.0
    Jk[..., 0, 2], Jk[..., 1, 2], Jk[..., 2, 2] = c * sin_t, sn * sin_t, cos_t
    return Jk
