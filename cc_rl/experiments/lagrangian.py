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

PID-Lagrangian (:class:`PPOPIDLagrangian`, ``train.py --algo ppo-pid``; Stooke, Achiam and Abbeel
2020) sets lambda by a PID controller on the same error ``e = J_c - d`` instead (:class:`PIDLagrange`,
OmniSafe's ``PIDLagrangian`` and defaults). Plain dual ascent is the integral term alone, which
overshoots and oscillates: lambda keeps rising while the cost is already falling. The proportional
term reacts to the error now (an EMA of it), the derivative term to a rising cost (an EMA of it
against its value ``d_delay`` updates ago), so lambda is large early and falls as soon as the cost
does. Its terms are logged as ``lagrangian/pid_p``, ``pid_i``, ``pid_d``. OmniSafe's ``sum_norm``
(the advantages divided by ``1 + lambda``) is a common scale of reward and cost, which the reward
normaliser here already sets; it is not offered.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Optional

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

__all__ = ["DualAscent", "PIDLagrange", "CostShapedVecEnv", "PPOLagrangian", "PPOPIDLagrangian", "LAMBDA_OPTIMIZERS"]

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


def check_dual_hyperparameters(algo: str, hp: Dict[str, Any]) -> float:
    """The cost limit of a ``ppo-lag`` / ``ppo-pid`` hyperparameter set ``hp`` (the constructor's
    keyword arguments), after building its multiplier rule from them once: ValueError naming the first
    bad value (a negative or non-finite gain, an unknown optimiser, ...) before any run starts."""
    cost_limit = check_cost_limit(hp.get("cost_limit", 25.0))
    init = hp.get("lambda_init", 0.001)
    if algo == "ppo-pid":
        keys = ("kp", "ki", "kd", "d_delay", "delta_p_ema_alpha", "delta_d_ema_alpha")
        pid = {k: hp[f"pid_{k}"] for k in keys if f"pid_{k}" in hp}
        if "penalty_max" in hp:
            pid["penalty_max"] = hp["penalty_max"]
        PIDLagrange(cost_limit=cost_limit, value=init, integral=init, **pid)
    else:
        DualAscent(cost_limit=cost_limit, value=init, lr=hp.get("lambda_lr", 0.035), optimizer=hp.get("lambda_optimizer", "adam"))
    return cost_limit


def _check_number(name: str, x: Any, low: float = 0.0, low_open: bool = False, high: Optional[float] = None) -> float:
    """``x`` as a float; ValueError naming ``name`` unless it is a finite number in the range."""
    ok = not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)
    ok = ok and (x > low if low_open else x >= low) and (high is None or x <= high)
    if not ok:
        span = f"{'>' if low_open else '>='} {low:g}" + (f" and <= {high:g}" if high is not None else "")
        raise ValueError(f"{name} must be a finite number {span}, got {x!r}")
    return float(x)


@dataclasses.dataclass
class PIDLagrange:
    """A PID-controlled Lagrange multiplier ``value`` in ``[0, penalty_max]`` (module docstring).

    On each mean episode cost ``J`` (one per rollout), with ``e = J - cost_limit``:

    * ``integral <- max(0, integral + ki e)`` (the anti-windup: it never goes below 0);
    * ``delta_p <- a_p delta_p + (1 - a_p) e`` and ``cost_d <- a_d cost_d + (1 - a_d) J`` (EMAs);
    * ``lambda = clip(kp delta_p + integral + kd max(0, cost_d - cost_d[d_delay updates ago]), 0, penalty_max)``.

    ``kp = kd = 0`` with ``a_p = 0`` leaves plain dual ascent with step ``ki`` (``DualAscent`` with
    ``optimizer="sgd"``, ``lr = ki``). ``integral`` starts at ``lambda_init`` (OmniSafe's), ``cost_history``
    holds the last ``d_delay`` values of ``cost_d`` (oldest first), ``t`` counts updates."""

    cost_limit: float
    kp: float = 0.1
    ki: float = 0.01
    kd: float = 0.01
    d_delay: int = 10
    delta_p_ema_alpha: float = 0.95
    delta_d_ema_alpha: float = 0.95
    penalty_max: float = 100.0
    value: float = 0.0
    integral: float = 0.001
    delta_p: float = 0.0
    cost_d: float = 0.0
    cost_history: List[float] = dataclasses.field(default_factory=lambda: [0.0])
    p_term: float = 0.0
    d_term: float = 0.0
    t: int = 0

    def __post_init__(self) -> None:
        self.cost_limit = check_cost_limit(self.cost_limit)
        for name in ("kp", "ki", "kd"):
            setattr(self, name, _check_number(f"pid {name}", getattr(self, name)))
        for name in ("integral", "value"):  # both start at the user's lambda_init
            setattr(self, name, _check_number(f"lambda_init ({name})", getattr(self, name)))
        for name in ("delta_p_ema_alpha", "delta_d_ema_alpha"):
            a = getattr(self, name)
            if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0.0 <= a < 1.0:
                raise ValueError(f"pid {name} must be a number >= 0 and < 1 (an EMA's weight of the past), got {a!r}")
            setattr(self, name, float(a))
        self.penalty_max = _check_number("penalty_max", self.penalty_max, low_open=True)
        if self.value > self.penalty_max:
            raise ValueError(f"lambda_init ({self.value:g}) must not exceed penalty_max ({self.penalty_max:g})")
        d = self.d_delay
        if isinstance(d, bool) or not isinstance(d, int) or d < 1:
            raise ValueError(f"pid d_delay must be an integer >= 1 (rollouts), got {d!r}")
        if not self.cost_history or len(self.cost_history) > d:
            raise ValueError(f"pid cost_history must hold 1 to d_delay={d} values, got {len(self.cost_history)}")

    def update(self, episode_cost: float) -> float:
        """One PID step on the mean episode cost of the last rollout; returns the new ``value``."""
        if not math.isfinite(episode_cost):
            raise ValueError(f"episode cost must be finite, got {episode_cost}")
        jc = float(episode_cost)
        e = jc - self.cost_limit
        self.integral = max(0.0, self.integral + self.ki * e)
        a_p, a_d = self.delta_p_ema_alpha, self.delta_d_ema_alpha
        self.delta_p = a_p * self.delta_p + (1.0 - a_p) * e
        self.cost_d = a_d * self.cost_d + (1.0 - a_d) * jc
        self.p_term = self.kp * self.delta_p
        self.d_term = self.kd * max(0.0, self.cost_d - self.cost_history[0])
        self.value = min(self.penalty_max, max(0.0, self.p_term + self.integral + self.d_term))
        self.cost_history = (self.cost_history + [self.cost_d])[-self.d_delay :]
        self.t += 1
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


class LagrangianPPO(PPO):
    """PPO on ``r - lambda c`` with lambda by the rule :attr:`dual_class` (:class:`PPOLagrangian`,
    :class:`PPOPIDLagrangian`): the shaping, the dual step after each rollout, its logs, and the dual
    state in the zip. ``env`` must contain a :class:`CostShapedVecEnv` (inside any ``VecNormalize``);
    a VecEnv without one is wrapped in one."""

    #: the multiplier's rule; its fields are what the zip holds (``lagrange_state``)
    dual_class: Any = DualAscent

    def _init_with_dual(self, dual: Any, policy: Any, env: Any, kwargs: Dict[str, Any]) -> None:
        #: the dual state: ``.value`` is the multiplier lambda, ``.cost_limit`` the episode cost allowed
        #: (:attr:`lagrange_multiplier` is the number alone); None until SB3's load has restored it
        self.lagrange: Any = dual
        #: what the zip holds (JSON), kept in step with ``lagrange``
        self.lagrange_state: Optional[Dict[str, Any]] = None if dual is None else dataclasses.asdict(dual)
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
    ) -> "LagrangianPPO":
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
        # (a zip saved before lagrange_state existed holds the DualAscent object itself)
        if isinstance(state, dict):
            fields = {f.name for f in dataclasses.fields(cls.dual_class)}
            if set(state) - fields or "cost_limit" not in state:
                other = "PPOPIDLagrangian (--algo ppo-pid)" if "kp" in state else "PPOLagrangian (--algo ppo-lag)"
                raise ValueError(f"{path} holds the multiplier of another rule: load it with {other}, not {cls.__name__}")
            model.lagrange = cls.dual_class(**state)
        elif isinstance(lag := getattr(model, "lagrange", None), DualAscent) and cls.dual_class is DualAscent:
            model.lagrange_state = dataclasses.asdict(lag)
        else:
            raise ValueError(f"{path} holds no Lagrange multiplier (lagrange_state): not a model saved by {cls.__name__}")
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
            if isinstance(self.lagrange, PIDLagrange):
                self.logger.record("lagrangian/pid_p", self.lagrange.p_term)
                self.logger.record("lagrangian/pid_i", self.lagrange.integral)
                self.logger.record("lagrangian/pid_d", self.lagrange.d_term)
        w.lagrange_multiplier = self.lagrange.value
        self.logger.record("lagrangian/lambda", self.lagrange.value)
        self.logger.record("lagrangian/cost_limit", self.lagrange.cost_limit)
        return ok


class PPOLagrangian(LagrangianPPO):
    """PPO on ``r - lambda c`` with lambda from :class:`DualAscent` (module docstring).

    ``cost_limit``: the episode cost allowed (cc_rl: colliding steps per episode); ``lambda_init``,
    ``lambda_lr``, ``lambda_optimizer``: the multiplier's start, step size and rule (OmniSafe's
    defaults). ``env`` must contain a :class:`CostShapedVecEnv` (inside any ``VecNormalize``); a
    VecEnv without one is wrapped in one.
    """

    dual_class = DualAscent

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
        dual = None
        if kwargs.get("_init_setup_model", True) is not False:  # (SB3's load: the dual state comes from the zip)
            dual = DualAscent(cost_limit=cost_limit, value=lambda_init, lr=lambda_lr, optimizer=lambda_optimizer)
        self._init_with_dual(dual, policy, env, kwargs)


class PPOPIDLagrangian(LagrangianPPO):
    """PPO on ``r - lambda c`` with lambda from :class:`PIDLagrange` (``train.py --algo ppo-pid``).

    ``cost_limit`` as :class:`PPOLagrangian`'s; ``lambda_init`` starts the integral term (and lambda);
    ``pid_kp``, ``pid_ki``, ``pid_kd``, ``pid_d_delay`` (rollouts), ``pid_delta_p_ema_alpha``,
    ``pid_delta_d_ema_alpha`` and ``penalty_max``: :class:`PIDLagrange`'s fields, OmniSafe's CPPOPID
    defaults."""

    dual_class = PIDLagrange

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 25.0,
        lambda_init: float = 0.001,
        pid_kp: float = 0.1,
        pid_ki: float = 0.01,
        pid_kd: float = 0.01,
        pid_d_delay: int = 10,
        pid_delta_p_ema_alpha: float = 0.95,
        pid_delta_d_ema_alpha: float = 0.95,
        penalty_max: float = 100.0,
        **kwargs: Any,
    ) -> None:
        dual = None
        if kwargs.get("_init_setup_model", True) is not False:
            dual = PIDLagrange(
                cost_limit=cost_limit,
                kp=pid_kp,
                ki=pid_ki,
                kd=pid_kd,
                d_delay=pid_d_delay,
                delta_p_ema_alpha=pid_delta_p_ema_alpha,
                delta_d_ema_alpha=pid_delta_d_ema_alpha,
                penalty_max=penalty_max,
                value=lambda_init,
                integral=lambda_init,
            )
        self._init_with_dual(dual, policy, env, kwargs)
