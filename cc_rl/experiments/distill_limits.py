"""What limits a DAgger student (:mod:`cc_rl.experiments.dagger`): three measurements, each a candidate answer.

1. **The teacher's own noise** (:func:`label_consistency`). ``searches`` copies of a sampling teacher
   (``mpc:seed=k``: the same MPC, other random draws) label the states of the student's own
   rollouts, each copy carrying its own plan along the same states. The variance between their labels
   is the part of a label no student can predict from the states (the mean-squared-error floor of
   the fit); the student's error against their mean is what it misses of the teacher's decision.
   Both per band of the estimated clearance (the observation's), because the near states decide
   collisions.
2. **Whether the label a regression learns is safe** (:func:`mean_teacher_rates`). A mean-squared
   error fit learns the mean of the label distribution. If the teacher's decisions were multimodal (pass
   left or right of a sphere), their mean would steer into it. The policy that applies the mean of
   ``searches`` independent searches at every step is run on the validation seeds beside one search.
3. **Generalisation across episodes** (:func:`held_out_fit`). A fresh student is fitted on 80 % of a
   DAgger run's aggregated episodes (``dataset.npz``), and its loss on the other 20 % (whole episodes,
   never seen) is recorded per epoch beside its training loss.

    python -m cc_rl.experiments.distill_limits --student baselines/models-dagger/dagger-mpc_random_seed0/model.zip \\
        --dataset runs/dagger-mpc/dagger/random_direct_seed0/dataset.npz --out baselines/comparison/dagger/limits

writes ``limits.json`` and ``limits.md`` into ``--out`` (atomically).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from cc_rl import ENV_ID
from cc_rl.cli import UserError, run_cli, write_text_atomic

#: Bands of the estimated clearance (m) the label measurements are split into.
CLEARANCE_BANDS_M = (-np.inf, 0.0, 0.01, 0.02, 0.05, 0.1, np.inf)


def seeded_variants(teacher: str, searches: int) -> List[str]:
    """``searches`` names of the same sampling teacher with other random draws: ``mpc``, ``mpc:seed=1``, ...
    (a variant's other overrides kept); ValueError for a teacher that does not sample."""
    if searches < 1:
        raise ValueError(f"searches must be >= 1, got {searches}")
    if teacher.split(":")[0] not in ("mpc", "mpc-oracle"):
        raise ValueError(f"teacher {teacher!r} does not sample (only mpc and mpc-oracle variants have random draws)")
    if any(p.startswith("seed=") for p in teacher.split(":")[1:]):
        raise ValueError(f"teacher {teacher!r} sets its seed; give it without seed=")
    return [teacher if k == 0 else f"{teacher}:seed={k}" for k in range(searches)]


class MeanOfPolicies:
    """The mean of several policies' actions at every step (SB3 ``predict``; each keeps its own state)."""

    def __init__(self, policies: Sequence[Any]) -> None:
        from cc_rl.rollout import takes_episode_start

        self.policies = list(policies)
        self._starts = [takes_episode_start(p) for p in self.policies]
        self.privileged = any(getattr(p, "privileged", False) for p in self.policies)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> Any:
        acts = [
            np.asarray(p.predict(observation, deterministic=True, **({"episode_start": episode_start} if s else {}))[0], dtype=np.float64)
            for p, s in zip(self.policies, self._starts)
        ]
        return np.mean(acts, axis=0).astype(np.float32), None


def _bands(clearance: np.ndarray) -> List[tuple]:
    edges = CLEARANCE_BANDS_M
    return [(lo, hi, (clearance >= lo) & (clearance < hi)) for lo, hi in zip(edges[:-1], edges[1:])]


def label_consistency(
    student: Any, teachers: Sequence[Any], envs: Sequence[Any], seeds: Sequence[int], rng: np.random.Generator
) -> Dict[str, Any]:
    """The student's own rollouts (``beta = 0``) from ``seeds``, each state labelled by every teacher
    (each built on ``envs``, row ``i`` env ``i``); returns per clearance band and overall: labels, the
    teachers' label variance (unbiased, mean over the 3 entries; NaN for one teacher), the student's
    mean-squared error against the teachers' mean label, and the mean label's own share of the noise
    (variance / number of teachers, which that error includes)."""
    from cc_rl.envs.layout import estimated_clearance_m
    from cc_rl.experiments.dagger import collect
    from cc_rl.rollout import env_info

    first = None
    labels = []
    for t in teachers:
        obs, lab, _, _ = collect(envs, student, t, seeds, 0.0, np.random.default_rng(rng.integers(2**63)))
        if first is not None and not np.array_equal(obs, first):
            raise AssertionError("the student's rollouts differ between teachers: it must be deterministic")
        first = obs
        labels.append(lab)
    assert first is not None
    L = np.stack(labels)  # (teachers, n, 3)
    pred = np.asarray(student.predict(first, deterministic=True)[0], dtype=np.float32).reshape(L.shape[1:])
    clearance = estimated_clearance_m(first, env_info(envs[0]).max_obstacles)
    k = len(teachers)

    def row(mask: np.ndarray) -> Dict[str, float]:
        n = int(mask.sum())
        var = float(L[:, mask].var(axis=0, ddof=1).mean()) if k > 1 and n else float("nan")
        return {
            "labels": n,
            "teacher_variance": var,
            "student_mse_vs_mean_label": float(((pred[mask] - L[:, mask].mean(axis=0)) ** 2).mean()) if n else float("nan"),
            "mean_label_noise": var / k if k > 1 else float("nan"),
        }

    return {
        "teachers": k,
        "all": row(np.ones(len(first), dtype=bool)),
        "bands": [{"clearance_m": [lo, hi], **row(m)} for lo, hi, m in _bands(clearance)],
    }


def mean_teacher_rates(teacher_names: Sequence[str], envs: Sequence[Any], seeds: Sequence[int]) -> Dict[str, Dict[str, float]]:
    """Success and collision rates on ``seeds`` of the first teacher alone and of the mean of all."""
    from cc_rl.experiments.dagger import validate
    from cc_rl.policies import make_policy

    out = {}
    for label, names in (("one search", teacher_names[:1]), (f"mean of {len(teacher_names)} searches", teacher_names)):
        c0 = time.process_time()
        pol = MeanOfPolicies([make_policy(n, env=envs[0], envs=list(envs)) for n in names])
        out[label] = {**validate(envs, pol, seeds), "cpu_s": time.process_time() - c0}
    return out


def held_out_fit(
    dataset: Path, net_arch: Sequence[int], epochs: int, seed: int = 0, held_out: float = 0.2, batch_size: int = 256, lr: float = 1e-3
) -> Dict[str, Any]:
    """A fresh MLP student (as :mod:`cc_rl.experiments.dagger` builds it) fitted on ``1 - held_out`` of the episodes
    of ``dataset`` (a DAgger run's ``dataset.npz``, with episode ids), and its mean-squared error per
    epoch on those and on the held-out episodes."""
    import gymnasium as gym
    import torch as th
    from stable_baselines3 import PPO

    from cc_rl.experiments.dagger import fit, student_mean

    try:
        data = np.load(dataset)
        obs, labels, episode = data["obs"], data["labels"], data["episode"]
    except (OSError, KeyError, ValueError) as e:
        raise UserError(f"--dataset {dataset}: not a DAgger data set with episode ids (obs, labels, episode): {e}") from None
    if len(episode) and episode.min() < 0:
        raise UserError(f"--dataset {dataset}: labels without an episode id (a data set from before the ids): rerun its DAgger command")
    rng = np.random.default_rng(seed)
    eps = np.unique(episode)
    if len(eps) < 5:
        raise UserError(f"--dataset {dataset}: {len(eps)} episodes; at least 5 are needed to hold some out")
    out_eps = rng.choice(eps, size=max(1, int(round(held_out * len(eps)))), replace=False)
    test = np.isin(episode, out_eps)
    th.manual_seed(seed)
    env = gym.make(ENV_ID)
    if env.observation_space.shape != obs.shape[1:]:
        raise UserError(f"--dataset {dataset}: observations of shape {obs.shape[1:]}, {ENV_ID} gives {env.observation_space.shape}")
    kw = dict(net_arch=dict(pi=list(net_arch), vf=list(net_arch)), log_std_init=-1.0)
    model = PPO("MlpPolicy", env, policy_kwargs=kw, seed=seed, device="cpu", verbose=0)

    def mse(mask: np.ndarray) -> float:
        with th.no_grad():
            m = th.clamp(student_mean(model.policy, th.as_tensor(obs[mask])), -1.0, 1.0)
            return float(((m - th.as_tensor(labels[mask])) ** 2).mean())

    curve: List[Dict[str, float]] = []
    # one fit of ``epochs`` epochs, as cc_rl.experiments.dagger fits (one Adam throughout), scored after each
    fit(
        model.policy,
        obs[~test],
        labels[~test],
        epochs,
        batch_size,
        lr,
        rng,
        on_epoch=lambda e: curve.append({"epoch": e, "train": mse(~test), "held_out": mse(test)}),
    )
    return {
        "dataset": str(dataset),
        "labels": int(len(obs)),
        "episodes": int(len(eps)),
        "held_out_episodes": int(len(out_eps)),
        "net_arch": list(net_arch),
        # the held-out error of the best constant: what a student that learned nothing would score
        "held_out_label_variance": float(labels[test].var(axis=0).mean()),
        "curve": curve,
    }


def _fmt(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.3f}"


def report_markdown(res: Dict[str, Any]) -> str:
    lines = ["# What limits the DAgger student", "", f"`{res['command']}`", ""]
    if "consistency" in res:
        c = res["consistency"]
        lines += [
            f"## 1. The teacher's noise, on the student's own states ({c['teachers']} searches of `{res['teacher']}`)",
            "",
            "| estimated clearance, m | labels | teacher label variance | student's MSE to the mean label | of it, the mean's noise |",
            "|---|---|---|---|---|",
        ]
        for b in [*c["bands"], {"clearance_m": ["all", ""], **c["all"]}]:
            lo, hi = b["clearance_m"]
            band = "all" if lo == "all" else f"[{lo:g}, {hi:g})"
            if b["labels"]:
                keys = ("teacher_variance", "student_mse_vs_mean_label", "mean_label_noise")
                cells = [band, str(b["labels"])] + [_fmt(b[k]) for k in keys]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if "mean_teacher" in res:
        lines += ["## 2. The mean of the teacher's decisions, in closed loop (validation seeds)", ""]
        lines += ["| policy | episodes | success | collision |", "|---|---|---|---|"]
        for k, v in res["mean_teacher"].items():
            lines.append(f"| {k} | {v['episodes']:.0f} | {v['success_rate']:.2f} | {v['collision_rate']:.2f} |")
        lines.append("")
    if "held_out" in res:
        h = res["held_out"]
        lines += [
            f"## 3. A fresh {'x'.join(map(str, h['net_arch']))} student fitted on {h['episodes'] - h['held_out_episodes']} episodes, "
            f"{h['held_out_episodes']} held out ({h['labels']} labels)",
            "",
            f"(the held-out labels' variance, the error of a student that learned nothing: {h['held_out_label_variance']:.4f})",
            "",
            "| epoch | train MSE | held-out MSE |",
            "|---|---|---|",
        ]
        lines += [f"| {r['epoch']} | {r['train']:.4f} | {r['held_out']:.4f} |" for r in h["curve"]]
        lines.append("")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.experiments.distill_limits", description="Measure what limits a DAgger student.")
    ap.add_argument(
        "--student", help="a cc_rl.experiments.dagger student (.zip): sections 1 (its own states, labelled by the teacher's searches)"
    )
    ap.add_argument("--teacher", default="mpc", help="the sampling teacher (mpc, mpc-oracle or a variant)")
    ap.add_argument("--searches", type=int, default=4, help="independent searches of the teacher")
    ap.add_argument("--episodes", type=int, default=32, help="student rollouts labelled in section 1 (training seeds 500000+)")
    ap.add_argument("--validation-episodes", type=int, default=100, help="section 2: episodes of one search and of the mean (0: skip)")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--dataset", help="a DAgger run's dataset.npz: section 3 (held-out episodes)")
    ap.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--out", required=True, help="folder for limits.json and limits.md")
    return ap


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    import gymnasium as gym
    import torch as th

    import cc_rl  # noqa: F401  (registers the env ids)
    from cc_rl.scenarios import SCENARIOS
    from cc_rl.seeds import validation_seeds

    th.set_num_threads(1)
    if args.scenario not in SCENARIOS:
        raise UserError(f"--scenario: unknown scenario {args.scenario!r}; valid: {list(SCENARIOS)}")
    for name in ("episodes", "n_envs", "epochs"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.validation_episodes < 0:
        raise UserError(f"--validation-episodes must be >= 0, got {args.validation_episodes}")
    try:
        names = seeded_variants(args.teacher, args.searches)
    except ValueError as e:
        raise UserError(f"--teacher: {e}") from None
    if args.student is None and args.dataset is None and args.validation_episodes == 0:
        raise UserError("nothing to measure: give --student, --dataset or --validation-episodes > 0")
    student = None
    if args.student is not None:
        from cc_rl.experiments.evaluate import load_model, model_spec

        spec = model_spec(args.student)
        if spec.name != "dagger" or spec.env_id != ENV_ID or int(spec.meta.get("history", 1)) != 1:
            raise UserError(
                f"--student {args.student}: a feed-forward cc_rl.experiments.dagger student of one observation on {ENV_ID} is needed, "
                f"got {spec.name} with history {spec.meta.get('history', 1)}"
            )
        student = load_model(spec)
    if args.dataset is not None and not Path(args.dataset).is_file():
        raise UserError(f"--dataset {args.dataset}: no such file")
    out = Path(args.out)
    res: Dict[str, Any] = {"command": "python -m cc_rl.experiments.distill_limits " + " ".join(argv), "teacher": args.teacher}
    res["scenario"] = args.scenario
    envs = [gym.make(ENV_ID, scenario=args.scenario) for _ in range(args.n_envs)]
    if student is not None:
        from cc_rl.policies import make_policy

        print(f"distill_limits: 1. {args.episodes} student rollouts labelled by {args.searches} searches", file=sys.stderr, flush=True)
        teachers = [make_policy(n, env=envs[0], envs=envs) for n in names]
        seeds = list(range(500_000, 500_000 + args.episodes))  # training seeds no published run used
        res["consistency"] = label_consistency(student, teachers, envs, seeds, np.random.default_rng(0))
    if args.validation_episodes:
        n = args.validation_episodes
        print(f"distill_limits: 2. one search and the mean of {args.searches} on {n} validation episodes", file=sys.stderr, flush=True)
        res["mean_teacher"] = mean_teacher_rates(names, envs, validation_seeds(0, args.validation_episodes))
    if args.dataset is not None:
        print(f"distill_limits: 3. held-out episodes of {args.dataset}", file=sys.stderr, flush=True)
        res["held_out"] = held_out_fit(Path(args.dataset), args.net_arch, args.epochs)
    out.mkdir(parents=True, exist_ok=True)
    from cc_rl.experiments.sb3 import write_json_atomic

    write_json_atomic(out / "limits.json", res)
    md = report_markdown(res)
    write_text_atomic(out / "limits.md", md)
    print(md)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
