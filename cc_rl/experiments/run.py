"""A training run, typed: what ``train.py``'s flags say, declared once, and the ``config.json`` it leaves.

:class:`TrainRun` is one train.py run (algorithm, scenario, seed, length, evaluation and checkpoint
frequencies, hyperparameter and env overrides, ...). Its fields ARE the flags: :func:`build_parser` is
generated from them, :meth:`TrainRun.from_flags` parses a command line into one, and
:meth:`TrainRun.to_flags` writes it back (``from_flags(run.to_flags()) == run``, tested). The sweep,
the learnability runner and Optuna build runs directly and hand them to :func:`cc_rl.experiments.train.train`, or,
in another process, to train.py through ``to_flags``; no other code writes train.py's argv.

Two sets of defaults, both here:

* the fields' defaults are ``train.py``'s, sized for a first look (a 10k-step validation cadence of 20
  episodes; the length and the env count from the hyperparameter YAML, else 100k steps and 1 env);
* :data:`BENCHMARK` is what the published runs use and what a sweep spec or
  ``python -m cc_rl.experiments.learnability`` assume when they do not say: 3 M steps on 64 batched envs, a
  validation of 100 episodes every 500k steps, a checkpoint at each validation.

:class:`SavedRun` is the other direction: a run folder's ``config.json`` (train.py's, or a DAgger
student's), read once and checked, for every reader (evaluate, curves, the sweep, learnability, the
training-cost table).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from cc_rl.cli import UserError

#: The SB3 algorithms of ``--algo`` (``dagger`` is cc_rl.experiments.dagger's, with flags of its own).
ALGOS = ("sac", "td3", "ppo", "ppo-lag", "ppo-pid", "ppo-lstm")
#: Those of :data:`ALGOS` that train on the constrained task with a cost limit (Lagrangian PPO).
LAGRANGIAN_ALGOS = ("ppo-lag", "ppo-pid")


def _flag(*names: str, help: str, **kw: Any) -> Any:
    if kw.get("required"):  # no default: a run names it
        return dataclasses.field(metadata={"flags": names, "help": help, **kw})
    return dataclasses.field(default=kw.pop("default", None), metadata={"flags": names, "help": help, **kw})


@dataclasses.dataclass(frozen=True)
class TrainRun:
    """One train.py run. Each field is one flag (``metadata["flags"]``); ``None`` where the flag
    defaults to the hyperparameter YAML."""

    algo: str = _flag(
        "--algo", help=f"one of {list(ALGOS)}, or dagger (cc_rl.experiments.dagger: train.py --algo dagger --help)", required=True
    )
    scenario: str = _flag("--scenario", default="random", help="scenario name (cc_rl.scenarios.SCENARIOS)")
    residual: bool = _flag("--residual", default=True, help="residual on the planner (default); --no-residual: direct control")
    n_timesteps: Optional[int] = _flag("-n", "--n-timesteps", type=int, help="total env steps, >= 1 (default: YAML n_timesteps)")
    seed: int = _flag("--seed", default=0, type=int, help="training seed, 0 <= seed < 1e6")
    log_folder: str = _flag("-f", "--log-folder", default="logs", help="root of the run folders")
    conf_file: Optional[str] = _flag("-conf", "--conf-file", help="hyperparameter YAML (default configs/hyperparams/<algo>.yml)")
    hyperparams: Mapping[str, Any] = _flag("-params", "--hyperparams", default=None, kv=True, help="override hyperparameters")
    env_kwargs: Mapping[str, Any] = _flag("--env-kwargs", default=None, kv=True, help="extra gym.make kwargs")
    n_envs: Optional[int] = _flag("--n-envs", type=int, help="training envs, >= 1 (default: YAML n_envs or 1)")
    cost_limit: Optional[float] = _flag(
        "--cost-limit", type=float, help="ppo-lag, ppo-pid: episode cost allowed, colliding steps (default: YAML cost_limit)"
    )
    resume: bool = _flag("--resume", default=False, help="continue from the newest checkpoint of this run")
    eval_freq: int = _flag("--eval-freq", default=10_000, type=int, help="validation every N env steps (<= 0: off)")
    eval_episodes: int = _flag("--eval-episodes", default=20, type=int, help="validation episodes")
    save_freq: int = _flag("--save-freq", default=50_000, type=int, help="checkpoint every N env steps (<= 0: only at exit)")
    keep_checkpoints: int = _flag("--keep-checkpoints", default=3, type=int, metavar="K", help="keep the newest K checkpoints (0: all)")
    progress: bool = _flag("--progress", default=False, help="SB3 progress bar (tqdm + rich)")
    num_threads: int = _flag("--num-threads", default=1, type=int, help="torch threads (1 lets seeds run in parallel)")
    device: str = _flag("--device", default="cpu", help="torch device")
    log_interval: int = _flag("--log-interval", default=-1, type=int, help="SB3 log interval (episodes / PPO iterations)")
    verbose: int = _flag("-v", "--verbose", default=1, type=int, help="0: quiet, 1: SB3's progress tables")

    def __post_init__(self) -> None:
        if not isinstance(self.algo, str):
            raise UserError(f"a run's algo must be one of {list(ALGOS)} (a string), got {self.algo!r}")
        # the key:value overrides as plain dicts (None, the flag's absence, is no override)
        object.__setattr__(self, "hyperparams", dict(self.hyperparams or {}))
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs or {}))

    @property
    def run_dir(self) -> Path:
        """``<log_folder>/<algo>/<scenario>_<residual|direct>_seed<k>``."""
        return run_dir_for(self.log_folder, self.algo.lower(), self.scenario, self.residual, self.seed)

    def replace(self, **changes: Any) -> "TrainRun":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_namespace(cls, args: argparse.Namespace) -> "TrainRun":
        """A run from :func:`build_parser`'s namespace (the ``key:value`` lists parsed, errors as UserError)."""
        values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)}
        for f in dataclasses.fields(cls):
            if f.metadata.get("kv"):
                values[f.name] = parse_kv(values[f.name], f.metadata["flags"][-1])
        return cls(**values)

    @classmethod
    def from_flags(cls, argv: Sequence[str]) -> "TrainRun":
        return cls.from_namespace(build_parser().parse_args(list(argv)))

    def to_flags(self) -> List[str]:
        """train.py's arguments for this run: ``--algo`` and every field that differs from its default."""
        argv: List[str] = []
        for f in dataclasses.fields(self):
            v, flag = getattr(self, f.name), f.metadata["flags"][-1]
            if f.name != "algo" and v == (_DEFAULTS[f.name] if f.metadata.get("kv") is None else {}):
                continue
            if f.type == "bool" or isinstance(v, bool):
                argv.append(flag if v else f"--no-{flag[2:]}")
            elif f.metadata.get("kv"):
                argv += [flag, *[f"{k}:{yaml_flow(x)}" for k, x in v.items()]]
            else:
                argv += [flag, str(v)]
        return argv


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainRun)}

#: The published runs' settings, and the defaults of a sweep spec and of ``cc_rl.experiments.learnability``.
BENCHMARK = TrainRun(algo="ppo", n_timesteps=3_000_000, n_envs=64, eval_freq=500_000, eval_episodes=100, save_freq=500_000)


class _DefaultsFormatter(argparse.HelpFormatter):
    """``--help`` with each option's default, where it has one and its help does not already say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        if "default" not in text and action.default is not None and action.default is not argparse.SUPPRESS and not flag:
            text += " (default: %(default)s)"
        return text


def build_parser() -> argparse.ArgumentParser:
    """train.py's parser, one option per :class:`TrainRun` field."""
    ap = argparse.ArgumentParser(
        description="Train SB3 agents on cc_rl (rl-baselines3-zoo style flags).", formatter_class=_DefaultsFormatter
    )
    for f in dataclasses.fields(TrainRun):
        m, flags = f.metadata, f.metadata["flags"]
        if f.name == "residual":  # a pair: --residual / --no-residual
            ap.add_argument(*flags, dest="residual", action="store_true", default=True, help=m["help"].split(";")[0])
            ap.add_argument("--no-residual", dest="residual", action="store_false", help="direct control (no planner)")
        elif f.type == "bool":
            ap.add_argument(*flags, dest=f.name, action="store_true", help=m["help"])
        elif m.get("kv"):
            ap.add_argument(*flags, dest=f.name, nargs="+", default=None, metavar="KEY:VALUE", help=m["help"])
        else:
            extra = {k: m[k] for k in ("type", "metavar", "required") if k in m}
            default = None if f.default is dataclasses.MISSING else f.default
            ap.add_argument(*flags, dest=f.name, default=default, help=m["help"], **extra)
    return ap


def run_dir_for(log_folder: str | Path, algo: str, scenario: str, residual: bool, seed: int) -> Path:
    """``<log-folder>/<algo>/<scenario>_<residual|direct>_seed<k>``."""
    return Path(log_folder) / algo / f"{scenario}_{'residual' if residual else 'direct'}_seed{seed}"


def parse_kv(items: Optional[Sequence[str]], what: str) -> Dict[str, Any]:
    """Zoo-style ``key:value`` pairs; values parsed as YAML scalars/flow collections."""
    import yaml

    out: Dict[str, Any] = {}
    for it in items or []:
        if ":" not in it:
            raise UserError(f"{what} expects key:value pairs, got {it!r}")
        k, v = it.split(":", 1)
        if not k:
            raise UserError(f"{what} has an empty key in {it!r}")
        try:
            out[k] = yaml.safe_load(v)
        except yaml.YAMLError:
            raise UserError(f"{what}: cannot parse value of {k!r}: {v!r}") from None
    return out


def yaml_flow(v: Any) -> str:
    """``v`` as :func:`parse_kv` reads it back: a string as it is where YAML reads it as that string
    (``mpc:horizon_steps=40``), quoted where YAML would read something else (``"true"``, ``"3"``)."""
    import yaml

    if isinstance(v, str) and yaml.safe_load(v) == v:
        return v
    return yaml.safe_dump(v, default_flow_style=True, width=10_000).strip().removesuffix("...").strip()


# ---------------------------------------------------------------------------------------------------
# config.json
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SavedRun:
    """A run's ``config.json``, checked: train.py's schema (:func:`cc_rl.experiments.train.resolve`'s keys, then
    ``commands``, ``observation_shape``, ``versions``, ``final_num_timesteps`` once finished) or a DAgger
    student's (``algo`` dagger, its options under ``dagger``). A field the file does not have is None
    (``algo``, ``residual``, ``seed``, the counts, the shape) or empty; ``data`` is the whole mapping as written."""

    path: Path
    algo: Optional[str]
    scenario: str
    residual: Optional[bool]
    seed: Optional[int]
    env_id: Optional[str]
    env_kwargs: Dict[str, Any]
    hyperparams: Dict[str, Any]
    history: int
    n_timesteps: Optional[int]
    final_num_timesteps: Optional[int]
    observation_shape: Optional[Tuple[int, ...]]
    dagger: Optional[Dict[str, Any]]
    data: Dict[str, Any]

    @property
    def is_dagger(self) -> bool:
        return self.dagger is not None

    @property
    def trained_steps(self) -> Optional[int]:
        """Env steps of the final model (``final_num_timesteps``, else the asked ``n_timesteps``)."""
        return self.final_num_timesteps if self.final_num_timesteps is not None else self.n_timesteps

    @classmethod
    def read(cls, path: str | Path, require: Sequence[str] = ()) -> "SavedRun":
        """Read and check ``path``, which must hold the keys ``require`` (e.g. ``("algo", "residual")``);
        UserError ``"run configuration <path> is corrupt or lacks <require>"``, or one naming the bad field."""
        p = Path(path)
        lacks = f"is corrupt or lacks {'/'.join(require) or 'a mapping'}"
        try:
            data = json.loads(p.read_text())
        except OSError as e:
            raise UserError(f"cannot read {p}: {e.strerror or e}") from None
        except ValueError:
            raise UserError(f"run configuration {p} {lacks}") from None
        if not isinstance(data, dict) or any(k not in data for k in require):
            raise UserError(f"run configuration {p} {lacks}")
        return cls.from_dict(data, p)

    @classmethod
    def from_dict(cls, data: Dict[str, Any], path: Path) -> "SavedRun":
        for k in ("env_kwargs", "hyperparams", "dagger"):
            if not isinstance(data.get(k) or {}, dict):
                raise UserError(f"run configuration {path}: {k} must be a mapping, got {data[k]!r}")
        history = data.get("history", 1)
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise UserError(f"run configuration {path}: history must be an int >= 1, got {history!r}")

        def count(key: str) -> Optional[int]:
            v = data.get(key)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, int):
                raise UserError(f"run configuration {path}: {key} must be an integer, got {v!r}")
            return v

        shape = data.get("observation_shape")
        if shape is not None and (not isinstance(shape, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in shape)):
            raise UserError(f"run configuration {path}: observation_shape must be a list of integers, got {shape!r}")
        return cls(
            path=path,
            algo=str(data["algo"]).lower() if "algo" in data else None,
            scenario=str(data.get("scenario", "?")),
            residual=bool(data["residual"]) if "residual" in data else None,
            seed=count("seed"),
            env_id=data.get("env_id"),
            env_kwargs=dict(data.get("env_kwargs") or {}),
            hyperparams=dict(data.get("hyperparams") or {}),
            history=history,
            n_timesteps=count("n_timesteps"),
            final_num_timesteps=count("final_num_timesteps"),
            observation_shape=None if shape is None else tuple(shape),
            dagger=dict(data["dagger"]) if data.get("dagger") is not None else None,
            data=data,
        )
