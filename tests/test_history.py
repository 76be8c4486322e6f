"""Observation history: the last K frames oldest first, zeros before the episode's start, never two
episodes mixed, the same for single envs, batched envs (both autoreset modes) and SB3's VecFrameStack."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

from cc_rl import ENV_ID
from cc_rl.experiments.history import ObservationHistory, VectorObservationHistory

K, STEPS = 4, 600


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (STEPS, n, 3)).astype(np.float32)


def _reference_history(frames, k=K):
    """The stacked observation after ``frames`` (this episode's observations so far)."""
    d = frames[0].shape[0]
    out = np.zeros(k * d, dtype=np.float32)
    last = frames[-k:]
    out[(k - len(last)) * d :] = np.concatenate(last)
    return out


def test_single_env_history_is_the_episodes_last_k_observations_and_restarts_at_every_reset():
    raw, env = gym.make(ENV_ID, scenario="random"), ObservationHistory(gym.make(ENV_ID, scenario="random"), K)
    assert env.observation_space.shape == (K * raw.observation_space.shape[0],) and env.observation_space.dtype == np.float32
    o, _ = raw.reset(seed=3)
    h, _ = env.reset(seed=3)
    frames, resets = [o], 0
    np.testing.assert_array_equal(h, _reference_history(frames))
    for a in _actions(1)[:, 0]:
        o, _, term, trunc, _ = raw.step(a)
        h, _, term2, trunc2, _ = env.step(a)
        frames.append(o)
        np.testing.assert_array_equal(h, _reference_history(frames))
        assert (term, trunc) == (term2, trunc2)
        if term or trunc:
            o, _ = raw.reset()
            h, _ = env.reset()
            frames, resets = [o], resets + 1
            np.testing.assert_array_equal(h, _reference_history(frames))  # nothing of the last episode
    assert resets >= 2, resets  # random actions collide: several episodes were crossed


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_batched_history_equals_single_envs_across_autoresets(mode):
    n = 3
    venv = VectorObservationHistory(gym.make_vec(ENV_ID, num_envs=n, scenario="random", autoreset_mode=mode), K)
    singles = [ObservationHistory(gym.make(ENV_ID, scenario="random"), K) for _ in range(n)]
    hv, _ = venv.reset(seed=10)
    want = np.stack([s.reset(seed=10 + i)[0] for i, s in enumerate(singles)])
    np.testing.assert_array_equal(hv, want)
    pending = np.zeros(n, dtype=bool)  # NEXT_STEP: this env resets on this step
    autoresets = 0
    for a in _actions(n, 1):
        hv, _, term, trunc, _ = venv.step(a)
        for i, s in enumerate(singles):
            if pending[i]:
                want[i] = s.reset()[0]
                autoresets += 1
                continue
            o, _, t, tr, _ = s.step(a[i])
            want[i] = o
            if t or tr:
                assert term[i] == t and trunc[i] == tr
                if mode == AutoresetMode.SAME_STEP:
                    want[i] = s.reset()[0]
                    autoresets += 1
        pending = np.logical_or(term, trunc) if mode == AutoresetMode.NEXT_STEP else pending
        np.testing.assert_array_equal(hv, want)
    assert autoresets >= 3


def test_the_convention_is_sb3_vecframestack():
    base = gym.make(ENV_ID, scenario="paper-body")
    stacked = VecFrameStack(DummyVecEnv([lambda: base]), K)  # SB3 resets at done and returns the new episode's obs
    env = ObservationHistory(gym.make(ENV_ID, scenario="paper-body"), K)
    stacked.seed(5)
    got = stacked.reset()
    want, _ = env.reset(seed=5)
    np.testing.assert_array_equal(got[0], want)
    for a in _actions(1, 2)[:, 0]:
        got, _, done, _ = stacked.step(a[None])
        want, _, t, tr, _ = env.step(a)
        if t or tr:
            assert done[0]
            want, _ = env.reset()
        np.testing.assert_array_equal(got[0], want)


@pytest.mark.parametrize("k", [0, -1, 1.5, True, "3"])
def test_a_history_length_below_1_or_not_an_int_is_refused_by_name(k):
    with pytest.raises(ValueError, match="history length must be an int >= 1"):
        ObservationHistory(gym.make(ENV_ID), k)
    with pytest.raises(ValueError, match="history length must be an int >= 1"):
        VectorObservationHistory(gym.make_vec(ENV_ID, num_envs=2), k)
