"""N multi-segment arms stepped together: the batched ``gymnasium.vector.VectorEnv`` of
``cc_rl/MultiSegmentArmAvoid-v1`` and its residual variant.

``gymnasium.make_vec("cc_rl/MultiSegmentArmAvoid-v1", num_envs=N, segments=2, ...)`` returns
:class:`MultiSegmentArmAvoidVectorEnv` (``...Residual-v1`` -> :class:`MultiSegmentArmAvoidResidualVectorEnv`).
They take the single env's configuration (:func:`cc_rl.envs.multi_segment_arm.default_config`) plus
``num_envs`` and ``autoreset_mode`` (``NEXT_STEP``, Gymnasium 1.x's default, or ``SAME_STEP``).

What is batched: :class:`~cc_rl.envs.multi_segment_core.MultiSegmentBatch` holds the N arms' state in
arrays and runs the single env's step (:class:`~cc_rl.envs.multi_segment_arm.MultiSegmentArmAvoidEnv`,
itself a batch of one) on all of them in three compiled calls (:mod:`cc_rl.envs.multi_segment_core`):
the motion, the trackers and the EKF; the true clearance, reward and info; the observation and the
residual's base. Episodes are drawn by the single env's sampler, each env from its own generator, so N
single envs seeded ``s + i`` and this env reset with ``seed=s`` give the same episodes. Against the
single env's numpy reference step (``compiled=False``) the true arm, the estimate, the rewards, the
flags, the true clearance and the base action are the same floats (the same compiled EKF, chain and
field), and the observation agrees to rounding before its float32 cast
(``tests/test_multi_segment_vector.py``).

Autoreset (``metadata["autoreset_mode"]``): ``NEXT_STEP``: the step on which env i ends returns its
last observation with terminated/truncated; the next ``step`` ignores env i's action, resets it and
returns its first observation, reward 0, no flags and the reset info. ``SAME_STEP``: the ending step
resets it at once and puts the last observation and info in ``infos["final_obs"]`` /
``infos["final_info"]`` (masks ``"_final_obs"``, ``"_final_info"``), as SyncVectorEnv.

Infos: a dict of arrays, one row per env, with the single env's keys, each with its all-True mask.
:class:`cc_rl.experiments.sb3_vec_env.MultiSegmentVecEnv` is the same batch as a Stable-Baselines3 ``VecEnv``.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union, cast

import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cc_rl.envs.layout import as_real_array
from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, MultiSegmentArmAvoidResidualEnv, episode_from_options
from cc_rl.envs.multi_segment_core import MultiSegmentBatch
from cc_rl.envs.vector import reset_request
from cc_rl.multi_segment import scenarios as mss

__all__ = ["MultiSegmentArmAvoidVectorEnv", "MultiSegmentArmAvoidResidualVectorEnv"]


class MultiSegmentArmAvoidVectorEnv(VectorEnv):
    """N ``cc_rl/MultiSegmentArmAvoid-v1`` envs stepped at once by one :class:`MultiSegmentBatch`
    (module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    _variant: type = MultiSegmentArmAvoidEnv

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.NEXT_STEP,
        config: Optional[Mapping[str, Any]] = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        self.autoreset_mode = mode
        self.num_envs = N = int(num_envs)
        template = self._variant(config=config, **kwargs)
        if not template.config["compiled"]:
            raise ValueError("compiled=False is the single env's numpy reference step; the batched env is always compiled")
        self.batch = MultiSegmentBatch(template, N)
        self.config = template.config
        self.single_observation_space = template.observation_space
        self.single_action_space = template.action_space
        self.observation_space = batch_space(self.single_observation_space, N)
        self.action_space = batch_space(self.single_action_space, N)
        self._rngs: List[Optional[np.random.Generator]] = [None] * N
        self._autoreset = np.zeros(N, dtype=bool)
        self._ready = np.zeros(N, dtype=bool)
        self._info: Dict[str, np.ndarray] = {}

    @property
    def episodes(self) -> List[Optional[mss.MultiSegmentEpisode]]:
        """Each env's current episode (hidden truth)."""
        return list(self.batch.episodes)

    def _store_info(self, rows: np.ndarray, info: Mapping[str, np.ndarray]) -> None:
        for k, v in info.items():
            if k not in self._info:
                self._info[k] = np.zeros((self.num_envs,) + v.shape[1:], dtype=v.dtype)
            self._info[k][rows] = v

    def _infos(self, mask: Optional[np.ndarray] = None) -> Dict[str, Any]:
        """The info dict of arrays (every env's latest), each key's mask ``mask`` (default all): the
        envs that report this call, as SyncVectorEnv marks them."""
        m = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        out: Dict[str, Any] = {}
        for k, v in self._info.items():
            out[k], out["_" + k] = v.copy(), m.copy()
        return out

    def _reset_rows(self, rows: np.ndarray, episodes: Optional[Sequence[Any]] = None) -> None:
        rngs = [cast(np.random.Generator, self._rngs[i]) for i in rows.tolist()]
        self._store_info(rows, self.batch.reset_rows(rows.tolist(), rngs, episodes))

    def reset(
        self, *, seed: Optional[Union[int, Sequence[Optional[int]]]] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        """Reset every env (or those of ``options["reset_mask"]``); ``seed=s`` seeds env i with
        ``s + i`` (a list: one seed per env), as SyncVectorEnv; ``options["episodes"]``: a list of N
        :class:`~cc_rl.multi_segment.scenarios.MultiSegmentEpisode` (or None) to replay."""
        N = self.num_envs
        seeds, mask, episodes = reset_request(seed, options, N)
        if episodes is not None and (
            not isinstance(episodes, (list, tuple))
            or len(episodes) != N
            or not all(e is None or isinstance(e, mss.MultiSegmentEpisode) for e in episodes)
        ):
            raise ValueError(f"options['episodes'] must be a list of {N} MultiSegmentEpisode (or None) entries")
        rows = np.flatnonzero(mask)
        if episodes is not None:
            for i in rows.tolist():
                if episodes[i] is not None:
                    episode_from_options({"episode": episodes[i]}, self.batch.template)  # refuses an episode of another arm
        # every generator is made before any is kept: a refused seed leaves the env as it was
        new = {i: seeding.np_random(seeds[i])[0] for i in rows.tolist() if seeds[i] is not None or self._rngs[i] is None}
        for i, g in new.items():
            self._rngs[i] = g
        if len(rows):
            self._reset_rows(rows, None if episodes is None else [episodes[i] for i in rows.tolist()])
        self._autoreset[rows] = False
        self._ready[rows] = True
        self._np_random = self._rngs[0]
        return self.batch.obs.copy(), self._infos(mask)

    def _actions(self, actions: Any, live: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """The applied actions (n, 3S) of the envs ``live`` and what the agent gave for them (clipped;
        the same here, a residual and its applied action in the residual variant)."""
        S3 = 3 * self.batch.S
        a = as_real_array(actions, f"actions must be a ({self.num_envs}, {S3}) array of real numbers")
        if a.shape != (self.num_envs, S3):
            raise ValueError(f"actions must have shape ({self.num_envs}, {S3}), got {a.shape}")
        a = a.astype(np.float64)[live]
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite (NaN or inf given); the state is unchanged")
        a = np.clip(a, -1.0, 1.0)
        return a, a

    def step(self, actions: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        if not self._ready.all():
            raise ResetNeeded(f"env(s) {np.flatnonzero(~self._ready).tolist()[:8]} were never reset: call reset() before step()")
        N, b = self.num_envs, self.batch
        ended = self._autoreset if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(N, dtype=bool)
        live = np.flatnonzero(~ended)
        applied, given = self._actions(actions, live)
        reward = np.zeros(N)
        terminated, truncated = np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)
        if len(live):
            base = b.base[live].copy()
            _, reward[live], terminated[live], truncated[live], info = b.step(applied, None if len(live) == N else live)
            if b.residual:
                info["base_action"], info["residual_action"] = base, given
            self._store_info(live, info)
        if ended.any():
            self._reset_rows(np.flatnonzero(ended))
        done = terminated | truncated
        if self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            idx = np.flatnonzero(done)
            final_obs = np.full(N, None, dtype=object)
            for i in idx.tolist():
                final_obs[i] = b.obs[i].copy()
            final_info = self._infos(done)
            self._reset_rows(idx)
            infos = self._infos()
            infos["final_obs"], infos["_final_obs"] = final_obs, done
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
            return b.obs.copy(), reward, terminated, truncated, infos
        self._autoreset = done
        return b.obs.copy(), reward, terminated, truncated, self._infos()


class MultiSegmentArmAvoidResidualVectorEnv(MultiSegmentArmAvoidVectorEnv):
    """N ``cc_rl/MultiSegmentArmAvoidResidual-v1`` envs: the action is a residual on the field,
    applied ``clip(base + residual_scale * clip(r, -1, 1), -1, 1)``."""

    _variant = MultiSegmentArmAvoidResidualEnv

    def _actions(self, actions: Any, live: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        _, r = super()._actions(actions, live)
        b = self.batch
        return np.clip(b.base[live] + b.residual_scale * r, -1.0, 1.0), r
