"""Spec of cc_rl.reference.estimation: the paper's EKF (eq. 13) and observability (eqs. 7-12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from cc_rl.config import ArmConfig, EKFConfig
from cc_rl.reference import kinematics as kin
from cc_rl.reference.estimation import PaperEKF, config_jacobian, observability_matrix, observability_rank

ARM = ArmConfig()
D = ARM.tendon_distance_m
STRAIGHT = np.full(3, ARM.rest_length_m)


def random_bent(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, size=(n, 3))


def fd_jacobian(q: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """Central finite-difference dp/dq at the tip, independent of kinematics.jacobian."""
    J = np.empty((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        J[:, i] = (kin.position(q + e, 1.0, D) - kin.position(q - e, 1.0, D)) / (2 * h)
    return J


# ---------------------------------------------------------------------------------------------
# Observability
# ---------------------------------------------------------------------------------------------
def test_observability_matrix_is_stacked_jacobian() -> None:
    q = np.array([0.1, 0.105, 0.095])
    obs = observability_matrix(q, D)
    J = kin.jacobian(q, 1.0, D)
    assert obs.shape == (9, 3)
    np.testing.assert_array_equal(obs, np.vstack([J, J, J]))


def test_observability_full_rank_on_random_bent_arms() -> None:
    rng = np.random.default_rng(1)
    for q in random_bent(rng, 200):
        assert observability_rank(q, D) == 3


def test_straight_arm_is_observable_in_tendon_space() -> None:
    # The paper's Proposition 1 claims rank loss here; the true dp/dq keeps rank 3.
    assert observability_rank(STRAIGHT, D) == 3
    J_fd = fd_jacobian(STRAIGHT)
    sv = np.linalg.svd(J_fd, compute_uv=False)
    assert np.linalg.matrix_rank(np.vstack([J_fd] * 3)) == 3
    assert sv.min() > 0.1  # smallest singular value is 1/sqrt(3) (the common-mode axial direction)
    np.testing.assert_allclose(J_fd, kin.jacobian(STRAIGHT, 1.0, D), rtol=0, atol=1e-6)


def test_config_jacobian_rank_two_when_straight_three_when_bent() -> None:
    s = ARM.rest_length_m
    for phi in np.linspace(-np.pi, np.pi, 7):
        assert np.linalg.matrix_rank(config_jacobian(0.0, phi, s)) == 2
        assert np.linalg.matrix_rank(config_jacobian(5.0, phi, s)) == 3


def test_config_jacobian_matches_finite_differences_and_is_continuous() -> None:
    def p_cfg(k: float, phi: float, s: float) -> np.ndarray:
        q = kin.config_to_tendons(k, phi, s, D)
        return kin.position(q, 1.0, D)

    rng = np.random.default_rng(2)
    for _ in range(20):
        k, phi, s = rng.uniform(1.0, 20.0), rng.uniform(-3, 3), rng.uniform(0.09, 0.11)
        x0 = np.array([k, phi, s])
        Jfd = np.empty((3, 3))
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1e-6
            Jfd[:, i] = (p_cfg(*(x0 + e)) - p_cfg(*(x0 - e))) / 2e-6
        np.testing.assert_allclose(config_jacobian(k, phi, s), Jfd, rtol=1e-6, atol=1e-9)
    # Series/closed-form switch is seamless.
    th = 1e-3 / 0.1
    a = config_jacobian(th * (1 - 1e-9), 0.4, 0.1)
    b = config_jacobian(th * (1 + 1e-9), 0.4, 0.1)
    np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-12)


def test_observability_bad_input() -> None:
    with pytest.raises(ValueError, match="q"):
        observability_matrix(np.ones(4))
    with pytest.raises(ValueError, match="tol"):
        observability_rank(STRAIGHT, D, tol=-1.0)
    with pytest.raises(ValueError, match="s"):
        config_jacobian(1.0, 0.0, -0.1)


# ---------------------------------------------------------------------------------------------
# EKF
# ---------------------------------------------------------------------------------------------
def test_one_step_equals_hand_written_eq13() -> None:
    cfg = EKFConfig()
    x0 = np.array([0.098, 0.103, 0.101])
    u = np.array([0.01, -0.005, 0.002])
    y = np.array([0.004, -0.012, 0.099])
    f = PaperEKF(x0, cfg, dt_s=ARM.dt_s, tendon_distance_m=D)
    f.predict(u)
    f.update(y)
    # eq. 13 in plain numpy
    xm = x0 + ARM.dt_s * u
    Pm = cfg.p0_m2 * np.eye(3) + cfg.q_m2 * np.eye(3)
    C = kin.jacobian(xm, 1.0, D)
    Kg = Pm @ C.T @ np.linalg.inv(C @ Pm @ C.T + cfg.r_m2 * np.eye(3))
    x = xm + Kg @ (y - kin.position(xm, 1.0, D))
    P = (np.eye(3) - Kg @ C) @ Pm
    np.testing.assert_allclose(f.x, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P, P, rtol=0, atol=1e-12)
    assert f.x.shape == (3,) and f.P.shape == (3, 3)


def test_missing_reading_is_predict_only() -> None:
    cfg = EKFConfig()
    x0 = np.array([0.1, 0.1, 0.1])
    u = np.array([0.01, 0.0, -0.01])
    f = PaperEKF(x0, cfg)
    f.predict(u)
    f.update(None)
    np.testing.assert_array_equal(f.x, x0 + ARM.dt_s * u)
    np.testing.assert_allclose(f.P, (cfg.p0_m2 + cfg.q_m2) * np.eye(3), rtol=1e-15)


def test_converges_from_random_initial_estimate_under_zero_input() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, 3)
        f = PaperEKF(rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, 3))
        err0 = np.linalg.norm(f.x - q)
        for _ in range(200):
            f.predict(np.zeros(3))
            f.update(kin.position(q, 1.0, D) + rng.normal(0, 5e-3, 3))
        err = np.linalg.norm(f.x - q)
        assert err < 1e-3, (err0, err)
        # The filter's own 3-sigma bound covers the error.
        assert err**2 < 9 * np.trace(f.P)


def _nees_monte_carlo(cfg: EKFConfig, runs: int, steps: int, seed: int) -> tuple:
    """Run the EKF on a moving arm driven by the same u as the prediction (exact process model).

    Returns (nees, predicted_mean, predicted_var), each (runs, steps). The prediction propagates the
    TRUE error covariance with the filter's own gains and no process noise (Pt+ = (I-KH)Pt(I-KH)^T
    + K R K^T), so E[NEES] = tr(P^-1 Pt) and Var = 2 tr((P^-1 Pt)^2) to first order.
    """
    rng = np.random.default_rng(seed)
    nees = np.empty((runs, steps))
    mean = np.empty((runs, steps))
    var = np.empty((runs, steps))
    sigma0 = 5e-3
    for r in range(runs):
        q = np.full(3, ARM.rest_length_m) + rng.uniform(-0.01, 0.01, 3)
        f = PaperEKF(q + rng.normal(0, sigma0, 3), cfg)
        Pt = sigma0**2 * np.eye(3)
        phase = rng.uniform(0, 2 * np.pi, 3)
        for k in range(steps):
            u = 0.01 * np.sin(2 * np.pi * 0.5 * k * ARM.dt_s + phase)
            q = q + ARM.dt_s * u
            f.predict(u)
            H = kin.jacobian(f.x, 1.0, D)
            f.update(kin.position(q, 1.0, D) + rng.normal(0, np.sqrt(cfg.r_m2), 3))
            Kg = f._f.K
            IKH = np.eye(3) - Kg @ H
            Pt = IKH @ Pt @ IKH.T + cfg.r_m2 * Kg @ Kg.T
            e = f.x - q
            Pinv = np.linalg.inv(f.P)
            M = Pinv @ Pt
            nees[r, k] = e @ Pinv @ e
            mean[r, k] = np.trace(M)
            var[r, k] = 2 * np.trace(M @ M)
    return nees, mean, var


def test_nees_consistent_with_negligible_process_noise() -> None:
    # With Q -> 0 the filter's P is the true error covariance: run-averaged NEES ~ chi2(3 R)/R.
    runs, steps, burn = 50, 200, 50
    nees, _, _ = _nees_monte_carlo(EKFConfig(q_m2=1e-14), runs, steps, seed=4)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    avg = nees[:, burn:].mean(axis=0)
    inside = np.mean((avg > lo) & (avg < hi))
    assert inside > 0.85, inside  # ~95% expected; steps are correlated, so allow some slack
    assert lo < avg.mean() < hi


def test_nees_with_table1_q_matches_linear_theory() -> None:
    # Table I's Q = 1e-10 is process noise the exact true process does not have, so the filter is
    # conservative: E[NEES] = tr(P^-1 Pt) falls from ~2.9 to ~2.4 over 200 steps. Check that
    # the Monte-Carlo NEES tracks this prediction and is not chi2(3)-consistent at the end.
    runs, steps, burn = 50, 200, 50
    nees, mean, var = _nees_monte_carlo(EKFConfig(), runs, steps, seed=5)
    avg, pm = nees[:, burn:].mean(axis=0), mean[:, burn:].mean(axis=0)
    sd = np.sqrt(var[:, burn:].mean(axis=0) / runs)
    assert np.mean(np.abs(avg - pm) < 1.96 * sd) > 0.85
    assert pm[-1] < 2.6 < 2.9 < pm[0]


def test_ekf_bad_input() -> None:
    with pytest.raises(ValueError, match="x0"):
        PaperEKF(np.ones(2))
    with pytest.raises(ValueError, match="x0"):
        PaperEKF(np.array([0.1, np.nan, 0.1]))
    with pytest.raises(ValueError, match="dt_s"):
        PaperEKF(STRAIGHT, dt_s=0.0)
    with pytest.raises(ValueError, match="ekf"):
        PaperEKF(STRAIGHT, ekf={"q_m2": 1.0})  # type: ignore[arg-type]
    f = PaperEKF(STRAIGHT)
    with pytest.raises(ValueError, match="u"):
        f.predict(np.zeros(4))
    with pytest.raises(ValueError, match="y"):
        f.update(np.array([0.0, np.inf, 0.1]))
