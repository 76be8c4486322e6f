"""The Python-side holder of N arms: :class:`BatchSim`, its packed buffers advanced by the step
kernels of :mod:`cc_rl.envs.core` (layouts: :mod:`cc_rl._nb.layouts`, :mod:`cc_rl.envs.layout`)."""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import numpy as np
from numba import typed

from cc_rl._nb.layouts import (
    E_GOAL,
    E_RAD,
    E_TRUED,
    E_TRUES,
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
    N_EPISODE_FIXED,
    N_INFO,
    N_PARAMS,
    N_ROW_TAIL,
    N_STATE,
    PARAMS,
    R_CENTRE,
    R_TAIL,
    S_BASE,
    S_P,
    S_Q,
    S_X,
    pack_into,
)
from cc_rl._nb.state import FIELDS as STATE_FIELDS
from cc_rl._nb.state import arm_batch_state
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, TaskConfig
from cc_rl.envs import core, threads
from cc_rl.envs.layout import POS_SCALE_M, info_dict, obs_bounds, obs_layout
from cc_rl.envs.threads import zeros_huge_pages

__all__ = ["BatchSim"]


class BatchSim:
    """State of N arms in preallocated arrays, advanced by one numba kernel call per :meth:`step`.

    Observation-side quantities (``obs``, ``q_hat``, ``P``) come only from the EKF, the tip sensor and
    the obstacle tracker. The hidden truth (``true_q``, ``true_obstacle_pos``, true model mismatch) is
    exposed read-only for the oracle baseline and for rendering, never written into ``obs``.

    Attributes (N = ``num_envs``; arrays are live views, updated in place by each step):
        obs (N, obs_dim) float32, reward (N,) float64, terminated / truncated (N,) bool,
        step_count (N,) int64, clearance_m, collided, ever_collided, cost, is_success, tip_error_m,
        est_tendon_error_m, est_tip_error_m (N,) float64 (flags as 0.0/1.0), action, base_action,
        residual_action (N, 3) float64, q_hat (N, 3), P (N, 3, 3), true_q (N, 3) read-only,
        goal (N, 3), obstacle_radius (N, K), obstacle_present (N, K) bool, layout, obs_low, obs_high;
        the packed buffers read-only: flags (N, 2) bool (terminated, truncated), info (N, N_INFO)
        (columns: :data:`cc_rl.envs.layout.INFO_COLUMNS`).

    ``parallel`` (attribute, settable): None (default) = automatic: threads when ``num_envs >=``
    :data:`cc_rl.envs.threads.AUTO_PARALLEL_MIN_ENVS` and more than one core is usable, else serial; True = threads;
    False = serial. Threads split the arms into contiguous chunks, one per usable core, each run by the
    compiled kernel without the GIL on its own rows: bit-identical results whatever the split (the
    batched VectorEnv also shares out its episode draws over them). Measure with
    ``python -m cc_rl.experiments.bench``.
    """

    def __init__(
        self,
        num_envs: int,
        arm: ArmConfig,
        ekf: EKFConfig,
        planner: PlannerConfig,
        task: TaskConfig,
        max_obstacles: int = 3,
        n_body_points: int = 33,
        residual_scale: float | None = None,
        parallel: bool | None = None,
    ) -> None:
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not (isinstance(max_obstacles, (int, np.integer)) and max_obstacles >= 0):
            raise ValueError(f"max_obstacles must be an int >= 0, got {max_obstacles!r}")
        if not (isinstance(n_body_points, (int, np.integer)) and n_body_points >= 2):
            raise ValueError(f"n_body_points must be an int >= 2, got {n_body_points!r}")
        if residual_scale is not None and not (math.isfinite(residual_scale) and residual_scale > 0):
            raise ValueError(f"residual_scale must be None or a finite number > 0, got {residual_scale!r}")
        self.num_envs = N = int(num_envs)
        if parallel is not None and not isinstance(parallel, (bool, np.bool_)):
            raise ValueError(f"parallel must be None, True or False, got {parallel!r}")
        self.parallel = parallel
        self.arm, self.ekf, self.planner, self.task = arm, ekf, planner, task  # (the sensor's noise is per episode: EpisodeSpec)
        self.max_obstacles = K = int(max_obstacles)
        self.n_body_points = int(n_body_points)
        self.residual_scale = residual_scale
        self.residual = residual_scale is not None
        T = task.max_episode_steps
        self.max_episode_steps = T

        prm = pack_into(np.zeros(N_PARAMS), PARAMS, {"arm": arm, "ekf": ekf, "planner": planner, "task": task, "sim": self})
        self._prm = prm
        self._psp_xi = np.asarray(planner.psp_xi, dtype=np.float64)

        self.layout = obs_layout(K, self.residual)
        self.obs_low, self.obs_high = obs_bounds(K, self.residual)
        self.obs_dim = int(self.obs_low.shape[0])
        self._lo = self.obs_low.astype(np.float64)
        self._hi = self.obs_high.astype(np.float64)

        self._ep = zeros_huge_pages((N, T + 1, R_TAIL * K + N_ROW_TAIL))  # layout EPISODE_ROW
        self._es = np.zeros((N, N_EPISODE_FIXED + 2 * K))
        self._es[:, E_TRUED] = arm.tendon_distance_m
        self._es[:, E_TRUES] = 1.0
        self._st = np.zeros((N, N_STATE))
        self._st[:, S_Q : S_Q + 3] = arm.rest_length_m
        self._st[:, S_X : S_X + 3] = arm.rest_length_m
        self._st[:, S_P : S_P + 9] = (ekf.p0_m2 * np.eye(3)).ravel()
        self._t = np.zeros(N, dtype=np.int64)
        self.obs = np.zeros((N, self.obs_dim), dtype=np.float32)
        self.reward = np.zeros(N)
        self._flags = np.zeros((N, 2), dtype=bool)
        self._info = np.zeros((N, N_INFO))
        self._actions = np.zeros((N, 3))
        self._loaded = np.zeros(N, dtype=bool)
        self._work = core.new_scratch(K)
        self._works = [self._work]  # scratch per chunk of a threaded step
        self._no_skip = np.zeros(0, dtype=bool)

        self._make_views()

    # Views alias the packed buffers; pickling keeps only the buffers and rebuilds the views.
    _VIEW_NAMES = (
        "terminated",
        "truncated",
        "step_count",
        "clearance_m",
        "collided",
        "ever_collided",
        "cost",
        "is_success",
        "tip_error_m",
        "est_tendon_error_m",
        "est_tip_error_m",
        "action",
        "base_action",
        "residual_action",
        "q_hat",
        "P",
        "goal",
        "obstacle_radius",
        "_true_q",
        "_pending_base",
        "_state",
        "flags",
        "info",
    )

    def __getstate__(self) -> Dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEW_NAMES}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def _make_views(self) -> None:
        N, K = self.num_envs, self.max_obstacles
        # the buffers every kernel takes, as one object (rebuilt here: it does not pickle)
        self._state = arm_batch_state(*self._arrays())
        self.terminated = self._flags[:, 0]
        self.truncated = self._flags[:, 1]
        self.flags = self._ro(self._flags)
        self.info = self._ro(self._info)
        self.step_count = self._ro(self._t)
        inf = self._info
        self.clearance_m = self._ro(inf[:, I_CLEAR])
        self.collided = self._ro(inf[:, I_COLL])
        self.ever_collided = self._ro(inf[:, I_EVER])
        self.cost = self._ro(inf[:, I_COST])
        self.is_success = self._ro(inf[:, I_SUCC])
        self.tip_error_m = self._ro(inf[:, I_TIPERR])
        self.est_tendon_error_m = self._ro(inf[:, I_ESTQ])
        self.est_tip_error_m = self._ro(inf[:, I_ESTTIP])
        self.action = self._ro(inf[:, I_ACT : I_ACT + 3])
        self.base_action = self._ro(inf[:, I_BASE : I_BASE + 3])
        self.residual_action = self._ro(inf[:, I_RESID : I_RESID + 3])
        self.q_hat = self._ro(self._st[:, S_X : S_X + 3])
        self.P = self._ro(self._st[:, S_P : S_P + 9].reshape(N, 3, 3))
        self.goal = self._ro(self._es[:, E_GOAL : E_GOAL + 3])
        self.obstacle_radius = self._ro(self._es[:, E_RAD : E_RAD + K])
        self._true_q = self._ro(self._st[:, S_Q : S_Q + 3])
        self._pending_base = self._ro(self._st[:, S_BASE : S_BASE + 3])

    @staticmethod
    def _ro(a: np.ndarray) -> np.ndarray:
        v = a.view()
        v.flags.writeable = False
        return v

    # ------------------------------------------------------------------ hidden truth (read-only)
    @property
    def true_q(self) -> np.ndarray:
        """TRUE tendon lengths (N, 3), m — hidden state, read-only; for the oracle and rendering only."""
        return self._true_q

    @property
    def true_tendon_distance_m(self) -> np.ndarray:
        return self._es[:, E_TRUED].copy()

    @property
    def true_length_scale(self) -> np.ndarray:
        return self._es[:, E_TRUES].copy()

    @property
    def true_obstacle_pos(self) -> np.ndarray:
        """TRUE obstacle centres (N, K, 3) at each arm's current step (m); hidden, a copy."""
        K = self.max_obstacles
        rows = np.minimum(self._t, self.max_episode_steps)
        return self._ep[np.arange(self.num_envs), rows, R_CENTRE * K : (R_CENTRE + 3) * K].reshape(self.num_envs, K, 3).copy()

    @property
    def obstacle_present(self) -> np.ndarray:
        K = self.max_obstacles
        return self._es[:, E_RAD + K : E_RAD + 2 * K] > 0.5

    @property
    def planner_params(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(packed parameters, PSP xi)``: what the compiled field of the step reads (read-only
        views), for timing or calling that field alone."""
        return self._ro(self._prm), self._ro(self._psp_xi)

    @property
    def next_base_action(self) -> np.ndarray:
        """Residual variant: the planner's action (in [-1, 1]) for the next step, from the current obs."""
        return self._pending_base

    # ------------------------------------------------------------------ episodes
    def load_episode(self, i: int, spec: Any) -> None:
        """Write arm ``i``'s episode from an ``EpisodeSpec`` and compute its first observation (and,
        residual variant, its first base action). Tendon lengths are clipped to the arm's limits."""
        N, K, T = self.num_envs, self.max_obstacles, self.max_episode_steps
        if not 0 <= i < N:
            raise IndexError(f"env index {i} out of range [0, {N})")
        f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        q0, x0, goal = f64(spec.q_true0), f64(spec.q_hat0), f64(spec.goal)
        for name, a in (("q_true0", q0), ("q_hat0", x0), ("goal", goal)):
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"EpisodeSpec.{name} must be 3 finite floats, got {a!r}")
        rad = f64(spec.obstacle_radius).reshape(-1)
        pres = np.asarray(spec.obstacle_present, dtype=bool).reshape(-1)
        k = rad.shape[0]
        if k > K or pres.shape[0] != k:
            raise ValueError(f"EpisodeSpec has {k} obstacle slots (present: {pres.shape[0]}), BatchSim holds max_obstacles={K}")
        opos = f64(spec.obstacle_pos)
        if opos.shape[0] < T + 1 or opos.shape[1:] != (k, 3):
            raise ValueError(f"EpisodeSpec.obstacle_pos must have shape ({T + 1}, {k}, 3), got {opos.shape}")
        ovel = f64(spec.obstacle_vel)
        pn = f64(_get(spec, "obstacle_pos_noise", (T + 1, k, 3)))
        vn = f64(_get(spec, "obstacle_vel_noise", (T + 1, k, 3)))
        for name, a in (("obstacle_vel", ovel), ("obstacle_pos_noise", pn), ("obstacle_vel_noise", vn)):
            if a.shape[0] < T + 1 or a.shape[1:] != (k, 3):  # the compiled loader does not check bounds
                raise ValueError(f"EpisodeSpec.{name} must have shape ({T + 1}, {k}, 3), got {a.shape}")
        tn = f64(spec.tip_noise)
        if tn.shape[0] < T or tn.shape[1:] != (3,):
            raise ValueError(f"EpisodeSpec.tip_noise must have shape ({T}, 3), got {tn.shape}")
        miss = np.asarray(_get(spec, "reading_missing", (T,), dtype=bool), dtype=bool).reshape(-1)
        if miss.shape[0] < T:
            raise ValueError(f"EpisodeSpec.reading_missing must have shape ({T},), got {miss.shape}")
        # a NaN centre would never be hit (clearance inf), a zero tendon distance gives NaN rewards:
        # every number the episode reads is finite, and the lengths are positive
        for name, a in (("obstacle_pos", opos), ("obstacle_vel", ovel), ("obstacle_pos_noise", pn), ("obstacle_vel_noise", vn)):
            if not np.all(np.isfinite(a[: T + 1])):
                raise ValueError(f"EpisodeSpec.{name} must be finite; it holds {int(np.sum(~np.isfinite(a[: T + 1])))} NaN/inf entries")
        if not np.all(np.isfinite(tn[:T])):
            raise ValueError("EpisodeSpec.tip_noise must be finite")
        if not (np.all(np.isfinite(rad)) and np.all(rad >= 0.0) and np.all(rad[pres] > 0.0)):
            raise ValueError(f"EpisodeSpec.obstacle_radius must be finite, >= 0 and > 0 where present, got {rad.tolist()}")
        for name, default in (("true_tendon_distance_m", self.arm.tendon_distance_m), ("true_length_scale", 1.0)):
            v = getattr(spec, name, default)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"EpisodeSpec.{name} must be a finite number > 0, got {v!r}")

        core.load_arrays(
            i,
            q0,
            x0,
            goal,
            rad,
            pres,
            opos,
            ovel,
            pn,
            vn,
            tn,
            miss,
            float(getattr(spec, "true_tendon_distance_m", self.arm.tendon_distance_m)),
            float(getattr(spec, "true_length_scale", 1.0)),
            self._state,
        )
        self._loaded[i] = True

    def load_sampled(self, i: int, rng: Any, sampler: Any) -> int:
        """Draw arm ``i``'s next episode from ``rng`` with ``sampler`` (a
        :class:`cc_rl.scenarios.EpisodeSampler` for this sim's T and K) and load it in one compiled
        call that releases the GIL. ``rng``: a ``numpy.random.Generator``, or a numba typed List of
        one per arm (its item ``i`` is used; cheaper to pass). Returns 0, or the sampler's nonzero
        status (nothing was loaded: the caller must redraw with ``sampler.sample`` from the rng's
        state before this call)."""
        if not 0 <= i < self.num_envs:
            raise IndexError(f"env index {i} out of range [0, {self.num_envs})")
        if sampler.T != self.max_episode_steps or sampler.K != self.max_obstacles:
            raise ValueError(
                f"sampler draws T={sampler.T}, K={sampler.K}; this BatchSim holds T={self.max_episode_steps}, K={self.max_obstacles}"
            )
        status = (core.sample_and_load_listed if isinstance(rng, typed.List) else core.sample_and_load)(
            rng, i, *sampler.kernel_args, self._state
        )
        if status == 0:
            self._loaded[i] = True
        return status

    def step(self, actions: np.ndarray, skip: Optional[np.ndarray] = None) -> None:
        """Advance all arms one step with ``actions`` (N, 3) in [-1, 1] (residuals in the residual
        variant), except arms with ``skip[i]`` (``skip`` (N,) bool; their action is not read and
        their state is untouched). Non-finite actions raise ``ValueError`` and leave every arm
        untouched."""
        a = actions
        if not (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous):
            a = np.ascontiguousarray(a, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if skip is not None:
            skip = np.asarray(skip)
            if skip.shape != (self.num_envs,) or skip.dtype != bool:
                raise ValueError(f"skip must be a bool array of shape ({self.num_envs},), got {skip!r}")
            a = np.where(skip[:, None], 0.0, a)  # a skipped arm's action may be anything, even NaN
        self.advance(a, skip)

    def advance(self, a: np.ndarray, skip: Optional[np.ndarray] = None, extra: Sequence[Callable[[], Any]] = ()) -> None:
        """:meth:`step` for ``a`` already float64, C-contiguous, (N, 3) (callers owning such a buffer
        skip the conversion checks). ``extra``: more tasks (e.g. resets of skipped arms) run on the
        step's threads once they are free; serially after the step without threads."""
        sk = self._no_skip if skip is None else skip
        n = self.n_threads()
        if n < 2:
            bad = core.step_all(a, self._state, sk, self._work)
            if bad >= 0:
                raise ValueError(f"action of env {bad} is not finite: {a[bad].tolist()}")
            for task in extra:
                task()
            return
        bad = core.first_bad(a)
        if bad >= 0:
            raise ValueError(f"action of env {bad} is not finite: {a[bad].tolist()}")
        while len(self._works) < n:
            self._works.append(core.new_scratch(self.max_obstacles))
        N = self.num_envs
        chunks = [functools.partial(self._step_chunk, (k * N) // n, ((k + 1) * N) // n, k, a, sk) for k in range(n)]
        threads.run_tasks(chunks + list(extra), n)  # the long chunks first, the short extras fill in

    def _step_chunk(self, a0: int, a1: int, k: int, actions: np.ndarray, skip: np.ndarray) -> None:
        core.step_range(a0, a1, actions, self._state, skip, self._works[k])

    def n_threads(self) -> int:
        """Threads a step uses (see ``parallel`` in the class docstring)."""
        if self.parallel is False or (self.parallel is None and self.num_envs < threads.AUTO_PARALLEL_MIN_ENVS):
            return 1
        return min(self.num_envs, threads.available_cores())

    def info_dict(self, i: int) -> Dict[str, Any]:
        """Per-step info of arm ``i`` with Python types (floats, bools, 3-float numpy arrays for actions)."""
        return info_dict(self._info[i], self.residual)

    # ------------------------------------------------------------------ for the faces (VectorEnv, SB3 adapter)
    def step_all_args(self) -> Tuple[Any, ...]:
        """The arguments of :func:`cc_rl.envs.core.step_all` after the actions: the kernels' state (the
        packed buffers, :class:`cc_rl._nb.state.ArmBatchState`), no skip, the serial scratch (for a
        caller fusing the serial step into its own kernel; the buffers live as long as the sim)."""
        return (self._state, self._no_skip, self._work)

    def _arrays(self) -> Tuple[np.ndarray, ...]:
        # the buffers in the order of cc_rl._nb.state.FIELDS
        return (
            self._prm,
            self._psp_xi,
            self._ep,
            self._es,
            self._st,
            self._t,
            self.obs,
            self._lo,
            self._hi,
            self.reward,
            self._flags,
            self._info,
        )

    def buffers(self) -> Dict[str, np.ndarray]:
        """The kernels' state as read-only views, by the fields of :data:`cc_rl._nb.state.FIELDS`
        (``prm``, ``psp_xi``, ``ep``, ``es``, ``st``, ``t``, ``obs``, ``lo``, ``hi``, ``reward``,
        ``flags``, ``info``): everything a step reads or writes, e.g. to snapshot and compare."""
        return {name: self._ro(a) for (name, _, _), a in zip(STATE_FIELDS, self._arrays())}

    def render_state(self, i: int) -> Dict[str, Any]:
        """Arm ``i``'s frame inputs for :meth:`cc_rl.envs.render.Renderer.render` (copies; hidden truth
        included: rendering only)."""
        K = self.max_obstacles
        row = min(int(self._t[i]), self.max_episode_steps)
        return dict(
            q_true=self.true_q[i].copy(),
            q_hat=self.q_hat[i].copy(),
            psp_hat=self.obs[i, self.layout["psp_hat"]].reshape(-1, 3).astype(np.float64) * POS_SCALE_M,
            obstacle_pos=self._ep[i, row, R_CENTRE * K : (R_CENTRE + 3) * K].reshape(K, 3).copy(),
            obstacle_radius=self.obstacle_radius[i].copy(),
            obstacle_present=self.obstacle_present[i].copy(),
            goal=self.goal[i].copy(),
            true_tendon_distance_m=float(self._es[i, E_TRUED]),
            true_length_scale=float(self._es[i, E_TRUES]),
        )


def _get(spec: Any, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """Optional EpisodeSpec field (zeros if absent)."""
    a = getattr(spec, name, None)
    if a is None:
        return np.zeros(shape, dtype=dtype)
    return np.asarray(a)
