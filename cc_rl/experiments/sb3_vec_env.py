"""Stable-Baselines3 ``VecEnv`` over the batched TendonArmAvoid env (one BatchSim, no per-env Python step).

SB3 does not accept Gymnasium's ``VectorEnv``; :class:`CCRLVecEnv` speaks SB3's ``VecEnv`` protocol
directly over a :class:`cc_rl.envs.vector.TendonArmAvoidVectorEnv` (which it owns)::

    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env
    vec = make_sb3_vec_env("cc_rl/TendonArmAvoid-v1", n_envs=16, seed=0, scenario="random")
    model = PPO("MlpPolicy", vec)

Semantics (as SB3's ``DummyVecEnv`` over ``Monitor``-wrapped single envs):

* ``step_wait`` returns ``(obs, rewards float32, dones bool, infos list[dict])``. An env whose episode
  ends is reset at once (SB3's same-step autoreset): ``obs[i]`` is the new episode's first
  observation, ``infos[i]["terminal_observation"]`` the last one, and
  ``infos[i]["TimeLimit.truncated"] = truncated and not terminated``.
* Each info dict has Python types: ``cost`` (float), ``is_success`` (bool) and, with
  ``info_keys="all"``, every key of the single env (actions as numpy arrays). Building the list is
  the one per-env Python loop SB3's API forces (a dict per env per step); keep ``info_keys`` small.
* ``monitor=True`` (default) adds ``info["episode"] = {"r": return, "l": length, "t": seconds since
  construction}`` at each episode end, like ``VecMonitor``; with ``monitor=False`` wrap it in
  ``stable_baselines3.common.vec_env.VecMonitor`` instead (tested; do not do both).
* Seeding: ``seed(s)`` (or ``make_sb3_vec_env(seed=s)``) makes the next ``reset()`` seed env i with
  ``s + i`` - the same episodes as ``make_vec_env(env_fn, n_envs, seed=s)`` over single envs.
* ``get_attr``/``set_attr``/``env_method`` act on the underlying vector env (one object shared by all
  indices): ``get_attr(name)`` returns ``[value] * len(indices)``; ``env_method`` calls it once per
  index. ``env_is_wrapped(Monitor)`` is True when the adapter monitors, False for any other
  wrapper. ``render`` / ``get_images`` give rgb frames (with ``render_mode="rgb_array"``).
"""

from __future__ import annotations

import time
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn, VecEnvWrapper

from cc_rl import ENV_ID, RESIDUAL_ENV_ID
from cc_rl._nb.jit import jit_kernel_py
from cc_rl._nb.layouts import I_COST, I_SUCC
from cc_rl.envs import core
from cc_rl.envs.layout import as_real_array, info_columns
from cc_rl.envs.vector import TendonArmAvoidResidualVectorEnv, TendonArmAvoidVectorEnv

__all__ = ["CCRLVecEnv", "MultiSegmentVecEnv", "PolicyBaseVecEnv", "make_sb3_vec_env"]

_ENV_IDS = {ENV_ID: TendonArmAvoidVectorEnv, RESIDUAL_ENV_ID: TendonArmAvoidResidualVectorEnv}


@jit_kernel_py
def _after_step(reward, flags, info, ep_ret, ep_len, rews, dones, cost, success):  # pragma: no cover - compiled
    """rews = float32(reward), dones = terminated | truncated, the episode return/length sums, and the
    default info values (cost, is_success) in contiguous buffers; returns the number of envs done."""
    n_done = 0
    for i in range(reward.shape[0]):
        rews[i] = reward[i]
        ep_ret[i] += reward[i]
        ep_len[i] += 1
        d = flags[i, 0] or flags[i, 1]
        dones[i] = d
        n_done += d
        cost[i] = info[i, I_COST]
        success[i] = info[i, I_SUCC] > 0.5
    return n_done


@jit_kernel_py
def _step_collect(actions, sim, skip, work, ep_ret, ep_len, rews, dones, cost, success):  # pragma: no cover - compiled
    """The serial step kernel on ``sim`` (the sim's :class:`cc_rl._nb.state.ArmBatchState`) then
    :func:`_after_step`, in one call: ``(bad action index or -1, n_done)``."""
    bad = core.step_all(actions, sim, skip, work)
    if bad >= 0:
        return bad, 0
    return -1, _after_step(sim.reward, sim.flags, sim.info, ep_ret, ep_len, rews, dones, cost, success)


def _cost_success_infos(cost: np.ndarray, success: np.ndarray) -> List[Dict[str, Any]]:
    """The default infos, ``[{"cost": float, "is_success": bool}]`` per env: a dict per env is SB3's
    API; one comprehension over two lists is its cheapest form."""
    return [{"cost": c, "is_success": s} for c, s in zip(cost.tolist(), success.tolist())]


def make_sb3_vec_env(
    env_id: str = ENV_ID,
    n_envs: int = 1,
    seed: Optional[int] = None,
    *,
    info_keys: Union[str, Sequence[str]] = ("cost", "is_success"),
    monitor: bool = True,
    **env_kwargs: Any,
) -> "CCRLVecEnv":
    """A :class:`CCRLVecEnv` of ``n_envs`` envs of ``env_id`` (either cc_rl id; with or without the
    ``cc_rl:`` prefix); ``env_kwargs`` = the single env's config kwargs (``scenario``, ``config``, ...)."""
    key = env_id.split(":", 1)[1] if env_id.startswith("cc_rl:") else env_id
    if key not in _ENV_IDS:
        raise ValueError(f"env_id must be one of {sorted(_ENV_IDS)}, got {env_id!r}")
    venv = (_PolicyBaseVectorEnv if key == RESIDUAL_ENV_ID else _ENV_IDS[key])(num_envs=n_envs, **env_kwargs)
    vec: Any = CCRLVecEnv(venv, info_keys=info_keys, monitor=monitor)
    if venv.policy_base is not None:
        vec = PolicyBaseVecEnv(vec, venv.policy_base, float(venv.config["residual_scale"]), bool(venv.config["shield"]))
    if seed is not None:
        vec.seed(seed)
    return vec


class _PolicyBaseVectorEnv(TendonArmAvoidResidualVectorEnv):
    """The residual VectorEnv that may hold a policy base's direct sim (:class:`PolicyBaseVecEnv` composes)."""

    _composes_policy_base = True


class PolicyBaseVecEnv(VecEnvWrapper):
    """The residual env on a policy base (:mod:`cc_rl.envs.policy_base`) over a direct
    :class:`CCRLVecEnv`: actions are residuals, observations carry the base action last, as the single
    ``TendonArmAvoidResidual-v1`` with the same ``base_planner`` (tested)."""

    def __init__(self, venv: "CCRLVecEnv", base_planner: str, residual_scale: float, shield: bool = False) -> None:
        from cc_rl.envs.layout import obs_bounds
        from cc_rl.envs.policy_base import PolicyBase

        sim = venv.sim
        low, high = obs_bounds(sim.max_obstacles, True)
        super().__init__(venv, observation_space=spaces.Box(low, high, dtype=np.float32))
        self.base = PolicyBase(base_planner, sim.arm, sim.max_obstacles, venv.num_envs, shield=shield)
        self.residual_scale = residual_scale
        self._applied = np.zeros((venv.num_envs, 3))

    def reset(self) -> VecEnvObs:
        from cc_rl.envs.policy_base import with_base

        obs = np.asarray(self.venv.reset())  # a flat Box: an array
        base = self.base.update(obs, np.ones(self.num_envs, dtype=bool))
        return with_base(obs, base)

    def step_async(self, actions: np.ndarray) -> None:
        from cc_rl.envs.policy_base import compose

        r = as_real_array(actions, f"actions must be a ({self.num_envs}, 3) array of real numbers").astype(np.float64)
        if r.size != self._applied.size:
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {r.shape}")
        r = r.reshape(self._applied.shape)
        bad = np.flatnonzero(~np.isfinite(r).all(axis=1))
        if len(bad):
            raise ValueError(f"action of env {int(bad[0])} is not finite: {r[bad[0]].tolist()}")
        self._applied[:] = compose(self.base.action, r, self.residual_scale)[0]
        if self.base.shielded:
            self._applied[:] = self.base.shield(self._applied)
        self.venv.step_async(self._applied)

    def step_wait(self) -> VecEnvStepReturn:
        from cc_rl.envs.policy_base import with_base

        out, rews, dones, infos = self.venv.step_wait()
        obs = np.asarray(out)
        for i in np.flatnonzero(dones).tolist():
            last = infos[i]["terminal_observation"]
            infos[i]["terminal_observation"] = with_base(last, self.base.final(last)[0])
        base = self.base.update(obs, dones)
        return with_base(obs, base), rews, dones, infos


class _OneVectorEnvMethods:
    """SB3 ``VecEnv`` methods of an adapter over ONE vector env (``self.venv``) that every index
    shares: ``get_attr(name)`` is ``[value] * len(indices)``, ``env_method`` calls it once per index,
    ``env_is_wrapped(Monitor)`` is True when the adapter monitors."""

    venv: Any
    monitor: bool

    def _n(self, indices: VecEnvIndices) -> int:
        return len(list(self._get_indices(indices)))  # type: ignore[attr-defined]  # VecEnv's

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> List[Any]:
        return [getattr(self.venv, attr_name)] * self._n(indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> List[Any]:
        fn = getattr(self.venv, method_name)
        return [fn(*method_args, **method_kwargs) for _ in range(self._n(indices))]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> List[bool]:
        """True for SB3's ``Monitor`` when this adapter monitors (``monitor=True``: ``info["episode"]``
        as ``Monitor`` writes it, so ``evaluate_policy`` reads its returns without a warning); False
        for any other wrapper (the envs are arms of one batched env, not wrapped Gymnasium envs)."""
        from stable_baselines3.common.monitor import Monitor

        return [bool(self.monitor and wrapper_class is Monitor)] * self._n(indices)


class CCRLVecEnv(_OneVectorEnvMethods, VecEnv):
    """SB3 ``VecEnv`` over a :class:`~cc_rl.envs.vector.TendonArmAvoidVectorEnv` (see module docstring)."""

    def __init__(
        self,
        venv: TendonArmAvoidVectorEnv,
        info_keys: Union[str, Sequence[str]] = ("cost", "is_success"),
        monitor: bool = True,
    ) -> None:
        if not isinstance(venv, TendonArmAvoidVectorEnv):
            raise ValueError(f"venv must be a TendonArmAvoidVectorEnv, got {type(venv).__name__}")
        self.venv = venv
        self.sim = venv.sim
        self._cols = {key: (c, w, as_bool) for key, c, w, as_bool in info_columns(self.sim.residual)}
        valid = list(self._cols)
        keys = valid if info_keys == "all" else list(info_keys)
        bad = [k for k in keys if k not in valid]
        if bad:
            raise ValueError(f"unknown info key(s) {bad}; valid: {valid} or 'all'")
        self.info_keys = tuple(keys)
        self._default_keys = self.info_keys == ("cost", "is_success")
        self.monitor = bool(monitor)
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        n = self.num_envs
        self._actions = np.zeros((n, 3))
        self._rews = np.zeros(n, dtype=np.float32)
        self._dones = np.zeros(n, dtype=bool)
        self._cost = np.zeros(n)
        self._succ = np.zeros(n, dtype=bool)
        self._ep_ret = np.zeros(n)
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._collect_args = self._make_collect_args()
        self._t0 = time.time()
        self._needs_reset = True

    # ------------------------------------------------------------------ core protocol
    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        seed_arg: Any = None if all(s is None for s in seeds) else list(seeds)
        obs, _ = self.venv.reset(seed=seed_arg)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._infos(np.arange(self.num_envs))
        self._ep_ret[:] = 0.0
        self._ep_len[:] = 0
        self._needs_reset = False
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        if getattr(actions, "shape", None) == self._actions.shape and actions.dtype.kind in "fiu":
            self._actions[:] = actions  # float32 (N, 3) from SB3's policies: one converting copy
            return
        a = as_real_array(actions, f"actions must be a ({self.num_envs}, 3) array of real numbers").astype(np.float64)
        if a.size != self._actions.size:
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        self._actions[:] = a.reshape(self._actions.shape)

    def _infos(self, rows: Optional[np.ndarray] = None) -> List[Dict[str, Any]]:
        info = self.sim.info if rows is None else self.sim.info[rows]
        if self._default_keys:
            return _cost_success_infos(info[:, I_COST], info[:, I_SUCC] > 0.5)
        cols = []
        for k in self.info_keys:
            c, w, as_bool = self._cols[k]
            if w == 1:
                cols.append((info[:, c] > 0.5).tolist() if as_bool else info[:, c].tolist())
            else:
                cols.append(list(info[:, c : c + w].copy()))
        keys = self.info_keys
        return [dict(zip(keys, vals)) for vals in zip(*cols)] if cols else [{} for _ in range(info.shape[0])]

    def step_wait(self) -> VecEnvStepReturn:
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        sim = self.sim
        flags = sim.flags
        rews, dones, cost, succ = self._rews, self._dones, self._cost, self._succ
        # step_async filled self._actions (float64, (N, 3)). Then: rewards as float32 (before any reset
        # zeroes an ended env's), dones, Monitor's sums, the default infos' values.
        if sim.n_threads() < 2:  # the usual case: one compiled call does it all
            bad, n_done = _step_collect(*self._collect_args)
            if bad >= 0:
                raise ValueError(f"action of env {bad} is not finite: {self._actions[bad].tolist()}")
        else:
            sim.advance(self._actions)
            n_done = _after_step(sim.reward, flags, sim.info, self._ep_ret, self._ep_len, rews, dones, cost, succ)
        obs = sim.obs.copy()
        infos = _cost_success_infos(cost, succ) if self._default_keys else self._infos()
        rews, dones = rews.copy(), dones.copy()
        if n_done:
            venv = self.venv
            for i in np.flatnonzero(dones).tolist():  # only the envs that ended
                term, trunc = bool(flags[i, 0]), bool(flags[i, 1])
                info = infos[i]
                info["terminal_observation"] = obs[i].copy()
                info["TimeLimit.truncated"] = trunc and not term
                if self.monitor:
                    info["episode"] = {"r": float(self._ep_ret[i]), "l": int(self._ep_len[i]), "t": round(time.time() - self._t0, 6)}
                self._ep_ret[i] = 0.0
                self._ep_len[i] = 0
                venv.reset_index(i)
                obs[i] = sim.obs[i]
        return obs, rews, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        if self.venv.render_mode != "rgb_array":
            return [None] * self.num_envs
        frames = self.venv.render()
        assert frames is not None  # rgb_array mode renders frames
        return list(frames)

    def _make_collect_args(self) -> Tuple[Any, ...]:
        """The arguments of the fused step kernel: this adapter's buffers and the sim's (which live as
        long as the sim)."""
        return (self._actions, *self.sim.step_all_args(), self._ep_ret, self._ep_len, self._rews, self._dones, self._cost, self._succ)

    def __getstate__(self) -> Dict[str, Any]:
        state = self.__dict__.copy()
        del state["_collect_args"]  # holds the sim's kernel state, which does not pickle: rebuilt
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._collect_args = self._make_collect_args()


def _info_rows(inf: Dict[str, Any], rows: Any) -> List[Dict[str, Any]]:
    """Per env of ``rows``, its entries of a VectorEnv's info dict of arrays (masks and final_* left out)."""
    keys = [k for k in inf if not k.startswith("_") and not k.startswith("final_")]
    return [{k: inf[k][i] for k in keys} for i in rows]


class MultiSegmentVecEnv(_OneVectorEnvMethods, VecEnv):
    """SB3 ``VecEnv`` over the batched multi-segment arm
    (:class:`cc_rl.envs.multi_segment_vector.MultiSegmentArmAvoidVectorEnv`, same-step autoreset), with
    :class:`CCRLVecEnv`'s semantics: ``infos[i]`` holds ``cost`` (float) and ``is_success`` (bool),
    ``terminal_observation`` and ``TimeLimit.truncated`` at an episode's end, and ``episode`` (``r``,
    ``l``, ``t``) with ``monitor=True``; ``seed(s)`` makes the next ``reset()`` seed env i with ``s + i``,
    the episodes of ``DummyVecEnv`` over single envs seeded so. ``residual`` picks
    ``cc_rl/MultiSegmentArmAvoidResidual-v1`` (default) or the direct id; ``env_kwargs`` are the single
    env's (``segments``, ``scenario``, ...)."""

    def __init__(self, n_envs: int, residual: bool = True, monitor: bool = True, **env_kwargs: Any) -> None:
        from gymnasium.vector import AutoresetMode

        from cc_rl.envs.multi_segment_vector import MultiSegmentArmAvoidResidualVectorEnv, MultiSegmentArmAvoidVectorEnv

        cls = MultiSegmentArmAvoidResidualVectorEnv if residual else MultiSegmentArmAvoidVectorEnv
        self.venv = cls(n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
        self.render_mode = None
        super().__init__(n_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self.monitor = bool(monitor)
        self._actions: Optional[np.ndarray] = None
        self._ep_ret, self._ep_len = np.zeros(n_envs), np.zeros(n_envs, dtype=np.int64)
        self._t0 = time.time()

    def reset(self) -> VecEnvObs:
        """Reset every env: with the seeds of :meth:`seed` and the options of :meth:`set_options`
        (``{"episode": ep}`` replays an episode, as the single env's ``reset(options=)``), both then
        forgotten, as DummyVecEnv."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        bad = sorted({k for o in self._options for k in (o or {}) if k != "episode"})
        if bad:
            raise ValueError(f"unknown reset option(s) {bad}; valid: episode")
        episodes = [(o or {}).get("episode") for o in self._options]
        obs, inf = self.venv.reset(seed=seeds, options=None if all(e is None for e in episodes) else {"episodes": episodes})
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = _info_rows(inf, range(self.num_envs))
        self._ep_ret[:], self._ep_len[:] = 0.0, 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async before step_wait"
        obs, reward, terminated, truncated, inf = self.venv.step(self._actions)
        dones = terminated | truncated
        self._ep_ret += reward
        self._ep_len += 1
        cost, success = inf["cost"], inf["is_success"]
        if dones.any():  # an ended env's last info is in final_info (this step's own is its reset's)
            cost, success = np.where(dones, inf["final_info"]["cost"], cost), np.where(dones, inf["final_info"]["is_success"], success)
        infos: List[Dict[str, Any]] = [{"cost": float(c), "is_success": bool(s)} for c, s in zip(cost.tolist(), success.tolist())]
        ended = np.flatnonzero(dones).tolist()
        for i, reset_info in zip(ended, _info_rows(inf, ended)):
            self.reset_infos[i] = reset_info
        for i in ended:
            infos[i]["terminal_observation"] = inf["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if self.monitor:
                infos[i]["episode"] = {"r": float(self._ep_ret[i]), "l": int(self._ep_len[i]), "t": round(time.time() - self._t0, 6)}
            self._ep_ret[i], self._ep_len[i] = 0.0, 0
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        return [None] * self.num_envs
