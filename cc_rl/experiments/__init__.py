"""The experiment tools, the top floor of cc_rl (nothing below imports them): a training run typed
once (:mod:`~cc_rl.experiments.run`), the trainer (:mod:`~cc_rl.experiments.train`) and its SB3 glue
(:mod:`~cc_rl.experiments.sb3`, :mod:`~cc_rl.experiments.sb3_vec_env`,
:mod:`~cc_rl.experiments.lagrangian`, :mod:`~cc_rl.experiments.checkpoints`,
:mod:`~cc_rl.experiments.history`), the evaluator (:mod:`~cc_rl.experiments.evaluate`), the studies
built on them (learnability, ablation, sweep, dagger, distill_limits, her, front, curves,
reproduce) and the numbers' tools (stats, bench). Each study is a command:
``python -m cc_rl.experiments.<name> --help``."""
