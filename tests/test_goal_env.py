"""The goal-conditioned variants (cc_rl.envs.goal): the task's episodes in a Dict observation, a reward
that compute_reward reproduces float for float on single steps and on batches, the task's reward
formula checked against the compiled step's, no hidden truth in the goals, and HER on it."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

from cc_rl import GOAL_ENV_ID, GOAL_RESIDUAL_ENV_ID
from cc_rl.envs.goal import GOAL_OBS_KEYS, TendonArmAvoidGoalEnv, TendonArmAvoidGoalResidualEnv, goal_observation
from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv
from cc_rl.policies import make_policy
from cc_rl.reference import kinematics


def _formula(task, e, applied, collided):
    """The task's reward (its docstring) from a tip error ``e`` (m): the independent check."""
    pen = task.collision_penalty if task.reward_mode == "penalty" else 0.0
    return -(
        task.distance_weight * min(e / task.distance_scale_m, 1.0)
        + task.goal_weight * (e >= task.goal_tolerance_m)
        + task.effort_weight * np.mean(np.asarray(applied) ** 2)
    ) - pen * float(collided)


def _episode(env, seed, policy=None, steps=400):
    obs, info = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = env.action_space.sample() if policy is None else policy(obs)
        nxt, r, term, trunc, info = env.step(a)
        out.append((a, nxt, r, term, trunc, info))
        if term or trunc:
            break
    return obs, out


@pytest.mark.parametrize("cls", [TendonArmAvoidGoalEnv, TendonArmAvoidGoalResidualEnv])
def test_the_checkers_pass_and_the_spaces_are_float32_goal_dicts(cls):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = cls(scenario="random")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
    space = env.observation_space
    assert set(space.spaces) == set(GOAL_OBS_KEYS) == {"observation", "achieved_goal", "desired_goal"}
    assert all(s.dtype == np.float32 for s in space.spaces.values()) and space["achieved_goal"].shape == (3,)
    assert gym.make(GOAL_ENV_ID).unwrapped.__class__ is TendonArmAvoidGoalEnv
    assert gym.make(GOAL_RESIDUAL_ENV_ID).unwrapped.__class__ is TendonArmAvoidGoalResidualEnv


@pytest.mark.parametrize(
    "goal_cls, task_cls", [(TendonArmAvoidGoalEnv, TendonArmAvoidEnv), (TendonArmAvoidGoalResidualEnv, TendonArmAvoidResidualEnv)]
)
def test_the_episodes_are_the_tasks_and_its_reward_is_in_the_info(goal_cls, task_cls):
    goal, task = goal_cls(scenario="random"), task_cls(scenario="random")
    rng = np.random.default_rng(0)
    g_obs, _ = goal.reset(seed=11)
    t_obs, _ = task.reset(seed=11)
    assert g_obs["observation"].tobytes() == t_obs.tobytes()
    for _ in range(200):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        g_obs, _, g_term, g_trunc, g_info = goal.step(a)
        t_obs, t_r, t_term, t_trunc, t_info = task.step(a)
        assert g_obs["observation"].tobytes() == t_obs.tobytes() and (g_term, g_trunc) == (t_term, t_trunc)
        assert all(v.tobytes() == g_obs[k].tobytes() for k, v in goal_observation(t_obs).items())  # a task policy's view
        assert g_info["task_reward"] == t_r and g_info["tip_error_m"] == t_info["tip_error_m"]
        if t_term or t_trunc:
            break


@pytest.mark.parametrize("mode", ["penalty", "constrained"])
def test_the_reward_is_the_tasks_formula_on_the_estimated_tip_and_compute_reward_reproduces_it(mode):
    env = TendonArmAvoidGoalEnv(scenario="paper-tip", reward_mode=mode)
    field = make_policy("paper", env.task_env)  # collides on paper-tip: the collision term is exercised
    task = env.task_env.task
    _, steps = _episode(env, 3, lambda o: field.predict(o["observation"])[0])
    assert any(info["collided"] for *_, info in steps)
    for _, obs, r, _, _, info in steps:
        # the formula against the compiled step's own reward, on the true tip error
        assert info["task_reward"] == pytest.approx(_formula(task, info["tip_error_m"], info["applied_action"], info["collided"]), abs=1e-9)
        e_hat = float(np.linalg.norm(obs["achieved_goal"].astype(np.float64) - obs["desired_goal"]))
        assert r == pytest.approx(_formula(task, e_hat, info["applied_action"], info["collided"]), abs=1e-12)
        assert isinstance(r, float) and r == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    # a batch, as HER asks it: the same floats; and relabelled with the goal reached, no goal terms
    ag = np.stack([s[1]["achieved_goal"] for s in steps])
    dg = np.stack([s[1]["desired_goal"] for s in steps])
    infos = np.array([s[5] for s in steps], dtype=object)
    batch = env.compute_reward(ag, dg, infos)
    assert batch.shape == (len(steps),) and batch.tolist() == [s[2] for s in steps]
    reached = env.compute_reward(ag, ag, infos)
    want = [_formula(task, 0.0, i["applied_action"], i["collided"]) for i in infos]
    np.testing.assert_allclose(reached, want, atol=1e-12)


def test_the_achieved_goal_is_the_estimated_tip_not_the_hidden_true_one():
    env = TendonArmAvoidGoalEnv(scenario="transient")  # the EKF starts far off
    sim, arm = env.task_env.sim, env.task_env.arm
    obs, _ = env.reset(seed=5)
    gaps = []
    for _ in range(40):
        est_tip = kinematics.position(sim.q_hat[0], 1.0, arm.tendon_distance_m)
        np.testing.assert_allclose(obs["achieved_goal"], est_tip, atol=1e-7)  # float32 of the estimate
        np.testing.assert_allclose(obs["desired_goal"], sim.goal[0], atol=1e-7)
        obs, _, term, trunc, info = env.step(np.zeros(3, np.float32))
        e_hat = np.linalg.norm(obs["achieved_goal"].astype(np.float64) - obs["desired_goal"])
        gap = abs(e_hat - info["tip_error_m"])
        assert gap <= info["est_tip_error_m"] + 1e-6  # the triangle inequality through the true tip
        gaps.append(gap)
        if term or trunc:
            break
    assert max(gaps) > 0.002  # the estimate's error is not the truth's (mm off, while the EKF converges)


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.zeros((2, 3)), np.zeros((3, 3)), [{}, {}]), "must both be"),
        ((np.zeros((2, 3)), np.zeros((2, 3)), [{"collided": False}]), "one info dict per row"),
        ((np.zeros(3), np.zeros(3), {"collided": False}), "needs 'applied_action' and 'collided'"),
        ((np.zeros((2, 3)), np.zeros((2, 3)), [{}, {}]), "copy_info_dict=True"),  # SB3's HER buffer by default
        ((np.full(3, np.nan), np.zeros(3), {"collided": False, "applied_action": np.zeros(3)}), "must be finite"),
    ],
)
def test_compute_reward_refuses_bad_input_naming_it(args, message):
    with pytest.raises(ValueError, match=message):
        TendonArmAvoidGoalEnv().compute_reward(*args)


def test_sb3_her_with_sac_trains_and_its_relabelled_rewards_are_compute_rewards():
    from stable_baselines3 import SAC, HerReplayBuffer

    env = gym.make(GOAL_ENV_ID, scenario="paper-tip", config={"task": {"max_episode_steps": 50}})  # episodes end before sampling
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True),
        learning_starts=100,
        batch_size=32,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
    )
    model.learn(300)
    calls = []
    inner = env.unwrapped
    original = inner.compute_reward

    def recording(achieved_goal, desired_goal, info):
        out = original(achieved_goal, desired_goal, info)
        calls.append((np.asarray(achieved_goal).shape, out))
        return out

    inner.compute_reward = recording
    sample = model.replay_buffer.sample(64)
    ((shape, rewards),) = calls  # the relabelled part of the batch, one batched call
    n_virtual = shape[0]
    assert shape == (n_virtual, 3) and 0 < n_virtual < 64  # her_ratio = 4 / 5 of the batch
    np.testing.assert_array_equal(sample.rewards.numpy()[-n_virtual:, 0], rewards.astype(np.float32))


def test_the_her_comparison_writes_both_arms_keeps_finished_runs_and_refuses_bad_input(tmp_path, capsys):
    from cc_rl.experiments import her

    out = tmp_path / "her"
    first = []
    rep = her.compare("paper-tip", [0], 300, 2, out, "test", log=first.append)  # learning starts after: plumbing only
    assert sum("/300 steps" in m for m in first) == 2 * 10  # progress every 10 % of each run
    assert [(r["variant"], r["seed"]) for r in rep["runs"]] == [("sac+her", 0), ("sac", 0)]
    assert all(0 <= r["success_rate"] <= 1 and r["episodes"] == 2 for r in rep["runs"])
    assert (out / "sac+her_seed0" / "model.zip").exists() and "| sac+her | 0 |" in (out / "report.md").read_text()
    logs = []
    again = her.compare("paper-tip", [0], 300, 2, out, "test", log=logs.append)
    assert again["runs"] == rep["runs"] and all("kept" in m for m in logs)
    for argv, message in [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--seeds", "a"], "--seeds must be a comma list of ints"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--torch-threads", "0"], "--torch-threads must be >= 1"),
    ]:
        assert her.main([*argv, "--out", str(tmp_path / "bad")]) == 2
        assert message in capsys.readouterr().err and not (tmp_path / "bad").exists()
