"""N multi-segment arms stepped together: the batched ``gymnasium.vector.VectorEnv`` of
``cc_rl/MultiSegmentArmAvoid-v1`` and its residual variant.

``gymnasium.make_vec("cc_rl/MultiSegmentArmAvoid-v1", num_envs=N, segments=2, ...)`` returns
:class:`MultiSegmentArmAvoidVectorEnv` (``...Residual-v1`` -> :class:`MultiSegmentArmAvoidResidualVectorEnv`).
They take the single env's configuration (:func:`cc_rl.envs.multi_segment_arm.default_config`) plus
``num_envs`` and ``autoreset_mode`` (``NEXT_STEP``, Gymnasium 1.x's default, or ``SAME_STEP``).

What is batched: :class:`MultiSegmentBatch` holds the N arms' state in arrays and runs the single
env's step (:class:`~cc_rl.envs.multi_segment_arm.MultiSegmentArmAvoidEnv`) on all of them at once: the
dynamics and the reward elementwise, every body point and Jacobian (true body, trackers, PSPs,
estimated body, the field's points) in one compiled call over the N arms
(:func:`cc_rl._nb.chain.chain_jacobians_batch`, :func:`cc_rl.multi_segment.mpc.chain_points_batch`),
the EKF update as stacked matrix products over the arms whose trackers all reported (the others by
groups of the same missing readings), the nearest points of the estimated body to the spheres and the
residual's field as broadcast numpy. Episodes are drawn by the single env's sampler, each env from its
own generator, so N single envs seeded ``s + i`` and this env reset with ``seed=s`` give the same
episodes; the true arm, the rewards, the flags and the true clearance are the same floats, and the
estimate and observation agree to the rounding of stacked matrix products (about 1e-15 relative;
``tests/test_multi_segment_vector.py``).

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

from cc_rl._nb.chain import chain_jacobians_batch
from cc_rl.envs.layout import (
    CLEARANCE_OBS_MAX,
    CLEARANCE_SCALE_M,
    GOAL_ERROR_SCALE_M,
    N_EST_BODY_POINTS,
    OBSTACLE_SLOT,
    POS_SCALE_M,
    RADIUS_SCALE_M,
    SLOT_CENTRE,
    SLOT_CLEARANCE,
    SLOT_DIRECTION,
    SLOT_PRESENT,
    SLOT_RADIUS,
    SLOT_VELOCITY,
    VEL_SCALE_M_S,
    as_real_array,
)
from cc_rl.envs.multi_segment_arm import (
    CLEARANCE_NO_SPHERE_M,
    MultiSegmentArmAvoidEnv,
    MultiSegmentArmAvoidResidualEnv,
    closest_points_on_polylines,
    episode_from_options,
    observed_psps,
    tendon_scales,
)
from cc_rl.envs.vector import reset_request
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.mpc import chain_points_batch
from cc_rl.multi_segment.planner import psp_layout, speed_limits
from cc_rl.obstacles import polyline_distance_paired
from cc_rl.planner import field_action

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
        self._tracker_seg, self._ones_m = np.asarray(env.trackers, dtype=np.int64), np.ones(m)
        self._d = np.ascontiguousarray(env.arm.tendon_distance_m)
        self._psp_seg, self._psp_xi = observed_psps(S)
        self._tip_seg, self._tip_xi = np.array([S - 1]), np.ones(1)
        self._xi_body, self._xi_est = np.linspace(0.0, 1.0, env.n_body_points), np.linspace(0.0, 1.0, N_EST_BODY_POINTS)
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
        self.clearance = np.zeros(N)
        self.obs = np.zeros((N, self.obs_dim), dtype=np.float32)
        if self.residual:
            self._field_one, self._field_vmax = speed_limits(env.arm, S)
            segs, xis = psp_layout(S, env.planner)
            self._field_seg = np.concatenate([[S - 1], np.repeat(segs, len(xis))]).astype(np.int64)
            self._field_xi = np.concatenate([[1.0], np.tile(xis, len(segs))])

    # ------------------------------------------------------------------ resets
    def reset_rows(self, rows: Sequence[int], rngs: Sequence[np.random.Generator], episodes: Optional[Sequence[Any]] = None) -> None:
        """Start a new episode in each env of ``rows``: drawn from ``rngs[i]`` (that env's generator,
        as the single env's ``np_random``), or ``episodes[i]`` if given and not None."""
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
        self.clearance[r] = self._true_clearance(r)
        self.obs[r] = self._observation(r)

    # ------------------------------------------------------------------ the step's parts
    def _points_jacobians(self, q: np.ndarray, seg: np.ndarray, xi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """:func:`cc_rl._nb.chain.points_jacobians` of every arm ``q`` (n, S, 3) in one call, without
        its checks (``q`` comes from the tendon box, ``seg`` and ``xi`` from this env's layout)."""
        q = np.ascontiguousarray(q)
        pos = np.empty((len(q), len(seg), 3))  # fully written by the kernel
        J = np.empty((len(q), len(seg), 3, 3 * self.S))  # fully written by the kernel
        chain_jacobians_batch(q, seg, xi, self._d, pos, J)
        return pos, J

    def _points(self, q: np.ndarray, seg: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return self._points_jacobians(q, seg, xi)[0]

    def _true_clearance(self, r: np.ndarray) -> np.ndarray:
        out = np.full(len(r), CLEARANCE_NO_SPHERE_M)
        if len(r) == 0:
            return out
        body = chain_points_batch(self.q[r], self._xi_body, self.arm.tendon_distance_m)
        centres = self.obstacle_pos[r, self.t[r]]  # (n, K, 3)
        dist = polyline_distance_paired(body, centres) - self.radius[r] - self.arm.body_radius_m
        present = self.present[r]
        has = present.any(axis=1)
        out[has] = np.min(np.where(present, dist, np.inf), axis=1)[has]
        return out

    def _ekf_update(self, r: np.ndarray, seen: np.ndarray) -> None:
        """The single env's EKF update (:meth:`cc_rl.multi_segment.ekf.MultiSegmentEKF.update`) of the
        envs ``r``, stacked over those whose trackers reported alike (``seen`` (n, m))."""
        S = self.S
        patterns, groups = np.unique(seen, axis=0, return_inverse=True)
        for g, pattern in enumerate(patterns):
            if not pattern.any():
                continue  # every reading missing: the prediction is the estimate
            rows = r[groups.reshape(-1) == g]
            k = np.flatnonzero(pattern)
            pos, J = self._points_jacobians(self.x[rows].reshape(-1, S, 3), self._tracker_seg[k], self._ones_m[k])
            h, H = pos.reshape(len(rows), -1), J.reshape(len(rows), -1, 3 * S)
            y = self.readings[rows][:, k].reshape(len(rows), -1)
            R = np.diag(np.repeat(self._r_m2[k], 3))
            P = self.P[rows]
            Ht = np.swapaxes(H, 1, 2)
            K = P @ Ht @ np.linalg.inv(H @ P @ Ht + R)
            x = self.x[rows] + (K @ (y - h)[:, :, None])[:, :, 0]
            I_KH = self._eye - K @ H
            self.P[rows] = I_KH @ P @ np.swapaxes(I_KH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
            self.x[rows] = np.clip(x, self.arm.tendon_min_m.reshape(-1), self.arm.tendon_max_m.reshape(-1))

    def _observation(self, r: np.ndarray) -> np.ndarray:
        """The observations (n, D) float32 of the envs ``r`` (the single env's ``_observation``); the
        residual variant's base of this step into :attr:`base`."""
        L, n = self.layout, len(r)
        S, K = self.S, self.K
        q_hat = self.x[r].reshape(n, S, 3)
        o = np.zeros((n, self.obs_dim))
        o[:, L["q_hat"]] = (self.x[r] - self._c) / self._h
        o[:, L["q_std_log"]] = np.log10(np.sqrt(np.maximum(np.diagonal(self.P[r], axis1=1, axis2=2), 1e-300)) / 1e-3)
        o[:, L["tracker_reading"]] = self.readings[r].reshape(n, -1) / POS_SCALE_M
        o[:, L["tracker_valid"]] = self.valid[r]
        o[:, L["psp_hat"]] = self._points(q_hat, self._psp_seg, self._psp_xi).reshape(n, -1) / POS_SCALE_M
        tip_hat = self._points(q_hat, self._tip_seg, self._tip_xi)[:, 0]
        goal = self.goal[r]
        o[:, L["goal"]] = goal / POS_SCALE_M
        o[:, L["goal_error_hat"]] = (goal - tip_hat) / GOAL_ERROR_SCALE_M
        t = self.t[r]
        centres, vels = self.tracked_pos[r, t], self.tracked_vel[r, t]  # (n, K, 3)
        est = chain_points_batch(q_hat, self._xi_est, self.arm.tendon_distance_m)  # (n, C + 1, 3)
        closest = closest_points_on_polylines(est, centres)  # (n, K, 3)
        diff = centres - closest
        dist = np.sqrt(np.sum(diff * diff, axis=-1))  # as np.linalg.norm of one vector
        present = self.present[r]
        slots = np.zeros((n, K, OBSTACLE_SLOT))
        slots[..., SLOT_CENTRE : SLOT_CENTRE + 3] = centres / POS_SCALE_M
        slots[..., SLOT_VELOCITY : SLOT_VELOCITY + 3] = vels / VEL_SCALE_M_S
        slots[..., SLOT_RADIUS] = self.radius[r] / RADIUS_SCALE_M
        slots[..., SLOT_PRESENT] = 1.0
        slots[..., SLOT_CLEARANCE] = (dist - self.radius[r] - self.arm.body_radius_m) / CLEARANCE_SCALE_M
        safe = np.where(dist > 0.0, dist, 1.0)
        slots[..., SLOT_DIRECTION : SLOT_DIRECTION + 3] = np.where((dist > 0.0)[..., None], diff / safe[..., None], 0.0)
        slots[~present] = 0.0
        slots[~present, SLOT_CLEARANCE] = CLEARANCE_OBS_MAX
        o[:, L["obstacles"]] = slots.reshape(n, -1)
        o[:, L["prev_action"]] = self.prev_action[r]
        out = np.clip(o, self._obs_low, self._obs_high).astype(np.float32)
        if self.residual:
            self.base[r] = self._base_action(out)
            out[:, L["base_action"]] = self.base[r]
        return out

    def _base_action(self, obs: np.ndarray) -> np.ndarray:
        """The field's normalised action (n, 3S) on the observations ``obs`` (the single env's
        ``_base_action``: decoded as a policy reads them)."""
        L, n, S, K = self.layout, len(obs), self.S, self.K
        o = obs.astype(np.float64)
        q_hat = (o[:, L["q_hat"]] * self._h + self._c).reshape(n, S, 3)
        goal = o[:, L["goal"]] * POS_SCALE_M
        slots = o[:, L["obstacles"]].reshape(n, K, OBSTACLE_SLOT)
        centres = slots[..., SLOT_CENTRE : SLOT_CENTRE + 3] * POS_SCALE_M
        present = slots[..., SLOT_PRESENT] > 0.5
        pos, J = self._points_jacobians(q_hat, self._field_seg, self._field_xi)
        u = field_action(
            pos[:, 0], J[:, 0], goal, pos[:, 1:], J[:, 1:], centres, present, self.template.planner, self._field_one, self._field_vmax
        )
        return np.clip(u / self.arm.max_tendon_speed_m_s.reshape(-1), -1.0, 1.0)

    # ------------------------------------------------------------------ step
    def step(
        self, a: np.ndarray, rows: Optional[np.ndarray] = None
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        """Apply the actions ``a`` (n, 3S) in [-1, 1] to the envs ``rows`` (default all); returns their
        observations, rewards, terminated, truncated and the info dict of arrays."""
        r = np.arange(self.num_envs) if rows is None else rows
        n, S, arm, task = len(r), self.S, self.arm, self.task
        u = a.reshape(n, S, 3) * arm.max_tendon_speed_m_s
        self.q[r] = np.clip(self.q[r] + arm.dt_s * u, arm.tendon_min_m, arm.tendon_max_m)
        self.x[r] = self.x[r] + arm.dt_s * u.reshape(n, -1)  # the filter knows the command, not the end stops
        self.P[r] = self.P[r] + self.template.ekf_config.q_m2 * self._eye
        t = self.t[r]
        ends = self._points(self.q[r], self._tracker_seg, self._ones_m)  # (n, m, 3)
        seen = ~self.reading_missing[r, t]  # (n, m)
        self.valid[r] = seen
        self.readings[r] = np.where(seen[:, :, None], ends + self.tracker_noise[r, t], 0.0)
        if n:
            self._ekf_update(r, seen)
        self.t[r] = t + 1
        self.prev_action[r] = a
        self.clearance[r] = self._true_clearance(r)
        collided = self.clearance[r] < 0.0
        self.ever_collided[r] |= collided
        tip = self._points(self.q[r], self._tip_seg, self._tip_xi)[:, 0]
        e = np.sqrt(np.sum((tip - self.goal[r]) ** 2, axis=-1))
        reward = -(
            task.distance_weight * np.minimum(e / task.distance_scale_m, 1.0)
            + task.goal_weight * (e >= task.goal_tolerance_m)
            + task.effort_weight * np.mean(a * a, axis=1)
        ) - np.where(collided, task.collision_penalty, 0.0)
        terminated = collided & task.terminate_on_collision
        truncated = ~terminated & (self.t[r] >= task.max_episode_steps)
        info = self.infos(r, collided, tip, e)
        obs = self._observation(r)
        self.obs[r] = obs
        return obs, reward, terminated, truncated, info

    def infos(self, r: np.ndarray, collided: np.ndarray, tip: np.ndarray, e: Optional[np.ndarray] = None) -> Dict[str, np.ndarray]:
        """The single env's info keys for the envs ``r`` as arrays (``tip``: their true tips, m; ``e``
        their distances to the goal, m, if the caller has them)."""
        if e is None:
            e = np.sqrt(np.sum((tip - self.goal[r]) ** 2, axis=-1))
        n, S = len(r), self.S
        tip_hat = self._points(self.x[r].reshape(n, S, 3), self._tip_seg, self._tip_xi)[:, 0]
        return {
            "cost": collided.astype(np.float64),
            "is_success": ~self.ever_collided[r] & (e < self.task.goal_tolerance_m),
            "clearance_m": self.clearance[r].copy(),
            "collided": collided.copy(),
            "ever_collided": self.ever_collided[r].copy(),
            "tip_error_m": e,
            "est_tendon_error_m": np.sqrt(np.sum((self.x[r] - self.q[r].reshape(n, -1)) ** 2, axis=-1)),
            "est_tip_error_m": np.sqrt(np.sum((tip_hat - tip) ** 2, axis=-1)),
            "applied_action": self.prev_action[r].copy(),
        }

    def reset_infos(self, r: np.ndarray) -> Dict[str, np.ndarray]:
        """The infos of envs ``r`` just reset (the single env's reset info)."""
        tip = self._points(self.q[r], self._tip_seg, self._tip_xi)[:, 0]
        info = self.infos(r, np.zeros(len(r), dtype=bool), tip)
        if self.residual:
            info["base_action"], info["residual_action"] = self.base[r].copy(), np.zeros((len(r), 3 * self.S))
        return info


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
        self.batch.reset_rows(rows.tolist(), rngs, episodes)
        self._store_info(rows, self.batch.reset_infos(rows))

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
