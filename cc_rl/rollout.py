"""How a policy meets a cc_rl env: what it reads from the env, its observations one at a time or in a
batch, and the episode runner of the evaluator, the training callback and the tuning.

* :func:`env_info` -> :class:`EnvInfo`: the arm, task and observation layout of an env (any wrapper depth);
* :func:`observation_size`: the length of the observation vector of a layout
  (:func:`cc_rl.envs.layout.obs_layout`);
* :func:`as_batch`: one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)`` as a batch, for ``predict``;
* :func:`run_episodes`: one episode per reset seed, envs stepped in lockstep, records of
  :mod:`cc_rl.metrics`; stateful policies (:func:`takes_episode_start`) get SB3's ``episode_start``,
  and a recurrent policy its hidden state back (the ``state`` its ``predict`` returned).
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl import ENV_ID
from cc_rl.config import ArmConfig, TaskConfig
from cc_rl.metrics import EpisodeAccumulator


@dataclasses.dataclass(frozen=True)
class EnvInfo:
    """The parts of an env a reference policy or the evaluator needs (read once from the env)."""

    arm: ArmConfig
    task: TaskConfig
    max_obstacles: int
    obs_dim: int
    residual: bool


def env_info(env: Any) -> EnvInfo:
    """Read :class:`EnvInfo` from a cc_rl env (any wrapper depth); ValueError if it is not one."""
    u = getattr(env, "unwrapped", env)
    multi = hasattr(u, "n_segments") and hasattr(u, "layout")  # the multi-segment env: no BatchSim, the same task and arm
    sim = getattr(u, "sim", None)
    if not multi and (sim is None or not hasattr(sim, "layout")):
        raise ValueError(f"expected a cc_rl env ({ENV_ID} or its residual variant), got {type(u).__name__}")
    # the size the policy is given (the outermost wrapper's, e.g. an observation ablation), not the layout's
    obs_dim = int(np.prod(env.observation_space.shape[-1:]))
    if multi:
        return EnvInfo(arm=u.arm, task=u.task, max_obstacles=int(u.max_obstacles), obs_dim=obs_dim, residual=bool(u.residual))
    assert sim is not None  # (checked above)
    # the env's layout flag: a residual env on a policy base runs a direct sim (cc_rl.envs.policy_base)
    residual = bool(getattr(u, "residual", sim.residual))
    return EnvInfo(arm=sim.arm, task=sim.task, max_obstacles=int(sim.max_obstacles), obs_dim=obs_dim, residual=residual)


def observation_size(max_obstacles: int, residual: bool = False) -> int:
    """Length of the observation vector with ``max_obstacles`` obstacle slots (the residual variant
    also carries the base action): the end of the last block of :func:`cc_rl.envs.layout.obs_layout`."""
    from cc_rl.envs.layout import obs_layout

    return max(s.stop for s in obs_layout(max_obstacles, residual).values())


def as_batch(obs: np.ndarray, obs_dim: int) -> Tuple[np.ndarray, bool]:
    """``obs`` as a float64 batch ``(n, obs_dim)`` and whether it was one observation ``(obs_dim,)``
    (then ``predict`` returns one action); ValueError for any other shape."""
    o = np.asarray(obs, dtype=np.float64)
    single = o.ndim == 1
    if single:
        o = o[None]
    if o.ndim != 2 or o.shape[1] != obs_dim:
        raise ValueError(f"observation must have shape ({obs_dim},) or (n, {obs_dim}), got {np.shape(obs)}")
    return o, single


def check_privileged_env(env: Any, who: str) -> None:
    """ValueError unless :func:`privileged_state` can read ``env``: a single cc_rl env (any wrapper
    depth), or an env that defines ``privileged_state()`` itself. ``who`` names the policy asking."""
    u = getattr(env, "unwrapped", env)
    if callable(getattr(u, "privileged_state", None)):
        return
    sim = getattr(u, "sim", None)
    if sim is None or not hasattr(sim, "true_q") or getattr(sim, "num_envs", 1) != 1:
        raise ValueError(f"{who} is privileged and needs single cc_rl envs ({ENV_ID}), one per batch row; got {type(env).__name__}")


def privileged_state(env: Any) -> Dict[str, Any]:
    """PRIVILEGED, the one documented path to the hidden truth of a single cc_rl env after ``reset()``:
    ``q_true`` (3,) the true tendon lengths, ``obstacle_pos`` (K, 3) the true sphere centres now,
    ``tendon_distance_m`` and ``length_scale`` of the true arm, ``step`` (int), and ``obstacle_path``
    (T+1, K, 3) the true centres of the whole episode. An env of another kind may define
    ``privileged_state()`` returning the same keys (the oracle reads ``q_true`` and ``obstacle_pos``)."""
    u = getattr(env, "unwrapped", env)
    fn = getattr(u, "privileged_state", None)
    if callable(fn):
        return dict(fn())
    check_privileged_env(env, "a privileged policy")
    sim, spec = u.sim, getattr(u, "episode", None)
    if spec is None:
        raise ValueError(f"the hidden truth of {type(env).__name__} exists only after reset()")
    return {
        "q_true": np.array(sim.true_q[0], dtype=np.float64),
        "obstacle_pos": np.array(sim.true_obstacle_pos[0], dtype=np.float64),
        "tendon_distance_m": float(sim.true_tendon_distance_m[0]),
        "length_scale": float(sim.true_length_scale[0]),
        "step": int(sim.step_count[0]),
        "obstacle_path": np.asarray(spec.obstacle_pos, dtype=np.float64),
    }


def takes_episode_start(policy: Any) -> bool:
    """Whether ``policy.predict`` takes SB3's ``episode_start`` (stateful policies, e.g. the MPC, need it)."""
    try:
        return "episode_start" in inspect.signature(policy.predict).parameters
    except (TypeError, ValueError):
        return False


def run_episodes(
    envs: Sequence[Any],
    policy: Any,
    seeds: Sequence[int],
    deterministic: bool = True,
    trajectory_for: Optional[int] = None,
    progress: Optional[Any] = None,
) -> List[Dict[str, Any]]:
    """Run one episode per reset seed with ``policy`` (SB3-style ``predict``) and return the records.

    ``envs``: single (non-vector) Gymnasium envs of the same kind, stepped in lockstep so that the
    policy sees batches of up to ``len(envs)`` observations (row ``i`` belongs to ``envs[i]``, which
    privileged policies rely on). Each record holds the metrics plus ``seed``; with
    ``trajectory_for = i`` the record of ``seeds[i]`` also holds ``trajectory``: per-step arrays of
    the observation, action, tip error and clearance. ``progress(n_done)`` is called per episode.
    """
    if len(envs) == 0:
        raise ValueError("run_episodes needs at least one env")
    with_starts = takes_episode_start(policy)
    info0 = env_info(envs[0])
    dt, tol = info0.arm.dt_s, info0.task.goal_tolerance_m
    out: List[Dict[str, Any]] = []
    nb = len(envs)
    for start in range(0, len(seeds), nb):
        chunk = list(seeds[start : start + nb])
        m = len(chunk)
        obs = np.stack([np.asarray(envs[i].reset(seed=int(chunk[i]))[0]) for i in range(m)])
        accs = [EpisodeAccumulator(dt, tol) for _ in range(m)]
        done = np.zeros(m, dtype=bool)
        traj: Dict[str, list] = {
            "obs": [obs[trajectory_for - start].copy()] if trajectory_for is not None and start <= trajectory_for < start + m else []
        }
        tj = trajectory_for - start if trajectory_for is not None and start <= trajectory_for < start + m else None
        if tj is not None:
            traj.update(action=[], tip_error_m=[], clearance_m=[], reward=[])
        starts = np.ones(m, dtype=bool)
        state = None  # a recurrent policy's hidden state (SB3's predict returns it; None for the others)
        while not done.all():
            kw = {"episode_start": starts} if with_starts else {}
            if state is not None:
                kw["state"] = state
            actions, state = policy.predict(obs, deterministic=deterministic, **kw)
            starts = np.zeros(m, dtype=bool)
            actions = np.asarray(actions)
            for i in np.flatnonzero(~done).tolist():
                o, r, term, trunc, inf = envs[i].step(actions[i])
                accs[i].add(inf, float(r))
                obs[i] = o
                if i == tj:
                    traj["obs"].append(np.asarray(o).copy())
                    traj["action"].append(np.asarray(inf.get("applied_action", actions[i]), dtype=np.float64))
                    traj["tip_error_m"].append(float(inf["tip_error_m"]))
                    traj["clearance_m"].append(float(inf["clearance_m"]))
                    traj["reward"].append(float(r))
                if term or trunc:
                    done[i] = True
                    if progress is not None:
                        progress(len(out) + int(done.sum()))
        for i in range(m):
            rec: Dict[str, Any] = dict(accs[i].record())
            rec["seed"] = int(chunk[i])
            if i == tj:
                rec["trajectory"] = {k: np.asarray(v) for k, v in traj.items()}
            out.append(rec)
    return out
