"""PPO-Lagrangian on SB3's PPO: reward minus lambda times cost, lambda by projected dual ascent.

The constrained problem is ``max_pi J_r(pi)  s.t.  J_c(pi) <= d`` with ``J_c`` the expected episode
cost (cc_rl: colliding steps per episode, ``info["cost"]`` summed) and ``d`` the cost limit. Its
Lagrangian ``J_r - lambda (J_c - d)`` is maximised over the policy and minimised over ``lambda >= 0``:

* the policy: PPO on the shaped reward ``r - lambda c`` (:class:`CostShapedVecEnv` shapes it inside any
  reward normaliser, so that both terms share its scale);
* lambda: after each rollout (before PPO's update on it), one step of projected ascent on ``J_c - d``, with ``J_c`` the mean cost
  of the episodes that ended during that rollout: ``lambda <- max(0, lambda + step)``. The step is
  Adam's on the gradient ``J_c - d`` (OmniSafe's default: lambda starts at 0.001, learning rate
  0.035), or plain ``lr (J_c - d)`` with ``lambda_optimizer="sgd"``. So lambda rises while the
  policy's episodes cost more than ``d`` and decays to 0 once they stay below it.

lambda and its optimiser state are attributes of the model (:attr:`PPOLagrangian.lagrange`), saved in
its zip as plain numbers (``lagrange_state``) and restored by ``PPOLagrangian.load``, so a resumed run
continues with the same lambda. The shaped reward of a rollout uses the lambda of the end of the
previous one (OmniSafe instead applies the new lambda to the rollout just collected, through separate
reward and cost advantages scaled by ``1 / (1 + lambda)``; here one value function learns the shaped
return). TensorBoard:
``lagrangian/lambda``, ``lagrangian/episode_cost`` (mean over the rollout's episodes) and
``lagrangian/cost_limit``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Optional

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

__all__ = ["DualAscent", "CostShapedVecEnv", "PPOLagrangian", "LAMBDA_OPTIMIZERS"]

LAMBDA_OPTIMIZERS = ("adam", "sgd")


def check_cost_limit(cost_limit: Any) -> float:
    """``cost_limit`` as a float; ValueError unless it is a finite number >= 0."""
    if isinstance(cost_limit, bool) or not isinstance(cost_limit, (int, float)) or not math.isfinite(cost_limit) or cost_limit < 0:
        raise ValueError(f"cost_limit must be a finite number >= 0 (cost per episode), got {cost_limit!r}")
    return float(cost_limit)


@dataclasses.dataclass
class DualAscent:
    """The Lagrange multiplier ``value`` >= 0 and its projected ascent on ``episode_cost - cost_limit``.

    Adam (betas 0.9, 0.999, eps 1e-8, as ``torch.optim.Adam``) keeps ``m``, ``v`` and the step count
    ``t``; ``"sgd"`` uses none of them."""

    cost_limit: float
    value: float = 0.001
    lr: float = 0.035
    optimizer: str = "adam"
    m: float = 0.0
    v: float = 0.0
    t: int = 0

    def __post_init__(self) -> None:
        self.cost_limit = check_cost_limit(self.cost_limit)
        if self.optimizer not in LAMBDA_OPTIMIZERS:
            raise ValueError(f"lambda_optimizer must be one of {list(LAMBDA_OPTIMIZERS)}, got {self.optimizer!r}")
        for name in ("value", "lr"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0 or (name == "lr" and x == 0):
                raise ValueError(
                    f"lambda {'init' if name == 'value' else 'lr'} must be a finite number "
                    f"{'>= 0' if name == 'value' else '> 0'}, got {x!r}"
                )

    def update(self, episode_cost: float) -> float:
        """One step on the mean episode cost of the last rollout; returns the new ``value``."""
        if not math.isfinite(episode_cost):
            raise ValueError(f"episode cost must be finite, got {episode_cost}")
        g = float(episode_cost) - self.cost_limit  # d/dlambda of lambda (J_c - d): ascend it
        if self.optimizer == "sgd":
            step = self.lr * g
        else:
            b1, b2, eps = 0.9, 0.999, 1e-8
            self.t += 1
            self.m = b1 * self.m + (1 - b1) * g
            self.v = b2 * self.v + (1 - b2) * g * g
            step = self.lr * (self.m / (1 - b1**self.t)) / (math.sqrt(self.v / (1 - b2**self.t)) + eps)
        self.value = max(0.0, self.value + step)
        return self.value


class CostShapedVecEnv(VecEnvWrapper):
    """SB3 VecEnv wrapper: reward ``r - lagrange_multiplier * info["cost"]``; collects the cost of every
    episode that ends (:meth:`pop_episode_costs`). The infos, and the episode returns SB3 logs from
    them, stay those of the unshaped reward."""

    def __init__(self, venv: VecEnv, lagrange_multiplier: float = 0.0) -> None:
        super().__init__(venv)
        self.lagrange_multiplier = float(lagrange_multiplier)
        self._episode_cost = np.zeros(self.num_envs)
        self._costs = np.zeros(self.num_envs)
        self._ended: List[float] = []

    def reset(self) -> Any:
        self._episode_cost[:] = 0.0
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = self._costs
        for i, info in enumerate(infos):
            if "cost" not in info:
                raise ValueError(f"ppo-lag needs info['cost'] on every step; this env gives none (info keys: {sorted(info)})")
            costs[i] = info["cost"]
        self._episode_cost += costs
        if dones.any():
            idx = np.flatnonzero(dones)
            self._ended.extend(self._episode_cost[idx].tolist())
            self._episode_cost[idx] = 0.0
        return obs, rewards - self.lagrange_multiplier * costs.astype(rewards.dtype), dones, infos

    def pop_episode_costs(self) -> List[float]:
        """The costs of the episodes that ended since the last call."""
        out, self._ended = self._ended, []
        return out


def find_cost_wrapper(env: Optional[VecEnv]) -> Optional[CostShapedVecEnv]:
    """The :class:`CostShapedVecEnv` in ``env``'s wrapper chain, or None."""
    while env is not None:
        if isinstance(env, CostShapedVecEnv):
            return env
        env = getattr(env, "venv", None)
    return None


class PPOLagrangian(PPO):
    """PPO on ``r - lambda c`` with lambda from :class:`DualAscent` (module docstring).

    ``cost_limit``: the episode cost allowed (cc_rl: colliding steps per episode); ``lambda_init``,
    ``lambda_lr``, ``lambda_optimizer``: the multiplier's start, step size and rule (OmniSafe's
    defaults). ``env`` must contain a :class:`CostShapedVecEnv` (inside any ``VecNormalize``); a
    VecEnv without one is wrapped in one.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 25.0,
        lambda_init: float = 0.001,
        lambda_lr: float = 0.035,
        lambda_optimizer: str = "adam",
        **kwargs: Any,
    ) -> None:
        #: the dual state: ``.value`` is the multiplier lambda, ``.cost_limit`` the episode cost allowed
        #: (:attr:`lagrange_multiplier` is the number alone)
        self.lagrange: Optional[DualAscent] = DualAscent(cost_limit=cost_limit, value=lambda_init, lr=lambda_lr, optimizer=lambda_optimizer)
        self.lagrange_state: Optional[Dict[str, Any]] = dataclasses.asdict(self.lagrange)  # what the zip holds (JSON), kept in step
        if kwargs.get("_init_setup_model", True) is False:  # SB3's load: both come from the zip, not from these defaults
            self.lagrange = self.lagrange_state = None
        if isinstance(env, VecEnv) and find_cost_wrapper(env) is None:
            env = CostShapedVecEnv(env)
        super().__init__(policy, env, **kwargs)

    def _excluded_save_params(self) -> List[str]:
        return super()._excluded_save_params() + ["lagrange"]  # saved as plain numbers: lagrange_state

    @property
    def lagrange_multiplier(self) -> float:
        """The Lagrange multiplier lambda now (``self.lagrange.value``), e.g. of a loaded model."""
        assert self.lagrange is not None  # set by __init__ or load
        return float(self.lagrange.value)

    @classmethod
    def load(
        cls,
        path: Any,
        env: Any = None,
        device: Any = "auto",
        custom_objects: Optional[Dict[str, Any]] = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> "PPOLagrangian":
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        state = getattr(model, "lagrange_state", None)
        if isinstance(state, dict):
            model.lagrange = DualAscent(**state)
        elif isinstance(lag := getattr(model, "lagrange", None), DualAscent):  # saved before lagrange_state existed
            model.lagrange_state = dataclasses.asdict(lag)
        else:
            raise ValueError(f"{path} holds no Lagrange multiplier (lagrange_state): not a model saved by PPOLagrangian")
        return model

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        if isinstance(env, VecEnv) and find_cost_wrapper(env) is None:
            env = CostShapedVecEnv(env)
        super().set_env(env, force_reset=force_reset)

    def _cost_wrapper(self) -> CostShapedVecEnv:
        w = find_cost_wrapper(self.env)
        if w is None:
            raise ValueError("PPOLagrangian's env has no CostShapedVecEnv in its wrapper chain")
        return w

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        out = super()._setup_learn(*args, **kwargs)
        w = self._cost_wrapper()
        assert self.lagrange is not None  # set by __init__ or load
        w.lagrange_multiplier = self.lagrange.value  # e.g. after load: the saved multiplier shapes the next rollout
        return out

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        """PPO's rollout, then the dual step on the episodes that ended in it (logged with the rollout)."""
        ok = super().collect_rollouts(*args, **kwargs)
        w = self._cost_wrapper()
        costs = w.pop_episode_costs()
        assert self.lagrange is not None  # set by __init__ or load
        if costs:
            jc = float(np.mean(costs))
            self.lagrange.update(jc)
            self.lagrange_state = dataclasses.asdict(self.lagrange)
            self.logger.record("lagrangian/episode_cost", jc)
        w.lagrange_multiplier = self.lagrange.value
        self.logger.record("lagrangian/lambda", self.lagrange.value)
        self.logger.record("lagrangian/cost_limit", self.lagrange.cost_limit)
        return ok
