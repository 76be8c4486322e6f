"""The EKF of a multi-segment arm: 3S tendon lengths from position trackers at segment ends
(docs/model.md §7; the one-segment filter is :mod:`cc_rl.reference.estimation`).

* State ``x`` = the tendon lengths ``q`` of all segments, shape ``(S, 3)`` (m), flattened to ``3 S``
  in the covariance; input ``u`` of the same shape (m/s): ``x+ = x + dt u`` (``A = I``).
* Trackers sit at the ends (``xi = 1``) of the segments listed in ``trackers`` (the arm's tip is
  segment ``S - 1``'s end); each has its own noise variance (m²) and may miss a reading (``None``).
  The measurement stacks the tracked ends' positions (:func:`cc_rl.multi_segment.kinematics.position`), its
  Jacobian their rows of :func:`cc_rl.multi_segment.kinematics.jacobian`.
* ``P0 = p0 I``, ``Q = q I`` from :class:`cc_rl.config.EKFConfig`; a tracker's ``R = r_j I``.

The update is filterpy's (the Joseph form of the covariance), written in numpy for any number of
trackers; tests hold it equal to :class:`filterpy.kalman.ExtendedKalmanFilter` on two segments.

Observability (the paper's Proposition 1, for S segments). With ``A = I`` the observability matrix
``[H; H A; H A²]`` has the rank of the stacked measurement Jacobian ``H`` (``3 m x 3 S`` for ``m``
trackers), :func:`observability_rank`. With a tracker at every segment end it is ``3 S`` wherever
the Jacobian is regular. With fewer trackers than segments it is at most ``3 m < 3 S`` at *every*
configuration: in the linearised sense no configuration is observable, and the estimate of the
untracked segments rests on the curvature of the measurement (a nonlinear effect) and on the
prior; tests/test_multi_segment.py measures what the EKF's consistency (NEES) says about it.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from cc_rl.config import ArmConfig, EKFConfig
from cc_rl.multi_segment import kinematics as ms

_DEFAULT_ARM = ArmConfig()


def _trackers(trackers: Optional[Sequence[int]], n_segments: int) -> tuple[int, ...]:
    if trackers is None:
        return tuple(range(n_segments))
    out = tuple(trackers)
    bad = [t for t in out if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < n_segments]
    if not out or bad or len(set(out)) != len(out):
        raise ValueError(
            f"trackers must be distinct segment indices in [0, {n_segments - 1}] (a tracker at each one's end), got {list(out)}"
        )
    return tuple(int(t) for t in out)


def measurement(q: np.ndarray, trackers: Sequence[int], d: ms.Distances = _DEFAULT_ARM.tendon_distance_m) -> np.ndarray:
    """The tracked segment ends' positions, stacked: shape ``(3 m,)`` (m) for ``q`` of shape (S, 3)."""
    return np.concatenate([ms.position(q, j, 1.0, d) for j in trackers])


def measurement_jacobian(q: np.ndarray, trackers: Sequence[int], d: ms.Distances = _DEFAULT_ARM.tendon_distance_m) -> np.ndarray:
    """``d measurement / d q``, shape ``(3 m, 3 S)``."""
    return np.concatenate([ms.jacobian(q, j, 1.0, d) for j in trackers], axis=0)


def observability_rank(
    q: np.ndarray,
    trackers: Optional[Sequence[int]] = None,
    d: ms.Distances = _DEFAULT_ARM.tendon_distance_m,
    tol: Optional[float] = None,
) -> int:
    """Numerical rank of the observability matrix ``[H; H A; H A²]`` (``A = I``) at ``q`` (S, 3), with
    trackers at the ends of the segments ``trackers`` (default: all)."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2:
        raise ValueError(f"q must have shape (S, 3), got shape {q.shape}")
    H = measurement_jacobian(q, _trackers(trackers, q.shape[0]), d)
    return int(np.linalg.matrix_rank(np.vstack([H, H, H]), tol=tol))


class MultiSegmentEKF:
    """EKF on the tendon lengths of ``S`` segments, ``x`` of shape (S, 3) (m).

    ``predict(u)`` applies ``x+ = x + dt u``, ``P+ = P + Q``; ``update(readings)`` fuses one reading
    per tracker (in the order of ``trackers``; shape (3,) in m, or ``None`` when it is missing).
    ``tracker_r_m2``: each tracker's noise variance (m²; default ``ekf.r_m2`` for all).
    ``bounds``: ``(low, high)`` tendon lengths (m; numbers, or arrays of shape (S, 3), one end stop per
    tendon) the estimate is projected onto after each update, or None (the plain EKF). The env passes
    the tendon limits: the true lengths lie in that box, so the
    projection never moves the estimate away from them, and it keeps the first updates from
    ``P0 = 1 m²`` (which solve the linearised measurement almost exactly) from overshooting to lengths
    at which the arm has no shape (zero or negative).
    ``compiled``: the update in one compiled call (:func:`cc_rl._nb.chain.chain_ekf_update`; what the
    multi-segment envs filter with), instead of :func:`measurement`, :func:`measurement_jacobian` and
    numpy's products and inverse. With a tracker on every segment end the two agree to about 1e-15
    (tested); with fewer trackers than segments the unobserved directions follow rounding, and the two
    estimates drift apart over an episode (about 1e-6 m over 400 steps with the tip's alone on two
    segments), equally valid.
    ``P0``: the initial covariance (3 S, 3 S) (m²; default ``ekf.p0_m2 I``), e.g. to continue a filter
    from a saved state.
    """

    def __init__(
        self,
        x0: np.ndarray,
        trackers: Optional[Sequence[int]] = None,
        ekf: EKFConfig = EKFConfig(),
        dt_s: float = _DEFAULT_ARM.dt_s,
        tendon_distance_m: ms.Distances = _DEFAULT_ARM.tendon_distance_m,
        tracker_r_m2: Optional[Sequence[float]] = None,
        bounds: Optional[tuple[Any, Any]] = None,
        compiled: bool = False,
        P0: Optional[np.ndarray] = None,
    ) -> None:
        x0 = np.array(x0, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != 3:
            raise ValueError(f"x0 must have shape (S, 3) (three tendon lengths per segment, m), got shape {x0.shape}")
        ms.check_arm(x0, tendon_distance_m)
        if not isinstance(ekf, EKFConfig):
            raise ValueError(f"ekf must be an EKFConfig, got {type(ekf).__name__}")
        dt_s = float(dt_s)
        if not np.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s (time step, s) must be finite and > 0, got {dt_s}")
        self.n_segments = S = x0.shape[0]
        self.trackers = _trackers(trackers, S)
        r = np.full(len(self.trackers), ekf.r_m2) if tracker_r_m2 is None else np.asarray(tracker_r_m2, dtype=np.float64)
        if r.shape != (len(self.trackers),) or not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            raise ValueError(f"tracker_r_m2 must hold one finite variance > 0 (m²) per tracker ({len(self.trackers)}), got {r.tolist()}")
        self.tracker_r_m2 = r
        self.bounds: Optional[tuple[np.ndarray, np.ndarray]] = None
        if bounds is not None:
            try:
                lo, hi = (np.broadcast_to(np.asarray(b, dtype=np.float64), (S, 3)).reshape(3 * S) for b in bounds)
            except (TypeError, ValueError):
                lo = hi = np.full(3 * S, np.nan)
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(0.0 < lo) and np.all(lo < hi)):
                raise ValueError(
                    f"bounds must be (low, high) tendon lengths with 0 < low < high (m), numbers or of shape ({S}, 3), got {bounds!r}"
                )
            self.bounds = (lo, hi)
        self._compiled = bool(compiled)
        self._tracker_seg = np.asarray(self.trackers, dtype=np.int64)
        self.dt_s, self.tendon_distance_m, self.config = dt_s, tendon_distance_m, ekf
        # what the compiled update reads besides the readings: the tendon distances and the box
        lo, hi = self.bounds if self.bounds is not None else (np.full(3 * S, -np.inf), np.full(3 * S, np.inf))
        self._box = (ms.tendon_distances(tendon_distance_m, S), lo, hi)
        self._x = x0.reshape(3 * S)
        self._P = ekf.p0_m2 * np.eye(3 * S)
        if P0 is not None:
            P = np.array(P0, dtype=np.float64)
            if P.shape != (3 * S, 3 * S) or not np.all(np.isfinite(P)) or not np.array_equal(P, P.T):
                raise ValueError(f"P0 must be a finite symmetric covariance of shape ({3 * S}, {3 * S}) (m²), got shape {P.shape}")
            self._P = P

    def predict(self, u: np.ndarray) -> None:
        """Time update with tendon speeds ``u`` (m/s), shape (S, 3)."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.n_segments, 3) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be finite tendon speeds of shape ({self.n_segments}, 3) (m/s), got shape {u.shape}")
        self._x = self._x + self.dt_s * u.reshape(-1)
        self._P = self._P + self.config.q_m2 * np.eye(3 * self.n_segments)

    def update(self, readings: Sequence[Optional[np.ndarray]]) -> None:
        """Measurement update with one reading per tracker (m, shape (3,)), ``None`` where missing;
        all missing leaves the prediction as the estimate."""
        if len(readings) != len(self.trackers):
            raise ValueError(f"readings must hold one entry per tracker ({len(self.trackers)}), got {len(readings)}")
        seen = [k for k, y in enumerate(readings) if y is not None]
        if not seen:
            return
        ys = [np.asarray(readings[k], dtype=np.float64) for k in seen]
        if any(y.shape != (3,) or not np.all(np.isfinite(y)) for y in ys):
            raise ValueError("each reading must be a finite position of shape (3,) (m) or None")
        if self._compiled:
            from cc_rl._nb.chain import chain_ekf_update

            y = np.zeros((len(self.trackers), 3))
            y[seen] = ys
            mask = np.zeros(len(self.trackers), dtype=bool)
            mask[seen] = True
            chain_ekf_update(self._x, self._P, y, mask, self._tracker_seg, self.tracker_r_m2, *self._box)
            return
        tracked = [self.trackers[k] for k in seen]
        q = self._x.reshape(self.n_segments, 3)
        h, H = measurement(q, tracked, self.tendon_distance_m), measurement_jacobian(q, tracked, self.tendon_distance_m)
        R = np.diag(np.repeat(self.tracker_r_m2[seen], 3))
        P = self._P
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        self._x = self._x + K @ (np.concatenate(ys) - h)
        I_KH = np.eye(len(self._x)) - K @ H
        self._P = I_KH @ P @ I_KH.T + K @ R @ K.T
        if self.bounds is not None:
            self._x = np.clip(self._x, self.bounds[0], self.bounds[1])

    @property
    def x(self) -> np.ndarray:
        """Estimated tendon lengths (m), shape (S, 3) (a copy)."""
        return self._x.reshape(self.n_segments, 3).copy()

    @property
    def P(self) -> np.ndarray:
        """Estimate covariance (m²), shape (3 S, 3 S) (a copy)."""
        return self._P.copy()


__all__ = ["MultiSegmentEKF", "measurement", "measurement_jacobian", "observability_rank"]
