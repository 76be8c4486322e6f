#!/usr/bin/env bash
# The published v1 results (README, baselines/) in one command, exactly as they were run:
#  1. the learnability benchmark: residual PPO on the `tuned` base, 3 seeds x 3M env steps on `random`
#     (batched SB3 adapter, 64 envs), and one seed of each ablation (cc_rl.learnability.ABLATIONS);
#  2. its reports copied to baselines/learnability/, the three validation-selected models to
#     baselines/models/;
#  3. every baseline and shipped model evaluated on every scenario with held-out test seeds.
#
#   baselines/publish.sh            # ~1.5 h on 2 cores (two training runs at a time, 1 torch thread each)
#
# Rerunning resumes unfinished runs from their last checkpoint and skips finished ones.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ROOT=${ROOT:-runs/learnability}

"$PY" -m cc_rl.learnability --root "$ROOT" --seeds 0 1 2 --parallel 2
for a in no-penalty scale-0.5 base-paper small-std gsde raw-obs; do
  "$PY" -m cc_rl.learnability --root "$ROOT" --ablation "$a" --seeds 0 --parallel 1
done

mkdir -p baselines/learnability
for d in "$ROOT"/*/; do
  name=$(basename "$d")
  cp "$d/report.json" "baselines/learnability/$name.json"
done
"$PY" -m cc_rl.learnability --summarize baselines/learnability > baselines/learnability/summary.md
for k in 0 1 2; do
  d="$ROOT/residual-ppo-tuned/ppo/random_residual_seed$k"
  mkdir -p "baselines/models/ppo_random_residual_tuned_seed$k"
  cp "$d/best_model.zip" "baselines/models/ppo_random_residual_tuned_seed$k/model.zip"
  cp "$d/config.json" "baselines/models/ppo_random_residual_tuned_seed$k/config.json"
  cp "$d/evaluations.json" "baselines/models/ppo_random_residual_tuned_seed$k/evaluations.json"
done
"$PY" evaluate.py --out baselines/results
