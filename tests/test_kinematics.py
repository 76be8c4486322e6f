"""Spec of cc_rl.reference.kinematics against closed forms, finite differences and the paper's eqs. 9-11."""

from __future__ import annotations

import numpy as np
import pytest

from cc_rl.reference import kinematics as kin

D = kin.TENDON_DISTANCE_M
XIS = (1.0, 2.0 / 3.0, 1.0 / 3.0)


def random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.085, 0.115, size=(n, 3))


def fd_jac(q: np.ndarray, xi: float, h: float = 1e-7) -> np.ndarray:
    cols = [(kin.position(q + h * e, xi, D) - kin.position(q - h * e, xi, D)) / (2 * h) for e in np.eye(3)]
    return np.stack(cols, axis=-1)


def paper_jacobian(q: np.ndarray, xi: float) -> np.ndarray:
    """Literal Jk(kappa, phi, xi s) diag(1, 1, xi) Jq(q) from docs/model.md §1 (second implementation)."""
    l1, l2, l3 = q
    lp = l1 + l2 + l3
    ls = np.sqrt(l1**2 + l2**2 + l3**2 - l1 * l2 - l1 * l3 - l2 * l3)
    s = lp / 3
    kappa = 2 * ls / (D * lp)
    phi = np.arctan2(np.sqrt(3) * (l2 + l3 - 2 * l1), 3 * (l2 - l3))
    ks = kappa * xi * s
    A = (ks * np.sin(ks) + np.cos(ks) - 1) / kappa**2
    Jk = np.array(
        [
            [np.cos(phi) * A, -np.sin(phi) * (1 - np.cos(ks)) / kappa, np.cos(phi) * np.sin(ks)],
            [np.sin(phi) * A, np.cos(phi) * (1 - np.cos(ks)) / kappa, np.sin(phi) * np.sin(ks)],
            [(ks * np.cos(ks) - np.sin(ks)) / kappa**2, 0.0, np.cos(ks)],
        ]
    )
    dk = (
        3
        / (D * lp**2 * ls)
        * np.array([l1 * l2 + l1 * l3 - l2**2 - l3**2, l2 * l1 + l2 * l3 - l1**2 - l3**2, l3 * l1 + l3 * l2 - l1**2 - l2**2])
    )
    dphi = np.sqrt(3) / (2 * ls**2) * np.array([l3 - l2, l1 - l3, l2 - l1])
    Jq = np.vstack([dk, dphi, np.full(3, 1 / 3)])
    return Jk @ np.diag([1.0, 1.0, xi]) @ Jq


def test_straight_arm_closed_form() -> None:
    q = np.full(3, 0.1)
    for xi in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(kin.position(q, xi, D), [0, 0, xi * 0.1], atol=1e-15)
        T = kin.transform(q, xi, D)
        np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)
    k, phi, s = kin.tendons_to_config(q, D)
    assert k == 0.0 and phi == 0.0 and s == pytest.approx(0.1)


def test_quarter_circle_closed_form() -> None:
    s = 0.1
    kappa = np.pi / 2 / s
    for phi in np.linspace(-3, 3, 7):
        q = kin.config_to_tendons(kappa, phi, s, D)
        p = kin.position(q, 1.0, D)
        np.testing.assert_allclose(p, [np.cos(phi) / kappa, np.sin(phi) / kappa, 1 / kappa], rtol=1e-12, atol=1e-15)
        # Tip tangent is horizontal, pointing along the bending direction.
        np.testing.assert_allclose(kin.transform(q, 1.0, D)[:3, 2], [np.cos(phi), np.sin(phi), 0], atol=1e-12)


def test_round_trip_tendons_config() -> None:
    rng = np.random.default_rng(0)
    q = random_q(rng, 500)
    k, phi, s = kin.tendons_to_config(q, D)
    np.testing.assert_allclose(kin.config_to_tendons(k, phi, s, D), q, rtol=1e-12)
    k2 = rng.uniform(0, 20, 100)
    phi2 = rng.uniform(-np.pi + 1e-6, np.pi, 100)
    s2 = rng.uniform(0.08, 0.12, 100)
    kk, pp, ss = kin.tendons_to_config(kin.config_to_tendons(k2, phi2, s2, D), D)
    np.testing.assert_allclose(np.c_[kk, np.cos(pp), np.sin(pp), ss], np.c_[k2, np.cos(phi2), np.sin(phi2), s2], atol=1e-9)


@pytest.mark.parametrize("xi", XIS)
def test_jacobian_matches_finite_differences(xi: float) -> None:
    rng = np.random.default_rng(1)
    q = random_q(rng, 200)
    J = kin.jacobian(q, xi, D)
    Jfd = np.stack([fd_jac(qi, xi) for qi in q])
    err = np.linalg.norm(J - Jfd, axis=(-2, -1)) / np.linalg.norm(Jfd, axis=(-2, -1))
    assert err.max() < 1e-6


@pytest.mark.parametrize("xi", XIS)
def test_jacobian_equals_paper_product_on_bent_arms(xi: float) -> None:
    rng = np.random.default_rng(2)
    for q in random_q(rng, 100):
        np.testing.assert_allclose(kin.jacobian(q, xi, D), paper_jacobian(q, xi), rtol=1e-8, atol=1e-10)


def test_rotation_orthonormal_and_z_is_tangent() -> None:
    rng = np.random.default_rng(3)
    q = random_q(rng, 50)
    for xi in (0.2, 0.7, 1.0):
        T = kin.transform(q, xi, D)
        R = T[..., :3, :3]
        np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
        np.testing.assert_allclose(T[..., :3, 3], kin.position(q, xi, D), atol=1e-15)
        np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], T.shape[:-2] + (4,)))
        h = 1e-6
        tan = (kin.position(q, xi + h if xi < 1 else xi, D) - kin.position(q, xi - h, D)) / (2 * h if xi < 1 else h)
        tan /= np.linalg.norm(tan, axis=-1, keepdims=True)
        np.testing.assert_allclose(R[..., :, 2], tan, atol=1e-5)


def test_batch_shapes_and_broadcasting() -> None:
    rng = np.random.default_rng(4)
    q = random_q(rng, 5)
    xi = np.array([0.0, 0.25, 0.5, 1.0])
    P = kin.position(q[:, None, :], xi, D)
    assert P.shape == (5, 4, 3)
    assert kin.jacobian(q[:, None, :], xi, D).shape == (5, 4, 3, 3)
    assert kin.transform(q[:, None, :], xi, D).shape == (5, 4, 4, 4)
    for i in range(5):
        for j in range(4):
            np.testing.assert_allclose(P[i, j], kin.position(q[i], xi[j], D), rtol=1e-14, atol=1e-17)
    assert kin.position(q[0], 1.0, D).shape == (3,)
    assert kin.tendons_to_config(q, D)[0].shape == (5,)


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4])
def test_near_straight_is_finite_and_continuous(eps: float) -> None:
    rng = np.random.default_rng(5)
    q0 = np.full(3, 0.1)
    for direction in rng.normal(size=(10, 3)):
        q = q0 + eps * direction
        for f in (kin.position, kin.jacobian, kin.transform):
            assert np.all(np.isfinite(f(q, 1.0, D)))
        # Continuity: values move linearly with the perturbation (J is the true derivative).
        dp = kin.position(q, 1.0, D) - kin.position(q0, 1.0, D)
        np.testing.assert_allclose(dp, kin.jacobian(q0, 1.0, D) @ (q - q0), atol=max(1e-15, 2000 * eps**2))  # 2nd-order term of p_z
        np.testing.assert_allclose(kin.jacobian(q, 1.0, D), kin.jacobian(q0, 1.0, D), atol=max(1e-13, 200 * eps))
    # Straddling the series / closed-form switch at w = 1e-2 is seamless.
    k_sw = np.sqrt(1e-2) / 0.1
    a = kin.config_to_tendons(k_sw * (1 - 1e-9), 0.3, 0.1, D)
    b = kin.config_to_tendons(k_sw * (1 + 1e-9), 0.3, 0.1, D)
    np.testing.assert_allclose(kin.jacobian(a, 1.0, D), kin.jacobian(b, 1.0, D), atol=1e-8)
    np.testing.assert_allclose(kin.position(a, 1.0, D), kin.position(b, 1.0, D), atol=1e-11)


def test_bad_input_errors() -> None:
    q = np.full(3, 0.1)
    for f in (kin.position, kin.jacobian, kin.transform):
        with pytest.raises(ValueError, match="q"):
            f(np.ones(4), 1.0, D)
        with pytest.raises(ValueError, match="non-finite"):
            f(np.array([0.1, np.nan, 0.1]), 1.0, D)
        with pytest.raises(ValueError, match="positive"):
            f(np.array([0.1, 0.0, 0.1]), 1.0, D)
        with pytest.raises(ValueError, match="d "):
            f(q, 1.0, 0.0)
        with pytest.raises(ValueError, match="xi"):
            f(q, 1.5, D)
        with pytest.raises(ValueError, match="xi"):
            f(q, -0.1, D)
    with pytest.raises(ValueError, match="s "):
        kin.config_to_tendons(1.0, 0.0, -0.1, D)
    with pytest.raises(ValueError, match="kappa"):
        kin.config_to_tendons(1.0 / D, np.pi / 2, 0.1, D)
