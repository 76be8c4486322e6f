"""Train SB3 agents (SAC, TD3, PPO, PPO-Lagrangian, recurrent PPO) on the cc_rl benchmark, rl-baselines3-zoo style.

    python train.py --algo sac --scenario paper-body --seed 0 -n 300000 --progress
    python train.py --algo sac --scenario paper-body --seed 0 --resume        # continue the same run

Each run writes ``<log-folder>/<algo>/<scenario>_<residual|direct>_seed<k>/``:

* ``config.json`` — resolved hyperparameters, env id/kwargs, seeds, command line(s), versions; it is
  the metadata ``evaluate.py`` uses to rebuild the env a model was trained on;
* ``final_model.zip`` (end of training), ``best_model.zip`` (best periodic validation:
  success rate - collision rate, then return), ``evaluations.json`` (the validation curve);
* ``checkpoints/rl_model_<steps>_steps.zip`` (+ ``rl_model_replay_buffer_<steps>_steps.pkl`` for
  SAC/TD3, ``rl_model_vecnormalize_<steps>_steps.pkl`` with ``normalize_reward``), every
  ``--save-freq`` steps and on Ctrl-C / SIGTERM, each file written atomically, the newest
  ``--keep-checkpoints`` kept (:mod:`cc_rl.experiments.checkpoints`); ``--resume`` continues from the newest
  complete one and says which (a ``kill -9`` mid-write loses at most one checkpoint interval);
* ``tb/`` — tensorboard: SB3's own scalars plus ``eval/success_rate``, ``eval/collision_rate``,
  ``eval/mean_min_clearance_m`` from validation episodes on held-out seeds.

Seeds: ``--seed k`` (0 <= k < 1e6) seeds SB3 and the training envs (env i: reset seed k + i, then its own
rng); validation uses reset seeds 5_000_000 + 10_000 (k % 500) + i; ``evaluate.py`` uses
10_000_000 + 100_000 seed + i. The three ranges never meet (asserted in :mod:`cc_rl.seeds`).

Residual learning (default, env ``cc_rl/TendonArmAvoidResidual-v1``): the agent outputs a residual
``r`` and the env applies ``clip(planner + residual_scale * r)``. Two traps are handled by the YAML
defaults (``configs/hyperparams/*.yml``, key ``cc_rl/TendonArmAvoidResidual-v1``):
``zero_init_actor: true`` zeroes the actor's output layer, so the untrained agent IS the planner; and
``policy_warmup: true`` makes SAC/TD3 use the policy's own (near-zero + noise) actions during the
``learning_starts`` warm-up instead of uniform random actions, which would swamp the planner and
fill the replay buffer with collisions. SAC's initial exploration std is set by ``actor_log_std_init``.

Memory: ``--algo ppo-lstm`` is sb3-contrib's ``RecurrentPPO`` (``configs/hyperparams/ppo-lstm.yml``);
the hyperparameter ``history: K`` gives any algorithm the last K observations instead (SB3's
``VecFrameStack`` on the batched envs, :class:`cc_rl.experiments.history.ObservationHistory` on single ones; saved
as ``history`` in config.json, which ``evaluate.py`` rebuilds). A residual on another base:
``--env-kwargs base_planner:mpc`` (or ``mpc:KEY=VALUE``, or a direct model zip).
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from cc_rl import ENV_ID as ENV_DIRECT
from cc_rl import RESIDUAL_ENV_ID as ENV_RESIDUAL
from cc_rl.cli import UserError, check_writable, first_line, run_cli
from cc_rl.experiments.run import ALGOS, LAGRANGIAN_ALGOS, TrainRun, run_dir_for
from cc_rl.experiments.run import build_parser as run_parser
from cc_rl.resources import config_dir, read_yaml

ROOT = Path(__file__).resolve().parents[2]  # the checkout: this file is <checkout>/cc_rl/experiments/train.py (for the git commit)
DEFAULT_CONF_DIR = config_dir() / "hyperparams"
#: Keys of the hyperparameter YAML that are handled by train.py, not passed to the SB3 constructor.
SPECIAL_KEYS = (
    "n_timesteps",
    "policy",
    "n_envs",
    "noise_type",
    "noise_std",
    "env_kwargs",
    "zero_init_actor",
    "actor_log_std_init",
    "policy_warmup",
    "normalize_reward",
    "bc_warmstart",
    "obs_ablation",
    "init_policy",
    "history",
)


def check_hyperparameter_names(algo: str, hp: Dict[str, Any]) -> Dict[str, Any]:
    """The constructor parameters of ``algo``'s SB3 class (name -> inspect.Parameter); UserError naming
    every key of ``hp`` that is neither one of them nor one of :data:`SPECIAL_KEYS`."""
    import inspect

    from cc_rl.experiments.sb3 import algo_classes

    params: Dict[str, Any] = {}
    for c in algo_classes()[algo].__mro__:  # WarmupSAC(*args, **kwargs) -> SAC's named parameters
        if "__init__" in vars(c) and c is not object:
            sig = inspect.signature(c.__init__).parameters
            for n, prm in sig.items():
                if prm.kind not in (prm.VAR_POSITIONAL, prm.VAR_KEYWORD) and not n.startswith("_"):
                    params.setdefault(n, prm)
            if not any(prm.kind == prm.VAR_KEYWORD for prm in sig.values()):
                break  # its bases' parameters (e.g. OnPolicyAlgorithm's monitor_wrapper) cannot be passed through it
    unknown = sorted(k for k in hp if k not in params and k not in SPECIAL_KEYS)
    if unknown:
        raise UserError(
            f"unknown hyperparameter(s) {unknown} for {algo}; valid: {sorted(set(params) - {'self', 'policy', 'env'} | set(SPECIAL_KEYS))}"
        )
    return params


#: Ranges of the SB3 hyperparameters that SB3 accepts out of range (or refuses deep inside training):
#: name -> (kind, low, high, low included, high included); ``None``: unbounded. Checked by
#: :func:`check_hyperparameter_values` before a run folder is written (and by the sweep before any run).
HYPERPARAMETER_RANGES: Dict[str, tuple] = {
    "learning_rate": ("number", 0.0, None, False, False),
    "gamma": ("number", 0.0, 1.0, False, True),
    "gae_lambda": ("number", 0.0, 1.0, True, True),
    "clip_range": ("number", 0.0, None, False, False),
    "vf_coef": ("number", 0.0, None, True, False),
    "max_grad_norm": ("number", 0.0, None, False, False),
    "tau": ("number", 0.0, 1.0, False, True),
    "target_policy_noise": ("number", 0.0, None, True, False),
    "target_noise_clip": ("number", 0.0, None, True, False),
    "noise_std": ("number", 0.0, None, True, False),
    "n_epochs": ("int", 1, None, True, False),
    "n_steps": ("int", 1, None, True, False),
    "batch_size": ("int", 1, None, True, False),
    "buffer_size": ("int", 1, None, True, False),
    "learning_starts": ("int", 0, None, True, False),
    "policy_delay": ("int", 1, None, True, False),
    "train_freq": ("int", 1, None, True, False),
}


def check_hyperparameter_values(algo: str, hp: Dict[str, Any]) -> None:
    """UserError naming the first hyperparameter of ``hp`` outside :data:`HYPERPARAMETER_RANGES` (or
    of the wrong kind: a bool, a string, a non-integral number where a count is meant); also
    ``ent_coef`` (a number >= 0, or SAC's ``auto`` / ``auto_<init>``) and ``gradient_steps`` (an
    integer >= 1, or -1: as many as env steps)."""
    import math

    for k, v in hp.items():
        if k in HYPERPARAMETER_RANGES:
            kind, lo, hi, lo_in, hi_in = HYPERPARAMETER_RANGES[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UserError(f"hyperparameter {k} must be a finite {'integer' if kind == 'int' else 'number'}, got {v!r}")
            if kind == "int" and v != int(v):
                raise UserError(f"hyperparameter {k} must be an integer, got {v!r}")
            below = v < lo or (v == lo and not lo_in)
            above = hi is not None and (v > hi or (v == hi and not hi_in))
            if below or above:
                span = f"{'[' if lo_in else '('}{lo}, {hi if hi is not None else 'inf'}{']' if hi_in else ')'}"
                raise UserError(f"hyperparameter {k} must be in {span}, got {v!r}")
        elif k == "ent_coef":
            ok = (isinstance(v, str) and (v == "auto" or v.startswith("auto_")) and algo in ("sac",)) or (
                not isinstance(v, (bool, str)) and isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
            )
            if not ok:
                extra = " (or 'auto' / 'auto_<initial value>' for sac)" if algo == "sac" else ""
                raise UserError(f"hyperparameter ent_coef must be a number >= 0{extra}, got {v!r}")
        elif k == "gradient_steps":
            if isinstance(v, bool) or not isinstance(v, int) or not (v >= 1 or v == -1):
                raise UserError(f"hyperparameter gradient_steps must be an integer >= 1, or -1 (one per env step), got {v!r}")


def check_device(device: Any) -> str:
    """``device`` as torch reads it, refused in one line when torch cannot parse it or this machine
    does not have it (before a run folder is written)."""
    import torch as th

    if device == "auto":  # SB3's choice: cuda when there is one
        return device
    try:
        dev = th.device(device)
    except (RuntimeError, TypeError, ValueError) as e:
        raise UserError(f"--device {device!r} is not a torch device ({first_line(e)}); e.g. cpu, cuda, cuda:0, mps") from None
    if dev.type == "cuda" and not th.cuda.is_available():
        raise UserError(f"--device {device}: no CUDA device on this machine (torch {th.__version__}); use --device cpu")
    if dev.type == "mps" and not th.backends.mps.is_available():
        raise UserError(f"--device {device}: no MPS device on this machine; use --device cpu")
    if dev.type not in ("cpu", "cuda", "mps"):
        raise UserError(f"--device {device}: SB3 trains on cpu, cuda or mps, not {dev.type}")
    return str(device)


def check_env_config(env_id: str, scenario: str, env_kwargs: Dict[str, Any]) -> None:
    """The env's own validation of ``env_kwargs`` on ``scenario`` (names, values, physical limits, the
    base planner or policy base): the one-arm simulation the env would build, without an env or an
    episode; UserError naming the problem."""
    from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv, build_sim

    if "scenario" in env_kwargs:
        raise UserError("give the scenario with --scenario, not in the env kwargs")
    variant = TendonArmAvoidResidualEnv if env_id == ENV_RESIDUAL else TendonArmAvoidEnv
    try:
        build_sim(1, {"scenario": scenario}, env_kwargs, variant=variant)
    except (ValueError, TypeError, KeyError, FileNotFoundError) as e:
        raise UserError(f"env kwargs {env_kwargs}: {first_line(e)}") from None


def env_id_for(residual: bool) -> str:
    """The registered env id of the residual or direct variant."""
    return ENV_RESIDUAL if residual else ENV_DIRECT


def load_hyperparams(conf_file: str | Path, algo: str, scenario: str, residual: bool) -> Dict[str, Any]:
    """Merge the YAML sections ``default`` < env id < scenario (zoo convention: keyed by env id)."""
    p = Path(conf_file)
    if not p.is_file():
        raise UserError(f"hyperparameter file {p} not found")
    try:
        data = read_yaml(p, "hyperparameter file") or {}
    except ValueError as e:
        raise UserError(str(e)) from None
    if not isinstance(data, dict):
        raise UserError(f"hyperparameter file {p} must be a mapping of sections")
    from cc_rl.scenarios import SCENARIOS

    known = ["default", ENV_DIRECT, ENV_RESIDUAL, *SCENARIOS]
    unknown = [k for k in data if k not in known]
    if unknown:  # a typo would silently drop the section (zero_init_actor and all)
        raise UserError(f"unknown section(s) {unknown} in {p}; valid: {known}")
    hp: Dict[str, Any] = {}
    for key in ("default", env_id_for(residual), scenario):
        sec = data.get(key) or {}
        if not isinstance(sec, dict):
            raise UserError(f"section {key!r} of {p} must be a mapping")
        for k, v in sec.items():
            if k == "env_kwargs":
                hp.setdefault("env_kwargs", {}).update(v or {})
            else:
                hp[k] = v
    return hp


def _literal(node: Any, text: str) -> Any:
    """The value of one node of a zoo-style ``policy_kwargs`` string: literals, lists, tuples, dicts,
    ``dict(key=...)`` and ``nn.<Name>`` (a class of ``torch.nn``). Anything else (a call of another
    name, an attribute of anything but ``nn``, an operator) is refused: the string is data, never run."""
    import ast

    import torch as th

    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
        v = node.operand.value
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return -v
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(e, text) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and all(k is not None for k in node.keys):
        return {_literal(k, text): _literal(v, text) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        if all(kw.arg is not None for kw in node.keywords):
            return {kw.arg: _literal(kw.value, text) for kw in node.keywords}
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "nn":
        cls = getattr(th.nn, node.attr, None)
        if isinstance(cls, type) and issubclass(cls, th.nn.Module):
            return cls
        raise UserError(f"policy_kwargs {text!r}: nn.{node.attr} is not a torch.nn module class")
    raise UserError(
        f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not data (allowed: numbers, strings, True/False/None, lists, "
        "tuples, dicts, dict(key=...), nn.<Module>); hyperparameters are read, never run"
    )


def _policy_kwargs(v: Any) -> Dict[str, Any]:
    """policy_kwargs from YAML: a mapping, or a zoo-style ``"dict(...)"`` string read as data by
    :func:`_literal` (never evaluated); ``activation_fn`` may name a ``torch.nn`` class."""
    import ast

    import torch as th

    if isinstance(v, dict):
        out = dict(v)
    elif isinstance(v, str):
        try:
            tree = ast.parse(v.strip(), mode="eval")
        except SyntaxError as e:
            raise UserError(f"cannot parse policy_kwargs {v!r}: {e.msg}") from None
        out = _literal(tree.body, v)
        if not isinstance(out, dict):
            raise UserError(f"policy_kwargs must be a mapping, got {v!r}")
    else:
        raise UserError(f"policy_kwargs must be a mapping, got {v!r}")
    if isinstance(out.get("activation_fn"), str):
        name = out["activation_fn"].removeprefix("nn.")
        fn = getattr(th.nn, name, None)
        if not (isinstance(fn, type) and issubclass(fn, th.nn.Module)):
            raise UserError(f"unknown activation_fn {name!r} in policy_kwargs")
        out["activation_fn"] = fn
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    if isinstance(x, type):
        return f"{x.__module__}.{x.__qualname__}"
    return repr(x)


def make_env_fn(env_id: str, scenario: str, env_kwargs: Dict[str, Any], obs_ablation: Optional[str] = None, history: int = 1):
    """A zero-argument constructor of one env (for SB3's make_vec_env and the evaluators);
    ``obs_ablation`` (:mod:`cc_rl.experiments.ablation`) wraps it in the ablation's observation, ``history > 1``
    in :class:`cc_rl.experiments.history.ObservationHistory` (the last ``history`` observations)."""
    import gymnasium as gym

    import cc_rl  # noqa: F401  (registers the env ids)

    def _make() -> Any:
        env = gym.make(env_id, scenario=scenario, **env_kwargs)
        if obs_ablation is not None:
            from cc_rl.experiments.ablation import RawObservation

            env = RawObservation(env)
        if history > 1:
            from cc_rl.experiments.history import ObservationHistory

            env = ObservationHistory(env, history)
        return env

    return _make


def make_training_vec_env(cfg: Dict[str, Any], env_fn: Any) -> Any:
    """SB3 VecEnv of the training envs: ``n_envs > 1`` -> one batched simulator
    (:class:`cc_rl.experiments.sb3_vec_env.CCRLVecEnv`, the same episodes as DummyVecEnv over single envs seeded
    ``seed + i``, with VecMonitor-style episode statistics); ``n_envs == 1`` -> DummyVecEnv + Monitor."""
    if cfg["n_envs"] > 1:
        from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

        vec: Any = make_sb3_vec_env(cfg["env_id"], n_envs=cfg["n_envs"], seed=cfg["seed"], scenario=cfg["scenario"], **cfg["env_kwargs"])
        if cfg.get("history", 1) > 1:  # SB3's frame stack: the convention of cc_rl.experiments.history (tested equal)
            from stable_baselines3.common.vec_env import VecFrameStack

            vec = VecFrameStack(vec, cfg["history"])
        return vec
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    return make_vec_env(env_fn, n_envs=1, seed=cfg["seed"], vec_env_cls=DummyVecEnv)


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=5).stdout.strip() or "unknown"
    except Exception:  # noqa: BLE001
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    """train.py's parser: one option per :class:`cc_rl.experiments.run.TrainRun` field."""
    return run_parser()


def resolve(run: TrainRun) -> Dict[str, Any]:
    """Validate ``run`` and resolve its full configuration, the ``config.json`` schema (json-able except policy_kwargs)."""
    from cc_rl.scenarios import SCENARIOS
    from cc_rl.seeds import check_train_seed

    algo = run.algo.lower()
    if algo not in ALGOS:
        raise UserError(f"unknown algo {run.algo!r}; valid: {list(ALGOS)}")
    if run.scenario not in SCENARIOS:
        raise UserError(f"unknown scenario {run.scenario!r}; valid: {list(SCENARIOS)}")
    try:
        check_train_seed(run.seed)
    except ValueError as e:
        raise UserError(str(e)) from None
    conf = Path(run.conf_file) if run.conf_file else DEFAULT_CONF_DIR / f"{algo}.yml"
    hp = load_hyperparams(conf, algo, run.scenario, run.residual)
    over = dict(run.hyperparams)
    if "env_kwargs" in over:
        hp.setdefault("env_kwargs", {}).update(over.pop("env_kwargs") or {})
    hp.update(over)
    check_hyperparameter_names(algo, hp)  # before any env or model is built (and before a sweep starts its runs)
    check_hyperparameter_values(algo, hp)
    if "policy_kwargs" in hp:
        _policy_kwargs(hp["policy_kwargs"])  # parsed now for its errors; build_model parses it again
    env_kwargs = dict(hp.pop("env_kwargs", {}) or {})
    env_kwargs.update(run.env_kwargs)
    for flag, v in (("-n/--n-timesteps", run.n_timesteps), ("--n-envs", run.n_envs)):
        if v is not None and v < 1:  # never silently the YAML default
            raise UserError(f"{flag} must be >= 1, got {v}")
    n_timesteps = int(run.n_timesteps if run.n_timesteps is not None else hp.pop("n_timesteps", 100_000))
    hp.pop("n_timesteps", None)
    n_envs = int(run.n_envs if run.n_envs is not None else hp.pop("n_envs", 1))
    hp.pop("n_envs", None)
    if n_timesteps < 1 or n_envs < 1:
        raise UserError(f"n_timesteps and n_envs (YAML) must be >= 1, got {n_timesteps}, {n_envs}")
    if run.eval_episodes < 1 and run.eval_freq > 0:
        raise UserError("--eval-episodes must be >= 1")
    if run.cost_limit is not None:
        if algo not in LAGRANGIAN_ALGOS:
            raise UserError(f"--cost-limit applies to --algo {' and '.join(LAGRANGIAN_ALGOS)} only, not {algo}")
        hp["cost_limit"] = run.cost_limit
    if algo in LAGRANGIAN_ALGOS:
        from cc_rl.experiments.lagrangian import check_dual_hyperparameters

        try:
            hp["cost_limit"] = check_dual_hyperparameters(algo, hp)
        except ValueError as e:
            raise UserError(str(e)) from None
    if run.keep_checkpoints < 0:
        raise UserError(f"--keep-checkpoints must be >= 0 (0 keeps all), got {run.keep_checkpoints}")
    history = hp.pop("history", 1)
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise UserError(
            f"hyperparameter history (observations the agent sees, cc_rl.experiments.history) must be an int >= 1, got {history!r}"
        )
    if history > 1 and hp.get("obs_ablation") is not None:
        raise UserError("history and obs_ablation cannot be combined")
    check_env_config(env_id_for(run.residual), run.scenario, env_kwargs)
    device = check_device(run.device)
    return {
        "algo": algo,
        "scenario": run.scenario,
        "residual": bool(run.residual),
        "env_id": env_id_for(run.residual),
        "env_kwargs": env_kwargs,
        "seed": int(run.seed),
        "n_timesteps": n_timesteps,
        "n_envs": n_envs,
        "hyperparams": hp,
        "history": history,
        "conf_file": str(conf),
        "eval_freq": int(run.eval_freq),
        "eval_episodes": int(run.eval_episodes),
        "save_freq": int(run.save_freq),
        "keep_checkpoints": int(run.keep_checkpoints),
        "device": device,
        "num_threads": int(run.num_threads),
    }


def build_model(cfg: Dict[str, Any], env: Any, tb_dir: Path, verbose: int) -> Any:
    """Construct a fresh SB3 model from the resolved config (including the residual-learning inits)."""
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    from cc_rl.experiments.sb3 import OFF_POLICY, algo_classes, zero_init_actor

    hp = dict(cfg["hyperparams"])
    policy = hp.pop("policy", "MlpPolicy")
    noise_type = hp.pop("noise_type", None)
    noise_std = float(hp.pop("noise_std", 0.1))
    zero_init = bool(hp.pop("zero_init_actor", False))
    log_std0 = hp.pop("actor_log_std_init", None)
    warmup = bool(hp.pop("policy_warmup", False))
    hp.pop("normalize_reward", None)  # applied to the training VecEnv (see _run)
    hp.pop("obs_ablation", None)  # applied to the envs (see _run)
    bc = hp.pop("bc_warmstart", None)
    init_policy = hp.pop("init_policy", None)
    if init_policy is not None:
        if not isinstance(init_policy, str) or not init_policy.endswith(".zip"):
            raise UserError(
                f"init_policy must be the path of a PPO model .zip (e.g. a cc_rl.experiments.dagger student), got {init_policy!r}"
            )
        if cfg["algo"] not in ("ppo", *LAGRANGIAN_ALGOS):  # (a recurrent actor has no feed-forward twin to copy)
            raise UserError(f"init_policy starts a PPO actor from a saved one; --algo {cfg['algo']} has no such actor")
        if bc and verbose:
            print("init_policy replaces bc_warmstart: the actor starts as the given policy")
        bc = None
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = _policy_kwargs(hp["policy_kwargs"])
    n_act = env.action_space.shape[0]
    if noise_type == "normal":
        hp["action_noise"] = NormalActionNoise(np.zeros(n_act), noise_std * np.ones(n_act))
    elif noise_type == "ornstein-uhlenbeck":
        hp["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(n_act), noise_std * np.ones(n_act))
    elif noise_type is not None:
        raise UserError(f"unknown noise_type {noise_type!r}; valid: ['normal', 'ornstein-uhlenbeck']")
    algo = cfg["algo"]
    cls = algo_classes()[algo]
    if algo in OFF_POLICY:
        hp["policy_warmup"] = warmup
    elif warmup:
        raise UserError("policy_warmup applies to sac/td3 only (PPO has no random warm-up)")
    params = check_hyperparameter_names(algo, hp)
    for k, v in hp.items():  # a number where SB3 expects one (else its bare assertion, with no name)
        d = params[k].default
        if (
            isinstance(d, (int, float))
            and not isinstance(d, bool)
            and not isinstance(v, (int, float))
            and not (k in ("learning_rate", "clip_range") and callable(v))
        ):
            raise UserError(f"hyperparameter {k} must be a number for {algo}, got {v!r}")
    try:
        model = cls(policy, env, seed=cfg["seed"], tensorboard_log=str(tb_dir), device=cfg["device"], verbose=verbose, **hp)
    except (TypeError, ValueError, AssertionError) as e:
        raise UserError(f"bad hyperparameter for {algo}: {e or type(e).__name__}") from None
    if zero_init:
        zero_init_actor(model, log_std=None if log_std0 is None else float(log_std0))
    if init_policy is not None:
        from cc_rl.experiments.sb3 import copy_actor

        try:
            copy_actor(model, init_policy)
        except ValueError as e:
            raise UserError(f"init_policy {init_policy}: {e}") from None
        if verbose:
            print(f"actor initialised from {init_policy}")
    if bc:
        if algo == "ppo-lstm":
            raise UserError("bc_warmstart clones into a feed-forward actor; --algo ppo-lstm has a recurrent one (drop bc_warmstart)")
        if cfg["residual"]:
            raise UserError("bc_warmstart is for the direct variant (--no-residual); the residual agent starts as its base")
        if not isinstance(bc, dict):
            raise UserError(f"bc_warmstart must be a mapping (planner, steps, epochs, learning_rate, batch_size), got {bc!r}")
        from cc_rl.experiments.sb3 import behaviour_clone
        from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

        known = {"planner", "steps", "epochs", "learning_rate", "batch_size"}
        if set(bc) - known:
            raise UserError(f"unknown bc_warmstart key(s) {sorted(set(bc) - known)}; valid: {sorted(known)}")
        bc_seed = (cfg["seed"] + 500_000) % 1_000_000  # training seeds, away from the training envs' own
        res = behaviour_clone(
            model,
            lambda: make_sb3_vec_env(cfg["env_id"], n_envs=16, seed=bc_seed, scenario=cfg["scenario"], **cfg["env_kwargs"]),
            planner=str(bc.get("planner", "tuned")),
            n_steps=int(bc.get("steps", 51_200)),
            epochs=int(bc.get("epochs", 10)),
            learning_rate=float(bc.get("learning_rate", 1e-3)),
            batch_size=int(bc.get("batch_size", 256)),
            seed=cfg["seed"],
        )
        cfg["bc_warmstart_result"] = res
        if verbose:
            print(
                f"behaviour cloning of {bc.get('planner', 'tuned')}: MSE {res['mse_before']:.4f} -> {res['mse_after']:.4f} on "
                f"{res['samples']} samples"
            )
    return model


def main(argv: Optional[Sequence[str]] = None, on_validation: Optional[Callable[[int, Dict[str, float]], bool]] = None) -> int:
    """train.py's command line (``argv``: its arguments, default ``sys.argv[1:]``); returns the exit code.
    ``on_validation(num_timesteps, summary)`` is called after each validation (``summary``: success_rate,
    collision_rate, ...); returning False ends training there, as a finished run (cc_rl.experiments.sweep's pruner).

    ``--algo dagger`` hands the other arguments to :mod:`cc_rl.experiments.dagger` (imitation of a teacher, its own
    flags: ``train.py --algo dagger --help``)."""
    av = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(av):
        if (a == "--algo" and av[i + 1 : i + 2] == ["dagger"]) or a == "--algo=dagger":
            from cc_rl.experiments import dagger

            return dagger.main(av[:i] + av[i + (1 if "=" in a else 2) :])
    return run_cli(build_parser(), lambda args, av: train(TrainRun.from_namespace(args), on_validation, av), argv)


def train(
    run: TrainRun, on_validation: Optional[Callable[[int, Dict[str, float]], bool]] = None, argv: Optional[Sequence[str]] = None
) -> int:
    """Train (or, with ``run.resume``, continue) ``run`` into its folder; returns 0 when it finished
    (130 / 143 when interrupted by Ctrl-C / SIGTERM, a checkpoint saved), raises UserError on bad input
    before anything is written. ``on_validation`` as :func:`main`'s; ``argv`` is the command line recorded in
    ``config.json`` (default: ``run.to_flags()``)."""
    cfg = resolve(run)
    import numpy as np
    import stable_baselines3
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from cc_rl.experiments.checkpoints import AtomicCheckpointCallback, RunLock, checkpoints, model_path, save_checkpoint
    from cc_rl.experiments.sb3 import OFF_POLICY, BenchmarkEvalCallback, algo_classes, save_atomic, write_json_atomic
    from cc_rl.seeds import validation_seeds

    th.set_num_threads(max(1, cfg["num_threads"]))
    run_dir = run_dir_for(run.log_folder, cfg["algo"], cfg["scenario"], cfg["residual"], cfg["seed"])
    ckpt_dir, tb_dir = run_dir / "checkpoints", run_dir / "tb"
    cfg_path = run_dir / "config.json"
    command = "python train.py " + " ".join(run.to_flags() if argv is None else argv)
    # the folders this start creates (a failed start removes them again, if empty)
    new_dirs = [p for p in [run_dir, *run_dir.parents] if not p.exists()]
    fresh = bool(new_dirs) and new_dirs[0] == run_dir
    check_writable(Path(run.log_folder))  # before any training, not at the first checkpoint
    try:
        lock = RunLock(run_dir)
    except RuntimeError as e:
        raise UserError(str(e)) from None
    try:
        if run.resume:
            if not cfg_path.is_file():
                raise UserError(f"--resume: no run to resume at {run_dir} (config.json missing)")
            try:
                saved = json.loads(cfg_path.read_text())
            except ValueError:
                raise UserError(f"--resume: {cfg_path} is corrupt") from None
            need = ("algo", "scenario", "residual", "env_id", "env_kwargs", "seed", "n_timesteps", "n_envs", "hyperparams")
            if not isinstance(saved, dict) or any(k not in saved for k in need):
                missing = [k for k in need if k not in saved] if isinstance(saved, dict) else "not a mapping"
                raise UserError(f"--resume: {cfg_path} is not a train.py run configuration (missing: {missing})")
            saved_limit = saved.get("hyperparams", {}).get("cost_limit", float("nan"))
            if run.cost_limit is not None and float(run.cost_limit) != float(saved_limit):
                raise UserError(f"--cost-limit cannot change on --resume: the run's is {saved.get('hyperparams', {}).get('cost_limit')}")
            # The run's identity and hyperparameters come from the saved config; only the length may grow.
            n_req = cfg["n_timesteps"] if run.n_timesteps is not None else saved["n_timesteps"]
            saved["commands"] = saved.get("commands", []) + [command]
            saved["n_timesteps"] = int(n_req)
            for k in ("eval_freq", "eval_episodes", "save_freq", "keep_checkpoints", "device", "num_threads"):
                saved[k] = cfg[k]
            cfg = saved
        else:
            if cfg_path.exists() or checkpoints(ckpt_dir):
                raise UserError(f"run folder {run_dir} already exists; use --resume, another --seed or -f")
            cfg["commands"] = [command]

        obs_ablation = cfg["hyperparams"].get("obs_ablation")
        if obs_ablation is not None:
            from cc_rl.experiments.ablation import check

            try:
                check(obs_ablation)
            except ValueError as e:
                raise UserError(str(e)) from None
        try:
            env_fn = make_env_fn(cfg["env_id"], cfg["scenario"], cfg["env_kwargs"], obs_ablation, int(cfg.get("history", 1)))
            probe = env_fn()
        except Exception as e:  # noqa: BLE001 - env construction errors are user errors here (bad kwargs)
            raise UserError(
                f"cannot make env {cfg['env_id']} (scenario {cfg['scenario']}, kwargs {cfg['env_kwargs']}): {first_line(e)}"
            ) from None
        if cfg["algo"] in LAGRANGIAN_ALGOS:  # the cost must be there before any training, not at the first rollout
            probe.reset(seed=0)
            info = probe.step(np.zeros(probe.action_space.shape, dtype=probe.action_space.dtype))[4]
            if "cost" not in info:
                raise UserError(f"{cfg['algo']} needs info['cost'] on every step; {cfg['env_id']} gives none (info keys: {sorted(info)})")
        cfg["observation_shape"] = list(probe.observation_space.shape)
        cfg["action_shape"] = list(probe.action_space.shape)
        probe.close()
        vec = make_training_vec_env(cfg, env_fn)
        if obs_ablation is not None and cfg["n_envs"] > 1:  # the batched adapter: wrap it (single envs are wrapped by env_fn)
            from cc_rl.experiments.ablation import RawObservationVecEnv

            vec = RawObservationVecEnv(vec)
        if cfg["algo"] in LAGRANGIAN_ALGOS:  # r - lambda c, inside the reward normaliser (one scale for both terms)
            from cc_rl.experiments.lagrangian import CostShapedVecEnv

            vec = CostShapedVecEnv(vec)
        if cfg["hyperparams"].get("normalize_reward"):
            # Only the reward is scaled (by the running std of the discounted return), for the value
            # loss; observations are already of order 1 by the env's fixed scales and stay as they are.
            from stable_baselines3.common.vec_env import VecNormalize

            vec = VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=float(cfg["hyperparams"].get("gamma", 0.99)))

        algo_cls = algo_classes()[cfg["algo"]]
        model = None
        if run.resume:
            from cc_rl.experiments.checkpoints import clean_stale, load_newest, report_skipped, set_aside

            for f in clean_stale(ckpt_dir) + clean_stale(run_dir):  # (the run folder's: best model, evaluations)
                print(f"removed {f.name} (a write that did not finish)", file=sys.stderr)
            try:
                model, vec, steps, skipped = load_newest(
                    algo_cls, ckpt_dir, vec, off_policy=cfg["algo"] in OFF_POLICY, device=cfg["device"], tensorboard_log=str(tb_dir)
                )
            except FileNotFoundError as e:
                raise UserError(f"--resume: {e}") from None
            report_skipped(skipped)
            if skipped:  # out of the way: they must neither count among the kept sets nor be picked later
                newer = [n for n, _ in checkpoints(ckpt_dir) if n > steps]
                moved = set_aside(ckpt_dir, newer, cfg["keep_checkpoints"])
                print(f"moved the {len(newer)} checkpoint(s) passed over to {moved}", file=sys.stderr)
            newest = "the newest complete checkpoint" + (f", {len(skipped)} newer one(s) skipped" if skipped else "")
            print(f"resuming {run_dir} from {model_path(ckpt_dir, steps).name} ({newest}; num_timesteps={steps})")
        else:
            model = build_model(cfg, vec, tb_dir, run.verbose)

        cfg["versions"] = {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": th.__version__,
            "numpy": np.__version__,
            "python": sys.version.split()[0],
        }
        cfg["git_commit"] = _git_commit()
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(cfg_path, _jsonable(cfg))

        callbacks: List[BaseCallback] = []
        save_freq = cfg["save_freq"]
        if save_freq > 0:
            callbacks.append(
                AtomicCheckpointCallback(
                    max(1, save_freq // cfg["n_envs"]), ckpt_dir, keep=cfg["keep_checkpoints"], replay_buffer=cfg["algo"] in OFF_POLICY
                )
            )
        if cfg["eval_freq"] > 0:
            n_eval_envs = min(8, cfg["eval_episodes"])
            callbacks.append(
                BenchmarkEvalCallback(
                    lambda: [env_fn() for _ in range(n_eval_envs)],
                    validation_seeds(cfg["seed"], cfg["eval_episodes"]),
                    eval_freq=cfg["eval_freq"],
                    best_model_save_path=str(run_dir),
                    log_path=str(run_dir),
                    verbose=run.verbose,
                    on_validation=on_validation,
                )
            )

        remaining = cfg["n_timesteps"] - model.num_timesteps
        rollout = int(getattr(model, "n_steps", 0)) * int(getattr(model, "n_envs", 1) or 1)  # on-policy: steps per update
        if rollout and remaining > 0 and remaining % rollout:
            print(
                f"note: {cfg['algo']} trains in whole rollouts of n_envs x n_steps = {rollout:,} env steps, so the "
                f"{remaining:,} steps asked for become {-(-remaining // rollout) * rollout:,} (SB3 finishes the rollout it started)",
                file=sys.stderr,
            )
        interrupted: Dict[str, Any] = {}

        def _on_sigterm(signum: int, frame: Any) -> None:
            interrupted["signal"] = signum
            raise KeyboardInterrupt

        old = signal.signal(signal.SIGTERM, _on_sigterm)
        t0, n0 = time.time(), model.num_timesteps
        try:
            if remaining > 0:
                kw: Dict[str, Any] = {}
                if run.log_interval > 0:
                    kw["log_interval"] = run.log_interval
                model.learn(
                    total_timesteps=remaining,
                    callback=CallbackList(callbacks),
                    reset_num_timesteps=False,
                    tb_log_name=cfg["algo"].upper(),
                    progress_bar=run.progress,
                    **kw,
                )
        except KeyboardInterrupt:
            n = model.num_timesteps
            save_checkpoint(model, ckpt_dir, replay_buffer=cfg["algo"] in OFF_POLICY, keep=cfg["keep_checkpoints"])
            print(f"interrupted at num_timesteps={n}: checkpoint saved to {ckpt_dir}; continue with --resume", file=sys.stderr)
            return 143 if interrupted.get("signal") == signal.SIGTERM else 130
        finally:
            signal.signal(signal.SIGTERM, old)
            vec.close()
        dt = max(time.time() - t0, 1e-9)
        sps = (model.num_timesteps - n0) / dt
        save_atomic(model, run_dir / "final_model.zip")
        n = model.num_timesteps
        save_checkpoint(model, ckpt_dir, replay_buffer=cfg["algo"] in OFF_POLICY, keep=cfg["keep_checkpoints"])
        cfg["final_num_timesteps"] = int(n)
        cfg.setdefault("throughput_steps_per_s", []).append(round(sps, 1))
        write_json_atomic(cfg_path, _jsonable(cfg))
        print(f"done: {run_dir} num_timesteps={n} ({sps:.0f} steps/s this session)")
        return 0

    except BaseException:
        if fresh and not cfg_path.is_file():  # a start that failed leaves no folder behind
            lock.release()
            shutil.rmtree(run_dir, ignore_errors=True)  # ours alone: we held its lock
            for d in new_dirs[1:]:  # the parents it created, unless another run is in them now
                try:
                    d.rmdir()
                except OSError:
                    break
        raise
    finally:
        lock.release()


if __name__ == "__main__":
    sys.exit(main())
