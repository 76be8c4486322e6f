"""What every baseline policy offers (the :class:`BaselinePolicy` Protocol) and the one batch unwrap of
those that act on a batch of observations (:class:`BatchPolicy`)."""

from __future__ import annotations

from typing import Any, Protocol, Tuple, runtime_checkable

import numpy as np

from cc_rl.rollout import as_batch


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


class BatchPolicy:
    """A policy written on a batch: subclasses set ``name``, ``privileged`` and ``obs_dim`` and write
    :meth:`act`; :meth:`predict` is SB3's, on one observation or a batch, for all of them."""

    name: str = "policy"
    privileged: bool = False
    obs_dim: int

    def act(self, observations: np.ndarray, episode_start: Any) -> np.ndarray:
        """Actions (n, 3) float32 in [-1, 1] for ``observations`` (n, obs_dim) float64; ``episode_start``
        as ``predict`` was given it (None, or n flags)."""
        raise NotImplementedError

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        """Actions in [-1, 1]^3 for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)`` (rows: the
        envs, in order); SB3's signature (``state`` is ignored: a policy that needs one keeps its own)."""
        o, single = as_batch(observation, self.obs_dim)
        a = self.act(o, episode_start)
        return (a[0] if single else a), None
