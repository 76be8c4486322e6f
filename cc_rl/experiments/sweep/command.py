"""``python -m cc_rl.experiments.sweep``: the command line (see :mod:`cc_rl.experiments.sweep`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import List, Optional, Sequence

from cc_rl.cli import UserError, run_cli
from cc_rl.experiments.sweep.cluster import (
    Manifest,
    check_address,
    check_cpus,
    connect,
    evaluation_argv,
    outputs,
    run_evaluation,
    train_runs,
)
from cc_rl.experiments.sweep.spec import expand, load_spec


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.experiments.sweep",
        description="Sweeps on Ray: every training run of a grid, then the evaluation, as Ray tasks.",
    )
    ap.add_argument("spec", help="sweep spec (YAML), e.g. configs/sweeps/comparison.yaml")
    ap.add_argument("--root", default=None, help="results root (default: the spec's root)")
    ap.add_argument("--address", default=None, help="Ray cluster: 'auto' or HOST:PORT (default: start an embedded local Ray)")
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of the embedded Ray (default: the machine's)")
    ap.add_argument("--max-retries", type=int, default=0, help="Ray retries of a run whose worker died (each resumes from its checkpoint)")
    ap.add_argument("--no-evaluation", action="store_true", help="train only")
    ap.add_argument("--dry-run", action="store_true", help="list the runs and their state, start nothing")
    ap.add_argument("--optimize", action="store_true", help="run the spec's Optuna search (section optimize) instead of the grid")
    ap.add_argument("--n-trials", type=int, default=None, help="--optimize: trials (default: the spec's n_trials)")
    return ap


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    spec_path = Path(args.spec)
    spec = load_spec(spec_path)
    root_s = args.root or spec.get("root")
    if not root_s:
        raise UserError(f"no results root: give --root or a root: key in {spec_path}")
    root = Path(root_s).resolve()
    if args.max_retries < 0:
        raise UserError(f"--max-retries must be >= 0, got {args.max_retries}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if args.optimize:
        from cc_rl.experiments.sweep.optimize import optimize

        return optimize(spec, spec_path, root, args)
    if args.n_trials is not None:
        raise UserError("--n-trials is for --optimize")
    runs = expand(spec, root)
    if not runs:
        raise UserError(f"{spec_path} has no runs (groups is empty)")
    if spec.get("evaluation") is not None and not args.no_evaluation:
        evaluation_argv(spec, runs, outputs(root, spec_path)["evaluation"])  # its errors now, not after hours of training
    if args.dry_run:
        for r in runs:
            print(f"{r.describe():11s} {r.label}")
        return 0
    from cc_rl.cli import check_writable

    check_address(args.address, args.num_cpus)  # before any folder is made
    ray = connect(args.address, args.num_cpus)  # so is joining the cluster (--address auto finds none: no folder)
    try:
        check_writable(root)
        check_cpus(ray, max(r.keys["cpus"] for r in runs))
        manifest = Manifest(root, spec_path)
        t0 = time.time()
        failed = train_runs(ray, runs, manifest, args.max_retries)
        print(f"[sweep] training: {len(runs) - len(failed)}/{len(runs)} runs finished ({time.time() - t0:.0f} s)", flush=True)
        if failed:
            for r in failed:
                print(f"[sweep] failed: {r.label} (log {r.log})", file=sys.stderr)
            print("[sweep] rerun the same command to resume the failed runs from their checkpoints", file=sys.stderr)
            return 1
        if spec.get("evaluation") is not None and not args.no_evaluation:
            return run_evaluation(ray, spec, runs, root, manifest, spec_path)
        return 0
    finally:
        ray.shutdown()


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
