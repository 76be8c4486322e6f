# DAgger students of the MPC (cc_rl.experiments.dagger, train.py --algo dagger): the published runs and their
# memory ablations, as one sweep (each run is one core; the teacher's labels are most of its cost,
# ~10-25 min per run here):
#   python -m cc_rl.experiments.sweep configs/sweeps/dagger.yaml --root runs/dagger-sweep
# The run folders are cc_rl.experiments.dagger's, <root>/<group>/dagger/random_direct[_history4][_lstm]_seed<k>/.
# The shipped copies in baselines/models-dagger/ were run by baselines/publish.sh (steps 4, 7 and 8) with
# the same settings; three were also changed while they ran, which a spec cannot say: the
# mpc-oracle student's iterations 11-13 were resumed with 30 epochs, and the 512x512x512 student and
# the 10x-episodes student were stopped before their 10 iterations.
description: DAgger students of mpc (5 seeds) and of mpc-oracle; ablations (history, an LSTM, near labels weighted, 10x episodes, a bigger network)
root: runs/dagger-sweep
defaults:
  algo: dagger
  scenario: random
  dagger: {teacher: mpc, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100}
groups:
  - name: dagger-mpc
    seeds: [0, 1, 2, 3, 4]
  - name: dagger-mpc-oracle
    dagger: {teacher: mpc-oracle, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100}
    seeds: [0]
  - name: dagger-mpc-history4
    dagger: {teacher: mpc, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100, history: 4}
    seeds: [0, 1, 2]
  - name: dagger-mpc-oracle-history4
    dagger: {teacher: mpc-oracle, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100, history: 4}
    seeds: [0]
  - name: dagger-mpc-lstm
    dagger: {teacher: mpc, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100, recurrent: true}
    seeds: [0]
  - name: dagger-mpc-near10    # labels within 1 cm of estimated clearance weighted 10x in the fit
    dagger: {teacher: mpc, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100, near_weight: 10.0}
    seeds: [0]
  - name: dagger-mpc-x10       # 10x the episodes per iteration (stopped early: see its evaluations.json)
    dagger: {teacher: mpc, iterations: 10, episodes: 640, n_envs: 16, validation_episodes: 100}
    seeds: [0]
  - name: dagger-mpc-512x3
    dagger: {teacher: mpc, iterations: 10, episodes: 64, n_envs: 16, validation_episodes: 100, net_arch: [512, 512, 512], epochs: 30}
    seeds: [0]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [tuned, mpc]
  model: best
