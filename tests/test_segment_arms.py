"""Segments of their own: each segment of the multi-segment arm may have its own tendon distance, rest
length, tendon limits and motor limit (``segment_arms``). The arm of one ArmConfig is the same numbers
as before; a mixed arm is checked against the numpy references, finite differences and its own
limits; a segment list that does not fit is one line."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cc_rl
from cc_rl._nb.chain import points_jacobians
from cc_rl.config import ArmConfig, PlannerConfig, base_planner_config
from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, decode_observation
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment import mpc as msm
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.planner import planner_action, planner_action_one
from cc_rl.multi_segment.policies import make_policy
from cc_rl.policies.mpc import MPCConfig
from cc_rl.reference.obstacles import polyline_distance_paired
from cc_rl.reference.planner import field_action

ARM = ArmConfig()
#: a shorter, thinner, slower distal segment on today's proximal one
DISTAL = {"tendon_distance_m": 0.010, "rest_length_m": 0.07, "tendon_min_m": 0.06, "tendon_max_m": 0.08, "max_tendon_speed_m_s": 0.012}
MIXED = {2: [None, DISTAL], 3: [{"tendon_distance_m": 0.016, "max_tendon_speed_m_s": 0.025}, None, DISTAL]}


def _mixed(S: int) -> ms.SegmentedArm:
    return ms.SegmentedArm.from_overrides(ARM, S, MIXED[S])


def _random_q(rng: np.random.Generator, arm: ms.SegmentedArm) -> np.ndarray:
    return rng.uniform(arm.tendon_min_m, arm.tendon_max_m)


def test_an_arm_of_one_armconfig_has_its_values_on_every_tendon():
    arm = ms.segmented(ARM, 3)
    assert arm.uniform and arm.n_segments == 3
    assert arm.tendon_distance_m.tolist() == [ARM.tendon_distance_m] * 3 and arm.rest_length_m.tolist() == [ARM.rest_length_m] * 3
    for name in ("tendon_min_m", "tendon_max_m", "max_tendon_speed_m_s"):
        assert getattr(arm, name).shape == (3, 3) and np.all(getattr(arm, name) == getattr(ARM, name))
    assert (arm.body_radius_m, arm.dt_s) == (ARM.body_radius_m, ARM.dt_s)
    assert ms.SegmentedArm.from_overrides(ARM, 2, [None, {}]).uniform
    with pytest.raises(ValueError, match="read-only"):
        arm.tendon_min_m[0, 0] = 0.0


def test_a_mixed_arm_reads_each_segments_own_values():
    arm = _mixed(2)
    assert not arm.uniform
    assert arm.tendon_distance_m.tolist() == [ARM.tendon_distance_m, 0.010]
    assert arm.tendon_max_m[:, 0].tolist() == [ARM.tendon_max_m, 0.08] and arm.max_tendon_speed_m_s[1].tolist() == [0.012] * 3


@pytest.mark.parametrize("S", [2, 3])
def test_the_compiled_chain_with_a_distance_per_segment_is_the_reference_and_the_central_difference(S):
    arm, rng, h = _mixed(S), np.random.default_rng(S), 1e-7
    d = arm.tendon_distance_m
    for _ in range(10):
        q = _random_q(rng, arm)
        seg, xi = np.repeat(np.arange(S), 3), np.tile([0.0, 0.4, 1.0], S)
        pos, J = points_jacobians(q, seg, xi, d)
        for p in range(len(seg)):
            np.testing.assert_allclose(pos[p], ms.position(q, int(seg[p]), xi[p], d), rtol=0, atol=1e-15)
            np.testing.assert_allclose(J[p], ms.jacobian(q, int(seg[p]), xi[p], d), rtol=0, atol=1e-12)
    fd = np.empty((3, 3 * S))
    for k in range(3 * S):
        dq = np.zeros(3 * S)
        dq[k] = h
        fd[:, k] = (ms.position(q + dq.reshape(S, 3), S - 1, 1.0, d) - ms.position(q - dq.reshape(S, 3), S - 1, 1.0, d)) / (2 * h)
    np.testing.assert_allclose(points_jacobians(q, np.array([S - 1]), np.array([1.0]), d)[1][0], fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(msm.chain_points(q, 5, d), msm.body_points(q, 5, d), rtol=0, atol=5e-15)


def test_per_tendon_saturation_with_equal_limits_is_the_one_limit_saturation_float_for_float():
    rng = np.random.default_rng(3)
    n = 6
    p_tip, goal = rng.normal(0, 0.05, (200, 3)), rng.normal(0, 0.05, (200, 3))
    J_tip, J_psp = rng.normal(0, 1, (200, 3, n)), rng.normal(0, 1, (200, 1, 3, n))
    psp, obst = rng.normal(0, 0.05, (200, 1, 3)), rng.normal(0, 0.05, (200, 1, 3))
    present = np.ones((200, 1), bool)
    planner = PlannerConfig(attraction_gain_1_s=50.0)  # large: most rows saturate
    one = field_action(p_tip, J_tip, goal, psp, J_psp, obst, present, planner, ARM)
    per = field_action(p_tip, J_tip, goal, psp, J_psp, obst, present, planner, ARM, np.full(n, ARM.max_tendon_speed_m_s))
    assert np.mean(np.max(np.abs(one), axis=-1) >= ARM.max_tendon_speed_m_s * (1 - 1e-12)) > 0.5
    np.testing.assert_array_equal(per, one)


def test_the_field_on_a_mixed_arm_keeps_every_tendon_within_its_own_motor_limit_and_its_direction():
    arm, rng = _mixed(2), np.random.default_rng(4)
    planner = base_planner_config("tuned")
    vmax = arm.max_tendon_speed_m_s
    saturated = 0
    for _ in range(40):
        q = _random_q(rng, arm)
        goal = ms.tip_position(_random_q(rng, arm), arm.tendon_distance_m)
        u = planner_action(q, goal, np.zeros((1, 3)), np.zeros(1, bool), planner, arm)
        assert np.all(np.abs(u) <= vmax * (1 + 1e-12))
        free = planner_action(
            q,
            goal,
            np.zeros((1, 3)),
            np.zeros(1, bool),
            planner,
            ms.SegmentedArm.from_overrides(ARM, 2, [{"max_tendon_speed_m_s": 10.0}, {**DISTAL, "max_tendon_speed_m_s": 10.0}]),
        )
        ratio = np.max(np.abs(free) / vmax)
        if ratio > 1:  # saturated: the unsaturated field scaled down until its most-loaded tendon sits at its limit
            saturated += 1
            np.testing.assert_allclose(u, free / ratio, rtol=1e-12, atol=1e-18)
        else:
            np.testing.assert_allclose(u, free, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(
            planner_action_one(q, goal, np.zeros((1, 3)), np.zeros(1, bool), planner, arm), u, rtol=1e-10, atol=1e-15
        )
    assert saturated > 0


@pytest.mark.parametrize("S", [2, 3])
def test_the_mpc_costs_of_a_mixed_arm_compiled_are_the_numpy_costs_and_stop_each_tendon_at_its_own_limit(S):
    arm, rng, c = _mixed(S), np.random.default_rng(20 + S), MPCConfig()
    for _ in range(4):
        q = _random_q(rng, arm)
        opath = ms.position(q, S - 1, 0.5, arm.tendon_distance_m) + rng.normal(0, 0.02, (c.horizon_steps, 2, 3))
        radius, present = np.array([0.01, 0.008]), np.array([True, True])
        blocks = rng.uniform(-1, 1, (25, c.blocks, S, 3))
        goal = ms.tip_position(_random_q(rng, arm), arm.tendon_distance_m)
        want = msm.rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, arm)
        np.testing.assert_allclose(msm.compiled_rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, arm), want, rtol=1e-12)
    # all tendons at full speed for the whole horizon end at each segment's own upper stop: the cost's
    # terminal goal term is the distance from that configuration's tip
    up = np.ones((1, c.blocks, S, 3))
    top = np.array(arm.tendon_max_m)
    far = np.full((c.horizon_steps, 1, 3), 10.0)
    goal = ms.tip_position(top, arm.tendon_distance_m) + np.array([0.0, 0.0, 0.01])
    q0 = top - arm.max_tendon_speed_m_s * arm.dt_s * 3  # three steps from the stops
    cost = msm.compiled_rollout_costs(q0, up, goal, far, np.array([0.01]), np.array([False]), 0.004, c, arm)[0]
    steps = np.arange(1, c.horizon_steps + 1)
    tips = [ms.tip_position(np.minimum(q0 + arm.max_tendon_speed_m_s * arm.dt_s * t, top), arm.tendon_distance_m) for t in steps]
    e = np.linalg.norm(np.array(tips) - goal, axis=-1)
    assert cost == pytest.approx(np.sum(c.goal_weight * e / 0.1 + c.effort_weight) + c.terminal_weight * e[-1] / 0.1, rel=1e-10)


@pytest.mark.parametrize("S", [2, 3])
@pytest.mark.parametrize("scenario", list(mss.SCENARIOS))
def test_episodes_of_a_mixed_arm_start_in_its_limits_and_their_certificate_holds_on_its_own_speeds(S, scenario):
    env = MultiSegmentArmAvoidEnv(segments=S, scenario=scenario, segment_arms=MIXED[S])
    arm = env.arm
    for seed in range(4):
        env.reset(seed=seed)
        ep = env.episode
        for q in (ep.q_true0, ep.q_goal, ep.certificate_q):
            assert np.all(q >= arm.tendon_min_m) and np.all(q <= arm.tendon_max_m)
        np.testing.assert_allclose(ep.goal, ms.tip_position(ep.q_goal, arm.tendon_distance_m), rtol=0, atol=1e-15)
        T = ep.obstacle_pos.shape[0] - 1
        # the certified motion, stepped here at each tendon's own limit, keeps the body clear all episode
        q, path = ep.q_true0.copy(), [ep.q_true0.copy()]
        for _ in range(T):
            q = q + np.clip(ep.certificate_q - q, -arm.max_tendon_speed_m_s * arm.dt_s, arm.max_tendon_speed_m_s * arm.dt_s)
            path.append(q.copy())
        p = ep.obstacle_present
        if p.any():
            bodies = msm.body_points(np.array(path), 41, arm.tendon_distance_m)  # denser than the certificate's body
            clr = polyline_distance_paired(bodies, ep.obstacle_pos[:, p]) - ep.obstacle_radius[p] - arm.body_radius_m
            assert clr.min() >= env.scenario.avoid_margin_m - 1e-3  # the margin, to the polylines' chord error


def test_the_env_on_a_mixed_arm_moves_each_tendon_at_its_own_speed_to_its_own_stops_and_observes_in_its_own_scale():
    env = MultiSegmentArmAvoidEnv(segments=2, scenario="random", segment_arms=MIXED[2], reward_mode="constrained")
    arm = env.arm
    obs, _ = env.reset(seed=2)
    a = np.array([1.0, -1.0, 0.5, 1.0, -1.0, 0.0], np.float32)
    for _ in range(120):
        q0 = env.true_tendon_lengths
        obs, _, terminated, truncated, info = env.step(a)
        expected = np.clip(
            q0 + arm.dt_s * a.astype(np.float64).reshape(2, 3) * arm.max_tendon_speed_m_s, arm.tendon_min_m, arm.tendon_max_m
        )
        np.testing.assert_array_equal(env.true_tendon_lengths, expected)
        assert np.all(env.ekf.x >= arm.tendon_min_m) and np.all(env.ekf.x <= arm.tendon_max_m)
        dec = decode_observation(obs, env.layout, 2, env.max_obstacles, arm)
        np.testing.assert_allclose(dec["q_hat"], env.ekf.x, rtol=0, atol=2e-6)  # float32 rounding
        tip = ms.tip_position(env.true_tendon_lengths, arm.tendon_distance_m)
        assert float(info["tip_error_m"]) == pytest.approx(float(np.linalg.norm(tip - env.episode.goal)), rel=1e-12)
        if terminated or truncated:
            break
    q = env.true_tendon_lengths
    assert q[1, 0] == 0.08 and q[1, 1] == 0.06 and q[0, 0] == ARM.tendon_max_m  # each segment's own stops


def test_a_zero_residual_on_a_mixed_arm_is_the_field_normalised_by_each_tendons_limit():
    env = gym.make(cc_rl.MULTI_SEGMENT_RESIDUAL_ENV_ID, segments=2, segment_arms=MIXED[2], scenario="middle-crossing").unwrapped
    env.reset(seed=1)
    for _ in range(15):
        ep = env.episode
        centres = ep.obstacle_pos[env.elapsed_steps] + ep.obstacle_pos_noise[env.elapsed_steps]
        field = planner_action(env.ekf.x, ep.goal, centres, ep.obstacle_present, base_planner_config("tuned"), env.arm)
        _, _, _, _, info = env.step(np.zeros(6, np.float32))
        np.testing.assert_allclose(
            info["base_action"], np.clip((field / env.arm.max_tendon_speed_m_s).reshape(-1), -1, 1), rtol=1e-4, atol=1e-5
        )


def test_the_planners_run_on_a_mixed_arm():
    env = MultiSegmentArmAvoidEnv(segments=2, scenario="middle-crossing", segment_arms=MIXED[2], max_episode_steps=20)
    for name in ("still", "tuned", "mpc"):
        pol = make_policy(name, env)
        obs, _ = env.reset(seed=0)
        for t in range(20):
            a, _ = pol.predict(obs, episode_start=np.array([t == 0]))
            assert a.shape == (6,) and np.all(np.abs(a) <= 1.0)
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break


@pytest.mark.parametrize(
    "segment_arms, message",
    [
        ([DISTAL], r"one dict \(or None\) per segment \(2\)"),
        ({"tendon_min_m": 0.06}, r"one dict \(or None\) per segment"),
        ([None, {"dt_s": 0.01}], r"segment_arms\[1\]: \['dt_s'\] belong to the whole arm"),
        ([None, {"tendon_lenght_m": 0.1}], r"segment_arms\[1\]: unknown field\(s\) \['tendon_lenght_m'\]"),
        ([None, {"tendon_min_m": 0.09, "tendon_max_m": 0.08}], r"segment_arms\[1\]: .*tendon_max_m must exceed tendon_min_m"),
        ([{"max_tendon_speed_m_s": float("nan")}, None], r"segment_arms\[0\]: .*max_tendon_speed_m_s"),
        ([None, {"rest_length_m": 0.2}], r"segment_arms\[1\]: .*rest_length_m must lie within"),
        ([None, "distal"], r"segment_arms\[1\] must be a dict"),
    ],
)
def test_a_segment_list_that_does_not_fit_is_one_line(segment_arms, message):
    with pytest.raises(ValueError, match=message):
        gym.make(cc_rl.MULTI_SEGMENT_ENV_ID, segments=2, segment_arms=segment_arms)


def test_a_shared_field_that_differs_and_an_arm_of_another_length_are_refused():
    with pytest.raises(ValueError, match="body_radius_m belongs to the whole arm"):
        ms.SegmentedArm((ARM, ArmConfig(body_radius_m=0.01)))
    with pytest.raises(ValueError, match="the arm has 2 segments, the tendon lengths 3"):
        msm.rollout_costs(
            np.full((3, 3), 0.1),
            np.zeros((1, 4, 3, 3)),
            np.zeros(3),
            np.zeros((80, 1, 3)),
            np.ones(1),
            np.ones(1, bool),
            0.0,
            MPCConfig(),
            _mixed(2),
        )


def _certificate_by_whole_trajectories(q0, q_goal, obstacle_pos, radius, arm, margin_m, n_points):
    """The certificate's definition checked in full: the first candidate whose whole move-and-hold
    trajectory (every step, moving or held) keeps the body ``margin_m`` clear."""
    T = obstacle_pos.shape[0] - 1
    for cand in np.concatenate([q0[None], q_goal[None], mss.candidate_targets(q0.shape[0], arm)]):
        bodies = msm.body_points(mss.move_and_hold(q0, cand, arm, T), n_points, arm.tendon_distance_m)
        if np.all(mss.paired_clearance(bodies, obstacle_pos, radius, arm.body_radius_m) >= margin_m):
            return cand
    return None


@pytest.mark.parametrize("S", [2, 3])
def test_the_certificate_of_a_mixed_arm_is_its_definition_on_whole_trajectories(S):
    arm, sc = _mixed(S), mss.scenario_by_name("random")
    rng = np.random.default_rng(100 + S)
    checked = 0
    for _ in range(40):
        ep, reason = mss.sample_once(rng, sc, S, arm, np.full(S, 0.005), 0.0, (0.0, 0.0), 400, 3)
        p = ep.obstacle_present
        if reason not in (None, "not_avoidable") or not p.any():
            continue
        pos, rad = ep.obstacle_pos[:, p], ep.obstacle_radius[p]
        want = _certificate_by_whole_trajectories(ep.q_true0, ep.q_goal, pos, rad, arm, sc.avoid_margin_m, mss.N_POINTS_PER_SEGMENT)
        got = mss.certificate(ep.q_true0, ep.q_goal, pos, rad, arm, sc.avoid_margin_m)
        assert (got is None) == (want is None) and (got is None or np.array_equal(got, want))
        checked += 1
    assert checked >= 20


def test_move_and_hold_moves_each_tendon_at_its_own_limit_until_it_arrives():
    arm = _mixed(2)
    q0, target = np.array(arm.tendon_min_m), np.array(arm.tendon_max_m)
    path = mss.move_and_hold(q0, target, arm, 100)
    steps = np.diff(path, axis=0)
    assert np.all(steps <= arm.max_tendon_speed_m_s * arm.dt_s * (1 + 1e-12))
    arrive = np.ceil((target - q0) / (arm.max_tendon_speed_m_s * arm.dt_s) - 1e-9)
    for j in range(2):
        n = int(arrive[j, 0])
        np.testing.assert_allclose(path[n, j], target[j], rtol=0, atol=1e-15)
        assert np.all(path[n - 1, j] < target[j])


def test_a_segment_range_too_narrow_for_the_scenarios_start_is_one_line():
    with pytest.raises(ValueError, match=r"segment 1's tendon range \(3.0 mm\) leaves no start configuration"):
        MultiSegmentArmAvoidEnv(segments=2, segment_arms=[None, {"tendon_min_m": 0.0985, "tendon_max_m": 0.1015}])
