"""Does hindsight experience replay help? SAC with and without HER on the goal-conditioned task.

``python -m cc_rl.experiments.her --scenario paper-tip --steps 20000 --seeds 0,1 --out runs/her`` trains, per
seed, SAC on ``cc_rl/TendonArmAvoidGoal-v1`` twice with the same hyperparameters (:data:`SAC_KWARGS`),
once with SB3's ``HerReplayBuffer`` (4 future goals per transition) and once with the plain replay
buffer, and judges both on the benchmark's test episodes of the scenario (``cc_rl.seeds.eval_seeds``,
the task env, the true arm: success and collision rates, the task's own return). A run whose
``model.zip`` exists is not trained again (``--resume`` semantics by default: rerun the command to
finish an interrupted comparison); ``report.json`` and ``report.md`` are rewritten atomically after
every run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl import GOAL_ENV_ID
from cc_rl.cli import UserError, run_cli, write_atomic, write_text_atomic

#: SAC's settings in both arms of the comparison (SB3's defaults otherwise); learning starts after a
#: few whole episodes, as HER's buffer samples only from finished ones.
SAC_KWARGS: Dict[str, Any] = dict(learning_starts=2000, batch_size=256, buffer_size=200_000, policy_kwargs=dict(net_arch=[256, 256]))
#: HER's settings (SB3's defaults, with the step infos kept: the reward's effort and collision terms).
HER_KWARGS: Dict[str, Any] = dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True)
VARIANTS = ("sac+her", "sac")


class GoalPolicy:
    """A policy trained on the goal env, run on the task env's (Box) observations: the dict is built
    from the observation as the goal env builds it (SB3 ``predict`` signature, batches or one)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, Any]:
        from cc_rl.envs.goal import goal_observation

        return self.model.predict(goal_observation(np.asarray(observation, dtype=np.float32)), deterministic=deterministic)


def train_variant(variant: str, scenario: str, seed: int, steps: int, folder: Path, log: Any = print) -> Path:
    """Train one arm of the comparison into ``folder/model.zip`` (written atomically); returns its path.
    ``log`` gets a progress line every 10 % of ``steps``."""
    import gymnasium as gym
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.every, self.c0 = max(1, steps // 10), time.process_time()

        def _on_step(self) -> bool:
            if self.num_timesteps % self.every == 0:
                log(f"[her] {variant} seed {seed}: {self.num_timesteps}/{steps} steps ({time.process_time() - self.c0:.0f} s CPU)")
            return True

    from cc_rl.seeds import check_train_seed

    env = gym.make(GOAL_ENV_ID, scenario=scenario)
    her: Dict[str, Any] = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(HER_KWARGS)) if variant == "sac+her" else {}
    model = SAC("MultiInputPolicy", env, seed=check_train_seed(seed), verbose=0, **SAC_KWARGS, **her)
    model.learn(steps, callback=Progress())
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "model.zip"
    write_atomic(path, lambda tmp: model.save(tmp))
    env.close()
    return path


def judge(model_path: Path, scenario: str, episodes: int, eval_seed: int = 0) -> Dict[str, float]:
    """Success rate, collision rate and mean return (the task's reward) of a saved goal-env SAC on the
    scenario's test episodes, run on the task env (8 in lockstep)."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    from cc_rl import ENV_ID
    from cc_rl.experiments.dagger import validate
    from cc_rl.seeds import eval_seeds

    goal_env = gym.make(GOAL_ENV_ID, scenario=scenario)  # SB3 loads a HER model only with its env
    model = SAC.load(str(model_path), env=goal_env, device="cpu")
    envs = [gym.make(ENV_ID, scenario=scenario) for _ in range(min(8, episodes))]
    summary = validate(envs, GoalPolicy(model), eval_seeds(eval_seed, episodes))
    for e in [goal_env, *envs]:
        e.close()
    return {**summary, "episodes": int(summary["episodes"])}


def _report_md(rep: Dict[str, Any]) -> str:
    lines = [
        f"# SAC with and without HER on `{rep['scenario']}` (goal-conditioned task)",
        "",
        f"`{rep['command']}`: {rep['steps']} env steps per run, judged on {rep['episodes']} test episodes per run "
        "(the task env, the true arm).",
        "",
        "| variant | seed | success | collision | return | train CPU (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rep["runs"]:
        lines.append(
            f"| {r['variant']} | {r['seed']} | {r['success_rate']:.2f} | {r['collision_rate']:.2f} | {r['mean_return']:.1f} | "
            f"{r['train_cpu_s']:.0f} |"
        )
    lines += ["", "| variant | seeds | mean success | mean collision |", "|---|---|---|---|"]
    for v, s in rep["summary"].items():
        lines.append(f"| {v} | {s['seeds']} | {s['success_rate']:.2f} | {s['collision_rate']:.2f} |")
    return "\n".join(lines) + "\n"


def compare(scenario: str, seeds: Sequence[int], steps: int, episodes: int, out: Path, command: str, log: Any = print) -> Dict[str, Any]:
    """The comparison of the module docstring; returns the report it writes."""
    out.mkdir(parents=True, exist_ok=True)
    rep: Dict[str, Any] = {"command": command, "scenario": scenario, "steps": steps, "episodes": episodes, "runs": [], "summary": {}}
    old = out / "report.json"
    done: Dict[Tuple[str, int], Dict[str, Any]] = {}
    if old.exists():
        prev = json.loads(old.read_text())
        if (prev.get("scenario"), prev.get("steps")) == (scenario, steps):
            done = {(r["variant"], r["seed"]): r for r in prev["runs"]}
    for seed in seeds:
        for variant in VARIANTS:
            folder = out / f"{variant}_seed{seed}"
            if (variant, seed) in done and (folder / "model.zip").exists():
                run = done[(variant, seed)]
                log(f"[her] {variant} seed {seed}: kept from {folder}")
            else:
                c0, t0 = time.process_time(), time.time()
                log(f"[her] {variant} seed {seed}: training {steps} steps on {scenario} ...")
                path = train_variant(variant, scenario, seed, steps, folder, log)
                cpu = time.process_time() - c0
                run = {
                    "variant": variant,
                    "seed": seed,
                    "train_cpu_s": cpu,
                    "train_wall_s": time.time() - t0,
                    **judge(path, scenario, episodes),
                }
                log(
                    f"[her] {variant} seed {seed}: success {run['success_rate']:.2f} collision {run['collision_rate']:.2f} "
                    f"({cpu:.0f} s CPU)"
                )
            rep["runs"].append(run)
            runs = rep["runs"]
            rep["summary"] = {
                v: {
                    "seeds": len([r for r in runs if r["variant"] == v]),
                    "success_rate": float(np.mean([r["success_rate"] for r in runs if r["variant"] == v])),
                    "collision_rate": float(np.mean([r["collision_rate"] for r in runs if r["variant"] == v])),
                }
                for v in VARIANTS
                if any(r["variant"] == v for r in runs)
            }
            write_text_atomic(old, json.dumps(rep, indent=1) + "\n")
            write_text_atomic(out / "report.md", _report_md(rep))
    return rep


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.experiments.her", description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument("--scenario", default="paper-tip", help="scenario name")
    ap.add_argument("--seeds", default="0", help="comma list of training seeds")
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per run")
    ap.add_argument("--episodes", type=int, default=100, help="test episodes per run")
    ap.add_argument("--out", default="runs/her", help="folder of the runs and the report")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch threads (1: SAC's small updates gain nothing from more)")
    return ap


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    from cc_rl.scenarios import SCENARIOS
    from cc_rl.seeds import TRAIN_SEED_LIMIT

    if args.scenario not in SCENARIOS:
        raise UserError(f"unknown scenario {args.scenario!r}; valid: {list(SCENARIOS)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--seeds must be a comma list of ints, got {args.seeds!r}") from None
    if not seeds or any(not 0 <= s < TRAIN_SEED_LIMIT for s in seeds):
        raise UserError(f"--seeds must be ints in [0, {TRAIN_SEED_LIMIT}), got {args.seeds!r}")
    for flag, v in (("--steps", args.steps), ("--episodes", args.episodes)):
        if v < 1:
            raise UserError(f"{flag} must be >= 1, got {v}")
    if args.torch_threads < 1:
        raise UserError(f"--torch-threads must be >= 1, got {args.torch_threads}")
    import torch

    torch.set_num_threads(args.torch_threads)
    command = "python -m cc_rl.experiments.her " + " ".join(argv)
    compare(args.scenario, seeds, args.steps, args.episodes, Path(args.out), command, log=lambda m: print(m, flush=True))
    print(f"wrote {Path(args.out) / 'report.md'}")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
