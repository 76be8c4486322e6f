"""Spec of cc_rl.reference.planner: the modified potential field (paper eqs. 14-18)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cc_rl.config import ArmConfig, PlannerConfig
from cc_rl.reference import kinematics as kin
from cc_rl.reference.planner import dls_solve, planner_action, repulsive_velocity

ARM = ArmConfig()
FAST_ARM = dataclasses.replace(ARM, max_tendon_speed_m_s=10.0)  # no saturation
D = ARM.tendon_distance_m
Q0 = np.array([0.095, 0.104, 0.101])  # bent arm
FAR = np.array([[1.0, 1.0, 1.0]])


def attractive_only(q: np.ndarray, goal: np.ndarray, pl: PlannerConfig) -> np.ndarray:
    J = kin.jacobian(q, 1.0, D)
    v = -pl.attraction_gain_1_s * (kin.position(q, 1.0, D) - goal)
    return J.T @ np.linalg.solve(J @ J.T + pl.damping**2 * np.eye(3), v)


def test_far_from_obstacles_command_is_purely_attractive() -> None:
    pl = PlannerConfig(repulsion_gain=1.0)
    goal = np.array([0.02, -0.01, 0.09])
    u = planner_action(Q0, goal, FAR, np.array([True]), pl, FAST_ARM)
    np.testing.assert_allclose(u, attractive_only(Q0, goal, pl), rtol=1e-12, atol=0)
    # An absent obstacle is ignored even when it sits right at the tip.
    u_abs = planner_action(Q0, goal, kin.position(Q0, 1.0, D)[None] + 1e-3, np.array([False]), pl, FAST_ARM)
    np.testing.assert_allclose(u_abs, u, rtol=1e-12, atol=0)


def test_attraction_moves_tip_toward_goal() -> None:
    pl = PlannerConfig(damping=0.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, 3)
        goal = kin.position(q, 1.0, D) + rng.normal(0, 0.01, 3)
        u = planner_action(q, goal, FAR, np.array([False]), pl, FAST_ARM)
        v = kin.jacobian(q, 1.0, D) @ u
        direction = goal - kin.position(q, 1.0, D)
        # First order: J u = c (goal - p) exactly when undamped and unsaturated.
        np.testing.assert_allclose(v, pl.attraction_gain_1_s * direction, rtol=1e-9, atol=1e-12)
        # And a small step really reduces the tip error.
        p_next = kin.position(q + 1e-3 * u, 1.0, D)
        assert np.linalg.norm(p_next - goal) < np.linalg.norm(direction)


def test_repulsive_velocity_is_minus_gradient_of_potential() -> None:
    eta, rho0 = 2e-6, 0.065
    p_o = np.array([0.01, 0.0, 0.05])

    def U(p: np.ndarray) -> float:
        rho = np.linalg.norm(p - p_o)
        return 0.5 * eta * (1 / rho - 1 / rho0) ** 2 if rho < rho0 else 0.0

    rng = np.random.default_rng(1)
    for _ in range(20):
        p = p_o + rng.normal(0, 0.02, 3)
        if not 0.005 < np.linalg.norm(p - p_o) < rho0 - 1e-3:
            continue
        h = 1e-7
        grad = np.array([(U(p + h * e) - U(p - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(repulsive_velocity(p, p_o, eta, rho0), -grad, rtol=1e-6)
    assert np.all(repulsive_velocity(p_o + [0, 0, rho0 + 1e-9], p_o, eta, rho0) == 0.0)


def test_dls_is_inverse_when_undamped_and_regularises_singular() -> None:
    J = kin.jacobian(Q0, 1.0, D)
    v = np.array([0.01, -0.02, 0.005])
    np.testing.assert_allclose(dls_solve(J, v, 0.0), np.linalg.solve(J, v), rtol=1e-10)
    Js = np.diag([1.0, 1.0, 0.0])
    out = dls_solve(Js, np.array([1.0, 1.0, 1.0]), 0.1)
    assert np.all(np.isfinite(out)) and out[2] == 0.0


def _final_clearance(q: np.ndarray, p_obs: np.ndarray, pl: PlannerConfig, steps: int) -> float:
    """Backbone-to-obstacle-centre distance after integrating the command (goal = current tip)."""
    goal = kin.position(q, 1.0, D)  # hold position: only repulsion moves the arm
    for _ in range(steps):
        q = q + ARM.dt_s * planner_action(q, goal, p_obs[None], np.array([True]), pl, ARM)
    return float(np.linalg.norm(kin.position(q[None], np.linspace(0.0, 1.0, 41), D) - p_obs, axis=-1).min())


def test_repulsion_increases_clearance_near_obstacle() -> None:
    q = np.array([0.1, 0.1, 0.1]) + np.array([-0.002, 0.001, 0.001])
    p_mid = kin.position(q, 0.6, D)
    p_obs = p_mid + np.array([0.025, 0.0, 0.0])
    d0 = np.linalg.norm(kin.position(q[None], np.linspace(0, 1, 41), D) - p_obs, axis=-1).min()
    strong = PlannerConfig(repulsion_gain=2e-6)
    none = PlannerConfig(repulsion_gain=0.0)
    d_rep = _final_clearance(q, p_obs, strong, 20)
    d_none = _final_clearance(q, p_obs, none, 20)
    np.testing.assert_allclose(d_none, d0, atol=1e-9)  # nothing moves without repulsion
    assert d_rep > d0 + 2e-3, (d0, d_rep)


def test_closest_psp_gets_the_repulsion() -> None:
    pl = PlannerConfig(repulsion_gain=1e-6)
    goal = kin.position(Q0, 1.0, D)
    for xi in pl.psp_xi:
        p = kin.position(Q0, xi, D)
        p_obs = p + np.array([0.0, 0.02, 0.0])
        u = planner_action(Q0, goal, p_obs[None], np.array([True]), pl, FAST_ARM)
        J = kin.jacobian(Q0, xi, D)
        v = repulsive_velocity(p, p_obs, pl.repulsion_gain, pl.influence_distance_m)
        expect = attractive_only(Q0, goal, pl) + J.T @ np.linalg.solve(J @ J.T + pl.damping**2 * np.eye(3), v)
        np.testing.assert_allclose(u, expect, rtol=1e-10, atol=1e-15)
    # Tip-only mode uses the tip even when the obstacle is next to the middle of the body.
    tip_only = dataclasses.replace(pl, whole_body=False)
    p_obs = kin.position(Q0, 1 / 3, D) + np.array([0.0, 0.02, 0.0])
    u = planner_action(Q0, goal, p_obs[None], np.array([True]), tip_only, FAST_ARM)
    p = kin.position(Q0, 1.0, D)
    J = kin.jacobian(Q0, 1.0, D)
    v = repulsive_velocity(p, p_obs, pl.repulsion_gain, pl.influence_distance_m)
    expect = attractive_only(Q0, goal, pl) + J.T @ np.linalg.solve(J @ J.T + pl.damping**2 * np.eye(3), v)
    np.testing.assert_allclose(u, expect, rtol=1e-10, atol=1e-15)


def test_saturation_preserves_direction() -> None:
    pl = PlannerConfig()
    goal = kin.position(Q0, 1.0, D) + np.array([0.05, 0.05, -0.02])
    u_free = planner_action(Q0, goal, FAR, np.array([False]), pl, FAST_ARM)
    u = planner_action(Q0, goal, FAR, np.array([False]), pl, ARM)
    assert np.max(np.abs(u_free)) > ARM.max_tendon_speed_m_s
    np.testing.assert_allclose(np.max(np.abs(u)), ARM.max_tendon_speed_m_s, rtol=1e-12)
    np.testing.assert_allclose(u / np.linalg.norm(u), u_free / np.linalg.norm(u_free), rtol=1e-12)


def test_batch_shapes_match_single_calls() -> None:
    rng = np.random.default_rng(2)
    pl = PlannerConfig(repulsion_gain=1e-6)
    N, K = 6, 2
    q = rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, (N, 3))
    goal = kin.position(q, 1.0, D) + rng.normal(0, 0.01, (N, 3))
    obs = kin.position(q[:, None, :], np.array([0.5, 0.9]), D) + rng.normal(0, 0.02, (N, K, 3))
    present = rng.random((N, K)) < 0.7
    u = planner_action(q, goal, obs, present, pl, ARM)
    assert u.shape == (N, 3)
    for i in range(N):
        np.testing.assert_allclose(u[i], planner_action(q[i], goal[i], obs[i], present[i], pl, ARM), rtol=1e-12, atol=1e-18)
    # 2-D batch and broadcasting of a shared goal.
    u2 = planner_action(q.reshape(2, 3, 3), goal[0], obs.reshape(2, 3, K, 3), present.reshape(2, 3, K), pl, ARM)
    assert u2.shape == (2, 3, 3)


def test_bad_input_errors() -> None:
    pl, goal = PlannerConfig(), np.zeros(3)
    ok_obs, ok_pres = FAR, np.array([True])
    with pytest.raises(ValueError, match="q_hat"):
        planner_action(np.ones(2), goal, ok_obs, ok_pres, pl, ARM)
    with pytest.raises(ValueError, match="q_hat"):
        planner_action(np.array([0.1, -0.1, 0.1]), goal, ok_obs, ok_pres, pl, ARM)
    with pytest.raises(ValueError, match="goal"):
        planner_action(Q0, np.array([np.nan, 0, 0]), ok_obs, ok_pres, pl, ARM)
    with pytest.raises(ValueError, match="obstacle_pos"):
        planner_action(Q0, goal, np.zeros(3), ok_pres, pl, ARM)
    with pytest.raises(ValueError, match="obstacle_present"):
        planner_action(Q0, goal, ok_obs, np.array([1.0]), pl, ARM)
    with pytest.raises(ValueError, match="obstacle_present"):
        planner_action(Q0, goal, ok_obs, np.array([True, False]), pl, ARM)
    with pytest.raises(ValueError, match="planner"):
        planner_action(Q0, goal, ok_obs, ok_pres, {}, ARM)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="damping"):
        dls_solve(np.eye(3), np.ones(3), -1.0)
    with pytest.raises(ValueError, match="rho0"):
        repulsive_velocity(np.zeros(3), np.ones(3), 1.0, 0.0)


@pytest.mark.parametrize("name", ["tuned", "paper", "tip-only"])
def test_the_compiled_field_gives_the_references_float32_actions(name: str) -> None:
    """The policies and the MPC act with the compiled field: every action equals normalized_action's."""
    from cc_rl._nb.planner import compiled_normalized_action
    from cc_rl.config import base_planner_config
    from cc_rl.reference.planner import normalized_action

    planner, arm = base_planner_config(name), ArmConfig()
    rng = np.random.default_rng(0)
    R, K = 200_000, 3
    q = rng.uniform(arm.tendon_min_m, arm.tendon_max_m, (R, 3))
    q[:1000] = arm.rest_length_m  # straight arms, where the bending direction is undefined
    goal = rng.normal(0, 0.05, (R, 3)) + [0, 0, 0.08]
    pos = rng.normal(0, 0.06, (R, K, 3)) + [0, 0, 0.08]
    present = rng.random((R, K)) < 0.7
    want = normalized_action(q, goal, pos, present, planner, arm)
    got = compiled_normalized_action(q, goal, pos, present, planner, arm)  # float64 arrays: straight to the kernel
    assert got.dtype == np.float32 and got.shape == (R, 3)
    np.testing.assert_array_equal(got, want)
    assert np.abs(want).max() == 1.0  # saturated rows are among them
    # inputs the checks convert and broadcast (lists, float32, one goal for every row) act the same
    few = slice(0, 50)
    checked = compiled_normalized_action(q[few].tolist(), goal[0].astype(np.float32), pos[few], present[few].tolist(), planner, arm)
    np.testing.assert_array_equal(
        checked,
        compiled_normalized_action(
            q[few], np.repeat(goal[:1].astype(np.float32).astype(np.float64), 50, 0), pos[few], present[few], planner, arm
        ),
    )


def test_the_compiled_field_refuses_what_the_reference_refuses() -> None:
    from cc_rl._nb.planner import compiled_normalized_action

    P, arm = PlannerConfig(), ArmConfig()
    q, goal, pos, present = np.full((2, 3), 0.1), np.zeros((2, 3)), np.zeros((2, 1, 3)), np.ones((2, 1), dtype=bool)
    for bad, message in [
        (dict(q_hat=np.full((2, 3), np.nan)), "q_hat contains non-finite"),
        (dict(q_hat=np.zeros((2, 3))), "positive tendon lengths"),
        (dict(q_hat=np.full((2, 4), 0.1)), r"q_hat must have shape \(R, 3\)"),
        (dict(goal=np.full((2, 3), np.inf)), "goal"),
        (dict(obstacle_present=np.ones((2, 1))), "must be a bool array"),
    ]:
        kw = {**dict(q_hat=q, goal=goal, obstacle_pos=pos, obstacle_present=present), **bad}
        with pytest.raises(ValueError, match=message):
            compiled_normalized_action(kw["q_hat"], kw["goal"], kw["obstacle_pos"], kw["obstacle_present"], P, arm)
