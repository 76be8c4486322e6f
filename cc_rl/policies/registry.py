"""The baseline policies by name: one reader of a name (:func:`parse_policy_name`, ``mpc:KEY=VALUE``
overrides included), one factory per kind (:data:`POLICY_FACTORIES`) and :func:`make_policy`."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

from cc_rl.config import PRIVILEGED_POLICIES, ArmConfig, PlannerConfig, base_planner_config, policy_kind
from cc_rl.policies.field import OraclePolicy, PlannerPolicy, ZeroPolicy
from cc_rl.rollout import env_info, observation_size

BASELINES: Tuple[str, ...] = ("paper", "tip-only", "tuned", "tuned+cbf", "paper+cbf", "oracle", "mpc", "mpc-oracle", "zero")
#: Baselines evaluated by default (``zero`` is only a floor, ``paper+cbf`` a variant: both on request).
DEFAULT_BASELINES: Tuple[str, ...] = ("paper", "tip-only", "tuned", "tuned+cbf", "oracle", "mpc", "mpc-oracle")


@dataclasses.dataclass(frozen=True)
class PolicyName:
    """A baseline policy's name, read: ``kind`` (:func:`cc_rl.config.policy_kind`), ``base`` (the field
    planner of a field or a filter, ``mpc`` or ``mpc-oracle`` for an MPC, else the name), ``config``
    (the :class:`cc_rl.policies.mpc.MPCConfig` or :class:`cc_rl.policies.cbf.CBFConfig` with the name's overrides; None
    for the others) and ``label``, the name as given."""

    label: str
    kind: str
    base: str
    config: Any = None

    @property
    def privileged(self) -> bool:
        """Whether the policy reads the hidden truth of the env it controls."""
        return self.base in PRIVILEGED_POLICIES


def parse_policy_name(name: str) -> PolicyName:
    """The one reading of a baseline's name, wherever one is given (``evaluate.py --policy``, a DAgger
    teacher, a residual env's ``base_planner``): one of :data:`BASELINES`, or an MPC or a filter with
    ``:KEY=VALUE`` overrides. ValueError naming the problem (an unknown name, a bad override)."""
    kind = policy_kind(name)
    if kind == "mpc":
        from cc_rl.policies.mpc import config_from_name

        return PolicyName(name, kind, *config_from_name(name))
    if kind == "filter":
        from cc_rl.policies.cbf import config_from_name as filter_config_from_name

        return PolicyName(name, kind, *filter_config_from_name(name))
    if kind is None:
        raise ValueError(f"unknown policy {name!r}; valid names: {list(BASELINES)} (also mpc:KEY=VALUE... and tuned+cbf:KEY=VALUE...)")
    return PolicyName(name, kind, name)


def is_baseline(name: str) -> bool:
    """Whether ``name`` names a policy :func:`make_policy` builds: one of :data:`BASELINES` or an MPC or
    safety filter with other settings (a malformed ``mpc:...`` or ``...+cbf:...`` raises its ValueError)."""
    if policy_kind(name) is None:
        return False
    parse_policy_name(name)
    return True


def _field_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return PlannerPolicy(base_planner_config(p.base), arm, k, residual, p.label)


def _filter_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    from cc_rl.policies.cbf import CBFPolicy

    return CBFPolicy(p.base, p.config, arm, k, residual, name=p.label)


def _mpc_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    from cc_rl.policies.mpc import MPCPolicy

    return MPCPolicy(p.config, arm, k, residual, privileged=p.privileged, envs=list(envs) if p.privileged else None, name=p.label)


def _oracle_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return OraclePolicy(list(envs), PlannerConfig(), arm, k, residual, p.label)


def _zero_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return ZeroPolicy(obs_dim)


#: The factory of each kind of policy name.
POLICY_FACTORIES: Dict[str, Callable[..., Any]] = {
    "field": _field_policy,
    "filter": _filter_policy,
    "mpc": _mpc_policy,
    "oracle": _oracle_policy,
    "zero": _zero_policy,
}


def build_policy(
    p: PolicyName, arm: ArmConfig, max_obstacles: int, residual: bool = False, envs: Sequence[Any] = (), obs_dim: Optional[int] = None
) -> Any:
    """The policy ``p`` (a :class:`BaselinePolicy`) for observations with ``max_obstacles`` slots (``residual``: the residual
    layout; ``obs_dim`` their size, by default the layout's) acting on the arm model ``arm``; a
    privileged policy reads the truth of ``envs``, the batch it controls row by row."""
    if p.privileged and not envs:
        raise ValueError(f"policy {p.base!r} is privileged and needs the env it controls: make_policy({p.base!r}, env)")
    dim = observation_size(max_obstacles, residual) if obs_dim is None else obs_dim
    return POLICY_FACTORIES[p.kind](p, arm, max_obstacles, residual, envs, dim)


def make_policy(name: str, env: Any = None, envs: Optional[Sequence[Any]] = None) -> Any:
    """Build baseline ``name`` (a :class:`BaselinePolicy`) for ``env`` (its observation layout and arm);
    ``oracle`` needs ``env``.

    ``envs`` (optional): the batch of envs an oracle controls row by row (defaults to ``[env]``).
    Without an env the defaults (ArmConfig(), 3 PSPs, 1 obstacle slot) are assumed.
    """
    p = parse_policy_name(name)
    if env is None:
        return build_policy(p, ArmConfig(), 1, False, list(envs or ()))
    info = env_info(env)
    return build_policy(p, info.arm, info.max_obstacles, info.residual, list(envs) if envs else [env], info.obs_dim)
