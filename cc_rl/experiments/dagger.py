"""DAgger (Ross, Gordon and Bagnell 2011): distil a teacher from :mod:`cc_rl.policies` into a student that
sees only the benchmark's observation.

Iteration ``i`` runs ``episodes`` training episodes on single envs stepped in lockstep. At every step the
teacher labels the state the rollout is in, and the env executes the teacher's action with probability
``beta_i = beta0 * beta_decay ** i`` (per row and step), else the student's: iteration 0 with
``beta0 = 1`` is behaviour cloning on the teacher's own states, and later iterations visit the states
the student's mistakes lead to, each labelled by the teacher. Every label is kept (the aggregated data
set) and the student is refitted on all of it (mean-squared error of its mean action, Adam), then
validated on the validation seeds; the best iteration (success rate - collision rate, then return, as
train.py's ``best_model.zip``) is ``best_model.zip``.

The student is an SB3 ``PPO`` ``MlpPolicy`` on the direct env (``cc_rl/TendonArmAvoid-v1``), saved as an
SB3 zip with a train.py ``config.json`` (``algo: dagger``), so ``evaluate.py``, the sweep and RL
fine-tuning (``PPO.load``) take it as they take any model. With ``--recurrent`` it is sb3-contrib's
``RecurrentPPO`` ``MlpLstmPolicy`` (``algo: dagger-lstm``), fitted on whole episodes of the aggregated
data, its state carried through its own rollouts. ``--near-weight W`` multiplies the weight in the fit
of labels whose estimated clearance (the observation's) is below ``--near-clearance-m``. Before each
refit the student's error on the iteration's fresh labels (states it has not been fitted on) is
recorded as ``fresh_loss`` (``fresh_loss_near``: near a sphere), beside the fit's ``loss``. A privileged teacher (``mpc-oracle``,
``oracle``) reads the hidden truth only through :func:`cc_rl.rollout.privileged_state`, row ``i`` from env
``i`` of the rollout; the student never does.

    python -m cc_rl.experiments.dagger --teacher mpc-oracle --scenario random --seed 0 --iterations 8 -f logs
    python -m cc_rl.experiments.dagger ... --resume        # continue after the last finished iteration

Run folder ``<log-folder>/dagger/<scenario>_direct_seed<k>/``: ``config.json``, ``dataset.npz`` (the
aggregated observations and labels), ``state.json`` (iterations done, validation history, generator
state), ``student.zip`` (after the last iteration done), ``best_model.zip``, ``evaluations.json``,
``final_model.zip`` at the end; every file written atomically after each iteration.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import inspect
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl import ENV_ID
from cc_rl.cli import UserError, run_cli, write_atomic


@dataclasses.dataclass(frozen=True)
class DAggerConfig:
    """One DAgger run. Units: episodes, label counts, steps of Adam."""

    teacher: str = "mpc-oracle"  #: a cc_rl.policies name (any ``mpc:KEY=VALUE`` variant too)
    scenario: str = "random"
    seed: int = 0  #: training reset seeds ``seed * 10_000 + j``; SB3 / torch seed
    iterations: int = 8
    episodes: int = 32  #: training episodes per iteration
    n_envs: int = 16  #: envs stepped in lockstep (the teacher's batch)
    beta0: float = 1.0
    beta_decay: float = 0.5
    epochs: int = 10  #: passes over the aggregated data per iteration
    batch_size: int = 256
    learning_rate: float = 1e-3
    net_arch: Tuple[int, ...] = (256, 256)
    validation_episodes: int = 50
    history: int = 1  #: the student sees the last ``history`` observations (cc_rl.experiments.history); the teacher the newest
    recurrent: bool = False  #: an LSTM student (sb3-contrib's ``MlpLstmPolicy``), fitted on whole episodes
    lstm_hidden_size: int = 128  #: units of the recurrent student's LSTM
    sequences: int = 16  #: episodes per gradient step of the recurrent student (``batch_size`` is the MLP's)
    #: weight in the fit of labels whose estimated clearance (the observation's) is below ``near_clearance_m``
    near_weight: float = 1.0
    near_clearance_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("iterations", "episodes", "n_envs", "epochs", "batch_size", "history", "lstm_hidden_size", "sequences"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 100:
            raise ValueError(f"seed must be an int in [0, 100) (training seeds seed * 10_000 + j), got {self.seed!r}")
        if not (0.0 <= self.beta0 <= 1.0 and 0.0 <= self.beta_decay <= 1.0):
            raise ValueError(f"beta0 and beta_decay must lie in [0, 1], got {self.beta0}, {self.beta_decay}")
        for name in ("near_weight", "near_clearance_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be a finite number > 0, got {self.learning_rate!r}")
        if not self.net_arch or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in self.net_arch):
            raise ValueError(f"net_arch must be layer widths >= 1, got {self.net_arch!r}")
        if not isinstance(self.recurrent, bool):
            raise ValueError(f"recurrent must be a bool, got {self.recurrent!r}")
        if isinstance(self.validation_episodes, bool) or not isinstance(self.validation_episodes, int) or self.validation_episodes < 0:
            raise ValueError(f"validation_episodes must be an int >= 0, got {self.validation_episodes!r}")

    def beta(self, iteration: int) -> float:
        """The probability that the teacher's action is executed in ``iteration``."""
        return float(self.beta0 * self.beta_decay**iteration)

    def train_seeds(self, iteration: int) -> List[int]:
        """Reset seeds of ``iteration``'s episodes (in the training range, none shared between iterations)."""
        base = self.seed * 10_000 + iteration * self.episodes
        if base + self.episodes > (self.seed + 1) * 10_000:
            raise ValueError(f"iterations x episodes must stay below 10,000 per seed, got {self.iterations} x {self.episodes}")
        return list(range(base, base + self.episodes))


# --------------------------------------------------------------------------------------------------
# The three steps: label the student's rollouts, refit, validate


def make_teacher(name: str, envs: Sequence[Any]) -> Any:
    """The teacher ``name`` for the rollout envs (one row per env); ValueError naming what is wrong.
    Envs with an observation history give the teacher only their newest observation."""
    from cc_rl.experiments.history import ObservationHistory
    from cc_rl.policies import make_policy

    if isinstance(envs[0], ObservationHistory):
        inner = [e.env for e in envs]
        return NewestObservation(make_policy(name, env=inner[0], envs=inner), envs[0].obs_dim)
    return make_policy(name, env=envs[0], envs=list(envs))


class NewestObservation:
    """A policy fed the newest ``obs_dim`` entries of stacked observations (cc_rl.experiments.history)."""

    def __init__(self, policy: Any, obs_dim: int) -> None:
        self.policy, self.obs_dim = policy, obs_dim
        self.privileged = bool(getattr(policy, "privileged", False))

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> Any:
        o = np.asarray(observation)[..., -self.obs_dim :]
        kw = {"episode_start": episode_start} if episode_start is not None else {}
        return self.policy.predict(o, deterministic=deterministic, **kw)


def collect(
    envs: Sequence[Any], student: Any, teacher: Any, seeds: Sequence[int], beta: float, rng: np.random.Generator
) -> Tuple[np.ndarray, np.ndarray, np.ndarray, Dict[str, float]]:
    """Roll out the mixture of ``teacher`` (probability ``beta``) and ``student`` from each reset seed;
    returns the visited observations (n, obs_dim) float32, the teacher's labels there (n, 3) float32,
    the index into ``seeds`` of each label's episode (n,) int64 (each episode's labels in time order),
    and counts (labels, teacher steps, the teacher's seconds of CPU). A recurrent student (SB3's
    ``predict`` returning a state) carries its state through the episode on the states it visits."""
    from cc_rl.rollout import takes_episode_start

    t_kw = takes_episode_start(teacher)
    s_kw = takes_episode_start(student)
    s_state_kw = s_kw and "state" in inspect.signature(student.predict).parameters
    obs_out: List[np.ndarray] = []
    lab_out: List[np.ndarray] = []
    ep_out: List[int] = []
    teacher_cpu, teacher_steps = 0.0, 0
    nb = len(envs)
    for start in range(0, len(seeds), nb):
        chunk = list(seeds[start : start + nb])
        m = len(chunk)
        obs = np.stack([np.asarray(envs[i].reset(seed=int(chunk[i]))[0]) for i in range(m)])
        done = np.zeros(m, dtype=bool)
        starts = np.ones(m, dtype=bool)
        s_state: Any = None
        while not done.all():
            c0 = time.process_time()
            labels, _ = teacher.predict(obs, deterministic=True, **({"episode_start": starts} if t_kw else {}))
            teacher_cpu += time.process_time() - c0
            kw = {"episode_start": starts, **({"state": s_state} if s_state_kw else {})} if s_kw else {}
            acts, s_state = student.predict(obs, deterministic=True, **kw)
            labels, acts = np.asarray(labels, dtype=np.float32).reshape(m, -1), np.asarray(acts, dtype=np.float32).reshape(m, -1)
            use_teacher = rng.random(m) < beta
            starts = np.zeros(m, dtype=bool)
            for i in np.flatnonzero(~done).tolist():
                obs_out.append(obs[i].astype(np.float32))
                lab_out.append(labels[i])
                ep_out.append(start + i)
                teacher_steps += int(use_teacher[i])
                o, _, term, trunc, _ = envs[i].step(labels[i] if use_teacher[i] else acts[i])
                obs[i] = o
                if term or trunc:
                    done[i] = True
    n = len(obs_out)
    stats = {"labels": float(n), "teacher_steps": float(teacher_steps), "teacher_cpu_s": teacher_cpu}
    return (
        np.array(obs_out, dtype=np.float32).reshape(n, -1),
        np.array(lab_out, dtype=np.float32).reshape(n, -1),
        np.array(ep_out, dtype=np.int64),
        stats,
    )


def student_mean(policy: Any, obs: Any) -> Any:
    """The mean action (torch, before SB3's clip) of an ActorCriticPolicy on an observation tensor."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def near_labels(obs: np.ndarray, cfg: DAggerConfig, obs_dim: int, max_obstacles: int) -> np.ndarray:
    """Which labels are near a sphere (n,) bool: the estimated clearance of the newest observation (of
    ``obs_dim`` entries, the last of a history) below ``cfg.near_clearance_m``."""
    from cc_rl.envs.layout import estimated_clearance_m

    return estimated_clearance_m(np.asarray(obs)[:, -obs_dim:], max_obstacles) < cfg.near_clearance_m


def label_weights(obs: np.ndarray, cfg: DAggerConfig, obs_dim: int, max_obstacles: int) -> np.ndarray:
    """Each label's weight in the fit (n,) float32: ``cfg.near_weight`` for the :func:`near_labels`, else 1."""
    near = near_labels(obs, cfg, obs_dim, max_obstacles)
    return np.where(near, np.float32(cfg.near_weight), np.float32(1.0)).astype(np.float32)


def fit(
    policy: Any,
    obs: np.ndarray,
    labels: np.ndarray,
    epochs: int,
    batch_size: int,
    lr: float,
    rng: np.random.Generator,
    weights: Optional[np.ndarray] = None,
    on_epoch: Optional[Any] = None,
) -> float:
    """Minimise the mean-squared error between the student's mean action and the labels, each label's
    squared error times its weight (``weights`` (n,), default 1; Adam, a fresh optimiser per call);
    returns the last epoch's weighted mean loss. ``on_epoch(epoch)`` (1-based) is called after each
    epoch, the policy in evaluation mode."""
    import torch as th

    opt = th.optim.Adam(policy.parameters(), lr=lr)
    x, y = th.as_tensor(obs), th.as_tensor(labels)
    w = th.as_tensor(np.ones(len(x), dtype=np.float32) if weights is None else np.asarray(weights, dtype=np.float32))
    n = len(x)
    last = float("nan")
    policy.set_training_mode(True)
    for epoch in range(epochs):
        perm = th.as_tensor(rng.permutation(n))
        total, total_w = 0.0, 0.0
        for b in range(0, n, batch_size):
            idx = perm[b : b + batch_size]
            wb = w[idx]
            if weights is None:  # (the unweighted loss exactly as before weights existed: runs stay reproducible)
                loss = th.nn.functional.mse_loss(student_mean(policy, x[idx]), y[idx])
            else:
                loss = (((student_mean(policy, x[idx]) - y[idx]) ** 2).mean(dim=1) * wb).sum() / wb.sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * float(wb.sum())
            total_w += float(wb.sum())
        last = total / total_w
        if on_epoch is not None:
            policy.set_training_mode(False)
            on_epoch(epoch + 1)
            policy.set_training_mode(True)
    policy.set_training_mode(False)
    return last


def recurrent_student_means(policy: Any, obs: Any) -> Any:
    """The mean actions (torch, before SB3's clip) of a recurrent SB3 policy (sb3-contrib's
    ``RecurrentActorCriticPolicy``) along whole episodes: ``obs`` (T, B, obs_dim) -> (T, B, 3), the LSTM
    starting from zeros at ``t = 0`` as SB3's ``predict`` does at an episode start."""
    from stable_baselines3.common.policies import BaseModel

    T, B = obs.shape[:2]
    features = BaseModel.extract_features(policy, obs.reshape(T * B, -1), policy.pi_features_extractor)
    latent, _ = policy.lstm_actor(features.reshape(T, B, -1))
    return policy.action_net(policy.mlp_extractor.forward_actor(latent.reshape(T * B, -1))).reshape(T, B, -1)


def episode_rows(episode: np.ndarray) -> List[np.ndarray]:
    """The rows of each episode of a data set, in the data set's order (labels of the envs stepped in
    lockstep interleave; within an episode they are in time order): one index array per episode id."""
    order = np.argsort(episode, kind="stable")
    cut = np.flatnonzero(np.diff(episode[order])) + 1
    return [r for r in np.split(order, cut) if len(r)]


def fit_sequences(
    policy: Any,
    obs: np.ndarray,
    labels: np.ndarray,
    episode: np.ndarray,
    epochs: int,
    sequences: int,
    lr: float,
    rng: np.random.Generator,
    weights: Optional[np.ndarray] = None,
) -> float:
    """:func:`fit` for a recurrent student: the (weighted) mean-squared error of its mean action along
    whole episodes (backpropagation through the episode; ``sequences`` episodes, zero-padded, per step
    of Adam, the padding masked out); returns the last epoch's weighted mean loss per label."""
    import torch as th

    opt = th.optim.Adam(policy.parameters(), lr=lr)
    if len(episode) and episode.min() < 0:
        raise ValueError("a recurrent student needs the episode of every label (a data set from before the episode ids)")
    eps = episode_rows(episode)
    x, y = th.as_tensor(obs), th.as_tensor(labels)
    w = th.as_tensor(np.ones(len(x), dtype=np.float32) if weights is None else np.asarray(weights, dtype=np.float32))
    last = float("nan")
    policy.set_training_mode(True)
    for _ in range(epochs):
        total, count = 0.0, 0.0
        order = rng.permutation(len(eps))
        for b in range(0, len(eps), sequences):
            batch = [eps[j] for j in order[b : b + sequences]]
            T = max(len(r) for r in batch)
            xb = th.zeros((T, len(batch), x.shape[1]))
            yb = th.zeros((T, len(batch), y.shape[1]))
            mask = th.zeros((T, len(batch)))  # the label's weight; 0 on the padding
            for j, rows in enumerate(batch):
                n, idx = len(rows), th.as_tensor(rows)
                xb[:n, j], yb[:n, j], mask[:n, j] = x[idx], y[idx], w[idx]
            n_lab = float(mask.sum())
            loss = (((recurrent_student_means(policy, xb) - yb) ** 2).mean(dim=2) * mask).sum() / n_lab
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * n_lab
            count += n_lab
        last = total / max(count, 1e-12)
    policy.set_training_mode(False)
    return last


def fresh_label_errors(student: Any, obs: np.ndarray, labels: np.ndarray, episode: np.ndarray, near: np.ndarray) -> Dict[str, float]:
    """The student's mean-squared error on an iteration's new labels before it is refitted on them:
    states of episodes it has not been fitted on, the generalisation error on its own visits.
    ``fresh_loss`` over all, ``fresh_loss_near`` where ``near`` (the estimated clearance below the
    near threshold; NaN where there is none) and ``near_fraction``. A recurrent student steps through
    each episode with its state carried."""
    pred = np.zeros_like(labels)
    if hasattr(getattr(student, "policy", None), "lstm_actor"):
        for rows in episode_rows(episode):
            state = None
            for j, r in enumerate(rows.tolist()):
                a, state = student.predict(obs[r : r + 1], state=state, episode_start=np.array([j == 0]), deterministic=True)
                pred[r] = a[0]
    else:
        pred = np.asarray(student.predict(obs, deterministic=True)[0], dtype=np.float32).reshape(labels.shape)
    err = ((pred - labels) ** 2).mean(axis=1)
    return {
        "fresh_loss": float(err.mean()) if len(err) else float("nan"),
        "fresh_loss_near": float(err[near].mean()) if near.any() else float("nan"),
        "near_fraction": float(near.mean()) if len(near) else float("nan"),
    }


def validate(envs: Sequence[Any], student: Any, seeds: Sequence[int]) -> Dict[str, float]:
    """The student on the validation seeds: success and collision rates, mean return."""
    from cc_rl.rollout import run_episodes

    recs = run_episodes(envs, student, seeds, deterministic=True)
    return {
        "success_rate": float(np.mean([r["success"] for r in recs])),
        "collision_rate": float(np.mean([r["collided"] for r in recs])),
        "mean_return": float(np.mean([r["return"] for r in recs])),
        "episodes": float(len(recs)),
    }


def score(summary: Dict[str, float]) -> Tuple[float, float]:
    """What the best iteration maximises (train.py's rule): success - collision, then return."""
    return (summary["success_rate"] - summary["collision_rate"], summary["mean_return"])


# --------------------------------------------------------------------------------------------------
# A run: folder, resume, CLI


def run_dir_for(log_folder: str | Path, cfg: DAggerConfig) -> Path:
    tag = (f"_history{cfg.history}" if cfg.history > 1 else "") + ("_lstm" if cfg.recurrent else "")
    return Path(log_folder) / "dagger" / f"{cfg.scenario}_direct{tag}_seed{cfg.seed}"


def _savez(path: str, obs: np.ndarray, labels: np.ndarray, episode: np.ndarray) -> None:
    with open(path, "wb") as f:  # (a file object: np.savez would append .npz to the temporary name)
        np.savez(f, obs=obs, labels=labels, episode=episode)


def _config_json(cfg: DAggerConfig, argv: Sequence[str], obs_shape: Sequence[int]) -> Dict[str, Any]:
    """train.py's config.json schema (what evaluate.py and the sweep read), with the DAgger settings."""
    return {
        "algo": "dagger-lstm" if cfg.recurrent else "dagger",
        "scenario": cfg.scenario,
        "residual": False,
        "env_id": ENV_ID,
        "env_kwargs": {},
        "observation_shape": list(obs_shape),
        "history": cfg.history,
        "seed": cfg.seed,
        "dagger": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "command": "python -m cc_rl.experiments.dagger " + " ".join(argv),
    }


def train(cfg: DAggerConfig, run_dir: Path, resume: bool = False, argv: Sequence[str] = (), log: Any = print) -> Dict[str, Any]:
    """Run (or, with ``resume``, continue) DAgger into ``run_dir``, holding its lock; returns the final state."""
    state_path = run_dir / "state.json"
    if resume:
        if not state_path.is_file():
            raise UserError(f"--resume: no DAgger run in {run_dir} (no state.json)")
        saved = json.loads((run_dir / "config.json").read_text())["dagger"]
        # (what runs from before these options had)
        old = {"history": 1, "recurrent": False, "lstm_hidden_size": 128, "sequences": 16, "near_weight": 1.0, "near_clearance_m": 0.01}
        fixed = ("teacher", "scenario", "seed", "episodes", "n_envs", "beta0", "beta_decay", "net_arch", "history", "recurrent")
        for k in (*fixed, "lstm_hidden_size", "sequences", "near_weight", "near_clearance_m"):
            was = saved.get(k, old.get(k))
            if was != (list(getattr(cfg, k)) if k == "net_arch" else getattr(cfg, k)):
                raise UserError(
                    f"--resume: {k} was {was!r} in {run_dir}, now {getattr(cfg, k)!r}; only --iterations and the fit's "
                    "--epochs, --batch-size and --learning-rate may change (each iteration records its own)"
                )
    elif run_dir.exists() and any(p.name != ".lock" for p in run_dir.iterdir()):
        raise UserError(f"{run_dir} already holds a run: pass --resume to continue it, or another -f / --seed")
    from cc_rl.experiments.checkpoints import RunLock

    new_dirs = [p for p in [run_dir, *run_dir.parents] if not p.exists()]  # deepest first
    try:  # one process per run folder (a sweep never moves a live run aside; two resumes do not mix)
        lock = RunLock(run_dir)
    except RuntimeError as e:
        raise UserError(str(e)) from None
    try:
        return _train_locked(cfg, run_dir, resume, argv, log, state_path)
    finally:
        lock.release()
        for d in new_dirs:  # a start that failed before writing anything leaves no folder behind
            with contextlib.suppress(OSError):
                d.rmdir()


def _train_locked(cfg: DAggerConfig, run_dir: Path, resume: bool, argv: Sequence[str], log: Any, state_path: Path) -> Dict[str, Any]:
    import gymnasium as gym
    import torch as th
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    import cc_rl  # noqa: F401  (registers the env ids)
    from cc_rl.experiments.history import ObservationHistory
    from cc_rl.experiments.sb3 import save_atomic, write_json_atomic
    from cc_rl.rollout import observation_size
    from cc_rl.seeds import validation_seeds

    def make() -> Any:
        env = gym.make(ENV_ID, scenario=cfg.scenario)
        return ObservationHistory(env, cfg.history) if cfg.history > 1 else env

    try:
        envs = [make() for _ in range(cfg.n_envs)]
        teacher = make_teacher(cfg.teacher, envs)
    except ValueError as e:
        raise UserError(f"teacher {cfg.teacher!r}: {e}") from None
    val_envs = [make() for _ in range(min(cfg.n_envs, max(1, cfg.validation_episodes)))]
    th.manual_seed(cfg.seed)  # (the run folder exists: train() made it with its lock)
    if resume:
        state = json.loads(state_path.read_text())
        student = (RecurrentPPO if cfg.recurrent else PPO).load(str(run_dir / "student.zip"), env=envs[0], device="cpu")
        data = np.load(run_dir / "dataset.npz")
        obs_all, lab_all = data["obs"], data["labels"]
        # (data sets from before the episode ids: the MLP's fit does not need them)
        ep_all = data["episode"] if "episode" in data.files else np.full(len(obs_all), -1, dtype=np.int64)
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng_state"]
        meta_now = json.loads((run_dir / "config.json").read_text())
        meta_now.setdefault("resumed", []).append("python -m cc_rl.experiments.dagger " + " ".join(argv))  # (the epochs etc. may change)
        write_json_atomic(run_dir / "config.json", meta_now)
        log(f"dagger: resuming {run_dir} after iteration {state['iterations_done']} ({len(obs_all)} labels)")
    else:
        kw: Dict[str, Any] = dict(net_arch=dict(pi=list(cfg.net_arch), vf=list(cfg.net_arch)), log_std_init=-1.0)
        if cfg.recurrent:
            kw["lstm_hidden_size"] = cfg.lstm_hidden_size
            student = RecurrentPPO("MlpLstmPolicy", envs[0], policy_kwargs=kw, seed=cfg.seed, device="cpu", verbose=0)
        else:
            student = PPO("MlpPolicy", envs[0], policy_kwargs=kw, seed=cfg.seed, device="cpu", verbose=0)
        obs_all = np.zeros((0, int(np.prod(envs[0].observation_space.shape or ()))), dtype=np.float32)
        lab_all = np.zeros((0, 3), dtype=np.float32)
        ep_all = np.zeros(0, dtype=np.int64)
        rng = np.random.default_rng(cfg.seed)
        state = {"iterations_done": 0, "history": [], "best": None}
        write_json_atomic(run_dir / "config.json", _config_json(cfg, argv, tuple(envs[0].observation_space.shape or ())))
    vseeds = validation_seeds(cfg.seed, cfg.validation_episodes)
    n_obstacles = int(envs[0].unwrapped.sim.max_obstacles)
    dim = observation_size(n_obstacles, False)
    for it in range(state["iterations_done"], cfg.iterations):
        c0, w0 = time.process_time(), time.time()
        seeds = cfg.train_seeds(it)
        obs, lab, ep, stats = collect(envs, student, teacher, seeds, cfg.beta(it), rng)
        ep = np.asarray(seeds, dtype=np.int64)[ep]  # an episode's id: its reset seed, unique in the run
        obs_all, lab_all, ep_all = np.concatenate([obs_all, obs]), np.concatenate([lab_all, lab]), np.concatenate([ep_all, ep])
        fresh = fresh_label_errors(student, obs, lab, ep, near_labels(obs, cfg, dim, n_obstacles))
        wts = label_weights(obs_all, cfg, dim, n_obstacles) if cfg.near_weight != 1.0 else None
        if cfg.recurrent:
            loss = fit_sequences(student.policy, obs_all, lab_all, ep_all, cfg.epochs, cfg.sequences, cfg.learning_rate, rng, wts)
        else:
            loss = fit(student.policy, obs_all, lab_all, cfg.epochs, cfg.batch_size, cfg.learning_rate, rng, wts)
        summary = validate(val_envs, student, vseeds) if vseeds else {}
        rec = {
            "iteration": it,
            "beta": cfg.beta(it),
            "labels": int(len(obs_all)),
            "new_labels": int(stats["labels"]),
            "teacher_labels_per_cpu_s": stats["labels"] / max(stats["teacher_cpu_s"], 1e-9),
            "loss": loss,
            **fresh,
            "epochs": cfg.epochs,
            "batch_size": cfg.batch_size,
            "learning_rate": cfg.learning_rate,
            "cpu_s": time.process_time() - c0,
            "wall_s": time.time() - w0,
            **summary,
        }
        state["history"].append(rec)
        state["iterations_done"] = it + 1
        # the data first, then the student, then the state that points at both: a kill leaves a resumable run
        write_atomic(run_dir / "dataset.npz", functools.partial(_savez, obs=obs_all, labels=lab_all, episode=ep_all))
        save_atomic(student, run_dir / "student.zip")
        if summary and (state["best"] is None or score(summary) > tuple(state["best"]["score"])):
            save_atomic(student, run_dir / "best_model.zip")
            state["best"] = {"iteration": it, "score": list(score(summary))}
        state["rng_state"] = rng.bit_generator.state
        write_json_atomic(run_dir / "evaluations.json", state["history"])
        write_json_atomic(state_path, state)
        log(
            f"dagger: iteration {it + 1}/{cfg.iterations} beta={rec['beta']:.3f} labels={rec['labels']} loss={loss:.4f}"
            + (f" validation success={summary['success_rate']:.2f} collision={summary['collision_rate']:.2f}" if summary else "")
            + f" ({rec['cpu_s']:.0f} s CPU, {rec['teacher_labels_per_cpu_s']:.0f} teacher labels/s)"
        )
    save_atomic(student, run_dir / "final_model.zip")
    for env in envs + val_envs:
        env.close()
    return state


def build_parser() -> argparse.ArgumentParser:
    d = DAggerConfig()
    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.experiments.dagger",
        description="Distil a teacher policy into an observation-only student with DAgger.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--teacher", default=d.teacher, help="a cc_rl.policies name (mpc-oracle, mpc, tuned, mpc:KEY=VALUE...)")
    ap.add_argument("--scenario", default=d.scenario)
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--iterations", type=int, default=d.iterations)
    ap.add_argument("--episodes", type=int, default=d.episodes, help="training episodes per iteration")
    ap.add_argument("--n-envs", type=int, default=d.n_envs)
    ap.add_argument("--beta0", type=float, default=d.beta0)
    ap.add_argument("--beta-decay", type=float, default=d.beta_decay)
    ap.add_argument("--epochs", type=int, default=d.epochs)
    ap.add_argument("--batch-size", type=int, default=d.batch_size)
    ap.add_argument("--learning-rate", type=float, default=d.learning_rate)
    ap.add_argument("--net-arch", type=int, nargs="+", default=list(d.net_arch))
    ap.add_argument("--validation-episodes", type=int, default=d.validation_episodes)
    ap.add_argument("--history", type=int, default=d.history, help="observations the student sees (the newest last; 1: the current one)")
    ap.add_argument("--near-weight", type=float, default=d.near_weight, help="weight of labels near a sphere (below --near-clearance-m)")
    ap.add_argument("--near-clearance-m", type=float, default=d.near_clearance_m, help="estimated clearance (m) of a near label")
    ap.add_argument("--recurrent", action="store_true", help="an LSTM student (sb3-contrib's MlpLstmPolicy), fitted on whole episodes")
    ap.add_argument("--lstm-hidden-size", type=int, default=d.lstm_hidden_size)
    ap.add_argument("--sequences", type=int, default=d.sequences, help="episodes per gradient step of the recurrent student")
    ap.add_argument("-f", "--log-folder", default="logs")
    ap.add_argument("--resume", action="store_true")
    return ap


#: DAggerConfig fields a sweep's ``dagger:`` mapping may set (the run keys give scenario and seed).
SWEEP_OPTIONS = tuple(f.name for f in dataclasses.fields(DAggerConfig) if f.name not in ("scenario", "seed"))


def sweep_argv(options: Dict[str, Any], scenario: str, seed: int, log_folder: str | Path) -> List[str]:
    """The ``python -m cc_rl.experiments.dagger`` arguments of a sweep run: its ``dagger:`` mapping (DAggerConfig
    field names) as flags; UserError naming an unknown option."""
    if not isinstance(options, dict):
        raise UserError(f"dagger must be a mapping of {list(SWEEP_OPTIONS)}, got {options!r}")
    argv = ["--scenario", str(scenario), "--seed", str(seed), "-f", str(log_folder)]
    for k, v in options.items():
        if k not in SWEEP_OPTIONS:
            raise UserError(f"dagger: unknown option {k!r}; valid: {list(SWEEP_OPTIONS)}")
        flag = "--" + k.replace("_", "-")
        if k == "recurrent":
            if not isinstance(v, bool):
                raise UserError(f"dagger: recurrent must be true or false, got {v!r}")
            argv += [flag] if v else []
        elif k == "net_arch":
            argv += [flag, *map(str, v if isinstance(v, (list, tuple)) else [v])]
        else:
            argv += [flag, str(v)]
    return argv


def checked_config(argv: Sequence[str]) -> DAggerConfig:
    """The run of ``python -m cc_rl.experiments.dagger argv`` (the sweep's check before any run starts); UserError
    naming what it would refuse."""
    from cc_rl.cli import parse_args_or_error

    return _config(
        parse_args_or_error(build_parser(), argv, f"python -m cc_rl.experiments.dagger refuses the arguments {list(argv)}", "see --help")
    )


def run_state(run_dir: Path, iterations: int) -> str:
    """A DAgger run's state for the sweep (as :meth:`cc_rl.experiments.sweep.spec.Run.state`): ``finished`` (a final
    model after ``iterations`` or more), ``extend`` (a final model after fewer: ``--resume`` continues it),
    ``interrupted`` (a ``state.json`` to resume from), ``abandoned`` (a folder without one) or ``new``."""
    if (run_dir / "state.json").is_file():
        done = iterations_done(run_dir)
        if done is None:
            return "abandoned"
        if (run_dir / "final_model.zip").is_file():
            return "finished" if done >= iterations else "extend"
        return "interrupted"
    return "abandoned" if run_dir.exists() else "new"


def iterations_done(run_dir: Path) -> Optional[int]:
    """The iterations a DAgger run has finished (its ``state.json``), or None when it has no readable one."""
    try:
        return int(json.loads((run_dir / "state.json").read_text())["iterations_done"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _config(args: argparse.Namespace) -> DAggerConfig:
    """The checked run of parsed arguments; UserError naming what is wrong."""
    try:
        cfg = DAggerConfig(
            teacher=args.teacher,
            scenario=args.scenario,
            seed=args.seed,
            iterations=args.iterations,
            episodes=args.episodes,
            n_envs=args.n_envs,
            beta0=args.beta0,
            beta_decay=args.beta_decay,
            epochs=args.epochs,
            batch_size=args.batch_size,
            learning_rate=args.learning_rate,
            net_arch=tuple(args.net_arch),
            validation_episodes=args.validation_episodes,
            history=args.history,
            recurrent=args.recurrent,
            lstm_hidden_size=args.lstm_hidden_size,
            sequences=args.sequences,
            near_weight=args.near_weight,
            near_clearance_m=args.near_clearance_m,
        )
        cfg.train_seeds(cfg.iterations - 1)
    except ValueError as e:
        raise UserError(str(e)) from None
    from cc_rl.policies import BASELINES, is_baseline
    from cc_rl.scenarios import SCENARIOS

    try:
        known = is_baseline(cfg.teacher)
    except ValueError as e:
        raise UserError(f"--teacher: {e}") from None
    if not known:
        raise UserError(f"--teacher: unknown policy {cfg.teacher!r}; valid: {list(BASELINES)}, mpc:KEY=VALUE... or tuned+cbf:KEY=VALUE...")
    if cfg.scenario not in SCENARIOS:
        raise UserError(f"--scenario: unknown scenario {cfg.scenario!r}; valid: {list(SCENARIOS)}")
    return cfg


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    import torch as th

    th.set_num_threads(1)
    cfg = _config(args)
    run_dir = run_dir_for(args.log_folder, cfg)
    # flushed: a run's log is mostly a file (nohup, a sweep's train log), where print would hold it until the end
    train(cfg, run_dir, resume=args.resume, argv=argv, log=functools.partial(print, flush=True))
    print(f"dagger: done: {run_dir}/best_model.zip, final_model.zip", file=sys.stderr)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
