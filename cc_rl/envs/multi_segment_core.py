"""The compiled multi-segment step and the batch that drives it (:class:`MultiSegmentBatch`, the state
of N arms; the single env is a batch of one, :mod:`cc_rl.envs.multi_segment_vector` a batch of N):
each arm's motion and tracker readings, its true clearance, reward and info, and its observation with
the residual's base action, for the rows of N arms, in the operations of the single env's numpy
reference step (:class:`cc_rl.envs.multi_segment_arm.MultiSegmentArmAvoidEnv` with ``compiled=False``).

The reference filters with the same compiled update (:func:`cc_rl._nb.chain.chain_ekf_update`) and
commands its residual base with the same compiled field (:func:`cc_rl._nb.chain.chain_field`), and the
true arm, the flags and the rewards come from the same compiled chain with the same sums in the same
order: those are the reference's floats. The observation agrees with the reference's numpy to
rounding before its float32 cast (the same float32 in every case tested).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Sequence, Tuple, cast

import numpy as np
from gymnasium import spaces

from cc_rl._nb.alloc import empty, empty_bool
from cc_rl._nb.chain import (
    chain_ekf_update_into,
    chain_field,
    chain_points_into,
    chain_positions,
    chain_tip,
    ekf_scratch,
    pose_tip,
)
from cc_rl._nb.geometry import chord_closest2, chord_distances2, first_min, segment_closest
from cc_rl._nb.jit import jit_kernel
from cc_rl.envs.layout import (
    CLEARANCE_OBS_MAX,
    CLEARANCE_SCALE_M,
    GOAL_ERROR_SCALE_M,
    N_EST_BODY_POINTS,
    OBS_PSP_XI,
    OBSTACLE_SLOT,
    POS_SCALE_M,
    RADIUS_SCALE_M,
    SLOT_CENTRE,
    SLOT_CLEARANCE,
    SLOT_DIRECTION,
    SLOT_PRESENT,
    SLOT_RADIUS,
    SLOT_VELOCITY,
    STD_REF_M,
    VEL_SCALE_M_S,
)
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.planner import field_gains, field_points

#: ``info["clearance_m"]`` with no sphere present (m), as on one segment.
CLEARANCE_NO_SPHERE_M = 1.0

#: The observation's blocks, in the order of ``lay`` (their first index; -1 where absent).
OBS_BLOCKS = (
    "q_hat",
    "q_std_log",
    "tracker_reading",
    "tracker_valid",
    "psp_hat",
    "goal",
    "goal_error_hat",
    "obstacles",
    "prev_action",
    "base_action",
)
L_QHAT, L_QSTD, L_READ, L_VALID, L_PSP, L_GOAL, L_GERR, L_OBS, L_PREV, L_BASE = range(len(OBS_BLOCKS))

#: The task's numbers in ``task`` (TaskConfig's fields).
T_DW, T_DSCALE, T_GW, T_TOL, T_EW, T_PEN, T_TERM, T_STEPS = range(8)


@jit_kernel
def advance_rows(rows, a, vmax, dt, qmin, qmax, q_m2, r_m2, seg_track, d, noise, missing, t, q, x, P, readings, valid):
    """The step of the arms ``rows`` up to their new estimate, under the applied actions ``a`` (n, 3 S)
    in [-1, 1]: ``q`` (N, S, 3) moves by ``dt vmax a`` within ``[qmin, qmax]``; the EKF predicts
    (the estimate ``x`` (N, 3 S) by the same command without the end stops, ``P`` (N, 3 S, 3 S) by
    ``q_m2 I``); the trackers at the ends of the segments ``seg_track`` (m,) read the true ends plus
    the episode's ``noise`` (N, T, m, 3) at step ``t``, or nothing where ``missing`` (N, T, m), into
    ``readings`` (N, m, 3) (0 where missing) and ``valid`` (N, m); and the EKF updates with them
    (:func:`cc_rl._nb.chain.chain_ekf_update_into`, its noise ``r_m2`` (m,), clipped to the tendon box)."""
    S = q.shape[1]
    m = seg_track.shape[0]
    ones = np.ones(m)
    seen = empty_bool(m)
    pos, Rb, tb = empty((m, 3)), empty((S + 1, 3, 3)), empty((S + 1, 3))  # written by the chain before they are read
    lo, hi = qmin.reshape(3 * S), qmax.reshape(3 * S)
    ws = ekf_scratch(S, m)  # the update's scratch, once per call
    for i in range(rows.shape[0]):
        n = rows[i]
        for j in range(S):
            for k in range(3):
                u = a[i, 3 * j + k] * vmax[j, k]
                q[n, j, k] = min(max(q[n, j, k] + dt * u, qmin[j, k]), qmax[j, k])
                x[n, 3 * j + k] = x[n, 3 * j + k] + dt * u
        for r in range(3 * S):
            P[n, r, r] = P[n, r, r] + q_m2
        chain_positions(q[n], seg_track, ones, d, Rb, tb, pos)
        s = t[n]
        for k in range(m):
            seen[k] = not missing[n, s, k]
            valid[n, k] = 1.0 if seen[k] else 0.0
            for c in range(3):
                readings[n, k, c] = pos[k, c] + noise[n, s, k, c] if seen[k] else 0.0
        chain_ekf_update_into(x[n], P[n], readings[n], seen, seg_track, r_m2, d, lo, hi, ws)


def task_params(task: Any) -> np.ndarray:
    """A ``TaskConfig``'s numbers as :func:`step_reward` and :func:`finish_rows` read them (``T_*``)."""
    prm = np.zeros(8)
    prm[[T_DW, T_DSCALE, T_GW, T_TOL, T_EW, T_PEN, T_TERM, T_STEPS]] = (
        task.distance_weight, task.distance_scale_m, task.goal_weight, task.goal_tolerance_m, task.effort_weight,
        task.collision_penalty, float(task.terminate_on_collision), task.max_episode_steps,
    )  # fmt: skip
    return prm


@jit_kernel
def step_reward(e, a, collided, task):
    """The step's reward (the one-segment task's) for the true tip ``e`` m from the goal, the applied
    action ``a`` (3 S,) and a collision; ``task`` from :func:`task_params`. The single and the batched
    env both reward through it (the effort's sum in one order)."""
    effort = 0.0
    for c in range(a.shape[0]):
        effort += a[c] * a[c]
    miss = 1.0 if e >= task[T_TOL] else 0.0
    return -(task[T_DW] * min(e / task[T_DSCALE], 1.0) + task[T_GW] * miss + task[T_EW] * (effort / a.shape[0])) - (
        task[T_PEN] if collided else 0.0
    )


@jit_kernel
def finish_rows(rows, a, stepping, q, x, goal, radius, present, opos, t, n_body, d, body_r, task, ever, out):
    """The true clearance, reward and info of the arms ``rows`` after their step (``stepping``; at a
    reset: no reward, ``ever`` untouched). ``out`` (n, 8): clearance m, collided, reward, terminated,
    truncated, the true tip's distance to the goal m, the estimate's tendon error m and tip error m."""
    S = q.shape[1]
    nc = S * (n_body - 1)  # the true body's chords
    pts = empty((4, nc + 1))  # its points' x, y, z rows, then the chords' squared distances; written before read
    body, xs, ys, zs, d2 = pts[:3].T, pts[0], pts[1], pts[2], pts[3]  # (chain_points_into writes (P, 3): the rows' transpose)
    Rb, tb = empty((S + 1, 3, 3)), empty((S + 1, 3))  # written by the chain before they are read
    for i in range(rows.shape[0]):
        n = rows[i]
        clr = CLEARANCE_NO_SPHERE_M
        anyp = False
        for k in range(present.shape[1]):
            anyp = anyp or present[n, k]
        if anyp:
            chain_points_into(q[n], n_body, d, body)
            clr = np.inf
            for k in range(present.shape[1]):
                if present[n, k]:
                    c = opos[n, t[n], k]
                    chord_distances2(xs, ys, zs, nc, c[0], c[1], c[2], d2)  # polyline_dist2_point's floats, vectorised
                    dist = math.sqrt(first_min(d2, nc)[1]) - radius[n, k] - body_r
                    clr = min(clr, dist)
        collided = clr < 0.0
        tx, ty, tz = chain_tip(q[n], d, Rb, tb)
        dx, dy, dz = tx - goal[n, 0], ty - goal[n, 1], tz - goal[n, 2]
        e = math.sqrt(dx * dx + dy * dy + dz * dz)
        hx, hy, hz = chain_tip(x[n].reshape((S, 3)), d, Rb, tb)
        ex, ey, ez = hx - tx, hy - ty, hz - tz
        eq = 0.0
        for j in range(S):
            for k in range(3):
                w = x[n, 3 * j + k] - q[n, j, k]
                eq += w * w
        out[i, 0], out[i, 1], out[i, 5] = clr, 1.0 if (collided and stepping) else 0.0, e
        out[i, 6], out[i, 7] = math.sqrt(eq), math.sqrt(ex * ex + ey * ey + ez * ez)
        out[i, 2], out[i, 3], out[i, 4] = 0.0, 0.0, 0.0
        if stepping:
            reward = step_reward(e, a[i], collided, task)
            ever[n] = ever[n] or collided
            terminated = collided and task[T_TERM] > 0.5
            out[i, 2], out[i, 3] = reward, 1.0 if terminated else 0.0
            out[i, 4] = 1.0 if (not terminated and t[n] >= task[T_STEPS]) else 0.0


@jit_kernel
def observe_rows(
    rows, x, P, readings, valid, prev, goal, radius, present, tpos, tvel, t, c, h, psp_seg, psp_xi, n_est, d, body_r, lo, hi, lay,
    fseg, fxi, gains, vmax, obs, base,
):  # fmt: skip
    """The observations (float32) of the arms ``rows`` into ``obs`` (N, D), and with ``lay[L_BASE] >= 0``
    the base field's normalised action on each (decoded from that float32 observation, as a policy
    reads it) into ``base`` (N, 3 S) and the observation's base block. ``c``/``h`` (3 S,) the tendon
    scales, ``lo``/``hi`` (D,) the bounds, ``lay`` the blocks' first indices (:data:`OBS_BLOCKS`); the
    field's points ``(fseg, fxi)`` and ``gains`` as :func:`chain_field`'s, ``vmax`` (3 S,) the motor
    limits the field saturates at and the action is normalised by."""
    S = x.shape[1] // 3
    m, K, D = valid.shape[1], present.shape[1], obs.shape[1]
    o = empty(D)  # every entry written below before the cast
    q = empty((S, 3))  # the estimate, written per arm
    npsp = psp_seg.shape[0]
    ppos, Rb, tb = empty((npsp, 3)), empty((S + 1, 3, 3)), empty((S + 1, 3))  # written by the chain
    dR, de = empty((S, 3, 3, 3)), empty((S, 3, 3))  # likewise
    ne = S * (n_est - 1)  # the estimated body's chords
    est = empty((4, ne + 1))  # its points' x, y, z rows (written by the chain), then the chords' squared distances
    est_body, exs, eys, ezs, ed2 = est[:3].T, est[0], est[1], est[2], est[3]
    nf = fseg.shape[0]
    fpos, fJ, rep, u = empty((nf, 3)), empty((nf, 3, 3 * S)), empty(3 * S), empty(3 * S)  # chain_field's scratch
    qd, gd, cd, pd = empty((S, 3)), empty(3), empty((K, 3)), empty_bool(K)  # the decoded observation
    residual = lay[L_BASE] >= 0
    for i in range(rows.shape[0]):
        n = rows[i]
        s = t[n]
        for j in range(3 * S):
            q[j // 3, j % 3] = x[n, j]
            o[lay[L_QHAT] + j] = (x[n, j] - c[j]) / h[j]
            o[lay[L_QSTD] + j] = math.log10(math.sqrt(max(P[n, j, j], 1e-300)) / STD_REF_M)
            o[lay[L_PREV] + j] = prev[n, j]
            if residual:
                o[lay[L_BASE] + j] = 0.0  # set below, from this observation
        for k in range(m):
            for r in range(3):
                o[lay[L_READ] + 3 * k + r] = readings[n, k, r] / POS_SCALE_M
            o[lay[L_VALID] + k] = valid[n, k]
        chain_positions(q, psp_seg, psp_xi, d, Rb, tb, ppos)
        for p in range(npsp):
            for r in range(3):
                o[lay[L_PSP] + 3 * p + r] = ppos[p, r] / POS_SCALE_M
        tip = pose_tip(q, d, Rb, tb)  # the estimate's poses, just written by the chain
        for r in range(3):
            o[lay[L_GOAL] + r] = goal[n, r] / POS_SCALE_M
            o[lay[L_GERR] + r] = (goal[n, r] - tip[r]) / GOAL_ERROR_SCALE_M
        chain_points_into(q, n_est, d, est_body)
        for k in range(K):
            b = lay[L_OBS] + OBSTACLE_SLOT * k
            for e in range(OBSTACLE_SLOT):
                o[b + e] = 0.0
            if not present[n, k]:
                o[b + SLOT_CLEARANCE] = CLEARANCE_OBS_MAX
                continue
            cx, cy, cz = tpos[n, s, k, 0], tpos[n, s, k, 1], tpos[n, s, k, 2]
            # the estimated body's point nearest the centre: on its nearest chord, the first on ties (every
            # chord's distance in one vectorised loop, then segment_closest on that chord: the same floats for finite arms)
            chord_closest2(exs, eys, ezs, ne, cx, cy, cz, ed2)
            p, _ = first_min(ed2, ne)
            best, bx, by, bz = segment_closest(exs[p], eys[p], ezs[p], exs[p + 1], eys[p + 1], ezs[p + 1], cx, cy, cz)
            dx, dy, dz = cx - bx, cy - by, cz - bz
            dist = math.sqrt(best)
            o[b + SLOT_CENTRE], o[b + SLOT_CENTRE + 1], o[b + SLOT_CENTRE + 2] = cx / POS_SCALE_M, cy / POS_SCALE_M, cz / POS_SCALE_M
            for r in range(3):
                o[b + SLOT_VELOCITY + r] = tvel[n, s, k, r] / VEL_SCALE_M_S
            o[b + SLOT_RADIUS] = radius[n, k] / RADIUS_SCALE_M
            o[b + SLOT_PRESENT] = 1.0
            o[b + SLOT_CLEARANCE] = (dist - radius[n, k] - body_r) / CLEARANCE_SCALE_M
            if dist > 0.0:
                o[b + SLOT_DIRECTION], o[b + SLOT_DIRECTION + 1], o[b + SLOT_DIRECTION + 2] = dx / dist, dy / dist, dz / dist
        for j in range(D):
            obs[n, j] = np.float32(min(max(o[j], np.float64(lo[j])), np.float64(hi[j])))
        if residual:
            for j in range(3 * S):
                qd[j // 3, j % 3] = np.float64(obs[n, lay[L_QHAT] + j]) * h[j] + c[j]
            for r in range(3):
                gd[r] = np.float64(obs[n, lay[L_GOAL] + r]) * POS_SCALE_M
            for k in range(K):
                b = lay[L_OBS] + OBSTACLE_SLOT * k
                for r in range(3):
                    cd[k, r] = np.float64(obs[n, b + SLOT_CENTRE + r]) * POS_SCALE_M
                pd[k] = np.float64(obs[n, b + SLOT_PRESENT]) > 0.5
            chain_field(qd, gd, cd, pd, fseg, fxi, d, gains, vmax, Rb, tb, dR, de, fpos, fJ, rep, u)
            for j in range(3 * S):
                base[n, j] = min(max(u[j] / vmax[j], -1.0), 1.0)
                obs[n, lay[L_BASE] + j] = np.float32(base[n, j])


def observed_psps(n_segments: int) -> Tuple[np.ndarray, np.ndarray]:
    """The observation's PSPs ``(segment (9 S / 3,) int, xi)``: the paper's (``OBS_PSP_XI`` of every
    segment, tip segment first), whatever the base uses."""
    return np.repeat(np.arange(n_segments - 1, -1, -1), len(OBS_PSP_XI)), np.tile(np.asarray(OBS_PSP_XI, dtype=np.float64), n_segments)


def tendon_scales(arm: ms.SegmentedArm) -> Tuple[np.ndarray, np.ndarray]:
    """The centre ``c`` and half-width ``h`` (3S,) of every tendon's limits: ``q_hat``'s scaling."""
    lo, hi = arm.tendon_min_m.reshape(-1), arm.tendon_max_m.reshape(-1)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


class MultiSegmentBatch:
    """The state of N arms of one configuration and the single env's step on all of them (module
    docstring). ``template`` is a single env of that configuration: its spaces, layout, arm, EKF and
    task settings are read from it, and :meth:`reset_rows` draws with its sampler."""

    def __init__(self, template: Any, num_envs: int) -> None:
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
        self.residual_scale = float(env.config["residual_scale"]) if self.residual else 0.0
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
        self._all_rows = np.arange(N)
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
        every = rows is None  # all rows, in order: slices where fancy indexing would copy
        r = self._all_rows if every else np.ascontiguousarray(rows, dtype=np.int64)
        a = np.ascontiguousarray(a, dtype=np.float64)
        # the kernels index without bounds checks: what they would read out of range is refused here
        if not every and (r.ndim != 1 or (len(r) and (r.min() < 0 or r.max() >= self.num_envs))):
            raise ValueError(f"rows must be indices of the {self.num_envs} envs, got {r.tolist()[:8]}")
        if a.shape != (len(r), 3 * self.S):
            raise ValueError(f"actions must have shape ({len(r)}, {3 * self.S}) for these rows, got {a.shape}")
        sel = slice(None) if every else r
        if self.t[sel].max(initial=0) >= self.T:
            raise ValueError(f"env(s) {r[self.t[r] >= self.T].tolist()[:8]} ended their episode ({self.T} steps): reset them first")
        arm = self.arm
        advance_rows(
            r, a, arm.max_tendon_speed_m_s, arm.dt_s, arm.tendon_min_m, arm.tendon_max_m, self.template.ekf_config.q_m2,
            self._r_m2, self._tracker_seg, self._d, self.tracker_noise, self.reading_missing, self.t, self.q, self.x, self.P,
            self.readings, self.valid,
        )  # fmt: skip
        self.t[sel] += 1
        self.prev_action[sel] = a
        out = self._finish(r, a, True)
        self._observe(r)
        terminated, truncated = out[:, 3] > 0.5, out[:, 4] > 0.5
        return self.obs[sel].copy() if every else self.obs[r], out[:, 2], terminated, truncated, self._infos(sel, out)

    def _infos(self, r: Any, out: np.ndarray) -> Dict[str, np.ndarray]:
        """The single env's info keys for the envs ``r`` (indices, or a slice) as arrays, from
        :meth:`_finish`'s ``out``."""
        collided, e = out[:, 1] > 0.5, out[:, 5]
        ever = self.ever_collided[r].copy()
        return {
            "cost": out[:, 1].copy(),
            "is_success": ~ever & (e < self.task.goal_tolerance_m),
            "clearance_m": out[:, 0].copy(),
            "collided": collided,
            "ever_collided": ever,
            "tip_error_m": e.copy(),
            "est_tendon_error_m": out[:, 6].copy(),
            "est_tip_error_m": out[:, 7].copy(),
            "applied_action": self.prev_action[r].copy(),
        }
