"""Evaluate baselines and trained SB3 models on the cc_rl scenarios; write CSV, JSON, Markdown, plots.

The code of the top-level ``evaluate.py`` (a thin entry point over this module, also installed as the
``cc-rl-evaluate`` command):

    python evaluate.py                                   # shipped baselines + models (DEFAULT_MODEL_GLOBS), all scenarios
    python evaluate.py --policy paper,tuned --scenario paper-body --episodes 200 --seed 0 --out results/x
    python evaluate.py --policy logs/sac/paper-body_residual_seed0/best_model.zip --scenario all

``--policy``: a baseline name (``cc_rl.policies.BASELINES``; an MPC with other settings as
``mpc:KEY=VALUE...``, e.g. ``mpc:horizon_steps=8:blocks=4``) or the path of a model saved by
``train.py`` (repeatable or comma list). A model runs on the env variant it was trained on (residual
or direct, and its env kwargs), read from ``<model>.json`` or ``config.json`` beside it (or one folder
up, for checkpoints). Baselines run on the direct env.

Seeds: episode ``i`` of ``--seed s`` uses reset seed ``10_000_000 + 100_000 s + i`` — disjoint from
training (< 1_000_000) and validation (5_000_000 ...) seeds (:mod:`cc_rl.seeds`). Same command -> same numbers.

Outputs in ``--out`` (each written atomically): ``episodes.csv`` (one row per episode: policy,
scenario, episode, seed and the fields of :mod:`cc_rl.metrics`), ``aggregate.json`` (per policy and
scenario, every aggregate metric as mean / 95 % bootstrap CI / n, plus the run's metadata),
``results.md`` (the comparison table, also printed), ``summary.md`` (success / collision per
policy and scenario, training seeds of an agent pooled), ``success_collision.png``, ``clearance.png``,
``trajectory.png`` (episode 0 of each policy on one scenario) and, with ``--video``, one MP4 per policy;
with ``--reward-mode constrained`` (every policy in the constrained task, whatever it was trained on),
``safety.md``: episode return and cost (colliding steps) per policy and scenario, the safe-RL view.
The folder is written whole or not at all: the files go to ``<out>.incomplete/`` (whose
``INCOMPLETE.txt`` names what is written and what is missing) and that folder is renamed to ``<out>``
at the end, so an interrupted run leaves the previous results as they were.

The package: :mod:`cc_rl.experiments.evaluate.specs` (what is evaluated), :mod:`cc_rl.experiments.evaluate.cells` (running
it), :mod:`cc_rl.experiments.evaluate.report` (the text results and the match report), :mod:`cc_rl.experiments.evaluate.media`
(plots, videos) and :mod:`cc_rl.experiments.evaluate.command` (the command line); their public names are here.
"""

from cc_rl.experiments.evaluate.cells import cell_cost_rank, choose_inference, evaluate, evaluate_cell, make_envs, policy_for
from cc_rl.experiments.evaluate.command import build_parser, check_args, evaluate_into, main, run
from cc_rl.experiments.evaluate.media import side_by_side_episode, write_plots, write_side_by_side, write_videos
from cc_rl.experiments.evaluate.report import (
    MATCH_ATOL,
    MATCH_RTOL,
    OUTCOME_FIELDS,
    TABLE_COLUMNS,
    aggregate_rows,
    markdown_table,
    match_report,
    summary_table,
    write_csv,
)
from cc_rl.experiments.evaluate.specs import (
    DEFAULT_EPISODES,
    DEFAULT_MODEL_GLOBS,
    MODELS_DIR,
    PUBLISHED,
    ROOT,
    RUNS_DIR,
    PolicySpec,
    display_path,
    find_metadata,
    load_model,
    model_spec,
    parse_policies,
    parse_scenarios,
)

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_MODEL_GLOBS",
    "MATCH_ATOL",
    "MATCH_RTOL",
    "MODELS_DIR",
    "OUTCOME_FIELDS",
    "PUBLISHED",
    "PolicySpec",
    "ROOT",
    "RUNS_DIR",
    "TABLE_COLUMNS",
    "aggregate_rows",
    "build_parser",
    "cell_cost_rank",
    "check_args",
    "choose_inference",
    "display_path",
    "evaluate",
    "evaluate_cell",
    "evaluate_into",
    "find_metadata",
    "load_model",
    "main",
    "make_envs",
    "markdown_table",
    "match_report",
    "model_spec",
    "parse_policies",
    "parse_scenarios",
    "policy_for",
    "run",
    "side_by_side_episode",
    "summary_table",
    "write_csv",
    "write_plots",
    "write_side_by_side",
    "write_videos",
]
