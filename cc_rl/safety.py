"""The Safety-Gymnasium step API for cc_rl: ``(obs, reward, cost, terminated, truncated, info)``.

Safe-RL code (Safety-Gymnasium, OmniSafe) steps environments as a 6-tuple with the constraint cost
beside the reward. cc_rl's envs already put the cost in ``info["cost"]`` (1.0 on a step whose true
body collides, else 0.0); these wrappers move it into the tuple and back, under Safety-Gymnasium's
own wrapper names:

==================================  ==========================================================
:class:`Gymnasium2SafetyGymnasium`  single env, 5-tuple -> 6-tuple (``cost = info["cost"]``)
:class:`SafetyGymnasium2Gymnasium`  single env, 6-tuple -> 5-tuple (``info["cost"] = cost``)
:class:`Gymnasium2SafetyGymnasiumVector` / :class:`SafetyGymnasium2GymnasiumVector`
                                    the same for vector envs (``cost`` of shape ``(num_envs,)``)
==================================  ==========================================================

A CleanRL-style safe-RL loop on :func:`make_vec` needs no other Safety-Gymnasium wrapper: the batched
env autoresets, truncates itself, takes actions in [-1, 1] and scales its observations by fixed
constants; :class:`SafeNormalizeReward` and :class:`SafeNormalizeCost` are the two normalisers
(Gymnasium's ``NormalizeReward`` on the 6-tuple's reward or cost).

:func:`make` and :func:`make_vec` build a cc_rl id with the 6-tuple step and, unless told otherwise,
``reward_mode="constrained"``: a collision neither ends the episode nor pays a penalty, so the cost
is the only safety signal (each colliding step costs 1; an episode's cost is its number of colliding
steps, at most ``max_episode_steps``)::

    import cc_rl.safety
    env = cc_rl.safety.make("cc_rl/TendonArmAvoidResidual-v1", scenario="random")
    obs, info = env.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Optional, SupportsFloat, Tuple

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv, VectorWrapper

__all__ = [
    "Gymnasium2SafetyGymnasium",
    "SafetyGymnasium2Gymnasium",
    "Gymnasium2SafetyGymnasiumVector",
    "SafetyGymnasium2GymnasiumVector",
    "SafeNormalizeReward",
    "SafeNormalizeCost",
    "make",
    "make_vec",
]


def _cost_of(info: Mapping[str, Any]) -> Any:
    if "cost" not in info:
        raise ValueError(f"the env gives no info['cost'] (info keys: {sorted(info)}); the Safety-Gymnasium step needs one")
    return info["cost"]


class Gymnasium2SafetyGymnasium(gym.Wrapper):
    """``step`` returns ``(obs, reward, cost, terminated, truncated, info)`` with ``cost = float(info["cost"])``
    (``info`` keeps its ``"cost"`` too)."""

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, float, bool, bool, Dict[str, Any]]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, float(_cost_of(info)), terminated, truncated, info


class SafetyGymnasium2Gymnasium(gym.Wrapper):
    """The inverse: a 6-tuple env seen through the Gymnasium 5-tuple, its cost in ``info["cost"]``."""

    def step(self, action: Any) -> Tuple[Any, float, bool, bool, Dict[str, Any]]:
        obs, reward, cost, terminated, truncated, info = self.env.step(action)  # type: ignore[misc]  # a 6-tuple env, unlike gym.Env's type
        info = dict(info)
        info["cost"] = float(cost)
        return obs, reward, terminated, truncated, info


class Gymnasium2SafetyGymnasiumVector(VectorWrapper):
    """Vector env: ``step`` returns ``(obs, rewards, costs, terminations, truncations, infos)``,
    ``costs = infos["cost"]`` as a float64 array of shape ``(num_envs,)``."""

    def step(self, actions: Any) -> Tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:  # type: ignore[override]
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        costs = np.asarray(_cost_of(infos), dtype=np.float64)
        if costs.shape != (self.num_envs,):
            raise ValueError(f"infos['cost'] must have shape ({self.num_envs},), got {costs.shape}")
        return obs, rewards, costs, terminations, truncations, infos


class SafetyGymnasium2GymnasiumVector(VectorWrapper):
    """The inverse for vector envs: ``infos["cost"]`` (and its mask ``infos["_cost"]``) from the cost array."""

    def step(self, actions: Any) -> Tuple[Any, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        obs, rewards, costs, terminations, truncations, infos = self.env.step(actions)  # type: ignore[misc]
        infos = dict(infos)
        infos["cost"] = np.asarray(costs, dtype=np.float64)
        infos["_cost"] = np.ones(self.num_envs, dtype=bool)
        return obs, rewards, terminations, truncations, infos


class _SafeNormalize(VectorWrapper):
    """Gymnasium's ``NormalizeReward`` for one signal of the 6-tuple vector step (``_signal`` 1: the
    reward, 2: the cost): it is divided by the running std of its discounted sum, step for step as
    Gymnasium 1.4 computes it (the autoreset step after a done under NEXT_STEP / DISABLED is skipped;
    Gymnasium 1.2's wrapper counted it), whichever Gymnasium is installed."""

    _signal = 1

    def __init__(self, env: VectorEnv, gamma: float = 0.99, epsilon: float = 1e-8) -> None:
        from gymnasium.vector import AutoresetMode
        from gymnasium.wrappers.utils import RunningMeanStd

        if not (isinstance(gamma, (int, float)) and 0 <= gamma <= 1):
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if not (isinstance(epsilon, (int, float)) and epsilon > 0):
            raise ValueError(f"epsilon must be > 0, got {epsilon!r}")
        super().__init__(env)
        self.return_rms = RunningMeanStd(shape=())
        self.accumulated = np.zeros((self.num_envs,), dtype=np.float32)
        self.gamma, self.epsilon = gamma, epsilon
        self.update_running_mean = True
        self._prev_dones = np.zeros((self.num_envs,), dtype=np.float32)
        self._same_step = self.env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP) == AutoresetMode.SAME_STEP

    def reset(self, *, seed: Any = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict[str, Any]]:
        self.accumulated[:] = 0
        self._prev_dones[:] = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: Any) -> Tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:  # type: ignore[override]
        out = list(self.env.step(actions))  # a 6-tuple env
        x, terminated, truncated = np.asarray(out[self._signal]), out[3], out[4]
        active = np.ones((self.num_envs,), dtype=bool) if self._same_step else ~self._prev_dones.astype(bool)
        self.accumulated[active] = self.accumulated[active] * self.gamma * (1 - terminated[active]) + x[active]
        if self.update_running_mean and np.any(active):
            self.return_rms.update(self.accumulated[active])
        self._prev_dones = np.logical_or(terminated, truncated).astype(np.float32)
        if self._same_step:
            self.accumulated[self._prev_dones.astype(bool)] = 0
        out[self._signal] = x / np.sqrt(self.return_rms.var + self.epsilon)
        return tuple(out)


class SafeNormalizeReward(_SafeNormalize):
    """6-tuple vector env: rewards normalised as Gymnasium's ``NormalizeReward`` does; costs untouched."""

    _signal = 1


class SafeNormalizeCost(_SafeNormalize):
    """6-tuple vector env: costs normalised as Gymnasium's ``NormalizeReward`` normalises rewards
    (OmniSafe's ``cost_normalize``); rewards untouched. A Lagrangian's cost limit is in raw cost:
    compare it with ``infos["cost"]``, which keeps the raw value."""

    _signal = 2


def _constrained_by_default(kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """``reward_mode="constrained"`` unless the caller set a reward mode (flat, or in ``config``)."""
    kwargs = dict(kwargs)
    config = kwargs.get("config") or {}
    in_config = "reward_mode" in config or "reward_mode" in (config.get("task") or {})
    if "reward_mode" not in kwargs and not in_config:
        kwargs["reward_mode"] = "constrained"
    return kwargs


def make(env_id: str, **kwargs: Any) -> Gymnasium2SafetyGymnasium:
    """``gymnasium.make(env_id, **kwargs)`` with the 6-tuple step, in ``reward_mode="constrained"``
    unless ``kwargs`` (or ``config``) sets another mode."""
    import cc_rl  # noqa: F401  (registers the ids)

    return Gymnasium2SafetyGymnasium(gym.make(env_id, **_constrained_by_default(kwargs)))


def make_vec(env_id: str, num_envs: int = 1, vectorization_mode: Optional[str] = None, **kwargs: Any) -> Gymnasium2SafetyGymnasiumVector:
    """``gymnasium.make_vec`` (cc_rl's batched simulator by default) with the 6-tuple step, in
    ``reward_mode="constrained"`` unless ``kwargs`` (or ``config``) sets another mode."""
    import cc_rl  # noqa: F401

    vec: VectorEnv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=vectorization_mode, **_constrained_by_default(kwargs))
    return Gymnasium2SafetyGymnasiumVector(vec)
