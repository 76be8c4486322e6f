"""Goal-conditioned variants of the task, for hindsight experience replay (HER).

``cc_rl/TendonArmAvoidGoal-v1`` and ``cc_rl/TendonArmAvoidGoalResidual-v1`` are the direct and
residual tasks (:mod:`cc_rl.envs.tendon_arm_avoid`, same arguments, same dynamics, same episodes per
seed) with the observation split the way goal-conditioned libraries read it (Gymnasium-Robotics'
``GoalEnv``, SB3's ``HerReplayBuffer``) and a reward any goal can be put into after the fact.

## Observation Space

``Dict`` of three float32 ``Box`` es:

| key | shape | meaning |
|-----|-------|---------|
| observation | (64,) or (67,) | the task's observation, unchanged (its table: :mod:`cc_rl.envs.tendon_arm_avoid`) |
| achieved_goal | (3,) | the ESTIMATED tip (m): the EKF estimate through the nominal model, ``psp_hat``'s first point |
| desired_goal | (3,) | the goal of the tip (m), ``goal`` of the observation |

## What ``achieved_goal`` is, and the reward

HER replaces ``desired_goal`` by a goal the arm reached and recomputes the reward from the pair, so the
reward must be a function of ``(achieved_goal, desired_goal, info)``. The task's own reward uses the
TRUE tip, which the agent never sees; putting it in ``achieved_goal`` would put the hidden truth in the
observation. ``achieved_goal`` is therefore the estimated tip, and the reward of these envs is the
task's reward on the ESTIMATED tip error ``e_hat = |achieved_goal - desired_goal|``:

``r = -distance_weight min(e_hat / distance_scale_m, 1) - goal_weight [e_hat >= goal_tolerance_m]
- effort_weight mean(a²) - collision_penalty * collided``

with the task's weights, ``a`` the applied action (``info["applied_action"]``) and ``collided`` from
``info`` (in ``"constrained"`` mode no collision term: ``info["cost"]`` as in the task). It equals the
task's reward wherever the estimate is right; where the EKF is off by more than the goal tolerance
(``transient``, ``mismatch``), it pays for reaching the goal in the estimate. What is judged is
unchanged: ``info["is_success"]``, the collisions and ``info["tip_error_m"]`` are on the true arm, and
``info["task_reward"]`` is the task's own reward for the step, for comparing returns with the benchmark's.

:meth:`TendonArmAvoidGoalEnv.compute_reward` is what ``step`` returns, float for float, and takes
batches (``achieved_goal``/``desired_goal`` (n, 3), ``info`` a sequence of n info dicts), as HER asks.
It needs each step's info (the effort and the collision are not functions of the goals): SB3's
``HerReplayBuffer`` keeps them with ``replay_buffer_kwargs=dict(copy_info_dict=True)``.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cc_rl.envs.layout import OBS_GOAL, OBS_PSP_HAT, POS_SCALE_M
from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv

#: The keys of the observation dict.
GOAL_OBS_KEYS = ("observation", "achieved_goal", "desired_goal")
#: Positions the observation can hold (m): its bounds of ±5 in units of POS_SCALE_M.
_POS_BOUND_M = 5.0 * POS_SCALE_M


def goal_observation(obs: np.ndarray) -> Dict[str, np.ndarray]:
    """The goal env's dict observation of task observations ``obs`` (..., dim) float32: the goal pair
    from their own entries (``psp_hat``'s tip and ``goal``, in m). A policy trained on the goal env runs
    on the task env through it."""
    return {
        "observation": obs,
        "achieved_goal": obs[..., OBS_PSP_HAT : OBS_PSP_HAT + 3] * np.float32(POS_SCALE_M),
        "desired_goal": obs[..., OBS_GOAL : OBS_GOAL + 3] * np.float32(POS_SCALE_M),
    }


class TendonArmAvoidGoalEnv(gym.Env):
    """The direct task with a goal-conditioned ``Dict`` observation and a goal-relabellable reward
    (module docstring). Arguments are the task's: ``render_mode``, ``config``, ``**kwargs``; the task
    env it steps is :attr:`task_env` (its ``episode``, ``sim`` and ``render``)."""

    _task_class: type = TendonArmAvoidEnv
    metadata = TendonArmAvoidEnv.metadata

    def __init__(self, render_mode: Optional[str] = None, config: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> None:
        self.task_env = self._task_class(render_mode, config, **kwargs)
        self.render_mode = render_mode
        task = self.task_env.task
        self._weights = (task.distance_weight, task.distance_scale_m, task.goal_weight, task.goal_tolerance_m, task.effort_weight)
        self._penalty = task.collision_penalty if task.reward_mode == "penalty" else 0.0
        self.action_space = self.task_env.action_space
        goal_box = spaces.Box(-_POS_BOUND_M, _POS_BOUND_M, (3,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"observation": self.task_env.observation_space, "achieved_goal": goal_box, "desired_goal": goal_box}
        )

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self.task_env.reset(seed=seed, options=options)  # the task's episode for this seed
        return goal_observation(obs), info

    def step(self, action: Any) -> Tuple[Dict[str, np.ndarray], float, bool, bool, Dict[str, Any]]:
        obs, task_reward, terminated, truncated, info = self.task_env.step(action)
        out = goal_observation(obs)
        info["task_reward"] = np.float64(task_reward)
        reward = self.compute_reward(out["achieved_goal"], out["desired_goal"], info)
        return out, float(reward), terminated, truncated, info

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Union[Mapping[str, Any], Sequence[Mapping[str, Any]], np.ndarray]
    ) -> Union[float, np.ndarray]:
        """The reward (module docstring) of reaching ``achieved_goal`` when ``desired_goal`` was asked,
        with the applied action and the collision flag of ``info``: one pair (3,) and one info dict ->
        a float; a batch (n, 3) and n info dicts -> an (n,) array."""
        ag, dg = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        single = ag.ndim == 1
        infos: List[Any] = [info] if single else list(np.asarray(info, dtype=object).reshape(-1))
        ag, dg = np.atleast_2d(ag), np.atleast_2d(dg)
        if ag.shape != dg.shape or ag.shape[-1] != 3 or len(infos) != ag.shape[0]:
            raise ValueError(
                f"compute_reward: achieved_goal {np.shape(achieved_goal)} and desired_goal {np.shape(desired_goal)} must both be "
                f"(3,) or (n, 3), with one info dict per row (got {len(infos)})"
            )
        if not (np.all(np.isfinite(ag)) and np.all(np.isfinite(dg))):
            raise ValueError("compute_reward: achieved_goal and desired_goal must be finite (NaN or inf given)")
        try:
            applied = np.array([np.asarray(i["applied_action"], dtype=np.float64) for i in infos]).reshape(-1, 3)
            collided = np.array([bool(i["collided"]) for i in infos], dtype=np.float64)
        except (KeyError, TypeError) as missing:
            raise ValueError(
                f"compute_reward: every info needs 'applied_action' and 'collided' (the step's own info; missing: {missing}): with "
                "SB3's HerReplayBuffer pass replay_buffer_kwargs=dict(copy_info_dict=True), which it leaves off by default"
            ) from None
        w_dist, scale, w_goal, tol, w_effort = self._weights
        e = np.sqrt(np.sum((ag - dg) ** 2, axis=-1))
        r = (
            -(w_dist * np.minimum(e / scale, 1.0) + w_goal * (e >= tol) + w_effort * np.mean(applied**2, axis=-1))
            - self._penalty * collided
        )
        return float(r[0]) if single else r

    def render(self) -> Optional[np.ndarray]:
        """The task's frame (``rgb_array``) or window (``human``)."""
        return self.task_env.render()

    def close(self) -> None:
        self.task_env.close()


class TendonArmAvoidGoalResidualEnv(TendonArmAvoidGoalEnv):
    """The residual task (its ``base_planner`` and ``residual_scale``) with the goal-conditioned
    observation and reward of :class:`TendonArmAvoidGoalEnv`."""

    _task_class = TendonArmAvoidResidualEnv
