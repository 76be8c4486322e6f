"""What ``evaluate.py`` evaluates: the policy specs (a baseline's name, or a saved model with the env it
was trained on), the scenarios, and where the shipped models and the published results are."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from cc_rl import ENV_ID as ENV_DIRECT
from cc_rl import RESIDUAL_ENV_ID as ENV_RESIDUAL
from cc_rl.cli import UserError, first_line
from cc_rl.experiments.run import SavedRun

_CHECKOUT = Path(__file__).resolve().parents[3]  # this file is <checkout>/cc_rl/experiments/evaluate/specs.py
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
        #: how a model's network is run: "fixed" (cc_rl.policies.inference, the same on every x86-64 CPU) or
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
    from cc_rl.experiments.sb3 import algo_classes  # (torch and SB3: only once a model is named)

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
        + ("shield," if residual and saved.env_kwargs.get("shield") else "")  # the filter also projects the agent's action
        + (f"limit{float(limit):g}," if limit is not None else "")
        + f"s{'?' if saved.seed is None else saved.seed},{p.stem}]"
    )
    return PolicySpec(label, "model", env_id, saved.env_kwargs, name=algo, path=p, meta=saved.data)


def load_model(spec: PolicySpec) -> Any:
    """Load the SB3 model of ``spec`` (CPU); UserError on a corrupt or foreign file."""
    from cc_rl.experiments.sb3 import algo_classes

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


def display_path(path: Path) -> str:
    """``path`` relative to the repository when inside it (results stay identical across clones)."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)
