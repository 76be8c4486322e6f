"""N multi-segment arms stepped together: the batched ``gymnasium.vector.VectorEnv`` of
``cc_rl/MultiSegmentArmAvoid-v1`` and its residual variant.

``gymnasium.make_vec("cc_rl/MultiSegmentArmAvoid-v1", num_envs=N, segments=2, ...)`` returns
:class:`MultiSegmentArmAvoidVectorEnv` (``...Residual-v1`` -> :class:`MultiSegmentArmAvoidResidualVectorEnv`).
They take the single env's configuration (:func:`cc_rl.envs.multi_segment_arm.default_config`) plus
``num_envs`` and ``autoreset_mode`` (``NEXT_STEP``, Gymnasium 1.x's default, or ``SAME_STEP``).

What is batched: :class:`MultiSegmentBatch` holds the N arms' state in arrays and runs the single
env's step (:class:`~cc_rl.envs.multi_segment_arm.MultiSegmentArmAvoidEnv`) on all of them in three
compiled calls (:mod:`cc_rl.envs.multi_segment_core`): the motion, the trackers and the EKF; the true
clearance, reward and info; the observation and the residual's base. Episodes are drawn by the single
env's sampler, each env from its own generator, so N single envs seeded ``s + i`` and this env reset
with ``seed=s`` give the same episodes; the true arm, the estimate, the rewards, the flags, the true
clearance and the base action are the same floats (the same compiled EKF, chain and field), and the
observation agrees to rounding before its float32 cast (``tests/test_multi_segment_vector.py``).

Autoreset (``metadata["autoreset_mode"]``): ``NEXT_STEP``: the step on which env i ends returns its
last observation with terminated/truncated; the next ``step`` ignores env i's action, resets it and
returns its first observation, reward 0, no flags and the reset info. ``SAME_STEP``: the ending step
resets it at once and puts the last observation and info in ``infos["final_obs"]`` /
``infos["final_info"]`` (masks ``"_final_obs"``, ``"_final_info"``), as SyncVectorEnv.

Infos: a dict of arrays, one row per env, with the single env's keys, each with its all-True mask.
:class:`cc_rl.sb3_vec_env.MultiSegmentVecEnv` is the same batch as a Stable-Baselines3 ``VecEnv``.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union, cast

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cc_rl.envs.layout import N_EST_BODY_POINTS, as_real_array
from cc_rl.envs.multi_segment_arm import (
    MultiSegmentArmAvoidEnv,
    MultiSegmentArmAvoidResidualEnv,
    episode_from_options,
    observed_psps,
    tendon_scales,
)
from cc_rl.envs.multi_segment_core import OBS_BLOCKS, advance_rows, finish_rows, observe_rows, task_params
from cc_rl.envs.vector import reset_request
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.planner import field_gains, field_points

__all__ = ["MultiSegmentBatch", "MultiSegmentArmAvoidVectorEnv", "MultiSegmentArmAvoidResidualVectorEnv"]


class MultiSegmentBatch:
    """The state of N arms of one configuration and the single env's step on all of them (module
    docstring). ``template`` is a single env of that configuration: its spaces, layout, arm, EKF and
    task settings are read from it, and :meth:`reset_rows` draws with its sampler."""

    def __init__(self, template: MultiSegmentArmAvoidEnv, num_envs: int) -> None:
        self.template = env = template
        self.num_envs = N = int(num_envs)
        self.residual = env.residual
        self.S, self.m, self.K = env.n_segments, len(env.trackers), env.max_obstacles
        S, m, K, T = self.S, self.m, self.K, env.task.max_episode_steps
        self.T = T
        self.arm, self.task, self.layout = env.arm, env.task, env.layout
        self.obs_dim = max(sl.stop for sl in env.layout.values())
        self._c, self._h = tendon_scales(env.arm)
        self._r_m2 = np.full(m, env.ekf_config.r_m2)  # the EKF's assumed noise of every tracker, as the single env's
        self._eye = np.eye(3 * S)
        self._tracker_seg = np.asarray(env.trackers, dtype=np.int64)
        self._d = np.ascontiguousarray(env.arm.tendon_distance_m)
        self._psp_seg, self._psp_xi = observed_psps(S)
        box = cast(spaces.Box, env.observation_space)
        self._obs_low, self._obs_high = box.low, box.high
        self._residual_scale = float(env.config["residual_scale"]) if self.residual else 0.0
        # per arm: the episode (its arrays stacked) and the state
        self.episodes: List[Optional[mss.MultiSegmentEpisode]] = [None] * N
        self.goal = np.zeros((N, 3))
        self.radius, self.present = np.zeros((N, K)), np.zeros((N, K), dtype=bool)
        self.obstacle_pos = np.zeros((N, T + 1, K, 3))
        self.tracked_pos, self.tracked_vel = np.zeros((N, T + 1, K, 3)), np.zeros((N, T + 1, K, 3))
        self.tracker_noise, self.reading_missing = np.zeros((N, T, m, 3)), np.zeros((N, T, m), dtype=bool)
        self.q = np.zeros((N, S, 3))
        self.x = np.zeros((N, 3 * S))
        self.P = np.zeros((N, 3 * S, 3 * S))
        self.readings, self.valid = np.zeros((N, m, 3)), np.zeros((N, m))
        self.prev_action = np.zeros((N, 3 * S))
        self.base = np.zeros((N, 3 * S))
        self.t = np.zeros(N, dtype=np.int64)
        self.ever_collided = np.zeros(N, dtype=bool)
        self.obs = np.zeros((N, self.obs_dim), dtype=np.float32)
        # what the compiled parts read (cc_rl.envs.multi_segment_core)
        self._vmax_flat = np.ascontiguousarray(env.arm.max_tendon_speed_m_s.reshape(-1))
        self._no_action = np.zeros((0, 3 * S))
        self._lay = np.array([env.layout[b].start if b in env.layout else -1 for b in OBS_BLOCKS], dtype=np.int64)
        self._task = task_params(env.task)
        self._field_seg, self._field_xi = field_points(S, env.planner)
        self._gains = field_gains(env.planner)

    # ------------------------------------------------------------------ resets
    def reset_rows(
        self, rows: Sequence[int], rngs: Sequence[np.random.Generator], episodes: Optional[Sequence[Any]] = None
    ) -> Dict[str, np.ndarray]:
        """Start a new episode in each env of ``rows``: drawn from ``rngs[i]`` (that env's generator,
        as the single env's ``np_random``), or ``episodes[i]`` if given and not None; returns their
        reset infos (the single env's reset info, as arrays)."""
        env = self.template
        for k, n in enumerate(rows):
            ep = episodes[k] if episodes is not None else None
            if ep is None:
                ep, _ = mss.sample_episode(
                    rngs[k],
                    env.scenario,
                    self.S,
                    self.arm,
                    env.tracker_noise_std_m,
                    env.sensor.missing_reading_prob,
                    (env.sensor.obstacle_position_noise_std_m, env.sensor.obstacle_velocity_noise_std_m_s),
                    self.T,
                    self.K,
                    env.n_body_points,
                )
            self.episodes[n] = ep
            self.goal[n], self.radius[n], self.present[n] = ep.goal, ep.obstacle_radius, ep.obstacle_present
            self.obstacle_pos[n] = ep.obstacle_pos
            self.tracked_pos[n] = ep.obstacle_pos + ep.obstacle_pos_noise
            self.tracked_vel[n] = ep.obstacle_vel + ep.obstacle_vel_noise
            self.tracker_noise[n], self.reading_missing[n] = ep.tracker_noise, ep.reading_missing
            self.q[n] = ep.q_true0
            self.x[n] = ep.q_hat0.reshape(-1)
            self.P[n] = env.ekf_config.p0_m2 * self._eye
        r = np.asarray(rows, dtype=np.int64)
        self.readings[r], self.valid[r], self.prev_action[r], self.base[r] = 0.0, 0.0, 0.0, 0.0
        self.t[r], self.ever_collided[r] = 0, False
        self._observe(r)
        info = self._infos(r, self._finish(r, self._no_action, False))
        if self.residual:
            info["base_action"], info["residual_action"] = self.base[r].copy(), np.zeros((len(r), 3 * self.S))
        return info

    # ------------------------------------------------------------------ the step's parts
    def _finish(self, r: np.ndarray, a: np.ndarray, stepping: bool) -> np.ndarray:
        """:func:`~cc_rl.envs.multi_segment_core.finish_rows` of the envs ``r``: (n, 8) clearance,
        collided, reward, terminated, truncated, tip error, tendon and tip estimate errors;
        ``ever_collided`` updated."""
        out = np.empty((len(r), 8))  # every entry written by the kernel
        arm = self.arm
        finish_rows(
            r, a, stepping, self.q, self.x, self.goal, self.radius, self.present, self.obstacle_pos, self.t,
            self.template.n_body_points, self._d, arm.body_radius_m, self._task, self.ever_collided, out,
        )  # fmt: skip
        return out

    def _observe(self, r: np.ndarray) -> None:
        """The observations of the envs ``r`` into :attr:`obs` (and the residual's base of this step
        into :attr:`base`), by :func:`~cc_rl.envs.multi_segment_core.observe_rows`."""
        observe_rows(
            r, self.x, self.P, self.readings, self.valid, self.prev_action, self.goal, self.radius, self.present,
            self.tracked_pos, self.tracked_vel, self.t, self._c, self._h, self._psp_seg, self._psp_xi, N_EST_BODY_POINTS,
            self._d, self.arm.body_radius_m, self._obs_low, self._obs_high, self._lay, self._field_seg, self._field_xi,
            self._gains, self._vmax_flat, self.obs, self.base,
        )  # fmt: skip

    # ------------------------------------------------------------------ step
    def step(
        self, a: np.ndarray, rows: Optional[np.ndarray] = None
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        """Apply the actions ``a`` (n, 3S) in [-1, 1] to the envs ``rows`` (default all); returns their
        observations, rewards, terminated, truncated and the info dict of arrays."""
        r = np.arange(self.num_envs) if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
        a = np.ascontiguousarray(a, dtype=np.float64)
        # the kernels index without bounds checks: what they would read out of range is refused here
        if r.ndim != 1 or (len(r) and (r.min() < 0 or r.max() >= self.num_envs)):
            raise ValueError(f"rows must be indices of the {self.num_envs} envs, got {r.tolist()[:8]}")
        if a.shape != (len(r), 3 * self.S):
            raise ValueError(f"actions must have shape ({len(r)}, {3 * self.S}) for these rows, got {a.shape}")
        if np.any(self.t[r] >= self.T):
            raise ValueError(f"env(s) {r[self.t[r] >= self.T].tolist()[:8]} ended their episode ({self.T} steps): reset them first")
        arm = self.arm
        advance_rows(
            r, a, arm.max_tendon_speed_m_s, arm.dt_s, arm.tendon_min_m, arm.tendon_max_m, self.template.ekf_config.q_m2,
            self._r_m2, self._tracker_seg, self._d, self.tracker_noise, self.reading_missing, self.t, self.q, self.x, self.P,
            self.readings, self.valid,
        )  # fmt: skip
        self.t[r] += 1
        self.prev_action[r] = a
        out = self._finish(r, a, True)
        self._observe(r)
        terminated, truncated = out[:, 3] > 0.5, out[:, 4] > 0.5
        return self.obs[r], out[:, 2], terminated, truncated, self._infos(r, out)

    def _infos(self, r: np.ndarray, out: np.ndarray) -> Dict[str, np.ndarray]:
        """The single env's info keys for the envs ``r`` as arrays, from :meth:`_finish`'s ``out``."""
        collided, e = out[:, 1] > 0.5, out[:, 5]
        ever = self.ever_collided[r]
        return {
            "cost": out[:, 1].copy(),
            "is_success": ~ever & (e < self.task.goal_tolerance_m),
            "clearance_m": out[:, 0].copy(),
            "collided": collided,
            "ever_collided": ever,
            "tip_error_m": e.copy(),
            "est_tendon_error_m": out[:, 6].copy(),
            "est_tip_error_m": out[:, 7].copy(),
            "applied_action": self.prev_action[r],
        }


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
            _, reward[live], terminated[live], truncated[live], info = b.step(applied, live)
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
        return np.clip(b.base[live] + b._residual_scale * r, -1.0, 1.0), r
