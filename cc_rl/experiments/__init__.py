"""The experiment tools, the top floor of cc_rl (nothing below imports them): a training run typed
once (:mod:`~cc_rl.experiments.run`), the trainer (:mod:`~cc_rl.experiments.train`) and its SB3 glue
(:mod:`~cc_rl.experiments.sb3`, :mod:`~cc_rl.experiments.sb3_vec_env`,
:mod:`~cc_rl.experiments.lagrangian`, :mod:`~cc_rl.experiments.checkpoints`,
:mod:`~cc_rl.experiments.history`), the evaluator (:mod:`~cc_rl.experiments.evaluate`), the studies
built on them (learnability and its ablations, sweep, dagger, distill_limits, her, front, curves,
reproduce) and the numbers' tools (stats, bench). The studies and tools are commands
(``python -m cc_rl.experiments.<name> --help``); the glue modules (run, sb3, sb3_vec_env, lagrangian,
checkpoints, history, ablation) are libraries."""
