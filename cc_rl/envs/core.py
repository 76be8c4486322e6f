"""The ONE simulation step of cc_rl: the per-arm kernels looped over N arms by
:class:`~cc_rl.envs.batch_sim.BatchSim` (loading an episode, measuring, observing, stepping).

The single env (:mod:`cc_rl.envs.tendon_arm_avoid`) and the batched VectorEnv both drive a
:class:`BatchSim`; nothing else in the project advances an arm. The maths lives in :mod:`cc_rl._nb`
(the packed layouts too) and mirrors the readable numpy references; ``tests/test_core.py`` holds
every kernel equal to them:

* kinematics (docs/model.md §1) -> :mod:`cc_rl.reference.kinematics` (the stable bending-vector form ``u, v``,
  even functions ``g1, g2`` with a series below ``w < 1e-2``), to 1e-12;
* EKF step (docs/model.md §4, eq. 13) -> :mod:`cc_rl.reference.estimation`, to 1e-9 over whole trajectories;
* potential-field planner (docs/model.md §5) -> :mod:`cc_rl.reference.planner`, to 1e-9.

The observation and info tables are :mod:`cc_rl.envs.layout`; the threads :mod:`cc_rl.envs.threads`.

Kernels are ``@jit_kernel`` (:mod:`cc_rl._nb.jit`: fastmath OFF, results match numpy to ~1e-12) and
``error_model="numpy"`` (a division by zero gives inf/nan like numpy instead of raising). Nothing is
compiled at import: numba compiles (or loads its on-disk cache) at the first call, i.e. when the
first :class:`BatchSim` is built.

Step semantics (docs/architecture.md), for each arm ``i`` at step ``t -> t+1``:

1. Action ``a`` (N, 3): finite values are clipped to [-1, 1]. Residual variant
   (``residual_scale`` not None): ``a = clip(base + residual_scale * clip(r, -1, 1), -1, 1)`` where
   ``base`` is the planner on the current observation's quantities (EKF estimate, goal, tracked
   obstacles) divided by the motor limit, computed here in float64.
2. Commanded tendon speeds ``u = a * max_tendon_speed_m_s``; the TRUE arm moves
   ``q <- clip(q + dt u, tendon_min_m, tendon_max_m)`` per tendon (end stops).
3. Obstacles advance to step ``t+1``. Clearance on the TRUE body: ``n_body_points`` backbone points
   at ``xi = linspace(0, 1, n)`` of the true arm form a polyline; for each present obstacle the
   point-to-segment distance from its true centre, minus its radius, minus ``body_radius_m``;
   ``clearance_m`` is the minimum over obstacles, and :data:`CLEARANCE_NO_OBSTACLE` (1.0 m) when no
   obstacle is present. ``collided = clearance_m < 0``.
   The true arm has ``d = spec.true_tendon_distance_m`` and arc length
   ``s = spec.true_length_scale * mean(q)``; since the bending vector is homogeneous of degree 0 in
   ``q`` this is exactly ``kinematics.position(true_length_scale * q, xi, true_tendon_distance_m)``.
4. Tip reading ``y = p_true(q, 1) + tip_noise[t+1]`` unless ``reading_missing[t+1]``; the EKF predicts
   with the COMMANDED ``u`` (it does not know about end stops) and updates with ``y`` when present
   (predict only otherwise).
5. Observation (float32, clipped to :attr:`BatchSim.obs_low`/``obs_high``), reward, flags, info;
   the residual variant computes the next ``base``.

Reward (TaskConfig): ``r = -(w_d min(e / distance_scale_m, 1) + w_g [e >= goal_tolerance_m] +
effort_weight mean(a^2)) - collision_penalty * collided`` with ``e`` the true tip error and ``a`` the
applied action; ``collision_penalty`` is ``(T + 1) c_max`` in ``"penalty"`` mode, 0 in
``"constrained"`` mode. ``is_success`` is evaluated at every step as (no collision so far in the
episode) and (true tip error < goal_tolerance_m); it is meaningful at the episode's last step.
``terminated = collided`` in ``"penalty"`` mode; ``truncated`` = the step count reached
``max_episode_steps`` and not terminated. Stepping an arm past its last step keeps the
last obstacle/noise row (no out-of-bounds read); auto-reset is the caller's job (``load_episode``).
"""

from __future__ import annotations

import math

import numpy as np

from cc_rl._nb.alloc import empty
from cc_rl._nb.ekf import ekf_step
from cc_rl._nb.jit import jit_kernel
from cc_rl._nb.kinematics import position_point
from cc_rl._nb.lanes import (
    L_CLEAR,
    LANES,
    block_clearance,
    block_closest,
    clearance_len,
    closest,
    closest_len,
    set_arm,
    set_body,
    set_idle,
    set_idle_body,
    set_obstacle,
    set_point,
)
from cc_rl._nb.layouts import (
    E_GOAL,
    E_RAD,
    E_TRUED,
    E_TRUES,
    F_D,
    F_GOAL,
    F_Q0,
    F_QHAT0,
    F_RAD,
    F_S,
    I_ACT,
    I_BASE,
    I_CLEAR,
    I_COLL,
    I_COST,
    I_ESTQ,
    I_ESTTIP,
    I_EVER,
    I_RESID,
    I_SUCC,
    I_TIPERR,
    N_ROW_TAIL,
    N_SCRATCH_SLOT,
    P_BODY_R,
    P_D,
    P_DSCALE,
    P_DT,
    P_K,
    P_NBODY,
    P_P0,
    P_PEN,
    P_Q,
    P_QC,
    P_QH,
    P_QMAX,
    P_QMIN,
    P_R,
    P_RES,
    P_RESSCALE,
    P_T,
    P_TERM,
    P_TOL,
    P_VMAX,
    P_WD,
    P_WE,
    P_WG,
    R_CENTRE,
    R_TAIL,
    R_TRACKED,
    R_TRACKED_VEL,
    RT_MISSING,
    RT_TIP_NOISE,
    S_BASE,
    S_P,
    S_PREV,
    S_Q,
    S_X,
    S_Y,
    S_YVALID,
    WS_CENTRES,
    WS_PRESENT,
)
from cc_rl._nb.planner import planner_u
from cc_rl.envs.layout import (
    CLEARANCE_OBS_MAX,
    CLEARANCE_SCALE_M,
    GOAL_ERROR_SCALE_M,
    N_EST_BODY_POINTS,
    OBS_GOAL,
    OBS_OBSTACLES,
    OBS_PSP_HAT,
    OBS_PSP_XI,
    OBS_Q_HAT,
    OBS_Q_STD_LOG,
    OBS_TIP_READING,
    OBS_TIP_VALID,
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
from cc_rl.envs.threads import prefetch
from cc_rl.scenarios.compiled import sample_nb

__all__ = ["load_arrays", "sample_and_load", "sample_and_load_listed", "step_all", "step_range", "first_bad", "new_scratch"]


@jit_kernel
def _clip(v, lo, hi):
    if v != v:  # NaN -> 0 (then clipped); never reached in a healthy run
        v = 0.0
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


# ==================================================================================================
# Per-arm step and batch loop
# ==================================================================================================
@jit_kernel
def _obs_put(obs, i, o, v, lo, hi):
    obs[i, o] = _clip(v, lo[o], hi[o])


@jit_kernel
def load_arrays(i, q0, qh0, goal, rad, pres, opos, ovel, pn, vn, tn, miss, d_true, scale, sim):
    """Write arm ``i``'s episode (the fields of an EpisodeSpec, ``k <= K`` slots, at least T+1 rows)
    into the buffers of ``sim`` (an :class:`cc_rl._nb.state.ArmBatchState`) and compute its first
    observation (:meth:`BatchSim.load_episode`)."""
    ep, es, st, prm = sim.ep, sim.es, sim.st, sim.prm
    reward, flags = sim.reward, sim.flags
    K, T = int(prm[P_K]), int(prm[P_T])
    k_in = rad.shape[0]
    for j in range(K):
        here = j < k_in and pres[j]
        for r in range(T + 1):
            for c in range(3):
                if here:
                    ep[i, r, R_CENTRE * K + 3 * j + c] = opos[r, j, c]
                    ep[i, r, R_TRACKED * K + 3 * j + c] = opos[r, j, c] + pn[r, j, c]
                    ep[i, r, R_TRACKED_VEL * K + 3 * j + c] = ovel[r, j, c] + vn[r, j, c]
                else:
                    ep[i, r, R_CENTRE * K + 3 * j + c] = 0.0
                    ep[i, r, R_TRACKED * K + 3 * j + c] = 0.0
                    ep[i, r, R_TRACKED_VEL * K + 3 * j + c] = 0.0
    tail = R_TAIL * K
    for c in range(N_ROW_TAIL):
        ep[i, 0, tail + c] = 0.0
    for r in range(T):
        for c in range(3):
            ep[i, r + 1, tail + RT_TIP_NOISE + c] = tn[r, c]
        ep[i, r + 1, tail + RT_MISSING] = 1.0 if miss[r] else 0.0
    es[i, :] = 0.0
    for c in range(3):
        es[i, E_GOAL + c] = goal[c]
    es[i, E_TRUED], es[i, E_TRUES] = d_true, scale
    for j in range(k_in):
        es[i, E_RAD + j] = rad[j] if pres[j] else 0.0
        es[i, E_RAD + K + j] = 1.0 if pres[j] else 0.0
    st[i, :] = 0.0
    for c in range(3):
        st[i, S_Q + c] = min(max(q0[c], prm[P_QMIN]), prm[P_QMAX])
        st[i, S_X + c] = qh0[c]
        st[i, S_P + 4 * c] = prm[P_P0]
    flags[i, 0], flags[i, 1] = False, False
    reward[i] = 0.0
    _arms(i, i + 1, np.zeros((0, 3)), sim, np.zeros(0, dtype=np.bool_), np.zeros(_scratch_len(K)), True)


@jit_kernel
def sample_and_load(rng, i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64, sim):
    """Draw arm ``i``'s next episode from its generator with the compiled sampler (``sp ... native_next64``
    = :attr:`cc_rl.scenarios.EpisodeSampler.kernel_args`) and load it into ``sim``, in one compiled call
    without the GIL. Returns the sampler's status (0 = loaded)."""
    prm = sim.prm
    K, T = int(prm[P_K]), int(prm[P_T])
    status, f, pos, vel, tn, miss, pn, vn, _ = sample_nb(
        rng, sp, T, K, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64
    )
    if status != 0:
        return status
    load_arrays(
        i,
        f[F_Q0 : F_Q0 + 3],
        f[F_QHAT0 : F_QHAT0 + 3],
        f[F_GOAL : F_GOAL + 3],
        f[F_RAD : F_RAD + K],
        f[F_RAD + K : F_RAD + 2 * K] > 0.5,
        pos,
        vel,
        pn,
        vn,
        tn,
        miss,
        f[F_D],
        f[F_S],
        sim,
    )
    return 0


@jit_kernel
def sample_and_load_listed(rngs, i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64, sim):
    """:func:`sample_and_load` with arm ``i``'s generator ``rngs[i]`` from a numba typed List (passing
    a numpy Generator to numba costs ~20 us of typing and unboxing per call; a typed List ~1 us)."""
    return sample_and_load(rngs[i], i, sp, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, times, guard, native_next64, sim)


@jit_kernel
def first_bad(actions):
    """Index of the first arm whose action is not finite, or -1."""
    for i in range(actions.shape[0]):
        for k in range(3):
            if not math.isfinite(actions[i, k]):
                return i
    return -1


@jit_kernel
def _scratch_len(K):
    """The length of the step's float64 scratch per thread (layout SCRATCH_SLOT: the planner's tracked
    centres and present flags)."""
    return N_SCRATCH_SLOT * K


def new_scratch(K: int) -> np.ndarray:
    """Per-thread float64 scratch of the step kernel (see :func:`step_range`)."""
    return np.zeros(_scratch_len(K))


@jit_kernel
def step_all(actions, sim, skip, work):
    """Advance all N arms of ``sim`` (an :class:`cc_rl._nb.state.ArmBatchState`) one step (serial;
    ``work`` = :func:`new_scratch`, reused: no allocation). Returns -1, or the index of the first arm
    whose action is not finite (then nothing at all was modified)."""
    bad = first_bad(actions)
    if bad >= 0:
        return bad
    step_range(0, actions.shape[0], actions, sim, skip, work)
    return -1


@jit_kernel
def step_range(a0, a1, actions, sim, skip, work):
    """Advance arms ``a0 .. a1-1`` of ``sim`` one step (actions already checked finite), except those
    with ``skip[i]`` (``skip`` (N,) bool, or empty: none skipped); ``work`` scratch."""
    _arms(a0, a1, actions, sim, skip, work, False)


@jit_kernel
def _arms(a0, a1, actions, sim, skip, work, init):
    """The one per-arm loop: step arms ``a0 .. a1-1`` (:func:`step_range`), or, ``init``, give the arms
    just loaded (:func:`load_arrays`) their first measurements, observation and base action.

    The arms go in blocks of :data:`~cc_rl._nb.lanes.LANES`, so that their bodies' geometry (the true
    bodies' clearances, the estimated bodies' closest points) is computed side by side in SIMD lanes
    (:mod:`cc_rl._nb.lanes`: the same floats as one arm at a time); each arm's steps are otherwise in
    the order of the module docstring. The per-arm parts are
    inline on purpose: a helper taking the buffers would bind each array argument per arm, and every
    binding (like every array view) costs an atomic reference count. numba
    compiles it twice, for ``init`` True and False (a literal at both call sites), so the step's
    loop has no init branches."""
    prm, psp_xi, ep, es, st, t = sim.prm, sim.psp_xi, sim.ep, sim.es, sim.st, sim.t
    obs, lo, hi, rew, flags, info = sim.obs, sim.lo, sim.hi, sim.reward, sim.flags, sim.info
    ubuf = work
    T = int(prm[P_T])
    K = int(prm[P_K])
    vmax, dt = prm[P_VMAX], prm[P_DT]
    qmin, qmax = prm[P_QMIN], prm[P_QMAX]
    residual = prm[P_RES] > 0.5
    rs = prm[P_RESSCALE]
    d = prm[P_D]
    qc, qh = prm[P_QC], prm[P_QH]
    body_r = prm[P_BODY_R]
    n_body = int(prm[P_NBODY])
    ep_addr, W = ep.ctypes.data, ep.shape[2]
    epf = ep.reshape(ep.size)  # offsets into it instead of views
    nb = N_EST_BODY_POINTS
    # the blocks of the true bodies' clearances and of the estimated bodies' closest points
    # (cc_rl._nb.lanes), once per call; written before they are read
    blk = empty(clearance_len(K, n_body))
    cblk = empty(closest_len(K, nb))
    skipping = skip.shape[0] > 0
    # Blocks of LANES arms, in five phases: 1-3 for each arm (action, true arm, step count); every
    # true body's clearance at once, one arm per SIMD lane (block_clearance); for each arm the tip,
    # reading, EKF, reward, flags and the observation up to the goal error; every estimated body's
    # closest points at once (block_closest); for each arm the obstacle slots, the previous action and
    # the residual variant's base action.
    for b0 in range(a0, a1, LANES):
        b1 = min(b0 + LANES, a1)
        for i in range(b0, b0 + LANES):
            lane = i - b0
            if i >= b1 or (skipping and skip[i]):
                set_idle(blk, lane, K)
                continue
            if init:
                t[i] = 0
                row = 0
            else:
                # 1. action
                for k in range(3):
                    ak = min(1.0, max(-1.0, actions[i, k]))
                    if residual:
                        bk = st[i, S_BASE + k]
                        info[i, I_BASE + k] = bk
                        info[i, I_RESID + k] = ak
                        ak = min(1.0, max(-1.0, bk + rs * ak))
                    info[i, I_ACT + k] = ak
                    st[i, S_PREV + k] = ak
                # 2. true arm, end stops
                for k in range(3):
                    qk = st[i, S_Q + k] + dt * (info[i, I_ACT + k] * vmax)
                    st[i, S_Q + k] = min(qmax, max(qmin, qk))
                # 3. obstacles at t+1
                t1 = t[i] + 1
                t[i] = t1
                row = t1 if t1 <= T else T
            # the true body and the obstacles' true centres at t+1, into the block
            set_arm(blk, lane, st[i, S_Q], st[i, S_Q + 1], st[i, S_Q + 2], es[i, E_TRUED], es[i, E_TRUES], n_body)
            c0 = (i * (T + 1) + row) * W + R_CENTRE * K
            for j in range(K):
                c = c0 + 3 * j
                set_obstacle(blk, lane, j, epf[c], epf[c + 1], epf[c + 2], es[i, E_RAD + j], es[i, E_RAD + K + j])
        block_clearance(blk, n_body, K, body_r)
        for i in range(b0, b1):
            # The episode rows of successive arms lie ~100 KB apart, beyond the hardware prefetcher's
            # reach: ask for the row of the next block's arm in this lane now (a hint, no effect on results).
            ip = i + LANES
            if ip < a1:
                rp = t[ip] + 1
                addr = ep_addr + ((ip * (T + 1) + (rp if rp <= T else T)) * W) * 8
                for off in range(0, W * 8 + 63, 64):
                    prefetch(addr + min(off, W * 8 - 1))  # type: ignore[call-arg]  # numba intrinsic: called in jit code without its typing context
            if skipping and skip[i]:
                continue
            t1 = t[i]
            row = t1 if t1 <= T else T
            # the applied action's square sum, in the order the reward always summed it (info is
            # float64: the stored actions are the ones phase 1 applied, exactly)
            msq = 0.0
            if not init:
                for k in range(3):
                    msq += info[i, I_ACT + k] * info[i, I_ACT + k]
            q0, q1, q2 = st[i, S_Q], st[i, S_Q + 1], st[i, S_Q + 2]
            td, ts = es[i, E_TRUED], es[i, E_TRUES]
            clear = blk[L_CLEAR * LANES + (i - b0)]
            info[i, I_CLEAR] = clear
            coll = clear < 0.0
            info[i, I_COLL] = 1.0 if coll else 0.0
            info[i, I_COST] = info[i, I_COLL]
            tx, ty, tz = position_point(q0, q1, q2, 1.0, td, ts)
            info[i, I_TIPERR] = math.sqrt((tx - es[i, E_GOAL]) ** 2 + (ty - es[i, E_GOAL + 1]) ** 2 + (tz - es[i, E_GOAL + 2]) ** 2)
            ever = coll
            if init:
                info[i, I_EVER] = 1.0 if coll else 0.0
                info[i, I_SUCC] = 0.0
                for k in range(9):
                    info[i, I_ACT + k] = 0.0
            else:
                ever = coll or info[i, I_EVER] > 0.5
                info[i, I_EVER] = 1.0 if ever else 0.0
                # 4. tip reading, EKF
                nrow = row if row >= 1 else 1
                tail = R_TAIL * K
                missing = ep[i, nrow, tail + RT_MISSING] > 0.5
                if missing:
                    for k in range(4):
                        st[i, S_Y + k] = 0.0
                else:
                    st[i, S_Y] = tx + ep[i, nrow, tail + RT_TIP_NOISE]
                    st[i, S_Y + 1] = ty + ep[i, nrow, tail + RT_TIP_NOISE + 1]
                    st[i, S_Y + 2] = tz + ep[i, nrow, tail + RT_TIP_NOISE + 2]
                    st[i, S_YVALID] = 1.0
                x0, x1, x2, Pn = ekf_step(
                    st[i, S_X],
                    st[i, S_X + 1],
                    st[i, S_X + 2],
                    (
                        st[i, S_P],
                        st[i, S_P + 1],
                        st[i, S_P + 2],
                        st[i, S_P + 3],
                        st[i, S_P + 4],
                        st[i, S_P + 5],
                        st[i, S_P + 6],
                        st[i, S_P + 7],
                        st[i, S_P + 8],
                    ),
                    info[i, I_ACT] * vmax,
                    info[i, I_ACT + 1] * vmax,
                    info[i, I_ACT + 2] * vmax,
                    not missing,
                    st[i, S_Y],
                    st[i, S_Y + 1],
                    st[i, S_Y + 2],
                    dt,
                    prm[P_Q],
                    prm[P_R],
                    d,
                )
                st[i, S_X], st[i, S_X + 1], st[i, S_X + 2] = x0, x1, x2
                for k in range(9):
                    st[i, S_P + k] = Pn[k]
            # estimate errors (after the EKF update)
            x0, x1, x2 = st[i, S_X], st[i, S_X + 1], st[i, S_X + 2]
            info[i, I_ESTQ] = math.sqrt((x0 - q0) ** 2 + (x1 - q1) ** 2 + (x2 - q2) ** 2)
            hx, hy, hz = position_point(x0, x1, x2, 1.0, d, 1.0)
            info[i, I_ESTTIP] = math.sqrt((hx - tx) ** 2 + (hy - ty) ** 2 + (hz - tz) ** 2)
            if not init:
                # 5. reward, flags
                tip_err = info[i, I_TIPERR]
                cost = prm[P_WD] * min(tip_err / prm[P_DSCALE], 1.0) + prm[P_WE] * (msq / 3.0)
                if not tip_err < prm[P_TOL]:
                    cost += prm[P_WG]
                rew[i] = -cost - prm[P_PEN] if coll else -cost
                term = coll and prm[P_TERM] > 0.5
                flags[i, 0] = term
                flags[i, 1] = (t1 >= T) and not term
                info[i, I_SUCC] = 1.0 if ((not ever) and tip_err < prm[P_TOL]) else 0.0
            # 6. the observation from EKF, sensor and tracker state only (its layout and scales are
            # cc_rl.envs.layout.obs_layout's OBS_* / SLOT_* offsets; the running offset o walks its blocks
            # in order), and the residual variant's next base action
            for k in range(3):  # q_hat
                _obs_put(obs, i, OBS_Q_HAT + k, (st[i, S_X + k] - qc) / qh, lo, hi)
            for k in range(3):  # q_std_log
                pk = st[i, S_P + 4 * k]
                sd = math.sqrt(pk) if pk > 1e-12 else 1e-6
                _obs_put(obs, i, OBS_Q_STD_LOG + k, math.log10(sd / STD_REF_M), lo, hi)
            for k in range(3):  # tip_reading
                _obs_put(obs, i, OBS_TIP_READING + k, st[i, S_Y + k] / POS_SCALE_M, lo, hi)
            _obs_put(obs, i, OBS_TIP_VALID, st[i, S_YVALID], lo, hi)
            o = OBS_PSP_HAT
            for k in range(len(OBS_PSP_XI)):  # psp_hat
                if OBS_PSP_XI[k] == 1.0:
                    px, py, pz = hx, hy, hz
                else:
                    px, py, pz = position_point(x0, x1, x2, OBS_PSP_XI[k], d, 1.0)
                _obs_put(obs, i, o, px / POS_SCALE_M, lo, hi)
                _obs_put(obs, i, o + 1, py / POS_SCALE_M, lo, hi)
                _obs_put(obs, i, o + 2, pz / POS_SCALE_M, lo, hi)
                o += 3
            for k in range(3):  # goal
                _obs_put(obs, i, o + k, es[i, E_GOAL + k] / POS_SCALE_M, lo, hi)
            o += 3
            for k in range(3):  # goal_error_hat
                _obs_put(obs, i, o + k, (es[i, E_GOAL + k] - (hx, hy, hz)[k]) / GOAL_ERROR_SCALE_M, lo, hi)
            # the estimated body (nominal model on the EKF estimate) and the tracked centres into the
            # block (cc_rl._nb.lanes.block_closest), for the clearance features: the base at the origin,
            # the inner points by the true body's recurrence (geometry.half_angle_step: one sin/cos for all
            # of them, not two sines each; the points agree with position_point to a few 1e-15 m, and only
            # the float32 clearance features read them), the last the estimated tip.
            set_body(cblk, i - b0, x0, x1, x2, d, nb, hx, hy, hz)
            for j in range(K):
                c = R_TRACKED * K + 3 * j
                set_point(cblk, i - b0, j, ep[i, row, c], ep[i, row, c + 1], ep[i, row, c + 2], es[i, E_RAD + K + j])
        for i in range(b0, b0 + LANES):
            if i >= b1 or (skipping and skip[i]):
                set_idle_body(cblk, i - b0, K)
        # every estimated body's first nearest chord and closest point per sphere, one arm per lane
        block_closest(cblk, nb, K)
        for i in range(b0, b1):
            if skipping and skip[i]:
                continue
            t1 = t[i]
            row = t1 if t1 <= T else T
            o = OBS_OBSTACLES
            for j in range(K):  # obstacle slots
                if es[i, E_RAD + K + j] > 0.5:
                    c0 = R_TRACKED * K + 3 * j
                    ox, oy, oz = ep[i, row, c0], ep[i, row, c0 + 1], ep[i, row, c0 + 2]
                    for k in range(3):
                        _obs_put(obs, i, o + SLOT_CENTRE + k, ep[i, row, c0 + k] / POS_SCALE_M, lo, hi)
                        _obs_put(obs, i, o + SLOT_VELOCITY + k, ep[i, row, R_TRACKED_VEL * K + 3 * j + k] / VEL_SCALE_M_S, lo, hi)
                    rad = es[i, E_RAD + j]
                    _obs_put(obs, i, o + SLOT_RADIUS, rad / RADIUS_SCALE_M, lo, hi)
                    obs[i, o + SLOT_PRESENT] = 1.0
                    best, cx, cy, cz = closest(cblk, i - b0, j)
                    dist = math.sqrt(best)
                    _obs_put(obs, i, o + SLOT_CLEARANCE, (dist - rad - body_r) / CLEARANCE_SCALE_M, lo, hi)
                    inv = 1.0 / dist if dist > 0.0 else 0.0
                    _obs_put(obs, i, o + SLOT_DIRECTION, (ox - cx) * inv, lo, hi)
                    _obs_put(obs, i, o + SLOT_DIRECTION + 1, (oy - cy) * inv, lo, hi)
                    _obs_put(obs, i, o + SLOT_DIRECTION + 2, (oz - cz) * inv, lo, hi)
                else:
                    for k in range(OBSTACLE_SLOT):
                        obs[i, o + k] = 0.0
                    obs[i, o + SLOT_CLEARANCE] = CLEARANCE_OBS_MAX
                o += OBSTACLE_SLOT
            for k in range(3):  # prev_action
                _obs_put(obs, i, o + k, st[i, S_PREV + k], lo, hi)
            o += 3
            if residual:
                # The base action is the planner on the float32 OBSERVATION decoded to SI units (not on the
                # float64 internals), so that cc_rl.policies' planner fed the same observation reproduces it
                # (decode_observation: the same float operations; the planners' 3x3 solves agree to ~1e-9).
                # the tracked centres and present flags in the scratch (no allocation per step)
                centres, present = WS_CENTRES * K, WS_PRESENT * K
                for j in range(K):
                    s0 = OBS_OBSTACLES + OBSTACLE_SLOT * j
                    for k in range(3):
                        ubuf[centres + 3 * j + k] = np.float64(obs[i, s0 + SLOT_CENTRE + k]) * POS_SCALE_M  # tracked centre
                    ubuf[present + j] = obs[i, s0 + SLOT_PRESENT]  # present flag
                u = planner_u(
                    np.float64(obs[i, OBS_Q_HAT]) * qh + qc,  # q_hat
                    np.float64(obs[i, OBS_Q_HAT + 1]) * qh + qc,
                    np.float64(obs[i, OBS_Q_HAT + 2]) * qh + qc,
                    np.float64(obs[i, OBS_GOAL]) * POS_SCALE_M,  # goal
                    np.float64(obs[i, OBS_GOAL + 1]) * POS_SCALE_M,
                    np.float64(obs[i, OBS_GOAL + 2]) * POS_SCALE_M,
                    ubuf,
                    centres,
                    ubuf,
                    present,
                    K,
                    prm,
                    psp_xi,
                )
                for k in range(3):
                    b = u[k] / vmax
                    st[i, S_BASE + k] = b
                    _obs_put(obs, i, o + k, b, lo, hi)
            if init and residual:
                for k in range(3):
                    info[i, I_BASE + k] = st[i, S_BASE + k]
