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
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl import ENV_ID as ENV_DIRECT
from cc_rl import RESIDUAL_ENV_ID as ENV_RESIDUAL
from cc_rl.cli import StagedOutput, UserError, first_line, run_cli, write_atomic, write_text_atomic
from cc_rl.run import SavedRun

_CHECKOUT = Path(__file__).resolve().parent.parent  # this file is <checkout>/cc_rl/evaluate.py
#: The checkout: where the shipped models and the published results are, and what the paths in the
#: results are relative to (an installed, non-editable cc_rl has none: the current folder then).
ROOT = _CHECKOUT if (_CHECKOUT / "baselines").is_dir() else Path.cwd().resolve()
MODELS_DIR = ROOT / "baselines" / "models"
#: The shipped models the main job evaluates beside the baselines: the residual PPO agents, and the
#: DAgger students of the ``mpc`` (the students of the privileged teacher are an ablation, not here).
DEFAULT_MODEL_GLOBS = (MODELS_DIR, "**/*.zip"), (ROOT / "baselines" / "models-dagger", "dagger-mpc_random_seed*/model.zip")
PUBLISHED = ROOT / "baselines" / "results"
#: Where a run without --out writes: a fresh folder per run, never over the published results.
RUNS_DIR = ROOT / "runs" / "evaluate"
DEFAULT_EPISODES = 100


# --------------------------------------------------------------------------------------------------
# Policy specs


class PolicySpec:
    """A policy to evaluate: a baseline name or a saved model with the env it was trained on."""

    def __init__(
        self,
        label: str,
        kind: str,
        env_id: str,
        env_kwargs: Dict[str, Any],
        name: str = "",
        path: Optional[Path] = None,
        meta: Optional[Dict[str, Any]] = None,
    ) -> None:
        self.label, self.kind, self.env_id, self.env_kwargs = label, kind, env_id, env_kwargs
        self.name, self.path, self.meta = name, path, meta or {}
        self.model: Any = None
        #: how a model's network is run: "fixed" (cc_rl.inference, the same on every x86-64 CPU) or
        #: "torch" (SB3's predict, float32, CPU-dependent in the last bits); "torch" where fixed cannot run it
        self.inference = "fixed"

    def __getstate__(self) -> Dict[str, Any]:
        # What a worker process receives (ProcessPoolExecutor pickles every argument, fork or not): the
        # spec without its loaded model, which the worker loads from ``path`` again. A model trained with
        # gSDE holds a non-leaf tensor that torch refuses to pickle (and every model cost a copy per cell).
        state = dict(self.__dict__)
        state["model"] = None
        return state


def find_metadata(zip_path: Path) -> Optional[Path]:
    """``<model>.json``, else ``config.json`` in the model's folder or its parent."""
    for c in (zip_path.with_suffix(".json"), zip_path.parent / "config.json", zip_path.parent.parent / "config.json"):
        if c.is_file():
            return c
    return None


def model_spec(path_str: str) -> PolicySpec:
    """Spec of a saved model; UserError if the file or its metadata is missing or unreadable."""
    p = Path(path_str)
    if not p.is_file():
        raise UserError(f"model file {p} not found")
    mp = find_metadata(p)
    if mp is None:
        raise UserError(f"model {p} has no metadata ({p.with_suffix('.json').name} or config.json beside it); was it saved by train.py?")
    saved = SavedRun.read(mp, require=("algo", "residual"))
    algo, residual = str(saved.algo), bool(saved.residual)
    from cc_rl.sb3 import algo_classes  # (torch and SB3: only once a model is named)

    if algo not in algo_classes():
        raise UserError(f"model metadata {mp}: unknown algo {algo!r}; valid: {list(algo_classes())}")
    env_id = saved.env_id or (ENV_RESIDUAL if residual else ENV_DIRECT)
    if env_id not in (ENV_DIRECT, ENV_RESIDUAL):  # e.g. a v0 model: its observation no longer exists
        raise UserError(
            f"model {p} was trained on {env_id}, which this cc_rl does not provide (it has {ENV_DIRECT} and "
            f"{ENV_RESIDUAL}): retrain it with train.py"
        )
    from cc_rl.rollout import observation_size

    k = int(saved.env_kwargs.get("max_obstacles", 3))
    have = (observation_size(k, env_id == ENV_RESIDUAL) * saved.history,)
    want = saved.observation_shape
    if want is not None and want != have and not saved.hyperparams.get("obs_ablation"):
        raise UserError(
            f"model {p} was trained on observations of shape {want}; {env_id} now gives {have} "
            "(another observation layout): retrain it with train.py"
        )
    limit = saved.hyperparams.get("cost_limit")  # PPO-Lagrangian: one agent per cost limit
    base = saved.env_kwargs.get("base_planner", "tuned") if residual else "tuned"
    teacher = (saved.dagger or {}).get("teacher") if algo.startswith("dagger") else None
    label = (
        f"{algo}-{'residual' if residual else 'direct'}[{saved.scenario},"
        + (f"teacher-{teacher}," if teacher else "")  # a DAgger student: whom it imitates
        + (f"base-{base}," if isinstance(base, str) and base != "tuned" else "")  # the default base is not spelled out
        + (f"limit{float(limit):g}," if limit is not None else "")
        + f"s{'?' if saved.seed is None else saved.seed},{p.stem}]"
    )
    return PolicySpec(label, "model", env_id, saved.env_kwargs, name=algo, path=p, meta=saved.data)


def load_model(spec: PolicySpec) -> Any:
    """Load the SB3 model of ``spec`` (CPU); UserError on a corrupt or foreign file."""
    from cc_rl.sb3 import algo_classes

    cls = algo_classes()[spec.name]
    try:
        return cls.load(str(spec.path), device="cpu")
    except Exception as e:  # noqa: BLE001 - one line for the user
        raise UserError(f"cannot load model {spec.path} as {spec.name.upper()}: {first_line(e)[:200]}") from None


def parse_policies(items: Optional[Sequence[str]]) -> List[PolicySpec]:
    """Specs for ``--policy`` values (comma lists allowed); default baselines + shipped models."""
    from cc_rl.policies import BASELINES, DEFAULT_BASELINES, is_baseline

    names: List[str] = []
    for it in items or []:
        if "=" in it and it.strip().endswith(".zip"):  # LABEL=model.zip, taken whole: the label may hold commas
            names.append(it.strip())
            continue
        names += [s.strip() for s in it.split(",") if s.strip()]
    if not names:
        names = list(DEFAULT_BASELINES) + [str(p) for d, pattern in DEFAULT_MODEL_GLOBS for p in sorted(d.glob(pattern))]
    specs = []
    for n in names:
        label = None
        if "=" in n and n.split("=", 1)[1].endswith(".zip"):  # LABEL=model.zip: the model under a label of the caller's
            label, n = n.split("=", 1)
            if not label or any(c in label for c in "|\n"):
                raise UserError(f"--policy label {label!r} must be non-empty, without '|' or newlines")
        try:
            baseline = is_baseline(n)  # or an MPC or filter with other settings, e.g. mpc:horizon_steps=8:blocks=4
        except ValueError as e:
            raise UserError(str(e)) from None
        if baseline:
            specs.append(PolicySpec(n, "baseline", ENV_DIRECT, {}, name=n))
        elif n.endswith(".zip") or os.sep in n or "/" in n:
            specs.append(model_spec(n))
            if label is not None:
                specs[-1].label = label
        else:
            raise UserError(
                f"unknown policy {n!r}; valid: {list(BASELINES)}, mpc:KEY=VALUE..., tuned+cbf:KEY=VALUE... or a path to a model "
                ".zip saved by train.py"
            )
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise UserError(f"duplicate policies in --policy: {labels}")
    return specs


def parse_scenarios(value: str) -> List[str]:
    from cc_rl.scenarios import SCENARIOS

    names = list(SCENARIOS) if value == "all" else [s.strip() for s in value.split(",") if s.strip()]
    bad = [s for s in names if s not in SCENARIOS]
    if bad or not names:
        raise UserError(f"unknown scenario(s) {bad or [value]}; valid: {list(SCENARIOS)} or 'all'")
    return names


# --------------------------------------------------------------------------------------------------
# Running


def make_envs(spec: PolicySpec, scenario: str, n: int, render_mode: Optional[str] = None) -> List[Any]:
    import gymnasium as gym

    import cc_rl  # noqa: F401  (registers the env ids)

    kw = dict(spec.env_kwargs)
    if render_mode:
        kw["render_mode"] = render_mode
    history = int(spec.meta.get("history", 1))  # a model that sees its last observations (cc_rl.history)
    try:
        envs = [gym.make(spec.env_id, scenario=scenario, **kw) for _ in range(n)]
        if history > 1:
            from cc_rl.history import ObservationHistory

            envs = [ObservationHistory(e, history) for e in envs]
        return envs
    except Exception as e:  # noqa: BLE001
        raise UserError(
            f"cannot make env {spec.env_id} (scenario {scenario}, kwargs {spec.env_kwargs}) for {spec.label}: {first_line(e)}"
        ) from None


def policy_for(spec: PolicySpec, envs: List[Any]) -> Any:
    """The object with ``predict`` for ``spec`` on ``envs`` (checks a model's observation space)."""
    from cc_rl.policies import make_policy

    if spec.kind == "baseline":
        return make_policy(spec.name, env=envs[0], envs=envs)
    if spec.model is None:
        spec.model = load_model(spec)
    want, got = tuple(spec.model.observation_space.shape), tuple(envs[0].observation_space.shape)
    if want != got:
        raise UserError(f"model {spec.path} expects observations of shape {want} but {spec.env_id} gives {got}: incompatible model")
    wa, ga = tuple(spec.model.action_space.shape), tuple(envs[0].action_space.shape)
    if wa != ga:
        raise UserError(f"model {spec.path} has actions of shape {wa} but {spec.env_id} expects {ga}: incompatible model")
    if spec.inference == "fixed":
        from cc_rl.inference import FixedOrderPolicy

        return FixedOrderPolicy(spec.model)
    return spec.model


def choose_inference(specs: Sequence[PolicySpec], inference: str) -> None:
    """Set each model's ``inference``: ``inference``, or "torch" (said on stderr) for a model the
    fixed-order pass cannot run. Loads the models (a worker process loads its own copy again)."""
    from cc_rl.inference import supports

    for spec in specs:
        if spec.kind != "model":
            continue
        spec.inference = inference
        if inference == "fixed":
            if spec.model is None:
                spec.model = load_model(spec)
            why = supports(spec.model)
            if why is not None:
                print(f"cc_rl: {spec.label}: torch inference (the fixed-order pass cannot run it: {why})", file=sys.stderr)
                spec.inference = "torch"


def _evaluate_cell(spec: PolicySpec, scenario: str, episodes: int, seed: int, n_envs: int) -> Tuple[List[Dict[str, Any]], float]:
    """The records of ``spec`` on ``scenario`` (the first holds the trajectory) and the wall time."""
    from cc_rl.rollout import run_episodes
    from cc_rl.seeds import eval_seeds

    t0 = time.time()
    envs = make_envs(spec, scenario, min(n_envs, episodes))
    pol = policy_for(spec, envs)
    recs = run_episodes(envs, pol, eval_seeds(seed, episodes), deterministic=True, trajectory_for=0)
    for e in envs:
        e.close()
    return recs, time.time() - t0


def evaluate(
    specs: List[PolicySpec], scenarios: List[str], episodes: int, seed: int, n_envs: int = 8, verbose: bool = True, workers: int = 1
) -> Tuple[List[Dict[str, Any]], Dict[str, Dict[str, Any]]]:
    """Run every (policy, scenario); return the per-episode rows and example trajectories.

    ``workers > 1`` runs the cells in that many processes (forked: the compiled kernels come along);
    each cell is seeded by its episodes alone, so the rows are the same as with one worker."""
    cells = [(sc, spec) for sc in scenarios for spec in specs]
    results: List[Any] = [None] * len(cells)

    def report(i: int) -> None:
        (sc, spec), (recs, dt) = cells[i], results[i]
        if verbose:
            sr = sum(r["success"] for r in recs) / len(recs)
            cr = sum(r["collided"] for r in recs) / len(recs)
            done = sum(r is not None for r in results)
            print(
                f"[{done:>3}/{len(cells)}] [{sc:>10}] {spec.label:<40} success={sr:.2f} collision={cr:.2f} ({dt:.1f}s)",
                file=sys.stderr,
                flush=True,
            )

    if workers <= 1 or len(cells) == 1:
        for i, (sc, spec) in enumerate(cells):
            results[i] = _evaluate_cell(spec, sc, episodes, seed, n_envs)
            report(i)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # The slow cells (the MPCs, then the safety filters) first, so that no worker is left alone with one at the end.
        order = sorted(range(len(cells)), key=lambda i: (_cell_cost_rank(cells[i][1]), i))
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as pool:
            futs = {pool.submit(_evaluate_cell, cells[i][1], cells[i][0], episodes, seed, n_envs): i for i in order}
            for f in as_completed(futs):
                i = futs[f]
                try:
                    results[i] = f.result()
                except UserError:
                    for g in futs:
                        g.cancel()
                    raise
                report(i)
    rows: List[Dict[str, Any]] = []
    trajs: Dict[str, Dict[str, Any]] = {}
    for (sc, spec), (recs, _) in zip(cells, results):
        for i, r in enumerate(recs):
            if "trajectory" in r:
                trajs[f"{spec.label}|{sc}"] = r.pop("trajectory")
            rows.append({"policy": spec.label, "scenario": sc, "episode": i, **r})
    return rows, trajs


def _cell_cost_rank(spec: PolicySpec) -> int:
    """0 for the policies whose cells take longest (an MPC: a search per decision, also as a residual
    agent's base), 1 for a safety filter (a programme per decision, also as a base), 2 for the rest:
    the order the worker pool starts them in."""
    base = spec.env_kwargs.get("base_planner") if spec.kind == "model" else None
    names = [spec.name] + ([base] if isinstance(base, str) else [])
    if any(n.startswith("mpc") for n in names):
        return 0
    from cc_rl.config import is_filter_name

    return 1 if any(is_filter_name(n) for n in names) else 2


#: ``episodes.csv`` columns that say what happened (and which episode): equal, or the runs differ.
OUTCOME_FIELDS = ("policy", "scenario", "episode", "seed", "success", "collided", "length", "cost")
#: The float fields' tolerance of the WITHIN TOLERANCE verdict: ``|a - b| <= ATOL + RTOL * max(|a|, |b|)``.
#: (Observed across CPUs with torch inference: at most 2.4e-4 relative, in clearances near zero.)
MATCH_RTOL, MATCH_ATOL = 1e-3, 1e-6


def _float_gap(a: str, b: str) -> Optional[Tuple[float, float]]:
    """``(absolute, relative)`` difference of two float cells, or None if either is not a number."""
    try:
        x, y = float(a), float(b)
    except ValueError:
        return None
    if x == y or (math.isnan(x) and math.isnan(y)):
        return 0.0, 0.0
    d = abs(x - y)
    return d, d / max(abs(x), abs(y))


def match_report(new_csv: Path, ref_csv: Path, new_name: Optional[Path] = None, learned: Sequence[str] = ()) -> Tuple[bool, str]:
    """Compare two ``episodes.csv`` row by row (every field, as written): ``(equal, Markdown report)``.

    The report's third line is the verdict: ``MATCH`` (every field equal), ``MATCH WITHIN TOLERANCE``
    (the same episodes with the same outcomes, :data:`OUTCOME_FIELDS`, and every float field within
    :data:`MATCH_RTOL` / :data:`MATCH_ATOL`; it names the fields, the largest difference and, when only
    the ``learned`` policies' rows differ, why: their networks), or ``DIFFERENT``."""
    import csv

    def load(p: Path) -> Dict[Tuple[str, str, str], Dict[str, str]]:
        with open(p, newline="") as f:
            return {(r["policy"], r["scenario"], r["episode"]): r for r in csv.DictReader(f)}

    new, ref = load(new_csv), load(ref_csv)
    missing, extra = sorted(set(ref) - set(new)), sorted(set(new) - set(ref))
    differ = [(k, [f for f in ref[k] if new[k].get(f) != ref[k][f]]) for k in sorted(set(new) & set(ref))]
    differ = [(k, fs) for k, fs in differ if fs]
    equal = not (missing or extra or differ)
    # within tolerance: no outcome differs and every differing float is close
    worst: Dict[str, Tuple[float, float]] = {}
    close = not (missing or extra)
    for k, fs in differ:
        for f in fs:
            gap = None if f in OUTCOME_FIELDS else _float_gap(ref[k][f], new[k].get(f, ""))
            # (written so that a NaN gap, one side NaN, is no match)
            if gap is None or not gap[0] <= MATCH_ATOL + MATCH_RTOL * max(abs(float(ref[k][f])), abs(float(new[k][f]))):
                close = False
                continue
            w = worst.get(f, (0.0, 0.0))
            worst[f] = (max(w[0], gap[0]), max(w[1], gap[1]))
    lines = [f"# Match report: `{_display_path(new_name or new_csv)}` against `{_display_path(ref_csv)}`", ""]
    n_shared = len(set(new) & set(ref))
    if equal:
        lines.append(f"MATCH: all {len(new)} episodes equal the reference, every field.")
    elif close:
        pols = sorted({k[0] for k, _ in differ})
        lines.append(
            f"MATCH WITHIN TOLERANCE: all {len(new)} episodes have the reference's outcomes ({', '.join(OUTCOME_FIELDS[4:])}); "
            f"{len(differ)} differ in float fields, each within {MATCH_RTOL:g} relative or {MATCH_ATOL:g} absolute "
            f"(largest: " + ", ".join(f"{f} {a:.2g} ({r:.2g} relative)" for f, (a, r) in sorted(worst.items())) + ")."
        )
        lines.append("")
        if set(pols) <= set(learned):
            lines.append(
                "Only learned policies' episodes differ (" + ", ".join(pols) + "): their actions come from a network, and "
                "torch's float32 inference rounds differently on different CPUs (AVX2, AVX-512, MKL or oneDNN kernels); in "
                "closed loop those last bits reach every float of an episode. `--inference fixed` (the default) runs the "
                "networks in a fixed-order float64 pass that gives the same actions on any x86-64 CPU; a reference made "
                "with torch inference matches only within tolerance."
            )
        else:
            lines.append(
                "Episodes of policies computed by cc_rl's compiled code differ (" + ", ".join(pols) + "): not expected "
                "from the CPU alone; compare the package versions with constraints.txt."
            )
    else:
        lines.append(
            f"DIFFERENT: {len(differ)} of {n_shared} shared episodes differ; {len(missing)} reference episodes "
            f"missing here, {len(extra)} episodes not in the reference."
        )
    if not equal:
        cells: Dict[Tuple[str, str], int] = {}
        for (pol, sc, _), _fs in differ:
            cells[(pol, sc)] = cells.get((pol, sc), 0) + 1
        if cells:
            lines += ["", "| policy | scenario | episodes that differ |", "|---|---|---|"]
            lines += [f"| {pol} | {sc} | {n} |" for (pol, sc), n in sorted(cells.items())]
        for (pol, sc, ep), fs in differ[:5]:
            lines.append(
                f"- {pol} / {sc} / episode {ep}: " + ", ".join(f"{f} {ref[(pol, sc, ep)][f]} -> {new[(pol, sc, ep)][f]}" for f in fs[:4])
            )
        for name, keys in (("missing", missing), ("not in the reference", extra)):
            if keys:
                lines.append(f"- {name}: " + ", ".join("/".join(k) for k in keys[:5]) + (" ..." if len(keys) > 5 else ""))
    return equal, "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# Writing


def _display_path(path: Path) -> str:
    """``path`` relative to the repository when inside it (results stay identical across clones)."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def write_csv(path: Path, rows: List[Dict[str, Any]]) -> None:
    from cc_rl.metrics import EPISODE_FIELDS

    cols = ["policy", "scenario", "episode", "seed", *EPISODE_FIELDS]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(r[k])) if isinstance(r[k], float) else r[k]) for k in cols})
    write_text_atomic(path, buf.getvalue())


def aggregate_rows(
    rows: List[Dict[str, Any]], labels: List[str], scenarios: List[str], n_resamples: int, seed: int
) -> Dict[str, Dict[str, Any]]:
    from cc_rl.metrics import aggregate

    out: Dict[str, Dict[str, Any]] = {}
    for lab in labels:
        out[lab] = {}
        for sc in scenarios:
            recs = [r for r in rows if r["policy"] == lab and r["scenario"] == sc]
            out[lab][sc] = aggregate(recs, n_resamples=n_resamples, seed=seed)
    return out


TABLE_COLUMNS = [
    ("success_rate", "success", "{:.2f}", 1.0),
    ("collision_rate", "collision", "{:.2f}", 1.0),
    ("min_clearance_m", "min clearance (mm)", "{:.1f}", 1000.0),
    ("min_clearance_cvar10_m", "worst-10% clearance (mm)", "{:.1f}", 1000.0),
    ("time_to_goal_s", "time to goal (s)", "{:.2f}", 1.0),
    ("final_tip_error_m", "final tip error (mm)", "{:.1f}", 1000.0),
    ("effort", "effort", "{:.3f}", 1.0),
    ("est_tip_error_m", "est. tip error (mm)", "{:.1f}", 1000.0),
    ("return", "return", "{:.1f}", 1.0),
]


def summary_table(
    agg: Dict[str, Dict[str, Any]],
    scenarios: List[str],
    episodes: int,
    metrics: Tuple[str, ...] = ("success_rate", "collision_rate"),
    fmt: str = ".2f",
    what: str = "Success / collision rate",
) -> str:
    """``metrics`` (joined by " / ") per policy and scenario, with the seeds of a trained agent pooled
    into one row: the mean over seeds and, in brackets, the lowest and highest seed."""
    from cc_rl.stats import group_of

    groups: Dict[str, List[str]] = {}
    for lab in agg:
        groups.setdefault(group_of(lab), []).append(lab)
    lines = [
        f"{what} per scenario ({episodes} evaluation episodes per policy and scenario). "
        "Baselines: mean [95% bootstrap CI]. Trained agents: mean over training seeds [lowest, highest seed].",
        "",
        "| policy | seeds | " + " | ".join(scenarios) + " |",
        "|" + "---|" * (2 + len(scenarios)),
    ]
    for name, labs in groups.items():
        cells = []
        for sc in scenarios:
            parts = []
            for metric in metrics:
                vals = [agg[lab][sc][metric]["mean"] for lab in labs]
                if len(labs) == 1:
                    a = agg[labs[0]][sc][metric]
                    parts.append(f"{a['mean']:{fmt}} [{a['ci_low']:{fmt}}, {a['ci_high']:{fmt}}]")
                else:
                    parts.append(f"{sum(vals) / len(vals):{fmt}} [{min(vals):{fmt}}, {max(vals):{fmt}}]")
            cells.append(" / ".join(parts))
        lines.append(f"| {name} | {len(labs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_table(agg: Dict[str, Dict[str, Any]], scenarios: List[str], episodes: int, seed: int) -> str:
    """The comparison table: mean [95 % bootstrap CI] per policy and scenario."""
    from cc_rl.metrics import format_ci
    from cc_rl.seeds import eval_seeds

    head = "| scenario | policy | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |"
    sep = "|" + "---|" * (2 + len(TABLE_COLUMNS))
    lines = [
        f"Evaluation: {episodes} episodes per cell, eval seed {seed} (reset seeds {eval_seeds(seed, 1)[0]}..), "
        "mean [95% percentile-bootstrap CI]. time to goal: over episodes that reached the goal.",
        "",
        head,
        sep,
    ]
    for sc in scenarios:
        for lab in agg:
            a = agg[lab][sc]
            cells = [format_ci(a[m], f, s) for m, _, f, s in TABLE_COLUMNS]
            if a["time_to_goal_s"]["n"] < a["episodes"]["n"]:
                cells[4] += f" (n={a['time_to_goal_s']['n']})"
            lines.append(f"| {sc} | {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _savefig(fig: Any, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def write_plots(
    out: Path, rows: List[Dict[str, Any]], agg: Dict[str, Dict[str, Any]], trajs: Dict[str, Dict[str, Any]], scenarios: List[str]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = list(agg)
    x = np.arange(len(scenarios))
    w = 0.8 / max(1, len(labels))
    # one distinct colour per policy (the default cycle repeats after 10)
    colours = plt.get_cmap("tab20" if len(labels) > 10 else "tab10")(np.arange(len(labels)) % 20)
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.6 * len(scenarios) + 2), 6), sharex=True)
    for ax, m, title in ((axes[0], "success_rate", "success rate"), (axes[1], "collision_rate", "collision rate")):
        for j, lab in enumerate(labels):
            mean = np.array([agg[lab][sc][m]["mean"] for sc in scenarios])
            lo = np.array([agg[lab][sc][m]["ci_low"] for sc in scenarios])
            hi = np.array([agg[lab][sc][m]["ci_high"] for sc in scenarios])
            ax.bar(x + (j - (len(labels) - 1) / 2) * w, mean, w, yerr=[mean - lo, hi - mean], capsize=2, label=lab, color=colours[j])
        ax.set_ylabel(title)
        ax.set_ylim(0, 1.05)
    axes[1].set_xticks(x, scenarios)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[0].set_title("95% bootstrap CIs")
    _savefig(fig, out / "success_collision.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, len(scenarios), figsize=(3.2 * len(scenarios), 3.6), squeeze=False, sharey=True)
    for ax, sc in zip(axes[0], scenarios):
        data = [[1000 * r["min_clearance_m"] for r in rows if r["policy"] == lab and r["scenario"] == sc] for lab in labels]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), [str(i) for i in range(len(labels))])
        ax.axhline(0.0, color="r", lw=0.8)
        ax.set_title(sc)
    axes[0][0].set_ylabel("min clearance per episode (mm)")
    fig.text(0.5, -0.02, "  ".join(f"{i}: {lab}" for i, lab in enumerate(labels)), ha="center", fontsize=7, wrap=True)
    _savefig(fig, out / "clearance.png")
    plt.close(fig)

    sc = "paper-body" if "paper-body" in scenarios else scenarios[0]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for lab in labels:
        t = trajs.get(f"{lab}|{sc}")
        if t is None or len(t.get("tip_error_m", [])) == 0:
            continue
        steps = np.arange(1, len(t["tip_error_m"]) + 1)
        axes[0].plot(steps, 1000 * np.asarray(t["tip_error_m"]), label=lab)
        axes[1].plot(steps, 1000 * np.asarray(t["clearance_m"]), label=lab)
    axes[0].set_ylabel("true tip error (mm)")
    axes[1].set_ylabel("true body clearance (mm)")
    axes[1].axhline(0.0, color="r", lw=0.8)
    for ax in axes:
        ax.set_xlabel("step (dt = 25 ms)")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"example trajectory: {sc}, episode 0")
    _savefig(fig, out / "trajectory.png")
    plt.close(fig)


def write_videos(out: Path, specs: List[PolicySpec], scenario: str, seed: int) -> None:
    """One MP4 per policy of episode 0 on ``scenario`` (needs the env's rgb_array render + moviepy)."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise UserError("--video needs moviepy (pip install 'cc_rl[video]')") from None
    from gymnasium.wrappers import RecordVideo

    from cc_rl.rollout import run_episodes
    from cc_rl.seeds import eval_seeds

    for spec in specs:
        env = make_envs(spec, scenario, 1, render_mode="rgb_array")[0]
        name = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in spec.label)
        env = RecordVideo(env, str(out / "videos"), name_prefix=f"{name}_{scenario}", episode_trigger=lambda i: i == 0, disable_logger=True)
        run_episodes([env], policy_for(spec, [env]), eval_seeds(seed, 1))
        env.close()


def side_by_side_episode(rows: List[Dict[str, Any]], a: str, b: str, scenario: str) -> Tuple[int, str]:
    """The test episode to show ``a`` beside ``b``: the first where ``a`` collides and ``b`` does not
    (else where their outcomes differ, else episode 0), and why it was chosen."""
    out = {(r["policy"], int(r["episode"])): r for r in rows if r["scenario"] == scenario}
    eps = sorted(e for (p, e) in out if p == a and (b, e) in out)
    for test, why in (
        (lambda x, y: x["collided"] and not y["collided"], f"the first test episode in which {a} collides and {b} does not"),
        (lambda x, y: x["success"] != y["success"], f"the first test episode in which {a} and {b} differ in success"),
    ):
        for e in eps:
            if test(out[(a, e)], out[(b, e)]):
                return e, why
    return 0, "test episode 0"


def write_side_by_side(
    path: Path, specs: Sequence[PolicySpec], scenario: str, episode: int, seed: int, caption: str, every: int = 2
) -> None:
    """An animated GIF of ``specs`` side by side on one test episode (the env's own frames, with its
    legend and readout, and the policy's name above each), every ``every``-th step, in real time."""
    from PIL import Image, ImageDraw

    from cc_rl.rollout import takes_episode_start
    from cc_rl.seeds import eval_seeds

    envs = [make_envs(sp, scenario, 1, render_mode="rgb_array")[0] for sp in specs]
    pols = [policy_for(sp, [e]) for sp, e in zip(specs, envs)]
    stateful = [takes_episode_start(p) for p in pols]
    s = eval_seeds(seed, episode + 1)[episode]
    obs = [e.reset(seed=s)[0] for e in envs]
    done = [False] * len(envs)
    frames, last = [], [e.render() for e in envs]
    t = 0
    while not all(done):
        for i, (e, p) in enumerate(zip(envs, pols)):
            if done[i]:
                continue
            kw = {"episode_start": np.array([t == 0])} if stateful[i] else {}
            a, _ = p.predict(obs[i], deterministic=True, **kw)
            obs[i], _, term, trunc, _ = e.step(a)
            done[i] = bool(term or trunc)
            last[i] = e.render()
        if t % every == 0 or all(done):
            w, h = 320, 320
            canvas = Image.new("RGB", (w * len(envs), h + 34), "white")
            draw = ImageDraw.Draw(canvas)
            for i, (sp, fr) in enumerate(zip(specs, last)):
                canvas.paste(Image.fromarray(fr).resize((w, h), Image.Resampling.LANCZOS), (i * w, 34))
                draw.text((i * w + 6, 2), sp.label[:48], fill="black")
            draw.text((6, 18), f"{scenario}: {caption} (reset seed {s})", fill="#555555")
            frames.append(canvas.convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
        t += 1
    for e in envs:
        e.close()
    dt_ms = int(round(1000 * every * envs[0].unwrapped.arm.dt_s))
    write_atomic(
        path, lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=dt_ms, loop=0, optimize=True)
    )


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description="Evaluate cc_rl baselines and trained models (no arguments: the shipped comparison).",
        epilog="A model .zip is code as well as weights: SB3 unpickles parts of it when it loads (and checkpoint .pkl "
        "files are pickles), so a crafted file runs what it likes. Evaluate models from sources you trust; cc_rl reads "
        "the metadata beside a zip (config.json or <model>.json) and refuses a foreign env or observation layout "
        "before loading it, which does not make an untrusted file safe.",
    )
    ap.add_argument(
        "--policy",
        action="append",
        default=None,
        help="baseline name or model .zip (repeatable or comma list), or LABEL=model.zip (one per --policy)",
    )
    ap.add_argument("--scenario", default="all", help="scenario name, comma list or 'all'")
    ap.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per policy and scenario")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed (reset seeds 10_000_000 + 100_000 seed + i)")
    ap.add_argument(
        "--out", default=None, help="output folder (default: a fresh runs/evaluate/<time>/; --out baselines/results republishes)"
    )
    ap.add_argument(
        "--compare",
        default=None,
        metavar="DIR",
        help="compare episodes.csv with DIR's (default, without --out and "
        "with the default policies, scenarios, episodes and seed: the published baselines/results); 'none': no comparison",
    )
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes evaluating (policy, scenario) cells")
    ap.add_argument(
        "--poi-bootstrap",
        type=int,
        default=0,
        help="bootstrap replications for the CIs of the probability of improvement (0: point estimates; ~0.4 s per replication and cell)",
    )
    ap.add_argument("--video", action="store_true", help="also record episode 0 of each policy (first scenario) as MP4")
    ap.add_argument("--n-envs", type=int, default=8, help="envs stepped in lockstep per (policy, scenario)")
    ap.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples for the CIs")
    ap.add_argument(
        "--inference",
        default="fixed",
        choices=["fixed", "torch"],
        help="how models' networks run: 'fixed' (default), a fixed-order float64 pass that gives the same actions on "
        "every x86-64 CPU; 'torch', SB3's float32 predict, whose last bits depend on the CPU",
    )
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument(
        "--reward-mode",
        default="as-trained",
        choices=["as-trained", "penalty", "constrained"],
        help="the task every policy runs in: as trained (default), or one for all; 'constrained' (no episode "
        "end at a collision) makes the episode cost the number of colliding steps, and adds safety.md",
    )
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


def _evaluate_into(staged: StagedOutput, args: argparse.Namespace, argv: List[str], scenarios: List[str], specs: List[PolicySpec]) -> str:
    """Run the evaluation and write every part of the results into ``staged``; returns the table."""
    t0 = time.time()
    rows, trajs = evaluate(specs, scenarios, args.episodes, args.seed, args.n_envs, workers=args.workers)
    labels = [s.label for s in specs]
    agg = aggregate_rows(rows, labels, scenarios, args.bootstrap, args.seed)
    from cc_rl.seeds import eval_seeds
    from cc_rl.stats import rliable_summary

    rl = rliable_summary(rows, labels, scenarios, reps=args.bootstrap, poi_reps=args.poi_bootstrap, seed=args.seed)
    write_csv(staged.path("episodes.csv"), rows)
    staged.finished("episodes.csv")
    meta = {
        "command": "python evaluate.py " + " ".join(argv),
        "episodes": args.episodes,
        "eval_seed": args.seed,
        "reward_mode": args.reward_mode,
        "reset_seeds": [eval_seeds(args.seed, args.episodes)[0], eval_seeds(args.seed, args.episodes)[-1]],
        "bootstrap_resamples": args.bootstrap,
        "probability_of_improvement_bootstrap_resamples": args.poi_bootstrap,
        "confidence": 0.95,
        "policies": {
            s.label: {
                "kind": s.kind,
                "env_id": s.env_id,
                "env_kwargs": s.env_kwargs,
                **({"path": _display_path(s.path), "inference": s.inference} if s.path else {}),
            }
            for s in specs
        },
        "scenarios": scenarios,
        "wall_time_s": round(time.time() - t0, 1),
    }
    write_text_atomic(staged.path("aggregate.json"), json.dumps({"meta": meta, "results": agg, "rliable": rl}, indent=1, default=float))
    staged.finished("aggregate.json")
    table = markdown_table(agg, scenarios, args.episodes, args.seed)
    write_text_atomic(staged.path("results.md"), table)
    staged.finished("results.md")
    write_text_atomic(staged.path("summary.md"), summary_table(agg, scenarios, args.episodes))
    staged.finished("summary.md")
    if args.reward_mode == "constrained":
        write_text_atomic(
            staged.path("safety.md"),
            summary_table(
                agg,
                scenarios,
                args.episodes,
                ("return", "cost"),
                ".1f",
                "Episode return / episode cost (colliding steps), constrained task,",
            ),
        )
        staged.finished("safety.md")
    if not args.no_plots:
        write_plots(staged.stage, rows, agg, trajs, scenarios)
        staged.finished("plots")
    if args.video:
        write_videos(staged.stage, specs, scenarios[0], args.seed)
        by_label = {sp.label: sp for sp in specs}
        agents = [sp for sp in specs if sp.kind == "model"]
        if "tuned" in by_label and agents:  # the planner beside the agent that collides least on the first scenario
            sc = scenarios[0]
            best = min(agents, key=lambda sp: (agg[sp.label][sc]["collision_rate"]["mean"], -agg[sp.label][sc]["success_rate"]["mean"]))
            ep, why = side_by_side_episode(rows, "tuned", best.label, sc)
            write_side_by_side(staged.path(f"side_by_side_{sc}.gif"), [by_label["tuned"], best], sc, ep, args.seed, why)
        staged.finished("videos")
    if args.compare_to is not None:
        # named where it will be once the staged folder is renamed, not where it is being written
        learned = [sp.label for sp in specs if sp.kind == "model"]
        equal, text = match_report(staged.path("episodes.csv"), args.compare_to, new_name=staged.out / "episodes.csv", learned=learned)
        write_text_atomic(staged.path("match.md"), text)
        staged.finished("match.md")
        args.match_verdict = text.splitlines()[2]
    return table


def check_args(args: argparse.Namespace) -> List[str]:
    """The checks of evaluate.py's arguments that need no model (the sweep runs them before any
    training): UserError naming the first bad one; returns the scenarios."""
    if args.episodes < 1 or args.episodes > 100_000:
        raise UserError(f"--episodes must be in [1, 100000], got {args.episodes}")
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.n_envs < 1 or args.bootstrap < 1 or args.workers < 1 or args.poi_bootstrap < 0:
        raise UserError("--n-envs, --bootstrap and --workers must be >= 1, --poi-bootstrap >= 0")
    return parse_scenarios(args.scenario)


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    scenarios = check_args(args)
    specs = parse_policies(args.policy)  # (before torch is imported: a bad name is said at once)
    import torch as th

    th.set_num_threads(1)  # before any model is loaded or run
    choose_inference(specs, args.inference)
    if args.reward_mode != "as-trained":  # success and collision do not depend on it; return and cost do
        for sp in specs:
            sp.env_kwargs = {**sp.env_kwargs, "reward_mode": args.reward_mode}
    t0 = time.time()
    out = Path(args.out) if args.out else RUNS_DIR / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    # the main job (no --out, the default set): check it against the published results
    default_run = (
        args.out is None
        and args.policy is None
        and args.scenario == "all"
        and args.episodes == DEFAULT_EPISODES
        and args.seed == 0
        and args.reward_mode == "as-trained"
        and args.inference == "fixed"
    )
    if args.compare is None:
        args.compare_to = PUBLISHED / "episodes.csv" if default_run and (PUBLISHED / "episodes.csv").is_file() else None
    elif args.compare == "none":
        args.compare_to = None
    else:
        args.compare_to = Path(args.compare) / "episodes.csv" if Path(args.compare).is_dir() else Path(args.compare)
        if not args.compare_to.is_file():
            raise UserError(f"--compare: no episodes.csv at {args.compare}")
        try:  # checked now, not after the whole evaluation
            with open(args.compare_to, newline="") as f:
                header = next(csv.reader(f), [])
        except (OSError, UnicodeDecodeError) as e:
            raise UserError(f"--compare: cannot read {args.compare_to}: {e}") from None
        if not {"policy", "scenario", "episode"} <= set(header):
            raise UserError(f"--compare: {args.compare_to} is not an episodes.csv of evaluate.py (no policy/scenario/episode columns)")
    args.match_verdict = None
    parts = (
        ["episodes.csv", "aggregate.json", "results.md", "summary.md"]
        + (["safety.md"] if args.reward_mode == "constrained" else [])
        + ([] if args.no_plots else ["plots"])
        + (["videos"] if args.video else [])
        + (["match.md"] if args.compare_to else [])
    )
    # created (and checked writable) before the evaluation, so that nothing is lost at the end
    staged = StagedOutput(out, parts, "python evaluate.py " + " ".join(argv))
    try:
        table = _evaluate_into(staged, args, argv, scenarios, specs)
    except UserError:
        staged.discard()  # bad input found on the way (e.g. a model's layout): no result files
        raise
    staged.commit()
    print(table)
    print(
        f"wrote {out}/episodes.csv, aggregate.json, results.md{'' if args.no_plots else ', *.png'} in {time.time() - t0:.0f}s",
        file=sys.stderr,
    )
    if args.match_verdict:
        print(f"{args.match_verdict} ({_display_path(args.compare_to)}; details in {out}/match.md)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
