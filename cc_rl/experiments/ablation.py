"""Observation ablation of the learnability benchmark: what the v1 observation's scaling and derived
features are worth.

``obs_ablation: raw`` (a hyperparameter of ``train.py``, see ``configs/hyperparams/``) shows the agent
the v1 observation as v0 did: every entry back in SI units (m, m/s; the standard deviation in m) and
the entries v1 derives from the estimate set to zero (goal minus estimated tip, estimated clearance and
unit vector per obstacle, the base action). The env itself is unchanged; the same transform wraps the
training VecEnv (:class:`RawObservationVecEnv`) and the single envs of validation and testing
(:class:`RawObservation`), so a model sees one kind of observation throughout.
"""

from __future__ import annotations

from typing import Any, Tuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

OBS_ABLATIONS = ("raw",)


def _transform(sim: Any) -> Tuple[np.ndarray, slice]:
    """Per-entry factors from the v1 observation of ``sim``'s envs back to SI units (0 for the derived
    entries), and the slice of ``q_std_log`` (turned back into a standard deviation in m)."""
    from cc_rl.envs import layout

    lay = layout.obs_layout(sim.max_obstacles, sim.residual)
    f = np.ones(max(s.stop for s in lay.values()), dtype=np.float32)
    f[lay["q_hat"]] = 0.5 * (sim.arm.tendon_max_m - sim.arm.tendon_min_m)  # the offset is left out: v0 showed q, this shows q - centre
    f[lay["tip_reading"]] = f[lay["psp_hat"]] = f[lay["goal"]] = layout.POS_SCALE_M
    f[lay["goal_error_hat"]] = 0.0
    o = lay["obstacles"].start
    for j in range(sim.max_obstacles):
        b = o + layout.OBSTACLE_SLOT * j
        f[b : b + 3] = layout.POS_SCALE_M
        f[b + 3 : b + 6] = layout.VEL_SCALE_M_S
        f[b + 6] = layout.RADIUS_SCALE_M
        f[b + 8 : b + 12] = 0.0
    if "base_action" in lay:
        f[lay["base_action"]] = 0.0
    return f, lay["q_std_log"]


def _raw(obs: Any, f: np.ndarray, std: slice) -> np.ndarray:
    out = np.asarray(obs, dtype=np.float32) * f
    out[..., std] = (1e-3 * 10.0 ** np.asarray(obs, dtype=np.float64)[..., std]).astype(np.float32)
    return out


class RawObservation(gym.ObservationWrapper):
    """A single cc_rl env seen through the ``raw`` observation ablation (see the module docstring)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._f, self._std = _transform(env.unwrapped.sim)  # type: ignore[attr-defined]  # a cc_rl env (has .sim)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return _raw(observation, self._f, self._std)


class RawObservationVecEnv(VecEnvWrapper):
    """The batched SB3 adapter seen through the ``raw`` observation ablation."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv, observation_space=gym.spaces.Box(-np.inf, np.inf, venv.observation_space.shape, np.float32))
        self._f, self._std = _transform(venv.sim)

    def reset(self) -> np.ndarray:
        return _raw(self.venv.reset(), self._f, self._std)

    def step_wait(self) -> Any:
        obs, rew, done, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = _raw(info["terminal_observation"], self._f, self._std)
        return _raw(obs, self._f, self._std), rew, done, infos


def check(name: Any) -> str:
    if name not in OBS_ABLATIONS:
        raise ValueError(f"obs_ablation must be one of {list(OBS_ABLATIONS)}, got {name!r}")
    return name
