"""The multi-segment arm as a Gymnasium env: it follows the API, its observation is the table of its
docstring (checked against the numpy references), its episodes are certified avoidable, its dynamics
and reward are the one-segment task's on 3S tendons, a zero residual is the whole-body field, and bad
input is one line."""

from __future__ import annotations

import dataclasses
import re

import gymnasium as gym
import numpy as np
import pytest

import cc_rl
from cc_rl.config import ArmConfig, base_planner_config
from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, obs_layout
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.mpc import body_points, chain_points
from cc_rl.multi_segment.planner import planner_action
from cc_rl.reference import kinematics
from cc_rl.reference.obstacles import polyline_distance, polyline_distance_paired

DIRECT, RESIDUAL = cc_rl.MULTI_SEGMENT_ENV_ID, cc_rl.MULTI_SEGMENT_RESIDUAL_ENV_ID


@pytest.mark.parametrize("env_id", [DIRECT, RESIDUAL])
@pytest.mark.parametrize("segments", [2, 3])
def test_both_checkers_pass_and_the_spaces_have_the_documented_sizes(env_id, segments):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, segments=segments, max_episode_steps=30)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    S, m, K = segments, segments, 3
    assert env.action_space.shape == (3 * S,) and env.action_space.dtype == np.float32
    assert env.observation_space.shape == (18 * S + 4 * m + 12 * K + 6 + (3 * S if env_id == RESIDUAL else 0),)
    assert env.observation_space.dtype == np.float32


def test_the_chain_points_are_the_numpy_reference_body():
    rng = np.random.default_rng(0)
    arm = ArmConfig()
    for S in (2, 3):
        q = rng.uniform(arm.tendon_min_m, arm.tendon_max_m, (S, 3))
        # within a few 1e-15 m: numpy's series for a nearly straight segment is truncated (the recurrence is ~1e-16 m of exact)
        np.testing.assert_allclose(chain_points(q, 9, arm.tendon_distance_m), body_points(q, 9, arm.tendon_distance_m), rtol=0, atol=5e-15)


def test_the_observation_is_the_table_of_the_docstring():
    env = MultiSegmentArmAvoidEnv(segments=2, scenario="middle-crossing")
    arm, d = env.arm, env.arm.tendon_distance_m
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    L = obs_layout(2, 2, 3, residual=False)
    q_hat, ep = env.ekf.x, env.episode
    c, h = 0.5 * (arm.tendon_min_m + arm.tendon_max_m), 0.5 * (arm.tendon_max_m - arm.tendon_min_m)
    np.testing.assert_allclose(obs[L["q_hat"]], ((q_hat - c) / h).reshape(-1), rtol=1e-6)
    np.testing.assert_allclose(obs[L["q_std_log"]], np.log10(np.sqrt(np.diag(env.ekf.P)) / 1e-3), rtol=1e-6)
    psp = [ms.position(q_hat, j, xi, d) for j in (1, 0) for xi in (1.0, 2.0 / 3.0, 1.0 / 3.0)]
    np.testing.assert_allclose(obs[L["psp_hat"]], np.concatenate(psp) / 0.1, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(obs[L["goal"]], ep.goal / 0.1, rtol=1e-6)
    np.testing.assert_allclose(obs[L["goal_error_hat"]], (ep.goal - ms.tip_position(q_hat, d)) / 0.05, rtol=1e-5, atol=1e-6)
    # the tracker readings are the true segment ends plus this step's noise
    t = env.elapsed_steps
    ends = np.concatenate([ms.position(env.true_tendon_lengths, j, 1.0, d) + ep.tracker_noise[t - 1, j] for j in (0, 1)])
    np.testing.assert_allclose(obs[L["tracker_reading"]], ends / 0.1, rtol=1e-5, atol=1e-7)
    assert obs[L["tracker_valid"]].tolist() == [1.0, 1.0]
    slot = obs[L["obstacles"]].reshape(3, 12)[0]
    centre = ep.obstacle_pos[t, 0] + ep.obstacle_pos_noise[t, 0]
    est = body_points(q_hat, 11, d)  # the estimated body: a polyline of 10 chords per segment
    dist = polyline_distance(est[None], centre[None])[0, 0]
    np.testing.assert_allclose(slot[8], (dist - ep.obstacle_radius[0] - arm.body_radius_m) / 0.05, rtol=1e-5, atol=1e-6)
    # the unit vector points from the body's nearest point to the centre: stepping back along it by the distance lands on the body
    foot = centre - dist * slot[9:12].astype(np.float64)
    assert polyline_distance(est[None], foot[None])[0, 0] < 1e-6 and abs(np.linalg.norm(slot[9:12]) - 1.0) < 1e-6
    assert slot[7] == 1.0 and obs[L["obstacles"]].reshape(3, 12)[1, 8] == 4.0  # one sphere, two empty slots


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        (DIRECT, {"segments": 2}),
        (RESIDUAL, {"segments": 2, "scenario": "middle-crossing"}),
        (RESIDUAL, {"segments": 3, "trackers": [2], "missing_reading_prob": 0.3, "max_episode_steps": 150}),
    ],
)
def test_the_compiled_single_env_is_its_numpy_reference_step_for_step(env_id, kwargs):
    fast, ref = gym.make(env_id, **kwargs).unwrapped, gym.make(env_id, compiled=False, **kwargs).unwrapped
    rng, steps = np.random.default_rng(0), 0
    for seed in (0, 1):
        (o1, i1), (o2, i2) = fast.reset(seed=seed), ref.reset(seed=seed)
        results = [((o1, 0.0, False, False, i1), (o2, 0.0, False, False, i2))]
        done = False
        while not done:
            a = rng.uniform(-1.3, 1.3, fast.action_space.shape).astype(np.float32)
            results.append((fast.step(a), ref.step(a)))
            steps += 1
            np.testing.assert_array_equal(fast.true_tendon_lengths, ref.true_tendon_lengths)
            np.testing.assert_array_equal(fast.ekf.x, ref.ekf.x)
            np.testing.assert_array_equal(fast.ekf.P, ref.ekf.P)
            assert fast.elapsed_steps == ref.elapsed_steps
            done = results[-1][0][2] or results[-1][0][3]
        for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in results:
            np.testing.assert_array_equal(oa, ob)  # the same float32 (the float64s before the cast agree to rounding)
            assert oa.dtype == np.float32 and (ra, ta, ua) == (rb, tb, ub) and type(ra) is float
            assert list(ia) == list(ib)
            for k in ia:  # the same values, types and dtypes
                assert type(ia[k]) is type(ib[k]) and np.asarray(ia[k]).dtype == np.asarray(ib[k]).dtype, k
                np.testing.assert_array_equal(ia[k], ib[k], err_msg=k)
    assert steps > 150  # through a whole episode at least


def test_the_true_arm_moves_at_the_commanded_speed_and_stops_at_its_limits_and_the_reward_is_the_task_s():
    env = MultiSegmentArmAvoidEnv(segments=2, scenario="random")
    env.reset(seed=5)
    arm, task = env.arm, env.task
    a = np.array([1.0, -1.0, 0.5, 0.0, 0.25, -0.5], np.float32)
    a64 = a.astype(np.float64)  # (a float32 array times a Python float stays float32)
    for _ in range(80):  # long enough for two tendons to reach their stops
        q0 = env.true_tendon_lengths
        _, reward, terminated, truncated, info = env.step(a)
        expected_q = np.clip(q0 + arm.dt_s * (a64.reshape(2, 3) * arm.max_tendon_speed_m_s), arm.tendon_min_m, arm.tendon_max_m)
        np.testing.assert_array_equal(env.true_tendon_lengths, expected_q)
        e = np.linalg.norm(ms.tip_position(env.true_tendon_lengths, arm.tendon_distance_m) - env.episode.goal)
        cost = task.distance_weight * min(e / task.distance_scale_m, 1.0) + task.goal_weight * (e >= task.goal_tolerance_m)
        cost += task.effort_weight * np.mean(a64**2)
        assert reward == pytest.approx(-cost - (task.collision_penalty if info["collided"] else 0.0), rel=1e-12)
        assert float(info["tip_error_m"]) == pytest.approx(e, rel=1e-12)
        if terminated or truncated:
            break
    assert env.true_tendon_lengths[0, 0] == arm.tendon_max_m[0, 0] and env.true_tendon_lengths[0, 1] == arm.tendon_min_m[0, 1]


@pytest.mark.parametrize("scenario", list(mss.SCENARIOS))
@pytest.mark.parametrize("segments", [2, 3])
def test_every_episode_is_certified_avoidable_by_moving_to_its_certificate_and_holding(scenario, segments):
    arm = ArmConfig()
    rng = np.random.default_rng(11)
    sc = mss.SCENARIOS[scenario]
    for _ in range(12):
        ep, _ = mss.sample_episode(rng, sc, segments, arm, np.full(segments, 0.005))
        p = ep.obstacle_present
        assert p.any()
        # an independent replay: the motor limit per step, then hold; dense backbone points by the numpy kinematics
        vstep = arm.max_tendon_speed_m_s * arm.dt_s
        q = ep.q_true0.copy()
        xi = np.linspace(0.0, 1.0, mss.N_POINTS_PER_SEGMENT)
        for t in range(ep.obstacle_pos.shape[0]):
            pts = np.concatenate([ms.position(q, j, xi if j == 0 else xi[1:], arm.tendon_distance_m) for j in range(segments)])
            clr = polyline_distance(pts[None], ep.obstacle_pos[t, p])[0] - ep.obstacle_radius[p] - arm.body_radius_m
            assert clr.min() >= sc.avoid_margin_m - 1e-12, (scenario, t)
            q = q + np.clip(ep.certificate_q - q, -vstep, vstep)
        assert np.all((ep.certificate_q >= arm.tendon_min_m) & (ep.certificate_q <= arm.tendon_max_m))


FAST_SPHERES = mss.MultiSegmentScenario(
    "fast-spheres", "the tests' own: three fast spheres near the body", count=(3, 3), speed_m_s=(0.1, 0.2), offset_m=(0.0, 0.006)
)


@pytest.mark.parametrize("scenario", [*mss.SCENARIOS.values(), FAST_SPHERES], ids=lambda sc: sc.name)
@pytest.mark.parametrize("guard_m", [mss.GUARD_M, 0.002, 1.0])
@pytest.mark.parametrize("T", [400, 30])  # 30 steps: many candidates arrive after the episode's end
def test_the_compiled_certificate_decides_every_candidate_as_numpy(scenario, guard_m, T, monkeypatch):
    # every candidate's verdict on draws that reach the certificate (accepted or not avoidable), the
    # compiled scan against numpy candidate by candidate: at least 2,000 candidates, both verdicts seen;
    # a 2 mm guard band sends many candidates to numpy, a 1 m band all of them, and their verdicts
    # must come back unchanged
    monkeypatch.setattr(mss, "GUARD_M", guard_m)
    numpy_judged = []
    reference_clear = mss._reference_clear
    monkeypatch.setattr(mss, "_reference_clear", lambda c, *a: numpy_judged.append(c) or reference_clear(c, *a))
    arm, S = ArmConfig(), 2
    rng = np.random.default_rng(5)
    judged = certified = sent = 0
    while judged < 2000:
        ep, reason = mss.sample_once(rng, scenario, S, arm, np.full(S, 0.005), 0.0, (0.0, 0.0), T, 3)
        p = ep.obstacle_present
        if reason not in (None, "not_avoidable") or not p.any():
            continue
        args = (ep.q_true0, ep.q_goal, ep.obstacle_pos[:, p], ep.obstacle_radius[p], arm, scenario.avoid_margin_m)
        want = mss.certified_candidates(*args, reference=True)
        numpy_judged.clear()
        np.testing.assert_array_equal(mss.certified_candidates(*args), want)
        sent += len(numpy_judged)
        got = mss.certificate(*args)
        ref = mss.reference_certificate(*args)
        assert (got is None) == (ref is None) and (got is None or np.array_equal(got, ref))
        judged += 2 + mss.N_CANDIDATES
        certified += len(want)
    assert 0 < certified < judged
    if guard_m == 1.0:
        assert sent > 0  # a band wider than every threshold sends every candidate that is not refused outright


@pytest.mark.parametrize("scenario", list(mss.SCENARIOS))
@pytest.mark.parametrize("segments", [2, 3])
def test_the_sampler_draws_the_episodes_of_the_pure_numpy_sampler(scenario, segments, monkeypatch):
    # the content after the start and goal configurations is drawn by one compiled call, and the goal's
    # distance, the start's clearance and the certificate are decided by compiled code and, within
    # GUARD_M of a threshold, by numpy: with the numpy content and every compiled verdict replaced by
    # "numpy must decide", the sampler is the numpy definition alone, and it must draw the same
    # episodes from the same stream (bit for bit on this machine; a libm whose trigonometry differs
    # from numpy's in the last bit would move the spheres by ~1e-17 m)
    def draw(reference):
        rng = np.random.default_rng(8)
        sc = mss.SCENARIOS[scenario]
        eps = [
            mss.sample_episode(rng, sc, segments, ArmConfig(), np.full(segments, 0.005), 0.05, (0.001, 0.002), reference=reference)
            for _ in range(30)
        ]
        return eps, rng.random()

    compiled, after = draw(False)
    monkeypatch.setattr(mss, "_first_far_goal", lambda *a: -1)
    monkeypatch.setattr(mss, "_initial_clearance_verdict", lambda *a: -1)
    monkeypatch.setattr(mss, "_certify_from", lambda start, *a: (start, 0))
    numpy_eps, numpy_after = draw(True)
    assert after == numpy_after  # the generator left where numpy's draws leave it
    for (a, ra), (b, rb) in zip(compiled, numpy_eps):
        assert ra == rb
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-15, err_msg=f.name)


def test_the_draw_is_the_same_without_the_native_generator_path(monkeypatch):
    # the compiled content draws its noise through cc_rl._pcg64 when numpy's PCG64 layout is the one it
    # knows, else through numba's Generator methods: the same numbers and the same stream either way
    def draw():
        rng = np.random.default_rng(21)
        eps = [mss.sample_episode(rng, mss.SCENARIOS["random"], 2, ArmConfig(), np.full(2, 0.005), 0.05, (0.001, 0.002)) for _ in range(5)]
        return eps, rng.random()

    native, after = draw()
    monkeypatch.setattr(mss._pcg64, "native_next64_address", lambda: 0)
    generic, generic_after = draw()
    assert after == generic_after
    for (a, _), (b, _) in zip(native, generic):
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


def test_the_certificate_without_spheres_certifies_staying_and_every_candidate():
    arm, q0 = ArmConfig(), np.full((2, 3), 0.1)
    none = (q0, q0 + 0.001, np.zeros((401, 0, 3)), np.zeros(0), arm, 0.003)
    np.testing.assert_array_equal(mss.certificate(*none), q0)
    np.testing.assert_array_equal(mss.certified_candidates(*none), mss.certified_candidates(*none, reference=True))
    assert len(mss.certified_candidates(*none)) == 2 + mss.N_CANDIDATES


def test_the_scenarios_put_the_sphere_where_they_say():
    arm = ArmConfig()
    rng = np.random.default_rng(2)
    blocked = 0
    for _ in range(20):
        ep, _ = mss.sample_episode(rng, mss.SCENARIOS["opposite-bends"], 2, arm, np.full(2, 0.005))
        # the goal configuration bends both segments the same way: the same tendon pattern in both
        _, phi, _ = kinematics.tendons_to_config(ep.q_goal)
        assert abs(np.angle(np.exp(1j * (phi[0] - phi[1])))) < 1e-9
        traj = mss.move_and_hold(ep.q_true0, ep.q_goal, arm, 400)
        clr = mss.paired_clearance(
            body_points(traj, 17, arm.tendon_distance_m), ep.obstacle_pos[:, :1], ep.obstacle_radius[:1], arm.body_radius_m
        )
        blocked += clr.min() < 0.0
    assert blocked >= 18  # the straight way to the C runs into the sphere


def test_a_zero_residual_applies_the_whole_body_field_on_the_estimate():
    env = gym.make(RESIDUAL, segments=2, scenario="middle-crossing").unwrapped
    obs, _ = env.reset(seed=1)
    L = obs_layout(2, 2, 3, residual=True)
    for _ in range(20):
        ep = env.episode
        centres = ep.obstacle_pos[env.elapsed_steps] + ep.obstacle_pos_noise[env.elapsed_steps]
        field = planner_action(env.ekf.x, ep.goal, centres, ep.obstacle_present, base_planner_config("tuned"), env.arm)
        expected = np.clip((field / env.arm.max_tendon_speed_m_s).reshape(-1), -1.0, 1.0)
        # on the observation's (float32) estimate: the float64 field to the observation's rounding
        np.testing.assert_allclose(obs[L["base_action"]], expected, rtol=1e-5, atol=1e-6)
        obs, _, _, _, info = env.step(np.zeros(6, np.float32))
        np.testing.assert_array_equal(info["applied_action"], info["base_action"])


def test_reset_depends_on_the_seed_alone_and_an_episode_replays():
    a, b = MultiSegmentArmAvoidEnv(segments=3), MultiSegmentArmAvoidEnv(segments=3)
    b.reset(seed=99)
    b.step(b.action_space.sample())
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, a.reset(seed=5)[0])
    a.reset(seed=4)
    replay = MultiSegmentArmAvoidEnv(segments=3)
    replay.reset(options={"episode": a.episode})
    act = np.linspace(-1, 1, 9).astype(np.float32)
    for _ in range(10):
        np.testing.assert_array_equal(a.step(act)[0], replay.step(act)[0])


def test_the_constrained_task_charges_cost_and_does_not_end_on_collision():
    env = MultiSegmentArmAvoidEnv(segments=2, scenario="middle-crossing", reward_mode="constrained", max_episode_steps=200)
    hit = 0
    for seed in range(6):
        env.reset(seed=seed)
        costs, collided = [], []
        while True:
            _, _, terminated, truncated, info = env.step(np.zeros(6, np.float32))
            costs.append(float(info["cost"]))
            collided.append(bool(info["collided"]))
            assert not terminated
            if truncated:
                break
        assert len(costs) == 200 and costs == [1.0 if c else 0.0 for c in collided]
        hit += any(collided)
    assert hit >= 2  # standing still, the crossing sphere hits some of them


def test_fewer_trackers_than_segments_shrink_the_observation_and_the_filter():
    env = MultiSegmentArmAvoidEnv(segments=3, trackers=[2], tracker_noise_std_m=[0.002])
    obs, _ = env.reset(seed=0)
    assert obs.shape == (18 * 3 + 4 * 1 + 36 + 6,) and env.ekf.trackers == (2,)
    assert env.episode.tracker_noise.shape == (400, 1, 3)


def test_a_frame_is_rendered():
    env = MultiSegmentArmAvoidEnv(segments=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.min() < 128
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"segments": 1}, "one segment is cc_rl/TendonArmAvoid-v1"),
        ({"segments": 4}, "segments must be an int in [2, 3]"),
        ({"segments": 2, "trackers": [0, 2]}, "trackers must be a non-empty list of distinct segment indices in [0, 1]"),
        ({"segments": 2, "trackers": [1, 1]}, "distinct"),
        ({"segments": 2, "trackers": []}, "non-empty"),
        ({"segments": 2, "tracker_noise_std_m": [0.001]}, "one finite std >= 0 (m) per tracker (2"),
        ({"segments": 2, "tracker_noise_std_m": [0.001, float("nan")]}, "one finite std"),
        ({"segments": 2, "scenario": "paper-body"}, "unknown multi-segment scenario 'paper-body'"),
        ({"segments": 2, "base_planner": "mpc"}, "base_planner must be one of"),
        ({"segments": 2, "wheels": 3}, "unknown config key(s) ['wheels']"),
        ({"segments": 2, "tendon_min_m": 0.2}, "tendon"),
        ({"segments": 2, "compiled": "yes"}, "compiled must be True or False, got 'yes'"),
    ],
)
def test_bad_configurations_are_one_line_naming_the_problem(kwargs, message):
    with pytest.raises(ValueError) as e:
        MultiSegmentArmAvoidEnv(**kwargs)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_a_bad_action_is_refused_and_leaves_the_state_untouched():
    env = MultiSegmentArmAvoidEnv(segments=2)
    env.reset(seed=0)
    q, x, t = env.true_tendon_lengths, env.ekf.x, env.elapsed_steps
    for bad, message in (([0.0] * 3, "shape (6,)"), ([0.0] * 5 + [np.nan], "finite"), (["a"] * 6, "action must be 6 real numbers")):
        with pytest.raises(ValueError, match=re.escape(message)):
            env.step(bad)
    np.testing.assert_array_equal(env.true_tendon_lengths, q)
    np.testing.assert_array_equal(env.ekf.x, x)
    assert env.elapsed_steps == t
    with pytest.raises(gym.error.ResetNeeded):
        MultiSegmentArmAvoidEnv(segments=2).step(np.zeros(6))


def test_the_planners_decode_the_observation_they_are_given_and_the_field_policy_is_the_residual_base():
    from cc_rl.envs.multi_segment_arm import decode_observation
    from cc_rl.multi_segment.policies import make_policy

    direct = MultiSegmentArmAvoidEnv(segments=2, scenario="middle-crossing")
    residual = gym.make(RESIDUAL, segments=2, scenario="middle-crossing").unwrapped
    o_d, _ = direct.reset(seed=7)
    o_r, _ = residual.reset(seed=7)
    dec = decode_observation(o_d, direct.layout, 2, 3, direct.arm)
    np.testing.assert_allclose(dec["q_hat"], direct.ekf.x, atol=2e-8)  # float32 rounding of order-1 entries
    np.testing.assert_allclose(dec["goal"], direct.episode.goal, atol=1e-8)
    assert dec["obstacle_present"].tolist() == direct.episode.obstacle_present.tolist()
    field = make_policy("tuned", direct)
    base = obs_layout(2, 2, 3, True)["base_action"]
    for _ in range(15):
        # the residual layout is the direct one with the base last: the field policy on that observation
        # is the residual env's base, exactly (the env computes it from the observation it returns)
        a, _ = field.predict(o_r[: base.start])
        np.testing.assert_array_equal(a, o_r[base])
        o_d, *_ = direct.step(field.predict(o_d)[0])
        o_r, *_ = residual.step(np.zeros(6, np.float32))
    assert make_policy("still", direct).predict(o_d)[0].tolist() == [0.0] * 6
    with pytest.raises(ValueError, match="unknown multi-segment policy 'mpc-oracle'"):
        make_policy("mpc-oracle", direct)
    with pytest.raises(ValueError, match="direct controller"):
        make_policy("mpc", residual)
    with pytest.raises(ValueError, match="observation must be finite, of shape"):
        field.predict(np.zeros(5))


def test_the_mpc_replans_every_other_step_and_dodges_a_sphere_that_hits_the_still_arm():
    from cc_rl.multi_segment.policies import make_policy

    env = MultiSegmentArmAvoidEnv(segments=2, scenario="middle-crossing")
    still_hits = []
    for seed in range(20):
        env.reset(seed=seed)
        for _ in range(400):
            *_, terminated, truncated, info = env.step(np.zeros(6, np.float32))
            if terminated or truncated:
                break
        still_hits.append(bool(info["ever_collided"]))
    seed = still_hits.index(True)
    obs, _ = env.reset(seed=seed)
    mpc = make_policy("mpc", env)
    start = True
    for t in range(400):  # noqa: B007 (t counts the steps taken, read after the loop)
        a, _ = mpc.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    assert not bool(info["ever_collided"])
    assert mpc.searches == (t + 2) // 2  # a search at the start and every other step


def test_the_planner_evaluation_writes_one_row_per_episode_and_the_rates_they_give(tmp_path, capsys):
    import csv

    from cc_rl.multi_segment.eval import _main, run_cell
    from cc_rl.seeds import eval_seeds

    out = tmp_path / "ms"
    assert (
        _main(["--segments", "2", "--policies", "still,tuned", "--scenarios", "middle-crossing", "--episodes", "3", "--out", str(out)]) == 0
    )
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert [(r["policy"], int(r["seed"])) for r in rows] == [(p, s) for p in ("still", "tuned") for s in eval_seeds(0, 3)]
    again = run_cell("tuned", "middle-crossing", 2, eval_seeds(0, 3))
    assert [float(r["return"]) for r in rows[3:]] == [r["return"] for r in again]  # seeded: a rerun is the same
    md = (out / "summary.md").read_text()
    for p in ("still", "tuned"):
        got = [r for r in rows if r["policy"] == p]
        success = np.mean([float(r["success"]) for r in got])
        assert f"| {p} | 1 | {success:.2f} [" in md
    bad = tmp_path / "bad"
    with pytest.raises(SystemExit):
        _main(["--policies", "nope", "--out", str(bad)])
    assert "unknown policy or scenario ['nope']" in capsys.readouterr().err and not bad.exists()


def test_the_compiled_chain_gives_the_reference_points_and_jacobians_also_with_straight_segments():
    from cc_rl._nb.chain import points_jacobians

    arm, rng = ArmConfig(), np.random.default_rng(8)
    d = arm.tendon_distance_m
    for S in (1, 2, 3):
        for trial in range(20):
            q = rng.uniform(arm.tendon_min_m, arm.tendon_max_m, (S, 3))
            if trial % 4 == 0:
                q[trial % S] = 0.1  # a straight segment: the series branch of the closed forms
            seg, xi = np.repeat(np.arange(S), 4), np.tile([0.0, 0.3, 2.0 / 3.0, 1.0], S)
            pos, J = points_jacobians(q, seg, xi, d)
            for p in range(len(seg)):
                np.testing.assert_allclose(pos[p], ms.position(q, int(seg[p]), xi[p], d), rtol=0, atol=1e-15)
                np.testing.assert_allclose(J[p], ms.jacobian(q, int(seg[p]), xi[p], d), rtol=0, atol=1e-12)
    # and against central differences of the reference positions, an independent check of the chain rule
    q, h = rng.uniform(arm.tendon_min_m, arm.tendon_max_m, (3, 3)), 1e-7
    _, J = points_jacobians(q, np.array([2]), np.array([0.7]), d)
    fd = np.empty((3, 9))
    for k in range(9):
        dq = np.zeros(9)
        dq[k] = h
        fd[:, k] = (ms.position(q + dq.reshape(3, 3), 2, 0.7, d) - ms.position(q - dq.reshape(3, 3), 2, 0.7, d)) / (2 * h)
    np.testing.assert_allclose(J[0], fd, rtol=0, atol=1e-7)


def test_the_compiled_field_and_filter_are_the_numpy_references():
    from cc_rl.multi_segment.ekf import MultiSegmentEKF
    from cc_rl.multi_segment.planner import planner_action_one

    env = MultiSegmentArmAvoidEnv(segments=3, scenario="random")
    rng = np.random.default_rng(4)
    for name in ("tuned", "paper"):
        planner = base_planner_config(name)
        for _ in range(30):
            q = rng.uniform(env.arm.tendon_min_m, env.arm.tendon_max_m, (3, 3))
            goal, centres = rng.uniform(-0.1, 0.2, 3), rng.uniform(-0.1, 0.25, (3, 3))
            present = rng.random(3) < 0.7
            ref = planner_action(q, goal, centres, present, planner, env.arm)
            np.testing.assert_allclose(planner_action_one(q, goal, centres, present, planner, env.arm), ref, rtol=1e-10, atol=1e-15)
    lo, hi = env.arm.tendon_min_m, env.arm.tendon_max_m
    x0, q = rng.uniform(lo, hi, (3, 3)), rng.uniform(lo, hi, (3, 3))
    plain = MultiSegmentEKF(x0, (0, 1, 2), env.ekf_config, bounds=(lo, hi))
    fast = MultiSegmentEKF(x0, (0, 1, 2), env.ekf_config, bounds=(lo, hi), compiled=True)
    for t in range(60):
        u = rng.uniform(-0.02, 0.02, (3, 3))
        q = np.clip(q + env.arm.dt_s * u, lo, hi)
        # every reading, some (each tracker missing at random) or none (every fifth step)
        ys = [
            ms.position(q, j, 1.0, env.arm.tendon_distance_m) + rng.normal(0, 0.005, 3) if t % 5 and rng.random() < 0.7 else None
            for j in range(3)
        ]
        for f in (plain, fast):
            f.predict(u)
            f.update(ys)
        # the first updates from P0 = 1 m² are ill-conditioned (about 1e6): two orders of the same sums
        # differ by about cond x eps, far below what a float32 observation shows
        np.testing.assert_allclose(fast.x, plain.x, rtol=1e-9)
        np.testing.assert_allclose(fast.P, plain.P, rtol=1e-8, atol=1e-20)


@pytest.mark.parametrize("segments", [2, 3])
@pytest.mark.parametrize("own_limit", [False, True])  # the distal segment's own, slower motor
def test_the_compiled_field_repels_as_the_numpy_field_with_spheres_beside_the_psps(segments, own_limit):
    from cc_rl.multi_segment.planner import planner_action_one, psp_points

    own = [None] * (segments - 1) + [{"max_tendon_speed_m_s": 0.008}] if own_limit else None
    env = MultiSegmentArmAvoidEnv(segments=segments, segment_arms=own)
    rng = np.random.default_rng(11)
    d = env.arm.tendon_distance_m
    repelled = saturated = 0
    for name in ("tuned", "paper", "tip-only"):
        planner = base_planner_config(name)
        psps = psp_points(segments, planner)
        for _ in range(60):
            q = rng.uniform(env.arm.tendon_min_m, env.arm.tendon_max_m, (segments, 3))
            goal = rng.uniform(-0.1, 0.2, 3)
            # spheres a few mm to a few cm from random PSPs: inside the influence distance or just outside it
            picks = rng.integers(0, len(psps), 3)
            centres = np.array([ms.position(q, psps[i][0], psps[i][1], d) for i in picks]) + rng.normal(0.0, 0.02, (3, 3))
            present = rng.random(3) < 0.8
            ref = planner_action(q, goal, centres, present, planner, env.arm)
            no_spheres = planner_action(q, goal, centres, np.zeros(3, bool), planner, env.arm)
            repelled += not np.allclose(ref, no_spheres, rtol=0, atol=1e-12)
            saturated += bool(np.isclose(np.max(np.abs(ref).reshape(-1) / env.arm.max_tendon_speed_m_s.reshape(-1)), 1.0, rtol=1e-12))
            np.testing.assert_allclose(planner_action_one(q, goal, centres, present, planner, env.arm), ref, rtol=1e-10, atol=1e-15)
    assert repelled > 60 and saturated > 10  # both branches were exercised


def test_residual_ppo_trains_on_the_arm_validates_resumes_and_is_evaluated(tmp_path, capsys):
    import json

    from stable_baselines3 import PPO

    from cc_rl.multi_segment.eval import _main as evaluate
    from cc_rl.multi_segment.train import _main as train

    out = tmp_path / "run"
    args = ["--segments", "2", "--n-envs", "2", "--eval-freq", "1024", "--eval-episodes", "2", "--save-freq", "1024", "--out", str(out)]
    assert train(["--steps", "1024", *args]) == 0
    assert train(["--steps", "1024", *args]) == 2  # a finished run is not overwritten
    assert "holds a finished run" in capsys.readouterr().err
    assert train(["--steps", "2048", "--resume", *args]) == 0
    assert PPO.load(out / "model.zip").num_timesteps == 2048
    assert [e["timesteps"] for e in json.loads((out / "evaluations.json").read_text())] == [1024, 2048]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["segments"] == 2 and cfg["hyperparams"]["zero_init_actor"] is True
    ev = tmp_path / "ev"
    assert (
        evaluate(["--policies", "", "--models", str(out / "best_model.zip"), "--scenarios", "random", "--episodes", "2", "--out", str(ev)])
        == 0
    )
    assert "| ppo-residual[random,best_model] | 1 |" in (ev / "summary.md").read_text()


def test_a_clip_shows_the_policies_side_by_side_on_one_test_episode(tmp_path):
    from PIL import Image

    from cc_rl.multi_segment.eval import write_clip

    path = tmp_path / "clip.gif"
    write_clip(path, ["still", "tuned"], 2, "middle-crossing", 0, every=8)
    im = Image.open(path)
    assert im.size == (640, 354) and im.n_frames >= 2  # two frames of 320 px and the caption lines


def test_an_ended_episode_asks_for_a_reset_and_nothing_moves():
    env = MultiSegmentArmAvoidEnv(segments=2, config={"task": {"max_episode_steps": 3}})
    env.reset(seed=0)
    for _ in range(3):
        *_, truncated, _ = env.step(np.zeros(6, np.float32))
    assert truncated
    q = env.true_tendon_lengths
    with pytest.raises(gym.error.ResetNeeded, match="the episode has ended"):
        env.step(np.zeros(6, np.float32))
    np.testing.assert_array_equal(env.true_tendon_lengths, q)
    env.reset(seed=1)
    env.step(np.zeros(6, np.float32))  # a new episode steps again


def test_the_residual_env_s_first_info_has_its_base_and_residual():
    env = gym.make(RESIDUAL, segments=2).unwrapped
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(info["base_action"].astype(np.float32), obs[obs_layout(2, 2, 3, True)["base_action"]])
    assert info["residual_action"].tolist() == [0.0] * 6
    _, _, _, _, step_info = env.step(np.zeros(6, np.float32))
    assert set(info) == set(step_info)


def test_the_paired_distance_is_the_distance_of_each_step_s_centres_to_that_step_s_polyline():
    rng = np.random.default_rng(1)
    points, centres = rng.normal(size=(5, 7, 3)), rng.normal(size=(5, 2, 3))
    paired = polyline_distance_paired(points, centres)
    np.testing.assert_array_equal(paired, np.stack([polyline_distance(points[t : t + 1], centres[t])[0] for t in range(5)]))
    with pytest.raises(ValueError, match="points must have shape"):
        polyline_distance_paired(points, centres[:4])


def test_bad_chain_points_and_scenario_ranges_are_refused():
    from cc_rl._nb.chain import points_jacobians

    q = np.full((2, 3), 0.1)
    with pytest.raises(ValueError, match="one segment index in \\[0, 1\\]"):
        points_jacobians(q, np.array([5]), np.array([1.0]), 0.0134)
    with pytest.raises(ValueError, match="one finite xi per point"):
        points_jacobians(q, np.array([0, 1]), np.array([1.0]), 0.0134)
    with pytest.raises(ValueError, match="ref_s must lie in \\[0, 1\\]"):
        mss.MultiSegmentScenario("x", "x", ref_s=(0.2, 1.5))


def test_the_evaluation_refuses_a_model_of_another_arm_before_it_starts(tmp_path, capsys):
    import json

    from cc_rl.multi_segment.eval import _main

    run = tmp_path / "run"
    run.mkdir()
    (run / "best_model.zip").write_bytes(b"not read")
    (run / "config.json").write_text(json.dumps({"scenario": "random", "seed": 0, "segments": 3}))
    with pytest.raises(SystemExit):
        _main(["--segments", "2", "--models", str(run / "best_model.zip"), "--out", str(tmp_path / "out")])
    assert "trained on an arm of 3 segments, not 2" in capsys.readouterr().err and not (tmp_path / "out").exists()
    with pytest.raises(SystemExit):
        _main(["--policies", "", "--out", str(tmp_path / "out")])
    assert "nothing to evaluate" in capsys.readouterr().err
