"""Learnability benchmark: can residual PPO on the batched SB3 adapter collide less than its base planner?

    python -m cc_rl.experiments.learnability                                  # residual PPO on `tuned`, 3 seeds x 3M steps
    python -m cc_rl.experiments.learnability --base paper --name base-paper   # an ablation: another base
    python -m cc_rl.experiments.learnability --steps 200000 --seeds 0 --episodes 50   # a quick look
    python -m cc_rl.experiments.learnability --algo ppo-lag --cost-limit 2 --name ppo-lag-limit2   # PPO-Lagrangian
    python -m cc_rl.experiments.learnability --algo sac --n-envs 16 -params gradient_steps:1 --name sac   # SAC, batched

Each seed is one ``python -m cc_rl.experiments.train`` run (the same code path as ``train.py``: its YAML
hyperparameters from ``configs/hyperparams/<algo>.yml``, its checkpoints, ``--resume`` when a run was
interrupted, skipped when finished), at most ``--parallel`` at a time, written under
``<root>/<name>/``. Then the validation-selected ``best_model.zip`` and the ``final_model.zip`` of
every seed, and the base planner alone (the residual env with a zero residual: exactly the base), are
evaluated on the same held-out TEST episodes (reset seeds of :func:`cc_rl.seeds.eval_seeds`, never
used for training or model selection) of the default v1 task: ``--env-kwargs`` change what a
configuration trains on, never what it is judged on. The report (printed, and ``<root>/<name>/report.json``,
written atomically) gives success and collision rates with 95 % bootstrap CIs per seed and pooled,
and whether the target holds: the pooled collision rate of the agents at most 3/4 of the base's, at
equal or better success.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from cc_rl.cli import UserError, run_cli
from cc_rl.experiments.run import ALGOS, BENCHMARK, LAGRANGIAN_ALGOS, SavedRun, TrainRun, parse_kv

#: Relative cut of the base's collision rate the target asks for.
TARGET_CUT = 0.25

#: Ablations of the default configuration (``--ablation NAME``): each changes one ingredient of the v1
#: task or of the agent and keeps the rest (name -> (what it tests, argument overrides)).
ABLATIONS: Dict[str, tuple] = {
    "no-penalty": (
        "reward: collisions neither end the episode nor pay (reward_mode constrained)",
        {"env_kwargs": ["reward_mode:constrained"]},
    ),
    "scale-0.5": ("authority: residual_scale 0.5 (v0's), the residual cannot reach every action", {"residual_scale": 0.5}),
    "base-paper": ("base: Table I's planner instead of the tuned one", {"base": "paper"}),
    "small-std": (
        "exploration: v0's initial log-std -1.6 instead of -1.0",
        {"hyperparams": ["policy_kwargs:{net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -1.6}"]},
    ),
    "gsde": (
        "exploration: gSDE (state-dependent noise held for 16 steps) instead of Gaussian noise",
        {
            "hyperparams": [
                "use_sde:True",
                "sde_sample_freq:16",
                "policy_kwargs:{net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -3.0}",
            ]
        },
    ),
    "raw-obs": (
        "observation: v0-like, in SI units, without the features derived from the estimate (cc_rl.experiments.ablation)",
        {"hyperparams": ["obs_ablation:raw"]},
    ),
    "small-net": (
        "networks: 64x64 (policy and value) instead of 256x256, about 5x the env steps per second",
        {"hyperparams": ["policy_kwargs:{net_arch: {pi: [64, 64], vf: [64, 64]}, log_std_init: -1.0}"]},
    ),
}


@dataclasses.dataclass
class Run:
    seed: int
    run_dir: Path
    log: Path
    proc: Optional[subprocess.Popen] = None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.experiments.learnability", description=__doc__.split("\n")[0])
    ap.add_argument("--name", default="residual-ppo-tuned", help="sub-folder of --root for this configuration")
    ap.add_argument("--root", default="runs/learnability", help="results root")
    ap.add_argument(
        "--algo",
        default="ppo",
        choices=list(ALGOS),
        help="ppo, ppo-lag / ppo-pid (PPO-Lagrangian, dual ascent / PID, trained on the constrained task), "
        "ppo-lstm (recurrent PPO), sac or td3 (their "
        "YAMLs; set --n-envs and gradient_steps for the batched adapter)",
    )
    ap.add_argument("--cost-limit", type=float, default=None, help="ppo-lag, ppo-pid: episode cost allowed (default: its YAML's)")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--base", default="tuned", help="base planner: paper, tuned, tip-only, mpc, mpc:KEY=VALUE... or a direct model .zip")
    ap.add_argument("--residual-scale", type=float, default=2.0)
    ap.add_argument("--steps", type=int, default=BENCHMARK.n_timesteps, help="env steps per seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-envs", type=int, default=BENCHMARK.n_envs, help="envs of the batched SB3 adapter")
    ap.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE", help="hyperparameter overrides (train.py's -params)"
    )
    ap.add_argument("--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help="more env kwargs (e.g. reward_mode:constrained)")
    ap.add_argument("--eval-freq", type=int, default=BENCHMARK.eval_freq, help="validation every N env steps (model selection)")
    ap.add_argument("--eval-episodes", type=int, default=BENCHMARK.eval_episodes, help="validation episodes")
    ap.add_argument("--episodes", type=int, default=500, help="test episodes of the final comparison")
    ap.add_argument("--parallel", type=int, default=2, help="training runs at a time")
    ap.add_argument("--eval-only", action="store_true", help="do not train: evaluate what the runs hold")
    ap.add_argument("--summarize", default=None, metavar="DIR", help="print a Markdown table of the reports (*.json) in DIR and exit")
    ap.add_argument(
        "--ablation",
        default=None,
        help=f"one of {list(ABLATIONS)}: the default configuration with one ingredient changed (named after it unless --name is given)",
    )
    return ap


def train_run(args: argparse.Namespace, seed: int, root: Path, resume: bool = False) -> TrainRun:
    """The train.py run of ``seed``: residual on ``--base`` at ``--residual-scale``, a checkpoint at every validation."""
    env_kwargs = {"base_planner": args.base, "residual_scale": args.residual_scale, **parse_kv(args.env_kwargs, "--env-kwargs")}
    return TrainRun(
        algo=args.algo,
        scenario=args.scenario,
        seed=seed,
        n_timesteps=args.steps,
        log_folder=str(root),
        n_envs=args.n_envs,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        save_freq=args.eval_freq,
        env_kwargs=env_kwargs,
        hyperparams=parse_kv(args.hyperparams, "-params"),
        cost_limit=args.cost_limit,
        resume=resume,
    )


def runs_of(args: argparse.Namespace, root: Path) -> List[Run]:
    """The run of every seed: its train.py folder under ``root`` and its log."""
    return [Run(s, train_run(args, s, root).run_dir, root / f"train_seed{s}.log") for s in args.seeds]


def train_all(args: argparse.Namespace, root: Path) -> List[Run]:
    """Train (or resume, or skip) every seed, ``--parallel`` at a time, with a progress line per run."""
    runs = runs_of(args, root)
    pending = [r for r in runs if not (r.run_dir / "final_model.zip").is_file()]
    for r in runs:
        if r not in pending:
            print(f"[learnability] seed {r.seed}: finished run found, not retrained ({r.run_dir})", flush=True)
    active: List[Run] = []
    t0 = time.time()
    while pending or active:
        while pending and len(active) < max(1, args.parallel):
            r = pending.pop(0)
            run = train_run(args, r.seed, root, resume=(r.run_dir / "config.json").is_file())
            cmd = [sys.executable, "-m", "cc_rl.experiments.train", *run.to_flags()]
            root.mkdir(parents=True, exist_ok=True)
            r.proc = subprocess.Popen(cmd, stdout=open(r.log, "a"), stderr=subprocess.STDOUT)
            print(
                f"[learnability] seed {r.seed}: {'resuming' if '--resume' in cmd else 'training'} -> {r.run_dir} (log {r.log})", flush=True
            )
            active.append(r)
        time.sleep(5.0)
        for r in list(active):
            assert r.proc is not None
            if r.proc.poll() is None:
                continue
            active.remove(r)
            if r.proc.returncode != 0:
                tail = r.log.read_text().strip().splitlines()[-1:] if r.log.is_file() else []
                raise UserError(f"training seed {r.seed} failed (exit {r.proc.returncode}): {tail[0] if tail else ''}; see {r.log}")
            print(f"[learnability] seed {r.seed}: done after {time.time() - t0:.0f} s", flush=True)
    return runs


def _rates(recs: Sequence[Dict[str, Any]], seed: int = 0) -> Dict[str, Any]:
    from cc_rl.metrics import bootstrap_ci

    out: Dict[str, Any] = {"episodes": len(recs)}
    for key, name in (("success", "success_rate"), ("collided", "collision_rate")):
        out[name] = bootstrap_ci(np.array([float(r[key]) for r in recs]), seed=seed)
    out["mean_min_clearance_m"] = float(np.mean([r["min_clearance_m"] for r in recs]))
    out["mean_return"] = float(np.mean([r["return"] for r in recs]))
    return out


def evaluate_all(args: argparse.Namespace, runs: List[Run]) -> Dict[str, Any]:
    """The base planner and every seed's best/final model on the same test episodes."""
    import gymnasium as gym

    import cc_rl
    from cc_rl.experiments.sb3 import algo_classes
    from cc_rl.policies import ZeroPolicy
    from cc_rl.rollout import run_episodes
    from cc_rl.seeds import eval_seeds

    seeds = eval_seeds(0, args.episodes)
    kw = dict(scenario=args.scenario, base_planner=args.base, residual_scale=args.residual_scale)
    envs = [gym.make(cc_rl.RESIDUAL_ENV_ID, **kw) for _ in range(16)]
    shape = envs[0].observation_space.shape
    assert shape is not None  # a Box
    dim = shape[0]
    t0 = time.time()
    base = run_episodes(envs, ZeroPolicy(dim), seeds)  # a zero residual is exactly the base planner
    report: Dict[str, Any] = {"base": _rates(base), "agents": {}}
    print(f"[learnability] base {args.base}: evaluated {len(seeds)} test episodes ({time.time() - t0:.0f} s)", flush=True)
    pooled: Dict[str, List[Dict[str, Any]]] = {"best": [], "final": []}
    report["env_steps"] = {}  # per seed, what its final model was trained for (not --steps: --eval-only trains nothing)
    for r in runs:
        cfg_path = r.run_dir / "config.json"
        saved = SavedRun.read(cfg_path) if cfg_path.is_file() else None
        ablation = saved.hyperparams.get("obs_ablation") if saved else None
        history = saved.history if saved else 1
        if saved and saved.final_num_timesteps is not None:
            report["env_steps"][f"seed{r.seed}"] = saved.final_num_timesteps
        run_envs: List[Any] = list(envs)
        if ablation is not None:  # the model was trained on the ablation's observation: test it on the same
            from cc_rl.experiments.ablation import RawObservation

            run_envs = [RawObservation(e) for e in envs]
        if history > 1:  # the model sees its last observations (train.py's history), built as evaluate.py does
            from cc_rl.experiments.history import ObservationHistory

            run_envs = [ObservationHistory(e, history) for e in run_envs]
        for which in ("best", "final"):
            p = r.run_dir / f"{which}_model.zip"
            if not p.is_file():
                continue
            model = algo_classes()[args.algo].load(str(p), device="cpu")
            if model.observation_space.shape != run_envs[0].observation_space.shape:
                want, have = model.observation_space.shape, run_envs[0].observation_space.shape
                raise UserError(f"{p} expects observations of shape {want}, the env gives {have}")
            recs = run_episodes(run_envs, model, seeds)
            pooled[which] += recs
            report["agents"][f"seed{r.seed}_{which}"] = _rates(recs)
            print(
                f"[learnability] seed {r.seed} {which}: success {np.mean([x['success'] for x in recs]):.3f}, "
                f"collision {np.mean([x['collided'] for x in recs]):.3f}",
                flush=True,
            )
    for which, recs in pooled.items():
        if recs:
            report[f"pooled_{which}"] = _rates(recs)
    for e in envs:
        e.close()
    return report


def _fmt(stat: Dict[str, float]) -> str:
    return f"{stat['mean']:.3f} [{stat['ci_low']:.3f}, {stat['ci_high']:.3f}]"


def verdict(report: Dict[str, Any], which: str = "best") -> Dict[str, Any]:
    """Does the pooled agent cut the base's collision rate by TARGET_CUT at equal or better success?"""
    b, a = report["base"], report.get(f"pooled_{which}")
    if a is None:
        return {"reached": False, "why": "no trained model"}
    cb, ca = b["collision_rate"]["mean"], a["collision_rate"]["mean"]
    cut = (cb - ca) / cb if cb > 0 else 0.0
    success_ok = a["success_rate"]["mean"] >= b["success_rate"]["mean"]
    return {"relative_collision_cut": cut, "success_not_worse": bool(success_ok), "reached": bool(cut >= TARGET_CUT and success_ok)}


def print_report(args: argparse.Namespace, report: Dict[str, Any]) -> None:
    trained = sorted(set(report.get("env_steps", {}).values()))
    steps = "-".join(f"{n:,}" for n in (trained[:1] + trained[-1:] if len(trained) > 1 else trained)) or "?"
    print(
        f"\nscenario {args.scenario}, base {args.base}, residual_scale {args.residual_scale}, {steps} env steps per seed, "
        f"{report['base']['episodes']} test episodes, 95 % bootstrap CIs"
    )
    print("| policy | success | collision | mean min clearance (mm) |\n|---|---|---|---|")
    rows = [(f"base `{args.base}` (zero residual)", report["base"])]
    rows += [(k, v) for k, v in report["agents"].items()]
    rows += [(f"all seeds, {w}", report[f"pooled_{w}"]) for w in ("best", "final") if f"pooled_{w}" in report]
    for name, st in rows:
        print(f"| {name} | {_fmt(st['success_rate'])} | {_fmt(st['collision_rate'])} | {1000 * st['mean_min_clearance_m']:.1f} |")
    for w in ("best", "final"):
        if f"pooled_{w}" in report:
            v = report[f"verdict_{w}"]
            print(
                f"target ({w} models): collision cut {100 * v['relative_collision_cut']:.0f} % (needs >= {100 * TARGET_CUT:.0f} %), "
                f"success not worse: {v['success_not_worse']} -> {'REACHED' if v['reached'] else 'NOT reached'}"
            )


def summarize(folder: Path) -> str:
    """A Markdown table of every ``*.json`` report in ``folder`` (the default configuration first)."""
    reps = []
    for p in sorted(Path(folder).glob("*.json")):
        try:
            r = json.loads(p.read_text())
            reps.append((p.stem, r))
        except ValueError:
            raise UserError(f"{p} is not a learnability report") from None
    if not reps:
        raise UserError(f"no learnability report (*.json) in {folder}")
    reps.sort(key=lambda x: (x[0].startswith("ablation-"), x[0]))
    lines = [
        "| configuration | what changes | seeds | base success | base collision | agent success | agent collision | collision "
        "cut | target |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in reps:
        ab = name[len("ablation-") :] if name.startswith("ablation-") else None
        what = ABLATIONS[ab][0] if ab in ABLATIONS else "the default (residual PPO, `tuned` base, scale 2, log-std -1)"
        a, b, v = r.get("pooled_best"), r["base"], r.get("verdict_best", {})
        if a is None:
            continue
        n_seeds = len([k for k in r["agents"] if k.endswith("_best")])
        lines.append(
            f"| `{name}` | {what} | {n_seeds} | {_fmt(b['success_rate'])} | {_fmt(b['collision_rate'])} | "
            f"{_fmt(a['success_rate'])} | {_fmt(a['collision_rate'])} | {100 * v.get('relative_collision_cut', 0):.0f} % | "
            f"{'reached' if v.get('reached') else 'not reached'} |"
        )
    return "\n".join(lines)


def apply_ablation(args: argparse.Namespace) -> None:
    """``--ablation NAME``: the default configuration with that ingredient changed (:data:`ABLATIONS`),
    named ``ablation-NAME`` unless ``--name`` is given; nothing without ``--ablation``."""
    if args.ablation is None:
        return
    if args.ablation not in ABLATIONS:
        raise UserError(f"unknown ablation {args.ablation!r}; valid: {list(ABLATIONS)}")
    for k, v in ABLATIONS[args.ablation][1].items():
        setattr(args, k, (getattr(args, k) or []) + v if isinstance(v, list) else v)
    if args.name == build_parser().get_default("name"):
        args.name = f"ablation-{args.ablation}"


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    from cc_rl.config import BASE_PLANNERS
    from cc_rl.experiments.sb3 import write_json_atomic
    from cc_rl.scenarios import SCENARIOS

    if args.summarize is not None:
        print(summarize(Path(args.summarize)))
        return 0
    apply_ablation(args)

    if args.scenario not in SCENARIOS:
        raise UserError(f"unknown scenario {args.scenario!r}; valid: {list(SCENARIOS)}")
    if args.cost_limit is not None and args.algo not in LAGRANGIAN_ALGOS:
        raise UserError("--cost-limit applies to --algo ppo-lag and ppo-pid only")
    from cc_rl.envs.policy_base import check_policy_base, is_policy_base

    if is_policy_base(args.base):
        try:
            check_policy_base(args.base)
        except ValueError as e:
            raise UserError(str(e)) from None
    elif args.base not in BASE_PLANNERS:
        raise UserError(
            f"unknown base planner {args.base!r}; valid: {list(BASE_PLANNERS)}, 'mpc', 'mpc:KEY=VALUE...' or a direct model .zip"
        )
    if not (args.residual_scale > 0 and np.isfinite(args.residual_scale)):
        raise UserError(f"--residual-scale must be a finite number > 0, got {args.residual_scale}")
    for name, v in (
        ("--steps", args.steps),
        ("--n-envs", args.n_envs),
        ("--episodes", args.episodes),
        ("--eval-episodes", args.eval_episodes),
    ):
        if v < 1:
            raise UserError(f"{name} must be >= 1, got {v}")
    root = Path(args.root) / args.name
    runs = runs_of(args, root) if args.eval_only else train_all(args, root)
    report = evaluate_all(args, runs)
    for w in ("best", "final"):
        if f"pooled_{w}" in report:
            report[f"verdict_{w}"] = verdict(report, w)
    report["command"] = "python -m cc_rl.experiments.learnability " + " ".join(argv)
    report["config"] = {k: v for k, v in vars(args).items()}
    write_json_atomic(root / "report.json", report)
    print_report(args, report)
    print(f"\nwrote {root / 'report.json'}")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
