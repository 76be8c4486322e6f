#!/usr/bin/env bash
# The published comparison (README, baselines/results/) in one command, exactly as it was run:
# residual SAC, TD3 and PPO with 3 training seeds each and direct SAC (the ablation) with one seed, all
# trained on the `random` scenario, then every baseline and every model evaluated on every scenario
# with held-out seeds.
#
#   baselines/publish.sh            # ~1.5 h on 2 cores (JOBS=2 parallel runs, 1 torch thread each)
#
# Rerunning resumes unfinished runs from their last checkpoint and skips finished ones.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
LOG=${LOG:-logs/publish}
JOBS=${JOBS:-2}
SEEDS="0 1 2"
mkdir -p "$LOG"

run() {  # algo variant n_timesteps seed
  local a=$1 v=$2 n=$3 k=$4 dir="$LOG/$1/random_$2_seed$4"
  local flags=(--algo "$a" --scenario random --seed "$k" -n "$n" -f "$LOG" --num-threads 1 -v 0)
  [ "$v" = direct ] && flags+=(--no-residual)
  if [ -f "$dir/final_model.zip" ] && grep -q final_num_timesteps "$dir/config.json" 2>/dev/null; then
    echo "[skip] $dir (finished)"; return 0
  fi
  [ -f "$dir/config.json" ] && flags+=(--resume)
  echo "[train $(date +%H:%M:%S)] $dir"
  "$PY" train.py "${flags[@]}" > "$LOG/$a-$v-seed$k.log" 2>&1 || { echo "[FAIL] $dir (see $LOG/$a-$v-seed$k.log)"; return 1; }
  echo "[done  $(date +%H:%M:%S)] $dir"
}
export -f run
export PY LOG
{
  echo "sac residual 60000 0"; echo "td3 residual 60000 0"; echo "sac direct 60000 0"
  for k in 1 2; do echo "sac residual 60000 $k"; echo "td3 residual 60000 $k"; done
  for k in $SEEDS; do echo "ppo residual 300000 $k"; done
} | xargs -P "$JOBS" -L 1 bash -c 'run $0 $1 $2 $3'

# Ship the final models (small zips + the metadata evaluate.py needs) and evaluate everything.
for d in "$LOG"/*/random_*_seed*; do
  name=$(basename "$(dirname "$d")")_$(basename "$d")
  mkdir -p "baselines/models/$name"
  cp "$d/final_model.zip" "baselines/models/$name/model.zip"
  cp "$d/config.json" "baselines/models/$name/config.json"
done
"$PY" evaluate.py --out baselines/results
