"""Residual on a policy: the base of ``TendonArmAvoidResidual-v1`` as a controller outside the step.

The potential-field bases (``tuned``, ``paper``, ``tip-only``) run inside the compiled step. A base that
plans or is learned runs here, on the DIRECT observation, each step:

* an MPC by name: ``"mpc"`` or any variant ``"mpc:KEY=VALUE..."`` (:mod:`cc_rl.policies.mpc`, on the EKF
  estimate and the tracked obstacles, as the ``mpc`` baseline);
* a safety filter by name: ``"tuned+cbf"``, ``"paper+cbf"`` or a variant ``"tuned+cbf:KEY=VALUE..."``
  (:mod:`cc_rl.policies.cbf`, the field with its barrier filter, as the baseline of that name);
* a learned policy: the path of a model ``.zip`` saved by ``train.py`` or ``cc_rl.experiments.dagger`` for the
  DIRECT env, one observation per step (no history), e.g. a DAgger student. Its network runs in the
  fixed-order pass (:mod:`cc_rl.policies.inference`), so the base is the same on every CPU.

Privileged bases (``mpc-oracle``, ``oracle``) are refused: their action would carry the hidden truth
into the residual agent's observation.

The env is the direct env plus a composition: the observation is the direct observation with the
base action appended (the residual layout of :func:`cc_rl.envs.layout.obs_layout`), the applied action
is ``clip(base + residual_scale * clip(r, -1, 1), -1, 1)``, as in the compiled residual step. With
``shield=True`` and a filter base (``tuned+cbf``...), that composed action is then projected by the
same filter (:meth:`cc_rl.policies.cbf.CBFPolicy.project`) on the same observation: the agent's action cannot
leave the filter's safe set (a shield), where without it the residual is added after the filter. A
stateful base (the MPC keeps its last plan per row) starts afresh at every episode start. The base on
an episode's final observation (``terminal_observation`` of SB3, the last observation of the single
env) comes from a second instance started afresh there, so that neither the next episode's base nor
the batch depends on it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Tuple

import numpy as np

from cc_rl.config import PRIVILEGED_POLICIES, policy_kind


def is_policy_base(spec: Any) -> bool:
    """Whether ``base_planner = spec`` names a base of this module (an MPC or filter name, or a model zip)."""
    if not isinstance(spec, (str, Path)):
        return False
    s = str(spec)
    return s.endswith(".zip") or policy_kind(s) in ("mpc", "filter", "oracle")


def check_policy_base(spec: Any) -> None:
    """ValueError naming the problem when ``spec`` is a policy base that cannot be one."""
    s = str(spec)
    if s.split(":", 1)[0] in PRIVILEGED_POLICIES:
        raise ValueError(
            f"base_planner {s!r} is privileged (it reads the hidden true state): its action in the observation would "
            "leak the truth to the agent; use 'mpc', an 'mpc:KEY=VALUE' variant, a potential field or a model zip"
        )
    if s.endswith(".zip"):
        if not Path(s).is_file():
            raise ValueError(f"base_planner model {s} not found")
        return
    from cc_rl.policies import parse_policy_name

    parse_policy_name(s)  # a ValueError naming the bad part


class _ZipBase:
    """A saved model's deterministic action on the direct observation (fixed-order pass)."""

    def __init__(self, path: str, max_obstacles: int) -> None:
        from cc_rl import ENV_ID
        from cc_rl.cli import UserError
        from cc_rl.experiments.evaluate import load_model, model_spec
        from cc_rl.policies.inference import FixedOrderPolicy, supports
        from cc_rl.rollout import observation_size

        try:
            spec = model_spec(path)
        except UserError as e:
            raise ValueError(f"base_planner model: {e}") from None
        if spec.env_id != ENV_ID:
            raise ValueError(f"base_planner model {path} acts on {spec.env_id}; a base must be a policy of the direct env {ENV_ID}")
        if int(spec.meta.get("history", 1)) != 1:
            raise ValueError(f"base_planner model {path} reads a history of {spec.meta['history']} observations; a base sees one")
        try:
            model = load_model(spec)
        except UserError as e:
            raise ValueError(f"base_planner model: {e}") from None
        want = observation_size(max_obstacles, False)
        got = tuple(model.observation_space.shape)
        if got != (want,):
            raise ValueError(
                f"base_planner model {path} expects observations of shape {got}; the direct env with max_obstacles="
                f"{max_obstacles} gives ({want},): another observation layout"
            )
        why = supports(model)
        if why is not None:
            raise ValueError(f"base_planner model {path} cannot run as a base: {why}")
        self._net = FixedOrderPolicy(model)
        self.name = str(path)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        return self._net.predict(observation)


def make_base_policy(spec: Any, arm: Any, max_obstacles: int) -> Any:
    """The base ``spec`` (checked by :func:`check_policy_base`) for a direct observation of
    ``max_obstacles`` slots and the arm model ``arm``: an object with SB3's ``predict``."""
    check_policy_base(spec)
    s = str(spec)
    if s.endswith(".zip"):
        return _ZipBase(s, max_obstacles)
    from cc_rl.policies import build_policy, parse_policy_name

    return build_policy(parse_policy_name(s), arm, max_obstacles)


class PolicyBase:
    """Per batch row, the base action on the current direct observation (float64 (n, 3)).

    ``update(obs, episode_start)`` after a reset or a step computes the bases of all rows (the rows
    flagged in ``episode_start`` begin an episode) into :attr:`action`; ``final(obs_rows)`` is the
    base on final observations, from a fresh instance."""

    def __init__(self, spec: Any, arm: Any, max_obstacles: int, n: int, shield: bool = False) -> None:
        self.spec = str(spec)
        self._policy = make_base_policy(spec, arm, max_obstacles)
        if shield and not hasattr(self._policy, "project"):
            raise ValueError(f"shield=True needs a safety-filter base (e.g. 'tuned+cbf'), got base_planner {self.spec!r}")
        self.shielded = bool(shield)
        self._final: Optional[Any] = None
        self._arm, self._k = arm, max_obstacles
        self.action = np.zeros((n, 3))
        self._obs: Optional[np.ndarray] = None  # the observations the current bases were computed on

    def update(self, obs: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        a, _ = self._policy.predict(obs, episode_start=episode_start, deterministic=True)
        self.action[:] = np.asarray(a, dtype=np.float64).reshape(self.action.shape)
        if self.shielded:  # only a shield reads them again
            self._obs = np.array(obs, copy=True)
        return self.action

    @property
    def policy(self) -> Any:
        """The base policy (an object with SB3's ``predict``)."""
        return self._policy

    def shield(self, applied: np.ndarray) -> np.ndarray:
        """The composed actions (n, 3) projected by the filter base on the observations of the current
        bases (:attr:`shielded` envs only)."""
        assert self.shielded and self._obs is not None, "shield() needs shield=True and a base computed first"
        return self._policy.project(self._obs, applied)

    def final(self, obs_rows: np.ndarray) -> np.ndarray:
        if self._final is None:
            self._final = make_base_policy(self.spec, self._arm, self._k)
        o = np.atleast_2d(obs_rows)
        a, _ = self._final.predict(o, episode_start=np.ones(len(o), dtype=bool), deterministic=True)
        return np.asarray(a, dtype=np.float64).reshape(len(o), 3)


def compose(base: np.ndarray, residual: np.ndarray, scale: float) -> Tuple[np.ndarray, np.ndarray]:
    """``(applied, clipped residual)``: ``clip(base + scale * clip(r, -1, 1), -1, 1)`` as the compiled step."""
    r = np.clip(residual, -1.0, 1.0)
    return np.clip(base + scale * r, -1.0, 1.0), r


def with_base(obs: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The residual-layout observation: ``obs`` (…, D) float32 with the base action (…, 3) appended."""
    return np.concatenate([obs, base.astype(np.float32)], axis=-1)
