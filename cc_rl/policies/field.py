"""The potential-field planner as policies on the observation (``paper``, ``tip-only``, ``tuned``), the
privileged ``oracle`` on the hidden truth, and the ``zero`` floor."""

from __future__ import annotations

from typing import Any, Sequence, Tuple, Union

import numpy as np

from cc_rl import rollout
from cc_rl._nb.planner import compiled_normalized_action
from cc_rl.config import ArmConfig, PlannerConfig
from cc_rl.policies.base import BatchPolicy
from cc_rl.rollout import observation_size


class PlannerPolicy(BatchPolicy):
    """The potential-field planner on the EKF estimate in the observation (not privileged).

    ``planner``/``arm``: the planner's parameters and the arm model it assumes; ``max_obstacles`` and
    ``residual`` describe the observation layout of the env it reads (on the residual env its output
    is still the planner's action, e.g. to compare with ``info["base_action"]``).
    """

    privileged = False

    def __init__(
        self, planner: PlannerConfig, arm: ArmConfig = ArmConfig(), max_obstacles: int = 1, residual: bool = False, name: str = "planner"
    ) -> None:
        self.planner = planner
        self.arm = arm
        self.name = name
        self.residual = residual
        self.obs_dim = observation_size(max_obstacles, residual)
        self.max_obstacles = max_obstacles

    def _parse(self, o: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        from cc_rl.envs.layout import decode_observation

        d = decode_observation(o, self.arm, self.max_obstacles, self.residual)
        return d["q_hat"], d["goal"], d["obstacle_pos"], d["obstacle_present"]

    def _act(self, q: np.ndarray, goal: np.ndarray, obs_pos: np.ndarray, present: np.ndarray) -> np.ndarray:
        # compiled: planner.normalized_action's float32 actions, the field itself ~1,000x faster (decoding stays in Python)
        return compiled_normalized_action(q, goal, obs_pos, present, self.planner, self.arm)

    def act(self, observations: np.ndarray, episode_start: Any) -> np.ndarray:
        return self._act(*self._parse(observations))


class OraclePolicy(PlannerPolicy):
    """PRIVILEGED: the planner on the TRUE tendon lengths and TRUE obstacle centres.

    Constructed with the env(s) it controls (a single env or a list, one per batch row, any wrapper
    depth); reads the hidden truth through :func:`cc_rl.rollout.privileged_state` each step. Goal and obstacle presence come from
    the observation. Uses the nominal arm model (under model mismatch only the state is exact).
    """

    privileged = True

    def __init__(
        self,
        envs: Union[Any, Sequence[Any]],
        planner: PlannerConfig = PlannerConfig(),
        arm: ArmConfig = ArmConfig(),
        max_obstacles: int = 1,
        residual: bool = False,
        name: str = "oracle",
    ) -> None:
        super().__init__(planner, arm, max_obstacles, residual, name)
        self.envs = list(envs) if isinstance(envs, (list, tuple)) else [envs]
        for e in self.envs:
            rollout.check_privileged_env(e, f"policy {name!r}")  # fails early with a clear message

    def act(self, observations: np.ndarray, episode_start: Any) -> np.ndarray:
        o = observations
        if len(o) > len(self.envs):
            raise ValueError(f"oracle got {len(o)} observations but controls {len(self.envs)} env(s)")
        _, goal, obs_pos, present = self._parse(o)
        q = np.empty((len(o), 3))
        pos = obs_pos.copy()
        for i in range(len(o)):
            st = rollout.privileged_state(self.envs[i])
            q[i] = st["q_true"]
            pos[i] = np.asarray(st["obstacle_pos"], dtype=np.float64).reshape(self.max_obstacles, 3)
        return self._act(q, goal, pos, present)


class ZeroPolicy(BatchPolicy):
    """All-zero action: the arm does not move."""

    privileged = False
    name = "zero"

    def __init__(self, obs_dim: int) -> None:
        self.obs_dim = obs_dim

    def act(self, observations: np.ndarray, episode_start: Any) -> np.ndarray:
        return np.zeros((len(observations), 3), dtype=np.float32)
