"""Residual PPO on the multi-segment arm: the one-segment benchmark's residual agent
(``configs/hyperparams/ppo.yml``: its ``default`` and ``cc_rl/TendonArmAvoidResidual-v1`` sections, the
zero-initialised actor and the reward normaliser) on ``cc_rl/MultiSegmentArmAvoidResidual-v1``.

``python -m cc_rl.multi_segment.train --segments 2 --scenario random --seed 0 --steps 1000000 --out DIR``
trains in ``--n-envs`` arms stepped together (``--vec-env batch``, the default:
:class:`cc_rl.experiments.sb3_vec_env.MultiSegmentVecEnv`; ``dummy``: SB3's DummyVecEnv over single envs, the same
observations, rewards and episodes, about 10x slower; training envs reset from seeds ``seed + i``),
validates every ``--eval-freq`` env steps on the validation seeds (:func:`cc_rl.seeds.validation_seeds`)
and keeps the best model (``best_model.zip``: success rate minus collision rate, then return, as
train.py), checkpoints atomically every ``--save-freq`` steps, and writes ``config.json`` and
``model.zip``. ``--resume`` continues from the newest complete checkpoint. The models are evaluated
by ``python -m cc_rl.multi_segment.eval --models DIR/best_model.zip``.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

#: The hyperparameters taken from the one-segment residual agent's file (the rest are PPO's arguments).
_SPECIAL = ("n_timesteps", "n_envs", "normalize_reward", "zero_init_actor", "policy")


def hyperparameters() -> Dict[str, Any]:
    """``configs/hyperparams/ppo.yml``'s ``default`` section updated by its residual env's section."""
    import yaml

    from cc_rl import RESIDUAL_ENV_ID
    from cc_rl.resources import config_dir

    doc = yaml.safe_load((config_dir() / "hyperparams" / "ppo.yml").read_text())
    return {**doc["default"], **doc.get(RESIDUAL_ENV_ID, {})}


def make_env(segments: int, scenario: str, **kwargs: Any) -> Any:
    """One residual multi-segment env (for the vector env and the validation)."""
    from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidResidualEnv

    return MultiSegmentArmAvoidResidualEnv(segments=segments, scenario=scenario, **kwargs)


def train(
    out: Path, segments: int, scenario: str, seed: int, steps: int, n_envs: int = 16, eval_freq: int = 100_000,
    eval_episodes: int = 50, save_freq: int = 100_000, resume: bool = False, command: str = "", vec_env: str = "batch",
) -> Path:  # fmt: skip
    """Train (module docstring); returns the run folder."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from cc_rl.experiments.checkpoints import AtomicCheckpointCallback, RunLock, load_newest, report_skipped
    from cc_rl.experiments.sb3 import BenchmarkEvalCallback, save_atomic, write_json_atomic, zero_init_actor
    from cc_rl.seeds import check_train_seed, validation_seeds

    check_train_seed(seed)
    torch.set_num_threads(1)
    hp = hyperparameters()
    ppo_kwargs = {k: v for k, v in hp.items() if k not in _SPECIAL}
    ckpt = out / "checkpoints"
    lock = RunLock(out)  # a second trainer on this folder is refused
    try:
        if (out / "model.zip").is_file() and not resume:
            raise FileExistsError(f"{out} holds a finished run (model.zip); give another --out or --resume")
        if vec_env == "batch":
            from cc_rl.experiments.sb3_vec_env import MultiSegmentVecEnv

            venv: Any = MultiSegmentVecEnv(n_envs, residual=True, monitor=False, segments=segments, scenario=scenario)
        elif vec_env == "dummy":
            venv = DummyVecEnv([functools.partial(make_env, segments, scenario)] * n_envs)
        else:
            raise ValueError(f"vec_env must be 'batch' or 'dummy', got {vec_env!r}")
        venv.seed(seed)
        if hp.get("normalize_reward"):
            venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=float(hp.get("gamma", 0.99)))
        if resume and ckpt.is_dir():
            model, venv, done, skipped = load_newest(PPO, ckpt, venv, off_policy=False, device="cpu")
            report_skipped(skipped)
            print(f"resuming from {done} steps", flush=True)
        else:
            model = PPO(hp.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=0, **ppo_kwargs)
            if hp.get("zero_init_actor"):
                zero_init_actor(model)
            write_json_atomic(
                out / "config.json",
                {
                    "algo": "ppo",
                    "env_id": "cc_rl/MultiSegmentArmAvoidResidual-v1",
                    "segments": segments,
                    "scenario": scenario,
                    "seed": seed,
                    "n_timesteps": steps,
                    "n_envs": n_envs,
                    "vec_env": vec_env,
                    "hyperparams": hp,
                    "command": command,
                },
            )
        callbacks = [
            BenchmarkEvalCallback(
                lambda: [make_env(segments, scenario) for _ in range(8)],
                validation_seeds(seed, eval_episodes),
                eval_freq,
                best_model_save_path=str(out),
                log_path=str(out),
            ),
            AtomicCheckpointCallback(max(1, save_freq // n_envs), ckpt, keep=2, replay_buffer=False),
        ]
        model.learn(total_timesteps=max(0, steps - int(model.num_timesteps)), callback=callbacks, reset_num_timesteps=False)
        save_atomic(model, out / "model.zip")
    finally:
        lock.release()
    return out


def _main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse

    from cc_rl.multi_segment.scenarios import SCENARIOS

    ap = argparse.ArgumentParser(prog="python -m cc_rl.multi_segment.train", description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=int, default=2)
    ap.add_argument("--scenario", default="random", choices=list(SCENARIOS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--eval-freq", type=int, default=100_000)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--save-freq", type=int, default=100_000)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--vec-env", default="batch", choices=["batch", "dummy"], help="the arms stepped together, or DummyVecEnv")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if not 2 <= args.segments <= 3:
        ap.error(f"--segments must be 2 or 3, got {args.segments}")
    for k in ("steps", "n_envs", "eval_freq", "eval_episodes", "save_freq"):
        if getattr(args, k) < 1:
            ap.error(f"--{k.replace('_', '-')} must be >= 1, got {getattr(args, k)}")
    try:
        out = train(
            Path(args.out), args.segments, args.scenario, args.seed, args.steps, args.n_envs, args.eval_freq,
            args.eval_episodes, args.save_freq, args.resume, "python -m cc_rl.multi_segment.train " + " ".join(argv or sys.argv[1:]),
            args.vec_env,
        )  # fmt: skip
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}/model.zip, best_model.zip, evaluations.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
