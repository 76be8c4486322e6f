"""The batched multi-segment arm: N arms stepped together are N single envs seeded ``s + i`` (their
numpy reference step, ``compiled=False``; the true
arm, the estimate, the rewards, the flags and the residual's base the same floats: the same compiled
EKF, chain, reward and field; the observation agrees before its float32 cast), across autoresets,
missing readings, a tracker subset, three segments and a mixed arm; the SB3 adapter is DummyVecEnv over
single envs; bad input is one line and changes nothing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode

import cc_rl
from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, MultiSegmentArmAvoidResidualEnv
from cc_rl.envs.multi_segment_vector import MultiSegmentArmAvoidResidualVectorEnv, MultiSegmentArmAvoidVectorEnv

DISTAL = {"tendon_distance_m": 0.010, "rest_length_m": 0.07, "tendon_min_m": 0.06, "tendon_max_m": 0.08, "max_tendon_speed_m_s": 0.012}
CASES = [
    (MultiSegmentArmAvoidVectorEnv, MultiSegmentArmAvoidEnv, {"segments": 2, "scenario": "random"}),
    (MultiSegmentArmAvoidResidualVectorEnv, MultiSegmentArmAvoidResidualEnv, {"segments": 2, "scenario": "middle-crossing"}),
    (MultiSegmentArmAvoidVectorEnv, MultiSegmentArmAvoidEnv, {"segments": 3, "scenario": "opposite-bends", "missing_reading_prob": 0.3}),
    (
        MultiSegmentArmAvoidResidualVectorEnv,
        MultiSegmentArmAvoidResidualEnv,
        {"segments": 2, "segment_arms": [None, DISTAL], "trackers": [1]},
    ),
]


def _assert_info(vinfo, i, sinfo):
    for k, v in sinfo.items():
        np.testing.assert_allclose(
            np.asarray(vinfo[k][i], dtype=np.float64), np.asarray(v, dtype=np.float64), rtol=1e-12, atol=1e-15, err_msg=k
        )
        assert vinfo["_" + k][i]


@pytest.mark.parametrize("seed", [1, 3])  # 3: three segments' nine-entry effort sums, where np.mean's order differs
@pytest.mark.parametrize("vec_cls, env_cls, kwargs", CASES)
def test_n_batched_arms_are_n_single_envs_seeded_s_plus_i_across_autoresets(vec_cls, env_cls, kwargs, seed):
    N, S = 5, kwargs["segments"]
    kw = dict(kwargs, max_episode_steps=40)  # short episodes: several autoresets
    venv, envs = vec_cls(N, **kw), [env_cls(compiled=False, **kw) for _ in range(N)]  # the numpy reference step
    obs, info = venv.reset(seed=7)
    for i, e in enumerate(envs):
        o, si = e.reset(seed=7 + i)
        np.testing.assert_array_equal(obs[i], o)
        _assert_info(info, i, si)
    rng, ended, resets = np.random.default_rng(seed), np.zeros(N, bool), 0
    for _ in range(130):
        a = rng.uniform(-1.3, 1.3, (N, 3 * S)).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(a)
        for i, e in enumerate(envs):
            if ended[i]:  # NEXT_STEP: this step resets env i and ignores its action
                o, si = e.reset()
                r, te, tr = 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, si = e.step(a[i])
            assert (float(rew[i]), bool(term[i]), bool(trunc[i])) == (r, te, tr)
            np.testing.assert_array_equal(venv.batch.q[i], e.true_tendon_lengths)
            np.testing.assert_array_equal(venv.batch.x[i], e.ekf.x.reshape(-1))
            np.testing.assert_array_equal(venv.batch.P[i], e.ekf.P)
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-6)
            _assert_info(info, i, si)
            if "base_action" in si:  # the base the residual was applied to, as a float64
                np.testing.assert_array_equal(info["base_action"][i], si["base_action"])
        ended = term | trunc
    assert resets >= N and isinstance(rew, np.ndarray) and rew.dtype == np.float64 and obs.dtype == np.float32


def test_make_vec_builds_the_batched_env_and_its_spaces_are_the_single_envs():
    venv = gym.make_vec(cc_rl.MULTI_SEGMENT_RESIDUAL_ENV_ID, num_envs=3, segments=3)
    assert isinstance(venv, MultiSegmentArmAvoidResidualVectorEnv)
    single = MultiSegmentArmAvoidResidualEnv(segments=3)
    assert venv.single_observation_space == single.observation_space and venv.single_action_space == single.action_space
    assert venv.observation_space.shape == (3,) + single.observation_space.shape
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)


def test_same_step_autoreset_returns_the_last_observation_in_final_obs_and_the_first_of_the_next_episode():
    N, kw = 4, {"segments": 2, "scenario": "random", "max_episode_steps": 60}
    venv = MultiSegmentArmAvoidResidualVectorEnv(N, autoreset_mode="SameStep", **kw)
    envs = [MultiSegmentArmAvoidResidualEnv(**kw) for _ in range(N)]
    venv.reset(seed=3)
    for i, e in enumerate(envs):
        e.reset(seed=3 + i)
    rng, partial = np.random.default_rng(4), 0
    for t in range(150):
        if t == 17:  # envs 0 and 2 start over: from now on they end on other steps than 1 and 3
            venv.reset(options={"reset_mask": np.array([True, False, True, False])})
            envs[0].reset()
            envs[2].reset()
        a = rng.uniform(-1, 1, (N, 6)).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(a)
        done = term | trunc
        partial += int(0 < done.sum() < N)
        if done.any():  # the ended envs, and only they, have a final observation and info
            assert info["_final_obs"].tolist() == done.tolist() and info["final_info"]["_cost"].tolist() == done.tolist()
        else:
            assert "final_obs" not in info
        for i, e in enumerate(envs):
            o, r, te, tr, si = e.step(a[i])
            assert (float(rew[i]), bool(term[i]), bool(trunc[i])) == (r, te, tr)
            if te or tr:
                np.testing.assert_allclose(info["final_obs"][i], o, rtol=1e-6, atol=1e-6)
                _assert_info(info["final_info"], i, si)
                o, _ = e.reset()
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-6)
    assert partial > 0


def test_a_reset_mask_resets_only_those_envs_and_an_episode_can_be_replayed():
    venv = MultiSegmentArmAvoidVectorEnv(3, segments=2)
    obs0, _ = venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((3, 6), np.float32))
    q_before = venv.batch.q.copy()
    ep1 = venv.episodes[1]
    obs, info = venv.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(venv.batch.q[[0, 2]], q_before[[0, 2]])
    assert not np.array_equal(venv.episodes[1].q_true0, ep1.q_true0) and venv.batch.t.tolist() == [5, 0, 5]
    assert info["_cost"].tolist() == [False, True, False]  # only the env reset reports, as SyncVectorEnv
    obs, info = venv.reset(options={"reset_mask": np.zeros(3, dtype=bool)})  # nothing to reset
    np.testing.assert_array_equal(venv.batch.q[[0, 2]], q_before[[0, 2]])
    assert venv.batch.t.tolist() == [5, 0, 5] and not info["_cost"].any()
    obs, _ = venv.reset(options={"episodes": [ep1, None, None], "reset_mask": np.array([True, False, False])})
    np.testing.assert_array_equal(obs[0], obs0[1])  # env 1's first episode, replayed in env 0


def test_the_sb3_adapter_is_dummyvecenv_over_single_envs():
    from stable_baselines3.common.env_util import make_vec_env

    from cc_rl.experiments.sb3_vec_env import MultiSegmentVecEnv

    N, kw = 4, {"segments": 2, "scenario": "random", "max_episode_steps": 30}
    fast = MultiSegmentVecEnv(N, **kw)
    slow = make_vec_env(lambda: MultiSegmentArmAvoidResidualEnv(compiled=False, **kw), n_envs=N, seed=5)
    fast.seed(5)
    np.testing.assert_allclose(fast.reset(), slow.reset(), rtol=1e-6, atol=1e-6)
    rng, episodes = np.random.default_rng(2), 0
    for _ in range(70):
        a = rng.uniform(-1, 1, (N, 6)).astype(np.float32)
        fo, fr, fd, fi = fast.step(a)
        so, sr, sd, si = slow.step(a)
        np.testing.assert_array_equal(fd, sd)
        np.testing.assert_allclose(fr, sr, rtol=1e-6)
        np.testing.assert_allclose(fo, so, rtol=1e-6, atol=1e-6)
        for i in np.flatnonzero(fd):
            np.testing.assert_allclose(fi[i]["terminal_observation"], si[i]["terminal_observation"], rtol=1e-6, atol=1e-6)
            assert fi[i]["TimeLimit.truncated"] == si[i]["TimeLimit.truncated"]
            assert fi[i]["episode"]["l"] == si[i]["episode"]["l"] and fi[i]["episode"]["r"] == pytest.approx(
                si[i]["episode"]["r"], rel=1e-5
            )
            episodes += 1
        for f, s in zip(fi, si):
            assert f["cost"] == float(s["cost"]) and f["is_success"] == bool(s["is_success"])
    assert episodes >= N


def test_bad_input_is_one_line_and_changes_nothing():
    with pytest.raises(ValueError, match="num_envs must be an int >= 1"):
        MultiSegmentArmAvoidVectorEnv(0, segments=2)
    with pytest.raises(ValueError, match="autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP"):
        MultiSegmentArmAvoidVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED, segments=2)
    with pytest.raises(ValueError, match="segments must be an int in"):
        MultiSegmentArmAvoidVectorEnv(2, segments=1)
    with pytest.raises(ValueError, match="compiled=False is the single env's numpy reference step"):
        MultiSegmentArmAvoidVectorEnv(2, segments=2, compiled=False)
    venv = MultiSegmentArmAvoidVectorEnv(2, segments=2)
    with pytest.raises(ResetNeeded, match="never reset"):
        venv.step(np.zeros((2, 6)))
    venv.reset(seed=0)
    q, x = venv.batch.q.copy(), venv.batch.x.copy()
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 6\)"):
        venv.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="actions must be finite"):
        venv.step(np.array([[0, 0, 0, 0, 0, 0], [0, np.nan, 0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": [True]})
    with pytest.raises(ValueError, match="unknown reset option"):
        venv.reset(options={"episode": None})
    other = MultiSegmentArmAvoidEnv(segments=3)
    other.reset(seed=0)
    with pytest.raises(ValueError, match="of another arm"):
        venv.reset(seed=123, options={"episodes": [other.episode, None]})
    mixed = MultiSegmentArmAvoidEnv(segments=2, segment_arms=[None, DISTAL])
    with pytest.raises(ValueError, match="leaves this arm's tendon limits"):
        mixed.reset(options={"episode": venv.episodes[0]})
    with pytest.raises(gym.error.Error, match="Seed must be greater or equal to zero"):
        venv.reset(seed=[5, -1])  # gymnasium's own refusal, before env 0 is reseeded
    np.testing.assert_array_equal(venv.batch.q, q)
    np.testing.assert_array_equal(venv.batch.x, x)
    twin = MultiSegmentArmAvoidVectorEnv(2, segments=2)
    twin.reset(seed=0)
    np.testing.assert_array_equal(venv.reset()[0], twin.reset()[0])  # the generators went on untouched


def test_residual_ppo_trains_to_the_same_parameters_on_the_batched_arms_as_on_dummyvecenv(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from cc_rl.multi_segment.train import train

    for v, steps in (("batch", 2048), ("dummy", 2048), ("untrained", 0)):
        train(tmp_path / v, 2, "random", 0, steps, n_envs=4, eval_freq=10**9, save_freq=10**9, vec_env="dummy" if v == "untrained" else v)
    a, b, init = (PPO.load(tmp_path / v / "model.zip").policy.state_dict() for v in ("batch", "dummy", "untrained"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], init[k]) for k in a)  # and they did learn something


def test_the_sb3_adapter_replays_episodes_given_by_set_options_and_fills_reset_infos():
    from cc_rl.experiments.sb3_vec_env import MultiSegmentVecEnv

    vec = MultiSegmentVecEnv(2, segments=2, max_episode_steps=20)
    vec.seed(0)
    first = vec.reset()
    ep = vec.venv.episodes[1]
    assert set(vec.reset_infos[0]) >= {"cost", "tip_error_m", "base_action"}
    vec.set_options([{"episode": ep}, {}])
    again = vec.reset()
    np.testing.assert_array_equal(again[0], first[1])  # env 1's episode, replayed in env 0
    vec.set_options({"episodes": [ep, None]})
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['episodes'\]; valid: episode"):
        vec.reset()


def test_the_batch_refuses_a_step_its_kernels_would_take_out_of_range():
    venv = MultiSegmentArmAvoidResidualVectorEnv(2, segments=2, max_episode_steps=3)
    venv.reset(seed=0)
    b = venv.batch
    with pytest.raises(ValueError, match=r"actions must have shape \(1, 6\)"):
        b.step(np.zeros((2, 6)), np.array([0]))
    with pytest.raises(ValueError, match="rows must be indices of the 2 envs"):
        b.step(np.zeros((1, 6)), np.array([2]))
    for _ in range(3):
        b.step(np.zeros((2, 6)))
    q = b.q.copy()
    with pytest.raises(ValueError, match=r"env\(s\) \[0, 1\] ended their episode \(3 steps\)"):
        b.step(np.zeros((2, 6)))
    np.testing.assert_array_equal(b.q, q)
