"""Hyperparameter search: Optuna picks, Ray runs, the benchmark's validation prunes.

``python -m cc_rl.experiments.sweep SPEC.yaml --optimize`` (the spec's ``optimize:`` section, see :mod:`cc_rl.experiments.sweep`).
Optuna is the search algorithm (its TPE sampler, seeded, and its median pruner) with Optuna's own
storage: a journal file, ``<root>/optimize/study.journal``, which the driver and every Ray worker open
(on a cluster: a shared file system). Each trial is one train.py run (``cc_rl.experiments.train.main``) in a Ray
worker, in ``<root>/optimize/trial_<n>/``, with the sampled values as ``-params``. After each
validation the worker reports the validation score, success rate - collision rate (the score that
selects ``best_model.zip``), and the pruner may end the trial there. A trial's value is its best
validation score. Rerunning continues the study (trials left running by a killed search are marked
failed and not counted).

The best trial's parameters are written as an rl-baselines3-zoo hyperparameter file,
``<root>/optimize/best_hyperparams.yml``: the algorithm's YAML with the best values set in the
section of the env id searched, which ``train.py --algo A -conf <that file>`` reads.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

from cc_rl.cli import UserError
from cc_rl.experiments.sweep.cluster import check_address, check_cpus, connect
from cc_rl.experiments.sweep.spec import DEFAULT_RUN, Run, check_keys, check_run

STUDY_NAME = "cc_rl"


def _distributions(params: Dict[str, Any]) -> Dict[str, Any]:
    """Optuna distributions of the spec's ``params`` (``{low, high[, log][, type: int]}`` or ``{choices}``)."""
    import optuna

    out: Dict[str, Any] = {}
    if not isinstance(params, dict) or not params:
        raise UserError("optimize.params must be a non-empty mapping of hyperparameter names to ranges")
    for name, p in params.items():
        where = f"optimize.params.{name}"
        check_keys(p, ("low", "high", "log", "type", "choices"), where)
        if "choices" in p:
            if not isinstance(p["choices"], list) or not p["choices"]:
                raise UserError(f"{where}.choices must be a non-empty list")
            out[name] = optuna.distributions.CategoricalDistribution(p["choices"])
            continue
        if "low" not in p or "high" not in p:
            raise UserError(f"{where} needs low and high (or choices)")
        kind = p.get("type", "float")
        if kind not in ("float", "int"):
            raise UserError(f"{where}.type must be float or int, got {kind!r}")
        low, high = p["low"], p["high"]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (low, high)) or low >= high:
            raise UserError(f"{where}: low and high must be finite numbers with low < high, got {low!r}, {high!r}")
        if kind == "int" and not (float(low).is_integer() and float(high).is_integer()):
            raise UserError(f"{where}: type int needs integer low and high, got {low!r}, {high!r}")
        try:
            if kind == "int":
                out[name] = optuna.distributions.IntDistribution(int(low), int(high), log=bool(p.get("log", False)))
            else:
                out[name] = optuna.distributions.FloatDistribution(float(low), float(high), log=bool(p.get("log", False)))
        except ValueError as e:  # e.g. log: true with low <= 0
            raise UserError(f"{where}: {e}") from None
    return out


def _storage(path: Path) -> Any:
    import optuna
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(path)))


def make_pruner(pr: Dict[str, Any]) -> Any:
    """The spec's median pruner (the driver's and every worker's: a worker decides the pruning)."""
    import optuna

    return optuna.pruners.MedianPruner(n_startup_trials=int(pr.get("n_startup_trials", 3)), n_warmup_steps=int(pr.get("n_warmup_steps", 0)))


def _trial_task(argv: List[str], log: str, journal: str, trial_id: int, pruner_spec: Dict[str, Any]) -> Dict[str, Any]:
    """Ray task: one trial's train.py run; reports each validation score to the study and stops when pruned."""
    import contextlib
    import os

    import optuna
    import ray

    import cc_rl.experiments.train

    study = optuna.load_study(study_name=STUDY_NAME, storage=_storage(Path(journal)), pruner=make_pruner(pruner_spec))
    trial = optuna.trial.Trial(study, trial_id)
    scores: List[float] = []
    pruned: Dict[str, Optional[int]] = {"at": None}

    def on_validation(step: int, summary: Dict[str, float]) -> bool:
        score = float(summary["success_rate"] - summary["collision_rate"])
        scores.append(score)
        trial.report(score, step)
        if trial.should_prune():
            pruned["at"] = step
            return False
        return True

    t0 = time.time()
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        rc = cc_rl.experiments.train.main(argv, on_validation=on_validation)
    return {
        "rc": int(rc),
        "scores": scores,
        "pruned_at": pruned["at"],
        "node": ray.get_runtime_context().get_node_id(),
        "pid": os.getpid(),
        "seconds": round(time.time() - t0, 1),
    }


def best_yaml(algo: str, env_id: str, params: Dict[str, Any], conf_file: Any, header: str) -> str:
    """The algorithm's hyperparameter YAML with ``params`` set in the ``env_id`` section (zoo format)."""
    import yaml

    from cc_rl.experiments.train import DEFAULT_CONF_DIR
    from cc_rl.resources import read_yaml

    src = Path(conf_file) if conf_file else DEFAULT_CONF_DIR / f"{algo}.yml"
    doc = copy.deepcopy(read_yaml(src, "hyperparameter file") or {})
    doc.setdefault(env_id, {})
    doc[env_id] = {**(doc[env_id] or {}), **params}
    lines = "".join(f"# {x}\n" for x in header.splitlines())
    return lines + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)


def optimize(spec: Dict[str, Any], spec_path: Path, root: Path, args: argparse.Namespace) -> int:
    """Run the spec's search; write ``best_hyperparams.yml``. Returns the exit code."""
    import optuna

    from cc_rl.cli import check_writable, write_text_atomic
    from cc_rl.experiments.run import run_dir_for
    from cc_rl.experiments.train import env_id_for, resolve

    opt = spec.get("optimize")
    if not opt:
        raise UserError(f"--optimize: {spec_path} has no optimize: section")
    run_keys = {**copy.deepcopy(DEFAULT_RUN), **copy.deepcopy(spec.get("defaults", {}) or {}), **copy.deepcopy(opt.get("run", {}) or {})}
    seed = int(run_keys.pop("seed", 0))
    run_keys["seeds"] = [seed]
    check_run(run_keys, "optimize.run")
    if run_keys["algo"] == "dagger":
        raise UserError(
            "optimize.run: algo dagger is not searched by --optimize (its trials are train.py runs); use a grid of dagger options"
        )
    dists = _distributions(opt.get("params"))
    n_trials = args.n_trials if args.n_trials is not None else opt.get("n_trials", 20)
    if not isinstance(n_trials, int) or isinstance(n_trials, bool):
        raise UserError(f"n_trials must be an integer, got {n_trials!r}")
    if n_trials < 1:
        raise UserError(f"n_trials must be >= 1, got {n_trials}")
    if run_keys["eval_freq"] <= 0 or run_keys["eval_freq"] > run_keys["steps"]:
        raise UserError("optimize.run: eval_freq must be in (0, steps]: the pruner and the trial's value need validations")
    pr = check_keys(opt.get("pruner", {}) or {}, ("n_startup_trials", "n_warmup_steps"), "optimize.pruner")
    out_dir = root / "optimize"

    def trial_run(number: int, values: Dict[str, Any]) -> Run:
        keys = copy.deepcopy(run_keys)
        keys["hyperparams"] = {**keys["hyperparams"], **values}
        name = f"trial_{number:04d}"
        return Run(
            name,
            seed,
            keys,
            run_dir_for(out_dir / name, keys["algo"], keys["scenario"], keys["residual"], seed),
            out_dir / name / "train.log",
        )

    # train.py's own checks on a trial with the ranges' lower ends, before anything starts
    probe = {n: (d.choices[0] if hasattr(d, "choices") else d.low) for n, d in dists.items()}
    try:
        resolve(trial_run(0, probe).train_run())
    except UserError as e:
        raise UserError(f"optimize.run: {e}") from None
    for key in ("n_startup_trials", "n_warmup_steps"):
        if not isinstance(pr.get(key, 0), int) or isinstance(pr.get(key, 0), bool) or pr.get(key, 0) < 0:
            raise UserError(f"optimize.pruner.{key} must be an integer >= 0, got {pr[key]!r}")
    if not isinstance(opt.get("sampler_seed", 0), int):
        raise UserError(f"optimize.sampler_seed must be an integer, got {opt['sampler_seed']!r}")
    if args.dry_run:
        print(
            f"[optimize] {n_trials} trial(s) of {run_keys['algo']} on {run_keys['scenario']}, {run_keys['steps']} steps each, "
            f"in {out_dir}; searching:"
        )
        for n, d in dists.items():
            print(f"  {n}: {d}")
        return 0
    check_address(args.address, args.num_cpus)  # before any folder is made
    check_writable(out_dir)
    from cc_rl.experiments.checkpoints import RunLock

    try:
        _lock = RunLock(out_dir)  # held until the search ends: one search per study: a second would fail the first's running trials
    except RuntimeError as e:
        raise UserError(f"--optimize: {e}") from None
    journal = out_dir / "study.journal"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=STUDY_NAME,
        storage=_storage(journal),
        direction="maximize",
        load_if_exists=True,
        # constant_liar: trials running in parallel are not all sent to the same point
        sampler=optuna.samplers.TPESampler(seed=int(opt.get("sampler_seed", 0)), constant_liar=True),
        pruner=make_pruner(pr),
    )
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.WAITING)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)  # left by a killed search: its run is not resumed
        print(f"[optimize] trial {t.number}: left unfinished by an earlier search, marked failed", flush=True)
    counted = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    have = len(study.get_trials(deepcopy=False, states=counted))
    ray = connect(args.address, args.num_cpus)
    try:
        check_cpus(ray, run_keys["cpus"])
        slots = max(1, int(ray.available_resources().get("CPU", 1) // run_keys["cpus"]))
        task = ray.remote(num_cpus=run_keys["cpus"], max_calls=1, max_retries=0)(_trial_task)
        pending: Dict[Any, Any] = {}
        asked = 0
        t0 = time.time()
        print(f"[optimize] {have} trial(s) done before; {max(0, n_trials - have)} to run, {slots} at a time -> {out_dir}", flush=True)
        while have + asked < n_trials or pending:
            while have + asked < n_trials and len(pending) < slots:
                trial = study.ask(dists)
                run = trial_run(trial.number, dict(trial.params))
                ref = task.options(scheduling_strategy="SPREAD").remote(
                    run.train_argv(resume=False), str(run.log), str(journal), trial._trial_id, dict(pr)
                )
                pending[ref] = (trial, run)
                asked += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            trial, run = pending.pop(ready[0])
            try:
                res = ray.get(ready[0])
            except Exception as e:
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                print(f"[optimize] trial {trial.number}: FAILED ({type(e).__name__}); log {run.log}", flush=True)
                continue
            if res["rc"] != 0 or not res["scores"]:
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                print(f"[optimize] trial {trial.number}: FAILED (exit {res['rc']}); log {run.log}", flush=True)
                continue
            if res["pruned_at"] is not None:
                study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                what = f"pruned at {res['pruned_at']} steps"
            else:
                study.tell(trial, max(res["scores"]))
                what = f"value {max(res['scores']):+.3f}"
            print(f"[optimize] trial {trial.number} {trial.params}: {what} ({res['seconds']:.0f} s)", flush=True)
        print(f"[optimize] {asked} trial(s) in {time.time() - t0:.0f} s", flush=True)
    finally:
        ray.shutdown()
    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        raise UserError(f"no trial completed (all failed or pruned); logs under {out_dir}")
    best = study.best_trial
    env_id = env_id_for(run_keys["residual"])
    header = (
        f"Best of {len(complete)} completed trial(s) of `python -m cc_rl.experiments.sweep {spec_path} --optimize` (Optuna TPE, seed "
        f"{int(opt.get('sampler_seed', 0))}):\ntrial {best.number}, best validation score (success - collision) "
        f"{best.value:+.3f}, on {run_keys['scenario']}, {run_keys['steps']} steps.\n"
        f"Use: train.py --algo {run_keys['algo']} -conf <this file> (n_timesteps is the YAML's, not the trials' budget)"
    )
    # the trial's fixed -params too, so that the file reproduces the best trial's configuration
    text = best_yaml(run_keys["algo"], env_id, {**run_keys["hyperparams"], **best.params}, run_keys["conf_file"], header)
    path = write_text_atomic(out_dir / "best_hyperparams.yml", text)
    summary = {
        "best_trial": best.number,
        "value": best.value,
        "params": best.params,
        "n_complete": len(complete),
        "n_pruned": len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.PRUNED,))),
    }
    write_text_atomic(out_dir / "best.json", json.dumps(summary, indent=2))
    print(f"[optimize] best: trial {best.number} {best.params} (value {best.value:+.3f}) -> {path}", flush=True)
    return 0
