"""Stable-Baselines3 glue for cc_rl: the benchmark's evaluation callback, residual-learning helpers.

* :class:`BenchmarkEvalCallback` — every ``eval_freq`` environment steps, runs ``n_eval_episodes``
  held-out VALIDATION episodes (reset seeds from :func:`cc_rl.seeds.validation_seeds`, disjoint
  from training and test seeds) and logs the benchmark's metrics to the SB3 logger / tensorboard:
  ``eval/success_rate``, ``eval/collision_rate``, ``eval/mean_min_clearance_m``, ``eval/mean_reward``,
  ``eval/mean_cost``, ``eval/mean_ep_length``. Saves ``best_model.zip`` on the best
  (success rate - collision rate, then mean return), its validation summary in ``best_model_score.json``
  (a resume keeps both), and appends to ``evaluations.json``.
* :class:`WarmupSAC`, :class:`WarmupTD3` — SAC / TD3 whose warm-up (``learning_starts``) steps use the
  policy's own exploratory actions instead of uniform random ones when ``policy_warmup=True``.
  On the residual env uniform actions in [-1, 1] would swamp the planner for the whole warm-up; with a
  zero-initialised actor (:func:`zero_init_actor`) the policy's own actions are "planner + small
  noise", so the replay buffer starts with sensible data. Saved models load with plain ``SAC.load`` /
  ``TD3.load``.
* :func:`zero_init_actor` — zero the actor's output layer (mean action 0 = pure planner on the residual
  env) and optionally set the initial log-std (SAC) so that exploration noise starts small.
* :func:`save_atomic` — ``model.save`` (and replay buffer) through a temporary file + ``os.replace``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import torch as th
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback

from cc_rl.cli import write_atomic, write_text_atomic
from cc_rl.metrics import records_summary
from cc_rl.rollout import run_episodes


class _PolicyWarmup:
    """Mixin: during warm-up, act with the policy (+ action noise) instead of uniform samples."""

    policy_warmup: bool = False

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> Any:
        return super()._sample_action(0 if self.policy_warmup else learning_starts, action_noise, n_envs)  # type: ignore[misc]


class WarmupSAC(_PolicyWarmup, SAC):
    """SAC with ``policy_warmup`` (see module docstring)."""

    def __init__(self, *args: Any, policy_warmup: bool = False, **kwargs: Any) -> None:
        self.policy_warmup = bool(policy_warmup)
        super().__init__(*args, **kwargs)


class WarmupTD3(_PolicyWarmup, TD3):
    """TD3 with ``policy_warmup`` (see module docstring)."""

    def __init__(self, *args: Any, policy_warmup: bool = False, **kwargs: Any) -> None:
        self.policy_warmup = bool(policy_warmup)
        super().__init__(*args, **kwargs)


#: Off-policy algorithms (replay buffer, random warm-up).
OFF_POLICY = ("sac", "td3")


def algo_classes() -> Dict[str, Any]:
    """``--algo`` name -> SB3 class: ``sac``/``td3`` (with ``policy_warmup``), ``ppo``, ``ppo-lag``
    (:class:`cc_rl.experiments.lagrangian.PPOLagrangian`), ``ppo-pid`` (:class:`cc_rl.experiments.lagrangian.PPOPIDLagrangian`),
    ``ppo-lstm`` (sb3-contrib's ``RecurrentPPO``), ``dagger``
    (:mod:`cc_rl.experiments.dagger`'s students are PPO models; ``dagger-lstm``, its recurrent students, RecurrentPPO).
    Models saved by any of them load with the same class."""
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    from cc_rl.experiments.lagrangian import PPOLagrangian, PPOPIDLagrangian

    return {
        "sac": WarmupSAC,
        "td3": WarmupTD3,
        "ppo": PPO,
        "ppo-lag": PPOLagrangian,
        "ppo-pid": PPOPIDLagrangian,
        "ppo-lstm": RecurrentPPO,
        "dagger": PPO,
        "dagger-lstm": RecurrentPPO,
    }


def copy_actor(model: Any, zip_path: str) -> None:
    """Start PPO ``model``'s actor as the actor of the PPO model saved at ``zip_path`` (e.g. a
    :mod:`cc_rl.experiments.dagger` student): its policy network and action layer are copied, the value network
    and the exploration noise (``log_std``, or gSDE's) stay ``model``'s own. ValueError naming what does
    not fit (file, observation or action shape, a layer's shape)."""
    from pathlib import Path

    from stable_baselines3 import PPO

    if not Path(zip_path).is_file():
        raise ValueError("no such file")
    try:
        src = PPO.load(zip_path, device="cpu")
    except Exception as e:  # noqa: BLE001 - one line for the user
        raise ValueError(f"cannot load it as a PPO model: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    if hasattr(src.policy, "lstm_actor"):  # its policy_net reads the LSTM's outputs, not observations
        raise ValueError("it is a recurrent (LSTM) policy, e.g. a dagger --recurrent student; init_policy copies a feed-forward actor")
    for what, a, b in (
        ("observation", src.observation_space.shape, model.observation_space.shape),
        ("action", src.action_space.shape, model.action_space.shape),
    ):
        if a != b:
            raise ValueError(f"its {what} shape is {a}, this env's is {b}")
    for name in ("mlp_extractor.policy_net", "action_net"):
        s_mod, d_mod = src.policy.get_submodule(name), model.policy.get_submodule(name)
        s_sd, d_sd = s_mod.state_dict(), d_mod.state_dict()
        shapes_s = {k: tuple(v.shape) for k, v in s_sd.items()}
        shapes_d = {k: tuple(v.shape) for k, v in d_sd.items()}
        if shapes_s != shapes_d:
            raise ValueError(f"its {name} has layers {shapes_s}, this model's {shapes_d} (use the same net_arch)")
        d_mod.load_state_dict(s_sd)


def zero_init_actor(model: Any, log_std: Optional[float] = None) -> None:
    """Zero the output layer of the actor of a SAC/TD3/PPO ``model`` (mean action 0).

    SAC: ``actor.mu`` (and, if ``log_std`` is given, ``actor.log_std`` weight 0 / bias ``log_std``);
    TD3: the last Linear of ``actor.mu`` and of ``actor_target.mu``; PPO: ``action_net`` (its initial
    log-std is the ``log_std_init`` policy kwarg).
    """
    pol = model.policy
    with th.no_grad():
        if hasattr(pol, "action_net"):  # PPO / A2C
            pol.action_net.weight.zero_()
            pol.action_net.bias.zero_()
            return
        actor = pol.actor
        if isinstance(actor.mu, th.nn.Linear):  # SAC
            actor.mu.weight.zero_()
            actor.mu.bias.zero_()
            if log_std is not None and isinstance(getattr(actor, "log_std", None), th.nn.Linear):
                actor.log_std.weight.zero_()
                actor.log_std.bias.fill_(float(log_std))
            return
        for a in (actor, getattr(pol, "actor_target", None)):  # TD3: mu is Sequential(..., Linear, Tanh)
            if a is None:
                continue
            last = [m for m in a.mu if isinstance(m, th.nn.Linear)][-1]
            last.weight.zero_()
            last.bias.zero_()


def save_atomic(model: Any, path: str | Path, replay_buffer_path: str | Path | None = None) -> None:
    """Save ``model`` to ``path`` (.zip) and optionally its replay buffer, each via tmp + os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, model.save)
    if replay_buffer_path is not None and getattr(model, "replay_buffer", None) is not None:
        write_atomic(Path(replay_buffer_path), model.save_replay_buffer)


def write_json_atomic(path: str | Path, data: Any) -> None:
    """``json.dump`` to ``path`` via a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=2, default=float)
    write_text_atomic(path, text)


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _score(summary: Dict[str, float]) -> tuple:
    """Model selection: success rate - collision rate, then the mean return."""
    return (summary["success_rate"] - summary["collision_rate"], summary["mean_reward"])


class BenchmarkEvalCallback(BaseCallback):
    """Periodic evaluation on held-out validation seeds with the benchmark's metrics (see module doc).

    ``make_eval_envs()`` returns a list of single envs (stepped in lockstep); ``seeds`` are the reset
    seeds (the same every evaluation, so curves are comparable). ``eval_freq`` is in environment steps
    (summed over the training envs).
    """

    def __init__(
        self,
        make_eval_envs: Callable[[], List[Any]],
        seeds: Sequence[int],
        eval_freq: int,
        best_model_save_path: Optional[str] = None,
        log_path: Optional[str] = None,
        deterministic: bool = True,
        verbose: int = 1,
        on_validation: Optional[Callable[[int, Dict[str, float]], bool]] = None,
    ) -> None:
        super().__init__(verbose)
        if eval_freq <= 0:
            raise ValueError(f"eval_freq must be > 0, got {eval_freq}")
        self.make_eval_envs = make_eval_envs
        self.seeds = list(seeds)
        self.eval_freq = int(eval_freq)
        self.best_model_save_path = best_model_save_path
        self.log_path = log_path
        self.deterministic = deterministic
        self.on_validation = on_validation
        self.envs: Optional[List[Any]] = None
        self.last_eval_step = 0
        self.best_score: Optional[tuple] = None
        self.history: List[Dict[str, float]] = []

    def _init_callback(self) -> None:
        self.envs = self.make_eval_envs()
        # On resume, continue the schedule and keep the history and best score of the previous run.
        # (BaseCallback.num_timesteps is still 0 here: the model's own count is the resumed one.)
        done = int(self.model.num_timesteps)
        self.last_eval_step = done - (done % self.eval_freq)
        path = Path(self.log_path, "evaluations.json") if self.log_path else None
        if path is not None and path.is_file():
            try:
                hist = json.loads(path.read_text())
                if not isinstance(hist, list) or not all(isinstance(h, dict) and "timesteps" in h for h in hist):
                    raise ValueError("not a list of validations")
                self.history = [h for h in hist if h["timesteps"] <= done]
                if self.history:
                    self.best_score = max(_score(h) for h in self.history)
            except (ValueError, KeyError, TypeError) as e:
                # kept aside, never overwritten by the next validation's write
                n = 1 + sum(1 for _ in path.parent.glob("evaluations.json.damaged-*"))
                aside = path.with_name(f"evaluations.json.damaged-{n}")
                os.replace(path, aside)
                print(f"warning: {path} is damaged ({e}); moved to {aside.name}, the validation history starts again", file=sys.stderr)
                self.history = []
        if self.last_eval_step > 0 and not any(h["timesteps"] >= self.last_eval_step for h in self.history):
            # The checkpoint resumed from was written at a validation step whose validation never ended
            # (a kill during it): validate again at once instead of leaving a gap in the curve.
            self.last_eval_step -= self.eval_freq
        # best_model.zip may come from an evaluation after the checkpoint resumed from (a kill between
        # the two): its score, saved beside it, still bars a worse model from replacing it.
        meta = Path(self.best_model_save_path, "best_model_score.json") if self.best_model_save_path else None
        zp = Path(self.best_model_save_path, "best_model.zip") if self.best_model_save_path else None
        if meta is not None and meta.is_file() and zp is not None and zp.is_file():
            try:
                rec = json.loads(meta.read_text())
                if rec.get("best_model_sha256") == _sha256(zp):  # the score of this very file (not of an older one)
                    s = _score(rec)
                    self.best_score = s if self.best_score is None else max(self.best_score, s)
            except (ValueError, KeyError, TypeError):
                pass

    def evaluate(self) -> Dict[str, float]:
        """Run the validation episodes now and return the summary (also logged)."""
        assert self.envs is not None
        recs = run_episodes(self.envs, self.model, self.seeds, deterministic=self.deterministic)
        summ = records_summary(recs)
        summ.update(
            timesteps=int(self.num_timesteps),
            mean_reward=float(np.mean([r["return"] for r in recs])),
            mean_cost=float(np.mean([r["cost"] for r in recs])),
            mean_ep_length=float(np.mean([r["length"] for r in recs])),
        )
        return summ

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last_eval_step < self.eval_freq:
            return True
        self.last_eval_step = self.num_timesteps - (self.num_timesteps % self.eval_freq)
        s = self.evaluate()
        for k in ("success_rate", "collision_rate", "mean_min_clearance_m", "mean_reward", "mean_cost", "mean_ep_length"):
            self.logger.record(f"eval/{k}", s[k])
        self.history.append(s)
        score = _score(s)
        if self.best_score is None or score > self.best_score:
            self.best_score = score
            if self.best_model_save_path:
                zp = Path(self.best_model_save_path) / "best_model.zip"
                save_atomic(self.model, zp)
                write_json_atomic(Path(self.best_model_save_path) / "best_model_score.json", {**s, "best_model_sha256": _sha256(zp)})
                self.logger.record("eval/best_saved", 1.0)
        if self.log_path:
            write_json_atomic(Path(self.log_path) / "evaluations.json", self.history)
        if self.verbose:
            print(
                f"[eval] t={self.num_timesteps} success={s['success_rate']:.2f} collision={s['collision_rate']:.2f} "
                f"min_clearance={s['mean_min_clearance_m'] * 1000:.1f}mm return={s['mean_reward']:.1f}",
                flush=True,
            )
        self.logger.dump(self.num_timesteps)
        if self.on_validation is not None:  # e.g. a hyperparameter search's pruner; False stops training
            return bool(self.on_validation(int(self.num_timesteps), s))
        return True

    def _on_training_end(self) -> None:
        if self.envs:
            for e in self.envs:
                e.close()
            self.envs = None


def behaviour_clone(
    model: Any,
    make_env: Callable[[], Any],
    planner: str = "tuned",
    n_steps: int = 51_200,
    epochs: int = 10,
    learning_rate: float = 1e-3,
    batch_size: int = 256,
    seed: int = 0,
) -> Dict[str, float]:
    """Warm start: pre-train the actor of a PPO/SAC/TD3 ``model`` (DIRECT variant) to imitate a planner.

    ``make_env()`` gives a cc_rl VecEnv of the direct id (e.g. :func:`cc_rl.experiments.sb3_vec_env.make_sb3_vec_env`);
    the planner (:func:`cc_rl.policies.make_policy` name) drives it for ``n_steps`` env steps, then the
    actor's deterministic action is fitted to the planner's by mean squared error (Adam,
    ``learning_rate``, ``epochs`` passes in minibatches of ``batch_size``). PPO: the Gaussian mean;
    SAC/TD3: the tanh-squashed action. Returns the MSE on the data before and after.
    """
    from cc_rl.policies import make_policy

    if n_steps < 1 or epochs < 1 or batch_size < 1 or not learning_rate > 0:
        raise ValueError(
            f"behaviour cloning needs n_steps, epochs, batch_size >= 1 and learning_rate > 0, got {n_steps}, {epochs}, "
            f"{batch_size}, {learning_rate}"
        )
    venv = make_env()
    if getattr(getattr(venv, "sim", None), "residual", False):
        raise ValueError("behaviour cloning imitates a planner with the DIRECT env; the residual env's untrained agent already is its base")
    pol = make_policy(planner, venv.venv if hasattr(venv, "venv") else venv)
    obs = venv.reset()
    X, Y = [], []
    for _ in range(max(1, n_steps // venv.num_envs)):
        a, _ = pol.predict(obs)
        X.append(np.array(obs, dtype=np.float32))
        Y.append(np.asarray(a, dtype=np.float32))
        obs, _, _, _ = venv.step(a)
    venv.close()
    x = th.as_tensor(np.concatenate(X), device=model.device)
    y = th.as_tensor(np.concatenate(Y), device=model.device)
    p = model.policy
    if hasattr(p, "action_net"):  # PPO / A2C

        def act(o: th.Tensor) -> th.Tensor:
            return p.get_distribution(o).distribution.mean

        params = list(p.mlp_extractor.policy_net.parameters()) + list(p.action_net.parameters())
        if getattr(p, "features_extractor", None) is not None:
            params += list(p.pi_features_extractor.parameters())
    else:  # SAC / TD3: the actor's squashed deterministic action
        y = y.clamp(-0.999, 0.999)

        def act(o: th.Tensor) -> th.Tensor:
            return p.actor(o, deterministic=True) if "deterministic" in p.actor.forward.__code__.co_varnames else p.actor(o)

        params = list(p.actor.parameters())
    opt = th.optim.Adam(params, lr=learning_rate)
    gen = th.Generator().manual_seed(int(seed))

    def mse() -> float:
        with th.no_grad():
            return float(th.mean((act(x) - y) ** 2))

    before = mse()
    for _ in range(epochs):
        perm = th.randperm(len(x), generator=gen)
        for k in range(0, len(x), batch_size):
            idx = perm[k : k + batch_size]
            loss = th.mean((act(x[idx]) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    if hasattr(p, "actor_target"):  # TD3: the target actor starts from the cloned one
        p.actor_target.load_state_dict(p.actor.state_dict())
    return {"mse_before": before, "mse_after": mse(), "samples": int(len(x))}
