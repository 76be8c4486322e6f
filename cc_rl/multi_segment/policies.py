"""The planners of the multi-segment arm as policies of ``cc_rl/MultiSegmentArmAvoid-v1`` (SB3's
``predict`` signature, one observation or a batch of them), each reading the observation only:

* :class:`MultiSegmentStill`: no motion (the floor every planner must beat);
* :class:`MultiSegmentField`: the whole-body potential field (:mod:`cc_rl.multi_segment.planner`) on
  the EKF estimate and the tracked spheres, ``paper`` (Table I) or ``tuned`` (the one-segment tuning);
* :class:`MultiSegmentMPC`: the cross-entropy MPC over the ``3 S`` tendon speeds
  (:func:`cc_rl.multi_segment.mpc.plan`) on the estimate, the spheres at their tracked velocity over
  the horizon, and the one-segment MPC's margin ``margin_m + sigma_gain * sigma_tip`` (``sigma_tip``
  from the EKF's stds through the tip's ``3 x 3 S`` Jacobian). It searches at an episode's start and
  every ``replan_every`` steps, holding its plan's first action in between, with the last plan as its
  warm start, as the one-segment MPC does.

:func:`make_policy` builds one by name (``still``, ``paper``, ``tuned``, ``mpc``) for an env.
"""

from __future__ import annotations

import zlib
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from cc_rl.config import base_planner_config
from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, decode_observation
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment.mpc import plan
from cc_rl.multi_segment.planner import planner_action_one
from cc_rl.policies.mpc import MPCConfig, position_std

#: The policies :func:`make_policy` builds.
POLICIES = ("still", "paper", "tuned", "mpc")


class _Decoding:
    """What every policy here shares: the env's layout, and the batch unwrap of ``predict``."""

    privileged = False

    def __init__(self, env: MultiSegmentArmAvoidEnv, name: str) -> None:
        if not isinstance(env, MultiSegmentArmAvoidEnv):
            raise ValueError(f"a multi-segment policy needs a MultiSegmentArmAvoidEnv (unwrapped), got {type(env).__name__}")
        if env.residual:
            raise ValueError(f"policy {name!r} is a direct controller: use it on cc_rl/MultiSegmentArmAvoid-v1, not the residual env")
        self.name, self.arm, self.n_segments, self.max_obstacles = name, env.arm, env.n_segments, env.max_obstacles
        self.layout = env.layout
        self.obs_dim = max(s.stop for s in env.layout.values())

    def _decode(self, o: np.ndarray) -> Dict[str, np.ndarray]:
        return decode_observation(o, self.layout, self.n_segments, self.max_obstacles, self.arm)

    def _act(self, o: np.ndarray, row: int, start: bool) -> np.ndarray:
        raise NotImplementedError

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        """Actions in [-1, 1]^(3S) (float32) for one observation (D,) or a batch (N, D); ``episode_start``
        (N,) marks the rows whose episode just began (None: none, after the first call)."""
        o = np.asarray(observation, dtype=np.float64)
        single = o.ndim == 1
        o = o[None] if single else o
        if o.ndim != 2 or o.shape[1] != self.obs_dim or not np.all(np.isfinite(o)):
            raise ValueError(
                f"observation must be finite, of shape ({self.obs_dim},) or (N, {self.obs_dim}), got shape {np.shape(observation)}"
            )
        starts = np.zeros(len(o), bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(len(o))
        acts = np.stack([self._act(o[r], r, bool(starts[r])) for r in range(len(o))]).astype(np.float32)
        return (acts[0] if single else acts), None


class MultiSegmentStill(_Decoding):
    """No tendon moves."""

    def __init__(self, env: MultiSegmentArmAvoidEnv) -> None:
        super().__init__(env, "still")

    def _act(self, o: np.ndarray, row: int, start: bool) -> np.ndarray:
        return np.zeros(3 * self.n_segments)


class MultiSegmentField(_Decoding):
    """The whole-body field ``planner`` (``paper`` or ``tuned``) on the estimate, normalised by the motor limit."""

    def __init__(self, env: MultiSegmentArmAvoidEnv, planner: str = "tuned") -> None:
        super().__init__(env, planner)
        self.planner = base_planner_config(planner)

    def _act(self, o: np.ndarray, row: int, start: bool) -> np.ndarray:
        dec = self._decode(o)
        u = planner_action_one(dec["q_hat"], dec["goal"], dec["obstacle_pos"], dec["obstacle_present"], self.planner, self.arm)
        return np.clip(u.reshape(-1) / self.arm.max_tendon_speed_m_s.reshape(-1), -1.0, 1.0)


def tip_position_std(q: np.ndarray, q_std: np.ndarray, d: ms.Distances) -> float:
    """Std (m) of the tip implied by independent tendon-length stds ``q_std`` (3S,) at ``q`` (S, 3):
    ``sqrt(sum_j |J[:, j]|^2 q_std_j^2)`` with ``J`` the tip's ``3 x 3 S`` Jacobian."""
    return position_std(ms.jacobian(q, q.shape[0] - 1, 1.0, d), q_std)


class MultiSegmentMPC(_Decoding):
    """The cross-entropy MPC over ``3 S`` tendon speeds on the estimate (module docstring)."""

    def __init__(self, env: MultiSegmentArmAvoidEnv, config: MPCConfig = MPCConfig()) -> None:
        super().__init__(env, "mpc")
        self.config = config
        self._field = MultiSegmentField(env, config.base_planner)
        self._ahead_s = (np.arange(1, config.horizon_steps + 1) * self.arm.dt_s)[:, None, None]
        self._plans: List[Optional[np.ndarray]] = []
        self._rngs: List[Optional[np.random.Generator]] = []
        self._held: List[int] = []
        self.searches = 0  #: plans searched so far

    def _act(self, o: np.ndarray, row: int, start: bool) -> np.ndarray:
        while len(self._plans) <= row:
            self._plans.append(None)
            self._rngs.append(None)
            self._held.append(0)
        c, S = self.config, self.n_segments
        every = int(c.replan_every)  # type: ignore[arg-type]  # an int after __post_init__
        if start or self._rngs[row] is None:
            self._plans[row] = None
            self._rngs[row] = np.random.default_rng([c.seed, zlib.crc32(np.ascontiguousarray(o).tobytes())])
        held_plan = self._plans[row]
        if held_plan is not None and self._held[row] < every:
            self._held[row] += 1
            return held_plan[0].reshape(-1)
        dec = self._decode(o)
        q = np.clip(dec["q_hat"], self.arm.tendon_min_m, self.arm.tendon_max_m)  # the env's EKF keeps it there already
        opath = dec["obstacle_pos"][None] + self._ahead_s * dec["obstacle_vel"][None]
        margin = c.margin_m + c.sigma_gain * tip_position_std(q, dec["q_std"], self.arm.tendon_distance_m)
        field = self._field._act(o, row, start).reshape(S, 3)
        rng = self._rngs[row]
        assert rng is not None
        best = plan(q, dec["goal"], opath, dec["obstacle_radius"], dec["obstacle_present"], margin, field, held_plan, rng, c, self.arm)
        self._plans[row], self._held[row] = best, 1
        self.searches += 1
        return best[0].reshape(-1)


def make_policy(name: str, env: MultiSegmentArmAvoidEnv) -> _Decoding:
    """The policy ``name`` (:data:`POLICIES`) for ``env`` (unwrapped); ValueError naming the choices."""
    if name == "still":
        return MultiSegmentStill(env)
    if name in ("paper", "tuned"):
        return MultiSegmentField(env, name)
    if name == "mpc":
        return MultiSegmentMPC(env)
    raise ValueError(f"unknown multi-segment policy {name!r}; valid: {list(POLICIES)}")


__all__ = ["POLICIES", "MultiSegmentStill", "MultiSegmentField", "MultiSegmentMPC", "make_policy", "tip_position_std"]
