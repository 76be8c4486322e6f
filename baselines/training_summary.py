#!/usr/bin/env python
"""Print the training cost of every shipped model (baselines/models*/*/config.json) as a Markdown table.

    python baselines/training_summary.py > baselines/training.md

Wall time is the run's environment steps divided by the throughput train.py measured and recorded in
config.json (``throughput_steps_per_s``, one entry per session of a resumed run).
"""

from __future__ import annotations

import sys
from pathlib import Path

from cc_rl.experiments.run import SavedRun

BASELINES = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.split("\n\n")[0] + " (to stdout).").parse_args(argv)
    rows = []
    for cfg_path in sorted(BASELINES.glob("models*/*/config.json")):
        run = SavedRun.read(cfg_path, require=("algo", "residual", "scenario", "seed"))
        if run.is_dagger:  # a DAgger student: labels, not env steps (its cost is in its evaluations.json)
            continue
        steps = run.final_num_timesteps or 0
        rates = [float(r) for r in run.data.get("throughput_steps_per_s", []) if r]
        rate = sum(rates) / len(rates) if rates else float("nan")
        variant = f"residual on `{run.env_kwargs.get('base_planner', 'tuned')}`" if run.residual else "direct"
        if "cost_limit" in run.hyperparams:
            variant += f", cost limit {run.hyperparams['cost_limit']:g}"
        row = (
            cfg_path.parent.name,
            str(run.algo).upper(),
            variant,
            run.scenario,
            run.seed,
            run.data["n_envs"],
            steps,
            rate,
            steps / rate / 60.0,
        )
        rows.append(row)
    if not rows:
        print("no shipped models under baselines/models/", file=sys.stderr)
        return 1
    print("| model | algo | variant | trained on | seed | n_envs | env steps | steps/s | wall time (min) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| `{r[0]}` | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5]} | {r[6]:,} | {r[7]:.0f} | {r[8]:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
