"""What every baseline policy offers: the :class:`BaselinePolicy` Protocol."""

from __future__ import annotations

from typing import Any, Protocol, Tuple, runtime_checkable

import numpy as np


@runtime_checkable
class BaselinePolicy(Protocol):
    """What every policy :func:`make_policy` builds offers: SB3's ``predict`` on one observation
    ``(obs_dim,)`` or a batch ``(n, obs_dim)`` (unwrapped by :func:`cc_rl.rollout.as_batch`), float32
    actions in [-1, 1]^3 of the same batch shape; its ``name``; whether it is ``privileged`` (reads the
    hidden truth of the envs it controls, through :func:`cc_rl.rollout.privileged_state`); ``obs_dim``."""

    name: str
    privileged: bool
    obs_dim: int

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]: ...
