"""cc_rl.experiments.sb3_vec_env: SB3 VecEnv over the batched env equals DummyVecEnv over single envs; PPO trains."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

import cc_rl  # noqa: F401
from cc_rl.experiments.sb3_vec_env import CCRLVecEnv, make_sb3_vec_env

ENV_ID = "cc_rl/TendonArmAvoid-v1"
RES_ID = "cc_rl/TendonArmAvoidResidual-v1"
KW = dict(scenario="random", config={"task": {"max_episode_steps": 60}})


@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_adapter_equals_dummy_vec_env_over_monitored_single_envs(env_id):
    n, seed = 4, 7
    ref = make_vec_env(lambda: gym.make(env_id, **KW), n_envs=n, seed=seed, vec_env_cls=DummyVecEnv)
    vec = make_sb3_vec_env(env_id, n_envs=n, seed=seed, **KW)
    o1, o2 = ref.reset(), vec.reset()
    np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-9)
    rng = np.random.default_rng(0)
    n_done = n_term = 0
    for _t in range(200):
        a = rng.uniform(-1.2, 1.2, (n, 3)).astype(np.float32)
        r1, r2 = ref.step(a), vec.step(a)
        np.testing.assert_allclose(r1[0], r2[0], rtol=0, atol=1e-9)
        assert r2[1].dtype == np.float32
        np.testing.assert_allclose(r1[1], r2[1], rtol=0, atol=1e-6)
        np.testing.assert_array_equal(r1[2], r2[2])
        for i1, i2 in zip(r1[3], r2[3]):
            assert i1["cost"] == i2["cost"] and i1["is_success"] == i2["is_success"]
            assert type(i2["cost"]) is float and type(i2["is_success"]) is bool
            assert ("terminal_observation" in i1) == ("terminal_observation" in i2)
            if "terminal_observation" in i2:
                n_done += 1
                n_term += not i2["TimeLimit.truncated"]
                np.testing.assert_allclose(i1["terminal_observation"], i2["terminal_observation"], rtol=0, atol=1e-9)
                assert i1["TimeLimit.truncated"] == i2["TimeLimit.truncated"]
                assert i1["episode"]["l"] == i2["episode"]["l"]
                assert abs(i1["episode"]["r"] - i2["episode"]["r"]) < 1e-5  # Monitor rounds to 6 decimals
    assert n_done >= 8 and n_term >= (1 if env_id == ENV_ID else 0)  # the planner base avoids most collisions


def test_adapter_trains_ppo_for_a_few_hundred_steps():
    vec = make_sb3_vec_env(ENV_ID, n_envs=8, seed=0, **KW)
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    assert len(model.ep_info_buffer) > 0  # episode statistics reached SB3's logger
    act, _ = model.predict(vec.reset(), deterministic=True)
    assert act.shape == (8, 3)


def test_vec_monitor_over_adapter():
    vec = VecMonitor(make_sb3_vec_env(ENV_ID, n_envs=3, seed=1, monitor=False, **KW))
    vec.reset()
    eps = []
    for _ in range(70):
        _, _, dones, infos = vec.step(np.zeros((3, 3)))
        eps += [i["episode"] for i, d in zip(infos, dones) if d]
    assert len(eps) == 3 and all(e["l"] == 60 for e in eps)


def test_minimal_vec_env_api():
    vec = make_sb3_vec_env(RES_ID, n_envs=3, info_keys="all", **KW)
    assert isinstance(vec, CCRLVecEnv)
    vec.seed(3)
    obs = vec.reset()
    assert obs.shape == (3, vec.observation_space.shape[0])
    assert vec.env_is_wrapped(gym.Wrapper) == [False] * 3
    # it monitors (info["episode"]) as SB3's Monitor does, so evaluate_policy need not warn; without monitor it does not
    from stable_baselines3.common.monitor import Monitor

    assert vec.env_is_wrapped(Monitor) == [True] * 3 and vec.env_is_wrapped(Monitor, indices=[2]) == [True]
    assert make_sb3_vec_env(RES_ID, n_envs=2, monitor=False, **KW).env_is_wrapped(Monitor) == [False, False]
    assert vec.get_attr("num_envs") == [3, 3, 3]
    assert vec.get_attr("render_mode", indices=[0]) == [None]
    vec.set_attr("render_env_indices", [0])
    assert vec.env_method("reset_index", 1, indices=[1]) == [None]
    _, _, _, infos = vec.step(np.zeros((3, 3)))
    assert {"base_action", "residual_action", "clearance_m"} <= set(infos[0])
    with pytest.raises(ValueError):
        make_sb3_vec_env(ENV_ID, n_envs=2, info_keys=("nope",))
    with pytest.raises(ValueError):
        make_sb3_vec_env("Pendulum-v1", n_envs=2)
    # seeding: same seed -> same episodes
    a = make_sb3_vec_env(ENV_ID, n_envs=2, seed=5, **KW).reset()
    b = make_sb3_vec_env(ENV_ID, n_envs=2, seed=5, **KW).reset()
    np.testing.assert_array_equal(a, b)


def test_pickled_adapter_steps_like_the_original_on_its_own_buffers():
    import pickle

    a = make_sb3_vec_env("cc_rl/TendonArmAvoid-v1", n_envs=3, seed=2, scenario="random", max_episode_steps=25)
    a.reset()
    a.step(np.zeros((3, 3), dtype=np.float32))
    b = pickle.loads(pickle.dumps(a))
    state = b.sim.step_all_args()[0]  # the kernels' state over b's own sim buffers, not the original's
    assert b._collect_args[1] is state and state is not a.sim.step_all_args()[0] and b._collect_args[0] is b._actions
    rng = np.random.default_rng(0)
    for _ in range(40):  # through episode ends and resets
        act = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:3], rb[:3]):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="not finite"):
        b.step(np.full((3, 3), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        b.step(np.zeros((2, 3), dtype=np.float32))


def test_sb3_evaluate_policy_reads_the_adapters_episodes_without_a_warning():
    import warnings

    from stable_baselines3.common.evaluation import evaluate_policy

    from cc_rl.policies import make_policy

    vec = make_sb3_vec_env(ENV_ID, n_envs=2, seed=0, **KW)
    tuned = make_policy("tuned", gym.make(ENV_ID, **KW))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 warns when it cannot find a Monitor
        returns, lengths = evaluate_policy(tuned, vec, n_eval_episodes=2, return_episode_rewards=True)
    assert len(returns) == 2 and all(0 < n <= 60 for n in lengths)
