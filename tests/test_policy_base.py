"""The residual env on a policy base (an MPC by name, a saved direct model): a zero residual is the
base exactly, the SB3 adapter gives what single envs give, privileged or foreign bases are refused."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO

from cc_rl import ENV_ID, RESIDUAL_ENV_ID
from cc_rl.experiments.sb3_vec_env import PolicyBaseVecEnv, make_sb3_vec_env
from cc_rl.policies import make_policy
from cc_rl.policies.inference import FixedOrderPolicy

SHORT = {"task": {"max_episode_steps": 30}}
FAST_MPC = "mpc:horizon_steps=16:blocks=4:samples=24:iterations=2:elites=4"


def _direct_model(tmp_path, name="student"):
    """A small random PPO policy of the direct env, saved as train.py saves one (zip + metadata)."""
    env = gym.make(ENV_ID)
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": [16]}, seed=0, device="cpu")
    path = tmp_path / f"{name}.zip"
    model.save(path)
    meta = {"algo": "ppo", "residual": False, "env_id": ENV_ID, "observation_shape": list(env.observation_space.shape)}
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path, model


def _zero_residual_matches_base(base_name, policy, scenario="paper-body", seed=3, steps=60):
    """Step the residual env with r = 0 beside the direct env driven by ``policy``: the same episode."""
    res = gym.make(RESIDUAL_ENV_ID, base_planner=base_name, scenario=scenario)
    direct = gym.make(ENV_ID, scenario=scenario)
    o, info = res.reset(seed=seed)
    od, _ = direct.reset(seed=seed)
    assert res.observation_space.shape == (direct.observation_space.shape[0] + 3,)
    start = np.array([True])
    for k in range(steps):
        a, _ = policy.predict(od[None], episode_start=start) if hasattr(policy, "searches") else policy.predict(od[None])
        start = np.array([False])
        np.testing.assert_array_equal(o[:-3], od)
        np.testing.assert_array_equal(o[-3:], np.asarray(a[0], dtype=np.float32), err_msg=f"step {k}: the base in the observation")
        o, r, term, trunc, info = res.step(np.zeros(3))
        od, rd, termd, truncd, infod = direct.step(a[0])
        assert (r, term, trunc) == (rd, termd, truncd)
        np.testing.assert_array_equal(info["applied_action"], infod["applied_action"])
        np.testing.assert_array_equal(info["base_action"], np.asarray(a[0], dtype=np.float64))
        if term or trunc:
            break
    assert res.observation_space.contains(o)


def test_a_zero_residual_on_the_mpc_is_the_mpc_baseline():
    _zero_residual_matches_base(FAST_MPC, make_policy(FAST_MPC, env=gym.make(ENV_ID)))


def test_a_zero_residual_on_the_safety_filter_is_the_filter_baseline():
    _zero_residual_matches_base("tuned+cbf", make_policy("tuned+cbf", env=gym.make(ENV_ID)), scenario="random", seed=5)


def test_a_zero_residual_on_a_saved_direct_model_is_that_model(tmp_path):
    path, model = _direct_model(tmp_path)
    _zero_residual_matches_base(str(path), FixedOrderPolicy(model), steps=40)


def test_the_residual_moves_the_applied_action_from_the_base():
    env = gym.make(RESIDUAL_ENV_ID, base_planner=FAST_MPC, scenario="random")
    o, _ = env.reset(seed=1)
    base = o[-3:].astype(np.float64)
    r = np.array([0.1, -0.2, 5.0])  # the last entry is clipped to 1
    _, _, _, _, info = env.step(r)
    np.testing.assert_allclose(info["applied_action"], np.clip(base + 2.0 * np.clip(r, -1, 1), -1, 1))
    np.testing.assert_array_equal(info["residual_action"], np.clip(r, -1, 1))


@pytest.mark.parametrize("base, extra", [(FAST_MPC, {}), ("tuned+cbf", {"shield": True})], ids=["mpc", "shielded-filter"])
def test_the_sb3_adapter_on_a_policy_base_equals_single_envs_across_autoresets(base, extra):
    n, seed = 3, 11
    vec = make_sb3_vec_env(RESIDUAL_ENV_ID, n_envs=n, seed=seed, scenario="random", base_planner=base, config=SHORT, **extra)
    assert isinstance(vec, PolicyBaseVecEnv) and vec.base.shielded == bool(extra)
    singles = [gym.make(RESIDUAL_ENV_ID, base_planner=base, scenario="random", config=SHORT, **extra) for _ in range(n)]
    obs = vec.reset()
    ref = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(70):  # episodes of 30 steps: two autoresets per env
        r = rng.uniform(-0.3, 0.3, (n, 3)) * (3.0 if extra else 1.0)  # (large residuals: the shield acts)
        obs, rew, done, infos = vec.step(r)
        for i, e in enumerate(singles):
            o, ri, term, trunc, _ = e.step(r[i])
            assert rew[i] == np.float32(ri)
            assert done[i] == (term or trunc)
            if term or trunc:
                ended += 1
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                o, _ = e.reset()
            np.testing.assert_array_equal(obs[i], o)
    assert ended >= 2 * n


def test_check_env_passes_on_a_policy_base(tmp_path):
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(RESIDUAL_ENV_ID, base_planner=FAST_MPC).unwrapped, skip_render_check=True)


@pytest.mark.parametrize(
    "base, words",
    [
        ("mpc-oracle", "privileged"),
        ("oracle", "privileged"),
        ("mpc:horizon=3", "horizon"),
        ("missing_student.zip", "not found"),
        ("tuned+cbf:rate=3", "is not KEY=VALUE"),
        ("zero+cbf", "not a safety filter's name"),
    ],
)
def test_bad_bases_are_one_line_errors(base, words):
    with pytest.raises(ValueError, match=words):
        gym.make(RESIDUAL_ENV_ID, base_planner=base)


def test_a_base_zip_of_the_residual_env_or_with_a_history_is_refused(tmp_path):
    path, _ = _direct_model(tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta["observation_shape"]  # (checked too: the refusal here is the env's, not the layout's)
    path.with_suffix(".json").write_text(json.dumps(dict(meta, env_id=RESIDUAL_ENV_ID, residual=True)))
    with pytest.raises(ValueError, match="a base must be a policy of the direct env"):
        gym.make(RESIDUAL_ENV_ID, base_planner=str(path))
    path.with_suffix(".json").write_text(json.dumps(dict(meta, history=4)))
    with pytest.raises(ValueError, match="history"):
        gym.make(RESIDUAL_ENV_ID, base_planner=str(path))


def test_a_base_zip_of_another_observation_layout_is_refused(tmp_path):
    path, _ = _direct_model(tmp_path)
    with pytest.raises(ValueError, match="another observation layout"):
        gym.make(RESIDUAL_ENV_ID, base_planner=str(path), max_obstacles=4)


def test_the_gymnasium_vector_env_says_where_a_policy_base_runs():
    with pytest.raises(ValueError, match="make_sb3_vec_env"):
        gym.make_vec(RESIDUAL_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", base_planner="mpc")


def test_a_non_finite_residual_leaves_the_state_untouched():
    env = gym.make(RESIDUAL_ENV_ID, base_planner=FAST_MPC)
    o, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    o2, *_ = env.step(np.zeros(3))
    ref = gym.make(RESIDUAL_ENV_ID, base_planner=FAST_MPC)
    ref.reset(seed=0)
    np.testing.assert_array_equal(o2, ref.step(np.zeros(3))[0])


def test_a_shield_projects_the_agents_action_onto_the_filters_safe_set_and_a_zero_residual_is_the_filter():
    from cc_rl.envs.layout import decode_observation
    from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidResidualEnv
    from cc_rl.policies.cbf import RELAXED, barrier_constraints

    kw = dict(scenario="paper-body", base_planner="tuned+cbf", reward_mode="constrained")
    plain, shielded = TendonArmAvoidResidualEnv(**kw), TendonArmAvoidResidualEnv(shield=True, **kw)
    o_p, _ = plain.reset(seed=3)
    o_s, _ = shielded.reset(seed=3)
    push, acted = np.zeros(3), 0
    for t in range(120):
        # a zero residual: the shield changes nothing (the filter's action already keeps its conditions)
        if t < 40:
            _, _, _, _, ip = plain.step(np.zeros(3, np.float32))
            o_s, _, _, _, info = shielded.step(np.zeros(3, np.float32))
            np.testing.assert_allclose(info["applied_action"], ip["applied_action"], atol=1e-9)
            continue
        # then a residual that drives the arm hard: the applied action keeps the barrier condition of the
        # observation it was chosen on, as the filter's own action does
        dec = decode_observation(o_s[None, :-3], shielded.arm, shielded.sim.max_obstacles)
        _, A, b = barrier_constraints(dec, shielded.arm, shielded.policy_base.policy.config)
        push = np.array([1.0, -1.0, -1.0]) if t % 40 < 20 else np.array([-1.0, 1.0, 1.0])
        o_s, _, terminated, truncated, info = shielded.step(push.astype(np.float32))
        a = info["applied_action"]
        acted += not np.allclose(a, np.clip(info["base_action"] + 2.0 * push, -1.0, 1.0))
        if shielded.policy_base.policy.last_status[0] != RELAXED:  # a step where no action keeps them all is relaxed
            assert np.all(A[0] @ a >= b[0] - 1e-9)
        if terminated or truncated:
            break


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"shield": True, "base_planner": "tuned"}, "safety-filter base"),
        ({"shield": "yes", "base_planner": "tuned+cbf"}, "shield must be True or False"),
    ],
)
def test_a_shield_needs_a_filter_base_and_a_bool(kwargs, message):
    from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidResidualEnv

    with pytest.raises(ValueError, match=message):
        TendonArmAvoidResidualEnv(**kwargs)
