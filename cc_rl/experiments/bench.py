"""Speed benchmark of cc_rl: ``python -m cc_rl.experiments.bench [--quick]``.

Everything is measured in the same run, on this machine, in one process (except SubprocVecEnv's
workers), wall-clock, after a warm-up (numba compiled/loaded from cache before timing):

1. single env through ``gymnasium.make`` (random actions, resets included) vs Gymnasium's
   ``Pendulum-v1`` stepped the same way -> ratio (target >= 0.7, CPU time);
2. the batched VectorEnv at N = 1, 64, 1024, 4096: env-steps/s over a whole episode cycle WITH
   autoreset (best of two cycles after a warm-up cycle; every ended env draws its next episode: the
   compiled sampler included; default
   ``parallel``, i.e. threads from 1024 envs on) and the step kernel alone (``BatchSim.step``, serial
   and on threads), plus BatchSim buffer bytes per env (targets: >= 1 M env-steps/s at N = 4096 with
   autoreset, v1's, and >= 1.5 M with the serial kernel at <= 0.5 us of CPU per env-step, speed
   v2's; the kernel alone is reported beside them), one episode draw (the compiled sampler
   vs its numpy reference) and the ceiling both put on the autoreset rate;
3. one EKF update (predict + update with a reading): ours (numba ``cc_rl._nb.ekf.ekf_point`` in a compiled loop)
   vs filterpy's ``ExtendedKalmanFilter`` (:class:`cc_rl.reference.estimation.PaperEKF`);
4. stepping through SB3's ``VecEnv`` at ``n_envs`` = 16: :class:`cc_rl.experiments.sb3_vec_env.CCRLVecEnv` vs
   ``DummyVecEnv`` and ``SubprocVecEnv`` over single envs (``make_vec_env``, Monitor-wrapped), and
   SB3 PPO's whole training throughput (timesteps/s) with each (target: the adapter steps >= 12x
   faster than DummyVecEnv in CPU time, timed with no episode ending; with resets both draw the same
   episodes, which caps that ratio: reported with its ceiling);
5.-6. the MPC's search and the time per decision of every planner and network, and teacher labels;
7. the residual arm of two segments (single and batched, N = 16, 64, 256) beside the one-segment
   residual arm batched in the same loop, zero residuals, resets included: CPU per env-step and per
   tendon, and both arms' SB3 adapters (target: the two-segment arm, batched and through SB3, at the
   one-segment arm's CPU per tendon at N = 256).

Ratios that are targets are taken in CPU time (``time.process_time``) of figures measured in the
same run, beside the wall-time ones: other load on a shared machine slows Python more than compiled
code, so wall-time ratios move with it.

``--quick``: shorter timings and N up to 1024 (a smoke test; figures are noisier). ``--tiny``: tiny
sizes, only to check that the script runs (used by the tests; no figure means anything).
Absolute numbers vary by machine; the README quotes ratios.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl import ENV_ID


def _rate(fn: Callable[[], int], min_time: float, min_calls: int = 3) -> float:
    """Calls ``fn`` (returning the number of steps it did) for >= min_time s; steps per second."""
    n = calls = 0
    t0 = time.perf_counter()
    while True:
        n += fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= min_time and calls >= min_calls:
            return n / dt


def _fmt(x: float) -> str:
    if x >= 1e6:
        return f"{x / 1e6:.2f} M"
    if x >= 1e3:
        return f"{x / 1e3:.1f} k"
    return f"{x:.1f} "


# --------------------------------------------------------------------------------------- 1. single
def bench_single(env_id: str, min_time: float, chunk: int = 500) -> Dict[str, float]:
    """steps/s with resets included (wall and CPU time), steps/s of the steps alone (reset time taken
    out), mean episode length."""
    import gymnasium as gym

    import cc_rl  # noqa: F401

    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    space: Any = env.action_space  # a Box
    lo, hi = space.low, space.high
    acts = rng.uniform(lo, hi, (chunk,) + space.shape).astype(space.dtype)
    acc = {"reset_s": 0.0, "episodes": 0}
    clock = time.perf_counter

    def run() -> int:
        step, reset = env.step, env.reset
        tr, ne = 0.0, 0
        for a in acts:
            _, _, term, trunc, _ = step(a)
            if term or trunc:
                t0 = clock()
                reset()
                tr += clock() - t0
                ne += 1
        acc["reset_s"] += tr
        acc["episodes"] += ne
        return chunk

    run()  # warm-up
    acc["reset_s"], acc["episodes"] = 0.0, 0
    n = 0
    t0, c0 = clock(), time.process_time()
    while True:
        n += run()
        dt = clock() - t0
        if dt >= min_time:
            break
    cpu = time.process_time() - c0
    env.close()
    return {
        "with_resets": n / dt,
        "cpu_with_resets": n / max(cpu, 1e-9),
        "steps_only": n / (dt - acc["reset_s"]),
        "ep_len": n / max(1, acc["episodes"]),
        "reset_ms": 1e3 * acc["reset_s"] / max(1, acc["episodes"]),
    }


# --------------------------------------------------------------------------------------- 2. batched
def sim_bytes(sim: Any) -> int:
    """Bytes of the distinct buffers behind the sim's arrays (views counted once, at their owner)."""
    owners = {}
    for v in vars(sim).values():
        if isinstance(v, np.ndarray):
            while isinstance(v.base, np.ndarray):
                v = v.base
            owners[id(v)] = v.nbytes
    return sum(owners.values())


def bench_batched(n: int, episode_steps: int, min_time: float, scenario: str = "random") -> Dict[str, float]:
    from cc_rl.envs.vector import TendonArmAvoidVectorEnv

    out: Dict[str, float] = {}
    venv = TendonArmAvoidVectorEnv(num_envs=n, scenario=scenario, config={"task": {"max_episode_steps": episode_steps}}, copy=False)
    venv.reset(seed=12345)  # warm-up: numba's cache load, and its one-off compile of the generators' typed List
    t0 = time.perf_counter()
    venv.reset(seed=0)
    out["reset_ms_per_env"] = 1e3 * (time.perf_counter() - t0) / n
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (8, n, 3))
    # (a) whole episode cycles with autoreset: T + 1 steps, in which every env ends at least once and
    # draws its next episode. The first cycle (all envs starting together) is a warm-up; then the
    # best of two (the least disturbed by other load on the machine).
    cycle = episode_steps + 1
    best = 0.0
    ended = 0
    for rep in range(3):
        t0 = time.perf_counter()
        for t in range(cycle):
            _, _, term, trunc, _ = venv.step(acts[t % 8])
            if rep:
                ended += int(np.count_nonzero(term | trunc))
        if rep:
            best = max(best, n * cycle / (time.perf_counter() - t0))
    out["autoreset"] = best
    out["ep_len"] = 2 * n * cycle / max(1, ended)  # mean episode length in the timed cycles
    # (b) the step kernel alone (no resets, no infos), serial and parallel
    sim = venv.sim

    def kern() -> int:
        for k in range(8):
            sim.step(acts[k])
        return 8 * n

    sim.parallel = False
    kern()
    out["kernel_serial"] = _rate(kern, min_time)
    # the serial kernel in CPU time too, of the stepping thread alone (its target is per env-step of
    # one core; the process's CPU time would count worker threads), before any parallel step (whose
    # workers spin for a while after it, on the same two cores)
    c0, steps = time.thread_time(), 0
    while time.thread_time() - c0 < min_time or steps < 3 * 8 * n:
        steps += kern()
    out["kernel_serial_cpu_us"] = 1e6 * (time.thread_time() - c0) / steps
    sim.parallel = True
    kern()
    out["kernel_parallel"] = _rate(kern, min_time)
    sim.parallel = None
    out["bytes_per_env"] = sim_bytes(sim) / n
    venv.close()
    return out


def bench_sampling(n_episodes: int, episode_steps: int, scenario: str = "random") -> Dict[str, float]:
    """The compiled episode sampler vs the plain numpy reference it reproduces (same seeds, same
    episodes): ms per accepted episode of each, in wall (``ms_*``) and CPU time (``cpu_ms_*``), and
    candidate episodes drawn per accepted one."""
    from cc_rl import scenarios
    from cc_rl.config import ArmConfig

    arm = ArmConfig()
    sc = scenarios.load_scenario(scenario)
    sensor = scenarios.resolve_sensor(sc)
    sampler = scenarios.EpisodeSampler(sc, arm, sensor, episode_steps, 3)
    sampler.sample(np.random.default_rng(12345))  # warm-up (numba cache load)
    rng = np.random.default_rng(0)
    rejected = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_episodes):
        rejected += sum(sampler.sample_with_stats(rng)[1]["rejections"].values())
    t_fast, c_fast = (time.perf_counter() - t0) / n_episodes, (time.process_time() - c0) / n_episodes
    m = max(1, n_episodes // 10)
    rng = np.random.default_rng(0)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(m):
        scenarios.reference_sample(rng, sc, arm, sensor, episode_steps, 3)
    t_ref, c_ref = (time.perf_counter() - t0) / m, (time.process_time() - c0) / m
    return {
        "ms_fast": 1e3 * t_fast,
        "ms_ref": 1e3 * t_ref,
        "cpu_ms_fast": 1e3 * c_fast,
        "cpu_ms_ref": 1e3 * c_ref,
        "candidates": 1.0 + rejected / n_episodes,
    }


# --------------------------------------------------------------------------------------- 3. EKF
def bench_ekf(n_updates: int) -> Tuple[float, float]:
    from numba import njit

    from cc_rl._nb.ekf import ekf_point
    from cc_rl.config import ArmConfig, EKFConfig
    from cc_rl.reference import kinematics
    from cc_rl.reference.estimation import PaperEKF

    arm, ekf = ArmConfig(), EKFConfig()
    rng = np.random.default_rng(0)
    q = np.array([0.1, 0.095, 0.105])
    us = rng.uniform(-arm.max_tendon_speed_m_s, arm.max_tendon_speed_m_s, (n_updates, 3)) * 0.1
    ys = kinematics.position(q, 1.0, arm.tendon_distance_m) + rng.normal(0, 5e-3, (n_updates, 3))

    @njit(cache=False)
    def loop(x, P, us, ys, dt, qq, r, d):  # pragma: no cover - compiled
        for t in range(us.shape[0]):
            ekf_point(x, P, us[t, 0], us[t, 1], us[t, 2], True, ys[t, 0], ys[t, 1], ys[t, 2], dt, qq, r, d)

    def ours() -> float:
        x, P = q.copy(), np.eye(3) * ekf.p0_m2
        t0 = time.perf_counter()
        loop(x, P, us, ys, arm.dt_s, ekf.q_m2, ekf.r_m2, arm.tendon_distance_m)
        return time.perf_counter() - t0

    ours()
    t_ours = min(ours() for _ in range(5)) / n_updates
    ref = PaperEKF(q.copy(), ekf, arm.dt_s, arm.tendon_distance_m)
    m = max(1, n_updates // 20)
    t0 = time.perf_counter()
    for t in range(m):
        ref.predict(us[t])
        ref.update(ys[t])
    t_ref = (time.perf_counter() - t0) / m
    return t_ours, t_ref


# --------------------------------------------------------------------------------------- 4. SB3
def _sb3_vecs(n_envs: int, with_subproc: bool, env_kwargs: Dict[str, Any]) -> List[Tuple[str, Callable[[], Any]]]:
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import cc_rl  # noqa: F401
    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

    def env_fn() -> Any:
        return gym.make(ENV_ID, **env_kwargs)

    out = [
        ("CCRLVecEnv (batched)", lambda: make_sb3_vec_env(ENV_ID, n_envs=n_envs, seed=0, **env_kwargs)),
        ("DummyVecEnv", lambda: make_vec_env(env_fn, n_envs=n_envs, seed=0, vec_env_cls=DummyVecEnv)),
    ]
    if with_subproc:
        out.append(("SubprocVecEnv", lambda: make_vec_env(env_fn, n_envs=n_envs, seed=0, vec_env_cls=SubprocVecEnv)))
    return out


def bench_sb3(
    n_envs: int,
    min_time: float,
    ppo_steps: int,
    with_subproc: bool,
    env_kwargs: Optional[Dict[str, Any]] = None,
    fixed_steps: Optional[Dict[str, int]] = None,
) -> List[Tuple[str, float, float, float]]:
    """(name, env-steps/s through VecEnv.step, PPO timesteps/s or nan when ppo_steps == 0, env-steps
    per CPU-second of this process or nan).

    ``fixed_steps`` {name: k}: after one warm-up call, time k ``step`` calls in three chunks and keep the
    fastest chunk, in wall and in CPU time (instead of >= min_time of wall time)."""
    import torch as th
    from stable_baselines3 import PPO

    th.set_num_threads(1)  # one torch thread: stable figures on a shared 2-core machine
    rows = []
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (16, n_envs, 3)).astype(np.float32)
    for name, make in _sb3_vecs(n_envs, with_subproc, env_kwargs or {}):
        vec = make()
        vec.reset()

        def run() -> int:
            for a in acts:
                vec.step(a)  # noqa: B023 (run is called in this iteration only, on this iteration's vec)
            return 16 * n_envs

        if fixed_steps is not None:
            k = fixed_steps[name]
            a0 = acts[0]
            vec.step(a0)
            step_rate = cpu_rate = 0.0
            for _ in range(3):  # the best of three chunks of k // 3 steps (least disturbed by other load)
                t0, c0 = time.perf_counter(), time.process_time()
                for j in range(k // 3):
                    vec.step(acts[j & 15])
                step_rate = max(step_rate, (k // 3) * n_envs / (time.perf_counter() - t0))
                cpu_rate = max(cpu_rate, (k // 3) * n_envs / max(time.process_time() - c0, 1e-9))
        else:
            run()
            step_rate, cpu_rate = _rate(run, min_time), float("nan")
        if ppo_steps <= 0:
            vec.close()
            rows.append((name, step_rate, float("nan"), cpu_rate))
            continue
        th.manual_seed(0)
        model = PPO("MlpPolicy", vec, n_steps=max(8, 1024 // n_envs), batch_size=256, n_epochs=4, seed=0, device="cpu", verbose=0)
        model.learn(total_timesteps=min(ppo_steps, 2 * model.n_steps * n_envs))  # warm-up (torch, first rollout)
        t0 = time.perf_counter()
        model.learn(total_timesteps=ppo_steps, reset_num_timesteps=True)
        ppo_rate = model.num_timesteps / (time.perf_counter() - t0)
        vec.close()
        rows.append((name, step_rate, ppo_rate, cpu_rate))
    return rows


def bench_mpc(name: str, n_decisions: int, scenario: str = "random") -> Dict[str, float]:
    """Wall time of MPC policy ``name`` for one arm over ``n_decisions`` control steps of consecutive
    ``scenario`` episodes (their resets not timed): ``median_ms``/``p95_ms`` of the steps that searched
    a plan (the real-time bound: every ``replan_every``-th step searches, the others hold its action)
    and ``mean_step_ms``, the mean over all steps (the compute per control step)."""
    import gymnasium as gym

    from cc_rl.policies import make_policy

    env = gym.make(ENV_ID, scenario=scenario)
    obs, _ = env.reset(seed=0)
    pol = make_policy(name, env)
    pol.predict(obs, episode_start=np.array([True]))  # compiled on the first call
    searches, steps, start, seed = [], [], True, 0
    for _ in range(n_decisions):
        before = pol.searches
        t0 = time.perf_counter()
        a, _ = pol.predict(obs, episode_start=np.array([start]))
        dt = time.perf_counter() - t0
        steps.append(dt)
        if pol.searches > before:
            searches.append(dt)
        obs, _, term, trunc, _ = env.step(a)
        start = bool(term or trunc)
        if start:
            seed += 1
            obs, _ = env.reset(seed=seed)
    return {
        "median_ms": 1e3 * float(np.median(searches)),
        "p95_ms": 1e3 * float(np.percentile(searches, 95)),
        "mean_step_ms": 1e3 * float(np.mean(steps)),
    }


#: Keys of :func:`bench_decisions`' rows, in order: the planners, then the networks.
DECISION_KEYS = ("tuned", "tuned-python", "tuned+cbf", "mpc", "mpc-oracle", "network", "network-torch", "lstm-torch")


def _compiled_planner_seconds(
    xs: np.ndarray, goals: np.ndarray, opos: np.ndarray, present: np.ndarray, prm: np.ndarray, psp_xi: np.ndarray, reps: int
) -> float:
    """CPU seconds of ``reps`` passes of the compiled potential field (the residual env's base, inside
    its step) over the decoded observations."""
    from numba import njit

    from cc_rl._nb.planner import planner_point

    @njit(cache=False, nogil=True)
    def loop(xs, goals, opos, present, prm, psp_xi, reps, out):  # pragma: no cover - compiled
        acc = 0.0
        K = present.shape[1]
        for _ in range(reps):
            for i in range(xs.shape[0]):
                planner_point(xs[i], goals[i], opos[i], present[i], K, prm, psp_xi, out)
                acc += out[0]
        return acc

    out = np.zeros(3)
    loop(xs[:1], goals[:1], opos[:1], present[:1], prm, psp_xi, 1, out)  # compiled before timing
    c0 = time.process_time()
    loop(xs, goals, opos, present, prm, psp_xi, reps, out)
    return time.process_time() - c0


def bench_decisions(n_decisions: int, scenario: str = "random") -> List[Tuple[str, float, float, float]]:
    """Time per decision for one arm on one core: ``(key, mean CPU us, median CPU us, median wall us)``
    (CPU: ``time.process_time``; the mean counts an MPC's held steps and searches alike) for
    ``tuned`` (the compiled potential field, as the env's step runs it for a residual agent's base:
    one timing of many calls), ``tuned-python`` (the same planner as ``cc_rl.policies`` runs it:
    the observation decoded and checked in Python, then the compiled field, per call), ``tuned+cbf``
    (the field with its safety filter, :mod:`cc_rl.policies.cbf`), ``mpc`` and ``mpc-oracle`` (each on its own
    rollout of consecutive ``scenario`` episodes, episode starts passed as in an evaluation), and on the ``tuned`` rollout's observations
    (a zero base action appended: residual agents) for the networks of ``configs/hyperparams``'
    residual agents, freshly initialised (the time does not depend on the weights): ``network``, the
    PPO ``MlpPolicy`` 256x256 in the fixed-order pass the evaluation runs (:mod:`cc_rl.policies.inference`; the
    DAgger students have the same network), ``network-torch``, the same in SB3's ``predict``, and
    ``lstm-torch``, ``--algo ppo-lstm``'s recurrent policy in SB3's ``predict``, its state carried."""
    import gymnasium as gym

    from cc_rl import RESIDUAL_ENV_ID
    from cc_rl.policies import make_policy

    def summary(cpu: List[float], wall: List[float]) -> Tuple[float, float, float]:
        return 1e6 * float(np.mean(cpu)), 1e6 * float(np.median(cpu)), 1e6 * float(np.median(wall))

    def timed(decide: Callable[[np.ndarray, bool], np.ndarray], env: Any) -> Tuple[Tuple[float, float, float], List[np.ndarray]]:
        obs, _ = env.reset(seed=0)
        decide(obs, True)  # compiled / warmed up
        obs, _ = env.reset(seed=0)
        cpu, wall, seen, start, seed = [], [], [], True, 0
        for _ in range(n_decisions):
            seen.append(obs)
            c0, w0 = time.process_time(), time.perf_counter()
            a = decide(obs, start)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
            obs, _, term, trunc, _ = env.step(a)
            start = bool(term or trunc)
            if start:
                seed += 1
                obs, _ = env.reset(seed=seed)
        return summary(cpu, wall), seen

    rows: List[Tuple[str, float, float, float]] = []
    seen: List[np.ndarray] = []
    for name in ("tuned", "tuned+cbf", "mpc", "mpc-oracle"):
        env = gym.make(ENV_ID, scenario=scenario)
        pol = make_policy(name, env)

        def decide(o: np.ndarray, st: bool, p: Any = pol, stateful: bool = name.startswith("mpc")) -> np.ndarray:
            return p.predict(o, episode_start=np.array([st]))[0] if stateful else p.predict(o)[0]

        t, obs_seen = timed(decide, env)
        seen = obs_seen if name == "tuned" else seen
        if name == "tuned":  # the potential field as the residual env runs it (compiled, in its step)
            from cc_rl.envs.layout import decode_observation

            renv0: Any = gym.make(RESIDUAL_ENV_ID, scenario=scenario).unwrapped
            sim = renv0.sim
            d = decode_observation(np.asarray(seen), sim.arm, sim.max_obstacles, False)
            args6 = (
                np.ascontiguousarray(d["q_hat"], dtype=np.float64),
                np.ascontiguousarray(d["goal"], dtype=np.float64),
                np.ascontiguousarray(d["obstacle_pos"].reshape(len(seen), -1), dtype=np.float64),
                np.ascontiguousarray(d["obstacle_present"], dtype=np.float64),
                sim.planner_params[0],
                sim.planner_params[1],
            )
            reps = max(1, 20000 // len(seen))
            us = 1e6 * _compiled_planner_seconds(*args6, reps) / (reps * len(seen))
            rows.append(("tuned", us, us, us))  # one timing of many calls: its mean stands for all three
            rows.append(("tuned-python", *t))
        else:
            rows.append((name, *t))

    import torch as th
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    from cc_rl.policies.inference import FixedOrderPolicy

    th.set_num_threads(1)  # one core
    renv = gym.make(RESIDUAL_ENV_ID, scenario=scenario)
    mlp = PPO("MlpPolicy", renv, policy_kwargs={"net_arch": {"pi": [256, 256], "vf": [256, 256]}}, device="cpu", seed=0)
    lstm_kwargs = {"net_arch": {"pi": [256], "vf": [256]}, "lstm_hidden_size": 128}  # configs/hyperparams/ppo-lstm.yml
    lstm = RecurrentPPO("MlpLstmPolicy", renv, policy_kwargs=lstm_kwargs, device="cpu", seed=0)
    xs = [np.concatenate([o, np.zeros(3, np.float32)]) for o in seen]
    lstm_state: List[Any] = [None]

    def lstm_predict(x: np.ndarray) -> Any:
        a, lstm_state[0] = lstm.predict(x, state=lstm_state[0], episode_start=np.array([lstm_state[0] is None]), deterministic=True)
        return a

    for name, predict in (
        ("network", FixedOrderPolicy(mlp).predict),
        ("network-torch", lambda x: mlp.predict(x, deterministic=True)),
        ("lstm-torch", lstm_predict),
    ):
        predict(xs[0])
        cpu_t, wall_t = [], []
        for x in xs:
            c0, w0 = time.process_time(), time.perf_counter()
            predict(x)
            cpu_t.append(time.process_time() - c0)
            wall_t.append(time.perf_counter() - w0)
        rows.append((name, *summary(cpu_t, wall_t)))
    return rows


def bench_teacher_labels(n_labels: int, batch: int = 16, scenario: str = "random") -> Dict[str, float]:
    """What DAgger pays for teacher labels, CPU time on one core:

    * ``mpc_batch_us``: CPU us per label when ``batch`` arms of ``scenario`` are labelled by one
      ``mpc.predict`` call per control step (one compiled search call for every arm that replans;
      the others hold), over about ``n_labels`` labels;
    * ``search_us`` and ``search_numpy_us``: CPU us of one search, compiled (:meth:`MPCPolicy.plan`,
      pruned rollouts) and in the numpy reference (:func:`cc_rl.policies.mpc.reference_plan`, every rollout in
      full), on the same searches (the first observations of those episodes: cold searches, without
      the last plan's warm start that most searches of an episode have, so slower than their mean),
      each checked equal."""
    import gymnasium as gym

    from cc_rl.envs.layout import decode_observation
    from cc_rl.policies import make_policy
    from cc_rl.policies.mpc import reference_plan

    envs = [gym.make(ENV_ID, scenario=scenario) for _ in range(batch)]
    pol = make_policy("mpc", envs[0])
    obs = np.stack([e.reset(seed=i)[0] for i, e in enumerate(envs)])
    first = obs.copy()
    pol.predict(obs, episode_start=np.ones(batch, bool))  # compiled / warmed up
    starts, seed = np.ones(batch, bool), batch
    steps = max(2, n_labels // batch)
    c0 = time.process_time()
    for _ in range(steps):
        acts, _ = pol.predict(obs, episode_start=starts)
        starts = np.zeros(batch, bool)
        for i, e in enumerate(envs):
            o, _, term, trunc, _ = e.step(acts[i])
            if term or trunc:
                o, _ = e.reset(seed=seed)
                seed += 1
                starts[i] = True
            obs[i] = o
    batch_us = 1e6 * (time.process_time() - c0) / (steps * batch)

    dec = decode_observation(first, pol.arm, pol.max_obstacles, False)
    field = pol.field_actions(dec)

    Search = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float, float, np.ndarray]

    def search(i: int) -> Search:  # row i's search, as predict plans it, the field's action last
        q, d, scale, opath, margin = pol.estimated_inputs(dec, i)
        return q, dec["goal"][i], opath, dec["obstacle_radius"][i], dec["obstacle_present"][i], d, scale, margin, field[i]

    pol.plan(*search(0), None, np.random.default_rng(0))  # both compiled (or loaded from the cache) before timing
    reference_plan(pol, *search(0), None, np.random.default_rng(0))
    t_fast = t_ref = 0.0
    for r in range(batch):
        args = search(r)
        c0 = time.process_time()
        got = pol.plan(*args, None, np.random.default_rng(r))
        c1 = time.process_time()
        want = reference_plan(pol, *args, None, np.random.default_rng(r))
        t_fast, t_ref = t_fast + c1 - c0, t_ref + time.process_time() - c1
        if not np.array_equal(got, want):
            raise AssertionError("the compiled MPC search differs from its numpy reference (cc_rl.policies.mpc.reference_plan)")
    for e in envs:
        e.close()
    return {"mpc_batch_us": batch_us, "search_us": 1e6 * t_fast / batch, "search_numpy_us": 1e6 * t_ref / batch, "batch": float(batch)}


def print_teacher_labels(t: Dict[str, float]) -> None:
    print(
        f"   mpc labels, {int(t['batch'])} arms per call: CPU {t['mpc_batch_us']:8.1f} us per label, "
        f"{1e6 / t['mpc_batch_us']:6.0f} teacher labels per CPU-s"
    )
    print(
        f"   one cold search (an episode's first observation, no warm start): compiled {t['search_us']:8.1f} us, "
        f"numpy reference {t['search_numpy_us']:8.1f} us (the same plans): {t['search_numpy_us'] / t['search_us']:.2f}x"
    )


def bench_multi_segment(
    n_envs: Sequence[int], single_steps: int, batch_steps: int, segments: int = 2
) -> List[Tuple[str, int, int, float, float]]:
    """The residual arm of ``segments`` segments and the one-segment residual arm, stepped alike with
    zero residuals (the field alone), resets included: ``(what, N, tendons, CPU us per env-step, wall
    us per env-step)``, each after a few untimed steps of its own kind (compiled code loaded). N = 1
    is the single multi-segment env (``single_steps`` steps); the others are the batched envs
    (``batch_steps`` steps of all N: with ``batch_steps`` >= 2.5 x 400, every arm runs through several
    episodes, so their draws are timed as often as the single env's), and last both arms' SB3
    adapters at the largest N (:class:`cc_rl.experiments.sb3_vec_env.MultiSegmentVecEnv`, CCRLVecEnv). The same
    seeds for every N."""
    import gymnasium as gym

    from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidResidualEnv
    from cc_rl.envs.multi_segment_vector import MultiSegmentArmAvoidResidualVectorEnv
    from cc_rl.experiments.sb3_vec_env import MultiSegmentVecEnv, make_sb3_vec_env

    def batched(venv: Any, n: int, width: int) -> Tuple[float, float]:
        venv.reset(seed=1)
        a = np.zeros((n, width), np.float32)
        for _ in range(3):  # warm-up
            venv.step(a)
        venv.reset(seed=0)
        steps, ended = 0, np.zeros(n, dtype=bool)
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(batch_steps):
            steps += int(n - ended.sum())  # a NEXT_STEP reset is a reset, not an env-step
            _, _, v_term, v_trunc, _ = venv.step(a)
            ended = v_term | v_trunc
        return 1e6 * (time.process_time() - c0) / steps, 1e6 * (time.perf_counter() - w0) / steps

    def sb3(vec: Any, n: int, width: int) -> Tuple[float, float]:  # SAME_STEP: every step is an env-step
        a = np.zeros((n, width), np.float32)
        vec.reset()
        for _ in range(3):  # warm-up
            vec.step(a)
        vec.seed(0)
        vec.reset()
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(batch_steps):
            vec.step(a)
        return 1e6 * (time.process_time() - c0) / (n * batch_steps), 1e6 * (time.perf_counter() - w0) / (n * batch_steps)

    out = []
    S3 = 3 * segments
    env = MultiSegmentArmAvoidResidualEnv(segments=segments)
    a1 = np.zeros(S3, np.float32)
    env.reset(seed=1)
    for _ in range(3):  # warm-up
        env.step(a1)
    env.reset(seed=0)
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(single_steps):
        _, _, term, trunc, _ = env.step(a1)
        if term or trunc:
            env.reset()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    many = f"{segments} segments"
    out.append((many, 1, S3, 1e6 * cpu / single_steps, 1e6 * wall / single_steps))
    for n in n_envs:
        out.append((many, n, S3, *batched(MultiSegmentArmAvoidResidualVectorEnv(n, segments=segments), n, S3)))
        out.append(("1 segment", n, 3, *batched(gym.make_vec("cc_rl/TendonArmAvoidResidual-v1", num_envs=n), n, 3)))
    n = max(n_envs)
    out.append((many + ", SB3", n, S3, *sb3(MultiSegmentVecEnv(n, segments=segments), n, S3)))
    out.append(("1 segment, SB3", n, 3, *sb3(make_sb3_vec_env("cc_rl/TendonArmAvoidResidual-v1", n_envs=n), n, 3)))
    return out


def decision_times_json(rows: Sequence[Tuple[str, float, float, float]], n_decisions: int) -> Dict[str, Any]:
    """The file ``cc_rl.experiments.stats --decision-times`` reads: per key, median and mean CPU us per decision,
    and decisions per CPU-second (for an MPC teacher in DAgger: its labels per second, one core)."""
    import platform

    return {
        "meta": {
            "command": "python -m cc_rl.experiments.bench --decisions-only --json PATH",
            "n_decisions": int(n_decisions),
            "machine": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "clock": "time.process_time (CPU), one process, one torch thread",
        },
        "median_cpu_us": {k: round(med, 3) for k, _, med, _ in rows},
        "mean_cpu_us": {k: round(mean, 3) for k, mean, _, _ in rows},
        "decisions_per_cpu_s": {k: round(1e6 / mean, 1) for k, mean, _, _ in rows},
    }


def print_decisions(rows: Sequence[Tuple[str, float, float, float]]) -> None:
    ref_cpu = {r[0]: r[1] for r in rows}.get("mpc")
    for name, mean_us, med_us, wall_us in rows:
        vs = f"   mpc / this {ref_cpu / mean_us:7.1f}x" if ref_cpu and name != "mpc" else ""
        print(
            f"   {name:14s} CPU mean {mean_us:9.1f} us, median {med_us:9.1f} us; wall median {wall_us:9.1f} us; "
            f"{1e6 / mean_us:9.0f} decisions (teacher labels) per CPU-s{vs}"
        )


# --------------------------------------------------------------------------------------- main
def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.experiments.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter timings, N <= 1024 (smoke test)")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes: only checks that the script runs")
    ap.add_argument("--decisions-only", action="store_true", help="only section 6, the time per decision (planners, MPCs, networks)")
    ap.add_argument(
        "--json", default=None, metavar="PATH", help="with --decisions-only: also write them (cc_rl.experiments.stats --decision-times)"
    )
    args = ap.parse_args(argv)
    if args.json and not args.decisions_only:
        ap.error("--json needs --decisions-only")
    if args.decisions_only:
        n = 20 if args.tiny else 200 if args.quick else 2000
        print(f"time per decision, one arm, one core, over {n} control steps of the random scenario")
        dec_rows = bench_decisions(n)
        print_decisions(dec_rows)
        labels = bench_teacher_labels(n)
        print_teacher_labels(labels)
        if args.json:
            import json

            from cc_rl.cli import write_text_atomic

            data = decision_times_json(dec_rows, n)
            data["teacher_labels_cpu_us"] = {k: round(v, 3) for k, v in labels.items()}
            write_text_atomic(Path(args.json), json.dumps(data, indent=1) + "\n")
            print(f"wrote {args.json}")
        return 0
    if args.tiny:
        t_min, sizes, ep_steps, ekf_n, sb3_n, ppo_steps, subproc = 0.05, [1, 8], 20, 200, 4, 256, False
    elif args.quick:
        t_min, sizes, ep_steps, ekf_n, sb3_n, ppo_steps, subproc = 0.3, [1, 64, 1024], 400, 20000, 16, 4096, True
    else:
        t_min, sizes, ep_steps, ekf_n, sb3_n, ppo_steps, subproc = 1.5, [1, 64, 1024, 4096], 400, 100000, 16, 16384, True

    import numba

    import cc_rl  # noqa: F401
    from cc_rl.envs import threads

    results: List[Tuple[str, bool, str]] = []
    print(
        f"cc_rl.experiments.bench  ({'tiny' if args.tiny else 'quick' if args.quick else 'full'}; python {sys.version.split()[0]}, "
        f"numba {numba.__version__}, {os.cpu_count()} CPUs, numba threads {numba.get_num_threads()})"
    )
    print()
    print("1. single env through gymnasium.make (uniform random actions; resets included, and the steps alone)")
    ours = bench_single(ENV_ID, t_min)
    pend = bench_single("Pendulum-v1", t_min)
    ratio = ours["with_resets"] / pend["with_resets"]
    ratio_s = ours["steps_only"] / pend["steps_only"]
    ratio_cpu = ours["cpu_with_resets"] / pend["cpu_with_resets"]
    print(f"   {'':24s} {'with resets':>12s} {'steps only':>11s} {'mean ep len':>12s} {'reset ms':>9s}")
    for name, r in ((ENV_ID, ours), ("Pendulum-v1", pend)):
        print(f"   {name:24s} {_fmt(r['with_resets']):>12s} {_fmt(r['steps_only']):>11s} {r['ep_len']:12.0f} {r['reset_ms']:9.3f}")
    print(
        f"   ratio ours / Pendulum-v1 {ratio:11.2f}x {ratio_s:10.2f}x   (resets included: {ratio_cpu:.2f}x in CPU time, target "
        f">= 0.7x)  {'PASS' if ratio_cpu >= 0.7 else 'MISS'}"
    )
    results.append(
        (
            "single env >= 0.7x Pendulum-v1 (resets included, CPU time)",
            ratio_cpu >= 0.7,
            f"{ratio_cpu:.2f}x (wall {ratio:.2f}x, steps alone {ratio_s:.2f}x)",
        )
    )
    print()
    print(f"2. batched VectorEnv ({ep_steps}-step episodes, random scenario, random actions), env-steps/s")
    print(f"   {'N':>5s} {'autoreset':>12s} {'kernel serial':>14s} {'kernel thr.':>12s} {'reset ms/env':>13s} {'buffer KB/env':>14s}")
    big: Dict[str, float] = {}
    for n in sizes:
        b = bench_batched(n, ep_steps, t_min)
        big = b
        print(
            f"   {n:5d} {_fmt(b['autoreset']):>12s} {_fmt(b['kernel_serial']):>14s} {_fmt(b['kernel_parallel']):>12s} "
            f"{b['reset_ms_per_env']:13.2f} {b['bytes_per_env'] / 1024:14.1f}"
        )
    nb = sizes[-1]
    best_kernel = max(big["kernel_serial"], big["kernel_parallel"])
    note = "" if nb == 4096 else f" (measured at N={nb}, not 4096)"
    for label, val in (("autoreset", big["autoreset"]), ("kernel alone", best_kernel)):
        print(
            f"   N={nb} {label:13s} {val / 1e6:.2f} M env-steps/s = {val / 1e6:.2f}x target 1 M  {'PASS' if val >= 1e6 else 'MISS'}{note}"
        )
    # The target is the env as users step it: with autoreset (every ended env draws its next episode).
    # v1's 1 M, and speed v2's 1.5 M with the serial kernel at most 0.5 us of CPU per env-step.
    cpu_us = big["kernel_serial_cpu_us"]
    verdict = "PASS" if cpu_us <= 0.5 else "MISS"
    print(f"   N={nb} kernel serial {cpu_us:.2f} us of CPU per env-step on one core, target <= 0.5 us  {verdict}{note}")
    for target in (1e6, 1.5e6):
        results.append(
            (
                f"batched >= {target / 1e6:g}M env-steps/s at N=4096, with autoreset",
                big["autoreset"] >= target,
                f"{big['autoreset'] / 1e6:.2f}M{note} (the step kernel alone {best_kernel / 1e6:.2f}M)",
            )
        )
    results.append(("step kernel <= 0.5 us of CPU per env-step at N=4096 on one core", cpu_us <= 0.5, f"{cpu_us:.2f} us{note}"))
    smp = bench_sampling(20 if args.tiny else 300 if args.quick else 1000, ep_steps)
    print(
        f"   episode sampling ({ep_steps} steps, random), per accepted episode: compiled {smp['cpu_ms_fast']:.3f} ms CPU "
        f"({smp['ms_fast']:.3f} wall), numpy reference {smp['cpu_ms_ref']:.3f} ms CPU ({smp['ms_ref']:.3f} wall) -> "
        f"{smp['cpu_ms_ref'] / smp['cpu_ms_fast']:.1f}x; {smp['candidates']:.2f} candidates drawn per accepted episode"
    )
    results.append(
        ("episode sampling (random) <= 0.25 ms of CPU per accepted episode", smp["cpu_ms_fast"] <= 0.25, f"{smp['cpu_ms_fast']:.3f} ms")
    )
    # The ceiling with autoreset: every env-step costs its kernel step plus its share of an episode
    # draw; split perfectly over the threads with no other overhead, the rate is n / (kernel + sampling).
    t_kernel = 1.0 / big["kernel_serial"]
    t_draw = 1e-3 * smp["ms_fast"] / big["ep_len"]
    n_thr = threads.available_cores() if nb >= threads.AUTO_PARALLEL_MIN_ENVS else 1
    print(
        f"   N={nb} autoreset ceiling: {1e6 * t_kernel:.2f} us kernel + {1e6 * t_draw:.2f} us sampling ({smp['ms_fast']:.3f} ms "
        f"per {big['ep_len']:.0f}-step episode) per env-step, on {n_thr} thread(s) with perfect scaling and no other "
        f"overhead: {n_thr / (t_kernel + t_draw) / 1e6:.2f} M env-steps/s (the kernel alone scaled "
        f"{big['kernel_parallel'] / big['kernel_serial']:.2f}x on threads here)"
    )
    print()
    print("3. EKF update (predict + update with a reading)")
    t_ours, t_ref = bench_ekf(ekf_n)
    print(f"   ours (numba kernel)           {t_ours * 1e9:10.0f} ns")
    print(f"   filterpy ExtendedKalmanFilter {t_ref * 1e9:10.0f} ns   -> ours is {t_ref / t_ours:.0f}x faster")
    print()
    print(
        f"4. SB3 VecEnv interface, n_envs = {sb3_n} (random actions; PPO MlpPolicy n_steps={max(8, 1024 // sb3_n)}, "
        f"batch 256, 4 epochs, {ppo_steps} timesteps, CPU, 1 torch thread)"
    )
    print("   (a) default env: episodes end on collision or at 400 steps; resets (episode sampling) included")
    rows = bench_sb3(sb3_n, t_min, ppo_steps, subproc)
    dummy = next(r for r in rows if r[0] == "DummyVecEnv")
    print(f"   {'VecEnv':24s} {'env-steps/s':>12s} {'vs Dummy':>9s} {'PPO timesteps/s':>16s} {'vs Dummy':>9s} {'PPO time in env':>16s}")
    for name, sr, pr, _ in rows:
        print(f"   {name:24s} {_fmt(sr):>12s} {sr / dummy[1]:8.1f}x {_fmt(pr):>16s} {pr / dummy[2]:8.2f}x {100 * pr / sr:15.0f}%")
    ad = rows[0][1] / dummy[1]
    # Both draw the same episodes with the same sampler: even at zero cost of its own per step, the
    # adapter could be at most (Dummy's time per env-step) / (sampling time per env-step) faster.
    bound = (1.0 / dummy[1]) / (1e-3 * ours["reset_ms"] / ours["ep_len"])
    print(
        f"   (a) is bounded by the episode sampling both pay ({ours['reset_ms']:.3f} ms per {ours['ep_len']:.0f}-step episode, "
        f"section 1): at most {bound:.1f}x even for a free adapter"
    )
    T_b = 40 if args.tiny else 4000
    long_ep = {"config": {"task": {"max_episode_steps": T_b, "reward_mode": "constrained"}}}
    k_b = {"CCRLVecEnv (batched)": T_b - 10, "DummyVecEnv": T_b - 10, "SubprocVecEnv": min(T_b - 10, 600)}
    print(
        f"   (b) stepping alone: no episode ends while timing (reward_mode='constrained', {T_b}-step episodes; "
        f"{k_b['DummyVecEnv']} steps timed in 3 chunks, the fastest kept; SubprocVecEnv {k_b['SubprocVecEnv']})"
    )
    rows_b = bench_sb3(sb3_n, t_min, 0, subproc, long_ep, fixed_steps=k_b)
    dummy_b = next(r for r in rows_b if r[0] == "DummyVecEnv")
    print(f"   {'VecEnv':24s} {'env-steps/s':>12s} {'vs Dummy':>9s} {'per CPU-s':>12s} {'vs Dummy':>9s}")
    for name, sr, _, cr in rows_b:
        # SubprocVecEnv's workers are other processes: this process's CPU time does not count them
        cpu = "n/a (other processes)" if name.startswith("Subproc") else f"{_fmt(cr):>12s} {cr / dummy_b[3]:8.1f}x"
        print(f"   {name:24s} {_fmt(sr):>12s} {sr / dummy_b[1]:8.1f}x {cpu}")
    ad_b, ad_cpu = rows_b[0][1] / dummy_b[1], rows_b[0][3] / dummy_b[3]
    # The target compares stepping, (b), in CPU time (other load on the machine slows Python more
    # than compiled code, so wall-time ratios move with it). With resets, (a), both sides spend most
    # of their time in the same episode draws, which no VecEnv can avoid: reported, with that ceiling, not judged.
    print(
        f"   adapter / DummyVecEnv stepping (b): {ad_cpu:.1f}x in CPU time (target >= 12x) {'PASS' if ad_cpu >= 12 else 'MISS'}, "
        f"{ad_b:.1f}x in wall time; with resets (a): {ad:.1f}x of at most {bound:.1f}x"
    )
    results.append(
        (
            f"SB3 adapter steps >= 12x faster than DummyVecEnv at n_envs={sb3_n} (CPU time)",
            ad_cpu >= 12,
            f"{ad_cpu:.1f}x ({ad_b:.1f}x in wall time; with resets {ad:.1f}x, at most {bound:.1f}x possible)",
        )
    )
    print()
    n_dec = 20 if args.tiny else 200 if args.quick else 1000
    print(
        f"5. planner with a horizon (cc_rl.policies.mpc): wall time of one search for one arm, over {n_dec} control steps of the "
        "random scenario, one core (real time at 40 Hz: < 25 ms); per step: the mean over all steps (searches and holds)"
    )
    for name in ("mpc", "mpc-oracle"):
        m = bench_mpc(name, n_dec)
        ok = m["p95_ms"] < 25.0
        print(
            f"   {name:11s} search: median {m['median_ms']:6.2f} ms, 95th percentile {m['p95_ms']:6.2f} ms; "
            f"per step {m['mean_step_ms']:6.2f} ms  {'PASS' if ok else 'MISS'}"
        )
        results.append((f"{name} decision < 25 ms (95th percentile)", ok, f"{m['p95_ms']:.2f} ms (median {m['median_ms']:.2f} ms)"))
    print()
    n_dec6 = 20 if args.tiny else 200 if args.quick else 1000
    print(
        f"6. time per decision, one arm, one core, over {n_dec6} control steps of the random scenario: CPU mean and "
        "median, wall median; the ratio is of mean CPU, measured in this run"
    )
    rows6 = bench_decisions(n_dec6)
    print_decisions(rows6)
    print_teacher_labels(bench_teacher_labels(n_dec6))
    means = {r[0]: r[1] for r in rows6}
    ratio = means["mpc"] / means["network"]
    results.append(("network decision <= 1/50 of the mpc's (mean CPU)", ratio >= 50.0, f"{ratio:.1f}x"))
    print()
    single_ms, batch_ms = (100, 20) if args.tiny else (2000, 300) if args.quick else (10000, 1200)
    print(
        f"7. the residual arm of two segments beside the one-segment residual arm, zero residuals, resets included "
        f"({batch_ms} steps of N arms: {'every arm through several episodes' if batch_ms >= 1000 else 'under an episode, few draws'}), "
        "CPU and wall"
    )
    ms_rows = bench_multi_segment([16, 64, 256], single_ms, batch_ms)
    for what, n, tendons, cpu_us, wall_us in ms_rows:
        label = f"{what}, {'single env' if n == 1 else f'N={n}'}"  # e.g. "2 segments, SB3, N=256"
        print(f"   {label:24s} {cpu_us:8.2f} us CPU per env-step ({wall_us:8.2f} wall), {cpu_us / tendons:6.2f} us CPU per tendon")
    per = {(w, n): c / tendons for w, n, tendons, c, _ in ms_rows}
    nb_ms = max(n for _, n, _, _, _ in ms_rows)
    ratio_ms = per[("2 segments", nb_ms)] / per[("1 segment", nb_ms)]
    ratio_sb3 = per[("2 segments, SB3", nb_ms)] / per[("1 segment, SB3", nb_ms)]
    results.append(
        (
            f"two segments batched at the one-segment speed per tendon (N={nb_ms}, CPU, resets included)",
            max(ratio_ms, ratio_sb3) <= 1.0,
            f"{per[('2 segments', nb_ms)]:.2f} us against {per[('1 segment', nb_ms)]:.2f} us per tendon ({ratio_ms:.1f}x); "
            f"SB3 adapters {per[('2 segments, SB3', nb_ms)]:.2f} against {per[('1 segment, SB3', nb_ms)]:.2f} ({ratio_sb3:.1f}x)",
        )
    )
    print()
    print("targets")
    for name, ok, shown in results:
        print(f"   {'PASS' if ok else 'MISS'}  {name}: {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
