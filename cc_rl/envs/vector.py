"""Batched ``gymnasium.vector.VectorEnv`` of TendonArmAvoid over ONE :class:`~cc_rl.envs.batch_sim.BatchSim`.

``gymnasium.make_vec("cc_rl/TendonArmAvoid-v1", num_envs=N, **env_kwargs)`` returns
:class:`TendonArmAvoidVectorEnv` (``...Residual-v1`` -> :class:`TendonArmAvoidResidualVectorEnv`);
they take exactly the single env's configuration (``config=...`` and flat/nested kwargs, resolved by
the same :func:`cc_rl.envs.tendon_arm_avoid.build_sim`), plus:

* ``num_envs`` (int >= 1);
* note: ``gymnasium.make_vec(id, max_episode_steps=T)`` reaches this class as the flat config key
  (the episode length T), whereas ``gymnasium.make(id, max_episode_steps=T)`` is consumed by
  gymnasium's own TimeLimit; ``config={"task": {"max_episode_steps": T}}`` means T for both;
* ``autoreset_mode``: :attr:`gymnasium.vector.AutoresetMode.NEXT_STEP` (default, Gymnasium 1.x's
  default), ``SAME_STEP`` or ``DISABLED`` (or their string values ``"NextStep"`` / ``"SameStep"`` /
  ``"Disabled"``);
* ``copy`` (default True): return copies of the observation/reward/flag buffers; ``False`` returns the
  live BatchSim arrays (overwritten by the next step; faster);
* ``parallel``: forwarded to :class:`~cc_rl.envs.batch_sim.BatchSim` (None = automatic: threads from
  :data:`~cc_rl.envs.threads.AUTO_PARALLEL_MIN_ENVS` envs on; True / False force threads / serial);
  the threads run the step kernel and share out the episode draws of ended envs; results are
  bit-identical either way.

Step: ONE numba kernel call advances all N arms (true arm, sensor, EKF, planner base action of the
residual variant, true-body collision check, reward, flags, info) - no Python loop over envs. Only
the envs whose episode ends are reset: each draws its next episode from its own generator with the
compiled sampler (:class:`cc_rl.scenarios.EpisodeSampler`, ~0.15 ms: rejection sampling for
avoidability and ~9,000 noise values per attempt) straight into the BatchSim's buffers
(:meth:`~cc_rl.envs.batch_sim.BatchSim.load_sampled`). At large N these draws cost about as much as the
steps themselves (see ``python -m cc_rl.experiments.bench``).

Autoreset (Gymnasium 1.x semantics, ``metadata["autoreset_mode"]``):

* ``NEXT_STEP``: the step on which env i ends returns its last observation with terminated/truncated;
  the NEXT ``step`` ignores env i's action, resets it and returns its first observation, reward 0,
  terminated = truncated = False and the reset info.
* ``SAME_STEP``: the ending step resets env i at once and returns the new first observation; the last
  observation/info are in ``infos["final_obs"]`` (object array) and ``infos["final_info"]`` (dict of
  arrays), masked by ``infos["_final_obs"]`` / ``infos["_final_info"]`` (as SyncVectorEnv).
* ``DISABLED``: an ended env stays ended until ``reset(options={"reset_mask": mask})`` resets it; a
  ``step`` while one is ended raises :class:`ResetNeeded` naming it (SyncVectorEnv asserts), and
  changes nothing.

Seeding (as SyncVectorEnv): ``reset(seed=s)`` seeds env i with ``s + i``; a list gives one seed per
env; ``None`` keeps each env's generator (creating an unseeded one the first time). Each env has its
own ``numpy.random.Generator`` made exactly like ``gymnasium.Env.reset`` does and draws its episodes
in the same order as a single env, so N single envs seeded ``s + i`` and this env reset with ``seed=s``
produce the same observations, rewards, flags and infos over whole episodes, autoresets included
(``tests/test_vector.py``).

Infos: dict of arrays, one entry per env, each key ``k`` with its mask ``"_k"`` (all True: every env
reports every key every step), with the single env's keys and dtypes (floats as float64, flags as
bool, actions as (N, 3) float64).

``reset(options=...)``: ``{"reset_mask": (N,) bool}`` resets only those envs (the others keep their
state; the returned obs holds every env's current observation); ``{"episodes": [EpisodeSpec or None]
* N}`` replays given episodes.

Render (``render_mode="rgb_array"``): a tuple of one frame per env (like SyncVectorEnv), or with
``render_env_indices=[...]`` (attribute) only those envs. ``"human"`` is not supported here.
"""

from __future__ import annotations

import functools
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numba import typed

from cc_rl.envs import threads
from cc_rl.envs.batch_sim import BatchSim
from cc_rl.envs.layout import as_real_array, info_columns
from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv, build_sim
from cc_rl.scenarios import EpisodeSpec

__all__ = ["TendonArmAvoidVectorEnv", "TendonArmAvoidResidualVectorEnv", "info_arrays"]


def info_arrays(sim: BatchSim, rows: Optional[np.ndarray] = None, mask: Optional[np.ndarray] = None) -> Dict[str, Any]:
    """Gymnasium vector infos (dict of arrays + ``_key`` masks) from ``sim``'s info buffer.

    ``rows``: env indices to take (default all); ``mask``: the ``_key`` mask (default all True; rows
    outside it are zero/False)."""
    info = sim.info if rows is None else sim.info[rows]
    n = info.shape[0]
    if mask is None:
        m = np.ones(n, dtype=bool)
    else:  # entries outside the mask are zeros/False, as gymnasium's vector envs leave them
        m = mask
        info = np.where(mask[:, None], info, 0.0)
    out: Dict[str, Any] = {}
    for key, c, w, as_bool in info_columns(sim.residual):
        if w == 1:
            out[key] = info[:, c] > 0.5 if as_bool else info[:, c].copy()
        else:
            out[key] = info[:, c : c + w].copy()
        out["_" + key] = m
    return out


def reset_request(
    seed: Optional[Union[int, Sequence[Optional[int]]]], options: Optional[Dict[str, Any]], n: int
) -> Tuple[List[Optional[int]], np.ndarray, Any]:
    """A batched env's ``reset(seed=, options=)`` read and checked: ``(one seed or None per env, the
    (n,) bool mask of the envs to reset, options["episodes"] or None)``. ``seed=s`` seeds env i with
    ``s + i`` and a list gives one per env, as SyncVectorEnv; the options are ``reset_mask`` and
    ``episodes`` (each env's episode type is its env's to check). ValueError naming the problem."""
    if seed is None:
        seeds: List[Optional[int]] = [None] * n
    elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        seeds = [int(seed) + i for i in range(n)]
    else:
        seeds = list(cast(Sequence[Optional[int]], seed))
        if len(seeds) != n:
            raise ValueError(f"seed must be None, an int or a sequence of {n} seeds, got {len(seeds)} seeds")
    if options is not None and not isinstance(options, dict):
        raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
    opts = dict(options or {})
    mask = opts.pop("reset_mask", None)
    episodes = opts.pop("episodes", None)
    if opts:
        raise ValueError(f"unknown reset option(s) {sorted(opts)}; valid: reset_mask, episodes")
    if mask is None:
        mask = np.ones(n, dtype=bool)
    else:
        mask = np.asarray(mask)
        if mask.shape != (n,) or mask.dtype != bool:
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},), got {mask!r}")
    return seeds, mask, episodes


class TendonArmAvoidVectorEnv(VectorEnv):
    """N TendonArmAvoid-v1 envs simulated at once by one BatchSim (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40, "autoreset_mode": AutoresetMode.NEXT_STEP}
    _variant: type = TendonArmAvoidEnv
    _composes_policy_base = False  # True in cc_rl.experiments.sb3_vec_env, whose wrapper composes a policy base

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: Optional[str] = None,
        config: Optional[Dict[str, Any]] = None,
        autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.NEXT_STEP,
        copy: bool = True,
        parallel: Optional[bool] = None,
        **kwargs: Any,
    ) -> None:
        self._renderer: Any = None  # first: Gymnasium 1.2's VectorEnv.__del__ closes an env whose __init__ raised
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be an AutoresetMode (NEXT_STEP, SAME_STEP, DISABLED), got {autoreset_mode!r}") from None
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        self.autoreset_mode = mode
        self.render_mode = render_mode
        self.copy = bool(copy)
        self.num_envs = N = int(num_envs)
        setup = build_sim(N, config, kwargs, variant=self._variant, parallel=parallel)
        if setup.policy_base is not None and not self._composes_policy_base:
            raise ValueError(
                f"base_planner {setup.policy_base!r} is a policy (cc_rl.envs.policy_base), which this VectorEnv does not "
                "run; use the single env, gymnasium's SyncVectorEnv over it, or cc_rl.experiments.sb3_vec_env.make_sb3_vec_env"
            )
        self._setup = setup
        self.config = setup.config
        self.scenario, self.arm, self.sensor, self.ekf = setup.scenario, setup.arm, setup.sensor, setup.ekf
        self.planner, self.task, self.sim = setup.planner, setup.task, setup.sim
        self.single_observation_space = spaces.Box(self.sim.obs_low, self.sim.obs_high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, N)
        self.action_space = batch_space(self.single_action_space, N)
        self._rngs: List[Optional[np.random.Generator]] = [None] * N
        # From AUTO_PARALLEL_MIN_ENVS envs on (many resets per step), the same generators also in a
        # numba typed List once every env has one: the kernel takes it ~20x cheaper than a Generator
        # per call (core.sample_and_load_listed), for ~0.5 s of numba compilation once per process.
        # Main thread only.
        self._rng_list: Any = None
        # Per env: its current EpisodeSpec, or the (bit generator type, state) it was drawn from (the
        # spec is rebuilt from that on demand: see `episodes`), or None before the first reset.
        self._episode_src: List[Any] = [None] * N
        self._autoreset = np.zeros(N, dtype=bool)
        self._any_autoreset = False
        self._ready = np.zeros(self.num_envs, dtype=bool)  # reset at least once (step refuses before)
        self._all_ready = False
        self._abuf = np.zeros((N, 3))
        self.render_env_indices: Optional[Sequence[int]] = None

    @property
    def policy_base(self) -> Any:
        """The residual variant's base when it is a policy (an MPC by name, a saved model: composed
        by :class:`cc_rl.experiments.sb3_vec_env.PolicyBaseVecEnv`), else None (a field in the kernel)."""
        return self._setup.policy_base

    # ------------------------------------------------------------------ seeding / resets
    @property
    def env_np_randoms(self) -> List[Optional[np.random.Generator]]:
        """Each sub-env's episode generator (None before its first reset)."""
        return list(self._rngs)

    @property
    def episodes(self) -> List[Any]:
        """Each env's current ``EpisodeSpec`` (hidden truth; None before its first reset). Sampled
        episodes go straight into the simulator's buffers; their specs are redrawn here, on access,
        from the generator state each was drawn from (deterministic: the same spec)."""
        for i, src in enumerate(self._episode_src):
            if isinstance(src, tuple):
                self._episode_src[i] = self._setup.episode_spec(src)
        return list(self._episode_src)

    def reset_index(self, i: int, spec: Any = None) -> None:
        """Reset env ``i`` now, from its own generator (or with ``spec``): what an adapter with
        same-step autoreset calls for an env that ended; Python work per ended env only.
        :meth:`reset` gives every env it resets a generator first, so every later reset has one."""
        if spec is None:
            rng = self._rngs[i]
            assert rng is not None  # reset gives every env it resets a generator first
            self._episode_src[i] = self._setup.draw_into_sim(i, rng, self._rng_list)
            return
        self.sim.load_episode(i, spec)
        self._episode_src[i] = spec

    def _sync_rng_list(self, changed: List[int]) -> None:
        """Keep :attr:`_rng_list` equal to :attr:`_rngs`: rebuilt (~10 us per env) when a generator
        changed, once all envs have one, from AUTO_PARALLEL_MIN_ENVS envs on (else None)."""
        if self.num_envs < threads.AUTO_PARALLEL_MIN_ENVS or any(r is None for r in self._rngs):
            self._rng_list = None
        elif self._rng_list is None or changed:
            lst = typed.List()
            for r in self._rngs:
                lst.append(r)
            self._rng_list = lst

    def _reset_indices(self, idx: List[int]) -> None:
        """Reset envs ``idx`` from their generators; with threads the draws are shared out over them
        as they free up (the compiled sampler releases the GIL, and each env has its own generator,
        so the episodes do not depend on which thread drew them)."""
        n = min(len(idx), self.sim.n_threads())
        if n < 2:
            for i in idx:
                self.reset_index(i)
        else:
            threads.run_tasks([functools.partial(self.reset_index, i) for i in idx], n)

    def reset(
        self, *, seed: Optional[Union[int, Sequence[Optional[int]]]] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        N = self.num_envs
        seeds, mask, episodes = reset_request(seed, options, N)
        if episodes is not None and (
            not isinstance(episodes, (list, tuple))
            or len(episodes) != N
            or not all(e is None or isinstance(e, EpisodeSpec) for e in episodes)
        ):
            raise ValueError(f"options['episodes'] must be a list of {N} EpisodeSpec (or None) entries, got {episodes!r:.200}")
        drawn, new_rng = [], []
        for i in np.flatnonzero(mask).tolist():
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
                new_rng.append(i)
            if episodes is not None and episodes[i] is not None:
                self.reset_index(i, episodes[i])
            else:
                drawn.append(i)
        self._sync_rng_list(new_rng)
        self._reset_indices(drawn)
        self._autoreset[mask] = False
        self._any_autoreset = bool(self._autoreset.any())
        self._ready[mask] = True
        self._all_ready = bool(self._ready.all())
        self._np_random = self._rngs[0]  # VectorEnv.np_random: env 0's generator
        sim = self.sim
        obs = sim.obs.copy() if self.copy else sim.obs
        return obs, info_arrays(sim)

    # ------------------------------------------------------------------ step
    def step(self, actions: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        if not self._all_ready:  # as gymnasium.make's envs: no phantom arm before the first reset
            raise ResetNeeded(f"env(s) {np.flatnonzero(~self._ready).tolist()[:8]} were never reset: call reset() before step()")
        sim = self.sim
        a = actions
        if not (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous):
            a = np.ascontiguousarray(as_real_array(a, f"actions must be a ({self.num_envs}, 3) array of real numbers"), dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if self._any_autoreset and self.autoreset_mode is AutoresetMode.DISABLED:
            ended = np.flatnonzero(self._autoreset).tolist()
            raise ResetNeeded(
                f"env(s) {ended[:8]} ended and autoreset_mode is DISABLED: reset them with "
                "reset(options={'reset_mask': mask}) before the next step"
            )
        if self._any_autoreset:
            # NEXT_STEP: these envs ended last step; their actions are ignored (may even be NaN). The
            # step skips them and their resets run beside it (on the step's threads, if it has any).
            mask = self._autoreset
            buf = self._abuf
            buf[:] = a
            buf[mask] = 0.0
            sim.advance(buf, mask, [functools.partial(self.reset_index, i) for i in np.flatnonzero(mask).tolist()])
        else:
            sim.step(a)
        done = sim.terminated | sim.truncated  # (not flags.any(axis=1): ~20x slower at N = 4096)
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            obs, rew, term, trunc = sim.obs.copy(), sim.reward.copy(), sim.terminated.copy(), sim.truncated.copy()
            if done.any():
                idx = np.flatnonzero(done)
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in idx.tolist():
                    final_obs[i] = obs[i].copy()
                final_info = info_arrays(sim, mask=done)
                self._reset_indices(idx.tolist())
                obs[idx] = sim.obs[idx]
                infos = info_arrays(sim)
                infos["final_obs"], infos["_final_obs"] = final_obs, done
                infos["final_info"], infos["_final_info"] = final_info, done.copy()
            else:
                infos = info_arrays(sim)
            return obs, rew, term, trunc, infos
        self._autoreset = done
        self._any_autoreset = bool(done.any())
        infos = info_arrays(sim)
        if self.copy:
            return sim.obs.copy(), sim.reward.copy(), sim.terminated.copy(), sim.truncated.copy(), infos
        return sim.obs, sim.reward, sim.terminated, sim.truncated, infos

    # ------------------------------------------------------------------ render / close
    def _frame(self, i: int) -> np.ndarray:
        if self._renderer is None:
            from cc_rl.envs.render import Renderer  # lazy: matplotlib only when rendering

            self._renderer = Renderer(self.arm)
        return self._renderer.render(**self.sim.render_state(i))

    def render(self) -> Optional[Tuple[np.ndarray, ...]]:
        """``rgb_array``: a tuple of (H, W, 3) uint8 frames, one per env (or per ``render_env_indices``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        idx = range(self.num_envs) if self.render_env_indices is None else self.render_env_indices
        return tuple(self._frame(int(i)) for i in idx)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None and hasattr(self._renderer, "close"):
            self._renderer.close()
        self._renderer = None

    def __getstate__(self) -> Dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        state["_rng_list"] = None  # numba's typed List does not pickle; rebuilt from _rngs
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._sync_rng_list([])


class TendonArmAvoidResidualVectorEnv(TendonArmAvoidVectorEnv):
    """N TendonArmAvoidResidual-v1 envs (action = residual on the planner) at once."""

    _variant = TendonArmAvoidResidualEnv
