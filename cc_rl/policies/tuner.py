"""The ``tuned`` baseline's parameters: a seeded random search of the potential field's parameters on
TRAINING seeds (:func:`tune_planner`), written to ``configs/tuned_planner.yaml``
(``python -m cc_rl.policies tune ...``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from cc_rl import ENV_ID
from cc_rl.config import PlannerConfig, tuned_planner_path
from cc_rl.policies.field import PlannerPolicy
from cc_rl.rollout import env_info, run_episodes
from cc_rl.seeds import tuning_seeds

#: The tuned planner's parameters (the ``tuned`` baseline reads them).
TUNED_PLANNER_PATH = tuned_planner_path()

#: Search space of :func:`tune_planner` (log-uniform for eta, uniform otherwise; n_psp integer).
SEARCH_SPACE: Dict[str, Tuple[float, float]] = {
    "repulsion_gain": (1e-9, 1e-5),  # eta, m^3/s (log-uniform)
    "influence_distance_m": (0.02, 0.12),  # rho0
    "attraction_gain_1_s": (0.5, 5.0),  # c
    "n_psp": (1, 6),
}


def sample_candidates(n: int, seed: int) -> List[PlannerConfig]:
    """``n`` planner configs: Table I first, then ``n - 1`` seeded random draws from SEARCH_SPACE."""
    rng = np.random.default_rng(seed)
    out = [PlannerConfig()]
    for _ in range(max(0, n - 1)):
        lo, hi = SEARCH_SPACE["repulsion_gain"]
        eta = float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))
        rho0 = float(rng.uniform(*SEARCH_SPACE["influence_distance_m"]))
        c = float(rng.uniform(*SEARCH_SPACE["attraction_gain_1_s"]))
        n_psp = int(rng.integers(int(SEARCH_SPACE["n_psp"][0]), int(SEARCH_SPACE["n_psp"][1]) + 1))
        out.append(PlannerConfig(attraction_gain_1_s=c, repulsion_gain=eta, influence_distance_m=rho0, n_psp=n_psp))
    return out


def tune_planner(
    scenarios: Sequence[str], n_candidates: int = 24, episodes: int = 16, seed: int = 0, n_envs: int = 8, verbose: bool = True
) -> Dict[str, Any]:
    """Seeded random search of planner parameters on TRAINING seeds (reset seeds 100_000 seed + i).

    Score of a candidate = mean over ``scenarios`` of (success rate - collision rate) over
    ``episodes`` episodes each on the direct env; ties broken by mean min clearance. Returns a dict
    with the best parameters, its score and the full leaderboard (for the YAML).
    """
    import gymnasium as gym

    seeds = tuning_seeds(seed, episodes)
    cands = sample_candidates(n_candidates, seed)
    envs = {sc: [gym.make(ENV_ID, scenario=sc) for _ in range(min(n_envs, episodes))] for sc in scenarios}
    board: List[Dict[str, Any]] = []
    t0 = time.time()
    for ci, cand in enumerate(cands):
        per = {}
        for sc in scenarios:
            info = env_info(envs[sc][0])
            pol = PlannerPolicy(cand, info.arm, info.max_obstacles, info.residual, "candidate")
            recs = run_episodes(envs[sc], pol, seeds)
            per[sc] = {
                "success_rate": float(np.mean([r["success"] for r in recs])),
                "collision_rate": float(np.mean([r["collided"] for r in recs])),
                "mean_min_clearance_m": float(np.mean([r["min_clearance_m"] for r in recs])),
            }
        score = float(np.mean([v["success_rate"] - v["collision_rate"] for v in per.values()]))
        clear = float(np.mean([v["mean_min_clearance_m"] for v in per.values()]))
        board.append({"index": ci, "score": score, "mean_min_clearance_m": clear, "planner": dataclasses.asdict(cand), "per_scenario": per})
        if verbose:
            print(
                f"[tune] {ci + 1}/{len(cands)} score={score:+.3f} clearance={clear * 1000:.1f}mm {dataclasses.asdict(cand)} "
                f"({time.time() - t0:.0f}s)",
                flush=True,
            )
    for es in envs.values():
        for e in es:
            e.close()
    best = max(board, key=lambda b: (b["score"], b["mean_min_clearance_m"], -b["index"]))
    return {"planner": best["planner"], "score": best["score"], "leaderboard": sorted(board, key=lambda b: -b["score"])}


def write_yaml_atomic(path: Union[str, Path], data: Mapping[str, Any], header: str = "") -> None:
    """Write ``data`` as YAML to ``path``, whole or not at all (:func:`cc_rl.cli.write_atomic`)."""
    import yaml

    from cc_rl.cli import write_text_atomic

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = header + yaml.safe_dump(json.loads(json.dumps(data)), sort_keys=False)
    write_text_atomic(p, text)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.policies", description="Reference policies: tune the planner.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tune", help="seeded random search of planner parameters on training seeds")
    t.add_argument("--scenario", default="all", help="scenario name, comma list or 'all'")
    t.add_argument("--candidates", type=int, default=24, help="planner parameter sets tried (Table I first)")
    t.add_argument("--episodes", type=int, default=16, help="training episodes per scenario and candidate")
    t.add_argument("--seed", type=int, default=0, help="seed of the draws and of the training episodes")
    t.add_argument("--n-envs", type=int, default=8, help="envs stepped in lockstep")
    t.add_argument(
        "--out",
        default="runs/tuned_planner.yaml",
        help="the YAML written; the 'tuned' baseline reads configs/tuned_planner.yaml: pass that path to replace it",
    )
    t.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    args = ap.parse_args(argv)
    try:
        from cc_rl.scenarios import SCENARIOS

        names = list(SCENARIOS) if args.scenario == "all" else [s for s in args.scenario.split(",") if s]
        bad = [s for s in names if s not in SCENARIOS]
        if bad:
            raise ValueError(f"unknown scenario(s) {bad}; valid: {list(SCENARIOS)}")
        if args.candidates < 1 or args.episodes < 1:
            raise ValueError("--candidates and --episodes must be >= 1")
        res = tune_planner(names, args.candidates, args.episodes, args.seed, args.n_envs)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cmd = "python -m cc_rl.policies " + " ".join(sys.argv[1:] if argv is None else argv)
    data = {
        "planner": res["planner"],
        "found_by": {
            "command": cmd.strip(),
            "method": "seeded random search (Table I + candidates-1 draws), direct env, training seeds only",
            "search_space": {k: list(v) for k, v in SEARCH_SPACE.items()},
            "scenarios": names,
            "episodes_per_scenario": args.episodes,
            "train_reset_seeds": f"100000*({args.seed} % 10) + [0, {args.episodes})",
            "score": "mean over scenarios of success_rate - collision_rate; ties by mean min clearance",
            "best_score": res["score"],
        },
        "leaderboard_top5": res["leaderboard"][:5],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_yaml_atomic(args.out, data, header="# Tuned potential-field planner (the 'tuned' baseline). Generated; do not edit by hand.\n")
    print(f"wrote {args.out}: {res['planner']} score={res['score']:+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
