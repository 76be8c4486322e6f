#!/usr/bin/env bash
# The published results (README, baselines/) in one command, exactly as they were run:
#  1. the v1 learnability benchmark: residual PPO on the `tuned` base, 3 seeds x 3M env steps on
#     `random` (batched SB3 adapter, 64 envs), one seed of each ablation and three of the 64x64 networks
#     (`small-net`) -> baselines/learnability/;
#  2. the comparison v2 agents, trained to a plateau: residual PPO on `tuned`, 5 seeds x 10M steps;
#     PPO-Lagrangian on the constrained task at cost limits of 2, 25 (OmniSafe's default) and 100 colliding
#     steps per episode, 3 seeds x 2M steps each; residual SAC and TD3 (16 batched envs, one gradient step
#     per 16 env steps), 3 seeds on each base, 600k steps (TD3) and 1.2M (SAC) -> baselines/comparison/ (reports),
#     baselines/curves/ (learning curves, training cost), baselines/models/ (the validation-selected PPO
#     models, which `python evaluate.py` evaluates by default) and baselines/models-constrained/ (PPO-Lagrangian);
#  3. every baseline (the planners, the safety filter, the MPCs) and shipped model on every scenario with held-out test
#     seeds -> baselines/results/; the same in the constrained task (episode cost = colliding steps)
#     -> baselines/results-constrained/;
#  4. DAgger students of the MPCs (cc_rl.experiments.dagger) -> baselines/models-dagger/, and their evaluation on
#     the test seeds of random, paper-body and transient -> baselines/comparison/dagger/;
#  5. residual PPO on the MPC and on a DAgger student -> baselines/comparison/residual/;
#  6. the time per decision (baselines/decision_time.json) and the safety-compute front;
#  7. memory: residual PPO with 4 observations of history and recurrent PPO (LSTM) on `tuned`, and the
#     DAgger ablations of the mpc student (4 observations of history; a 512x512x512 network with 30
#     epochs) -> baselines/comparison/memory/;
#  8. what limits the student: an LSTM student, near labels weighted, more seeds of history, and
#     python -m cc_rl.experiments.distill_limits -> baselines/comparison/memory/dagger/, baselines/comparison/dagger/limits/;
#  9. PID-Lagrangian PPO at cost limit 1 on `tuned` and on `tuned+cbf` -> baselines/comparison/pid/;
# 10. SAC with and without HER on the goal-conditioned task (python -m cc_rl.experiments.her) -> baselines/comparison/her/;
# 11. the cost-return front: the PID-Lagrangian's gains on validation seeds (configs/sweeps/pid-gains.yaml),
#     then residual PPO-PID on `tuned` at cost limits 0, 1, 5, 25 and on the MPC at limit 1, 3 seeds each
#     (configs/sweeps/pid-front.yaml), under a shield (pid-shield.yaml) and on the MPC with residual scales
#     0.5 and 0.25 (pid-mpc-authority.yaml) -> baselines/comparison/pid-*/, baselines/results-constrained/front/;
# 12. the multi-segment arm: its planners and residual PPO (3 seeds) on two segments -> baselines/multi-segment/.
#
#   baselines/publish.sh            # ~8 h on 2 cores (two training runs at a time, 1 torch thread each)
#
# Needs the sweep extra (pip install -c constraints.txt -e ".[sweep]"): the training runs are the sweeps
# configs/sweeps/learnability.yaml and configs/sweeps/comparison.yaml.
#
# Rerunning resumes unfinished runs from their last checkpoint and skips finished ones.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ROOT=${ROOT:-runs/learnability}
CMP=${CMP:-runs/comparison}

# 1-2. every training run, as two sweeps (cc_rl.experiments.sweep: an embedded Ray with this machine's CPUs, one run
#      per CPU; add --address auto to run them on a Ray cluster), then the 500-episode test reports
"$PY" -m cc_rl.experiments.sweep configs/sweeps/learnability.yaml --root "$ROOT" --no-evaluation
"$PY" -m cc_rl.experiments.sweep configs/sweeps/comparison.yaml --root "$CMP" --no-evaluation
"$PY" -m cc_rl.experiments.learnability --root "$ROOT" --seeds 0 1 2 --eval-only
for a in no-penalty scale-0.5 base-paper small-std gsde raw-obs; do
  "$PY" -m cc_rl.experiments.learnability --root "$ROOT" --ablation "$a" --seeds 0 --eval-only
done
"$PY" -m cc_rl.experiments.learnability --root "$ROOT" --ablation small-net --seeds 0 1 2 --eval-only  # three seeds: the recipe 5x faster
mkdir -p baselines/learnability
for d in "$ROOT"/*/; do
  cp "$d/report.json" "baselines/learnability/$(basename "$d").json"
done
"$PY" -m cc_rl.experiments.learnability --summarize baselines/learnability > baselines/learnability/summary.md

"$PY" -m cc_rl.experiments.learnability --root "$CMP" --name ppo-residual-tuned --base tuned --seeds 0 1 2 3 4 --eval-only
for limit in 2 25 100; do
  "$PY" -m cc_rl.experiments.learnability --root "$CMP" --algo ppo-lag --cost-limit "$limit" --name "ppo-lag-residual-tuned-limit$limit" \
      --base tuned --seeds 0 1 2 --eval-only
done
for algo in sac td3; do
  for base in tuned paper; do
    "$PY" -m cc_rl.experiments.learnability --root "$CMP" --algo "$algo" --name "$algo-residual-$base" --base "$base" --seeds 0 1 2 --eval-only
  done
done
mkdir -p baselines/comparison
for d in "$CMP"/*/; do
  cp "$d/report.json" "baselines/comparison/$(basename "$d").json"
done
# the ablations, each a sweep whose evaluation (the published test seeds) is the published table:
# the best configuration trained per scenario, and direct control (PPO and SAC, behaviour-cloned from tuned)
for s in per-scenario direct; do
  "$PY" -m cc_rl.experiments.sweep "configs/sweeps/$s.yaml" --root "$CMP"
  mkdir -p "baselines/comparison/$s"
  cp "$CMP/evaluation-$s"/{aggregate.json,episodes.csv,results.md,summary.md} "baselines/comparison/$s/"
done
"$PY" -m cc_rl.experiments.curves "$CMP/ppo-residual-tuned" "$CMP/ppo-lag-residual-tuned-limit2" "$CMP/ppo-lag-residual-tuned-limit25" "$CMP/ppo-lag-residual-tuned-limit100" \
    "$CMP/sac-residual-tuned" "$CMP/sac-residual-paper" "$CMP/td3-residual-tuned" "$CMP/td3-residual-paper" --out baselines/curves
"$PY" -m cc_rl.experiments.curves "$CMP/ppo-residual-tuned-paper-body" "$CMP/ppo-residual-tuned-transient" "$CMP/ppo-direct" "$CMP/sac-direct" \
    --out baselines/curves/ablations

rm -rf baselines/models baselines/models-constrained
ship() {  # <run folder> <destination folder>
  mkdir -p "$2"
  cp "$1/best_model.zip" "$2/model.zip"
  cp "$1/config.json" "$1/evaluations.json" "$2/"
}
for k in 0 1 2 3 4; do
  ship "$CMP/ppo-residual-tuned/ppo/random_residual_seed$k" "baselines/models/ppo_random_residual_tuned_seed$k"
done
for limit in 2 25 100; do
  for k in 0 1 2; do
    ship "$CMP/ppo-lag-residual-tuned-limit$limit/ppo-lag/random_residual_seed$k" "baselines/models-constrained/ppolag${limit}_random_residual_tuned_seed$k"
  done
done

# 3. the comparison
# (the main job's own republish, baselines/results, comes after step 4: its rows include the DAgger students)
# the safety filter's grid on training seeds (its defaults in cc_rl.policies.cbf.CBFConfig are the best point; a test holds them so)
"$PY" -m cc_rl.policies.cbf tune --episodes 64 --out baselines/comparison/cbf/tuning.json
"$PY" evaluate.py --policy "tuned,$(ls baselines/models/*/model.zip | paste -sd, -)" --scenario paper-body --video --no-plots --out baselines/video
models=$(ls baselines/models/*/model.zip baselines/models-constrained/*/model.zip | paste -sd, -)
"$PY" evaluate.py --reward-mode constrained --policy "tuned,mpc,$models" --scenario random,paper-body,transient --out baselines/results-constrained
# the safety filter in the constrained task (its row of the constrained table, evaluated on its own)
"$PY" evaluate.py --reward-mode constrained --policy tuned+cbf --scenario random,paper-body,transient --no-plots --out baselines/comparison/cbf/constrained
# the MPC's look-ahead, the ablation that shows what the learned agents lack
"$PY" evaluate.py --policy "tuned,mpc:horizon_steps=8:blocks=4,mpc:horizon_steps=20:blocks=4,mpc:horizon_steps=40,mpc,mpc:replan_every=1,mpc-oracle:horizon_steps=8:blocks=4,mpc-oracle" \
    --scenario random,paper-body,transient --out baselines/comparison/mpc-horizon

# 4. learning to anticipate (first results): DAgger students of the MPCs, direct control on `random`
#    (python -m cc_rl.experiments.dagger; ~10-20 min per run on one core, most of it the teacher's labels)
D="--scenario random --iterations 10 --episodes 64 --n-envs 16 --validation-episodes 100"
"$PY" -m cc_rl.experiments.dagger --teacher mpc-oracle --seed 0 $D -f runs/dagger
"$PY" -m cc_rl.experiments.dagger --teacher mpc-oracle --seed 0 $D -f runs/dagger --iterations 13 --epochs 30 --resume
"$PY" -m cc_rl.experiments.dagger --teacher mpc-oracle --seed 0 $D -f runs/dagger --history 4
for s in 0 1 2 3 4; do
  "$PY" -m cc_rl.experiments.dagger --teacher mpc --seed "$s" $D -f runs/dagger-mpc
done
rm -rf baselines/models-dagger
ship runs/dagger/dagger/random_direct_seed0 baselines/models-dagger/dagger-mpc-oracle_random_seed0
ship runs/dagger/dagger/random_direct_history4_seed0 baselines/models-dagger/dagger-mpc-oracle-history4_random_seed0
for s in 0 1 2 3 4; do  # the five mpc students are also rows of the main job (cc_rl.experiments.evaluate.DEFAULT_MODEL_GLOBS)
  ship "runs/dagger-mpc/dagger/random_direct_seed$s" "baselines/models-dagger/dagger-mpc_random_seed$s"
done
M=baselines/models-dagger
"$PY" evaluate.py --scenario random,paper-body,transient --no-plots --out baselines/comparison/dagger \
    --policy "dagger[teacher mpc-oracle,random,s0]=$M/dagger-mpc-oracle_random_seed0/model.zip" \
    --policy "dagger[teacher mpc-oracle,history 4,random,s0]=$M/dagger-mpc-oracle-history4_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,random,s0]=$M/dagger-mpc_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,random,s1]=$M/dagger-mpc_random_seed1/model.zip" \
    --policy "dagger[teacher mpc,random,s2]=$M/dagger-mpc_random_seed2/model.zip" \
    --policy "dagger[teacher mpc,random,s3]=$M/dagger-mpc_random_seed3/model.zip" \
    --policy "dagger[teacher mpc,random,s4]=$M/dagger-mpc_random_seed4/model.zip"
# the main job, republished: every baseline and the shipped models (residual PPO, the mpc students) on every scenario
"$PY" evaluate.py --out baselines/results
# fine-tuning the mpc students by direct PPO (validation curves -> baselines/comparison/dagger/finetune/)
for s in 0 1; do
  "$PY" train.py --algo ppo --no-residual --scenario random --seed "$s" -n 2000000 --eval-freq 200000 --eval-episodes 100 \
      --save-freq 500000 -params "init_policy:$M/dagger-mpc_random_seed$s/model.zip" -f runs/finetune
  mkdir -p baselines/comparison/dagger/finetune
  cp "runs/finetune/ppo/random_direct_seed$s/evaluations.json" "baselines/comparison/dagger/finetune/ppo-from-dagger-mpc_seed$s.evaluations.json"
  ship "runs/finetune/ppo/random_direct_seed$s" "$M/ppo-from-dagger-mpc_random_seed$s"
done
# ... and judged on the test episodes beside their students (-> baselines/comparison/dagger/finetune-test)
"$PY" evaluate.py --scenario random,paper-body,transient --no-plots --out baselines/comparison/dagger/finetune-test \
    --policy "dagger[teacher mpc,random,s0]=$M/dagger-mpc_random_seed0/model.zip" --policy "dagger[teacher mpc,random,s1]=$M/dagger-mpc_random_seed1/model.zip" \
    --policy "dagger+ppo[teacher mpc,random,s0]=$M/ppo-from-dagger-mpc_random_seed0/model.zip" \
    --policy "dagger+ppo[teacher mpc,random,s1]=$M/ppo-from-dagger-mpc_random_seed1/model.zip"

# 5. residual PPO on the MPC (3 seeds x 1M steps: the MPC costs ~2 ms of a core per step, so 1M steps are
#    ~1 h per seed here) and on a DAgger student (1 seed x 2M), judged on the test seeds of random,
#    paper-body and transient beside the MPC and the student alone -> baselines/comparison/residual/
"$PY" -m cc_rl.experiments.learnability --root runs/residual-mpc --name residual-ppo-mpc --base mpc --steps 1000000 --seeds 0 1 2 \
    --parallel 2 --eval-freq 250000 --eval-episodes 50 --episodes 100
"$PY" -m cc_rl.experiments.learnability --root runs/residual-student --name residual-ppo-student --base "$M/dagger-mpc_random_seed0/model.zip" \
    --steps 2000000 --seeds 0 --eval-freq 500000 --eval-episodes 100 --episodes 200
R=runs/residual-mpc/residual-ppo-mpc/ppo
# (shipped too, so that the comparison can be evaluated again from a clone; the published one was run on the run folders)
for s in 0 1 2; do ship "$R/random_residual_seed$s" "baselines/models-residual/ppo-residual-mpc_random_seed$s"; done
ship runs/residual-student/residual-ppo-student/ppo/random_residual_seed0 baselines/models-residual/ppo-residual-student_random_seed0
"$PY" evaluate.py --scenario random,paper-body,transient --no-plots --out baselines/comparison/residual \
    --policy mpc --policy "$R/random_residual_seed0/best_model.zip,$R/random_residual_seed1/best_model.zip,$R/random_residual_seed2/best_model.zip" \
    --policy "runs/residual-student/residual-ppo-student/ppo/random_residual_seed0/best_model.zip" \
    --policy "dagger[teacher mpc,random,s0]=$M/dagger-mpc_random_seed0/model.zip"
# 6. the time per decision of every kind of policy (one core), the headline table with it, and the
#    safety-compute front (collision rate against time per decision)
"$PY" -m cc_rl.experiments.bench --decisions-only --json baselines/decision_time.json
"$PY" -m cc_rl.experiments.stats baselines/results/aggregate.json --decision-times baselines/decision_time.json --front baselines/safety_compute.png

# 7. memory for RL alone (residual PPO on `tuned`, the v1 learnability recipe: 3M steps, 500 test
#    episodes) with the last 4 observations (2 seeds) and recurrent PPO (1 seed x 1M: RecurrentPPO
#    trains at ~200 env steps/s here), and the mpc student's ablations (history 4; a bigger network)
"$PY" -m cc_rl.experiments.learnability --root runs/memory --name residual-ppo-history4-tuned --algo ppo -params history:4 \
    --steps 3000000 --seeds 0 1 --episodes 500
"$PY" -m cc_rl.experiments.learnability --root runs/memory --name residual-ppo-lstm-tuned --algo ppo-lstm --steps 1000000 --seeds 0 \
    --parallel 1 --episodes 500
mkdir -p baselines/comparison/memory
for n in residual-ppo-history4-tuned residual-ppo-lstm-tuned; do
  cp "runs/memory/$n/report.json" "baselines/comparison/memory/$n.json"
done
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 0 $D -f runs/dagger-mpc --history 4
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 0 $D -f runs/dagger-mpc-big --net-arch 512 512 512 --epochs 30  # (stopped after 8 iterations)
ship runs/dagger-mpc/dagger/random_direct_history4_seed0 baselines/models-dagger/dagger-mpc-history4_random_seed0
ship runs/dagger-mpc-big/dagger/random_direct_seed0 baselines/models-dagger/dagger-mpc-512x3_random_seed0

# 8. what limits the student: a recurrent (LSTM) student, labels near a sphere weighted 10x, two more seeds
#    of the 4-observation student; the ablations judged on the test seeds (-> baselines/comparison/memory/dagger);
#    and cc_rl.experiments.distill_limits on the shipped seed-0 student and its run's data set (-> baselines/comparison/dagger/limits)
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 0 $D -f runs/dagger-mpc --recurrent
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 0 $D -f runs/dagger-mpc-near10 --near-weight 10
# 10x the episodes per iteration (640; ~10 min of a core per iteration here). The published run was stopped after 8
# iterations; --iterations 8 reproduces it (an iteration's beta and seeds do not depend on the total). Its best, the 7th, is shipped
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 0 --scenario random --iterations 10 --episodes 640 --n-envs 16 \
    --validation-episodes 100 -f runs/dagger-mpc-x10
for s in 1 2; do
  "$PY" -m cc_rl.experiments.dagger --teacher mpc --seed "$s" $D -f runs/dagger-mpc --history 4
  ship "runs/dagger-mpc/dagger/random_direct_history4_seed$s" "baselines/models-dagger/dagger-mpc-history4_random_seed$s"
done
ship runs/dagger-mpc/dagger/random_direct_lstm_seed0 baselines/models-dagger/dagger-mpc-lstm_random_seed0
ship runs/dagger-mpc-near10/dagger/random_direct_seed0 baselines/models-dagger/dagger-mpc-near10_random_seed0
ship runs/dagger-mpc-x10/dagger/random_direct_seed0 baselines/models-dagger/dagger-mpc-x10_random_seed0
# its second seed, all 8 iterations (best: the 8th)
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 1 --scenario random --iterations 8 --episodes 640 --n-envs 16 \
    --validation-episodes 100 -f runs/dagger-mpc-x10
ship runs/dagger-mpc-x10/dagger/random_direct_seed1 baselines/models-dagger/dagger-mpc-x10_random_seed1
# its third seed, all 8 iterations
"$PY" -m cc_rl.experiments.dagger --teacher mpc --seed 2 --scenario random --iterations 8 --episodes 640 --n-envs 16 \
    --validation-episodes 100 -f runs/dagger-mpc-x10
ship runs/dagger-mpc-x10/dagger/random_direct_seed2 baselines/models-dagger/dagger-mpc-x10_random_seed2
# its fourth and fifth seeds, all 8 iterations (the headline recipe's 5 seeds)
for s in 3 4; do
  "$PY" -m cc_rl.experiments.dagger --teacher mpc --seed "$s" --scenario random --iterations 8 --episodes 640 --n-envs 16 \
      --validation-episodes 100 -f runs/dagger-mpc-x10
  ship "runs/dagger-mpc-x10/dagger/random_direct_seed$s" "baselines/models-dagger/dagger-mpc-x10_random_seed$s"
done
# seeds 2-4 continued to 12 iterations (--resume: an iteration's beta and seeds do not depend on the
# total, so their first 8 are the runs above), shipped beside them and judged on the same test episodes
for s in 2 3 4; do
  "$PY" -m cc_rl.experiments.dagger --teacher mpc --seed "$s" --scenario random --iterations 12 --episodes 640 --n-envs 16 \
      --validation-episodes 100 -f runs/dagger-mpc-x10 --resume
  ship "runs/dagger-mpc-x10/dagger/random_direct_seed$s" "baselines/models-dagger/dagger-mpc-x10-it12_random_seed$s"
done
# and to 15 (the 10,000-episode cap of the aggregated data at 640 episodes per iteration)
for s in 2 3 4; do
  "$PY" -m cc_rl.experiments.dagger --teacher mpc --seed "$s" --scenario random --iterations 15 --episodes 640 --n-envs 16 \
      --validation-episodes 100 -f runs/dagger-mpc-x10 --resume
  ship "runs/dagger-mpc-x10/dagger/random_direct_seed$s" "baselines/models-dagger/dagger-mpc-x10-it15_random_seed$s"
done
"$PY" evaluate.py --scenario random,paper-body,transient --no-plots --out baselines/comparison/dagger/iterations \
    --policy "dagger[10x episodes,8 iterations,s2]=$M/dagger-mpc-x10_random_seed2/model.zip" \
    --policy "dagger[10x episodes,12 iterations,s2]=$M/dagger-mpc-x10-it12_random_seed2/model.zip" \
    --policy "dagger[10x episodes,15 iterations,s2]=$M/dagger-mpc-x10-it15_random_seed2/model.zip" \
    --policy "dagger[10x episodes,8 iterations,s3]=$M/dagger-mpc-x10_random_seed3/model.zip" \
    --policy "dagger[10x episodes,12 iterations,s3]=$M/dagger-mpc-x10-it12_random_seed3/model.zip" \
    --policy "dagger[10x episodes,15 iterations,s3]=$M/dagger-mpc-x10-it15_random_seed3/model.zip" \
    --policy "dagger[10x episodes,8 iterations,s4]=$M/dagger-mpc-x10_random_seed4/model.zip" \
    --policy "dagger[10x episodes,12 iterations,s4]=$M/dagger-mpc-x10-it12_random_seed4/model.zip" \
    --policy "dagger[10x episodes,15 iterations,s4]=$M/dagger-mpc-x10-it15_random_seed4/model.zip"
# the learning curve in teacher labels (validation per DAgger iteration), 64 and 640 episodes per iteration
# (seeds 2-4 of the 640-episode recipe: their 15 iterations)
"$PY" -m cc_rl.experiments.curves --labels $M/dagger-mpc_random_seed{0,1,2,3,4} $M/dagger-mpc-oracle_random_seed0 \
    $M/dagger-mpc-x10_random_seed{0,1} $M/dagger-mpc-x10-it15_random_seed{2,3,4} --out baselines/comparison/dagger/labels
"$PY" evaluate.py --scenario random,paper-body,transient --no-plots --out baselines/comparison/memory/dagger \
    --policy "dagger[teacher mpc,random,s0]=$M/dagger-mpc_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,history 4,random,s0]=$M/dagger-mpc-history4_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,history 4,random,s1]=$M/dagger-mpc-history4_random_seed1/model.zip" \
    --policy "dagger[teacher mpc,history 4,random,s2]=$M/dagger-mpc-history4_random_seed2/model.zip" \
    --policy "dagger[teacher mpc,512x3,random,s0]=$M/dagger-mpc-512x3_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,lstm,random,s0]=$M/dagger-mpc-lstm_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,near x10,random,s0]=$M/dagger-mpc-near10_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,10x episodes,random,s0]=$M/dagger-mpc-x10_random_seed0/model.zip" \
    --policy "dagger[teacher mpc,10x episodes,random,s1]=$M/dagger-mpc-x10_random_seed1/model.zip" \
    --policy "dagger[teacher mpc,10x episodes,random,s2]=$M/dagger-mpc-x10_random_seed2/model.zip" \
    --policy "dagger[teacher mpc,10x episodes,random,s3]=$M/dagger-mpc-x10_random_seed3/model.zip" \
    --policy "dagger[teacher mpc,10x episodes,random,s4]=$M/dagger-mpc-x10_random_seed4/model.zip"
"$PY" -m cc_rl.experiments.distill_limits --student $M/dagger-mpc_random_seed0/model.zip \
    --dataset runs/dagger-mpc/dagger/random_direct_seed0/dataset.npz --out baselines/comparison/dagger/limits

# 9. PID-Lagrangian PPO at cost limit 1 (OmniSafe's CPPOPID gains; one seed each, first runs, not tuned yet),
#    residual on `tuned` and on the safety filter `tuned+cbf`, judged in the constrained task on the test
#    seeds (-> baselines/comparison/pid; models in baselines/models-pid/)
"$PY" train.py --algo ppo-pid --scenario random --seed 0 --cost-limit 1 -n 2000000 --n-envs 64 --eval-freq 500000 \
    --eval-episodes 100 -f runs/pid/defaults
"$PY" train.py --algo ppo-pid --scenario random --seed 0 --cost-limit 1 -n 2000000 --n-envs 64 --eval-freq 500000 \
    --eval-episodes 100 --env-kwargs base_planner:tuned+cbf -f runs/pid/cbf-base
ship runs/pid/defaults/ppo-pid/random_residual_seed0 baselines/models-pid/ppopid1_random_residual_tuned_seed0
ship runs/pid/cbf-base/ppo-pid/random_residual_seed0 baselines/models-pid/ppopid1_random_residual_tunedcbf_seed0
"$PY" evaluate.py --reward-mode constrained --scenario random,paper-body,transient --no-plots --out baselines/comparison/pid \
    --policy baselines/models-pid/ppopid1_random_residual_tuned_seed0/model.zip,baselines/models-pid/ppopid1_random_residual_tunedcbf_seed0/model.zip

# 10. HER on the goal-conditioned task: SAC with and without SB3's HerReplayBuffer, one seed x 30,000 env
#     steps each (~12 and ~11 min of one core), judged on 100 test episodes of paper-tip (-> baselines/comparison/her)
"$PY" -m cc_rl.experiments.her --scenario paper-tip --seeds 0 --steps 30000 --episodes 100 --out runs/her
cp runs/her/report.json runs/her/report.md baselines/comparison/her/

# 11. the cost-return front (~70 min on 2 cores for the gains, ~70 for the front and its evaluation)
"$PY" -m cc_rl.experiments.sweep configs/sweeps/pid-gains.yaml --root runs/pid-gains --no-evaluation
"$PY" -m cc_rl.experiments.sweep configs/sweeps/pid-front.yaml --root runs/pid-front
mkdir -p baselines/comparison/pid-front
cp runs/pid-front/evaluation-pid-front/{aggregate.json,episodes.csv,results.md,summary.md,safety.md} baselines/comparison/pid-front/
for k in 0 1 2; do
  for limit in 0 1 5 25; do
    ship "runs/pid-front/ppo-pid-residual-tuned-limit$limit/ppo-pid/random_residual_seed$k" "baselines/models-pid/ppopid${limit}_random_residual_tuned_seed$k"
  done
  ship "runs/pid-front/ppo-pid-residual-mpc-limit1/ppo-pid/random_residual_seed$k" "baselines/models-pid/ppopid1_random_residual_mpc_seed$k"
done
# ... and under a shield (the filter also projects the agent's action; configs/sweeps/pid-shield.yaml)
"$PY" -m cc_rl.experiments.sweep configs/sweeps/pid-shield.yaml --root runs/pid-shield
mkdir -p baselines/comparison/pid-shield
cp runs/pid-shield/evaluation-pid-shield/{aggregate.json,episodes.csv,results.md,summary.md,safety.md} baselines/comparison/pid-shield/
for k in 0 1 2; do
  ship "runs/pid-shield/ppo-pid-residual-shield-limit1/ppo-pid/random_residual_seed$k" "baselines/models-pid/ppopid1_random_residual_tunedcbf_shield_seed$k"
done
# ... and on the MPC with less authority (residual_scale 0.5 and 0.25; configs/sweeps/pid-mpc-authority.yaml, ~70 min on 2 cores)
"$PY" -m cc_rl.experiments.sweep configs/sweeps/pid-mpc-authority.yaml --root runs/pid-mpc-authority
mkdir -p baselines/comparison/pid-mpc-authority
cp runs/pid-mpc-authority/evaluation-pid-mpc-authority/{aggregate.json,episodes.csv,results.md,summary.md,safety.md} baselines/comparison/pid-mpc-authority/
for k in 0 1 2; do
  for scale in 0.5 0.25; do
    ship "runs/pid-mpc-authority/ppo-pid-residual-mpc-scale$scale-limit1/ppo-pid/random_residual_seed$k" "baselines/models-pid/ppopid1_random_residual_mpc_scale${scale}_seed$k"
  done
done
"$PY" -m cc_rl.experiments.front baselines/comparison/pid-front baselines/comparison/pid-shield baselines/comparison/pid-mpc-authority baselines/comparison/pid \
    baselines/results-constrained --out baselines/results-constrained/front

# 12. the multi-segment arm (two segments): residual PPO, 3 seeds x 4 M steps on `random` (~20 min of a
#     core each on the batched arms), then the planners and the agents on 50 test episodes of each of its
#     scenarios, and a clip
for k in 0 1 2; do
  "$PY" -m cc_rl.multi_segment.train --segments 2 --scenario random --seed $k --steps 4000000 --eval-freq 500000 --save-freq 500000 \
      --out runs/multi-segment-4m/ppo-residual-s2-seed$k --resume
  ship runs/multi-segment-4m/ppo-residual-s2-seed$k baselines/multi-segment/models/ppo-residual-s2-seed$k
done
"$PY" -m cc_rl.multi_segment.eval --segments 2 --episodes 50 --workers 2 --clip middle-crossing:0 --out baselines/multi-segment/two-segments \
    --models baselines/multi-segment/models/ppo-residual-s2-seed0/model.zip,baselines/multi-segment/models/ppo-residual-s2-seed1/model.zip,baselines/multi-segment/models/ppo-residual-s2-seed2/model.zip

# the training cost of every shipped model (last: steps 4-12 ship models too)
"$PY" baselines/training_summary.py > baselines/training.md
