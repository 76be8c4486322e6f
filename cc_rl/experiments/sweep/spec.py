"""The sweep spec: its keys, its checks, and the runs it expands to (see :mod:`cc_rl.experiments.sweep`)."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import re
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from cc_rl.cli import UserError
from cc_rl.experiments.run import BENCHMARK, SavedRun, TrainRun, run_dir_for

#: Run keys of a spec (train.py's flags; see the module docstring).
RUN_KEYS = (
    "algo",
    "scenario",
    "base",
    "residual",
    "residual_scale",
    "steps",
    "n_envs",
    "seeds",
    "eval_freq",
    "eval_episodes",
    "save_freq",
    "keep_checkpoints",
    "hyperparams",
    "env_kwargs",
    "cost_limit",
    "conf_file",
    "cpus",
    "dagger",
)
SPEC_KEYS = ("description", "root", "defaults", "groups", "evaluation", "optimize")
GROUP_KEYS = RUN_KEYS + ("name", "grid")
#: Run keys that only train.py reads (a DAgger run takes scenario, seeds, cpus and its dagger: options).
_NOT_DAGGER: Tuple[str, ...] = ("base", "residual_scale", "steps", "n_envs", "eval_freq", "eval_episodes", "save_freq")
_NOT_DAGGER += ("keep_checkpoints", "hyperparams", "env_kwargs", "cost_limit", "conf_file")
EVALUATION_KEYS = ("scenarios", "episodes", "baselines", "model", "cpus", "args")
OPTIMIZE_KEYS = ("run", "params", "n_trials", "sampler_seed", "pruner")
#: A spec's defaults: the published runs' (:data:`cc_rl.experiments.run.BENCHMARK`).
DEFAULT_RUN: Dict[str, Any] = {
    "algo": BENCHMARK.algo,
    "scenario": BENCHMARK.scenario,
    "base": "tuned",
    "residual": BENCHMARK.residual,
    "residual_scale": 2.0,
    "steps": BENCHMARK.n_timesteps,
    "n_envs": BENCHMARK.n_envs,
    "seeds": [0],
    "eval_freq": BENCHMARK.eval_freq,
    "eval_episodes": BENCHMARK.eval_episodes,
    "save_freq": None,
    "keep_checkpoints": BENCHMARK.keep_checkpoints,
    "hyperparams": {},
    "env_kwargs": {},
    "cost_limit": None,
    "conf_file": None,
    "cpus": 1,
    "dagger": {},
}


@dataclasses.dataclass
class Run:
    """One training run of a sweep: its group, seed, train.py arguments and folders."""

    group: str
    seed: int
    keys: Dict[str, Any]
    run_dir: Path
    log: Path

    @property
    def label(self) -> str:
        return f"{self.group}/{self.run_dir.parent.name}/{self.run_dir.name}"

    @property
    def is_dagger(self) -> bool:
        return self.keys["algo"] == "dagger"

    @property
    def length(self) -> int:
        """What the run trains for: env steps, or a DAgger run's iterations."""
        return int(self.keys["dagger"].get("iterations", _dagger_default("iterations")) if self.is_dagger else self.keys["steps"])

    def train_argv(self, resume: bool) -> List[str]:
        k = self.keys
        if self.is_dagger:  # train.py hands --algo dagger to cc_rl.experiments.dagger, whose flags these are
            from cc_rl.experiments.dagger import sweep_argv

            return ["--algo", "dagger", *sweep_argv(k["dagger"], k["scenario"], self.seed, self.run_dir.parent.parent)] + (
                ["--resume"] if resume else []
            )
        return self.train_run(resume).to_flags()

    def train_run(self, resume: bool = False) -> TrainRun:
        """The train.py run of a non-DAgger run (the base planner and its scale as env kwargs before the
        spec's own; a checkpoint at every validation unless ``save_freq`` says otherwise)."""
        k = self.keys
        env_kwargs = dict(k["env_kwargs"])
        if k["residual"]:
            env_kwargs = {"base_planner": k["base"], "residual_scale": k["residual_scale"], **env_kwargs}
        return TrainRun(
            algo=k["algo"],
            scenario=k["scenario"],
            residual=k["residual"],
            seed=self.seed,
            n_timesteps=k["steps"],
            log_folder=str(self.run_dir.parent.parent),
            n_envs=k["n_envs"],
            eval_freq=k["eval_freq"],
            eval_episodes=k["eval_episodes"],
            save_freq=k["save_freq"] or k["eval_freq"],
            keep_checkpoints=k["keep_checkpoints"],
            env_kwargs=env_kwargs,
            hyperparams=k["hyperparams"],
            cost_limit=None if k["cost_limit"] is None else float(k["cost_limit"]),
            conf_file=str(Path(k["conf_file"]).resolve()) if k["conf_file"] else None,
            resume=resume,
        )

    def state(self) -> str:
        """``finished`` (a final model of at least the spec's ``steps``), ``extend`` (a final model of
        fewer steps than the spec now asks, continued from its newest checkpoint), ``short`` (a final
        model of fewer steps, or of an unknown count, that cannot be continued: no checkpoint at its
        length; left as it is, and said so), ``interrupted`` (a checkpoint to resume from),
        ``abandoned`` (a folder left before its first checkpoint: set aside and started afresh) or
        ``new``."""
        return run_state(self.run_dir, self.length, self.keys["algo"])

    def describe(self) -> str:
        """The state, with the steps (iterations, for DAgger) trained and asked where they differ
        (``extend 600000 -> 1200000``)."""
        st = self.state()
        if st in ("extend", "short"):
            if self.is_dagger:
                from cc_rl.experiments.dagger import iterations_done

                done = iterations_done(self.run_dir)
            else:
                done = trained_steps(self.run_dir)
            return f"{st} {'?' if done is None else done} -> {self.length}"
        return st


def _dagger_default(name: str) -> Any:
    from cc_rl.experiments.dagger import DAggerConfig

    return getattr(DAggerConfig(), name)


def trained_steps(run_dir: Path) -> Optional[int]:
    """Env steps of the final model of a train.py run (``config.json``'s ``final_num_timesteps``); None
    without a final model or a readable count."""
    if not (run_dir / "final_model.zip").is_file():
        return None
    try:
        return SavedRun.read(run_dir / "config.json").trained_steps
    except UserError:  # unreadable, not a run's configuration, no count
        return None


def run_state(run_dir: Path, steps: int, algo: str = "ppo") -> str:
    """:meth:`Run.state` of the run in ``run_dir`` asked for ``steps`` env steps (for ``algo`` dagger,
    iterations: :func:`cc_rl.experiments.dagger.run_state`)."""
    from cc_rl.experiments.checkpoints import checkpoints

    if algo == "dagger":
        from cc_rl.experiments import dagger

        return dagger.run_state(run_dir, steps)

    saved = [n for n, _ in checkpoints(run_dir / "checkpoints")]
    if (run_dir / "final_model.zip").is_file():
        done = trained_steps(run_dir)
        if done is not None and done >= steps:
            return "finished"
        # continued only from a checkpoint at the final model's length: an older one would throw steps away
        return "extend" if done is not None and saved and max(saved) >= done else "short"
    if saved:
        return "interrupted"
    return "abandoned" if run_dir.exists() else "new"


def check_keys(d: Any, allowed: Sequence[str], where: str) -> Dict[str, Any]:
    if not isinstance(d, dict):
        raise UserError(f"{where} must be a mapping, got {type(d).__name__}")
    unknown = [k for k in d if k not in allowed]
    if unknown:
        raise UserError(f"{where}: unknown key {unknown[0]!r}; valid: {list(allowed)}")
    return d


def load_spec(path: str | Path) -> Dict[str, Any]:
    """The spec in ``path``, its keys checked (UserError naming the first unknown key)."""
    from cc_rl.resources import read_yaml

    path = Path(path)
    if not path.is_file():
        raise UserError(f"sweep spec {path} does not exist")
    try:
        spec = read_yaml(path, "sweep spec")
    except ValueError as e:
        raise UserError(str(e)) from None
    spec = check_keys(spec if spec is not None else {}, SPEC_KEYS, f"sweep spec {path}")
    check_keys(spec.get("defaults", {}) or {}, RUN_KEYS, f"{path}: defaults")
    groups = spec.get("groups", []) or []
    if not isinstance(groups, list):
        raise UserError(f"{path}: groups must be a list")
    for i, g in enumerate(groups):
        check_keys(g, GROUP_KEYS, f"{path}: groups[{i}]")
        if "grid" in g:
            grid = check_keys(g["grid"], RUN_KEYS, f"{path}: groups[{i}].grid")
            for k, v in grid.items():
                if not isinstance(v, list) or not v:
                    raise UserError(f"{path}: groups[{i}].grid.{k} must be a non-empty list")
    if spec.get("evaluation") is not None:
        check_keys(spec["evaluation"], EVALUATION_KEYS, f"{path}: evaluation")
    if spec.get("optimize") is not None:
        opt = check_keys(spec["optimize"], OPTIMIZE_KEYS, f"{path}: optimize")
        check_keys(opt.get("run", {}) or {}, RUN_KEYS + ("seed",), f"{path}: optimize.run")
    return spec


def check_run(keys: Dict[str, Any], where: str) -> None:
    """The values train.py would refuse, refused here before any run starts."""
    from cc_rl.config import BASE_PLANNERS
    from cc_rl.experiments.train import ALGOS
    from cc_rl.scenarios import SCENARIOS

    if keys["algo"] not in (*ALGOS, "dagger"):
        raise UserError(f"{where}: unknown algo {keys['algo']!r}; valid: {[*ALGOS, 'dagger']}")
    if keys["scenario"] not in SCENARIOS:
        raise UserError(f"{where}: unknown scenario {keys['scenario']!r}; valid: {list(SCENARIOS)}")
    if not isinstance(keys["residual"], bool):
        raise UserError(f"{where}: residual must be true or false, got {keys['residual']!r}")
    if keys["residual"] and keys["base"] not in BASE_PLANNERS:
        raise UserError(f"{where}: unknown base planner {keys['base']!r}; valid: {list(BASE_PLANNERS)}")
    for k in ("steps", "n_envs", "eval_episodes", "cpus"):
        if not isinstance(keys[k], int) or isinstance(keys[k], bool) or keys[k] < 1:
            raise UserError(f"{where}: {k} must be an integer >= 1, got {keys[k]!r}")
    seeds = keys["seeds"]
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise UserError(f"{where}: seeds must be a non-empty list of integers, got {seeds!r}")
    for k in ("hyperparams", "env_kwargs", "dagger"):
        if not isinstance(keys[k], dict):
            raise UserError(f"{where}: {k} must be a mapping, got {keys[k]!r}")
    if keys["dagger"] and keys["algo"] != "dagger":
        raise UserError(f"{where}: dagger options are for algo dagger, not {keys['algo']!r}")


def expand(spec: Dict[str, Any], root: Path) -> List[Run]:
    """Every run of the spec's groups (grid products x seeds), checked; UserError before anything runs."""
    from cc_rl.experiments.train import resolve

    base = {**copy.deepcopy(DEFAULT_RUN), **copy.deepcopy(spec.get("defaults", {}) or {})}
    runs: List[Run] = []
    seen: Dict[Path, str] = {}
    for i, g in enumerate(spec.get("groups", []) or []):
        grid = g.get("grid", {}) or {}
        names = list(grid)
        for combo in itertools.product(*(grid[n] for n in names)):
            keys = {**base, **{k: copy.deepcopy(v) for k, v in g.items() if k not in ("name", "grid")}, **dict(zip(names, combo))}
            template = g.get("name", "{algo}-{scenario}")
            if not isinstance(template, str):
                raise UserError(f"groups[{i}].name must be a string, got {template!r}")
            try:
                name = template.format(**keys)
            except (KeyError, IndexError, ValueError, AttributeError) as e:
                raise UserError(f"groups[{i}].name {template!r} cannot be filled: {e}") from None
            if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name) or ".." in name:
                raise UserError(
                    f"groups[{i}].name {template!r} gives {name!r}: a group name is one folder name "
                    "(letters, digits, '.', '_', '-'; no '/', '..', ',', '=', '|', brackets)"
                )
            where = f"groups[{i}] ({name})"
            check_run(keys, where)
            unused = [k for k in _NOT_DAGGER if k in g or k in grid]
            if (
                keys["algo"] == "dagger" and unused
            ):  # a group's own train.py keys would not reach cc_rl.experiments.dagger: refused, not dropped
                raise UserError(f"{where}: {unused} are train.py keys, which algo dagger does not read; set its options in dagger:")
            for seed in keys["seeds"]:
                if keys["algo"] == "dagger":
                    from cc_rl.experiments import dagger

                    try:
                        cfg = dagger.checked_config(dagger.sweep_argv(keys["dagger"], keys["scenario"], seed, root / name))
                    except UserError as e:
                        raise UserError(f"{where}: {e}") from None
                    run_dir = dagger.run_dir_for(root / name, cfg)
                else:
                    run_dir = run_dir_for(root / name, keys["algo"], keys["scenario"], keys["residual"], seed)
                log = root / name / f"train_seed{seed}.log"
                for out in (run_dir, log):  # a grid must show in the name what it varies: one folder and log per run
                    if out in seen:
                        raise UserError(
                            f"{where}: seed {seed} writes {out}, as does {seen[out]}; give the groups (or the "
                            "grid's configurations, e.g. with {algo} in the name) distinct names, and each seed once"
                        )
                    seen[out] = where
                run = Run(name, seed, keys, run_dir, log)
                if run_dir.parent.name != keys["algo"]:  # pragma: no cover - run_dir_for's layout
                    raise AssertionError(run_dir)
                try:  # train.py's own checks (hyperparameter file, -params, env kwargs, seed range)
                    if not run.is_dagger:  # (a DAgger run's were made above)
                        resolve(run.train_run())
                except UserError as e:
                    raise UserError(f"{where}: {e}") from None
                runs.append(run)
    return runs
