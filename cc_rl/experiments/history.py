"""Observation history: the last ``K`` observations as one flat vector, oldest first.

The convention is Stable-Baselines3's ``VecFrameStack`` (stacking on the last axis): after a reset the
history is zeros except the newest frame, so a policy trained on ``VecFrameStack(venv, K)`` runs
unchanged on :class:`ObservationHistory` single envs and on :class:`VectorObservationHistory` batched
envs, and the three give the same observations (``tests/test_history.py``). A frame never crosses an
episode boundary: at every reset, and at every autoreset of a batched env (``NEXT_STEP``: on the step
after the episode ended; ``SAME_STEP``: on the step that ended it), the env's history starts again.

========  =======================================================  ==========================
entries   what                                                      bounds
========  =======================================================  ==========================
0..D-1    the observation ``K - 1`` steps ago (zeros before the     the env's, repeated K times
          episode's start)
...       ...
(K-1)D..  the current observation
========  =======================================================  ==========================
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorWrapper


def _check(k: Any, space: Any) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"history length must be an int >= 1, got {k!r}")
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"observation history needs a flat Box observation, got {space}")
    if not (np.all(space.low <= 0) and np.all(space.high >= 0)):
        raise ValueError("observation history pads with zeros, which lie outside this observation space")
    return int(k)


def _stacked_space(space: spaces.Box, k: int) -> spaces.Box:
    return spaces.Box(np.tile(space.low, k), np.tile(space.high, k), dtype=np.float32)


class ObservationHistory(gym.Wrapper):
    """A single env's last ``k`` observations, flattened (module docstring). ``k = 1`` is the env itself."""

    def __init__(self, env: gym.Env, k: int) -> None:
        super().__init__(env)
        self.k = _check(k, env.observation_space)
        self.obs_dim = int(env.observation_space.shape[0])  # type: ignore[index]  # a flat Box (checked)
        self.observation_space = _stacked_space(env.observation_space, self.k)  # type: ignore[arg-type]
        self._stack = np.zeros(self.k * self.obs_dim, dtype=np.float32)

    def _push(self, obs: Any, start: bool) -> np.ndarray:
        d = self.obs_dim
        if start:
            self._stack[:] = 0.0
        else:
            self._stack[:-d] = self._stack[d:]
        self._stack[-d:] = obs
        return self._stack.copy()

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._push(obs, True), info

    def step(self, action: Any) -> Tuple[np.ndarray, Any, bool, bool, Dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._push(obs, False), reward, terminated, truncated, info


class VectorObservationHistory(VectorWrapper):
    """The same for a batched env (``gym.make_vec`` of a cc_rl id, or any VectorEnv with a flat Box and
    ``NEXT_STEP`` or ``SAME_STEP`` autoreset): each env's history restarts at its own (auto)resets."""

    def __init__(self, env: Any, k: int) -> None:
        super().__init__(env)
        self.k = _check(k, env.single_observation_space)
        mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"observation history supports NEXT_STEP and SAME_STEP autoreset, got {mode}")
        self.autoreset_mode = mode
        self.obs_dim = int(env.single_observation_space.shape[0])
        self.single_observation_space = _stacked_space(env.single_observation_space, self.k)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self._stack = np.zeros((self.num_envs, self.k * self.obs_dim), dtype=np.float32)
        self._ended = np.zeros(self.num_envs, dtype=bool)

    def _push(self, obs: np.ndarray, restart: np.ndarray) -> np.ndarray:
        d = self.obs_dim
        self._stack[:, :-d] = self._stack[:, d:]
        self._stack[restart] = 0.0
        self._stack[:, -d:] = obs
        return self._stack.copy()

    def reset(self, *, seed: Any = None, options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        mask = np.ones(self.num_envs, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            keep = self._stack.copy()
            out = self._push(obs, mask)
            self._stack[~mask] = keep[~mask]  # envs not reset keep their history as it was
            out[~mask] = keep[~mask]
        else:
            out = self._push(obs, mask)
        self._ended[mask] = False
        return out, info

    def step(self, actions: Any) -> Tuple[np.ndarray, Any, Any, Any, Dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        ended = np.logical_or(terminated, truncated)
        restart = self._ended if self.autoreset_mode == AutoresetMode.NEXT_STEP else ended
        out = self._push(obs, restart.copy())
        self._ended = ended
        return out, reward, terminated, truncated, info
