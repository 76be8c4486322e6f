#!/usr/bin/env bash
# The published comparison in one command: train every (algo, scenario, seed), then evaluate all
# final models and the baselines on held-out evaluation seeds.
#
#   baselines/run_all.sh                       # defaults below
#   SEEDS="0 1 2" ALGOS=sac JOBS=2 baselines/run_all.sh
#
# Rerunning continues unfinished runs (--resume from their last checkpoint) and skips finished ones.
# Env vars: PY (python), SEEDS, ALGOS, SCENARIOS, VARIANT (residual|direct), JOBS (parallel runs;
# each uses 1 torch thread), LOG (run root), N_TIMESTEPS (empty = YAML default), EPISODES, OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
SEEDS=${SEEDS:-"0 1 2 3 4"}
ALGOS=${ALGOS:-"sac td3 ppo"}
SCENARIOS=${SCENARIOS:-"paper-tip paper-body random transient mismatch"}
VARIANT=${VARIANT:-residual}
JOBS=${JOBS:-2}
LOG=${LOG:-logs}
N_TIMESTEPS=${N_TIMESTEPS:-}
EPISODES=${EPISODES:-200}
OUT=${OUT:-baselines/results/full}
export PY LOG VARIANT N_TIMESTEPS

run_one() {  # algo scenario seed
  local a=$1 s=$2 k=$3 dir="$LOG/$1/$2_${VARIANT}_seed$3"
  local flags=(--algo "$a" --scenario "$s" --seed "$k" -f "$LOG" --num-threads 1 -v 0)
  [ "$VARIANT" = direct ] && flags+=(--no-residual)
  [ -n "$N_TIMESTEPS" ] && flags+=(-n "$N_TIMESTEPS")
  if [ -f "$dir/final_model.zip" ] && grep -q final_num_timesteps "$dir/config.json" 2>/dev/null; then
    echo "[skip] $dir (finished)"; return 0
  fi
  [ -f "$dir/config.json" ] && flags+=(--resume)
  echo "[train] $dir"
  "$PY" train.py "${flags[@]}" > "$LOG/$a-$s-$VARIANT-seed$k.log" 2>&1 || { echo "[FAIL] $dir (see $LOG/$a-$s-$VARIANT-seed$k.log)"; return 1; }
}
export -f run_one
mkdir -p "$LOG"
for a in $ALGOS; do for s in $SCENARIOS; do for k in $SEEDS; do echo "$a $s $k"; done; done; done \
  | xargs -P "$JOBS" -L 1 bash -c 'run_one $0 $1 $2'

models=$(find "$LOG" -path "*_${VARIANT}_seed*/final_model.zip" | sort | paste -sd, -)
"$PY" evaluate.py --policy "paper,tip-only,tuned,oracle${models:+,$models}" --scenario all --episodes "$EPISODES" --seed 0 --out "$OUT"
