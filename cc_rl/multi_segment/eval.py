"""The planners of the multi-segment arm on its test episodes: one row per episode, the rliable summary.

``python -m cc_rl.multi_segment.eval --segments 2 --out DIR`` runs every policy of
:data:`cc_rl.multi_segment.policies.POLICIES` on the test episodes (the reset seeds of
:func:`cc_rl.seeds.eval_seeds`) of every multi-segment scenario, judged on the true body, and writes
``DIR/episodes.csv`` (one row per episode) and ``DIR/summary.md`` (success and collision rates with
95 % CIs, rliable's stratified bootstrap), each atomically. ``--models`` adds trained residual agents
(:mod:`cc_rl.multi_segment.train`'s zips; the seeds of one configuration pool into one row). Cells (policy x scenario) run in
``--workers`` processes; each prints a line when it is done.
"""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: The columns of episodes.csv (those cc_rl.experiments.stats reads, and the episode's return, cost and errors).
COLUMNS = (
    "policy",
    "scenario",
    "episode",
    "seed",
    "success",
    "collided",
    "min_clearance_m",
    "return",
    "cost",
    "length",
    "final_tip_error_m",
)


def model_config(path: str) -> Dict[str, Any]:
    """The ``config.json`` beside a trained agent's zip (its ``scenario``, ``seed`` and ``segments``
    checked); ValueError if it is not one of :mod:`cc_rl.multi_segment.train`."""
    try:
        cfg = json.loads((Path(path).parent / "config.json").read_text())
        cfg["seed"], cfg["segments"], cfg["scenario"] = int(cfg["seed"]), int(cfg["segments"]), str(cfg["scenario"])
        return cfg
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a model of cc_rl.multi_segment.train (its config.json: {type(e).__name__}: {e})") from None


def model_label(path: str) -> str:
    """The label of a trained agent's zip: ``ppo-residual[<training scenario>,s<seed>,<zip stem>]``
    (:func:`cc_rl.experiments.stats.group_of` pools its seeds); ValueError as :func:`model_config`."""
    cfg = model_config(path)
    return f"ppo-residual[{cfg['scenario']},s{cfg['seed']},{Path(path).stem}]"


def make_env_policy(policy: str, segments: int, scenario: str, **env_kwargs: Any) -> Tuple[Any, Any, str]:
    """``(env, policy, label)`` for a policy name (:data:`cc_rl.multi_segment.policies.POLICIES`, on
    the direct env) or ``model:<zip>`` (a trained agent, on the residual env; ValueError if it expects
    another observation)."""
    from cc_rl.envs.multi_segment_arm import MultiSegmentArmAvoidEnv, MultiSegmentArmAvoidResidualEnv
    from cc_rl.multi_segment.policies import make_policy

    if not policy.startswith("model:"):
        env = MultiSegmentArmAvoidEnv(segments=segments, scenario=scenario, **env_kwargs)
        return env, make_policy(policy, env), policy
    from stable_baselines3 import PPO

    path = policy[len("model:") :]
    label = model_label(path)
    renv = MultiSegmentArmAvoidResidualEnv(segments=segments, scenario=scenario, **env_kwargs)
    pol = PPO.load(path, device="cpu")
    if pol.observation_space.shape != renv.observation_space.shape:
        raise ValueError(
            f"{path} expects observations of shape {pol.observation_space.shape}; this arm gives {renv.observation_space.shape}"
        )
    return renv, pol, label


def run_cell(policy: str, scenario: str, segments: int, seeds: Sequence[int], reward_mode: str = "penalty") -> List[Dict[str, Any]]:
    """The episodes of one policy (a name of :data:`cc_rl.multi_segment.policies.POLICIES`, or
    ``model:<zip>``) on one scenario: a row per reset seed (:data:`COLUMNS`)."""
    env, pol, label = make_env_policy(policy, segments, scenario, reward_mode=reward_mode)
    rows = []
    for i, seed in enumerate(seeds):
        obs, info = env.reset(seed=int(seed))
        ret, cost, n, start, min_clr = 0.0, 0.0, 0, True, float(info["clearance_m"])
        while True:
            action, _ = pol.predict(obs, episode_start=np.array([start]), deterministic=True)
            start = False
            obs, reward, terminated, truncated, info = env.step(action)
            ret, cost, n = ret + reward, cost + float(info["cost"]), n + 1
            min_clr = min(min_clr, float(info["clearance_m"]))
            if terminated or truncated:
                break
        rows.append(
            {
                "policy": label,
                "scenario": scenario,
                "episode": i,
                "seed": int(seed),
                "success": float(bool(info["is_success"])),
                "collided": float(bool(info["ever_collided"])),
                "min_clearance_m": min_clr,
                "return": ret,
                "cost": cost,
                "length": n,
                "final_tip_error_m": float(info["tip_error_m"]),
            }
        )
    return rows


def write_clip(path: Path, policies: Sequence[str], segments: int, scenario: str, episode: int, seed: int = 0, every: int = 2) -> None:
    """A GIF of ``policies`` (names or ``model:<zip>``) side by side on test episode ``episode`` of
    ``scenario`` (the env's frames: true body, estimate, PSPs, spheres, goal), every ``every``-th step."""
    from cc_rl.experiments.evaluate.media import save_gif, side_by_side_frame
    from cc_rl.seeds import eval_seeds

    envs, pols, labels = (list(x) for x in zip(*[make_env_policy(p, segments, scenario, render_mode="rgb_array") for p in policies]))
    s = eval_seeds(seed, episode + 1)[episode]
    obs = [e.reset(seed=s)[0] for e in envs]
    done, last, frames, t = [False] * len(envs), [e.render() for e in envs], [], 0
    while not all(done):
        for i, (e, pol) in enumerate(zip(envs, pols)):
            if not done[i]:
                a, _ = pol.predict(obs[i], episode_start=np.array([t == 0]), deterministic=True)
                obs[i], _, term, trunc, _ = e.step(a)
                done[i], last[i] = bool(term or trunc), e.render()
        if t % every == 0 or all(done):
            frames.append(side_by_side_frame(last, labels, f"{segments} segments, {scenario} (reset seed {s})"))
        t += 1
    for e in envs:
        e.close()
    save_gif(path, frames, int(round(1000 * every * envs[0].arm.dt_s)))


def _cell(args: tuple) -> tuple:
    t0, c0 = time.perf_counter(), time.process_time()
    rows = run_cell(*args)
    return args[0], args[1], rows, time.perf_counter() - t0, time.process_time() - c0


def summary_markdown(rows: Sequence[Dict[str, Any]], scenarios: Sequence[str], segments: int, seed: int) -> str:
    """Success / collision rates with rliable CIs, one row per policy group (a trained agent's seeds
    pooled) and a column per scenario."""
    from cc_rl.experiments.stats import rliable_summary

    labels = list(dict.fromkeys(r["policy"] for r in rows))
    rl = rliable_summary([{k: str(v) for k, v in r.items()} for r in rows], labels, list(scenarios), reps=2000, seed=seed)
    n = len(rows) // max(1, len(labels) * len(scenarios))
    lines = [
        f"Success / collision rate on the {segments}-segment arm (cc_rl/MultiSegmentArmAvoid-v1, a tracker at every "
        f"segment end), {n} test episodes per policy and scenario: mean [95 % CI] (rliable, stratified bootstrap).",
        "",
        "| policy | seeds | " + " | ".join(scenarios) + " |",
        "|---|---|" + "---|" * len(scenarios),
    ]
    for p in rl:
        cells = []
        for sc in scenarios:
            s, c = rl[p][sc]["success"]["mean"], rl[p][sc]["collision_free"]["mean"]
            cells.append(
                f"{s['value']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}] / "
                f"{1 - c['value']:.2f} [{1 - c['ci_high']:.2f}, {1 - c['ci_low']:.2f}]"
            )
        lines.append(f"| {p} | {len(rl[p][scenarios[0]]['seeds'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse

    from cc_rl.cli import write_text_atomic
    from cc_rl.multi_segment.policies import POLICIES
    from cc_rl.multi_segment.scenarios import SCENARIOS
    from cc_rl.seeds import eval_seeds

    ap = argparse.ArgumentParser(prog="python -m cc_rl.multi_segment.eval", description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=int, default=2)
    ap.add_argument("--policies", default=",".join(POLICIES), help="planners (comma list); '' for none")
    ap.add_argument("--models", default="", help="trained residual agents' zips (comma list)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed: the test episodes' reset seeds")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--clip", default=None, metavar="SCENARIO:EPISODE", help="also a GIF of every policy side by side on that test episode")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    policies = [p for p in args.policies.split(",") if p]
    scenarios = [s for s in args.scenarios.split(",") if s]
    models = [m for m in args.models.split(",") if m]
    if not (policies or models):
        ap.error("nothing to evaluate: give --policies, --models or both")
    bad = [p for p in policies if p not in POLICIES] + [s for s in scenarios if s not in SCENARIOS]
    if bad or not scenarios:
        ap.error(f"unknown policy or scenario {bad}; policies: {list(POLICIES)}, scenarios: {list(SCENARIOS)}")
    if not 2 <= args.segments <= 3:
        ap.error(f"--segments must be 2 or 3, got {args.segments}")
    if args.episodes < 1 or args.workers < 1:
        ap.error("--episodes and --workers must be >= 1")
    if args.clip:
        sc, _, ep = args.clip.partition(":")
        if sc not in SCENARIOS or not (ep or "0").isdigit():
            ap.error(f"--clip must be SCENARIO:EPISODE with a scenario of {list(SCENARIOS)}, got {args.clip!r}")
    for m in models:
        if not Path(m).is_file():
            ap.error(f"model {m} not found")
        try:
            trained = model_config(m)["segments"]
        except ValueError as e:
            ap.error(str(e))
        if trained != args.segments:
            ap.error(f"model {m} was trained on an arm of {trained} segments, not {args.segments}")
    seeds = eval_seeds(args.seed, args.episodes)
    cells = [(p, s, args.segments, seeds) for p in policies + [f"model:{m}" for m in models] for s in scenarios]
    done: Dict[tuple, List[Dict[str, Any]]] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for p, s, rows, wall, cpu in pool.map(_cell, cells):
            done[(p, s)] = rows
            print(f"[{len(done)}/{len(cells)}] {p} on {s}: {len(rows)} episodes in {wall:.0f} s ({cpu:.0f} s CPU)", flush=True)
    rows = [r for c in cells for r in done[(c[0], c[1])]]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(out / "episodes.csv", buf.getvalue())
    md = summary_markdown(rows, scenarios, args.segments, args.seed)
    write_text_atomic(out / "summary.md", md)
    print(md)
    if args.clip:
        sc, _, ep = args.clip.partition(":")
        write_clip(out / f"clip_{sc}.gif", policies + [f"model:{m}" for m in models], args.segments, sc, int(ep or 0), args.seed)
    print(f"wrote {out}/episodes.csv, summary.md" + (", the clip" if args.clip else ""))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
